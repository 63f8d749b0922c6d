"""Sign-off by role, bound to the candidate manifest's sha256 (seed 000: the collector is not the sole approver).

Each role signs the manifest sections it is responsible for; its record holds a sha256 per section so it
says what was looked at, and the whole manifest's sha256 so any later change makes it stale.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_model, sha256_json
from demogate.release.store import MANIFEST_FILE, Candidate, ReleaseStore, utc_now
from schemas.release_store import ROLES, ApprovalRecord


@dataclass(frozen=True)
class Section:
    """A part of the manifest one role answers for: a top-level field, optionally narrowed to some keys."""

    field: str
    prefixes: tuple[str, ...] | None = None  # a mapping field: only the keys starting with these
    episode_keys: tuple[str, ...] | None = None  # ``episodes``: only these keys of each episode

    def present(self, manifest: dict) -> bool:
        """Whether the manifest holds anything of this section: a field or key not yet in the schema is
        skipped rather than signed as empty."""
        value = manifest.get(self.field)
        if value is None:
            return self.field in manifest
        if self.prefixes is not None:
            return any(k.startswith(self.prefixes) for k in value)
        if self.episode_keys is not None:
            return any(k in e for e in value for k in self.episode_keys)
        return True

    def select(self, manifest: dict):
        value = manifest[self.field]
        if self.prefixes is not None:
            return {k: v for k, v in sorted(value.items()) if k.startswith(self.prefixes)}
        if self.episode_keys is not None:
            return [{"episode_uuid": e["episode_uuid"], **{k: e[k] for k in self.episode_keys if k in e}}
                    for e in value]
        return value


APPROVER_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]*$")
ROBOT_STREAMS = ("joint_state", "gripper_state", "force", "action.", "teleop.")
CAMERA_STREAMS = ("camera.",)
ACTION_FEATURES = ("action", "observation.state", "demogate.action_", "demogate.projection_delta", "demogate.wrench")
CAMERA_FEATURES = ("observation.images.", "demogate.calibration_epoch")
WINDOW_FEATURES = ("demogate.mask_", "demogate.age", "demogate.uncertainty", "demogate.t_event",
                   "demogate.episode_uuid_index")
AUTHORITY_FEATURES = ("demogate.authority",)
# Per-frame safety event code: the robot owner answers for what the controller did, the cell-safety owner for
# what counts as an event.
SAFETY_EVENT_FEATURES = ("demogate.safety_event",)
PROVENANCE = ("schema_version", "version", "parent_version", "repo_id", "dataset_dir", "params_hash", "input_hashes",
              "code")
# Identifies an episode inside every ``episodes`` section; not a field anyone signs for on its own.
EPISODE_KEY = "episode_uuid"

# Which manifest sections each role answers for (seed 000 section 8), for manifest /2. A section the
# manifest does not hold yet (a field or key on its way into the schema) is skipped, and ``unassigned``
# lists any field, narrowed key or episode key no role signs for, so a new manifest field cannot slip past
# sign-off.
ROLE_SECTIONS: dict[str, dict[str, Section]] = {
    "robot_owner": {
        "robot": Section("robot"),
        "features.action_state": Section("features", ACTION_FEATURES),
        "features.safety_events": Section("features", SAFETY_EVENT_FEATURES),
        "projection": Section("projection"),
        "authority": Section("authority"),  # protective / E-stop counts live here
        "streams.robot": Section("streams", ROBOT_STREAMS),
    },
    "perception_owner": {
        "features.cameras": Section("features", CAMERA_FEATURES),
        "calibration": Section("calibration"),
        "episodes.calibration": Section("episodes", episode_keys=("calibration_epochs", "calibration_epoch_index")),
        "episodes.cameras": Section("episodes", episode_keys=("missing_cameras",)),
        "streams.cameras": Section("streams", CAMERA_STREAMS),
    },
    "ml_owner": {
        "episodes": Section("episodes", episode_keys=("lerobot_index", "operator_id", "object_instance", "scene_id",
                                                      "block_id", "verdict", "n_frames", "raw_hashes")),
        "features.windows_masks": Section("features", WINDOW_FEATURES),
        "splits": Section("splits"),
        "gates": Section("gates"),
        "outcome": Section("outcome"),
        "reset": Section("reset"),
        "task_card": Section("task_card"),
        "fps": Section("fps"),
        **{f"provenance.{f}": Section(f) for f in PROVENANCE},
    },
    "cell_safety_owner": {
        "features.authority": Section("features", AUTHORITY_FEATURES),
        "features.safety_events": Section("features", SAFETY_EVENT_FEATURES),
        "authority": Section("authority"),
    },
}


def manifest_data(candidate: Candidate) -> dict:
    return json.loads((candidate.root / MANIFEST_FILE).read_text())


def unassigned(manifest: dict) -> list[str]:
    """Manifest fields, keys of narrowed fields (features, streams) and episode keys that no role signs for."""
    sections = [sec for role in ROLE_SECTIONS.values() for sec in role.values()]
    whole = {sec.field for sec in sections if sec.prefixes is None and sec.episode_keys is None}
    narrowed: dict[str, tuple[str, ...]] = {}
    per_episode: dict[str, set[str]] = {}
    for sec in sections:
        if sec.prefixes is not None:
            narrowed[sec.field] = narrowed.get(sec.field, ()) + sec.prefixes
        if sec.episode_keys is not None:
            per_episode.setdefault(sec.field, {EPISODE_KEY}).update(sec.episode_keys)
    missing = [k for k in manifest if k not in whole and k not in narrowed and k not in per_episode]
    for name, prefixes in narrowed.items():
        if name not in whole:
            missing += [f"{name}.{k}" for k in manifest.get(name, {}) if not k.startswith(prefixes)]
    for name, keys in per_episode.items():
        if name not in whole:
            found = {k for e in manifest.get(name, []) for k in e}
            missing += [f"{name}[].{k}" for k in sorted(found - keys)]
    return missing


def section_hashes(manifest: dict, role: str) -> dict[str, str]:
    return {name: sha256_json(sec.select(manifest)) for name, sec in ROLE_SECTIONS[role].items()
            if sec.present(manifest)}


def record_approval(store: ReleaseStore, candidate: Candidate, role: str, approver: str, command: str,
                    note: str | None = None) -> tuple[Path, ApprovalRecord]:
    if role not in ROLES:
        raise InputError("<command line>", f"unknown role {role!r} (roles: {', '.join(ROLES)})", field="--role")
    if not APPROVER_ID.match(approver):
        raise InputError("<command line>", f"approver id {approver!r} must match {APPROVER_ID.pattern} (it names "
                                           "the approval's file)", field="--who")
    if store.is_published(candidate.version):
        raise InputError(store.version_dir(candidate.version), f"version {candidate.version} is already published; "
                         "approvals are for candidates", field="version")
    record = ApprovalRecord(version=candidate.version, manifest_sha256=candidate.manifest_sha256, role=role,
                            approver=approver, approved_at=utc_now(), command=command,
                            sections=section_hashes(manifest_data(candidate), role), note=note)
    directory = store.pending_dir(candidate.version)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{role}.{approver}.{candidate.manifest_sha256[:16]}.json"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(record.model_dump_json(indent=2) + "\n")
    os.replace(tmp, path)
    return path, record


@dataclass
class ApprovalStatus:
    version: str
    manifest_sha256: str
    current: dict[str, list[ApprovalRecord]] = field(default_factory=dict)
    stale: dict[str, list[ApprovalRecord]] = field(default_factory=dict)
    operators: list[str] = field(default_factory=list)
    unassigned: list[str] = field(default_factory=list)

    @property
    def missing(self) -> list[str]:
        return [r for r in ROLES if not self.current.get(r)]

    @property
    def approvers(self) -> set[str]:
        return {a.approver for records in self.current.values() for a in records}

    def blockers(self) -> list[str]:
        """Why this candidate cannot be published yet (empty: it can)."""
        out = []
        stale_only = [r for r in self.missing if self.stale.get(r)]
        if stale_only:
            out.append(f"stale approvals (signed another manifest) for roles: {', '.join(stale_only)}")
        never = [r for r in self.missing if not self.stale.get(r)]
        if never:
            out.append(f"no approval for roles: {', '.join(never)}")
        if not self.missing:
            roles_held: dict[str, set[str]] = {}
            for a in self.current_records():
                roles_held.setdefault(a.approver, set()).add(a.role)
            concentrated = sorted(who for who, roles in roles_held.items() if roles == set(ROLES))
            if concentrated:
                out.append(f"one person ({', '.join(concentrated)}) holds all four roles: sign-off needs the "
                           "responsibilities split (seed 000: the collector is not the sole approver)")
            if self.approvers <= set(self.operators):
                out.append(f"every approver ({', '.join(sorted(self.approvers))}) is an operator of episodes in "
                           "this release: at least one approver must not have collected it")
        if self.unassigned:
            out.append(f"manifest fields no role signs for: {', '.join(self.unassigned)}")
        return out

    def current_records(self) -> list[ApprovalRecord]:
        return [a for r in ROLES for a in sorted(self.current.get(r, []), key=lambda a: a.approver)]


def approval_status(store: ReleaseStore, candidate: Candidate) -> ApprovalStatus:
    status = ApprovalStatus(candidate.version, candidate.manifest_sha256,
                            operators=sorted({e.operator_id for e in candidate.manifest.episodes}),
                            unassigned=unassigned(manifest_data(candidate)))
    directory = store.pending_dir(candidate.version)
    for path in sorted(directory.glob("*.json")) if directory.is_dir() else []:
        record = read_model(path, ApprovalRecord)
        if record.version != candidate.version:
            raise InputError(path, f"approval of version {record.version} filed under {candidate.version}",
                             field="version")
        bucket = status.current if record.manifest_sha256 == candidate.manifest_sha256 else status.stale
        bucket.setdefault(record.role, []).append(record)
    return status
