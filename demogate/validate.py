"""Schema validation of raw episodes: units, frames, shapes, ranges, enums, monotonic sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from demogate.errors import InputError
from demogate.io import column_array, read_model, read_table
from demogate.video import probe_video
from schemas.raw import TIME_COLUMNS, EpisodeRecord, StreamSpec
from schemas.streams import expected_streams

ARROW_KIND = {"float64": "f", "int64": "i", "bool": "b", "string": "O"}
# Which stream declares the nominal rate of each rate key of the stream dictionary.
RATE_STREAMS = {"device": "teleop.raw", "control": "action.sent", "joint_state": "joint_state",
                "gripper": "gripper_state", "force": "force", "camera": "camera.wrist"}
_UNIT_RATES = {key: 1.0 for key in RATE_STREAMS}


def _check_column(file: Path, table: pa.Table, name: str, spec) -> np.ndarray:
    values = column_array(table, name, file)
    width = values.shape[1] if values.ndim == 2 else 1
    if width != spec.width:
        raise InputError(file, f"width {width}, contract says {spec.width}", field=name)
    kind = values.dtype.kind if values.dtype != object else "O"
    if kind != ARROW_KIND[spec.dtype] and not (spec.dtype == "int64" and kind == "u"):
        raise InputError(file, f"dtype {values.dtype}, contract says {spec.dtype}", field=name)
    if spec.dtype == "float64":
        flat = values.reshape(len(values), -1)
        bad = np.isinf(flat) if spec.nan_means else ~np.isfinite(flat)
        if bad.any():
            raise InputError(file, f"non-finite value at row {int(np.argwhere(bad)[0][0])}", field=name)
        values = values[np.all(np.isfinite(flat), axis=1)] if spec.nan_means else values
    if spec.range is not None and values.size and spec.dtype in ("float64", "int64"):
        lo, hi = spec.range
        if values.min() < lo or values.max() > hi:
            raise InputError(file, f"value outside physical range [{lo}, {hi}] {spec.unit} "
                                   f"(min {values.min():.4g}, max {values.max():.4g}): unit or frame defect",
                             field=name)
    if spec.enum is not None:
        unknown = sorted(set(values.tolist()) - set(spec.enum))
        if unknown:
            raise InputError(file, f"unknown enum value(s) {unknown[:3]}", field=name)
    return values


def validate_stream(file: Path, spec: StreamSpec, expected: StreamSpec) -> int:
    """Check one stream table against the contract; return its row count."""
    if spec.model_dump() != expected.model_dump():
        for key, col in expected.columns.items():
            got = spec.columns.get(key)
            if got is None:
                raise InputError(file, "column missing from the episode's stream dictionary", field=key)
            if got != col:
                diff = [k for k in col.model_fields if getattr(got, k) != getattr(col, k)]
                raise InputError(file, f"declared {diff[0]}={getattr(got, diff[0])!r}, "
                                       f"contract says {getattr(col, diff[0])!r}", field=f"{key}.{diff[0]}")
        if spec.clock_domain != expected.clock_domain:
            raise InputError(file, f"clock domain {spec.clock_domain!r}, contract says {expected.clock_domain!r}",
                             field="clock_domain")
    table = read_table(file)
    for name in TIME_COLUMNS:
        if name not in table.column_names:
            raise InputError(file, "time column missing", field=name)
    seq = column_array(table, "seq", file)
    if len(seq) == 0:
        raise InputError(file, "stream has no samples", field="seq")
    if np.any(np.diff(seq) < 0):
        row = int(np.argmax(np.diff(seq) < 0)) + 1
        raise InputError(file, f"sequence decreases at row {row}", field="seq")
    for name in ("t_event", "t_arrival"):
        t = column_array(table, name, file)
        if not np.all(np.isfinite(t)):
            raise InputError(file, "non-finite timestamp", field=name)
    # A repeated sequence number is a duplicate delivery (kept in raw, counted by gate B) only if it
    # repeats the same event; a different event under an old number is a malformed record.
    t_event = column_array(table, "t_event", file)
    repeat = np.flatnonzero(np.diff(seq) == 0)
    if repeat.size and not np.all(t_event[repeat + 1] == t_event[repeat]):
        row = int(repeat[t_event[repeat + 1] != t_event[repeat]][0]) + 1
        raise InputError(file, f"sequence number repeated with another event time at row {row}", field="seq")
    domains = set(column_array(table, "clock_domain", file).tolist())
    if domains != {spec.clock_domain}:
        raise InputError(file, f"rows stamped in {sorted(domains)}, stream declares {spec.clock_domain!r}",
                         field="clock_domain")
    for name, col in spec.columns.items():
        _check_column(file, table, name, col)
    return len(seq)


def contract_streams(record: EpisodeRecord) -> dict[str, StreamSpec]:
    """The stream dictionary this episode must follow, at the nominal rates it declares."""
    rates = {key: record.stream(name).nominal_rate_hz for key, name in RATE_STREAMS.items()}
    return {s.name: s for s in expected_streams(record.joint_names, rates)}


def validate_episode(episode_dir: Path) -> tuple[EpisodeRecord, dict[str, int], dict[str, int]]:
    """Validate a raw episode directory; return the record, stream row counts and video frame counts."""
    record = read_model(episode_dir / "episode.json", EpisodeRecord)
    if len(record.joint_names) != record.dof:
        raise InputError(episode_dir / "episode.json", f"{len(record.joint_names)} joint names for dof {record.dof}",
                         field="joint_names")
    declared = {s.name for s in record.streams}
    contract = {s.name for s in expected_streams(record.joint_names, _UNIT_RATES)}
    if contract - declared:
        raise InputError(episode_dir / "episode.json", f"stream(s) {sorted(contract - declared)} missing",
                         field="streams")
    if declared - contract:
        raise InputError(episode_dir / "episode.json", f"undeclared stream(s) {sorted(declared - contract)}",
                         field="streams")
    expected = contract_streams(record)
    domains = {d.name for d in record.clock_domains}
    samples = {}
    for spec in record.streams:
        if spec.clock_domain not in domains:
            raise InputError(episode_dir / "episode.json", f"stream {spec.name} uses unknown clock domain "
                                                           f"{spec.clock_domain!r}", field="clock_domains")
        samples[spec.name] = validate_stream(episode_dir / spec.file, spec, expected[spec.name])
    frames = {}
    for camera in record.cameras:
        video = episode_dir / camera.video_file
        if not video.is_file():
            raise InputError(video, "video file missing", field=f"cameras.{camera.name}.video_file")
        try:
            n_frames, width, height, _fps = probe_video(video)
        except InputError as exc:
            raise InputError(video, str(exc), field=f"cameras.{camera.name}.video_file") from exc
        if (width, height) != (camera.width, camera.height):
            raise InputError(video, f"{width}x{height}, record says {camera.width}x{camera.height}",
                             field=f"cameras.{camera.name}")
        if n_frames != samples[camera.stream]:
            raise InputError(video, f"{n_frames} decoded frames, {camera.stream} has {samples[camera.stream]} rows "
                                    "(truncated video?)", field=f"cameras.{camera.name}.video_file")
        frames[camera.name] = n_frames
    return record, samples, frames
