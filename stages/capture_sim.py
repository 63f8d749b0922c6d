"""capture_sim: a simulated teleoperation cell produces a raw session, plus its ground truth apart.

Operators x object instances x repetitions are demonstrated in MuJoCo through
device -> mapper (mink IK) -> safety projection -> controller; the recorder stamps
every stream on its own clock and writes the raw session. Each collection block
(one per operator) opens with a calibration capture and a drift probe of the
scene camera and closes with a second probe. Ground truth (true clocks, physical
outcome) goes to a separate directory that no pipeline stage reads.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import uuid as uuidlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from demogate.faults import faults_for_episode
from demogate.io import write_json, write_model
from demogate.recorder import RECORDER_VERSION, CameraRegime, ClockTruth, EpisodeContext, record_episode
from demogate.video import encode_video
from demogate.stage import atomic_outputs, load_params, progress, run_stage
from schemas.common import StrictModel
from schemas.config import RobotConfig, TaskCard
from schemas.faults import FaultSpec
from schemas.raw import CalibrationCapture, CollectionBlock, SafetyLimitsRecord, SessionRecord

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


class CalibrationCaptureConfig(StrictModel):
    board: BoardConfig
    board_views: int = Field(ge=3)
    probe_views: int = Field(ge=1)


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
    workers: int = Field(ge=1)


class CaptureParams(StrictModel):
    robot: RobotConfig
    task: TaskCard
    capture: CaptureConfig

    @model_validator(mode="after")
    def _consistent(self) -> "CaptureParams":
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
        missing_clocks = {"device", "controller", "gripper", "ft_sensor", "camera_wrist", "camera_scene"} - set(cap.clocks)
        if missing_clocks:
            raise ValueError(f"capture.clocks: missing {sorted(missing_clocks)}")
        return self


def plan_episodes(params: CaptureParams) -> list[dict]:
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


def safety_limits(params: CaptureParams, item: dict) -> SafetyLimitsRecord:
    """The limits in force for this episode: the robot's, or the reduced ones of a bounded first block."""
    robot, bounded = params.robot.safety, params.capture.bounded_first_block
    if bounded.enabled and item["block"] == 0:
        return SafetyLimitsRecord(workspace_min_m=bounded.workspace_min_m, workspace_max_m=bounded.workspace_max_m,
                                  velocity_scale=bounded.velocity_scale, force_limit_n=robot.force_limit_n,
                                  bounded=True)
    return SafetyLimitsRecord(workspace_min_m=robot.workspace_min_m, workspace_max_m=robot.workspace_max_m,
                              velocity_scale=robot.velocity_scale, force_limit_n=robot.force_limit_n, bounded=False)


def sim_spec(params: CaptureParams, item: dict):
    """Translate params (robot, task card, capture) into the simulator's episode spec."""
    from demogate.sim.episode import EpisodeSimSpec
    from demogate.sim.evaluator import InsertionTolerances
    from demogate.sim.operator import OperatorSpec
    from demogate.sim.safety import SafetyLimits
    from demogate.sim.scene import SCENES, PegSpec

    cap, task, robot = params.capture, params.task, params.robot
    peg = task.object_instances[item["object"]]
    limits = safety_limits(params, item)
    rates = cap.rates_hz
    return EpisodeSimSpec(
        robot=robot.name,
        operator=OperatorSpec(operator_id=item["operator_id"], **cap.operators[item["operator_id"]].model_dump()),
        peg=PegSpec(instance_id=item["object"], shape="box" if peg.shape == "square" else "cylinder",
                    size_m=peg.size_mm * 1e-3, height_m=peg.height_mm * 1e-3, mass_kg=peg.mass_kg,
                    rgba=tuple(peg.rgba)),
        scene=SCENES[item["scene"]], seed=item["seed"], initial_state_bin=task.initial_state_bins[item["bin"]],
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


def episode_context(params: CaptureParams, item: dict, t_host_start: float) -> EpisodeContext:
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


def record(params: CaptureParams, item: dict, t_host_start: float, sim, out_dir: Path, encode=encode_video) -> dict:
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


def simulate_and_record(params: CaptureParams, item: dict, t_host_start: float, out_dir: Path) -> dict:
    """Both halves in this process: fine for inspection, but see capture_session for byte-identical videos."""
    from demogate.sim.episode import simulate_episode

    return record(params, item, t_host_start, simulate_episode(sim_spec(params, item)), out_dir)


def _simulate_job(args):
    from demogate.sim.episode import simulate_episode

    params_json, item = args
    return simulate_episode(sim_spec(CaptureParams.model_validate_json(params_json), item))


def _board_job(args):
    from demogate.sim.board import BoardSpec, render_board_views

    params_json, seed, scene_id = args
    params = CaptureParams.model_validate_json(params_json)
    cap = params.capture
    board = BoardSpec(inner_corners=tuple(cap.calibration.board.inner_corners), square_m=cap.calibration.board.square_m)
    views = {}
    for k, (purpose, n_views) in enumerate((("calibration", cap.calibration.board_views),
                                            ("probe_open", cap.calibration.probe_views),
                                            ("probe_close", cap.calibration.probe_views))):
        views[purpose] = [image for image, _pose in render_board_views(
            params.robot.name, scene_id, n_views, (cap.image.height, cap.image.width), seed=seed * 10 + k,
            board=board)]
    return views, camera_truth(params, scene_id)


def write_captures(params: CaptureParams, block_id: str, t_host: float, views: dict, out_dir: Path):
    cap = params.capture
    captures = []
    for purpose, images in views.items():
        capture_id = f"{block_id}_{purpose}"
        paths = []
        for i, image in enumerate(images):
            rel = f"calibration/{capture_id}/view_{i:02d}.png"
            (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(out_dir / rel), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            paths.append(rel)
        captures.append(CalibrationCapture(capture_id=capture_id, purpose=purpose, camera="scene", images=paths,
                                           board_inner_corners=tuple(cap.calibration.board.inner_corners),
                                           board_square_m=cap.calibration.board.square_m, t_host=t_host))
    return captures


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


def camera_truth(params: CaptureParams, scene_id: str) -> dict:
    """True intrinsics and pose of the scene camera, which calibrate must recover without reading them."""
    import mujoco

    from demogate.sim.board import board_model_for, camera_intrinsics, camera_pose_world

    cap = params.capture
    size = (cap.image.height, cap.image.width)
    model = board_model_for(params.robot.name, scene_id, size)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return {"scene": {"K": camera_intrinsics(model, "scene", cap.image.width, cap.image.height).tolist(),
                      "T_world_camera": camera_pose_world(model, data, "scene").tolist()}}


def capture_session(params: CaptureParams, out_dir: Path, truth_dir: Path) -> dict:
    cap = params.capture
    plan = plan_episodes(params)
    # Episodes are laid on one session timeline (clock drift accumulates across it); 30 s per slot
    # covers the longest episode plus its reset.
    starts = [100.0 + 30.0 * i for i in range(len(plan))]
    params_json = params.model_dump_json()
    block_ids = list(dict.fromkeys(item["block_id"] for item in plan))
    truths, blocks = [], []
    # Raw records must be byte-identical for the same config and seed. x264 output was seen to
    # depend on what its process had rendered or encoded before, so every video is encoded in a
    # fresh process of its own; rendering runs in fresh worker processes too.
    fresh = dict(mp_context=mp.get_context("spawn"), max_tasks_per_child=1)
    with ProcessPoolExecutor(min(cap.workers, len(plan)), **fresh) as pool, \
            ProcessPoolExecutor(1, **fresh) as encoder:

        def encode(path, frames, **kwargs):
            encoder.submit(encode_video, path, frames, **kwargs).result()

        for i, (item, t_start, sim) in enumerate(zip(plan, starts, pool.map(
                _simulate_job, [(params_json, item) for item in plan]))):
            truths.append(record(params, item, t_start, sim, out_dir, encode))
            progress("capture_sim", i + 1, len(plan), item["uuid"])
    with ProcessPoolExecutor(min(cap.workers, len(block_ids)), **fresh) as pool:
        block_scene = {item["block_id"]: item["scene"] for item in plan}
        boards = list(pool.map(_board_job, [(params_json, cap.seed + b, block_scene[block_id])
                                            for b, block_id in enumerate(block_ids)]))
    for block_id, (views, cameras) in zip(block_ids, boards):
        items = [(item, t) for item, t in zip(plan, starts) if item["block_id"] == block_id]
        captures = write_captures(params, block_id, items[0][1] - 10.0, views, out_dir)
        blocks.append(CollectionBlock(block_id=block_id, episode_uuids=[i["uuid"] for i, _ in items],
                                      captures=captures))
    write_model(out_dir / "session.json", SessionRecord(
        session_id=cap.session_id, robot=params.robot.name, task_card_version=params.task.card_version,
        recorder_version=RECORDER_VERSION, blocks=blocks))
    truth_dir.mkdir(parents=True, exist_ok=True)
    write_json(truth_dir / "session.json", {"cameras_by_block": dict(zip(block_ids, (c for _v, c in boards)))})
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
    with atomic_outputs(OUT, TRUTH, SUMMARY) as (out, truth, summary):
        write_json(summary, capture_session(params, out, truth))


if __name__ == "__main__":
    run_stage("capture_sim", main)
