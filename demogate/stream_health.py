"""Dataset-health measures of one stream of one episode (seed 000 section 1.1).

A mean rate hides bursts and a long tail, so every stream reports the median inter-arrival
time, high percentiles, the largest gap, and counts of drops, duplicates and reordered
samples. All of them come from what the record itself carries (``seq``, ``t_event``,
``t_arrival``); none needs the simulator's ground truth.

Definitions:

* **drop**: a sequence number missing between two delivered samples. Drops after the last
  delivered sample leave no gap in ``seq`` and cannot be counted from it.
* **duplicate**: a further delivery of a sequence number already delivered.
* **reordered**: a sample that arrived after a sample with a higher sequence number (it was
  overtaken). A late sample nobody overtook is not reordered: nothing in the record shows it.
"""

from __future__ import annotations

import numpy as np

from schemas.aligned import StreamHealth


def runs(seq: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive [first, last] ranges of consecutive sequence numbers (sorted, unique)."""
    if len(seq) == 0:
        return []
    breaks = np.flatnonzero(np.diff(seq) > 1)
    starts = np.r_[seq[0], seq[breaks + 1]]
    ends = np.r_[seq[breaks], seq[-1]]
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def drop_ranges(seq: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive ranges of sequence numbers missing between delivered samples (seq sorted)."""
    unique = np.unique(seq)
    gaps = np.flatnonzero(np.diff(unique) > 1)
    return [(int(unique[i] + 1), int(unique[i + 1] - 1)) for i in gaps]


def duplicate_seq(seq: np.ndarray) -> np.ndarray:
    """Sequence numbers delivered more than once (each listed once per extra delivery)."""
    seq = np.asarray(seq)
    return seq[1:][seq[1:] == seq[:-1]]


def reordered_seq(seq: np.ndarray, t_arrival: np.ndarray) -> np.ndarray:
    """Samples overtaken by a later-numbered one: arrival after the earliest later arrival.

    Repeated deliveries of one number count once, at their first arrival.
    """
    unique, start = np.unique(seq, return_index=True)
    first_arrival = np.minimum.reduceat(t_arrival, start) if len(seq) else t_arrival
    if len(unique) < 2:
        return unique[:0]
    later_min = np.minimum.accumulate(first_arrival[::-1])[::-1]  # earliest arrival at or after each
    overtaken = first_arrival[:-1] > later_min[1:]
    return unique[:-1][overtaken]


def _percentiles(x: np.ndarray) -> tuple[float | None, ...]:
    if x.size == 0:  # undefined, not zero: one sample has no inter-arrival time
        return (None,) * 4
    p50, p95, p99 = np.percentile(x, [50, 95, 99])
    return float(p50), float(p95), float(p99), float(x.max())


def stream_health(seq: np.ndarray, t_arrival: np.ndarray, t_event: np.ndarray, nominal_rate_hz: float,
                  stuck_seq: np.ndarray, bad_stamps: int, steps: list, latency: np.ndarray) -> StreamHealth:
    """Health of one stream. ``seq``/``t_arrival`` are every delivered row as recorded;
    ``t_event`` the trusted unique samples' corrected event times; ``stuck_seq`` the samples with
    a stuck stamp; ``latency`` arrival minus corrected event time (host clock) of the trusted ones."""
    inter_arrival = np.diff(np.sort(t_arrival))
    ia50, ia95, ia99, ia_max = _percentiles(inter_arrival)
    event_gap = float(np.diff(np.sort(t_event)).max()) if len(t_event) > 1 else None
    drops = drop_ranges(seq)
    dups = duplicate_seq(seq)
    reordered = reordered_seq(seq, t_arrival)
    finite_latency = latency[np.isfinite(latency)]
    return StreamHealth(
        nominal_rate_hz=nominal_rate_hz,
        deliveries=int(len(seq)),
        samples=int(len(np.unique(seq))),
        inter_arrival_p50_s=ia50, inter_arrival_p95_s=ia95, inter_arrival_p99_s=ia99, max_arrival_gap_s=ia_max,
        max_event_gap_s=event_gap,
        drops=int(sum(b - a + 1 for a, b in drops)), drop_ranges=[list(r) for r in drops],
        duplicates=int(len(dups)), duplicate_seq=[int(s) for s in dups],
        reorders=int(len(reordered)), reordered_seq=[int(s) for s in reordered],
        stuck_stamps=int(len(stuck_seq)), stuck_ranges=[list(r) for r in runs(np.asarray(stuck_seq))],
        bad_stamps=int(bad_stamps),
        clock_steps=list(steps),
        latency_p50_s=float(np.median(finite_latency)) if finite_latency.size else None,
        latency_p95_s=float(np.percentile(finite_latency, 95)) if finite_latency.size else None,
        arrived_before_event=int(np.sum(finite_latency < 0)),
    )


def timestamp_health(t_event: np.ndarray, nominal_rate_hz: float) -> StreamHealth:
    """Health of a stream that carries event times only (an imported source: no seq, no arrivals).

    Without sequence numbers a drop shows only as a gap in event time: a gap of ``k`` periods
    (rounded) between sorted distinct stamps counts ``k - 1`` missing samples, and ``drop_ranges``
    lists, per gap, the indices (in that sorted order) of the samples before and after it. Repeated stamps count as duplicates, stamps earlier than
    their predecessor as reorders. What needs arrival times is None, not zero.
    """
    t = np.asarray(t_event, np.float64)
    period = 1.0 / nominal_rate_hz
    step = np.diff(t)
    duplicates = np.flatnonzero(step == 0) + 1
    reordered = np.flatnonzero(step < 0) + 1
    # Gaps on the sorted distinct stamps: a reversed pair is a reorder, not a drop.
    grid = np.unique(t)
    missing = np.maximum(np.rint(np.diff(grid) / period).astype(np.int64) - 1, 0)
    gaps = np.flatnonzero(missing > 0)
    return StreamHealth(
        basis="t_event", nominal_rate_hz=nominal_rate_hz, deliveries=int(len(t)),
        samples=int(len(np.unique(t))),
        inter_arrival_p50_s=None, inter_arrival_p95_s=None, inter_arrival_p99_s=None, max_arrival_gap_s=None,
        max_event_gap_s=float(np.diff(np.sort(t)).max()) if len(t) > 1 else None,
        drops=int(missing.sum()), drop_ranges=[[int(i), int(i) + 1] for i in gaps],
        duplicates=int(len(duplicates)), duplicate_seq=[int(i) for i in duplicates],
        reorders=int(len(reordered)), reordered_seq=[int(i) for i in reordered],
        stuck_stamps=0, stuck_ranges=[], bad_stamps=0, clock_steps=[],
        latency_p50_s=None, latency_p95_s=None, arrived_before_event=0,
    )
