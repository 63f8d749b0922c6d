"""Joint controller: consumes action.sent at the control rate and drives the MuJoCo actuators every physics step.

The position servos live in the model (scene.py); this module only shapes their setpoints. Each new sent
target is reached by linear interpolation over one control period, as a joint trajectory interpolator does,
so a 50 Hz command stream does not hit the servos with a staircase.
"""

from __future__ import annotations

import mujoco
import numpy as np

from demogate.sim.scene import PHYSICS_TIMESTEP_S, Cell

DEFAULT_CONTROL_HZ = 50.0


class JointController:
    def __init__(self, cell: Cell, control_hz: float = DEFAULT_CONTROL_HZ):
        self.cell = cell
        self.control_dt = 1.0 / control_hz
        self._steps_per_period = max(int(round(self.control_dt / cell.model.opt.timestep)), 1)
        q0 = np.array(cell.robot.home_qpos, float)
        self._prev = q0.copy()
        self._goal = q0.copy()
        self._gripper = 0.0
        self._k = self._steps_per_period

    def reset(self, q: np.ndarray, gripper: float = 0.0) -> None:
        self._prev = np.asarray(q, float).copy()
        self._goal = self._prev.copy()
        self._gripper = gripper
        self._k = self._steps_per_period

    def command(self, joint_target: np.ndarray, gripper_target: float) -> None:
        """Accept one sent command; the interpolation restarts from the current setpoint."""
        self._prev = self.setpoint()
        self._goal = np.asarray(joint_target, float).copy()
        self._gripper = float(gripper_target)
        self._k = 0

    def setpoint(self) -> np.ndarray:
        s = min(self._k / self._steps_per_period, 1.0)
        return self._prev + s * (self._goal - self._prev)

    def apply(self, data: mujoco.MjData) -> None:
        """Write actuator controls for the next physics step."""
        self._k = min(self._k + 1, self._steps_per_period)
        data.ctrl[self.cell.arm_actuators] = self.setpoint()
        data.ctrl[self.cell.gripper_actuators] = self.cell.gripper_ctrl(self._gripper)


def physics_steps(duration_s: float, timestep: float = PHYSICS_TIMESTEP_S) -> int:
    return int(round(duration_s / timestep))
