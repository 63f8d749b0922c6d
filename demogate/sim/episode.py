"""One simulated demonstration: operator -> device -> mapper -> safety -> controller -> MuJoCo physics.

Every stream is sampled in true simulation time (seconds from episode start) at its nominal rate, without
jitter, drops or clock offsets: capture_sim applies clock domains, delays and faults on top of these.

Within a physics step at time t, position-level quantities (joint state, poses, camera images) are read after
`mj_step1` (state at t) and force-level quantities (wrench, contact force, joint effort) after `mj_step2`,
which computes them for the state at t before integrating to t + dt. So every sample stamped t describes t.

An independent supervisor (supervisor.py) owns command authority. By default the operator demonstrates
(HUMAN_DEMO) from start to end and nothing else happens. The spec can script what real cells also record:
a policy rollout with a human intervention, a controller stall that trips the watchdog, a protective stop
(force above a threshold or a safeguard input) and an E-stop. Under a stop the supervisor owns the commands,
which hold the measured arm position and the last gripper target until the episode ends.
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
from demogate.sim.mapper import (  # noqa: E402
    MAPPER_VERSION,
    Mapper,
    MapperSpec,
    matrix_to_quat,
    matrix_to_rotvec,
    rotvec_to_matrix,
)
from demogate.sim.operator import (  # noqa: E402
    BUTTON_GRIP,
    DeviceSpec,
    Intent,
    Observation,
    OperatorSpec,
    ScriptedOperator,
    TeleopDevice,
)
from demogate.sim.safety import SafetyLimits, SafetyProjection  # noqa: E402
from demogate.sim.scene import (  # noqa: E402
    GROUP_ENV,
    Cell,
    PegSpec,
    RobotSpec,
    SceneSpec,
    build_cell,
    get_robot,
    hole_center_world,
    peg_initial_pose,
    quat_to_mat,
    world_to_base,
)
from demogate.sim.supervisor import (  # noqa: E402
    InterventionSpec,
    Supervisor,
    policy_actions_after_request,
)
from schemas.common import AuthorityState  # noqa: E402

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
    # Everything below is off by default: a default episode is a plain human demonstration.
    intervention: InterventionSpec | None = None  # policy rollout with one scripted human intervention
    controller_ack_latency_s: float = 0.001
    controller_stall: tuple[float, float] | None = None  # (t_start, duration): the controller does not run
    protective_stop_force_n: float | None = None  # tool contact force that trips the robot's protective stop
    protective_stop_at_s: float | None = None  # a safeguard input (light curtain, door) trips it at this time
    estop_at_s: float | None = None  # a person presses the E-stop at this time
    estop_state: str = "SAFE_HOLD"  # authority after the E-stop: SAFE_HOLD (then terminate) or EPISODE_TERMINATED
    stop_hold_s: float = 1.0  # how long a stopped cell is recorded before the episode ends
    stop_reset_s: float | None = None  # after the hold, RESET_IN_PROGRESS for this long, then terminate
    label_disagreement_rate: float = 0.0  # probability that the operator's success label contradicts physics

    def __post_init__(self):
        if self.estop_state not in (AuthorityState.SAFE_HOLD, AuthorityState.EPISODE_TERMINATED):
            raise ValueError(f"estop_state must be SAFE_HOLD or EPISODE_TERMINATED, not {self.estop_state!r}")
        # At least one command must be sent under the stop, or its sent_seq would name no command.
        if self.stop_hold_s < 1.0 / self.control_hz:
            raise ValueError(f"stop_hold_s = {self.stop_hold_s} is shorter than one control period")
        if self.stop_reset_s is not None and self.stop_reset_s < 0:
            raise ValueError("stop_reset_s must be >= 0")
        if not 0.0 <= self.label_disagreement_rate <= 1.0:
            raise ValueError(f"label_disagreement_rate = {self.label_disagreement_rate} is not in [0, 1]")
        if self.controller_stall is not None and self.controller_stall[1] <= 0:
            raise ValueError(f"controller_stall duration must be > 0, got {self.controller_stall}")
        if self.controller_ack_latency_s < 0:
            raise ValueError("controller_ack_latency_s must be >= 0")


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
    owner: np.ndarray  # "human" | "policy" | "safety": who owned authority when the command was sent
    deadline: np.ndarray  # t + one control period: the controller must have accepted it by then
    t_ack: np.ndarray  # when the controller accepted it (true time); NaN if it never did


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
    failure: str | None  # None | "grasp_miss" | "insertion_jam" | "timeout" | "safety_stop"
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
    # Dicts {from_state, to_state, requester, approver, reason, t, sent_seq}; from_state None for the first.
    authority_transitions: list[dict] = field(default_factory=list)
    # Dicts {kind: watchdog | constraint_rejection | protective_stop | estop, t, sent_seq, code, detail}.
    safety_events: list[dict] = field(default_factory=list)
    operator_success: bool = False  # the operator's own label; outcome.success is the evaluator's
    policy_actions_after_request: int | None = None  # None when no intervention was scripted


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


@dataclass
class CellStart:
    """A cell reset for one episode: home pose, the peg placed in its initial-state bin and settled, t = 0."""

    robot: RobotSpec
    cell: Cell
    data: mujoco.MjData
    peg_pos0: np.ndarray
    peg_quat0: np.ndarray


def start_cell(spec: EpisodeSimSpec) -> CellStart:
    robot = get_robot(spec.robot)
    cell = build_cell(robot, spec.scene, spec.peg)
    m = cell.model
    d = cell.new_data()
    peg_pos0, peg_quat0 = peg_initial_pose(robot, spec.scene, spec.peg, spec.initial_state_bin, spec.seed)
    cell.set_peg_pose(d, peg_pos0, peg_quat0)
    mujoco.mj_forward(m, d)
    # Let the peg settle on the table before anyone looks at it.
    for _ in range(50):
        mujoco.mj_step(m, d)
    d.time = 0.0
    mujoco.mj_forward(m, d)
    return CellStart(robot, cell, d, peg_pos0, peg_quat0)


def camera_period(model: mujoco.MjModel, cameras: tuple[str, ...], camera_fps: float) -> float:
    """Seconds between frames; checks the rate against the physics and that every camera exists."""
    dt = model.opt.timestep
    # Cameras are not phase-locked to the physics clock: a frame is rendered at the first physics
    # step at or after its nominal time, so any rate up to the physics rate works (30 fps on 500 Hz).
    period = 1.0 / camera_fps
    if period < dt - 1e-12:
        raise ValueError(f"camera_fps = {camera_fps} Hz is above the physics rate {1 / dt:.0f} Hz")
    for cam in cameras:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
            raise ValueError(f"camera {cam!r} not in model; has {CAMERA_NAMES}")
    return period


class CameraRig:
    """The offscreen renderer every simulated camera frame comes from (recording and policy alike)."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, visual_meshes: bool = False):
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.renderer = mujoco.Renderer(model, height, width)
        self.option = render_option(visual_meshes)

    def render(self, data: mujoco.MjData, cameras: tuple[str, ...]) -> dict[str, np.ndarray]:
        frames = {}
        for cam in cameras:
            self.renderer.update_scene(data, camera=cam, scene_option=self.option)
            frames[cam] = self.renderer.render().copy()
        return frames

    def close(self) -> None:
        self.renderer.close()


class GraspWatch:
    """Whether the peg was grasped: pinched by both fingers while more than 2 cm up, and lifted over 3 cm."""

    def __init__(self, cell: Cell, data: mujoco.MjData):
        self.cell = cell
        self.peg_z0 = float(data.xpos[cell.peg_body][2])
        self.peg_lift = 0.0
        self.pinched_high = False

    def update(self, data: mujoco.MjData) -> None:
        pz = float(data.xpos[self.cell.peg_body][2]) - self.peg_z0
        if pz > 0.02 and peg_pinched(self.cell, data):
            self.pinched_high = True
        self.peg_lift = max(self.peg_lift, pz)

    @property
    def grasped(self) -> bool:
        return self.pinched_high and self.peg_lift > 0.03


def operator_view(robot: RobotSpec, cell: Cell, data: mujoco.MjData) -> Callable[[], Observation]:
    """What the scripted operator sees of the cell, read live from `data` (base frame)."""
    r_wb = quat_to_mat(robot.base_quat)
    hole_top_w = hole_center_world(robot, cell.scene)

    def observe() -> Observation:
        pb = data.site("peg_bottom").xpos.copy()
        xm = data.xmat[cell.peg_body].reshape(3, 3)
        yaw_w = np.arctan2(xm[1, 0], xm[0, 0])
        yaw_b = yaw_w - np.arctan2(r_wb[1, 0], r_wb[0, 0])
        return Observation(
            tcp_pos=world_to_base(robot, data.site_xpos[cell.tcp_site]),
            peg_bottom_pos=world_to_base(robot, pb),
            peg_yaw=float(yaw_b),
            hole_top_pos=world_to_base(robot, hole_top_w),
        )

    return observe


def plan_operator(spec: EpisodeSimSpec, robot: RobotSpec, cell: Cell, data: mujoco.MjData) -> ScriptedOperator:
    """The scripted operator, planning the task from the TCP pose and peg pose `data` holds now."""
    r_wb = quat_to_mat(robot.base_quat)
    tcp_pos_b = world_to_base(robot, data.site_xpos[cell.tcp_site])
    tcp_rot_b = r_wb.T @ data.site_xmat[cell.tcp_site].reshape(3, 3)
    return ScriptedOperator(
        spec.operator, spec.seed, tcp_pos_b, tcp_rot_b, operator_view(robot, cell, data), spec.peg.height_m,
        spec.peg.shape == "box", spec.scene.hole_depth_m,
    )


def classify_failure(success: bool, safety_stopped: bool, timed_out: bool, grasped: bool) -> str | None:
    """A demonstration's failure mode, by precedence safety_stop > timeout > grasp_miss > insertion_jam."""
    if success:
        return None
    if safety_stopped:
        return "safety_stop"
    if timed_out:
        return "timeout"
    if not grasped:
        return "grasp_miss"
    return "insertion_jam"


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


_EPS = 1e-9
S = AuthorityState


class _Authority:
    """The episode's side of the supervisor: runs the scripted authority scenario and shapes commands.

    The supervisor decides who owns each command; this helper turns that into what the operator's hand does
    (on or off the device), what the scripted policy proposes, and what a stop holds.
    """

    def __init__(self, spec: EpisodeSimSpec, sup: Supervisor, cell, data, mapper: Mapper, ctl_dt: float):
        self.spec = spec
        self.sup = sup
        self.cell = cell
        self.data = data
        self.mapper = mapper
        self.ctl_dt = ctl_dt
        self.iv = spec.intervention
        self.operator_id = spec.operator.operator_id
        self.plan: Intent | None = None
        self.stop_cause: str | None = None
        self.end_requested = False
        self._hold: tuple[np.ndarray, float] | None = None
        self._estop_done = False
        self._safeguard_done = False
        self._returned = False
        self._recovery: list | None = None  # [t of last engaged sample, engaged time so far, c_pos, c_rot]
        self._recovered = False
        if self.iv is None:
            sup.start(S.HUMAN_DEMO, requester=self.operator_id, reason="episode start after clock and config probe")
            self.proposer = "human"
        else:
            sup.start(S.POLICY_AUTONOMOUS, requester=self.operator_id,
                      reason="policy rollout start after clock and config probe")
            self.proposer = "policy"
            self.policy_mapper = Mapper(cell, spec.mapper, device_dt=ctl_dt)
            self.policy_mapper.reset(data.qpos.copy())
            self.policy_rng = np.random.default_rng([spec.seed, 29])
            self._policy_since = 0.0

    # -- authority changes -------------------------------------------------------------------------

    def _go(self, to: AuthorityState, t: float, n_sent: int, requester: str, approver: str, reason: str,
            sent_seq: int | None = None) -> None:
        self.sup.transition(to, requester=requester, approver=approver, reason=reason, t=t,
                            sent_seq=n_sent if sent_seq is None else sent_seq)
        if to == S.EPISODE_TERMINATED:
            self.end_requested = True

    @property
    def stopping(self) -> bool:
        return self.sup.owner == "safety" and not self.sup.terminated

    def terminal_seq(self, n_sent: int) -> int:
        last = self.sup.transitions[-1]["sent_seq"] if self.sup.transitions else 0
        return max(n_sent - 1, last)

    def _terminate(self, t: float, n_sent: int, reason: str) -> None:
        self._go(S.EPISODE_TERMINATED, t, n_sent, "supervisor", "supervisor", reason,
                 sent_seq=self.terminal_seq(n_sent))

    def _stop(self, to: AuthorityState, t: float, n_sent: int, cause: str, requester: str, approver: str,
              reason: str) -> None:
        if not self.sup.can(to):
            return  # already stopped harder (e.g. an E-stop during a protective stop): the event still counts
        self.stop_cause = self.stop_cause or cause
        if to == S.EPISODE_TERMINATED:
            self._terminate(t, n_sent, reason)
        else:
            self._go(to, t, n_sent, requester, approver, reason)

    def check_force(self, t: float, n_sent: int, force_n: float) -> None:
        thr = self.spec.protective_stop_force_n
        if thr is None or force_n <= thr or self.sup.owner == "safety":
            return
        self.sup.event("protective_stop", t, n_sent, "force_limit",
                       f"tool contact force {force_n:.1f} N above the protective limit {thr:.1f} N")
        self._stop(S.PROTECTIVE_STOP, t, n_sent, "protective_stop", "robot_safety", "robot_safety",
                   "protective_stop: contact force limit")

    def supervise(self, t: float, n_sent: int, grip: float, q_sent: np.ndarray) -> None:
        """Time-driven authority changes at true time t, before anything is sampled or sent at t."""
        spec, sup = self.spec, self.sup
        if sup.terminated:
            return
        if spec.estop_at_s is not None and not self._estop_done and t >= spec.estop_at_s - _EPS:
            self._estop_done = True
            # Straight to termination no command follows the E-stop: the event names the last one sent.
            seq = self.terminal_seq(n_sent) if spec.estop_state == S.EPISODE_TERMINATED else n_sent
            sup.event("estop", t, seq, "estop_button", "emergency stop pressed at the cell")
            self._stop(S(spec.estop_state), t, n_sent, "estop", self.operator_id, "estop_circuit", "estop")
        if (spec.protective_stop_at_s is not None and not self._safeguard_done
                and t >= spec.protective_stop_at_s - _EPS):
            self._safeguard_done = True
            if sup.owner != "safety":
                sup.event("protective_stop", t, n_sent, "safeguard_input",
                          "safeguard input (light curtain) tripped the protective stop")
                self._stop(S.PROTECTIVE_STOP, t, n_sent, "protective_stop", "robot_safety", "robot_safety",
                           "protective_stop: safeguard input")
        if sup.terminated:
            return
        state, since = sup.state, sup.entered_at
        if state in (S.SAFE_HOLD, S.PROTECTIVE_STOP) and t >= since + spec.stop_hold_s - _EPS:
            if spec.stop_reset_s is None:
                self._terminate(t, n_sent, self.stop_cause or "stop")
            else:
                self._go(S.RESET_IN_PROGRESS, t, n_sent, self.operator_id, "supervisor",
                         f"reset after {self.stop_cause}")
        elif state == S.RESET_IN_PROGRESS and t >= since + spec.stop_reset_s - _EPS:
            self._terminate(t, n_sent, self.stop_cause or "stop")
        if self.iv is not None:
            self._intervention(t, n_sent, grip, q_sent)

    def _intervention(self, t: float, n_sent: int, grip: float, q_sent: np.ndarray) -> None:
        iv, sup = self.iv, self.sup
        # Zero latencies chain several changes into one instant, each with the same sent_seq.
        for _ in range(len(S)):
            state, since = sup.state, sup.entered_at
            if state == S.POLICY_AUTONOMOUS and not self._returned and t >= iv.t_request_s - _EPS:
                requester = "supervisor" if iv.requester == "supervisor" else self.operator_id
                reason = ("policy drifted off the plan" if iv.requester == "supervisor"
                          else "operator asked to take over")
                self._go(S.INTERVENTION_REQUESTED, t, n_sent, requester, "supervisor", reason)
            elif state == S.INTERVENTION_REQUESTED and t >= since + iv.handoff_latency_s - _EPS:
                self._go(S.HUMAN_RECOVERY, t, n_sent, self.operator_id, "supervisor", "human holds the device")
                # The new owner's mapping starts from the last sent target, so the handoff cannot make the
                # command jump (the measured pose lags it by the tracking error).
                self.mapper.reset(self._qpos_with_arm(q_sent))
                self.mapper.gripper = grip
                self._recovery = None
                self._recovered = iv.recovery_s <= 0
                self.proposer = "human"
            elif state == S.HUMAN_RECOVERY and self._recovered:
                self._go(S.HUMAN_CORRECTION, t, n_sent, self.operator_id, "supervisor",
                         "arm back on the plan; human continues the task")
            elif state == S.HUMAN_CORRECTION and iv.t_return_s is not None and not self._returned \
                    and t >= iv.t_return_s - _EPS:
                self._returned = True
                self._go(S.RETURN_PENDING, t, n_sent, self.operator_id, "supervisor", "operator hands back")
            elif state == S.RETURN_PENDING and t >= since + iv.return_latency_s - _EPS:
                self._go(S.POLICY_AUTONOMOUS, t, n_sent, "policy", "supervisor", "policy resumes")
                self.policy_mapper.reset(self._qpos_with_arm(q_sent))
                self.policy_mapper.gripper = grip
                self._policy_since = t
                self.proposer = "policy"
            else:
                break

    def _qpos_with_arm(self, q_arm: np.ndarray) -> np.ndarray:
        qpos = self.data.qpos.copy()
        qpos[self.cell.arm_qpos_adr] = q_arm
        return qpos

    # -- what each owner does ----------------------------------------------------------------------

    def hand(self, t: float, plan: Intent) -> Intent:
        """The operator's hand on the device. Without an intervention it follows the plan, as always."""
        if self.iv is None:
            return plan
        if self.proposer != "human":
            return Intent(plan.pos, plan.rot, grip=False, phase=plan.phase, clutch=False, mode=plan.mode)
        if self._recovered:
            return plan
        if self._recovery is None:
            if not plan.clutch:
                return plan
            # Recovery: from the pose the arm was taken over at, blend back onto the plan.
            c_pos = self.mapper.raw_pos - plan.pos
            c_rot = matrix_to_rotvec(self.mapper.raw_rot @ plan.rot.T)
            self._recovery = [t, 0.0, c_pos, c_rot]
        rc = self._recovery
        # Hand motion made with the clutch open never reaches the arm, so only engaged time counts.
        if plan.clutch:
            rc[1] += t - rc[0]
        rc[0] = t
        _, elapsed, c_pos, c_rot = rc
        left = 1.0 - _min_jerk(elapsed / self.iv.recovery_s)
        if left <= 0.0:
            self._recovered = True
            return plan
        return Intent(plan.pos + left * c_pos, rotvec_to_matrix(left * c_rot) @ plan.rot, grip=plan.grip,
                      phase=plan.phase, clutch=plan.clutch, mode=plan.mode)

    def policy_command(self, t: float):
        """The scripted policy: the operator's plan, off by white noise and a growing drift."""
        iv, plan = self.iv, self.plan
        since = max(iv.policy_drift_start_s, self._policy_since)
        drift = np.asarray(iv.policy_drift_mm_s, float) * 1e-3 * max(t - since, 0.0)
        noise = self.policy_rng.normal(0.0, iv.policy_noise_mm * 1e-3, size=3)
        pm = self.policy_mapper
        pm.raw_pos = plan.pos + drift + noise
        pm.raw_rot = plan.rot
        # Open clutch: the mapper keeps the target set above and only filters it and ramps the gripper.
        pm.ingest(np.zeros(6), BUTTON_GRIP if plan.grip else 0, False, plan.mode, 1.0)
        return pm.map(self.ctl_dt)

    def hold_command(self, measured_q: np.ndarray, grip: float) -> tuple[np.ndarray, float]:
        """Under a stop every command holds the arm where it was measured when the stop took over."""
        if self._hold is None:
            self._hold = (np.asarray(measured_q, float).copy(), float(grip))
        return self._hold[0].copy(), self._hold[1]


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def simulate_episode(
    spec: EpisodeSimSpec,
    mapped_override: Callable[[float, np.ndarray], np.ndarray] | None = None,
) -> SimEpisode:
    """Run one episode. `mapped_override(t, q_mapped) -> q` replaces the mapped joint target before the
    safety projection (a test/fault-injection hook; it changes what is recorded as action.mapped)."""
    start = start_cell(spec)
    robot, cell, d = start.robot, start.cell, start.data
    peg_pos0, peg_quat0 = start.peg_pos0, start.peg_quat0
    m = cell.model
    dt = m.opt.timestep
    div_dev = _divider(spec.device_hz, dt, "device_hz")
    div_ctl = _divider(spec.control_hz, dt, "control_hz")
    div_js = _divider(spec.joint_state_hz, dt, "joint_state_hz")
    div_gr = _divider(spec.gripper_hz, dt, "gripper_hz")
    div_f = _divider(spec.force_hz, dt, "force_hz")
    cam_period = camera_period(m, spec.cameras, spec.camera_fps)
    next_cam = 0.0

    r_wb = quat_to_mat(robot.base_quat)
    operator = plan_operator(spec, robot, cell, d)
    device = TeleopDevice(spec.device, spec.operator, spec.seed)
    mapper = Mapper(cell, spec.mapper, device_dt=1.0 / spec.device_hz)
    mapper.reset(d.qpos)
    fk = ForwardKinematics(spec.robot, spec.scene, spec.peg)
    ctl_dt = 1.0 / spec.control_hz
    safety = SafetyProjection(fk, spec.safety, ctl_dt)
    q0 = cell.arm_qpos(d)
    safety.reset(q0)
    controller = JointController(cell, spec.control_hz, spec.controller_ack_latency_s, spec.controller_stall)
    controller.reset(q0, 0.0)

    renderer = None
    if spec.render and spec.cameras:
        renderer = CameraRig(m, spec.image_height, spec.image_width, spec.render_visual_meshes)

    rec = {k: _Recorder() for k in ("device", "mapped", "sent", "js", "gr", "f", "truth")}
    cam_t: dict[str, list] = {c: [] for c in spec.cameras}
    cam_img: dict[str, list] = {c: [] for c in spec.cameras}

    duration = min(operator.duration_s, spec.max_duration_s)
    timed_out = operator.duration_s > spec.max_duration_s
    n_steps = int(round(duration / dt))
    grasp = GraspWatch(cell, d)
    last_force = 0.0
    max_force = 0.0
    grip_target = 0.0
    effort_idx = cell.arm_dof_adr

    sup = Supervisor()
    auth = _Authority(spec, sup, cell, d, mapper, ctl_dt)
    t_ack: list[float] = []

    i = -1
    while True:
        i += 1
        # A stop still under way when the operator's plan ends is recorded to its end.
        if i > n_steps and not auth.stopping:
            break
        t = i * dt
        mujoco.mj_step1(m, d)
        auth.supervise(t, len(t_ack), grip_target, safety.last_sent)
        sup.check_deadlines(t)

        if i % div_dev == 0:
            intent = operator.intent(t)
            auth.plan = intent
            s = device.sample(t, auth.hand(t, intent))
            rec["device"].add(t=t, axes=s.axes, buttons=s.buttons, clutch=s.clutch, mode=s.mode,
                              conf=s.tracking_confidence)
            mapper.ingest(s.axes, s.buttons, s.clutch, s.mode, s.tracking_confidence)

        # Nothing is sent once the episode is terminated (an E-stop may terminate it directly).
        if i % div_ctl == 0 and not sup.terminated:
            owner = sup.owner
            mc = auth.policy_command(t) if auth.proposer == "policy" else mapper.map(ctl_dt)
            q_prop = mc.joint_target
            if mapped_override is not None:
                q_prop = np.asarray(mapped_override(t, q_prop.copy()), float)
            if owner == "safety":
                # The stop is not a projection of the proposal: it replaces it, so no rejection code.
                q_sent, grip_target = auth.hold_command(cell.arm_qpos(d), grip_target)
                safety.reset(q_sent)
                delta, code = q_sent - q_prop, "none"
            else:
                res = safety.project(q_prop, last_force, cell.arm_qpos(d))
                q_sent, delta, code = res.sent, res.projection_delta, res.rejection_code
                grip_target = mc.gripper_target
            seq = len(t_ack)
            deadline = controller.deadline(t)
            t_ack.append(np.nan)
            sup.note_sent(seq, deadline)
            sup.note_projection(seq, t, code)
            rec["mapped"].add(t=t, pos=mc.tcp_pos, quat=mc.tcp_quat, q=q_prop, g=mc.gripper_target)
            rec["sent"].add(t=t, q=q_sent, g=grip_target, delta=delta, code=code, owner=owner, deadline=deadline)
            for k, ta in controller.submit(seq, t, q_sent, grip_target):
                t_ack[k] = ta
                sup.note_ack(k, ta)
        for k, ta in controller.service(t):
            t_ack[k] = ta
            sup.note_ack(k, ta)

        if i % div_js == 0:
            tcp_w = d.site_xpos[cell.tcp_site]
            tcp_r = d.site_xmat[cell.tcp_site].reshape(3, 3)
            rec["js"].add(t=t, q=cell.arm_qpos(d), v=d.qvel[cell.arm_dof_adr].copy())
            pa = cell.peg_qpos_adr
            rec["truth"].add(t=t, tcp_pos=world_to_base(robot, tcp_w), tcp_quat=matrix_to_quat(r_wb.T @ tcp_r),
                             peg_pos=d.qpos[pa:pa + 3].copy(), peg_quat=d.qpos[pa + 3:pa + 7].copy())
            grasp.update(d)

        if i % div_gr == 0:
            rec["gr"].add(t=t, w=cell.gripper_width(d))

        if renderer is not None and t >= next_cam - 1e-9:
            for cam, frame in renderer.render(d, spec.cameras).items():
                cam_img[cam].append(frame)
                cam_t[cam].append(t)
            next_cam += cam_period

        controller.apply(d)
        mujoco.mj_step2(m, d)

        # Force-level quantities of the state at t (computed by mj_step2 before it integrated).
        if i % div_f == 0:
            wrench = np.concatenate([d.sensor("wrist_force").data, d.sensor("wrist_torque").data])
            rec["f"].add(t=t, w=wrench.copy())
            last_force = tool_contact_force(cell, d)
            max_force = max(max_force, last_force)
            auth.check_force(t, len(t_ack), last_force)
        if i % div_js == 0:
            rec["js"].add(e=d.qfrc_actuator[effort_idx] + d.qfrc_gravcomp[effort_idx])
            rec["truth"].add(fc=last_force)
        if auth.end_requested:
            break

    if renderer is not None:
        renderer.close()
    if auth.end_requested and i != n_steps:
        duration = i * dt
        timed_out = timed_out and i > n_steps

    mujoco.mj_forward(m, d)
    state = evaluate_insertion(cell, d, spec.tolerances)
    grasped = grasp.grasped
    failure = classify_failure(state.success, auth.stop_cause is not None, timed_out, grasped)
    outcome = Outcome(
        success=state.success, peg_depth_m=state.peg_depth_m, lateral_error_m=state.lateral_error_m,
        tilt_deg=state.tilt_deg, failure=failure, max_contact_force_n=float(max_force), grasped=bool(grasped),
        peg_lift_m=float(grasp.peg_lift),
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
            owner=np.asarray(st.cols.get("owner", []), dtype=str), deadline=st.arr("deadline"),
            t_ack=np.asarray(t_ack, float),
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
    t_end = float(max(episode.joint_state.t[-1], episode.sent.t[-1]))
    if not sup.terminated:
        reason = "success" if outcome.success else ("timeout" if outcome.failure == "timeout" else "failure")
        reason = auth.stop_cause or reason
        requester = {"human": spec.operator.operator_id, "policy": "policy"}.get(sup.owner, "supervisor")
        sup.transition(AuthorityState.EPISODE_TERMINATED, requester=requester, approver="supervisor",
                       reason=reason, t=t_end, sent_seq=auth.terminal_seq(len(t_ack)))
    sup.finish()
    episode.authority_transitions = list(sup.transitions)
    episode.safety_events = sup.sorted_events()
    label_rng = np.random.default_rng([spec.seed, 37])
    episode.operator_success = bool(outcome.success) != bool(label_rng.random() < spec.label_disagreement_rate)
    if spec.intervention is not None:
        episode.policy_actions_after_request = policy_actions_after_request(sup.transitions)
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
