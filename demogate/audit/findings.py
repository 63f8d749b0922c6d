"""What an audit check reports: findings, and the checks that could not run on this dataset."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import IntEnum
from typing import Any


class Severity(IntEnum):
    """Ordered, so ``--fail-on warning`` also fails on errors."""

    INFO = 0
    WARNING = 1
    ERROR = 2

    @classmethod
    def parse(cls, name: str) -> "Severity":
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"severity {name!r}: expected one of {[s.name.lower() for s in cls]}") from None


@dataclass(frozen=True)
class Finding:
    """One defect found: which check, how bad, where (episode, file, feature), and the numbers behind it."""

    check: str
    severity: Severity
    message: str
    file: str | None = None
    episode: int | None = None
    feature: str | None = None
    evidence: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["severity"] = self.severity.name.lower()
        return out


@dataclass(frozen=True)
class Skipped:
    """A check that did not apply to what the dataset holds, and why."""

    check: str
    reason: str


class CheckNotApplicable(Exception):
    """Raised by a check whose inputs the dataset does not hold; the runner records it as skipped."""
