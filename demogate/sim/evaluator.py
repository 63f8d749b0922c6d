"""Physical task success from simulator state, independent of what the operator intended or believes.

Peg depth is measured from the fixture's top face down to the peg's bottom face centre; lateral error is the
horizontal distance of that point from the hole axis; tilt is the angle between the peg axis and the hole
axis (world z). A peg still pinched by the fingers does not count as inserted.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from demogate.sim.scene import Cell, hole_center_world

FAILURES = ("grasp_miss", "insertion_jam", "timeout")


@dataclass(frozen=True)
class InsertionTolerances:
    min_depth_m: float = 0.015
    max_lateral_m: float = 0.005
    max_tilt_deg: float = 10.0


@dataclass
class InsertionState:
    peg_depth_m: float
    lateral_error_m: float
    tilt_deg: float
    in_gripper: bool
    success: bool


def peg_pose(cell: Cell, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    a = cell.peg_qpos_adr
    return data.qpos[a : a + 3].copy(), data.qpos[a + 3 : a + 7].copy()


def peg_bottom_world(cell: Cell, data: mujoco.MjData) -> np.ndarray:
    return data.site("peg_bottom").xpos.copy()


def finger_contacts(cell: Cell, data: mujoco.MjData) -> int:
    """Number of distinct finger geoms touching the peg."""
    fingers = set(int(g) for g in cell.finger_geoms)
    touching = set()
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 == cell.peg_geom and g2 in fingers:
            touching.add(g2)
        elif g2 == cell.peg_geom and g1 in fingers:
            touching.add(g1)
    return len(touching)


def peg_pinched(cell: Cell, data: mujoco.MjData) -> bool:
    """True when geoms of both fingers touch the peg."""
    m = cell.model
    sides = set()
    for i in range(data.ncon):
        c = data.contact[i]
        other = c.geom2 if c.geom1 == cell.peg_geom else c.geom1 if c.geom2 == cell.peg_geom else -1
        if other >= 0 and other in cell.finger_geoms:
            name = m.geom(other).name
            sides.add("a" if ("finger1" in name or "left" in name) else "b")
    return len(sides) == 2


def evaluate_insertion(cell: Cell, data: mujoco.MjData, tol: InsertionTolerances | None = None) -> InsertionState:
    tol = tol or InsertionTolerances()
    hole = hole_center_world(cell.robot, cell.scene)
    bottom = peg_bottom_world(cell, data)
    depth = float(hole[2] - bottom[2])
    lateral = float(np.linalg.norm(bottom[:2] - hole[:2]))
    axis = data.xmat[cell.peg_body].reshape(3, 3)[:, 2]
    tilt = float(np.degrees(np.arccos(np.clip(abs(axis[2]), -1.0, 1.0))))
    in_gripper = peg_pinched(cell, data)
    success = (
        depth >= tol.min_depth_m and lateral <= tol.max_lateral_m and tilt <= tol.max_tilt_deg and not in_gripper
    )
    return InsertionState(depth, lateral, tilt, in_gripper, bool(success))


def tool_contact_force(cell: Cell, data: mujoco.MjData) -> float:
    """Norm of the contact force the environment (table, fixture) exerts on the tool.

    Robot-environment contacts always count; peg-environment contacts count only while the peg is pinched,
    since only then do they load the wrist. This stands in for a bias-compensated wrist F/T reading.
    """
    robot = set(int(g) for g in cell.robot_geoms)
    env = set(int(g) for g in cell.env_geoms)
    pinched = None
    total = np.zeros(3)
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        pair = {g1, g2}
        counts = bool(pair & robot) and bool(pair & env)
        if not counts and cell.peg_geom in pair and bool(pair & env):
            if pinched is None:
                pinched = peg_pinched(cell, data)
            counts = pinched
        if not counts:
            continue
        mujoco.mj_contactForce(cell.model, data, i, f6)
        total += c.frame.reshape(3, 3).T @ f6[:3]
    return float(np.linalg.norm(total))


# Contact categories in the order pair names list them: "finger-peg", "peg-fixture", "arm-table", ...
CONTACT_CATEGORIES = ("finger", "arm", "peg", "fixture", "table")


def geom_contact_categories(cell: Cell) -> list[str | None]:
    """Per model geom, the task card's name for what it is: finger (pads and fingers), arm (every other robot
    or gripper geom, the hand included), peg, fixture, table; None for geoms that never collide."""
    m = cell.model
    fingers = set(int(g) for g in cell.finger_geoms)
    robot = set(int(g) for g in cell.robot_geoms)
    env = set(int(g) for g in cell.env_geoms)
    categories: list[str | None] = []
    for g in range(m.ngeom):
        if g in fingers:
            categories.append("finger")
        elif g in robot:
            categories.append("arm")
        elif g == cell.peg_geom:
            categories.append("peg")
        elif g in env:
            categories.append("table" if m.geom(g).name == "table" else "fixture")
        else:
            categories.append(None)
    return categories


def canonical_contact_pair(name: str) -> str:
    """`"peg-finger"` -> `"finger-peg"`: both sides named by CONTACT_CATEGORIES, in that order."""
    parts = name.strip().split("-")
    if len(parts) != 2 or any(p not in CONTACT_CATEGORIES for p in parts):
        raise ValueError(f"contact pair {name!r} is not '<a>-<b>' with a, b in {CONTACT_CATEGORIES}")
    a, b = sorted(parts, key=CONTACT_CATEGORIES.index)
    return f"{a}-{b}"


def contact_pairs(cell: Cell, data: mujoco.MjData, categories: list[str | None] | None = None) -> set[str]:
    """Canonical pair names of the contacts MuJoCo holds now (penetrating or touching, dist <= 0)."""
    categories = categories if categories is not None else geom_contact_categories(cell)
    pairs = set()
    for i in range(data.ncon):
        c = data.contact[i]
        if c.dist > 0:
            continue  # inside the margin only: not touching yet
        a, b = categories[int(c.geom1)], categories[int(c.geom2)]
        if a is None or b is None:
            continue
        a, b = sorted((a, b), key=CONTACT_CATEGORIES.index)
        pairs.add(f"{a}-{b}")
    return pairs


def disallowed_contacts(seen: set[str] | list[str], allowed: list[str] | tuple[str, ...]) -> list[str]:
    """The pairs in `seen` that the task card's `allowed_contact` list does not name, sorted."""
    ok = {canonical_contact_pair(p) for p in allowed}
    return sorted({canonical_contact_pair(p) for p in seen} - ok)
