"""Compiled resampling behind ``demogate.timeline``: every stream of an episode in one call, one loop over the query times per stream.

Each query's search starts from the previous query's row (galloping, then bisecting), so sorted
queries such as master frames cost a step or two each, and unsorted ones stay exact. Rows are
those of ``np.searchsorted`` on the same arrays, NaN included: a NaN sorts after every number,
as in NumPy's sort order.

Fastmath stays off: every float result must equal, to the bit, the arithmetic written here in
this order (IEEE operations, no fused multiply-add, no reassociation), which is the arithmetic the
vectorised NumPy resampling did before these kernels replaced it. The first call of a process
compiles (a few seconds) or loads the compiled code from numba's cache (well under a second).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# A query within this of a sample takes that sample as it is, not a value between two.
EXACT_S = 1e-9
# Rows a search walks from its predicted row before it gallops instead (``_next``).
PREDICTED_WALK = 4


def _jit(**options):
    """``njit`` without fastmath, cached on disk where numba finds a writable place for its cache
    (beside this module, ``NUMBA_CACHE_DIR``, the user's cache directory); a read-only checkout
    with none of them compiles in memory, once per process, instead of failing to import."""
    def decorate(function):
        try:
            return njit(cache=True, fastmath=False, **options)(function)
        except RuntimeError as why:
            if "no locator available" not in str(why):
                raise
            return njit(cache=False, fastmath=False, **options)(function)
    return decorate


_compiled = _jit(nogil=True)
# Per-query helpers are inlined into the stream loops; each stream loop is a function of its own
# (a call per stream, not per query): inlined into one kernel with both loops, the two loops ran
# about a fifth slower.
_inlined = _jit(inline="always")


@_inlined
def _before(a, b):
    """``a`` sorts before ``b`` in NumPy's order (a NaN after every number)."""
    return a < b or (b != b and a == a)


@_inlined
def _past(t, row, q, after):
    """Row ``row`` is past ``q``: ``q`` sorts before ``t[row]`` (``after``, searchsorted side="right"),
    or ``t[row]`` does not sort before ``q`` (side="left"). False then True along sorted stamps."""
    return _before(q, t[row]) if after else not _before(t[row], q)


@_inlined
def _first(t, q, hint, after):
    """The first row past ``q`` (see ``_past``), ``len(t)`` if none: galloping from ``hint`` (the
    previous query's answer) until the answer is bracketed, then bisecting."""
    n = len(t)
    lo, hi = 0, n
    h = min(max(hint, 0), n)
    if h < n and not _past(t, h, q, after):
        lo, step = h + 1, 1
        while h + step < n:
            probe = h + step
            if _past(t, probe, q, after):
                hi = probe
                break
            lo, step = probe + 1, 2 * step
    else:
        hi, step = h, 1
        while h - step >= 0:
            probe = h - step
            if not _past(t, probe, q, after):
                lo = probe + 1
                break
            hi, step = probe, 2 * step
    while lo < hi:
        mid = (lo + hi) >> 1
        if _past(t, mid, q, after):
            hi = mid
        else:
            lo = mid + 1
    return lo


# How a stream is resampled (``resample_streams``'s ``methods``).
HOLD = 0    # the latest sample at or before t (commands stay in force until replaced)
LINEAR = 1  # between the two samples around t
FRAME = 2   # the latest frame exposed no later than t + the stream's tolerance


@_inlined
def _next(t, q, previous, advance, after):
    """The first row past ``q`` (see ``_past``), where the previous query's answer was ``previous``
    and the answer before that ``advance`` rows earlier. Streams arrive at a steady rate, so sorted
    queries such as master frames advance by about the same number of rows each time: the search
    starts at the predicted row and walks a few rows back or forth (two or three comparisons where
    galloping from the previous answer takes five or six), then gallops from where the walk stopped."""
    n = len(t)
    h = min(max(previous + advance, 0), n)
    steps = 0
    while h > 0 and steps < PREDICTED_WALK and _past(t, h - 1, q, after):
        h -= 1
        steps += 1
    if steps == 0:
        while h < n and steps < PREDICTED_WALK and not _past(t, h, q, after):
            h += 1
            steps += 1
    if steps < PREDICTED_WALK:
        return h
    return _first(t, q, h, after)


@_inlined
def _copy_row(values, row, out, at):
    for c in range(values.shape[1]):
        out[at + c] = values[row, c]


@_inlined
def _nan_row(out, at, width):
    for c in range(width):
        out[at + c] = np.nan


@_inlined
def _bracket_one(t_src, t, previous, advance):
    """Query ``t``: the first sample at or after it (kept in rows 1 .. n - 1) and the one before it,
    the right sample's weight, and where the value rests. Scalars only: arrays handed to a helper
    per query cost a reference count each. Returns (search row, left, right, w, pad, exact_left,
    exact_right, age, index, neighbour, interpolated)."""
    n = len(t_src)
    found = _next(t_src, t, previous, advance, False)
    right = min(max(found, 1), n - 1)
    left = right - 1
    since_left = t - t_src[left]
    to_right = t - t_src[right]
    span = t_src[right] - t_src[left]
    w = since_left / span if span > 0 else 0.0  # coincident samples: the left one
    outside = t < t_src[0] or t > t_src[n - 1]
    on_left = since_left <= EXACT_S
    on_right = to_right >= -EXACT_S
    between = not (on_left or on_right or outside)
    if outside:
        age, rest = np.nan, -1
    elif on_right:
        age, rest = to_right, right
    else:
        age, rest = since_left, left
    return found, left, right, w, outside, on_left, on_right, age, rest, right if between else rest, between


@_inlined
def _interpolate_one(values, out, at, lo, r, w, on_right, outside):
    """One query's interpolated row, written from ``out[at]`` on: NaN outside the span, the right
    sample itself on its stamp, else ``(v_right - v_left) * w + v_left`` per column, in that order."""
    if outside:
        _nan_row(out, at, values.shape[1])
    elif on_right:
        _copy_row(values, r, out, at)
    else:
        for c in range(values.shape[1]):
            v_left = values[lo, c]
            out[at + c] = (values[r, c] - v_left) * w + v_left


@_compiled
def _linear_stream(t_src, values, t_query, s, rows, times, flags, out, start):
    """A stream of two samples or more, interpolated: every field of the blocks."""
    found, advance = 0, 0
    for i in range(len(t_query)):
        (row, left, right, w, pad, exact_left, exact_right, age, index, neighbour,
         interpolated) = _bracket_one(t_src, t_query[i], found, advance)
        found, advance = row, row - found
        rows[s, 0, i], rows[s, 1, i], rows[s, 2, i], rows[s, 3, i] = left, right, index, neighbour
        times[s, 0, i], times[s, 1, i] = w, age
        flags[s, 0, i], flags[s, 1, i] = pad, interpolated
        _interpolate_one(values, out, start + i * values.shape[1], left, right, w, exact_right, pad)


@_compiled
def _held_stream(t_src, values, method, tolerance_s, t_query, s, rows, times, flags, out, start):
    """A stream whose value at t is one sample's (hold, frame, or linear with fewer than two
    samples): its row, age and pad (its other fields of the blocks are not written: its rows are
    all the row, its w 0, and none of its values is interpolated)."""
    n, width = len(t_src), values.shape[1]
    found, advance = 0, 0
    for i in range(len(t_query)):
        t = t_query[i]
        if method == HOLD:
            row = _next(t_src, t, found, advance, True)
            found, advance = row, row - found
            row -= 1
            pad = row < 0
        elif method == FRAME:
            row = _next(t_src, t + tolerance_s, found, advance, True)
            found, advance = row, row - found
            row -= 1
            pad = row < 0 or t > t_src[n - 1] + tolerance_s
        else:  # linear over one sample or none: nothing to interpolate between, only an exact hit
            row = 0 if n == 1 and abs(t - t_src[0]) <= EXACT_S else -1
            pad = row < 0
        rows[s, 2, i] = -1 if pad else row
        flags[s, 0, i] = pad
        if pad:
            times[s, 1, i] = np.nan
            _nan_row(out, start + i * width, width)
        else:
            times[s, 1, i] = t - t_src[row]
            _copy_row(values, row, out, start + i * width)


@_compiled
def resample_streams(stamps, values, methods, tolerances, t_query):
    """Every stream of an episode at the same query times, in one call (one conversion of the
    arguments and results, not one per stream).

    ``stamps``: a tuple of the streams' sorted stamps; ``values``: a tuple of their float columns,
    (N_s, k_s) each ((0, 0) where there are none, as for frames); ``methods``: HOLD, LINEAR or FRAME
    per stream; ``tolerances``: seconds, used by FRAME (both tuples: cheaper to pass than arrays).
    Returns

    - rows (S, 4, Q): left, right, index, neighbour. Index is the row the value rests on (-1 where
      pad); a LINEAR bracket's left and right stay inside the stream, and neighbour is the other
      row an interpolated value uses. A held stream (HOLD, FRAME, LINEAR over fewer than two
      samples) writes only its index;
    - times (S, 2, Q): w (the right sample's weight; LINEAR only) and age (NaN where pad);
    - flags (S, 2, Q): pad and interpolated (LINEAR only: a held stream interpolates nothing);
    - the values, flat: stream s's (Q, k_s) block, row by row, after the previous stream's (each
      stream's block contiguous, so each pass writes its own memory, not a stripe of a wide block
      that every stream's pass walks again), NaN where pad.
    """
    n_streams, n_query = len(stamps), len(t_query)
    width = 0
    for s in range(n_streams):
        width += values[s].shape[1]
    rows = np.empty((n_streams, 4, n_query), np.intp)
    times = np.empty((n_streams, 2, n_query))
    flags = np.empty((n_streams, 2, n_query), np.bool_)
    out = np.empty(n_query * width)
    start = 0
    for s in range(n_streams):
        if methods[s] == LINEAR and len(stamps[s]) >= 2:
            _linear_stream(stamps[s], values[s], t_query, s, rows, times, flags, out, start)
        else:
            _held_stream(stamps[s], values[s], methods[s], tolerances[s], t_query, s, rows, times, flags, out, start)
        start += n_query * values[s].shape[1]
    return rows, times, flags, out
