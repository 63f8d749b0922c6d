"""Promotion rule "a validator that misses one of the corrupted fixtures" (seed 000, checkpoint table, QA).

Before a gate's verdicts may admit anything, its validators must prove, on this session's own data,
that they still see the defects they exist for. A self-test takes one episode the gate found clean,
builds corrupted fixtures of it with the same injectors capture_sim uses (``demogate.faults``: one
defect class per fixture, placed at a known row), runs the gate's own per-episode function on each
(through :class:`SubstitutedStore`, a view of the real store with one table replaced in a temporary
directory; the store itself is never written) and checks that the expected reason appears. The clean
episode itself is the quiet case: it must carry none of those reasons. A miss fails a blocking check,
and the gate rejects promotion.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demogate.clocks import episode_times
from demogate.faults import apply_stream_faults
from demogate.gatekit import Findings
from demogate.io import column_array, read_table, write_table
from demogate.rawstore import RawStore
from schemas.faults import FaultSpec


@dataclass(frozen=True)
class Fixture:
    """One corrupted fixture: a fault on one stream of the clean episode, and the reason it must raise."""

    name: str
    stream: str
    expected_code: str
    fault: Callable[[float], dict]  # episode duration (s) -> FaultSpec fields, placed inside the episode


@dataclass(frozen=True)
class SelfTestResult:
    fixture: str
    expected_code: str
    fired: bool
    codes: tuple[str, ...]


class SubstitutedStore(RawStore):
    """The real raw store, except that one episode's named files are read from elsewhere."""

    def __init__(self, store: RawStore, episode_uuid: str, substitutes: dict[str, Path]):
        self.root, self.manifest, self._episodes = store.root, store.manifest, store._episodes
        self._uuid, self._substitutes = episode_uuid, dict(substitutes)

    def path(self, episode_uuid: str, name: str) -> Path:
        if episode_uuid == self._uuid and name in self._substitutes:
            return self._substitutes[name]
        return super().path(episode_uuid, name)


def corrupt_stream(store: RawStore, uuid: str, stream: str, fault: FaultSpec, dest: Path) -> Path:
    """Write ``stream``'s table of ``uuid`` with ``fault`` injected to ``dest``; the stored table is only read."""
    record = store.record(uuid)
    spec = record.stream(stream)
    source = store.path(uuid, spec.file)
    table = read_table(source)
    columns = {name: column_array(table, name, source) for name in table.column_names}
    # The episode is clean, so its stamps stand in for the true sample times the injectors select by.
    t_true = episode_times(record, columns["t_event"], spec.clock_domain)
    corrupted, _records = apply_stream_faults(stream, columns, t_true, [fault], uuid)
    write_table(dest, corrupted)
    return dest


def _codes(store: RawStore, uuid: str, check_episode) -> tuple[str, ...]:
    findings = Findings([uuid])
    check_episode(store, uuid, findings)
    return tuple(r.code for r in findings.verdicts()[0].reasons)


def run_selftest(store: RawStore, uuid: str, fixtures: list[Fixture],
                 check_episode: Callable[[RawStore, str, Findings], None]) -> tuple[list[SelfTestResult], set[str]]:
    """Each fixture through ``check_episode`` (the gate's per-episode function, flagging into Findings),
    and the codes the unmodified episode raises through it (the quiet case)."""
    record = store.record(uuid)
    duration = record.t_end - record.t_start
    clean_codes = set(_codes(store, uuid, check_episode))
    results = []
    with tempfile.TemporaryDirectory(prefix="demogate-selftest-") as work:
        for i, fixture in enumerate(fixtures):
            fault = FaultSpec(episode=0, stream=fixture.stream, **fixture.fault(duration))
            spec = record.stream(fixture.stream)
            path = corrupt_stream(store, uuid, fixture.stream, fault, Path(work) / f"{i}_{spec.file}")
            codes = _codes(SubstitutedStore(store, uuid, {spec.file: path}), uuid, check_episode)
            results.append(SelfTestResult(fixture.name, fixture.expected_code, fixture.expected_code in codes, codes))
    return results, clean_codes


def record_selftest(findings: Findings, results: list[SelfTestResult], clean_codes: set[str], uuid: str) -> None:
    """One blocking check per fixture: it fired, and the clean episode it was made from stayed quiet."""
    for r in results:
        quiet = r.expected_code not in clean_codes
        findings.check(f"validator_selftest.{r.fixture}", r.fired and quiet,
                       f"{r.fixture} injected into a copy of clean episode {uuid[:8]}: "
                       + (f"{r.expected_code} raised" if r.fired else f"MISSED (got {list(r.codes) or 'nothing'})")
                       + ("" if quiet else f"; the clean episode already raises {r.expected_code}"),
                       blocking=True)


def clean_episode(findings: Findings, uuids: list[str], fixtures: list[Fixture]) -> str | None:
    """The base of the fixtures: the first episode that raised none of the reasons the fixtures expect
    (it may carry others, e.g. a conditional camera-drop finding, that do not mask them)."""
    expected = {f.expected_code for f in fixtures}
    verdicts = {v.episode_uuid: v for v in findings.verdicts()}
    return next((u for u in uuids if not expected & {r.code for r in verdicts[u].reasons}), None)


def mid(duration: float, length: float | None = None) -> dict:
    """A window in the middle of the episode (a fault must land on rows)."""
    at = max(0.0, 0.5 * duration - 0.5 * (length or 0.0))
    return {"at_s": float(np.round(at, 3))} | ({"duration_s": length} if length else {})
