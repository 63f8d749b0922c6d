"""Joint limits of the robot models the simulator runs, for the unit and sign checks."""

from __future__ import annotations

from functools import cache

import numpy as np

from demogate.audit.checks import RobotLimits

ROBOT_NAMES = ("panda", "ur5e")


@cache
def robot_limits(name: str) -> RobotLimits:
    """Limits read from the same MuJoCo model the episodes run on (``ForwardKinematics.joint_limits``)."""
    from demogate.sim.kinematics import ForwardKinematics  # builds a MuJoCo cell: only when a robot is named

    fk = ForwardKinematics(name)
    limits = np.asarray(fk.joint_limits, float)
    return RobotLimits(name=name, joint_names=tuple(fk.joint_names), lower=limits[:, 0].copy(),
                       upper=limits[:, 1].copy(), max_velocity=np.asarray(fk.max_joint_velocity, float))
