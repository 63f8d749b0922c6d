"""Contracts of the immutable release store: semantic versions, role approvals, published versions, derivations.

A published version is a read-only directory ``<store>/<version>/`` holding the dataset, its manifest,
lineage, the approvals it was published under and a ``release.json`` listing every file's sha256. A
version is published once; a change is a new version whose ``parent_version`` names the one it came from.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal, get_args

from pydantic import AfterValidator, Field

from schemas.calibration import CalibrationEpoch
from schemas.common import StrictModel
from schemas.gates import CheckResult

APPROVAL_SCHEMA = "demogate.release_approval/1"
PUBLISHED_SCHEMA = "demogate.published_release/1"
INDEX_SCHEMA = "demogate.release_index/1"
CORRECTION_SCHEMA = "demogate.calibration_correction/1"
DERIVATION_SCHEMA = "demogate.release_derivation/2"
# Gate E's report, relative to the project (convert's candidate) or to a derived candidate and a published
# version; its table ``release`` names the manifest (version, sha256) the gate checked.
GATE_E_REPORT = "reports/gates/gate_e.json"
GATE_E_RELEASE_TABLE = "release"

# semver.org 2.0.0: MAJOR.MINOR.PATCH without leading zeros, optional dot-separated pre-release.
SEMVER_RE = re.compile(
    r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)"
    r"(?:-((?:0|[1-9]\d*|\d*[A-Za-z-][0-9A-Za-z-]*)(?:\.(?:0|[1-9]\d*|\d*[A-Za-z-][0-9A-Za-z-]*))*))?$")


def check_semver(value: str) -> str:
    if not SEMVER_RE.match(value):
        raise ValueError(f"{value!r} is not a semantic version MAJOR.MINOR.PATCH[-pre.release]")
    return value


SemVer = Annotated[str, AfterValidator(check_semver)]


def semver_key(version: str) -> tuple:
    """Sort key with semver precedence: a pre-release sorts before its release, numeric ids numerically."""
    match = SEMVER_RE.match(check_semver(version))
    core = tuple(int(match.group(i)) for i in (1, 2, 3))
    pre = match.group(4)
    if pre is None:
        return core, (1,)
    ids = tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in pre.split("."))
    return core, (0, ids)


# Seed 000: the collector is not the sole approver; each role signs the fields it owns.
Role = Literal["robot_owner", "perception_owner", "ml_owner", "cell_safety_owner"]
ROLES: tuple[str, ...] = ("robot_owner", "perception_owner", "ml_owner", "cell_safety_owner")


class ApprovalRecord(StrictModel):
    """One person's sign-off of one role for one exact manifest: a changed manifest needs a new one."""

    schema_version: Literal["demogate.release_approval/1"] = APPROVAL_SCHEMA
    version: SemVer
    manifest_sha256: str
    role: Role
    approver: str
    approved_at: str = Field(description="UTC, ISO 8601")
    command: str = Field(description="the exact command line that recorded this approval")
    sections: dict[str, str] = Field(description="manifest section this role is responsible for -> sha256 of its "
                                                 "canonical JSON: what the approver looked at")
    note: str | None = None


class PublishedRelease(StrictModel):
    """``release.json`` of a published version: written before the version becomes visible, never after."""

    schema_version: Literal["demogate.published_release/1"] = PUBLISHED_SCHEMA
    version: SemVer
    parent_version: SemVer | None
    manifest_sha256: str
    published_at: str
    command: str
    approvals: list[ApprovalRecord]
    derivation: str | None = Field(description="file of the derivation record; None for a version built by convert")
    files: dict[str, str] = Field(description="path relative to the version directory -> sha256, every file except "
                                              "release.json itself")


class ReleaseIndexEntry(StrictModel):
    version: SemVer
    parent_version: SemVer | None
    manifest_sha256: str
    published_at: str
    transform: str | None = Field(description="derivation transform; None for a version built by convert")
    approvers: dict[str, str] = Field(description="role -> approver")


class ReleaseIndex(StrictModel):
    """``<store>/index.json``: a view rebuilt from the version directories after each publish, never the truth."""

    schema_version: Literal["demogate.release_index/1"] = INDEX_SCHEMA
    releases: list[ReleaseIndexEntry]


class CalibrationCorrection(StrictModel):
    """A replacement calibration epoch, as a re-run of calibrate registers it, and the epoch it replaces.

    ``epoch.first_episode`` .. ``epoch.last_episode`` (collection order of ``epoch.block_id``) bound the
    episodes whose link to ``replaces`` moves to ``epoch.epoch_id``."""

    schema_version: Literal["demogate.calibration_correction/1"] = CORRECTION_SCHEMA
    replaces: str = Field(description="epoch id the parent release's affected episodes point at")
    reason: str
    epoch: CalibrationEpoch


Transform = Literal["calibration_correction"]
TRANSFORMS: tuple[str, ...] = get_args(Transform)


class ProbeResidual(StrictModel):
    capture_id: str
    camera: str
    purpose: str
    views: int
    before_rms_px: float = Field(description="fixture corners reprojected under the replaced epoch, capture px")
    after_rms_px: float = Field(description="the same corners under the corrected epoch, capture px")
    threshold_px: float


class CorrectionValidation(StrictModel):
    """Before/after figure of a calibration correction, measured on the block's drift-probe captures."""

    metric: str
    probes: list[ProbeResidual]
    before_rms_px: float = Field(description="RMS over every probe corner, replaced epoch")
    after_rms_px: float = Field(description="RMS over every probe corner, corrected epoch")
    passed: bool = Field(description="every probe reprojects within its threshold under the corrected epoch")


class GateEvidence(StrictModel):
    """Gate E's core function run by derive on the derived candidate (the gate E stage checks only
    ``data/release``): the same round trip and trace to raw, bound to the derived manifest."""

    report_file: str = Field(description="the report inside the candidate (GATE_E_REPORT)")
    report_sha256: str
    manifest_sha256: str = Field(description="the manifest the gate checked: the candidate's own")
    passed: bool
    checks: dict[str, bool]


class DerivationRecord(StrictModel):
    """How a derived version was made from its published parent (``derivation.json``)."""

    schema_version: Literal["demogate.release_derivation/2"] = DERIVATION_SCHEMA
    version: SemVer
    parent_version: SemVer
    parent_manifest_sha256: str
    transform: Transform
    parameters: dict[str, str] = Field(description="transform inputs: the correction file and its sha256, the "
                                                   "replaced and new epoch ids, the reason")
    affected_episodes: list[str]
    validation: CorrectionValidation
    moved_episodes: dict[str, int] = Field(description="episodes whose per-frame calibration epoch value changed "
                                                       "(their table row was shared with unaffected episodes) -> "
                                                       "new row")
    dataset_checks: list[CheckResult] = Field(description="the derived dataset re-read with the stock loader: "
                                                          "per-frame epoch values, epoch table and stats agree with "
                                                          "the manifest")
    gate_e: GateEvidence
    files_from_parent: int = Field(description="dataset files hard-linked (or copied) unchanged from the parent")
    files_written: list[str] = Field(description="files this derivation wrote anew")
    created_at: str
    command: str
