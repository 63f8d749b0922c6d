"""Importer for a LeRobotDataset v3 directory written by someone else.

The dataset is read with pyarrow (``meta/info.json``, ``meta/episodes/*/*.parquet``, the data files)
and PyAV (the chunked videos, cut per episode at the ``from_timestamp``/``to_timestamp`` LeRobot
records), because the loader's torch path would hand back float32 and resampled frames.

A LeRobot feature says nothing about which boundary of the teleoperation chain it was taken at, nor
its units: every non-camera feature becomes a stream ``lerobot.<feature key>`` with one column
``value`` whose unit is ``unknown``. Calling a foreign ``action`` our ``action.sent`` would be a guess.
LeRobot's ``timestamp`` is ``frame_index / fps`` (``add_frame`` writes it), so the clock is nominal.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from pydantic import BaseModel, ConfigDict, Field

from demogate.errors import InputError
from demogate.importers.common import (
    ABSENT_TIME_COLUMNS,
    ALWAYS_UNKNOWN,
    COMMON_NOT_APPLICABLE,
    CONVERTED_CODEC,
    IMPORTED_TIME_COLUMNS,
    IMPORTER_VERSION,
    ConvertedSession,
    LosslessVideo,
    converted_stream,
    episode_uuid,
    hash_sources,
    imported_block,
    session_id_for,
    write_converted_table,
    write_session,
)
from demogate.io import column_array, read_model, read_table
from schemas.common import Provenance
from schemas.imported import (
    IMPORTED_BLOCK_ID,
    EpisodeSourceRef,
    ImportedClockDomain,
    ImportedEpisodeRecord,
    ImportedSessionRecord,
    ImportSource,
    LeRobotSource,
    NotApplicable,
)
from schemas.raw import CameraSpec, ColumnSpec

FORMAT = "lerobot_v3"
CLOCK = "lerobot"
INFO = "meta/info.json"
EPISODES_DIR = "meta/episodes"
IMAGE_PREFIX = "observation.images."
# LeRobot's own bookkeeping columns: they index rows, they are not measurements.
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
REQUIRED_BOOKKEEPING = ("timestamp", "frame_index", "episode_index")
EPISODE_COLUMNS = ("episode_index", "length", "tasks", "data/chunk_index", "data/file_index")
VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
FLOAT_DTYPES = {"float16", "float32", "float64"}
INT_DTYPES = {"int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64"}


class LeRobotFeature(BaseModel):
    """One entry of info.json's features; unknown keys (LeRobot adds some per version) are tolerated."""

    model_config = ConfigDict(extra="ignore")
    dtype: str
    shape: list[int]
    names: Any = None
    info: dict[str, Any] | None = None


class LeRobotInfo(BaseModel):
    model_config = ConfigDict(extra="ignore")
    codebase_version: str
    fps: float = Field(gt=0)
    features: dict[str, LeRobotFeature]
    data_path: str
    video_path: str | None = None
    robot_type: str | None = None
    total_episodes: int = Field(ge=0)


def read_info(root: Path) -> LeRobotInfo:
    path = root / INFO
    info = read_model(path, LeRobotInfo)
    if not info.codebase_version.startswith("v3"):
        raise InputError(path, f"codebase_version {info.codebase_version!r}: only LeRobotDataset v3 is imported",
                         field="codebase_version")
    for key in REQUIRED_BOOKKEEPING:
        if key not in info.features:
            raise InputError(path, "LeRobot bookkeeping feature missing", field=f"features.{key}")
    if any(f.dtype == "video" for f in info.features.values()) and not info.video_path:
        raise InputError(path, "video features declared but no video_path", field="video_path")
    return info


def _names(feature: LeRobotFeature, width: int) -> list[str] | None:
    names = feature.names
    if isinstance(names, dict):  # older writers: {"motors": [...]}
        names = next((v for v in names.values() if isinstance(v, list)), None)
    if isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names):
        return list(names)
    return None


def _camera_name(key: str) -> str:
    return key[len(IMAGE_PREFIX):] if key.startswith(IMAGE_PREFIX) else key.replace(".", "_")


def _image_size(key: str, feature: LeRobotFeature, info_file: Path) -> tuple[int, int]:
    """(height, width) of a camera feature, from its video info or its named shape."""
    extra = feature.info or {}
    if "video.height" in extra and "video.width" in extra:
        return int(extra["video.height"]), int(extra["video.width"])
    names = feature.names if isinstance(feature.names, list) else ["height", "width", "channels"]
    if len(feature.shape) != 3 or not {"height", "width"} <= set(names):
        raise InputError(info_file, f"camera shape {feature.shape} with names {feature.names}: cannot tell height "
                                    "from width", field=f"features.{key}.shape")
    return int(feature.shape[names.index("height")]), int(feature.shape[names.index("width")])


def read_episode_index(root: Path, info: LeRobotInfo, video_keys: list[str]) -> list[dict]:
    """meta/episodes/*/*.parquet as one list of rows, each checked for the columns the import needs."""
    files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise InputError(root / EPISODES_DIR, "no episode metadata (meta/episodes/chunk-*/file-*.parquet)")
    required = list(EPISODE_COLUMNS) + [f"videos/{k}/{c}" for k in video_keys for c in VIDEO_COLUMNS]
    rows = []
    for file in files:
        table = read_table(file)
        for name in required:
            if name not in table.column_names:
                raise InputError(file, "column missing", field=name)
        rows += [dict(r, _file=file) for r in table.select(required).to_pylist()]
    rows.sort(key=lambda r: r["episode_index"])
    indices = [r["episode_index"] for r in rows]
    if len(set(indices)) != len(indices):
        raise InputError(rows[0]["_file"], "an episode_index appears twice", field="episode_index")
    if len(rows) != info.total_episodes:
        raise InputError(root / INFO, f"{info.total_episodes} episodes declared, {len(rows)} in {EPISODES_DIR}",
                         field="total_episodes")
    return rows


def _vector(table: pa.Table, key: str, file: Path, width: int) -> np.ndarray:
    column = table.column(key).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
        lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
        if len(lengths) and not np.all(lengths == width):
            raise InputError(file, f"list lengths {sorted(set(lengths.tolist()))[:3]}, feature shape says {width}",
                             field=key)
        values = column.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)
    else:
        values = column_array(table, key, file)
    got = values.shape[1] if values.ndim == 2 else 1
    if got != width:
        raise InputError(file, f"width {got}, info.json shape says {width}", field=key)
    return values


def _column_spec(feature: LeRobotFeature, width: int) -> ColumnSpec | None:
    if feature.dtype in FLOAT_DTYPES:
        dtype = "float64"
    elif feature.dtype in INT_DTYPES:
        dtype = "int64"
    elif feature.dtype in ("bool", "string"):
        dtype = feature.dtype
    else:
        return None
    return ColumnSpec(dtype=dtype, width=width, unit="unknown", names=_names(feature, width))


def _check_kind(values: np.ndarray, spec: ColumnSpec, key: str, file: Path, source_dtype: str) -> None:
    kind = values.dtype.kind if values.dtype != object else "O"
    ok = {"float64": "f", "int64": "iu", "bool": "b", "string": "O"}[spec.dtype]
    if kind not in ok:
        raise InputError(file, f"column holds {values.dtype}, info.json says {source_dtype}", field=key)


def _decode_segment(file: Path, key: str, t_from: float, t_to: float, fps: float, size: tuple[int, int],
                    out: LosslessVideo) -> None:
    """Frames of one episode from a chunked LeRobot video into ``out``, bit-exactly as decoded."""
    tolerance = 0.5 / fps
    field = f"videos/{key}"
    if not file.is_file():
        raise InputError(file, "video file missing", field=field)
    try:
        with av.open(str(file)) as container:
            if not container.streams.video:
                raise InputError(file, "no video stream", field=field)
            stream = container.streams.video[0]
            if t_from > tolerance:
                container.seek(int(max(t_from - tolerance, 0.0) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base) if frame.pts is not None else None
                if t is None or t < t_from - tolerance:
                    continue
                if t >= t_to - tolerance:
                    break
                image = frame.to_ndarray(format="rgb24")
                if image.shape[:2] != size:
                    raise InputError(file, f"frame {image.shape[1]}x{image.shape[0]}, info.json says "
                                           f"{size[1]}x{size[0]}", field=field)
                out.add(image[None])
    except av.FFmpegError as exc:
        raise InputError(file, f"undecodable video ({exc})", field=field) from exc


def _decode_images(table: pa.Table, key: str, file: Path, size: tuple[int, int], out: LosslessVideo) -> None:
    from PIL import Image

    for i, cell in enumerate(table.column(key).to_pylist()):
        data = cell.get("bytes") if isinstance(cell, dict) else None
        if not data:
            raise InputError(file, f"row {i} holds no image bytes", field=key)
        image = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        if image.shape[:2] != size:
            raise InputError(file, f"row {i}: image {image.shape[1]}x{image.shape[0]}, info.json says "
                                   f"{size[1]}x{size[0]}", field=key)
        out.add(image[None])


def _semantics(key: str) -> str:
    if key == "action":
        return ("LeRobot `action` feature: the dataset does not record whether it is the operator's raw, the "
                "mapped or the sent action; units and frame not recorded")
    if key.startswith("observation."):
        return f"LeRobot `{key}` feature (a policy input): what it measures, its units and frame are not recorded"
    return f"LeRobot `{key}` feature, copied verbatim; semantics not recorded"


def import_lerobot(cfg: LeRobotSource, work_dir: Path) -> ConvertedSession:
    root = Path(cfg.path)
    if not root.is_dir():
        raise InputError(root, "LeRobot dataset directory not found", field="source.path")
    info = read_info(root)
    info_file = root / INFO
    cameras = {k: f for k, f in info.features.items() if f.dtype in ("video", "image")}
    value_features, unsupported = {}, []
    for key, feature in info.features.items():
        if key in BOOKKEEPING or key in cameras:
            continue
        width = math.prod(feature.shape) if feature.shape else 1
        spec = _column_spec(feature, width) if width >= 1 else None
        if spec is None:
            unsupported.append(key)
        else:
            value_features[key] = (feature, spec)
    sizes = {k: _image_size(k, f, info_file) for k, f in cameras.items()}
    video_keys = [k for k, f in cameras.items() if f.dtype == "video"]
    episodes = read_episode_index(root, info, video_keys)
    paths, hashes = hash_sources(root, [p for p in root.rglob("*") if p.is_file()])
    session_id = session_id_for(FORMAT, hashes)
    session_dir = work_dir / "session"
    tables: dict[Path, pa.Table] = {}
    records = []
    for position, meta in enumerate(episodes):
        ep = int(meta["episode_index"])
        data_file = root / info.data_path.format(chunk_index=meta["data/chunk_index"],
                                                 file_index=meta["data/file_index"])
        if data_file not in tables:
            table = read_table(data_file)
            for key in list(REQUIRED_BOOKKEEPING) + list(value_features) + [k for k in cameras
                                                                             if cameras[k].dtype == "image"]:
                if key not in table.column_names:
                    raise InputError(data_file, "column missing (declared in meta/info.json)", field=key)
            tables[data_file] = table
        table = tables[data_file]
        rows = table.filter(pc.equal(table.column("episode_index"), ep))
        if rows.num_rows != meta["length"]:
            raise InputError(data_file, f"episode {ep}: {rows.num_rows} rows, {EPISODES_DIR} says length "
                                        f"{meta['length']}", field="episode_index")
        frame_index = column_array(rows, "frame_index", data_file)
        if not np.array_equal(frame_index, np.arange(rows.num_rows)):
            raise InputError(data_file, f"episode {ep}: frame_index is not 0..{rows.num_rows - 1}",
                             field="frame_index")
        t_event = column_array(rows, "timestamp", data_file)
        if t_event.dtype.kind != "f":
            raise InputError(data_file, f"timestamp holds {t_event.dtype}, expected float", field="timestamp")
        data_rel = data_file.relative_to(root).as_posix()
        uuid = episode_uuid(FORMAT, hashes[data_rel], f"episode_index={ep}")
        episode_dir = session_dir / "episodes" / uuid
        episode_dir.mkdir(parents=True)
        streams, unknown = [], list(ALWAYS_UNKNOWN) + list(ABSENT_TIME_COLUMNS) + [
            f"clock_domains.{CLOCK}.offset_uncertainty_s"]
        semantics = {}
        for key, (feature, spec) in value_features.items():
            values = _vector(rows, key, data_file, spec.width)
            _check_kind(values, spec, key, data_file, feature.dtype)
            stream = converted_stream(f"lerobot.{key}", CLOCK, info.fps, {"value": spec})
            write_converted_table(episode_dir, stream, t_event, {"value": values})
            streams.append(stream)
            semantics[stream.name] = _semantics(key)
            unknown.append(f"streams.{stream.name}.columns.value.unit")
        camera_specs = []
        for key, feature in cameras.items():
            name = _camera_name(key)
            stream = converted_stream(f"camera.{name}", CLOCK, info.fps,
                                      {"frame_index": ColumnSpec(dtype="int64", width=1, unit="index")})
            video_file = f"{stream.name}.mp4"
            height, width = sizes[key]
            with LosslessVideo(episode_dir / video_file, info.fps, width, height) as video:
                if feature.dtype == "video":
                    prefix = f"videos/{key}"
                    file = root / info.video_path.format(video_key=key, chunk_index=meta[f"{prefix}/chunk_index"],
                                                         file_index=meta[f"{prefix}/file_index"])
                    _decode_segment(file, key, float(meta[f"{prefix}/from_timestamp"]),
                                    float(meta[f"{prefix}/to_timestamp"]), info.fps, (height, width), video)
                else:
                    _decode_images(rows, key, data_file, (height, width), video)
                if video.frames != rows.num_rows:
                    where = file if feature.dtype == "video" else data_file
                    raise InputError(where, f"episode {ep}: {video.frames} frames, {rows.num_rows} data rows "
                                            "(truncated video?)", field=f"videos/{key}")
            write_converted_table(episode_dir, stream, t_event, {"frame_index": frame_index})
            streams.append(stream)
            camera_specs.append(CameraSpec(name=name, video_file=video_file, stream=stream.name, width=width,
                                           height=height, codec=CONVERTED_CODEC))
            semantics[stream.name] = f"LeRobot `{key}` frames ({feature.dtype}), decoded and re-encoded bit-exactly"
            unknown += [f"camera_info.{name}", f"streams.{stream.name}.exposure_s"]
        tasks = [str(t) for t in (meta["tasks"] or [])]
        if not tasks:
            unknown.append("tasks")
        if info.robot_type is None:
            unknown.append("robot")
        metadata = {"codebase_version": info.codebase_version, "fps": info.fps,
                    **{f"features.{k}.dtype": f.dtype for k, f in info.features.items()},
                    **{f"features.{k}.shape": "x".join(map(str, f.shape)) for k, f in info.features.items()}}
        if info.robot_type is not None:
            metadata["robot_type"] = info.robot_type
        records.append(ImportedEpisodeRecord(
            episode_uuid=uuid, session_id=session_id, block_id=IMPORTED_BLOCK_ID, index_in_block=position,
            operator_id=None, object_instance=None, scene_id=None, robot=info.robot_type, dof=None, joint_names=[],
            task_card_version=None, t_start=float(t_event[0]), t_end=float(t_event[-1]),
            clock_domains=[ImportedClockDomain(
                name=CLOCK, offset_s=0.0, offset_uncertainty_s=None, drift_ppm=0.0,
                source="LeRobot timestamp = frame_index / fps as add_frame writes it: nominal frame times, "
                       "not event times")],
            streams=streams, cameras=camera_specs, authority_transitions=None, safety_events=None, outcome=None,
            evaluation=None, reset=None, safety_limits=None, mapper_version=None, recorder_version=None,
            provenance=Provenance.CONVERTED, unknown_fields=sorted(set(unknown)),
            source=EpisodeSourceRef(file=data_rel, sha256=hashes[data_rel], locator=f"episode_index={ep}"),
            time_columns=list(IMPORTED_TIME_COLUMNS), tasks=tasks, semantics=semantics, camera_info={},
            source_metadata=metadata))
    not_applicable = list(COMMON_NOT_APPLICABLE) + [
        NotApplicable(item="joint_state/gripper_state/force",
                      reason="features are imported verbatim as lerobot.* streams; which of them, if any, measure "
                             "joints, gripper or force is not recorded by the dataset"),
        NotApplicable(item="camera_info", reason="LeRobot records no camera intrinsics"),
        NotApplicable(item="meta/stats.json", reason="normalisation statistics are recomputed downstream (train "
                                                     "split only), never imported"),
    ] + [NotApplicable(item=f"features.{k}", reason=f"dtype {info.features[k].dtype!r} has no column type in the "
                                                    "internal model; kept in the stored source objects")
         for k in unsupported]
    session = ImportedSessionRecord(
        session_id=session_id, robot=info.robot_type, task_card_version=None, recorder_version=None,
        blocks=[imported_block([r.episode_uuid for r in records])],
        source=ImportSource(format=FORMAT, format_version=info.codebase_version, importer_version=IMPORTER_VERSION,
                            path=cfg.path, files=hashes),
        not_applicable=not_applicable)
    write_session(session_dir, session, records)
    return ConvertedSession(session_dir=session_dir, source_files=paths, source_hashes=hashes)
