"""Every stage on an imported recording (seed-001 HDF5): what applies runs, what cannot is reported.

The project is built once per module: three HDF5 episodes (one with a 120 mm one-frame jump of the
measured pose), ingest, calibrate, align, the four gates, split, convert, gate E, train, evaluate
and report, each as its own process exactly as DVC runs it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from demogate.io import sha256_file
from tests.fixtures.make_seed001_hdf5 import write_seed001_episode
from tests.helpers import compose_params, copy_project, run_stage

STAGES = ("ingest", "calibrate", "align", "gate_a", "gate_b", "gate_c", "gate_d", "split", "convert", "gate_e",
          "train", "evaluate", "report")
TELEPORT_EPISODE = "episode_002.hdf5"


def _teleport(arrays: dict) -> None:
    pose = arrays["observations/robot_current"].copy()
    pose[20:, 0] += 120.0  # mm: the arm "arrives" 12 cm away in one frame and stays there
    arrays["observations/robot_current"] = pose


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> tuple[Path, dict[str, str], dict[str, str]]:
    root = tmp_path_factory.mktemp("imported")
    recordings = root / "recordings"
    for i in range(3):
        write_seed001_episode(recordings / f"episode_{i:03d}.hdf5", n_frames=60, seed=i,
                              edit=_teleport if i == 2 else None)
    before = {p.name: sha256_file(p) for p in recordings.iterdir()}
    project = copy_project(root / "project")
    compose_params(project, ["source=hdf5", f"source.path={recordings}"])
    for stage in STAGES:
        run_stage(project, stage)
    manifest = json.loads((project / "data/raw_store/manifest.json").read_text())
    uuids = {}  # source file -> episode uuid, from each stored record's source reference
    for entry in manifest["episodes"]:
        digest = entry["files"]["episode.json"]
        record = json.loads((project / "data/raw_store/objects" / digest[:2] / digest).read_text())
        uuids[record["source"]["file"]] = entry["episode_uuid"]
    return project, uuids, before


def _gate(project: Path, g: str) -> dict:
    return json.loads((project / f"reports/gates/gate_{g}.json").read_text())


def _reasons(report: dict, uuid: str) -> set[str]:
    return {r["code"] for e in report["episodes"] if e["episode_uuid"] == uuid for r in e["reasons"]}


def test_align_puts_imported_streams_on_their_camera_with_unknowns_marked(imported):
    project, uuids, _ = imported
    index = json.loads((project / "data/aligned/index.json").read_text())
    assert index["unaligned"] == [] and len(index["episodes"]) == 3
    assert index["master_stream"] == "camera.scene"  # the default master (wrist) does not exist here
    for episode in index["episodes"]:
        streams = {s["stream"]: s for s in episode["streams"]}
        assert streams["tcp_state"]["method"] == "hold"  # Euler angles are never interpolated
        assert streams["gripper_state"]["method"] == "linear"
        assert streams["action.target"]["method"] == "hold"
        for s in streams.values():
            assert s["health"]["basis"] == "t_event" and s["health"]["inter_arrival_p50_s"] is None
            assert s["uncertainty"]["transport"]["kind"] == "unknown"
        # The source already resampled every value to the camera frame times: all exact hits, age 0.
        assert streams["tcp_state"]["mask_counts"] == {k: 0 for k in ("pad", "missing", "repeated", "interpolated",
                                                                     "stale")}
        table = pq.read_table(project / "data/aligned/episodes" / episode["file"])
        assert np.isnan(table.column("tcp_state.u").to_numpy()).all()  # unknown, not zero
        assert (table.column("tcp_state.seq").to_numpy() >= 0).all()
        # Dropped camera frames are counted from event-time gaps (the fixture drops a few, as seed 001's recorder did).
        t = table.column("t").to_numpy()
        gaps = int(np.sum(np.maximum(np.rint(np.diff(t) * 30.0) - 1, 0)))
        assert streams["camera.scene"]["health"]["drops"] == gaps


def test_gates_run_what_applies_and_list_what_does_not(imported):
    project, uuids, _ = imported
    expected = {"A": {"mapping_replay", "ik_consistency"}, "B": {"event_timeline", "authority_chain"},
                "C": {"safety_event_links", "closing_drift_probe"}, "D": {"shadow_replay", "interface_replay"}}
    for g, items in expected.items():
        report = _gate(project, g.lower())
        assert items <= {n["item"] for n in report["not_applicable"]}, g
        assert not any(c["name"] in items for c in report["checks"]), f"gate {g} ran a check it lists as n/a"
    for uuid in uuids.values():
        gate_a = _reasons(_gate(project, "a"), uuid)
        # The promotion rules: an unknown action boundary, authority or unit is never a pass.
        assert {"action_boundary_unknown", "authority_unknown", "units_or_frames_unclear"} <= gate_a
        assert "safety_events_unknown" in _reasons(_gate(project, "c"), uuid)
        # Each episode carries the source's camera_info: it is linked to that intrinsics epoch.
        assert "no_calibration_epoch" not in gate_a
        # Pose and gripper were stored at the camera's frame times: their gaps are the camera's, not new ones.
        assert "sequence_gap" not in _reasons(_gate(project, "b"), uuid)


def test_gate_d_finds_a_teleport_in_imported_poses_and_stays_quiet_on_clean_ones(imported):
    project, uuids, _ = imported
    report = _gate(project, "d")
    assert "teleport" in _reasons(report, uuids[TELEPORT_EPISODE])
    detail = next(r["detail"] for e in report["episodes"] if e["episode_uuid"] == uuids[TELEPORT_EPISODE]
                  for r in e["reasons"] if r["code"] == "teleport")
    assert "120 mm" in detail
    for name, uuid in uuids.items():
        if name != TELEPORT_EPISODE:
            assert "teleport" not in _reasons(report, uuid)


def test_stages_after_an_empty_admission_say_why_and_nothing_is_faked(imported):
    project, _, before = imported
    for out, stage in (("data/splits", "split"), ("data/release", "convert"), ("models/act", "train")):
        record = json.loads((project / out / "NOT_APPLICABLE.json").read_text())
        assert record["stage"] == stage and "no episode is admitted (3 quarantine)" in record["reason"]
        assert [p.name for p in (project / out).iterdir()] == ["NOT_APPLICABLE.json"]  # no empty release
    assert json.loads((project / "metrics/evaluate.json").read_text())["stage"] == "evaluate"
    assert list((project / "plots/train_loss").iterdir()) == []  # no loss curve without a checkpoint
    gate_e = _gate(project, "e")
    assert gate_e["checks"] == [] and gate_e["not_applicable"][0]["item"] == "release_round_trip"
    report = (project / "reports/release/report.md").read_text()
    assert "No release was built: no episode is admitted" in report
    assert "## Not applicable" in report and "mapping_replay" in report and "authority_unknown" in report
    # The recordings themselves were only read.
    recordings = Path(json.loads((project / "data/raw_store/manifest.json").read_text())["source"])
    assert {p.name: sha256_file(p) for p in recordings.iterdir()} == before
