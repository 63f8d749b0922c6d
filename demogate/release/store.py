"""The immutable release store: one read-only directory per published semantic version.

Layout of ``<store>/`` (default ``releases/`` at the project root)::

    <version>/            a published version: dataset/, manifest.json, lineage.json, approvals/,
                          reports/gates/gate_e.json (the gate E report it was published on),
                          [derivation.json, calibration_correction.json], release.json (file hashes)
    index.json            a view of the published versions, rebuilt after each publish
    .approvals/<version>/ approvals recorded against candidates, before publishing
    .candidates/<version>/ derived candidates waiting for approval
    .publishing-*         a publish in progress or killed mid-way: never a release, removed by the next one

Only names that are semantic versions and hold ``release.json`` are releases. A version becomes visible by
one ``os.rename`` of a completely written temporary sibling, so a killed publish leaves either nothing or
the whole version; an existing version directory is never written again.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_model, sha256_file
from demogate.stage import force_rmtree
from schemas.gates import GateReport
from schemas.release import ReleaseLineage, ReleaseManifest
from schemas.release_store import (
    GATE_E_RELEASE_TABLE,
    GATE_E_REPORT,
    SEMVER_RE,
    ApprovalRecord,
    DerivationRecord,
    PublishedRelease,
    ReleaseIndex,
    ReleaseIndexEntry,
    semver_key,
)

DEFAULT_STORE = Path("releases")
MANIFEST_FILE = "manifest.json"
LINEAGE_FILE = "lineage.json"
RELEASE_FILE = "release.json"
DERIVATION_FILE = "derivation.json"
CORRECTION_FILE = "calibration_correction.json"
APPROVALS_DIR = "approvals"
INDEX_FILE = "index.json"
PENDING_DIR = ".approvals"
CANDIDATES_DIR = ".candidates"
STAGING_PREFIX = ".publishing-"
LOCK_FILE = ".lock"
# Files a candidate may carry beside its manifest and dataset; they travel into the published version.
CANDIDATE_EXTRAS = (DERIVATION_FILE, CORRECTION_FILE)


def utc_now() -> str:
    return datetime.now(UTC).isoformat()


def git_state() -> tuple[str, bool]:
    """The checked-out commit and whether tracked files differ from it: lineage of what built a release."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                    text=True, check=True).stdout.strip())
        return commit, dirty
    except (OSError, subprocess.CalledProcessError):
        return "unknown", True


@dataclass
class Candidate:
    """A complete, unpublished release: ``data/release`` from convert, or a derived one under ``.candidates``."""

    root: Path
    manifest: ReleaseManifest
    manifest_sha256: str
    lineage: Path
    extras: dict[str, Path] = field(default_factory=dict)

    @property
    def version(self) -> str:
        return self.manifest.version

    @property
    def dataset(self) -> Path:
        return self.root / self.manifest.dataset_dir

    @property
    def derivation(self) -> DerivationRecord | None:
        path = self.extras.get(DERIVATION_FILE)
        return None if path is None else read_model(path, DerivationRecord)

    @property
    def gate_e_report(self) -> Path:
        """A derived candidate carries the report derive wrote; convert's ``data/release`` is checked by the
        gate E stage, whose report lies under the project beside ``data/``."""
        if DERIVATION_FILE in self.extras:
            return self.root / GATE_E_REPORT
        return self.root.parent.parent / GATE_E_REPORT


def require_gate_e(candidate: Candidate, report_file: Path | None = None) -> GateReport:
    """The candidate's gate E report (or ``report_file``), passed and about this very manifest; refuses
    otherwise."""
    path = candidate.gate_e_report if report_file is None else report_file
    if not path.is_file():
        how = "derive writes it" if DERIVATION_FILE in candidate.extras else "run the gate_e stage"
        raise InputError(path, f"no gate E report for candidate {candidate.version} ({how}): a release is published "
                               "only after gate E passed on it", field="passed")
    report = read_model(path, GateReport)
    if report.gate != "E":
        raise InputError(path, f"report of gate {report.gate}, not gate E", field="gate")
    if not report.passed:
        failed = [c.name for c in report.checks if not c.passed]
        raise InputError(path, f"gate E did not pass on candidate {candidate.version} (failed checks: "
                               f"{', '.join(failed) or 'none'}; not applicable: "
                               f"{', '.join(n.item for n in report.not_applicable) or 'none'})", field="passed")
    rows = report.tables.get(GATE_E_RELEASE_TABLE) or [{}]
    checked = str(rows[0].get("manifest_sha256"))
    if checked != candidate.manifest_sha256:
        raise InputError(path, f"gate E checked manifest {checked[:12]}, the candidate is "
                               f"{candidate.manifest_sha256[:12]}: rerun gate E on this candidate",
                         field=f"tables.{GATE_E_RELEASE_TABLE}.manifest_sha256")
    return report


def load_candidate(root: str | Path) -> Candidate:
    """Read a candidate directory; its lineage is ``lineage.json`` inside or, for convert's
    ``data/release``, the ``release_lineage.json`` beside it (kept out of the DVC-tracked output)."""
    root = Path(root)
    manifest_path = root / MANIFEST_FILE
    manifest = read_model(manifest_path, ReleaseManifest)
    sha = sha256_file(manifest_path)
    lineage = root / LINEAGE_FILE
    if not lineage.is_file():
        lineage = root.parent / "release_lineage.json"
    record = read_model(lineage, ReleaseLineage)
    if record.manifest_sha256 != sha or record.version != manifest.version:
        raise InputError(lineage, f"lineage names manifest {record.manifest_sha256[:12]} of version {record.version}, "
                                  f"the candidate is {sha[:12]} of version {manifest.version}",
                         field="manifest_sha256")
    if not (root / manifest.dataset_dir).is_dir():
        raise InputError(manifest_path, f"dataset directory {manifest.dataset_dir} missing", field="dataset_dir")
    extras = {name: root / name for name in CANDIDATE_EXTRAS if (root / name).is_file()}
    return Candidate(root, manifest, sha, lineage, extras)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _place(src: Path, dst: Path, link: bool) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        with contextlib.suppress(OSError):
            os.link(src, dst)
            return
    shutil.copyfile(src, dst)
    with open(dst, "rb") as fh:
        os.fsync(fh.fileno())


def make_read_only(root: Path) -> None:
    for dirpath, dirnames, filenames in os.walk(root, topdown=False):
        for name in filenames:
            os.chmod(os.path.join(dirpath, name), 0o444)
        for name in dirnames:
            os.chmod(os.path.join(dirpath, name), 0o555)
    os.chmod(root, 0o555)


class ReleaseStore:
    def __init__(self, root: str | Path = DEFAULT_STORE):
        self.root = Path(root)

    # -- reading --------------------------------------------------------------------------------

    def version_dir(self, version: str) -> Path:
        return self.root / version

    def published_versions(self) -> list[str]:
        if not self.root.is_dir():
            return []
        names = [p.name for p in self.root.iterdir()
                 if p.is_dir() and SEMVER_RE.match(p.name) and (p / RELEASE_FILE).is_file()]
        return sorted(names, key=semver_key)

    def is_published(self, version: str) -> bool:
        return (self.version_dir(version) / RELEASE_FILE).is_file()

    def record(self, version: str) -> PublishedRelease:
        path = self.version_dir(version) / RELEASE_FILE
        if not path.is_file():
            raise InputError(self.root, f"version {version} is not published (published: "
                                        f"{', '.join(self.published_versions()) or 'none'})", field="version")
        return read_model(path, PublishedRelease)

    def manifest(self, version: str) -> ReleaseManifest:
        self.record(version)
        return read_model(self.version_dir(version) / MANIFEST_FILE, ReleaseManifest)

    def verify(self, version: str) -> list[str]:
        """Problems with a published version's files: changed, missing or extra (empty when intact)."""
        record = self.record(version)
        root = self.version_dir(version)
        problems = []
        present = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()} - {RELEASE_FILE}
        for rel, sha in record.files.items():
            if rel not in present:
                problems.append(f"{rel}: missing")
            elif sha256_file(root / rel) != sha:
                problems.append(f"{rel}: content differs from release.json")
        problems += [f"{rel}: not listed in release.json" for rel in sorted(present - set(record.files))]
        return problems

    def index(self) -> ReleaseIndex:
        entries = []
        for version in self.published_versions():
            record = self.record(version)
            transform = None
            if record.derivation is not None:
                transform = read_model(self.version_dir(version) / record.derivation, DerivationRecord).transform
            approvers: dict[str, list[str]] = {}
            for a in record.approvals:
                approvers.setdefault(a.role, []).append(a.approver)
            entries.append(ReleaseIndexEntry(
                version=version, parent_version=record.parent_version, manifest_sha256=record.manifest_sha256,
                published_at=record.published_at, transform=transform,
                approvers={role: ",".join(sorted(names)) for role, names in approvers.items()}))
        return ReleaseIndex(releases=entries)

    # -- guards (convert and derive call these before building anything) ------------------------

    def require_published(self, version: str, file: str | Path, field: str) -> None:
        if not self.is_published(version):
            raise InputError(file, f"parent version {version} is not published in {self.root} (published: "
                                   f"{', '.join(self.published_versions()) or 'none'})", field=field)

    def refuse_republish(self, version: str, manifest_sha256: str, file: str | Path, field: str) -> None:
        """A published version's manifest is fixed: the same version with other content needs a new number."""
        if self.is_published(version):
            published = self.record(version).manifest_sha256
            if published != manifest_sha256:
                raise InputError(file, f"version {version} is already published in {self.root} with manifest "
                                       f"{published[:12]}; this build's manifest is {manifest_sha256[:12]}: bump "
                                       f"{field}", field=field)

    # -- paths for unpublished state ------------------------------------------------------------

    def pending_dir(self, version: str) -> Path:
        return self.root / PENDING_DIR / version

    def candidate_dir(self, version: str) -> Path:
        return self.root / CANDIDATES_DIR / version

    # -- writing --------------------------------------------------------------------------------

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """One writer at a time; the kernel drops the lock when its holder dies, even by SIGKILL."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / LOCK_FILE, "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def remove_staging(self) -> list[Path]:
        """Temporary siblings left by a killed publish; call under the lock."""
        stale = sorted(self.root.glob(f"{STAGING_PREFIX}*")) if self.root.is_dir() else []
        for path in stale:
            force_rmtree(path)
        return stale

    def write_index(self) -> None:
        tmp = self.root / f".{INDEX_FILE}.tmp"
        tmp.write_text(self.index().model_dump_json(indent=2) + "\n")
        os.replace(tmp, self.root / INDEX_FILE)

    def publish(self, candidate: Candidate, approvals: list[ApprovalRecord], command: str,
                progress: Callable[[int, int, str], None] | None = None) -> Path:
        """Build ``<version>`` in a temporary sibling, make it read-only, and rename it into place.

        The caller has checked the approvals; this refuses an existing version, an unpublished parent, or a
        candidate gate E has not passed on."""
        version = candidate.version
        require_gate_e(candidate)
        with self.lock():
            self.remove_staging()
            target = self.version_dir(version)
            if target.exists():
                raise InputError(target, f"version {version} is already published; a published version is never "
                                         "written again: give the candidate a new version", field="version")
            if candidate.manifest.parent_version is not None:
                self.require_published(candidate.manifest.parent_version, candidate.root / MANIFEST_FILE,
                                       "parent_version")
            staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{version}-", dir=self.root))
            # Files already inside the store are immutable: a derived version shares them by hard link.
            link = candidate.root.resolve().is_relative_to(self.root.resolve())
            files = [(str(p.relative_to(candidate.root)), p) for p in sorted(candidate.dataset.rglob("*"))
                     if p.is_file()]
            files += [(MANIFEST_FILE, candidate.root / MANIFEST_FILE), (LINEAGE_FILE, candidate.lineage),
                      (GATE_E_REPORT, candidate.gate_e_report)]
            files += sorted(candidate.extras.items())
            for i, (rel, src) in enumerate(files):
                if progress is not None:
                    progress(i + 1, len(files), rel)
                _place(src, staging / rel, link)
            if sha256_file(staging / MANIFEST_FILE) != candidate.manifest_sha256:
                raise InputError(candidate.root / MANIFEST_FILE, "manifest changed while publishing", field="sha256")
            # The copy is what the version is published on: it must still be the report checked above.
            require_gate_e(candidate, staging / GATE_E_REPORT)
            for a in approvals:
                path = staging / APPROVALS_DIR / f"{a.role}.{a.approver}.json"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(a.model_dump_json(indent=2) + "\n")
            hashes = {str(p.relative_to(staging)): sha256_file(p) for p in sorted(staging.rglob("*")) if p.is_file()}
            record = PublishedRelease(
                version=version, parent_version=candidate.manifest.parent_version,
                manifest_sha256=candidate.manifest_sha256, published_at=utc_now(), command=command,
                approvals=approvals, derivation=DERIVATION_FILE if DERIVATION_FILE in candidate.extras else None,
                files=hashes)
            with open(staging / RELEASE_FILE, "w") as fh:
                fh.write(record.model_dump_json(indent=2) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            make_read_only(staging)
            _fsync_dir(staging)
            if progress is not None:
                progress(len(files), len(files), f"rename {staging.name} -> {version}")
            os.rename(staging, target)
            _fsync_dir(self.root)
            self.write_index()
        return target
