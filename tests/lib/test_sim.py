"""Tests of the simulated cell (demogate.sim): models, streams, safety projection, mapper signs, board."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from demogate.sim.board import (  # noqa: E402
    BoardSpec,
    board_corner_points,
    board_model_for,
    camera_intrinsics,
    camera_pose_world,
    render_board_views,
)
from demogate.sim.episode import EpisodeSimSpec, simulate_episode  # noqa: E402
from demogate.sim.kinematics import ForwardKinematics  # noqa: E402
from demogate.sim.mapper import (  # noqa: E402
    MAPPER_VERSION,
    MODE_SCALES,
    Mapper,
    base_to_device,
    device_to_base,
    quat_to_rot6d,
    rot6d_to_quat,
)
from demogate.sim.operator import OPERATORS, DeviceSpec  # noqa: E402
from demogate.sim.safety import SafetyLimits, SafetyProjection  # noqa: E402
from demogate.sim.scene import PEGS, ROBOTS, SceneSpec, build_cell, build_model  # noqa: E402

ROBOT_NAMES = sorted(ROBOTS)


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_model_compiles_and_steps(robot):
    spec = ROBOTS[robot]
    model = build_model(spec, SceneSpec(), PEGS["square20"])
    cell = build_cell(spec, SceneSpec(), PEGS["square20"])
    data = cell.new_data()
    for name in ("wrist", "scene"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0
    assert model.opt.timestep == pytest.approx(0.002)
    q0 = cell.arm_qpos(data)
    for _ in range(200):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    # Position servos with gravity compensation hold the home pose.
    np.testing.assert_allclose(cell.arm_qpos(data), q0, atol=2e-3)
    assert len(cell.arm_qpos_adr) == len(spec.joint_names)
    assert cell.gripper_width(data) > 0.07  # home has the gripper open


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_forward_kinematics_matches_model(robot):
    fk = ForwardKinematics(robot)
    cell = fk.cell
    data = cell.new_data()
    pos, quat = fk.tcp_pose(cell.arm_qpos(data)[None])
    assert pos.shape == (1, 3) and quat.shape == (1, 4)
    # Base frame = world minus the base offset for these identity-rotation bases.
    np.testing.assert_allclose(pos[0], data.site_xpos[cell.tcp_site] - np.array(cell.robot.base_pos), atol=1e-9)
    assert fk.joint_limits.shape == (len(ROBOTS[robot].joint_names), 2)


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def short_episode(request):
    robot = request.param
    n = len(ROBOTS[robot].joint_names)
    bad_joint = n - 1  # the last joint only spins the flange: the TCP stays in the workspace

    def push_out_of_limits(t, q):
        if 0.40 <= t < 0.50:
            q[bad_joint] = 3.5  # beyond every arm's last-joint range margin below
        return q

    spec = EpisodeSimSpec(robot=robot, max_duration_s=1.2, image_height=32, image_width=40)
    fk = ForwardKinematics(robot)
    hi = fk.joint_limits[bad_joint, 1]
    if hi <= 3.5:
        override = push_out_of_limits
    else:  # UR wrists turn +-2 pi: push beyond that instead
        def override(t, q):
            if 0.40 <= t < 0.50:
                q[bad_joint] = hi + 0.5
            return q
    return robot, n, simulate_episode(spec, mapped_override=override)


def test_short_episode_streams(short_episode):
    robot, n, ep = short_episode
    assert ep.device.axes.shape == (len(ep.device.t), 6) and len(ep.device.t) == 121
    assert ep.device.buttons.dtype == np.int64 and ep.device.clutch.dtype == bool
    assert ep.device.mode.shape == ep.device.t.shape and ep.device.tracking_confidence.shape == ep.device.t.shape
    M = len(ep.mapped.t)
    assert M == 61
    assert ep.mapped.tcp_pos.shape == (M, 3) and ep.mapped.tcp_quat.shape == (M, 4)
    assert ep.mapped.joint_target.shape == (M, n) and ep.mapped.gripper_target.shape == (M,)
    assert ep.sent.joint_target.shape == (M, n) and ep.sent.projection_delta.shape == (M, n)
    assert ep.sent.rejection_code.shape == (M,)
    K = len(ep.joint_state.t)
    assert K == 121 and ep.joint_state.position.shape == (K, n) and ep.joint_state.effort.shape == (K, n)
    assert len(ep.gripper_state.t) == 13 and ep.gripper_state.width.shape == ep.gripper_state.t.shape
    assert ep.force.wrench.shape == (len(ep.force.t), 6) and len(ep.force.t) == 121
    for name in ("wrist", "scene"):
        t_cam, imgs = ep.cameras[name]
        assert imgs.shape == (len(t_cam), 32, 40, 3) and imgs.dtype == np.uint8 and len(t_cam) == 25
        assert imgs.std() > 1.0  # not a blank frame
    np.testing.assert_allclose(np.diff(ep.device.t), 0.01, atol=1e-12)
    np.testing.assert_allclose(np.diff(ep.mapped.t), 0.02, atol=1e-12)
    assert ep.outcome.failure == "timeout" and not ep.outcome.success
    assert ep.meta["robot"] == robot and ep.meta["mapper_version"] == MAPPER_VERSION
    assert len(ep.meta["model_sha256"]) == 64 and len(ep.meta["joint_names"]) == n
    assert ep.phases[0] == (0.0, "approach")


def test_sent_differs_from_mapped_where_safety_bites(short_episode):
    _, _, ep = short_episode
    bitten = ep.sent.rejection_code != "none"
    window = (ep.sent.t >= 0.40 - 1e-9) & (ep.sent.t < 0.50 - 1e-9)
    assert np.all(ep.sent.rejection_code[window] == "joint_limit")
    diff = np.abs(ep.sent.joint_target - ep.mapped.joint_target).max(axis=1)
    assert np.all(diff[window] > 0.1)
    np.testing.assert_allclose(ep.sent.projection_delta, ep.sent.joint_target - ep.mapped.joint_target, atol=1e-12)
    # Where nothing bit, sent is mapped.
    assert np.all(diff[~bitten] < 1e-12)


def test_episode_is_deterministic_and_survives_tracking_loss():
    spec = EpisodeSimSpec(
        robot="panda", seed=3, max_duration_s=1.0, render=False,
        device=DeviceSpec(tracking_dropouts=((0.5, 0.2),)),
    )
    a, b = simulate_episode(spec), simulate_episode(spec)
    np.testing.assert_array_equal(a.joint_state.position, b.joint_state.position)
    np.testing.assert_array_equal(a.device.axes, b.device.axes)
    assert a.cameras == {}
    lost = (a.device.t >= 0.5) & (a.device.t < 0.7)
    assert np.all(a.device.tracking_confidence[lost] < 0.5)
    # The mapper holds its target while tracking is lost.
    held = (a.mapped.t >= 0.56) & (a.mapped.t < 0.7)
    assert np.ptp(a.mapped.tcp_pos[held], axis=0).max() < 1e-4
    json.dumps(a.meta)


def test_safety_projection_codes():
    fk = ForwardKinematics("panda")
    sp = SafetyProjection(fk, SafetyLimits(force_limit_n=30.0), control_dt=0.02)
    q0 = np.array(ROBOTS["panda"].home_qpos)
    sp.reset(q0)
    assert sp.project(q0).rejection_code == "none"
    q = q0.copy()
    q[6] = 3.2  # joint7 (flange spin, TCP stays put) upper limit is 2.8973
    r = sp.project(q)
    assert r.rejection_code == "joint_limit" and r.sent[6] < fk.joint_limits[6, 1]
    np.testing.assert_allclose(r.projection_delta, r.sent - q)
    sp.reset(q0)
    q = q0.copy()
    q[0] += 0.2  # in range, but far more than 2 rad/s * 20 ms
    r = sp.project(q)
    assert r.rejection_code == "rate" and abs(r.sent[0] - q0[0]) == pytest.approx(0.04)
    sp.reset(q0)
    r = sp.project(q0 + 0.001, contact_force_n=50.0, measured_q=q0)
    assert r.rejection_code == "force"
    np.testing.assert_allclose(r.sent, q0)
    sp.reset(q0)
    q = q0.copy()
    q[1] += 1.2  # leans the arm forward and down: TCP below the table-side workspace floor
    r = sp.project(q)
    assert r.rejection_code == "workspace"
    np.testing.assert_allclose(r.sent, q0)


def test_device_sign_and_units():
    # Golden sample: +1 mm on device x is -scale mm on robot y, nothing else.
    d = device_to_base([1.0, 0, 0, 0, 0, 0], scale=2.0)
    np.testing.assert_allclose(d, [0, -0.002, 0, 0, 0, 0], atol=1e-15)
    d = device_to_base([0, 0, 0, 10.0, 0, 0])
    np.testing.assert_allclose(d, [0, 0, 0, 0, -np.deg2rad(10.0), 0], atol=1e-15)
    x = np.random.default_rng(0).normal(size=(5, 6))
    np.testing.assert_allclose(base_to_device(device_to_base(x, 3.0), 3.0), x, atol=1e-12)


def test_mapper_plus_x_moves_minus_y_only():
    cell = build_cell(ROBOTS["panda"], SceneSpec(), PEGS["square20"])
    mapper = Mapper(cell, device_dt=0.01)
    mapper.reset(cell.home_qpos())
    axes = np.zeros(6)
    for k in range(120):
        if k >= 10:
            axes[0] = 5.0  # +5 mm on device x
        mapper.ingest(axes, buttons=0, clutch=True, mode="coarse", tracking_confidence=1.0)
        if k % 2 == 0:
            out = mapper.map(0.02)
            if k == 0:
                first = out
    delta = out.tcp_pos - first.tcp_pos
    expected = 5.0e-3 * MODE_SCALES["coarse"]
    assert delta[1] == pytest.approx(-expected, abs=2e-4)
    assert abs(delta[0]) < 1e-9 and abs(delta[2]) < 1e-9
    np.testing.assert_allclose(out.tcp_quat, first.tcp_quat, atol=1e-9)
    # IK follows the target.
    fk = ForwardKinematics("panda")
    pos, _ = fk.tcp_pose(out.joint_target)
    assert np.linalg.norm(pos - out.tcp_pos) < 1e-3


def test_rot6d_round_trip():
    q = np.random.default_rng(1).normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    np.testing.assert_allclose(rot6d_to_quat(quat_to_rot6d(q)), q, atol=1e-9)
    # Flatten order: first column then second column of R; identity -> [1,0,0,0,1,0].
    np.testing.assert_allclose(quat_to_rot6d([1.0, 0, 0, 0]), [1, 0, 0, 0, 1, 0])


def test_board_renders_and_corners_are_found():
    size = (240, 320)
    views = render_board_views("panda", "cell_a", n_views=3, image_size=size, seed=0)
    model = board_model_for("panda", "cell_a", size)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    K = camera_intrinsics(model, "scene", size[1], size[0])
    T_wc = camera_pose_world(model, data, "scene")
    obj = board_corner_points(BoardSpec())
    for img, T_wb in views:
        assert img.shape == (*size, 3) and img.dtype == np.uint8 and T_wb.shape == (4, 4)
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        found, corners = cv2.findChessboardCorners(gray, BoardSpec().inner_corners)
        assert found
        # Ground truth projects onto the detections (corner order may be reversed: the board is symmetric).
        T_cb = np.linalg.inv(T_wc) @ T_wb
        proj, _ = cv2.projectPoints(obj, cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3], K, None)
        dist = np.linalg.norm(proj.reshape(-1, 1, 2) - corners.reshape(1, -1, 2), axis=2).min(axis=1)
        assert dist.max() < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_default_episode_inserts_the_peg(robot):
    ep = simulate_episode(EpisodeSimSpec(robot=robot, operator=OPERATORS["op_a"], seed=0))
    assert ep.outcome.grasped
    assert ep.outcome.success, ep.outcome
