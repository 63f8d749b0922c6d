"""Shared plumbing of the QA gates: collecting findings into verdicts and writing the report."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from demogate.io import write_json, write_model
from schemas.common import Verdict, worst_verdict
from schemas.gates import CheckResult, EpisodeVerdict, GateReport, Reason


class Findings:
    """Per-episode findings; an episode's verdict is the worst of its findings."""

    def __init__(self, episode_uuids: list[str]):
        self.uuids = list(episode_uuids)
        self._found: dict[str, list[tuple[Verdict, Reason]]] = defaultdict(list)
        self.checks: list[CheckResult] = []

    def flag(self, uuid: str, verdict: Verdict, code: str, detail: str, modality: str | None = None) -> None:
        """``modality``: for a conditional verdict, the one stream it concerns (see ``Reason.modality``)."""
        self._found[uuid].append((verdict, Reason(code=code, detail=detail, modality=modality)))

    def check(self, name: str, passed: bool, detail: str, blocking: bool = False, **measured) -> None:
        """``blocking``: a promotion rule; its failure fails the gate whatever ``must_pass`` says."""
        self.checks.append(CheckResult(name=name, passed=bool(passed), detail=detail, measured=measured,
                                       blocks_promotion=blocking))

    def absorb(self, other: Findings) -> None:
        """Append the flags and checks of ``other`` (one episode's task, run elsewhere by ``demogate.executor``)
        after this collector's own: merged in episode order, the report does not depend on where tasks ran."""
        for uuid, found in other._found.items():
            self._found[uuid].extend(found)
        self.checks.extend(other.checks)

    def verdicts(self) -> list[EpisodeVerdict]:
        out = []
        for uuid in self.uuids:
            found = self._found.get(uuid, [])
            out.append(EpisodeVerdict(episode_uuid=uuid, verdict=worst_verdict([v for v, _ in found]),
                                      reasons=[r for _, r in found]))
        return out

    def report(self, gate: str, title: str, tables: dict | None = None, must_pass: bool = False,
               not_applicable: list | None = None) -> GateReport:
        """``must_pass``: checks whose failure rejects promotion fail the gate as a whole."""
        passed = all(c.passed for c in self.checks if must_pass or c.blocks_promotion)
        return GateReport(gate=gate, title=title, checks=self.checks, episodes=self.verdicts(), passed=passed,
                          tables=tables or {}, not_applicable=list(not_applicable or []))


@dataclass
class EpisodeResult:
    """What one episode's gate task (run by ``demogate.executor``) hands back: its findings, its rows of the
    report's tables, and whether it was an imported recording."""

    findings: Findings
    imported: bool = False
    rows: dict[str, list[dict]] = field(default_factory=dict)


def merge_episode_results(findings: Findings, results: Sequence[EpisodeResult], tables: Sequence[str]
                          ) -> dict[str, list[dict]]:
    """Absorb each result's findings into ``findings`` and concatenate its rows into ``tables``, in task order."""
    merged: dict[str, list[dict]] = {name: [] for name in tables}
    for result in results:
        findings.absorb(result.findings)
        for name, rows in result.rows.items():
            merged[name].extend(rows)
    return merged


def write_gate(report: GateReport, report_path: Path, summary_path: Path) -> None:
    write_model(report_path, report)
    counts = {v.value: 0 for v in Verdict}
    for ep in report.episodes:
        counts[ep.verdict.value] += 1
    write_json(summary_path, {"checks_failed": sum(not c.passed for c in report.checks), **counts})
