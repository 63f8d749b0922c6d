"""Joint controller: consumes action.sent at the control rate and drives the MuJoCo actuators every physics step.

The position servos live in the model (scene.py); this module only shapes their setpoints. Each new sent
target is reached by linear interpolation over one control period, as a joint trajectory interpolator does,
so a 50 Hz command stream does not hit the servos with a staircase.

Commands reach the controller through `submit`, which queues them and returns the acknowledgements the
controller gives. Normally a command is accepted in the step it is sent, `ack_latency_s` later on the
controller's side. During a stall window the controller process is not running: commands queue unacknowledged,
the servos keep the last accepted target, and when the process resumes it acknowledges the whole queue at
once (every one of those acks is past its deadline) and applies only the newest command, since the older
ones are superseded targets a real-time controller would not replay.
"""

from __future__ import annotations

import mujoco
import numpy as np

from demogate.sim.scene import PHYSICS_TIMESTEP_S, Cell

DEFAULT_CONTROL_HZ = 50.0
# What the recorder has assumed for controller acknowledgements so far: one controller cycle of processing.
DEFAULT_ACK_LATENCY_S = 0.001


class JointController:
    def __init__(
        self,
        cell: Cell,
        control_hz: float = DEFAULT_CONTROL_HZ,
        ack_latency_s: float = DEFAULT_ACK_LATENCY_S,
        stall: tuple[float, float] | None = None,
    ):
        self.cell = cell
        self.control_dt = 1.0 / control_hz
        self.ack_latency_s = float(ack_latency_s)
        self.stall = None if stall is None else (float(stall[0]), float(stall[1]))
        self._queue: list[tuple[int, np.ndarray, float]] = []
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
        self._queue.clear()

    def command(self, joint_target: np.ndarray, gripper_target: float) -> None:
        """Accept one sent command; the interpolation restarts from the current setpoint."""
        self._prev = self.setpoint()
        self._goal = np.asarray(joint_target, float).copy()
        self._gripper = float(gripper_target)
        self._k = 0

    def deadline(self, t_sent: float) -> float:
        """A command must be accepted within one control period, before its successor is due."""
        return float(t_sent) + self.control_dt

    def stalled(self, t: float) -> bool:
        if self.stall is None:
            return False
        t0, duration = self.stall
        return t0 <= t < t0 + duration

    def submit(self, seq: int, t: float, joint_target: np.ndarray, gripper_target: float) -> list[tuple[int, float]]:
        """Hand one sent command to the controller at true time t; returns the (seq, t_ack) it accepted."""
        self._queue.append((int(seq), np.asarray(joint_target, float).copy(), float(gripper_target)))
        return self.service(t)

    def service(self, t: float) -> list[tuple[int, float]]:
        """Run the controller's receive loop at time t (every physics step); returns new (seq, t_ack)."""
        if not self._queue or self.stalled(t):
            return []
        _, q, g = self._queue[-1]
        self.command(q, g)
        acks = [(seq, float(t) + self.ack_latency_s) for seq, _, _ in self._queue]
        self._queue.clear()
        return acks

    @property
    def queued(self) -> int:
        return len(self._queue)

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
