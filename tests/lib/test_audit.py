"""demogate.audit on LeRobot v3 datasets written by LeRobot itself: every detector fires on its defect and
stays quiet on clean data; broken files get findings naming them; the audited files never change."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogate.audit import Severity, audit
from demogate.audit.checks import (
    AuditContext,
    _median_of_sorted,
    _quantile_of_sorted,
    check_action_state,
    check_duplicates,
    check_frozen,
    check_joint_units,
    check_spikes,
    check_stats,
    check_timestamps,
    check_videos,
)
from demogate.audit.cli import EXIT_CLEAN, EXIT_FINDINGS, EXIT_UNUSABLE, main
from demogate.audit.dataset import AuditDataset, Episode, VideoFile, VideoSegment, load, read_video_times
from demogate.audit.robot import robot_limits
from demogate.io import sha256_file
from tests.fixtures.lerobot_defects import (
    PANDA_DIMENSIONS,
    PANDA_HOME,
    episode_column,
    panda_motion,
    restrict_stats_to_episodes,
    rewrite_column,
    truncate_video_at,
    video_file,
    write_defective_panda,
    write_panda_dataset,
)
from tests.fixtures.make_foreign_lerobot import write_foreign_lerobot

REPO = Path(__file__).resolve().parents[2]
NUMERIC = ["observation.state", "observation.velocity", "action"]
CLEAN_FRAMES = 60


def _hashes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}


def _ids(report, episode=None) -> set[str]:
    return {f.check for f in report.findings if episode is None or f.episode == episode}


@pytest.fixture(scope="module")
def panda_clean(tmp_path_factory) -> Path:
    """6 clean Panda episodes, train 0..3 / test 4..5, stats.json over the train split only."""
    root = tmp_path_factory.mktemp("audit") / "panda_clean"
    write_panda_dataset(root, episodes=6, frames=CLEAN_FRAMES, splits={"train": "0:4", "test": "4:6"})
    restrict_stats_to_episodes(root, [0, 1, 2, 3], NUMERIC)
    return root


@pytest.fixture
def panda_copy(panda_clean, tmp_path) -> Path:
    dest = tmp_path / "dataset"
    shutil.copytree(panda_clean, dest)
    return dest


@pytest.fixture(scope="module")
def panda_defective(tmp_path_factory):
    root = tmp_path_factory.mktemp("audit") / "panda_defective"
    defects = write_defective_panda(root, frames=60)
    return root, defects


def test_clean_dataset_has_no_findings_and_every_check_applies(panda_clean):
    before = _hashes(panda_clean)
    report = audit(panda_clean, robot_limits("panda"))
    assert report.findings == [], [f.to_dict() for f in report.findings]
    assert {"joint_units", "stats", "duplicates", "videos", "action_state", "timestamps"} <= set(report.ran)
    assert report.episodes == 6 and report.frames == 6 * CLEAN_FRAMES
    assert _hashes(panda_clean) == before


def test_the_foreign_so100_dataset_shows_only_its_action_wrap_around(tmp_path):
    # Its writer leads the state by np.roll(state, -2): the last two actions wrap to the first states, a
    # real discontinuity into frame 18 of every episode, and the only thing wrong with that dataset.
    write_foreign_lerobot(tmp_path / "so100", episodes=3, frames=20)
    report = audit(tmp_path / "so100")
    assert {(f.check, f.feature, f.evidence["frames"][0]) for f in report.findings} == {("motion.spike", "action", 18)}
    assert sorted(f.episode for f in report.findings) == [0, 1, 2]
    assert {s.check for s in report.skipped} == {"joint_units", "episode_lengths"}


# Each injected defect, the finding that must name it, and the episode it must name (None: dataset level).
EXPECTED = {
    "non_finite": ("values.non_finite", 1),
    "frozen": ("values.frozen", 3),
    "teleport": ("motion.spike", 4),
    "sign_flip": ("action.sign_flip", 5),
    "permuted": ("action.permuted", 6),
    "degrees": ("units.degrees_for_radians", 7),
    "drop": ("time.dropped_frames", 8),
    "clock_jump": ("time.clock_jump", 9),
    "task_index": ("tasks.unknown_index", 10),
    "duplicate_across_splits": ("splits.duplicate_across", 13),
    "video_truncated": ("video.frame_count", 15),
    "stats_leak": ("stats.heldout_leak", None),
}


def test_every_injected_defect_is_found_where_it_was_planted_and_nothing_else(panda_defective):
    root, defects = panda_defective
    before = _hashes(root)
    report = audit(root, robot_limits("panda"))
    assert {d.name for d in defects} == set(EXPECTED)
    for defect in defects:
        check, episode = EXPECTED[defect.name]
        assert any(f.check == check and f.episode == episode for f in report.findings), defect
    # State in degrees against actions in radians is also a units mismatch between the two.
    expected = {EXPECTED[d.name] for d in defects} | {("action.scale_mismatch", 7)}
    unexpected = [f.to_dict() for f in report.findings if (f.check, f.episode) not in expected]
    assert unexpected == []
    # A drop and a clock jump are told apart, not both called gaps.
    assert "time.clock_jump" not in _ids(report, 8) and "time.dropped_frames" not in _ids(report, 9)
    leak = next(f for f in report.findings if f.check == "stats.heldout_leak")
    assert leak.evidence["held_out"] == [12, 13, 14, 15] and leak.file == "meta/stats.json"
    assert _hashes(root) == before


def test_stats_over_all_episodes_leak_only_when_episodes_are_held_out(panda_clean, tmp_path):
    root = tmp_path / "leaky"
    shutil.copytree(panda_clean, root)
    restrict_stats_to_episodes(root, list(range(6)), NUMERIC)  # what LeRobot's writer stores
    assert "stats.heldout_leak" in _ids(audit(root))
    info = json.loads((root / "meta/info.json").read_text())
    info["splits"] = {"train": "0:6"}
    (root / "meta/info.json").write_text(json.dumps(info))
    assert not {"stats.heldout_leak", "stats.stale"} & _ids(audit(root))


def test_stats_matching_no_split_are_stale(panda_copy):
    restrict_stats_to_episodes(panda_copy, [0], ["action"])
    stale = [f for f in audit(panda_copy).findings if f.check == "stats.stale"]
    assert len(stale) == 1 and stale[0].evidence["features"] == ["action"]


def test_duplicate_within_a_split_is_a_warning_and_an_overlapping_split_an_error(panda_copy):
    rewrite_column(panda_copy, 1, "observation.state", episode_column(panda_copy, 0, "observation.state"))
    rewrite_column(panda_copy, 1, "observation.velocity", episode_column(panda_copy, 0, "observation.velocity"))
    rewrite_column(panda_copy, 1, "action", episode_column(panda_copy, 0, "action"))
    info = json.loads((panda_copy / "meta/info.json").read_text())
    info["splits"] = {"train": "0:4", "test": "3:6"}
    (panda_copy / "meta/info.json").write_text(json.dumps(info))
    findings = check_duplicates(load(panda_copy, read_videos=False), AuditContext())
    dup = [f for f in findings if f.check == "episodes.duplicate"]
    assert len(dup) == 1 and dup[0].severity == Severity.WARNING and dup[0].evidence["episodes"] == [0, 1]
    assert [(f.check, f.episode) for f in findings if f.severity == Severity.ERROR] == [("splits.overlap", 3)]


def test_degrees_sign_and_overrun_against_the_ur5e_and_panda_models(panda_copy):
    state = episode_column(panda_copy, 2, "observation.state").copy()
    state[:, 3] = -state[:, 3]  # Panda joint4 lives in [-3.07, -0.07]: negated it is outside, flipped back inside
    rewrite_column(panda_copy, 2, "observation.state", state)
    state = episode_column(panda_copy, 3, "observation.state").copy()
    state[:, 1] += 2.2  # joint2 past its 1.76 rad stop, neither degrees nor a sign error
    rewrite_column(panda_copy, 3, "observation.state", state)
    ds = load(panda_copy, read_videos=False)
    found = {(f.check, f.episode) for f in check_joint_units(ds, AuditContext(robot_limits("panda")))}
    assert found == {("units.sign_flip", 2), ("units.outside_joint_limits", 3)}
    # The UR5e's joints span +-2 pi (elbow +-pi): the same values fit it, so the robot model decides.
    assert check_joint_units(ds, AuditContext(robot_limits("ur5e"))) == []
    with pytest.raises(Exception, match="no robot model"):
        check_joint_units(ds, AuditContext())


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_robot_limits_are_the_simulated_cell_s(robot):
    from demogate.sim.kinematics import ForwardKinematics

    fk = ForwardKinematics(robot)
    limits = robot_limits(robot)
    assert limits.joint_names == fk.joint_names
    np.testing.assert_allclose(np.stack([limits.lower, limits.upper], axis=1), fk.joint_limits)


def _episode(t: np.ndarray, state: np.ndarray, action: np.ndarray | None = None) -> AuditDataset:
    """An in-memory dataset of one episode, for the time checks' arithmetic on exact timestamps."""
    ds = AuditDataset(root=Path("/nonexistent"), info={"fps": 10, "features": {
        "observation.state": {"dtype": "float32", "shape": [state.shape[1]]}}})
    features = {"observation.state": state}
    if action is not None:
        ds.info["features"]["action"] = {"dtype": "float32", "shape": [action.shape[1]]}
        features["action"] = action
    n = len(t)
    ds.episodes[0] = Episode(index=0, data_file="data/chunk-000/file-000.parquet", frame_index=np.arange(n),
                             global_index=np.arange(n), timestamp=t, task_index=np.zeros(n, int),
                             features=features)
    return ds


def test_median_and_quantile_from_one_sort_are_numpy_s_floats_bit_for_bit():
    rng = np.random.default_rng(3)
    for n in [*range(1, 30), 899, 900]:
        for q in (0.0, 0.1, 0.25, 1 / 3, 0.5, 0.75, 0.99, 1.0):
            x = rng.standard_normal((7, n)) * rng.choice([1e-6, 1.0, 1e6])
            x[:, : n // 3] = 0.0  # ties, as the steps of a joint holding still have
            ordered = np.sort(x, axis=1)
            np.testing.assert_array_equal(_quantile_of_sorted(ordered, q), np.quantile(x, q, axis=1))
            np.testing.assert_array_equal(_median_of_sorted(ordered), np.median(x, axis=1))


def test_a_drop_moves_the_robot_the_gap_s_worth_a_clock_jump_only_one_period():
    true_t = np.arange(40) / 10.0
    state = np.stack([np.sin(true_t), np.cos(0.5 * true_t)], axis=1)
    kept = np.r_[0:20, 24:40]  # four frames lost
    drop = check_timestamps(_episode(true_t[kept], state[kept]), AuditContext())
    assert [(f.check, f.evidence["gaps"][0]["frame"]) for f in drop] == [("time.dropped_frames", 20)]
    assert drop[0].evidence["gaps"][0]["gap_periods"] == 5.0
    jumped = true_t.copy()
    jumped[20:] += 2.0
    jump = check_timestamps(_episode(jumped, state), AuditContext())
    assert [f.check for f in jump] == ["time.clock_jump"]
    assert jump[0].evidence["jumps"][0]["motion_periods"] < 1.5
    backwards = true_t.copy()
    backwards[10] = backwards[8]
    assert "time.non_monotonic" in {f.check for f in check_timestamps(_episode(backwards, state), AuditContext())}
    slow = check_timestamps(_episode(true_t * 1.25, state), AuditContext())
    assert [f.check for f in slow] == ["time.period"]
    assert check_timestamps(_episode(true_t, state), AuditContext()) == []


def test_sign_flip_and_permutation_are_told_apart_and_a_faithful_action_is_quiet():
    t = np.arange(120) / 10.0
    state = np.stack([np.sin(0.9 * t + k) * (0.5 + 0.1 * k) for k in range(4)], axis=1) + PANDA_HOME[:4]
    action = np.roll(state, -2, axis=0)
    action[-2:] = state[-1]
    assert check_action_state(_episode(t, state, action), AuditContext()) == []
    flipped = action.copy()
    flipped[:, 2] *= -1
    found = check_action_state(_episode(t, state, flipped), AuditContext())
    assert [(f.check, f.evidence["dims"]) for f in found] == [("action.sign_flip", [2])]
    swapped = action[:, [0, 3, 2, 1]]
    found = check_action_state(_episode(t, state, swapped), AuditContext())
    assert [(f.check, f.evidence["action_to_state"]) for f in found] == [("action.permuted", {"1": 3, "3": 1})]
    in_degrees = action.copy()
    in_degrees[:, 1] = np.rad2deg(in_degrees[:, 1])
    found = check_action_state(_episode(t, state, in_degrees), AuditContext())
    assert [(f.check, f.evidence["dims"]) for f in found] == [("action.scale_mismatch", [1])]


def test_slow_drift_off_the_grid_without_any_gap():
    t = np.arange(120) / 10.0 * 1.01  # 1 % slow: within the period tolerance, 0.12 s off by the end
    state = np.stack([np.sin(t), np.cos(t)], axis=1)
    found = check_timestamps(_episode(t, state), AuditContext())
    assert [f.check for f in found] == ["time.drift"] and found[0].evidence["max_drift_s"] > 0.1


def test_video_window_off_the_frame_grid():
    ds = _episode(np.arange(20) / 10.0, np.zeros((20, 2)))
    ds.info["features"]["cam"] = {"dtype": "video", "shape": [4, 4, 3], "names": ["height", "width", "channels"]}
    ds.segments = [VideoSegment(key="cam", episode=0, file="videos/cam/file-000.mp4", t_from=0.05, t_to=2.05)]
    ds.videos = {"videos/cam/file-000.mp4": VideoFile("videos/cam/file-000.mp4", 0.05 + np.arange(20) / 10.0,
                                                      None, 10.0, (4, 4))}
    assert [f.check for f in check_videos(ds, AuditContext())] == ["video.off_grid"]
    ds.segments[0] = VideoSegment(key="cam", episode=0, file="videos/cam/file-000.mp4", t_from=0.0, t_to=2.0)
    ds.videos["videos/cam/file-000.mp4"].frame_times[:] = np.arange(20) / 10.0
    assert check_videos(ds, AuditContext()) == []


def test_clipped_dimension_and_a_stray_file_in_data(panda_copy):
    for ep in range(6):
        state = episode_column(panda_copy, ep, "observation.state").copy()
        state[:, 0] = np.clip(state[:, 0], -0.1, 0.1)
        rewrite_column(panda_copy, ep, "observation.state", state)
    (panda_copy / "data/chunk-000/notes.txt").write_text("exported by hand")
    findings = audit(panda_copy).findings
    saturated = [f for f in findings if f.check == "values.saturated"]
    assert len(saturated) == 1 and saturated[0].evidence["dims"] == [0]
    stray = [f for f in findings if f.check == "structure.stray_file"]
    assert [f.file for f in stray] == ["data/chunk-000/notes.txt"] and stray[0].severity == Severity.WARNING


def test_frame_index_and_global_index_breaks(panda_copy):
    frame_index = episode_column(panda_copy, 2, "frame_index").copy()
    frame_index[30:] += 1
    rewrite_column(panda_copy, 2, "frame_index", frame_index)
    index = episode_column(panda_copy, 4, "index").copy()
    index[10] = index[9]
    rewrite_column(panda_copy, 4, "index", index)
    found = {(f.check, f.episode) for f in audit(panda_copy).findings}
    assert {("index.frame_index", 2), ("index.global_index", 4)} <= found


def test_rows_of_episodes_interleaved_in_the_data_file_load_as_the_same_episodes(panda_defective, tmp_path):
    """LeRobot's writer keeps an episode's rows together (the episodes are then views of the file's columns);
    a file whose rows are shuffled must give the same episodes and the same findings."""
    import pyarrow.parquet as pq

    root, _ = panda_defective
    shuffled = shutil.copytree(root, tmp_path / "shuffled")
    data = sorted((shuffled / "data").glob("*/*.parquet"))[0]
    table = pq.read_table(data)
    # Round robin: frame 0 of every episode, then frame 1 of every episode...; each episode's own rows in order.
    order = np.lexsort((table.column("episode_index").to_numpy(), table.column("frame_index").to_numpy()))
    assert not np.array_equal(order, np.arange(table.num_rows))
    pq.write_table(table.take(order), data)
    in_order, interleaved = load(root), load(shuffled)
    assert sorted(in_order.episodes) == sorted(interleaved.episodes)
    for ep, rows in in_order.episodes.items():
        other = interleaved.episodes[ep]
        assert set(rows.features) == set(other.features)
        for key, values in rows.features.items():
            np.testing.assert_array_equal(values, other.features[key])
        np.testing.assert_array_equal(rows.frame_index, other.frame_index)
    assert [f.to_dict() for f in audit(root).findings] == [f.to_dict() for f in audit(shuffled).findings]


def test_unreadable_parquet_missing_meta_and_truncated_video_are_findings_naming_the_file(panda_copy):
    data = next((panda_copy / "data").glob("*/*.parquet"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    (panda_copy / "meta/tasks.parquet").unlink()
    truncate_video_at(panda_copy, 2 * CLEAN_FRAMES + 5)
    before = _hashes(panda_copy)
    report = audit(panda_copy)
    by_check = {f.check: f for f in report.findings}
    assert by_check["structure.parquet_unreadable"].file == data.relative_to(panda_copy).as_posix()
    assert by_check["structure.meta_missing"].file == "meta/tasks.parquet"
    skipped = {s.check: s.reason for s in report.skipped}
    assert skipped["timestamps"] == skipped["tasks"] == "no episode rows could be read from data/"
    # With the rows unreadable, meta/episodes lengths still expose the truncated mp4.
    short = [f for f in report.findings if f.check == "video.frame_count"]
    assert [f.episode for f in short] == [2, 3, 4, 5] and short[0].file == video_file(panda_copy).relative_to(
        panda_copy).as_posix()
    assert _hashes(panda_copy) == before


def test_truncated_video_names_the_file_and_each_short_episode(panda_copy):
    file = truncate_video_at(panda_copy, 3 * CLEAN_FRAMES + 10)
    found = [f for f in audit(panda_copy).findings if f.check == "video.frame_count"]
    rel = file.relative_to(panda_copy).as_posix()
    assert [f.episode for f in found] == [3, 4, 5] and all(f.file == rel for f in found)
    assert found[0].evidence["video_frames"] == 10 and found[0].evidence["parquet_rows"] == CLEAN_FRAMES


def test_a_corrupt_frame_payload_is_found_when_frames_are_decoded(panda_copy):
    import av

    file = video_file(panda_copy)
    with av.open(str(file)) as container:
        packets = [(p.pos, p.size) for p in container.demux(container.streams.video[0]) if p.size]
    pos, size = packets[CLEAN_FRAMES + 25]  # inside episode 1, container index intact
    data = bytearray(file.read_bytes())
    data[pos:pos + size] = b"\xab" * size
    file.write_bytes(bytes(data))
    assert "video.undecodable" not in _ids(audit(panda_copy))  # packets all there: demuxing cannot tell
    report = audit(panda_copy, decode_videos=True)
    broken = [f for f in report.findings if f.check == "video.undecodable"]
    assert len(broken) == 1 and broken[0].file == file.relative_to(panda_copy).as_posix()
    assert broken[0].evidence["frames_decoded"] < 2 * CLEAN_FRAMES


def test_schema_dtype_and_ledger_against_info_json(panda_copy):
    info_file = panda_copy / "meta/info.json"
    info = json.loads(info_file.read_text())
    info["features"]["action"]["dtype"] = "int64"
    info["features"]["observation.velocity"]["shape"] = [9]
    info["features"]["observation.effort"] = {"dtype": "float32", "shape": [7], "names": None}
    info["total_frames"] += 1
    info_file.write_text(json.dumps(info))
    found = {(f.check, f.feature) for f in audit(panda_copy).findings}
    assert {("schema.dtype", "action"), ("schema.shape", "observation.velocity"),
            ("schema.column_missing", "observation.effort"), ("episodes.ledger", "total_frames")} <= found


def test_cli_exit_codes_reports_and_refusal_to_write_inside_the_dataset(panda_clean, panda_defective, tmp_path):
    out_json, out_md = tmp_path / "r.json", tmp_path / "r.md"
    assert main([str(panda_clean), "--robot", "panda", "--json", str(out_json), "--md", str(out_md)]) == EXIT_CLEAN
    assert json.loads(out_json.read_text())["findings"] == [] and "No findings." in out_md.read_text()
    root, _ = panda_defective
    before = _hashes(root)
    assert main([str(root), "--json", str(out_json), "--md", str(out_md)]) == EXIT_FINDINGS
    report = json.loads(out_json.read_text())
    assert report["robot"] == "panda"  # from info.json robot_type
    assert {"check", "severity", "episode", "file", "feature", "message", "evidence"} <= set(report["findings"][0])
    assert "| error | stats.heldout_leak |" in out_md.read_text()
    assert main([str(root), "--json", str(root / "meta/audit.json")]) == EXIT_UNUSABLE
    assert main([str(tmp_path / "nowhere")]) == EXIT_UNUSABLE
    assert _hashes(root) == before


def test_warning_gate_and_an_unusable_dataset_through_the_console_entry_point(panda_copy, tmp_path):
    # Frozen action is a warning: it passes the default gate and fails --fail-on warning.
    action = episode_column(panda_copy, 1, "action").copy()
    action[10:] = action[10]
    rewrite_column(panda_copy, 1, "action", action)
    restrict_stats_to_episodes(panda_copy, [0, 1, 2, 3], NUMERIC)
    args = [str(panda_copy), "--robot", "panda", "--json", str(tmp_path / "r.json"), "--md", str(tmp_path / "r.md")]
    assert main(args) == EXIT_CLEAN
    assert main(args + ["--fail-on", "warning"]) == EXIT_FINDINGS
    (panda_copy / "meta/info.json").write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "demogate.audit", str(panda_copy)], capture_output=True, text=True,
                          cwd=REPO)
    assert proc.returncode == EXIT_UNUSABLE and "Traceback" not in proc.stderr
    assert "meta/info.json" in proc.stderr and "not valid JSON" in proc.stderr
    assert video_file(panda_copy).is_file()


# ------------------------------------------------------------------------------------------------ seed-001 HDF5


def _seed_dir(root: Path, edits: dict[int, object] | None = None, drop_probability: float = 0.0) -> Path:
    from tests.fixtures.make_seed001_hdf5 import write_seed001_episode

    for i in range(3):
        write_seed001_episode(root / f"episode_{i}.h5", edit=(edits or {}).get(i), seed=i, n_frames=90,
                              drop_probability=drop_probability)
    return root


def test_hdf5_clean_directory_only_notes_its_held_orientation(tmp_path):
    root = _seed_dir(tmp_path / "seed")
    report = audit(root)
    # The targets hold rx = 180, ry = 0 throughout: a constant action dimension (std 0 in normalisation).
    gating = [f for f in report.findings if f.severity >= Severity.WARNING]
    assert [(f.check, f.feature, f.evidence["dims"]) for f in gating] == [("values.dead_dimension", "action", [3, 4])]
    # Waypoint dwells and gripper end stops sit on their extremes: a note only, never a warning.
    assert {f.check for f in report.findings if f.severity == Severity.INFO} == {"values.saturated"}
    assert {"timestamps", "action_state", "spikes", "duplicates"} <= set(report.ran)
    assert "stats" in {s.check for s in report.skipped}


def test_hdf5_drops_clock_jump_nan_and_a_broken_file(tmp_path):
    def jump(arrays):
        arrays["timestamps"] = arrays["timestamps"].copy()
        arrays["timestamps"][30:] += 0.5  # mid-move (at frame 45 the pick dwells: nothing to tell by)

    def nan(arrays):
        arrays["observations/robot_current"] = arrays["observations/robot_current"].copy()
        arrays["observations/robot_current"][30, 2] = np.nan

    root = _seed_dir(tmp_path / "seed", {0: jump, 1: nan})
    from tests.fixtures.make_seed001_hdf5 import write_seed001_episode

    write_seed001_episode(root / "episode_3.h5", seed=3, n_frames=90, edit=lambda a: a.pop("actions/robot_target"))
    write_seed001_episode(root / "episode_4.h5", seed=4, n_frames=90, drop_probability=0.06)
    before = _hashes(root)
    report = audit(root)
    found = {(f.check, f.file) for f in report.findings}
    assert ("time.clock_jump", "episode_0.h5") in found
    assert ("values.non_finite", "episode_1.h5") in found
    broken = [f for f in report.findings if f.check == "structure.hdf5_layout"]
    assert [(f.file, f.feature) for f in broken] == [("episode_3.h5", "actions/robot_target")]
    drops = [f for f in report.findings if f.file == "episode_4.h5" and f.check.startswith("time.")]
    assert drops and {f.check for f in drops} <= {"time.dropped_frames", "time.gap"}  # frames lost, never a jump
    assert _hashes(root) == before
    assert main([str(root), "--json", str(tmp_path / "r.json"), "--md", str(tmp_path / "r.md")]) == EXIT_FINDINGS


def test_metadata_defects_each_get_their_finding(panda_copy):
    import pyarrow as pa
    import pyarrow.parquet as pq

    info_file, stats_file = panda_copy / "meta/info.json", panda_copy / "meta/stats.json"
    info = json.loads(info_file.read_text())
    info["codebase_version"] = "v2.1"
    info["total_tasks"] = 3
    info["features"]["observation.images.front"]["shape"] = [96, 128, 3]
    info_file.write_text(json.dumps(info))
    stats = json.loads(stats_file.read_text())
    del stats["action"]
    stats["observation.state"]["q10"] = stats["observation.state"]["q90"]
    stats_file.write_text(json.dumps(stats))
    velocity = episode_column(panda_copy, 2, "observation.velocity")
    rewrite_column(panda_copy, 2, "observation.velocity", velocity + 1.0)  # per-episode stats now stale
    data = next((panda_copy / "data").glob("*/*.parquet"))
    table = pq.read_table(data)
    pq.write_table(table.append_column("operator_note", pa.array(["x"] * table.num_rows)), data)
    findings = {(f.check, f.episode, f.feature) for f in audit(panda_copy).findings}
    assert {("structure.codebase_version", None, "codebase_version"), ("tasks.count", None, "total_tasks"),
            ("video.resolution", None, "observation.images.front"), ("stats.feature_missing", None, "action"),
            ("stats.quantile_order", None, "observation.state"), ("stats.episode_stale", 2, "observation.velocity"),
            ("schema.undeclared_column", None, "operator_note")} <= findings


def test_missing_video_file_is_named_with_its_episodes(panda_copy):
    file = video_file(panda_copy)
    file.unlink()
    missing = [f for f in audit(panda_copy).findings if f.check == "video.missing"]
    assert len(missing) == 1 and missing[0].file == file.relative_to(panda_copy).as_posix()
    assert missing[0].evidence["episodes"] == list(range(6))


def test_start_offset_jitter_and_length_outliers_in_memory():
    t = np.arange(60) / 10.0
    state = np.stack([np.sin(t), np.cos(t)], axis=1)
    assert [f.check for f in check_timestamps(_episode(t + 0.5, state), AuditContext())] == ["time.start_offset"]
    # Steps alternate 87 / 113 ms: the right period on average, 13 ms off it every frame.
    shaky = np.r_[0.0, np.cumsum(np.where(np.arange(59) % 2, 0.113, 0.087))]
    assert [f.check for f in check_timestamps(_episode(shaky, state), AuditContext())] == ["time.jitter"]
    from demogate.audit.checks import check_episode_lengths

    ds = _episode(t, state)
    for ep, n in enumerate([60, 60, 61, 59, 60, 12], start=1):
        ds.episodes[ep] = Episode(index=ep, data_file="data/chunk-000/file-000.parquet", frame_index=np.arange(n),
                                  global_index=None, timestamp=t[:n], task_index=None,
                                  features={"observation.state": state[:n]})
    assert [(f.check, f.episode) for f in check_episode_lengths(ds, AuditContext())] == [
        ("episodes.length_outlier", 6)]


# ------------------------------------------------------------------------------------------------ real clean data


def test_the_tiny_release_of_the_pipeline_has_no_errors_or_warnings(tiny_project):
    # The project's own release: a Panda with a gripper, teleoperated, with mask, code and diagnostic columns.
    root = tiny_project / "data/release/dataset"
    before = _hashes(root)
    report = audit(root, robot_limits("panda"))
    gating = [f.to_dict() for f in report.findings if f.severity >= Severity.WARNING]
    assert gating == []
    assert {"action_state", "spikes", "joint_units", "stats", "episode_stats", "frozen"} <= set(report.ran)
    assert report.episodes >= 2 and report.frames > 0
    assert _hashes(root) == before


def _arm_dataset(episodes: dict[int, dict[str, np.ndarray]], fps: int = 20, names: bool = True,
                 extra: dict[str, dict] | None = None) -> AuditDataset:
    """In-memory episodes of a Panda with a gripper at ``fps``: observation.state and action of 7 joints plus
    the gripper (named, or unnamed when ``names`` is False), and any ``extra`` features declared."""
    arm = {"dtype": "float32", "shape": [8], "names": PANDA_DIMENSIONS if names else None}
    ds = AuditDataset(root=Path("/nonexistent"), info={"fps": fps, "features": {
        "observation.state": dict(arm), "action": dict(arm), **(extra or {})}})
    for ep, features in episodes.items():
        n = len(features["observation.state"])
        ds.episodes[ep] = Episode(index=ep, data_file="data/chunk-000/file-000.parquet", frame_index=np.arange(n),
                                  global_index=None, timestamp=np.arange(n) / fps, task_index=np.zeros(n, int),
                                  features=features)
    return ds


def _grasp(frames: int = 200, fps: int = 20, episode: int = 0) -> dict[str, np.ndarray]:
    """A pick: joints sweep; at mid-episode the command closes (closed fraction 0 -> 1 at the 0.4/frame rate
    limit) and the fingers follow from 0.08 m to a 0.02 m grasp, 28 mm a frame at most."""
    t = np.arange(frames) / fps
    joints = panda_motion(t, episode)[:, :7]
    closed = np.clip((np.arange(frames) - frames // 2) * 0.4, 0.0, 1.0)
    width = np.maximum(0.08 - np.clip(np.arange(frames) - frames // 2 - 1, 0, None) * 0.028, 0.02)
    state = np.hstack([joints, width[:, None]])
    action = np.hstack([np.roll(joints, -2, axis=0), closed[:, None]])
    action[-2:, :7] = joints[-1]
    return {"observation.state": state, "action": action}


def test_the_gripper_gets_a_range_check_not_the_joints_sign_and_scale_checks():
    panda = robot_limits("panda")
    ds = _arm_dataset({0: _grasp()})
    # The opening shrinks as the close command rises, in metres against a fraction: correct physics.
    for robot in (panda, None):
        ctx = AuditContext(robot)
        assert check_action_state(ds, ctx) == [] and check_spikes(ds, ctx) == []
    assert check_joint_units(ds, AuditContext(panda)) == []
    # Without names, the dimension beyond the model's 7 joints is the gripper.
    unnamed = _arm_dataset({0: _grasp()}, names=False)
    assert check_action_state(unnamed, AuditContext(panda)) == []
    # The joints are still checked: a flipped joint is found beside the gripper.
    flipped = _grasp()
    flipped["action"][:, 2] *= -1
    found = check_action_state(_arm_dataset({0: flipped}), AuditContext(panda))
    assert [(f.check, f.evidence["dims"]) for f in found] == [("action.sign_flip", [2])]
    # An opening in millimetres is outside the 0..0.08 m the Panda's fingers span.
    in_mm = _grasp()
    in_mm["observation.state"][:, 7] *= 1000
    found = check_joint_units(_arm_dataset({0: in_mm}), AuditContext(panda))
    assert [(f.check, f.evidence["dims"]) for f in found] == [("units.gripper_range", [7])]


def test_a_fast_teleop_jog_within_the_velocity_limit_is_no_spike_a_teleport_is():
    panda = robot_limits("panda")
    rng = np.random.default_rng(0)
    jog = _grasp()
    # Joint 4 rests (sensor noise only), then the operator flicks it: two frames at 1 rad/s (limit 2 rad/s),
    # hundreds of times its resting step.
    rest = PANDA_HOME[3] + rng.normal(0, 1e-4, 200)
    rest[120:] += 0.1
    rest[121] -= 0.05
    jog["observation.state"][:, 3] = rest
    jog["action"][:, 3] = np.roll(rest, -2)
    jog["action"][-2:, 3] = rest[-1]
    ds = _arm_dataset({0: jog})
    assert check_spikes(ds, AuditContext(panda)) == []
    # Without a model nothing says what the joint can do: hundreds of times its typical step is a spike.
    assert {f.evidence["dims"][0] for f in check_spikes(ds, AuditContext())} == {3}
    teleport = _grasp()
    teleport["observation.state"][70, 0] += 0.8
    found = check_spikes(_arm_dataset({0: teleport}), AuditContext(panda))
    assert [(f.check, f.feature, f.evidence["dims"], f.evidence["frames"]) for f in found] == [
        ("motion.spike", "observation.state", [0], [70, 71])]


def test_masks_and_codes_are_not_stalls_diagnostics_only_notes_observations_warnings():
    extra = {"observation.velocity": {"dtype": "float32", "shape": [2], "names": None},
             "demogate.mask_force": {"dtype": "bool", "shape": [3], "names": ["pad", "missing", "stale"]},
             "action_is_pad": {"dtype": "float32", "shape": [1], "names": None},
             "demogate.authority": {"dtype": "int64", "shape": [1], "names": None},
             "demogate.uncertainty": {"dtype": "float32", "shape": [2], "names": ["a", "b"]}}
    episodes = {}
    for ep in range(2):
        arrays = _grasp(episode=ep)
        n = len(arrays["action"])
        arrays.update({"observation.velocity": np.zeros((n, 2)), "demogate.mask_force": np.zeros((n, 3)),
                       "action_is_pad": np.zeros((n, 1)), "demogate.authority": np.full((n, 1), 2.0),
                       "demogate.uncertainty": np.tile([0.0128, 0.0067], (n, 1))})
        episodes[ep] = arrays
    found = check_frozen(_arm_dataset(episodes, extra=extra), AuditContext(robot_limits("panda")))
    by_severity = {(f.check, f.feature, f.severity) for f in found}
    assert by_severity == {("values.frozen", "observation.velocity", Severity.WARNING),
                           ("values.dead_dimension", "observation.velocity", Severity.WARNING),
                           ("values.frozen", "demogate.uncertainty", Severity.INFO),
                           ("values.dead_dimension", "demogate.uncertainty", Severity.INFO)}


def _lerobot_stats(episodes: list[np.ndarray]) -> dict:
    """stats.json of one feature as LeRobot's writer computes it: per episode, then aggregated."""
    from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats

    per_episode = [{"f": get_feature_stats(v.astype(np.float32), axis=0, keepdims=False)} for v in episodes]
    return {k: np.asarray(v).tolist() for k, v in aggregate_stats(per_episode)["f"].items()}


def test_stats_of_constant_float32_columns_and_of_nan_columns_are_not_stale():
    # A bound constant per stream: LeRobot's float32 mean(x^2) - mean(x)^2 gives it a std of ~1e-5, not 0.
    bound = [np.tile([0.0128, 0.0067, 0.0076], (n, 1)) for n in (140, 160)]
    # A column NaN where the value is unknown.
    rng = np.random.default_rng(1)
    unknown = [rng.normal(0.5, 0.1, (n, 2)) for n in (140, 160)]
    unknown[0][10:30, 1] = np.nan
    extra = {"bound": {"dtype": "float32", "shape": [3], "names": None},
             "unknown": {"dtype": "float32", "shape": [2], "names": None}}
    episodes = {}
    for ep in range(2):
        arrays = _grasp(frames=len(bound[ep]), episode=ep)
        arrays.update({"bound": bound[ep].astype(np.float32).astype(np.float64),
                       "unknown": unknown[ep].astype(np.float32).astype(np.float64)})
        episodes[ep] = arrays
    ds = _arm_dataset(episodes, extra=extra)
    known = [v[~np.isnan(v).any(axis=1)] for v in unknown]
    ds.stats = {"observation.state": _lerobot_stats([e["observation.state"] for e in episodes.values()]),
                "action": _lerobot_stats([e["action"] for e in episodes.values()]),
                "bound": _lerobot_stats(bound),
                "unknown": {"mean": np.nanmean(np.concatenate(unknown), 0).tolist(),
                            "std": np.nanstd(np.concatenate(unknown), 0).tolist(),
                            "min": np.min(np.concatenate(known), 0).tolist(),
                            "max": np.max(np.concatenate(known), 0).tolist()}}
    assert ds.stats["bound"]["std"][0] > 1e-6  # the rounding this is about
    assert check_stats(ds, AuditContext()) == []
    ds.stats["unknown"]["mean"][1] += 0.05  # off by half a std: truly stale
    stale = check_stats(ds, AuditContext())
    assert [(f.check, f.evidence["features"]) for f in stale] == [("stats.stale", ["unknown"])]


# ------------------------------------------------------------------------------------------------ speed paths


def _demuxed(file: Path) -> tuple[np.ndarray, list[tuple[int, int]]]:
    import av

    with av.open(str(file)) as container:
        stream = container.streams.video[0]
        packets = [(p.pts * float(stream.time_base), p.pos, p.size) for p in container.demux(stream)
                   if p.pts is not None and p.size]
    return np.sort([t for t, _, _ in packets]), [(pos, size) for _, pos, size in packets]


def test_the_sample_table_gives_the_demuxer_s_frame_times_on_whole_and_cut_files(panda_copy, tmp_path):
    from demogate.audit.mp4 import Unsupported, read_sample_times

    file = video_file(panda_copy)
    times, packets = _demuxed(file)
    table = read_sample_times(file)
    assert len(times) == 6 * CLEAN_FRAMES and np.array_equal(np.sort(table.times), times)
    assert table.fps == 30 and table.size == (48, 64)
    data = file.read_bytes()
    pos, size = packets[2 * CLEAN_FRAMES + 5]
    # Cut where a frame starts, and inside a frame (FFmpeg hands out the part that is there).
    for cut, kept in ((pos, 2 * CLEAN_FRAMES + 5), (pos + size // 2, 2 * CLEAN_FRAMES + 6)):
        short = tmp_path / f"cut_{cut}.mp4"
        short.write_bytes(data[:cut])
        demuxed, _ = _demuxed(short)
        assert len(demuxed) == kept and np.array_equal(np.sort(read_sample_times(short).times), demuxed)
    # Cut inside the moov box: nothing to interpret, so the audit leaves the file to PyAV, which fails on it.
    header = tmp_path / "header_only.mp4"
    header.write_bytes(data[:200])
    with pytest.raises(Unsupported):
        read_sample_times(header)
    video = read_video_times(tmp_path, header.name)
    assert video.error and len(video.frame_times) == 0


def test_a_fragmented_mp4_is_left_to_the_demuxer_with_the_same_result(panda_copy, tmp_path):
    import av

    from demogate.audit.mp4 import Unsupported, read_sample_times

    source = video_file(panda_copy)
    fragmented = tmp_path / "fragmented.mp4"
    with av.open(str(source)) as src, av.open(str(fragmented), "w",
                                                options={"movflags": "frag_keyframe+empty_moov"}) as dst:
        stream = dst.add_stream_from_template(src.streams.video[0], opaque=True)  # remux, no codec
        for packet in src.demux(src.streams.video[0]):
            if packet.size:
                packet.stream = stream
                dst.mux(packet)
    with pytest.raises(Unsupported, match="fragmented"):
        read_sample_times(fragmented)
    demuxed, _ = _demuxed(fragmented)
    video = read_video_times(tmp_path, fragmented.name)
    assert video.error is None and len(demuxed) == 6 * CLEAN_FRAMES
    assert np.array_equal(np.sort(video.frame_times), demuxed)


def test_order_statistics_match_numpy_s_median_bit_for_bit():
    from demogate.audit.checks import LOCAL_STEPS, _median3, _neighbour_median

    rng = np.random.default_rng(3)
    steps = np.round(np.abs(rng.normal(size=(4, 300))), 2)  # rounded: many ties, as resting joints give
    padded = np.pad(steps, ((0, 0), (LOCAL_STEPS, LOCAL_STEPS)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * LOCAL_STEPS + 1, axis=1)
    reference = np.median(np.delete(windows, LOCAL_STEPS, axis=-1), axis=-1)
    assert np.array_equal(_neighbour_median(steps), reference)
    three = np.pad(steps, ((0, 0), (1, 1)), mode="edge")
    assert np.array_equal(_median3(steps), np.median(np.lib.stride_tricks.sliding_window_view(three, 3, axis=1),
                                                     axis=-1))


def _limits_in_subprocess(cache: Path) -> tuple[dict, bool]:
    code = ("import json, sys; from demogate.audit.robot import robot_limits; r = robot_limits('panda'); "
            "print(json.dumps({'lower': r.lower.tolist(), 'upper': r.upper.tolist(), "
            "'max_velocity': r.max_velocity.tolist(), 'mujoco': 'mujoco' in sys.modules}))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True,
                          env={**os.environ, "XDG_CACHE_HOME": str(cache), "PYTHONPATH": str(REPO)})
    out = json.loads(proc.stdout)
    return out, out.pop("mujoco")


def test_robot_limits_are_cached_by_their_sources_content(tmp_path):
    from demogate.audit.robot import read_model_limits

    model, mjcf = read_model_limits("panda")
    expected = {"lower": model.lower.tolist(), "upper": model.upper.tolist(),
                "max_velocity": model.max_velocity.tolist()}
    first, imported = _limits_in_subprocess(tmp_path)
    assert first == expected and imported  # nothing cached yet: read from the model
    cache = tmp_path / "demogate" / "audit-robot-limits.json"
    assert json.loads(cache.read_text())["robots"]["panda"]["mjcf"] == mjcf
    second, imported = _limits_in_subprocess(tmp_path)
    assert second == expected and not imported  # the cache answers, MuJoCo is never loaded
    # A cached entry whose MJCF no longer hashes the same is not trusted, even with plausible numbers in it.
    content = json.loads(cache.read_text())
    content["robots"]["panda"].update(mjcf_sha256="0" * 64, lower=[0.0] * 7)
    cache.write_text(json.dumps(content))
    third, imported = _limits_in_subprocess(tmp_path)
    assert third == expected and imported
    cache.write_text("{not json")
    assert _limits_in_subprocess(tmp_path) == (expected, True)


def test_an_audit_run_loads_no_video_decoder_simulator_or_dataframe_stack(panda_clean, tmp_path):
    """What makes the audit fast: a run on a LeRobot dataset imports numpy and pyarrow, not PyAV, MuJoCo,
    pyarrow.compute, pyarrow.fs, numpy.ma, pydantic, pandas, torch or LeRobot."""
    heavy = ["av", "mujoco", "pyarrow.compute", "pyarrow.fs", "pandas", "torch", "lerobot", "h5py", "numpy.ma", "pydantic"]
    code = ("import sys; from demogate.audit.cli import main; code = main(sys.argv[1:]); "
            f"print([m for m in {heavy!r} if m in sys.modules]); sys.exit(code)")
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "PYTHONPATH": str(REPO)}
    args = [sys.executable, "-c", code, str(panda_clean), "--robot", "panda", "--json", str(tmp_path / "r.json"),
            "--md", str(tmp_path / "r.md")]
    subprocess.run(args, capture_output=True, text=True, cwd=REPO, env=env)  # fills the robot-limits cache
    for run in (args, args[:4] + args[6:]):  # --robot panda, and the robot taken from info.json's robot_type
        proc = subprocess.run(run, capture_output=True, text=True, cwd=REPO, env=env)
        assert proc.returncode == EXIT_CLEAN, proc.stderr
        assert proc.stdout.strip() == "[]"
        report = json.loads((tmp_path / "r.json").read_text())
        assert {"videos", "joint_units"} <= set(report["checks_run"]) and report["robot"] == "panda"
