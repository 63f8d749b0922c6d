"""Calibration epochs: episodes reference an epoch id, never a file path."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

CALIBRATION_SCHEMA = "demogate.calibration_registry/1"


class CalibrationEpoch(StrictModel):
    epoch_id: str
    entity: str = Field(description="what was calibrated, e.g. camera.scene.intrinsics")
    algorithm: str
    algorithm_version: str
    input_sample_hash: str
    parameters: dict[str, list[float] | list[list[float]] | float]
    residual: dict[str, float]
    covariance: list[list[float]] | None = None
    validation_poses: int
    operator: str
    time: float = Field(description="host clock of the capture, s")
    first_episode: str | None
    last_episode: str | None
    block_id: str


class DriftProbe(StrictModel):
    capture_id: str
    block_id: str
    purpose: Literal["probe_open", "probe_close"]
    epoch_id: str
    reprojection_rms_px: float
    threshold_px: float
    passed: bool


class EpisodeCalibrationLink(StrictModel):
    episode_uuid: str
    epochs: dict[str, str] = Field(description="entity -> epoch id")


class CalibrationRegistry(StrictModel):
    schema_version: Literal["demogate.calibration_registry/1"] = CALIBRATION_SCHEMA
    epochs: list[CalibrationEpoch]
    probes: list[DriftProbe]
    links: list[EpisodeCalibrationLink]
    quarantined_episodes: list[str] = Field(default_factory=list)

    def epoch_ids(self) -> set[str]:
        return {e.epoch_id for e in self.epochs}
