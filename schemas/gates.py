"""Gate reports: per-check results and per-episode verdicts with machine-readable reasons."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.common import StrictModel, Verdict
from schemas.imported import NotApplicable

GATE_SCHEMA = "demogate.gate_report/1"


class Reason(StrictModel):
    code: str
    detail: str
    modality: str | None = Field(
        default=None, description="the stream a conditional verdict lacks or degrades (e.g. camera.wrist): a split "
                                  "whose question does not read it may admit the episode; None: the whole episode")


class EpisodeVerdict(StrictModel):
    episode_uuid: str
    verdict: Verdict
    reasons: list[Reason] = Field(default_factory=list)

    @model_validator(mode="after")
    def _non_pass_needs_reason(self) -> "EpisodeVerdict":
        if self.verdict != Verdict.PASS and not self.reasons:
            raise ValueError(f"episode {self.episode_uuid}: verdict {self.verdict} without a reason")
        return self


class CheckResult(StrictModel):
    name: str
    passed: bool
    detail: str
    measured: dict[str, float | int | str] = Field(default_factory=dict)
    blocks_promotion: bool = Field(False, description="a failure fails the gate as a whole (promotion rule)")


class GateReport(StrictModel):
    schema_version: Literal["demogate.gate_report/1"] = GATE_SCHEMA
    gate: Literal["ingest", "A", "B", "C", "D", "E"] = Field(description="ingest: its schema findings, as a gate")
    title: str
    checks: list[CheckResult]
    episodes: list[EpisodeVerdict]
    passed: bool
    tables: dict[str, list[dict]] = Field(default_factory=dict, description="named tables for the report")
    not_applicable: list[NotApplicable] = Field(
        default_factory=list, description="checks this gate could not run on these episodes, and why (imported "
                                          "recordings lack what they read); reported, never faked")

    def verdict_of(self, episode_uuid: str) -> EpisodeVerdict | None:
        for verdict in self.episodes:
            if verdict.episode_uuid == episode_uuid:
                return verdict
        return None
