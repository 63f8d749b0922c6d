"""Resampling streams onto a master timeline: values, ages and masks.

Every function takes source event times (already on the episode timeline, sorted) and
query times and returns, per query, the value, the signed age ``dt = t - t_event``
of the sample it rests on, and which query times lie outside the source span
(``pad``). Nothing here invents values outside that span. Each stream is one compiled
pass over all query times (``demogate.timeline_kernels``): the rows of ``searchsorted``,
each found from the previous query's, and the values held or interpolated in the same loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demogate import timeline_kernels as kernels


@dataclass
class Resampled:
    values: np.ndarray       # (Q, k); NaN where pad
    age: np.ndarray          # (Q,) seconds; NaN where pad
    pad: np.ndarray          # (Q,) query outside the source span
    interpolated: np.ndarray  # (Q,) value synthesised between two samples
    index: np.ndarray        # (Q,) source row the value rests on (-1 where pad)
    neighbour: np.ndarray | None = None  # (Q,) the other source row an interpolated value uses
    lookup: "HeldRows | Bracket | None" = None  # the search it rests on, reusable by a stream with the same stamps


def _stamps(t: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(t, dtype=np.float64)


def _as_2d(values: np.ndarray) -> np.ndarray:
    values = np.ascontiguousarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


@dataclass
class HeldRows:
    """Where a zero-order hold finds each query in one stream's stamps (``searchsorted`` side="right",
    minus one): reusable by every stream with the same stamps."""

    index: np.ndarray        # (Q,) the latest sample at or before t (-1 where pad)
    pad: np.ndarray
    age: np.ndarray          # NaN where pad


def resample_hold(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray,
                  rows: HeldRows | None = None) -> Resampled:
    """Zero-order hold: the latest sample at or before t (commands stay in force until replaced).

    ``rows``: the ``lookup`` of a stream with the same stamps resampled before; without it the
    lookup (this result's ``lookup``) and the values come from one pass.
    """
    values = _as_2d(values)
    if rows is None:
        index, age, out = kernels.hold(_stamps(t_src), values, _stamps(t_query))
        rows = HeldRows(index, index < 0, age)
    else:
        out = kernels.gather_held(values, rows.index)
    return Resampled(out, rows.age, rows.pad, np.zeros(len(t_query), bool), rows.index, rows.index, rows)


@dataclass
class Bracket:
    """The two samples around every query: the right one is the first at or after t (``searchsorted``
    side="left"), the left one the sample before it, both kept inside the stream (right in rows
    1 .. n - 1). Reusable by every stream with the same stamps."""

    left: np.ndarray
    right: np.ndarray
    w: np.ndarray            # weight of the right sample
    pad: np.ndarray
    exact_left: np.ndarray   # within 1 ns of a sample: that sample as it is, not interpolated
    exact_right: np.ndarray
    age: np.ndarray          # t - t_event of the sample the value rests on (NaN where pad)
    index: np.ndarray        # that sample's row (-1 where pad)
    neighbour: np.ndarray    # the other row an interpolated value uses
    interpolated: np.ndarray


def _single_sample(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Nothing to interpolate between: only an exact hit has a value."""
    n = len(t_src)
    hit = np.abs(t_query - t_src[0]) <= kernels.EXACT_S if n else np.zeros(len(t_query), bool)
    out = np.where(hit[:, None], values[:1], np.nan) if n else np.full((len(t_query), values.shape[1]), np.nan)
    index = np.where(hit, 0, -1)
    return Resampled(out, np.where(hit, 0.0, np.nan), ~hit, np.zeros(len(t_query), bool), index, index)


def _linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray,
            around: Bracket | None) -> tuple[Bracket, np.ndarray]:
    """The bracket and every column interpolated on it: one pass unless ``around`` was found before."""
    if around is None:
        (left, right, index, neighbour), (w, age), (pad, exact_left, exact_right, interpolated), out = \
            kernels.linear(_stamps(t_src), values, _stamps(t_query))
        return Bracket(left, right, w, pad, exact_left, exact_right, age, index, neighbour, interpolated), out
    return around, kernels.interpolate(values, around.left, around.right, around.w, around.exact_right, around.pad)


def resample_linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Linear interpolation between the bracketing samples; age is that of the older one (conservative).

    A query within 1 ns of a sample takes that sample as it is (not interpolated).
    """
    values = _as_2d(values)
    if len(t_src) < 2:
        return _single_sample(t_src, values, t_query)
    b, out = _linear(t_src, values, t_query, None)
    return Resampled(out, b.age, b.pad, b.interpolated, b.index, b.neighbour, b)


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (wxyz), shortest arc; never Euler angles."""
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[:, None], -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin_theta = np.where(small, 1.0, np.sin(theta))
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / sin_theta)
    b = np.where(small, w, np.sin(w * theta) / sin_theta)
    out = a[:, None] * q0 + b[:, None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def resample_linear_and_slerp(t_src: np.ndarray, values: np.ndarray | None, quats: list[np.ndarray],
                              t_query: np.ndarray, around: Bracket | None = None) -> tuple[Resampled, list[np.ndarray]]:
    """Plain columns interpolated linearly and unit quaternions slerped, all on one lookup.

    ``values`` (N, k) may be None when a stream carries rotations only; the returned Resampled's
    values are then empty (Q, 0). Each quaternion array (N, 4) comes back as (Q, 4). ``around``:
    the ``lookup`` of a stream with the same stamps resampled before; without it the bracket
    (this result's ``lookup``) and the plain columns come from one pass.
    """
    plain = _as_2d(values) if values is not None else np.zeros((len(t_src), 0))
    if len(t_src) < 2:
        r = _single_sample(t_src, plain, t_query)
        return r, [_single_sample(t_src, _as_2d(q), t_query).values for q in quats]
    b, out = _linear(t_src, plain, t_query, around)
    # Rotations stay NumPy's on the kernel's bracket: its sin and arccos are not libm's to the last bit.
    rotated = []
    for q in quats:
        turned = slerp(q.take(b.left, axis=0), q.take(b.right, axis=0), np.clip(b.w, 0.0, 1.0))
        turned[b.pad] = np.nan
        rotated.append(turned)
    return Resampled(out, b.age, b.pad, b.interpolated, b.index, b.neighbour, b), rotated


def resample_slerp(t_src: np.ndarray, quats: np.ndarray, t_query: np.ndarray) -> Resampled:
    r, (out,) = resample_linear_and_slerp(t_src, None, [quats], t_query)
    return Resampled(out, r.age, r.pad, r.interpolated, r.index, r.neighbour)


def resample_nearest(t_src: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Nearest sample in time (frames cannot be interpolated); age may be negative (a later frame)."""
    right = np.clip(np.searchsorted(t_src, t_query, side="left"), 0, len(t_src) - 1)
    left = np.clip(right - 1, 0, len(t_src) - 1)
    pick = np.where(np.abs(t_query - t_src[left]) <= np.abs(t_src[right] - t_query), left, right)
    half_period = np.median(np.diff(t_src)) / 2 if len(t_src) > 1 else 0.0
    pad = (t_query < t_src[0] - half_period) | (t_query > t_src[-1] + half_period)
    age = np.where(pad, np.nan, t_query - t_src[pick])
    values = pick[:, None].astype(np.float64)
    return Resampled(values, age, pad, np.zeros(len(t_query), bool), np.where(pad, -1, pick))


def resample_frame_hold(t_src: np.ndarray, t_query: np.ndarray, tolerance_s: float) -> Resampled:
    """The latest frame exposed no later than ``t + tolerance_s``: never a frame from the future.

    With equal-rate cameras the frame of the same instant sits within a residual clock error of
    t, so a tolerance of half a frame period picks it; when that frame was lost, the previous one
    stands in (and its age says so) instead of the next one, which would leak the future into a
    policy's observation.
    """
    rows, age, pad = kernels.frame_hold(_stamps(t_src), _stamps(t_query), float(tolerance_s))
    return Resampled(rows[:, None].astype(np.float64), age, pad, np.zeros(len(t_query), bool),
                     np.where(pad, -1, rows))


def sample_masks(result: Resampled, repeated: np.ndarray, max_age_s: float, stale_age_s: float) -> dict:
    """The five masks of one resampled stream (schemas.aligned.MASK_KINDS): outside the source span (pad),
    older than the max age (missing), older than the stale age (stale), synthesised between samples
    (interpolated), and reused (``repeated``, as the caller judged it)."""
    age = np.abs(result.age)
    missing = ~result.pad & (age > max_age_s)
    stale = ~result.pad & ~missing & (age > stale_age_s)
    return {"pad": result.pad, "missing": missing, "repeated": repeated & ~result.pad,
            "interpolated": result.interpolated, "stale": stale}


def repeated_mask(index: np.ndarray) -> np.ndarray:
    """A source row reused for consecutive query rows: a held frame, not a still scene."""
    rep = np.zeros(len(index), bool)
    rep[1:] = (index[1:] == index[:-1]) & (index[1:] >= 0)
    return rep
