"""Align throughput: align's vectorised resampling vs a seed-001-style per-frame loop, same streams, one run.

The reference does what seed 001's scripts do: for every master frame and every stream, a
binary search (``bisect``) for the bracketing samples, then linear interpolation (or a hold,
or a frame pick) in Python. Align does the same lookups with one ``searchsorted`` per stream
over all frames. Both run here on the same prepared streams (probe offsets, clock-jump and
cross-correlation corrections already applied), their outputs are compared value by value,
and the ratio of their frame rates is printed. Peak memory is measured per episode with
``tracemalloc`` around the whole of align's episode function (decode, correlation, resampling,
writing): it stays flat as episodes accumulate, because align holds one episode at a time.

    MUJOCO_GL=egl python -m benchmarks.align_throughput --project PATH   # a project with data/raw_store
    MUJOCO_GL=egl python -m benchmarks.align_throughput --build          # builds the tiny run first (~1 min)
"""

from __future__ import annotations

import argparse
import bisect
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def reference_resample(times: list[float], values: np.ndarray, frame_times: list[float], method: str,
                       tolerance_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Seed 001 section 5.2 as its recorder does it: for every camera frame, a binary search for the
    neighbouring samples of one quantity, then ``value0 + ratio * (value1 - value0)``."""
    out = np.full((len(frame_times), values.shape[1]), np.nan)
    age = np.full(len(frame_times), np.nan)
    for q, t in enumerate(frame_times):
        if method == "linear":
            if t < times[0] or t > times[-1]:
                continue
            j = bisect.bisect_left(times, t)
            if times[j] == t:
                out[q], age[q] = values[j], 0.0
                continue
            t0, t1 = times[j - 1], times[j]
            ratio = (t - t0) / (t1 - t0)
            out[q] = values[j - 1] + ratio * (values[j] - values[j - 1])
            age[q] = t - t0
        else:  # hold (commands) or frame (latest frame exposed no later than t + tolerance)
            reach = t + tolerance_s if method == "frame" else t
            i = bisect.bisect_right(times, reach) - 1
            if i < 0 or (method == "frame" and t > times[-1] + tolerance_s):
                continue
            out[q], age[q] = values[i], t - times[i]
    return out, age


def vectorised_resample(t_src, values, t_query, method, tolerance_s=0.0):
    """What align runs: one searchsorted per stream for all frames and all value columns at once."""
    from demogate.timeline import resample_frame_hold, resample_hold, resample_linear

    if method == "linear":
        r = resample_linear(t_src, values, t_query)
    elif method == "hold":
        r = resample_hold(t_src, values, t_query)
    else:
        r = resample_frame_hold(t_src, t_query, tolerance_s)
        picked = values[np.maximum(r.index, 0)].astype(np.float64)
        picked[r.pad] = np.nan
        return picked, r.age
    return r.values, r.age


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
    t_master = streams[cfg.master].t_corrected
    jobs = []  # (stream, [(field, width)], t, stacked values, method, tolerance)
    for name, s in streams.items():
        if name == cfg.master:
            continue
        method = _method(name, cfg)
        if method == "frame_hold":
            index = column_array(s.table, "frame_index").reshape(-1, 1).astype(np.float64)
            jobs.append((name, [("frame_index", 1)], s.t_corrected, index, "frame", 0.5 * s.period_s))
            continue
        # Every float column but quaternions (the seed's loop has no slerp; align slerps them apart).
        fields = [(f, c.width) for f, c in s.spec.columns.items() if c.dtype == "float64" and not f.endswith("quat")]
        values = np.hstack([column_array(s.table, f).reshape(len(s.t), -1) for f, _ in fields])
        jobs.append((name, fields, s.t_corrected, values, "hold" if method == "hold" else "linear", 0.0))
    return t_master, jobs


def measure_throughput(store, cfg, repeats: int) -> dict:
    """The reference interpolates each quantity on its own, frame by frame (as the seed's recorder
    does for pose, gripper and targets); align looks each stream up once for all its columns."""
    frames, ref_s, vec_s, worst, lookups = 0, 0.0, 0.0, 0.0, 0
    for uuid in store.episode_uuids:
        t_master, jobs = episode_streams(store, uuid, cfg)
        frames += len(t_master)
        frame_times = t_master.tolist()
        per_field = []  # (job, field slice, times list) prepared outside the timing, like ROS queues
        for k, (_, fields, t, values, method, tol) in enumerate(jobs):
            start, times = 0, t.tolist()
            for _, width in fields:
                per_field.append((k, slice(start, start + width), times, values[:, start:start + width], method, tol))
                start += width
        lookups += len(t_master) * len(per_field)
        t0 = time.perf_counter()
        ref = [reference_resample(times, v, frame_times, m, tol) for _, _, times, v, m, tol in per_field]
        ref_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(repeats):
            vec = [vectorised_resample(t, v, t_master, m, tol) for _, _, t, v, m, tol in jobs]
        vec_s += (time.perf_counter() - t0) / repeats
        for (k, cols, *_), (rv, ra) in zip(per_field, ref):
            vv, va = vec[k][0][:, cols], vec[k][1]
            name = jobs[k][0]
            if not (np.array_equal(np.isnan(rv), np.isnan(vv)) and np.array_equal(np.isnan(ra), np.isnan(va))):
                raise AssertionError(f"{uuid} {name}: reference and align disagree on which frames have a value")
            if not np.array_equal(np.isinf(rv), np.isinf(vv)):  # injected inf faults pass through both alike
                raise AssertionError(f"{uuid} {name}: reference and align disagree on infinite values")
            finite = np.isfinite(rv)
            worst = max(worst, float(np.max(np.abs(rv[finite] - vv[finite]), initial=0.0)),
                        float(np.nanmax(np.abs(ra - va), initial=0.0)))
    return {"episodes": len(store.episode_uuids), "frames": frames, "lookups": lookups,
            "reference_s": ref_s, "align_s": vec_s, "ratio": ref_s / vec_s, "max_abs_diff": worst}


def measure_memory(store, cfg, registry) -> dict:
    """tracemalloc peak of align_episode, episode by episode, and over the whole run.

    Align holds one episode at a time, so the run's peak is the largest episode's, not the sum.
    """
    from stages.align import align_episode

    links = {link.episode_uuid: link.epochs for link in registry.links}
    out = Path(tempfile.mkdtemp(prefix="align-bench-"))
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
    parser.add_argument("--repeats", type=int, default=20, help="repetitions of the (fast) vectorised pass")
    args = parser.parse_args()
    project = build_tiny() if args.build else args.project.resolve()
    if not (project / "data/raw_store/manifest.json").is_file():
        sys.exit(f"{project}: no data/raw_store; run the pipeline up to calibrate, or pass --build")
    os.chdir(project)
    sys.path.insert(0, str(project))
    from demogate.io import read_model
    from demogate.rawstore import RawStore
    from demogate.stage import load_params
    from schemas.calibration import CalibrationRegistry
    from stages.align import AlignParams

    cfg = load_params(AlignParams, project / "params.yaml").align
    store = RawStore(project / "data/raw_store")
    registry = read_model(project / "data/calibration/registry.json", CalibrationRegistry)
    r = measure_throughput(store, cfg, args.repeats)
    print(f"align throughput ({r['episodes']} episodes, {r['frames']} master frames, {r['lookups']} "
          f"field-frame lookups): reference loop {r['frames'] / r['reference_s']:.0f} frames/s, align "
          f"{r['frames'] / r['align_s']:.0f} frames/s -> ratio {r['ratio']:.0f}x (target >= 100x)")
    print(f"agreement: max |reference - align| = {r['max_abs_diff']:.3g} over every value and age")
    m = measure_memory(store, cfg, registry)
    mib = 1 / 2 ** 20
    print("peak traced memory per episode (align_episode, MiB): "
          + ", ".join(f"{p * mib:.1f}" for p in m["peaks"])
          + f"  | raw bytes per episode (MiB): " + ", ".join(f"{s * mib:.1f}" for s in m["raw_bytes"]))
    print(f"whole run ({len(m['peaks'])} episodes): peak {m['run_peak'] * mib:.1f} MiB = the largest episode's "
          f"{max(m['peaks']) * mib:.1f} MiB, not the sum {sum(m['peaks']) * mib:.1f} MiB; "
          f"process max RSS {m['maxrss_kb'] / 1024:.0f} MiB")

if __name__ == "__main__":
    main()
