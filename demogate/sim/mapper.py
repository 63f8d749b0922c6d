"""Teleop mapper: device samples -> action.mapped (Cartesian TCP target in the base frame + IK joint target).

The processing chain, in order, each step a pure function so gate A can push golden samples through it:

1. `device_to_base`: device frame -> robot base frame (a fixed rotation `R_BASE_DEVICE`, where device +x is
   robot -y, device +y is robot +x, device +z is robot +z), unit conversion (mm -> m, deg -> rad) and the
   motion scale of the current mode (translation only; rotation is never scaled).
2. Clutch / mode anchoring: the device is a position device, so the target moves by the device displacement
   since the last anchor. The anchor is re-taken whenever the clutch engages, the mode changes, or tracking
   recovers, so none of those events can make the target jump.
3. A first-order low-pass filter on position and orientation (at device rate), against hand tremor.
4. Differential IK with mink (FrameTask on the `tcp` site + PostureTask, daqp, a few iterations), seeded
   with the previous IK solution so the joint target is continuous.

Device axes layout (6 values, device frame): [x, y, z] position in mm, [rx, ry, rz] orientation as a
rotation vector in degrees, both relative to the device's own origin.

Rotation encodings: quaternions are wxyz. The 6D rotation encoding (Zhou et al. 2019) is the first two
columns of the rotation matrix, flattened column by column: [R00, R10, R20, R01, R11, R21].
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from demogate.sim.scene import Cell, base_to_world, quat_to_mat

MAPPER_VERSION = "demogate.mapper/1.0.0"

# Columns are the device axes expressed in the robot base frame.
R_BASE_DEVICE = np.array(
    [
        [0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)

MODE_SCALES = {"coarse": 4.0, "fine": 1.0}  # robot metres per device metre, by mode


# --------------------------------------------------------------------------------------------------
# Pure processors
# --------------------------------------------------------------------------------------------------


def mm_to_m(x):
    return np.asarray(x, float) * 1e-3


def m_to_mm(x):
    return np.asarray(x, float) * 1e3


def deg_to_rad(x):
    return np.deg2rad(np.asarray(x, float))


def rad_to_deg(x):
    return np.rad2deg(np.asarray(x, float))


def device_to_base(axes, scale: float = 1.0, r_base_device: np.ndarray = R_BASE_DEVICE) -> np.ndarray:
    """Device-frame displacement [mm x3, deg x3] -> base-frame displacement [m x3, rad x3].

    Translation is scaled by `scale`; the rotation vector is only re-expressed in the base frame
    (conjugating a rotation by R_BASE_DEVICE rotates its axis). Accepts (6,) or (T, 6).
    """
    a = np.asarray(axes, float)
    out = np.empty_like(a)
    out[..., :3] = mm_to_m(a[..., :3] @ r_base_device.T) * scale
    out[..., 3:] = deg_to_rad(a[..., 3:] @ r_base_device.T)
    return out


def base_to_device(delta, scale: float = 1.0, r_base_device: np.ndarray = R_BASE_DEVICE) -> np.ndarray:
    """Inverse of `device_to_base` (used by the simulated operator's hand and by round-trip checks)."""
    d = np.asarray(delta, float)
    out = np.empty_like(d)
    out[..., :3] = m_to_mm(d[..., :3] @ r_base_device) / scale
    out[..., 3:] = rad_to_deg(d[..., 3:] @ r_base_device)
    return out


def quat_normalize(q) -> np.ndarray:
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    # Canonical hemisphere (w >= 0) so identical rotations compare equal.
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """wxyz quaternion(s) (..., 4) -> rotation matrices (..., 3, 3)."""
    q = quat_normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(r) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> wxyz quaternions (..., 4), w >= 0."""
    r = np.asarray(r, float)
    flat = r.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        mujoco.mju_mat2Quat(out[i], m.reshape(9))
    return quat_normalize(out.reshape(r.shape[:-2] + (4,)))


def quat_to_rot6d(q) -> np.ndarray:
    """wxyz quaternion(s) -> 6D encoding [R00, R10, R20, R01, R11, R21]."""
    r = quat_to_matrix(q)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def rot6d_to_matrix(r6) -> np.ndarray:
    """6D encoding -> rotation matrix by Gram-Schmidt (tolerates non-orthonormal network outputs)."""
    r6 = np.asarray(r6, float)
    a, b = r6[..., 0:3], r6[..., 3:6]
    c0 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - np.sum(c0 * b, axis=-1, keepdims=True) * c0
    c1 = b / np.linalg.norm(b, axis=-1, keepdims=True)
    c2 = np.cross(c0, c1)
    return np.stack([c0, c1, c2], axis=-1)


def rot6d_to_quat(r6) -> np.ndarray:
    return matrix_to_quat(rot6d_to_matrix(r6))


def rotvec_to_matrix(w) -> np.ndarray:
    w = np.asarray(w, float)
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def matrix_to_rotvec(r) -> np.ndarray:
    q = matrix_to_quat(r)
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """Smoothing factor of a discrete first-order low-pass (RC) filter."""
    if cutoff_hz <= 0:
        return 1.0
    rc = 1.0 / (2 * np.pi * cutoff_hz)
    return dt / (rc + dt)


# --------------------------------------------------------------------------------------------------
# Stateful mapper
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapperSpec:
    filter_cutoff_hz: float = 6.0
    min_tracking_confidence: float = 0.5
    gripper_rate_per_s: float = 4.0  # full open->close stroke in 0.25 s
    ik_iterations: int = 4
    ik_position_tol_m: float = 2e-4
    ik_orientation_tol_rad: float = 2e-3
    ik_damping: float = 1e-3
    posture_cost: float = 1e-2
    orientation_cost: float = 0.5
    mode_scales: tuple[tuple[str, float], ...] = tuple(MODE_SCALES.items())

    def scale(self, mode: str) -> float:
        scales = dict(self.mode_scales)
        if mode not in scales:
            raise ValueError(f"unknown teleop mode {mode!r}; known: {sorted(scales)}")
        return scales[mode]


@dataclass
class MappedCommand:
    tcp_pos: np.ndarray  # (3,) base frame, m
    tcp_quat: np.ndarray  # (4,) wxyz, base frame
    joint_target: np.ndarray  # (n,) rad
    gripper_target: float  # [0 open, 1 closed]


@dataclass
class _Anchor:
    device_pos_mm: np.ndarray
    device_rot: np.ndarray
    target_pos: np.ndarray
    target_rot: np.ndarray


class Mapper:
    """Device samples in, action.mapped out. Holds the anchor, filter and IK state of one episode."""

    def __init__(self, cell: Cell, spec: MapperSpec | None = None, device_dt: float = 0.01):
        self.cell = cell
        self.spec = spec or MapperSpec()
        self.device_dt = device_dt
        self.robot = cell.robot
        m = cell.model
        self._r_world_base = quat_to_mat(self.robot.base_quat)
        self._config = mink.Configuration(m)
        self._frame_task = mink.FrameTask(
            "tcp", "site", position_cost=1.0, orientation_cost=self.spec.orientation_cost, lm_damping=1e-3
        )
        self._posture = mink.PostureTask(m, cost=self.spec.posture_cost)
        arm_dofs = set(int(a) for a in cell.arm_dof_adr)
        frozen = [i for i in range(m.nv) if i not in arm_dofs]
        self._freeze = [mink.DofFreezingTask(m, dof_indices=frozen)] if frozen else []
        self._limits = [mink.ConfigurationLimit(m)]
        self.reset(cell.home_qpos())

    # -- state -------------------------------------------------------------------------------------

    def reset(self, qpos_full: np.ndarray) -> None:
        """Start from the measured configuration: the target is the current TCP pose, nothing moves."""
        self._config.update(np.asarray(qpos_full, float).copy())
        self._posture.set_target(np.asarray(qpos_full, float).copy())
        pos_w = self._config.data.site_xpos[self.cell.tcp_site].copy()
        rot_w = self._config.data.site_xmat[self.cell.tcp_site].reshape(3, 3).copy()
        self.raw_pos = self._r_world_base.T @ (pos_w - np.asarray(self.robot.base_pos))
        self.raw_rot = self._r_world_base.T @ rot_w
        self.filt_pos = self.raw_pos.copy()
        self.filt_rot = self.raw_rot.copy()
        self.gripper = 0.0
        self._grip_cmd = 0.0
        self._anchor: _Anchor | None = None
        self._mode: str | None = None
        self._alpha = lowpass_alpha(self.spec.filter_cutoff_hz, self.device_dt)

    def start_from(self, tcp_pos_base, tcp_rot_base, gripper: float = 0.0) -> None:
        """Restart filter, anchor and gripper ramp at a recorded target, leaving the IK state alone.

        For replaying recorded device samples through this mapper (gate A): the replay needs the
        state a recording implies, not a simulated robot configuration.
        """
        self.raw_pos = np.asarray(tcp_pos_base, float).copy()
        self.raw_rot = np.asarray(tcp_rot_base, float).copy()
        self.filt_pos = self.raw_pos.copy()
        self.filt_rot = self.raw_rot.copy()
        self.gripper = float(gripper)
        self._grip_cmd = float(gripper)
        self._anchor = None
        self._mode = None
        self._alpha = lowpass_alpha(self.spec.filter_cutoff_hz, self.device_dt)

    def ingest(self, axes, buttons: int, clutch: bool, mode: str, tracking_confidence: float) -> None:
        """Consume one device sample (called at device rate)."""
        axes = np.asarray(axes, float)
        dev_pos = axes[:3]
        dev_rot = rotvec_to_matrix(deg_to_rad(axes[3:]))
        tracking = tracking_confidence >= self.spec.min_tracking_confidence
        engaged = bool(clutch) and tracking
        if engaged:
            if self._anchor is None or mode != self._mode:
                self._anchor = _Anchor(dev_pos.copy(), dev_rot.copy(), self.raw_pos.copy(), self.raw_rot.copy())
                self._mode = mode
            a = self._anchor
            d_rot_dev = dev_rot @ a.device_rot.T
            delta_dev = np.concatenate([dev_pos - a.device_pos_mm, rad_to_deg(matrix_to_rotvec(d_rot_dev))])
            delta = device_to_base(delta_dev, self.spec.scale(mode))
            self.raw_pos = a.target_pos + delta[:3]
            self.raw_rot = rotvec_to_matrix(delta[3:]) @ a.target_rot
        else:
            self._anchor = None  # the next engaged sample re-anchors
        # The grip button keeps working with the clutch open (operators close while holding still).
        self._grip_cmd = 1.0 if (int(buttons) & 1) else 0.0
        step = self.spec.gripper_rate_per_s * self.device_dt
        self.gripper += float(np.clip(self._grip_cmd - self.gripper, -step, step))
        a = self._alpha
        self.filt_pos = self.filt_pos + a * (self.raw_pos - self.filt_pos)
        d_rot = matrix_to_rotvec(self.raw_rot @ self.filt_rot.T)
        self.filt_rot = rotvec_to_matrix(a * d_rot) @ self.filt_rot

    def map(self, control_dt: float) -> MappedCommand:
        """Solve IK for the current filtered target (called at control rate)."""
        pos_w = self._r_world_base @ self.filt_pos + np.asarray(self.robot.base_pos)
        rot_w = self._r_world_base @ self.filt_rot
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot_w), pos_w)
        self._frame_task.set_target(target)
        tasks = [self._frame_task, self._posture]
        for _ in range(self.spec.ik_iterations):
            vel = mink.solve_ik(
                self._config, tasks, control_dt, solver="daqp", damping=self.spec.ik_damping,
                limits=self._limits, constraints=self._freeze,
            )
            self._config.integrate_inplace(vel, control_dt)
            err = self._frame_task.compute_error(self._config)
            if (
                np.linalg.norm(err[:3]) < self.spec.ik_position_tol_m
                and np.linalg.norm(err[3:]) < self.spec.ik_orientation_tol_rad
            ):
                break
        q = self._config.q[self.cell.arm_qpos_adr].copy()
        return MappedCommand(
            tcp_pos=self.filt_pos.copy(),
            tcp_quat=matrix_to_quat(self.filt_rot),
            joint_target=q,
            gripper_target=float(np.clip(self.gripper, 0.0, 1.0)),
        )

    def target_world(self) -> tuple[np.ndarray, np.ndarray]:
        return base_to_world(self.robot, self.filt_pos), self._r_world_base @ self.filt_rot
