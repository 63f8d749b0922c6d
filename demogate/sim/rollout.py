"""Closed-loop rollouts: an action source (a trained policy, a replay, a held pose) drives the simulated cell.

The loop is the teleoperation cell's with the operator, device and mapper replaced by the action source:
physics at the model timestep; at every camera frame (the release's fps is the camera fps) the cameras the
source reads are rendered and it is asked for the action of that frame from an observation built as
convert writes it (``observation.state`` = arm joint positions + gripper width); at every control tick the
latest action is the *mapped proposal*, which goes through the same `SafetyProjection` (limits, force gate)
as teleoperation and then the same `JointController`. When the projection's force gate fires (measured tool
contact force above `SafetyLimits.force_limit_n`), the robot's protective stop ends the trial: nobody is at
the device to back off, as a teleoperator would (`RolloutSettings.stop_on_force_limit`; the spec's own
`protective_stop_force_n`, when set, trips it too, as in teleoperation).

A trial ends when the peg has satisfied the task card's success tolerances for `success_hold_s` (the
card's "peg released inside the hole"), on a protective stop, or when `max_duration_s` has elapsed.

Failure taxonomy (`schemas.common.TaskFailure`), first match wins:

1. ``safety_stop``: the protective stop ended the trial;
2. ``unsatisfied_contact``: a contact pair the task card's ``allowed_contact`` list does not name was seen
   (finger-table, finger-fixture, arm-anything...), even if the peg ended in the hole: the card's success
   includes its contact constraint;
3. ``grasp_miss``: the peg was never grasped (pinched and lifted, as for demonstrations);
4. ``insertion_jam``: grasped and brought to the fixture (peg-fixture contact), not inserted in time;
5. ``timeout``: grasped but never brought to the fixture before the time ran out.

Assisted trials: with `RolloutSettings.assist_after_s` set, a policy that has not grasped the peg by then
hands over to the scripted operator (the teleoperation sim's `ScriptedOperator`, device and mapper), which
plans the task afresh from the current pose; its commands take the same safety projection and the trial
counts as assisted. Off by default.
"""

from __future__ import annotations

import itertools
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demogate.sim.controller import JointController  # noqa: E402
from demogate.sim.episode import (  # noqa: E402
    CameraRig,
    CellStart,
    EpisodeSimSpec,
    GraspWatch,
    _divider,
    camera_period,
    plan_operator,
    start_cell,
)
from demogate.sim.evaluator import (  # noqa: E402
    contact_pairs,
    disallowed_contacts,
    evaluate_insertion,
    geom_contact_categories,
    tool_contact_force,
)
from demogate.sim.kinematics import ForwardKinematics  # noqa: E402
from demogate.sim.mapper import Mapper  # noqa: E402
from demogate.sim.operator import TeleopDevice  # noqa: E402
from demogate.sim.safety import REJECTION_CODES, SafetyProjection  # noqa: E402
from demogate.sim.scene import PegSpec, SceneSpec  # noqa: E402
from demogate.timing import span  # noqa: E402
from schemas.common import TaskFailure  # noqa: E402
from schemas.metrics import ClosedLoopCondition, ClosedLoopMetrics, ClosedLoopTrial  # noqa: E402

DEFAULT_ALLOWED_CONTACT = ("finger-peg", "peg-fixture", "peg-table")
# Salt of the rollout seed stream: trials never reuse a capture seed (see `trial_seeds`).
_ROLLOUT_SEED_SALT = 0x5E110


@dataclass(frozen=True)
class PolicyObservation:
    t: float  # simulation time of the frame, s
    frame: int  # frame index from the trial's start
    state: np.ndarray  # arm joint positions (rad) + gripper width (m): observation.state as convert writes it
    images: dict[str, np.ndarray]  # camera name -> uint8 (H, W, 3), only the cameras the source reads


class ActionSource(Protocol):
    """Anything that turns observations into sent-action proposals, one per camera frame."""

    cameras: tuple[str, ...]  # cameras to render for it (empty: none are rendered)
    queries: int  # model forward passes since the last reset

    def reset(self, seed: int) -> None: ...

    def needs_images(self, frame: int) -> bool:
        """Whether `act` looks at this frame's images (frames it ignores are not rendered)."""
        ...

    def act(self, obs: PolicyObservation) -> np.ndarray:
        """Joint targets (rad) + gripper target (0 open .. 1 closed): the layout of the release's ``action``."""
        ...


@dataclass(frozen=True)
class RolloutSettings:
    allowed_contact: tuple[str, ...] = DEFAULT_ALLOWED_CONTACT  # the task card's list
    # The projection's force gate trips the protective stop; False: it only projects, as under teleoperation.
    stop_on_force_limit: bool = True
    success_hold_s: float = 0.5  # success must hold this long (peg released and settled) to end early
    assist_after_s: float | None = None  # None: never assisted


@dataclass
class TrialResult:
    seed: int
    object_instance: str
    scene_id: str
    initial_state_bin: int
    success: bool
    assisted: bool
    failure: str | None
    duration_s: float
    peg_depth_m: float
    lateral_error_m: float
    tilt_deg: float
    max_contact_force_n: float
    grasped: bool
    contacts_seen: list[str]
    disallowed_contacts: list[str]
    policy_queries: int
    proposal_t: np.ndarray  # (P,) control-tick times of the policy's proposals
    proposals: np.ndarray  # (P, n_joints + 1) proposed joint targets + gripper target
    sent: np.ndarray  # (P, n_joints + 1) what the projection let through
    rejection_codes: list[str]  # (P,) the projection's code per proposal
    assist_t: float | None = None
    stop_t: float | None = None
    frames: int = 0  # camera frames the source was asked about
    rendered: int = 0  # frames actually rendered (those the source looked at)

    @property
    def projected(self) -> int:
        return sum(code != "none" for code in self.rejection_codes)

    def rejection_counts(self) -> dict[str, int]:
        counts = Counter(self.rejection_codes)
        return {code: int(counts.get(code, 0)) for code in REJECTION_CODES}

    def to_record(self, condition: str, trial: int) -> ClosedLoopTrial:
        return ClosedLoopTrial(
            condition=condition, trial=trial, seed=self.seed, object_instance=self.object_instance,
            scene_id=self.scene_id, initial_state_bin=self.initial_state_bin, success=self.success,
            assisted=self.assisted, failure=None if self.failure is None else TaskFailure(self.failure),
            duration_s=self.duration_s, peg_depth_mm=self.peg_depth_m * 1e3,
            lateral_error_mm=self.lateral_error_m * 1e3, tilt_deg=self.tilt_deg,
            max_contact_force_n=self.max_contact_force_n, grasped=self.grasped,
            disallowed_contacts=list(self.disallowed_contacts), policy_queries=self.policy_queries,
            proposals=len(self.rejection_codes), projected=self.projected,
            rejection_codes=self.rejection_counts(),
        )


def classify_trial(stopped: bool, disallowed: bool, success: bool, grasped: bool,
                   reached_fixture: bool) -> str | None:
    """The trial's failure mode by the precedence in the module docstring; None on success."""
    if stopped:
        return "safety_stop"
    if disallowed:
        return "unsatisfied_contact"
    if success:
        return None
    if not grasped:
        return "grasp_miss"
    if reached_fixture:
        return "insertion_jam"
    return "timeout"


class _Takeover:
    """The scripted operator taking over from the pose the policy left: device -> mapper -> proposal."""

    def __init__(self, spec: EpisodeSimSpec, start: CellStart, t0: float, q_sent: np.ndarray, gripper: float):
        self.t0 = t0
        self.operator = plan_operator(spec, start.robot, start.cell, start.data)
        self.device = TeleopDevice(spec.device, spec.operator, spec.seed)
        self.mapper = Mapper(start.cell, spec.mapper, device_dt=1.0 / spec.device_hz)
        # The mapping starts from the last sent target, so the handover cannot make the command jump.
        qpos = start.data.qpos.copy()
        qpos[start.cell.arm_qpos_adr] = q_sent
        self.mapper.reset(qpos)
        self.mapper.gripper = gripper

    def sample_device(self, t: float) -> None:
        tau = t - self.t0
        s = self.device.sample(tau, self.operator.intent(tau))
        self.mapper.ingest(s.axes, s.buttons, s.clutch, s.mode, s.tracking_confidence)

    def propose(self, control_dt: float) -> tuple[np.ndarray, float]:
        mc = self.mapper.map(control_dt)
        return mc.joint_target, float(mc.gripper_target)


def run_trial(spec: EpisodeSimSpec, source: ActionSource, settings: RolloutSettings | None = None) -> TrialResult:
    """One closed-loop trial of `source` in the cell `spec` describes (robot, scene, peg, bin, seed, rates,
    image size, safety limits, task tolerances, max duration). `spec.operator` only matters when assisted;
    the spec's scripted incidents (intervention, controller stall, E-stop, safeguard stop) are not played."""
    settings = settings or RolloutSettings()
    start = start_cell(spec)
    cell, d = start.cell, start.data
    m = cell.model
    dt = m.opt.timestep
    div_ctl = _divider(spec.control_hz, dt, "control_hz")
    div_f = _divider(spec.force_hz, dt, "force_hz")
    div_js = _divider(spec.joint_state_hz, dt, "joint_state_hz")
    div_dev = _divider(spec.device_hz, dt, "device_hz")
    cameras = tuple(source.cameras)
    cam_period = camera_period(m, cameras, spec.camera_fps)
    n_joints = start.robot.n_joints
    fk = ForwardKinematics(spec.robot, spec.scene, spec.peg)
    ctl_dt = 1.0 / spec.control_hz
    safety = SafetyProjection(fk, spec.safety, ctl_dt)
    q0 = cell.arm_qpos(d)
    safety.reset(q0)
    controller = JointController(cell, spec.control_hz, spec.controller_ack_latency_s)
    controller.reset(q0, 0.0)
    rig = CameraRig(m, spec.image_height, spec.image_width, spec.render_visual_meshes) if cameras else None
    categories = geom_contact_categories(cell)
    grasp = GraspWatch(cell, d)

    source.reset(spec.seed)
    n_steps = int(round(spec.max_duration_s / dt))
    action: np.ndarray | None = None
    takeover: _Takeover | None = None
    seen: set[str] = set()
    prop_t: list[float] = []
    proposals: list[np.ndarray] = []
    sent: list[np.ndarray] = []
    codes: list[str] = []
    frame, next_cam, rendered = 0, 0.0, 0
    last_force = max_force = 0.0
    gripper_target = 0.0
    success_since: float | None = None
    stop_t: float | None = None
    seq = 0
    t = 0.0
    try:
        for i in range(n_steps + 1):
            t = i * dt
            mujoco.mj_step1(m, d)
            if t >= next_cam - 1e-9:
                if takeover is None:
                    images = {}
                    if rig is not None and source.needs_images(frame):
                        with span("simulate_render"):
                            images = rig.render(d, cameras)
                        rendered += 1
                    state = np.append(cell.arm_qpos(d), cell.gripper_width(d))
                    action = _checked_action(source.act(PolicyObservation(t, frame, state, images)), n_joints)
                frame += 1
                next_cam += cam_period
                if evaluate_insertion(cell, d, spec.tolerances).success:
                    success_since = t if success_since is None else success_since
                    if t - success_since >= settings.success_hold_s - 1e-9:
                        break
                else:
                    success_since = None
            if (settings.assist_after_s is not None and takeover is None and t >= settings.assist_after_s - 1e-9
                    and not grasp.grasped):
                takeover = _Takeover(spec, start, t, safety.last_sent, gripper_target)
            if takeover is not None and i % div_dev == 0:
                takeover.sample_device(t)
            if i % div_ctl == 0:
                if takeover is not None:
                    q_prop, g_prop = takeover.propose(ctl_dt)
                else:
                    q_prop, g_prop = action[:n_joints], float(action[n_joints])
                res = safety.project(q_prop, last_force, cell.arm_qpos(d))
                # The gripper command is a fraction closed; the projection only guards the arm.
                gripper_target = float(np.clip(g_prop, 0.0, 1.0))
                if takeover is None:
                    prop_t.append(t)
                    proposals.append(np.append(q_prop, g_prop))
                    sent.append(np.append(res.sent, gripper_target))
                    codes.append(res.rejection_code)
                if res.rejection_code == "force" and settings.stop_on_force_limit:
                    stop_t = t
                    break
                controller.submit(seq, t, res.sent, gripper_target)
                seq += 1
            controller.service(t)
            if i % div_js == 0:
                grasp.update(d)
                seen |= contact_pairs(cell, d, categories)
            controller.apply(d)
            mujoco.mj_step2(m, d)
            if i % div_f == 0:
                last_force = tool_contact_force(cell, d)
                max_force = max(max_force, last_force)
                if spec.protective_stop_force_n is not None and last_force > spec.protective_stop_force_n:
                    stop_t = t
                    break
    finally:
        if rig is not None:
            rig.close()

    mujoco.mj_forward(m, d)
    state = evaluate_insertion(cell, d, spec.tolerances)
    bad = disallowed_contacts(seen, settings.allowed_contact)
    failure = classify_trial(stop_t is not None, bool(bad), state.success, grasp.grasped, "peg-fixture" in seen)
    width = n_joints + 1
    return TrialResult(
        seed=spec.seed, object_instance=spec.peg.instance_id, scene_id=spec.scene.scene_id,
        initial_state_bin=spec.initial_state_bin, success=failure is None, assisted=takeover is not None,
        failure=failure, duration_s=float(t), peg_depth_m=state.peg_depth_m, lateral_error_m=state.lateral_error_m,
        tilt_deg=state.tilt_deg, max_contact_force_n=float(max_force), grasped=bool(grasp.grasped),
        contacts_seen=sorted(seen), disallowed_contacts=bad, policy_queries=int(source.queries),
        proposal_t=np.asarray(prop_t, float), proposals=np.asarray(proposals, float).reshape(-1, width),
        sent=np.asarray(sent, float).reshape(-1, width), rejection_codes=codes,
        assist_t=None if takeover is None else takeover.t0, stop_t=stop_t, frames=frame,
        rendered=rendered,
    )


def _checked_action(action, n_joints: int) -> np.ndarray:
    a = np.asarray(action, float).reshape(-1)
    if a.shape != (n_joints + 1,):
        raise ValueError(f"action source gave {a.shape[0]} values; the cell takes {n_joints} joints + gripper")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action source gave a non-finite action {a.tolist()}")
    return a


# ------------------------------------------------------------------------------------------------------
# Conditions: N trials each over layouts and object instances
# ------------------------------------------------------------------------------------------------------


@dataclass
class RolloutCondition:
    """One evaluated condition: which source runs, on which objects and scenes, how many trials."""

    name: str
    policy_split: str  # the split question whose checkpoint the source runs
    source: ActionSource
    object_instances: Sequence[PegSpec]
    scenes: Sequence[SceneSpec]
    initial_state_bins: Sequence[int] = (0,)
    trials: int = 15
    settings: RolloutSettings = field(default_factory=RolloutSettings)

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"condition {self.name!r}: trials must be >= 1")
        if not self.object_instances or not self.scenes or not self.initial_state_bins:
            raise ValueError(f"condition {self.name!r}: needs object instances, scenes and initial-state bins")


def trial_seeds(base_seed: int, condition_index: int, n: int, exclude: set[int] | frozenset[int] = frozenset()
                ) -> list[int]:
    """Peg-jitter seeds of one condition's trials: a stream of its own, skipping every seed in `exclude`
    (the capture seeds), so no trial replays a recorded layout."""
    seeds: list[int] = []
    k = 0
    while len(seeds) < n:
        s = int(np.random.SeedSequence([base_seed, _ROLLOUT_SEED_SALT, condition_index, k]).generate_state(1)[0])
        k += 1
        if s not in exclude and s not in seeds:
            seeds.append(s)
    return seeds


def trial_specs(base: EpisodeSimSpec, condition: RolloutCondition, seeds: Sequence[int]) -> list[EpisodeSimSpec]:
    """Trial k's cell: scenes, object instances and initial-state bins cycled in turn (every layout
    before any repeats), the peg jittered inside its bin by seed k."""
    layouts = list(itertools.product(condition.scenes, condition.object_instances, condition.initial_state_bins))
    return [
        replace(base, scene=scene, peg=peg, initial_state_bin=int(state_bin), seed=int(seed))
        for (scene, peg, state_bin), seed in zip(itertools.cycle(layouts), seeds)
    ]


def summarise(condition: RolloutCondition, trials: Sequence[ClosedLoopTrial]) -> ClosedLoopCondition:
    failures = Counter(t.failure for t in trials if t.failure is not None)
    proposals = sum(t.proposals for t in trials)
    unassisted = sum(t.success and not t.assisted for t in trials)
    return ClosedLoopCondition(
        condition=condition.name, policy_split=condition.policy_split,
        object_instances=sorted({p.instance_id for p in condition.object_instances}),
        scene_ids=sorted({s.scene_id for s in condition.scenes}), trials=len(trials),
        success_unassisted=int(unassisted), success_assisted=int(sum(t.success and t.assisted for t in trials)),
        success_rate_unassisted=unassisted / len(trials) if trials else 0.0,
        failures={f: int(failures.get(f, 0)) for f in TaskFailure},
        projected_fraction=sum(t.projected for t in trials) / proposals if proposals else 0.0,
    )


def run_conditions(
    conditions: Sequence[RolloutCondition],
    base_spec: EpisodeSimSpec,
    execution: str,
    base_seed: int,
    capture_seeds: set[int] | frozenset[int] = frozenset(),
    stage: str = "evaluate",
) -> tuple[ClosedLoopMetrics, list[ClosedLoopTrial]]:
    """Run every condition's trials (one progress line per trial on stderr) and summarise them.

    `base_spec` carries what all trials share (robot, rates, image size, safety limits, tolerances,
    max duration); each trial replaces scene, peg, initial-state bin and seed (`trial_specs`)."""
    from demogate.stage import progress

    if len({c.name for c in conditions}) != len(conditions):
        raise ValueError("condition names must be distinct")
    total = sum(c.trials for c in conditions)
    records: list[ClosedLoopTrial] = []
    summaries: dict[str, ClosedLoopCondition] = {}
    done = 0
    for ci, condition in enumerate(conditions):
        seeds = trial_seeds(base_seed, ci, condition.trials, frozenset(capture_seeds))
        mine = []
        for k, spec in enumerate(trial_specs(base_spec, condition, seeds)):
            result = run_trial(spec, condition.source, condition.settings)
            record = result.to_record(condition.name, k)
            mine.append(record)
            done += 1
            outcome = "success" if record.success else record.failure.value
            progress(stage, done, total, f"closed loop {condition.name} trial {k}: {outcome}"
                     f"{' (assisted)' if record.assisted else ''} in {record.duration_s:.1f} s")
        records.extend(mine)
        summaries[condition.name] = summarise(condition, mine)
    metrics = ClosedLoopMetrics(execution=execution, max_duration_s=base_spec.max_duration_s, conditions=summaries)
    return metrics, records
