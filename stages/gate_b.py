"""gate_b, dry capture: can event/arrival times, sequences, drops/reorder and authority be reconstructed?

Per episode: every stream's sequence never decreases (ingest guarantees it; here
gaps are counted as drops and repeats as duplicate deliveries), arrivals that
overtake earlier samples are counted as reorder, no sample arrives before its own event time (beyond the clock
uncertainty), and the authority transitions form an unbroken chain of the
state machine whose sent-action sequences exist.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from demogate.clocks import domain_to_host
from demogate.gatekit import Findings, write_gate
from demogate.io import column_array, read_table
from demogate.qa_params import QAConfig
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, run_stage
from schemas.authority import LEGAL_TRANSITIONS
from schemas.common import AuthorityState, StrictModel, Verdict
from schemas.raw import EpisodeRecord

STORE = Path("data/raw_store")
REPORT = Path("reports/gates/gate_b.json")
SUMMARY = Path("summaries/gate_b.json")

class GateBParams(StrictModel):
    qa: QAConfig


def authority_problems(record: EpisodeRecord, n_sent: int) -> list[str]:
    problems = []
    previous, t_prev = None, -np.inf
    for i, tr in enumerate(record.authority_transitions):
        if tr.from_state != previous:
            problems.append(f"transition {i} starts from {tr.from_state}, previous state was {previous}")
        if tr.to_state not in LEGAL_TRANSITIONS.get(tr.from_state, frozenset()):
            problems.append(f"transition {i} {tr.from_state}->{tr.to_state} is not in the state machine")
        if tr.t_event < t_prev:
            problems.append(f"transition {i} goes back in time")
        if tr.sent_seq is not None and not 0 <= tr.sent_seq < n_sent:
            problems.append(f"transition {i} names sent seq {tr.sent_seq}, episode has {n_sent}")
        previous, t_prev = tr.to_state, tr.t_event
    if previous != AuthorityState.EPISODE_TERMINATED:
        problems.append(f"episode ends in {previous}, not EPISODE_TERMINATED")
    return problems


def check_episode(store: RawStore, uuid: str, qa: QAConfig, findings: Findings) -> dict:
    record = store.record(uuid)
    row = {"episode": uuid[:8]}
    for spec in record.streams:
        table = read_table(store.path(uuid, spec.file))
        seq = column_array(table, "seq")
        arrival = column_array(table, "t_arrival")
        clock = record.clock(spec.clock_domain)
        event_host = domain_to_host(column_array(table, "t_event"), clock.offset_s, clock.drift_ppm)
        expected = int(seq[-1] - seq[0] + 1)
        unique = len(np.unique(seq))
        drops = expected - unique
        duplicates = len(seq) - unique
        reorder = int(np.sum(np.diff(arrival) < 0))
        early = int(np.sum(arrival < event_host - clock.offset_uncertainty_s - 1e-6))
        if early:
            findings.flag(uuid, Verdict.QUARANTINE, "arrival_before_event",
                          f"{spec.name}: {early} samples arrive before their event time")
        if spec.name.startswith("camera."):
            row[f"{spec.name} drops"] = drops
            if drops / expected > qa.max_camera_drop_fraction:
                findings.flag(uuid, Verdict.CONDITIONAL, "camera_drops",
                              f"{spec.name}: {drops}/{expected} frames dropped")
        elif drops:
            findings.flag(uuid, Verdict.QUARANTINE, "sequence_gap", f"{spec.name}: {drops} samples missing")
        row[f"{spec.name} reorder"] = reorder
        if duplicates:
            row[f"{spec.name} duplicates"] = duplicates
        if spec.name == "action.sent":
            n_sent = len(seq)
    problems = authority_problems(record, n_sent)
    for problem in problems:
        findings.flag(uuid, Verdict.REJECT, "authority_unreconstructable", problem)
    row["transitions"] = len(record.authority_transitions)
    return row


def gate_b(store_root: Path, qa: QAConfig):
    store = RawStore(store_root)
    findings = Findings(store.episode_uuids)
    rows = [check_episode(store, uuid, qa, findings) for uuid in store.episode_uuids]
    findings.check("authority_chain", all(v.verdict != Verdict.REJECT for v in findings.verdicts()),
                   "every episode's authority transitions follow the state machine")
    return findings.report("B", "Dry capture: timing, sequences and authority reconstruct", {"streams": rows})


def main() -> None:
    params = load_params(GateBParams)
    with atomic_outputs(REPORT, SUMMARY) as (report, summary):
        write_gate(gate_b(STORE, params.qa), report, summary)


if __name__ == "__main__":
    run_stage("gate_b", main)
