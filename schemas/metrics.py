"""Metrics files read by `dvc exp show`: a few scalars each."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel


class TrainMetrics(StrictModel):
    schema_version: Literal["demogate.train_metrics/1"] = "demogate.train_metrics/1"
    release_version: str
    steps: int
    final_loss: float
    steps_per_s: float
    train_episodes: int


class OfflineMetrics(StrictModel):
    split: str
    test_episodes: int
    frames: int
    position_l1_mm: float = Field(description="mean |TCP position error| of the predicted sent action, mm")
    rotation_l1_deg: float
    gripper_l1: float


class EvalMetrics(StrictModel):
    schema_version: Literal["demogate.eval_metrics/1"] = "demogate.eval_metrics/1"
    release_version: str
    offline: dict[str, OfflineMetrics]
