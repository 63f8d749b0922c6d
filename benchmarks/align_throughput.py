"""Align throughput: align's compiled resampling vs a seed-001-style per-frame loop, same streams, one run.

The reference does what seed 001's scripts do: for every master frame and every quantity, a
binary search (``bisect``) for the bracketing samples, then linear interpolation (slerp for a
rotation that is interpolated, a hold for commands, a frame pick for cameras) in Python. Align
resamples every stream of an episode in one compiled call, one pass per stream over all frames
and all its columns (``demogate.timeline_kernels``, through ``stages.align.resample_episode``:
the function align_episode itself calls). Both run here on the same
prepared streams (probe offsets, clock-jump and cross-correlation corrections already applied;
columns read from the tables and corrected stamps computed before either is timed, as the
reference's lists are), their outputs are compared value by value, and the ratio of their frame
rates is printed. Align's timed part ends with every value in memory, one (Q, k) block per
stream, as the reference's ends with an array per quantity. A second ratio, printed beside it,
also times cutting every field into its named column (a view of the block) as align_episode
hands them to its writer: a per-field cost that does not grow with the episode's length.

The kernels are compiled (or loaded from numba's cache) by one align pass over the first episode
before anything is timed (in ``measure_throughput``), and the time that took is printed: it is
paid once per process, not per episode, and is not in the ratio.

Two lengths are measured: the recorded episodes as they are (the default run's are ~14 s), and
minutes-long episodes made by concatenating each episode's recorded streams with themselves,
every copy shifted by the episode's span (``--minutes``, default 5). Both ratios are printed
against the 100x target.

Peak memory is measured per episode with ``tracemalloc`` around the whole of align's episode
function (decode, correlation, resampling, writing): it stays flat as episodes accumulate,
because align holds one episode at a time.

    MUJOCO_GL=egl python -m benchmarks.align_throughput --project PATH   # a project with data/raw_store
    MUJOCO_GL=egl python -m benchmarks.align_throughput --build          # builds the tiny run first (~1 min)

The code measured, and the align section of params.yaml it reads, are this checkout's
(``--project`` supplies data only).
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import math
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
CHECKOUT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CHECKOUT))  # measure this checkout's align, whatever project holds the data

import numpy as np  # noqa: E402


def _reference_slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> list[float]:
    """One pair of unit quaternions (wxyz), shortest arc, in plain Python."""
    n0, n1 = math.sqrt(sum(x * x for x in q0)), math.sqrt(sum(x * x for x in q1))
    a, b = [x / n0 for x in q0], [x / n1 for x in q1]
    dot = sum(x * y for x, y in zip(a, b))
    if dot < 0:
        b, dot = [-x for x in b], -dot
    theta = math.acos(min(dot, 1.0))
    if theta < 1e-6:
        ka, kb = 1 - w, w
    else:
        ka, kb = math.sin((1 - w) * theta) / math.sin(theta), math.sin(w * theta) / math.sin(theta)
    out = [ka * x + kb * y for x, y in zip(a, b)]
    norm = math.sqrt(sum(x * x for x in out))
    return [x / norm for x in out]


def reference_resample(times: list[float], values: np.ndarray, frame_times: list[float], method: str,
                       tolerance_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Seed 001 section 5.2 as its recorder does it: for every camera frame, a binary search for the
    neighbouring samples of one quantity, then ``value0 + ratio * (value1 - value0)`` (or a slerp
    for a rotation, a hold for a command, the latest frame for a camera)."""
    out = np.full((len(frame_times), values.shape[1]), np.nan)
    age = np.full(len(frame_times), np.nan)
    for q, t in enumerate(frame_times):
        if method in ("linear", "slerp"):
            if t < times[0] or t > times[-1]:
                continue
            j = bisect.bisect_left(times, t)
            if times[j] == t:
                out[q], age[q] = values[j], 0.0
                continue
            t0, t1 = times[j - 1], times[j]
            ratio = (t - t0) / (t1 - t0)
            if method == "slerp":
                out[q] = _reference_slerp(values[j - 1], values[j], ratio)
            else:
                out[q] = values[j - 1] + ratio * (values[j] - values[j - 1])
            age[q] = t - t0
        else:  # hold (commands) or frame (latest frame exposed no later than t + tolerance)
            reach = t + tolerance_s if method == "frame" else t
            i = bisect.bisect_right(times, reach) - 1
            if i < 0 or (method == "frame" and t > times[-1] + tolerance_s):
                continue
            out[q], age[q] = values[i], t - times[i]
    return out, age


@dataclasses.dataclass
class Job:
    """One stream as both sides see it: align's prepared stream, and the reference's per-quantity lists."""

    stream: object                      # stages.align.PreparedStream
    method: str                         # align's: frame_hold | hold | linear
    quantities: list[tuple[str, str, np.ndarray, float]]  # (column, reference method, (N, width), tolerance)


def episode_streams(store, uuid, cfg):
    """Align's own prepared streams (clock corrections applied) and the master frame times."""
    from demogate.io import column_array
    from stages.align import _method, prepare_stream, synchronise_clocks

    record = store.record(uuid)
    entry = store.entry(uuid)
    streams = {s.name: prepare_stream(record, s, store.path(uuid, s.file), cfg,
                                      cfg.streams[s.name].detect_frozen if s.name in cfg.streams else False)
               for s in record.streams if s.file in entry.files}
    synchronise_clocks(streams, record, store, uuid, cfg.clock_sync)
    jobs = []
    for name, s in streams.items():
        if name == cfg.master:
            continue
        method = _method(name, cfg)
        if method == "frame_hold":
            index = column_array(s.table, "frame_index").reshape(-1, 1).astype(np.float64)
            jobs.append(Job(s, method, [("frame_index", "frame", index, 0.5 * s.period_s)]))
            continue
        # Every float column align resamples, quaternions included (slerped where align slerps them).
        quantities = [(f, "hold" if method == "hold" else ("slerp" if f.endswith("quat") else "linear"),
                       s.float_values[:, s.float_slices[f]], 0.0) for f, _ in s.float_fields]
        jobs.append(Job(s, method, quantities))
    for j in jobs:  # prepared outside the timing, like the reference's lists: align_episode does this once
        j.stream.t_corrected, j.stream.kernel_values
    return streams[cfg.master].t_corrected, jobs


def lengthen(t_master: np.ndarray, jobs: list[Job], minutes: float) -> tuple[np.ndarray, list[Job], int]:
    """A minutes-long episode from a recorded one: its streams repeated back to back, each copy
    shifted by the span of the recording plus one master period (so no two copies overlap)."""
    starts = [t_master[0]] + [j.stream.t_corrected[0] for j in jobs]
    ends = [t_master[-1]] + [j.stream.t_corrected[-1] for j in jobs]
    shift = max(ends) - min(starts) + float(np.median(np.diff(t_master)))
    copies = max(1, math.ceil(minutes * 60.0 / shift))
    offsets = np.arange(copies) * shift

    def repeat_times(t):
        return (t[None, :] + offsets[:, None]).ravel()

    long_jobs = []
    for j in jobs:
        s = j.stream
        # Shifting t (the correction stays) moves t_corrected by the same amount.
        long = dataclasses.replace(s, t=repeat_times(s.t), seq=np.tile(s.seq, copies),
                                   u_steps=np.tile(s.u_steps, copies), frozen=np.tile(s.frozen, copies))
        if j.method == "frame_hold":  # the cached column blocks, repeated like the stamps
            long.__dict__["frame_index"] = np.tile(s.frame_index, copies)
        else:
            long.__dict__["float_values"] = np.tile(s.float_values, (copies, 1))
        long.t_corrected  # prepared before the timing, like the short episodes' stamps
        long_jobs.append(Job(long, j.method, [(f, m, np.tile(v, (copies, 1)), tol) for f, m, v, tol in j.quantities]))
    return repeat_times(t_master), long_jobs, copies


def align_side(jobs: list[Job], t_master: np.ndarray):
    """What align_episode runs: every stream of the episode resampled in one call, every column of each
    (in a block per stream, with the columns computed apart: camera frames, slerped rotations)."""
    from stages.align import resample_episode

    return resample_episode([j.stream for j in jobs], t_master)


def named_side(jobs: list[Job], t_master: np.ndarray):
    """``align_side`` plus what align_episode then hands its writer: every field cut into its named
    column (a view of its stream's block), beside the streams' ages ((S, Q), a row per stream)."""
    from stages.align import stream_columns

    resampled, computed = align_side(jobs, t_master)
    columns = [stream_columns(j.stream, resampled.block(k), computed[k]) for k, j in enumerate(jobs)]
    return columns, resampled.times[:, 1]


def reference_side(jobs: list[Job], frame_times: list[float], times: list[list[float]]):
    """The per-frame loop, quantity by quantity, on Python lists prepared outside the timing."""
    return [[reference_resample(ts, v, frame_times, m, tol) for _, m, v, tol in j.quantities]
            for j, ts in zip(jobs, times)]


def compare(uuid: str, jobs: list[Job], ref, vec) -> float:
    """Largest |reference - align| over every value and age; raises where they disagree on presence."""
    from stages.align import stream_columns

    worst = 0.0
    resampled, computed = vec
    for k, (j, ref_job) in enumerate(zip(jobs, ref)):
        values, lookup = stream_columns(j.stream, resampled.block(k), computed[k]), resampled.stream(k)
        va = lookup.age
        for (field, *_), (rv, ra) in zip(j.quantities, ref_job):
            vv = values[field].reshape(len(va), -1).astype(np.float64)
            if field == "frame_index":  # align marks a frame outside the stream -1, the reference NaN
                vv[lookup.pad] = np.nan
            where = f"{uuid} {j.stream.spec.name}.{field}"
            if not (np.array_equal(np.isnan(rv), np.isnan(vv)) and np.array_equal(np.isnan(ra), np.isnan(va))):
                raise AssertionError(f"{where}: reference and align disagree on which frames have a value")
            if not np.array_equal(np.isinf(rv), np.isinf(vv)):  # injected inf faults pass through both alike
                raise AssertionError(f"{where}: reference and align disagree on infinite values")
            finite = np.isfinite(rv)
            worst = max(worst, float(np.max(np.abs(rv[finite] - vv[finite]), initial=0.0)),
                        float(np.nanmax(np.abs(ra - va), initial=0.0)))
    return worst


def best_of(repeats: int, fn) -> tuple[float, object]:
    best, result = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def measure_throughput(store, cfg, repeats: int, minutes: float | None) -> dict:
    """Both sides on every episode, best of ``repeats`` each (the host is shared: the minimum is the
    least disturbed run of each). ``minutes``: the lengthened episodes instead of the recorded ones."""
    frames, ref_s, vec_s, named_s, worst, lookups, copies = 0, 0.0, 0.0, 0.0, 0.0, 0, 1
    # Outside the timed region: align's kernels compile (or load from numba's cache) on their first call.
    t_master, jobs = episode_streams(store, store.episode_uuids[0], cfg)
    started = time.perf_counter()
    align_side(jobs, t_master)
    warm_s = time.perf_counter() - started
    for uuid in store.episode_uuids:
        t_master, jobs = episode_streams(store, uuid, cfg)
        if minutes:
            t_master, jobs, copies = lengthen(t_master, jobs, minutes)
        frames += len(t_master)
        frame_times = t_master.tolist()
        times = [j.stream.t_corrected.tolist() for j in jobs]  # like ROS message queues: ready before the loop
        lookups += len(t_master) * sum(len(j.quantities) for j in jobs)
        seconds, ref = best_of(3, lambda: reference_side(jobs, frame_times, times))
        ref_s += seconds
        seconds, vec = best_of(repeats, lambda: align_side(jobs, t_master))
        vec_s += seconds
        named_s += best_of(repeats, lambda: named_side(jobs, t_master))[0]
        worst = max(worst, compare(uuid, jobs, ref, vec))
    duration = frames / (1.0 / float(np.median(np.diff(t_master)))) / len(store.episode_uuids)
    return {"episodes": len(store.episode_uuids), "frames": frames, "lookups": lookups, "copies": copies,
            "episode_s": duration, "reference_s": ref_s, "align_s": vec_s, "ratio": ref_s / vec_s,
            "named_s": named_s, "named_ratio": ref_s / named_s, "max_abs_diff": worst, "warm_s": warm_s}


def measure_long_memory(store, cfg, minutes: float) -> tuple[float, int]:
    """tracemalloc peak of resampling every stream of one lengthened episode: grows with its length."""
    t_master, jobs = episode_streams(store, store.episode_uuids[0], cfg)
    t_master, jobs, _ = lengthen(t_master, jobs, minutes)
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    align_side(jobs, t_master)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak - before, len(t_master)


def measure_memory(store, cfg, registry) -> dict:
    """tracemalloc peak of align_episode, episode by episode, and over the whole run.

    Align holds one episode at a time, so the run's peak is the largest episode's, not the sum.
    """
    from stages.align import align_episode

    links = {link.episode_uuid: link.epochs for link in registry.links}
    with tempfile.TemporaryDirectory(prefix="align-bench-") as scratch:
        out = Path(scratch)
        peaks, sizes = [], []
        align_episode(store, store.episode_uuids[0], cfg, links[store.episode_uuids[0]], out / "warm.parquet")
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        run_peak = 0
        for uuid in store.episode_uuids:
            tracemalloc.reset_peak()
            before, _ = tracemalloc.get_traced_memory()
            align_episode(store, uuid, cfg, links[uuid], out / f"{uuid}.parquet")
            _, peak = tracemalloc.get_traced_memory()
            peaks.append(peak - before)
            run_peak = max(run_peak, peak - base)
            entry = store.entry(uuid)
            sizes.append(sum(store.path(uuid, name).stat().st_size for name in entry.files))
        tracemalloc.stop()
    return {"peaks": peaks, "run_peak": run_peak, "raw_bytes": sizes,
            "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}


def build_tiny() -> Path:
    from tests.helpers import copy_project, compose_params, run_stage

    project = copy_project(Path(tempfile.mkdtemp(prefix="align-bench-project-")) / "project")
    compose_params(project, ["experiment=tiny"])
    for stage in ("capture_sim", "ingest", "calibrate"):
        print(f"building the tiny run: {stage}", flush=True)
        run_stage(project, stage)
    return project


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--project", type=Path, default=Path("."), help="directory holding data/raw_store")
    parser.add_argument("--build", action="store_true", help="build the tiny run in a temp dir and use it")
    parser.add_argument("--repeats", type=int, default=20, help="repetitions of the (fast) align pass at "
                                                               "both lengths; the reference loop runs 3 times; "
                                                               "the best of each counts")
    parser.add_argument("--minutes", type=float, default=5.0, help="length of the lengthened episodes")
    args = parser.parse_args()
    project = build_tiny() if args.build else args.project.resolve()
    if not (project / "data/raw_store/manifest.json").is_file():
        sys.exit(f"{project}: no data/raw_store; run the pipeline up to calibrate, or pass --build")
    os.chdir(project)
    import demogate
    from demogate.io import read_model
    from demogate.rawstore import RawStore
    from demogate.stage import load_params
    from schemas.calibration import CalibrationRegistry
    from stages.align import AlignParams

    # The align section comes with the code it configures (this checkout's params.yaml), not with the data.
    print(f"code and align params: {Path(demogate.__file__).parent.parent}; data: {project}")
    cfg = load_params(AlignParams, CHECKOUT / "params.yaml").align
    store = RawStore(project / "data/raw_store")
    registry = read_model(project / "data/calibration/registry.json", CalibrationRegistry)
    results = {"recorded": measure_throughput(store, cfg, args.repeats, None),
               # As many align runs on the long episodes: one takes milliseconds, and the first few after
               # the reference loop run on the caches and heap that loop left (up to 3x slower).
               "long": measure_throughput(store, cfg, args.repeats, args.minutes)}
    for label, r in results.items():
        what = ("recorded episodes as they are" if label == "recorded" else
                f"recorded streams concatenated {r['copies']}x with shifted times")
        print(f"align throughput, {what} ({r['episodes']} episodes of ~{r['episode_s']:.0f} s, {r['frames']} "
              f"master frames, {r['lookups']} quantity-frame lookups): reference loop "
              f"{r['frames'] / r['reference_s']:.0f} frames/s, align {r['frames'] / r['align_s']:.0f} frames/s "
              f"-> ratio {r['ratio']:.0f}x; with every field cut into its named column as align_episode hands "
              f"them to its writer, {r['named_ratio']:.0f}x")
        print(f"  agreement: max |reference - align| = {r['max_abs_diff']:.3g} over every value and age; "
              f"align's first call (kernels compiled or loaded from cache, {r['warm_s']:.2f} s) ran before "
              "the timed region")
    recorded, long = results["recorded"], results["long"]

    def verdict(r):
        return f"{r['ratio']:.0f}x ({'met' if r['ratio'] >= 100 else 'NOT met'})"

    print(f"target >= 100x: on the recorded ~{recorded['episode_s']:.0f} s episodes {verdict(recorded)}, on "
          f"~{long['episode_s'] / 60:.0f}-minute episodes {verdict(long)}")
    m = measure_memory(store, cfg, registry)
    mib = 1 / 2 ** 20
    print("peak traced memory per episode (align_episode, MiB): "
          + ", ".join(f"{p * mib:.1f}" for p in m["peaks"])
          + "  | raw bytes per episode (MiB): " + ", ".join(f"{s * mib:.1f}" for s in m["raw_bytes"]))
    print(f"whole run ({len(m['peaks'])} episodes): peak {m['run_peak'] * mib:.1f} MiB = the largest episode's "
          f"{max(m['peaks']) * mib:.1f} MiB, not the sum {sum(m['peaks']) * mib:.1f} MiB; "
          f"process max RSS {m['maxrss_kb'] / 1024:.0f} MiB")
    peak, frames = measure_long_memory(store, cfg, args.minutes)
    print(f"resampling one lengthened episode ({frames} master frames): peak traced {peak * mib:.1f} MiB")


if __name__ == "__main__":
    main()
