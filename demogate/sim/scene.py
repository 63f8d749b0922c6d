"""MuJoCo model of the simulated peg-insertion cell, assembled with MjSpec.

Robot and gripper meshes come from robosuite's bundled MJCF assets, read as files only (robosuite's Python
code is never imported: it pins dependencies that clash with lerobot). robosuite's torque actuators are
replaced by joint position servos with gravity compensation, which is what a teleoperation cell's joint
controller presents to the mapper.

The UR5e carries the Robotiq 2F-85 from robosuite. Its XML declares the mesh `robotiq_arg2f_base_link`
twice, so MuJoCo refuses to parse it (attaching with a prefix cannot help: the error is raised while
parsing, before any attach). The XML is therefore parsed in memory with the duplicate declaration removed
(the second one points at a file that robosuite does not ship; both geoms use the first). robosuite couples
the 2F-85 linkage with soft tendons only, which lets the fingers flop; joint equality constraints replace
them so that the pads stay parallel, as the real four-bar linkage keeps them.

Frames: world z is up and the table top is z = 0. Operator intent, mapped TCP poses and workspace limits
are expressed in the robot *base* frame (`RobotSpec.base_pos/base_quat` in world). Quaternions are wxyz.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np

TABLE_TOP_Z = 0.0
PHYSICS_TIMESTEP_S = 0.002

# Collision bitmasks. Robot geoms only touch the environment (table, fixture, peg), never each other:
# the scripted tasks keep the arm far from self-collision and skipping those pairs keeps stepping cheap.
_ENV_CONTYPE, _ENV_CONAFF = 1, 1 | 2
_ROBOT_CONTYPE, _ROBOT_CONAFF = 2, 1

ROBOT_PREFIX = "robot/"
GROUP_ENV = 2  # geom group of table, fixture, peg (robot collision meshes are 0, visual meshes 1)
# The gripper is attached inside the robot spec, so its full names carry both prefixes.
GRIPPER_PREFIX = ROBOT_PREFIX + "gripper/"


def robosuite_assets() -> str:
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(
            "robosuite assets not found: install them with `pip install --no-deps robosuite==1.5.2` "
            "(only its MJCF/mesh files are used)"
        )
    return os.path.join(spec.submodule_search_locations[0], "models", "assets")


# --------------------------------------------------------------------------------------------------
# Specs
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotSpec:
    name: str
    robot_xml: str  # relative to robosuite assets
    gripper_kind: str  # "panda" | "robotiq85"
    gripper_xml: str
    joint_names: tuple[str, ...]  # native (unprefixed) arm joint names, base to tip
    home_qpos: tuple[float, ...]
    kp: tuple[float, ...]
    torque_limit: tuple[float, ...]
    max_joint_velocity: tuple[float, ...]  # rad/s, used by the safety rate limit
    base_pos: tuple[float, float, float] = (-0.45, 0.0, TABLE_TOP_Z)
    base_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    hand_body: str = "right_hand"
    gripper_root: str = "right_gripper"
    # TCP along the gripper root z axis: the centre of the finger pads (at a 20 mm grasp for the 2F-85,
    # whose pads rise as they close).
    tcp_offset_m: float = 0.0934
    closing_axis: int = 0  # gripper-root axis (0 = x, 1 = y) along which the fingers close
    # Wrist camera: (distance off the closing plane, height along the gripper axis), gripper root frame.
    wrist_camera_offset_m: tuple[float, float] = (0.07, 0.06)
    gripper_max_width_m: float = 0.08
    armature: float = 0.1

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def model_joint_names(self) -> tuple[str, ...]:
        return tuple(ROBOT_PREFIX + j for j in self.joint_names)


ROBOTS: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        name="panda",
        robot_xml="robots/panda/robot.xml",
        gripper_kind="panda",
        gripper_xml="grippers/panda_gripper.xml",
        joint_names=tuple(f"joint{i}" for i in range(1, 8)),
        home_qpos=(0.0, -0.25, 0.0, -2.35, 0.0, 2.1, 0.785),
        kp=(900.0, 900.0, 700.0, 700.0, 300.0, 200.0, 120.0),
        torque_limit=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
        max_joint_velocity=(2.0, 2.0, 2.0, 2.0, 2.5, 2.5, 2.5),
        hand_body="right_hand",
        gripper_root="right_gripper",
        tcp_offset_m=0.0934,
        closing_axis=0,
        gripper_max_width_m=0.08,
    ),
    "ur5e": RobotSpec(
        name="ur5e",
        robot_xml="robots/ur5e/robot.xml",
        gripper_kind="robotiq85",
        gripper_xml="grippers/robotiq_gripper_85.xml",
        joint_names=(
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        ),
        home_qpos=(0.0, -1.9, 2.0, -1.67, -1.5708, 0.0),
        kp=(1500.0, 1500.0, 1200.0, 300.0, 300.0, 200.0),
        torque_limit=(150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
        max_joint_velocity=(2.0, 2.0, 2.5, 2.5, 2.5, 2.5),
        hand_body="right_hand",
        gripper_root="robotiq_85_adapter_link",
        tcp_offset_m=0.1435,
        closing_axis=1,
        wrist_camera_offset_m=(0.07, 0.07),
        gripper_max_width_m=0.085,
    ),
}


@dataclass(frozen=True)
class PegSpec:
    instance_id: str = "square20"
    shape: str = "box"  # "box" (square section) | "cylinder"
    size_m: float = 0.020  # side length or diameter
    height_m: float = 0.060
    mass_kg: float = 0.05
    rgba: tuple[float, float, float, float] = (0.85, 0.25, 0.15, 1.0)
    friction: float = 1.0

    @property
    def half_width_m(self) -> float:
        return self.size_m / 2.0


PEGS: dict[str, PegSpec] = {
    "square20": PegSpec(),
    "round18": PegSpec(
        instance_id="round18", shape="cylinder", size_m=0.018, height_m=0.060, mass_kg=0.04,
        rgba=(0.15, 0.45, 0.85, 1.0),
    ),
}


@dataclass(frozen=True)
class SceneSpec:
    scene_id: str = "cell_a"
    light_level: float = 1.0  # scales the key light and ambient term
    scene_camera_eye: tuple[float, float, float] = (0.50, -0.50, 0.42)  # world
    scene_camera_target: tuple[float, float, float] = (0.05, 0.0, 0.05)
    scene_camera_fovy_deg: float = 50.0
    # The scene camera as actually mounted: world position + MuJoCo wxyz quaternion (looks along -z). None:
    # the designed eye/target look-at. Calibration epochs set it, because a remounted or drifting camera is
    # not where the drawing says (capture_sim's mount model; demogate.sim.board.mujoco_camera_mount).
    scene_camera_mount: tuple[float, float, float, float, float, float, float] | None = None
    # The wrist camera as actually mounted on the gripper root (position + MuJoCo wxyz quaternion in that
    # body's frame). None: the designed bracket (`wrist_camera_design`). A remounted bracket sits off its
    # drawing too (capture_sim's wrist mount model).
    wrist_camera_mount: tuple[float, float, float, float, float, float, float] | None = None
    # Hole fixture and peg bins, in the robot base frame (x forward, y left), metres.
    hole_xy_base: tuple[float, float] = (0.50, 0.15)
    hole_side_m: float = 0.025  # square opening; a 20 mm peg has 2.5 mm clearance per side
    hole_depth_m: float = 0.025
    wall_thickness_m: float = 0.02
    peg_xy_base: tuple[float, float] = (0.50, -0.15)
    bin_pitch_m: float = 0.04  # distance between initial-state bin centres
    bin_half_extent_m: float = 0.012  # uniform jitter inside a bin
    peg_yaw_jitter_deg: float = 8.0
    table_rgba: tuple[float, float, float, float] = (0.55, 0.45, 0.35, 1.0)


SCENES: dict[str, SceneSpec] = {
    "cell_a": SceneSpec(),
    "cell_b": SceneSpec(
        scene_id="cell_b", light_level=0.55, scene_camera_eye=(0.55, 0.50, 0.40),
        table_rgba=(0.45, 0.47, 0.50, 1.0),
    ),
    "cell_c": SceneSpec(
        scene_id="cell_c", light_level=1.35, scene_camera_eye=(0.65, 0.0, 0.60),
        scene_camera_target=(0.05, 0.0, 0.0), scene_camera_fovy_deg=45.0,
    ),
}

# Initial-state bins: offsets of the bin centre from `peg_xy_base`, in units of `bin_pitch_m`.
INITIAL_STATE_BINS: tuple[tuple[int, int], ...] = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(r, float).reshape(9))
    return q


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def look_at_quat(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Orientation of a MuJoCo camera (looks along its -z, image up is +y) at `eye` facing `target`."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:  # looking along `up`: any perpendicular right vector will do
        right = np.cross(fwd, [1.0, 0.0, 0.0] if abs(fwd[0]) < 0.9 else [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    return mat_to_quat(np.column_stack([right, cam_up, -fwd]))


def wrist_camera_design(robot: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """The wrist camera's designed bracket: (position, MuJoCo wxyz quaternion) in the gripper root frame.

    Beside the hand, off the closing axis, looking down the fingers at the grasp zone."""
    side = np.zeros(3)
    side[1 - robot.closing_axis] = 1.0
    cam_pos = robot.wrist_camera_offset_m[0] * side + np.array([0.0, 0.0, robot.wrist_camera_offset_m[1]])
    cam_target = np.array([0.0, 0.0, robot.tcp_offset_m + 0.05])
    return cam_pos, look_at_quat(cam_pos, cam_target, up=side)


def tcp_in_gripper_root(robot: RobotSpec) -> np.ndarray:
    """T_gripperroot_tcp (4x4): the tcp site sits on the gripper root's z axis, axes aligned."""
    T = np.eye(4)
    T[2, 3] = robot.tcp_offset_m
    return T


def base_to_world(robot: RobotSpec, p_base: np.ndarray) -> np.ndarray:
    return quat_to_mat(robot.base_quat) @ np.asarray(p_base, float) + np.asarray(robot.base_pos)


def world_to_base(robot: RobotSpec, p_world: np.ndarray) -> np.ndarray:
    return quat_to_mat(robot.base_quat).T @ (np.asarray(p_world, float) - np.asarray(robot.base_pos))


def hole_center_world(robot: RobotSpec, scene: SceneSpec) -> np.ndarray:
    """Centre of the hole opening at the fixture's top face, world frame."""
    p = base_to_world(robot, [scene.hole_xy_base[0], scene.hole_xy_base[1], 0.0])
    p[2] = TABLE_TOP_Z + scene.hole_depth_m
    return p


def initial_state_bin_center(scene: SceneSpec, initial_state_bin: int) -> np.ndarray:
    i, j = INITIAL_STATE_BINS[initial_state_bin % len(INITIAL_STATE_BINS)]
    return np.array(scene.peg_xy_base) + scene.bin_pitch_m * np.array([i, j], float)


def peg_initial_pose(
    robot: RobotSpec, scene: SceneSpec, peg: PegSpec, initial_state_bin: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Upright peg pose (world pos, world quat) jittered by `seed` inside its initial-state bin."""
    rng = np.random.default_rng([seed, initial_state_bin, 7])
    xy = initial_state_bin_center(scene, initial_state_bin) + rng.uniform(
        -scene.bin_half_extent_m, scene.bin_half_extent_m, size=2
    )
    yaw = np.deg2rad(rng.uniform(-scene.peg_yaw_jitter_deg, scene.peg_yaw_jitter_deg))
    pos = base_to_world(robot, [xy[0], xy[1], 0.0])
    pos[2] = TABLE_TOP_Z + peg.height_m / 2 + 1e-4
    return pos, quat_mul(robot.base_quat, yaw_quat(yaw))


# --------------------------------------------------------------------------------------------------
# Model assembly
# --------------------------------------------------------------------------------------------------


def _load_robotiq85(path: str) -> mujoco.MjSpec:
    root = ET.parse(path).getroot()
    asset = root.find("asset")
    seen: set[str] = set()
    for mesh in list(asset.findall("mesh")):
        if mesh.get("name") in seen:
            asset.remove(mesh)
        seen.add(mesh.get("name"))
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.meshdir = os.path.dirname(path)
    for t in list(spec.tendons):
        spec.delete(t)
    return spec


def _prepare_gripper(robot: RobotSpec) -> mujoco.MjSpec:
    path = os.path.join(robosuite_assets(), robot.gripper_xml)
    g = _load_robotiq85(path) if robot.gripper_kind == "robotiq85" else mujoco.MjSpec.from_file(path)
    # robosuite's gripper files state joint ranges in radians without a <compiler angle="radian"/>; robosuite
    # merges them under the robot's compiler. Left at MuJoCo's degree default the 2F-85 would close 0.8 deg.
    g.compiler.degree = False
    for a in list(g.actuators):
        g.delete(a)
    for s in list(g.sensors):
        g.delete(s)
    return g


def _prepare_robot(robot: RobotSpec) -> mujoco.MjSpec:
    r = mujoco.MjSpec.from_file(os.path.join(robosuite_assets(), robot.robot_xml))
    for a in list(r.actuators):
        r.delete(a)
    for c in list(r.cameras):
        r.delete(c)
    return r


def _set_collision(spec: mujoco.MjSpec, body_prefixes: tuple[str, ...], contype: int, conaff: int) -> None:
    for g in spec.geoms:
        body = g.parent
        if body.name.startswith(body_prefixes) and (g.contype or g.conaffinity):
            g.contype, g.conaffinity = contype, conaff


def build_spec(robot: RobotSpec, scene: SceneSpec, peg: PegSpec) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = f"demogate_{robot.name}_{scene.scene_id}_{peg.instance_id}"
    spec.option.timestep = PHYSICS_TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Elliptic cones with a high impratio keep a pinch grasp from creeping under gravity.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    # Small default offscreen buffer; renderers that need more raise it (episode.py, board.py).
    spec.visual.global_.offwidth = 256
    spec.visual.global_.offheight = 256
    spec.visual.headlight.ambient = [0.25 * scene.light_level] * 3
    spec.visual.headlight.diffuse = [0.35 * scene.light_level] * 3
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]
    wb = spec.worldbody

    # Environment: floor, table, lights.
    wb.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, TABLE_TOP_Z - 0.75],
        rgba=[0.3, 0.3, 0.32, 1], contype=0, conaffinity=0, group=GROUP_ENV,
    )
    wb.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.7, 0.6, 0.025],
        pos=[-0.05, 0.0, TABLE_TOP_Z - 0.025], rgba=list(scene.table_rgba), group=GROUP_ENV,
        contype=_ENV_CONTYPE, conaffinity=_ENV_CONAFF, friction=[0.8, 0.005, 0.0001],
    )
    wb.add_light(
        name="key", pos=[0.3, -0.3, 1.6], dir=[-0.1, 0.2, -1.0], castshadow=False,
        diffuse=[0.75 * scene.light_level] * 3, specular=[0.2, 0.2, 0.2],
    )
    wb.add_light(
        name="fill", pos=[-0.6, 0.8, 1.2], dir=[0.4, -0.5, -1.0], castshadow=False,
        diffuse=[0.3 * scene.light_level] * 3, specular=[0.0, 0.0, 0.0],
    )

    # Hole fixture: four walls around a square opening, static on the table.
    hc = hole_center_world(robot, scene)
    fixture = wb.add_body(name="fixture", pos=[hc[0], hc[1], TABLE_TOP_Z], quat=list(robot.base_quat))
    a, t, h = scene.hole_side_m / 2, scene.wall_thickness_m, scene.hole_depth_m
    walls = {
        "px": ([a + t / 2, 0.0], [t / 2, a + t, h / 2]),
        "nx": ([-a - t / 2, 0.0], [t / 2, a + t, h / 2]),
        "py": ([0.0, a + t / 2], [a, t / 2, h / 2]),
        "ny": ([0.0, -a - t / 2], [a, t / 2, h / 2]),
    }
    for key, (xy, size) in walls.items():
        fixture.add_geom(
            name=f"fixture_wall_{key}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=[xy[0], xy[1], h / 2],
            rgba=[0.35, 0.55, 0.35, 1], contype=_ENV_CONTYPE, conaffinity=_ENV_CONAFF, group=GROUP_ENV,
            friction=[0.6, 0.005, 0.0001],
        )
    fixture.add_site(name="hole", pos=[0, 0, h], size=[0.003, 0.003, 0.003], rgba=[1, 1, 0, 0.5], group=3)

    # Peg: a free body; its pose is set per episode at reset, so the model does not depend on the seed.
    p0 = base_to_world(robot, [scene.peg_xy_base[0], scene.peg_xy_base[1], 0.0])
    pegb = wb.add_body(name="peg", pos=[p0[0], p0[1], TABLE_TOP_Z + peg.height_m / 2])
    pegb.add_freejoint(name="peg_free")
    if peg.shape == "cylinder":
        gtype, gsize = mujoco.mjtGeom.mjGEOM_CYLINDER, [peg.half_width_m, peg.height_m / 2, 0]
    else:
        gtype, gsize = mujoco.mjtGeom.mjGEOM_BOX, [peg.half_width_m, peg.half_width_m, peg.height_m / 2]
    pegb.add_geom(
        name="peg_geom", type=gtype, size=gsize, rgba=list(peg.rgba), mass=peg.mass_kg, group=GROUP_ENV,
        friction=[peg.friction, 0.02, 0.0001], condim=4, contype=_ENV_CONTYPE, conaffinity=_ENV_CONAFF,
        solref=[0.005, 1.0],
    )
    pegb.add_site(name="peg_bottom", pos=[0, 0, -peg.height_m / 2], size=[0.002] * 3, group=3)
    pegb.add_site(name="peg_top", pos=[0, 0, peg.height_m / 2], size=[0.002] * 3, group=3)

    # Robot + gripper.
    rspec = _prepare_robot(robot)
    gspec = _prepare_gripper(robot)
    hand = rspec.body(robot.hand_body)
    hand_frame = hand.add_frame()
    hand_frame.attach_body(gspec.body(robot.gripper_root), "gripper/", "")
    base_frame = wb.add_frame(pos=list(robot.base_pos), quat=list(robot.base_quat))
    base_frame.attach_body(rspec.body("base"), ROBOT_PREFIX, "")

    groot = spec.body(GRIPPER_PREFIX + robot.gripper_root)
    groot.add_site(name="tcp", pos=list(tcp_in_gripper_root(robot)[:3, 3]), size=[0.004] * 3, rgba=[1, 0, 1, 0.6],
                   group=3)
    groot.add_site(name="ft_site", pos=[0, 0, 0], size=[0.004] * 3, group=3)
    wrist_pos, wrist_quat = (wrist_camera_design(robot) if scene.wrist_camera_mount is None
                             else (scene.wrist_camera_mount[:3], scene.wrist_camera_mount[3:]))
    groot.add_camera(name="wrist", pos=list(wrist_pos), quat=list(wrist_quat), fovy=70.0)
    if scene.scene_camera_mount is None:
        scene_pos, scene_quat = scene.scene_camera_eye, look_at_quat(scene.scene_camera_eye, scene.scene_camera_target)
    else:
        scene_pos, scene_quat = scene.scene_camera_mount[:3], scene.scene_camera_mount[3:]
    wb.add_camera(name="scene", pos=list(scene_pos), quat=list(scene_quat), fovy=scene.scene_camera_fovy_deg)

    for b in spec.bodies:
        if b.name.startswith((ROBOT_PREFIX, GRIPPER_PREFIX)):
            b.gravcomp = 1.0
    _set_collision(spec, (ROBOT_PREFIX, GRIPPER_PREFIX), _ROBOT_CONTYPE, _ROBOT_CONAFF)
    # robosuite leaves the Panda's collision meshes at the default grey; camera images are rendered from
    # collision meshes (see episode.EpisodeSimSpec.render_visual_meshes), so give them the robot's colours.
    for g in spec.geoms:
        if g.parent.name.startswith(ROBOT_PREFIX) and g.group == 0 and np.allclose(g.rgba, [0.5, 0.5, 0.5, 1]):
            g.rgba = [0.3, 0.3, 0.32, 1] if "finger" in g.name else [0.93, 0.93, 0.93, 1]

    for jname, kp, tau in zip(robot.model_joint_names, robot.kp, robot.torque_limit):
        j = spec.joint(jname)
        j.armature = robot.armature
        act = spec.add_actuator(name="act_" + jname.removeprefix(ROBOT_PREFIX), target=jname)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=kp, dampratio=1.0)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-tau, tau]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    _add_gripper_actuation(spec, robot)
    spec.add_sensor(
        name="wrist_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    spec.add_sensor(
        name="wrist_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    home = spec.add_key(name="home")
    home.qpos = []  # filled after compile (needs nq)
    return spec


def _add_gripper_actuation(spec: mujoco.MjSpec, robot: RobotSpec) -> None:
    g = GRIPPER_PREFIX
    if robot.gripper_kind == "panda":
        for jn, lo, hi in (("finger_joint1", 0.0, 0.04), ("finger_joint2", -0.04, 0.0)):
            act = spec.add_actuator(name="act_" + jn, target=g + jn)
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=1000.0)
            act.ctrlrange = [lo, hi]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-20.0, 20.0]
        return
    # Robotiq 2F-85: one driven knuckle, the rest of the linkage follows through joint equalities.
    follow = {
        "right_outer_knuckle_joint": 1.0,
        "left_inner_knuckle_joint": 1.0,
        "right_inner_knuckle_joint": 1.0,
        "left_inner_finger_joint": -1.0,
        "right_inner_finger_joint": -1.0,
    }
    for jn, coef in follow.items():
        eq = spec.add_equality(
            name="couple_" + jn, type=mujoco.mjtEq.mjEQ_JOINT, name1=g + jn, name2=g + "finger_joint",
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
        )
        eq.data[0:5] = [0.0, coef, 0.0, 0.0, 0.0]
        eq.solref = [0.005, 1.0]
    for jn in ["finger_joint", *follow]:
        j = spec.joint(g + jn)
        j.armature = 0.002
        j.damping = [0.05, 0.0, 0.0]  # MuJoCo 4 stores damping as a polynomial in velocity
    act = spec.add_actuator(name="act_finger_joint", target=g + "finger_joint")
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    act.set_to_position(kp=12.0, dampratio=1.0)
    act.ctrlrange = [0.0, 0.8]
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-2.5, 2.5]


@dataclass
class Cell:
    """A compiled cell: model, its XML text and hash, and index lookups used by every sim module."""

    robot: RobotSpec
    scene: SceneSpec
    peg: PegSpec
    model: mujoco.MjModel
    xml: str
    sha256: str
    arm_qpos_adr: np.ndarray = field(init=False)
    arm_dof_adr: np.ndarray = field(init=False)
    arm_actuators: np.ndarray = field(init=False)
    gripper_actuators: np.ndarray = field(init=False)
    peg_qpos_adr: int = field(init=False)
    peg_dof_adr: int = field(init=False)
    peg_body: int = field(init=False)
    peg_geom: int = field(init=False)
    tcp_site: int = field(init=False)
    robot_geoms: np.ndarray = field(init=False)
    env_geoms: np.ndarray = field(init=False)
    finger_geoms: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        m = self.model
        jids = [m.joint(n).id for n in self.robot.model_joint_names]
        self.arm_qpos_adr = np.array([m.jnt_qposadr[j] for j in jids])
        self.arm_dof_adr = np.array([m.jnt_dofadr[j] for j in jids])
        self.arm_actuators = np.array(
            [m.actuator("act_" + n).id for n in self.robot.joint_names], dtype=int
        )
        self.gripper_actuators = np.array(
            [i for i in range(m.nu) if m.actuator(i).name.startswith("act_finger")], dtype=int
        )
        pj = m.joint("peg_free").id
        self.peg_qpos_adr = int(m.jnt_qposadr[pj])
        self.peg_dof_adr = int(m.jnt_dofadr[pj])
        self.peg_body = m.body("peg").id
        self.peg_geom = m.geom("peg_geom").id
        self.tcp_site = m.site("tcp").id
        names = [m.body(m.geom_bodyid[i]).name for i in range(m.ngeom)]
        collide = (m.geom_contype | m.geom_conaffinity) > 0
        self.robot_geoms = np.array(
            [i for i in range(m.ngeom) if collide[i] and names[i].startswith((ROBOT_PREFIX, GRIPPER_PREFIX))]
        )
        self.env_geoms = np.array(
            [i for i in range(m.ngeom) if collide[i] and (m.geom(i).name == "table" or "fixture" in names[i])]
        )
        self.finger_geoms = np.array(
            [
                i for i in self.robot_geoms
                if any(k in m.geom(i).name for k in ("finger", "pad", "fingertip"))
            ]
        )

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def home_qpos(self) -> np.ndarray:
        return self.model.key("home").qpos.copy()

    def joint_ranges(self) -> np.ndarray:
        jids = [self.model.joint(n).id for n in self.robot.model_joint_names]
        return self.model.jnt_range[jids].copy()

    def new_data(self) -> mujoco.MjData:
        d = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, d, self.model.key("home").id)
        mujoco.mj_forward(self.model, d)
        return d

    # Gripper command [0 open, 1 closed] -> actuator controls.
    def gripper_ctrl(self, g: float) -> np.ndarray:
        g = float(np.clip(g, 0.0, 1.0))
        if self.robot.gripper_kind == "panda":
            half = 0.5 * self.robot.gripper_max_width_m * (1.0 - g)
            return np.array([half, -half])
        return np.array([0.8 * g])

    def gripper_width(self, data: mujoco.MjData) -> float:
        m = self.model
        if self.robot.gripper_kind == "panda":
            q1 = data.qpos[m.jnt_qposadr[m.joint(GRIPPER_PREFIX + "finger_joint1").id]]
            q2 = data.qpos[m.jnt_qposadr[m.joint(GRIPPER_PREFIX + "finger_joint2").id]]
            return float(q1 - q2)
        left = data.geom(GRIPPER_PREFIX + "left_fingerpad_collision")
        right = data.geom(GRIPPER_PREFIX + "right_fingerpad_collision")
        axis = data.site_xmat[self.tcp_site].reshape(3, 3)[:, self.robot.closing_axis]
        half_t = m.geom_size[left.id][1] + m.geom_size[right.id][1]
        return float(max(abs(np.dot(left.xpos - right.xpos, axis)) - half_t, 0.0))

    def arm_qpos(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.arm_qpos_adr].copy()

    def tcp_pose_world(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return data.site_xpos[self.tcp_site].copy(), mat_to_quat(data.site_xmat[self.tcp_site])

    def set_peg_pose(self, data: mujoco.MjData, pos: np.ndarray, quat: np.ndarray) -> None:
        a = self.peg_qpos_adr
        data.qpos[a : a + 3] = pos
        data.qpos[a + 3 : a + 7] = quat
        data.qvel[self.peg_dof_adr : self.peg_dof_adr + 6] = 0.0


@functools.lru_cache(maxsize=16)
def build_cell(robot: RobotSpec, scene: SceneSpec, peg: PegSpec) -> Cell:
    """Compile the cell once per (robot, scene, peg); episodes share the compiled model."""
    spec = build_spec(robot, scene, peg)
    model = spec.compile()
    qpos = model.qpos0.copy()
    jids = [model.joint(n).id for n in robot.model_joint_names]
    qpos[[model.jnt_qposadr[j] for j in jids]] = robot.home_qpos
    ctrl = np.zeros(model.nu)
    for j, q in zip(robot.joint_names, robot.home_qpos):
        ctrl[model.actuator("act_" + j).id] = q
    # Home has the gripper open, so the first grasp does not start by opening.
    if robot.gripper_kind == "panda":
        for jn, v in (("finger_joint1", 0.04), ("finger_joint2", -0.04)):
            qpos[model.jnt_qposadr[model.joint(GRIPPER_PREFIX + jn).id]] = v
            ctrl[model.actuator("act_" + jn).id] = v
    spec.key("home").qpos = qpos
    spec.key("home").ctrl = ctrl
    model = spec.compile()
    xml = spec.to_xml()
    return Cell(robot, scene, peg, model, xml, hashlib.sha256(xml.encode()).hexdigest())


def build_model(robot: RobotSpec, scene: SceneSpec | None = None, peg: PegSpec | None = None) -> mujoco.MjModel:
    return build_cell(robot, scene or SceneSpec(), peg or PegSpec()).model


def get_robot(name: str) -> RobotSpec:
    try:
        return ROBOTS[name]
    except KeyError:
        raise KeyError(f"unknown robot {name!r}; known: {sorted(ROBOTS)}") from None
