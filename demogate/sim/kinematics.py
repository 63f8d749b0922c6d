"""Forward kinematics of a cell's arm from the same MuJoCo model the episodes run on (no physics stepping).

Used for offline metrics (mm / deg) and shadow replay of sent joint targets: poses come out in the robot base
frame by default, the frame of action.mapped.
"""

from __future__ import annotations

import mujoco
import numpy as np

from demogate.sim.scene import PegSpec, SceneSpec, build_cell, get_robot, mat_to_quat, quat_to_mat


class ForwardKinematics:
    def __init__(self, robot_name: str, scene: SceneSpec | None = None, peg: PegSpec | None = None):
        self.robot = get_robot(robot_name)
        self.cell = build_cell(self.robot, scene or SceneSpec(), peg or PegSpec())
        self.model = self.cell.model
        self._data = mujoco.MjData(self.model)
        self._data.qpos[:] = self.cell.home_qpos()
        self._r_wb = quat_to_mat(self.robot.base_quat)
        self._p_wb = np.asarray(self.robot.base_pos, float)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    @property
    def joint_limits(self) -> np.ndarray:
        """(n, 2) [lower, upper] in rad, from the model's joint ranges."""
        return self.cell.joint_ranges()

    @property
    def max_joint_velocity(self) -> np.ndarray:
        return np.asarray(self.robot.max_joint_velocity, float)

    def tcp_pose(self, q, frame: str = "base") -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (T, n) or (n,) -> TCP position (T, 3) in m and quaternion (T, 4) wxyz."""
        q = np.asarray(q, float)
        single = q.ndim == 1
        q2 = np.atleast_2d(q)
        if q2.shape[1] != self.n_joints:
            raise ValueError(f"q has {q2.shape[1]} columns, {self.robot.name} has {self.n_joints} joints")
        pos = np.empty((len(q2), 3))
        quat = np.empty((len(q2), 4))
        d, site = self._data, self.cell.tcp_site
        for i, qi in enumerate(q2):
            d.qpos[self.cell.arm_qpos_adr] = qi
            mujoco.mj_kinematics(self.model, d)
            p, r = d.site_xpos[site], d.site_xmat[site].reshape(3, 3)
            if frame == "base":
                p, r = self._r_wb.T @ (p - self._p_wb), self._r_wb.T @ r
            elif frame != "world":
                raise ValueError(f"frame must be 'base' or 'world', not {frame!r}")
            pos[i] = p
            quat[i] = mat_to_quat(r)
        quat[quat[:, 0] < 0] *= -1
        return (pos[0], quat[0]) if single else (pos, quat)

    def within_limits(self, q, margin: float = 0.0) -> np.ndarray:
        lim = self.joint_limits
        q = np.asarray(q, float)
        return np.all((q >= lim[:, 0] + margin) & (q <= lim[:, 1] - margin), axis=-1)
