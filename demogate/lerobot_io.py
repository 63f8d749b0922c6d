"""Write and read LeRobotDataset v3 releases through LeRobot's own API (lerobot 0.6.1).

Facts this module is built around (checked against the installed lerobot source):

- ``LeRobotDataset.create`` refuses an existing root, and a dataset is only readable after
  ``finalize()`` (parquet footers are written there), so we build under a temporary sibling and rename.
- ``add_frame`` validates every frame against ``features`` with exact numpy dtype *and* shape tuple
  equality, and requires every declared feature in every frame: a camera missing for an episode cannot
  be skipped; the caller must supply frames and flag them in a ``demogate.mask_*`` extra.
- ``timestamp`` is always ``frame_index / fps``; the real event time travels as ``demogate.t_event``.
- Keys starting with ``observation`` / ``action`` are treated as policy inputs / outputs by
  ``dataset_to_policy_features``, so every extra is namespaced ``demogate.*``.
- ``__getitem__`` converts python floats with ``torch.tensor`` (float32), so a float64 column is read
  back as float32 through the torch path, and ``(1,)`` features come back as scalars. Full-precision
  values are in the parquet files: use :func:`read_columns`.
- ``save_episode`` encodes an episode's videos in the writing process. To spread that work over processes or
  machines, write consecutive runs of episodes as shards (``write_dataset(..., first_uuid_index=k)``) and
  join them with :func:`merge_datasets`, which goes through LeRobot's own ``aggregate_datasets``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demogate.timing import span

log = logging.getLogger(__name__)

EXTRA_PREFIX = "demogate."
T_EVENT_KEY = "demogate.t_event"
EPISODE_UUID_INDEX_KEY = "demogate.episode_uuid_index"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
# Lives inside the dataset so the uuid mapping travels with it; LeRobot only globs meta/episodes/*/*.parquet.
EPISODE_MAP_FILE = "meta/demogate_episodes.json"
EPISODE_MAP_SCHEMA = "demogate.episode_map/1"

_RESERVED_EXTRAS = {T_EVENT_KEY, EPISODE_UUID_INDEX_KEY}
# LeRobot's RGBEncoderConfig takes codec names ("h264"), not FFmpeg encoder names ("libx264").
_LEROBOT_CODEC_NAMES = {"libx264": "h264", "libx265": "hevc", "av1": "libsvtav1"}


@dataclass
class AlignedEpisodeFrames:
    """One aligned episode on its master timeline, ready to become LeRobot frames.

    ``images`` maps a camera name (without the ``observation.images.`` prefix) to uint8 ``(F, H, W, 3)``.
    ``extras`` keys start with ``demogate.``; each array has ``F`` rows.
    """

    episode_uuid: str
    t: np.ndarray
    state: np.ndarray
    action: np.ndarray
    images: dict[str, np.ndarray]
    extras: dict[str, np.ndarray]
    task: str

    @property
    def n_frames(self) -> int:
        return int(np.asarray(self.t).shape[0])


@dataclass
class DatasetSummary:
    root: Path
    repo_id: str
    fps: int
    n_episodes: int
    n_frames: int
    frames_per_episode: list[int]
    # Position i is LeRobot episode_index i; the same list is stored in EPISODE_MAP_FILE.
    episode_uuids: list[str] = field(default_factory=list)

    @property
    def episode_map(self) -> dict[int, str]:
        return dict(enumerate(self.episode_uuids))

    def to_json(self) -> dict[str, Any]:
        return {
            "root": str(self.root),
            "repo_id": self.repo_id,
            "fps": self.fps,
            "n_episodes": self.n_episodes,
            "n_frames": self.n_frames,
            "frames_per_episode": self.frames_per_episode,
            "episode_uuids": self.episode_uuids,
        }


# ----------------------------------------------------------------------------------------------------
# Features
# ----------------------------------------------------------------------------------------------------


def build_features(
    state_names: Sequence[str],
    action_names: Sequence[str],
    camera_shapes: dict[str, tuple[int, int, int]],
    extras_spec: dict[str, tuple[str, tuple[int, ...], list[str] | None]],
    *,
    t_event_dtype: str = "float64",
) -> dict[str, dict]:
    """LeRobot v3 ``features`` for ``LeRobotDataset.create``.

    ``extras_spec`` maps ``"demogate.<name>"`` to ``(numpy dtype string, shape, names or None)``.
    ``demogate.t_event`` and ``demogate.episode_uuid_index`` are added here.
    """
    features: dict[str, dict] = {
        STATE_KEY: {"dtype": "float32", "shape": (len(state_names),), "names": list(state_names)},
        ACTION_KEY: {"dtype": "float32", "shape": (len(action_names),), "names": list(action_names)},
    }
    for cam, shape in camera_shapes.items():
        shape = tuple(int(s) for s in shape)
        if len(shape) != 3 or shape[2] != 3:
            raise ValueError(f"camera {cam!r}: shape must be (H, W, 3), got {shape}")
        if "." in cam or "/" in cam:
            # The camera name becomes a key segment and a video directory name.
            raise ValueError(f"camera name {cam!r} must not contain '.' or '/'")
        # names [height, width, channels] is what dataset_to_policy_features needs to transpose to CHW.
        features[IMAGE_PREFIX + cam] = {
            "dtype": "video",
            "shape": shape,
            "names": ["height", "width", "channels"],
        }
    for key, spec in extras_spec.items():
        dtype, shape, names = spec
        _check_extra_key(key)
        if key in _RESERVED_EXTRAS:
            raise ValueError(f"extra {key!r} is reserved and added by build_features")
        np.dtype(dtype)  # fail early on a typo, not on the first add_frame
        shape = tuple(int(s) for s in shape)
        features[key] = {"dtype": str(np.dtype(dtype)), "shape": shape, "names": names}
    features[T_EVENT_KEY] = {"dtype": t_event_dtype, "shape": (1,), "names": None}
    features[EPISODE_UUID_INDEX_KEY] = {"dtype": "int64", "shape": (1,), "names": None}
    return features


def _check_extra_key(key: str) -> None:
    if not key.startswith(EXTRA_PREFIX) or len(key) <= len(EXTRA_PREFIX):
        raise ValueError(f"extra {key!r} must be namespaced as 'demogate.<name>'")


def _normalise_features(features: dict[str, dict]) -> dict[str, dict]:
    # add_frame compares shapes with ``!=`` against a tuple, so JSON-loaded lists would fail every frame.
    out = {}
    for key, ft in features.items():
        ft = dict(ft)
        ft["shape"] = tuple(int(s) for s in ft["shape"])
        out[key] = ft
    return out


# ----------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------


def _episode_frames(
    ep: AlignedEpisodeFrames, features: dict[str, dict], uuid_index: int
) -> Iterable[dict[str, Any]]:
    """Validate one episode as a whole, then yield LeRobot frame dicts."""
    n = ep.n_frames
    where = f"episode {ep.episode_uuid}"
    if n == 0:
        raise ValueError(f"{where}: no frames")
    t = np.asarray(ep.t, dtype=np.float64)
    if t.shape != (n,) or not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: t must be finite with shape ({n},), got {t.shape}")

    columns: dict[str, np.ndarray] = {}
    for key, arr in ((STATE_KEY, ep.state), (ACTION_KEY, ep.action)):
        columns[key] = _column(where, key, arr, features[key], n)

    cam_keys = [k for k, ft in features.items() if ft["dtype"] in ("video", "image")]
    given = {IMAGE_PREFIX + c for c in ep.images}
    if missing := sorted(set(cam_keys) - given):
        raise ValueError(
            f"{where}: no frames for {missing}; LeRobot needs every camera in every frame, so the "
            "caller must supply placeholder frames and flag them in a demogate.mask_* extra"
        )
    if unknown := sorted(given - set(cam_keys)):
        raise ValueError(f"{where}: cameras {unknown} are not in the dataset features")
    for key in cam_keys:
        img = np.asarray(ep.images[key[len(IMAGE_PREFIX) :]])
        shape = tuple(features[key]["shape"])
        if img.dtype != np.uint8 or img.shape != (n, *shape):
            raise ValueError(f"{where}: {key} must be uint8 {(n, *shape)}, got {img.dtype} {img.shape}")
        columns[key] = img

    declared = {k for k in features if k.startswith(EXTRA_PREFIX)} - _RESERVED_EXTRAS
    for key in ep.extras:
        _check_extra_key(key)
    if missing := sorted(declared - set(ep.extras)):
        raise ValueError(f"{where}: extras {missing} are declared in features but missing")
    if unknown := sorted(set(ep.extras) - declared):
        raise ValueError(f"{where}: extras {unknown} are not declared in features")
    for key in declared:
        columns[key] = _column(where, key, ep.extras[key], features[key], n)

    t_col = t.astype(np.dtype(features[T_EVENT_KEY]["dtype"])).reshape(n, 1)
    uuid_col = np.full((n, 1), uuid_index, dtype=np.int64)
    for i in range(n):
        frame = {key: col[i] for key, col in columns.items()}
        frame[T_EVENT_KEY] = t_col[i]
        frame[EPISODE_UUID_INDEX_KEY] = uuid_col[i]
        frame["task"] = ep.task
        yield frame


def _column(where: str, key: str, arr: np.ndarray, ft: dict, n: int) -> np.ndarray:
    arr = np.asarray(arr)
    shape = tuple(ft["shape"])
    dtype = np.dtype(ft["dtype"])
    if arr.shape == (n,) and shape == (1,):
        arr = arr.reshape(n, 1)
    if arr.shape != (n, *shape):
        raise ValueError(f"{where}: {key} must have shape {(n, *shape)}, got {arr.shape}")
    if arr.dtype != dtype:
        # Silent casts hide bugs: float -> bool or float64 -> int would corrupt masks and indices.
        if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
            raise ValueError(f"{where}: {key} has dtype {arr.dtype}, expected {dtype}")
        arr = arr.astype(dtype)
    if dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: {key} contains NaN or inf (mask the frame instead)")
    return np.ascontiguousarray(arr)


def write_dataset(
    root: str | Path,
    repo_id: str,
    fps: int,
    features: dict[str, dict],
    episodes: Iterable[AlignedEpisodeFrames],
    robot_type: str,
    progress: Callable[[int, str, int], None] | None = None,
    *,
    video_codec: str | None = None,
    crf: int | None = None,
    overwrite: bool = False,
    parallel_encoding: bool = False,
    first_uuid_index: int = 0,
) -> DatasetSummary:
    """Write ``episodes`` as a LeRobotDataset v3 at ``root`` and return what was written.

    The dataset is built in a temporary sibling of ``root`` and renamed into place only after
    ``finalize()``; on any exception the partial build is removed and ``root`` is left untouched.
    ``progress(episode_index, episode_uuid, n_frames)`` is called after each saved episode.
    ``video_codec`` (``"libx264"``/``"h264"``, ``"hevc"``, ``"libsvtav1"``...) and ``crf`` override
    LeRobot's default encoder (libsvtav1, crf 30, GOP 2).
    ``first_uuid_index``: the ``demogate.episode_uuid_index`` of the first episode, for a shard that holds
    episodes ``first_uuid_index...`` of a release :func:`merge_datasets` will join.
    """
    from lerobot.configs import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if int(fps) != fps or fps <= 0:
        raise ValueError(f"fps must be a positive integer for LeRobot, got {fps}")
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root}: dataset root already exists (pass overwrite=True to replace it)")
    features = _normalise_features(features)
    for key in (STATE_KEY, ACTION_KEY, T_EVENT_KEY, EPISODE_UUID_INDEX_KEY):
        if key not in features:
            raise ValueError(f"features lack {key!r}; build them with build_features()")
    for key in features:
        if key not in (STATE_KEY, ACTION_KEY) and not key.startswith((IMAGE_PREFIX, EXTRA_PREFIX)):
            raise ValueError(f"feature {key!r} is outside the demogate layout (extras must be 'demogate.*')")

    rgb_encoder = None
    if video_codec is not None or crf is not None:
        kwargs: dict[str, Any] = {}
        if video_codec is not None:
            kwargs["vcodec"] = _LEROBOT_CODEC_NAMES.get(video_codec, video_codec)
        if crf is not None:
            kwargs["crf"] = crf
        rgb_encoder = RGBEncoderConfig(**kwargs)

    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    # Must not exist yet: LeRobotDatasetMetadata.create mkdirs it with exist_ok=False.
    build_root = staging / "dataset"
    uuids: list[str] = []
    lengths: list[int] = []
    try:
        ds = LeRobotDataset.create(
            repo_id=repo_id,
            fps=int(fps),
            features=features,
            root=build_root,
            robot_type=robot_type,
            use_videos=True,
            video_backend="pyav",
            rgb_encoder=rgb_encoder,
        )
        try:
            seen: set[str] = set()
            for ep in episodes:
                if ep.episode_uuid in seen:
                    raise ValueError(f"episode {ep.episode_uuid} given twice")
                seen.add(ep.episode_uuid)
                index = len(uuids)
                for frame in _episode_frames(ep, features, first_uuid_index + index):
                    ds.add_frame(frame)
                # LeRobot's parallel path forks a process pool per episode from a process that already
                # runs torch/encoder threads (fork-after-threads can deadlock); off unless asked for.
                with span("video_encode"):  # LeRobot encodes the episode's videos here (and writes its parquet)
                    ds.save_episode(parallel_encoding=parallel_encoding)
                uuids.append(ep.episode_uuid)
                lengths.append(ep.n_frames)
                if progress is not None:
                    progress(index, ep.episode_uuid, ep.n_frames)
        finally:
            # Always finalize: it closes the parquet writers even when we are about to discard the build.
            ds.finalize()
        if not uuids:
            raise ValueError("no episodes to write")
        _write_episode_map(build_root, uuids, first_uuid_index)
        images_dir = build_root / "images"
        if images_dir.is_dir() and not any(p.is_file() for p in images_dir.rglob("*")):
            shutil.rmtree(images_dir)  # LeRobot's PNG staging area, empty once videos are encoded
        _replace_root(build_root, root, staging)
    finally:
        shutil.rmtree(staging, ignore_errors=True)

    return DatasetSummary(
        root=root,
        repo_id=repo_id,
        fps=int(fps),
        n_episodes=len(uuids),
        n_frames=int(sum(lengths)),
        frames_per_episode=lengths,
        episode_uuids=uuids,
    )


def _replace_root(build_root: Path, root: Path, staging: Path) -> None:
    old = staging / "replaced"
    if root.exists():
        os.replace(root, old)
    try:
        os.replace(build_root, root)
    except BaseException:
        if old.exists() and not root.exists():
            os.replace(old, root)  # put the previous release back rather than lose both
        raise


def merge_datasets(root: str | Path, parts: Sequence[str | Path], repo_id: str, *,
                   overwrite: bool = False) -> DatasetSummary:
    """Join ``parts`` (shards from :func:`write_dataset`, in order) into one LeRobotDataset v3 at ``root``.

    LeRobot's ``aggregate_datasets`` copies the rows and appends the videos (remuxed, never re-encoded);
    episode ``k`` of the result is the ``k``-th episode of the parts taken in order. Each part must start
    at the ``demogate.episode_uuid_index`` where the previous one ended. Two things are set back to what
    ``write_dataset`` writes, so the rows are the same however the episodes were sharded (the videos'
    frames too; their mp4 and the episode index files record how they were pieced together) and the
    same parts always give the same bytes:

    - the data files keep the parts' Arrow schema (fixed-size lists, LeRobot's feature metadata), where
      aggregation, going through pandas, would leave variable-length lists;
    - ``meta/stats.json`` lists features in the dataset's order (aggregation iterates a set of names).

    Built in a temporary sibling and renamed into place like :func:`write_dataset`.
    """
    import pyarrow.parquet as pq
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.io_utils import load_stats, write_stats, write_table_one_row_group_per_episode

    root = Path(root)
    parts = [Path(p) for p in parts]
    if not parts:
        raise ValueError(f"{root}: no datasets to merge")
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root}: dataset root already exists (pass overwrite=True to replace it)")
    uuids: list[str] = []
    for part in parts:
        first, part_uuids = _episode_map_payload(part)
        if first != len(uuids):
            raise ValueError(f"{part / EPISODE_MAP_FILE}: first_uuid_index: {first}, but the parts before it "
                             f"hold {len(uuids)} episodes")
        uuids += part_uuids
    if len(set(uuids)) != len(uuids):
        raise ValueError(f"{root}: an episode is in more than one of the parts {[str(p) for p in parts]}")
    data_schema = pq.read_schema(sorted((parts[0] / "data").rglob("*.parquet"))[0])

    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    build_root = staging / "dataset"
    try:
        aggregate_datasets([repo_id] * len(parts), repo_id, roots=parts, aggr_root=build_root)
        for path in sorted((build_root / "data").rglob("*.parquet")):
            write_table_one_row_group_per_episode(pq.read_table(path).cast(data_schema), path)
        info = json.loads((build_root / "meta/info.json").read_text())
        stats = load_stats(build_root)
        write_stats({key: stats[key] for key in info["features"] if key in stats}, build_root)
        _write_episode_map(build_root, uuids)
        _replace_root(build_root, root, staging)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    lengths = _episode_lengths(root)
    return DatasetSummary(root=root, repo_id=repo_id, fps=int(info["fps"]), n_episodes=len(uuids),
                          n_frames=int(sum(lengths)), frames_per_episode=lengths, episode_uuids=uuids)


def _episode_lengths(root: Path) -> list[int]:
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    rows = [pq.read_table(f, columns=["episode_index", "length"]).to_pydict() for f in files]
    by_index = {i: n for r in rows for i, n in zip(r["episode_index"], r["length"])}
    return [int(by_index[i]) for i in range(len(by_index))]


def _write_episode_map(root: Path, uuids: list[str], first_uuid_index: int = 0) -> None:
    path = root / EPISODE_MAP_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "schema_version": EPISODE_MAP_SCHEMA,
        "key": EPISODE_UUID_INDEX_KEY,
        # demogate.episode_uuid_index value first_uuid_index + i names episode_uuids[i]. In a whole release
        # (first 0) it also equals the episode_index at write time, but survives LeRobot tools that renumber
        # episode_index (delete/split/merge); a shard of a release starts where the one before it ended.
        "first_uuid_index": first_uuid_index,
        "episode_uuids": uuids,
    }
    path.write_text(json.dumps(payload, indent=2) + "\n")


def _episode_map_payload(root: str | Path) -> tuple[int, list[str]]:
    path = Path(root) / EPISODE_MAP_FILE
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ValueError(f"{path}: no demogate episode map (not written by demogate.write_dataset?)") from exc
    if payload.get("schema_version") != EPISODE_MAP_SCHEMA:
        raise ValueError(f"{path}: unknown schema {payload.get('schema_version')!r}")
    first = payload.get("first_uuid_index", 0)
    if not isinstance(first, int) or first < 0:
        raise ValueError(f"{path}: first_uuid_index: {first!r} is not a non-negative integer")
    return first, list(payload["episode_uuids"])


def read_episode_map(root: str | Path) -> dict[int, str]:
    """``demogate.episode_uuid_index`` value -> episode uuid, as stored by :func:`write_dataset`."""
    first, uuids = _episode_map_payload(root)
    return dict(enumerate(uuids, start=first))


# ----------------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------------


def load_dataset(
    root: str | Path,
    repo_id: str,
    delta_timestamps: dict[str, list[float]] | None = None,
    episodes: list[int] | None = None,
    **kwargs: Any,
):
    """Open a local LeRobotDataset read-only (pyav decoding; never touches the Hub)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        # Without this check LeRobot would mkdir ``root`` and try to download ``repo_id`` from the Hub.
        raise ValueError(f"{root}: not a LeRobot dataset (meta/info.json missing)")
    return LeRobotDataset(
        repo_id,
        root=root,
        episodes=list(episodes) if episodes is not None else None,
        delta_timestamps=delta_timestamps,
        video_backend="pyav",
        **kwargs,
    )


def read_columns(dataset, keys: Sequence[str], episode_index: int | None = None) -> dict[str, np.ndarray]:
    """Non-video columns as numpy arrays in their stored dtype (float64 stays float64).

    ``dataset`` is a :class:`LeRobotDataset`; rows follow the dataset order, optionally restricted to
    one ``episode_index``. ``(1,)`` features come back as ``(F, 1)``.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    table = dataset.hf_dataset.with_format("arrow")[:]
    if episode_index is not None:
        table = table.filter(pc.equal(table.column("episode_index"), episode_index))
    out: dict[str, np.ndarray] = {}
    for key in keys:
        col = table.column(key).combine_chunks()
        shape = tuple(dataset.features[key]["shape"]) if key in dataset.features else (1,)
        while pa.types.is_fixed_size_list(col.type):
            col = col.flatten()
        out[key] = col.to_numpy(zero_copy_only=False).reshape(len(table), *shape)
    return out


def subset_stats(root: str | Path, episode_indices: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
    """Normalisation stats over ``episode_indices`` only, from the per-episode stats LeRobot stores.

    ``meta/stats.json`` covers every episode, so a held-out split would leak into normalisation.
    Mean/std/min/max/count are exact; quantiles are count-weighted means of per-episode quantiles
    (the same approximation LeRobot's own ``aggregate_stats`` makes).
    """
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats

    root = Path(root)
    wanted = {int(i) for i in episode_indices}
    if not wanted:
        raise ValueError("subset_stats needs at least one episode")
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise ValueError(f"{root}: no meta/episodes parquet files")
    per_episode: list[dict[str, dict[str, np.ndarray]]] = []
    found: set[int] = set()
    for path in files:
        table = pq.read_table(path)
        stat_cols = [c for c in table.column_names if c.startswith("stats/")]
        ep_idx = table.column("episode_index").to_pylist()
        for row, ep in enumerate(ep_idx):
            if ep not in wanted:
                continue
            found.add(ep)
            stats: dict[str, dict[str, np.ndarray]] = {}
            for col in stat_cols:
                _, rest = col.split("/", 1)
                key, stat = rest.rsplit("/", 1)
                value = table.column(col)[row].as_py()
                stats.setdefault(key, {})[stat] = np.atleast_1d(np.asarray(value, dtype=np.float64))
            per_episode.append(stats)
    if missing := sorted(wanted - found):
        raise ValueError(f"{root}: episodes {missing} not in the dataset")
    return aggregate_stats(per_episode)


def iter_episode_video_frames(
    root: str | Path, video_key: str, episode_indices: Iterable[int]
) -> Iterable[tuple[int, int, np.ndarray]]:
    """``(episode_index, frame_index, uint8 (H, W, 3))`` of ``video_key`` for the given episodes, decoded
    from the dataset's mp4 files in file order, one frame in memory at a time.

    LeRobot v3 concatenates episodes into shared video files; an episode's frames are those whose
    presentation time lies in its ``[from_timestamp, to_timestamp)`` (half a frame of tolerance), and a
    frame's index is its offset from ``from_timestamp`` in frame periods.
    """
    import av
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    fps = float(info["fps"])
    wanted = {int(i) for i in episode_indices}
    prefix = f"videos/{video_key}/"
    spans: dict[tuple[int, int], list[tuple[float, float, int]]] = {}
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        table = pq.read_table(path).to_pydict()
        for row, ep in enumerate(table["episode_index"]):
            if ep in wanted:
                file = (int(table[prefix + "chunk_index"][row]), int(table[prefix + "file_index"][row]))
                spans.setdefault(file, []).append((float(table[prefix + "from_timestamp"][row]),
                                                   float(table[prefix + "to_timestamp"][row]), int(ep)))
    if missing := wanted - {ep for s in spans.values() for _, _, ep in s}:
        raise ValueError(f"{root}: episodes {sorted(missing)} have no {video_key} video in meta/episodes")
    half = 0.5 / fps
    for (chunk, file_index), file_spans in sorted(spans.items()):
        path = root / info["video_path"].format(video_key=video_key, chunk_index=chunk, file_index=file_index)
        file_spans.sort()
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base)
                for start, end, ep in file_spans:
                    if start - half <= t < end - half:
                        yield ep, int(round((t - start) * fps)), frame.to_ndarray(format="rgb24")
                        break
