"""convert: write the admitted, aligned episodes as a LeRobotDataset v3 release with its manifest.

``action`` is the sent action (joint targets + gripper); raw, mapped, projection
delta, authority, calibration epoch, ages, uncertainties and masks travel as
``demogate.*`` features that LeRobot's policy mapping never mistakes for inputs or
targets. Frames come from the raw videos by the aligned frame index; nothing is
zero-filled. The manifest's sections are measured by ``demogate.release_manifest``.

The per-episode work (decoding the raw frames, LeRobot's writer with its video encoding and episode stats)
runs on the configured executor, one task per shard of ``convert.episodes_per_shard`` consecutive episodes.
Each task writes its shard with LeRobot's writer in a scratch directory of its own and returns the files'
bytes, so a task may run on any machine and never writes into the project; this process then joins the
shards in episode order through LeRobot's ``aggregate_datasets`` (``demogate.lerobot_io.merge_datasets``).
Shard boundaries come from the config alone, so the release is the same bytes whichever executor and however
many workers ran the tasks.
"""

from __future__ import annotations

import importlib.metadata
import shutil
import tempfile
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from pydantic import Field, ValidationInfo, field_validator

from demogate import release_manifest as rm
from demogate.errors import InputError
from demogate.executor import ExecutorConfig, map_tasks
from demogate.io import (
    column_array,
    read_model,
    read_table,
    read_tree,
    sha256_file,
    sha256_json,
    write_json,
    write_model,
    write_tree,
)
from demogate.lerobot_io import (
    ACTION_KEY,
    EPISODE_UUID_INDEX_KEY,
    IMAGE_PREFIX,
    T_EVENT_KEY,
    AlignedEpisodeFrames,
    DatasetSummary,
    build_features,
    merge_datasets,
    write_dataset,
)
from demogate.release_stats import write_release_stats
from demogate.rawstore import RawStore
from demogate.release.store import ReleaseStore, git_state
from demogate.sim.kinematics import ForwardKinematics
from demogate.sim.safety import SafetyLimits
from demogate.stage import (
    PARAMS_FILE,
    atomic_outputs,
    load_params,
    read_not_applicable,
    read_params,
    run_stage,
    write_not_applicable,
)
from demogate.timing import record_task_spans, recording, span
from demogate.verdicts import combined_verdicts
from demogate.video import decode_video
from schemas.aligned import MASK_KINDS, AlignedIndex
from schemas.calibration import CalibrationRegistry
from schemas.common import AUTHORITY_CODES, SAFETY_EVENT_CODES, SAFETY_EVENT_NONE, SAFETY_EVENT_UNKNOWN, StrictModel
from schemas.config import RobotConfig, TaskCard
from schemas.gates import GateReport
from schemas.release import (
    CALIBRATION_EPOCH_KEY,
    CALIBRATION_EPOCH_TABLE_FILE,
    CalibrationEpochTable,
    CodeProvenance,
    ReleaseEpisode,
    ReleaseLineage,
    ReleaseManifest,
)
from schemas.release_store import SemVer, semver_key
from schemas.split import SplitManifest

STORE = Path("data/raw_store")
ALIGNED = Path("data/aligned")
SPLITS = Path("data/splits")
GATES = [Path(f"reports/gates/gate_{g}.json") for g in "abcd"]
REGISTRY = Path("data/calibration/registry.json")
LOCK_FILE = Path("requirements.lock")
OUT = Path("data/release")
LINEAGE = Path("data/release_lineage.json")
SUMMARY = Path("summaries/convert.json")
CODE_ROOT = Path(__file__).resolve().parents[1]

# Params sections that shaped the release (train/evaluate/report do not).
UPSTREAM_PARAMS = ("robot", "task", "capture", "ingest", "calibrate", "align", "qa", "split", "convert")
# The safety projection clamps joint targets this far inside the model's ranges: such a command is saturated.
JOINT_SATURATION_TOLERANCE_RAD = SafetyLimits().joint_margin_rad + 1e-6
# Pixel value of the placeholder rows of a camera an episode lacks (mid-grey: not a black frame a policy could
# take for a dark scene); the rows are marked by demogate.mask_camera_<name>.missing and listed in the manifest.
MISSING_CAMERA_FILL = 127
# demogate.age / demogate.uncertainty where align has no value (NaN there): LeRobot rows and stats need finite values.
NO_VALUE = -1.0
MASKED_STREAMS = ("camera.scene", "joint_state", "gripper_state", "force", "action.sent", "action.mapped",
                  "teleop.raw")


class ConvertConfig(StrictModel):
    repo_id: str
    version: SemVer
    parent_version: SemVer | None
    video_codec: str
    episodes_per_shard: int = Field(6, ge=1, description="consecutive episodes one executor task writes; joining "
                                                         "each shard costs about half a second")
    release_store: str = Field("releases", description="directory of published versions (demogate.release.store)")

    @field_validator("parent_version")
    @classmethod
    def _parent_precedes(cls, parent: str | None, info: ValidationInfo) -> str | None:
        version = info.data.get("version")
        if parent is not None and version is not None and semver_key(version) <= semver_key(parent):
            raise ValueError(f"parent_version {parent} must precede version {version}")
        return parent
    stats_split: str = "split_in_domain"  # its train-only stats replace meta/stats.json


class ConvertParams(StrictModel):
    robot: RobotConfig
    task: TaskCard
    convert: ConvertConfig
    executor: ExecutorConfig


def stream_key(stream: str) -> str:
    return stream.replace(".", "_")


def no_value_as_sentinel(values: np.ndarray) -> np.ndarray:
    """Ages and uncertainties align leaves NaN (no sample: a missing stream; unknown: an imported clock) become
    NO_VALUE, a negative time no real age or uncertainty can have; the stream's masks say which it is."""
    return np.where(np.isfinite(values), values, NO_VALUE).astype(np.float32)


def episode_frames(store: RawStore, aligned_dir: Path, uuid: str, file: str, task: str,
                   calibration_epoch: int) -> AlignedEpisodeFrames:
    """``calibration_epoch``: the episode's row in the release's calibration epoch table."""
    table = read_table(aligned_dir / "episodes" / file)
    record = store.record(uuid)
    n = table.num_rows
    col = lambda name: column_array(table, name, aligned_dir / "episodes" / file)  # noqa: E731
    state = np.hstack([col("joint_state.position"), col("gripper_state.width").reshape(n, 1)])
    action = np.hstack([col("action.sent.joint_target"), col("action.sent.gripper_target").reshape(n, 1)])
    images = {}
    stored = set(store.entry(uuid).files)
    for camera in record.cameras:
        if camera.video_file not in stored:
            # A camera the episode lacks (a conditional episode, admitted only by questions that do not read it).
            # LeRobot v3 needs a frame of every camera in every row, so the rows get a flat placeholder that is
            # neither black nor another camera's picture, and the mask says missing on every row (align wrote it).
            missing = col(f"camera.{camera.name}.mask.missing")
            if not missing.all():
                raise InputError(aligned_dir / "episodes" / file, f"camera {camera.name} has no video in the raw "
                                 "store but the aligned rows are not all marked missing",
                                 field=f"camera.{camera.name}.mask.missing")
            images[camera.name] = np.full((n, camera.height, camera.width, 3), MISSING_CAMERA_FILL, np.uint8)
            continue
        frames = decode_video(store.path(uuid, camera.video_file))
        index = col(f"camera.{camera.name}.frame_index")
        # A pad frame index (-1) only occurs within half a period of the ends; the mask says so.
        images[camera.name] = frames[np.clip(index, 0, len(frames) - 1)]
    authority = np.full((n, 1), AUTHORITY_CODES[record.authority_transitions[0].to_state], np.int64)
    t_host = col("t_host")
    for tr in record.authority_transitions[1:]:
        authority[t_host >= tr.t_event] = AUTHORITY_CODES[tr.to_state]
    safety = np.full((n, 1), SAFETY_EVENT_NONE if record.safety_events is not None else SAFETY_EVENT_UNKNOWN,
                     np.int64)
    for event in record.safety_events or []:
        row = int(np.searchsorted(t_host, event.t_event, side="left"))
        if row < n:
            safety[row] = SAFETY_EVENT_CODES[event.kind]
    extras = {
        "demogate.safety_event": safety,
        "demogate.action_mapped": np.hstack([col("action.mapped.joint_target"),
                                             col("action.mapped.gripper_target").reshape(n, 1)]).astype(np.float32),
        "demogate.action_raw": col("teleop.raw.axes").astype(np.float32),
        "demogate.projection_delta": col("action.sent.projection_delta").astype(np.float32),
        "demogate.wrench": col("force.wrench").astype(np.float32),
        "demogate.authority": authority,
        CALIBRATION_EPOCH_KEY: np.full((n, 1), calibration_epoch, np.int64),
        "demogate.age": no_value_as_sentinel(np.stack([col(f"{s}.age") for s in MASKED_STREAMS], axis=1)),
        "demogate.uncertainty": no_value_as_sentinel(np.stack([col(f"{s}.u") for s in MASKED_STREAMS], axis=1)),
    }
    for stream in MASKED_STREAMS:
        extras[f"demogate.mask_{stream_key(stream)}"] = np.stack(
            [col(f"{stream}.mask.{k}") for k in MASK_KINDS], axis=1).astype(bool)
    return AlignedEpisodeFrames(episode_uuid=uuid, t=col("t"), state=state.astype(np.float32),
                                action=action.astype(np.float32), images=images, extras=extras, task=task)


def feature_dictionary(joint_names: list[str], cameras: dict[str, tuple[int, int, int]]):
    """LeRobot features, and per feature its (unit, frame, source) for the manifest's dictionary."""
    n = len(joint_names)
    names = list(joint_names) + ["gripper"]
    stream_names = [stream_key(s) for s in MASKED_STREAMS]
    extras = {
        "demogate.action_mapped": ("float32", (n + 1,), names),
        "demogate.action_raw": ("float32", (6,), ["x", "y", "z", "rx", "ry", "rz"]),
        "demogate.projection_delta": ("float32", (n,), list(joint_names)),
        "demogate.wrench": ("float32", (6,), ["fx", "fy", "fz", "tx", "ty", "tz"]),
        "demogate.authority": ("int64", (1,), None),
        "demogate.safety_event": ("int64", (1,), None),
        CALIBRATION_EPOCH_KEY: ("int64", (1,), None),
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
        "demogate.safety_event": ("code", None, "episode.safety_events at the first frame at or after each event "
                                                "(schemas.common.SAFETY_EVENT_CODES; 0 none, -1 unknown)"),
        CALIBRATION_EPOCH_KEY: ("index", None, f"calibrate: episode -> epoch links; rows of "
                                               f"{CALIBRATION_EPOCH_TABLE_FILE}"),
        "demogate.age": ("s", None, "align: t - t_event per stream; -1 where the stream has no sample"),
        "demogate.uncertainty": ("s", None, "align: u_clock + u_exposure + u_transport per stream; -1 where no "
                                            "sample or unknown"),
        "demogate.t_event": ("s", "host", "align: master frame event time"),
        "demogate.episode_uuid_index": ("index", None, "rows of meta/demogate_episodes.json"),
    }
    return features, units


def robot_joint_limits(robot: str, joint_names: list[str]) -> tuple[np.ndarray | None, str]:
    fk = ForwardKinematics(robot)
    if list(fk.joint_names) != list(joint_names):
        return None, f"the {robot} model's joints {list(fk.joint_names)} are not the recorded {joint_names}"
    return fk.joint_limits, f"joint ranges of the {robot} MuJoCo model"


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
    features, units = feature_dictionary(first.joint_names, cameras)
    fps = int(round(index.fps))
    table, epoch_rows = rm.epoch_table([by_uuid[u].calibration_epochs for u in admitted])
    epoch_of = dict(zip(admitted, epoch_rows))
    per_shard = params.convert.episodes_per_shard
    tasks = [(STORE.resolve(), ALIGNED.resolve(), [(uuid, by_uuid[uuid].file, epoch_of[uuid])
                                                   for uuid in admitted[start:start + per_shard]],
              start, features, fps, params) for start in range(0, len(admitted), per_shard)]
    labels = [f"episodes {start}-{start + len(episodes) - 1}" for _, _, episodes, start, *_ in tasks]
    started = time.perf_counter()
    # A fresh process per shard: LeRobot's x264 encoding reads heap memory nobody wrote (demogate.executor),
    # so a worker that ran other shards first could write other video bytes for the same frames.
    shards = map_tasks(write_shard, tasks, params.executor, stage="convert", labels=labels,
                       fresh_process_per_task=True)
    record_task_spans(time.perf_counter() - started, [shard.spans for shard in shards], ("video_encode",))
    ranges = rm.RangeAccumulator()
    # The shards are unpacked inside the stage's staging directory, gone with it should the merge fail.
    shard_dir = out_dir / ".shards"
    roots = []
    for k, shard in enumerate(shards):
        roots.append(write_tree(shard_dir / f"shard-{k:06d}", shard.files))
        ranges.merge(shard.ranges)
        shards[k] = None  # its bytes are on disk now
    summary = merge_datasets(out_dir / "dataset", roots, params.convert.repo_id)
    shutil.rmtree(shard_dir)
    # LeRobot's stats.json covers every episode: replace it with train-only stats, one file per split.
    write_release_stats(summary.root, splits, summary.episode_uuids, primary=params.convert.stats_split)
    write_model(out_dir / "dataset" / CALIBRATION_EPOCH_TABLE_FILE, CalibrationEpochTable(entries=table))
    manifest = release_manifest(params, store, index, splits, summary, features, units, ranges, table, epoch_of,
                                out_dir)
    write_model(out_dir / "manifest.json", manifest)
    return manifest, summary.n_frames


@dataclass
class WrittenShard:
    """What a shard task returns: its dataset's files (path relative to the shard root -> bytes) and the ranges
    of every feature over its frames, for the manifest."""

    files: dict[str, bytes]
    ranges: rm.RangeAccumulator
    spans: dict[str, float]  # the task's own timings: "task" (all of it) and "video_encode" (LeRobot's encoding)


def write_shard(store_root: Path, aligned_dir: Path, episodes: list[tuple[str, str, int]], first_uuid_index: int,
                features: dict, fps: int, params: ConvertParams) -> WrittenShard:
    """One executor task: ``episodes`` (uuid, aligned file, calibration epoch row) written by LeRobot's writer as
    a shard whose episodes are release episodes ``first_uuid_index...``. Everything it reads is named by its
    arguments and it writes only a scratch directory in its own temporary space, gone on return."""
    store = RawStore(store_root)
    ranges = rm.RangeAccumulator()

    def frames():
        for i, (uuid, file, epoch) in enumerate(episodes):
            ep = episode_frames(store, aligned_dir, uuid, file, params.task.instruction, epoch)
            measure_frames(ranges, ep, first_uuid_index + i)
            yield ep

    with recording() as timings, tempfile.TemporaryDirectory(prefix="demogate-convert-shard-") as scratch:
        with span("task"):
            root = Path(scratch) / "dataset"
            write_dataset(root, params.convert.repo_id, fps, features, frames(), robot_type=params.robot.name,
                          video_codec=params.convert.video_codec, first_uuid_index=first_uuid_index)
            files = read_tree(root)
    return WrittenShard(files=files, ranges=ranges, spans=timings.spans)


def measure_frames(ranges: rm.RangeAccumulator, ep: AlignedEpisodeFrames, uuid_index: int) -> None:
    ranges.update("observation.state", ep.state)
    ranges.update(ACTION_KEY, ep.action)
    ranges.update(T_EVENT_KEY, ep.t)
    ranges.update(EPISODE_UUID_INDEX_KEY, np.full(1, uuid_index))
    for camera, images in ep.images.items():
        ranges.update(IMAGE_PREFIX + camera, images, image=True)
    for key, values in ep.extras.items():
        ranges.update(key, values)


def release_manifest(params: ConvertParams, store: RawStore, index: AlignedIndex, splits: dict[str, SplitManifest],
                     summary: DatasetSummary, features: dict, units: dict, ranges: rm.RangeAccumulator,
                     table: list[dict[str, str]], epoch_of: dict[str, int], out_dir: Path) -> ReleaseManifest:
    released = summary.episode_uuids
    by_uuid = {e.episode_uuid: e for e in index.episodes}
    records = [store.record(u) for u in released]
    joint_limits, joint_source = robot_joint_limits(params.robot.name, records[0].joint_names)
    gates = [(p, read_model(p, GateReport)) for p in GATES]
    verdicts = combined_verdicts([g for _, g in gates], released)
    episodes = [ReleaseEpisode(
        episode_uuid=uuid, lerobot_index=i, operator_id=r.operator_id, object_instance=r.object_instance,
        scene_id=r.scene_id, block_id=r.block_id, calibration_epochs=by_uuid[uuid].calibration_epochs,
        calibration_epoch_index=epoch_of[uuid], verdict=verdicts[uuid][0].value,
        n_frames=summary.frames_per_episode[i], raw_hashes=by_uuid[uuid].raw_hashes,
        missing_cameras=[c.name for c in r.cameras if c.video_file not in store.entry(uuid).files])
        for i, (uuid, r) in enumerate(zip(released, records))]
    projection = rm.ProjectionAccumulator(joint_limits, joint_source, JOINT_SATURATION_TOLERANCE_RAD)
    for record in records:
        files = store.entry(record.episode_uuid).files
        projection.add(record, {s.name: store.path(record.episode_uuid, s.file)
                                for s in record.streams if s.file in files})
    limits = rm.feature_limits(records[0], features, joint_limits, joint_source, len(table), len(released))
    params_all = read_params()
    upstream = {k: params_all[k] for k in UPSTREAM_PARAMS if k in params_all}
    return ReleaseManifest(
        version=params.convert.version, parent_version=params.convert.parent_version,
        repo_id=params.convert.repo_id, dataset_dir="dataset", fps=summary.fps, robot=params.robot.name,
        task_card=params.task.model_dump(), features=rm.feature_entries(features, units, ranges, limits),
        episodes=episodes,
        calibration=rm.calibration_manifest(read_model(REGISTRY, CalibrationRegistry), sha256_file(REGISTRY), table,
                                            [e.calibration_epochs for e in episodes]),
        code=CodeProvenance(
            commit_location=f"{LINEAGE} (code_commit, code_dirty)", source_sha256=rm.source_sha256(CODE_ROOT),
            lock_file_sha256=sha256_file(LOCK_FILE) if LOCK_FILE.exists() else None,
            lock_file_unknown_reason=None if LOCK_FILE.exists() else f"{LOCK_FILE} not found",
            lerobot_version=importlib.metadata.version("lerobot"), recorders=rm.recorder_entries(records)),
        streams=rm.stream_summaries([by_uuid[u] for u in released]),
        projection=projection.summary(),
        authority=rm.authority_summary(records),
        outcome=rm.outcome_summary(records),
        reset=rm.reset_summary(records, params.task.initial_state_bins),
        splits=rm.split_summaries(splits, out_dir, "dataset"),
        gates=rm.gate_summaries(gates, released),
        params_hash=sha256_json(upstream),
        input_hashes={"raw_store_manifest": sha256_file(STORE / "manifest.json"),
                      "aligned_index": sha256_file(ALIGNED / "index.json"),
                      "calibration_registry": sha256_file(REGISTRY),
                      **{f"split:{n}": s.query_hash for n, s in splits.items()}},
    )


def main() -> None:
    params = load_params(ConvertParams)
    releases = ReleaseStore(params.convert.release_store)
    if params.convert.parent_version is not None:
        releases.require_published(params.convert.parent_version, PARAMS_FILE, "convert.parent_version")
    with atomic_outputs(OUT, LINEAGE, SUMMARY) as (out, lineage, summary):
        upstream = read_not_applicable(SPLITS)
        if upstream is not None:
            record = write_not_applicable(out, "convert", upstream.reason, cause="split")
            lineage.write_text(record.model_dump_json(indent=2) + "\n")
            write_json(summary, {"episodes": 0, "frames": 0, "version": "none"})
            return
        with recording() as timings:
            manifest, n_frames = convert(params, out)
        manifest_sha256 = sha256_file(out / "manifest.json")
        releases.refuse_republish(manifest.version, manifest_sha256, PARAMS_FILE, "convert.version")
        commit, dirty = git_state()
        write_model(lineage, ReleaseLineage(version=manifest.version, parent_version=manifest.parent_version,
                                            manifest_sha256=manifest_sha256, code_commit=commit,
                                            code_dirty=dirty, created_at=datetime.now(UTC).isoformat()))
        write_json(summary, {"episodes": len(manifest.episodes), "frames": n_frames, "version": manifest.version,
                             "timings": timings.summary()})


if __name__ == "__main__":
    run_stage("convert", main)
