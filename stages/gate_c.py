"""gate_c, bounded teleoperation: commands, measured states and safety events connect continuously.

Per episode: no gap between consecutive sent commands longer than the command
limit; measured joint state covers the whole commanded span without a long gap;
every safety event points at a sent command that exists; and the block's closing
drift probe stayed within threshold (a failing probe quarantines, never deletes).
Every sent command keeps the TCP inside the safety envelope recorded for the
episode (the reduced one in a bounded-teleoperation block). Promotion is refused
(reject) for a stop hidden inside a success and for an evaluator that disagrees
with the operator's own success label.

Imported recordings get the checks their data support (``demogate.imported_qa``): an unknown safety
record quarantines, since a stop hidden inside a success cannot be ruled out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from demogate.clocks import episode_times
from demogate.executor import ExecutorConfig, map_tasks
from demogate.gatekit import EpisodeResult, Findings, merge_episode_results, write_gate
from demogate.imported_qa import GATE_C_NOT_APPLICABLE, is_imported, not_applicable, safety_findings
from demogate.io import column_array, read_model, read_table
from demogate.qa_params import QAConfig
from demogate.rawstore import RawStore
from demogate.sim.kinematics import ForwardKinematics
from demogate.stage import atomic_outputs, load_params, run_stage
from schemas.calibration import CalibrationRegistry
from schemas.config import RobotConfig
from schemas.common import AuthorityState, SafetyEventKind, StrictModel, Verdict

STORE = Path("data/raw_store")
REGISTRY = Path("data/calibration/registry.json")
REPORT = Path("reports/gates/gate_c.json")
SUMMARY = Path("summaries/gate_c.json")


class GateCParams(StrictModel):
    robot: RobotConfig
    qa: QAConfig
    executor: ExecutorConfig


def envelope_violations(fk: ForwardKinematics, sent_q: np.ndarray, limits) -> int:
    """Sent commands whose TCP leaves the recorded workspace box (1 mm tolerance)."""
    pos, _quat = fk.tcp_pose(sent_q)
    lo, hi = np.asarray(limits.workspace_min_m) - 1e-3, np.asarray(limits.workspace_max_m) + 1e-3
    return int(np.sum(np.any((pos < lo) | (pos > hi), axis=1)))


def closing_probe_detail(registry: CalibrationRegistry, uuid: str) -> str | None:
    """Why the block's closing drift probe quarantines this episode, or None where it does not."""
    if uuid not in registry.quarantined_episodes:
        return None
    trend = next((d for d in registry.drift if uuid in d.quarantined_episodes), None)
    when = (f"; the drift trend crossed its limit {trend.t_threshold_crossing - trend.t_open:.0f} s into "
            f"the block, before this episode ended" if trend and trend.t_threshold_crossing else "")
    return "the block's closing drift probe exceeded its threshold" + when


def gate_c_episode(store_root: Path, uuid: str, robot: RobotConfig, qa: QAConfig, probe_failure: str | None
                   ) -> EpisodeResult:
    """One episode, as an executor task: command/state continuity, stops, labels and envelope; writes nothing.

    ``probe_failure``: the closing-probe quarantine of the episode's block (``closing_probe_detail``)."""
    store = RawStore(store_root)
    record = store.record(uuid)
    findings = Findings([uuid])
    if is_imported(record):
        safety_findings(record, findings)  # commands, states and stops as far as the source recorded them
        return EpisodeResult(findings, imported=True,
                             rows={"continuity": [{"episode": uuid[:8], "safety events": "unknown"}]})
    fk = ForwardKinematics(robot.name)  # cheap after a process's first: build_cell caches the model
    sent = read_table(store.path(uuid, "action.sent.parquet"))
    joints = read_table(store.path(uuid, "joint_state.parquet"))
    t_sent = episode_times(record, column_array(sent, "t_event"), "host")
    t_joint = episode_times(record, column_array(joints, "t_event"), record.stream("joint_state").clock_domain)
    command_gap = float(np.max(np.diff(t_sent))) * 1e3
    state_gap = float(np.max(np.diff(t_joint))) * 1e3
    if command_gap > qa.max_command_gap_ms:
        findings.flag(uuid, Verdict.QUARANTINE, "command_gap",
                      f"{command_gap:.0f} ms between sent commands (limit {qa.max_command_gap_ms:.0f})")
    if state_gap > qa.max_gap_ms:
        findings.flag(uuid, Verdict.QUARANTINE, "state_gap", f"{state_gap:.0f} ms without joint state")
    uncovered = (t_sent[0] < t_joint[0] - qa.max_gap_ms * 1e-3) or (t_sent[-1] > t_joint[-1] + qa.max_gap_ms * 1e-3)
    if uncovered:
        findings.flag(uuid, Verdict.QUARANTINE, "state_not_covering_commands",
                      "measured joint state does not cover the commanded span")
    n_sent = len(t_sent)
    dangling = [e for e in record.safety_events if e.sent_seq is not None and not 0 <= e.sent_seq < n_sent]
    if dangling:
        findings.flag(uuid, Verdict.REJECT, "safety_event_unlinked",
                      f"{len(dangling)} safety events name sent commands that do not exist")
    stop_kinds = {SafetyEventKind.PROTECTIVE_STOP, SafetyEventKind.ESTOP}
    stop_states = {AuthorityState.PROTECTIVE_STOP, AuthorityState.SAFE_HOLD}
    stopped = any(e.kind in stop_kinds for e in record.safety_events) or any(
        tr.to_state in stop_states for tr in record.authority_transitions)
    if stopped and record.outcome.termination == "success":
        findings.flag(uuid, Verdict.REJECT, "stop_hidden_in_success",
                      "the episode is terminated as a success but contains a protective stop or E-stop")
    if record.evaluation is not None and record.evaluation.success != record.outcome.operator_success:
        findings.flag(uuid, Verdict.REJECT, "evaluator_operator_disagree",
                      f"evaluator says success={record.evaluation.success}, "
                      f"operator says {record.outcome.operator_success}")
    if record.safety_limits is None:
        findings.flag(uuid, Verdict.CONDITIONAL, "safety_envelope_unknown", "no safety limits recorded")
    else:
        outside = envelope_violations(fk, column_array(sent, "joint_target"), record.safety_limits)
        if outside:
            findings.flag(uuid, Verdict.REJECT, "outside_safety_envelope",
                          f"{outside} sent commands put the TCP outside the recorded workspace"
                          + (" of the bounded block" if record.safety_limits.bounded else ""))
    if probe_failure is not None:
        findings.flag(uuid, Verdict.QUARANTINE, "closing_probe_failed", probe_failure)
    row = {"episode": uuid[:8], "bounded": bool(record.safety_limits and record.safety_limits.bounded),
           "max command gap ms": round(command_gap, 1),
           "max state gap ms": round(state_gap, 1), "safety events": len(record.safety_events)}
    return EpisodeResult(findings, rows={"continuity": [row]})


def gate_c(store_root: Path, registry_file: Path, robot: RobotConfig, qa: QAConfig,
           executor: ExecutorConfig | None = None):
    store = RawStore(store_root)
    registry = read_model(registry_file, CalibrationRegistry)
    findings = Findings(store.episode_uuids)
    tasks = [(Path(store_root), uuid, robot, qa, closing_probe_detail(registry, uuid)) for uuid in store.episode_uuids]
    results = map_tasks(gate_c_episode, tasks, executor or ExecutorConfig(kind="process", workers=1), stage="gate_c",
                        labels=store.episode_uuids)
    rows = merge_episode_results(findings, results, ("continuity",))["continuity"]
    imported = any(r.imported for r in results)
    closing = [p for p in registry.probes if p.purpose == "probe_close"]
    if closing or not imported:
        findings.check("closing_drift_probe", all(p.passed for p in closing),
                       "closing drift probes within threshold", failed=sum(not p.passed for p in closing))
    return findings.report("C", "Bounded teleoperation: commands, states and safety events connect",
                           {"continuity": rows, "probes": [p.model_dump() for p in registry.probes]},
                           not_applicable=not_applicable(GATE_C_NOT_APPLICABLE) if imported else [])


def main() -> None:
    params = load_params(GateCParams)
    with atomic_outputs(REPORT, SUMMARY) as (report, summary):
        write_gate(gate_c(STORE, REGISTRY, params.robot, params.qa, params.executor), report, summary)


if __name__ == "__main__":
    run_stage("gate_c", main)
