"""Base model and shared enums of the demogate contracts."""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class StrictModel(BaseModel):
    """Unknown keys are errors: a mistyped field must never be silently dropped."""

    model_config = ConfigDict(extra="forbid")


class Verdict(StrEnum):
    PASS = "pass"
    CONDITIONAL = "conditional"
    QUARANTINE = "quarantine"
    REJECT = "reject"


# Ordered from best to worst: combining gate verdicts keeps the worst one.
VERDICT_ORDER = [Verdict.PASS, Verdict.CONDITIONAL, Verdict.QUARANTINE, Verdict.REJECT]


def worst_verdict(verdicts: list[Verdict]) -> Verdict:
    if not verdicts:
        return Verdict.PASS
    return max(verdicts, key=VERDICT_ORDER.index)


class AuthorityState(StrEnum):
    HUMAN_DEMO = "HUMAN_DEMO"
    POLICY_AUTONOMOUS = "POLICY_AUTONOMOUS"
    INTERVENTION_REQUESTED = "INTERVENTION_REQUESTED"
    HUMAN_RECOVERY = "HUMAN_RECOVERY"
    HUMAN_CORRECTION = "HUMAN_CORRECTION"
    RETURN_PENDING = "RETURN_PENDING"
    SAFE_HOLD = "SAFE_HOLD"
    PROTECTIVE_STOP = "PROTECTIVE_STOP"
    EPISODE_TERMINATED = "EPISODE_TERMINATED"
    RESET_IN_PROGRESS = "RESET_IN_PROGRESS"


# Integer codes for the per-frame authority feature of the LeRobot export.
AUTHORITY_CODES = {state: i for i, state in enumerate(AuthorityState)}


class SafetyEventKind(StrEnum):
    WATCHDOG = "watchdog"
    CONSTRAINT_REJECTION = "constraint_rejection"
    PROTECTIVE_STOP = "protective_stop"
    ESTOP = "estop"


# Per-frame code of the safety event at a frame (the first master frame at or after the event): 0 none,
# -1 unknown (the source records no safety events).
SAFETY_EVENT_CODES = {kind: i + 1 for i, kind in enumerate(SafetyEventKind)}
SAFETY_EVENT_NONE, SAFETY_EVENT_UNKNOWN = 0, -1


class TaskFailure(StrEnum):
    GRASP_MISS = "grasp_miss"
    INSERTION_JAM = "insertion_jam"
    TIMEOUT = "timeout"
    UNSATISFIED_CONTACT = "unsatisfied_contact"
    SAFETY_STOP = "safety_stop"


class RejectionCode(StrEnum):
    NONE = "none"
    JOINT_LIMIT = "joint_limit"
    WORKSPACE = "workspace"
    RATE = "rate"
    FORCE = "force"


class Provenance(StrEnum):
    NATIVE = "native"
    CONVERTED = "converted"
    MAPPED = "mapped"
    UNKNOWN = "unknown"


NOT_APPLICABLE_SCHEMA = "demogate.stage_not_applicable/1"
NOT_APPLICABLE_FILE = "NOT_APPLICABLE.json"


class StageNotApplicable(StrictModel):
    """Written in place of a stage's output when its input gives it nothing to do (e.g. no episode of an
    imported session is admitted to a split): the stage ran, and says why it produced nothing. A later
    stage that finds this record in its input writes its own, naming the cause, instead of failing."""

    schema_version: Literal["demogate.stage_not_applicable/1"] = NOT_APPLICABLE_SCHEMA
    stage: str
    reason: str
    cause: str = Field(description="the input that made it so: an upstream record or the stage's own finding")
