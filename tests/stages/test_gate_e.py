import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from demogate.clocks import episode_times
from demogate.io import column_array, read_model, read_table, sha256_file
from demogate.lerobot_io import load_dataset
from demogate.rawstore import RawStore, object_path
from demogate.video import decode_video, encode_video
from schemas.aligned import AlignedIndex
from schemas.release import ReleaseManifest
from stages.gate_e import export_episode, round_trip_differences
from tests.helpers import run_stage, snapshot

DATA_FILE = "data/release/dataset/data/chunk-000/file-000.parquet"
MASK_KINDS = ["pad", "missing", "repeated", "interpolated", "stale"]


def _report(project):
    return json.loads((project / "reports/gates/gate_e.json").read_text())


def _failed(project):
    return {c["name"] for c in _report(project)["checks"] if not c["passed"]}


def _edit_column(project, key, edit):
    """Rewrite one feature column of the release's parquet: ``edit(values, episode_index) -> values``."""
    path = project / DATA_FILE
    table = pq.read_table(path)
    values = np.array(table.column(key).to_pylist())
    values = edit(values, table.column("episode_index").to_numpy(), table.column("frame_index").to_numpy())
    column = pa.array(values.tolist(), type=table.schema.field(key).type)
    pq.write_table(table.set_column(table.column_names.index(key), key, column), path)


def test_clean_release_passes_every_gate_e_check(tiny_project):
    report = _report(tiny_project)
    assert report["passed"] and not _failed(tiny_project)
    measured = {c["name"]: c["measured"] for c in report["checks"]}
    assert measured["export_round_trip"]["differences"] == 0 and measured["export_round_trip"]["features"] >= 20
    assert measured["decode_drift"]["compared"] > 0 and measured["window_event_span"]["windows"] > 0
    assert measured["action_hold"]["frames"] > 0
    half_frame = 0.5 / read_model(tiny_project / "data/release/manifest.json", ReleaseManifest).fps
    assert measured["window_event_span"]["max_offset_error_s_outside_master_gaps"] < half_frame
    # Windows excused as crossing a master-timeline gap really span more event time than requested.
    for window in report["tables"]["windows_across_master_gaps"]:
        assert window["span_s"] > window["requested_s"] + half_frame


def test_gate_e_rejects_a_release_whose_trace_to_raw_is_broken(project_copy):
    path = project_copy / "data/release/manifest.json"
    manifest = json.loads(path.read_text())
    name = next(iter(manifest["episodes"][0]["raw_hashes"]))
    manifest["episodes"][0]["raw_hashes"][name] = "0" * 64
    path.write_text(json.dumps(manifest))
    proc = run_stage(project_copy, "gate_e", check=False)
    assert proc.returncode == 1 and "trace_to_raw" in proc.stderr
    report = json.loads((project_copy / "reports/gates/gate_e.json").read_text())
    assert not report["passed"]
    before = snapshot([project_copy / "models"])
    proc = run_stage(project_copy, "train", check=False)
    assert proc.returncode == 2 and "gate E" in proc.stderr
    assert snapshot([project_copy / "models"]) == before


def _shift_t_event(values, episode, frame):
    # Event times of episode 0 jump three frames ahead from its middle on: the table no longer
    # says when its frames happened.
    values = values.astype(np.float64)
    late = (episode == 0) & (frame >= frame[episode == 0].max() // 2)
    values[late] += 3 * 0.05  # the tiny experiment records at 20 fps
    return values


def _flip_mask(kind_index):
    def edit(values, episode, frame):
        values = values.astype(bool)
        values[episode == 0, kind_index] = ~values[episode == 0, kind_index]
        return values
    return edit


def _blend_actions(values, episode, frame):
    # A resampler that interpolates commands: each action becomes the mean of its neighbours.
    values = values.astype(np.float32)
    rows = np.flatnonzero(episode == 0)[1:-1]
    values[rows] = ((values[rows - 1].astype(np.float64) + values[rows + 1]) / 2).astype(np.float32)
    return values


@pytest.mark.parametrize("key, edit, check", [
    ("demogate.t_event", _shift_t_event, "window_event_span"),
    ("demogate.mask_action_sent", _flip_mask(MASK_KINDS.index("interpolated")), "action_hold"),
    ("action", _blend_actions, "action_hold"),
    ("demogate.mask_joint_state", _flip_mask(MASK_KINDS.index("interpolated")), "observation_interpolation"),
    ("observation.state", lambda v, e, f: v, None),  # rewritten unchanged: stays quiet
])
def test_gate_e_batch_qa_fires_on_its_defect(project_copy, key, edit, check):
    _edit_column(project_copy, key, edit)
    proc = run_stage(project_copy, "gate_e", check=False)
    if check is None:
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert not _failed(project_copy)
        return
    assert proc.returncode == 1 and check in proc.stderr, proc.stderr[-2000:]
    assert check in _failed(project_copy)


def test_gate_e_detects_a_release_video_with_a_dropped_frame(project_copy):
    video = next((project_copy / "data/release/dataset/videos/observation.images.wrist").rglob("*.mp4"))
    frames = decode_video(video)
    # One frame lost early and the count made up at the end: every later frame is one late.
    shifted = np.concatenate([frames[:3], frames[4:], frames[-1:]])
    video.unlink()
    encode_video(video, shifted, fps=read_model(project_copy / "data/release/manifest.json", ReleaseManifest).fps,
                 codec="libx264", gop=2)
    proc = run_stage(project_copy, "gate_e", check=False)
    assert proc.returncode == 1 and "decode_drift" in proc.stderr, proc.stderr[-2000:]
    assert _failed(project_copy) == {"decode_drift"}


def test_export_round_trip_reports_what_an_export_changed(tiny_project, tmp_path):
    manifest = read_model(tiny_project / "data/release/manifest.json", ReleaseManifest)
    root = tiny_project / "data/release" / manifest.dataset_dir
    release = load_dataset(root, manifest.repo_id)
    exported_root = export_episode(release, root, 0, tmp_path / "export")
    assert round_trip_differences(release, root, 0, load_dataset(exported_root, manifest.repo_id),
                                  exported_root) == []
    changed = shutil.copytree(exported_root, tmp_path / "changed")
    path = next((changed / "data").rglob("*.parquet"))
    table = pq.read_table(path)
    masks = np.array(table.column("demogate.mask_force").to_pylist())
    masks[10, 1] = ~masks[10, 1]
    column = pa.array(masks.tolist(), type=table.schema.field("demogate.mask_force").type)
    pq.write_table(table.set_column(table.column_names.index("demogate.mask_force"), "demogate.mask_force",
                                    column), path)
    problems = round_trip_differences(release, root, 0, load_dataset(changed, manifest.repo_id), changed)
    assert any(p.startswith("demogate.mask_force: values differ in 1 frame(s), first at frame 10") for p in problems)


def test_one_sample_traces_from_the_manifest_to_the_raw_row_at_its_event_time(tiny_project):
    manifest = read_model(tiny_project / "data/release/manifest.json", ReleaseManifest)
    root = tiny_project / "data/release" / manifest.dataset_dir
    episode = manifest.episodes[0]
    k = episode.n_frames // 2
    store_root = tiny_project / "data/raw_store"
    # manifest -> raw store objects, by content hash
    for name, digest in episode.raw_hashes.items():
        assert sha256_file(object_path(store_root, digest)) == digest, name
    store = RawStore(store_root)
    assert sha256_file(store.path(episode.episode_uuid, "action.sent.parquet")) == \
        episode.raw_hashes["action.sent.parquet"]
    # release sample -> its event time on the episode timeline
    dataset = load_dataset(root, manifest.repo_id)
    start = int(dataset.meta.episodes["dataset_from_index"][episode.lerobot_index])
    item = dataset[start + k]
    index = read_model(tiny_project / "data/aligned/index.json", AlignedIndex)
    aligned = read_table(tiny_project / "data/aligned/episodes" /
                         next(e.file for e in index.episodes if e.episode_uuid == episode.episode_uuid))
    t_event = column_array(aligned, "t")[k]
    assert abs(float(item["demogate.t_event"]) - t_event) < 1e-5
    # raw row of the sent-action stream in force at that instant: the latest sent no later than it
    record = store.record(episode.episode_uuid)
    raw = read_table(store.path(episode.episode_uuid, "action.sent.parquet"))
    domain = column_array(raw, "clock_domain")[0]
    t_raw = episode_times(record, column_array(raw, "t_event"), str(domain))
    row = int(np.searchsorted(t_raw, t_event, side="right") - 1)
    raw_action = np.append(column_array(raw, "joint_target")[row], column_array(raw, "gripper_target")[row])
    np.testing.assert_array_equal(item["action"].numpy(), raw_action.astype(np.float32))
    assert column_array(raw, "seq")[row] == column_array(aligned, "action.sent.seq")[k]


def _moving_scene(n_frames: int) -> np.ndarray:
    """Distinct frames: a bright square sweeping across a gradient, a little further every frame."""
    y, x = np.mgrid[0:96, 0:96]
    frames = np.empty((n_frames, 96, 96, 3), np.uint8)
    for i in range(n_frames):
        frame = np.stack([(x + i) % 96 * 2, (y * 2 + i // 3) % 192, np.full_like(x, 60)], axis=-1)
        cx, cy = (i * 3) % 80, (i // 27 * 11) % 80
        frame[cy:cy + 16, cx:cx + 16] = 250
        frames[i] = frame
    return frames


@pytest.mark.slow
def test_a_four_minute_episode_shows_no_decode_drift_and_a_lost_frame_is_found(tmp_path):
    from demogate.lerobot_io import AlignedEpisodeFrames, build_features, iter_episode_video_frames, write_dataset
    from stages.gate_e import (
        _mad,
        _thumbnail,
        drift_centres,
        raw_frames_needed,
        raw_video_frames,
        window_drift,
        window_frames,
    )

    fps, n = 20, 4 * 60 * 20
    raw_frames = _moving_scene(n + 4)
    raw_path = tmp_path / "camera.wrist.mp4"
    encode_video(raw_path, raw_frames, fps=fps, codec="libx264", gop=2)
    # The master timeline skips two raw frames (the camera ran a little fast): the table names them.
    k = np.arange(n)
    named = k + (k >= n // 3) + (k >= 2 * n // 3)
    features = build_features(["j"], ["j"], {"wrist": (96, 96, 3)}, {})
    episode = AlignedEpisodeFrames(episode_uuid="long", t=k / fps, state=np.zeros((n, 1), np.float32),
                                   action=np.zeros((n, 1), np.float32),
                                   images={"wrist": decode_video(raw_path)[named]}, extras={}, task="sweep")
    root = write_dataset(tmp_path / "release", "test/long", fps, features, [episode], robot_type="none",
                         video_codec="libx264").root
    centres = drift_centres(n)
    needed = window_frames(centres, n)
    release = {f: _thumbnail(img) for _, f, img in iter_episode_video_frames(root, "observation.images.wrist", [0])
               if f in needed}

    def verdicts(table):
        raw = {i: _thumbnail(img) for i, img in raw_video_frames(raw_path, raw_frames_needed(table, needed)).items()}
        return [window_drift(release, raw, table, c)[0] for c in centres]

    assert verdicts(named) == ["ok", "ok", "ok"]
    # LeRobot's own timestamp-based decoding agrees with the table row at the end of the episode too.
    dataset = load_dataset(root, "test/long")
    last = np.round(dataset[n - 1]["observation.images.wrist"].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
    shown = next(img for _, f, img in iter_episode_video_frames(root, "observation.images.wrist", [0]) if f == n - 1)
    assert _mad(last, shown) < 1.0
    # A raw frame lost a minute in, without the table knowing: the start stays right, later samples drift.
    assert verdicts(named - (k >= n // 4)) == ["ok", "drift", "drift"]
