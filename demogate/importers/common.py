"""What every importer shares: source hashing, stable uuids, converted tables and lossless video."""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from demogate.errors import InputError
from demogate.io import sha256_file, write_model, write_table
from schemas.common import Provenance
from schemas.imported import IMPORTED_BLOCK_ID, ImportedEpisodeRecord, ImportedSessionRecord, NotApplicable
from schemas.raw import CollectionBlock, ColumnSpec, StreamSpec

IMPORTER_VERSION = "demogate.importers/1.0.0"
# Converted camera frames are re-encoded bit-exactly: the conversion must not add compression loss
# on top of whatever the source already had. One encoder thread keeps the bytes reproducible, so a
# re-ingest of the same source yields the same object hashes.
CONVERTED_CODEC = "libx264rgb"
_CODEC_OPTIONS = {"qp": "0", "threads": "1"}
# Fixed namespace: the same source content always yields the same episode uuid.
_UUID_NAMESPACE = uuid.UUID("3b0f6f0e-5d0c-4c55-9a55-64656d6f6761")
# Time columns of a converted table: neither foreign format records sequence numbers or arrival times.
IMPORTED_TIME_COLUMNS = ["t_event", "clock_domain"]
ABSENT_TIME_COLUMNS = ["streams.*.seq", "streams.*.t_arrival"]

# Always unknown for an imported episode: nothing in either foreign format records them.
ALWAYS_UNKNOWN = ["operator_id", "object_instance", "scene_id", "task_card_version", "authority_transitions",
                  "safety_events", "outcome", "evaluation", "reset", "safety_limits", "mapper_version",
                  "recorder_version", "joint_names", "dof"]

COMMON_NOT_APPLICABLE = [
    NotApplicable(item="calibration_captures",
                  reason="the source holds no fiducial-board captures: no calibration epoch or drift probe can be "
                         "estimated from it"),
    NotApplicable(item="teleop.raw", reason="no teleoperation device stream (device clock, clutch, mode) recorded"),
    NotApplicable(item="action.raw/action.mapped/action.sent",
                  reason="the source records one action without saying which boundary it was taken at"),
    NotApplicable(item="authority_transitions", reason="no authority stream recorded"),
    NotApplicable(item="safety_events", reason="no supervisor (watchdog, stops, rejections) recorded"),
    NotApplicable(item="evaluation", reason="no task evaluator ran on the source cell"),
    NotApplicable(item="seq/t_arrival", reason="no per-sample sequence numbers or arrival times: drops show only as "
                                                "timestamp gaps, transport latency is unknown"),
]


@dataclass
class ConvertedSession:
    """A raw session directory written by an importer, and the original files it came from."""

    session_dir: Path
    source_files: dict[str, Path] = field(default_factory=dict)   # relative name -> file on disk
    source_hashes: dict[str, str] = field(default_factory=dict)   # relative name -> sha256


def hash_sources(root: Path, files: Iterable[Path]) -> tuple[dict[str, Path], dict[str, str]]:
    """Relative names and sha256 of the source files, sorted so the manifest is reproducible."""
    base = root if root.is_dir() else root.parent
    paths = {p.relative_to(base).as_posix(): p for p in sorted(files)}
    return paths, {rel: sha256_file(p) for rel, p in paths.items()}


def episode_uuid(fmt: str, sha256: str, locator: str) -> str:
    return str(uuid.uuid5(_UUID_NAMESPACE, f"{fmt}:{sha256}:{locator}"))


def session_id_for(fmt: str, hashes: dict[str, str]) -> str:
    listing = "\n".join(f"{name} {digest}" for name, digest in sorted(hashes.items()))
    return f"import-{fmt}-{hashlib.sha256(listing.encode()).hexdigest()[:12]}"


def converted_stream(name: str, clock_domain: str, rate_hz: float, columns: dict[str, ColumnSpec]) -> StreamSpec:
    return StreamSpec(name=name, file=f"{name}.parquet", clock_domain=clock_domain, nominal_rate_hz=rate_hz,
                      columns=columns, provenance=Provenance.CONVERTED)


def write_converted_table(episode_dir: Path, spec: StreamSpec, t_event: np.ndarray,
                          values: dict[str, np.ndarray]) -> None:
    """A stream table with only the time columns the source has: absent stays absent."""
    t_event = np.asarray(t_event, dtype=np.float64)
    if set(values) != set(spec.columns):
        raise ValueError(f"{spec.name}: values {sorted(values)} != declared columns {sorted(spec.columns)}")
    columns = {"t_event": t_event, "clock_domain": np.full(len(t_event), spec.clock_domain, dtype=object)}
    for name, col in spec.columns.items():
        v = np.asarray(values[name])
        if col.dtype == "float64":
            v = v.astype(np.float64)  # float32 -> float64 is exact
        elif col.dtype == "int64":
            v = v.astype(np.int64)
        if col.width > 1:
            v = v.reshape(len(t_event), col.width)
        elif v.ndim == 2:
            v = v.reshape(len(t_event))
        columns[name] = v
    write_table(episode_dir / spec.file, columns)


class LosslessVideo:
    """Streams RGB frames into a bit-exact video, batch by batch, so an episode never sits whole in memory."""

    def __init__(self, path: Path, fps: float, width: int, height: int):
        self.path = Path(path)
        self.frames = 0
        self._tmp = self.path.with_name(self.path.name + ".partial")
        self._container = av.open(str(self._tmp), mode="w", format="mp4",
                                  container_options={"movflags": "+faststart"})
        self._stream = self._container.add_stream(CONVERTED_CODEC, rate=Fraction(fps).limit_denominator(1001))
        self._stream.width, self._stream.height = int(width), int(height)
        self._stream.pix_fmt = "rgb24"
        self._stream.options = dict(_CODEC_OPTIONS)

    def add(self, frames: np.ndarray) -> None:
        frames = np.asarray(frames)
        expected = (self._stream.height, self._stream.width, 3)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != expected:
            raise ValueError(f"{self.path}: frames must be uint8 (F, {expected}), got {frames.dtype} {frames.shape}")
        for frame in frames:
            for packet in self._stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame),
                                                                          format="rgb24")):
                self._container.mux(packet)
        self.frames += len(frames)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._tmp.replace(self.path)

    def abort(self) -> None:
        self._container.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "LosslessVideo":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_session(session_dir: Path, session: ImportedSessionRecord, records: list[ImportedEpisodeRecord]) -> None:
    """Write session.json and each episode.json (their tables and videos are already in place)."""
    uuids = [r.episode_uuid for r in records]
    if len(set(uuids)) != len(uuids):
        dup = next(u for u in uuids if uuids.count(u) > 1)
        raise InputError(session_dir, f"two source episodes convert to the same uuid {dup} (a duplicated "
                                      "recording?)", field="episode_uuid")
    for record in records:
        write_model(session_dir / "episodes" / record.episode_uuid / "episode.json", record)
    write_model(session_dir / "session.json", session)


def imported_block(uuids: list[str]) -> CollectionBlock:
    # No calibration captures: a foreign source has none (listed in not_applicable).
    return CollectionBlock(block_id=IMPORTED_BLOCK_ID, episode_uuids=uuids, captures=[])


def refuse_duplicate_sources(root: Path, hashes: dict[str, str]) -> None:
    """Two byte-identical source files are one recording twice; importing both would double-count it."""
    seen: dict[str, str] = {}
    for name, digest in hashes.items():
        if digest in seen:
            raise InputError(root / name, f"byte-identical to {seen[digest]}: the same recording twice",
                             field="source.path")
        seen[digest] = name
