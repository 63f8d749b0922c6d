"""calibrate: estimate calibration epochs from fiducial captures and link every episode to one.

Each collection block opens with a calibration capture and a drift probe and
closes with a second probe. The calibration capture gives the camera intrinsics
(OpenCV calibrateCamera on chessboard corners); each probe re-measures the board
with those intrinsics (solvePnP) and reports its reprojection error. A failing
closing probe quarantines the block's episodes; it deletes nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from demogate.errors import InputError
from demogate.io import sha256_json, write_json, write_model
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, progress, run_stage
from schemas.calibration import CalibrationEpoch, CalibrationRegistry, DriftProbe, EpisodeCalibrationLink
from schemas.common import StrictModel
from schemas.raw import CalibrationCapture

STORE = Path("data/raw_store")
OUT = Path("data/calibration")
SUMMARY = Path("summaries/calibrate.json")
ALGORITHM_VERSION = f"opencv-{cv2.__version__}"


class CalibrateConfig(StrictModel):
    camera: str
    algorithm: str
    probe_threshold_px: float = Field(gt=0)
    min_views: int = Field(ge=3)
    fix_aspect_ratio: bool = Field(description="assume square pixels (fx = fy)")
    distortion: Literal["k1k2", "full"] = Field(description="k1k2: radial k1, k2 only; full: OpenCV's 5 terms")


class CalibrateParams(StrictModel):
    calibrate: CalibrateConfig


def board_points(capture: CalibrationCapture) -> np.ndarray:
    cols, rows = capture.board_inner_corners
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * capture.board_square_m
    return grid


def detect_corners(image_path: Path, pattern: tuple[int, int]) -> np.ndarray | None:
    image = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(image_path, "unreadable calibration image")
    # The sector-based detector is sub-pixel by construction and finds boards at the low
    # resolutions of the dataset cameras where the classic detector does not.
    found, corners = cv2.findChessboardCornersSB(image, pattern)
    return corners.astype(np.float32) if found else None


def calibrate_intrinsics(capture: CalibrationCapture, files: dict[str, Path], cfg: CalibrateConfig):
    pattern = tuple(capture.board_inner_corners)
    obj, img, size = [], [], None
    for name in capture.images:
        corners = detect_corners(files[name], pattern)
        if corners is None:
            continue
        obj.append(board_points(capture))
        img.append(corners)
        size = cv2.imread(str(files[name])).shape[1::-1]
    if len(obj) < cfg.min_views:
        raise InputError(files[capture.images[0]], f"board found in {len(obj)} of {len(capture.images)} views, "
                                                    f"need {cfg.min_views}", field=f"captures.{capture.capture_id}")
    flags = cv2.CALIB_FIX_ASPECT_RATIO if cfg.fix_aspect_ratio else 0
    if cfg.distortion == "k1k2":
        # At dataset resolutions k3 and tangential terms are not observable and only trade off against
        # the principal point.
        flags |= cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    K0 = np.eye(3)  # with FIX_ASPECT_RATIO OpenCV keeps fx/fy of the initial guess: square pixels
    rms, K, dist, _rvecs, _tvecs = cv2.calibrateCamera(obj, img, size, K0, None, flags=flags)
    return float(rms), K, dist.ravel(), len(obj), size


def probe_reprojection(capture: CalibrationCapture, files: dict[str, Path], K: np.ndarray,
                       dist: np.ndarray) -> float:
    """RMS reprojection error of the board under fixed intrinsics: grows when the camera drifts."""
    errors = []
    for name in capture.images:
        corners = detect_corners(files[name], tuple(capture.board_inner_corners))
        if corners is None:
            continue
        pts = board_points(capture)
        ok, rvec, tvec = cv2.solvePnP(pts, corners, K, dist)
        if not ok:
            continue
        projected, _ = cv2.projectPoints(pts, rvec, tvec, K, dist)
        errors.append(np.sum((projected.reshape(-1, 2) - corners.reshape(-1, 2)) ** 2, axis=1))
    if not errors:
        return float("inf")
    return float(np.sqrt(np.mean(np.concatenate(errors))))


def calibrate_session(store_root: Path, cfg: CalibrateConfig) -> CalibrationRegistry:
    store = RawStore(store_root)
    session = store.session()
    epochs, probes, links, quarantined = [], [], [], []
    for b, block in enumerate(session.blocks):
        by_purpose = {c.purpose: c for c in block.captures if c.camera == cfg.camera}
        if "calibration" not in by_purpose:
            raise InputError(store_root / "manifest.json", f"block {block.block_id} has no calibration capture for "
                                                            f"camera {cfg.camera}", field="captures")
        capture = by_purpose["calibration"]
        files = store.capture_files(capture.capture_id)
        rms, K, dist, used, size = calibrate_intrinsics(capture, files, cfg)
        entity = f"camera.{cfg.camera}.intrinsics"
        epoch_id = f"{entity}@{block.block_id}"
        first, last = (block.episode_uuids[0], block.episode_uuids[-1]) if block.episode_uuids else (None, None)
        epochs.append(CalibrationEpoch(
            epoch_id=epoch_id, entity=entity, algorithm=cfg.algorithm, algorithm_version=ALGORITHM_VERSION,
            input_sample_hash=sha256_json({n: str(files[n].name) for n in capture.images}),
            parameters={"K": K.tolist(), "dist": dist.tolist(), "image_size": [float(v) for v in size]},
            residual={"rms_px": rms},
            validation_poses=used, operator="calibration_owner", time=capture.t_host,
            first_episode=first, last_episode=last, block_id=block.block_id,
        ))
        for purpose in ("probe_open", "probe_close"):
            if purpose not in by_purpose:
                continue
            probe = by_purpose[purpose]
            err = probe_reprojection(probe, store.capture_files(probe.capture_id), K, dist)
            probes.append(DriftProbe(capture_id=probe.capture_id, block_id=block.block_id, purpose=purpose,
                                     epoch_id=epoch_id, reprojection_rms_px=err,
                                     threshold_px=cfg.probe_threshold_px, passed=err <= cfg.probe_threshold_px))
            if purpose == "probe_close" and err > cfg.probe_threshold_px:
                quarantined.extend(block.episode_uuids)
        links.extend(EpisodeCalibrationLink(episode_uuid=u, epochs={entity: epoch_id}) for u in block.episode_uuids)
        progress("calibrate", b + 1, len(session.blocks), block.block_id)
    return CalibrationRegistry(epochs=epochs, probes=probes, links=links, quarantined_episodes=quarantined)


def main() -> None:
    params = load_params(CalibrateParams)
    with atomic_outputs(OUT, SUMMARY) as (out, summary):
        registry = calibrate_session(STORE, params.calibrate)
        write_model(out / "registry.json", registry)
        write_json(summary, {
            "epochs": len(registry.epochs),
            "max_rms_px": max(e.residual["rms_px"] for e in registry.epochs),
            "probes_failed": sum(not p.passed for p in registry.probes),
            "quarantined_episodes": len(registry.quarantined_episodes),
        })


if __name__ == "__main__":
    run_stage("calibrate", main)
