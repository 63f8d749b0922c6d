"""ingest: structural defects stop the stage and touch nothing; value defects are stored as findings.

Every value detector has a firing case and a quiet case on a clean episode of the tiny run; the
faults study is ingested end to end and its findings are compared with the injection ground truth;
imported sources (seed-001 HDF5, foreign LeRobot v3) go through the same stage and the same store.
"""

import json
import os
import pickle
import shutil
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from demogate.errors import InputError
from demogate.executor import ExecutorConfig
from demogate.faults import truncate_file
from demogate.io import column_array, read_table, sha256_file, write_table
from demogate.stage import load_params
from demogate.validate import inspect_episode, validate_episode
from demogate.video import decode_video, encode_video
from schemas.common import Verdict
from stages.ingest import IngestParams, ingest_source
from tests.fixtures.make_foreign_lerobot import write_foreign_lerobot
from tests.fixtures.make_seed001_hdf5 import write_seed001_episode
from tests.helpers import compose_params, copy_project, run, run_stage, snapshot

STORE = Path("data/raw_store")


def _manifest(project: Path) -> dict:
    return json.loads((project / STORE / "manifest.json").read_text())


def _object_hashes(project: Path) -> dict[str, str]:
    """Every stored object's name and the sha256 of its bytes: equal pairs prove the store is intact."""
    objects = sorted((project / STORE / "objects").rglob("*"))
    return {p.name: sha256_file(p) for p in objects if p.is_file()}


def _assert_store_intact(project: Path, before: dict, hashes_before: dict) -> None:
    assert snapshot([project / STORE, project / "summaries/ingest.json"]) == before
    hashes = _object_hashes(project)
    assert hashes == hashes_before and all(name == digest for name, digest in hashes.items())


def _refused(project: Path, *needles: str):
    """Run ingest on bad input: exit 2, the message names every needle, the store is byte-identical."""
    before = snapshot([project / STORE, project / "summaries/ingest.json"])
    hashes = _object_hashes(project)
    proc = run_stage(project, "ingest", check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    for needle in needles:
        assert needle in proc.stderr, (needle, proc.stderr[-2000:])
    _assert_store_intact(project, before, hashes)
    return proc


# ------------------------------------------------------------------------------------------------
# The raw store
# ------------------------------------------------------------------------------------------------


def test_store_is_read_only_and_content_addressed(tiny_project):
    manifest = _manifest(tiny_project)
    assert manifest["episodes"] and manifest["source_kind"] == "capture_sim" and manifest["provenance"] == "native"
    for entry in manifest["episodes"]:
        assert entry["verdict"] == "pass" and entry["findings"] == [] and entry["provenance"] == "native"
        for name, digest in entry["files"].items():
            path = tiny_project / STORE / "objects" / digest[:2] / digest
            assert sha256_file(path) == digest
            assert not os.stat(path).st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH), name


def test_reingest_is_idempotent(project_copy):
    before = (project_copy / STORE / "manifest.json").read_bytes()
    hashes = _object_hashes(project_copy)
    run_stage(project_copy, "ingest")
    assert (project_copy / STORE / "manifest.json").read_bytes() == before
    assert _object_hashes(project_copy) == hashes


def test_altered_store_object_is_an_error(project_copy):
    manifest = _manifest(project_copy)
    digest = manifest["episodes"][0]["files"]["episode.json"]
    path = project_copy / STORE / "objects" / digest[:2] / digest
    path.chmod(0o644)
    path.write_text(path.read_text().replace("HUMAN_DEMO", "HUMAN_DEMO "))
    before = snapshot([project_copy / STORE])
    proc = run_stage(project_copy, "ingest", check=False)
    assert proc.returncode == 2 and "altered since ingest" in proc.stderr and digest in proc.stderr
    assert snapshot([project_copy / STORE]) == before  # the evidence stays where it is


# ------------------------------------------------------------------------------------------------
# The executor: the same store whoever runs the episodes; a task's bad input is the stage's error
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind,workers", [("process", 1), ("ray", 2)])
def test_store_is_byte_identical_across_executors_and_worker_counts(tiny_project, tmp_path, monkeypatch, kind,
                                                                    workers):
    """The tiny run was ingested with the default local pool (2 workers); inline and a local Ray cluster agree."""
    params = load_params(IngestParams, tiny_project / "params.yaml")
    assert params.executor.kind == "process" and params.executor.workers == 2
    monkeypatch.chdir(tiny_project)  # source.path is relative to the project, and the manifest names it
    store = tmp_path / "raw_store"
    ingest_source(params.source, store, params.ingest, ExecutorConfig(kind=kind, workers=workers))
    reference = tiny_project / STORE
    files = sorted(p.relative_to(reference) for p in reference.rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(store) for p in store.rglob("*") if p.is_file())
    for rel in files:
        assert (store / rel).read_bytes() == (reference / rel).read_bytes(), rel


def test_input_error_keeps_its_file_and_field_across_processes():
    error = pickle.loads(pickle.dumps(InputError("episodes/x/episode.json", "Field required", field="operator_id")))
    assert type(error) is InputError and (error.file, error.field) == ("episodes/x/episode.json", "operator_id")
    assert str(error) == "episodes/x/episode.json: operator_id: Field required"


def test_bad_episode_in_a_ray_task_is_refused_naming_file_and_field(project_copy):
    """The structural tests above run on the default 2-worker pool; here the defect is found on a Ray worker."""
    params_file = project_copy / "params.yaml"
    params = yaml.safe_load(params_file.read_text())
    params["executor"] = {"kind": "ray", "workers": 2, "ray_address": None}
    params_file.write_text(yaml.safe_dump(params))
    episode = sorted((project_copy / "data/capture/episodes").iterdir())[1]
    _edit_json(episode / "episode.json", lambda r: r.pop("operator_id"))
    proc = _refused(project_copy, f"ingest: error: data/capture/episodes/{episode.name}/episode.json: operator_id: ")
    assert "Traceback" not in proc.stderr and "ray::" not in proc.stderr  # the one line, not a worker's trace


# ------------------------------------------------------------------------------------------------
# Structural defects: refused, nothing changes
# ------------------------------------------------------------------------------------------------


def _edit_stream(episode: Path, stream: str, change) -> None:
    file = episode / f"{stream}.parquet"
    file.chmod(0o644)
    tab = read_table(file)
    columns = {n: column_array(tab, n, file).copy() for n in tab.column_names}
    change(columns)
    write_table(file, columns)


def _edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _set_unit(record):
    for spec in record["streams"]:
        if spec["name"] == "action.sent":
            spec["columns"]["joint_target"]["unit"] = "deg"


STRUCTURAL = {
    "unit": (lambda ep: _edit_json(ep / "episode.json", _set_unit), "joint_target.unit"),
    "missing_field": (lambda ep: _edit_json(ep / "episode.json", lambda r: r.pop("operator_id")), "operator_id"),
    "truncated_video": (lambda ep: truncate_file(ep / "camera.wrist.mp4", 0.33), "video_file"),
    "truncated_parquet": (lambda ep: truncate_file(ep / "joint_state.parquet", 0.5), "streams.joint_state"),
    "mistyped_column": (lambda ep: _edit_stream(ep, "joint_state", lambda c: c.update(
        velocity=np.char.mod("%.3f", c["velocity"]).astype(object))), "velocity"),
    "missing_column": (lambda ep: _edit_stream(ep, "force", lambda c: c.pop("wrench")), "wrench"),
    "extra_column": (lambda ep: _edit_stream(ep, "joint_state", lambda c: c.update(
        temperature_c=np.full(len(c["seq"]), 31.0))), "temperature_c"),
    "wrong_width": (lambda ep: _edit_stream(ep, "joint_state", lambda c: c.update(
        position=c["position"][:, :-1].copy())), "position"),
    "mistyped_time": (lambda ep: _edit_stream(ep, "gripper_state", lambda c: c.update(
        t_event=c["t_event"].astype(str).astype(object))), "t_event"),
    "uuid_mismatch": (lambda ep: _edit_json(ep / "episode.json", lambda r: r.update(
        episode_uuid="00000000-0000-0000-0000-000000000000")), "episode_uuid"),
    "episode_dir_missing": (lambda ep: shutil.rmtree(ep), "episode_uuids"),
    "session_invalid": (lambda ep: _edit_json(ep.parents[1] / "session.json", lambda s: s.pop("session_id")),
                        "session_id"),
}


@pytest.mark.parametrize("defect", sorted(STRUCTURAL))
def test_structural_defect_is_refused_and_nothing_changes(project_copy, defect):
    episode = sorted((project_copy / "data/capture/episodes").iterdir())[0]
    edit, field = STRUCTURAL[defect]
    edit(episode)
    named = "session.json" if defect == "session_invalid" else episode.name
    _refused(project_copy, field, named)


# ------------------------------------------------------------------------------------------------
# Value defects: every detector fires on its defect and stays quiet on a clean episode
# ------------------------------------------------------------------------------------------------


@pytest.fixture
def clean_episode(tiny_project, tmp_path) -> Path:
    source = sorted((tiny_project / "data/capture/episodes").iterdir())[0]
    dest = tmp_path / source.name
    shutil.copytree(source, dest)
    for p in dest.iterdir():
        p.chmod(0o644)
    return dest


def _keep_first_third_of_wrist_frames(episode: Path) -> None:
    frames = decode_video(episode / "camera.wrist.mp4")
    keep = len(frames) // 3
    _edit_stream(episode, "camera.wrist", lambda c: c.update({k: v[:keep] for k, v in c.items()}))
    encode_video(episode / "camera.wrist.mp4", frames[:keep], fps=20)


def _drop_scene_camera(episode: Path) -> None:
    (episode / "camera.scene.parquet").unlink()
    (episode / "camera.scene.mp4").unlink()


def _set(column, index, value):
    def change(c):
        c[column][index] = value(c) if callable(value) else value
    return change


VALUE_DEFECTS = {
    # name: (edit, stream, field, first row, rows); (stream, change) edits rewrite that stream's table.
    "value_out_of_range": (("joint_state", _set("position", (slice(10, 20), 0), 10.0)),
                           "joint_state", "position", 10, 10),
    "non_finite": (("force", _set("wrench", (slice(5, 8), 2), np.nan)), "force", "wrench", 5, 3),
    "non_finite_where_nan_has_meaning": (("action.sent", _set("t_ack", 3, np.inf)), "action.sent", "t_ack", 3, 1),
    "unknown_enum_value": (("teleop.raw", _set("mode", 7, "turbo")), "teleop.raw", "mode", 7, 1),
    "time_non_finite": (("joint_state", _set("t_arrival", 4, np.nan)), "joint_state", "t_arrival", 4, 1),
    "seq_decreasing": (("joint_state", _set("seq", [30, 31], lambda c: c["seq"][[31, 30]])),
                       "joint_state", "seq", 31, 1),
    "seq_reused": (("joint_state", _set("seq", 40, lambda c: c["seq"][39])), "joint_state", "seq", 40, 1),
    "event_time_repeated": (("joint_state", _set("t_event", 50, lambda c: c["t_event"][49])),
                            "joint_state", "t_event", 50, 1),
    "event_time_decreasing": (("joint_state", _set("t_event", 60, lambda c: c["t_event"][59] - 0.005)),
                              "joint_state", "t_event", 60, 1),
    "too_few_frames": (_keep_first_third_of_wrist_frames, "camera.wrist", "seq", None, 0),
    "missing_modality": (_drop_scene_camera, "camera.scene", None, None, 0),
}


def test_clean_episode_has_no_findings(clean_episode):
    check = inspect_episode(clean_episode)
    assert check.findings == [] and check.verdict == Verdict.PASS and check.missing_streams == []
    validate_episode(clean_episode)  # the strict form accepts it too


@pytest.mark.parametrize("name", sorted(VALUE_DEFECTS))
def test_value_detector_fires_and_the_episode_is_kept(clean_episode, name):
    edit, stream, field, first_row, rows = VALUE_DEFECTS[name]
    if callable(edit):
        edit(clean_episode)
    else:
        _edit_stream(clean_episode, edit[0], edit[1])
    check = inspect_episode(clean_episode)  # no exception: a value defect does not stop ingest
    code = name.removesuffix("_where_nan_has_meaning")
    assert [(f.code, f.stream, f.field) for f in check.findings] == [(code, stream, field)], check.findings
    finding = check.findings[0]
    assert (finding.first_row, finding.rows) == (first_row, rows) and finding.file.startswith(stream)
    expected = Verdict.CONDITIONAL if code == "missing_modality" else Verdict.QUARANTINE
    assert finding.verdict == check.verdict == expected


@pytest.mark.parametrize("quiet", ["nan_where_the_dictionary_gives_it_meaning", "duplicate_delivery"])
def test_value_detectors_stay_quiet_on_legitimate_raw_quirks(clean_episode, quiet):
    if quiet == "nan_where_the_dictionary_gives_it_meaning":  # t_ack NaN: never acknowledged by the controller
        _edit_stream(clean_episode, "action.sent", _set("t_ack", slice(3, 6), np.nan))
    else:  # the same sample delivered twice: same seq, same event time (gate B counts it)
        _edit_stream(clean_episode, "joint_state", lambda c: c.update(
            {k: np.insert(v, 21, v[20], axis=0) for k, v in c.items()}))
    assert inspect_episode(clean_episode).findings == []


# ------------------------------------------------------------------------------------------------
# The faults study, end to end
# ------------------------------------------------------------------------------------------------

# Injected fault kind -> what ingest reports; every other kind is in range and left to the gates.
INGEST_DETECTS = {"unit_error": "value_out_of_range", "nan": "non_finite", "inf": "non_finite",
                  "timestamp_duplicate": "event_time_repeated", "missing_modality": "missing_modality"}


def _expected_findings(injection: dict) -> set[tuple[str, str]]:
    if injection["kind"] == "clock_jump" and injection["params"].get("shift_s", 0) < 0:
        return {("event_time_decreasing", injection["stream"])}
    code = INGEST_DETECTS.get(injection["kind"])
    return {(code, injection["stream"])} if code else set()


def test_faults_study_ingests_with_findings_on_exactly_the_faulty_episodes(tmp_path):
    project = copy_project(tmp_path / "faults")
    compose_params(project, ["experiment=faults"])
    params = yaml.safe_load((project / "params.yaml").read_text())
    cap = params["capture"]
    # A truncated video is a structural defect (MISSION: error + non-zero exit): it would refuse the
    # whole session, so the study leaves it out and it is checked below on its own.
    truncations = [f for f in cap["faults"] if f["kind"] == "truncated_video"]
    cap["faults"] = [f for f in cap["faults"] if f["kind"] != "truncated_video"]
    for operator in cap["roster"]:  # faster operators, same plan: keeps the study's positions and faults
        cap["operators"][operator].update(speed_scale=1.4, hesitation_s=0.0)
    cap["calibration"].update(board_views=24, probe_views=2)
    (project / "params.yaml").write_text(yaml.safe_dump(params))
    run_stage(project, "capture_sim")
    run_stage(project, "ingest")

    manifest = _manifest(project)
    stored = {e["episode_uuid"]: e for e in manifest["episodes"]}
    truths = {p.stem: json.loads(p.read_text()) for p in (project / "data/capture_truth").glob("*.json")
              if p.stem != "session"}
    assert set(stored) == set(truths)  # every episode is stored, faulty or not
    detected = 0
    for uuid, entry in stored.items():
        injections = truths[uuid]["injections"]
        expected = set().union(*[_expected_findings(i) for i in injections]) if injections else set()
        found = {(f["code"], f["stream"]) for f in entry["findings"]}
        assert found == expected, (uuid, [i["kind"] for i in injections], entry["findings"])
        for injection in injections:
            hits = [f for f in entry["findings"] if f["stream"] == injection["stream"]]
            if injection["kind"] in ("unit_error", "nan", "inf"):
                assert hits[0]["field"] == injection["field"] and hits[0]["first_row"] == injection["first_row"]
                assert hits[0]["rows"] == injection["last_row"] - injection["first_row"] + 1
            if injection["kind"] == "timestamp_duplicate":  # the first row of the window is the held one
                assert hits[0]["first_row"] == injection["first_row"] + 1
        want = (Verdict.PASS if not expected else Verdict.CONDITIONAL if expected == {
            ("missing_modality", "camera.scene")} else Verdict.QUARANTINE)
        assert entry["verdict"] == want and len(entry["reasons"]) == len(entry["findings"])
        detected += bool(expected)
    assert detected >= 5  # unit_error, nan, inf, timestamp_duplicate, missing_modality
    summary = json.loads((project / "summaries/ingest.json").read_text())
    assert summary["verdict_pass"] + summary["verdict_conditional"] + summary["verdict_quarantine"] == len(stored)

    # A truncated video, applied to a clean episode the way the recorder would, refuses the session.
    assert not truncations, "a truncated video in the faults study would refuse its whole session"
    clean = next(u for u, t in truths.items() if not t["injections"])
    video = project / "data/capture/episodes" / clean / "camera.wrist.mp4"
    truncate_file(video, 0.6)
    _refused(project, str(video.relative_to(project)), "video_file")


# ------------------------------------------------------------------------------------------------
# Imported sources
# ------------------------------------------------------------------------------------------------


def _imported_project(tmp_path: Path, kind: str, source: Path) -> Path:
    project = copy_project(tmp_path / "project")
    compose_params(project, [f"source={kind}", f"source.path={source}"])
    run_stage(project, "ingest")
    return project


def _assert_imported_store(project: Path, kind: str, source_files: list[str], episodes: int) -> dict:
    manifest = _manifest(project)
    assert manifest["source_kind"] == kind and manifest["provenance"] == "converted"
    assert sorted(manifest["source_objects"]) == sorted(source_files)
    assert manifest["captures"] == [] and "calibration_captures" in {n["item"] for n in manifest["not_applicable"]}
    assert len(manifest["episodes"]) == episodes
    for entry in manifest["episodes"]:
        assert entry["provenance"] == "converted" and entry["verdict"] == "pass"
    for digest in list(manifest["source_objects"].values()) + [d for e in manifest["episodes"]
                                                               for d in e["files"].values()]:
        path = project / STORE / "objects" / digest[:2] / digest
        assert sha256_file(path) == digest and not os.stat(path).st_mode & stat.S_IWUSR
    # Re-ingest of the same source reproduces the store byte for byte.
    before, hashes = (project / STORE / "manifest.json").read_bytes(), _object_hashes(project)
    run_stage(project, "ingest")
    assert (project / STORE / "manifest.json").read_bytes() == before and _object_hashes(project) == hashes
    return manifest


def test_ingest_from_seed001_hdf5(tmp_path):
    recordings = tmp_path / "recordings"
    for i in range(2):
        write_seed001_episode(recordings / f"episode_{i:03d}.hdf5", n_frames=40, seed=i)
    project = _imported_project(tmp_path, "hdf5", recordings)
    manifest = _assert_imported_store(project, "hdf5", ["episode_000.hdf5", "episode_001.hdf5"], 2)
    assert manifest["source"] == str(recordings)
    assert all(e["samples"]["tcp_state"] == 40 and e["frames"] == {"scene": 40} for e in manifest["episodes"])

    # A third file whose target pose has one row fewer than its timestamps: refused, store untouched.
    write_seed001_episode(recordings / "episode_002.hdf5", n_frames=40, seed=2,
                          edit=lambda a: a.__setitem__("actions/robot_target", a["actions/robot_target"][:-1]))
    _refused(project, "episode_002.hdf5", "actions/robot_target", "mismatched dataset lengths")


def test_ingest_from_foreign_lerobot(tmp_path):
    dataset = tmp_path / "someone_else"
    write_foreign_lerobot(dataset, episodes=2, frames=16)
    files = sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*") if p.is_file())
    project = _imported_project(tmp_path, "lerobot", dataset)
    manifest = _assert_imported_store(project, "lerobot", files, 2)
    assert all(set(e["samples"]) == {"lerobot.observation.state", "lerobot.observation.velocity", "lerobot.action",
                                     "camera.front"} for e in manifest["episodes"])

    info = dataset / "meta/info.json"
    _edit_json(info, lambda d: d.pop("fps"))
    _refused(project, "meta/info.json", "fps")
    info.unlink()
    _refused(project, "meta/info.json", "file not found")


def test_dvc_ingest_dependencies_follow_the_configured_source(tmp_path):
    from dvc.repo import Repo

    project = copy_project(tmp_path / "project")
    compose_params(project, ["source=hdf5", "source.path=data/import/seed001"])
    run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], project)
    stage = next(s for s in Repo(str(project)).index.stages if s.name == "ingest")
    deps = {str(d.def_path) for d in stage.deps}
    assert "data/import/seed001" in deps and "data/capture" not in deps
    assert yaml.safe_load((project / "params.yaml").read_text())["source"]["kind"] == "hdf5"
