"""Convert throughput and peak memory: convert against a plain per-frame ``add_frame`` writer, in one run.

Both write the same admitted episodes with the same features into a LeRobotDataset v3:

- **convert**: ``stages.convert.convert`` as the stage runs it (frames from the raw videos by the aligned
  index, validation of every episode, the calibration epoch table, every manifest section).
- **baseline**: the plain LeRobot recipe: ``LeRobotDataset.create`` with the same features and codec, one
  ``add_frame`` per frame, ``save_episode`` per episode, ``finalize``; frames come from the same
  ``episode_frames`` (decoding is part of both), nothing is validated, no manifest is written.

Each run is a fresh subprocess. convert writes its shards in executor workers (forkserver children, whose
memory ``os.wait4`` on the run never reports), so memory is read from ``/proc`` for the run's whole process
tree every 50 ms: ``peak_rss_mib`` is the largest total RSS of the run and its workers seen at one moment,
``largest_process_mib`` the largest single process's own high-water mark (``VmHWM``).
Episode counts are 1x and 4x the project's admitted episodes: 4x converts the same aligned episodes
repeated with fresh UUIDs (uuid5 of the original + copy number). The repeated view is built under
``--work`` from the project's data, read only: symlinks to its raw objects and aligned tables, plus
rewritten raw-store manifest, episode records, aligned index, split manifests and gate reports
that name the fresh UUIDs. Memory is flat when 4x costs at most ~1.1x the 1x peak.

    MUJOCO_GL=egl python -m benchmarks.convert_throughput --project /work/main   # a finished default run

The code measured is this checkout's; ``--project`` supplies data and params.yaml only.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
import uuid as uuidlib
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
CHECKOUT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CHECKOUT))  # measure this checkout's convert, whatever project holds the data

FRESH = uuidlib.UUID("6f1c2a52-7a55-4c1e-9d8e-5b0b3f1e2c10")
DATA_LINKS = ("data/calibration",)
WORKERS_ENV = "DEMOGATE_BENCH_CONVERT_WORKERS"


def fresh_uuid(uuid: str, copy: int) -> str:
    return uuid if copy == 0 else str(uuidlib.uuid5(FRESH, f"{uuid}/{copy}"))


def _link_objects(src: Path, dest: Path) -> None:
    for sub in src.iterdir():
        (dest / sub.name).mkdir(parents=True, exist_ok=True)
        for obj in sub.iterdir():
            (dest / sub.name / obj.name).symlink_to(obj)


def build_view(project: Path, view: Path, factor: int) -> int:
    """A project whose admitted episodes are the source's, each ``factor`` times; returns their count."""
    from demogate.io import read_model, sha256_file, write_model
    from schemas.aligned import AlignedIndex
    from schemas.gates import GateReport
    from schemas.rawstore import RawStoreManifest
    from schemas.split import SplitManifest

    if view.exists():
        shutil.rmtree(view)
    (view / "data/raw_store/objects").mkdir(parents=True)
    for name in ("params.yaml", "requirements.lock"):
        shutil.copy2(project / name, view / name)
    for rel in DATA_LINKS:
        (view / rel).parent.mkdir(parents=True, exist_ok=True)
        (view / rel).symlink_to(project / rel)
    store_root = view / "data/raw_store"
    _link_objects(project / "data/raw_store/objects", store_root / "objects")
    store = read_model(project / "data/raw_store/manifest.json", RawStoreManifest)
    copies = range(factor)
    episodes = []
    for entry in store.episodes:
        for copy in copies:
            files = dict(entry.files)
            if copy:
                record = json.loads((project / "data/raw_store/objects" / entry.files["episode.json"][:2] /
                                     entry.files["episode.json"]).read_text())
                record["episode_uuid"] = fresh_uuid(entry.episode_uuid, copy)
                tmp = view / "record.json"
                tmp.write_text(json.dumps(record))
                digest = sha256_file(tmp)
                (store_root / "objects" / digest[:2]).mkdir(exist_ok=True)
                tmp.replace(store_root / "objects" / digest[:2] / digest)
                files["episode.json"] = digest
            episodes.append(entry.model_copy(update={"episode_uuid": fresh_uuid(entry.episode_uuid, copy),
                                                     "files": files}))
    write_model(store_root / "manifest.json", store.model_copy(update={"episodes": episodes}))

    index = read_model(project / "data/aligned/index.json", AlignedIndex)
    (view / "data/aligned").mkdir(parents=True)
    (view / "data/aligned/episodes").symlink_to(project / "data/aligned/episodes")
    write_model(view / "data/aligned/index.json", index.model_copy(update={"episodes": [
        e.model_copy(update={"episode_uuid": fresh_uuid(e.episode_uuid, c)}) for e in index.episodes for c in copies]}))

    import hashlib
    (view / "data/splits").mkdir(parents=True)
    admitted = set()
    for path in sorted((project / "data/splits").glob("*.json")):
        split = read_model(path, SplitManifest)
        train = [fresh_uuid(u, c) for u in split.train for c in copies]
        test = [fresh_uuid(u, c) for u in split.test for c in copies]
        query = json.loads(split.query)
        if "admitted" in query:
            query["admitted"] = sorted(train + test)
        text = json.dumps(query, sort_keys=True)
        write_model(view / "data/splits" / path.name, split.model_copy(update={
            "train": train, "test": test, "query": text, "query_hash": hashlib.sha256(text.encode()).hexdigest()}))
        admitted |= set(train + test)
    (view / "reports/gates").mkdir(parents=True)
    for g in "abcd":
        report = read_model(project / f"reports/gates/gate_{g}.json", GateReport)
        write_model(view / f"reports/gates/gate_{g}.json", report.model_copy(update={"episodes": [
            e.model_copy(update={"episode_uuid": fresh_uuid(e.episode_uuid, c)})
            for e in report.episodes for c in copies]}))
    return len(admitted)


def run_convert(out: Path) -> dict:
    from demogate.stage import load_params
    from stages.convert import ConvertParams, convert

    params = load_params(ConvertParams)
    if workers := os.environ.get(WORKERS_ENV):  # --workers: the same run with another executor worker count
        params = params.model_copy(update={"executor": params.executor.model_copy(update={"workers": int(workers)})})
    t0 = time.perf_counter()
    manifest, n_frames = convert(params, out)
    return {"seconds": time.perf_counter() - t0, "frames": n_frames, "episodes": len(manifest.episodes)}


def run_baseline(out: Path) -> dict:
    """LeRobot's plain recipe on the frames convert would write; no checks, no manifest."""
    import numpy as np
    from lerobot.configs import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from demogate.io import read_model
    from demogate.lerobot_io import EPISODE_UUID_INDEX_KEY, IMAGE_PREFIX, T_EVENT_KEY
    from demogate.rawstore import RawStore
    from demogate.stage import load_params
    from schemas.aligned import AlignedIndex
    from schemas.split import SplitManifest
    from stages.convert import ALIGNED, SPLITS, STORE, ConvertParams, episode_frames, feature_dictionary

    params = load_params(ConvertParams)
    t0 = time.perf_counter()
    store = RawStore(STORE)
    index = read_model(ALIGNED / "index.json", AlignedIndex)
    by_uuid = {e.episode_uuid: e for e in index.episodes}
    admitted = sorted({u for p in sorted(SPLITS.glob("*.json")) for s in [read_model(p, SplitManifest)]
                       for u in s.train + s.test})
    first = store.record(admitted[0])
    features, _ = feature_dictionary(first.joint_names, {c.name: (c.height, c.width, 3) for c in first.cameras})
    codec = {"libx264": "h264"}.get(params.convert.video_codec, params.convert.video_codec)
    ds = LeRobotDataset.create(repo_id=params.convert.repo_id, fps=int(round(index.fps)), features=features,
                               root=out / "dataset", robot_type=params.robot.name, use_videos=True,
                               video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec=codec))
    frames = 0
    for i, uuid in enumerate(admitted):
        ep = episode_frames(store, ALIGNED, uuid, by_uuid[uuid].file, params.task.instruction, 0)
        columns = {"observation.state": ep.state, "action": ep.action, **ep.extras,
                   **{IMAGE_PREFIX + c: img for c, img in ep.images.items()}}
        t = ep.t.reshape(-1, 1)
        for k in range(ep.n_frames):
            frame = {key: col[k] for key, col in columns.items()}
            frame[T_EVENT_KEY] = t[k]
            frame[EPISODE_UUID_INDEX_KEY] = np.array([i], np.int64)
            frame["task"] = ep.task
            ds.add_frame(frame)
        ds.save_episode()
        frames += ep.n_frames
    ds.finalize()
    return {"seconds": time.perf_counter() - t0, "frames": frames, "episodes": len(admitted)}


def child(mode: str, out: Path) -> None:
    result = (run_convert if mode == "convert" else run_baseline)(out)
    print("RESULT " + json.dumps(result), flush=True)


def _process_tree(root: int) -> list[int]:
    """``root`` and every process descended from it, read from /proc (Linux)."""
    children: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                stat = Path(entry.path, "stat").read_text()
            except OSError:
                continue  # gone meanwhile
            ppid = int(stat.rsplit(")", 1)[1].split()[1])  # after the command name, which may hold spaces
            children.setdefault(ppid, []).append(int(entry.name))
    tree, todo = [], [root]
    while todo:
        pid = todo.pop()
        tree.append(pid)
        todo += children.get(pid, [])
    return tree


def _memory_kib(pid: int) -> tuple[int, int]:
    """(VmRSS, VmHWM) of ``pid`` in KiB; (0, 0) once it has gone."""
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    except (OSError, ValueError):
        return 0, 0
    return (int(fields.get("VmRSS", "0 kB").split()[0]), int(fields.get("VmHWM", "0 kB").split()[0]))


class TreeMemory:
    """Samples a process tree's memory until stopped: the peak total RSS and each process's high-water mark."""

    def __init__(self, root: int, interval_s: float = 0.05):
        self.root, self.interval_s = root, interval_s
        self.peak_total_kib, self.hwm_kib = 0, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            total = 0
            for pid in _process_tree(self.root):
                rss, hwm = _memory_kib(pid)
                total += rss
                self.hwm_kib[pid] = max(self.hwm_kib.get(pid, 0), hwm)
            self.peak_total_kib = max(self.peak_total_kib, total)
            self._stop.wait(self.interval_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def measure(view: Path, mode: str, out: Path, workers: int | None = None) -> dict:
    """One fresh process per run: its own memory and its workers', not the parent's. ``workers``: convert's
    executor worker count instead of the project's."""
    env = dict(os.environ, PYTHONPATH=str(CHECKOUT))
    if workers is not None:
        env[WORKERS_ENV] = str(workers)
    with open(out.with_suffix(".log"), "w") as log:
        proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--child", mode, "--out", str(out)],
                                cwd=view, env=env, stdout=subprocess.PIPE, stderr=log, text=True)
        memory = TreeMemory(proc.pid)
        stdout = proc.stdout.read()  # EOF: the run is ending (its workers have been joined)
        memory.stop()
        _, status, _ = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{mode} run failed in {view}; see {out.with_suffix('.log')}")
    result = json.loads(next(line for line in stdout.splitlines() if line.startswith("RESULT "))[7:])
    result["peak_rss_mib"] = memory.peak_total_kib / 1024
    # Not wait4's ru_maxrss: it misses the forkserver workers and starts from this process's RSS at the fork.
    result["largest_process_mib"] = max(memory.hwm_kib.values(), default=0) / 1024
    result["processes"] = len(memory.hwm_kib)
    result["frames_per_s"] = result["frames"] / result["seconds"]
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--project", type=Path, help="a project with finished split (and gate) outputs; read only")
    ap.add_argument("--work", type=Path, default=Path("/tmp/demogate_convert_bench"))
    ap.add_argument("--factors", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--workers", type=int, nargs="+", default=[],
                    help="also run convert at the lowest factor with these executor worker counts: speed-up vs "
                         "the first, and whether the releases are byte-identical")
    ap.add_argument("--child", choices=["convert", "baseline"], help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.out)
        return
    if args.project is None:
        ap.error("--project is required")
    project = args.project.resolve()
    rows = []
    for factor in args.factors:
        view = args.work / f"x{factor}"
        n = build_view(project, view, factor)
        for mode in ("baseline", "convert"):
            out = args.work / f"out_{mode}_x{factor}"
            shutil.rmtree(out, ignore_errors=True)
            result = measure(view, mode, out)
            rows.append({"factor": factor, "mode": mode, "admitted": n, **result})
            print(json.dumps(rows[-1]), flush=True)
    print()
    print(f"{'episodes':>8} {'mode':>9} {'frames':>7} {'seconds':>8} {'frames/s':>9} {'peak RSS MiB':>12} "
          f"{'largest process MiB':>19} {'processes':>9}")
    for r in rows:
        print(f"{r['episodes']:>8} {r['mode']:>9} {r['frames']:>7} {r['seconds']:>8.1f} {r['frames_per_s']:>9.1f} "
              f"{r['peak_rss_mib']:>12.0f} {r['largest_process_mib']:>19.0f} {r['processes']:>9}")
    by = {(r["factor"], r["mode"]): r for r in rows}
    for factor in args.factors:
        if (factor, "convert") in by and (factor, "baseline") in by:
            c, b = by[(factor, "convert")], by[(factor, "baseline")]
            print(f"{factor}x: convert {c['frames_per_s']:.1f} frames/s vs baseline {b['frames_per_s']:.1f} "
                  f"({c['frames_per_s'] / b['frames_per_s']:.2f}x)")
    lo, hi = min(args.factors), max(args.factors)
    if lo != hi and (lo, "convert") in by and (hi, "convert") in by:
        ratio = by[(hi, "convert")]["peak_rss_mib"] / by[(lo, "convert")]["peak_rss_mib"]
        print(f"convert peak RSS {hi}x / {lo}x = {ratio:.3f} (target <= ~1.1: {'met' if ratio <= 1.1 else 'MISSED'})")
    if args.workers:
        factor = min(args.factors)
        runs = {}
        for workers in args.workers:
            out = args.work / f"out_convert_x{factor}_w{workers}"
            shutil.rmtree(out, ignore_errors=True)
            runs[workers] = measure(args.work / f"x{factor}", "convert", out, workers)
            print(json.dumps({"factor": factor, "mode": "convert", "workers": workers, **runs[workers]}), flush=True)
        first = args.workers[0]
        from demogate.io import read_tree

        trees = {w: read_tree(args.work / f"out_convert_x{factor}_w{w}") for w in args.workers}
        for workers in args.workers[1:]:
            one, many = runs[first]["seconds"], runs[workers]["seconds"]
            print(f"convert, {workers} workers vs {first}: {one:.1f} / {many:.1f} s = {one / many:.2f}x; "
                  f"release byte-identical: "
                  f"{trees[workers] == trees[first]} ({len(trees[first])} files)")
    print("reproduce: MUJOCO_GL=egl " + " ".join(shlex.quote(a) for a in
                                                   [sys.executable, "-m", "benchmarks.convert_throughput",
                                                    "--project", str(project), "--factors",
                                                    *map(str, args.factors),
                                                    *(["--workers", *map(str, args.workers)] if args.workers else [])
                                                    ]) + f"   # in {CHECKOUT}")


if __name__ == "__main__":
    main()
