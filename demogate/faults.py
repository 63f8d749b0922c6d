"""Fault injection on the recorder's stream tables: defects whose place is known by construction.

Each function works on the column dicts the recorder builds (``seq``, ``t_event``,
``t_arrival``, ``clock_domain`` + value columns) just before they are written, and
returns new arrays plus an :class:`InjectionRecord` per fault. Windows are selected by
*true* episode time, never by stamped time, so the ground truth does not move when a
clock fault or an unmodelled offset shifts the stamps.

A fault that lands on no row is an error: an injection that silently did nothing would
let a detector test pass without the detector having seen a defect.

The only file I/O is :func:`truncate_file`; missing modalities are handled by the
recorder not writing the streams :func:`dropped_streams` names.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from schemas.faults import CAMERA_STREAMS, FILE_KINDS, STREAM_COLUMNS, VALUE_KINDS, FaultSpec, InjectionRecord


def faults_for_episode(faults: Iterable[FaultSpec], episode: int) -> list[FaultSpec]:
    """The faults of one episode of the session plan, in plan order."""
    return [f for f in faults if f.episode == episode]


def _single_episode(faults: list[FaultSpec]) -> None:
    # The per-episode functions cannot tell which episode they are in; a whole-session plan passed by
    # mistake would inject every episode's faults into this one.
    episodes = sorted({f.episode for f in faults})
    if len(episodes) > 1:
        raise ValueError(f"faults of several episodes {episodes} passed for one episode; "
                         "select them with faults_for_episode")


def _window_rows(t_true: np.ndarray, fault: FaultSpec) -> np.ndarray:
    mask = t_true >= fault.at_s
    if fault.duration_s is not None:
        mask &= t_true < fault.at_s + fault.duration_s
    return np.flatnonzero(mask)


def _index(values: np.ndarray, rows: np.ndarray, channel: int | None, fault: FaultSpec) -> tuple:
    """Row (and channel) index into a scalar (N,) or vector (N, W) column."""
    if channel is None:
        return (rows,)
    width = 1 if values.ndim == 1 else values.shape[1]
    if channel >= width:
        raise ValueError(f"{fault.label()}: channel {channel} out of range, {fault.field} has {width} component(s)")
    return (rows,) if values.ndim == 1 else (rows, channel)


def _require_float(values: np.ndarray, fault: FaultSpec) -> None:
    if values.dtype.kind != "f":
        raise ValueError(f"{fault.label()}: column {fault.field!r} is {values.dtype}, not float")


def _nan(v, rows, fault):
    _require_float(v, fault)
    v[_index(v, rows, fault.channel, fault)] = np.nan
    return rows, {}


def _inf(v, rows, fault):
    _require_float(v, fault)
    v[_index(v, rows, fault.channel, fault)] = np.inf
    return rows, {}


def _unit_error(v, rows, fault):
    _require_float(v, fault)
    idx = _index(v, rows, fault.channel, fault)
    v[idx] = v[idx] * fault.scale
    return rows, {}


def _sign_flip(v, rows, fault):
    _require_float(v, fault)
    idx = _index(v, rows, fault.channel, fault)
    v[idx] = -v[idx]
    return rows, {}


def _channel_permutation(v, rows, fault):
    _require_float(v, fault)
    width = 1 if v.ndim == 1 else v.shape[1]
    if v.ndim != 2 or width != len(fault.channels):
        raise ValueError(f"{fault.label()}: channels has {len(fault.channels)} entries but {fault.field} "
                         f"has {width} component(s)")
    v[rows] = v[rows][:, fault.channels]
    return rows, {}


def _teleport(v, rows, fault):
    # One sample only: a single-frame jump (seed 002's >50 mm spikes) that a smoothness check must catch.
    _require_float(v, fault)
    row = rows[:1]
    idx = _index(v, row, fault.channel, fault)
    before = float(v[idx][0])
    v[idx] = v[idx] + fault.offset
    return row, {"value_before": before, "value_after": float(v[idx][0])}


def _velocity_spike(v, rows, fault):
    # A step that persists through the window: one impossible velocity, then the signal carries on offset
    # (a slipped encoder count or a re-homed axis), unlike a teleport, which comes back the next sample.
    _require_float(v, fault)
    idx = _index(v, rows, fault.channel, fault)
    before = float(v[idx][0])
    v[idx] = v[idx] + fault.offset
    return rows, {"value_before": before, "value_after": float(v[idx][0])}


def _frozen(v, rows, fault):
    # A stuck sensor keeps publishing its last good value; its timestamps and seq keep advancing.
    if rows.size < 2:
        raise ValueError(f"{fault.label()}: window holds {rows.size} row, a freeze needs at least 2")
    v[rows] = v[rows[:1]]  # fancy indexing copies, so the held row is read before it is written
    return rows, {"held_row": int(rows[0])}


_VALUE_FAULTS: dict[str, Callable] = {
    "nan": _nan, "inf": _inf, "unit_error": _unit_error, "sign_flip": _sign_flip,
    "channel_permutation": _channel_permutation, "teleport": _teleport, "velocity_spike": _velocity_spike,
    "frozen": _frozen,
}
assert set(_VALUE_FAULTS) == VALUE_KINDS


def _timestamp_duplicate(columns: dict[str, np.ndarray], rows: np.ndarray, fault: FaultSpec):
    # A stuck clock: samples keep arriving (t_arrival, seq advance) but all carry the same event time.
    if rows.size < 2:
        raise ValueError(f"{fault.label()}: window holds {rows.size} row, a duplicated timestamp needs at least 2")
    t_event = columns["t_event"]
    held = float(t_event[rows[0]])
    t_event[rows] = held
    return rows, {"held_row": int(rows[0]), "t_event_held": held}


def _clock_shift(columns, rows, fault):
    # The stream's clock reads wrong from the onset on (clock_jump) or over the window (clock_offset, by
    # default the whole episode: a constant delay such as seed 002's encoder). Arrivals are unchanged:
    # the host still receives the samples when it did.
    columns["t_event"][rows] = columns["t_event"][rows] + fault.shift_s
    return rows, {"shift_s": float(fault.shift_s)}


def _reorder(columns, rows, fault):
    # Every other sample of the window is delivered after its successor, as a congested link does.
    late = rows[::2]
    if rows.size < 2:
        raise ValueError(f"{fault.label()}: window holds {rows.size} row, a reorder needs at least 2")
    period = float(np.median(np.diff(columns["t_arrival"]))) if columns["t_arrival"].size > 1 else 0.0
    columns["t_arrival"][late] = columns["t_arrival"][late] + 1.5 * period
    return late, {"late_rows": int(late.size)}


_TIMING_FAULTS: dict[str, Callable] = {
    "timestamp_duplicate": _timestamp_duplicate, "clock_offset": _clock_shift, "clock_jump": _clock_shift,
    "reorder": _reorder,
}


def apply_stream_faults(
    stream: str,
    columns: dict[str, np.ndarray],
    t_true: np.ndarray,
    faults: list[FaultSpec],
    episode_uuid: str,
) -> tuple[dict[str, np.ndarray], list[InjectionRecord]]:
    """Apply every row-level fault of ``stream`` to a copy of its columns.

    ``t_true`` is the true episode time of each row (the simulator's sample time, not the
    stamped ``t_event``). ``faults`` are one episode's faults; those of other streams and the
    file kinds are skipped. Faults apply in plan order, each to the result of the previous one.
    The input arrays are never modified.
    """
    if stream not in STREAM_COLUMNS:
        raise ValueError(f"unknown stream {stream!r}")
    _single_episode(faults)
    t_true = np.asarray(t_true, dtype=np.float64)
    n = t_true.shape[0]
    out: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        arr = np.array(values, copy=True)
        if arr.shape[:1] != (n,):
            raise ValueError(f"{stream}: column {name!r} has {arr.shape[:1]} rows, t_true has {n}")
        out[name] = arr
    records: list[InjectionRecord] = []
    for fault in faults:
        if fault.stream != stream or fault.kind in FILE_KINDS:
            continue
        if fault.kind == "frame_drop" and stream in CAMERA_STREAMS:
            continue  # camera frames are dropped before encoding (camera_fault_drops): video and table agree
        rows = _window_rows(t_true, fault)
        if rows.size == 0:
            span = f"[{t_true.min():g}, {t_true.max():g}] s" if n else "no rows"
            raise ValueError(f"{fault.label()} matches no row of {stream} (true times span {span})")
        if fault.kind == "frame_drop":
            # The samples never reach the recorder: rows go, seq keeps its gap. Later faults see the
            # table as written, so their windows are matched on the surviving rows.
            keep = np.ones(t_true.shape[0], bool)
            keep[rows] = False
            if not keep.any():
                raise ValueError(f"{fault.label()} would drop every row of {stream}; use missing_modality")
            first_seq, last_seq = int(out["seq"][rows[0]]), int(out["seq"][rows[-1]])
            changed, effect = rows, {"seq_dropped": [first_seq, last_seq]}
            record_t = t_true[rows]
            out = {name: arr[keep] for name, arr in out.items()}
            t_true = t_true[keep]
            records.append(InjectionRecord(
                episode_uuid=episode_uuid, kind=fault.kind, stream=stream, field=None,
                first_row=int(changed[0]), last_row=int(changed[-1]),
                t_start_s=float(record_t[0]), t_end_s=float(record_t[-1]),
                params={**fault.params(), "rows": int(changed.size), **effect},
            ))
            continue
        if fault.kind in _TIMING_FAULTS:
            changed, effect = _TIMING_FAULTS[fault.kind](out, rows, fault)
        else:
            if fault.field not in out:
                raise ValueError(f"{fault.label()}: {stream} has no column {fault.field!r}")
            changed, effect = _VALUE_FAULTS[fault.kind](out[fault.field], rows, fault)
        records.append(InjectionRecord(
            episode_uuid=episode_uuid, kind=fault.kind, stream=stream, field=fault.field,
            first_row=int(changed[0]), last_row=int(changed[-1]),
            t_start_s=float(t_true[changed[0]]), t_end_s=float(t_true[changed[-1]]),
            params={**fault.params(), "rows": int(changed.size), **effect},
        ))
    return out, records


def camera_fault_drops(faults: list[FaultSpec], stream: str, t_mid: np.ndarray,
                       episode_uuid: str) -> tuple[np.ndarray, list[InjectionRecord]]:
    """Rendered frames of a camera that frame_drop faults keep from the recorder, and their records.

    Rows here are rendered-frame indices, which are the recorded ``seq`` of a camera stream.
    """
    _single_episode(faults)
    t_mid = np.asarray(t_mid, dtype=np.float64)
    dropped = np.zeros(t_mid.shape[0], bool)
    records = []
    for fault in faults:
        if fault.kind != "frame_drop" or fault.stream != stream:
            continue
        rows = _window_rows(t_mid, fault)
        if rows.size == 0:
            raise ValueError(f"{fault.label()} matches no frame of {stream}")
        dropped[rows] = True
        records.append(InjectionRecord(
            episode_uuid=episode_uuid, kind=fault.kind, stream=stream, field=None,
            first_row=int(rows[0]), last_row=int(rows[-1]), t_start_s=float(t_mid[rows[0]]),
            t_end_s=float(t_mid[rows[-1]]),
            params={**fault.params(), "rows": int(rows.size), "seq_dropped": [int(rows[0]), int(rows[-1])]},
        ))
    if dropped.all():
        raise ValueError(f"frame_drop faults would drop every frame of {stream}; use missing_modality")
    return dropped, records


def dropped_streams(faults: list[FaultSpec]) -> set[str]:
    """Camera streams of one episode the recorder must not write at all (table and video)."""
    _single_episode(faults)
    return {f.stream for f in faults if f.kind == "missing_modality"}


def video_truncations(faults: list[FaultSpec]) -> dict[str, FaultSpec]:
    """Camera stream -> its truncated_video fault, for one episode."""
    _single_episode(faults)
    dropped = dropped_streams(faults)
    out: dict[str, FaultSpec] = {}
    for f in faults:
        if f.kind != "truncated_video":
            continue
        # Two cuts of one file, or a cut of a file never written, would leave the record lying.
        if f.stream in out:
            raise ValueError(f"{f.label()}: {f.stream} is already truncated by another fault")
        if f.stream in dropped:
            raise ValueError(f"{f.label()}: {f.stream} is also a missing_modality; nothing to truncate")
        out[f.stream] = f
    return out


def truncate_file(path: str | Path, keep_fraction: float) -> dict[str, float | int]:
    """Cut a file to ``keep_fraction`` of its bytes in place, as an interrupted copy or write would."""
    path = Path(path)
    if not 0.0 < keep_fraction < 1.0:
        raise ValueError(f"{path}: keep_fraction must be in (0, 1), got {keep_fraction}")
    size = path.stat().st_size
    keep = int(size * keep_fraction)
    if not 0 < keep < size:
        raise ValueError(f"{path}: {size} bytes cannot be cut to a fraction {keep_fraction} and still change")
    os.truncate(path, keep)
    return {"keep_fraction": float(keep_fraction), "bytes_before": int(size), "bytes_after": int(keep)}


def truncate_video(path: str | Path, fault: FaultSpec, episode_uuid: str) -> InjectionRecord:
    """Apply a truncated_video fault to the camera video just written; its record has no rows."""
    if fault.kind != "truncated_video":
        raise ValueError(f"{fault.label()} is not a truncated_video fault")
    effect = truncate_file(path, fault.keep_fraction)
    return InjectionRecord(
        episode_uuid=episode_uuid, kind=fault.kind, stream=fault.stream, field=None,
        first_row=None, last_row=None, t_start_s=None, t_end_s=None,
        params={**fault.params(), **effect, "file": Path(path).name},
    )


def missing_modality_records(faults: list[FaultSpec], episode_uuid: str) -> list[InjectionRecord]:
    """Records of the camera streams dropped_streams told the recorder not to write."""
    _single_episode(faults)
    return [
        InjectionRecord(episode_uuid=episode_uuid, kind=f.kind, stream=f.stream, field=None,
                        first_row=None, last_row=None, t_start_s=None, t_end_s=None, params=f.params())
        for f in faults if f.kind == "missing_modality"
    ]
