import json

from demogate.io import read_model
from schemas.split import SplitManifest
from tests.helpers import run_stage


def test_in_domain_split_is_frozen_and_audited(tiny_project):
    split = read_model(tiny_project / "data/splits/split_in_domain.json", SplitManifest)
    assert split.train and split.test and not set(split.train) & set(split.test)
    assert split.audit.empty and len(split.query_hash) == 64


def test_quarantined_episode_never_enters_a_split(project_copy):
    path = project_copy / "reports/gates/gate_c.json"
    report = json.loads(path.read_text())
    victim = report["episodes"][0]["episode_uuid"]
    report["episodes"][0]["verdict"] = "quarantine"
    report["episodes"][0]["reasons"] = [{"code": "closing_probe_failed", "detail": "test"}]
    path.write_text(json.dumps(report))
    run_stage(project_copy, "split")
    split = read_model(project_copy / "data/splits/split_in_domain.json", SplitManifest)
    assert victim not in split.train + split.test
    assert any(e.episode_uuid == victim and "C:closing_probe_failed" in e.reasons for e in split.excluded)


def test_an_ingest_finding_excludes_the_episode_and_heads_its_reasons(project_copy):
    path = project_copy / "data/raw_store/manifest.json"
    path.chmod(0o644)
    manifest = json.loads(path.read_text())
    victim = manifest["episodes"][0]
    victim["findings"] = [{"code": "non_finite", "stream": "force", "field": "wrench", "file": "force.parquet",
                           "rows": 3, "first_row": 10, "message": "force.wrench: 3 NaN", "verdict": "quarantine"}]
    victim["verdict"] = "quarantine"
    victim["reasons"] = [{"code": "non_finite", "detail": "force.wrench: 3 NaN"}]
    path.write_text(json.dumps(manifest))
    run_stage(project_copy, "split")
    split = read_model(project_copy / "data/splits/split_in_domain.json", SplitManifest)
    excluded = {e.episode_uuid: e for e in split.excluded}
    assert victim["episode_uuid"] in excluded
    assert victim["episode_uuid"] not in split.train + split.test
    assert excluded[victim["episode_uuid"]].reasons[0] == "ingest:non_finite"  # schema comes first
