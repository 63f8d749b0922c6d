"""Resampling streams onto a master timeline: values, ages and masks, vectorised.

Every function takes source event times (already on the episode timeline, sorted) and
query times and returns, per query, the value, the signed age ``dt = t - t_event``
of the sample it rests on, and which query times lie outside the source span
(``pad``). Nothing here invents values outside that span. Each lookup is one
``searchsorted`` over all query times, so an episode costs O((N + Q) log N), not a
Python loop per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Resampled:
    values: np.ndarray       # (Q, k); NaN where pad
    age: np.ndarray          # (Q,) seconds; NaN where pad
    pad: np.ndarray          # (Q,) query outside the source span
    interpolated: np.ndarray  # (Q,) value synthesised between two samples
    index: np.ndarray        # (Q,) source row the value rests on (-1 where pad)
    neighbour: np.ndarray | None = None  # (Q,) the other source row an interpolated value uses


def _as_2d(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


def resample_hold(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Zero-order hold: the latest sample at or before t (commands stay in force until replaced)."""
    values = _as_2d(values)
    idx = np.searchsorted(t_src, t_query, side="right")
    idx -= 1
    pad = idx < 0  # searchsorted never passes the end, so only the start needs a guard
    if pad.any():
        safe = np.maximum(idx, 0)
        out, age = values.take(safe, axis=0), t_query - t_src.take(safe)
        out[pad] = np.nan
        age[pad] = np.nan
    else:  # the usual case: no copy of the index, no masking
        out, age = values.take(idx, axis=0), t_query - t_src.take(idx)
    return Resampled(out, age, pad, np.zeros(len(t_query), bool), idx, idx)


@dataclass
class _Bracket:
    """The two samples around every query, found by one ``searchsorted``."""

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


def _bracket(t_src: np.ndarray, t_query: np.ndarray) -> _Bracket:
    n = len(t_src)
    right = np.searchsorted(t_src, t_query, side="left")
    # np.clip costs several times these two on short arrays; this runs once per stream and episode.
    np.minimum(right, n - 1, out=right)
    np.maximum(right, 1, out=right)
    left = right - 1
    t_left, t_right = t_src.take(left), t_src.take(right)
    since_left = t_query - t_left
    to_right = t_query - t_right
    span = t_right - t_left
    positive = span > 0
    if positive.all():  # strictly increasing stamps: no division guard needed
        w = since_left / span
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            w = since_left / span
        w[~positive] = 0.0  # coincident samples: take the left one
    pad = (t_query < t_src[0]) | (t_query > t_src[-1])
    # Inside the span the left sample is never after t nor the right one before it, so no abs():
    # the signs differ only on padded queries, which are masked below.
    exact_left = since_left <= 1e-9
    exact_right = to_right >= -1e-9
    interpolated = ~(exact_left | exact_right | pad)
    rest = np.where(exact_right, right, left)
    age = np.where(exact_right, to_right, since_left)  # t - t_src[rest], without a second gather
    if pad.any():
        age[pad] = np.nan
        rest[pad] = -1
    return _Bracket(left, right, w, pad, exact_left, exact_right, age, rest,
                    np.where(interpolated, right, rest), interpolated)


def _single_sample(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Nothing to interpolate between: only an exact hit has a value."""
    n = len(t_src)
    hit = np.abs(t_query - t_src[0]) <= 1e-9 if n else np.zeros(len(t_query), bool)
    out = np.where(hit[:, None], values[:1], np.nan) if n else np.full((len(t_query), values.shape[1]), np.nan)
    index = np.where(hit, 0, -1)
    return Resampled(out, np.where(hit, 0.0, np.nan), ~hit, np.zeros(len(t_query), bool), index, index)


def _interpolate(values: np.ndarray, b: _Bracket) -> np.ndarray:
    v_left = values.take(b.left, axis=0)
    # In place on the right samples: the same arithmetic as v_left + w * (v_right - v_left) with no
    # further (Q, k) temporaries, whose allocation costs as much as the arithmetic on long episodes.
    out = values.take(b.right, axis=0)
    exact = b.exact_right if b.exact_right.any() else None
    hits = out[exact] if exact is not None else None  # an exact hit is the sample itself, to the bit
    out -= v_left
    out *= b.w[:, None]
    out += v_left
    if exact is not None:
        out[exact] = hits
    if b.pad.any():
        out[b.pad] = np.nan
    return out


def resample_linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Linear interpolation between the bracketing samples; age is that of the older one (conservative).

    A query within 1 ns of a sample takes that sample as it is (not interpolated).
    """
    values = _as_2d(values)
    if len(t_src) < 2:
        return _single_sample(t_src, values, t_query)
    b = _bracket(t_src, t_query)
    return Resampled(_interpolate(values, b), b.age, b.pad, b.interpolated, b.index, b.neighbour)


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
                              t_query: np.ndarray) -> tuple[Resampled, list[np.ndarray]]:
    """Plain columns interpolated linearly and unit quaternions slerped, all on one lookup.

    ``values`` (N, k) may be None when a stream carries rotations only; the returned Resampled's
    values are then empty (Q, 0). Each quaternion array (N, 4) comes back as (Q, 4).
    """
    plain = _as_2d(values) if values is not None else np.zeros((len(t_src), 0))
    if len(t_src) < 2:
        r = _single_sample(t_src, plain, t_query)
        return r, [_single_sample(t_src, _as_2d(q), t_query).values for q in quats]
    b = _bracket(t_src, t_query)
    rotated = []
    for q in quats:
        out = slerp(q.take(b.left, axis=0), q.take(b.right, axis=0), np.clip(b.w, 0.0, 1.0))
        if b.pad.any():
            out[b.pad] = np.nan
        rotated.append(out)
    return Resampled(_interpolate(plain, b), b.age, b.pad, b.interpolated, b.index, b.neighbour), rotated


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
    idx = np.searchsorted(t_src, t_query + tolerance_s, side="right")
    idx -= 1
    pad = (idx < 0) | (t_query > t_src[-1] + tolerance_s)
    if pad.any():
        safe = np.maximum(idx, 0)  # searchsorted never passes the end
        age = t_query - t_src.take(safe)
        age[pad] = np.nan
        index = np.where(pad, -1, safe)
    else:
        safe = index = idx
        age = t_query - t_src.take(idx)
    values = safe[:, None].astype(np.float64)
    return Resampled(values, age, pad, np.zeros(len(t_query), bool), index)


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
