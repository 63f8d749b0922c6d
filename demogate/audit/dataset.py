"""A LeRobotDataset v3 read file by file with pyarrow and the mp4 sample tables (PyAV to decode), tolerating
damage.

``LeRobotDataset`` refuses a dataset with a missing meta file or an unreadable shard; an audit must instead
say which file is broken and go on with the rest. Every read failure becomes a ``structure.*`` finding naming
the file, and the parts that did load are handed to the checks. Nothing here writes.

Layout read (lerobot 0.6.1, ``lerobot/datasets/utils.py``): ``meta/info.json``, ``meta/stats.json``,
``meta/tasks.parquet`` (task string as the pandas index, ``task_index`` column),
``meta/episodes/chunk-*/file-*.parquet`` (one row per episode: length, data file, dataset_from/to_index,
``videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}``, ``stats/<feature>/<stat>``),
``data/chunk-*/file-*.parquet`` (rows of many episodes) and ``videos/<key>/chunk-*/file-*.mp4`` (episodes
concatenated, each cut by its from/to timestamps).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from pyarrow._parquet import ParquetReader

from demogate.audit.findings import Finding, Severity
from demogate.audit.mp4 import Unsupported, read_sample_times

INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS = "meta/tasks.parquet"
EPISODES_GLOB = "meta/episodes/*/*.parquet"
# Parquet files above this size are decoded on Arrow's thread pool (1.9 MB: 5 ms on one thread).
PARQUET_THREADS_BYTES = 8 << 20
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
CAMERA_DTYPES = ("video", "image")
INFO_REQUIRED = ("codebase_version", "fps", "features", "data_path", "total_episodes")
# info.json dtype -> the arrow value types a writer may legitimately store it as.
DTYPE_KINDS = {"float16": "f", "float32": "f", "float64": "f", "int8": "iu", "int16": "iu", "int32": "iu",
               "int64": "iu", "uint8": "u", "uint16": "u", "uint32": "u", "uint64": "u", "bool": "b"}


@dataclass
class Episode:
    """One episode's rows, as numpy arrays: bookkeeping columns 1-D, numeric features (frames, width)."""

    index: int
    data_file: str
    frame_index: np.ndarray | None
    global_index: np.ndarray | None
    timestamp: np.ndarray | None
    task_index: np.ndarray | None
    features: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        return len(next(iter(self.features.values()))) if self.features else (
            len(self.frame_index) if self.frame_index is not None else 0)


@dataclass
class VideoSegment:
    """Where one episode's frames of one camera sit inside a concatenated mp4."""

    key: str
    episode: int
    file: str
    t_from: float
    t_to: float


@dataclass
class VideoFile:
    """Presentation times of every frame PyAV could decode, and why decoding stopped early, if it did."""

    file: str
    frame_times: np.ndarray
    error: str | None
    fps: float | None
    size: tuple[int, int] | None  # (height, width)


LEROBOT_V3 = "lerobot_v3"


@dataclass
class AuditDataset:
    root: Path
    format: str = LEROBOT_V3
    info: dict[str, Any] | None = None
    stats: dict[str, Any] | None = None
    tasks: dict[int, str] | None = None
    episode_meta: dict[int, dict[str, Any]] = field(default_factory=dict)
    episodes: dict[int, Episode] = field(default_factory=dict)
    data_schemas: dict[str, pa.Schema] = field(default_factory=dict)
    data_files: list[str] = field(default_factory=list)
    segments: list[VideoSegment] = field(default_factory=list)
    videos: dict[str, VideoFile] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)  # what reading itself found broken

    @property
    def fps(self) -> float | None:
        fps = (self.info or {}).get("fps")
        return float(fps) if isinstance(fps, (int, float)) and fps > 0 else None

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        features = (self.info or {}).get("features")
        return features if isinstance(features, dict) else {}

    def numeric_features(self) -> list[str]:
        """Declared non-camera, non-bookkeeping features: the measurements the per-episode checks look at."""
        return [k for k, f in self.features.items()
                if k not in BOOKKEEPING and isinstance(f, dict) and f.get("dtype") not in CAMERA_DTYPES]

    def camera_keys(self, dtype: str = "video") -> list[str]:
        return [k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") == dtype]

    def splits(self) -> dict[str, list[int]]:
        """info.json ``splits`` as episode lists: LeRobot writes ``"start:stop"``; lists are accepted too."""
        out = {}
        for name, spec in ((self.info or {}).get("splits") or {}).items():
            if isinstance(spec, str) and ":" in spec:
                start, stop = spec.split(":", 1)
                out[name] = list(range(int(start or 0), int(stop)))
            elif isinstance(spec, list) and all(isinstance(i, int) for i in spec):
                out[name] = list(spec)
        return out

    def note(self, check: str, file: Path | str, message: str, severity: Severity = Severity.ERROR,
             **kwargs: Any) -> None:
        self.findings.append(Finding(check=check, severity=severity, message=message, file=self.rel(file),
                                     **kwargs))

    def rel(self, path: Path | str) -> str:
        path = Path(path)
        try:
            return path.relative_to(self.root).as_posix()
        except ValueError:
            return str(path)


def _read_json(ds: AuditDataset, name: str) -> Any:
    path = ds.root / name
    if not path.is_file():
        ds.note("structure.meta_missing", path, "file not found")
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        ds.note("structure.meta_unreadable", path, f"not valid JSON ({exc})")
        return None


def _read_parquet(ds: AuditDataset, path: Path, keep: Callable[[str], bool] | None = None) -> pa.Table | None:
    """The file's columns (those whose name ``keep`` accepts, if given), or None with a finding naming the file.

    pyarrow.parquet's ParquetFile wraps this reader; importing that module also loads pyarrow.fs (S3, SSL:
    ~15 ms per run, a tenth of an audit) for the local files an audit reads. Not pq.read_table either: that
    imports pyarrow.dataset and pandas (half a second per run). Arrow's thread pools take ~6 ms to start,
    more than a small file takes to decode on one thread.
    """
    try:
        reader = ParquetReader()
        reader.open(str(path))
        leaves = None if keep is None else [i for i, p in enumerate(reader.column_paths) if keep(p[0])]
        return reader.read_all(column_indices=leaves, use_threads=path.stat().st_size > PARQUET_THREADS_BYTES)
    except (pa.ArrowException, OSError) as exc:
        ds.note("structure.parquet_unreadable", path, f"unreadable Parquet ({exc})")
        return None


def _read_info(ds: AuditDataset) -> None:
    info = _read_json(ds, INFO)
    if info is None:
        return
    if not isinstance(info, dict):
        ds.note("structure.meta_unreadable", ds.root / INFO, "top level is not a JSON object")
        return
    for key in INFO_REQUIRED:
        if key not in info:
            ds.note("structure.info_field_missing", ds.root / INFO, "required key missing", feature=key)
    version = str(info.get("codebase_version", ""))
    if version and not version.startswith("v3"):
        ds.note("structure.codebase_version", ds.root / INFO, f"codebase_version {version!r}: this audit reads "
                "LeRobotDataset v3 only", feature="codebase_version")
    fps = info.get("fps")
    if not isinstance(fps, (int, float)) or fps <= 0:
        ds.note("structure.info_field_invalid", ds.root / INFO, f"fps {fps!r} is not a positive number",
                feature="fps")
    features = info.get("features")
    if not isinstance(features, dict):
        ds.note("structure.info_field_invalid", ds.root / INFO, "features is not an object", feature="features")
        info["features"] = {}
    elif any(isinstance(f, dict) and f.get("dtype") == "video" for f in features.values()) \
            and not info.get("video_path"):
        ds.note("structure.info_field_missing", ds.root / INFO, "video features declared but no video_path",
                feature="video_path")
    ds.info = info


def _read_tasks(ds: AuditDataset) -> None:
    path = ds.root / TASKS
    if not path.is_file():
        ds.note("structure.meta_missing", path, "file not found")
        return
    table = _read_parquet(ds, path)
    if table is None:
        return
    if "task_index" not in table.column_names:
        ds.note("structure.column_missing", path, "column missing", feature="task_index")
        return
    # pandas writes the task strings as the index; its column name is "task" or "__index_level_0__".
    text_col = next((c for c in ("task", "__index_level_0__") if c in table.column_names), None)
    texts = table.column(text_col).to_pylist() if text_col else [None] * table.num_rows
    ds.tasks = {int(i): t for i, t in zip(table.column("task_index").to_pylist(), texts)}


def _episode_meta_column(numeric: set[str]) -> Callable[[str], bool]:
    """Whether the checks use a meta/episodes column: bookkeeping and the moments of numeric features, not
    image stats or quantiles (most of the file's width)."""
    def used(name: str) -> bool:
        return not name.startswith("stats/") or (len(parts := name.split("/")) == 3 and parts[1] in numeric
                                                  and parts[2] in ("mean", "std", "min", "max"))
    return used


def _read_episode_meta(ds: AuditDataset) -> None:
    files = sorted(ds.root.glob(EPISODES_GLOB))
    if not files:
        ds.note("structure.meta_missing", ds.root / "meta/episodes", "no episode metadata "
                "(meta/episodes/chunk-*/file-*.parquet)")
        return
    used = _episode_meta_column(set(ds.numeric_features()))
    for file in files:
        table = _read_parquet(ds, file, keep=used)
        if table is None:
            continue
        if "episode_index" not in table.column_names:
            ds.note("structure.column_missing", file, "column missing", feature="episode_index")
            continue
        for row in table.to_pylist():
            ep = int(row["episode_index"])
            if ep in ds.episode_meta:
                ds.note("episodes.ledger", file, f"episode_index {ep} listed twice in meta/episodes", episode=ep,
                        feature="episode_index")
            ds.episode_meta[ep] = dict(row, _file=ds.rel(file))


def _numpy(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A primitive column as a numpy view of its buffer.

    pyarrow's own to_numpy imports pandas on first use (half a second per run, more than the checks take);
    columns with nulls or packed booleans still go through it.
    """
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if array.null_count == 0 and (pa.types.is_integer(array.type) or pa.types.is_floating(array.type)):
        dtype = np.dtype(array.type.to_pandas_dtype())
        return np.frombuffer(array.buffers()[1], dtype=dtype, count=len(array), offset=array.offset)
    return array.to_numpy(zero_copy_only=False)


def _list_values(array: pa.Array) -> pa.Array:
    """The values a (fixed-size) list array's rows hold, in row order.

    Sliced from the child array rather than ``flatten()``ed where no row is null: ``flatten`` imports
    pyarrow.compute (~30 ms per run, a fifth of an audit).
    """
    if array.null_count:
        return array.flatten()
    if pa.types.is_fixed_size_list(array.type):
        width = array.type.list_size
        return array.values.slice(array.offset * width, len(array) * width)
    offsets = _numpy(array.offsets)
    start = int(offsets[0]) if len(offsets) else 0
    return array.values.slice(start, (int(offsets[-1]) if len(offsets) else 0) - start)


def _vectors(column: pa.ChunkedArray) -> np.ndarray | None:
    """A numeric column as (rows, width) float64, or None when it is not numeric or its rows differ in width."""
    column = column.combine_chunks()
    if pa.types.is_fixed_size_list(column.type):
        values, width = _list_values(column), column.type.list_size
    elif pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
        # From the offsets, not pyarrow.compute.list_value_length (the import alone takes ~30 ms).
        lengths = np.diff(_numpy(column.offsets))
        if len(lengths) == 0 or not np.all(lengths == lengths[0]):
            return None
        values, width = _list_values(column), int(lengths[0])
    else:
        values, width = column, 1
    if not (pa.types.is_floating(values.type) or pa.types.is_integer(values.type)
            or pa.types.is_boolean(values.type)):
        return None
    array = _numpy(values).astype(np.float64)
    return array.reshape(len(column), width)


def _read_data(ds: AuditDataset) -> None:
    files = sorted((ds.root / "data").glob("*/*.parquet"))
    ds.data_files = [ds.rel(f) for f in files]
    for stray in sorted(p for p in (ds.root / "data").rglob("*") if p.is_file() and p.suffix != ".parquet"):
        ds.note("structure.stray_file", stray, "not a Parquet file: LeRobot's loader globs data/ and would try it",
                severity=Severity.WARNING)
    if not files:
        ds.note("structure.data_missing", ds.root / "data", "no data files (data/chunk-*/file-*.parquet)")
        return
    wanted = [k for k in ds.numeric_features()]
    for file in files:
        table = _read_parquet(ds, file)
        if table is None:
            continue
        rel = ds.rel(file)
        ds.data_schemas[rel] = table.schema
        if "episode_index" not in table.column_names:
            ds.note("structure.column_missing", file, "column missing", feature="episode_index")
            continue
        episode_col = _numpy(table.column("episode_index")).astype(np.int64)
        arrays = {k: _vectors(table.column(k)) for k in wanted if k in table.column_names}
        bookkeeping = {k: _numpy(table.column(k)) for k in BOOKKEEPING
                       if k in table.column_names and k != "episode_index"}
        # LeRobot's writer keeps each episode's rows together and in order: they are then views of the file's
        # arrays, not copies. Any other order is put right by a stable sort, whose index copies the rows.
        in_order = bool(np.all(episode_col[1:] >= episode_col[:-1]))
        order = None if in_order else np.argsort(episode_col, kind="stable")
        eps, starts = np.unique(episode_col if in_order else episode_col[order], return_index=True)
        bounds = list(starts) + [len(episode_col)]
        for ep, lo, hi in zip(eps.tolist(), bounds[:-1], bounds[1:]):
            rows = slice(lo, hi) if in_order else order[lo:hi]
            if ep in ds.episodes:
                ds.note("episodes.ledger", file, f"episode {ep} has rows in two data files "
                        f"({ds.episodes[ep].data_file} and {rel})", episode=ep, feature="episode_index")
                continue
            ds.episodes[ep] = Episode(
                index=ep, data_file=rel,
                frame_index=bookkeeping["frame_index"][rows] if "frame_index" in bookkeeping else None,
                global_index=bookkeeping["index"][rows] if "index" in bookkeeping else None,
                timestamp=bookkeeping["timestamp"][rows].astype(np.float64) if "timestamp" in bookkeeping
                else None,
                task_index=bookkeeping["task_index"][rows] if "task_index" in bookkeeping else None,
                features={k: v[rows] for k, v in arrays.items() if v is not None})


def _video_segments(ds: AuditDataset) -> None:
    template = (ds.info or {}).get("video_path")
    keys = ds.camera_keys("video")
    if not keys or not template:
        return
    for ep, meta in sorted(ds.episode_meta.items()):
        for key in keys:
            cols = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
            if any(meta.get(c) is None for c in cols):
                ds.note("structure.column_missing", meta["_file"], f"episode {ep}: no video location for {key}",
                        episode=ep, feature=cols[0].rsplit("/", 1)[0])
                continue
            try:
                rel = template.format(video_key=key, chunk_index=int(meta[cols[0]]), file_index=int(meta[cols[1]]))
            except (KeyError, ValueError, IndexError) as exc:
                ds.note("structure.info_field_invalid", ds.root / INFO, f"video_path template unusable ({exc})",
                        feature="video_path")
                return
            ds.segments.append(VideoSegment(key=key, episode=ep, file=rel, t_from=float(meta[cols[2]]),
                                            t_to=float(meta[cols[3]])))


def read_video_times(root: Path, rel: str, decode: bool = False) -> VideoFile:
    """Presentation time of every frame in one mp4, and why reading stopped early, if it did.

    By default only the sample table is read (``demogate.audit.mp4``; files it does not interpret are demuxed
    with PyAV): a truncated or cut file loses its samples, which is what the per-episode frame count needs.
    ``decode`` decodes every frame, which also catches corrupt payloads inside an intact container.
    """
    if not decode:
        try:
            table = read_sample_times(root / rel)
        except LookupError:
            return VideoFile(rel, np.empty(0), "no video stream", None, None)
        except OSError as exc:
            return VideoFile(rel, np.empty(0), f"reading stopped after 0 frames ({exc})", None, None)
        except Unsupported:
            pass
        else:
            return VideoFile(rel, table.times, None, table.fps, table.size)
    import av  # only for decoding, or a layout the sample-table reader leaves to the demuxer

    times: list[float] = []
    fps = size = None
    try:
        with av.open(str(root / rel)) as container:
            if not container.streams.video:
                return VideoFile(rel, np.empty(0), "no video stream", None, None)
            stream = container.streams.video[0]
            fps = float(stream.average_rate) if stream.average_rate else None
            size = (stream.codec_context.height, stream.codec_context.width)
            base = float(stream.time_base)
            if decode:
                stream.thread_type = "AUTO"
                for frame in container.decode(stream):  # a loop, so the frames before a failure are kept
                    if frame.pts is not None:
                        times.append(frame.pts * base)
            else:
                for packet in container.demux(stream):
                    if packet.pts is not None and packet.size:
                        times.append(packet.pts * base)
    except (av.FFmpegError, OSError, ValueError) as exc:
        return VideoFile(rel, np.asarray(times), f"reading stopped after {len(times)} frames ({exc})", fps, size)
    return VideoFile(rel, np.asarray(times), None, fps, size)


def _read_videos(ds: AuditDataset, decode: bool) -> None:
    for rel in sorted({s.file for s in ds.segments}):
        if not (ds.root / rel).is_file():
            ds.note("video.missing", ds.root / rel, "video file missing",
                    feature=next(s.key for s in ds.segments if s.file == rel),
                    evidence={"episodes": sorted(s.episode for s in ds.segments if s.file == rel)})
            continue
        ds.videos[rel] = read_video_times(ds.root, rel, decode)


def load(root: str | Path, read_videos: bool = True, decode_videos: bool = False) -> AuditDataset:
    """Everything readable under ``root``; what is not readable is in ``findings``."""
    ds = AuditDataset(root=Path(root))
    _read_info(ds)
    if ds.info is None:
        return ds
    ds.stats = _read_json(ds, STATS)
    _read_tasks(ds)
    _read_episode_meta(ds)
    _read_data(ds)
    _video_segments(ds)
    if read_videos:
        _read_videos(ds, decode_videos)
    return ds


def feature_width(feature: dict[str, Any]) -> int:
    shape = feature.get("shape") or [1]
    return math.prod(int(s) for s in shape)
