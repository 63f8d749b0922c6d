"""Calibration geometry (demogate.calibration) on real MuJoCo renders and on exact synthetic data."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from demogate import calibration as cal  # noqa: E402
from demogate.sim.board import (  # noqa: E402
    BoardSpec,
    CalibrationRig,
    FixtureSpec,
    board_corner_points,
    camera_intrinsics,
    plan_hand_eye_poses,
)

BOARD = BoardSpec(inner_corners=(7, 4), square_m=0.03)
SIZE = (480, 480)


@pytest.fixture(scope="module")
def rig():
    with CalibrationRig("panda", "cell_a", BOARD, SIZE) as r:
        yield r


def _fixture_view(rig, noise=1.0, seed=0):
    T_wb = FixtureSpec().T_world_board()
    rig.place_board(T_wb)
    img = rig.render("scene", noise, np.random.default_rng(seed))
    world = (T_wb[:3, :3] @ board_corner_points(BOARD).T).T + T_wb[:3, 3]
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), world


def test_detected_corners_come_in_board_frame_order(rig):
    gray, world = _fixture_view(rig)
    corners = cal.detect_corners(gray, BOARD.inner_corners, BOARD.square_m)
    truth = cal.project(world, cal.invert(rig.T_world_camera("scene")), rig.K("scene"), np.zeros(5))
    assert corners is not None and np.abs(corners - truth).max() < 0.3


@pytest.mark.parametrize("reorder", [lambda g: g[::-1, ::-1], lambda g: g[::-1, :], lambda g: g[:, ::-1]])
def test_a_detector_order_that_starts_elsewhere_is_put_back(rig, reorder):
    """Half-turned and mirrored grids (what a detector may return) map back to the printed order."""
    gray, world = _fixture_view(rig)
    corners = cal.detect_corners(gray, BOARD.inner_corners, BOARD.square_m)
    nc, nr = BOARD.inner_corners
    shuffled = reorder(corners.reshape(nr, nc, 2)).reshape(-1, 2)
    assert not np.allclose(shuffled, corners)
    fixed = cal.order_corners(gray, shuffled, BOARD.inner_corners, BOARD.square_m)
    np.testing.assert_allclose(fixed, corners)


def test_symmetric_boards_are_recognised():
    assert cal.board_is_asymmetric((7, 4)) and cal.board_is_asymmetric((6, 5))
    assert not cal.board_is_asymmetric((6, 4)) and not cal.board_is_asymmetric((7, 5))


def test_fixture_pose_from_true_intrinsics_is_sub_millimetre(rig):
    gray, world = _fixture_view(rig)
    corners = cal.detect_corners(gray, BOARD.inner_corners, BOARD.square_m)
    est = cal.estimate_camera_pose(corners, world, rig.K("scene"), np.zeros(5), SIZE[::-1])
    mm, deg = cal.pose_error(est.T_world_camera, rig.T_world_camera("scene"))
    assert mm < 0.5 and deg < 0.05, (mm, deg)
    assert 0 < est.sigma_translation_mm < 1.0 and est.rms_px < 0.2


def test_pose_covariance_matches_monte_carlo():
    """pycolmap's covariance, rescaled by the residual and carried to the world, predicts the scatter."""
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0, 239.5], [0, 500.0, 239.5], [0, 0, 1]])
    world = cal.chessboard_corners((7, 4), 0.03)
    T_wc = cal.invert(cal.make_transform(cal.rotation([0.3, -0.2, 0.1]), [0.05, -0.02, 0.6]))
    clean = cal.project(world, cal.invert(T_wc), K, np.zeros(5))
    sigma, errors, covs = 0.3, [], []
    for _ in range(300):
        est = cal.estimate_camera_pose(clean + rng.normal(0, sigma, clean.shape), world, K, np.zeros(5), (480, 480))
        dt, dr = cal.pose_delta(est.T_world_camera, T_wc)
        errors.append(np.r_[dr, dt])
        covs.append(est.covariance)
    empirical, predicted = np.cov(np.array(errors).T), np.mean(covs, axis=0)
    ratio = np.diag(predicted) / np.diag(empirical)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


def test_intrinsics_scale_exactly_between_resolutions(rig):
    K_full = camera_intrinsics(rig.model, "scene", 480, 480)
    np.testing.assert_allclose(cal.scale_intrinsics(K_full, (480, 480), (96, 96)),
                               camera_intrinsics(rig.model, "scene", 96, 96), atol=1e-12)


def test_hand_eye_recovers_the_camera_mount_from_exact_poses():
    rng = np.random.default_rng(3)
    X = cal.make_transform(cal.rotation([0.1, -0.2, 1.4]), [0.02, 0.07, 0.06])
    T_world_board = cal.make_transform(cal.rotation([0.0, 0.3, 0.0]), [0.2, 0.0, 0.06])
    grippers = [cal.make_transform(cal.rotation(rng.normal(0, 0.4, 3)), [0.3, 0, 0.4] + rng.normal(0, 0.05, 3))
                for _ in range(10)]
    boards = [cal.invert(Tg @ X) @ T_world_board for Tg in grippers]
    est = cal.calibrate_hand_eye(grippers, boards, "park")
    mm, deg = cal.pose_error(est.T_gripper_camera, X)
    assert mm < 1e-6 and deg < 1e-6 and est.board_spread_mm < 1e-6
    assert np.all(np.isfinite(est.covariance))


def test_hand_eye_poses_see_the_whole_board(rig):
    T_wb = FixtureSpec().T_world_board()
    rig.place_board(T_wb)
    poses = plan_hand_eye_poses(rig, T_wb, 6, np.random.default_rng(0))
    rotations = []
    for q in poses:
        rig.set_arm(q)
        assert rig.board_in_view("wrist", T_wb) and not rig.robot_touches_environment()
        rotations.append(rig.T_world_camera("wrist")[:3, :3])
    rig.set_arm(rig.home_qpos[rig.arm_qpos_adr])
    # Hand-eye rotation is only observable from rotations about different axes: the poses must differ.
    spread = max(np.rad2deg(np.linalg.norm(cal.rotvec(a @ b.T))) for a in rotations for b in rotations)
    assert spread > 20


LIMITS = cal.DriftLimits(max_reprojection_px=1.0, max_translation_mm=1.0, max_rotation_deg=0.1)


def _probe(t, mm, px=0.1, deg=0.0):
    return cal.ProbeMeasurement(t=t, reprojection_rms_px=px, translation_delta_m=np.array([mm * 1e-3, 0, 0]),
                                rotation_delta_rad=np.array([0, 0, np.deg2rad(deg)]))


def test_threshold_crossing_follows_the_linear_trend():
    # 0.2 mm at t=0, 2.2 mm at t=100: the 1 mm limit is crossed at t=40.
    t = cal.threshold_crossing(_probe(0.0, 0.2), _probe(100.0, 2.2), LIMITS)
    assert t == pytest.approx(40.0, abs=0.2)
    episodes = [("early", 5.0, 30.0), ("spanning", 35.0, 50.0), ("late", 60.0, 90.0)]
    assert cal.episodes_after(episodes, t) == ["spanning", "late"]


def test_no_crossing_when_both_probes_are_within_limits():
    assert cal.threshold_crossing(_probe(0.0, 0.1, deg=0.01), _probe(100.0, 0.5, deg=0.05), LIMITS) is None
    assert cal.episodes_after([("a", 1.0, 2.0)], None) == []


def test_a_failing_opening_probe_puts_the_crossing_at_the_opening():
    assert cal.threshold_crossing(_probe(10.0, 0.2, px=1.5), _probe(100.0, 0.3), LIMITS) == 10.0
