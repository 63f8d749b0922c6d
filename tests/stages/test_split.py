import hashlib
import json

import pytest
import yaml

from demogate.errors import InputError
from demogate.io import read_model
from demogate.rawstore import RawStore
from schemas.common import Verdict
from schemas.split import Coverage, OverlapAudit, SplitManifest
from stages.split import CoverageConfig, SplitConfig, SplitSpec, admission, coverage, make_split
from tests.helpers import run_stage, snapshot

TINY_QUESTIONS = {"split_in_domain": "episode", "split_new_object": "object_instance",
                  "split_new_operator": "operator_id", "split_new_epoch": "calibration_epoch"}


def test_in_domain_split_is_frozen_and_audited(tiny_project):
    split = read_model(tiny_project / "data/splits/split_in_domain.json", SplitManifest)
    assert split.train and split.test and not set(split.train) & set(split.test)
    assert split.audit.empty and len(split.query_hash) == 64


def test_every_question_holds_its_unit_out_recomputed_from_raw_records(tiny_project):
    """Each manifest answers one question: its holdout unit, read afresh from the raw records, never crosses."""
    store = RawStore(tiny_project / "data/raw_store")
    names = sorted(p.stem for p in (tiny_project / "data/splits").glob("*.json"))
    assert names == sorted(TINY_QUESTIONS)
    for name, unit in TINY_QUESTIONS.items():
        split = read_model(tiny_project / f"data/splits/{name}.json", SplitManifest)
        assert split.holdout_unit == unit and split.train and split.test
        if unit in ("object_instance", "operator_id"):
            side = lambda uuids: {getattr(store.record(u), unit) for u in uuids}  # noqa: E731
            assert side(split.train) and not side(split.train) & side(split.test), name
        if unit == "calibration_epoch":  # one block, one epoch: blocks do not cross
            blocks = lambda uuids: {store.record(u).block_id for u in uuids}  # noqa: E731
            assert not blocks(split.train) & blocks(split.test)
        assert split.audit.empty and set(split.audit.units_checked) >= {"episode", "object_instance", "operator_id",
                                                                        "scene_id", "calibration_epoch"}
    in_domain = read_model(tiny_project / "data/splits/split_in_domain.json", SplitManifest)
    # An in-domain split shares operators across train/test by design: reported, not a leak.
    assert in_domain.audit.overlaps["operator_id"] and in_domain.audit.empty


def test_an_unsatisfiable_question_is_an_error_naming_it(project_copy):
    """One scene in the tiny run: a new-scene question cannot be posed."""
    params_file = project_copy / "params.yaml"
    params = yaml.safe_load(params_file.read_text())
    params["split"]["splits"]["split_new_scene"] = {"holdout_unit": "scene_id", "test_fraction": 0.5}
    params_file.write_text(yaml.safe_dump(params))
    before = snapshot([project_copy / "data/splits", project_copy / "reports/coverage.json"])
    result = run_stage(project_copy, "split", check=False)
    assert result.returncode == 2
    assert "split_new_scene" in result.stderr and "scene_id has 1 value" in result.stderr
    assert snapshot([project_copy / "data/splits", project_copy / "reports/coverage.json"]) == before


def _flag_conditional(project, modality):
    path = project / "reports/gates/gate_b.json"
    report = json.loads(path.read_text())
    victim = report["episodes"][0]
    victim["verdict"] = "conditional"
    victim["reasons"] = [{"code": "camera_drops", "detail": "camera.wrist: 9/200 frames dropped", "modality": modality}]
    path.write_text(json.dumps(report))
    return victim["episode_uuid"]


def test_a_conditional_episode_enters_only_questions_that_do_not_read_its_missing_modality(project_copy):
    victim = _flag_conditional(project_copy, "camera.wrist")
    params_file = project_copy / "params.yaml"
    params = yaml.safe_load(params_file.read_text())
    params["split"]["splits"]["split_in_domain"]["reads"] = ["camera.scene", "joint_state", "action.sent"]
    params_file.write_text(yaml.safe_dump(params))
    run_stage(project_copy, "split")
    scene_only = read_model(project_copy / "data/splits/split_in_domain.json", SplitManifest)
    assert victim in scene_only.train + scene_only.test and scene_only.admitted_conditional == [victim]
    both_cameras = read_model(project_copy / "data/splits/split_new_object.json", SplitManifest)
    assert victim not in both_cameras.train + both_cameras.test
    (why,) = [e for e in both_cameras.excluded if e.episode_uuid == victim]
    assert why.verdict == "conditional" and why.reasons[-1] == "split:conditional: the question reads camera.wrist"


def test_admission_rules():
    reads = {"camera.scene", "joint_state"}
    assert admission(Verdict.PASS, [], reads) is None
    assert admission(Verdict.CONDITIONAL, [("B:camera_drops", "camera.wrist")], reads) is None
    assert "reads camera.scene" in admission(Verdict.CONDITIONAL, [("D:camera_scene_missing", "camera.scene")], reads)
    # A condition that names no modality concerns the whole episode: no question may take it.
    assert "whole episode" in admission(Verdict.CONDITIONAL, [("D:low_straightness", None)], set())
    assert admission(Verdict.QUARANTINE, [("D:teleport", None)], set()) == "quarantine"


def _units(rows):
    keys = ("episode", "object_instance", "operator_id", "scene_id", "calibration_epoch", "block_id",
            "initial_state_bin", "outcome")
    return {k: {r[0]: r[i] for r in rows} for i, k in enumerate(keys)}


def test_a_forbidden_unit_shared_with_test_drops_those_training_episodes():
    """New scene with forbid=[calibration_epoch]: an epoch spanning both scenes may not train."""
    rows = [("e1", "o1", "alice", "cell_a", "ep1", "b1", "centre", "unassisted_success"),
            ("e2", "o1", "alice", "cell_b", "ep1", "b1", "centre", "unassisted_success"),
            ("e3", "o1", "bob", "cell_a", "ep2", "b2", "centre", "unassisted_success"),
            ("e4", "o1", "bob", "cell_b", "ep3", "b3", "centre", "unassisted_success")]
    units = _units(rows)
    verdicts = {r[0]: (Verdict.PASS, []) for r in rows}
    reasons = {r[0]: [] for r in rows}
    cfg = SplitConfig(seed=1, reads=[], splits={"q": SplitSpec(holdout_unit="scene_id", test_fraction=0.5)},
                      coverage=CoverageConfig(dimensions=["scene_id"], outcomes=[]))
    plain = make_split("q", SplitSpec(holdout_unit="scene_id", test_fraction=0.5), cfg, verdicts, reasons, units)
    assert plain.audit.overlaps["calibration_epoch"] == ["ep1"] and plain.audit.empty  # reported, not forbidden
    strict = make_split("q", SplitSpec(holdout_unit="scene_id", test_fraction=0.5, forbid=["calibration_epoch"]),
                        cfg, verdicts, reasons, units)
    assert strict.audit.overlaps["calibration_epoch"] == [] and strict.audit.empty
    dropped = [e for e in strict.excluded if any("shares calibration_epoch ep1" in r for r in e.reasons)]
    assert len(dropped) == 1 and dropped[0].episode_uuid not in strict.train + strict.test


def test_a_manifest_whose_audit_leaks_is_refused():
    audit = OverlapAudit(units_checked=["episode", "operator_id"], forbidden=["episode", "operator_id"],
                         overlaps={"episode": [], "operator_id": ["alice"]})
    assert audit.leaks == {"operator_id": ["alice"]} and not audit.empty
    query = json.dumps({"admitted": ["a", "b"]}, sort_keys=True)
    with pytest.raises(ValueError, match="forbidden units cross"):
        SplitManifest(name="q", question="q", holdout_unit="operator_id", reads=[], seed=0, query=query,
                      query_hash=hashlib.sha256(query.encode()).hexdigest(), train=["a"], test=["b"], excluded=[],
                      audit=audit)


def test_coverage_crosses_every_dimension_and_lists_the_empty_cells(tiny_project):
    cover = read_model(tiny_project / "reports/coverage.json", Coverage)
    store = RawStore(tiny_project / "data/raw_store")
    records = [store.record(e.episode_uuid) for e in store.manifest.episodes]
    assert cover.values["outcome"] == sorted(["unassisted_success", "assisted_success", "failure"])
    free = [d for d in cover.dimensions if d != "calibration_epoch"]
    blocks = {(r.operator_id, r.scene_id) for r in records}
    # Each operator x scene pair crosses the epochs of its own block(s): one epoch per block here.
    expected = 1
    for d in free:
        expected *= len(cover.values[d])
    assert len(cover.cells) == expected and len(blocks) == len(cover.values["operator_id"])
    assert sum(c.collected for c in cover.cells) == len(records)
    cells = {tuple(sorted(c.values.items())): c for c in cover.cells}
    for r in records:
        assert r.evaluation.success  # the tiny run collects no failure: every failure cell is empty
    assert all(c.admitted == 0 for c in cover.cells if c.values["outcome"] == "failure")
    assert {c.values["outcome"] for c in cover.empty_cells} >= {"failure", "assisted_success"}
    assert len(cells) == len(cover.cells)


def test_a_planned_but_uncollected_value_shows_as_empty_cells():
    units = _units([("e1", "o1", "alice", "cell_a", "ep1", "b1", "centre", "unassisted_success")])
    cfg = CoverageConfig(dimensions=["scene_id", "operator_id", "calibration_epoch", "outcome"],
                         plan={"scene_id": ["cell_a", "cell_b"], "operator_id": ["alice"]},
                         outcomes=["unassisted_success", "failure"])
    cover = coverage(cfg, units, {"e1"})
    assert len(cover.cells) == 4
    (full,) = [c for c in cover.cells if c.admitted]
    assert full.values == {"scene_id": "cell_a", "operator_id": "alice", "calibration_epoch": "ep1",
                           "outcome": "unassisted_success"}
    never = [c for c in cover.cells if c.values["scene_id"] == "cell_b"]
    assert len(never) == 2 and all(c.values["calibration_epoch"] == "(no block)" and c.collected == 0 for c in never)
    with pytest.raises(InputError, match="unknown coverage dimension"):
        coverage(CoverageConfig(dimensions=["lighting"], outcomes=[]), units, set())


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
