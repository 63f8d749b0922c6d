"""Split manifests named by the question they answer, with frozen UUID lists."""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import Field, model_validator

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

    @model_validator(mode="after")
    def _frozen_lists_follow_their_query(self) -> "SplitManifest":
        """Promotion rules: no episode on both sides, and the lists are the ones the preserved query produced.

        Every stage that reads a manifest re-checks this, so an edited manifest is refused wherever it goes.
        """
        both = sorted(set(self.train) & set(self.test))
        if both:
            raise ValueError(f"train: {len(both)} episode(s) also in test (overlap across the split): {both[:3]}")
        if hashlib.sha256(self.query.encode()).hexdigest() != self.query_hash:
            raise ValueError("query_hash: the query that produced the lists was not preserved (hash differs)")
        admitted = json.loads(self.query).get("admitted")
        if admitted is not None and sorted(self.train + self.test) != sorted(admitted):
            raise ValueError("train: the UUID lists are not the admitted episodes of the preserved query")
        return self

