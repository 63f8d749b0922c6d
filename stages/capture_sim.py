"""capture_sim: a simulated teleoperation cell produces a raw session, plus its ground truth apart.

Operators x object instances x repetitions are demonstrated in MuJoCo through
device -> mapper (mink IK) -> safety projection -> controller; the recorder stamps
every stream on its own clock and writes the raw session. Each collection block
(one per operator and scene) is a calibration epoch: the scene camera is remounted
(a few mm / a fraction of a degree off its drawing) and the wrist camera's bracket
re-seated (its hand-eye off by about a millimetre), and both then creep slowly; the
block opens with calibration captures (free-held board for intrinsics, a surveyed
fixture board for the scene camera's extrinsics and the wrist camera's hand-eye) and a
drift probe of each camera, and closes with a second pair of probes. Ground truth (true clocks, camera poses,
physical outcome) goes to a separate directory that no pipeline stage reads.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import time
import uuid as uuidlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, field_validator, model_validator

from demogate.errors import InputError
from demogate.executor import ExecutorConfig, map_tasks
from demogate.faults import faults_for_episode
from demogate.io import write_json, write_model
from demogate.recorder import RECORDER_VERSION, CameraRegime, ClockTruth, EpisodeContext, record_episode
from demogate.video import encode_video
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.timing import recording, record_task_spans, span
from schemas.common import StrictModel
from schemas.config import RobotConfig, TaskCard
from schemas.faults import FaultSpec
from schemas.raw import BoardFixture, CalibrationCapture, CollectionBlock, SafetyLimitsRecord, SessionRecord

OUT = Path("data/capture")
TRUTH = Path("data/capture_truth")
SUMMARY = Path("summaries/capture_sim.json")
UUID_NAMESPACE = uuidlib.UUID("6f1c2a52-3a8e-4c55-9a43-5f0c1d7e9b10")


class OperatorHabits(StrictModel):
    speed_scale: float = Field(gt=0)
    tremor_mm: float = Field(ge=0)
    overshoot_mm: float = Field(ge=0)
    hesitation_s: float = Field(ge=0)
    perception_noise_mm: float = Field(0.4, ge=0, description="error of what the operator sees, 1 sigma")
    reclutch_in_transport: bool = Field(True, description="releases and re-grabs the clutch mid-transport")


class Rates(StrictModel):
    device: float = Field(gt=0)
    control: float = Field(gt=0)
    joint_state: float = Field(gt=0)
    gripper: float = Field(gt=0)
    force: float = Field(gt=0)
    camera: float = Field(gt=0)


class ImageSize(StrictModel):
    width: int = Field(ge=16)
    height: int = Field(ge=16)


class CameraRegimeConfig(StrictModel):
    name: str
    drop_probability: float = Field(ge=0, lt=1)
    transport_ms: float = Field(ge=0)
    transport_jitter_ms: float = Field(ge=0)
    exposure_ms: float = Field(gt=0)
    burst_probability: float = Field(ge=0, lt=1)
    burst_max_frames: int = Field(ge=1)
    reorder_probability: float = Field(ge=0, lt=1)
    duplicate_probability: float = Field(ge=0, lt=1)
    decode_ms: float = Field(ge=0, description="mean driver decode delay after delivery")
    decode_jitter_ms: float = Field(ge=0, description="mean of the exponential decode-delay tail")


class ClockConfig(StrictModel):
    offset_s: float
    drift_ppm: float
    probe_sigma_s: float = Field(gt=0)
    unmodelled_offset_s: float = 0.0
    jump_at_s: float | None = None
    jump_s: float = 0.0


class BoardConfig(StrictModel):
    inner_corners: tuple[int, int]
    square_m: float = Field(gt=0)

    @field_validator("inner_corners")
    @classmethod
    def _asymmetric(cls, v: tuple[int, int]) -> tuple[int, int]:
        from demogate.calibration import board_is_asymmetric

        # On a board that looks the same after a half turn, the corner order (and so the camera pose
        # against a fixture) is ambiguous; an odd sum of inner corners breaks the symmetry.
        if not board_is_asymmetric(v):
            raise ValueError(f"{list(v)} gives a half-turn symmetric board; use an odd sum, e.g. [7, 4]")
        return v


class FixtureConfig(StrictModel):
    """The surveyed stand the board sits on for extrinsics, hand-eye and drift probes."""

    fixture_id: str
    version: str
    centre_m: tuple[float, float, float] = Field(description="board centre, world frame")
    tilt_deg: float = Field(ge=-60, le=60, description="face turned from straight up toward +x")
    yaw_deg: float = 0.0


class LooseMountConfig(StrictModel):
    """A block whose camera mount creeps far faster than usual (a loose clamp): the drift fault."""

    block: int = Field(ge=0, description="block index in plan order")
    drift_mm_per_min: float = Field(ge=0)
    drift_deg_per_min: float = Field(ge=0)


class CameraMountConfig(StrictModel):
    """Where a camera really is: a new mount offset every block, then a slow drift within it. The scene
    camera's offset is taken in the world, the wrist camera's in the tool (tcp) frame: its hand-eye."""

    offset_mm: float = Field(ge=0, description="std per axis of the mount position error, redrawn each block")
    offset_deg: float = Field(ge=0, description="std per axis of the mount rotation error, redrawn each block")
    drift_mm_per_min: float = Field(ge=0, description="camera-centre creep within a block (thermal, sag, slip)")
    drift_deg_per_min: float = Field(ge=0)
    loose_blocks: list[LooseMountConfig] = Field(default_factory=list)


class CalibrationCaptureConfig(StrictModel):
    board: BoardConfig
    board_views: int = Field(ge=3, description="free-board views for the scene camera's intrinsics")
    probe_views: int = Field(ge=1, description="frames of the fixture board per drift probe")
    capture_scale: int = Field(ge=1, le=10, description="calibration images at this multiple of the stream "
                                                        "resolution: the sensor's native resolution")
    pixel_noise: float = Field(ge=0, le=20, description="sensor noise on calibration images, std in 8-bit DN")
    fixture: FixtureConfig
    fixture_views: int = Field(ge=1, description="frames of the fixture board for the scene camera's extrinsics")
    hand_eye_views: int = Field(ge=3, description="arm poses with the wrist camera viewing the fixture")
    wrist_probe_views: int = Field(ge=1, description="arm poses per wrist drift probe: the first hand-eye poses, "
                                                     "revisited")
    mount: CameraMountConfig = Field(description="the scene camera's mount")
    wrist_mount: CameraMountConfig = Field(description="the wrist camera's bracket on the gripper")

    @model_validator(mode="after")
    def _probe_poses_are_known(self) -> "CalibrationCaptureConfig":
        if self.wrist_probe_views > self.hand_eye_views:
            raise ValueError(f"capture.calibration.wrist_probe_views: {self.wrist_probe_views} probe poses, but only "
                             f"{self.hand_eye_views} hand-eye poses are planned to revisit")
        return self


class InterventionConfig(StrictModel):
    """A scripted human-in-the-loop episode (seed 000 4.3): a drifting policy, handoff, recovery, correction."""

    t_request_s: float = Field(6.4, gt=0)
    requester: Literal["supervisor", "operator"] = "supervisor"
    handoff_latency_s: float = Field(0.06, ge=0)
    recovery_s: float = Field(1.0, gt=0)
    t_return_s: float | None = 13.3
    return_latency_s: float = Field(0.1, ge=0)
    policy_noise_mm: float = Field(0.5, ge=0)
    policy_drift_mm_s: tuple[float, float, float] = (0.0, 12.0, 0.0)
    policy_drift_start_s: float = Field(5.0, ge=0)


class ScenarioConfig(StrictModel):
    """Scripted events of one episode, addressed by its position in the session plan (0-based)."""

    episode: int = Field(ge=0)
    intervention: InterventionConfig | None = None
    controller_stall: tuple[float, float] | None = Field(None, description="(t_start, duration) s")
    protective_stop_force_n: float | None = Field(None, gt=0)
    protective_stop_at_s: float | None = Field(None, gt=0)
    estop_at_s: float | None = Field(None, gt=0)


class BoundedBlockConfig(StrictModel):
    """Gate C's bounded teleoperation: the session's first block runs under reduced limits."""

    enabled: bool
    workspace_min_m: tuple[float, float, float]
    workspace_max_m: tuple[float, float, float]
    velocity_scale: float = Field(gt=0, le=1)


class CaptureConfig(StrictModel):
    seed: int
    session_id: str
    scene_ids: list[str] = Field(min_length=1)
    # Habits of every operator the cell knows; `roster` picks who collects in this session. Two keys
    # because Hydra merges dicts: an experiment can shrink a list, not delete dictionary entries.
    operators: dict[str, OperatorHabits] = Field(min_length=1)
    roster: list[str] = Field(min_length=1, description="operators collecting this session, in block order")
    object_instances: list[str] = Field(min_length=1)
    initial_state_bins: list[str] = Field(min_length=1)
    episodes_per_cell: int = Field(ge=1)
    rates_hz: Rates
    image: ImageSize
    camera_regime: CameraRegimeConfig
    clocks: dict[str, ClockConfig]
    transport_ms: dict[str, float]
    calibration: CalibrationCaptureConfig
    label_disagreement_rate: float = Field(ge=0, le=1)
    bounded_first_block: BoundedBlockConfig
    scenarios: list[ScenarioConfig]
    faults: list[FaultSpec] = Field(description="defects injected into what the recorder writes; see schemas/faults.py")


class SessionParams(StrictModel):
    """What the session is: enough to plan its episodes and build their simulator specs (evaluate does)."""

    robot: RobotConfig
    task: TaskCard
    capture: CaptureConfig

    @model_validator(mode="after")
    def _consistent(self) -> "SessionParams":
        """Cross-section checks; each error names the key a person has to fix."""
        from demogate.sim.scene import INITIAL_STATE_BINS, PHYSICS_TIMESTEP_S, SCENES

        cap = self.capture
        physics_hz = 1.0 / PHYSICS_TIMESTEP_S
        for key, rate in cap.rates_hz.model_dump().items():
            if rate > physics_hz:
                raise ValueError(f"capture.rates_hz.{key}: {rate} Hz is above the physics rate {physics_hz:.0f} Hz")
        unknown = [o for o in cap.object_instances if o not in self.task.object_instances]
        if unknown:
            raise ValueError(f"capture.object_instances: {unknown} not in the task card's object_instances")
        unknown_scenes = [s for s in cap.scene_ids if s not in SCENES]
        if unknown_scenes:
            raise ValueError(f"capture.scene_ids: {unknown_scenes} not among {sorted(SCENES)}")
        unknown_bins = [b for b in cap.initial_state_bins if b not in self.task.initial_state_bins]
        if unknown_bins:
            raise ValueError(f"capture.initial_state_bins: {unknown_bins} not in task.initial_state_bins")
        bad_bins = [k for k, v in self.task.initial_state_bins.items() if not 0 <= v < len(INITIAL_STATE_BINS)]
        if bad_bins:
            raise ValueError(f"task.initial_state_bins: {bad_bins} outside the simulator's {len(INITIAL_STATE_BINS)} bins")
        unknown_ops = [o for o in cap.roster if o not in cap.operators]
        if unknown_ops:
            raise ValueError(f"capture.roster: {unknown_ops} have no habits in capture.operators")
        if len(set(cap.roster)) != len(cap.roster):
            raise ValueError(f"capture.roster: {cap.roster} lists an operator twice")
        n_episodes = (len(cap.roster) * len(cap.scene_ids) * len(cap.object_instances)
                      * len(cap.initial_state_bins) * cap.episodes_per_cell)
        beyond = [sc.episode for sc in [*cap.scenarios, *cap.faults] if sc.episode >= n_episodes]
        if beyond:
            raise ValueError(f"capture.scenarios/faults: episode(s) {beyond} beyond the plan's {n_episodes} episodes")
        n_blocks = len(cap.roster) * len(cap.scene_ids)
        for key in ("mount", "wrist_mount"):
            loose = [m.block for m in getattr(cap.calibration, key).loose_blocks if m.block >= n_blocks]
            if loose:
                raise ValueError(f"capture.calibration.{key}.loose_blocks: block(s) {loose} beyond the plan's "
                                 f"{n_blocks} blocks")
        missing_clocks = {"device", "controller", "gripper", "ft_sensor", "camera_wrist", "camera_scene"} - set(cap.clocks)
        if missing_clocks:
            raise ValueError(f"capture.clocks: missing {sorted(missing_clocks)}")
        return self


class CaptureParams(SessionParams):
    """The session and the executor that captures it (per-episode tasks; outputs do not depend on it)."""

    executor: ExecutorConfig


def plan_episodes(params: SessionParams) -> list[dict]:
    """Deterministic plan: one collection block per operator and scene (a new scene means a new
    camera setup, hence a new calibration epoch); UUIDs derive from the session and the cell."""
    cap = params.capture
    plan = []
    for b, (operator_id, scene_id) in enumerate(itertools.product(cap.roster, cap.scene_ids)):
        index = 0
        for obj, state_bin, rep in itertools.product(cap.object_instances, cap.initial_state_bins,
                                                     range(cap.episodes_per_cell)):
            uuid = str(uuidlib.uuid5(UUID_NAMESPACE, f"{cap.session_id}/{operator_id}/{scene_id}/{obj}/{state_bin}/{rep}"))
            plan.append({"uuid": uuid, "block_id": f"block_{b:02d}_{operator_id}_{scene_id}", "block": b,
                         "index": index, "position": len(plan), "operator_id": operator_id, "scene": scene_id,
                         "object": obj, "bin": state_bin, "seed": cap.seed * 1000 + len(plan)})
            index += 1
    return plan


def safety_limits(params: SessionParams, item: dict) -> SafetyLimitsRecord:
    """The limits in force for this episode: the robot's, or the reduced ones of a bounded first block."""
    robot, bounded = params.robot.safety, params.capture.bounded_first_block
    if bounded.enabled and item["block"] == 0:
        return SafetyLimitsRecord(workspace_min_m=bounded.workspace_min_m, workspace_max_m=bounded.workspace_max_m,
                                  velocity_scale=bounded.velocity_scale, force_limit_n=robot.force_limit_n,
                                  bounded=True)
    return SafetyLimitsRecord(workspace_min_m=robot.workspace_min_m, workspace_max_m=robot.workspace_max_m,
                              velocity_scale=robot.velocity_scale, force_limit_n=robot.force_limit_n, bounded=False)


def sim_spec(params: SessionParams, item: dict, scene_camera: np.ndarray | None = None,
             wrist_camera: np.ndarray | None = None):
    """Translate params (robot, task card, capture) into the simulator's episode spec.

    `scene_camera` is the scene camera's true T_world_camera for this episode (see `SceneCameraMount`),
    `wrist_camera` the wrist camera's true T_tcp_camera (`WristCameraMount`); None renders a camera at its
    designed pose."""
    import dataclasses

    from demogate.sim.board import mujoco_camera_mount
    from demogate.sim.episode import EpisodeSimSpec
    from demogate.sim.evaluator import InsertionTolerances
    from demogate.sim.operator import OperatorSpec
    from demogate.sim.safety import SafetyLimits
    from demogate.sim.scene import SCENES, PegSpec, get_robot, tcp_in_gripper_root

    cap, task, robot = params.capture, params.task, params.robot
    peg = task.object_instances[item["object"]]
    limits = safety_limits(params, item)
    scene = SCENES[item["scene"]]
    if scene_camera is not None:
        scene = dataclasses.replace(scene, scene_camera_mount=mujoco_camera_mount(scene_camera))
    if wrist_camera is not None:
        T_root_camera = tcp_in_gripper_root(get_robot(robot.name)) @ np.asarray(wrist_camera, float)
        scene = dataclasses.replace(scene, wrist_camera_mount=mujoco_camera_mount(T_root_camera))
    rates = cap.rates_hz
    return EpisodeSimSpec(
        robot=robot.name,
        operator=OperatorSpec(operator_id=item["operator_id"], **cap.operators[item["operator_id"]].model_dump()),
        peg=PegSpec(instance_id=item["object"], shape="box" if peg.shape == "square" else "cylinder",
                    size_m=peg.size_mm * 1e-3, height_m=peg.height_mm * 1e-3, mass_kg=peg.mass_kg,
                    rgba=tuple(peg.rgba)),
        scene=scene, seed=item["seed"], initial_state_bin=task.initial_state_bins[item["bin"]],
        device_hz=rates.device, control_hz=rates.control, joint_state_hz=rates.joint_state, gripper_hz=rates.gripper,
        force_hz=rates.force, camera_fps=rates.camera, image_height=cap.image.height, image_width=cap.image.width,
        max_duration_s=task.termination.max_duration_s,
        safety=SafetyLimits(workspace_min_m=tuple(limits.workspace_min_m), workspace_max_m=tuple(limits.workspace_max_m),
                            velocity_scale=limits.velocity_scale, force_limit_n=limits.force_limit_n),
        label_disagreement_rate=cap.label_disagreement_rate,
        **scenario_fields(cap, item["position"]),
        tolerances=InsertionTolerances(min_depth_m=task.success.min_depth_mm * 1e-3,
                                       max_lateral_m=task.success.max_lateral_mm * 1e-3,
                                       max_tilt_deg=task.success.max_tilt_deg),
    )


def scenario_fields(cap: CaptureConfig, position: int) -> dict:
    """EpisodeSimSpec fields of the scripted events planned for this episode (none by default)."""
    from demogate.sim.supervisor import InterventionSpec

    fields: dict = {}
    for scenario in (sc for sc in cap.scenarios if sc.episode == position):
        if scenario.intervention is not None:
            fields["intervention"] = InterventionSpec(**scenario.intervention.model_dump())
        for key in ("controller_stall", "protective_stop_force_n", "protective_stop_at_s", "estop_at_s"):
            if getattr(scenario, key) is not None:
                fields[key] = getattr(scenario, key)
    return fields


def episode_context(params: SessionParams, item: dict, t_host_start: float) -> EpisodeContext:
    cap = params.capture
    return EpisodeContext(
        episode_uuid=item["uuid"], session_id=cap.session_id, block_id=item["block_id"],
        index_in_block=item["index"], operator_id=item["operator_id"], object_instance=item["object"],
        scene_id=item["scene"], task_card_version=params.task.card_version, initial_state_bin=item["bin"],
        safety_limits=safety_limits(params, item),
        faults=tuple(faults_for_episode(cap.faults, item["position"])),
        t_host_start=t_host_start, rates_hz=cap.rates_hz.model_dump(),
        clocks={k: ClockTruth(**v.model_dump()) for k, v in cap.clocks.items()},
        transport_ms=cap.transport_ms, camera_regime=CameraRegime(**cap.camera_regime.model_dump()),
        seed=item["seed"] + 1,
    )


def record(params: SessionParams, item: dict, t_host_start: float, sim, out_dir: Path, encode=encode_video) -> dict:
    truth = record_episode(sim, episode_context(params, item, t_host_start), out_dir / "episodes" / item["uuid"],
                           encode)
    truth["duration_s"] = float(sim.joint_state.t[-1])
    # True object and tool poses at 10 Hz: what accuracy checks compare estimates against.
    poses = sim.truth
    step = max(1, int(round(len(poses.t) / max(poses.t[-1], 1e-9) / 10.0)))
    truth["poses"] = {"t": poses.t[::step].round(4).tolist(), "peg_pos_world": poses.peg_pos[::step].round(5).tolist(),
                      "peg_quat_world": poses.peg_quat[::step].round(6).tolist(),
                      "tcp_pos_base": poses.tcp_pos[::step].round(5).tolist()}
    return truth


def simulate_and_record(params: SessionParams, item: dict, t_host_start: float, out_dir: Path) -> dict:
    """Both halves in this process: fine for inspection, but see capture_episode for byte-identical videos."""
    from demogate.sim.episode import simulate_episode

    t_mount = block_schedule(params)[item["block"]]["mount"]
    mount = SceneCameraMount(params, item["block"], item["scene"], t_mount)
    wrist = WristCameraMount(params, item["block"], t_mount)
    sim = simulate_episode(sim_spec(params, item, mount.pose(t_host_start), wrist.pose(t_host_start)))
    truth = record(params, item, t_host_start, sim, out_dir)
    truth["scene_camera"] = mount.episode_truth(t_host_start, truth["duration_s"])
    truth["wrist_camera"] = wrist.episode_truth(t_host_start, truth["duration_s"])
    return truth


def capture_episode(params_json: str, item: dict, t_host_start: float, scene_camera: list, wrist_camera: list,
                    out_dir: str) -> tuple[dict, dict[str, float]]:
    """One episode as one executor task: simulate and render it from the cameras where their mounts have
    crept to at its start, record it and encode its videos into ``out_dir/episodes/<uuid>/``.

    Returns its ground truth (without the camera truth, which the session's mounts give) and its own time
    spans (``simulate_render``, ``video_encode``, ``task``, in seconds).

    Raw records must be byte-identical for the same config and seed. x264 output depends on what its
    process did before (it reads heap memory nobody wrote; see ``demogate.executor.KNOWN_HEAP_ENV``):
    encoded in the process that rendered them, the same wrist frames (same sha256) gave different MP4 bytes
    from run to run, while a freshly spawned process gives the same bytes every time. So every video is
    encoded in a spawned process of its own (~0.3-0.5 s each here), and the task itself must run in a
    process that has run nothing else (``fresh_process_per_task``, which also fixes the heap's unwritten
    bytes)."""
    from demogate.sim.episode import simulate_episode

    with recording() as timings, \
            ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), max_tasks_per_child=1) as encoder:

        def encode(path, frames, **kwargs):
            with span("video_encode"):
                encoder.submit(encode_video, path, frames, **kwargs).result()

        with span("task"):
            params = CaptureParams.model_validate_json(params_json)
            with span("simulate_render"):
                sim = simulate_episode(sim_spec(params, item, np.array(scene_camera), np.array(wrist_camera)))
            truth = record(params, item, t_host_start, sim, Path(out_dir), encode)
    return truth, timings.spans


# --------------------------------------------------------------------------------------------------
# Calibration epochs: the session timeline, the scene-camera mount and the block's captures
# --------------------------------------------------------------------------------------------------

# Episodes sit in 30 s slots (the longest episode plus its reset). Before each block the cell spends a
# minute on calibration: the camera is (re)mounted, then intrinsics, extrinsics and hand-eye captures,
# then the opening drift probe; the closing probe ends the block's last slot.
EPISODE_SLOT_S = 30.0
BLOCK_CALIBRATION_S = 60.0
CAPTURE_LEAD_S = {"mount": 55.0, "intrinsics": 50.0, "extrinsics": 40.0, "hand_eye": 30.0, "probe_open": 5.0}
# Each drift probe views the fixture with the scene camera, then with the wrist camera from the arm's
# probe poses this long after.
WRIST_PROBE_AFTER_S = 3.0


def episode_starts(plan: list[dict]) -> list[float]:
    """Host time of every episode start on one session timeline (clock drift accumulates across it)."""
    return [100.0 + EPISODE_SLOT_S * item["position"] + BLOCK_CALIBRATION_S * item["block"] for item in plan]


def block_schedule(params: SessionParams) -> dict[int, dict[str, float]]:
    """Host times of each block's mount and calibration captures, by block index."""
    plan = plan_episodes(params)
    spans: dict[int, list[float]] = {}
    for item, t in zip(plan, episode_starts(plan)):
        spans.setdefault(item["block"], []).append(t)
    return {b: {**{k: min(ts) - lead for k, lead in CAPTURE_LEAD_S.items()},
                "probe_close": max(ts) + EPISODE_SLOT_S - 2.0} for b, ts in spans.items()}


class CameraMount:
    """A camera's true pose over one block: designed pose + this block's mount error + drift.

    Remounting puts the camera a few mm / a fraction of a degree off its drawing, a fresh error every
    block (seeded by the session seed, the block and the camera); within the block the mount creeps at a
    constant rate along a seeded direction (translation of the camera centre, rotation about a seeded axis
    through it), faster on a block listed as loose. Poses are T_<parent>_camera, OpenCV axes."""

    parent = ""  # the frame the mount holds the camera in, as truth keys name it

    def __init__(self, cfg: CameraMountConfig, seed: list[int], T_design: np.ndarray, block: int, t_mount: float):
        self.T_design = T_design
        rng = np.random.default_rng(seed)
        self.offset_m = rng.normal(0.0, cfg.offset_mm * 1e-3, 3)
        self.offset_rad = rng.normal(0.0, np.deg2rad(cfg.offset_deg), 3)
        direction, axis = rng.normal(size=3), rng.normal(size=3)
        self.drift_direction = direction / np.linalg.norm(direction)
        self.drift_axis = axis / np.linalg.norm(axis)
        loose = {m.block: m for m in cfg.loose_blocks}.get(block)
        self.drift_mm_per_min = loose.drift_mm_per_min if loose else cfg.drift_mm_per_min
        self.drift_deg_per_min = loose.drift_deg_per_min if loose else cfg.drift_deg_per_min
        self.t_mount = t_mount

    def pose(self, t: float) -> np.ndarray:
        """True T_<parent>_camera (OpenCV axes) at host time t."""
        from demogate.calibration import make_transform, rotation

        minutes = max(t - self.t_mount, 0.0) / 60.0
        R = (rotation(self.drift_axis * np.deg2rad(self.drift_deg_per_min * minutes)) @ rotation(self.offset_rad)
             @ self.T_design[:3, :3])
        p = self.T_design[:3, 3] + self.offset_m + self.drift_direction * self.drift_mm_per_min * 1e-3 * minutes
        return make_transform(R, p)

    def truth(self) -> dict:
        return {f"T_{self.parent}_camera_design": self.T_design.tolist(), "offset_mm": (self.offset_m * 1e3).tolist(),
                "offset_rotvec_deg": np.rad2deg(self.offset_rad).tolist(), "t_mount": self.t_mount,
                "drift_mm_per_min": self.drift_mm_per_min, "drift_deg_per_min": self.drift_deg_per_min,
                "drift_direction": self.drift_direction.tolist(), "drift_axis": self.drift_axis.tolist()}

    def episode_truth(self, t_start: float, duration_s: float) -> dict:
        # The simulator holds a camera mount still within an episode, so frames render at the start pose;
        # the end pose says how far the mount crept meanwhile (microns by default).
        key = f"T_{self.parent}_camera"
        return {"t_start": t_start, "t_end": t_start + duration_s, f"{key}_rendered": self.pose(t_start).tolist(),
                f"{key}_start": self.pose(t_start).tolist(), f"{key}_end": self.pose(t_start + duration_s).tolist()}


class SceneCameraMount(CameraMount):
    """The scene camera on its stand: T_world_camera."""

    parent = "world"

    def __init__(self, params: SessionParams, block: int, scene_id: str, t_mount: float):
        from demogate.calibration import make_transform
        from demogate.sim.scene import SCENES, look_at_quat, quat_to_mat

        scene = SCENES[scene_id]
        R_design = (quat_to_mat(look_at_quat(scene.scene_camera_eye, scene.scene_camera_target))
                    @ np.diag([1., -1., -1.]))
        super().__init__(params.capture.calibration.mount, [params.capture.seed, block, 5],
                         make_transform(R_design, scene.scene_camera_eye), block, t_mount)


class WristCameraMount(CameraMount):
    """The wrist camera on its bracket: T_gripper_camera, the gripper frame being the tcp (the hand-eye)."""

    parent = "gripper"

    def __init__(self, params: SessionParams, block: int, t_mount: float):
        from demogate.calibration import invert
        from demogate.sim.board import camera_mount_transform
        from demogate.sim.scene import get_robot, tcp_in_gripper_root, wrist_camera_design

        robot = get_robot(params.robot.name)
        T_design = invert(tcp_in_gripper_root(robot)) @ camera_mount_transform(*wrist_camera_design(robot))
        super().__init__(params.capture.calibration.wrist_mount, [params.capture.seed, block, 7], T_design, block,
                         t_mount)


def capture_block_boards(params_json: str, block: int, scene_id: str, times: dict[str, float], block_id: str,
                         operator_id: str, out_dir: str) -> tuple[list[CalibrationCapture], dict, dict[str, float]]:
    """One block's calibration captures as one executor task: render them and write their PNG files under
    ``out_dir/calibration/``. Returns their records, their ground truth (capture names not yet prefixed by
    the block) and the task's own time spans, as ``capture_episode`` does."""
    with recording() as timings:
        with span("task"):
            params = CaptureParams.model_validate_json(params_json)
            with span("simulate_render"):
                captures, truth = render_board_captures(params, block, scene_id, times)
            records = write_captures(params, block_id, operator_id, captures, Path(out_dir))
    return records, truth, timings.spans


def render_board_captures(params: SessionParams, block: int, scene_id: str, times: dict[str, float]):
    """Render one block's calibration captures. Returns
    ({capture name: {purpose, camera, target, t_host, images, joint_positions}}, ground truth)."""
    from demogate.calibration import invert, scale_intrinsics
    from demogate.sim.board import BoardSpec, CalibrationRig, FixtureSpec, plan_hand_eye_poses

    cal = params.capture.calibration
    board = BoardSpec(inner_corners=tuple(cal.board.inner_corners), square_m=cal.board.square_m)
    fixture = FixtureSpec(fixture_id=cal.fixture.fixture_id, version=cal.fixture.version,
                          centre_m=tuple(cal.fixture.centre_m), tilt_deg=cal.fixture.tilt_deg,
                          yaw_deg=cal.fixture.yaw_deg)
    T_world_board = fixture.T_world_board()
    mount = SceneCameraMount(params, block, scene_id, times["mount"])
    wrist_mount = WristCameraMount(params, block, times["mount"])
    size = (params.capture.image.height * cal.capture_scale, params.capture.image.width * cal.capture_scale)
    rng = np.random.default_rng([params.capture.seed, block, 31])
    captures: dict[str, dict] = {}
    truth: dict = {"captures": {}}

    def scene_capture(name, purpose, n_frames, t):
        rig.set_scene_camera(mount.pose(t))
        if not rig.board_in_view("scene", T_world_board):
            raise InputError("params.yaml", f"fixture board not fully visible from the scene camera of {scene_id}; "
                             "move it", field="capture.calibration.fixture")
        captures[name] = {"purpose": purpose, "camera": "scene", "target": "fixture_board", "t_host": t,
                          "images": [rig.render("scene", cal.pixel_noise, rng) for _ in range(n_frames)]}
        truth["captures"][name] = {"t_host": t, "T_world_camera": mount.pose(t).tolist()}

    def wrist_probe(name, purpose, t):
        # The arm revisits the first hand-eye poses: known joint positions, the fixture in view.
        rig.set_wrist_camera(wrist_mount.pose(t))
        joints_probe, images, wrist_poses = joints[:cal.wrist_probe_views], [], []
        for q in joints_probe:
            rig.set_arm(q)
            if not rig.board_in_view("wrist", T_world_board):
                raise InputError("params.yaml", f"fixture board left the wrist view of a probe pose in block {block}; "
                                 "the wrist mount moved too far", field="capture.calibration.wrist_mount")
            images.append(rig.render("wrist", cal.pixel_noise, rng))
            wrist_poses.append(rig.T_world_camera("wrist").tolist())
        T_tcp_wrist_now = invert(rig.T_world_site("tcp")) @ rig.T_world_camera("wrist")
        rig.set_arm(rig.home_qpos[rig.arm_qpos_adr])
        captures[name] = {"purpose": purpose, "camera": "wrist", "target": "fixture_board", "t_host": t,
                          "images": images, "joint_positions": [q.tolist() for q in joints_probe]}
        truth["captures"][name] = {"t_host": t, "T_world_camera": wrist_poses,
                                   "T_gripper_camera": T_tcp_wrist_now.tolist()}

    with CalibrationRig(params.robot.name, scene_id, board, size) as rig:
        t = times["intrinsics"]
        rig.set_scene_camera(mount.pose(t))
        views = rig.free_board_views(cal.board_views, rng, "scene", cal.pixel_noise)
        captures["intrinsics_scene"] = {"purpose": "calibration", "camera": "scene", "target": "free_board",
                                        "t_host": t, "images": [img for img, _ in views]}
        truth["captures"]["intrinsics_scene"] = {"t_host": t, "T_world_camera": mount.pose(t).tolist(),
                                                 "T_world_board": [T.tolist() for _, T in views]}
        rig.place_board(T_world_board)
        scene_capture("extrinsics_scene", "calibration", cal.fixture_views, times["extrinsics"])
        # Hand-eye: the scene camera plays no part; the arm visits poses with the fixture in the wrist view,
        # the wrist camera where its bracket is at that time.
        rig.set_wrist_camera(wrist_mount.pose(times["hand_eye"]))
        joints = plan_hand_eye_poses(rig, T_world_board, cal.hand_eye_views, rng)
        images, wrist_poses = [], []
        for q in joints:
            rig.set_arm(q)
            images.append(rig.render("wrist", cal.pixel_noise, rng))
            wrist_poses.append(rig.T_world_camera("wrist").tolist())
        T_tcp_wrist = invert(rig.T_world_site("tcp")) @ rig.T_world_camera("wrist")
        rig.set_arm(rig.home_qpos[rig.arm_qpos_adr])
        captures["hand_eye_wrist"] = {"purpose": "calibration", "camera": "wrist", "target": "fixture_board",
                                      "t_host": times["hand_eye"], "images": images,
                                      "joint_positions": [q.tolist() for q in joints]}
        truth["captures"]["hand_eye_wrist"] = {"t_host": times["hand_eye"], "T_world_camera": wrist_poses}
        for purpose in ("probe_open", "probe_close"):
            scene_capture(purpose, purpose, cal.probe_views, times[purpose])
            wrist_probe(f"{purpose}_wrist", purpose, times[purpose] + WRIST_PROBE_AFTER_S)
        w, h = params.capture.image.width, params.capture.image.height
        truth.update({
            # K at the stream resolution (what episodes record) and at the calibration-capture resolution.
            "scene": {"K": rig.K("scene").tolist(), "image_size": [size[1], size[0]],
                      "T_world_camera": mount.pose(times["extrinsics"]).tolist()},
            "wrist": {"K": rig.K("wrist").tolist(), "image_size": [size[1], size[0]],
                      "T_gripper_camera": T_tcp_wrist.tolist(), "gripper_frame": "tcp"},
            "fixture": {"fixture_id": fixture.fixture_id, "version": fixture.version,
                        "T_world_board": T_world_board.tolist()},
            "mount": mount.truth(),
            "wrist_mount": wrist_mount.truth(),
        })
    for camera in ("scene", "wrist"):
        K_capture = np.array(truth[camera]["K"])
        truth[camera]["K_capture"] = truth[camera]["K"]
        truth[camera]["K"] = scale_intrinsics(K_capture, (size[1], size[0]), (w, h)).tolist()
    return captures, truth


def write_captures(params: SessionParams, block_id: str, operator_id: str, captures: dict, out_dir: Path):
    """PNG files under calibration/<capture_id>/ and their records; the fixture pose is the surveyed one."""
    cal = params.capture.calibration
    from demogate.sim.board import FixtureSpec

    fixture = BoardFixture(
        fixture_id=cal.fixture.fixture_id, fixture_version=cal.fixture.version,
        T_world_board=FixtureSpec(centre_m=tuple(cal.fixture.centre_m), tilt_deg=cal.fixture.tilt_deg,
                                  yaw_deg=cal.fixture.yaw_deg).T_world_board().tolist())
    records = []
    for name, capture in captures.items():
        # Drift probes keep their historical ids (gates and reports name them).
        capture_id = f"{block_id}_{name}"
        paths = []
        for i, image in enumerate(capture["images"]):
            rel = f"calibration/{capture_id}/view_{i:02d}.png"
            (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(out_dir / rel), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            paths.append(rel)
        records.append(CalibrationCapture(
            capture_id=capture_id, purpose=capture["purpose"], camera=capture["camera"], images=paths,
            board_inner_corners=tuple(cal.board.inner_corners), board_square_m=cal.board.square_m,
            t_host=capture["t_host"], target=capture["target"],
            fixture=fixture if capture["target"] == "fixture_board" else None,
            robot_joint_positions=capture.get("joint_positions"), operator=operator_id))
    return records


def coverage_table(plan: list[dict], truths: list[dict], cap: CaptureConfig) -> dict:
    """Episodes per cell of operator x object x scene x block x initial-state bin; empty cells listed."""
    outcome = {t["episode_uuid"]: t["outcome"] for t in truths}
    key = lambda op, obj, scene, block, state_bin: "|".join((op, obj, scene, block, state_bin))  # noqa: E731
    cells: dict[str, dict] = {}
    for item in plan:
        cell = cells.setdefault(key(item["operator_id"], item["object"], item["scene"], item["block_id"], item["bin"]),
                                {"episodes": 0, "successes": 0, "failures": 0})
        cell["episodes"] += 1
        cell["successes" if outcome[item["uuid"]]["success"] else "failures"] += 1
    blocks = sorted({(i["block_id"], i["scene"]) for i in plan})
    empty = [key(op, obj, scene, block, state_bin) for op in cap.roster for obj in cap.object_instances
             for block, scene in blocks for state_bin in cap.initial_state_bins
             if key(op, obj, scene, block, state_bin) not in cells]
    return {"axes": ["operator", "object_instance", "scene", "block", "initial_state_bin"], "cells": cells,
            "empty_cells": empty}


def _run_task(task, *args):
    # Episodes and board captures go through one map, so no worker idles between the two kinds of task.
    return task(*args)


def capture_session(params: CaptureParams, out_dir: Path, truth_dir: Path) -> dict:
    cap = params.capture
    plan = plan_episodes(params)
    starts = episode_starts(plan)
    schedule = block_schedule(params)
    params_json = params.model_dump_json()
    block_ids = list(dict.fromkeys(item["block_id"] for item in plan))
    first_item = {bid: next(i for i in plan if i["block_id"] == bid) for bid in block_ids}
    mounts = {bid: SceneCameraMount(params, it["block"], it["scene"], schedule[it["block"]]["mount"])
              for bid, it in first_item.items()}
    wrist_mounts = {bid: WristCameraMount(params, it["block"], schedule[it["block"]]["mount"])
                    for bid, it in first_item.items()}
    # Raw records must be byte-identical for the same config and seed, whichever executor runs the tasks.
    # x264 output depends on what its process did before (see capture_episode), so every task, episodes and
    # board captures alike, runs in a process of its own that has run nothing else.
    # Each episode renders from the cameras where their mounts have crept to at its start.
    tasks = [(capture_episode, params_json, item, t, mounts[item["block_id"]].pose(t).tolist(),
              wrist_mounts[item["block_id"]].pose(t).tolist(), str(out_dir)) for item, t in zip(plan, starts)]
    tasks += [(capture_block_boards, params_json, it["block"], it["scene"], schedule[it["block"]], bid,
               it["operator_id"], str(out_dir)) for bid, it in first_item.items()]
    labels = [item["uuid"] for item in plan] + [f"{bid} calibration" for bid in block_ids]
    started = time.perf_counter()
    results = map_tasks(_run_task, tasks, params.executor, stage="capture_sim", labels=labels,
                        fresh_process_per_task=True)
    record_task_spans(time.perf_counter() - started, [r[-1] for r in results], ("simulate_render", "video_encode"))
    truths, blocks = [], []
    for (truth, _spans), item, t_start in zip(results, plan, starts):
        truth["scene_camera"] = mounts[item["block_id"]].episode_truth(t_start, truth["duration_s"])
        truth["wrist_camera"] = wrist_mounts[item["block_id"]].episode_truth(t_start, truth["duration_s"])
        truths.append(truth)
    cameras_by_block = {}
    for block_id, (records, camera_truth, _spans) in zip(block_ids, results[len(plan):]):
        items = [item for item in plan if item["block_id"] == block_id]
        blocks.append(CollectionBlock(block_id=block_id, episode_uuids=[i["uuid"] for i in items], captures=records))
        camera_truth["captures"] = {f"{block_id}_{name}": v for name, v in camera_truth["captures"].items()}
        in_block = {i["uuid"] for i in items}
        camera_truth["episodes"] = {t["episode_uuid"]: t["scene_camera"] for t in truths
                                    if t["episode_uuid"] in in_block}
        camera_truth["wrist_episodes"] = {t["episode_uuid"]: t["wrist_camera"] for t in truths
                                          if t["episode_uuid"] in in_block}
        cameras_by_block[block_id] = camera_truth
    write_model(out_dir / "session.json", SessionRecord(
        session_id=cap.session_id, robot=params.robot.name, task_card_version=params.task.card_version,
        recorder_version=RECORDER_VERSION, blocks=blocks))
    truth_dir.mkdir(parents=True, exist_ok=True)
    write_json(truth_dir / "session.json", {"cameras_by_block": cameras_by_block})
    for truth in truths:
        write_json(truth_dir / f"{truth['episode_uuid']}.json", truth)
    coverage = coverage_table(plan, truths, cap)
    write_json(out_dir / "coverage.json", coverage)
    successes = sum(bool(t["outcome"]["success"]) for t in truths)
    return {"episodes": len(truths), "successes": successes, "operators": len(cap.roster),
            "object_instances": len(cap.object_instances),
            "sim_seconds": round(sum(t["duration_s"] for t in truths), 2)}


def main() -> None:
    params = load_params(CaptureParams)
    with atomic_outputs(OUT, TRUTH, SUMMARY) as (out, truth, summary), recording() as timings:
        write_json(summary, {**capture_session(params, out, truth), "timings": timings.summary()})


if __name__ == "__main__":
    run_stage("capture_sim", main)
