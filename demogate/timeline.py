"""Resampling streams onto a master timeline: values, ages and masks, vectorised.

Every function takes source event times (already on the episode timeline) and
query times and returns, per query, the value, the signed age ``dt = t - t_event``
of the sample it rests on, and which query times lie outside the source span
(``pad``). Nothing here invents values outside that span.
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


def _as_2d(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


def resample_hold(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Zero-order hold: the latest sample at or before t (commands stay in force until replaced)."""
    values = _as_2d(values)
    idx = np.searchsorted(t_src, t_query, side="right") - 1
    pad = idx < 0
    safe = np.clip(idx, 0, len(t_src) - 1)
    out = values[safe].copy()
    out[pad] = np.nan
    age = np.where(pad, np.nan, t_query - t_src[safe])
    return Resampled(out, age, pad, np.zeros(len(t_query), bool), np.where(pad, -1, safe))


def resample_linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Linear interpolation between the bracketing samples; age is that of the older one (conservative)."""
    values = _as_2d(values)
    right = np.searchsorted(t_src, t_query, side="left")
    pad = (t_query < t_src[0]) | (t_query > t_src[-1])
    right = np.clip(right, 1, len(t_src) - 1)
    left = right - 1
    exact_left = np.isclose(t_query, t_src[left], rtol=0, atol=1e-9)
    exact_right = np.isclose(t_query, t_src[right], rtol=0, atol=1e-9)
    span = t_src[right] - t_src[left]
    w = np.where(span > 0, (t_query - t_src[left]) / np.where(span > 0, span, 1), 0.0)
    w = np.clip(w, 0.0, 1.0)
    out = values[left] * (1 - w)[:, None] + values[right] * w[:, None]
    out[pad] = np.nan
    interpolated = ~(exact_left | exact_right) & ~pad
    rest = np.where(exact_right, right, left)
    age = np.where(pad, np.nan, t_query - t_src[rest])
    return Resampled(out, age, pad, interpolated, np.where(pad, -1, rest))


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


def resample_slerp(t_src: np.ndarray, quats: np.ndarray, t_query: np.ndarray) -> Resampled:
    base = resample_linear(t_src, quats, t_query)
    right = np.clip(np.searchsorted(t_src, t_query, side="left"), 1, len(t_src) - 1)
    left = right - 1
    span = t_src[right] - t_src[left]
    w = np.clip(np.where(span > 0, (t_query - t_src[left]) / np.where(span > 0, span, 1), 0.0), 0, 1)
    out = slerp(quats[left], quats[right], w)
    out[base.pad] = np.nan
    return Resampled(out, base.age, base.pad, base.interpolated, base.index)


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


def repeated_mask(index: np.ndarray) -> np.ndarray:
    """A source row reused for consecutive query rows: a held frame, not a still scene."""
    rep = np.zeros(len(index), bool)
    rep[1:] = (index[1:] == index[:-1]) & (index[1:] >= 0)
    return rep
