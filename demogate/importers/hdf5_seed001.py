"""Importer for the HDF5 episodes of seed 001 section 4.1 (one file per episode).

    observations/images/color [N, H, W, 3] uint8      observations/images/depth [N, H, W] (optional)
    observations/robot_current [N, 6]                  observations/gripper_current [N, 1]
    actions/robot_target [N, 6]                        actions/gripper_target [N, 1]
    timestamps [N]                                     camera_info/intrinsics [3, 3], camera_info/distortion [5]
    metadata/*

That recorder used the camera frame as its master clock and interpolated robot and gripper values to
each frame time, so every stream here shares the camera timestamps: the record says so instead of
pretending the states were sampled then. Poses are [x, y, z, rx, ry, rz] in units the file does not
state; the source config declares them.
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np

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
    refuse_duplicate_sources,
    session_id_for,
    write_converted_table,
    write_session,
)
from schemas.common import Provenance
from schemas.imported import (
    IMPORTED_BLOCK_ID,
    CameraInfo,
    EpisodeSourceRef,
    Hdf5Source,
    ImportedClockDomain,
    ImportedEpisodeRecord,
    ImportedSessionRecord,
    ImportSource,
    NotApplicable,
)
from schemas.raw import CameraSpec, ColumnSpec

FORMAT = "hdf5_seed001"
FORMAT_VERSION = "seed001-4.1"
SUFFIXES = (".h5", ".hdf5")
CLOCK = "source"
COLOR = "observations/images/color"
DEPTH = "observations/images/depth"
# dataset -> shape after N (None: the image shape, checked separately); gripper vectors may be [N] or [N, 1].
REQUIRED = {
    "timestamps": (),
    COLOR: None,
    "observations/robot_current": (6,),
    "observations/gripper_current": (1,),
    "actions/robot_target": (6,),
    "actions/gripper_target": (1,),
}
INTRINSICS, DISTORTION = "camera_info/intrinsics", "camera_info/distortion"
TASK_KEYS = ("task", "prompt", "instruction", "language_instruction")
FRAMES_PER_BATCH = 64

# Generous physical bounds per declared unit: a value outside them is a unit defect, not motion.
POSITION_RANGE = {"mm": (-2000.0, 2000.0), "m": (-2.0, 2.0)}
ROTATION_RANGE = {"deg": (-360.0, 360.0), "rad": (-2 * math.pi, 2 * math.pi)}
GRIPPER_RANGE = {"m": (0.0, 0.2), "mm": (0.0, 200.0), "closed_fraction": (0.0, 1.0), "open_fraction": (0.0, 1.0)}
TIMESTAMP_SCALE = {"s": 1.0, "ms": 1e-3, "ns": 1e-9}


def source_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise InputError(path, "HDF5 source not found", field="source.path")
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    if not files:
        raise InputError(path, f"no HDF5 episode ({', '.join(SUFFIXES)}) in the source directory",
                         field="source.path")
    return files


def _dataset(h5: h5py.File, file: Path, name: str) -> h5py.Dataset:
    obj = h5.get(name)
    if obj is None:
        raise InputError(file, "dataset missing", field=name)
    if not isinstance(obj, h5py.Dataset):
        raise InputError(file, f"expected a dataset, found a {type(obj).__name__}", field=name)
    return obj


def check_layout(h5: h5py.File, file: Path) -> int:
    """Structural checks of seed 001's layout; return N, the frame count every dataset must share."""
    ts = _dataset(h5, file, "timestamps")
    if ts.ndim != 1 or ts.dtype.kind not in "fiu":
        raise InputError(file, f"expected numeric [N], got {ts.dtype} {ts.shape}", field="timestamps")
    n = ts.shape[0]
    if n == 0:
        raise InputError(file, "episode has no frames", field="timestamps")
    for name, tail in REQUIRED.items():
        ds = _dataset(h5, file, name)
        if ds.shape[:1] != (n,):
            raise InputError(file, f"{ds.shape[0] if ds.ndim else 'scalar'} rows, timestamps has {n}: "
                                   "mismatched dataset lengths", field=name)
        if name == COLOR:
            if ds.ndim != 4 or ds.shape[3] != 3 or ds.dtype != np.uint8:
                raise InputError(file, f"expected uint8 [N, H, W, 3], got {ds.dtype} {ds.shape}", field=name)
        elif name != "timestamps":
            shape = ds.shape[1:]
            if not (shape == tail or (tail == (1,) and shape == ())):
                raise InputError(file, f"expected [N, {tail[0]}], got {ds.shape}", field=name)
            if ds.dtype.kind != "f":
                raise InputError(file, f"expected floating point, got {ds.dtype}", field=name)
    if DEPTH in h5:
        depth = _dataset(h5, file, DEPTH)
        color = h5[COLOR]
        if depth.shape[:3] != color.shape[:3]:
            raise InputError(file, f"shape {depth.shape}, colour is {color.shape[:3]}", field=DEPTH)
    for name, shape in ((INTRINSICS, (3, 3)), (DISTORTION, (5,))):
        if name in h5:
            ds = _dataset(h5, file, name)
            if ds.shape != shape or ds.dtype.kind not in "fiu":
                raise InputError(file, f"expected numeric {list(shape)}, got {ds.dtype} {ds.shape}", field=name)
    return n


def _scalar(value):
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value if isinstance(value, (str, int, float, bool)) else None


def read_metadata(h5: h5py.File) -> dict[str, str | int | float | bool]:
    """Scalar attributes and scalar datasets of the file root and of metadata/*: kept verbatim."""
    out = {}
    for key, value in h5.attrs.items():
        if (v := _scalar(value)) is not None:
            out[key] = v
    group = h5.get("metadata")
    if isinstance(group, h5py.Group):
        for key, value in group.attrs.items():
            if (v := _scalar(value)) is not None:
                out[f"metadata/{key}"] = v
        for key, obj in group.items():
            if isinstance(obj, h5py.Dataset) and obj.shape == () and (v := _scalar(obj[()])) is not None:
                out[f"metadata/{key}"] = v
    return out


def _pose_columns(cfg: Hdf5Source) -> dict[str, ColumnSpec]:
    units = cfg.units
    return {
        "position": ColumnSpec(dtype="float64", width=3, unit=units.position, frame=cfg.frame,
                               range=POSITION_RANGE[units.position], names=["x", "y", "z"]),
        "rotation": ColumnSpec(dtype="float64", width=3, unit=units.rotation,
                               frame=f"{cfg.frame}:{units.rotation_convention}",
                               range=ROTATION_RANGE[units.rotation], names=["rx", "ry", "rz"]),
    }


def _gripper_column(cfg: Hdf5Source) -> ColumnSpec:
    return ColumnSpec(dtype="float64", width=1, unit=cfg.units.gripper, range=GRIPPER_RANGE.get(cfg.units.gripper))


def streams_for(cfg: Hdf5Source) -> list:
    """The converted stream dictionary: one stream per source topic the recorder resampled to camera time."""
    rate = cfg.camera_fps
    return [
        converted_stream(f"camera.{cfg.camera}", CLOCK, rate,
                         {"frame_index": ColumnSpec(dtype="int64", width=1, unit="index")}),
        converted_stream("tcp_state", CLOCK, rate, _pose_columns(cfg)),
        converted_stream("gripper_state", CLOCK, rate, {"opening": _gripper_column(cfg)}),
        converted_stream("action.target", CLOCK, rate, {**_pose_columns(cfg), "gripper": _gripper_column(cfg)}),
    ]


def _semantics(cfg: Hdf5Source) -> dict[str, str]:
    resampled = "resampled by the source recorder to the camera frame times (linear interpolation)"
    return {
        f"camera.{cfg.camera}": f"colour frames of {COLOR}, re-encoded bit-exactly ({CONVERTED_CODEC})",
        "tcp_state": f"state.measured: actual end-effector pose (observations/robot_current), {resampled}",
        "gripper_state": f"measured gripper opening (observations/gripper_current), {resampled}",
        "action.target": "targets published to the controller (actions/robot_target, actions/gripper_target), "
                         f"{resampled}; whether a safety projection changed them before the robot received them "
                         "is not recorded, so this is neither action.mapped nor action.sent",
    }


def convert_file(file: Path, rel: str, sha256: str, index: int, session_id: str, cfg: Hdf5Source,
                 out_dir: Path) -> tuple[ImportedEpisodeRecord, bool]:
    """Convert one HDF5 episode into ``out_dir/episodes/<uuid>``; return its record and whether it had depth."""
    try:
        h5 = h5py.File(file, "r")
    except OSError as exc:
        raise InputError(file, f"not a readable HDF5 file ({exc})") from exc
    with h5:
        n = check_layout(h5, file)
        uuid = episode_uuid(FORMAT, sha256, "")
        episode_dir = out_dir / "episodes" / uuid
        episode_dir.mkdir(parents=True)
        try:
            t_event = h5["timestamps"][()].astype(np.float64) * TIMESTAMP_SCALE[cfg.units.timestamps]
        except OSError as exc:  # a truncated file can open and still fail on read
            raise InputError(file, f"unreadable dataset ({exc})", field="timestamps") from exc
        specs = {s.name: s for s in streams_for(cfg)}
        camera_stream = f"camera.{cfg.camera}"

        def read(name: str) -> np.ndarray:
            try:
                return h5[name][()]
            except OSError as exc:
                raise InputError(file, f"unreadable dataset ({exc})", field=name) from exc

        robot_current, robot_target = read("observations/robot_current"), read("actions/robot_target")
        write_converted_table(episode_dir, specs["tcp_state"], t_event,
                              {"position": robot_current[:, :3], "rotation": robot_current[:, 3:]})
        write_converted_table(episode_dir, specs["gripper_state"], t_event,
                              {"opening": read("observations/gripper_current")})
        write_converted_table(episode_dir, specs["action.target"], t_event,
                              {"position": robot_target[:, :3], "rotation": robot_target[:, 3:],
                               "gripper": read("actions/gripper_target")})
        write_converted_table(episode_dir, specs[camera_stream], t_event, {"frame_index": np.arange(n)})
        color = h5[COLOR]
        height, width = int(color.shape[1]), int(color.shape[2])
        video_file = f"{camera_stream}.mp4"
        with LosslessVideo(episode_dir / video_file, cfg.camera_fps, width, height) as video:
            for start in range(0, n, FRAMES_PER_BATCH):
                try:
                    batch = color[start:start + FRAMES_PER_BATCH]
                except OSError as exc:
                    raise InputError(file, f"unreadable frames from row {start} ({exc})", field=COLOR) from exc
                video.add(batch)
        unknown = list(ALWAYS_UNKNOWN) + list(ABSENT_TIME_COLUMNS) + [
            f"clock_domains.{CLOCK}.offset_uncertainty_s", f"streams.{camera_stream}.exposure_s"]
        camera_info = {}
        if INTRINSICS in h5 and DISTORTION in h5:
            camera_info[cfg.camera] = CameraInfo(
                K=read(INTRINSICS).astype(float).tolist(), distortion=read(DISTORTION).astype(float).tolist(),
                distortion_model="plumb_bob (k1, k2, p1, p2, k3)", source=f"{INTRINSICS}, {DISTORTION}")
        else:
            unknown.append(f"camera_info.{cfg.camera}")
        metadata = read_metadata(h5)
        tasks = [str(metadata[k]) for key in TASK_KEYS for k in (key, f"metadata/{key}") if k in metadata]
        if not tasks:
            unknown.append("tasks")
        robot = cfg.robot or metadata.get("metadata/robot_type") or metadata.get("robot_type")
        if robot is None:
            unknown.append("robot")
        has_depth = DEPTH in h5
    record = ImportedEpisodeRecord(
        episode_uuid=uuid, session_id=session_id, block_id=IMPORTED_BLOCK_ID, index_in_block=index,
        operator_id=None, object_instance=None, scene_id=None, robot=str(robot) if robot is not None else None,
        dof=None, joint_names=[], task_card_version=None, t_start=float(t_event[0]), t_end=float(t_event[-1]),
        clock_domains=[ImportedClockDomain(
            name=CLOCK, offset_s=0.0, offset_uncertainty_s=None, drift_ppm=0.0,
            source="hdf5 timestamps: the source recorder's camera-frame reference times; the episode timeline "
                   "is this clock by definition")],
        streams=list(specs.values()),
        cameras=[CameraSpec(name=cfg.camera, video_file=video_file, stream=camera_stream, width=width,
                            height=height, codec=CONVERTED_CODEC)],
        authority_transitions=None, safety_events=None, outcome=None, evaluation=None, reset=None,
        safety_limits=None, mapper_version=None, recorder_version=None, provenance=Provenance.CONVERTED,
        unknown_fields=sorted(set(unknown)),
        source=EpisodeSourceRef(file=rel, sha256=sha256, locator=""),
        time_columns=list(IMPORTED_TIME_COLUMNS), tasks=tasks, semantics=_semantics(cfg), camera_info=camera_info,
        source_metadata=metadata,
    )
    return record, has_depth


def import_hdf5(cfg: Hdf5Source, work_dir: Path) -> ConvertedSession:
    root = Path(cfg.path)
    paths, hashes = hash_sources(root, source_files(root))
    refuse_duplicate_sources(root if root.is_dir() else root.parent, hashes)
    session_id = session_id_for(FORMAT, hashes)
    session_dir = work_dir / "session"
    records, depth = [], False
    for index, (rel, file) in enumerate(paths.items()):
        record, has_depth = convert_file(file, rel, hashes[rel], index, session_id, cfg, session_dir)
        records.append(record)
        depth |= has_depth
    not_applicable = list(COMMON_NOT_APPLICABLE) + [
        NotApplicable(item="joint_state", reason="only end-effector poses are recorded, no joint positions"),
        NotApplicable(item="force", reason="no force/torque stream in the layout"),
        NotApplicable(item="camera.exposure_s", reason="exposure times are not recorded"),
    ]
    if depth:
        not_applicable.append(NotApplicable(
            item=DEPTH, reason="depth has no stream in the internal model; it stays in the stored source object"))
    robots = {r.robot for r in records}
    session = ImportedSessionRecord(
        session_id=session_id, robot=robots.pop() if len(robots) == 1 else None, task_card_version=None,
        recorder_version=None, blocks=[imported_block([r.episode_uuid for r in records])],
        source=ImportSource(format=FORMAT, format_version=FORMAT_VERSION, importer_version=IMPORTER_VERSION,
                            path=cfg.path, files=hashes),
        not_applicable=not_applicable)
    write_session(session_dir, session, records)
    return ConvertedSession(session_dir=session_dir, source_files=paths, source_hashes=hashes)
