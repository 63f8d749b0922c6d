"""Derived versions: a new candidate made from a published parent by a recorded transform.

The parent is only read. Unchanged dataset files are hard-linked from it (copied across file systems),
the manifest and the records are written anew, and the candidate then goes through the same approval
and publish path as any other.

``calibration_correction`` moves the affected episodes' link from a calibration epoch to its
replacement (``epoch_relink``: manifest, epoch table, and the per-frame epoch values where a table row
splits) and measures the change: the block's drift-probe captures are re-detected from the raw
store and the fixture corners reprojected under the replaced and under the corrected epoch. Probes in
the world frame (a still camera: its intrinsics or extrinsics) can be measured this way; a correction
whose probes need forward kinematics (hand-eye) is refused rather than published unmeasured.

The gate E stage checks only convert's ``data/release``. A derived candidate gets the same check from
derive: gate E's core function runs on the written candidate (reload, window, batch, trace to raw) and
its report, bound to the derived manifest's sha256, is the candidate's ``reports/gates/gate_e.json``;
derive refuses a candidate it fails on, and publish reads that report as for any candidate.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from demogate import calibration as cal
from demogate.errors import InputError
from demogate.io import read_model, sha256_file, write_model
from demogate.rawstore import RawStore
from demogate.release import epoch_relink
from demogate.release.store import (
    CORRECTION_FILE,
    DERIVATION_FILE,
    LINEAGE_FILE,
    MANIFEST_FILE,
    ReleaseStore,
    git_state,
    utc_now,
)
from demogate.stage import atomic_outputs
from schemas.calibration import CalibrationEpoch, CalibrationRegistry
from schemas.raw import CalibrationCapture, CollectionBlock
from schemas.release import CALIBRATION_EPOCH_TABLE_FILE, CalibrationEpochTable, ReleaseLineage, ReleaseManifest
from schemas.release_store import (
    GATE_E_REPORT,
    CalibrationCorrection,
    CorrectionValidation,
    DerivationRecord,
    GateEvidence,
    ProbeResidual,
    check_semver,
    semver_key,
)
from stages.gate_e import gate_e  # the gate's own core function, never a copy of it

VALIDATION_METRIC = ("fixture reprojection RMS of the block's drift-probe captures (corners re-detected from the "
                     "raw store), replaced vs corrected epoch, capture px")


@dataclass
class ProbeView:
    capture: CalibrationCapture
    corners: list[np.ndarray]
    world: np.ndarray  # fixture corners in the world frame

    def residuals(self, K: np.ndarray, dist: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
        T_camera_world = cal.invert(T_world_camera)
        return np.vstack([c - cal.project(self.world, T_camera_world, K, dist) for c in self.corners])


def probe_views(store: RawStore, block: CollectionBlock, camera: str) -> list[ProbeView]:
    views = []
    for capture in block.captures:
        if capture.purpose == "calibration" or capture.camera != camera or capture.fixture is None:
            continue
        files = store.capture_files(capture.capture_id)
        corners = []
        for name in capture.images:
            # Raw objects are named by their content hash: a figure must never rest on an altered image.
            if sha256_file(files[name]) != files[name].name:
                raise InputError(files[name], "raw object altered since ingest", field=f"captures.{capture.capture_id}")
            gray = cv2.imread(str(files[name]), cv2.IMREAD_GRAYSCALE)
            found = None if gray is None else cal.detect_corners(gray, tuple(capture.board_inner_corners),
                                                                 capture.board_square_m)
            if found is not None:
                corners.append(found)
        if corners:
            T_wb = np.asarray(capture.fixture.T_world_board)
            board = cal.chessboard_corners(tuple(capture.board_inner_corners), capture.board_square_m)
            views.append(ProbeView(capture, corners, (T_wb[:3, :3] @ board.T).T + T_wb[:3, 3]))
    return views


def _camera_model(intrinsics: CalibrationEpoch, extrinsics: CalibrationEpoch):
    p = intrinsics.parameters
    # Probe images are at the capture resolution, so the capture-resolution K applies (as in calibrate).
    return (np.asarray(p.get("K_capture", p["K"]), float), np.asarray(p["dist"], float),
            np.asarray(extrinsics.parameters["T_world_camera"], float))


def validate_correction(store: RawStore, block: CollectionBlock, camera: str, old: dict[str, CalibrationEpoch],
                        new: dict[str, CalibrationEpoch], threshold_px: dict[str, float],
                        correction_file: Path) -> CorrectionValidation:
    """``old``/``new``: ``intrinsics`` and ``extrinsics`` epochs before and after the correction."""
    views = probe_views(store, block, camera)
    if not views:
        raise InputError(correction_file, f"block {block.block_id} has no drift-probe capture of camera {camera} "
                                          "in which the fixture is found: nothing to validate the correction on",
                         field="epoch.block_id")
    before_all, after_all, probes = [], [], []
    for view in views:
        before = view.residuals(*_camera_model(old["intrinsics"], old["extrinsics"]))
        after = view.residuals(*_camera_model(new["intrinsics"], new["extrinsics"]))
        before_all.append(before)
        after_all.append(after)
        probes.append(ProbeResidual(capture_id=view.capture.capture_id, camera=camera, purpose=view.capture.purpose,
                                    views=len(view.corners), before_rms_px=cal.rms(before), after_rms_px=cal.rms(after),
                                    threshold_px=threshold_px.get(view.capture.capture_id, 1.0)))
    return CorrectionValidation(metric=VALIDATION_METRIC, probes=probes, before_rms_px=cal.rms(np.vstack(before_all)),
                                after_rms_px=cal.rms(np.vstack(after_all)),
                                passed=all(p.after_rms_px <= p.threshold_px for p in probes))


def affected_episodes(parent: ReleaseManifest, block: CollectionBlock, correction: CalibrationCorrection,
                      correction_file: Path) -> list[str]:
    epoch = correction.epoch
    order = block.episode_uuids
    for name, uuid in (("epoch.first_episode", epoch.first_episode), ("epoch.last_episode", epoch.last_episode)):
        if uuid not in order:
            raise InputError(correction_file, f"episode {uuid} is not in block {block.block_id}", field=name)
    first, last = order.index(epoch.first_episode), order.index(epoch.last_episode)
    if first > last:
        raise InputError(correction_file, "first_episode comes after last_episode in collection order",
                         field="epoch.first_episode")
    span = set(order[first:last + 1])
    affected = [e.episode_uuid for e in parent.episodes
                if e.episode_uuid in span and e.calibration_epochs.get(epoch.entity) == correction.replaces]
    if not affected:
        raise InputError(correction_file, f"no episode of the parent release between first_episode and last_episode "
                                          f"points at {correction.replaces}", field="replaces")
    return affected


def derive_calibration_correction(release_store: ReleaseStore, raw_store: RawStore, registry_file: Path,
                                  aligned_dir: Path, parent_version: str, version: str, correction_file: Path,
                                  command: str) -> Path:
    """Build the derived candidate ``<store>/.candidates/<version>`` and return its directory."""
    for name, value in (("--parent", parent_version), ("--version", version)):
        try:
            check_semver(value)
        except ValueError as exc:
            raise InputError("<command line>", str(exc), field=name) from exc
    release_store.require_published(parent_version, "<command line>", "--parent")
    if release_store.is_published(version) or release_store.version_dir(version).exists():
        raise InputError(release_store.version_dir(version), f"version {version} is already published: a derived "
                         "version never overwrites a published one", field="--version")
    if semver_key(version) <= semver_key(parent_version):
        raise InputError("<command line>", f"derived version {version} must be greater than its parent "
                                           f"{parent_version}", field="--version")
    parent_dir = release_store.version_dir(parent_version)
    parent = release_store.manifest(parent_version)
    correction = read_model(correction_file, CalibrationCorrection)
    epoch = correction.epoch
    registry = read_model(registry_file, CalibrationRegistry)
    if sha256_file(registry_file) != parent.calibration.registry_sha256:
        # The replaced epoch's values and the epoch list must be the ones the parent was built from.
        raise InputError(registry_file, f"registry differs from the one release {parent_version} was built from "
                                        f"({parent.calibration.registry_sha256[:12]})", field="registry_sha256")
    epochs = {e.epoch_id: e for e in registry.epochs}
    linked = {x for e in parent.episodes for x in e.calibration_epochs.values()}
    if correction.replaces not in linked:
        raise InputError(correction_file, f"{correction.replaces} is not a calibration epoch of release "
                                          f"{parent_version}", field="replaces")
    if correction.replaces not in epochs:
        raise InputError(registry_file, f"epoch {correction.replaces} not in the registry", field="epochs")
    replaced = epochs[correction.replaces]
    if epoch.entity != replaced.entity:
        raise InputError(correction_file, f"entity {epoch.entity} cannot replace an epoch of {replaced.entity}",
                         field="epoch.entity")
    if epoch.epoch_id in linked or epoch.epoch_id in epochs:
        raise InputError(correction_file, f"epoch id {epoch.epoch_id} already names a registered epoch: a "
                                          "correction is a new epoch", field="epoch.epoch_id")
    if epoch.block_id != replaced.block_id:
        raise InputError(correction_file, f"block {epoch.block_id} differs from the replaced epoch's "
                                          f"{replaced.block_id}", field="epoch.block_id")
    parts = epoch.entity.split(".")
    if len(parts) != 3 or parts[0] != "camera" or parts[2] not in ("intrinsics", "extrinsics"):
        raise InputError(correction_file, f"no drift-probe validation for {epoch.entity}: calibration_correction "
                                          "measures world-frame probes (camera.<name>.intrinsics|extrinsics)",
                         field="epoch.entity")
    camera, kind = parts[1], parts[2]
    required = "T_world_camera" if kind == "extrinsics" else "dist"
    if required not in epoch.parameters:
        raise InputError(correction_file, f"corrected {kind} lack {required}", field="epoch.parameters")
    blocks = {b.block_id: b for b in raw_store.session().blocks}
    if epoch.block_id not in blocks:
        raise InputError(correction_file, f"block {epoch.block_id} not in the raw store", field="epoch.block_id")
    block = blocks[epoch.block_id]
    affected = affected_episodes(parent, block, correction, correction_file)

    links = next(e for e in parent.episodes if e.episode_uuid == affected[0]).calibration_epochs
    old = {}
    for k in ("intrinsics", "extrinsics"):
        epoch_id = links.get(f"camera.{camera}.{k}")
        if epoch_id not in epochs:
            raise InputError(registry_file, f"epoch {epoch_id} of camera {camera} not in the registry", field="epochs")
        old[k] = epochs[epoch_id]
    new = {**old, kind: epoch}
    thresholds = {p.capture_id: p.threshold_px for p in registry.probes if p.camera == camera}
    validation = validate_correction(raw_store, block, camera, old, new, thresholds, correction_file)
    for p in validation.probes:
        print(f"[derive] {p.capture_id}: {p.before_rms_px:.4f} px -> {p.after_rms_px:.4f} px "
              f"(limit {p.threshold_px} px)", file=sys.stderr)
    if not validation.passed:
        worst = max(validation.probes, key=lambda p: p.after_rms_px)
        raise InputError(correction_file, f"the corrected epoch reprojects probe {worst.capture_id} at "
                                          f"{worst.after_rms_px:.3f} px, over its {worst.threshold_px} px limit "
                                          f"(replaced epoch: {worst.before_rms_px:.3f} px)", field="epoch.parameters")

    relink = epoch_relink.relinked_manifest(parent, version, affected, epoch, correction.replaces, registry)
    manifest = relink.manifest
    moved = relink.moved_indices()

    target = release_store.candidate_dir(version)
    with atomic_outputs(target) as (out,):  # which first removes what a killed derivation left staged
        source = parent_dir / parent.dataset_dir
        dataset = out / manifest.dataset_dir
        data_files = {str(p.relative_to(source)) for p in
                      epoch_relink.files_holding(source, "data/*/*.parquet", set(moved))}
        meta_files = {str(p.relative_to(source)) for p in
                      epoch_relink.files_holding(source, f"{epoch_relink.EPISODES_META}/*/*.parquet", set(moved))}
        written = {CALIBRATION_EPOCH_TABLE_FILE} | data_files | meta_files | (
            {epoch_relink.STATS_FILE, *epoch_relink.train_stats_files(source)} if moved else set())
        n_linked = 0
        for src in sorted(source.rglob("*")):
            rel = str(src.relative_to(source))
            if src.is_file() and rel not in written:
                dst = dataset / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
                n_linked += 1
        write_model(dataset / CALIBRATION_EPOCH_TABLE_FILE,
                    CalibrationEpochTable(entries=manifest.calibration.epoch_table))
        lengths = {e.lerobot_index: e.n_frames for e in manifest.episodes}
        feature = json.loads((source / "meta/info.json").read_text())["features"][epoch_relink.CALIBRATION_EPOCH_KEY]
        for rel in sorted(data_files):
            (dataset / rel).parent.mkdir(parents=True, exist_ok=True)
            epoch_relink.rewrite_data_file(source / rel, dataset / rel, moved)
        for rel in sorted(meta_files):
            (dataset / rel).parent.mkdir(parents=True, exist_ok=True)
            epoch_relink.rewrite_episodes_meta(source / rel, dataset / rel, moved, lengths, feature)
        if moved:
            epoch_relink.rewrite_stats(source, dataset, manifest)
            manifest = epoch_relink.with_stats_hashes(manifest, dataset)
        checks = epoch_relink.dataset_checks(dataset, manifest, source, sorted(data_files | meta_files))
        for c in checks:
            if not c.passed:
                raise InputError(dataset, f"derived dataset fails {c.name}: {c.detail}", field=c.name)
        write_model(out / MANIFEST_FILE, manifest)
        manifest_sha256 = sha256_file(out / MANIFEST_FILE)

        report = gate_e(out, aligned_dir, raw_store.root)
        write_model(out / GATE_E_REPORT, report)
        print(f"[derive] gate E on the derived candidate: {'passed' if report.passed else 'FAILED'}", file=sys.stderr)
        if not report.passed:
            failed = [c.name for c in report.checks if not c.passed]
            raise InputError(out / GATE_E_REPORT, f"gate E fails on the derived candidate (checks: "
                                                  f"{', '.join(failed)})", field="passed")
        write_model(out / CORRECTION_FILE, correction)
        commit, dirty = git_state()
        now = utc_now()
        write_model(out / LINEAGE_FILE, ReleaseLineage(version=version, parent_version=parent_version,
                                                       manifest_sha256=manifest_sha256,
                                                       code_commit=commit, code_dirty=dirty, created_at=now))
        prefix = f"{manifest.dataset_dir}/"
        write_model(out / DERIVATION_FILE, DerivationRecord(
            version=version, parent_version=parent_version,
            parent_manifest_sha256=release_store.record(parent_version).manifest_sha256,
            transform="calibration_correction",
            parameters={"correction_file": str(correction_file), "correction_sha256": sha256_file(correction_file),
                        "replaces": correction.replaces, "epoch_id": epoch.epoch_id, "entity": epoch.entity,
                        "reason": correction.reason},
            affected_episodes=affected, validation=validation, moved_episodes=relink.moved,
            dataset_checks=checks,
            gate_e=GateEvidence(report_file=GATE_E_REPORT, report_sha256=sha256_file(out / GATE_E_REPORT),
                                manifest_sha256=manifest_sha256, passed=report.passed,
                                checks={c.name: c.passed for c in report.checks}),
            files_from_parent=n_linked,
            files_written=[MANIFEST_FILE, LINEAGE_FILE, DERIVATION_FILE, CORRECTION_FILE, GATE_E_REPORT,
                           *(prefix + rel for rel in sorted(written))],
            created_at=now, command=command))
    return target
