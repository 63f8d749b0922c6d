"""ingest: validate a raw session and content-hash it into the immutable raw store.

Input: the source named by ``params.source``: a native raw session directory (``source=capture_sim``,
``session.json``, ``episodes/<uuid>/``, ``calibration/``), or a foreign recording (``source=hdf5``,
``source=lerobot``) that an importer first converts into the same episode model.
Output: ``data/raw_store`` with read-only objects named by their sha256 and a manifest.

A structural defect stops the stage (InputError, exit 2, nothing touched); a value defect is stored
with the episode as findings and an ingest verdict (see ``demogate.validate``). The source is only
read; a re-ingest of the same content reproduces the store byte for byte, and an object whose stored
content no longer matches its hash is an error.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from pydantic import Field

from demogate.errors import InputError
from demogate.executor import ExecutorConfig, map_tasks
from demogate.importers import import_source
from demogate.io import sha256_file, write_json, write_model
from demogate.rawstore import MANIFEST, put_object, read_session_record, verify_store
from demogate.stage import atomic_outputs, load_params, run_stage
from demogate.validate import inspect_episode
from schemas.common import Provenance, StrictModel, Verdict
from schemas.gates import Reason
from schemas.imported import ImportedSessionRecord, SourceConfig
from schemas.rawstore import RawStoreManifest, StoredCapture, StoredEpisode

STORE = Path("data/raw_store")
SUMMARY = Path("summaries/ingest.json")


class IngestConfig(StrictModel):
    max_seq_gap_fraction: float = Field(gt=0, le=1)


class IngestParams(StrictModel):
    ingest: IngestConfig
    source: SourceConfig
    executor: ExecutorConfig


def verify_existing_store(store: Path) -> None:
    """Refuse to replace a store whose objects were altered: raw records are immutable."""
    verify_store(store)


def ingest_episode(episode_dir: Path, uuid: str, block_id: str, store: Path, max_seq_gap_fraction: float
                   ) -> StoredEpisode:
    """One episode, as an executor task: validate it and store its files; it writes only its own objects.

    A structural defect raises InputError here, in the worker; the map fails and the stage's staging
    store is discarded, so the existing store is untouched."""
    check = inspect_episode(episode_dir, max_seq_gap_fraction)
    record = check.record
    if record.episode_uuid != uuid:
        raise InputError(episode_dir / "episode.json", f"uuid {record.episode_uuid} != directory {uuid}",
                         field="episode_uuid")
    files = {}
    for path in sorted(episode_dir.iterdir()):
        digest = sha256_file(path)
        put_object(store, path, digest)
        files[path.name] = digest
    return StoredEpisode(
        episode_uuid=uuid, block_id=block_id, provenance=record.provenance, files=files,
        frames=check.frames, samples=check.samples, missing_streams=check.missing_streams,
        findings=check.findings, verdict=check.verdict,
        reasons=[Reason(code=f.code, detail=f"{f.stream}{'.' + f.field if f.field else ''}: {f.message}",
                        modality=f.stream if f.code == "missing_modality" else None)
                 for f in check.findings])


def _finding_summary(episode: StoredEpisode) -> str:
    return f"{episode.episode_uuid} {episode.verdict.value}: " + ", ".join(
        sorted({f"{f.code}({f.stream})" for f in episode.findings}))


def ingest_session(session_dir: Path, store: Path, cfg: IngestConfig, *, source_label: str,
                   source_kind: str = "capture_sim", source_objects: dict[str, str] | None = None,
                   executor: ExecutorConfig | None = None) -> RawStoreManifest:
    """Validate every episode of a raw session and copy its files into ``store`` as objects.

    The session's structure (listed episodes exist, none twice) is checked before any episode is read;
    the episodes then run as executor tasks, and the manifest lists them in session order."""
    session_file = session_dir / "session.json"
    session = read_session_record(session_file)
    uuids = [u for block in session.blocks for u in block.episode_uuids]
    if len(set(uuids)) != len(uuids):
        dup = next(u for u in uuids if uuids.count(u) > 1)
        raise InputError(session_file, f"episode {dup} listed twice", field="blocks.episode_uuids")
    tasks = []
    for i, block in enumerate(session.blocks):
        for uuid in block.episode_uuids:
            episode_dir = session_dir / "episodes" / uuid
            if not episode_dir.is_dir():
                raise InputError(episode_dir, "episode directory listed in session.json is missing",
                                 field=f"blocks.{i}.episode_uuids")
            tasks.append((episode_dir, uuid, block.block_id, store, cfg.max_seq_gap_fraction))
    episodes = map_tasks(ingest_episode, tasks, executor or ExecutorConfig(kind="process", workers=1),
                         stage="ingest", labels=uuids)
    for episode in episodes:
        if episode.verdict != Verdict.PASS:
            print(f"ingest: {_finding_summary(episode)}", file=sys.stderr)
    captures = []
    for block in session.blocks:
        for capture in block.captures:
            files = {}
            for image in capture.images:
                path = session_dir / image
                if not path.is_file():
                    raise InputError(path, "calibration image listed in session.json is missing",
                                     field=f"captures.{capture.capture_id}.images")
                digest = sha256_file(path)
                put_object(store, path, digest)
                files[image] = digest
            captures.append(StoredCapture(capture_id=capture.capture_id, files=files))
    session_digest = sha256_file(session_file)
    put_object(store, session_file, session_digest)
    imported = isinstance(session, ImportedSessionRecord)
    manifest = RawStoreManifest(
        session_id=session.session_id, session_sha256=session_digest, episodes=episodes, captures=captures,
        source=source_label, source_kind=source_kind,
        provenance=Provenance.CONVERTED if imported else Provenance.NATIVE,
        source_objects=dict(source_objects or {}),
        not_applicable=list(session.not_applicable) if imported else [])
    write_model(store / MANIFEST, manifest)
    return manifest


def ingest_source(source, store: Path, cfg: IngestConfig, executor: ExecutorConfig | None = None
                  ) -> RawStoreManifest:
    """Ingest the configured source: native sessions directly, foreign ones through their importer."""
    if source.kind == "capture_sim":
        return ingest_session(Path(source.path), store, cfg, source_label=source.path, executor=executor)
    # The converted session sits beside the store being written, not in the system temp: the episode tasks
    # read it, and a Ray cluster's nodes share the project's filesystem, not this machine's /tmp.
    store.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".demogate-import-", dir=store.parent) as work:
        converted = import_source(source, Path(work))
        # The original files are raw records too: the converted episodes name them (and their hashes)
        # so every imported value can be traced to the bytes it came from.
        for name, path in converted.source_files.items():
            put_object(store, path, converted.source_hashes[name])
        return ingest_session(converted.session_dir, store, cfg, source_label=source.path,
                              source_kind=source.kind, source_objects=converted.source_hashes,
                              executor=executor)


def summarize(manifest: RawStoreManifest) -> dict:
    """A few scalars for `dvc exp show`; per-episode findings live in the manifest."""
    verdicts = {v.value: sum(e.verdict == v for e in manifest.episodes) for v in Verdict}
    return {
        "episodes": len(manifest.episodes),
        "objects": sum(len(e.files) for e in manifest.episodes) + sum(len(c.files) for c in manifest.captures),
        "frames": sum(sum(e.frames.values()) for e in manifest.episodes),
        "findings": sum(len(e.findings) for e in manifest.episodes),
        **{f"verdict_{name}": count for name, count in verdicts.items() if name != Verdict.REJECT.value},
    }


def main() -> None:
    params = load_params(IngestParams)
    verify_existing_store(STORE)
    with atomic_outputs(STORE, SUMMARY) as (store, summary):
        manifest = ingest_source(params.source, store, params.ingest, params.executor)
        write_json(summary, summarize(manifest))


if __name__ == "__main__":
    run_stage("ingest", main)
