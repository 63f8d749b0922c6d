"""Shared plumbing of the QA gates: collecting findings into verdicts and writing the report."""

from __future__ import annotations

from collections import defaultdict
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


def write_gate(report: GateReport, report_path: Path, summary_path: Path) -> None:
    write_model(report_path, report)
    counts = {v.value: 0 for v in Verdict}
    for ep in report.episodes:
        counts[ep.verdict.value] += 1
    write_json(summary_path, {"checks_failed": sum(not c.passed for c in report.checks), **counts})
