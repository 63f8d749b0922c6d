"""Resampling streams onto a master timeline: values, ages and masks, vectorised.

Every function takes source event times (already on the episode timeline, sorted) and
query times and returns, per query, the value, the signed age ``dt = t - t_event``
of the sample it rests on, and which query times lie outside the source span
(``pad``). Nothing here invents values outside that span. Each lookup is one
vectorised search over all query times (``last_at_or_before``: the result of
``searchsorted``, found from the previous query's row), not a Python loop per frame.
"""

from __future__ import annotations

import math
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


_row_numbers_table = [np.zeros(0)]


def _row_numbers(n: int) -> np.ndarray:
    """0.0, 1.0, ..., n - 1 as a read-only view of one table kept across calls (grown, never rebuilt
    per stream: building it would cost a third of the search it serves)."""
    table = _row_numbers_table[0]
    if len(table) < n:
        table = np.arange(1 << max(n - 1, 1).bit_length(), dtype=np.float64)
        table.flags.writeable = False
        _row_numbers_table[0] = table
    return table[:n]


# Below this many queries a guessed search (np.interp's, or from a guess) saves less than its
# few extra passes cost.
_GUESSED_SEARCH_MIN_QUERIES = 1024


def last_at_or_before(t_src: np.ndarray, t_query: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
    """Per query, the row of the latest sample at or before it (-1 before the first):
    ``np.searchsorted(t_src, t_query, side="right") - 1``, exactly.

    ``guess``: the rows another stream on the same sample grid (same rate and span, its stamps a
    little apart) found for these queries. Shifted by the difference at one query, each is
    checked against this stream's stamps, and only the queries it misses are searched. Few
    queries are searched directly: the check would cost more than it saves.
    """
    n = len(t_src)
    if guess is not None and n >= 2 and len(guess) == len(t_query) >= _GUESSED_SEARCH_MIN_QUERIES:
        # Shifted at a middle query: the first and last may lie outside either stream (pad, clipped rows).
        middle = len(t_query) // 2
        row = guess + (int(np.searchsorted(t_src, t_query[middle], side="right")) - 1 - int(guess[middle]))
        np.maximum(row, 0, out=row)
        np.minimum(row, n - 2, out=row)
        # t[row] <= t < t[row + 1] names the row uniquely; NaN on either side fails it.
        hit = t_src.take(row) <= t_query
        hit &= t_query < t_src[1:].take(row)
        if not hit.all():
            missed = np.flatnonzero(~hit)
            row[missed] = _search(t_src, t_query[missed])
        return row
    return _search(t_src, t_query)


def _search(t_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """``last_at_or_before`` from nothing.

    ``np.interp`` starts each query's search at the previous query's row, so on sorted queries
    (master frames) it looks a few rows ahead where ``searchsorted`` bisects the whole stream anew
    for every query. Interpolating the row numbers gives row + fraction, which is never below the
    row and at most rounds up to the next one; one comparison takes that back.
    """
    n = len(t_src)
    if (len(t_query) >= _GUESSED_SEARCH_MIN_QUERIES and n >= 2 and t_src.dtype == np.float64
            and t_query.dtype == np.float64 and math.isfinite(t_src[0]) and math.isfinite(t_src[-1])):
        position = np.interp(t_query, t_src, _row_numbers(n), left=0.0, right=n - 1.0)
        if position.min() >= 0.0:  # False on a NaN query, which searchsorted orders after every sample
            row = position.astype(np.intp)
            row -= t_src.take(row) > t_query
            return row
    row = np.searchsorted(t_src, t_query, side="right")
    row -= 1
    return row


def _as_2d(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


@dataclass
class HeldRows:
    """Where a zero-order hold finds each query in one stream's stamps: reusable by every stream
    with the same stamps (see ``held_rows``)."""

    index: np.ndarray        # (Q,) the latest sample at or before t (-1 where pad)
    rows: np.ndarray         # (Q,) the same, 0 where pad: safe to gather with
    pad: np.ndarray
    age: np.ndarray          # NaN where pad
    padded: bool             # pad.any()


def held_rows(t_src: np.ndarray, t_query: np.ndarray, guess: np.ndarray | None = None) -> HeldRows:
    """``guess``: as for ``last_at_or_before``."""
    idx = last_at_or_before(t_src, t_query, guess)
    pad = idx < 0  # the search never passes the end, so only the start needs a guard
    if pad.any():
        safe = np.maximum(idx, 0)
        age = t_query - t_src.take(safe)
        age[pad] = np.nan
        return HeldRows(idx, safe, pad, age, True)
    return HeldRows(idx, idx, pad, t_query - t_src.take(idx), False)  # the usual case: no copy, no masking


def resample_hold(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray,
                  rows: HeldRows | None = None) -> Resampled:
    """Zero-order hold: the latest sample at or before t (commands stay in force until replaced).

    ``rows``: ``held_rows(t_src, t_query)`` when a stream with the same stamps already found them.
    """
    values = _as_2d(values)
    if rows is None:
        rows = held_rows(t_src, t_query)
    out = values.take(rows.rows, axis=0)
    if rows.padded:  # rows by number: a boolean mask over (Q, k) costs a pass of its own
        out[np.flatnonzero(rows.pad)] = np.nan
    return Resampled(out, rows.age, rows.pad, np.zeros(len(t_query), bool), rows.index, rows.index)


@dataclass
class Bracket:
    """The two samples around every query, found by one search (see ``bracket``): reusable by
    every stream with the same stamps."""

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
    padded: bool             # pad.any()
    hits_right: bool         # exact_right.any()


def bracket(t_src: np.ndarray, t_query: np.ndarray, guess: np.ndarray | None = None) -> Bracket:
    """``guess``: as for ``last_at_or_before``."""
    n = len(t_src)
    # The right sample is the first at or after t (searchsorted side="left"), the left one the
    # sample before it, both kept inside the stream: right in rows 1 .. n - 1.
    if len(t_query) < _GUESSED_SEARCH_MIN_QUERIES:  # few queries: searchsorted costs least
        right = np.searchsorted(t_src, t_query, side="left")
        # np.clip costs several times these two on short arrays; this runs once per stream and episode.
        np.minimum(right, n - 1, out=right)
        np.maximum(right, 1, out=right)
        left = right - 1
        t_left = t_src.take(left)
    else:
        # The last sample at or before t is the left one unless t is on its stamp.
        left = last_at_or_before(t_src, t_query, guess)
        np.maximum(left, 0, out=left)
        np.minimum(left, n - 2, out=left)
        t_left = t_src.take(left)
        on_left = t_left == t_query
        if on_left.any():  # on a stamp: that sample is the right one (the first of equal stamps)
            hit = np.flatnonzero(on_left)
            first = np.searchsorted(t_src, t_query[hit], side="left")
            left[hit] = np.minimum(np.maximum(first, 1), n - 1) - 1
            t_left[hit] = t_src.take(left[hit])
        right = left + 1
    t_right = t_src.take(right)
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
    padded = bool(pad.any())
    # Inside the span the left sample is never after t nor the right one before it, so no abs():
    # the signs differ only on padded queries, which are masked below.
    exact_left = since_left <= 1e-9
    exact_right = to_right >= -1e-9
    hits_right = bool(exact_right.any())
    if not (hits_right or padded):  # the usual case: every value rests on its left sample
        return Bracket(left, right, w, pad, exact_left, exact_right, since_left, left,
                       np.where(exact_left, left, right), ~exact_left, False, False)
    interpolated = ~(exact_left | exact_right | pad)
    rest = np.where(exact_right, right, left)
    age = np.where(exact_right, to_right, since_left)  # t - t_src[rest], without a second gather
    if padded:
        age[pad] = np.nan
        rest[pad] = -1
    return Bracket(left, right, w, pad, exact_left, exact_right, age, rest,
                   np.where(interpolated, right, rest), interpolated, padded, hits_right)


def _single_sample(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Nothing to interpolate between: only an exact hit has a value."""
    n = len(t_src)
    hit = np.abs(t_query - t_src[0]) <= 1e-9 if n else np.zeros(len(t_query), bool)
    out = np.where(hit[:, None], values[:1], np.nan) if n else np.full((len(t_query), values.shape[1]), np.nan)
    index = np.where(hit, 0, -1)
    return Resampled(out, np.where(hit, 0.0, np.nan), ~hit, np.zeros(len(t_query), bool), index, index)


def _interpolate(values: np.ndarray, b: Bracket) -> np.ndarray:
    v_left = values.take(b.left, axis=0)
    # In place on the right samples: the same arithmetic as v_left + w * (v_right - v_left) with no
    # further (Q, k) temporaries, whose allocation costs as much as the arithmetic on long episodes.
    out = values.take(b.right, axis=0)
    exact = np.flatnonzero(b.exact_right) if b.hits_right else None
    hits = out[exact] if exact is not None else None  # an exact hit is the sample itself, to the bit
    out -= v_left
    out *= b.w[:, None]
    out += v_left
    if exact is not None:
        out[exact] = hits
    if b.padded:  # rows by number: a boolean mask over (Q, k) costs a pass of its own
        out[np.flatnonzero(b.pad)] = np.nan
    return out


def resample_linear(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray) -> Resampled:
    """Linear interpolation between the bracketing samples; age is that of the older one (conservative).

    A query within 1 ns of a sample takes that sample as it is (not interpolated).
    """
    values = _as_2d(values)
    if len(t_src) < 2:
        return _single_sample(t_src, values, t_query)
    b = bracket(t_src, t_query)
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
                              t_query: np.ndarray, around: Bracket | None = None) -> tuple[Resampled, list[np.ndarray]]:
    """Plain columns interpolated linearly and unit quaternions slerped, all on one lookup.

    ``values`` (N, k) may be None when a stream carries rotations only; the returned Resampled's
    values are then empty (Q, 0). Each quaternion array (N, 4) comes back as (Q, 4). ``around``:
    ``bracket(t_src, t_query)`` when a stream with the same stamps already found it.
    """
    plain = _as_2d(values) if values is not None else np.zeros((len(t_src), 0))
    if len(t_src) < 2:
        r = _single_sample(t_src, plain, t_query)
        return r, [_single_sample(t_src, _as_2d(q), t_query).values for q in quats]
    b = around if around is not None else bracket(t_src, t_query)
    rotated = []
    for q in quats:
        out = slerp(q.take(b.left, axis=0), q.take(b.right, axis=0), np.clip(b.w, 0.0, 1.0))
        if b.padded:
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
    idx = last_at_or_before(t_src, t_query + tolerance_s)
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
