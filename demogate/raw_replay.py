"""Offline replay of raw streams at their native rate: the defects resampling would blur.

Aligned episodes sit on the camera timeline (20 Hz by default); a single-sample spike on a
100 Hz joint stream can fall between two camera frames and vanish in interpolation. These
checks read each stream as recorded (first deliveries, in sequence order) and use the
sequence number with the nominal rate for time, so a clock fault cannot hide a velocity
defect or fake one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demogate.io import column_array, read_table

# Measured streams whose float values carry sensor noise: an exact repeat over many samples is a
# stuck sensor or a stuck driver, not a still robot.
MEASURED_STREAMS = ("joint_state", "gripper_state", "force")


@dataclass(frozen=True)
class StreamFinding:
    code: str
    stream: str
    field: str
    first_row: int
    rows: int
    detail: str


def first_deliveries(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Columns in sequence order with repeated deliveries of one seq dropped."""
    order = np.argsort(columns["seq"], kind="stable")
    seq = columns["seq"][order]
    first = np.ones(len(seq), bool)
    first[1:] = seq[1:] != seq[:-1]
    return {k: v[order][first] for k, v in columns.items()}


def load_stream(path, spec, extra: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """seq, the event stamp, every float column and the ``extra`` columns of one stored stream, as first
    deliveries."""
    table = read_table(path)
    names = ["seq", "t_event", *[c for c, col in spec.columns.items() if col.dtype == "float64"], *extra]
    return first_deliveries({n: column_array(table, n, path) for n in names})


def non_finite(stream: str, columns: dict[str, np.ndarray], spec) -> list[StreamFinding]:
    out = []
    for field, col in spec.columns.items():
        if col.dtype != "float64" or col.nan_means is not None:
            continue  # a column that declares what NaN means (t_ack: never acknowledged) may hold it
        values = columns[field]
        bad = ~np.isfinite(values) if values.ndim == 1 else ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            rows = np.flatnonzero(bad)
            kinds = "NaN" if np.isnan(values[bad]).any() else "Inf"
            out.append(StreamFinding("non_finite", stream, field, int(rows[0]), int(rows.size),
                                     f"{stream}.{field}: {rows.size} samples with {kinds} from row {rows[0]}"))
    return out


def longest_repeat(values: np.ndarray) -> tuple[int, int]:
    """(first row, length) of the longest run of rows identical to their predecessor in every channel."""
    v = values.reshape(len(values), -1)
    same = np.all(v[1:] == v[:-1], axis=1)
    best, best_start, run, start = 0, 0, 0, 0
    for i, s in enumerate(same):
        if s:
            if run == 0:
                start = i
            run += 1
            if run > best:
                best, best_start = run, start
        else:
            run = 0
    return best_start, best + 1 if best else 0


def frozen(stream: str, columns: dict[str, np.ndarray], spec, min_samples: int) -> list[StreamFinding]:
    if stream not in MEASURED_STREAMS:
        return []
    out = []
    for field, col in spec.columns.items():
        if col.dtype != "float64":
            continue
        start, length = longest_repeat(columns[field])
        if length >= min_samples:
            out.append(StreamFinding("frozen_stream", stream, field, start, length,
                                     f"{stream}.{field}: {length} identical samples from row {start} "
                                     f"({length / spec.nominal_rate_hz:.2f} s)"))
    return out


def joint_motion(columns: dict[str, np.ndarray], rate_hz: float, fk, max_speed_rad_s: float,
                 teleport_m: float) -> list[StreamFinding]:
    """Joint speed and one-sample TCP jumps at the native rate, with time from seq (not from stamps)."""
    q, seq = columns["position"], columns["seq"]
    finite = np.all(np.isfinite(q), axis=1)
    q, seq = q[finite], seq[finite]
    if len(q) < 2:
        return []
    dt = np.diff(seq) / rate_hz
    speed = np.abs(np.diff(q, axis=0)) / dt[:, None]
    out = []
    too_fast = np.flatnonzero(speed.max(axis=1) > max_speed_rad_s)
    if too_fast.size:
        out.append(StreamFinding("impossible_velocity", "joint_state", "position", int(too_fast[0]),
                                 int(too_fast.size), f"{speed.max():.2f} rad/s at the native "
                                                     f"{rate_hz:.0f} Hz (limit {max_speed_rad_s:g})"))
    pos, _ = fk.tcp_pose(q)
    jump = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    single = np.flatnonzero((jump > teleport_m) & (np.diff(seq) == 1))
    if single.size:
        out.append(StreamFinding("teleport", "joint_state", "position", int(single[0]), int(single.size),
                                 f"TCP moved {jump.max() * 1e3:.0f} mm in one sample (limit {teleport_m * 1e3:.0f})"))
    return out
