"""Releases: semver, role sign-off bound to the manifest hash, immutable publish, derived versions, SIGKILL.

The tiny run's ``data/release`` is the candidate. Every refusal checks the exit code, that the message names
the field or version, and that the candidate and the store are byte-identical afterwards.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from demogate import calibration as cal
from demogate.io import read_model, sha256_file
from demogate.lerobot_io import load_dataset
from demogate.rawstore import RawStore
from demogate.lerobot_io import read_columns
from demogate.release.approvals import ROLE_SECTIONS, section_hashes, unassigned
from demogate.release.derive import probe_views
from demogate.release.epoch_relink import dataset_checks
from demogate.release.store import ReleaseStore, load_candidate
from demogate.stage import load_params
from schemas.calibration import CalibrationRegistry
from schemas.gates import GateReport
from schemas.release import CALIBRATION_EPOCH_KEY, CalibrationEpochTable, ReleaseManifest
from schemas.release_store import (
    GATE_E_REPORT,
    ROLES,
    ApprovalRecord,
    CalibrationCorrection,
    DerivationRecord,
    semver_key,
)
from stages.convert import ConvertParams
from tests.helpers import run, run_stage, snapshot, stage_env

APPROVERS = {"robot_owner": "rob", "perception_owner": "pia", "ml_owner": "mel", "cell_safety_owner": "cass"}


def release_cli(project: Path, *args: str) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", "demogate.release", *args], project, check=False)


def approve(project: Path, approvers: dict[str, str], store: str | None = None, candidate: Path | None = None) -> None:
    for role, who in approvers.items():
        proc = release_cli(project, *(["--store", store] if store else []), "approve", "--role", role, "--who", who,
                           *(["--candidate", str(candidate)] if candidate else []))
        assert proc.returncode == 0, proc.stderr


def artifacts(project: Path) -> dict[str, bytes]:
    return snapshot([p for p in (project / "data/release", project / "data/release_lineage.json",
                                 project / "releases") if p.exists()])


def tree_state(root: Path) -> dict[str, tuple[str, int]]:
    """Content hash and mode of every file and directory: what "untouched" means for a published version."""
    out = {".": ("dir", stat.S_IMODE(root.stat().st_mode))}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = (sha256_file(p) if p.is_file() else "dir", stat.S_IMODE(p.stat().st_mode))
    return out


def raw_hashes(project: Path) -> dict[str, str]:
    root = project / "data/raw_store"
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()}


def set_convert_params(project: Path, **values) -> None:
    path = project / "params.yaml"
    params = yaml.safe_load(path.read_text())
    params["convert"].update(values)
    path.write_text(yaml.safe_dump(params, sort_keys=False))


def refused(proc: subprocess.CompletedProcess, *names: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    for name in names:
        assert name in proc.stderr, (name, proc.stderr[-2000:])


def publish_first(project: Path) -> str:
    approve(project, APPROVERS)
    proc = release_cli(project, "publish")
    assert proc.returncode == 0, proc.stderr
    return read_model(project / "data/release/manifest.json", ReleaseManifest).version


def test_semver_precedence_orders_pre_releases_before_their_release():
    ordered = ["0.9.10", "1.0.0-alpha", "1.0.0-alpha.1", "1.0.0-alpha.beta", "1.0.0-beta.2", "1.0.0-beta.11",
               "1.0.0-rc.1", "1.0.0", "1.0.1", "1.10.0", "2.0.0"]
    assert sorted(reversed(ordered), key=semver_key) == ordered
    for bad in ("1.0", "v1.0.0", "01.0.0", "1.0.0-", "1.0.0-01", "1.0.0.0", ""):
        with pytest.raises(ValueError, match="semantic version"):
            semver_key(bad)


def test_convert_refuses_bad_versions_and_an_unpublished_parent(project_copy):
    before = artifacts(project_copy)
    params = (project_copy / "params.yaml").read_text()
    cases = [({"version": "1.0"}, "convert.version"), ({"version": "v1.0.0"}, "convert.version"),
             ({"version": "1.0.0", "parent_version": "1.0"}, "convert.parent_version"),
             ({"version": "1.0.0", "parent_version": "1.0.0"}, "convert.parent_version"),
             ({"version": "2.0.0", "parent_version": "1.5.0"}, "convert.parent_version")]
    for values, field in cases:
        (project_copy / "params.yaml").write_text(params)
        set_convert_params(project_copy, **values)
        proc = run_stage(project_copy, "convert", check=False)
        refused(proc, field)
        assert artifacts(project_copy) == before, values
    assert "parent version 1.5.0 is not published" in proc.stderr
    assert not (project_copy / "releases").exists()


def test_every_manifest_field_is_signed_by_a_role(tiny_project):
    manifest = json.loads((tiny_project / "data/release/manifest.json").read_text())
    assert manifest["schema_version"] == "demogate.release_manifest/2"
    assert unassigned(manifest) == []
    assert set(ROLE_SECTIONS) == set(ROLES)
    # A field, a feature or an episode key nobody signs for is reported: nothing new slips past sign-off.
    assert unassigned({**manifest, "reset_statistics": {}}) == ["reset_statistics"]
    assert unassigned({**manifest, "features": {**manifest["features"], "demogate.gaze": {}}}) == \
        ["features.demogate.gaze"]
    odd = {**manifest, "episodes": [{**e, "operator_mood": "calm"} for e in manifest["episodes"]]}
    assert unassigned(odd) == ["episodes[].operator_mood"]

    # Every section is present in a current manifest, and a section the manifest lacks is skipped, not failed.
    assert all(sec.present(manifest) for role in ROLE_SECTIONS.values() for sec in role.values())
    older = {k: v for k, v in manifest.items() if k != "features"} | {"features": {
        k: v for k, v in manifest["features"].items() if k != "demogate.safety_event"}}
    older["episodes"] = [{k: v for k, v in e.items() if k != "missing_cameras"} for e in manifest["episodes"]]
    assert unassigned(older) == []
    signs = {role: set(section_hashes(manifest, role)) - set(section_hashes(older, role)) for role in ROLES}
    assert signs == {"robot_owner": {"features.safety_events"}, "perception_owner": {"episodes.cameras"},
                     "ml_owner": set(), "cell_safety_owner": {"features.safety_events"}}
    # The other sections keep their hashes: those two fields do not leak into them.
    for role in ROLES:
        before, after = section_hashes(older, role), section_hashes(manifest, role)
        assert {k: after[k] for k in before} == before


def test_publish_needs_four_roles_from_more_than_the_collectors(project_copy):
    project = project_copy
    candidate = load_candidate(project / "data/release")
    operators = sorted({e.operator_id for e in candidate.manifest.episodes})
    assert len(operators) >= 2
    before = artifacts(project)

    refused(release_cli(project, "publish"), "approvals", "no approval for roles: robot_owner, perception_owner, "
                                                          "ml_owner, cell_safety_owner")
    refused(release_cli(project, "approve", "--role", "ml_owner", "--who", "../mel"), "--who")
    assert artifacts(project) == before

    # One person holding all four roles, in a store of its own.
    approve(project, dict.fromkeys(ROLES, "sam"), store="releases_sole")
    sole = artifacts(project)
    refused(release_cli(project, "--store", "releases_sole", "publish"), "one person (sam) holds all four roles")
    assert artifacts(project) == sole and not (project / "releases_sole/1.0.0").exists()
    # Others signing beside them do not dilute one person holding every role.
    approve(project, {"robot_owner": "rob"}, store="releases_sole")
    sole = artifacts(project)
    refused(release_cli(project, "--store", "releases_sole", "publish"), "one person (sam) holds all four roles")
    assert artifacts(project) == sole and not (project / "releases_sole/1.0.0").exists()

    # Every approver collected episodes of this release.
    approve(project, dict(zip(ROLES, [operators[0], operators[1], operators[0], operators[1]])),
            store="releases_operators")
    ops = artifacts(project)
    refused(release_cli(project, "--store", "releases_operators", "publish"), "is an operator of episodes")
    assert artifacts(project) == ops and not (project / "releases_operators/1.0.0").exists()

    # Three of four roles.
    approve(project, {r: w for r, w in APPROVERS.items() if r != "cell_safety_owner"})
    three = artifacts(project)
    refused(release_cli(project, "publish"), "no approval for roles: cell_safety_owner")
    assert artifacts(project) == three and not (project / "releases/1.0.0").exists()

    # An operator may approve beside others: ml_owner by the collector, the rest by others.
    approve(project, {"cell_safety_owner": "cass", "ml_owner": operators[0]})
    status = release_cli(project, "status")
    assert status.returncode == 0 and "ready to publish" in status.stdout
    proc = release_cli(project, "publish")
    assert proc.returncode == 0, proc.stderr
    version_dir = project / "releases/1.0.0"
    store = ReleaseStore(project / "releases")
    assert store.published_versions() == ["1.0.0"] and store.verify("1.0.0") == []
    record = store.record("1.0.0")
    manifest_data = json.loads((version_dir / "manifest.json").read_text())
    assert record.manifest_sha256 == candidate.manifest_sha256 == sha256_file(version_dir / "manifest.json")
    assert {a.role for a in record.approvals} == set(ROLES)
    for a in record.approvals:
        assert a.manifest_sha256 == candidate.manifest_sha256
        assert a.command.startswith("demogate-release approve --role " + a.role)
        assert set(a.sections) == {n for n, sec in ROLE_SECTIONS[a.role].items() if sec.present(manifest_data)}
        assert a.sections and all(len(h) == 64 for h in a.sections.values())
        copied = json.loads((version_dir / "approvals" / f"{a.role}.{a.approver}.json").read_text())
        assert copied == json.loads(a.model_dump_json())
    # The dataset travelled whole and is read-only.
    source = project / "data/release/dataset"
    for f in source.rglob("*"):
        if f.is_file():
            copy = version_dir / "dataset" / f.relative_to(source)
            assert sha256_file(copy) == sha256_file(f)
    assert all(not (p.stat().st_mode & 0o222) for p in [version_dir, *version_dir.rglob("*")])
    assert json.loads((project / "releases/index.json").read_text())["releases"][0]["version"] == "1.0.0"
    # The gate E report it was published on travels with it.
    assert sha256_file(version_dir / GATE_E_REPORT) == sha256_file(project / GATE_E_REPORT)

    # Publishing an existing version is refused and changes nothing.
    published = tree_state(version_dir)
    approve(project, APPROVERS, store="releases_again")  # pending approvals elsewhere do not matter
    refused(release_cli(project, "publish"), "version 1.0.0 is already published")
    assert tree_state(version_dir) == published


def test_publish_needs_gate_e_passed_on_this_manifest(project_copy):
    project = project_copy
    approve(project, APPROVERS)
    report_file = project / GATE_E_REPORT
    good = report_file.read_text()
    report = GateReport.model_validate_json(good)
    candidate = load_candidate(project / "data/release")
    assert report.passed and report.tables["release"] == [{"version": candidate.version,
                                                            "manifest_sha256": candidate.manifest_sha256}]
    failed = report.model_copy(update={"passed": False, "checks": [
        report.checks[0].model_copy(update={"passed": False}), *report.checks[1:]]})
    other = report.model_copy(update={"tables": {"release": [{"version": candidate.version,
                                                              "manifest_sha256": "0" * 64}]}})
    for text, field, message in ((None, "passed", "no gate E report"),
                                 (failed.model_dump_json(), "passed", f"failed checks: {report.checks[0].name}"),
                                 (other.model_dump_json(), "tables.release.manifest_sha256", "rerun gate E")):
        if text is None:
            report_file.unlink()
        else:
            report_file.write_text(text)
        before = artifacts(project)
        refused(release_cli(project, "publish"), "reports/gates/gate_e.json", field, message)
        assert artifacts(project) == before and not (project / "releases/1.0.0").exists()
        assert "not ready" in release_cli(project, "status").stdout
    report_file.write_text(good)
    assert "ready to publish" in release_cli(project, "status").stdout
    assert release_cli(project, "publish").returncode == 0


@pytest.mark.slow
def test_changed_manifest_makes_approvals_stale_and_convert_refuses_to_rebuild_a_published_version(project_copy):
    project = project_copy
    approve(project, APPROVERS)
    first = load_candidate(project / "data/release").manifest_sha256
    set_convert_params(project, repo_id="demogate/peg_insertion_relabelled")
    run_stage(project, "convert")
    second = load_candidate(project / "data/release")
    assert second.manifest_sha256 != first and second.version == "1.0.0"
    before = artifacts(project)
    proc = release_cli(project, "publish")
    refused(proc, "stale approvals", "robot_owner, perception_owner, ml_owner, cell_safety_owner")
    assert artifacts(project) == before and not (project / "releases/1.0.0").exists()
    status = release_cli(project, "status").stdout
    assert f"stale: rob for {first[:12]}" in status

    approve(project, APPROVERS)
    # Gate E checked the first manifest: the rebuilt one is not published until gate E ran on it.
    refused(release_cli(project, "publish"), "reports/gates/gate_e.json", "tables.release.manifest_sha256")
    run_stage(project, "gate_e")
    # Each record says what its role looked at: only the ML owner's provenance section saw the change.
    records = [read_model(p, ApprovalRecord) for p in (project / "releases/.approvals/1.0.0").glob("*.json")]
    old = {r.role: r.sections for r in records if r.manifest_sha256 == first}
    new = {r.role: r.sections for r in records if r.manifest_sha256 == second.manifest_sha256}
    changed = {(role, name) for role in ROLES for name in new[role] if new[role][name] != old[role][name]}
    assert changed == {("ml_owner", "provenance.repo_id"), ("ml_owner", "provenance.params_hash")}, changed
    assert release_cli(project, "publish").returncode == 0
    # The published version fixes its manifest: convert may rebuild it identically, never differently.
    set_convert_params(project, repo_id="demogate/peg_insertion")
    before = artifacts(project)
    proc = run_stage(project, "convert", check=False)
    refused(proc, "convert.version", "version 1.0.0 is already published", "bump convert.version")
    assert artifacts(project) == before


def closing_probe_correction(project: Path, shift_mm: float = 0.0) -> tuple[CalibrationCorrection, str]:
    """The scene extrinsics of the first block re-estimated from its closing drift probe, as a re-run of
    calibrate on that capture would register them (optionally displaced along x to make a bad one)."""
    registry = read_model(project / "data/calibration/registry.json", CalibrationRegistry)
    epochs = {e.epoch_id: e for e in registry.epochs}
    store = RawStore(project / "data/raw_store")
    manifest = read_model(project / "data/release/manifest.json", ReleaseManifest)
    block = next(b for b in store.session().blocks if any(e.block_id == b.block_id for e in manifest.episodes))
    old = epochs[f"camera.scene.extrinsics@{block.block_id}"]
    intrinsics = epochs[f"camera.scene.intrinsics@{block.block_id}"].parameters
    closing = next(v for v in probe_views(store, block, "scene") if v.capture.purpose == "probe_close")
    w, h = (int(x) for x in intrinsics["capture_image_size"])
    est = cal.estimate_camera_pose(np.vstack(closing.corners), np.vstack([closing.world] * len(closing.corners)),
                                   np.asarray(intrinsics["K_capture"]), np.asarray(intrinsics["dist"]), (w, h), 4.0)
    T = est.T_world_camera.copy()
    T[0, 3] += shift_mm / 1e3
    epoch = old.model_copy(update={
        "epoch_id": f"{old.epoch_id}.recal", "parameters": {"T_world_camera": T.round(9).tolist()},
        "input_captures": [closing.capture.capture_id], "first_episode": block.episode_uuids[0],
        "last_episode": block.episode_uuids[-1]})
    return CalibrationCorrection(replaces=old.epoch_id, reason="re-estimated on the closing drift probe",
                                 epoch=epoch), block.block_id


def test_derive_calibration_correction_leaves_the_parent_untouched(project_copy, tmp_path):
    project = project_copy
    parent_version = publish_first(project)
    parent_dir = project / "releases" / parent_version
    parent_state = tree_state(parent_dir)
    parent = read_model(parent_dir / "manifest.json", ReleaseManifest)

    bad, _ = closing_probe_correction(project, shift_mm=20.0)
    (tmp_path / "bad.json").write_text(bad.model_dump_json(indent=2))
    before = artifacts(project)
    derive = ["derive", "--parent", parent_version, "--version", "1.1.0", "--transform", "calibration_correction"]
    proc = release_cli(project, *derive, "--correction", str(tmp_path / "bad.json"))
    refused(proc, "bad.json", "epoch.parameters", "over its 1.0 px limit")
    assert artifacts(project) == before and not (project / "releases/.candidates/1.1.0").exists()

    good, block_id = closing_probe_correction(project)
    to_wrist = lambda text: text.replace("scene.extrinsics", "wrist.hand_eye")  # noqa: E731
    hand_eye = good.model_copy(update={"replaces": to_wrist(good.replaces), "epoch": good.epoch.model_copy(update={
        "entity": "camera.wrist.hand_eye", "epoch_id": to_wrist(good.epoch.epoch_id)})})
    elsewhere = good.model_copy(update={"replaces": "camera.scene.extrinsics@no_such_block"})
    for name, wrong, field in (("hand_eye.json", hand_eye, "epoch.entity"), ("elsewhere.json", elsewhere, "replaces")):
        (tmp_path / name).write_text(wrong.model_dump_json(indent=2))
        refused(release_cli(project, *derive, "--correction", str(tmp_path / name)), name, field)
    correction_file = tmp_path / "correction.json"
    correction_file.write_text(good.model_dump_json(indent=2))
    for version, message in ((parent_version, f"version {parent_version} is already published"),
                             ("0.9.0", "must be greater than its parent"), ("1.1", "not a semantic version")):
        refused(release_cli(project, "derive", "--parent", parent_version, "--version", version, "--transform",
                            "calibration_correction", "--correction", str(correction_file)), "--version", message)
    assert artifacts(project) == before

    proc = release_cli(project, *derive, "--correction", str(correction_file))
    assert proc.returncode == 0, proc.stderr
    candidate_dir = project / "releases/.candidates/1.1.0"
    record = read_model(candidate_dir / "derivation.json", DerivationRecord)
    derived = read_model(candidate_dir / "manifest.json", ReleaseManifest)
    entity = good.epoch.entity
    expected = sorted(e.episode_uuid for e in parent.episodes
                      if e.block_id == block_id and e.calibration_epochs[entity] == good.replaces)
    assert expected and sorted(record.affected_episodes) == expected
    assert (record.parent_version, record.transform, derived.version, derived.parent_version) == (
        parent_version, "calibration_correction", "1.1.0", parent_version)
    assert record.parent_manifest_sha256 == sha256_file(parent_dir / "manifest.json")
    assert record.parameters["replaces"] == good.replaces and record.parameters["epoch_id"] == good.epoch.epoch_id
    assert record.parameters["correction_sha256"] == sha256_file(correction_file)
    for old_ep, new_ep in zip(parent.episodes, derived.episodes):
        moved = old_ep.episode_uuid in expected
        expected_link = good.epoch.epoch_id if moved else old_ep.calibration_epochs[entity]
        assert new_ep.calibration_epochs[entity] == expected_link
        assert {k: v for k, v in new_ep.calibration_epochs.items() if k != entity} == \
               {k: v for k, v in old_ep.calibration_epochs.items() if k != entity}
    # Both episodes of the block share one epoch-table row: the row itself is relinked, no frame changes.
    parent_rows = {e.episode_uuid: e.calibration_epoch_index for e in parent.episodes}
    (row,) = {parent_rows[u] for u in expected}
    assert {u for u, r in parent_rows.items() if r == row} == set(expected) and record.moved_episodes == {}
    assert [e.calibration_epoch_index for e in derived.episodes] == list(parent_rows.values())
    assert derived.calibration.epoch_table[row] == {**parent.calibration.epoch_table[row], entity: good.epoch.epoch_id}
    assert len(derived.calibration.epoch_table) == len(parent.calibration.epoch_table)
    listed = {e.epoch_id: e for e in derived.calibration.epochs}
    assert good.replaces not in listed and listed[good.epoch.epoch_id].released_episodes == len(expected)
    assert listed[good.epoch.epoch_id].category == "camera"
    table_file = "dataset/meta/demogate_calibration_epochs.json"
    assert read_model(candidate_dir / table_file, CalibrationEpochTable).entries == derived.calibration.epoch_table
    assert not os.path.samefile(candidate_dir / table_file, parent_dir / table_file)
    assert record.dataset_checks and all(c.passed for c in record.dataset_checks)
    gate = GateReport.model_validate_json((candidate_dir / GATE_E_REPORT).read_text())
    assert gate.passed and record.gate_e.passed and record.gate_e.report_sha256 == sha256_file(
        candidate_dir / GATE_E_REPORT)
    assert gate.tables["release"][0]["manifest_sha256"] == record.gate_e.manifest_sha256 == sha256_file(
        candidate_dir / "manifest.json")
    # Before: the replaced epoch measured as calibrate measured it on the same probes; after: the correction.
    registry = read_model(project / "data/calibration/registry.json", CalibrationRegistry)
    probes = {p.capture_id: p for p in registry.probes}
    assert record.validation.passed and len(record.validation.probes) >= 2
    for p in record.validation.probes:
        # calibrate measured with the unrounded pose; the registry stores it rounded to 1e-9
        assert p.before_rms_px == pytest.approx(probes[p.capture_id].reprojection_rms_px, rel=1e-4)
        assert 0 < p.after_rms_px <= p.threshold_px and p.after_rms_px != p.before_rms_px
    closing = next(p for p in record.validation.probes if p.purpose == "probe_close")
    assert closing.after_rms_px < closing.before_rms_px  # re-estimated on that very probe
    parent_files = [f for f in (parent_dir / "dataset").rglob("*") if f.is_file()]
    assert record.files_from_parent == len(parent_files) - 1
    for f in parent_files:
        if f.name != "demogate_calibration_epochs.json":
            assert os.path.samefile(candidate_dir / "dataset" / f.relative_to(parent_dir / "dataset"), f)
    assert tree_state(parent_dir) == parent_state

    # The derived candidate goes through the same sign-off: its own hash, its own approvals.
    refused(release_cli(project, "publish", "--candidate", str(candidate_dir)), "no approval for roles")
    approve(project, APPROVERS, candidate=candidate_dir)
    proc = release_cli(project, "publish", "--candidate", str(candidate_dir))
    assert proc.returncode == 0, proc.stderr
    store = ReleaseStore(project / "releases")
    assert store.published_versions() == [parent_version, "1.1.0"]
    assert store.verify("1.1.0") == [] and store.verify(parent_version) == []
    assert tree_state(parent_dir) == parent_state
    assert not candidate_dir.exists()
    published = store.record("1.1.0")
    assert published.parent_version == parent_version and published.derivation == "derivation.json"
    assert read_model(project / "releases/1.1.0/calibration_correction.json", CalibrationCorrection) == good
    listing = release_cli(project, "list", "--verify")
    assert listing.returncode == 0 and "derived by calibration_correction" in listing.stdout
    ds = load_dataset(project / "releases/1.1.0/dataset", derived.repo_id)
    assert ds.num_episodes == len(derived.episodes)
    # Deriving onto the published version again is refused.
    before = artifacts(project)
    refused(release_cli(project, *derive, "--correction", str(correction_file)), "--version",
            "version 1.1.0 is already published")
    assert artifacts(project) == before

    # One episode of the block only: it leaves the shared row for a new one, so its frames change.
    one = good.epoch.first_episode
    partial = good.model_copy(update={"epoch": good.epoch.model_copy(update={"last_episode": one})})
    (tmp_path / "partial.json").write_text(partial.model_dump_json(indent=2))
    proc = release_cli(project, "derive", "--parent", parent_version, "--version", "1.2.0", "--transform",
                       "calibration_correction", "--correction", str(tmp_path / "partial.json"))
    assert proc.returncode == 0, proc.stderr
    split_dir = project / "releases/.candidates/1.2.0"
    split = read_model(split_dir / "manifest.json", ReleaseManifest)
    record = read_model(split_dir / "derivation.json", DerivationRecord)
    new_row = len(parent.calibration.epoch_table)
    assert record.affected_episodes == [one] and record.moved_episodes == {one: new_row}
    assert split.calibration.epoch_table[:new_row] == parent.calibration.epoch_table
    assert split.calibration.epoch_table[new_row] == {**parent.calibration.epoch_table[row],
                                                      entity: good.epoch.epoch_id}
    assert split.features[CALIBRATION_EPOCH_KEY].range.limit_max == [float(new_row)]
    listed = {e.epoch_id: e.released_episodes for e in split.calibration.epochs}
    assert listed[good.replaces] == len(expected) - 1 and listed[good.epoch.epoch_id] == 1
    # The stock loader reads the moved episode's new row on every frame, the others' unchanged.
    ds = load_dataset(split_dir / "dataset", split.repo_id)
    columns = read_columns(ds, [CALIBRATION_EPOCH_KEY, "episode_index"])
    for e in split.episodes:
        values = set(columns[CALIBRATION_EPOCH_KEY].reshape(-1)[columns["episode_index"].reshape(-1)
                                                                == e.lerobot_index].tolist())
        assert values == {new_row if e.episode_uuid == one else parent_rows[e.episode_uuid]}
    # meta/stats.json is train-only: refitted exactly over the primary split's train episodes, the moved one
    # counted at its new row if it trains.
    stats = json.loads((split_dir / "dataset/meta/stats.json").read_text())[CALIBRATION_EPOCH_KEY]
    train = set(json.loads((split_dir / "dataset/meta/info.json").read_text())["splits"]["train"])
    rows = np.concatenate([np.full(e.n_frames, e.calibration_epoch_index, float) for e in split.episodes
                           if e.lerobot_index in train])
    assert stats["max"] == [rows.max()] and stats["count"] == [len(rows)] and np.isclose(stats["mean"][0], rows.mean())
    assert (one in {e.episode_uuid for e in split.episodes if e.lerobot_index in train}) == (rows.max() == new_row)
    for name, entry in split.splits.items():  # the manifest points at the refitted per-split files
        assert entry.train_stats_sha256 == sha256_file(split_dir / entry.train_stats_file)
    written = {f.removeprefix("dataset/") for f in record.files_written if f.startswith("dataset/")}
    assert {"meta/stats.json", "meta/demogate_calibration_epochs.json"} <= written
    assert any(f.startswith("data/") for f in written) and any(f.startswith("meta/episodes/") for f in written)
    for f in parent_files:
        rel = str(f.relative_to(parent_dir / "dataset"))
        assert os.path.samefile(split_dir / "dataset" / rel, f) == (rel not in written), rel
    assert {c.name for c in record.dataset_checks} == {"epoch_values", "epoch_table", "epoch_stats",
                                                       "other_columns_unchanged"}
    assert all(c.passed for c in record.dataset_checks) and record.gate_e.passed
    # The same checks fire on a dataset that does not follow the manifest (the parent's, unrewritten).
    stale = {c.name: c.passed for c in dataset_checks(parent_dir / "dataset", split, parent_dir / "dataset", [])}
    assert stale == {"epoch_values": False, "epoch_table": False, "epoch_stats": False,
                     "other_columns_unchanged": True}
    assert tree_state(parent_dir) == parent_state

    # A derived candidate publishes only on its own passed gate E.
    approve(project, APPROVERS, candidate=split_dir)
    gate_file = split_dir / GATE_E_REPORT
    good_report = gate_file.read_text()
    gate_file.write_text(json.dumps({**json.loads(good_report), "passed": False}))
    refused(release_cli(project, "publish", "--candidate", str(split_dir)), str(gate_file), "passed")
    assert not (project / "releases/1.2.0").exists()
    gate_file.write_text(good_report)
    assert release_cli(project, "publish", "--candidate", str(split_dir)).returncode == 0
    assert store.verify("1.2.0") == [] and tree_state(parent_dir) == parent_state


def run_until_killed(project: Path, cmd: list[str], trigger) -> tuple[int, list[str]]:
    """Run ``cmd`` and SIGKILL it on the first stderr line for which ``trigger(line)`` is true."""
    proc = subprocess.Popen(cmd, cwd=project, env=stage_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if trigger(line):
            os.kill(proc.pid, signal.SIGKILL)
            break
    proc.stderr.close()
    return proc.wait(timeout=900), lines


def after_last_shard(n_shards: int, n_cameras: int):
    """True once the shards are being joined and the joined videos are closed: convert is finalizing."""
    state = {"last": False, "closed": 0}

    def trigger(line: str) -> bool:
        state["last"] = state["last"] or line.startswith(f"[convert] {n_shards}/{n_shards}")
        state["closed"] += state["last"] and "moving the moov atom" in line
        return state["closed"] >= n_cameras
    return trigger


def assert_no_partial_release(project: Path, previous: dict[str, bytes], published: dict[str, dict]) -> None:
    release = project / "data/release"
    if release.exists():  # the previous complete candidate, byte for byte
        assert snapshot([release, project / "data/release_lineage.json"]) == previous
        load_candidate(release)
    store = ReleaseStore(project / "releases")
    for version in store.published_versions():
        assert store.verify(version) == []
    assert {v: tree_state(store.version_dir(v)) for v in published} == published
    visible = {p.name for p in (project / "releases").iterdir() if not p.name.startswith(".")}
    assert visible <= set(store.published_versions()) | {"index.json"}


@pytest.mark.slow
def test_sigkill_during_publish_and_convert_never_shows_a_partial_release(project_copy):
    project = project_copy
    raw_before = raw_hashes(project)
    candidate = snapshot([project / "data/release", project / "data/release_lineage.json"])
    manifest = read_model(project / "data/release/manifest.json", ReleaseManifest)
    approve(project, APPROVERS)
    n_files = sum(1 for f in (project / "data/release/dataset").rglob("*") if f.is_file()) + 3

    publish = [sys.executable, "-m", "demogate.release", "publish"]
    for trigger, must_land in ((lambda s: s.startswith("[publish] 1/"), True),
                               (lambda s: s.startswith(f"[publish] {n_files // 2}/"), True),
                               (lambda s: " rename " in s, False)):
        rc, lines = run_until_killed(project, publish, trigger)
        assert not must_land or rc == -signal.SIGKILL, lines[-3:]
        if must_land:  # its staging stays behind and is never listed as a release
            assert list((project / "releases").glob(".publishing-*"))
            listing = release_cli(project, "list")
            assert listing.returncode == 0 and listing.stdout == ""
        published = {v: tree_state(project / "releases" / v) for v in ReleaseStore(project / "releases")
                     .published_versions()}
        assert_no_partial_release(project, candidate, published)
    store = ReleaseStore(project / "releases")
    if not store.is_published(manifest.version):  # the last kill may land just after the rename
        proc = release_cli(project, "publish")
        assert proc.returncode == 0, proc.stderr
    assert not list((project / "releases").glob(".publishing-*"))  # a later publish removed the leftovers
    assert store.published_versions() == [manifest.version] and store.verify(manifest.version) == []
    published = {manifest.version: tree_state(store.version_dir(manifest.version))}

    convert = [sys.executable, "-m", "stages.convert"]
    # Progress counts shards: each is an executor task writing episodes_per_shard episodes.
    per_shard = load_params(ConvertParams, project / "params.yaml").convert.episodes_per_shard
    n = -(-len(manifest.episodes) // per_shard)
    assert n >= 3
    triggers = {"shard 1": lambda s: s.startswith(f"[convert] 1/{n}"),
                "mid-way": lambda s: s.startswith(f"[convert] {n // 2 + 1}/{n}"),
                "joining": after_last_shard(n, sum(k.startswith("observation.images.") for k in manifest.features))}
    for where, trigger in triggers.items():
        rc, lines = run_until_killed(project, convert, trigger)
        assert rc == -signal.SIGKILL, (where, lines[-3:])
        assert_no_partial_release(project, candidate, published)
        assert raw_hashes(project) == raw_before, where
    assert list((project / "data").glob(".release.*"))  # the killed runs' staging, left for the next run
    run_stage(project, "convert")
    assert not list((project / "data").glob(".release*.*")) and not list((project / "summaries").glob(".convert*"))
    rebuilt = load_candidate(project / "data/release")
    assert rebuilt.manifest_sha256 == store.record(manifest.version).manifest_sha256
    assert raw_hashes(project) == raw_before
    assert_no_partial_release(project, snapshot([project / "data/release", project / "data/release_lineage.json"]),
                              published)
