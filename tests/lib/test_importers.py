"""Importers: seed-001 HDF5 episodes and foreign LeRobot v3 datasets into the raw episode model.

Structural defects must raise an InputError naming the file and the field; value defects must reach
the validator's findings; what the source does not hold must stay absent and be named.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from demogate.errors import InputError
from demogate.importers import import_source
from demogate.io import column_array, read_table, sha256_file
from demogate.rawstore import read_episode_record, read_session_record
from demogate.validate import inspect_episode
from demogate.video import decode_video
from schemas.common import Provenance
from schemas.imported import Hdf5Source, ImportedEpisodeRecord, ImportedSessionRecord, LeRobotSource
from tests.fixtures.make_foreign_lerobot import JOINTS, TASK, write_foreign_lerobot
from tests.fixtures.make_seed001_hdf5 import write_seed001_episode
from tests.helpers import ROOT

UNKNOWN_FOR_EVERY_IMPORT = {"operator_id", "outcome", "reset", "authority_transitions", "safety_events",
                            "evaluation", "streams.*.seq", "streams.*.t_arrival"}


def hdf5_source(path: Path, **units) -> Hdf5Source:
    cfg = yaml.safe_load((ROOT / "conf/source/hdf5.yaml").read_text())["source"]  # a _global_ package file
    cfg["path"] = str(path)
    cfg["units"].update(units)
    return Hdf5Source.model_validate(cfg)


def episodes_of(converted) -> list[Path]:
    session = read_session_record(converted.session_dir / "session.json")
    return [converted.session_dir / "episodes" / u for b in session.blocks for u in b.episode_uuids]


def table(episode: Path, stream: str) -> pa.Table:
    return read_table(episode / f"{stream}.parquet")


# ------------------------------------------------------------------------------------------------
# seed-001 HDF5
# ------------------------------------------------------------------------------------------------


def test_hdf5_episodes_convert_with_values_frames_and_unknowns_intact(tmp_path):
    written = [write_seed001_episode(tmp_path / "src" / f"episode_{i:03d}.hdf5", seed=i, with_depth=i == 1)
               for i in range(2)]
    converted = import_source(hdf5_source(tmp_path / "src"), tmp_path / "work")
    session = read_session_record(converted.session_dir / "session.json")
    assert isinstance(session, ImportedSessionRecord) and session.source.format == "hdf5_seed001"
    assert set(session.source.files) == {"episode_000.hdf5", "episode_001.hdf5"}
    assert session.source.files["episode_000.hdf5"] == sha256_file(tmp_path / "src/episode_000.hdf5")
    assert all(b.captures == [] for b in session.blocks)
    not_applicable = {n.item for n in session.not_applicable}
    assert {"calibration_captures", "teleop.raw", "joint_state", "observations/images/depth"} <= not_applicable
    for episode, arrays in zip(episodes_of(converted), written):
        record = read_episode_record(episode / "episode.json")
        assert isinstance(record, ImportedEpisodeRecord) and record.provenance == Provenance.CONVERTED
        assert all(s.provenance == Provenance.CONVERTED for s in record.streams)
        # Unknown means None and named, never a placeholder value.
        assert record.operator_id is None and record.outcome is None and record.authority_transitions is None
        assert UNKNOWN_FOR_EVERY_IMPORT <= set(record.unknown_fields)
        assert record.robot == "dobot_cr3" and record.tasks == ["pick up the red block and place it in the box"]
        np.testing.assert_array_equal(record.camera_info["scene"].K, arrays["camera_info/intrinsics"])
        t = arrays["timestamps"]
        assert (record.t_start, record.t_end) == (t[0], t[-1])
        for stream in ("tcp_state", "gripper_state", "action.target", "camera.scene"):
            tab = table(episode, stream)
            assert "seq" not in tab.column_names and "t_arrival" not in tab.column_names
            np.testing.assert_array_equal(column_array(tab, "t_event"), t)
        tcp, target = table(episode, "tcp_state"), table(episode, "action.target")
        np.testing.assert_array_equal(column_array(tcp, "position"), arrays["observations/robot_current"][:, :3])
        np.testing.assert_array_equal(column_array(tcp, "rotation"), arrays["observations/robot_current"][:, 3:])
        np.testing.assert_array_equal(column_array(target, "rotation"), arrays["actions/robot_target"][:, 3:])
        np.testing.assert_array_equal(column_array(target, "gripper"), arrays["actions/gripper_target"][:, 0])
        assert record.stream("tcp_state").columns["position"].unit == "mm"
        # The colour frames survive the conversion bit for bit.
        np.testing.assert_array_equal(decode_video(episode / "camera.scene.mp4"), arrays["observations/images/color"])
        check = inspect_episode(episode)
        assert check.findings == [] and check.frames == {"scene": len(t)}


def test_hdf5_reimport_is_byte_identical(tmp_path):
    write_seed001_episode(tmp_path / "src.h5", n_frames=40)

    def digests(work):
        converted = import_source(hdf5_source(tmp_path / "src.h5"), work)
        root = converted.session_dir
        return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}

    first, second = digests(tmp_path / "a"), digests(tmp_path / "b")
    assert first == second and len(first) == 7  # session + episode.json + 4 tables + video


def _drop_last_row(name):
    return lambda a: a.__setitem__(name, a[name][:-1])


@pytest.mark.parametrize("edit,field", [
    (_drop_last_row("actions/robot_target"), "actions/robot_target"),
    (_drop_last_row("observations/images/color"), "observations/images/color"),
    (lambda a: a.pop("actions/gripper_target"), "actions/gripper_target"),
    (lambda a: a.pop("timestamps"), "timestamps"),
    (lambda a: a.__setitem__("observations/robot_current", np.zeros((len(a["timestamps"]), 7))),
     "observations/robot_current"),
    (lambda a: a.__setitem__("observations/images/color", a["observations/images/color"].astype(np.float32)),
     "observations/images/color"),
    (lambda a: a.__setitem__("camera_info/intrinsics", np.eye(4)), "camera_info/intrinsics"),
])
def test_hdf5_structural_defect_names_file_and_dataset(tmp_path, edit, field):
    write_seed001_episode(tmp_path / "src/good.h5", n_frames=30)
    write_seed001_episode(tmp_path / "src/bad.h5", n_frames=30, seed=1, edit=edit)
    with pytest.raises(InputError) as err:
        import_source(hdf5_source(tmp_path / "src"), tmp_path / "work")
    assert err.value.file.endswith("bad.h5") and err.value.field == field


def test_hdf5_that_is_not_hdf5_is_refused_naming_the_file(tmp_path):
    (tmp_path / "src").mkdir()
    (tmp_path / "src/episode.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 40)  # a header, then nothing
    with pytest.raises(InputError, match="not a readable HDF5 file") as err:
        import_source(hdf5_source(tmp_path / "src"), tmp_path / "work")
    assert err.value.file.endswith("episode.h5")


def test_hdf5_duplicate_recording_is_refused(tmp_path):
    write_seed001_episode(tmp_path / "src/a.h5", n_frames=30)
    shutil.copyfile(tmp_path / "src/a.h5", tmp_path / "src/b.h5")
    with pytest.raises(InputError, match="same recording twice"):
        import_source(hdf5_source(tmp_path / "src"), tmp_path / "work")


def _nan_pose(a):
    a["observations/robot_current"][10:13, 2] = np.nan


def _swap_timestamps(a):
    a["timestamps"][[20, 21]] = a["timestamps"][[21, 20]]


def _repeat_timestamp(a):
    a["timestamps"][15] = a["timestamps"][14]


@pytest.mark.parametrize("edit,units,code,stream,field,first_row", [
    (_nan_pose, {}, "non_finite", "tcp_state", "position", 10),
    # Millimetres in the file while the config declares metres: the physical range catches the unit.
    (None, {"position": "m"}, "value_out_of_range", "tcp_state", "position", 0),
    (_swap_timestamps, {}, "event_time_decreasing", "tcp_state", "t_event", 21),
    (_repeat_timestamp, {}, "event_time_repeated", "tcp_state", "t_event", 15),
])
def test_hdf5_value_defect_is_a_finding_not_an_error(tmp_path, edit, units, code, stream, field, first_row):
    write_seed001_episode(tmp_path / "src.h5", n_frames=40, edit=edit)
    converted = import_source(hdf5_source(tmp_path / "src.h5", **units), tmp_path / "work")
    findings = inspect_episode(episodes_of(converted)[0]).findings
    hits = [f for f in findings if (f.code, f.stream, f.field) == (code, stream, field)]
    assert hits and hits[0].first_row == first_row and hits[0].file == f"{stream}.parquet"
    assert {f.code for f in findings} == {code}


# ------------------------------------------------------------------------------------------------
# Foreign LeRobot v3
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def foreign_dataset(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("foreign") / "so100_cube_bin"
    return root, write_foreign_lerobot(root, episodes=3, frames=20)


@pytest.fixture
def foreign_copy(foreign_dataset, tmp_path) -> Path:
    dest = tmp_path / "dataset"
    shutil.copytree(foreign_dataset[0], dest)
    return dest


def test_foreign_lerobot_converts_without_guessing_semantics(foreign_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, written = foreign_dataset
    converted = import_source(LeRobotSource(kind="lerobot", path=str(root)), tmp_path / "work")
    session = read_session_record(converted.session_dir / "session.json")
    assert session.source.format == "lerobot_v3" and session.source.format_version.startswith("v3")
    assert "meta/info.json" in session.source.files and session.robot == "so100"
    loader = LeRobotDataset("someone_else/so100_cube_bin", root=root, video_backend="pyav")
    episodes = episodes_of(converted)
    assert len(episodes) == 3
    for ep, episode in enumerate(episodes):
        record = read_episode_record(episode / "episode.json")
        assert isinstance(record, ImportedEpisodeRecord) and record.source.locator == f"episode_index={ep}"
        names = {s.name for s in record.streams}
        # The foreign names travel as they are; nothing is renamed into our action.sent or joint_state.
        assert names == {"lerobot.observation.state", "lerobot.observation.velocity", "lerobot.action",
                         "camera.front"}
        assert "action.sent" not in record.semantics and "raw, the mapped or the sent" in record.semantics[
            "lerobot.action"]
        state_spec = record.stream("lerobot.observation.state").columns["value"]
        assert state_spec.unit == "unknown" and state_spec.names == JOINTS
        assert "streams.lerobot.action.columns.value.unit" in record.unknown_fields
        assert UNKNOWN_FOR_EVERY_IMPORT <= set(record.unknown_fields) and record.tasks == [TASK]
        for key in ("observation.state", "observation.velocity", "action"):
            values = column_array(table(episode, f"lerobot.{key}"), "value")
            np.testing.assert_array_equal(values, written[ep][key].astype(np.float64))
        t = column_array(table(episode, "lerobot.action"), "t_event")
        np.testing.assert_allclose(t, np.arange(20) / 15, atol=1e-6)
        # Frames are cut per episode from the chunked video exactly as LeRobot's own loader decodes them.
        start = loader.meta.episodes[ep]["dataset_from_index"]
        theirs = np.stack([(loader[start + i]["observation.images.front"].permute(1, 2, 0).numpy() * 255)
                           .round().astype(np.uint8) for i in range(20)])
        np.testing.assert_array_equal(decode_video(episode / "camera.front.mp4"), theirs)
        assert inspect_episode(episode).findings == []


def _rewrite_data(root: Path, change) -> Path:
    file = root / "data/chunk-000/file-000.parquet"
    tab = pq.read_table(file)
    pq.write_table(change(tab), file)
    return file


@pytest.mark.parametrize("defect,file,field", [
    ("no_info", "meta/info.json", None),
    ("info_without_fps", "meta/info.json", "fps"),
    ("info_without_features", "meta/info.json", "features"),
    ("info_v2", "meta/info.json", "codebase_version"),
    ("data_without_action", "data/chunk-000/file-000.parquet", "action"),
    ("data_truncated", "data/chunk-000/file-000.parquet", None),
    ("episodes_without_length", "meta/episodes/chunk-000/file-000.parquet", "length"),
    ("video_missing", "videos/observation.images.front/chunk-000/file-000.mp4", "videos/observation.images.front"),
    ("state_width", "data/chunk-000/file-000.parquet", "observation.state"),
])
def test_foreign_lerobot_structural_defect_names_file_and_field(foreign_copy, tmp_path, defect, file, field):
    root = foreign_copy
    info_file = root / "meta/info.json"
    info = json.loads(info_file.read_text())
    if defect == "no_info":
        info_file.unlink()
    elif defect.startswith("info_"):
        if defect == "info_v2":
            info["codebase_version"] = "v2.1"
        else:
            del info[defect.removeprefix("info_without_")]
        info_file.write_text(json.dumps(info))
    elif defect == "data_without_action":
        _rewrite_data(root, lambda t: t.drop_columns(["action"]))
    elif defect == "data_truncated":
        data = root / file
        data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    elif defect == "episodes_without_length":
        meta = root / file
        pq.write_table(pq.read_table(meta).drop_columns(["length"]), meta)
    elif defect == "video_missing":
        (root / file).unlink()
    elif defect == "state_width":
        info["features"]["observation.state"]["shape"] = [7]
        info_file.write_text(json.dumps(info))
    with pytest.raises(InputError) as err:
        import_source(LeRobotSource(kind="lerobot", path=str(root)), tmp_path / "work")
    assert err.value.file == str(root / file), err.value
    if field is not None:
        assert err.value.field == field, err.value


def test_foreign_lerobot_nan_is_a_finding(foreign_copy, tmp_path):
    def poison(tab):
        state = column_array(tab, "observation.state").copy()
        state[5, 1] = np.nan
        flat = pa.array(state.astype(np.float32).reshape(-1))
        return tab.set_column(tab.column_names.index("observation.state"), "observation.state",
                              pa.FixedSizeListArray.from_arrays(flat, 6))

    _rewrite_data(foreign_copy, poison)
    converted = import_source(LeRobotSource(kind="lerobot", path=str(foreign_copy)), tmp_path / "work")
    first, *others = episodes_of(converted)
    findings = inspect_episode(first).findings
    assert [(f.code, f.stream, f.first_row) for f in findings] == [("non_finite", "lerobot.observation.state", 5)]
    assert all(inspect_episode(e).findings == [] for e in others)
