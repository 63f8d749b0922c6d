import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from demogate.errors import InputError
from demogate.io import column_array, read_model, read_table, sha256_file
from demogate.recorder import CameraRegime, camera_keep_mask
from demogate.stage import load_params
from stages.capture_sim import CaptureParams
from demogate.stage import EXIT_BAD_INPUT
from tests.helpers import ROOT, edited_params, run_stage, snapshot
from demogate.video import probe_video
from schemas.raw import EpisodeRecord, SessionRecord
from schemas.streams import expected_streams


def test_session_has_blocks_operators_and_objects(tiny_project):
    session = read_model(tiny_project / "data/capture/session.json", SessionRecord)
    records = [read_model(tiny_project / f"data/capture/episodes/{u}/episode.json", EpisodeRecord)
               for b in session.blocks for u in b.episode_uuids]
    assert len({r.operator_id for r in records}) >= 2
    assert len({r.object_instance for r in records}) >= 2
    assert {c.purpose for b in session.blocks for c in b.captures} == {"calibration", "probe_open", "probe_close"}
    for block in session.blocks:
        # Every block opens and closes with a drift probe of each camera; the wrist's from known arm poses.
        probes = {(c.purpose, c.camera): c for c in block.captures if c.purpose != "calibration"}
        assert set(probes) == {(p, c) for p in ("probe_open", "probe_close") for c in ("scene", "wrist")}
        hand_eye = next(c for c in block.captures if (c.purpose, c.camera) == ("calibration", "wrist"))
        for purpose in ("probe_open", "probe_close"):
            wrist = probes[(purpose, "wrist")]
            assert wrist.target == "fixture_board" and wrist.fixture is not None
            assert wrist.robot_joint_positions == hand_eye.robot_joint_positions[:len(wrist.images)]
            assert wrist.t_host > probes[(purpose, "scene")].t_host


def test_every_stream_is_stamped_and_actions_stay_separate(tiny_project):
    episode = next((tiny_project / "data/capture/episodes").iterdir())
    record = read_model(episode / "episode.json", EpisodeRecord)
    assert {s.name for s in record.streams} == {s.name for s in expected_streams(record.joint_names, {
        k: 1 for k in ("device", "control", "joint_state", "gripper", "force", "camera")})}
    for spec in record.streams:
        table = read_table(episode / spec.file)
        for col in ("seq", "t_event", "t_arrival", "clock_domain"):
            assert col in table.column_names, (spec.name, col)
        assert set(column_array(table, "clock_domain").tolist()) == {spec.clock_domain}
    mapped = column_array(read_table(episode / "action.mapped.parquet"), "joint_target")
    sent = column_array(read_table(episode / "action.sent.parquet"), "joint_target")
    delta = column_array(read_table(episode / "action.sent.parquet"), "projection_delta")
    np.testing.assert_allclose(sent - mapped, delta, atol=1e-9)
    raw = column_array(read_table(episode / "teleop.raw.parquet"), "axes")
    assert raw.shape[1] == 6 and mapped.shape[1] == record.dof


def test_cameras_are_real_videos_with_drops_as_sequence_gaps(tiny_project):
    episode = next((tiny_project / "data/capture/episodes").iterdir())
    record = read_model(episode / "episode.json", EpisodeRecord)
    for camera in record.cameras:
        n, w, h, _ = probe_video(episode / camera.video_file)
        table = read_table(episode / f"{camera.stream}.parquet")
        assert n == table.num_rows and (w, h) == (camera.width, camera.height)
        seq = column_array(table, "seq")
        assert np.all(np.diff(seq) >= 1)


def test_ground_truth_is_kept_apart(tiny_project):
    truths = [p for p in (tiny_project / "data/capture_truth").glob("*.json") if p.name != "session.json"]
    assert truths and not list((tiny_project / "data/capture").rglob("*truth*"))
    truth = json.loads(truths[0].read_text())
    assert {"clocks", "outcome", "cameras"} <= set(truth)
    session = json.loads((tiny_project / "data/capture_truth/session.json").read_text())
    block = next(iter(session["cameras_by_block"].values()))
    camera = block["scene"]
    assert np.array(camera["K"]).shape == (3, 3) and np.array(camera["T_world_camera"]).shape == (4, 4)
    # The wrist bracket's true hand-eye: per block, and at every wrist probe.
    assert np.array(block["wrist"]["T_gripper_camera"]).shape == (4, 4) and block["wrist_mount"]["offset_mm"]
    wrist_probes = [c for k, c in block["captures"].items() if k.endswith("_wrist") and "probe" in k]
    assert len(wrist_probes) == 2 and all(np.array(c["T_gripper_camera"]).shape == (4, 4) for c in wrist_probes)
    poses = truth["poses"]
    assert len(poses["t"]) == len(poses["peg_pos_world"]) > 10 and np.all(np.diff(poses["t"]) > 0)


REGIMES = {"healthy": (0.026, 0.25), "congested": (0.27, 0.95)}


@pytest.mark.parametrize("name", sorted(REGIMES))
def test_camera_regimes_reproduce_the_measured_link_statistics(name):
    """Seed 001: ~2.6% drops with ~100 ms gaps when healthy; ~27% with gaps up to ~900 ms when congested."""
    regime = CameraRegime(**yaml.safe_load((ROOT / f"conf/capture/camera_regime/{name}.yaml").read_text()))
    keep = camera_keep_mask(np.random.default_rng(0), 20000, regime)
    fraction, max_gap = 1 - keep.mean(), np.diff(np.flatnonzero(keep)).max() * 0.05
    target, gap_limit = REGIMES[name]
    assert abs(fraction - target) < 0.2 * target
    assert max_gap <= gap_limit
    if name == "congested":
        assert max_gap >= 0.5


@pytest.mark.parametrize("edit,key", [
    (lambda p: p["capture"]["rates_hz"].update(camera=1000.0), "capture.rates_hz.camera"),
    (lambda p: p["task"].update(hole_clearance_mm=-1.0), "task.hole_clearance_mm"),
    (lambda p: p["robot"].update(name="kuka"), "robot.name"),
    (lambda p: p["capture"]["camera_regime"].update(drop_probability=1.5), "capture.camera_regime.drop_probability"),
    (lambda p: p["capture"].update(object_instances=["peg_missing"]), "capture.object_instances"),
    (lambda p: p["capture"].update(roster=["op_alice", "op_nobody"]), "capture.roster"),
    (lambda p: p["capture"]["camera_regime"].update(decode_ms=-1.0), "capture.camera_regime.decode_ms"),
])
def test_impossible_configs_are_refused_naming_the_key(tmp_path, edit, key):
    path = edited_params(tmp_path, edit)
    with pytest.raises(InputError) as err:
        load_params(CaptureParams, path)
    assert key in str(err.value)


def test_default_session_has_three_operators_with_distinct_habits():
    cfg = load_params(CaptureParams, ROOT / "params.yaml").capture
    assert len(cfg.roster) >= 3
    habits = {tuple(cfg.operators[o].model_dump().values()) for o in cfg.roster}
    assert len(habits) == len(cfg.roster)


def test_camera_delivery_keeps_decode_delay_as_its_own_term(tiny_project):
    truth_file = next(p for p in (tiny_project / "data/capture_truth").glob("*.json") if p.name != "session.json")
    cameras = json.loads(truth_file.read_text())["cameras"]
    regime = yaml.safe_load((ROOT / "conf/capture/camera_regime/healthy.yaml").read_text())
    for name, camera in cameras.items():
        terms = camera["latency_terms_ms"]
        assert terms["decode"] == regime["decode_ms"] > 0 and terms["transport"] == regime["transport_ms"]
        # The realised decode delays average the configured mean plus its exponential tail.
        expected = (regime["decode_ms"] + regime["decode_jitter_ms"]) * 1e-3
        assert abs(camera["decode_delay_s_mean"] - expected) < 0.5e-3, name
        assert len(camera["dropped_seq"]) == camera["frames_dropped"]


def test_coverage_table_lists_cells_and_empty_cells(tiny_project):
    coverage = json.loads((tiny_project / "data/capture/coverage.json").read_text())
    assert sum(c["episodes"] for c in coverage["cells"].values()) == len(list((tiny_project / "data/capture/episodes").iterdir()))
    assert coverage["axes"][0] == "operator" and isinstance(coverage["empty_cells"], list)


def file_digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("kind,workers", [("process", 1), pytest.param("ray", 2, marks=pytest.mark.slow)])
def test_same_config_and_seed_give_byte_identical_raw_records_whichever_executor_runs_them(tiny_project, tmp_path,
                                                                                            kind, workers):
    """The tiny session was captured by the stage on the default local pool (2 workers); one worker and a
    local Ray cluster must write the same bytes, raw session and ground truth alike. (Ray is slow: a fresh
    worker process per task, ~2 min here under load.)"""
    from demogate.executor import ExecutorConfig
    from stages.capture_sim import capture_session

    params = load_params(CaptureParams, tiny_project / "params.yaml")
    assert params.executor.kind == "process" and params.executor.workers == 2
    params = params.model_copy(update={"executor": ExecutorConfig(kind=kind, workers=workers)})
    capture_session(params, tmp_path / "capture", tmp_path / "capture_truth")
    for name in ("capture", "capture_truth"):
        reference = file_digests(tiny_project / "data" / name)
        assert file_digests(tmp_path / name) == reference
        assert len(reference) > (20 if name == "capture" else 2)


def test_render_and_encode_spans_share_out_the_wall_time_waited_on_the_tasks():
    from demogate.timing import recording, record_task_spans

    with recording() as timings:
        # Two tasks of 4 s each, run in parallel within 5 s of wall time: 5 of 8 task seconds rendered.
        record_task_spans(5.0, [{"task": 4.0, "simulate_render": 2.0, "video_encode": 1.0},
                                {"task": 4.0, "simulate_render": 3.0}], ("simulate_render", "video_encode"))
    assert timings.spans == pytest.approx({"simulate_render": 5.0 * 5 / 8, "video_encode": 5.0 * 1 / 8})


def test_the_summary_says_how_long_the_stage_waited_on_rendering_and_encoding(tiny_project):
    timings = json.loads((tiny_project / "summaries/capture_sim.json").read_text())["timings"]
    assert timings["simulate_render_s"] > 0 and timings["video_encode_s"] > 0
    assert timings["simulate_render_s"] + timings["video_encode_s"] < timings["total_s"]


def test_a_failing_task_fails_the_stage_and_leaves_the_outputs_untouched(project_copy):
    """A fixture the scene camera cannot see is refused by the calibration-capture task, in its worker:
    the stage exits naming the key, and the previous session stays as it was."""
    import yaml

    path = project_copy / "params.yaml"
    params = yaml.safe_load(path.read_text())
    params["capture"].update(roster=params["capture"]["roster"][:1], object_instances=["peg_square_20"])
    params["capture"]["calibration"]["fixture"]["centre_m"] = [3.0, 3.0, 0.06]
    path.write_text(yaml.safe_dump(params))
    outputs = [project_copy / "data/capture", project_copy / "data/capture_truth",
               project_copy / "summaries/capture_sim.json"]
    before = snapshot(outputs)
    proc = run_stage(project_copy, "capture_sim", check=False)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr[-3000:]
    assert "capture_sim: error: params.yaml: capture.calibration.fixture: fixture board not fully visible" in proc.stderr
    assert snapshot(outputs) == before
    assert not [p for p in (project_copy / "data").iterdir() if p.name.startswith(".capture")]  # no staging left


@pytest.mark.parametrize("scenario,expected_states,event", [
    ({"intervention": {}}, ["POLICY_AUTONOMOUS", "INTERVENTION_REQUESTED", "HUMAN_RECOVERY", "HUMAN_CORRECTION",
                            "RETURN_PENDING"], None),
    ({"controller_stall": [1.0, 0.2]}, ["HUMAN_DEMO", "EPISODE_TERMINATED"], "watchdog"),
    ({"protective_stop_at_s": 13.5}, ["HUMAN_DEMO", "PROTECTIVE_STOP"], "protective_stop"),
])
def test_scripted_incidents_are_recorded_and_validate(tmp_path, scenario, expected_states, event):
    from demogate.validate import validate_episode
    from stages.capture_sim import plan_episodes, simulate_and_record

    cfg = load_params(CaptureParams, edited_params(
        tmp_path, lambda p: p["capture"].update(scenarios=[{"episode": 0, **scenario}])))
    item = plan_episodes(cfg)[0]
    truth = simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    record, _samples, _frames = validate_episode(tmp_path / "capture/episodes" / item["uuid"])
    states = [t.to_state.value for t in record.authority_transitions]
    assert states[: len(expected_states)] == expected_states
    assert states[-1] == "EPISODE_TERMINATED"
    if event:
        assert event in {e.kind.value for e in record.safety_events}
    if "intervention" in scenario:
        assert truth["policy_actions_after_request"] > 0
        owners = set(column_array(read_table(tmp_path / "capture/episodes" / item["uuid"] / "action.sent.parquet"),
                                  "owner").tolist())
        assert owners >= {"human", "policy"}
    if "protective_stop_at_s" in scenario:  # after the release: a stop inside a successful episode
        assert record.outcome.termination == "stop" and record.evaluation.success


def test_injected_faults_land_in_the_raw_record_and_in_the_ground_truth(tmp_path):
    from demogate.video import VideoError
    from stages.capture_sim import plan_episodes, simulate_and_record

    faults = [
        {"kind": "teleport", "episode": 0, "stream": "joint_state", "field": "position", "channel": 0,
         "offset": 0.3, "at_s": 6.0},
        {"kind": "nan", "episode": 0, "stream": "force", "field": "wrench", "at_s": 7.0, "duration_s": 0.2},
        {"kind": "sign_flip", "episode": 0, "stream": "teleop.raw", "field": "axes", "channel": 1, "at_s": 3.0},
        {"kind": "truncated_video", "episode": 0, "stream": "camera.wrist", "keep_fraction": 0.5},
        {"kind": "missing_modality", "episode": 0, "stream": "camera.scene"},
        {"kind": "sign_flip", "episode": 1, "stream": "teleop.raw", "field": "axes", "channel": 0, "at_s": 1.0},
    ]
    cfg = load_params(CaptureParams, edited_params(tmp_path, lambda p: p["capture"].update(faults=faults)))
    item = plan_episodes(cfg)[0]
    truth = simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    episode = tmp_path / "capture/episodes" / item["uuid"]
    assert [i["kind"] for i in truth["injections"]].count("sign_flip") == 1  # episode 1's fault stays there
    assert {i["kind"] for i in truth["injections"]} == {"teleport", "nan", "sign_flip", "truncated_video",
                                                        "missing_modality"}
    wrench = column_array(read_table(episode / "force.parquet"), "wrench")
    nan_rows = np.flatnonzero(np.isnan(wrench).any(axis=1))
    record = next(i for i in truth["injections"] if i["kind"] == "nan")
    assert nan_rows.tolist() == list(range(record["first_row"], record["last_row"] + 1))
    assert not (episode / "camera.scene.mp4").exists() and not (episode / "camera.scene.parquet").exists()
    assert "scene" in {c.name for c in read_model(episode / "episode.json", EpisodeRecord).cameras}
    with pytest.raises(VideoError):
        probe_video(episode / "camera.wrist.mp4")


def test_timing_faults_land_in_a_recorded_episode(tmp_path):
    """Clock offset and jump, drops and reordering: each changes the raw record where its truth says."""
    from stages.capture_sim import plan_episodes, simulate_and_record

    faults = [
        {"kind": "clock_offset", "episode": 0, "stream": "camera.scene", "shift_s": 0.333},
        {"kind": "clock_jump", "episode": 0, "stream": "joint_state", "at_s": 6.0, "shift_s": 0.25},
        {"kind": "frame_drop", "episode": 0, "stream": "camera.wrist", "at_s": 4.0, "duration_s": 0.6},
        {"kind": "reorder", "episode": 0, "stream": "action.sent", "at_s": 3.0, "duration_s": 0.5},
    ]
    clean_cfg = load_params(CaptureParams, edited_params(tmp_path / "clean", lambda p: None))
    cfg = load_params(CaptureParams, edited_params(tmp_path, lambda p: p["capture"].update(faults=faults)))
    item = plan_episodes(cfg)[0]
    truth = simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    simulate_and_record(clean_cfg, item, 100.0, tmp_path / "clean_capture")
    faulty, clean = (root / "episodes" / item["uuid"] for root in (tmp_path / "capture", tmp_path / "clean_capture"))
    injected = {i["kind"]: i for i in truth["injections"]}
    assert set(injected) == {f["kind"] for f in faults}

    def col(root, stream, name):
        return column_array(read_table(root / f"{stream}.parquet"), name)

    # Frame drops are random per run of the link model, so compare the frames both runs delivered, by seq.
    seq_f, seq_c = col(faulty, "camera.scene", "seq"), col(clean, "camera.scene", "seq")
    both, i_f, i_c = np.intersect1d(seq_f, seq_c, return_indices=True)
    assert len(both) > 100
    np.testing.assert_allclose(col(faulty, "camera.scene", "t_event")[i_f] - col(clean, "camera.scene", "t_event")[i_c],
                               0.333)
    jump = col(faulty, "joint_state", "t_event") - col(clean, "joint_state", "t_event")
    first = injected["clock_jump"]["first_row"]
    assert np.all(jump[:first] == 0) and np.allclose(jump[first:], 0.25)
    lost = set(range(truth["cameras"]["wrist"]["frames_rendered"])) - set(col(faulty, "camera.wrist", "seq").tolist())
    assert set(range(injected["frame_drop"]["first_row"], injected["frame_drop"]["last_row"] + 1)) <= lost
    assert probe_video(faulty / "camera.wrist.mp4")[0] == len(col(faulty, "camera.wrist", "seq"))
    assert np.any(np.diff(col(faulty, "action.sent", "t_arrival")) < 0)
    assert np.all(np.diff(col(clean, "action.sent", "t_arrival")) > 0)


@pytest.mark.parametrize("robot", sorted(p.stem for p in (ROOT / "conf/robot").glob("*.yaml")))
def test_every_robot_config_records_an_episode_that_validates(tmp_path, robot):
    from demogate.validate import validate_episode
    from stages.capture_sim import plan_episodes, simulate_and_record

    robot_cfg = yaml.safe_load((ROOT / f"conf/robot/{robot}.yaml").read_text())
    cfg = load_params(CaptureParams, edited_params(tmp_path, lambda p: p.update(robot=robot_cfg)))
    item = plan_episodes(cfg)[0]
    truth = simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    record, samples, frames = validate_episode(tmp_path / "capture/episodes" / item["uuid"])
    assert record.robot == robot and record.dof == robot_cfg["dof"]
    assert truth["outcome"]["success"] and record.evaluation.success
    assert frames["wrist"] == samples["camera.wrist"] > 100
