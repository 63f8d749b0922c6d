"""Exact normalisation statistics over the train episodes of each split, and the physical-range audit.

LeRobot's ``meta/stats.json`` is fitted over every episode, so held-out episodes leak into the
normalisation a policy trains with, and its quantiles are means of per-episode histogram quantiles.
Here every statistic is computed over the train rows of one split manifest, read back from the
dataset's own parquet and video files:

- numeric features: mean, std, min, max and ``numpy.quantile`` (linear) over all train rows;
- image features: per channel over every decoded pixel of every train frame, scaled by 1/255 and shaped
  ``(3, 1, 1)`` as LeRobot's ``compute_episode_stats`` does. Pixels are uint8, so a 256-bin histogram
  per channel is a sufficient statistic: the quantiles read from it equal ``numpy.quantile`` over the
  pixels exactly, and episodes add without approximation, each decoded once for all splits.

Beside the statistics, the range audit puts each dimension's physical train range next to the largest
normalised ``|z|`` among held-out rows: a held-out episode recorded in other units stands out by orders
of magnitude.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from demogate.errors import InputError
from demogate.io import write_model
from demogate.lerobot_io import EPISODE_UUID_INDEX_KEY, EXTRA_PREFIX, IMAGE_PREFIX, iter_episode_video_frames
from schemas.aligned import MASK_KINDS
from schemas.release import TRAIN_STATS_DIR
from schemas.release_stats import RangeAuditEntry, SplitStats
from schemas.split import SplitManifest

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STATS_DIR = Path(TRAIN_STATS_DIR)  # where the release manifest expects them
META_STATS = Path("meta/stats.json")
# The normaliser divides by (std + eps); the audit's |z| uses the same eps so it is the value a policy sees.
NORM_EPS = 1e-8
# Bookkeeping columns LeRobot adds to every dataset: they get statistics (stats.json has them) but no audit.
_INDEX_FEATURES = {"timestamp", "frame_index", "episode_index", "index", "task_index", EPISODE_UUID_INDEX_KEY}


def quantile_key(q: float) -> str:
    return f"q{int(round(q * 100)):02d}"


def stats_path(split: str) -> Path:
    return STATS_DIR / f"{split}.json"


# ----------------------------------------------------------------------------------------------------
# Reading the dataset
# ----------------------------------------------------------------------------------------------------


def _info_features(root: Path) -> dict[str, dict]:
    return json.loads((root / "meta" / "info.json").read_text())["features"]


def numeric_keys(features: Mapping[str, dict]) -> list[str]:
    return [k for k, ft in features.items() if ft["dtype"] not in ("video", "image", "string", "language")]


def image_keys(features: Mapping[str, dict]) -> list[str]:
    return [k for k, ft in features.items() if ft["dtype"] in ("video", "image")]


def read_numeric_rows(root: Path, keys: Sequence[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(episode_index per row, feature -> float64 ``(rows, dim)``) from every ``data/*/*.parquet``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise InputError(root / "data", "no parquet data files")
    episode, columns = [], {k: [] for k in keys}
    for path in files:
        table = pq.read_table(path, columns=["episode_index", *[k for k in keys if k != "episode_index"]])
        episode.append(table.column("episode_index").to_numpy())
        for key in keys:
            col = table.column(key).combine_chunks()
            while pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
                col = col.flatten()
            values = col.to_numpy(zero_copy_only=False).astype(np.float64)
            columns[key].append(values.reshape(table.num_rows, -1))
    return np.concatenate(episode), {k: np.concatenate(v) for k, v in columns.items()}


def episode_pixel_histograms(root: Path, key: str,
                             episode_indices: Sequence[int]) -> dict[int, tuple[np.ndarray, int]]:
    """episode_index -> (``(3, 256)`` int64 pixel counts per channel, frames decoded)."""
    hist = {int(e): np.zeros((3, 256), np.int64) for e in episode_indices}
    frames = dict.fromkeys(hist, 0)
    for ep, _, image in iter_episode_video_frames(root, key, episode_indices):
        flat = image.reshape(-1, 3)
        for c in range(3):
            hist[ep][c] += np.bincount(flat[:, c], minlength=256)
        frames[ep] += 1
    return {ep: (hist[ep], frames[ep]) for ep in hist}


def camera_placeholder_episodes(keys: Sequence[str], episode_of_row: np.ndarray,
                                rows: Mapping[str, np.ndarray]) -> dict[str, set[int]]:
    """Image key -> episodes whose every row of that camera is marked missing: the episode has no recording of
    it and its rows are convert's placeholder frames, which must not enter the camera's statistics."""
    out: dict[str, set[int]] = {}
    for key in keys:
        mask = rows.get(f"{EXTRA_PREFIX}mask_camera_{key.removeprefix(IMAGE_PREFIX)}")
        if mask is None:
            continue
        missing = mask.reshape(len(mask), -1)[:, MASK_KINDS.index("missing")].astype(bool)
        out[key] = {int(ep) for ep in np.unique(episode_of_row) if missing[episode_of_row == ep].all()}
    return out


# ----------------------------------------------------------------------------------------------------
# Statistics
# ----------------------------------------------------------------------------------------------------


def exact_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's stat set over the rows of ``values`` ``(rows, dim)``, quantiles by ``numpy.quantile``."""
    if len(values) == 0:
        raise ValueError("statistics need at least one row")
    out = {"mean": values.mean(axis=0), "std": values.std(axis=0), "min": values.min(axis=0),
           "max": values.max(axis=0), "count": np.array([len(values)])}
    for q, v in zip(QUANTILES, np.quantile(values, QUANTILES, axis=0)):
        out[quantile_key(q)] = v
    return out


def histogram_quantile(hist: np.ndarray, q: float) -> float:
    """``numpy.quantile(x, q)`` (linear method) of the integer values whose counts are ``hist``."""
    n = int(hist.sum())
    position = (n - 1) * q
    below = int(np.floor(position))
    cumulative = np.cumsum(hist)
    # The i-th smallest value (0-based) is the first bin whose cumulative count exceeds i.
    lo = int(np.searchsorted(cumulative, below, side="right"))
    hi = int(np.searchsorted(cumulative, min(below + 1, n - 1), side="right"))
    return lo + (position - below) * (hi - lo)


def histogram_stats(hist: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Per-channel image stats from ``(3, 256)`` counts, in LeRobot's layout: ``(3, 1, 1)`` in [0, 1]."""
    levels = np.arange(256, dtype=np.float64)
    n = hist.sum(axis=1).astype(np.float64)
    mean = (hist * levels).sum(axis=1) / n
    std = np.sqrt(np.maximum((hist * levels**2).sum(axis=1) / n - mean**2, 0.0))
    present = hist > 0
    out = {"mean": mean, "std": std,
           "min": np.array([np.argmax(p) for p in present], np.float64),
           "max": np.array([255 - np.argmax(p[::-1]) for p in present], np.float64)}
    for q in QUANTILES:
        out[quantile_key(q)] = np.array([histogram_quantile(h, q) for h in hist])
    shaped = {k: (v / 255.0).reshape(3, 1, 1) for k, v in out.items()}
    shaped["count"] = np.array([frames])
    return shaped


def _to_json(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    return {key: {s: np.asarray(v).tolist() for s, v in ft.items()} for key, ft in stats.items()}


def stats_arrays(split_stats: SplitStats) -> dict[str, dict[str, np.ndarray]]:
    """The statistics of a split file as numpy arrays (what LeRobot's normaliser takes)."""
    return {key: {s: np.asarray(v) for s, v in ft.items()} for key, ft in split_stats.stats.items()}


def _feature_stats(values: np.ndarray, shape: Sequence[int]) -> dict[str, np.ndarray]:
    stats = exact_stats(values)
    # LeRobot keeps a feature's declared shape (e.g. (1,) scalars, (d,) vectors) in every stat but count.
    return {k: (v if k == "count" else v.reshape(tuple(shape))) for k, v in stats.items()}


def range_audit(features: Mapping[str, dict], stats: Mapping[str, Mapping[str, np.ndarray]],
                rows: Mapping[str, np.ndarray], train: np.ndarray, heldout: np.ndarray,
                episode_of_row: np.ndarray, uuid_of_index: Mapping[int, str]) -> list[RangeAuditEntry]:
    entries = []
    for key, values in rows.items():
        if key in _INDEX_FEATURES:
            continue
        names = features[key].get("names")
        names = names if isinstance(names, list) and len(names) == values.shape[1] else None
        st = stats[key]
        mean, std = st["mean"].reshape(-1), st["std"].reshape(-1)
        held = values[heldout]
        for d in range(values.shape[1]):
            entry = dict(feature=key, dim=d, name=names[d] if names else None,
                         train_min=float(values[train, d].min()), train_max=float(values[train, d].max()),
                         train_mean=float(mean[d]), train_std=float(std[d]), heldout_min=None, heldout_max=None,
                         heldout_max_abs_z=None, heldout_episode_uuid=None)
            if len(held):
                z = np.abs(held[:, d] - mean[d]) / (std[d] + NORM_EPS)
                worst = int(np.argmax(z))
                entry.update(heldout_min=float(held[:, d].min()), heldout_max=float(held[:, d].max()),
                             heldout_max_abs_z=float(z[worst]),
                             heldout_episode_uuid=uuid_of_index[int(episode_of_row[heldout][worst])])
            entries.append(RangeAuditEntry(**entry))
    return entries


def compute_split_stats(root: str | Path, splits: Mapping[str, SplitManifest], episode_uuids: Sequence[str],
                        *, rewrite_episode_stats: bool = False) -> dict[str, SplitStats]:
    """Train-only statistics and range audit of every split; ``episode_uuids[i]`` is episode_index ``i``.

    Rows are read once and videos decoded once for all splits. ``rewrite_episode_stats`` also makes
    the per-episode statistics in ``meta/episodes`` exact (see :func:`_rewrite_episode_stats`).
    """
    root = Path(root)
    features = _info_features(root)
    index_of = {u: i for i, u in enumerate(episode_uuids)}
    for name, split in splits.items():
        if missing := [u for u in split.train + split.test if u not in index_of]:
            raise InputError(root / "meta/demogate_episodes.json", f"split {name}: episodes {missing[:3]} "
                             "are not in the dataset", field="episode_uuids")
        if not split.train:
            raise InputError(f"split {name}", "no train episodes to fit statistics on", field="train")
    episode_of_row, rows = read_numeric_rows(root, numeric_keys(features))
    histograms = {key: episode_pixel_histograms(root, key, range(len(episode_uuids))) for key in image_keys(features)}
    placeholder_episodes = camera_placeholder_episodes(image_keys(features), episode_of_row, rows)
    out = {}
    for name, split in splits.items():
        train_idx = [index_of[u] for u in split.train]
        train = np.isin(episode_of_row, train_idx)
        heldout = np.isin(episode_of_row, [index_of[u] for u in split.test])
        stats = {key: _feature_stats(values[train], features[key]["shape"]) for key, values in rows.items()}
        for key, per_episode in histograms.items():
            recorded = [i for i in train_idx if i not in placeholder_episodes.get(key, set())]
            if not recorded:
                raise InputError(f"split {name}", f"no train episode recorded {key}: no statistics to fit",
                                 field="train")
            hist = sum(per_episode[i][0] for i in recorded)
            stats[key] = histogram_stats(hist, sum(per_episode[i][1] for i in recorded))
        out[name] = SplitStats(
            split=name, query_hash=split.query_hash, train_episode_uuids=list(split.train),
            train_episode_indices=train_idx, heldout_episode_uuids=list(split.test), quantiles=list(QUANTILES),
            replaces_meta_stats=False,
            image_frames="every frame of every train episode that recorded the camera, decoded from the dataset's "
                         "own videos (placeholder rows of a camera an episode lacks are left out)",
            stats=_to_json(stats),
            range_audit=range_audit(features, stats, rows, train, heldout, episode_of_row,
                                    dict(enumerate(episode_uuids))))
    if rewrite_episode_stats:
        _rewrite_episode_stats(root, features, episode_of_row, rows, histograms)
    return out


def _rewrite_episode_stats(root: Path, features: Mapping[str, dict], episode_of_row: np.ndarray,
                           rows: Mapping[str, np.ndarray], histograms: Mapping[str, dict]) -> None:
    """Replace the per-episode ``stats/<feature>/<stat>`` columns of ``meta/episodes`` with exact values.

    LeRobot fits them in float32 through mean-of-squares and histogram quantiles: a constant float32
    column gets a std of ~1e-5 instead of 0, which checkers rightly report as stats that disagree with
    the data, and tools that merge datasets aggregate these numbers.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        table = pq.read_table(path)
        episodes = table.column("episode_index").to_pylist()
        per_episode = []
        for ep in episodes:
            stats = {key: _feature_stats(values[episode_of_row == ep], features[key]["shape"])
                     for key, values in rows.items()}
            for key, per in histograms.items():
                stats[key] = histogram_stats(*per[ep])
            per_episode.append(stats)
        for name in table.column_names:
            if not name.startswith("stats/"):
                continue
            key, stat = name[len("stats/"):].rsplit("/", 1)
            if key not in per_episode[0] or stat not in per_episode[0][key]:
                continue  # a statistic LeRobot stores that we do not fit: left as written
            field = table.schema.field(name)
            values = pa.array([np.asarray(s[key][stat]).tolist() for s in per_episode], type=field.type)
            table = table.set_column(table.column_names.index(name), field, values)
        pq.write_table(table, path)


def write_release_stats(root: str | Path, splits: Mapping[str, SplitManifest], episode_uuids: Sequence[str],
                        primary: str) -> dict[str, SplitStats]:
    """Write ``meta/demogate_stats/<split>.json`` for every split and make ``meta/stats.json`` the
    ``primary`` split's train-only statistics, so stock LeRobot loaders normalise without leakage; the
    per-episode statistics in ``meta/episodes`` become exact too."""
    from lerobot.datasets.io_utils import write_stats

    root = Path(root)
    if primary not in splits:
        raise InputError("params.yaml", f"stats split {primary!r} is not among the split manifests "
                         f"{sorted(splits)}", field="convert.stats_split")
    result = compute_split_stats(root, splits, episode_uuids, rewrite_episode_stats=True)
    result[primary] = result[primary].model_copy(update={"replaces_meta_stats": True})
    for name, split_stats in result.items():
        write_model(root / stats_path(name), split_stats)
    write_stats(stats_arrays(result[primary]), root)
    # info.json's "splits" is LeRobot's declaration of which episodes are train (its writer puts every
    # episode there); auditors compare stats.json with it, so it names the episodes the stats came from.
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    index_of = {u: i for i, u in enumerate(episode_uuids)}
    info["splits"] = {"train": sorted(result[primary].train_episode_indices),
                      "test": sorted(index_of[u] for u in result[primary].heldout_episode_uuids)}
    info_path.write_text(json.dumps(info, indent=4) + "\n")
    return result


def read_split_stats(root: str | Path, name: str, split: SplitManifest,
                     episode_index_of: Mapping[str, int]) -> SplitStats:
    """The split's stats file, refused (``InputError`` naming file and field) unless it was fitted on
    exactly this manifest's train episodes at their release indices and under the same query hash."""
    from demogate.io import read_model

    path = Path(root) / stats_path(name)
    if not path.is_file():
        raise InputError(path, f"no train-only statistics for split {name!r}", field="stats")
    stats = read_model(path, SplitStats)
    if stats.split != name:
        raise InputError(path, f"statistics belong to split {stats.split!r}, not {name!r}", field="split")
    if stats.query_hash != split.query_hash:
        raise InputError(path, "statistics were fitted under another split query", field="query_hash")
    if stats.train_episode_uuids != list(split.train):
        raise InputError(path, "statistics were fitted on other episodes than the split's train list",
                         field="train_episode_uuids")
    if stats.train_episode_indices != [episode_index_of[u] for u in split.train]:
        raise InputError(path, "train episode indices differ from the release's episode map",
                         field="train_episode_indices")
    return stats
