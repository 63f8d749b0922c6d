"""Resampling streams onto a master timeline: values, ages and masks.

Every function takes source event times (already on the episode timeline, sorted) and
query times and returns, per query, the value, the signed age ``dt = t - t_event``
of the sample it rests on, and which query times lie outside the source span
(``pad``). Nothing here invents values outside that span. An episode's streams are one
compiled call (``demogate.timeline_kernels``), one pass per stream over all query times: the
rows of ``searchsorted``, each found from the previous query's, and the values held or
interpolated in the same loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from demogate import timeline_kernels as kernels


@dataclass(slots=True)
class Resampled:
    values: np.ndarray       # (Q, k); NaN where pad
    age: np.ndarray          # (Q,) seconds; NaN where pad
    pad: np.ndarray          # (Q,) query outside the source span
    interpolated: np.ndarray  # (Q,) value synthesised between two samples
    index: np.ndarray        # (Q,) source row the value rests on (-1 where pad)
    neighbour: np.ndarray | None = None  # (Q,) the other source row an interpolated value uses
    # Linear only: the samples around each query (the right one the first at or after t, as
    # ``searchsorted`` side="left" finds it, kept in rows 1 .. n - 1; the left one before it) and
    # the right one's weight: what a slerp of the same stream's rotations needs.
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    w: np.ndarray | None = None


def _stamps(t: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(t, dtype=np.float64)


def _as_2d(values: np.ndarray) -> np.ndarray:
    values = np.ascontiguousarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


class Source(NamedTuple):
    """One stream to resample: its sorted stamps on the episode timeline and how."""

    method: str                       # hold | linear | frame_hold
    t: np.ndarray
    values: np.ndarray | None = None  # (N, k) or (N,) float columns; None for frames (a row is picked)
    tolerance_s: float = 0.0          # frame_hold: how long after t a frame may have been exposed


METHOD_CODES = {"hold": kernels.HOLD, "linear": kernels.LINEAR, "frame_hold": kernels.FRAME}
NO_COLUMNS = np.empty((0, 0))  # a frame stream's float columns: none (the row shown is its index)


@dataclass(slots=True)
class ResampledStreams:
    """Every stream of an episode at the same Q query times, as the one compiled call returns them:
    per-stream planes of (S, ., Q) arrays and one flat block of values (see
    ``kernels.resample_streams``). ``block`` and ``stream`` cut one stream's out as views."""

    rows: np.ndarray            # (S, 4, Q) left, right, index, neighbour
    times: np.ndarray           # (S, 2, Q) w, age
    flags: np.ndarray           # (S, 2, Q) pad, interpolated
    values: np.ndarray          # flat: stream s's (Q, k_s) block after stream s - 1's
    widths: tuple[int, ...]     # k_s
    starts: tuple[int, ...]     # k_0 + ... + k_(s-1): where stream s's columns start, counted per query
    bracketed: tuple[bool, ...]  # interpolated between two samples (LINEAR over two or more): its
    #                              bracket planes (left, right, neighbour, w, interpolated) are written

    def block(self, s: int) -> np.ndarray:
        """Stream ``s``'s values, (Q, k_s), NaN where pad: a view."""
        n_query, width = self.rows.shape[2], self.widths[s]
        start = self.starts[s] * n_query
        return self.values[start:start + n_query * width].reshape(n_query, width)

    def stream(self, s: int) -> Resampled:
        """Stream ``s`` on its own (views); a held stream interpolated nothing and has no bracket."""
        index = self.rows[s, 2]
        if self.bracketed[s]:
            return Resampled(self.block(s), self.times[s, 1], self.flags[s, 0], self.flags[s, 1], index,
                             self.rows[s, 3], self.rows[s, 0], self.rows[s, 1], self.times[s, 0])
        none_interpolated = np.zeros(len(index), bool)
        none_interpolated.flags.writeable = False
        return Resampled(self.block(s), self.times[s, 1], self.flags[s, 0], none_interpolated, index, index)


def resample_blocks(stamps: tuple[np.ndarray, ...], blocks: tuple[np.ndarray, ...], methods: tuple[int, ...],
                    tolerances: tuple[float, ...], t_query: np.ndarray) -> ResampledStreams:
    """``resample_streams`` on arguments already in the kernel's form, for a caller that keeps its
    streams so (align's prepared streams): C-contiguous float64 stamps (N_s,) and blocks (N_s, k_s)
    (``NO_COLUMNS`` for frames), method codes (``METHOD_CODES``) and float tolerances, as tuples.
    Converting and checking each array costs about what resampling a short stream does."""
    if not stamps:  # no stream besides the master: nothing to compile a call for
        n_query = len(t_query)
        return ResampledStreams(np.empty((0, 4, n_query), np.intp), np.empty((0, 2, n_query)),
                                np.empty((0, 2, n_query), bool), np.empty(0), (), (), ())
    rows, times, flags, out = kernels.resample_streams(stamps, blocks, methods, tolerances, t_query)
    widths, starts, start = [], [], 0
    for block in blocks:
        widths.append(block.shape[1])
        starts.append(start)
        start += block.shape[1]
    return ResampledStreams(rows, times, flags, out, tuple(widths), tuple(starts),
                            tuple(m == kernels.LINEAR and len(t) >= 2 for m, t in zip(methods, stamps)))


def resample_streams(sources: Sequence[Source], t_query: np.ndarray) -> list[Resampled]:
    """Every source at the same query times in one compiled call (``kernels.resample_streams``):

    - hold: the latest sample at or before t (commands stay in force until replaced);
    - linear: between the two samples around t, a query within 1 ns of a sample taking that sample
      as it is (not interpolated); age is that of the older one (conservative). With fewer than two
      samples only an exact hit has a value;
    - frame_hold: the latest frame exposed no later than ``t + tolerance_s``, never a frame from
      the future. With equal-rate cameras the frame of the same instant sits within a residual
      clock error of t, so a tolerance of half a frame period picks it; when that frame was lost,
      the previous one stands in (and its age says so) instead of the next one, which would leak
      the future into a policy's observation. It has no values (Q, 0): the row shown is its index.

    One call for an episode's streams, not one per stream: the conversions of arguments and
    results, not the arithmetic, are what a short episode's streams cost.
    """
    resampled = resample_blocks(tuple(_stamps(s.t) for s in sources),
                                tuple(NO_COLUMNS if s.values is None else _as_2d(s.values) for s in sources),
                                tuple(METHOD_CODES[s.method] for s in sources),
                                tuple(float(s.tolerance_s) for s in sources), _stamps(t_query))
    return [resampled.stream(k) for k in range(len(sources))]


def resample_hold(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Zero-order hold of one stream (see ``resample_streams``)."""
    return resample_streams([Source("hold", t_src, values)], t_query)[0]


def resample_linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Linear interpolation of one stream (see ``resample_streams``)."""
    return resample_streams([Source("linear", t_src, values)], t_query)[0]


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


def slerp_on(result: Resampled, quats: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) of a linearly resampled stream slerped on its bracket: (Q, 4), NaN where pad.

    Rotations stay NumPy's rather than the kernel's: its sin and arccos are not libm's to the last bit.
    """
    if len(quats) == 0:
        return np.full((len(result.pad), quats.shape[1]), np.nan)
    if result.left is None:  # fewer than two samples: only an exact hit, which takes the sample as it is
        return np.where(result.pad[:, None], np.nan, quats.take(np.maximum(result.index, 0), axis=0))
    turned = slerp(quats.take(result.left, axis=0), quats.take(result.right, axis=0), np.clip(result.w, 0.0, 1.0))
    turned[result.pad] = np.nan
    return turned


def resample_linear_and_slerp(t_src: np.ndarray, values: np.ndarray | None, quats: list[np.ndarray],
                              t_query: np.ndarray) -> tuple[Resampled, list[np.ndarray]]:
    """Plain columns interpolated linearly and unit quaternions slerped, all on one lookup.

    ``values`` (N, k) may be None when a stream carries rotations only; the returned Resampled's
    values are then empty (Q, 0). Each quaternion array (N, 4) comes back as (Q, 4).
    """
    plain = _as_2d(values) if values is not None else np.zeros((len(t_src), 0))
    r = resample_linear(t_src, plain, t_query)
    return r, [slerp_on(r, _as_2d(q)) for q in quats]


def resample_slerp(t_src: np.ndarray, quats: np.ndarray, t_query: np.ndarray) -> Resampled:
    r, (out,) = resample_linear_and_slerp(t_src, None, [quats], t_query)
    return Resampled(out, r.age, r.pad, r.interpolated, r.index, r.neighbour, r.left, r.right, r.w)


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
    """The latest frame exposed no later than ``t + tolerance_s`` (see ``resample_streams``)."""
    return resample_streams([Source("frame_hold", t_src, None, float(tolerance_s))], t_query)[0]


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
