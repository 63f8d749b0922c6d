"""ingest: validate a raw session and content-hash it into the immutable raw store.

Input: a raw session directory (``session.json``, ``episodes/<uuid>/``, ``calibration/``).
Output: ``data/raw_store`` with read-only objects named by their sha256 and a manifest.
The source directory is only read; a re-ingest of the same content is a no-op per
object, and an object whose stored content no longer matches its hash is an error.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from demogate.errors import InputError
from demogate.io import read_model, sha256_file, write_json, write_model
from demogate.rawstore import MANIFEST, object_path, put_object
from demogate.stage import atomic_outputs, load_params, progress, run_stage
from demogate.validate import validate_episode
from schemas.common import StrictModel
from schemas.raw import SessionRecord
from schemas.rawstore import RawStoreManifest, StoredCapture, StoredEpisode

SOURCE = Path("data/capture")
STORE = Path("data/raw_store")
SUMMARY = Path("summaries/ingest.json")


class IngestConfig(StrictModel):
    max_seq_gap_fraction: float = Field(gt=0, le=1)


class IngestParams(StrictModel):
    ingest: IngestConfig


def verify_existing_store(store: Path) -> None:
    """Refuse to replace a store whose objects were altered: raw records are immutable."""
    if not (store / MANIFEST).exists():
        return
    manifest = read_model(store / MANIFEST, RawStoreManifest)
    digests = [manifest.session_sha256]
    digests += [d for e in manifest.episodes for d in e.files.values()]
    digests += [d for c in manifest.captures for d in c.files.values()]
    for digest in digests:
        path = object_path(store, digest)
        if path.exists() and sha256_file(path) != digest:
            raise InputError(path, f"raw object altered since ingest (expected sha256 {digest})")


def ingest_session(source: Path, store: Path, cfg: IngestConfig, existing: Path | None = None) -> RawStoreManifest:
    session_file = source / "session.json"
    session = read_model(session_file, SessionRecord)
    episodes = []
    uuids = [u for block in session.blocks for u in block.episode_uuids]
    for i, block in enumerate(session.blocks):
        for uuid in block.episode_uuids:
            episode_dir = source / "episodes" / uuid
            if not episode_dir.is_dir():
                raise InputError(episode_dir, "episode directory listed in session.json is missing",
                                 field=f"blocks.{i}.episode_uuids")
            record, samples, frames = validate_episode(episode_dir)
            if record.episode_uuid != uuid:
                raise InputError(episode_dir / "episode.json", f"uuid {record.episode_uuid} != directory {uuid}",
                                 field="episode_uuid")
            for camera in record.cameras:
                rows = samples[camera.stream]
                expected = record.stream(camera.stream).nominal_rate_hz * (record.t_end - record.t_start)
                if rows < (1.0 - cfg.max_seq_gap_fraction) * expected:
                    raise InputError(episode_dir / record.stream(camera.stream).file,
                                     f"{rows} frames for {expected:.0f} expected", field="seq")
            files = {}
            for path in sorted(episode_dir.iterdir()):
                digest = sha256_file(path)
                put_object(store, path, digest)
                files[path.name] = digest
            episodes.append(StoredEpisode(episode_uuid=uuid, block_id=block.block_id, files=files,
                                          frames=frames, samples=samples))
            progress("ingest", len(episodes), len(uuids), uuid)
    captures = []
    for block in session.blocks:
        for capture in block.captures:
            files = {}
            for image in capture.images:
                path = source / image
                if not path.is_file():
                    raise InputError(path, "calibration image listed in session.json is missing",
                                     field=f"captures.{capture.capture_id}.images")
                digest = sha256_file(path)
                put_object(store, path, digest)
                files[image] = digest
            captures.append(StoredCapture(capture_id=capture.capture_id, files=files))
    session_digest = sha256_file(session_file)
    put_object(store, session_file, session_digest)
    manifest = RawStoreManifest(session_id=session.session_id, session_sha256=session_digest,
                                episodes=episodes, captures=captures, source=str(source))
    write_model(store / MANIFEST, manifest)
    return manifest


def main() -> None:
    params = load_params(IngestParams)
    verify_existing_store(STORE)
    with atomic_outputs(STORE, SUMMARY) as (store, summary):
        manifest = ingest_session(SOURCE, store, params.ingest)
        write_json(summary, {
            "episodes": len(manifest.episodes),
            "objects": sum(len(e.files) for e in manifest.episodes) + sum(len(c.files) for c in manifest.captures),
            "frames": sum(sum(e.frames.values()) for e in manifest.episodes),
        })


if __name__ == "__main__":
    run_stage("ingest", main)
