"""Joint limits, joint velocity limits and gripper opening of the robot models the simulator runs, for the
unit, sign and spike checks."""

from __future__ import annotations

import os
from functools import cache

import numpy as np

from demogate.audit.checks import RobotLimits

ROBOT_NAMES = ("panda", "ur5e")


@cache
def robot_limits(name: str) -> RobotLimits:
    """Limits from the arm MJCF the simulator's cell is assembled from (``demogate.sim.scene``).

    The file is parsed (MjSpec), not compiled: compiling loads every mesh and took ~2 s, more than the
    whole audit; the ranges are the same (tests compare them with ``ForwardKinematics.joint_limits``).
    """
    import mujoco

    from demogate.sim.scene import get_robot, robosuite_assets

    robot = get_robot(name)
    spec = mujoco.MjSpec.from_file(os.path.join(robosuite_assets(), robot.robot_xml))
    ranges = {joint.name: np.asarray(joint.range, float) for joint in spec.joints}
    limits = np.stack([ranges[j] for j in robot.joint_names])
    if spec.compiler.degree:
        limits = np.deg2rad(limits)
    return RobotLimits(name=name, joint_names=robot.joint_names, lower=limits[:, 0].copy(),
                       upper=limits[:, 1].copy(), max_velocity=np.asarray(robot.max_joint_velocity, float),
                       gripper_max_width=float(robot.gripper_max_width_m))
