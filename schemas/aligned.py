"""Aligned episodes: every stream resampled onto a master timeline with age, uncertainty and masks."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

ALIGNED_SCHEMA = "demogate.aligned_index/1"

MASK_KINDS = ("pad", "missing", "repeated", "interpolated", "stale")


class StreamAlignment(StrictModel):
    stream: str
    method: Literal["linear", "slerp", "hold", "nearest", "master"]
    max_age_s: float
    stale_age_s: float
    offset_s: float
    offset_uncertainty_s: float
    mask_counts: dict[str, int]
    age_p50_s: float
    age_max_s: float


class AlignedEpisode(StrictModel):
    episode_uuid: str
    file: str
    master_stream: str
    n_frames: int
    trimmed_frames: int = Field(description="master frames outside the span common to all streams")
    fps: float
    calibration_epochs: dict[str, str]
    streams: list[StreamAlignment]
    raw_hashes: dict[str, str] = Field(description="raw file -> sha256 this episode was aligned from")


class AlignedIndex(StrictModel):
    schema_version: Literal["demogate.aligned_index/1"] = ALIGNED_SCHEMA
    master_stream: str
    fps: float
    episodes: list[AlignedEpisode]
