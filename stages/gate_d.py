"""gate_d, replay: offline replay of the aligned and raw records, shadow replay, interface replay.

Offline, aligned: master-clock jumps and long gaps, missing or stale measured state,
missing scene camera, impossible joint velocity and single-frame TCP teleports
(seed 002: > 50 mm). Offline, raw at the native rate (what resampling would blur):
non-finite values in every stream, frozen sensors, joint speed and one-sample TCP
jumps with time from the sequence number. Shadow: sent joint targets against the
MuJoCo model's joint limits and sent-vs-measured tracking error with its estimated
lag (seed 001's playback evaluation), sent steps beyond the joint speed limit in one command period,
and jumps of the sent command at mode, clutch and authority transitions (no bumpless transfer).
Trajectory quality at the native rate (``demogate.trajectory_qa``): local straightness and the
high-frequency RMS of the measured TCP path (tremor, jitter, controller oscillation: valid but noisy,
so conditional); gripper widths outside the gripper's range, commands the width never follows, and
chattering commands. Shape changes need no replay: widths are fixed by the stream dictionary and ingest
refuses a table whose column width differs (``demogate.validate``), so no such episode reaches a gate.
Interface: every sent command serialized
through a controller stub (round trip, units, sequence, deadline, maximum age);
a command the recorded controller executed although the stub refuses it is a
finding. Nothing is actuated; the model is kinematic and the stub has no link.

Before its verdicts count, the native-rate and interface replay is run on corrupted copies of one clean episode
(``demogate.validator_selftest``); a fixture it misses fails the gate (promotion rule).
Imported recordings get the checks their data support (``demogate.imported_qa``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from demogate import trajectory_qa
from demogate.clocks import episode_times
from demogate.executor import ExecutorConfig, map_tasks
from demogate.gatekit import EpisodeResult, Findings, merge_episode_results, write_gate
from demogate.imported_qa import GATE_D_NOT_APPLICABLE, is_imported, not_applicable, replay_findings
from demogate.interface_replay import replay_interface
from demogate.io import column_array, read_model, read_table
from demogate.qa_params import QAConfig
from demogate.raw_replay import frozen, joint_motion, load_stream, non_finite
from demogate.rawstore import RawStore
from demogate.sim.kinematics import ForwardKinematics
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.validator_selftest import Fixture, clean_episode, mid, record_selftest, run_selftest
from schemas.aligned import AlignedEpisode, AlignedIndex
from schemas.common import StrictModel, Verdict
from schemas.config import RobotConfig

ALIGNED = Path("data/aligned")
STORE = Path("data/raw_store")
REPORT = Path("reports/gates/gate_d.json")
SUMMARY = Path("summaries/gate_d.json")


class GateDParams(StrictModel):
    robot: RobotConfig
    qa: QAConfig
    executor: ExecutorConfig


def estimate_lag(sent: np.ndarray, measured: np.ndarray, dt: float, max_lag: int = 20) -> tuple[int, float]:
    """Frames by which measured trails sent, from the lag minimising mean absolute tracking error."""
    best = (0, np.inf)
    for lag in range(0, min(max_lag, len(sent) - 2) + 1):
        err = np.nanmean(np.abs(measured[lag:] - sent[: len(sent) - lag]))
        if err < best[1]:
            best = (lag, float(err))
    return best[0], best[0] * dt


def replay_episode(table, fk: ForwardKinematics, qa: QAConfig, uuid: str, findings: Findings) -> dict:
    t = column_array(table, "t")
    q = column_array(table, "joint_state.position")
    sent = column_array(table, "action.sent.joint_target")
    dt = np.diff(t)
    row = {"episode": uuid[:8], "frames": len(t)}
    if np.any(dt <= 0):
        findings.flag(uuid, Verdict.REJECT, "clock_jump_backwards", f"{int(np.sum(dt <= 0))} non-increasing frames")
    if dt.size and dt.max() * 1e3 > qa.max_gap_ms:
        findings.flag(uuid, Verdict.QUARANTINE, "long_gap", f"{dt.max() * 1e3:.0f} ms between master frames")
    for name, values in (("joint_state.position", q), ("action.sent.joint_target", sent)):
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            findings.flag(uuid, Verdict.QUARANTINE, "non_finite", f"{name}: {int(bad.sum())} frames")
    for stream in ("joint_state", "gripper_state", "action.sent"):
        for kind in ("missing", "stale"):
            n = int(column_array(table, f"{stream}.mask.{kind}").sum())
            if n:
                findings.flag(uuid, Verdict.QUARANTINE, f"{stream}_{kind}", f"{n} frames {kind}")
    scene_missing = int(column_array(table, "camera.scene.mask.missing").sum())
    if scene_missing:
        findings.flag(uuid, Verdict.CONDITIONAL, "camera_scene_missing", f"{scene_missing} frames without a scene frame",
                      modality="camera.scene")
    finite = np.all(np.isfinite(q), axis=1)
    speed = np.abs(np.diff(q[finite], axis=0)) / dt[finite[1:] & finite[:-1]][:, None] if finite.sum() > 1 else np.zeros((0, 1))
    peak_speed = float(speed.max()) if speed.size else 0.0
    if peak_speed > qa.max_joint_speed_rad_s:
        findings.flag(uuid, Verdict.QUARANTINE, "impossible_velocity", f"{peak_speed:.2f} rad/s measured")
    pos, _quat = fk.tcp_pose(q[finite])
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1) * 1e3 if len(pos) > 1 else np.zeros(0)
    # Across a gap in the master timeline the arm moves for several frame periods: that is the gap's
    # finding (long_gap), not a teleport.
    t_finite = t[finite]
    consecutive = np.diff(t_finite) <= 1.5 * float(np.median(dt)) if dt.size else np.zeros(0, bool)
    jumps = jumps[consecutive] if jumps.size else jumps
    peak_jump = float(jumps.max()) if jumps.size else 0.0
    if peak_jump > qa.teleport_mm:
        findings.flag(uuid, Verdict.QUARANTINE, "teleport", f"{peak_jump:.0f} mm in one frame")
    lo, hi = fk.joint_limits[:, 0], fk.joint_limits[:, 1]
    outside = np.any((sent < lo - 1e-6) | (sent > hi + 1e-6), axis=1)
    if outside.any():
        findings.flag(uuid, Verdict.REJECT, "sent_outside_joint_limits",
                      f"{int(outside.sum())} sent commands outside the model's joint limits")
    period = float(np.median(dt)) if dt.size else 0.0
    lag_frames, lag_s = estimate_lag(sent, q, period)
    tracking = np.abs(q[lag_frames:] - sent[: len(sent) - lag_frames])
    tracking_rms = float(np.sqrt(np.nanmean(tracking ** 2)))
    if tracking_rms > qa.max_tracking_error_rad:
        findings.flag(uuid, Verdict.QUARANTINE, "tracking_error", f"RMS {tracking_rms:.3f} rad after lag {lag_s:.3f} s")
    row.update({"peak joint speed rad/s": round(peak_speed, 3), "peak TCP jump mm": round(peak_jump, 1),
                "tracking RMS rad": round(tracking_rms, 4), "tracking lag s": round(lag_s, 3)})
    return row


def clock_findings(episode, findings: Findings) -> None:
    """Align's clock repairs are facts about the cell: a jump is unexplained time, an offset an unmodelled delay."""
    uuid = episode.episode_uuid
    for s in episode.streams:
        for step in s.health.clock_steps:
            if step.kind == "clock_jump":
                findings.flag(uuid, Verdict.REJECT, "clock_jump",
                              f"{s.stream}: stamps stepped {step.step_s * 1e3:+.0f} ms at seq {step.seq} while "
                              f"arrivals kept pace (corrected in the aligned copy: {step.corrected})")
        if s.clock.status == "applied":
            findings.flag(uuid, Verdict.CONDITIONAL, "clock_offset_corrected",
                          f"{s.stream}: {s.clock.correction_s * 1e3:+.0f} ms found by cross-correlation against "
                          f"{s.clock.partner} and removed; the sync probe does not see this delay")


def trajectory_quality(record, joint_state: dict, fk: ForwardKinematics, qa: QAConfig, uuid: str,
                       findings: Findings) -> dict:
    """Straightness and high-frequency RMS of the measured TCP path at the joint_state rate.

    Conditional, not quarantine: every sample is physically possible and the commands were executed, but
    a policy trained on tremor or controller oscillation reproduces it, so the episode is admitted with
    the measure attached for the training set's owner to weight or filter (seed 002 dropped such demos)."""
    q, seq = joint_state["position"], joint_state["seq"]
    finite = np.all(np.isfinite(q), axis=1)  # non-finite samples are their own finding
    if finite.sum() < 2:
        return {}
    rate = record.stream("joint_state").nominal_rate_hz
    pos, _quat = fk.tcp_pose(trajectory_qa.on_seq_grid(seq[finite], q[finite]))
    quality = trajectory_qa.tcp_smoothness(pos, rate, qa.straightness_window_s, qa.straightness_min_chord_mm * 1e-3,
                                           qa.high_frequency_cutoff_hz)
    if quality.straightness < qa.min_straightness:
        findings.flag(uuid, Verdict.CONDITIONAL, "low_straightness",
                      f"TCP chord/path {quality.straightness:.3f} over {quality.moving_windows} moving "
                      f"{qa.straightness_window_s:g} s windows (limit {qa.min_straightness:g})")
    if quality.hf_rms_mm > qa.max_high_frequency_rms_mm:
        findings.flag(uuid, Verdict.CONDITIONAL, "high_frequency_rms",
                      f"TCP RMS {quality.hf_rms_mm:.2f} mm above {qa.high_frequency_cutoff_hz:g} Hz "
                      f"(limit {qa.max_high_frequency_rms_mm:g})")
    # NaN (never moved enough, or too short to filter) is written as null: the report is strict JSON.
    return {"TCP straightness": None if np.isnan(quality.straightness) else round(quality.straightness, 3),
            "TCP HF RMS mm": None if np.isnan(quality.hf_rms_mm) else round(quality.hf_rms_mm, 3)}


def gripper_anomalies(record, gripper: dict, sent: dict, fk: ForwardKinematics, qa: QAConfig, uuid: str,
                      findings: Findings) -> dict:
    """Width outside the gripper's range, commanded closes/opens the width never follows, chattering commands.

    All quarantine: an impossible width is a unit or calibration defect of the measurement, an unfollowed
    command a gripper that did not do what the label says, and a chattering command a bouncing button
    whose gripper labels would teach the policy to chatter; each needs a person to look."""
    width = gripper["width"]
    max_width = fk.robot.gripper_max_width_m
    outside = trajectory_qa.width_out_of_range(width, max_width, qa.gripper_width_tolerance_mm * 1e-3)
    if outside.size:
        findings.flag(uuid, Verdict.QUARANTINE, "gripper_width_out_of_range",
                      f"gripper_state.width: {outside.size} samples outside [0, {max_width * 1e3:.0f}] mm from row "
                      f"{outside[0]} (e.g. {width[outside[0]] * 1e3:.1f} mm)")
    t_sent = episode_times(record, sent["t_event"], record.stream("action.sent").clock_domain)
    t_width = episode_times(record, gripper["t_event"], record.stream("gripper_state").clock_domain)
    edges = trajectory_qa.gripper_edges(t_sent, sent["gripper_target"])
    stuck = trajectory_qa.unfollowed_edges(edges, t_width, width, qa.gripper_follow_budget_s,
                                           qa.gripper_min_stroke_mm * 1e-3)
    if stuck:
        findings.flag(uuid, Verdict.QUARANTINE, "gripper_stuck",
                      f"{len(stuck)} of {len(edges)} commanded closes/opens not followed by "
                      f"{qa.gripper_min_stroke_mm:g} mm within {qa.gripper_follow_budget_s:g} s; first: "
                      f"{stuck[0].direction} at {stuck[0].t:.2f} s")
    busiest, at = trajectory_qa.busiest_window(edges, qa.gripper_chatter_window_s)
    if busiest > qa.gripper_chatter_max_edges:
        findings.flag(uuid, Verdict.QUARANTINE, "gripper_chatter",
                      f"{busiest} commanded closes/opens within {qa.gripper_chatter_window_s:g} s from {at:.2f} s "
                      f"(limit {qa.gripper_chatter_max_edges})")
    return {"gripper commands": len(edges)}


def mode_transitions(record, teleop: dict) -> list[tuple[str, float]]:
    """Named transitions on the episode timeline: device mode and clutch changes, and authority transitions."""
    t = episode_times(record, teleop["t_event"], record.stream("teleop.raw").clock_domain)
    out = []
    for column, label in (("mode", "device mode"), ("clutch", "clutch")):
        values = teleop[column]
        for i in np.flatnonzero(values[1:] != values[:-1]) + 1:
            out.append((f"{label} {values[i - 1]}->{values[i]}", float(t[i])))
    for a in record.authority_transitions:
        source = a.from_state.value if a.from_state is not None else "start"
        out.append((f"authority {source}->{a.to_state.value}", a.t_event - record.t_start))
    return sorted(out, key=lambda item: item[1])


def shadow_discontinuities(record, sent: dict, teleop: dict | None, fk: ForwardKinematics, qa: QAConfig, uuid: str,
                           findings: Findings) -> dict:
    """Sent steps the joint speed limit cannot cover in one command period, and jumps at transitions.

    Quarantine: the controller would saturate (or, at a transition, lurch), so the robot did not execute
    the recorded action and the label no longer describes the motion."""
    q, seq = sent["joint_target"], sent["seq"]
    finite = np.all(np.isfinite(q), axis=1)
    q, seq, t_event = q[finite], seq[finite], sent["t_event"][finite]
    if len(q) < 2:
        return {}
    rate = record.stream("action.sent").nominal_rate_hz
    speed_fraction = trajectory_qa.step_speed(q, seq, rate) / fk.max_joint_velocity
    too_far = np.flatnonzero(speed_fraction.max(axis=1) > 1.0)
    if too_far.size:
        worst = int(np.argmax(speed_fraction.max(axis=1)))
        joint = int(np.argmax(speed_fraction[worst]))
        findings.flag(uuid, Verdict.QUARANTINE, "sent_discontinuity",
                      f"{too_far.size} sent steps beyond the joint speed limit in one command period; worst "
                      f"{fk.joint_names[joint]} {speed_fraction[worst, joint]:.1f}x its limit at row {worst + 1}")
    row = {"peak sent step / speed limit": round(float(speed_fraction.max()), 3)}
    if teleop is None:
        return row
    pos, _quat = fk.tcp_pose(q)
    t_sent = episode_times(record, t_event, record.stream("action.sent").clock_domain)
    jumps = trajectory_qa.transition_jumps(pos, t_sent, mode_transitions(record, teleop))
    bumps = [j for j in jumps if j.jump_mm > qa.max_transition_jump_mm]
    for j in bumps:
        findings.flag(uuid, Verdict.QUARANTINE, "transition_jump",
                      f"sent command jumps {j.jump_mm:.0f} mm at {j.name} ({j.t:.2f} s, sent row {j.row}; "
                      f"limit {qa.max_transition_jump_mm:g})")
    row["peak transition jump mm"] = round(max((j.jump_mm for j in jumps), default=0.0), 2)
    return row


def replay_raw(store: RawStore, uuid: str, fk: ForwardKinematics, qa: QAConfig, findings: Findings) -> dict:
    """Native-rate offline replay, shadow discontinuities and interface replay of one stored episode."""
    record = store.record(uuid)
    row = {"episode": uuid[:8]}
    streams = {}
    for spec in store.stored_streams(uuid, record):  # a missing modality is ingest's finding, not a replay's
        path = store.path(uuid, spec.file)
        extra = ("mode", "clutch") if spec.name == "teleop.raw" else ()
        streams[spec.name] = columns = load_stream(path, spec, extra)
        min_frozen = max(qa.frozen_min_samples, int(round(qa.frozen_min_s * spec.nominal_rate_hz)))
        for f in non_finite(spec.name, columns, spec) + frozen(spec.name, columns, spec, min_frozen):
            findings.flag(uuid, Verdict.QUARANTINE, f.code, f.detail)
    if "joint_state" in streams:
        js = record.stream("joint_state")
        for f in joint_motion(streams["joint_state"], js.nominal_rate_hz, fk, qa.max_joint_speed_rad_s,
                              qa.teleport_mm * 1e-3):
            findings.flag(uuid, Verdict.QUARANTINE, f"{f.code}_native_rate", f.detail)
        row.update(trajectory_quality(record, streams["joint_state"], fk, qa, uuid, findings))
    if "gripper_state" in streams and "action.sent" in streams:
        row.update(gripper_anomalies(record, streams["gripper_state"], streams["action.sent"], fk, qa, uuid,
                                     findings))
    if "action.sent" in streams:
        row.update(shadow_discontinuities(record, streams["action.sent"], streams.get("teleop.raw"), fk, qa, uuid,
                                          findings))
        sent = streams["action.sent"]  # already read above: seq, t_event and every float column
        t_ack_host = episode_times(record, sent["t_ack"], "controller") + record.t_start
        interface = replay_interface(sent, t_ack_host, qa.max_command_age_ms * 1e-3)
        if interface.round_trip_mismatches:
            findings.flag(uuid, Verdict.REJECT, "serialization_mismatch",
                          f"{interface.round_trip_mismatches} sent commands change on the wire")
        if interface.executed_but_refused:
            findings.flag(uuid, Verdict.QUARANTINE, "refused_command_executed",
                          f"{interface.executed_but_refused} commands acknowledged by the controller although the "
                          f"interface refuses them ({interface.refused}); first at row "
                          f"{interface.first_executed_but_refused}")
        row.update({"commands": interface.messages, "unacknowledged": interface.unacknowledged,
                    "stub refusals": interface.executed_but_refused})
    return row


# Corrupted fixtures of a clean episode the native-rate replay must fail (promotion rule, demogate.validator_selftest).
REPLAY_FIXTURES = [
    Fixture("nan", "joint_state", "non_finite",
            lambda d: {"kind": "nan", "field": "position", "channel": 2} | mid(d, 0.2)),
    Fixture("inf", "action.sent", "non_finite", lambda d: {"kind": "inf", "field": "gripper_target"} | mid(d, 0.1)),
    Fixture("frozen", "gripper_state", "frozen_stream", lambda d: {"kind": "frozen", "field": "width"} | mid(d, 2.0)),
    Fixture("teleport", "joint_state", "teleport_native_rate",
            lambda d: {"kind": "teleport", "field": "position", "channel": 0, "offset": 0.3} | mid(d)),
    Fixture("velocity_spike", "joint_state", "impossible_velocity_native_rate",
            lambda d: {"kind": "velocity_spike", "field": "position", "channel": 1, "offset": 0.2} | mid(d, 1.0)),
    Fixture("sent_jump", "action.sent", "sent_discontinuity",
            lambda d: {"kind": "velocity_spike", "field": "joint_target", "channel": 1, "offset": 0.2} | mid(d, 1.0)),
    # Frozen from early on through the end: the commanded close and open both find the width held.
    Fixture("stuck_gripper", "gripper_state", "gripper_stuck",
            lambda d: {"kind": "frozen", "field": "width", "at_s": float(np.round(0.1 * d, 3))}),
]


def gate_d_episode(aligned_file: Path, store_root: Path, episode: AlignedEpisode, robot: RobotConfig, qa: QAConfig
                   ) -> EpisodeResult:
    """One episode, as an executor task: aligned, native-rate, shadow and interface replay and align's clock
    repairs; it writes nothing."""
    store = RawStore(store_root)
    uuid = episode.episode_uuid
    record = store.record(uuid)
    table = read_table(aligned_file)
    findings = Findings([uuid])
    if is_imported(record):
        # Offline replay of what the source holds; shadow and interface replay have nothing to replay.
        paths = {s.name: store.path(uuid, s.file) for s in store.stored_streams(uuid, record)}
        result = EpisodeResult(findings, imported=True,
                               rows={"replay": [replay_findings(record, paths, table, qa.teleport_mm, qa.max_gap_ms,
                                                                findings)]})
    else:
        fk = ForwardKinematics(robot.name)  # cheap after a process's first: build_cell caches the model
        result = EpisodeResult(findings, rows={"replay": [replay_episode(table, fk, qa, uuid, findings)],
                                               "raw_replay": [replay_raw(store, uuid, fk, qa, findings)]})
    clock_findings(episode, findings)
    return result


def gate_d(aligned_dir: Path, store_root: Path, robot: RobotConfig, qa: QAConfig,
           executor: ExecutorConfig | None = None):
    index = read_model(aligned_dir / "index.json", AlignedIndex)
    store = RawStore(store_root)
    uuids = [e.episode_uuid for e in index.episodes]
    findings = Findings(uuids)
    tasks = [(aligned_dir / "episodes" / e.file, Path(store_root), e, robot, qa) for e in index.episodes]
    results = map_tasks(gate_d_episode, tasks, executor or ExecutorConfig(kind="process", workers=1), stage="gate_d",
                        labels=uuids)
    tables = merge_episode_results(findings, results, ("replay", "raw_replay"))
    rows, raw_rows = tables["replay"], tables["raw_replay"]
    imported = any(r.imported for r in results)
    native = [u for u, r in zip(uuids, results) if not r.imported]
    clean = clean_episode(findings, native, REPLAY_FIXTURES)
    if clean is not None:
        fk = ForwardKinematics(robot.name)
        selftest, clean_codes = run_selftest(store, clean, REPLAY_FIXTURES,
                                             lambda view, uuid, found: replay_raw(view, uuid, fk, qa, found))
        record_selftest(findings, selftest, clean_codes, clean)
    elif native:
        findings.check("validator_selftest", False, "no clean episode to build corrupted fixtures from", blocking=True)
    if raw_rows or not imported:
        findings.check("shadow_joint_limits", all(
            r.code != "sent_outside_joint_limits" for v in findings.verdicts() for r in v.reasons),
            "every sent command lies inside the kinematic model's joint limits")
    return findings.report("D", "Replay: offline, shadow and interface replay", {"replay": rows,
                                                                                 "raw_replay": raw_rows},
                           not_applicable=not_applicable(GATE_D_NOT_APPLICABLE) if imported else [])


def main() -> None:
    params = load_params(GateDParams)
    with atomic_outputs(REPORT, SUMMARY) as (report, summary):
        result = gate_d(ALIGNED, STORE, params.robot, params.qa, params.executor)
        write_gate(result, report, summary)
    if not result.passed:
        print(f"gate_d: promotion rejected: {[c.name for c in result.checks if not c.passed and c.blocks_promotion]}",
              file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    run_stage("gate_d", main)
