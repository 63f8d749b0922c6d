"""Metrics files read by `dvc exp show`: a few scalars each."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel, TaskFailure


class SplitTrainMetrics(StrictModel):
    final_loss: float
    steps_per_s: float
    train_episodes: int
    train_frames: int
    sample_rows: int = Field(description="train rows whose observation is real and whose action is a target")
    target_rows: int = Field(description="train rows whose sent action is imitated (authority and masks)")
    target_excluded: dict[str, int] = Field(description="reason -> train rows whose action is masked")
    sample_excluded: dict[str, int] = Field(description="reason -> train rows never used as an input")


class TrainMetrics(StrictModel):
    schema_version: Literal["demogate.train_metrics/2"] = "demogate.train_metrics/2"
    release_version: str
    steps: int = Field(description="optimiser steps per checkpoint")
    splits: dict[str, SplitTrainMetrics] = Field(description="one checkpoint per split question")


class OfflineMetrics(StrictModel):
    split: str
    test_episodes: int
    frames: int
    position_l1_mm: float = Field(description="mean |TCP position error| of the predicted sent action, mm")
    rotation_l1_deg: float
    gripper_l1: float



class ClosedLoopTrial(StrictModel):
    """One policy rollout in MuJoCo, scored by the task card's evaluator."""

    condition: str
    trial: int
    seed: int
    object_instance: str
    scene_id: str
    initial_state_bin: int
    success: bool
    assisted: bool = Field(description="a scripted human took over before the end (an intervention)")
    failure: TaskFailure | None = Field(description="None exactly when success")
    duration_s: float
    peg_depth_mm: float
    lateral_error_mm: float
    tilt_deg: float
    max_contact_force_n: float
    grasped: bool
    disallowed_contacts: list[str] = Field(description="contact pairs seen that the task card does not allow")
    policy_queries: int = Field(description="forward passes of the policy (one per executed chunk when blocking)")
    proposals: int = Field(description="commands the policy proposed to the safety projection")
    projected: int = Field(description="proposals the safety projection changed (any rejection code)")
    rejection_codes: dict[str, int]


class ClosedLoopCondition(StrictModel):
    condition: str
    policy_split: str = Field(description="the split question whose checkpoint ran")
    object_instances: list[str]
    scene_ids: list[str]
    trials: int
    success_unassisted: int
    success_assisted: int
    success_rate_unassisted: float
    failures: dict[TaskFailure, int] = Field(description="every failure mode, zero included")
    projected_fraction: float


class ClosedLoopMetrics(StrictModel):
    execution: Literal["blocking", "temporal_ensemble"]
    max_duration_s: float
    conditions: dict[str, ClosedLoopCondition]


class EvalMetrics(StrictModel):
    schema_version: Literal["demogate.eval_metrics/2"] = "demogate.eval_metrics/2"
    release_version: str
    offline: dict[str, OfflineMetrics]
    closed_loop: ClosedLoopMetrics | None = None
