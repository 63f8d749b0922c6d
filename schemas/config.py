"""Params sections read by more than one stage (robot, task card).

Stage-specific params models live with their stage; these two are shared
contracts because every stage that touches actions or success needs them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel


class SafetyLimits(StrictModel):
    velocity_scale: float = Field(gt=0, le=1, description="fraction of the model's joint velocity limits")
    workspace_min_m: tuple[float, float, float]
    workspace_max_m: tuple[float, float, float]
    force_limit_n: float = Field(gt=0)


class RobotConfig(StrictModel):
    name: Literal["panda", "ur5e"]
    dof: int = Field(ge=6, le=7)
    gripper: str
    safety: SafetyLimits


class PegInstance(StrictModel):
    shape: Literal["square", "round"]
    size_mm: float = Field(gt=0)
    height_mm: float = Field(gt=0)
    mass_kg: float = Field(gt=0)
    rgba: tuple[float, float, float, float]


class SuccessCriterion(StrictModel):
    min_depth_mm: float = Field(gt=0)
    max_lateral_mm: float = Field(gt=0)
    max_tilt_deg: float = Field(gt=0)


class Termination(StrictModel):
    max_duration_s: float = Field(gt=0)
    rule: str


class TaskCard(StrictModel):
    """Versioned task card: physical success is computed from it, never from the prompt."""

    card_version: str
    instruction: str
    object_family: str
    object_instances: dict[str, PegInstance]
    fixture_version: str
    hole_clearance_mm: float = Field(gt=0)
    success: SuccessCriterion
    allowed_contact: list[str]
    termination: Termination
    initial_state_bins: dict[str, int] = Field(
        description="bin name -> index of the initial-state bin grid around the nominal peg pose"
    )
