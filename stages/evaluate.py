"""evaluate: each split question's checkpoint offline on its held-out manifest, then closed loop in MuJoCo.

Offline: position and rotation errors are measured where they matter, at the TCP: predicted and
recorded sent joint targets both go through the robot's forward kinematics. Only rows the
checkpoint's own target selection would imitate are scored.

Closed loop (``evaluate.closed_loop``): each condition runs one question's checkpoint for N trials in
new layouts (every initial-state bin, peg poses jittered by seeds no capture used) on the objects and
scenes of that split's train or test episodes. The policy's actions are mapped proposals: they pass
the same safety projection as teleoperation before the simulated controller, and the task card's
evaluator scores each trial with the failure taxonomy.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from typing import Literal

import numpy as np
from pydantic import Field

from demogate.errors import InputError
from demogate.io import read_model, write_json, write_model
from demogate.policy import predict_actions
from demogate.sim.kinematics import ForwardKinematics
from demogate.training_targets import TargetSelection
from demogate.stage import atomic_outputs, load_params, progress, read_not_applicable, run_stage
from demogate.timing import recording
from schemas.common import StageNotApplicable, StrictModel
from schemas.config import RobotConfig, TaskCard
from schemas.metrics import ClosedLoopMetrics, ClosedLoopTrial, EvalMetrics, OfflineMetrics
from schemas.release import ReleaseManifest
from schemas.split import SplitManifest
# The config -> simulator translation belongs to capture_sim; trials use the same cell, rates and limits.
from stages.capture_sim import CaptureConfig, SessionParams, plan_episodes, sim_spec

RELEASE = Path("data/release")
SPLITS = Path("data/splits")
MODEL = Path("models/act")
METRICS = Path("metrics/evaluate.json")
DETAIL = Path("reports/evaluate.json")
# How long the closed loop waited for rendering the policy's cameras (benchmarks/run_all.py: repro_share).
SUMMARY = Path("summaries/evaluate.json")
TRAINED_ON = "demogate_trained_on.json"


class ClosedLoopConditionConfig(StrictModel):
    policy_split: str = Field(description="whose checkpoint runs")
    objects: Literal["train", "test"] = Field(description="object instances (and scenes) of that split's "
                                                          "train or held-out episodes")
    trials: int = Field(ge=1)


class ClosedLoopConfig(StrictModel):
    enabled: bool
    execution: Literal["blocking", "temporal_ensemble"]
    temporal_ensemble_coeff: float = Field(gt=0)
    max_duration_s: float = Field(gt=0)
    seed: int
    assist_after_s: float | None = Field(description="None: never assisted; else a scripted operator takes over "
                                                     "a policy that has not grasped by then")
    stop_on_force_limit: bool
    success_hold_s: float = Field(ge=0)
    conditions: dict[str, ClosedLoopConditionConfig]


class EvaluateConfig(StrictModel):
    splits: list[str] = Field(min_length=1)
    max_frames_per_episode: int = Field(ge=1)
    closed_loop: ClosedLoopConfig


class EvaluateParams(StrictModel):
    robot: RobotConfig
    task: TaskCard
    capture: CaptureConfig
    evaluate: EvaluateConfig


def rotation_deg(q_pred: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    dot = np.abs(np.sum(q_pred * q_true, axis=1))
    return np.degrees(2 * np.arccos(np.clip(dot, -1.0, 1.0)))


def offline_metrics(name: str, preds: dict, fk: ForwardKinematics) -> OfflineMetrics:
    if not preds:
        raise ValueError(f"{name}: no held-out row is a target, so nothing can be scored")
    pos_err, rot_err, grip_err, frames = [], [], [], 0
    for pred, target in preds.values():
        p_pos, p_quat = fk.tcp_pose(pred[:, :-1].astype(np.float64))
        t_pos, t_quat = fk.tcp_pose(target[:, :-1].astype(np.float64))
        pos_err.append(np.abs(p_pos - t_pos).sum(axis=1) * 1e3)
        rot_err.append(rotation_deg(p_quat, t_quat))
        grip_err.append(np.abs(pred[:, -1] - target[:, -1]))
        frames += len(pred)
    return OfflineMetrics(split=name, test_episodes=len(preds), frames=frames,
                          position_l1_mm=float(np.mean(np.concatenate(pos_err))),
                          rotation_l1_deg=float(np.mean(np.concatenate(rot_err))),
                          gripper_l1=float(np.mean(np.concatenate(grip_err))))


def read_checkpoint(name: str, manifest: ReleaseManifest, split: SplitManifest) -> tuple[Path, dict]:
    """The question's checkpoint, refused unless it was trained on this release, split and query."""
    checkpoint = MODEL / name
    trained_file = checkpoint / TRAINED_ON
    if not trained_file.is_file():
        raise InputError(trained_file, f"no checkpoint for split {name!r}, or it does not say which release it "
                                       "was trained on (train.splits must list every evaluate.splits entry)")
    trained = json.loads(trained_file.read_text())
    if trained["release_version"] != manifest.version:
        raise InputError(trained_file, f"checkpoint trained on release {trained['release_version']}, "
                                       f"evaluating release {manifest.version}", field="release_version")
    for key, want in (("split", name), ("split_query_hash", split.query_hash)):
        if trained.get(key) != want:
            raise InputError(trained_file, f"checkpoint {key} is {trained.get(key)!r}, the split's is {want!r}",
                             field=key)
    if overlap := set(split.test) & set(trained["train_episodes"]):
        raise InputError(trained_file, f"{len(overlap)} of split {name!r}'s test episodes were trained on",
                         field="train_episodes")
    return checkpoint, trained


def evaluate(params: EvaluateParams) -> tuple[EvalMetrics, dict]:
    manifest = read_model(RELEASE / "manifest.json", ReleaseManifest)
    by_uuid = {e.episode_uuid: e.lerobot_index for e in manifest.episodes}
    fk = ForwardKinematics(params.robot.name)
    splits = {}
    for name in params.evaluate.splits:  # every refusal before the first forward pass
        split_file = SPLITS / f"{name}.json"
        if not split_file.is_file():
            raise InputError(split_file, f"split {name!r} not found", field="evaluate.splits")
        split = read_model(split_file, SplitManifest)
        if manifest.split_query_hash(name) != split.query_hash:
            raise InputError(split_file, "split differs from the one frozen in the release", field="query_hash")
        splits[name] = (split, *read_checkpoint(name, manifest, split))
    results, detail = {}, {}
    for i, (name, (split, checkpoint, trained)) in enumerate(splits.items()):
        targets = trained["config"].get("targets")
        preds = predict_actions(checkpoint, RELEASE / manifest.dataset_dir, manifest.repo_id,
                                sorted(by_uuid[u] for u in split.test),
                                max_frames_per_episode=params.evaluate.max_frames_per_episode,
                                targets=TargetSelection(**targets) if targets else None)
        results[name] = offline_metrics(name, preds, fk)
        detail[name] = {"episodes": split.test, "checkpoint": str(checkpoint), **results[name].model_dump()}
        progress("evaluate", i + 1, len(splits), f"offline {name}")
    closed_loop, trials = None, []
    if params.evaluate.closed_loop.enabled:
        closed_loop, trials = run_closed_loop(params, manifest, {n: s[0] for n, s in splits.items()})
    detail["closed_loop_trials"] = [t.model_dump(mode="json") for t in trials]
    return EvalMetrics(release_version=manifest.version, offline=results, closed_loop=closed_loop), detail


def run_closed_loop(params: EvaluateParams, manifest: ReleaseManifest, splits: dict[str, SplitManifest]
                    ) -> tuple[ClosedLoopMetrics, list[ClosedLoopTrial]]:
    import dataclasses

    from demogate.policy_runner import ACTActionSource
    from demogate.sim.rollout import RolloutCondition, RolloutSettings, run_conditions
    from demogate.sim.scene import SCENES

    cfg = params.evaluate.closed_loop
    capture_params = SessionParams(robot=params.robot, task=params.task, capture=params.capture)
    plan = plan_episodes(capture_params)
    base = dataclasses.replace(sim_spec(capture_params, plan[0]), max_duration_s=cfg.max_duration_s)
    base = dataclasses.replace(base, **{k: None for k in ("intervention", "controller_stall",
                                                           "protective_stop_at_s", "estop_at_s")})
    pegs = {}
    for item in plan:
        pegs.setdefault(item["object"], sim_spec(capture_params, item).peg)
    episodes = {e.episode_uuid: e for e in manifest.episodes}
    settings = RolloutSettings(allowed_contact=tuple(params.task.allowed_contact),
                               stop_on_force_limit=cfg.stop_on_force_limit, success_hold_s=cfg.success_hold_s,
                               assist_after_s=cfg.assist_after_s)
    conditions = []
    for name, c in cfg.conditions.items():
        if c.policy_split not in splits:
            raise InputError(Path("params.yaml"), f"closed-loop condition {name!r} runs split {c.policy_split!r}, "
                                                  f"which evaluate.splits does not list",
                             field=f"evaluate.closed_loop.conditions.{name}.policy_split")
        chosen = [episodes[u] for u in getattr(splits[c.policy_split], c.objects)]
        source = ACTActionSource(MODEL / c.policy_split, execution=cfg.execution,
                                 temporal_ensemble_coeff=cfg.temporal_ensemble_coeff)
        conditions.append(RolloutCondition(
            name=name, policy_split=c.policy_split, source=source,
            object_instances=[pegs[o] for o in sorted({e.object_instance for e in chosen})],
            scenes=[SCENES[s] for s in sorted({e.scene_id for e in chosen})],
            initial_state_bins=sorted(params.task.initial_state_bins.values()), trials=c.trials,
            settings=settings))
    return run_conditions(conditions, base, cfg.execution, cfg.seed, {int(i["seed"]) for i in plan})


def main() -> None:
    params = load_params(EvaluateParams)
    with atomic_outputs(METRICS, DETAIL, SUMMARY) as (metrics, detail_path, summary), recording() as timings:
        upstream = read_not_applicable(MODEL)
        if upstream is not None:  # no checkpoint: nothing is evaluated, and the metrics file says why
            record = StageNotApplicable(stage="evaluate", reason=upstream.reason, cause="train")
            print(f"evaluate: not applicable: {record.reason}", file=sys.stderr)
            metrics.write_text(record.model_dump_json(indent=2) + "\n")
            write_json(detail_path, record.model_dump(mode="json"))
        else:
            result, detail = evaluate(params)
            write_model(metrics, result)
            write_json(detail_path, detail)
        write_json(summary, {"timings": timings.summary()})


if __name__ == "__main__":
    run_stage("evaluate", main)
