"""Compiled per-stream passes behind ``demogate.timeline``: one loop over the query times per stream.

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


@_inlined
def _copy_row(values, row, out, i):
    for c in range(values.shape[1]):
        out[i, c] = values[row, c]


@_inlined
def _nan_row(out, i):
    for c in range(out.shape[1]):
        out[i, c] = np.nan


@_compiled
def gather_held(values, index):
    """Each query's held row of ``values`` (N, k); NaN rows where the index is -1."""
    out = np.empty((len(index), values.shape[1]))
    for i in range(len(index)):
        if index[i] < 0:
            _nan_row(out, i)
        else:
            _copy_row(values, index[i], out, i)
    return out


@_compiled
def hold(t_src, values, t_query):
    """Zero-order hold: per query the latest row at or before it (``searchsorted`` side="right",
    minus one: -1 before the first), the age ``t - t_src[row]`` and the row's values, NaN there."""
    n_query = len(t_query)
    index = np.empty(n_query, np.intp)
    age = np.empty(n_query)
    out = np.empty((n_query, values.shape[1]))
    hint = 0
    for i in range(n_query):
        hint = _first(t_src, t_query[i], hint, True)
        row = hint - 1
        index[i] = row
        if row < 0:
            age[i] = np.nan
            _nan_row(out, i)
        else:
            age[i] = t_query[i] - t_src[row]
            _copy_row(values, row, out, i)
    return index, age, out


@_inlined
def _bracket_one(t_src, t, hint):
    """Query ``t``: the first sample at or after it (kept in rows 1 .. n - 1) and the one before it,
    the right sample's weight, and where the value rests. Scalars only: arrays handed to a helper
    per query cost a reference count each. Returns (search row, left, right, w, pad, exact_left,
    exact_right, age, index, neighbour, interpolated)."""
    n = len(t_src)
    found = _first(t_src, t, hint, False)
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
def _interpolate_one(values, out, i, lo, r, w, on_right, outside):
    """Row ``i`` of the interpolated block: NaN outside the span, the right sample itself on its
    stamp, else ``(v_right - v_left) * w + v_left`` per column, in that order."""
    if outside:
        _nan_row(out, i)
    elif on_right:
        _copy_row(values, r, out, i)
    else:
        for c in range(values.shape[1]):
            v_left = values[lo, c]
            out[i, c] = (values[r, c] - v_left) * w + v_left


@_compiled
def interpolate(values, left, right, w, exact_right, pad):
    """Every column of ``values`` (N, k) at a bracket found before (see ``_interpolate_one``)."""
    out = np.empty((len(left), values.shape[1]))
    for i in range(len(left)):
        _interpolate_one(values, out, i, left[i], right[i], w[i], exact_right[i], pad[i])
    return out


@_compiled
def linear(t_src, values, t_query):
    """Per query the two samples around it (``_bracket_one``) and every column interpolated there
    (``_interpolate_one``), in one pass. Returns rows (4, Q: left, right, index, neighbour), times
    (2, Q: w, age), flags (4, Q: pad, exact_left, exact_right, interpolated) and the values: three
    blocks rather than ten arrays, each of which costs a conversion back to Python."""
    n_query = len(t_query)
    rows = np.empty((4, n_query), np.intp)
    times = np.empty((2, n_query))
    flags = np.empty((4, n_query), np.bool_)
    out = np.empty((n_query, values.shape[1]))
    hint = 0
    for i in range(n_query):
        (hint, left, right, w, pad, exact_left, exact_right, age, index, neighbour,
         interpolated) = _bracket_one(t_src, t_query[i], hint)
        rows[0, i], rows[1, i], rows[2, i], rows[3, i] = left, right, index, neighbour
        times[0, i], times[1, i] = w, age
        flags[0, i], flags[1, i], flags[2, i], flags[3, i] = pad, exact_left, exact_right, interpolated
        _interpolate_one(values, out, i, left, right, w, exact_right, pad)
    return rows, times, flags, out


@_compiled
def frame_hold(t_src, t_query, tolerance_s):
    """The latest frame exposed no later than ``t + tolerance_s``: (row, 0 where pad), age (NaN
    where pad), pad (before the first frame, or more than the tolerance after the last)."""
    n, n_query = len(t_src), len(t_query)
    rows = np.empty(n_query, np.intp)
    age = np.empty(n_query)
    pad = np.empty(n_query, np.bool_)
    hint = 0
    for i in range(n_query):
        t = t_query[i]
        hint = _first(t_src, t + tolerance_s, hint, True)
        row = hint - 1
        outside = row < 0 or t > t_src[n - 1] + tolerance_s
        rows[i] = max(row, 0)
        pad[i] = outside
        age[i] = np.nan if outside else t - t_src[row]
    return rows, age, pad
