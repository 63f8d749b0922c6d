"""Combining gate reports into one admission verdict per episode."""

from __future__ import annotations

from pathlib import Path

from demogate.io import read_model
from schemas.common import Verdict, worst_verdict
from schemas.gates import GateReport


def read_gates(paths: list[Path]) -> list[GateReport]:
    return [read_model(p, GateReport) for p in paths]


def combined_verdicts(reports: list[GateReport], uuids: list[str]) -> dict[str, tuple[Verdict, list[str]]]:
    """Worst verdict over all gates, with every non-pass reason prefixed by its gate."""
    out = {}
    for uuid in uuids:
        verdicts, reasons = [], []
        for report in reports:
            ev = report.verdict_of(uuid)
            if ev is None:
                verdicts.append(Verdict.REJECT)
                reasons.append(f"{report.gate}:not_assessed")
                continue
            verdicts.append(ev.verdict)
            reasons.extend(f"{report.gate}:{r.code}" for r in ev.reasons)
        out[uuid] = (worst_verdict(verdicts), reasons)
    return out
