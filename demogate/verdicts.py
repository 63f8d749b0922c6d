"""Combining gate reports into one admission verdict per episode.

Reasons are listed in seed 000's diagnosis order, so the first reason of an episode is where to
look first: schema (ingest) -> interface, mapping and calibration link (A) -> time and authority
(B) -> safety and task labels (C) -> replay (D).
"""

from __future__ import annotations

from pathlib import Path

from demogate.io import read_model
from schemas.common import Verdict, worst_verdict
from schemas.gates import EpisodeVerdict, GateReport
from schemas.rawstore import RawStoreManifest


def read_gates(paths: list[Path]) -> list[GateReport]:
    return [read_model(p, GateReport) for p in paths]


def ingest_as_gate(manifest: RawStoreManifest) -> GateReport:
    """Ingest's per-episode schema findings, in the shape of a gate report, so they head the diagnosis."""
    return GateReport(gate="ingest", title="Schema: ingest validation of the raw record", checks=[], passed=True,
                      episodes=[EpisodeVerdict(episode_uuid=e.episode_uuid, verdict=e.verdict, reasons=e.reasons)
                                for e in manifest.episodes])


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
