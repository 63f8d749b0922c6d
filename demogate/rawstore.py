"""Read access to the content-addressed raw store; files there are read-only by construction."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from demogate.errors import InputError
from demogate.io import read_model, sha256_file
from schemas.raw import EpisodeRecord, SessionRecord
from schemas.rawstore import RawStoreManifest, StoredEpisode

MANIFEST = "manifest.json"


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
    tmp = target.with_suffix(".tmp")
    shutil.copyfile(source, tmp)
    os.chmod(tmp, 0o444)
    os.replace(tmp, target)
    return target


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

    def record(self, episode_uuid: str) -> EpisodeRecord:
        return read_model(self.path(episode_uuid, "episode.json"), EpisodeRecord)

    def session(self) -> SessionRecord:
        return read_model(object_path(self.root, self.manifest.session_sha256), SessionRecord)

    def capture_files(self, capture_id: str) -> dict[str, Path]:
        for capture in self.manifest.captures:
            if capture.capture_id == capture_id:
                return {name: object_path(self.root, d) for name, d in capture.files.items()}
        raise InputError(self.root / MANIFEST, f"capture {capture_id} not in raw store", field="captures")


def manifest_hashes(root: str | Path) -> dict[str, str]:
    """Content hashes of every stored episode file, keyed 'uuid/name': the lineage of derived data."""
    data = json.loads((Path(root) / MANIFEST).read_text())
    return {f"{e['episode_uuid']}/{n}": d for e in data["episodes"] for n, d in e["files"].items()}
