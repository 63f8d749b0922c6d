"""Capture scale-out: capture_sim's session with ``executor.workers`` N vs 1, the outputs checked byte-identical.

The same session (the tiny experiment with more episodes per cell, so there is work to share) is captured
twice in this run, first by one worker, then by N, each into a fresh directory; the figure is the ratio of
the two wall times of ``capture_session`` (the whole stage but its params loading). Both runs must write the
same bytes, raw session and ground truth alike, or there is no figure. Other jobs on a shared host slow
both runs, but not necessarily alike, so the load average before and after is reported beside the figure;
``--repeat N`` alternates the two N times and keeps the fastest of each. Beside it stands the host's
effective parallelism at the time: how much faster two plain CPU-bound processes finish together than one
after the other (2.0 on two idle cores; near 1.0 when other jobs already hold both).

    MUJOCO_GL=egl python -m benchmarks.scale_out [--episodes-per-cell 2] [--workers 2] [--repeat 1] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
CHECKOUT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CHECKOUT))

from demogate.executor import ExecutorConfig  # noqa: E402
from demogate.io import sha256_file  # noqa: E402
from demogate.stage import load_params  # noqa: E402
from demogate.timing import recording  # noqa: E402
from stages.capture_sim import CaptureParams, capture_session, plan_episodes  # noqa: E402
from tests.helpers import compose_params, copy_project  # noqa: E402

TARGET_SPEEDUP = 1.7  # on 2 cores, with 2 workers


def _spin(n: int) -> float:
    started = time.perf_counter()
    total = 0
    for i in range(n):
        total += i
    return time.perf_counter() - started


def host_parallelism(workers: int = 2, n: int = 30_000_000) -> float:
    """Wall time of ``workers`` CPU-bound processes run one after the other / run at once."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(_spin, [1000] * workers))  # workers started before timing
        sequential = pool.submit(_spin, n).result() * workers
        started = time.perf_counter()
        list(pool.map(_spin, [n] * workers))
        return sequential / (time.perf_counter() - started)


def session_params(work: Path, episodes_per_cell: int) -> CaptureParams:
    """The tiny experiment's capture params with ``episodes_per_cell`` episodes per cell, composed by Hydra."""
    project = copy_project(work / "project")
    compose_params(project, ["experiment=tiny", f"capture.episodes_per_cell={episodes_per_cell}"])
    return load_params(CaptureParams, project / "params.yaml")


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}


def timed_capture(params: CaptureParams, workers: int, out: Path) -> dict:
    if out.exists():
        shutil.rmtree(out)
    params = params.model_copy(update={"executor": ExecutorConfig(kind="process", workers=workers)})
    with recording() as timings:
        started = time.perf_counter()
        capture_session(params, out / "capture", out / "capture_truth")
        wall = time.perf_counter() - started
    return {"wall_s": wall, "timings": timings.summary(),
            "digests": {**_digests(out / "capture"), **{f"truth/{k}": v for k, v in _digests(out / "capture_truth").items()}}}


def measure_speedup(work: Path, episodes_per_cell: int = 2, workers: int = 2, repeat: int = 1) -> dict:
    """Wall time of the same capture with 1 and ``workers`` workers (fastest of ``repeat`` alternating runs
    each); raises if any run's outputs differ from the first's."""
    params = session_params(work, episodes_per_cell)
    episodes = len(plan_episodes(params))
    blocks = len({item["block_id"] for item in plan_episodes(params)})
    load_before = os.getloadavg()
    parallelism_before = host_parallelism(workers)
    all_runs: dict[int, list[dict]] = {1: [], workers: []}
    for _ in range(repeat):
        for n in (1, workers):
            all_runs[n].append(timed_capture(params, n, work / f"workers_{n}"))
    load_after = os.getloadavg()
    parallelism_after = host_parallelism(workers)
    reference = all_runs[1][0]["digests"]
    for n, runs_n in all_runs.items():
        for run in runs_n:
            differing = sorted(k for k in reference.keys() | run["digests"].keys()
                               if reference.get(k) != run["digests"].get(k))
            if differing:
                raise RuntimeError(f"outputs with 1 and {n} workers differ in {len(differing)} files, "
                                   f"e.g. {differing[:3]}")
    one, many = (min(all_runs[n], key=lambda r: r["wall_s"]) for n in (1, workers))
    speedup = one["wall_s"] / many["wall_s"]
    return {"episodes": episodes, "calibration_blocks": blocks, "workers": workers,
            "wall_s": {"1": one["wall_s"], str(workers): many["wall_s"]},
            "timings": {"1": one["timings"], str(workers): many["timings"]},
            "all_wall_s": {str(n): [r["wall_s"] for r in runs_n] for n, runs_n in all_runs.items()},
            "speedup": speedup, "target": TARGET_SPEEDUP, "met": speedup >= TARGET_SPEEDUP,
            "files_identical": len(one["digests"]), "cpus": os.cpu_count(),
            "host_parallelism": [round(parallelism_before, 2), round(parallelism_after, 2)],
            "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in load_after]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes-per-cell", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=1, help="alternate the two runs this often, keep the fastest")
    parser.add_argument("--work", type=Path, help="scratch directory (default: a new temporary one, removed after)")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="demogate-scale-out-"))
    try:
        result = measure_speedup(work.resolve(), args.episodes_per_cell, args.workers, args.repeat)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    w = result["wall_s"]
    print(json.dumps(result, indent=2))
    print(f"capture_sim, {result['episodes']} episodes + {result['calibration_blocks']} calibration blocks: "
          f"1 worker {w['1']:.1f} s, {args.workers} workers {w[str(args.workers)]:.1f} s (fastest of {args.repeat}), "
          f"{result['speedup']:.2f}x (target >= {TARGET_SPEEDUP}x: {'met' if result['met'] else 'not met'}); "
          f"{result['files_identical']} files byte-identical; load average before "
          f"{result['load_average_before']}, after {result['load_average_after']} on {result['cpus']} CPUs; host "
          f"parallelism before / after {result['host_parallelism']} (2 CPU-bound processes together vs in turn)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
