"""Read access to the content-addressed raw store; files there are read-only by construction."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_json, read_model, sha256_file
from schemas.imported import (
    IMPORTED_EPISODE_SCHEMA,
    IMPORTED_SESSION_SCHEMA,
    ImportedEpisodeRecord,
    ImportedSessionRecord,
)
from schemas.raw import RAW_EPISODE_SCHEMA, RAW_SESSION_SCHEMA, EpisodeRecord, SessionRecord
from schemas.rawstore import RawStoreManifest, StoredEpisode

MANIFEST = "manifest.json"

# A record names its contract in schema_version; the reader picks the model from it, so an imported
# episode (nullable unknowns) is never validated as a native one or the other way round.
EPISODE_MODELS = {RAW_EPISODE_SCHEMA: EpisodeRecord, IMPORTED_EPISODE_SCHEMA: ImportedEpisodeRecord}
SESSION_MODELS = {RAW_SESSION_SCHEMA: SessionRecord, IMPORTED_SESSION_SCHEMA: ImportedSessionRecord}


def _schema_of(path: Path, models: dict) -> type:
    data = read_json(path)
    version = data.get("schema_version") if isinstance(data, dict) else None
    if version not in models:
        raise InputError(path, f"unknown schema_version {version!r}; expected one of {sorted(models)}",
                         field="schema_version")
    return models[version]


def read_episode_record(path: str | Path) -> EpisodeRecord:
    """A native :class:`EpisodeRecord` or an :class:`ImportedEpisodeRecord` (a subclass), by schema_version."""
    path = Path(path)
    return read_model(path, _schema_of(path, EPISODE_MODELS))


def read_session_record(path: str | Path) -> SessionRecord:
    path = Path(path)
    return read_model(path, _schema_of(path, SESSION_MODELS))


def object_path(root: Path, digest: str) -> Path:
    return root / "objects" / digest[:2] / digest


def put_object(root: Path, source: Path, digest: str) -> Path:
    """Copy ``source`` into the store under its digest; an existing object must match it."""
    target = object_path(root, digest)
    if target.exists():
        if sha256_file(target) != digest:
            raise InputError(target, f"stored object does not match its content hash {digest}")
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    # A name of its own per writer: two tasks (demogate.executor) may store the same content at once, and a
    # shared temporary name would let one copy over the other's half-written file. The rename is atomic, so a
    # reader sees no object or a whole one, and the last of two identical writers replaces identical bytes.
    fd, tmp_name = tempfile.mkstemp(prefix=f".{digest}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        shutil.copyfile(source, tmp)
        os.chmod(tmp, 0o444)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def manifest_digests(manifest_file: Path) -> list[str]:
    """Every object digest a manifest names, read leniently so stores of older schema versions are covered."""
    try:
        data = json.loads(manifest_file.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(manifest_file, f"raw store manifest unreadable ({exc})") from exc
    try:
        digests = [data["session_sha256"]]
        digests += [d for e in data.get("episodes", []) for d in e["files"].values()]
        digests += [d for c in data.get("captures", []) for d in c["files"].values()]
        digests += list(data.get("source_objects", {}).values())
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(manifest_file, f"raw store manifest malformed ({exc!r})") from exc
    return digests


def verify_store(root: Path) -> None:
    """Refuse a store whose objects were altered: raw records are immutable."""
    if not (root / MANIFEST).exists():
        return
    for digest in manifest_digests(root / MANIFEST):
        path = object_path(root, digest)
        if path.exists() and sha256_file(path) != digest:
            raise InputError(path, f"raw object altered since ingest (expected sha256 {digest})")


class RawStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.manifest = read_model(self.root / MANIFEST, RawStoreManifest)
        self._episodes = {e.episode_uuid: e for e in self.manifest.episodes}

    @property
    def episode_uuids(self) -> list[str]:
        return [e.episode_uuid for e in self.manifest.episodes]

    def entry(self, episode_uuid: str) -> StoredEpisode:
        try:
            return self._episodes[episode_uuid]
        except KeyError:
            raise InputError(self.root / MANIFEST, f"episode {episode_uuid} not in raw store", field="episodes")

    def path(self, episode_uuid: str, name: str) -> Path:
        entry = self.entry(episode_uuid)
        if name not in entry.files:
            raise InputError(self.root / MANIFEST, f"episode {episode_uuid} has no file {name}", field="files")
        return object_path(self.root, entry.files[name])

    def stored_streams(self, episode_uuid: str, record=None) -> list:
        """The record's stream specs whose table was stored (a missing modality is declared but absent)."""
        record = record or self.record(episode_uuid)
        files = self.entry(episode_uuid).files
        return [spec for spec in record.streams if spec.file in files]

    def record(self, episode_uuid: str) -> EpisodeRecord:
        return read_episode_record(self.path(episode_uuid, "episode.json"))

    def session(self) -> SessionRecord:
        return read_session_record(object_path(self.root, self.manifest.session_sha256))

    def capture_files(self, capture_id: str) -> dict[str, Path]:
        for capture in self.manifest.captures:
            if capture.capture_id == capture_id:
                return {name: object_path(self.root, d) for name, d in capture.files.items()}
        raise InputError(self.root / MANIFEST, f"capture {capture_id} not in raw store", field="captures")


def manifest_hashes(root: str | Path) -> dict[str, str]:
    """Content hashes of every stored episode file, keyed 'uuid/name': the lineage of derived data."""
    data = json.loads((Path(root) / MANIFEST).read_text())
    return {f"{e['episode_uuid']}/{n}": d for e in data["episodes"] for n, d in e["files"].items()}
