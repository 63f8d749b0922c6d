"""Named wall-time spans a stage records into the summary it already writes.

A stage opens ``recording()`` around its work and writes ``Timings.summary()`` into its summary file;
code anywhere below it (its own or a library's) marks a span with ``span(name)``. Outside a recording,
``span`` costs one context-variable lookup and records nothing, so library code can mark spans
without knowing which stage, test or benchmark calls it. Spans of the same name add up; they measure
the calling thread's wall time, i.e. how long the stage waited for that work, not CPU time spent in
worker processes that run beside it.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from contextvars import ContextVar
from dataclasses import dataclass, field

_ACTIVE: ContextVar[Timings | None] = ContextVar("demogate_timings", default=None)


@dataclass
class Timings:
    started: float = field(default_factory=time.perf_counter)
    spans: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        """Seconds per span and the whole recording (``total_s``), rounded to milliseconds."""
        return {"total_s": round(time.perf_counter() - self.started, 3),
                **{f"{name}_s": round(seconds, 3) for name, seconds in sorted(self.spans.items())}}


@contextlib.contextmanager
def recording() -> Iterator[Timings]:
    timings = Timings()
    token = _ACTIVE.set(timings)
    try:
        yield timings
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def span(name: str) -> Iterator[None]:
    timings = _ACTIVE.get()
    if timings is None:
        yield
        return
    start = time.perf_counter()
    try:
        yield
    finally:
        timings.spans[name] = timings.spans.get(name, 0.0) + time.perf_counter() - start


def add_to_span(name: str, seconds: float) -> None:
    """Credit ``seconds`` measured some other way to span ``name`` (e.g. a caller's share of the wall time of
    work that ran in parallel elsewhere); outside a recording, nothing."""
    timings = _ACTIVE.get()
    if timings is not None:
        timings.spans[name] = timings.spans.get(name, 0.0) + seconds


def record_task_spans(map_wall_s: float, task_spans: list[dict[str, float]], names: tuple[str, ...]) -> None:
    """Credit the caller's timings with the wall time it spent waiting on ``names`` in executor tasks.

    The tasks run in other processes, possibly several at once, so their own spans do not add up to the
    stage's wall time. Each task records its whole run as span ``task``; the wall time the stage waited on
    the map is split in the proportions the tasks measured: span ``name`` gets map wall time x (``name``
    seconds of all tasks / ``task`` seconds of all tasks), and the rest is none of ``names``. Process start-up
    lies outside every task's own time, so it is shared out in the same proportions."""
    busy = sum(s.get("task", 0.0) for s in task_spans)
    for name in names:
        share = sum(s.get(name, 0.0) for s in task_spans) / busy if busy > 0 else 0.0
        add_to_span(name, map_wall_s * share)
