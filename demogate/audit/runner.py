"""Run every check that applies to a dataset and gather one report."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from demogate.audit.checks import CHECKS, AuditContext, RobotLimits
from demogate.audit.dataset import INFO, AuditDataset, load
from demogate.audit.findings import CheckNotApplicable, Finding, Severity, Skipped

REPORT_VERSION = "demogate.audit/1"


@dataclass
class AuditReport:
    dataset: str
    robot: str | None
    findings: list[Finding]
    ran: list[str]
    skipped: list[Skipped]
    episodes: int
    frames: int
    seconds: float
    usable: bool  # False: not a LeRobot v3 dataset this audit can read at all
    counts: dict[str, int] = field(default_factory=dict)

    def worst(self) -> Severity | None:
        return max((f.severity for f in self.findings), default=None)

    def to_dict(self) -> dict[str, Any]:
        return {"report_version": REPORT_VERSION, "dataset": self.dataset, "robot": self.robot,
                "usable": self.usable, "episodes": self.episodes, "frames": self.frames,
                "seconds": round(self.seconds, 4), "counts": self.counts, "checks_run": self.ran,
                "checks_skipped": [{"check": s.check, "reason": s.reason} for s in self.skipped],
                "findings": [f.to_dict() for f in self.findings]}


def run_checks(ds: AuditDataset, ctx: AuditContext) -> tuple[list[Finding], list[str], list[Skipped]]:
    findings, ran, skipped = list(ds.findings), [], []
    for name, check in CHECKS.items():
        try:
            findings += check(ds, ctx)
        except CheckNotApplicable as exc:
            skipped.append(Skipped(name, str(exc)))
        except (ValueError, TypeError, KeyError, IndexError, ArithmeticError) as exc:
            # Input no check foresaw: one failed check is reported (and fails the gate), the others still run.
            findings.append(Finding("audit.check_failed", Severity.ERROR, f"check {name} could not run on this "
                                    f"dataset ({type(exc).__name__}: {exc})", feature=name))
        else:
            ran.append(name)
    findings.sort(key=lambda f: (-f.severity, f.episode if f.episode is not None else -1, f.check))
    return findings, ran, skipped


def _is_hdf5_directory(root: Path) -> bool:
    from demogate.audit.hdf5 import is_hdf5_directory

    return is_hdf5_directory(root)


def audit(root: str | Path, robot: RobotLimits | None = None, decode_videos: bool = False) -> AuditReport:
    """Read the dataset at ``root`` (never writing to it) and run every applicable check.

    ``decode_videos`` decodes every video frame instead of only demuxing the packets (slower; also finds
    corrupt frame payloads).
    """
    start = time.perf_counter()
    hdf5 = not (Path(root) / "meta").is_dir() and _is_hdf5_directory(Path(root))
    if hdf5:
        from demogate.audit.hdf5 import load_hdf5  # the importer's stack is only loaded for HDF5 input

        ds = load_hdf5(root)
    else:
        ds = load(root, decode_videos=decode_videos)
    findings, ran, skipped = run_checks(ds, AuditContext(robot=robot))
    counts = {s.name.lower(): sum(f.severity == s for f in findings) for s in Severity}
    return AuditReport(dataset=str(root), robot=robot.name if robot else None, findings=findings, ran=ran,
                       skipped=skipped, episodes=len(ds.episodes),
                       frames=sum(e.length for e in ds.episodes.values()),
                       seconds=time.perf_counter() - start, counts=counts,
                       usable=ds.info is not None and (not hdf5 or bool(ds.episodes)))


def unusable_reason(report: AuditReport) -> str | None:
    if report.usable:
        return None
    first = next((f for f in report.findings if f.file and f.file.endswith(INFO)), None) or next(
        (f for f in report.findings if f.check.startswith("structure.")), None)
    if first is None:
        return f"{report.dataset}: not a LeRobot v3 dataset"
    return f"{Path(report.dataset) / first.file}: {first.message}"
