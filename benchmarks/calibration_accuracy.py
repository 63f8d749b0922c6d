"""Calibration accuracy against capture_sim's ground truth, beside the board-PnP noise floor.

For every block of a finished run (capture_sim -> ingest -> calibrate) it prints:

- scene-camera intrinsics: focal-length error (%) and principal-point error (px at the stream size);
- scene-camera extrinsics: estimated vs true T_world_camera (mm, deg), the estimate's own 1-sigma, and the
  noise floor of seed 002's method: the same pycolmap PnP on the *same detected corners* with the TRUE
  intrinsics. What is left above the floor is what a better intrinsics estimate could still gain;
  the floor itself only moves with the capture (resolution, board size, viewing angle);
- wrist hand-eye: estimated vs true T_gripper_camera (mm, deg) and its floor (calibrateHandEye on the
  same corners with the true wrist intrinsics);
- reprojection RMS, and what each drift probe measured vs the true camera motion since the epoch;
- wrist drift probes beside the scene ones: the hand-eye each probe re-estimates (from known arm poses,
  through forward kinematics) vs the true hand-eye at the probe, its reprojection under the epoch, and
  its floor (the same estimator on the same corners with the true wrist intrinsics).

    MUJOCO_GL=egl python -m benchmarks.calibration_accuracy            # fresh tiny run in a temp dir
    MUJOCO_GL=egl python -m benchmarks.calibration_accuracy --project .   # an existing run
    ... --set capture.calibration.capture_scale=3                         # Hydra overrides for a fresh run

The reported 1-sigma comes from the pixel residual (sensor noise); the noise floor also contains the
corner detector's systematic bias on these renders, which no covariance sees: compare the error with
the floor, not with the sigma.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from demogate import calibration as cal  # noqa: E402
from demogate.io import read_model  # noqa: E402
from demogate.rawstore import RawStore  # noqa: E402
from schemas.calibration import CalibrationRegistry  # noqa: E402


def _epoch(registry: CalibrationRegistry, entity: str, block_id: str):
    return next(e for e in registry.epochs if e.entity == entity and e.block_id == block_id)


def _capture(block, purpose: str, camera: str, target: str):
    return next(c for c in block.captures if (c.purpose, c.camera, c.target) == (purpose, camera, target))


def _probe_pose(probe, T_epoch: np.ndarray) -> np.ndarray:
    """The camera pose a probe re-estimated, rebuilt from its recorded deltas against the epoch's pose."""
    R = cal.rotation(np.deg2rad(probe.rotation_delta_rotvec_deg)) @ T_epoch[:3, :3]
    return cal.make_transform(R, T_epoch[:3, 3] + np.asarray(probe.camera_centre_delta_mm) * 1e-3)


def wrist_probe_accuracy(store: RawStore, probe, T_epoch: np.ndarray, truth: dict, fk) -> dict:
    """A wrist probe's hand-eye vs the truth at the probe, and the floor: true intrinsics, same corners."""
    from stages.calibrate import detect_capture, fixture_points_in_frame

    capture = next(c for b in store.session().blocks for c in b.captures if c.capture_id == probe.capture_id)
    X_true = np.array(truth["captures"][probe.capture_id]["T_gripper_camera"])
    det = detect_capture(store, capture)
    floor = cal.estimate_camera_pose(np.vstack(det.corners), np.vstack(fixture_points_in_frame(det, "gripper", fk)),
                                     np.array(truth["wrist"]["K_capture"]), np.zeros(5), det.image_size)
    key = f"wrist_{probe.purpose}"
    out = {f"{key}_measured_mm": probe.translation_delta_mm, f"{key}_measured_deg": probe.rotation_delta_deg,
           f"{key}_reprojection_px": probe.reprojection_rms_px, f"{key}_passed": probe.passed}
    out[f"{key}_true_mm"], out[f"{key}_true_deg"] = cal.pose_error(X_true, np.array(truth["wrist"]["T_gripper_camera"]))
    out[f"{key}_error_mm"], out[f"{key}_error_deg"] = cal.pose_error(_probe_pose(probe, T_epoch), X_true)
    out[f"{key}_floor_mm"], out[f"{key}_floor_deg"] = cal.pose_error(floor.T_world_camera, X_true)
    return out


def block_accuracy(store: RawStore, registry: CalibrationRegistry, block, truth: dict) -> dict:
    """Every figure of one block; truth is the block's entry of data/capture_truth/session.json."""
    from demogate.sim.kinematics import ForwardKinematics
    from stages.calibrate import detect_capture, fixture_points_world, gripper_poses

    bid = block.block_id
    out: dict = {"block": bid}
    intr = _epoch(registry, "camera.scene.intrinsics", bid)
    K, K_true = np.array(intr.parameters["K"]), np.array(truth["scene"]["K"])
    out["scene_fx_error_pct"] = 100 * abs(K[0, 0] - K_true[0, 0]) / K_true[0, 0]
    out["scene_pp_error_px"] = float(np.hypot(*(K[:2, 2] - K_true[:2, 2])))
    out["scene_intrinsics_rms_px"] = intr.residual["rms_px"]

    ext = _epoch(registry, "camera.scene.extrinsics", bid)
    T_true = np.array(truth["scene"]["T_world_camera"])
    out["scene_extrinsics_error_mm"], out["scene_extrinsics_error_deg"] = cal.pose_error(
        np.array(ext.parameters["T_world_camera"]), T_true)
    out["scene_extrinsics_sigma_mm"] = ext.residual["sigma_translation_mm"]
    out["scene_extrinsics_sigma_deg"] = ext.residual["sigma_rotation_deg"]
    out["scene_extrinsics_rms_px"] = ext.residual["rms_px"]
    # Noise floor: the same corners, the same estimator, the true intrinsics.
    det = detect_capture(store, _capture(block, "calibration", "scene", "fixture_board"))
    world = fixture_points_world(det.capture)
    floor = cal.estimate_camera_pose(np.vstack(det.corners), np.vstack([world] * len(det.corners)),
                                     np.array(truth["scene"]["K_capture"]), np.zeros(5), det.image_size)
    out["scene_floor_mm"], out["scene_floor_deg"] = cal.pose_error(floor.T_world_camera, T_true)

    wrist_intr = _epoch(registry, "camera.wrist.intrinsics", bid)
    Kw, Kw_true = np.array(wrist_intr.parameters["K"]), np.array(truth["wrist"]["K"])
    out["wrist_fx_error_pct"] = 100 * abs(Kw[0, 0] - Kw_true[0, 0]) / Kw_true[0, 0]
    he = _epoch(registry, "camera.wrist.hand_eye", bid)
    X_true = np.array(truth["wrist"]["T_gripper_camera"])
    out["hand_eye_error_mm"], out["hand_eye_error_deg"] = cal.pose_error(np.array(he.parameters["T_gripper_camera"]),
                                                                         X_true)
    out["hand_eye_rms_px"] = he.residual["rms_px"]
    out["hand_eye_sigma_mm"] = he.residual["sigma_translation_mm"]
    det = detect_capture(store, _capture(block, "calibration", "wrist", "fixture_board"))
    fk = ForwardKinematics(store.session().robot)
    grippers = gripper_poses(det, fk)
    Kw_cap = np.array(truth["wrist"]["K_capture"])
    boards = [cal.board_pose_in_camera(c, det.board_points, Kw_cap, np.zeros(5)) for c in det.corners]
    X_floor = cal.calibrate_hand_eye(grippers, boards, he.settings["method"], bootstrap=0).T_gripper_camera
    out["hand_eye_floor_mm"], out["hand_eye_floor_deg"] = cal.pose_error(X_floor, X_true)

    # Probes: measured pose change vs the true change of the camera since the epoch's capture.
    X_est = np.array(he.parameters["T_gripper_camera"])
    for probe in (p for p in registry.probes if p.block_id == bid and p.camera == "wrist"):
        out.update(wrist_probe_accuracy(store, probe, X_est, truth, fk))
    for probe in (p for p in registry.probes if p.block_id == bid and p.camera == "scene"):
        T_probe = np.array(truth["captures"][probe.capture_id]["T_world_camera"])
        true_mm, true_deg = cal.pose_error(T_probe, T_true)
        out[f"{probe.purpose}_measured_mm"] = probe.translation_delta_mm
        out[f"{probe.purpose}_true_mm"] = true_mm
        out[f"{probe.purpose}_measured_deg"] = probe.rotation_delta_deg
        out[f"{probe.purpose}_true_deg"] = true_deg
        out[f"{probe.purpose}_reprojection_px"] = probe.reprojection_rms_px
        out[f"{probe.purpose}_passed"] = probe.passed
    return out


def accuracy(project: Path) -> list[dict]:
    store = RawStore(project / "data/raw_store")
    registry = read_model(project / "data/calibration/registry.json", CalibrationRegistry)
    truth = json.loads((project / "data/capture_truth/session.json").read_text())["cameras_by_block"]
    return [block_accuracy(store, registry, block, truth[block.block_id]) for block in store.session().blocks]


def fresh_run(dest: Path, overrides: list[str]) -> dict[str, float]:
    """capture_sim -> ingest -> calibrate of the tiny experiment in `dest`; wall seconds per stage."""
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from tests.helpers import compose_params, copy_project, run_stage

    copy_project(dest)
    compose_params(dest, ["experiment=tiny", *overrides])
    times = {}
    for stage in ("capture_sim", "ingest", "calibrate"):
        t0 = time.perf_counter()
        run_stage(dest, stage)
        times[stage] = time.perf_counter() - t0
    return times


def print_report(rows: list[dict]) -> None:
    def col(key, fmt="{:.3f}"):
        return " ".join(fmt.format(r[key]) if r[key] is not None else "-" for r in rows)

    print(f"{'blocks':<50} " + " ".join(r["block"][:8] for r in rows))
    lines = [
        ("scene fx error (%)", "scene_fx_error_pct"), ("scene principal point error (stream px)", "scene_pp_error_px"),
        ("scene intrinsics RMS (capture px)", "scene_intrinsics_rms_px"),
        ("scene extrinsics error (mm)", "scene_extrinsics_error_mm"),
        ("  noise floor, true K, same corners (mm)", "scene_floor_mm"),
        ("  reported 1-sigma (mm)", "scene_extrinsics_sigma_mm"),
        ("scene extrinsics error (deg)", "scene_extrinsics_error_deg"),
        ("  noise floor (deg)", "scene_floor_deg"), ("  reported 1-sigma (deg)", "scene_extrinsics_sigma_deg"),
        ("scene extrinsics RMS (capture px)", "scene_extrinsics_rms_px"),
        ("wrist fx error (%)", "wrist_fx_error_pct"),
        ("hand-eye error (mm)", "hand_eye_error_mm"), ("  noise floor, true K (mm)", "hand_eye_floor_mm"),
        ("  bootstrap 1-sigma (mm)", "hand_eye_sigma_mm"),
        ("hand-eye error (deg)", "hand_eye_error_deg"), ("  noise floor (deg)", "hand_eye_floor_deg"),
        ("hand-eye RMS through the fixture (capture px)", "hand_eye_rms_px"),
        ("closing probe: measured move (mm)", "probe_close_measured_mm"),
        ("  true move since the epoch (mm)", "probe_close_true_mm"),
        ("closing probe: measured turn (deg)", "probe_close_measured_deg"),
        ("  true turn since the epoch (deg)", "probe_close_true_deg"),
        ("closing probe reprojection (capture px)", "probe_close_reprojection_px"),
        ("wrist closing probe: measured hand-eye move (mm)", "wrist_probe_close_measured_mm"),
        ("  true move since the epoch (mm)", "wrist_probe_close_true_mm"),
        ("wrist closing probe: measured turn (deg)", "wrist_probe_close_measured_deg"),
        ("  true turn since the epoch (deg)", "wrist_probe_close_true_deg"),
        ("wrist closing probe: hand-eye vs truth (mm)", "wrist_probe_close_error_mm"),
        ("  noise floor, true K, same corners (mm)", "wrist_probe_close_floor_mm"),
        ("wrist closing probe: hand-eye vs truth (deg)", "wrist_probe_close_error_deg"),
        ("  noise floor (deg)", "wrist_probe_close_floor_deg"),
        ("wrist closing probe reprojection (capture px)", "wrist_probe_close_reprojection_px"),
        ("wrist opening probe: hand-eye vs truth (mm)", "wrist_probe_open_error_mm"),
        ("  noise floor (mm)", "wrist_probe_open_floor_mm"),
        ("wrist opening probe reprojection (capture px)", "wrist_probe_open_reprojection_px"),
    ]
    for label, key in lines:
        print(f"{label:<50} {col(key, '{:8.3f}')}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--project", type=Path, help="an existing run; default: a fresh tiny run in a temp dir")
    parser.add_argument("--set", action="append", default=[], help="Hydra override for a fresh run")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args()
    if args.project is None:
        with tempfile.TemporaryDirectory() as tmp:
            times = fresh_run(Path(tmp) / "project", args.set)
            print("stage wall times: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
            rows = accuracy(Path(tmp) / "project")
    else:
        rows = accuracy(args.project)
    print_report(rows)
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
