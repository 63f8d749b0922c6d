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
