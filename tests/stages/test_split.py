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


def _edited_manifest_is_refused(project, edit, stage: str, field: str) -> None:
    path = project / "data/splits/split_in_domain.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    before = {p: p.read_bytes() for p in (project / "data/release").rglob("*") if p.is_file()}
    result = run_stage(project, stage, check=False)
    assert result.returncode == 2, result.stderr
    assert "split_in_domain.json" in result.stderr and field in result.stderr
    assert {p: p.read_bytes() for p in (project / "data/release").rglob("*") if p.is_file()} == before


def test_an_episode_on_both_sides_of_a_split_is_refused_downstream(project_copy):
    """Promotion rule "frame overlap across a split": an edited manifest never reaches a release."""
    def overlap(m):
        m["train"].append(m["test"][0])
    _edited_manifest_is_refused(project_copy, overlap, "convert", "overlap across the split")


def test_a_manifest_whose_query_was_not_preserved_is_refused(project_copy):
    """Promotion rule "a query that was not preserved": the lists no longer follow the hashed query."""
    def new_seed(m):
        query = json.loads(m["query"])
        query["seed"] += 1
        m["query"] = json.dumps(query, sort_keys=True)
    _edited_manifest_is_refused(project_copy, new_seed, "train", "query_hash")

    run_stage(project_copy, "split")  # the frozen manifest again, then lists edited with the query intact
    _edited_manifest_is_refused(project_copy, lambda m: m["train"].append("not-an-admitted-episode"), "convert",
                                "admitted episodes")
