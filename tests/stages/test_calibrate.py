"""calibrate against capture_sim's ground truth: epochs, accuracy beside the noise floor, drift quarantine
of the scene and the wrist camera, and source intrinsics of imported recordings.

Thresholds, at the default calibration-capture resolution (5x the 96x96 stream: 480x480, the sensor's
native resolution; at 96x96 the fixture board is not even detected):
scene-camera extrinsics < 1 mm / 0.1 deg, wrist hand-eye < 2 mm / 0.2 deg, focal length < 1 %,
principal point < 0.5 stream px. `python -m benchmarks.calibration_accuracy` prints the figures.
"""

import json
import re

import numpy as np
import pytest

from benchmarks.calibration_accuracy import accuracy
from demogate import calibration as cal
from demogate.io import read_model
from schemas.calibration import CalibrationRegistry
from tests.helpers import compose_params, copy_project, run_stage

ENTITIES = {"camera.scene.intrinsics", "camera.scene.extrinsics", "camera.wrist.intrinsics", "camera.wrist.hand_eye"}
# A loose clamp in the only block of a 4-episode session: the mount creeps 0.8 mm and 0.08 deg a minute,
# so the 1 mm / 0.1 deg probe limits are crossed about 75 s after the extrinsics capture, mid-block.
LOOSE = {"drift_mm_per_min": 0.8, "drift_deg_per_min": 0.08}
# The same clamp on the wrist camera's bracket: the hand-eye creeps from the hand-eye capture on.
LOOSE_OVERRIDE = "[{block:0,drift_mm_per_min:%s,drift_deg_per_min:%s}]" % (LOOSE["drift_mm_per_min"],
                                                                          LOOSE["drift_deg_per_min"])


def _registry(project) -> CalibrationRegistry:
    return read_model(project / "data/calibration/registry.json", CalibrationRegistry)


def _truth(project) -> dict:
    return json.loads((project / "data/capture_truth/session.json").read_text())["cameras_by_block"]


@pytest.fixture(scope="module")
def figures(tiny_project) -> list[dict]:
    return accuracy(tiny_project)


def _one_block_project(base, mount_key: str):
    """A one-block, 4-episode session whose `mount_key` camera mount has a loose clamp."""
    project = copy_project(base / "project")
    compose_params(project, ["experiment=tiny", "capture.roster=[op_alice]", "capture.object_instances=[peg_square_20]",
                             "capture.episodes_per_cell=4",
                             f"capture.calibration.{mount_key}.loose_blocks={LOOSE_OVERRIDE}"])
    for stage in ("capture_sim", "ingest", "calibrate"):
        run_stage(project, stage)
    return project


@pytest.fixture(scope="module")
def loose_mount_project(tmp_path_factory):
    return _one_block_project(tmp_path_factory.mktemp("loose"), "mount")


@pytest.fixture(scope="module")
def loose_wrist_project(tmp_path_factory):
    return _one_block_project(tmp_path_factory.mktemp("loose_wrist"), "wrist_mount")


def _trend(registry: CalibrationRegistry, camera: str):
    (trend,) = [d for d in registry.drift if d.camera == camera]
    return trend


def _probe(registry: CalibrationRegistry, camera: str, purpose: str):
    (probe,) = [p for p in registry.probes if (p.camera, p.purpose) == (camera, purpose)]
    return probe


def _assert_quarantine_follows_the_true_crossing(trend, block: dict, mount: dict, t_epoch: float, tolerance_s: float):
    """The estimated crossing lies near the true one (the mount's creep since the epoch's capture reaching
    the 1 mm / 0.1 deg limits), and exactly the episodes still running after it are quarantined."""
    rates = (mount["drift_mm_per_min"], mount["drift_deg_per_min"])
    assert rates == (LOOSE["drift_mm_per_min"], LOOSE["drift_deg_per_min"]) and t_epoch > mount["t_mount"]
    t_true = t_epoch + 60.0 * min(1.0 / rates[0], 0.1 / rates[1])
    assert abs(trend.t_threshold_crossing - t_true) < tolerance_s, (trend.t_threshold_crossing, t_true)
    episodes = sorted((e["t_start"], e["t_end"], uuid) for uuid, e in block["episodes"].items())
    expected = [uuid for _t0, t1, uuid in episodes if t1 > trend.t_threshold_crossing]
    assert trend.quarantined_episodes == expected
    assert episodes[0][2] not in expected and episodes[-1][2] in expected, "only the later episodes"
    assert trend.first_quarantined_episode == expected[0] and trend.last_quarantined_episode == expected[-1]
    assert trend.translation_rate_mm_per_min == pytest.approx(LOOSE["drift_mm_per_min"], rel=0.3)
    return expected


def test_every_episode_links_to_every_entity_of_its_block(tiny_project):
    registry = _registry(tiny_project)
    manifest = json.loads((tiny_project / "data/raw_store/manifest.json").read_text())
    linked = {link.episode_uuid: link.epochs for link in registry.links}
    assert set(linked) == {e["episode_uuid"] for e in manifest["episodes"]}
    blocks = {e["episode_uuid"]: e["block_id"] for e in manifest["episodes"]}
    for uuid, epochs in linked.items():
        assert set(epochs) == ENTITIES and set(epochs.values()) <= registry.epoch_ids()
        assert all(epoch_id.endswith("@" + blocks[uuid]) for epoch_id in epochs.values())


def test_intrinsics_are_estimated_from_the_board(tiny_project):
    registry, truth = _registry(tiny_project), _truth(tiny_project)
    for epoch in (e for e in registry.epochs if e.entity.endswith(".intrinsics")):
        camera = epoch.entity.split(".")[1]
        K, K_true = np.array(epoch.parameters["K"]), np.array(truth[epoch.block_id][camera]["K"])
        assert epoch.parameters["image_size"] == [96.0, 96.0] and epoch.parameters["capture_image_size"] == [480.0, 480.0]
        assert abs(K[0, 0] - K_true[0, 0]) / K_true[0, 0] < 0.01, (epoch.epoch_id, K, K_true)
        assert np.hypot(*(K[:2, 2] - K_true[:2, 2])) < 0.5, (epoch.epoch_id, K, K_true)
        assert epoch.residual["rms_px"] < 0.2


def test_extrinsics_match_truth_within_threshold_beside_the_noise_floor(figures):
    for row in figures:
        print({k: round(v, 3) for k, v in row.items() if isinstance(v, float)})
        assert row["scene_extrinsics_error_mm"] < 1.0 and row["scene_extrinsics_error_deg"] < 0.1, row
        assert row["hand_eye_error_mm"] < 2.0 and row["hand_eye_error_deg"] < 0.2, row
        # The floor (true intrinsics, same corners) bounds what a better estimator could gain; the estimated
        # intrinsics may cost a little above it, never much.
        assert row["scene_floor_mm"] < 0.5 and row["scene_extrinsics_error_mm"] < row["scene_floor_mm"] + 0.5, row
        assert row["hand_eye_floor_mm"] < 1.0 and row["hand_eye_error_mm"] < row["hand_eye_floor_mm"] + 1.5, row
        assert row["scene_extrinsics_rms_px"] < 0.2 and row["hand_eye_rms_px"] < 0.3


def test_calibration_epochs_truly_differ_and_each_is_recovered(tiny_project):
    registry, truth = _registry(tiny_project), _truth(tiny_project)
    ext = {e.block_id: np.array(e.parameters["T_world_camera"]) for e in registry.epochs
           if e.entity == "camera.scene.extrinsics"}
    (a, b) = sorted(ext)[:2]
    true_a, true_b = (np.array(truth[k]["scene"]["T_world_camera"]) for k in (a, b))
    true_mm, _ = cal.pose_error(true_a, true_b)
    est_mm, _ = cal.pose_error(ext[a], ext[b])
    assert true_mm > 1.0, "the remount between blocks should move the scene camera by millimetres"
    assert abs(est_mm - true_mm) < 0.5, (est_mm, true_mm)


def test_registry_keeps_every_epoch_field(tiny_project):
    registry = _registry(tiny_project)
    assert {e.entity for e in registry.epochs} == ENTITIES
    for epoch in registry.epochs:
        assert epoch.algorithm and re.match(r"(opencv|pycolmap)-\d", epoch.algorithm_version)
        assert re.fullmatch(r"[0-9a-f]{64}", epoch.input_sample_hash) and epoch.input_captures
        assert epoch.parameters and "rms_px" in epoch.residual
        assert epoch.validation_poses == len(epoch.validation_pose_records) > 0
        assert epoch.operator.startswith("op_") and epoch.time > 0
        assert epoch.first_episode and epoch.last_episode
    for epoch in (e for e in registry.epochs if e.entity in {"camera.scene.extrinsics", "camera.wrist.hand_eye"}):
        cov = np.array(epoch.covariance)
        assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0) and len(epoch.covariance_terms) == 6
        assert 0 < epoch.residual["sigma_translation_mm"] < 1.0 and 0 < epoch.residual["sigma_rotation_deg"] < 0.1
        assert epoch.depends_on and epoch.settings["fixture_version"]
    hand_eye = next(e for e in registry.epochs if e.entity == "camera.wrist.hand_eye")
    assert all(len(v.joint_positions) >= 6 for v in hand_eye.validation_pose_records)


def test_a_clean_session_quarantines_nothing(tiny_project):
    registry = _registry(tiny_project)
    blocks = {e.block_id for e in registry.epochs}
    # Both cameras are probed at the opening and the closing of every block.
    probed = sorted((d.block_id, d.camera) for d in registry.drift)
    assert probed == sorted((b, c) for b in blocks for c in ("scene", "wrist"))
    assert len(registry.probes) == 2 * len(registry.drift) and all(p.passed for p in registry.probes)
    assert all(p.reprojection_rms_px < 0.3 and p.translation_delta_mm < 0.3 for p in registry.probes)
    assert not registry.quarantined_episodes and all(d.t_threshold_crossing is None for d in registry.drift)
    for probe in registry.probes:
        entity = {"scene": "camera.scene.extrinsics", "wrist": "camera.wrist.hand_eye"}[probe.camera]
        assert probe.epoch_id == f"{entity}@{probe.block_id}"
        assert probe.frame == {"scene": "world", "wrist": "gripper"}[probe.camera]
        assert probe.intrinsics_epoch_id == f"camera.{probe.camera}.intrinsics@{probe.block_id}"


def test_large_drift_quarantines_the_later_episodes_only(loose_mount_project):
    registry, truth = _registry(loose_mount_project), _truth(loose_mount_project)
    trend = _trend(registry, "scene")
    closing, opening = _probe(registry, "scene", "probe_close"), _probe(registry, "scene", "probe_open")
    assert opening.passed and not closing.passed and "translation" in closing.failures
    block = truth[trend.block_id]
    # True crossing: when the camera's true pose left the limits around its pose at the extrinsics capture.
    t_epoch = next(c["t_host"] for k, c in block["captures"].items() if k.endswith("extrinsics_scene"))
    expected = _assert_quarantine_follows_the_true_crossing(trend, block, block["mount"], t_epoch, 15.0)
    assert expected == registry.quarantined_episodes
    # The wrist camera's bracket held: its probes pass and quarantine nothing.
    assert all(p.passed for p in registry.probes if p.camera == "wrist")
    assert _trend(registry, "wrist").quarantined_episodes == []
    # Quarantine deletes nothing: the block keeps its epochs and every episode its links.
    assert {e.entity for e in registry.epochs} == ENTITIES and len(registry.links) == len(block["episodes"])


def test_a_loose_wrist_clamp_fails_the_wrist_probe_and_quarantines_the_later_episodes(loose_wrist_project):
    registry, truth = _registry(loose_wrist_project), _truth(loose_wrist_project)
    trend = _trend(registry, "wrist")
    closing, opening = _probe(registry, "wrist", "probe_close"), _probe(registry, "wrist", "probe_open")
    assert opening.passed and not closing.passed and "translation" in closing.failures
    assert closing.epoch_id == trend.epoch_id == f"camera.wrist.hand_eye@{trend.block_id}"
    block = truth[trend.block_id]
    # The probe measures the hand-eye it re-estimates against the epoch's: compare with the true change.
    X_epoch_true = np.array(block["wrist"]["T_gripper_camera"])
    X_close_true = np.array(block["captures"][closing.capture_id]["T_gripper_camera"])
    true_mm, _ = cal.pose_error(X_close_true, X_epoch_true)
    assert closing.translation_delta_mm == pytest.approx(true_mm, abs=0.3), (closing.translation_delta_mm, true_mm)
    # True crossing: when the bracket's creep since the hand-eye capture reached the limits.
    t_epoch = next(c["t_host"] for k, c in block["captures"].items() if k.endswith("hand_eye_wrist"))
    mount = block["wrist_mount"]
    expected = _assert_quarantine_follows_the_true_crossing(trend, block, mount, t_epoch, 15.0)
    assert expected == registry.quarantined_episodes
    # The scene camera stayed put: its probes pass; nothing is deleted.
    assert all(p.passed for p in registry.probes if p.camera == "scene")
    assert _trend(registry, "scene").quarantined_episodes == []
    assert {e.entity for e in registry.epochs} == ENTITIES and len(registry.links) == len(block["episodes"])


@pytest.mark.parametrize("project,mount,episodes,pose", [
    ("loose_mount_project", "mount", "episodes", "T_world_camera"),
    ("loose_wrist_project", "wrist_mount", "wrist_episodes", "T_gripper_camera"),
])
def test_episodes_render_from_the_camera_pose_at_their_time(request, project, mount, episodes, pose):
    block = next(iter(_truth(request.getfixturevalue(project)).values()))
    rate = block[mount]["drift_mm_per_min"]
    assert rate == LOOSE["drift_mm_per_min"]
    starts = []
    for e in block[episodes].values():
        start, end = np.array(e[f"{pose}_start"]), np.array(e[f"{pose}_end"])
        assert np.allclose(e[f"{pose}_rendered"], e[f"{pose}_start"])
        moved_mm, _ = cal.pose_error(end, start)
        assert moved_mm == pytest.approx(rate * (e["t_end"] - e["t_start"]) / 60.0, rel=1e-6)
        starts.append((e["t_start"], start))
    (t0, first), (t1, last) = min(starts, key=lambda s: s[0]), max(starts, key=lambda s: s[0])
    assert cal.pose_error(last, first)[0] == pytest.approx(rate * (t1 - t0) / 60.0, rel=1e-6)


def _last_item_and_mount_time():
    from demogate.stage import load_params
    from stages.capture_sim import CaptureParams, block_schedule, plan_episodes
    from tests.helpers import ROOT

    params = load_params(CaptureParams, ROOT / "params.yaml")
    item = plan_episodes(params)[-1]
    return params, item, block_schedule(params)[item["block"]]["mount"]


def test_the_episode_model_puts_the_scene_camera_where_the_mount_is():
    from demogate.sim.board import camera_pose_world
    from demogate.sim.scene import build_cell, get_robot
    from stages.capture_sim import SceneCameraMount, sim_spec

    params, item, t_mount = _last_item_and_mount_time()
    mount = SceneCameraMount(params, item["block"], item["scene"], t_mount)
    T = mount.pose(1000.0)
    assert cal.pose_error(T, mount.T_design)[0] > 0.5  # the remount moved it off the drawing
    spec = sim_spec(params, item, T)
    cell = build_cell(get_robot(spec.robot), spec.scene, spec.peg)
    rendered = camera_pose_world(cell.model, cell.new_data(), "scene")
    mm, deg = cal.pose_error(rendered, T)
    assert mm < 1e-6 and deg < 1e-5


def test_the_episode_model_and_the_calibration_rig_put_the_wrist_camera_where_its_bracket_is():
    from demogate.sim.board import CalibrationRig, camera_pose_world
    from demogate.sim.scene import build_cell, get_robot
    from stages.capture_sim import WristCameraMount, sim_spec

    params, item, t_mount = _last_item_and_mount_time()
    mount = WristCameraMount(params, item["block"], t_mount)
    X = mount.pose(1000.0)
    mm, deg = cal.pose_error(X, mount.T_design)
    assert 0.2 < mm < 5.0 and deg > 0.02, "the re-seated bracket sits off its drawing, by a realistic amount"
    spec = sim_spec(params, item, None, X)
    cell = build_cell(get_robot(spec.robot), spec.scene, spec.peg)
    data = cell.new_data()
    tcp = data.site("tcp")
    T_world_tcp = cal.make_transform(tcp.xmat.reshape(3, 3), tcp.xpos)
    assert max(cal.pose_error(cal.invert(T_world_tcp) @ camera_pose_world(cell.model, data, "wrist"), X)) < 1e-6
    with CalibrationRig(params.robot.name, item["scene"], image_size=(64, 64)) as rig:
        rig.set_wrist_camera(X)
        assert max(cal.pose_error(cal.invert(rig.T_world_site("tcp")) @ rig.T_world_camera("wrist"), X)) < 1e-6


@pytest.mark.parametrize("edit,key", [
    (lambda c: c["board"].update(inner_corners=[6, 4]), "capture.calibration.board.inner_corners"),
    (lambda c: c["mount"].update(loose_blocks=[{"block": 99, "drift_mm_per_min": 1.0, "drift_deg_per_min": 0.1}]),
     "capture.calibration.mount.loose_blocks"),
    (lambda c: c.update(capture_scale=0), "capture.calibration.capture_scale"),
    (lambda c: c["wrist_mount"].update(loose_blocks=[{"block": 99, "drift_mm_per_min": 1.0, "drift_deg_per_min": 0.1}]),
     "capture.calibration.wrist_mount.loose_blocks"),
    (lambda c: c.update(wrist_probe_views=c["hand_eye_views"] + 1), "capture.calibration.wrist_probe_views"),
])
def test_impossible_calibration_captures_are_refused_naming_the_key(tmp_path, edit, key):
    import yaml

    from demogate.errors import InputError
    from demogate.stage import load_params
    from stages.capture_sim import CaptureParams
    from tests.helpers import ROOT

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    edit(params["capture"]["calibration"])
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(CaptureParams, tmp_path / "params.yaml")
    assert key in str(err.value)


def test_an_altered_capture_image_is_named_and_nothing_is_overwritten(project_copy):
    from tests.helpers import snapshot

    manifest = json.loads((project_copy / "data/raw_store/manifest.json").read_text())
    capture = next(c for c in manifest["captures"] if c["capture_id"].endswith("extrinsics_scene"))
    digest = next(iter(capture["files"].values()))
    target = project_copy / "data/raw_store/objects" / digest[:2] / digest
    target.chmod(0o644)
    target.write_bytes(b"not a png")
    before = snapshot([project_copy / "data/calibration"])
    proc = run_stage(project_copy, "calibrate", check=False)
    assert proc.returncode == 2, proc.stderr
    assert digest in proc.stderr and f"captures.{capture['capture_id']}.images" in proc.stderr
    assert "altered" in proc.stderr
    assert snapshot([project_copy / "data/calibration"]) == before


# ------------------------------------------------------------------------------------------------
# Imported recordings
# ------------------------------------------------------------------------------------------------


def _calibrated_import(tmp_path, kind: str, source) -> tuple[CalibrationRegistry, dict]:
    from tests.stages.test_ingest import _imported_project

    project = _imported_project(tmp_path, kind, source)
    run_stage(project, "calibrate")
    manifest = json.loads((project / "data/raw_store/manifest.json").read_text())
    return _registry(project), manifest


def test_imported_camera_info_becomes_a_source_intrinsics_epoch_per_distinct_value(tmp_path):
    from tests.fixtures.make_seed001_hdf5 import write_seed001_episode

    recordings = tmp_path / "recordings"
    for i in range(2):  # the same camera, the same camera_info
        write_seed001_episode(recordings / f"episode_{i:03d}.hdf5", n_frames=20, seed=i)
    refocused = write_seed001_episode(recordings / "episode_002.hdf5", n_frames=20, seed=2, edit=lambda a: a.update(
        {"camera_info/intrinsics": a["camera_info/intrinsics"] * np.array([[1.1], [1.1], [1.0]])}))
    write_seed001_episode(recordings / "episode_003.hdf5", n_frames=20, seed=3, edit=lambda a: [
        a.pop("camera_info/intrinsics"), a.pop("camera_info/distortion")])
    registry, manifest = _calibrated_import(tmp_path, "hdf5", recordings)

    by_file = {}
    for entry in manifest["episodes"]:
        record = json.loads((tmp_path / "project/data/raw_store/objects" / entry["files"]["episode.json"][:2]
                             / entry["files"]["episode.json"]).read_text())
        by_file[record["source"]["file"]] = record["episode_uuid"]
    links = {link.episode_uuid: link.epochs for link in registry.links}
    assert set(links) == set(by_file.values())
    epochs = {e.epoch_id: e for e in registry.epochs}
    assert len(epochs) == 2 and {e.entity for e in epochs.values()} == {"camera.scene.intrinsics"}
    shared, own = (links[by_file[f"episode_{i:03d}.hdf5"]]["camera.scene.intrinsics"] for i in (0, 2))
    assert links[by_file["episode_001.hdf5"]] == {"camera.scene.intrinsics": shared} and own != shared
    assert links[by_file["episode_003.hdf5"]] == {} and registry.unlinked_episodes == [by_file["episode_003.hdf5"]]
    for epoch_id, files in ((shared, ["episode_000.hdf5", "episode_001.hdf5"]), (own, ["episode_002.hdf5"])):
        epoch = epochs[epoch_id]
        assert epoch.algorithm == "source_camera_info" and epoch.algorithm_version.startswith("hdf5_seed001-")
        assert epoch.residual is None and epoch.validation_poses == 0 and epoch.operator is None and epoch.time is None
        assert epoch.input_sources == files and not epoch.input_captures
        assert re.fullmatch(r"[0-9a-f]{64}", epoch.input_sample_hash)
        assert epoch.first_episode == by_file[files[0]] and epoch.last_episode == by_file[files[-1]]
        assert "camera_info/intrinsics" in epoch.settings["source_field"]
    np.testing.assert_allclose(epochs[own].parameters["K"], refocused["camera_info/intrinsics"])
    assert epochs[own].parameters["image_size"] == [64.0, 48.0]
    assert epochs[shared].input_sample_hash != epochs[own].input_sample_hash
    # What cannot apply to an imported recording is reported, not faked.
    assert registry.uncalibrated_blocks == ["imported"] and not registry.probes and not registry.drift
    reasons = {n.item: n.reason for n in registry.not_applicable}
    assert {"extrinsics", "hand_eye", "drift_probes", "intrinsics_estimate", "camera_info"} == set(reasons)
    assert all(n.block_id == "imported" for n in registry.not_applicable) and "1 of 4" in reasons["camera_info"]


def test_an_imported_source_without_camera_info_links_nothing_and_says_so(tmp_path):
    from tests.fixtures.make_foreign_lerobot import write_foreign_lerobot

    write_foreign_lerobot(tmp_path / "someone_else", episodes=2, frames=8)
    registry, manifest = _calibrated_import(tmp_path, "lerobot", tmp_path / "someone_else")
    uuids = [e["episode_uuid"] for e in manifest["episodes"]]
    assert registry.epochs == [] and all(link.epochs == {} for link in registry.links)
    assert sorted(registry.unlinked_episodes) == sorted(uuids) and len(registry.links) == len(uuids)
    assert "2 of 2 episodes carry no camera_info" in {n.item: n.reason for n in registry.not_applicable}["camera_info"]


def test_a_block_without_its_wrist_closing_probe_is_refused_and_nothing_is_overwritten(project_copy):
    from tests.helpers import snapshot

    manifest = json.loads((project_copy / "data/raw_store/manifest.json").read_text())
    digest = manifest["session_sha256"]
    session_file = project_copy / "data/raw_store/objects" / digest[:2] / digest
    session = json.loads(session_file.read_text())
    block = session["blocks"][0]
    block["captures"] = [c for c in block["captures"] if (c["purpose"], c["camera"]) != ("probe_close", "wrist")]
    session_file.chmod(0o644)
    session_file.write_text(json.dumps(session))
    before = snapshot([project_copy / "data/calibration"])
    proc = run_stage(project_copy, "calibrate", check=False)
    assert proc.returncode == 2, proc.stderr
    assert "manifest.json" in proc.stderr and "captures" in proc.stderr
    assert f"block {block['block_id']} has 0 probe_close captures of camera wrist" in proc.stderr
    assert snapshot([project_copy / "data/calibration"]) == before
