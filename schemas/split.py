"""Split manifests named by the question they answer, with frozen UUID lists."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

SPLIT_SCHEMA = "demogate.split_manifest/1"


class Exclusion(StrictModel):
    episode_uuid: str
    verdict: str
    reasons: list[str]


class OverlapAudit(StrictModel):
    units_checked: list[str]
    overlaps: dict[str, list[str]] = Field(description="unit -> values found on both sides")

    @property
    def empty(self) -> bool:
        return not any(self.overlaps.values())


class SplitManifest(StrictModel):
    schema_version: Literal["demogate.split_manifest/1"] = SPLIT_SCHEMA
    name: str
    question: str
    holdout_unit: Literal["episode", "object_instance", "operator_id", "scene_id", "calibration_epoch"]
    seed: int
    query: str
    query_hash: str
    train: list[str]
    test: list[str]
    excluded: list[Exclusion]
    audit: OverlapAudit
