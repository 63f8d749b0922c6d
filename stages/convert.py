"""convert: write the admitted, aligned episodes as a LeRobotDataset v3 release with its manifest.

``action`` is the sent action (joint targets + gripper); raw, mapped, projection
delta, authority, ages, uncertainties and masks travel as ``demogate.*`` features
that LeRobot's policy mapping never mistakes for inputs or targets. Frames come
from the raw videos by the aligned frame index; nothing is zero-filled.
"""

from __future__ import annotations

import importlib.metadata
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from pydantic import Field, ValidationInfo, field_validator

from demogate.errors import InputError
from demogate.io import column_array, read_model, read_table, sha256_file, sha256_json, write_json, write_model
from demogate.lerobot_io import AlignedEpisodeFrames, build_features, write_dataset
from demogate.rawstore import RawStore
from demogate.release.store import ReleaseStore, git_state
from demogate.stage import (
    PARAMS_FILE,
    atomic_outputs,
    load_params,
    progress,
    read_not_applicable,
    read_params,
    remove_stale_staging,
    run_stage,
    write_not_applicable,
)
from demogate.verdicts import combined_verdicts, read_gates
from demogate.video import decode_video
from schemas.aligned import MASK_KINDS, AlignedIndex
from schemas.common import AUTHORITY_CODES, StrictModel
from schemas.config import RobotConfig, TaskCard
from schemas.release import FeatureEntry, ReleaseEpisode, ReleaseLineage, ReleaseManifest
from schemas.release_store import SemVer, semver_key
from schemas.split import SplitManifest

STORE = Path("data/raw_store")
ALIGNED = Path("data/aligned")
SPLITS = Path("data/splits")
GATES = [Path(f"reports/gates/gate_{g}.json") for g in "abcd"]
LOCK_FILE = Path("requirements.lock")
OUT = Path("data/release")
LINEAGE = Path("data/release_lineage.json")
SUMMARY = Path("summaries/convert.json")

# Params sections that shaped the release (train/evaluate/report do not).
UPSTREAM_PARAMS = ("robot", "task", "capture", "ingest", "calibrate", "align", "qa", "split", "convert")
MASKED_STREAMS = ("camera.scene", "joint_state", "gripper_state", "force", "action.sent", "action.mapped",
                  "teleop.raw")


class ConvertConfig(StrictModel):
    repo_id: str
    version: SemVer
    parent_version: SemVer | None
    video_codec: str
    release_store: str = Field("releases", description="directory of published versions (demogate.release.store)")

    @field_validator("parent_version")
    @classmethod
    def _parent_precedes(cls, parent: str | None, info: ValidationInfo) -> str | None:
        version = info.data.get("version")
        if parent is not None and version is not None and semver_key(version) <= semver_key(parent):
            raise ValueError(f"parent_version {parent} must precede version {version}")
        return parent


class ConvertParams(StrictModel):
    robot: RobotConfig
    task: TaskCard
    convert: ConvertConfig


def stream_key(stream: str) -> str:
    return stream.replace(".", "_")


def episode_frames(store: RawStore, aligned_dir: Path, uuid: str, file: str, task: str) -> AlignedEpisodeFrames:
    table = read_table(aligned_dir / "episodes" / file)
    record = store.record(uuid)
    n = table.num_rows
    col = lambda name: column_array(table, name, aligned_dir / "episodes" / file)  # noqa: E731
    state = np.hstack([col("joint_state.position"), col("gripper_state.width").reshape(n, 1)])
    action = np.hstack([col("action.sent.joint_target"), col("action.sent.gripper_target").reshape(n, 1)])
    images = {}
    for camera in record.cameras:
        frames = decode_video(store.path(uuid, camera.video_file))
        index = col(f"camera.{camera.name}.frame_index")
        # A pad frame index (-1) only occurs within half a period of the ends; the mask says so.
        images[camera.name] = frames[np.clip(index, 0, len(frames) - 1)]
    authority = np.full((n, 1), AUTHORITY_CODES[record.authority_transitions[0].to_state], np.int64)
    t_host = col("t_host")
    for tr in record.authority_transitions[1:]:
        authority[t_host >= tr.t_event] = AUTHORITY_CODES[tr.to_state]
    extras = {
        "demogate.action_mapped": np.hstack([col("action.mapped.joint_target"),
                                             col("action.mapped.gripper_target").reshape(n, 1)]).astype(np.float32),
        "demogate.action_raw": col("teleop.raw.axes").astype(np.float32),
        "demogate.projection_delta": col("action.sent.projection_delta").astype(np.float32),
        "demogate.wrench": col("force.wrench").astype(np.float32),
        "demogate.authority": authority,
        "demogate.age": np.stack([col(f"{s}.age") for s in MASKED_STREAMS], axis=1).astype(np.float32),
        "demogate.uncertainty": np.stack([col(f"{s}.u") for s in MASKED_STREAMS], axis=1).astype(np.float32),
    }
    for stream in MASKED_STREAMS:
        extras[f"demogate.mask_{stream_key(stream)}"] = np.stack(
            [col(f"{stream}.mask.{k}") for k in MASK_KINDS], axis=1).astype(bool)
    return AlignedEpisodeFrames(episode_uuid=uuid, t=col("t"), state=state.astype(np.float32),
                                action=action.astype(np.float32), images=images, extras=extras, task=task)


def feature_dictionary(joint_names: list[str], cameras: dict[str, tuple[int, int, int]]):
    n = len(joint_names)
    names = list(joint_names) + ["gripper"]
    stream_names = [stream_key(s) for s in MASKED_STREAMS]
    extras = {
        "demogate.action_mapped": ("float32", (n + 1,), names),
        "demogate.action_raw": ("float32", (6,), ["x", "y", "z", "rx", "ry", "rz"]),
        "demogate.projection_delta": ("float32", (n,), list(joint_names)),
        "demogate.wrench": ("float32", (6,), ["fx", "fy", "fz", "tx", "ty", "tz"]),
        "demogate.authority": ("int64", (1,), None),
        "demogate.age": ("float32", (len(MASKED_STREAMS),), stream_names),
        "demogate.uncertainty": ("float32", (len(MASKED_STREAMS),), stream_names),
    }
    for stream in MASKED_STREAMS:
        extras[f"demogate.mask_{stream_key(stream)}"] = ("bool", (len(MASK_KINDS),), list(MASK_KINDS))
    features = build_features(names, names, cameras, extras)
    units = {
        "observation.state": ("rad|m", "joint", "joint_state.position + gripper_state.width"),
        "action": ("rad|closed_fraction", "joint", "action.sent.joint_target + action.sent.gripper_target"),
        "demogate.action_mapped": ("rad|closed_fraction", "joint", "action.mapped"),
        "demogate.action_raw": ("mm|deg", "device", "teleop.raw.axes"),
        "demogate.projection_delta": ("rad", "joint", "action.sent.projection_delta"),
        "demogate.wrench": ("N|N*m", "tcp", "force.wrench"),
        "demogate.authority": ("code", None, "episode.authority_transitions"),
        "demogate.age": ("s", None, "align: t - t_event per stream"),
        "demogate.uncertainty": ("s", None, "align: u_clock + u_exposure + u_transport per stream"),
        "demogate.t_event": ("s", "host", "align: master frame event time"),
    }
    dictionary = {}
    for key, ft in features.items():
        unit, frame, source = units.get(key, ("bool" if ft["dtype"] == "bool" else "pixel", None, key))
        dictionary[key] = FeatureEntry(dtype=ft["dtype"], shape=list(ft["shape"]), names=ft.get("names"),
                                       unit=unit, frame=frame, source=source)
    return features, dictionary


def convert(params: ConvertParams, out_dir: Path) -> tuple[ReleaseManifest, int]:
    store = RawStore(STORE)
    index = read_model(ALIGNED / "index.json", AlignedIndex)
    splits = {p.stem: read_model(p, SplitManifest) for p in sorted(SPLITS.glob("*.json"))}
    if not splits:
        raise InputError(SPLITS, "no split manifests")
    admitted = sorted({u for s in splits.values() for u in s.train + s.test})
    by_uuid = {e.episode_uuid: e for e in index.episodes}
    missing = [u for u in admitted if u not in by_uuid]
    if missing:
        raise InputError(ALIGNED / "index.json", f"split episodes {missing[:2]} were never aligned", field="episodes")
    first = store.record(admitted[0])
    cameras = {c.name: (c.height, c.width, 3) for c in first.cameras}
    features, dictionary = feature_dictionary(first.joint_names, cameras)
    fps = int(round(index.fps))

    def frames():
        for i, uuid in enumerate(admitted):
            progress("convert", i + 1, len(admitted), uuid)
            yield episode_frames(store, ALIGNED, uuid, by_uuid[uuid].file, params.task.instruction)

    summary = write_dataset(out_dir / "dataset", params.convert.repo_id, fps, features, frames(),
                            robot_type=params.robot.name, video_codec=params.convert.video_codec)
    gates = read_gates(GATES)
    verdicts = combined_verdicts(gates, admitted)
    episodes = []
    for lerobot_index, uuid in enumerate(summary.episode_uuids):
        record = store.record(uuid)
        episodes.append(ReleaseEpisode(
            episode_uuid=uuid, lerobot_index=lerobot_index, operator_id=record.operator_id,
            object_instance=record.object_instance, scene_id=record.scene_id, block_id=record.block_id,
            calibration_epochs=by_uuid[uuid].calibration_epochs, verdict=verdicts[uuid][0].value,
            n_frames=summary.frames_per_episode[lerobot_index], raw_hashes=by_uuid[uuid].raw_hashes))
    stream_health = {}
    for entry in index.episodes:
        for s in entry.streams:
            h = stream_health.setdefault(s.stream, {"age_p50_s_max": 0.0, "age_max_s": 0.0, "missing_frames": 0.0,
                                                    "stale_frames": 0.0, "offset_uncertainty_s_max": 0.0})
            h["age_p50_s_max"] = max(h["age_p50_s_max"], s.age_p50_s)
            h["age_max_s"] = max(h["age_max_s"], s.age_max_s)
            h["missing_frames"] += s.mask_counts.get("missing", 0)
            h["stale_frames"] += s.mask_counts.get("stale", 0)
            h["offset_uncertainty_s_max"] = max(h["offset_uncertainty_s_max"], s.offset_uncertainty_s)
    projected, total, delta = 0, 0, []
    safety = {}
    for uuid in admitted:
        sent = read_table(store.path(uuid, "action.sent.parquet"))
        codes = column_array(sent, "rejection_code")
        projected += int(np.sum(codes != "none"))
        total += len(codes)
        delta.append(np.abs(column_array(sent, "projection_delta")).max(axis=1))
        for event in store.record(uuid).safety_events:
            safety[event.kind.value] = safety.get(event.kind.value, 0) + 1
    delta = np.concatenate(delta)
    params_all = read_params()
    upstream = {k: params_all[k] for k in UPSTREAM_PARAMS if k in params_all}
    manifest = ReleaseManifest(
        version=params.convert.version, parent_version=params.convert.parent_version,
        repo_id=params.convert.repo_id, dataset_dir="dataset", fps=fps, robot=params.robot.name,
        task_card=params.task.model_dump(), features=dictionary, episodes=episodes,
        calibration_epochs=sorted({e for ep in episodes for e in ep.calibration_epochs.values()}),
        splits={name: s.query_hash for name, s in splits.items()},
        gate_verdicts={g.gate: {e.episode_uuid: e.verdict.value for e in g.episodes} for g in gates},
        stream_health=stream_health,
        projection={"projected_fraction": projected / max(total, 1), "max_delta_rad": float(delta.max()),
                    "mean_delta_rad": float(delta.mean())},
        safety_counts=safety,
        params_hash=sha256_json(upstream),
        input_hashes={"raw_store_manifest": sha256_file(STORE / "manifest.json"),
                      "aligned_index": sha256_file(ALIGNED / "index.json"),
                      **{f"split:{n}": s.query_hash for n, s in splits.items()}},
        lock_file_sha256=sha256_file(LOCK_FILE) if LOCK_FILE.exists() else "missing",
        lerobot_version=importlib.metadata.version("lerobot"),
        recorder_versions=sorted({store.record(u).recorder_version for u in admitted}),
    )
    write_model(out_dir / "manifest.json", manifest)
    return manifest, summary.n_frames


def main() -> None:
    params = load_params(ConvertParams)
    releases = ReleaseStore(params.convert.release_store)
    if params.convert.parent_version is not None:
        releases.require_published(params.convert.parent_version, PARAMS_FILE, "convert.parent_version")
    remove_stale_staging(OUT, LINEAGE, SUMMARY)  # what a killed run left: never a release, never reused
    with atomic_outputs(OUT, LINEAGE, SUMMARY) as (out, lineage, summary):
        upstream = read_not_applicable(SPLITS)
        if upstream is not None:
            record = write_not_applicable(out, "convert", upstream.reason, cause="split")
            lineage.write_text(record.model_dump_json(indent=2) + "\n")
            write_json(summary, {"episodes": 0, "frames": 0, "version": "none"})
            return
        manifest, n_frames = convert(params, out)
        manifest_sha256 = sha256_file(out / "manifest.json")
        releases.refuse_republish(manifest.version, manifest_sha256, PARAMS_FILE, "convert.version")
        commit, dirty = git_state()
        write_model(lineage, ReleaseLineage(version=manifest.version, parent_version=manifest.parent_version,
                                            manifest_sha256=manifest_sha256, code_commit=commit,
                                            code_dirty=dirty, created_at=datetime.now(UTC).isoformat()))
        write_json(summary, {"episodes": len(manifest.episodes), "frames": n_frames, "version": manifest.version})


if __name__ == "__main__":
    run_stage("convert", main)
