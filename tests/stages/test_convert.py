import hashlib
import json
from collections import Counter

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from demogate import release_manifest as rm
from demogate.executor import ExecutorConfig
from demogate.io import column_array, read_model, read_table, read_tree
from demogate.lerobot_io import load_dataset, read_columns
from demogate.rawstore import RawStore
from demogate.sim.kinematics import ForwardKinematics
from demogate.stage import load_params
from schemas.aligned import AlignedIndex
from schemas.calibration import CalibrationRegistry
from schemas.common import SAFETY_EVENT_CODES, AuthorityState, SafetyEventKind
from schemas.gates import GateReport
from schemas.raw import AuthorityTransition, SafetyEvent
from schemas.release import CALIBRATION_EPOCH_KEY, CALIBRATION_EPOCH_TABLE_FILE, CalibrationEpochTable, ReleaseManifest
from schemas.split import SplitManifest
from stages.convert import ConvertParams, convert
from tests.helpers import run_stage, snapshot


def _manifest(project) -> ReleaseManifest:
    return read_model(project / "data/release/manifest.json", ReleaseManifest)


def _records(project, manifest):
    store = RawStore(project / "data/raw_store")
    return store, [store.record(u) for u in manifest.episode_uuids]


def test_release_loads_with_windows_and_action_is_the_sent_action(tiny_project):
    manifest = _manifest(tiny_project)
    root = tiny_project / "data/release" / manifest.dataset_dir
    ds = load_dataset(root, manifest.repo_id, delta_timestamps={"action": [0.0, 1 / manifest.fps]})
    assert ds.num_episodes == len(manifest.episodes)
    item = ds[0]
    assert item["action_is_pad"].shape == (2,)
    for key in ds.features:
        assert not (key.startswith("action") and key != "action")
        assert not (key.startswith("observation") and key not in ("observation.state",)
                    and not key.startswith("observation.images."))
    episode = manifest.episodes[0]
    aligned = read_table(tiny_project / "data/aligned/episodes" / f"{episode.episode_uuid}.parquet")
    sent = np.hstack([column_array(aligned, "action.sent.joint_target"),
                      column_array(aligned, "action.sent.gripper_target").reshape(-1, 1)])
    cols = read_columns(ds, ["action", "demogate.t_event", "demogate.action_mapped"], episode_index=0)
    np.testing.assert_allclose(cols["action"], sent.astype(np.float32))
    np.testing.assert_allclose(cols["demogate.t_event"][:, 0], column_array(aligned, "t"))
    assert manifest.features["action"].source.startswith("action.sent")
    lock = (tiny_project / "requirements.lock").read_bytes()
    assert manifest.code.lock_file_sha256 == hashlib.sha256(lock).hexdigest()
    assert manifest.params_hash
    assert {"wrist", "scene"} == {k.split(".")[-1] for k in ds.meta.video_keys}


def test_feature_ranges_are_measured_over_the_release_beside_the_robot_limits(tiny_project):
    manifest = _manifest(tiny_project)
    sent = []
    for e in manifest.episodes:
        aligned = read_table(tiny_project / "data/aligned/episodes" / f"{e.episode_uuid}.parquet")
        sent.append(np.hstack([column_array(aligned, "action.sent.joint_target"),
                               column_array(aligned, "action.sent.gripper_target").reshape(-1, 1)]))
    sent = np.vstack(sent).astype(np.float32)
    action = manifest.features["action"].range
    np.testing.assert_allclose(action.measured_min, sent.min(axis=0))
    np.testing.assert_allclose(action.measured_max, sent.max(axis=0))
    limits = ForwardKinematics(manifest.robot).joint_limits
    np.testing.assert_allclose(action.limit_min[:-1], limits[:, 0])
    np.testing.assert_allclose(action.limit_max[:-1], limits[:, 1])
    assert np.all(np.array(action.measured_min) >= np.array(action.limit_min))
    assert np.all(np.array(action.measured_max) <= np.array(action.limit_max))
    # Every feature has a range entry; where no limit exists the entry says why rather than inventing one.
    for key, entry in manifest.features.items():
        assert entry.range.measured_min is not None, key
        assert (entry.range.limit_min is None) == entry.range.limit_source.startswith("no declared limit"), key


def test_each_sample_names_its_calibration_epochs(tiny_project):
    manifest = _manifest(tiny_project)
    root = tiny_project / "data/release" / manifest.dataset_dir
    table = read_model(root / CALIBRATION_EPOCH_TABLE_FILE, CalibrationEpochTable)
    registry = read_model(tiny_project / "data/calibration/registry.json", CalibrationRegistry)
    links = {link.episode_uuid: link.epochs for link in registry.links}
    ds = load_dataset(root, manifest.repo_id)
    assert CALIBRATION_EPOCH_KEY in ds.features
    for e in manifest.episodes:
        column = read_columns(ds, [CALIBRATION_EPOCH_KEY], episode_index=e.lerobot_index)[CALIBRATION_EPOCH_KEY]
        assert len(set(column.ravel().tolist())) == 1
        assert table.entries[int(column[0, 0])] == links[e.episode_uuid]
    assert len({json.dumps(links[u], sort_keys=True) for u in manifest.episode_uuids}) == len(table.entries) >= 2
    by_id = {e.epoch_id: e for e in registry.epochs}
    released = Counter(epoch for u in manifest.episode_uuids for epoch in links[u].values())
    assert {e.epoch_id for e in manifest.calibration.epochs} == set(released)
    for epoch in manifest.calibration.epochs:
        source = by_id[epoch.epoch_id]
        assert (epoch.entity, epoch.algorithm, epoch.residual, epoch.first_episode, epoch.last_episode) == (
            source.entity, source.algorithm, source.residual, source.first_episode, source.last_episode)
        assert epoch.released_episodes == released[epoch.epoch_id]
    assert {e.category for e in manifest.calibration.epochs} == {"camera", "hand_eye"}
    assert set(manifest.calibration.not_calibrated) == {"robot", "teleoperator"}


def test_stream_summaries_count_what_the_raw_tables_hold(tiny_project):
    manifest = _manifest(tiny_project)
    store, records = _records(tiny_project, manifest)
    for name, summary in manifest.streams.items():
        drops = duplicates = 0
        for record in records:
            spec = record.stream(name)
            seq = column_array(read_table(store.path(record.episode_uuid, spec.file)), "seq")
            unique = np.unique(seq)
            drops += int(np.sum(np.diff(unique) - 1))
            duplicates += len(seq) - len(unique)
        assert (summary.drops, summary.duplicates) == (drops, duplicates), name
        assert summary.episodes == len(records)
    index = read_model(tiny_project / "data/aligned/index.json", AlignedIndex)
    wrist = [e.stream("camera.wrist") for e in index.episodes if e.episode_uuid in manifest.episode_uuids]
    assert manifest.streams["camera.wrist"].clock_uncertainty_s_max == max(s.offset_uncertainty_s for s in wrist)
    assert manifest.streams["camera.wrist"].jitter_p95_s_max > 0


def test_projection_authority_outcome_and_reset_are_recounted_from_raw_records(tiny_project):
    manifest = _manifest(tiny_project)
    store, records = _records(tiny_project, manifest)
    codes = Counter()
    for record in records:
        codes.update(column_array(read_table(store.path(record.episode_uuid, "action.sent.parquet")),
                                  "rejection_code").tolist())
    assert {c: n.count for c, n in manifest.projection.by_rejection_code.items()} == dict(codes)
    assert manifest.projection.sent_commands == sum(codes.values())
    assert {(s.stream, s.column) for s in manifest.projection.saturation} == {
        ("teleop.raw", "axes"), ("action.mapped", "joint_target"), ("action.sent", "joint_target")}
    safety = Counter(e.kind.value for r in records for e in r.safety_events)
    assert manifest.authority.safety_counts == {k.value: safety.get(k.value, 0) for k in SafetyEventKind}
    demo = sum(t2.t_event - t1.t_event for r in records
               for t1, t2 in zip(r.authority_transitions, r.authority_transitions[1:])
               if t1.to_state == AuthorityState.HUMAN_DEMO)
    assert np.isclose(manifest.authority.duration_s["HUMAN_DEMO"], demo)
    assert manifest.outcome.task_success == sum(r.evaluation.success for r in records)
    assert manifest.outcome.termination == dict(Counter(r.outcome.termination for r in records))
    assert manifest.reset.actor == dict(Counter(r.reset.reset_actor for r in records))
    bins = Counter(r.reset.initial_state_bin for r in records)
    assert {b: n for b, n in manifest.reset.initial_state_bin.items() if n} == dict(bins)
    assert set(manifest.reset.empty_initial_state_bins) == set(manifest.task_card["initial_state_bins"]) - set(bins)
    recorder = records[0].recorder_version
    assert manifest.code.recorders[0].recorder_sha256 == hashlib.sha256(recorder.encode()).hexdigest()


def test_splits_and_gate_reports_are_carried_with_their_hashes(tiny_project):
    manifest = _manifest(tiny_project)
    for path in sorted((tiny_project / "data/splits").glob("*.json")):
        split = read_model(path, SplitManifest)
        entry = manifest.splits[split.name]
        assert (entry.query_hash, entry.train, entry.test, entry.overlap_audit_empty) == (
            split.query_hash, len(split.train), len(split.test), split.audit.empty)
        assert entry.train_stats_file.endswith(f"meta/demogate_stats/{split.name}.json")
        stats = tiny_project / "data/release" / entry.train_stats_file
        assert entry.train_stats_sha256 == (hashlib.sha256(stats.read_bytes()).hexdigest() if stats.is_file()
                                            else None)
    for g in "abcd":
        path = tiny_project / f"reports/gates/gate_{g}.json"
        report = read_model(path, GateReport)
        summary = manifest.gates[report.gate]
        assert summary.report_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
        assert summary.verdict_counts == dict(Counter(e.verdict.value for e in report.episodes))
        assert set(summary.episodes) == set(manifest.episode_uuids)


def test_a_protective_stop_and_projected_commands_show_in_the_manifest(project_copy):
    """Defects written into one stored raw record (the store's immutability bypassed on purpose)."""
    before = _manifest(project_copy)
    store_manifest = json.loads((project_copy / "data/raw_store/manifest.json").read_text())
    entry = next(e for e in store_manifest["episodes"] if e["episode_uuid"] == before.episode_uuids[0])
    objects = project_copy / "data/raw_store/objects"
    record_path = objects / entry["files"]["episode.json"][:2] / entry["files"]["episode.json"]
    record = json.loads(record_path.read_text())
    t_stop = (record["t_start"] + record["t_end"]) / 2
    end = record["authority_transitions"][-1]
    record["authority_transitions"].insert(-1, {
        "from_state": "HUMAN_DEMO", "to_state": "PROTECTIVE_STOP", "requester": "supervisor", "approver": "supervisor",
        "reason": "force limit", "t_event": t_stop, "sent_seq": None})
    end["from_state"] = "PROTECTIVE_STOP"
    record["safety_events"].append({"kind": "protective_stop", "t_event": t_stop, "code": "force_limit"})
    record["evaluation"].update(success=False, failure="safety_stop")
    record_path.chmod(0o644)
    record_path.write_text(json.dumps(record))
    sent_path = objects / entry["files"]["action.sent.parquet"][:2] / entry["files"]["action.sent.parquet"]
    sent_path.chmod(0o644)
    table = pq.read_table(sent_path)
    codes = table.column("rejection_code").to_pylist()
    projected = list(range(10, 10 + len(codes) // 4))
    for i in projected:
        codes[i] = "joint_limit"
    table = table.set_column(table.column_names.index("rejection_code"), "rejection_code", pa.array(codes))
    pq.write_table(table, sent_path)

    run_stage(project_copy, "convert")
    after = _manifest(project_copy)
    assert after.authority.safety_counts["protective_stop"] == before.authority.safety_counts["protective_stop"] + 1
    assert after.authority.episodes_in_state["PROTECTIVE_STOP"] == before.authority.episodes_in_state[
        "PROTECTIVE_STOP"] + 1
    assert np.isclose(after.authority.duration_s["PROTECTIVE_STOP"] - before.authority.duration_s["PROTECTIVE_STOP"],
                      end["t_event"] - t_stop)
    assert after.outcome.task_success == before.outcome.task_success - 1
    assert after.outcome.failure.get("safety_stop", 0) == before.outcome.failure.get("safety_stop", 0) + 1
    assert set(after.outcome.operator_evaluator_disagreements) - set(before.outcome.operator_evaluator_disagreements) \
        == {entry["episode_uuid"]}
    gained = after.projection.by_rejection_code["joint_limit"].count - (
        before.projection.by_rejection_code["joint_limit"].count if "joint_limit" in before.projection.by_rejection_code
        else 0)
    assert gained == len(projected)
    assert after.projection.projected == before.projection.projected + len(projected)
    # The stop also travels per frame, on the first frame at or after it, and nowhere else.
    ds = load_dataset(project_copy / "data/release" / after.dataset_dir, after.repo_id)
    index = next(e.lerobot_index for e in after.episodes if e.episode_uuid == entry["episode_uuid"])
    columns = read_columns(ds, ["demogate.safety_event", "demogate.t_event"], episode_index=index)
    codes, t = columns["demogate.safety_event"].reshape(-1), columns["demogate.t_event"].reshape(-1)
    (row,) = np.flatnonzero(codes == SAFETY_EVENT_CODES[SafetyEventKind.PROTECTIVE_STOP])
    t_stop_episode = t_stop - record["t_start"]
    assert t[row] >= t_stop_episode - 1e-9 and (row == 0 or t[row - 1] < t_stop_episode)
    assert set(np.unique(codes)) <= {0, SAFETY_EVENT_CODES[SafetyEventKind.PROTECTIVE_STOP]} | {
        SAFETY_EVENT_CODES[SafetyEventKind(e["kind"])] for e in record["safety_events"]}


def test_interventions_count_latency_and_assisted_success_from_the_transitions(tiny_project):
    manifest = _manifest(tiny_project)
    _, records = _records(tiny_project, manifest)
    clean = rm.authority_summary(records)
    assert clean.interventions == 0 and clean.intervention_latency_s.count == 0
    base = records[0]
    t0, t_end = base.t_start, base.authority_transitions[-1].t_event
    request, accept = t0 + 2.0, t0 + 2.35

    def tr(frm, to, t):
        return AuthorityTransition(from_state=frm, to_state=to, requester="x", approver="y", reason="test", t_event=t,
                                   sent_seq=None)

    S = AuthorityState
    chain = [tr(None, S.POLICY_AUTONOMOUS, t0), tr(S.POLICY_AUTONOMOUS, S.INTERVENTION_REQUESTED, request),
             tr(S.INTERVENTION_REQUESTED, S.HUMAN_RECOVERY, accept), tr(S.HUMAN_RECOVERY, S.HUMAN_CORRECTION, t0 + 3),
             tr(S.HUMAN_CORRECTION, S.RETURN_PENDING, t0 + 4), tr(S.RETURN_PENDING, S.POLICY_AUTONOMOUS, t0 + 4.5),
             tr(S.POLICY_AUTONOMOUS, S.INTERVENTION_REQUESTED, t0 + 6),
             tr(S.INTERVENTION_REQUESTED, S.EPISODE_TERMINATED, t_end)]
    watchdog = SafetyEvent(kind=SafetyEventKind.WATCHDOG, t_event=t0 + 1, code="stall")
    assisted = base.model_copy(update={"authority_transitions": chain, "safety_events": [watchdog]})
    summary = rm.authority_summary([assisted, *records[1:]])
    assert (summary.interventions, summary.interventions_accepted) == (2, 1)
    assert np.isclose(summary.intervention_latency_s.max, accept - request)
    others = sum(e.kind == SafetyEventKind.WATCHDOG for r in records[1:] for e in r.safety_events)
    assert summary.safety_counts["watchdog"] == others + 1
    assert np.isclose(summary.duration_s["HUMAN_RECOVERY"], t0 + 3 - accept)
    outcome = rm.outcome_summary([assisted, *records[1:]])
    assert outcome.assisted_success == int(base.evaluation.success)
    assert outcome.unassisted_success == sum(r.evaluation.success for r in records[1:])


def test_an_unrecorded_authority_stream_is_unknown_not_zero(tiny_project):
    manifest = _manifest(tiny_project)
    _, records = _records(tiny_project, manifest)
    imported = records[0].model_copy(update={"unknown_fields": ["authority_transitions", "safety_events", "reset"],
                                             "evaluation": None})
    summary = rm.authority_summary([imported, *records[1:]])
    assert summary.unknown_episodes == {"authority_transitions": [imported.episode_uuid],
                                        "safety_events": [imported.episode_uuid]}
    assert summary.episodes_in_state["HUMAN_DEMO"] == len(records) - 1
    outcome = rm.outcome_summary([imported])
    assert outcome.unevaluated == [imported.episode_uuid] and outcome.task_success_rate is None
    assert rm.reset_summary([imported], ["centre"]).duration_s.p50 is None


def test_train_stats_pointer_hashes_the_file_only_when_it_exists(tiny_project, tmp_path):
    split = read_model(next((tiny_project / "data/splits").glob("*.json")), SplitManifest)
    absent = rm.split_summaries({split.name: split}, tmp_path, "dataset")[split.name]
    assert absent.train_stats_sha256 is None
    stats = tmp_path / absent.train_stats_file
    stats.parent.mkdir(parents=True)
    stats.write_text('{"observation.state": {"mean": [0.0]}}')
    present = rm.split_summaries({split.name: split}, tmp_path, "dataset")[split.name]
    assert present.train_stats_sha256 == hashlib.sha256(stats.read_bytes()).hexdigest()


def test_saturation_counts_samples_at_their_bounds():
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    values = np.array([[0.0, 0.0], [-0.99, 0.0], [0.0, 1.995], [0.5, 0.5]])
    assert rm.saturation(values, lo, hi, 0.02) == (1, 1, 4)
    assert rm.saturation(values[[0, 3]], lo, hi, 0.02) == (0, 0, 2)


def test_a_camera_an_episode_lacks_is_marked_missing_never_filled_from_another_camera(project_copy):
    """A conditional episode without its scene camera, admitted by a question that does not read that camera."""
    import yaml

    store_manifest = project_copy / "data/raw_store/manifest.json"
    store_manifest.chmod(0o644)
    raw = json.loads(store_manifest.read_text())
    victim = raw["episodes"][0]
    uuid = victim["episode_uuid"]
    record = RawStore(project_copy / "data/raw_store").record(uuid)
    (scene,) = [c for c in record.cameras if c.name == "scene"]
    for name in (scene.video_file, record.stream("camera.scene").file):
        del victim["files"][name]  # recorded without the scene camera, as ingest stores such an episode
    victim["missing_streams"] = ["camera.scene"]
    victim["verdict"] = "conditional"
    victim["findings"] = [{"code": "missing_modality", "stream": "camera.scene", "field": None,
                           "file": scene.video_file, "rows": 0, "first_row": None, "verdict": "conditional",
                           "message": "camera scene: absent"}]
    victim["reasons"] = [{"code": "missing_modality", "detail": "camera.scene: absent", "modality": "camera.scene"}]
    store_manifest.write_text(json.dumps(raw))
    params_file = project_copy / "params.yaml"
    params = yaml.safe_load(params_file.read_text())
    params["split"]["splits"]["split_in_domain"]["reads"] = ["camera.wrist", "joint_state", "action.sent"]
    params_file.write_text(yaml.safe_dump(params))
    for stage in ("align", "split", "convert"):
        run_stage(project_copy, stage)

    manifest = _manifest(project_copy)
    episodes = {e.episode_uuid: e for e in manifest.episodes}
    assert episodes[uuid].missing_cameras == ["scene"]
    assert all(not e.missing_cameras for u, e in episodes.items() if u != uuid)
    other = read_model(project_copy / "data/splits/split_new_object.json", SplitManifest)
    assert uuid not in other.train + other.test  # a question reading the scene camera never sees it
    ds = load_dataset(project_copy / "data/release" / manifest.dataset_dir, manifest.repo_id)
    index = episodes[uuid].lerobot_index
    masks = read_columns(ds, ["demogate.mask_camera_scene"], episode_index=index)["demogate.mask_camera_scene"]
    assert masks[:, 1].all()  # column 1 of MASK_KINDS is "missing", on every row
    ages = read_columns(ds, ["demogate.age"], episode_index=index)["demogate.age"]
    assert (ages[:, 0] == -1.0).all() and (ages[:, 1:] >= 0).all()  # no sample: a negative age, never 0 or NaN
    start = int(ds.meta.episodes["dataset_from_index"][index])
    scene_frame = ds[start + 3]["observation.images.scene"].numpy()
    wrist_frame = ds[start + 3]["observation.images.wrist"].numpy()
    assert abs(float(scene_frame.mean()) * 255 - 127) < 3 and scene_frame.std() * 255 < 3  # the flat placeholder
    assert wrist_frame.std() * 255 > 5 and not np.allclose(scene_frame, wrist_frame, atol=0.05)
    from demogate.release_stats import camera_placeholder_episodes, read_numeric_rows

    episode_of_row, rows = read_numeric_rows(project_copy / "data/release" / manifest.dataset_dir,
                                             ["demogate.mask_camera_scene"])
    assert camera_placeholder_episodes(["observation.images.scene", "observation.images.wrist"], episode_of_row,
                                       rows) == {"observation.images.scene": {index}}  # kept out of image stats
    neighbour = next(e for e in manifest.episodes if e.episode_uuid != uuid)
    real = ds[int(ds.meta.episodes["dataset_from_index"][neighbour.lerobot_index]) + 3]["observation.images.scene"]
    assert real.numpy().std() * 255 > 5  # other episodes keep their real scene frames


@pytest.mark.parametrize("kind,workers", [("process", 1), ("ray", 2)])
def test_release_is_byte_identical_across_executors_and_worker_counts(tiny_project, tmp_path, monkeypatch, kind,
                                                                      workers):
    """The tiny run's shards were written on the default local pool (2 workers); inline and a local Ray cluster
    must give the same bytes in every file of the release (parquet, mp4, meta JSON, manifest)."""
    params = load_params(ConvertParams, tiny_project / "params.yaml")
    assert params.executor.kind == "process" and params.executor.workers == 2
    n_episodes = len(_manifest(tiny_project).episodes)
    assert n_episodes > params.convert.episodes_per_shard  # several shards, so the pool really shared them out
    monkeypatch.chdir(tiny_project)  # convert reads the project's inputs by their relative paths
    out = tmp_path / "release"
    out.mkdir()
    convert(params.model_copy(update={"executor": ExecutorConfig(kind=kind, workers=workers)}), out)
    reference, written = read_tree(tiny_project / "data/release"), read_tree(out)
    assert any(rel.endswith(".mp4") for rel in reference) and any(rel.endswith(".parquet") for rel in reference)
    assert sorted(written) == sorted(reference)
    assert [rel for rel in reference if written[rel] != reference[rel]] == []


def test_the_shard_size_changes_no_row_frame_or_manifest_figure(tiny_project, tmp_path, monkeypatch):
    """One shard of every episode against the tiny run's shards of two: the same rows, decoded frames and
    manifest; only how LeRobot's aggregation pieced the mp4 and episode index files together may differ."""
    from demogate.video import decode_video

    params = load_params(ConvertParams, tiny_project / "params.yaml")
    monkeypatch.chdir(tiny_project)
    out = tmp_path / "release"
    out.mkdir()
    whole = params.model_copy(update={"convert": params.convert.model_copy(update={"episodes_per_shard": 1000})})
    convert(whole, out)
    reference = tiny_project / "data/release"
    assert (out / "manifest.json").read_bytes() == (reference / "manifest.json").read_bytes()
    data = "dataset/data/chunk-000/file-000.parquet"
    assert pq.read_table(out / data).equals(pq.read_table(reference / data))
    for video in sorted((reference / "dataset/videos").rglob("*.mp4")):
        assert np.array_equal(decode_video(out / video.relative_to(reference)), decode_video(video)), video.name


def test_a_damaged_raw_video_in_a_shard_task_names_the_file_and_leaves_the_release(project_copy):
    """A task on a worker of the default pool fails: the stage exits 2 naming the raw video, nothing changed."""
    manifest = _manifest(project_copy)
    store = RawStore(project_copy / "data/raw_store")
    uuid = manifest.episodes[-1].episode_uuid
    (wrist,) = [c for c in store.record(uuid).cameras if c.name == "wrist"]
    video = store.path(uuid, wrist.video_file)
    video.chmod(0o644)
    video.write_bytes(video.read_bytes()[:200])  # a raw object damaged after ingest checked it
    before = snapshot([project_copy / "data/release", project_copy / "data/release_lineage.json"])
    proc = run_stage(project_copy, "convert", check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert video.name in proc.stderr
    assert snapshot([project_copy / "data/release", project_copy / "data/release_lineage.json"]) == before
    assert not list((project_copy / "data").glob(".release*"))  # the failed run's staging is gone too
