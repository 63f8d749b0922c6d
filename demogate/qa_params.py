"""The `qa` params section, read by every gate."""

from __future__ import annotations

from pydantic import Field

from schemas.common import StrictModel


class QAConfig(StrictModel):
    max_camera_drop_fraction: float = Field(ge=0, le=1)
    max_gap_ms: float = Field(gt=0)
    max_clock_uncertainty_ms: float = Field(gt=0)
    teleport_mm: float = Field(gt=0)
    max_joint_speed_rad_s: float = Field(gt=0)
    max_tracking_error_rad: float = Field(gt=0)
    max_command_gap_ms: float = Field(gt=0)
    mapping_replay_tol_mm: float = Field(gt=0)
    mapping_replay_tol_deg: float = Field(gt=0)
    mapping_replay_settle_s: float = Field(ge=0)
    ik_consistency_tol_mm: float = Field(gt=0)
    ik_consistency_tol_deg: float = Field(gt=0)
    frozen_min_samples: int = Field(ge=2)
    frozen_min_s: float = Field(gt=0)
    max_command_age_ms: float = Field(gt=0)
    watchdog_tolerance_ms: float = Field(gt=0)
