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
    straightness_window_s: float = Field(gt=0)
    straightness_min_chord_mm: float = Field(gt=0)
    min_straightness: float = Field(gt=0, le=1)
    high_frequency_cutoff_hz: float = Field(gt=0)
    max_high_frequency_rms_mm: float = Field(gt=0)
    gripper_width_tolerance_mm: float = Field(ge=0)
    gripper_follow_budget_s: float = Field(gt=0)
    gripper_min_stroke_mm: float = Field(gt=0)
    gripper_chatter_window_s: float = Field(gt=0)
    gripper_chatter_max_edges: int = Field(ge=1)
    max_transition_jump_mm: float = Field(gt=0)
