"""One simulated demonstration: operator -> device -> mapper -> safety -> controller -> MuJoCo physics.

Every stream is sampled in true simulation time (seconds from episode start) at its nominal rate, without
jitter, drops or clock offsets: capture_sim applies clock domains, delays and faults on top of these.

Within a physics step at time t, position-level quantities (joint state, poses, camera images) are read after
`mj_step1` (state at t) and force-level quantities (wrench, contact force, joint effort) after `mj_step2`,
which computes them for the state at t before integrating to t + dt. So every sample stamped t describes t.
"""

from __future__ import annotations

import importlib.metadata
import os
from dataclasses import asdict, dataclass, field
from typing import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demogate.sim.controller import JointController  # noqa: E402
from demogate.sim.evaluator import (  # noqa: E402
    InsertionTolerances,
    evaluate_insertion,
    peg_pinched,
    tool_contact_force,
)
from demogate.sim.kinematics import ForwardKinematics  # noqa: E402
from demogate.sim.mapper import MAPPER_VERSION, Mapper, MapperSpec, matrix_to_quat  # noqa: E402
from demogate.sim.operator import (  # noqa: E402
    DeviceSpec,
    Observation,
    OperatorSpec,
    ScriptedOperator,
    TeleopDevice,
)
from demogate.sim.safety import SafetyLimits, SafetyProjection  # noqa: E402
from demogate.sim.scene import (  # noqa: E402
    GROUP_ENV,
    PegSpec,
    SceneSpec,
    build_cell,
    get_robot,
    hole_center_world,
    peg_initial_pose,
    quat_to_mat,
    world_to_base,
)

CAMERA_NAMES = ("wrist", "scene")


@dataclass(frozen=True)
class EpisodeSimSpec:
    robot: str = "panda"
    operator: OperatorSpec = field(default_factory=OperatorSpec)
    peg: PegSpec = field(default_factory=PegSpec)
    scene: SceneSpec = field(default_factory=SceneSpec)
    seed: int = 0
    initial_state_bin: int = 0
    device_hz: float = 100.0
    control_hz: float = 50.0
    joint_state_hz: float = 100.0
    gripper_hz: float = 10.0
    force_hz: float = 100.0
    camera_fps: float = 20.0
    image_height: int = 96
    image_width: int = 96
    cameras: tuple[str, ...] = CAMERA_NAMES
    render: bool = True
    # Visual meshes hold ~135k triangles per arm and dominate software rendering (~15 ms a frame); the
    # collision meshes (~13k) render in ~2 ms and still show links, fingers, peg and fixture.
    render_visual_meshes: bool = False
    max_duration_s: float = 25.0
    mapper: MapperSpec = field(default_factory=MapperSpec)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    tolerances: InsertionTolerances = field(default_factory=InsertionTolerances)
    device: DeviceSpec = field(default_factory=DeviceSpec)


@dataclass
class DeviceStream:
    t: np.ndarray
    axes: np.ndarray
    buttons: np.ndarray
    clutch: np.ndarray
    mode: np.ndarray
    tracking_confidence: np.ndarray


@dataclass
class MappedStream:
    t: np.ndarray
    tcp_pos: np.ndarray
    tcp_quat: np.ndarray
    joint_target: np.ndarray
    gripper_target: np.ndarray


@dataclass
class SentStream:
    t: np.ndarray
    joint_target: np.ndarray
    gripper_target: np.ndarray
    projection_delta: np.ndarray
    rejection_code: np.ndarray


@dataclass
class JointStateStream:
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass
class GripperStateStream:
    t: np.ndarray
    width: np.ndarray


@dataclass
class ForceStream:
    t: np.ndarray
    wrench: np.ndarray  # [fx, fy, fz, tx, ty, tz] in the wrist F/T site frame, N and N*m (gravity not removed)


@dataclass
class TruthStream:
    """Simulator ground truth (never available on a real cell), sampled with the joint state."""

    t: np.ndarray
    tcp_pos: np.ndarray  # base frame
    tcp_quat: np.ndarray
    peg_pos: np.ndarray  # world frame, peg centre
    peg_quat: np.ndarray
    tool_contact_force_n: np.ndarray


@dataclass
class Outcome:
    success: bool
    peg_depth_m: float
    lateral_error_m: float
    tilt_deg: float
    failure: str | None  # None | "grasp_miss" | "insertion_jam" | "timeout"
    max_contact_force_n: float
    grasped: bool
    peg_lift_m: float


@dataclass
class SimEpisode:
    device: DeviceStream
    mapped: MappedStream
    sent: SentStream
    joint_state: JointStateStream
    gripper_state: GripperStateStream
    force: ForceStream
    cameras: dict[str, tuple[np.ndarray, np.ndarray]]
    phases: list[tuple[float, str]]
    outcome: Outcome
    meta: dict
    truth: TruthStream


def _divider(rate_hz: float, timestep: float, what: str) -> int:
    n = 1.0 / (rate_hz * timestep)
    k = int(round(n))
    if k < 1 or abs(n - k) > 1e-6:
        raise ValueError(f"{what} = {rate_hz} Hz is not an integer divisor of the physics rate {1 / timestep} Hz")
    return k


def render_option(visual_meshes: bool = False) -> mujoco.MjvOption:
    """Geom groups to draw: environment (2) plus either robot collision (0) or visual (1) meshes; no sites."""
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.geomgroup[GROUP_ENV] = 1
    opt.geomgroup[1 if visual_meshes else 0] = 1
    opt.sitegroup[:] = 0
    return opt


class _Recorder:
    def __init__(self):
        self.cols: dict[str, list] = {}

    def add(self, **kw):
        for k, v in kw.items():
            self.cols.setdefault(k, []).append(v)

    def arr(self, k, dtype=None, shape_tail=()):
        v = self.cols.get(k, [])
        if not v:
            return np.zeros((0, *shape_tail), dtype=dtype or float)
        return np.asarray(v, dtype=dtype)


def simulate_episode(
    spec: EpisodeSimSpec,
    mapped_override: Callable[[float, np.ndarray], np.ndarray] | None = None,
) -> SimEpisode:
    """Run one episode. `mapped_override(t, q_mapped) -> q` replaces the mapped joint target before the
    safety projection (a test/fault-injection hook; it changes what is recorded as action.mapped)."""
    robot = get_robot(spec.robot)
    cell = build_cell(robot, spec.scene, spec.peg)
    m = cell.model
    dt = m.opt.timestep
    div_dev = _divider(spec.device_hz, dt, "device_hz")
    div_ctl = _divider(spec.control_hz, dt, "control_hz")
    div_js = _divider(spec.joint_state_hz, dt, "joint_state_hz")
    div_gr = _divider(spec.gripper_hz, dt, "gripper_hz")
    div_f = _divider(spec.force_hz, dt, "force_hz")
    div_cam = _divider(spec.camera_fps, dt, "camera_fps")
    for cam in spec.cameras:
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
            raise ValueError(f"camera {cam!r} not in model; has {CAMERA_NAMES}")

    d = cell.new_data()
    peg_pos0, peg_quat0 = peg_initial_pose(robot, spec.scene, spec.peg, spec.initial_state_bin, spec.seed)
    cell.set_peg_pose(d, peg_pos0, peg_quat0)
    mujoco.mj_forward(m, d)
    # Let the peg settle on the table before the operator looks at it.
    for _ in range(50):
        mujoco.mj_step(m, d)
    d.time = 0.0
    mujoco.mj_forward(m, d)

    r_wb = quat_to_mat(robot.base_quat)
    hole_top_w = hole_center_world(robot, spec.scene)

    def observe() -> Observation:
        pb = d.site("peg_bottom").xpos.copy()
        xm = d.xmat[cell.peg_body].reshape(3, 3)
        yaw_w = np.arctan2(xm[1, 0], xm[0, 0])
        yaw_b = yaw_w - np.arctan2(r_wb[1, 0], r_wb[0, 0])
        return Observation(
            tcp_pos=world_to_base(robot, d.site_xpos[cell.tcp_site]),
            peg_bottom_pos=world_to_base(robot, pb),
            peg_yaw=float(yaw_b),
            hole_top_pos=world_to_base(robot, hole_top_w),
        )

    tcp_pos0_b = world_to_base(robot, d.site_xpos[cell.tcp_site])
    tcp_rot0_b = r_wb.T @ d.site_xmat[cell.tcp_site].reshape(3, 3)
    operator = ScriptedOperator(
        spec.operator, spec.seed, tcp_pos0_b, tcp_rot0_b, observe, spec.peg.height_m,
        spec.peg.shape == "box", spec.scene.hole_depth_m,
    )
    device = TeleopDevice(spec.device, spec.operator, spec.seed)
    mapper = Mapper(cell, spec.mapper, device_dt=1.0 / spec.device_hz)
    mapper.reset(d.qpos)
    fk = ForwardKinematics(spec.robot, spec.scene, spec.peg)
    ctl_dt = 1.0 / spec.control_hz
    safety = SafetyProjection(fk, spec.safety, ctl_dt)
    q0 = cell.arm_qpos(d)
    safety.reset(q0)
    controller = JointController(cell, spec.control_hz)
    controller.reset(q0, 0.0)

    renderer = None
    if spec.render and spec.cameras:
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, spec.image_width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, spec.image_height)
        renderer = mujoco.Renderer(m, spec.image_height, spec.image_width)
        ropt = render_option(spec.render_visual_meshes)

    rec = {k: _Recorder() for k in ("device", "mapped", "sent", "js", "gr", "f", "truth")}
    cam_t: dict[str, list] = {c: [] for c in spec.cameras}
    cam_img: dict[str, list] = {c: [] for c in spec.cameras}

    duration = min(operator.duration_s, spec.max_duration_s)
    timed_out = operator.duration_s > spec.max_duration_s
    n_steps = int(round(duration / dt))
    peg_z0 = float(d.xpos[cell.peg_body][2])
    peg_lift = 0.0
    pinched_high = False
    last_force = 0.0
    max_force = 0.0
    grip_target = 0.0
    effort_idx = cell.arm_dof_adr

    for i in range(n_steps + 1):
        t = i * dt
        mujoco.mj_step1(m, d)

        if i % div_dev == 0:
            intent = operator.intent(t)
            s = device.sample(t, intent)
            rec["device"].add(t=t, axes=s.axes, buttons=s.buttons, clutch=s.clutch, mode=s.mode,
                              conf=s.tracking_confidence)
            mapper.ingest(s.axes, s.buttons, s.clutch, s.mode, s.tracking_confidence)

        if i % div_ctl == 0:
            mc = mapper.map(ctl_dt)
            q_prop = mc.joint_target
            if mapped_override is not None:
                q_prop = np.asarray(mapped_override(t, q_prop.copy()), float)
            res = safety.project(q_prop, last_force, cell.arm_qpos(d))
            grip_target = mc.gripper_target
            controller.command(res.sent, grip_target)
            rec["mapped"].add(t=t, pos=mc.tcp_pos, quat=mc.tcp_quat, q=q_prop, g=mc.gripper_target)
            rec["sent"].add(t=t, q=res.sent, g=grip_target, delta=res.projection_delta, code=res.rejection_code)

        if i % div_js == 0:
            tcp_w = d.site_xpos[cell.tcp_site]
            tcp_r = d.site_xmat[cell.tcp_site].reshape(3, 3)
            rec["js"].add(t=t, q=cell.arm_qpos(d), v=d.qvel[cell.arm_dof_adr].copy())
            pa = cell.peg_qpos_adr
            rec["truth"].add(t=t, tcp_pos=world_to_base(robot, tcp_w), tcp_quat=matrix_to_quat(r_wb.T @ tcp_r),
                             peg_pos=d.qpos[pa:pa + 3].copy(), peg_quat=d.qpos[pa + 3:pa + 7].copy())
            pz = float(d.xpos[cell.peg_body][2]) - peg_z0
            if pz > 0.02 and peg_pinched(cell, d):
                pinched_high = True
            peg_lift = max(peg_lift, pz)

        if i % div_gr == 0:
            rec["gr"].add(t=t, w=cell.gripper_width(d))

        if renderer is not None and i % div_cam == 0:
            for cam in spec.cameras:
                renderer.update_scene(d, camera=cam, scene_option=ropt)
                cam_img[cam].append(renderer.render().copy())
                cam_t[cam].append(t)

        controller.apply(d)
        mujoco.mj_step2(m, d)

        # Force-level quantities of the state at t (computed by mj_step2 before it integrated).
        if i % div_f == 0:
            wrench = np.concatenate([d.sensor("wrist_force").data, d.sensor("wrist_torque").data])
            rec["f"].add(t=t, w=wrench.copy())
            last_force = tool_contact_force(cell, d)
            max_force = max(max_force, last_force)
        if i % div_js == 0:
            rec["js"].add(e=d.qfrc_actuator[effort_idx] + d.qfrc_gravcomp[effort_idx])
            rec["truth"].add(fc=last_force)

    if renderer is not None:
        renderer.close()

    mujoco.mj_forward(m, d)
    state = evaluate_insertion(cell, d, spec.tolerances)
    grasped = pinched_high and peg_lift > 0.03
    failure = None
    if not state.success:
        if timed_out:
            failure = "timeout"
        elif not grasped:
            failure = "grasp_miss"
        else:
            failure = "insertion_jam"
    outcome = Outcome(
        success=state.success, peg_depth_m=state.peg_depth_m, lateral_error_m=state.lateral_error_m,
        tilt_deg=state.tilt_deg, failure=failure, max_contact_force_n=float(max_force), grasped=bool(grasped),
        peg_lift_m=float(peg_lift),
    )

    n = robot.n_joints
    dv, mp, st, js, gr, fo, tr = (rec[k] for k in ("device", "mapped", "sent", "js", "gr", "f", "truth"))
    episode = SimEpisode(
        device=DeviceStream(
            t=dv.arr("t"), axes=dv.arr("axes", shape_tail=(6,)), buttons=dv.arr("buttons", np.int64),
            clutch=dv.arr("clutch", bool), mode=np.asarray(dv.cols.get("mode", []), dtype=str),
            tracking_confidence=dv.arr("conf"),
        ),
        mapped=MappedStream(
            t=mp.arr("t"), tcp_pos=mp.arr("pos", shape_tail=(3,)), tcp_quat=mp.arr("quat", shape_tail=(4,)),
            joint_target=mp.arr("q", shape_tail=(n,)), gripper_target=mp.arr("g"),
        ),
        sent=SentStream(
            t=st.arr("t"), joint_target=st.arr("q", shape_tail=(n,)), gripper_target=st.arr("g"),
            projection_delta=st.arr("delta", shape_tail=(n,)),
            rejection_code=np.asarray(st.cols.get("code", []), dtype=str),
        ),
        joint_state=JointStateStream(
            t=js.arr("t"), position=js.arr("q", shape_tail=(n,)), velocity=js.arr("v", shape_tail=(n,)),
            effort=js.arr("e", shape_tail=(n,)),
        ),
        gripper_state=GripperStateStream(t=gr.arr("t"), width=gr.arr("w")),
        force=ForceStream(t=fo.arr("t"), wrench=fo.arr("w", shape_tail=(6,))),
        cameras={
            c: (
                np.asarray(cam_t[c], float),
                np.asarray(cam_img[c], np.uint8).reshape(-1, spec.image_height, spec.image_width, 3),
            )
            for c in (spec.cameras if renderer is not None else ())
        },
        phases=[(float(t0), name) for t0, name in operator.phases if t0 <= duration],
        outcome=outcome,
        meta={
            "robot": robot.name,
            "joint_names": list(robot.joint_names),
            "model_joint_names": list(robot.model_joint_names),
            "mapper_version": MAPPER_VERSION,
            "model_sha256": cell.sha256,
            "versions": _versions(),
            "physics_timestep_s": dt,
            "rates_hz": {
                "device": spec.device_hz, "control": spec.control_hz, "joint_state": spec.joint_state_hz,
                "gripper": spec.gripper_hz, "force": spec.force_hz, "camera": spec.camera_fps,
            },
            "image_size": [spec.image_height, spec.image_width],
            "seed": spec.seed,
            "operator_id": spec.operator.operator_id,
            "peg_instance": spec.peg.instance_id,
            "scene_id": spec.scene.scene_id,
            "initial_state_bin": spec.initial_state_bin,
            "peg_initial_pos_world": peg_pos0.tolist(),
            "peg_initial_quat_world": peg_quat0.tolist(),
            "base_pos_world": list(robot.base_pos),
            "base_quat_world": list(robot.base_quat),
            "duration_s": duration,
            "operator_looks": [(float(t0), k, s.tolist()) for t0, k, s in operator.looks],
            "spec": _spec_dict(spec),
        },
        truth=TruthStream(
            t=tr.arr("t"), tcp_pos=tr.arr("tcp_pos", shape_tail=(3,)), tcp_quat=tr.arr("tcp_quat", shape_tail=(4,)),
            peg_pos=tr.arr("peg_pos", shape_tail=(3,)), peg_quat=tr.arr("peg_quat", shape_tail=(4,)),
            tool_contact_force_n=tr.arr("fc"),
        ),
    )
    return episode


def _versions() -> dict[str, str]:
    # The model XML names mesh files relatively; the asset package version pins their content.
    out = {}
    for pkg in ("mujoco", "mink", "daqp", "robosuite", "numpy"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _spec_dict(spec: EpisodeSimSpec) -> dict:
    return asdict(spec)
