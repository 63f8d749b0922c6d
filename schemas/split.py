"""Split manifests named by the question they answer, with frozen UUID lists; collection coverage."""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import Field, model_validator

from schemas.common import StrictModel

SPLIT_SCHEMA = "demogate.split_manifest/2"
COVERAGE_SCHEMA = "demogate.coverage/1"

HoldoutUnit = Literal["episode", "object_instance", "operator_id", "scene_id", "calibration_epoch"]
# Every unit the overlap audit compares across train/test, whatever the question holds out.
AUDIT_UNITS: tuple[str, ...] = ("episode", "object_instance", "operator_id", "scene_id", "calibration_epoch",
                                "block_id")


class Exclusion(StrictModel):
    episode_uuid: str
    verdict: str
    reasons: list[str]


class OverlapAudit(StrictModel):
    units_checked: list[str]
    forbidden: list[str] = Field(description="units that must not cross train/test for this question")
    overlaps: dict[str, list[str]] = Field(description="unit -> values found on both sides (reported for every "
                                                       "unit: shared operators in an in-domain split are a condition "
                                                       "to report, not leakage)")

    @property
    def leaks(self) -> dict[str, list[str]]:
        return {u: v for u, v in self.overlaps.items() if u in self.forbidden and v}

    @property
    def empty(self) -> bool:
        return not self.leaks


class SplitManifest(StrictModel):
    schema_version: Literal["demogate.split_manifest/2"] = SPLIT_SCHEMA
    name: str
    question: str
    holdout_unit: HoldoutUnit
    reads: list[str] = Field(description="streams the question's experiments read; a conditional episode whose "
                                         "missing modality is among them is excluded")
    seed: int
    query: str
    query_hash: str
    train: list[str]
    test: list[str]
    admitted_conditional: list[str] = Field(default_factory=list,
                                            description="admitted episodes whose verdict is conditional")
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
        if not self.audit.empty:
            raise ValueError(f"audit: forbidden units cross train/test: {self.audit.leaks}")
        return self


class CoverageCell(StrictModel):
    values: dict[str, str] = Field(description="dimension -> value")
    collected: int = Field(ge=0, description="episodes recorded in this cell, whatever their verdict")
    admitted: int = Field(ge=0, description="episodes of this cell admitted to at least one split")


class Coverage(StrictModel):
    """Collection coverage over the cross product of the configured dimensions (seed 000 section 7.3).

    A calibration epoch belongs to one block (one operator in one scene), so it is crossed only with its own
    operator and scene; an operator x scene pair never collected appears once, with epoch ``(no block)``.
    Empty cells, not totals, drive the next collection plan.
    """

    schema_version: Literal["demogate.coverage/1"] = COVERAGE_SCHEMA
    dimensions: list[str]
    values: dict[str, list[str]] = Field(description="dimension -> values crossed (observed plus expected)")
    cells: list[CoverageCell] = Field(description="every cell of the cross product, empty ones included")

    @property
    def empty_cells(self) -> list[CoverageCell]:
        return [c for c in self.cells if c.admitted == 0]
