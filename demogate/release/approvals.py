"""Sign-off by role, bound to the candidate manifest's sha256 (seed 000: the collector is not the sole approver).

Each role signs the manifest sections it is responsible for; its record holds a sha256 per section so it
says what was looked at, and the whole manifest's sha256 so any later change makes it stale.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_model, sha256_json
from demogate.release.store import MANIFEST_FILE, Candidate, ReleaseStore, utc_now
from schemas.release_store import ROLES, ApprovalRecord

Selector = Callable[[dict], object]


def _top(key: str) -> Selector:
    return lambda m: m.get(key)


def _keys(*keys: str) -> Selector:
    return lambda m: {k: m.get(k) for k in keys}


def _prefixed(section: str, prefixes: tuple[str, ...]) -> Selector:
    return lambda m: {k: v for k, v in sorted(m.get(section, {}).items()) if k.startswith(prefixes)}


def _episode_fields(*names: str) -> Selector:
    return lambda m: [{"episode_uuid": e["episode_uuid"], **{n: e.get(n) for n in names}} for e in m["episodes"]]


ROBOT_STREAMS = ("joint_state", "gripper_state", "force", "action.", "teleop.")
ACTION_FEATURES = ("action", "observation.state", "demogate.action_", "demogate.projection_delta", "demogate.wrench")
CAMERA_FEATURES = ("observation.images.",)
WINDOW_FEATURES = ("demogate.mask_", "demogate.age", "demogate.uncertainty", "demogate.t_event",
                   "demogate.episode_uuid_index")
AUTHORITY_FEATURES = ("demogate.authority",)

# Which manifest sections each role answers for. Every manifest field and every feature belongs to at
# least one role (``unassigned`` lists any that do not, so a new manifest field cannot slip past sign-off).
ROLE_SECTIONS: dict[str, dict[str, Selector]] = {
    "robot_owner": {
        "robot": _top("robot"),
        "features.action_state": _prefixed("features", ACTION_FEATURES),
        "projection": _top("projection"),
        "safety_counts": _top("safety_counts"),
        "recorder_versions": _top("recorder_versions"),
        "stream_health.robot": _prefixed("stream_health", ROBOT_STREAMS),
    },
    "perception_owner": {
        "features.cameras": _prefixed("features", CAMERA_FEATURES),
        "calibration_epochs": _top("calibration_epochs"),
        "episodes.calibration_epochs": _episode_fields("calibration_epochs"),
        "stream_health.cameras": _prefixed("stream_health", ("camera.",)),
    },
    "ml_owner": {
        "episodes": _episode_fields("lerobot_index", "operator_id", "object_instance", "scene_id", "block_id",
                                    "verdict", "n_frames", "raw_hashes"),
        "features.windows_masks": _prefixed("features", WINDOW_FEATURES),
        "splits": _top("splits"),
        "gate_verdicts": _top("gate_verdicts"),
        "task_card": _top("task_card"),
        "fps": _top("fps"),
        "provenance": _keys("schema_version", "version", "parent_version", "repo_id", "dataset_dir", "params_hash",
                            "input_hashes", "lock_file_sha256", "lerobot_version"),
    },
    "cell_safety_owner": {
        "features.authority": _prefixed("features", AUTHORITY_FEATURES),
        "safety_counts": _top("safety_counts"),
    },
}
SECTION_FIELDS = {  # the top-level manifest fields each section reads, for the coverage check
    "robot": ["robot"], "projection": ["projection"], "safety_counts": ["safety_counts"],
    "recorder_versions": ["recorder_versions"], "calibration_epochs": ["calibration_epochs"],
    "episodes": ["episodes"], "splits": ["splits"], "gate_verdicts": ["gate_verdicts"], "task_card": ["task_card"],
    "fps": ["fps"], "provenance": ["schema_version", "version", "parent_version", "repo_id", "dataset_dir",
                                   "params_hash", "input_hashes", "lock_file_sha256", "lerobot_version"],
}
PREFIXED_SECTIONS = {"features": ACTION_FEATURES + CAMERA_FEATURES + WINDOW_FEATURES + AUTHORITY_FEATURES,
                     "stream_health": ROBOT_STREAMS + ("camera.",)}


def manifest_data(candidate: Candidate) -> dict:
    return json.loads((candidate.root / MANIFEST_FILE).read_text())


def unassigned(manifest: dict) -> list[str]:
    """Manifest fields, features and streams that no role signs for."""
    covered = {f for fields in SECTION_FIELDS.values() for f in fields} | set(PREFIXED_SECTIONS)
    missing = [k for k in manifest if k not in covered]
    for section, prefixes in PREFIXED_SECTIONS.items():
        missing += [f"{section}.{k}" for k in manifest.get(section, {}) if not k.startswith(prefixes)]
    return missing


def section_hashes(manifest: dict, role: str) -> dict[str, str]:
    return {name: sha256_json(select(manifest)) for name, select in ROLE_SECTIONS[role].items()}


def record_approval(store: ReleaseStore, candidate: Candidate, role: str, approver: str, command: str,
                    note: str | None = None) -> tuple[Path, ApprovalRecord]:
    if role not in ROLES:
        raise InputError("<command line>", f"unknown role {role!r} (roles: {', '.join(ROLES)})", field="--role")
    if not approver.strip():
        raise InputError("<command line>", "approver name is empty", field="--who")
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
