"""gate_b, dry capture: can event/arrival times, sequences, drops/reorder and authority be reconstructed?

Per episode: every stream's sequence never decreases (ingest guarantees it; here
gaps are counted as drops and repeats as duplicate deliveries), arrivals that
overtake earlier samples are counted as reorder, no sample arrives before its own event time (beyond the clock
uncertainty), and the authority transitions form an unbroken chain of the
state machine whose sent-action sequences exist.

The episode's event timeline is reconstructed from the record alone (clutch and mode
changes from teleop.raw, authority transitions, safety events) and cross-checked:
the commands of every authority interval carry that authority's owner, and every
run of missed controller deadlines is answered by a watchdog event, and no watchdog
fires without one.

Before its verdicts count, the sequence and arrival reconstruction is run on corrupted copies of one clean episode
(``demogate.validator_selftest``); a fixture it misses fails the gate (promotion rule).
Imported recordings get the checks their data support (``demogate.imported_qa``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from demogate.clocks import domain_to_host, episode_times
from demogate.event_timeline import deadline_audit, device_events, owner_mismatches, record_events
from demogate.executor import ExecutorConfig, map_tasks
from demogate.gatekit import EpisodeResult, Findings, merge_episode_results, write_gate
from demogate.imported_qa import GATE_B_NOT_APPLICABLE, is_imported, not_applicable, timing_findings
from demogate.io import column_array, read_table
from demogate.qa_params import QAConfig
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.validator_selftest import Fixture, clean_episode, mid, record_selftest, run_selftest
from schemas.authority import LEGAL_TRANSITIONS
from schemas.common import AuthorityState, StrictModel, Verdict
from schemas.raw import EpisodeRecord

STORE = Path("data/raw_store")
REPORT = Path("reports/gates/gate_b.json")
SUMMARY = Path("summaries/gate_b.json")

class GateBParams(StrictModel):
    qa: QAConfig
    executor: ExecutorConfig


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


def check_episode(store: RawStore, uuid: str, qa: QAConfig, findings: Findings, timeline: list[dict]) -> dict:
    record = store.record(uuid)
    row = {"episode": uuid[:8]}
    tables = {}
    n_sent = 0
    for spec in store.stored_streams(uuid, record):
        table = tables[spec.name] = read_table(store.path(uuid, spec.file))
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
                              f"{spec.name}: {drops}/{expected} frames dropped", modality=spec.name)
        elif drops:
            findings.flag(uuid, Verdict.QUARANTINE, "sequence_gap", f"{spec.name}: {drops} samples missing")
        row[f"{spec.name} reorder"] = reorder
        if reorder:
            # A congested camera link reorders frames (seed 001); any other stream arriving out of order
            # means its log cannot be replayed in arrival order.
            camera = spec.name.startswith("camera.")
            findings.flag(uuid, Verdict.CONDITIONAL if camera else Verdict.QUARANTINE,
                          "camera_reordered" if camera else "reordered_delivery",
                          f"{spec.name}: {reorder} samples arrived after a later one",
                          modality=spec.name if camera else None)
        if duplicates:
            row[f"{spec.name} duplicates"] = duplicates
        if spec.name == "action.sent":
            n_sent = len(seq)
    problems = authority_problems(record, n_sent)
    for problem in problems:
        findings.flag(uuid, Verdict.REJECT, "authority_unreconstructable", problem)
    row["transitions"] = len(record.authority_transitions)
    events = record_events(record)
    if "teleop.raw" in tables:
        dev = tables["teleop.raw"]
        t_dev = episode_times(record, column_array(dev, "t_event"), "device")
        events += device_events(t_dev, column_array(dev, "clutch"), column_array(dev, "mode"))
    if "action.sent" in tables:
        sent = tables["action.sent"]
        for problem in owner_mismatches(record, column_array(sent, "seq"), column_array(sent, "owner")):
            findings.flag(uuid, Verdict.REJECT, "authority_owner_mismatch", problem)
        t_ack_host = episode_times(record, column_array(sent, "t_ack"), "controller") + record.t_start
        audit = deadline_audit(record, column_array(sent, "deadline"), t_ack_host, qa.watchdog_tolerance_ms * 1e-3)
        if audit.unreported_runs:
            findings.flag(uuid, Verdict.QUARANTINE, "deadline_miss_unreported",
                          f"{audit.unreported_runs} of {audit.miss_runs} runs of missed deadlines have no watchdog")
        if audit.unfounded_watchdogs:
            findings.flag(uuid, Verdict.QUARANTINE, "watchdog_without_miss",
                          f"{audit.unfounded_watchdogs} watchdog events with no missed deadline near them")
        row.update({"deadline misses": audit.misses, "watchdog runs": audit.miss_runs})
    timeline.extend({"episode": uuid[:8], "t": round(e.t, 3), "source": e.source, "kind": e.kind,
                     "detail": e.detail} for e in sorted(events, key=lambda e: e.t))
    kinds = [e.kind for e in events]
    row.update({"clutch changes": sum(k.startswith("clutch") for k in kinds),
                "mode changes": kinds.count("mode_change"),
                "safety events": len(record.safety_events)})
    return row


# Corrupted fixtures of a clean episode the sequence/arrival reconstruction must fail (demogate.validator_selftest).
TIMING_FIXTURES = [
    Fixture("reorder", "action.sent", "reordered_delivery", lambda d: {"kind": "reorder"} | mid(d, 0.5)),
    Fixture("clock_offset", "camera.scene", "arrival_before_event",
            lambda d: {"kind": "clock_offset", "shift_s": 0.333}),
    Fixture("frame_drop", "joint_state", "sequence_gap", lambda d: {"kind": "frame_drop"} | mid(d, 0.3)),
]


def gate_b_episode(store_root: Path, uuid: str, qa: QAConfig) -> EpisodeResult:
    """One episode, as an executor task: its findings, its streams row and its timeline; it writes nothing."""
    store = RawStore(store_root)
    record = store.record(uuid)
    findings = Findings([uuid])
    if is_imported(record):
        paths = {s.name: store.path(uuid, s.file) for s in store.stored_streams(uuid, record)}
        row = timing_findings(record, paths, qa.max_gap_ms, qa.max_camera_drop_fraction, findings)
        return EpisodeResult(findings, imported=True, rows={"streams": [row]})
    timeline: list[dict] = []
    row = check_episode(store, uuid, qa, findings, timeline)
    return EpisodeResult(findings, rows={"streams": [row], "timeline": timeline})


def gate_b(store_root: Path, qa: QAConfig, executor: ExecutorConfig | None = None):
    store = RawStore(store_root)
    findings = Findings(store.episode_uuids)
    results = map_tasks(gate_b_episode, [(Path(store_root), uuid, qa) for uuid in store.episode_uuids],
                        executor or ExecutorConfig(kind="process", workers=1), stage="gate_b",
                        labels=store.episode_uuids)
    tables = merge_episode_results(findings, results, ("streams", "timeline"))
    rows, timeline = tables["streams"], tables["timeline"]
    imported = any(r.imported for r in results)
    native = [u for u, r in zip(store.episode_uuids, results) if not r.imported]
    clean = clean_episode(findings, native, TIMING_FIXTURES)
    if clean is not None:
        selftest, clean_codes = run_selftest(store, clean, TIMING_FIXTURES,
                                             lambda view, uuid, found: check_episode(view, uuid, qa, found, []))
        record_selftest(findings, selftest, clean_codes, clean)
    elif native:
        findings.check("validator_selftest", False, "no clean episode to build corrupted fixtures from", blocking=True)
    if not imported or timeline:
        findings.check("authority_chain", all(v.verdict != Verdict.REJECT for v in findings.verdicts()),
                       "every episode's authority transitions follow the state machine")
    return findings.report("B", "Dry capture: timing, sequences and authority reconstruct",
                           {"streams": rows, "timeline": timeline},
                           not_applicable=not_applicable(GATE_B_NOT_APPLICABLE) if imported else [])


def main() -> None:
    params = load_params(GateBParams)
    with atomic_outputs(REPORT, SUMMARY) as (report, summary):
        result = gate_b(STORE, params.qa, params.executor)
        write_gate(result, report, summary)
    if not result.passed:
        print(f"gate_b: promotion rejected: {[c.name for c in result.checks if not c.passed and c.blocks_promotion]}",
              file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    run_stage("gate_b", main)
