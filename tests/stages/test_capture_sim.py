import json

import numpy as np

from demogate.io import column_array, read_model, read_table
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
    truths = list((tiny_project / "data/capture_truth").glob("*.json"))
    assert truths and not list((tiny_project / "data/capture").rglob("*truth*"))
    truth = json.loads(truths[0].read_text())
    assert {"clocks", "outcome"} <= set(truth)
