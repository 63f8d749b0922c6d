"""Train-only normalisation statistics of a release, one file per split manifest (convert -> train)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

RELEASE_STATS_SCHEMA = "demogate.release_stats/1"


class RangeAuditEntry(StrictModel):
    """One dimension of one feature: physical range over train beside the held-out outliers it normalises to."""

    feature: str
    dim: int
    name: str | None
    train_min: float
    train_max: float
    train_mean: float
    train_std: float
    heldout_min: float | None = Field(description="None: the split holds no held-out episode")
    heldout_max: float | None
    heldout_max_abs_z: float | None = Field(description="largest |x - mean| / std over held-out rows")
    heldout_episode_uuid: str | None = Field(description="the held-out episode holding that largest |z|")


class SplitStats(StrictModel):
    schema_version: Literal["demogate.release_stats/1"] = RELEASE_STATS_SCHEMA
    split: str
    query_hash: str = Field(description="query hash of the split manifest the train list came from")
    train_episode_uuids: list[str]
    train_episode_indices: list[int] = Field(description="LeRobot episode_index of each train uuid, same order")
    heldout_episode_uuids: list[str]
    quantiles: list[float]
    replaces_meta_stats: bool = Field(description="true: meta/stats.json holds exactly these statistics")
    image_frames: str = Field(description="how image statistics were obtained")
    stats: dict[str, dict[str, list]] = Field(description="feature -> stat -> value, in LeRobot's stats layout")
    range_audit: list[RangeAuditEntry]
