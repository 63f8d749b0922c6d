import json
import os
import stat

import pytest

from demogate.io import sha256_file
from tests.helpers import run_stage, snapshot


def test_store_is_read_only_and_content_addressed(tiny_project):
    manifest = json.loads((tiny_project / "data/raw_store/manifest.json").read_text())
    assert manifest["episodes"]
    for entry in manifest["episodes"]:
        for name, digest in entry["files"].items():
            path = tiny_project / "data/raw_store/objects" / digest[:2] / digest
            assert sha256_file(path) == digest
            assert not os.stat(path).st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH), name


def test_reingest_is_idempotent(project_copy):
    before = (project_copy / "data/raw_store/manifest.json").read_bytes()
    run_stage(project_copy, "ingest")
    assert (project_copy / "data/raw_store/manifest.json").read_bytes() == before


@pytest.mark.parametrize("defect,field", [
    ("unit", "joint_target.unit"),
    ("truncated_video", "video_file"),
    ("missing_field", "operator_id"),
])
def test_malformed_raw_record_is_refused_and_nothing_changes(project_copy, defect, field):
    episode = sorted((project_copy / "data/capture/episodes").iterdir())[0]
    record_file = episode / "episode.json"
    record = json.loads(record_file.read_text())
    if defect == "unit":
        for spec in record["streams"]:
            if spec["name"] == "action.sent":
                spec["columns"]["joint_target"]["unit"] = "deg"
        record_file.write_text(json.dumps(record))
    elif defect == "missing_field":
        del record["operator_id"]
        record_file.write_text(json.dumps(record))
    else:
        video = episode / "camera.wrist.mp4"
        video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    before = snapshot([project_copy / "data/raw_store", project_copy / "summaries/ingest.json"])
    proc = run_stage(project_copy, "ingest", check=False)
    assert proc.returncode == 2, proc.stderr
    assert field in proc.stderr and str(episode.name) in proc.stderr
    assert snapshot([project_copy / "data/raw_store", project_copy / "summaries/ingest.json"]) == before


def test_altered_store_object_is_an_error(project_copy):
    manifest = json.loads((project_copy / "data/raw_store/manifest.json").read_text())
    digest = manifest["episodes"][0]["files"]["episode.json"]
    path = project_copy / "data/raw_store/objects" / digest[:2] / digest
    path.chmod(0o644)
    path.write_text(path.read_text().replace("HUMAN_DEMO", "HUMAN_DEMO "))
    proc = run_stage(project_copy, "ingest", check=False)
    assert proc.returncode == 2 and "altered since ingest" in proc.stderr
