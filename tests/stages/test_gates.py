"""Gates A-D: each detector fires on its defect and stays quiet on the clean tiny run."""

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from demogate.clocks import episode_times
from demogate.executor import ExecutorConfig
from demogate.gatekit import write_gate
from demogate.io import read_model, table_from_columns
from demogate.raw_replay import load_stream
from demogate.rawstore import RawStore
from demogate.stage import load_params
from schemas.common import Verdict
from schemas.gates import GateReport
from stages import gate_a, gate_b, gate_c, gate_d
from stages.gate_d import mode_transitions
from tests.helpers import run_stage


def _report(project, gate):
    return read_model(project / f"reports/gates/gate_{gate}.json", GateReport)


def _codes(report):
    return {r.code for v in report.episodes for r in v.reasons}


def test_clean_run_passes_every_gate(tiny_project):
    for gate in "abcde":
        report = _report(tiny_project, gate)
        assert report.passed and all(c.passed for c in report.checks), (gate, report.checks)
    # The quiet case of the corruption suite: no gate gives a clean episode anything but pass.
    false_verdicts = {(gate, v.episode_uuid[:8], tuple(r.code for r in v.reasons))
                      for gate in "abcd" for v in _report(tiny_project, gate).episodes if v.verdict != Verdict.PASS}
    assert not false_verdicts


def test_gate_a_golden_samples_and_matrix(tiny_project):
    report = _report(tiny_project, "a")
    names = {c.name for c in report.checks}
    assert {"sign_and_ordering", "saturation_below", "saturation_at", "saturation_beyond", "round_trip_rot6d"} <= names
    assert report.tables["owner_rate_deadline_failure"] and report.tables["action_dictionary"]


def test_gate_a_rejects_an_episode_without_calibration_epoch(project_copy):
    path = project_copy / "data/calibration/registry.json"
    registry = json.loads(path.read_text())
    victim = registry["links"][0]["episode_uuid"]
    registry["links"] = registry["links"][1:]
    path.write_text(json.dumps(registry))
    run_stage(project_copy, "gate_a")
    verdict = _report(project_copy, "a").verdict_of(victim)
    assert verdict.verdict == Verdict.REJECT and verdict.reasons[0].code == "no_calibration_epoch"


def test_gate_a_rejects_a_sign_flipped_device_axis_by_replaying_the_mapper(project_copy):
    manifest = json.loads((project_copy / "data/raw_store/manifest.json").read_text())
    entry = manifest["episodes"][0]
    digest = entry["files"]["teleop.raw.parquet"]
    path = project_copy / "data/raw_store/objects" / digest[:2] / digest
    path.chmod(0o644)
    table = pq.read_table(path)
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    axes = np.stack(columns["axes"])
    axes[len(axes) // 3:, 1] *= -1.0  # the device's y axis reads backwards from a third of the way in
    columns["axes"] = axes
    pq.write_table(table_from_columns(columns), path)
    run_stage(project_copy, "gate_a")
    report = _report(project_copy, "a")
    assert report.verdict_of(entry["episode_uuid"]).verdict == Verdict.REJECT
    assert "mapping_mismatch" in {r.code for r in report.verdict_of(entry["episode_uuid"]).reasons}
    others = [v for v in report.episodes if v.episode_uuid != entry["episode_uuid"]]
    assert others and all(v.verdict == Verdict.PASS for v in others)
    rows = report.tables["mapping_replay"]
    assert all(r["replay max mm"] < 1e-4 for r in rows if r["episode"] != entry["episode_uuid"][:8])


def _edit_stored_record(project, edit):
    """Corrupt the stored copy (a test of the gate, so the store's immutability is bypassed on purpose)."""
    manifest = json.loads((project / "data/raw_store/manifest.json").read_text())
    entry = manifest["episodes"][0]
    digest = entry["files"]["episode.json"]
    path = project / "data/raw_store/objects" / digest[:2] / digest
    path.chmod(0o644)
    record = json.loads(path.read_text())
    edit(record)
    path.write_text(json.dumps(record))
    return entry["episode_uuid"]


def test_gate_b_rejects_a_broken_authority_chain(project_copy):
    def drop_start(record):
        record["authority_transitions"] = record["authority_transitions"][1:]

    victim = _edit_stored_record(project_copy, drop_start)
    run_stage(project_copy, "gate_b")
    report = _report(project_copy, "b")
    assert report.verdict_of(victim).verdict == Verdict.REJECT
    assert "authority_unreconstructable" in _codes(report)
    others = [v for v in report.episodes if v.episode_uuid != victim]
    assert all(v.verdict == Verdict.PASS for v in others)


def test_gate_c_quarantines_a_failed_closing_probe(project_copy):
    path = project_copy / "data/calibration/registry.json"
    registry = json.loads(path.read_text())
    registry["quarantined_episodes"] = [registry["links"][0]["episode_uuid"]]
    for probe in registry["probes"]:
        if probe["purpose"] == "probe_close":
            probe["passed"] = False
    path.write_text(json.dumps(registry))
    run_stage(project_copy, "gate_c")
    report = _report(project_copy, "c")
    assert "closing_probe_failed" in _codes(report)
    assert not next(c for c in report.checks if c.name == "closing_drift_probe").passed


def test_gate_d_finds_a_single_frame_teleport(project_copy):
    index = json.loads((project_copy / "data/aligned/index.json").read_text())
    episode = index["episodes"][0]
    path = project_copy / "data/aligned/episodes" / episode["file"]
    table = pq.read_table(path)
    q = np.stack(table.column("joint_state.position").to_numpy(zero_copy_only=False))
    q[len(q) // 2, 0] += 0.5  # one frame 0.5 rad off on the base joint: tens of cm at the TCP
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    columns = {k: (np.stack(v) if v.dtype == object and k != "clock_domain" else v) for k, v in columns.items()}
    columns["joint_state.position"] = q
    pq.write_table(table_from_columns(columns), path)
    run_stage(project_copy, "gate_d")
    report = _report(project_copy, "d")
    codes = {r.code for r in report.verdict_of(episode["episode_uuid"]).reasons}
    assert "teleport" in codes and "impossible_velocity" in codes
    assert report.verdict_of(episode["episode_uuid"]).verdict == Verdict.QUARANTINE


def _rewrite_stored_stream(project, stream_file, edit):
    """Rewrite one stored raw table of the first episode (bypassing the store's read-only bit on purpose)."""
    manifest = json.loads((project / "data/raw_store/manifest.json").read_text())
    entry = manifest["episodes"][0]
    digest = entry["files"][stream_file]
    path = project / "data/raw_store/objects" / digest[:2] / digest
    path.chmod(0o644)
    table = pq.read_table(path)
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    columns = {k: (np.stack(v) if v.dtype == object and isinstance(v[0], np.ndarray) else np.array(v))
               for k, v in columns.items()}
    edit(columns)
    pq.write_table(table_from_columns(columns), path)
    return entry["episode_uuid"]


def test_clean_run_has_no_native_rate_or_interface_findings(tiny_project):
    report = _report(tiny_project, "d")
    raw_codes = {"non_finite", "frozen_stream", "teleport_native_rate", "impossible_velocity_native_rate",
                 "serialization_mismatch", "refused_command_executed"}
    assert not raw_codes & _codes(report)
    assert all(row["stub refusals"] == 0 and row["commands"] > 100 for row in report.tables["raw_replay"])


def test_gate_d_finds_a_spike_between_camera_frames_at_the_native_rate(project_copy):
    def spike(columns):
        q = columns["position"]
        q[len(q) // 2 + 1, 0] += 0.3  # 100 Hz joint stream, 20 Hz camera: an odd row lies between frames
    victim = _rewrite_stored_stream(project_copy, "joint_state.parquet", spike)
    run_stage(project_copy, "gate_d")
    codes = {r.code for r in _report(project_copy, "d").verdict_of(victim).reasons}
    assert {"teleport_native_rate", "impossible_velocity_native_rate"} <= codes


def test_gate_d_finds_a_frozen_force_sensor_and_nan(project_copy):
    def stick(columns):
        w = columns["wrench"]
        w[200:260] = w[200]
        w[400, 2] = np.nan
    victim = _rewrite_stored_stream(project_copy, "force.parquet", stick)
    run_stage(project_copy, "gate_d")
    verdict = _report(project_copy, "d").verdict_of(victim)
    assert {"frozen_stream", "non_finite"} <= {r.code for r in verdict.reasons}
    assert verdict.verdict == Verdict.QUARANTINE


def test_gate_d_finds_commands_executed_past_their_deadline(project_copy):
    def late(columns):
        columns["t_ack"][300:305] = columns["t_ack"][300:305] + 0.5  # acked half a second late
    victim = _rewrite_stored_stream(project_copy, "action.sent.parquet", late)
    run_stage(project_copy, "gate_d")
    codes = {r.code for r in _report(project_copy, "d").verdict_of(victim).reasons}
    assert "refused_command_executed" in codes


TRAJECTORY_CODES = {"low_straightness", "high_frequency_rms", "gripper_width_out_of_range", "gripper_stuck",
                    "gripper_chatter", "sent_discontinuity", "transition_jump"}


def test_clean_run_has_no_trajectory_gripper_or_shadow_findings(tiny_project):
    report = _report(tiny_project, "d")
    assert not TRAJECTORY_CODES & _codes(report)
    for row in report.tables["raw_replay"]:
        assert row["TCP straightness"] >= 0.9 and row["TCP HF RMS mm"] < 0.5
        assert row["gripper commands"] >= 2 and row["peak sent step / speed limit"] < 0.6
        assert row["peak transition jump mm"] < 5.0
    selftest = {c.name: c.passed for c in report.checks if c.name.startswith("validator_selftest.")}
    assert selftest["validator_selftest.sent_jump"] and selftest["validator_selftest.stuck_gripper"]


def test_gate_d_marks_a_trembling_path_conditional(project_copy):
    def tremble(columns):
        q = columns["position"]
        t = np.arange(len(q)) / 100.0
        q[:, 0] += 0.01 * np.sin(2 * np.pi * 12.0 * t)  # ~5 mm at the TCP, 12 Hz: far above a hand's motion
    victim = _rewrite_stored_stream(project_copy, "joint_state.parquet", tremble)
    run_stage(project_copy, "gate_d")
    verdict = _report(project_copy, "d").verdict_of(victim)
    assert {r.code for r in verdict.reasons} == {"low_straightness", "high_frequency_rms"}
    assert verdict.verdict == Verdict.CONDITIONAL


def test_gate_d_finds_an_impossible_width_and_a_chattering_command(project_copy):
    def widen(columns):
        columns["width"][20:23] = 0.095  # a Panda opens 80 mm

    def chatter(columns):
        g = columns["gripper_target"]
        g[100:160] = (np.arange(60) // 8) % 2  # open/close every 0.16 s for 1.2 s
    victim = _rewrite_stored_stream(project_copy, "gripper_state.parquet", widen)
    _rewrite_stored_stream(project_copy, "action.sent.parquet", chatter)
    run_stage(project_copy, "gate_d")
    verdict = _report(project_copy, "d").verdict_of(victim)
    reasons = {r.code: r.detail for r in verdict.reasons}
    assert {"gripper_width_out_of_range", "gripper_chatter"} <= set(reasons)
    assert "3 samples" in reasons["gripper_width_out_of_range"]
    assert verdict.verdict == Verdict.QUARANTINE


def test_gate_d_finds_a_gripper_that_never_follows_its_command(project_copy):
    def hold_open(columns):
        w = columns["width"]
        # Still noisy (not a frozen sensor), but open throughout: the close and the open are never followed.
        w[:] = 0.08 - np.abs(np.random.default_rng(3).normal(0, 2e-4, len(w)))
    victim = _rewrite_stored_stream(project_copy, "gripper_state.parquet", hold_open)
    run_stage(project_copy, "gate_d")
    reasons = {r.code: r.detail for r in _report(project_copy, "d").verdict_of(victim).reasons}
    assert set(reasons) == {"gripper_stuck"} and reasons["gripper_stuck"].startswith("2 of 2")


def _first_mode_change(project):
    """Episode time of the first episode's first device-mode change, from its stored teleop.raw."""
    store = RawStore(project / "data/raw_store")
    uuid = store.manifest.episodes[0].episode_uuid
    record = store.record(uuid)
    spec = record.stream("teleop.raw")
    teleop = load_stream(store.path(uuid, spec.file), spec, ("mode", "clutch"))
    name, t = next(item for item in mode_transitions(record, teleop) if item[0].startswith("device mode"))
    return record, name, t


def test_gate_d_finds_a_sent_jump_at_a_mode_transition(project_copy):
    record, name, t_transition = _first_mode_change(project_copy)

    def bump(columns):
        row = int(np.searchsorted(episode_times(record, columns["t_event"], "host"), t_transition))
        # 0.025 rad on the shoulder in one 20 ms period is within its 2 rad/s limit, but ~15 mm at the TCP.
        columns["joint_target"][row:, 1] += 0.025
    victim = _rewrite_stored_stream(project_copy, "action.sent.parquet", bump)
    run_stage(project_copy, "gate_d")
    reasons = {r.code: r.detail for r in _report(project_copy, "d").verdict_of(victim).reasons}
    assert "transition_jump" in reasons and name in reasons["transition_jump"]
    assert "sent_discontinuity" not in reasons


def test_gate_d_finds_a_sent_step_beyond_the_joint_speed_limit(project_copy):
    def leap(columns):
        columns["joint_target"][50:, 3] += 0.1  # 0.1 rad in 20 ms: 5 rad/s against a 2 rad/s limit
    victim = _rewrite_stored_stream(project_copy, "action.sent.parquet", leap)
    run_stage(project_copy, "gate_d")
    reasons = {r.code: r.detail for r in _report(project_copy, "d").verdict_of(victim).reasons}
    assert "sent_discontinuity" in reasons and "worst joint4" in reasons["sent_discontinuity"]


def test_gate_b_reconstructs_the_timeline_and_rejects_a_command_with_the_wrong_owner(project_copy):
    report = _report(project_copy, "b")
    kinds = {row["kind"] for row in report.tables["timeline"]}
    assert {"transition", "clutch_engaged"} <= kinds
    assert all(row["deadline misses"] == 0 for row in report.tables["streams"])

    def usurp(columns):
        columns["owner"][len(columns["owner"]) // 2] = "policy"  # a policy command inside a human demo
    victim = _rewrite_stored_stream(project_copy, "action.sent.parquet", usurp)
    run_stage(project_copy, "gate_b")
    verdict = _report(project_copy, "b").verdict_of(victim)
    assert verdict.verdict == Verdict.REJECT and "authority_owner_mismatch" in {r.code for r in verdict.reasons}


def test_gate_c_rejects_a_stop_hidden_inside_a_success(project_copy):
    def hide_stop(record):
        record["safety_events"].append({"kind": "protective_stop", "t_event": record["t_end"] - 1.0,
                                        "sent_seq": 3, "code": "force_limit", "detail": "injected"})
        record["outcome"]["termination"] = "success"

    victim = _edit_stored_record(project_copy, hide_stop)
    run_stage(project_copy, "gate_c")
    verdict = _report(project_copy, "c").verdict_of(victim)
    assert verdict.verdict == Verdict.REJECT
    assert "stop_hidden_in_success" in {r.code for r in verdict.reasons}


def test_gate_c_rejects_evaluator_operator_disagreement(project_copy):
    def disagree(record):
        record["outcome"]["operator_success"] = not record["evaluation"]["success"]

    victim = _edit_stored_record(project_copy, disagree)
    run_stage(project_copy, "gate_c")
    report = _report(project_copy, "c")
    assert {r.code for r in report.verdict_of(victim).reasons} == {"evaluator_operator_disagree"}
    assert all(v.verdict == Verdict.PASS for v in report.episodes if v.episode_uuid != victim)


def test_gate_c_checks_the_bounded_block_envelope(project_copy):
    report = _report(project_copy, "c")
    assert any(row["bounded"] for row in report.tables["continuity"])

    def shrink(record):
        record["safety_limits"]["workspace_max_m"] = [0.31, 0.0, 0.1]  # far tighter than what was commanded

    victim = _edit_stored_record(project_copy, shrink)
    run_stage(project_copy, "gate_c")
    verdict = _report(project_copy, "c").verdict_of(victim)
    assert "outside_safety_envelope" in {r.code for r in verdict.reasons}


def _rerun_gates(executor, out_dir: Path):
    """Each gate's core on the tiny run's inputs, written as its stage writes it: (report, summary) bytes."""
    a = load_params(gate_a.GateAParams)
    assert a.executor.kind == "process" and a.executor.workers == 2  # the fixture ran the default pool
    reports = {
        "a": gate_a.gate_a(gate_a.STORE, gate_a.REGISTRY, a.robot, a.qa, executor),
        "b": gate_b.gate_b(gate_b.STORE, a.qa, executor),
        "c": gate_c.gate_c(gate_c.STORE, gate_c.REGISTRY, a.robot, a.qa, executor),
        "d": gate_d.gate_d(gate_d.ALIGNED, gate_d.STORE, a.robot, a.qa, executor),
    }
    out = {}
    for gate, report in reports.items():
        report_file, summary_file = out_dir / f"gate_{gate}.json", out_dir / f"summary_{gate}.json"
        write_gate(report, report_file, summary_file)
        out[gate] = (report_file.read_bytes(), summary_file.read_bytes())
    return out


@pytest.mark.parametrize("kind,workers", [("process", 1), ("ray", 2)])
def test_gate_reports_are_byte_identical_across_executors_and_worker_counts(tiny_project, tmp_path, monkeypatch,
                                                                           kind, workers):
    """Gates A-D ran their episodes on the default local pool (2 workers); inline and a Ray cluster agree."""
    monkeypatch.chdir(tiny_project)  # the stages' own relative paths: the reports name files as main() does
    executor = ExecutorConfig(kind=kind, workers=workers)
    if kind == "ray":
        import ray

        # One cluster for the four gates (each map finds it running and leaves it): ~10 s per start saved.
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        try:
            reruns = _rerun_gates(executor, tmp_path)
        finally:
            ray.shutdown()
    else:
        reruns = _rerun_gates(executor, tmp_path)
    for gate, (report, summary) in reruns.items():
        assert report == (tiny_project / f"reports/gates/gate_{gate}.json").read_bytes(), gate
        assert summary == (tiny_project / f"summaries/gate_{gate}.json").read_bytes(), gate
        assert json.loads(report)["episodes"], gate  # every gate judged the run's episodes
