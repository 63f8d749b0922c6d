"""Joint limits, joint velocity limits and gripper opening of the robot models the simulator runs, for the
unit, sign and spike checks.

Reading them takes MuJoCo and the simulator's scene module (~0.2 s of imports, as long as the rest of an
audit), so they are kept in a small cache file keyed by the content of everything they are read from: the
scene module (robot table) and the arm's MJCF file. A cache entry whose sources changed, or that cannot be
read, is recomputed; a cache directory that cannot be written only costs the time.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
from functools import cache
from pathlib import Path

import numpy as np

from demogate.audit.checks import RobotLimits

ROBOT_NAMES = ("panda", "ur5e")
SCENE_MODULE = "demogate.sim.scene"
CACHE_VERSION = 1


def cache_file() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "demogate" / "audit-robot-limits.json"


def _digest(path: str | Path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _scene_digest() -> str | None:
    spec = importlib.util.find_spec(SCENE_MODULE)
    return _digest(spec.origin) if spec is not None and spec.origin else None


def read_model_limits(name: str) -> tuple[RobotLimits, str]:
    """Limits from the arm MJCF the simulator's cell is assembled from (``demogate.sim.scene``), and that file.

    The file is parsed (MjSpec), not compiled: compiling loads every mesh and took ~2 s, more than the
    whole audit; the ranges are the same (tests compare them with ``ForwardKinematics.joint_limits``).
    """
    import mujoco

    from demogate.sim.scene import get_robot, robosuite_assets

    robot = get_robot(name)
    mjcf = os.path.join(robosuite_assets(), robot.robot_xml)
    spec = mujoco.MjSpec.from_file(mjcf)
    ranges = {joint.name: np.asarray(joint.range, float) for joint in spec.joints}
    limits = np.stack([ranges[j] for j in robot.joint_names])
    if spec.compiler.degree:
        limits = np.deg2rad(limits)
    return RobotLimits(name=name, joint_names=robot.joint_names, lower=limits[:, 0].copy(),
                       upper=limits[:, 1].copy(), max_velocity=np.asarray(robot.max_joint_velocity, float),
                       gripper_max_width=float(robot.gripper_max_width_m)), mjcf


def _to_entry(limits: RobotLimits, mjcf: str, mjcf_digest: str) -> dict:
    return {"mjcf": mjcf, "mjcf_sha256": mjcf_digest, "joint_names": list(limits.joint_names),
            "lower": limits.lower.tolist(), "upper": limits.upper.tolist(),
            "max_velocity": limits.max_velocity.tolist(), "gripper_max_width": limits.gripper_max_width}


def _from_entry(name: str, entry: dict) -> RobotLimits:
    return RobotLimits(name=name, joint_names=tuple(entry["joint_names"]), lower=np.asarray(entry["lower"], float),
                       upper=np.asarray(entry["upper"], float),
                       max_velocity=np.asarray(entry["max_velocity"], float),
                       gripper_max_width=entry["gripper_max_width"])


def _load_cache(path: Path, scene: str | None) -> dict:
    try:
        content = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(content, dict) or content.get("version") != CACHE_VERSION or content.get("scene") != scene:
        return {}
    robots = content.get("robots")
    return robots if isinstance(robots, dict) else {}


def _store_cache(path: Path, scene: str, robots: dict) -> None:
    import tempfile  # only when the cache is (re)written

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as fh:
            json.dump({"version": CACHE_VERSION, "scene": scene, "robots": robots}, fh)
        os.replace(fh.name, path)
    except OSError:
        pass  # a read-only home: every run reads the model


@cache
def robot_limits(name: str) -> RobotLimits:
    """The model's limits, from the cache when its scene module and MJCF file are unchanged."""
    path, scene = cache_file(), _scene_digest()
    robots = _load_cache(path, scene) if scene else {}
    entry = robots.get(name)
    if isinstance(entry, dict):
        try:
            if _digest(entry["mjcf"]) == entry["mjcf_sha256"]:
                return _from_entry(name, entry)
        except (KeyError, TypeError, ValueError):
            pass
    limits, mjcf = read_model_limits(name)
    digest = _digest(mjcf)
    if scene and digest:
        _store_cache(path, scene, {**robots, name: _to_entry(limits, mjcf, digest)})
    return limits
