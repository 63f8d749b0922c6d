"""align: put every stream of an episode on the camera-master timeline, with age, uncertainty and masks.

Event times are mapped from each stream's clock domain to the host clock with the
recorded offset estimate before any resampling. Observations are interpolated
(linear; rotations by slerp), commands are held (a command stays in force until
replaced), frames are picked by nearest time. Each stream keeps its own five
masks (pad, missing, repeated, interpolated, stale); nothing is merged or filled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from demogate.clocks import episode_times
from demogate.errors import InputError
from demogate.io import column_array, read_model, read_table, write_json, write_model, write_table
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, progress, run_stage
from demogate.timeline import (
    Resampled,
    repeated_mask,
    resample_hold,
    resample_linear,
    resample_nearest,
    resample_slerp,
)
from schemas.aligned import AlignedEpisode, AlignedIndex, StreamAlignment
from schemas.calibration import CalibrationRegistry
from schemas.common import StrictModel

STORE = Path("data/raw_store")
REGISTRY = Path("data/calibration/registry.json")
OUT = Path("data/aligned")
SUMMARY = Path("summaries/align.json")

# The aligned episode is cut to the span where every stream has data, so that an
# exported frame never carries a value from outside its stream (the trim is recorded).


class StreamAge(StrictModel):
    max_age_ms: float = Field(gt=0)
    stale_age_ms: float = Field(gt=0)


class AlignConfig(StrictModel):
    master: Literal["camera.wrist", "camera.scene"]
    gripper_method: Literal["hold", "linear"]
    streams: dict[str, StreamAge]


class AlignParams(StrictModel):
    align: AlignConfig


def _method(stream: str, cfg: AlignConfig) -> str:
    if stream.startswith("camera."):
        return "nearest"
    if stream.startswith("action.") or stream == "teleop.raw":
        return "hold"
    if stream == "gripper_state":
        return cfg.gripper_method
    return "linear"


def first_deliveries(table):
    """Drop repeated deliveries of one sample (same seq): a duplicate is not a new observation."""
    seq = column_array(table, "seq")
    first = np.ones(len(seq), bool)
    first[1:] = seq[1:] != seq[:-1]
    return table if first.all() else table.filter(first)


def align_episode(store: RawStore, uuid: str, cfg: AlignConfig, epochs: dict[str, str],
                  out_file: Path) -> AlignedEpisode:
    record = store.record(uuid)
    tables = {s.name: store.path(uuid, s.file) for s in record.streams}
    loaded = {name: first_deliveries(read_table(path)) for name, path in tables.items()}

    def times(name):
        spec = record.stream(name)
        return episode_times(record, column_array(loaded[name], "t_event", tables[name]), spec.clock_domain)

    master_name = cfg.master
    t_master_all = times(master_name)
    start = max(times(name)[0] for name in tables)
    end = min(times(name)[-1] for name in tables)
    keep = (t_master_all >= start) & (t_master_all <= end)
    if keep.sum() < 2:
        raise InputError(tables[master_name], "fewer than two master frames inside the span common to all streams",
                         field="t_event")
    t = t_master_all[keep]
    master_table = loaded[master_name]
    columns: dict[str, np.ndarray] = {
        "t": t,
        "t_host": t + record.t_start,
        f"{master_name}.seq": column_array(master_table, "seq")[keep],
        f"{master_name}.frame_index": column_array(master_table, "frame_index")[keep],
    }
    master_clock = record.clock(record.stream(master_name).clock_domain)
    master_exposure = float(np.median(column_array(master_table, "exposure_s")))
    alignments = [StreamAlignment(stream=master_name, method="master", max_age_s=0.0, stale_age_s=0.0,
                                  offset_s=master_clock.offset_s,
                                  offset_uncertainty_s=master_clock.offset_uncertainty_s,
                                  mask_counts={}, age_p50_s=0.0, age_max_s=0.0)]
    for spec in record.streams:
        if spec.name == master_name:
            continue
        if spec.name not in cfg.streams:
            raise InputError("params.yaml", f"no max age configured for stream {spec.name}", field="align.streams")
        ages = cfg.streams[spec.name]
        t_src = times(spec.name)
        order = np.argsort(t_src, kind="stable")  # reordered arrivals are re-sorted by event time
        t_src = t_src[order]
        clock = record.clock(spec.clock_domain)
        result: Resampled | None = None
        for field, col in spec.columns.items():
            if col.dtype not in ("float64",) and not spec.name.startswith("camera."):
                continue
            method = _method(spec.name, cfg)
            if method == "nearest":
                if field != "frame_index":
                    continue
                result = resample_nearest(t_src, t)
                idx = column_array(loaded[spec.name], field)[order]
                columns[f"{spec.name}.frame_index"] = np.where(result.pad, -1, idx[np.maximum(result.index, 0)])
                continue
            values = column_array(loaded[spec.name], field)[order]
            if method == "hold":
                result = resample_hold(t_src, values, t)
            elif field.endswith("quat"):
                result = resample_slerp(t_src, values, t)
            else:
                result = resample_linear(t_src, values, t)
            columns[f"{spec.name}.{field}"] = result.values
        if result is None:
            continue
        age = np.abs(result.age)
        missing = ~result.pad & (age > ages.max_age_ms * 1e-3)
        stale = ~result.pad & ~missing & (age > ages.stale_age_ms * 1e-3)
        masks = {
            "pad": result.pad,
            "missing": missing,
            "repeated": repeated_mask(result.index) if spec.name.startswith("camera.") else np.zeros(len(t), bool),
            "interpolated": result.interpolated,
            "stale": stale,
        }
        for kind, mask in masks.items():
            columns[f"{spec.name}.mask.{kind}"] = mask
        exposure = master_exposure / 2 + (master_exposure / 2 if spec.name.startswith("camera.") else 0.0)
        columns[f"{spec.name}.age"] = result.age
        columns[f"{spec.name}.u"] = np.full(len(t), clock.offset_uncertainty_s
                                            + master_clock.offset_uncertainty_s + exposure)
        finite = age[np.isfinite(age)]
        alignments.append(StreamAlignment(
            stream=spec.name, method=_method(spec.name, cfg), max_age_s=ages.max_age_ms * 1e-3,
            stale_age_s=ages.stale_age_ms * 1e-3, offset_s=clock.offset_s,
            offset_uncertainty_s=clock.offset_uncertainty_s,
            mask_counts={k: int(v.sum()) for k, v in masks.items()},
            age_p50_s=float(np.median(finite)) if finite.size else float("nan"),
            age_max_s=float(finite.max()) if finite.size else float("nan"),
        ))
    write_table(out_file, columns)
    entry = store.entry(uuid)
    return AlignedEpisode(
        episode_uuid=uuid, file=out_file.name, master_stream=master_name, n_frames=len(t),
        trimmed_frames=int((~keep).sum()),
        fps=record.stream(master_name).nominal_rate_hz, calibration_epochs=epochs, streams=alignments,
        raw_hashes=dict(entry.files),
    )


def align_all(store_root: Path, registry_file: Path, cfg: AlignConfig, out_dir: Path) -> AlignedIndex:
    store = RawStore(store_root)
    registry = read_model(registry_file, CalibrationRegistry)
    links = {link.episode_uuid: link.epochs for link in registry.links}
    (out_dir / "episodes").mkdir(parents=True, exist_ok=True)
    episodes = []
    for i, uuid in enumerate(store.episode_uuids):
        if uuid not in links:
            raise InputError(registry_file, f"episode {uuid} has no calibration-epoch link", field="links")
        episodes.append(align_episode(store, uuid, cfg, links[uuid], out_dir / "episodes" / f"{uuid}.parquet"))
        progress("align", i + 1, len(store.episode_uuids), uuid)
    fps = episodes[0].fps if episodes else 0.0
    index = AlignedIndex(master_stream=cfg.master, fps=fps, episodes=episodes)
    write_model(out_dir / "index.json", index)
    return index


def main() -> None:
    params = load_params(AlignParams)
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        index = align_all(STORE, REGISTRY, params.align, out)
        counts = {}
        for ep in index.episodes:
            for s in ep.streams:
                for k, v in s.mask_counts.items():
                    counts[f"{k}_frames"] = counts.get(f"{k}_frames", 0) + v
        write_json(summary, {"episodes": len(index.episodes),
                             "frames": sum(e.n_frames for e in index.episodes), **counts})


if __name__ == "__main__":
    run_stage("align", main)
