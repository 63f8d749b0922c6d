"""Safety projection: proposed joint targets (action.mapped) -> sent targets (action.sent).

Checks run in this order on every command; the rejection code names the most severe one that changed the
command, by precedence force > workspace > joint_limit > rate ("none" when the proposal passed unchanged):

- joint_limit: clamp into the model's joint ranges shrunk by a margin;
- workspace: the TCP of the clamped target (forward kinematics, base frame) must lie inside a box, otherwise
  the previous sent target is held (a joint-space command cannot be projected onto a Cartesian box exactly);
- rate: per-joint step limited to max_joint_velocity * control_dt;
- force: while the measured tool contact force exceeds the limit, the command is replaced by the measured
  joint position (stop pushing), still rate limited.

The projection delta is sent - proposed, per joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demogate.sim.kinematics import ForwardKinematics

REJECTION_CODES = ("none", "joint_limit", "workspace", "rate", "force")
_PRECEDENCE = ("force", "workspace", "joint_limit", "rate")


@dataclass(frozen=True)
class SafetyLimits:
    joint_margin_rad: float = 0.02
    workspace_min_m: tuple[float, float, float] = (0.20, -0.45, 0.02)  # TCP, base frame
    workspace_max_m: tuple[float, float, float] = (0.80, 0.45, 0.60)
    velocity_scale: float = 1.0  # fraction of the robot's max joint velocity allowed
    force_limit_n: float = 60.0


@dataclass
class SafetyResult:
    sent: np.ndarray
    projection_delta: np.ndarray
    rejection_code: str


class SafetyProjection:
    def __init__(self, fk: ForwardKinematics, limits: SafetyLimits | None = None, control_dt: float = 0.02):
        self.fk = fk
        self.limits = limits or SafetyLimits()
        self.control_dt = control_dt
        lim = fk.joint_limits
        self.q_lo = lim[:, 0] + self.limits.joint_margin_rad
        self.q_hi = lim[:, 1] - self.limits.joint_margin_rad
        self.max_step = fk.max_joint_velocity * self.limits.velocity_scale * control_dt
        self._ws_lo = np.asarray(self.limits.workspace_min_m, float)
        self._ws_hi = np.asarray(self.limits.workspace_max_m, float)
        self.last_sent: np.ndarray | None = None

    def reset(self, q: np.ndarray) -> None:
        self.last_sent = np.asarray(q, float).copy()

    def tcp_in_workspace(self, q: np.ndarray) -> bool:
        pos, _ = self.fk.tcp_pose(q)
        return bool(np.all(pos >= self._ws_lo) and np.all(pos <= self._ws_hi))

    def project(
        self,
        proposed: np.ndarray,
        contact_force_n: float = 0.0,
        measured_q: np.ndarray | None = None,
    ) -> SafetyResult:
        proposed = np.asarray(proposed, float)
        if self.last_sent is None:
            self.last_sent = proposed.copy() if measured_q is None else np.asarray(measured_q, float).copy()
        hit: set[str] = set()

        q = np.clip(proposed, self.q_lo, self.q_hi)
        if np.any(np.abs(q - proposed) > 1e-12):
            hit.add("joint_limit")
        if not self.tcp_in_workspace(q):
            hit.add("workspace")
            q = self.last_sent.copy()
        if contact_force_n > self.limits.force_limit_n and measured_q is not None:
            hit.add("force")
            q = np.clip(np.asarray(measured_q, float), self.q_lo, self.q_hi)
        step = q - self.last_sent
        limited = np.clip(step, -self.max_step, self.max_step)
        if np.any(np.abs(limited - step) > 1e-12):
            hit.add("rate")
            q = self.last_sent + limited

        code = next((c for c in _PRECEDENCE if c in hit), "none")
        self.last_sent = q.copy()
        return SafetyResult(sent=q, projection_delta=q - proposed, rejection_code=code)
