"""Moving episodes to a correcting calibration epoch in a /2 manifest and its LeRobot dataset.

A frame names its epochs through ``demogate.calibration_epoch``, a row of the epoch table
(``meta/demogate_calibration_epochs.json``, mirrored in ``calibration.epoch_table``). Where every episode of a
row moves, the row itself is relinked and no frame changes. Where only some do, they get a new row: their
per-frame values change, so the data files holding them are rewritten (same schema, same row order) with
LeRobot's per-episode stats of that column and the dataset's ``meta/stats.json`` recomputed by LeRobot's own
functions; every other file stays the parent's.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demogate import release_manifest as rm
from demogate.errors import InputError
from demogate.io import read_model, sha256_file, write_model
from demogate.lerobot_io import load_dataset, read_columns
from demogate.release_stats import exact_stats
from schemas.calibration import CalibrationEpoch, CalibrationRegistry
from schemas.gates import CheckResult
from schemas.release import CALIBRATION_EPOCH_KEY, CALIBRATION_EPOCH_TABLE_FILE, TRAIN_STATS_DIR, ReleaseManifest
from schemas.release_stats import SplitStats

EPISODES_META = "meta/episodes"
STATS_FILE = "meta/stats.json"
STATS_PREFIX = f"stats/{CALIBRATION_EPOCH_KEY}/"


@dataclass
class Relink:
    manifest: ReleaseManifest
    moved: dict[str, int] = field(default_factory=dict)  # episode -> new table row (its frames change)

    def moved_indices(self) -> dict[int, int]:
        rows = {e.episode_uuid: e.lerobot_index for e in self.manifest.episodes}
        return {rows[u]: row for u, row in self.moved.items()}


def relinked_manifest(parent: ReleaseManifest, version: str, affected: list[str], epoch: CalibrationEpoch,
                      replaces: str, registry: CalibrationRegistry) -> Relink:
    """The parent's manifest as the derived version: its own version, the parent named, the affected episodes
    linked to ``epoch`` (episode links, epoch table, rows, epoch list, the epoch feature's range); every other
    field is the parent's. ``registry``: the one the parent was built from, without the correction."""
    table = [dict(row) for row in parent.calibration.epoch_table]
    for e in parent.episodes:
        if table[e.calibration_epoch_index] != dict(sorted(e.calibration_epochs.items())):
            raise InputError("manifest.json", f"episode {e.episode_uuid}: its calibration epochs differ from row "
                                              f"{e.calibration_epoch_index} of the epoch table",
                             field="episodes.calibration_epoch_index")
    affected_set = set(affected)
    members: dict[int, list[str]] = defaultdict(list)
    for e in parent.episodes:
        members[e.calibration_epoch_index].append(e.episode_uuid)
    row_of = {e.episode_uuid: e.calibration_epoch_index for e in parent.episodes}
    moved: dict[str, int] = {}
    for row, uuids in sorted(members.items()):
        hit = [u for u in uuids if u in affected_set]
        if not hit:
            continue
        relinked = dict(sorted({**parent.calibration.epoch_table[row], epoch.entity: epoch.epoch_id}.items()))
        if len(hit) == len(uuids):
            table[row] = relinked  # the whole row moves: every frame keeps its value
            continue
        if relinked not in table:
            table.append(relinked)
        for u in hit:
            moved[u] = row_of[u] = table.index(relinked)
    episodes = [e.model_copy(update={"calibration_epochs": table[row_of[e.episode_uuid]],
                                     "calibration_epoch_index": row_of[e.episode_uuid]}) for e in parent.episodes]
    # The epoch list as convert builds it, from the parent's registry with the correction beside the epoch it
    # replaces: linked counts, categories and what is not calibrated follow from the same code.
    ordered = []
    for e in registry.epochs:
        ordered.append(e)
        if e.epoch_id == replaces:
            ordered.append(epoch)
    calibration = rm.calibration_manifest(registry.model_copy(update={"epochs": ordered}),
                                          parent.calibration.registry_sha256, table,
                                          [e.calibration_epochs for e in episodes])
    rows = [e.calibration_epoch_index for e in episodes]
    feature = parent.features[CALIBRATION_EPOCH_KEY]
    ranged = feature.range.model_copy(update={"measured_min": [float(min(rows))], "measured_max": [float(max(rows))],
                                              "limit_max": [float(len(table) - 1)]})
    features = {**parent.features, CALIBRATION_EPOCH_KEY: feature.model_copy(update={"range": ranged})}
    manifest = parent.model_copy(update={"version": version, "parent_version": parent.version, "episodes": episodes,
                                         "calibration": calibration, "features": features})
    return Relink(ReleaseManifest.model_validate(manifest.model_dump()), moved)


# ---------------------------------------------------------------------------------------------------
# Dataset files
# ---------------------------------------------------------------------------------------------------


def files_holding(dataset: Path, pattern: str, indices: set[int]) -> list[Path]:
    """Parquet files under ``dataset`` (glob ``pattern``) with a row of any episode in ``indices``."""
    import pyarrow.parquet as pq

    return [p for p in sorted(dataset.glob(pattern))
            if indices & set(pq.read_table(p, columns=["episode_index"]).column("episode_index").to_pylist())]


def _write_like(table, source: Path, target: Path) -> None:
    """``table`` to ``target`` with the row groups and compression LeRobot gave ``source``."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(source).metadata
    codec = meta.row_group(0).column(0).compression if meta.num_row_groups else "SNAPPY"
    row_group = max(meta.row_group(i).num_rows for i in range(meta.num_row_groups)) if meta.num_row_groups else None
    pq.write_table(table, target, compression=codec.lower(), row_group_size=row_group)


def rewrite_data_file(source: Path, target: Path, moved: dict[int, int]) -> None:
    """The data file with the moved episodes' ``demogate.calibration_epoch`` set to their new row."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(source)
    episode = table.column("episode_index").to_numpy()
    values = table.column(CALIBRATION_EPOCH_KEY).to_numpy().copy()
    for index, row in moved.items():
        values[episode == index] = row
    i = table.schema.get_field_index(CALIBRATION_EPOCH_KEY)
    table = table.set_column(i, table.schema.field(i), pa.array(values, type=table.schema.field(i).type))
    _write_like(table, source, target)


def episode_stats(values: np.ndarray, feature: dict) -> dict[str, np.ndarray]:
    """Per-episode stats of the epoch column as convert stores them: LeRobot's writer computes them, then the
    statistics the release fits exactly (``demogate.release_stats.exact_stats``) replace LeRobot's float32 ones."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    rows = values.reshape(-1, 1)
    stats = compute_episode_stats({CALIBRATION_EPOCH_KEY: rows}, {CALIBRATION_EPOCH_KEY: feature})[CALIBRATION_EPOCH_KEY]
    return {**stats, **exact_stats(rows.astype(np.float64))}


def rewrite_episodes_meta(source: Path, target: Path, moved: dict[int, int], lengths: dict[int, int],
                          feature: dict) -> None:
    """The episodes metadata file with the moved episodes' stats of the epoch column recomputed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(source)
    episodes = table.column("episode_index").to_pylist()
    for name in [c for c in table.column_names if c.startswith(STATS_PREFIX)]:
        stat = name[len(STATS_PREFIX):]
        column = table.column(name).to_pylist()
        for r, index in enumerate(episodes):
            if index in moved:
                column[r] = np.asarray(episode_stats(np.full(lengths[index], moved[index], np.int64), feature)[stat]
                                       ).reshape(-1).tolist()
        i = table.schema.get_field_index(name)
        table = table.set_column(i, table.schema.field(i), pa.array(column, type=table.schema.field(i).type))
    _write_like(table, source, target)


def train_epoch_stats(manifest: ReleaseManifest, train_indices: list[int]) -> dict[str, list]:
    """The epoch column's entry of a train-only stats file: exact statistics over the train episodes' rows."""
    rows = np.concatenate([np.full(e.n_frames, e.calibration_epoch_index, np.float64)
                           for e in manifest.episodes if e.lerobot_index in set(train_indices)]).reshape(-1, 1)
    return {k: (np.asarray(v).astype(np.int64) if k == "count" else np.asarray(v)).tolist()
            for k, v in exact_stats(rows).items()}


def primary_train_indices(dataset: Path) -> list[int]:
    """The episodes ``meta/stats.json`` was fitted on, as convert declares them in ``info.json`` splits."""
    return list(json.loads((dataset / "meta/info.json").read_text())["splits"]["train"])


def train_stats_files(dataset: Path) -> list[str]:
    return sorted(str(p.relative_to(dataset)) for p in (dataset / TRAIN_STATS_DIR).glob("*.json"))


def rewrite_stats(source: Path, target: Path, manifest: ReleaseManifest) -> None:
    """``meta/stats.json`` and the per-split train-only stats files with the epoch column refitted."""
    stats = json.loads((source / STATS_FILE).read_text())
    stats[CALIBRATION_EPOCH_KEY] = train_epoch_stats(manifest, primary_train_indices(source))
    (target / STATS_FILE).write_text(json.dumps(stats, indent=4) + "\n")
    for rel in train_stats_files(source):
        split = read_model(source / rel, SplitStats)
        refitted = {**split.stats, CALIBRATION_EPOCH_KEY: train_epoch_stats(manifest, split.train_episode_indices)}
        write_model(target / rel, split.model_copy(update={"stats": refitted}))


def with_stats_hashes(manifest: ReleaseManifest, dataset_dir: Path) -> ReleaseManifest:
    """The manifest's pointers to the train-only stats files, re-hashed after they were refitted."""
    splits = {name: s.model_copy(update={"train_stats_sha256": sha256_file(dataset_dir.parent / s.train_stats_file)
                                         if (dataset_dir.parent / s.train_stats_file).is_file() else None})
              for name, s in manifest.splits.items()}
    return manifest.model_copy(update={"splits": splits})


# ---------------------------------------------------------------------------------------------------
# Checks of the written dataset (recorded in derivation.json)
# ---------------------------------------------------------------------------------------------------


def _check(name: str, passed: bool, detail: str, **measured) -> CheckResult:
    return CheckResult(name=name, passed=bool(passed), detail=detail, measured=measured, blocks_promotion=True)


def dataset_checks(dataset: Path, manifest: ReleaseManifest, parent_dataset: Path,
                   rewritten: list[str]) -> list[CheckResult]:
    """The derived dataset re-read with the stock loader agrees with its manifest; rewritten files differ from
    the parent's only in the epoch column."""
    import pyarrow.parquet as pq

    ds = load_dataset(dataset, manifest.repo_id)
    columns = read_columns(ds, [CALIBRATION_EPOCH_KEY, "episode_index"])
    values = columns[CALIBRATION_EPOCH_KEY].reshape(-1)
    index = columns["episode_index"].reshape(-1)
    wrong = [e.episode_uuid for e in manifest.episodes
             if set(values[index == e.lerobot_index].tolist()) != {e.calibration_epoch_index}]
    checks = [_check("epoch_values", not wrong and ds.num_episodes == len(manifest.episodes),
                     "every frame's demogate.calibration_epoch, read by LeRobotDataset, is its episode's "
                     "calibration_epoch_index", frames=len(values), wrong_episodes=len(wrong))]
    on_disk = json.loads((dataset / CALIBRATION_EPOCH_TABLE_FILE).read_text())["entries"]
    links_ok = all(manifest.calibration.epoch_table[e.calibration_epoch_index] == e.calibration_epochs
                   for e in manifest.episodes)
    checks.append(_check("epoch_table", on_disk == manifest.calibration.epoch_table and links_ok,
                         f"{CALIBRATION_EPOCH_TABLE_FILE} equals calibration.epoch_table and each episode's row "
                         "is its calibration_epochs", rows=len(on_disk)))
    per_episode = {}
    for path in sorted(dataset.glob(f"{EPISODES_META}/*/*.parquet")):  # the loader drops the stats columns
        meta = pq.read_table(path).to_pylist()
        per_episode.update({m["episode_index"]: {k[len(STATS_PREFIX):]: v for k, v in m.items()
                                                 if k.startswith(STATS_PREFIX)} for m in meta})
    # Every episode's stored stats are what LeRobot's writer computes for its row, the untouched ones
    # included: the recomputation of the moved ones follows the same code.
    feature = ds.meta.features[CALIBRATION_EPOCH_KEY]
    stats_ok = all(
        set(per_episode[e.lerobot_index]) == set(expected := episode_stats(
            np.full(e.n_frames, e.calibration_epoch_index, np.int64), feature))
        and all(np.allclose(per_episode[e.lerobot_index][k], np.asarray(v).reshape(-1)) for k, v in expected.items())
        for e in manifest.episodes)
    fitted = [(STATS_FILE, json.loads((dataset / STATS_FILE).read_text()), primary_train_indices(dataset))]
    for rel in train_stats_files(dataset):
        split = json.loads((dataset / rel).read_text())
        fitted.append((rel, split["stats"], split["train_episode_indices"]))
    for _, stats, train in fitted:
        expected = train_epoch_stats(manifest, train)
        stats_ok = stats_ok and all(np.allclose(stats[CALIBRATION_EPOCH_KEY][k], expected[k]) for k in expected)
    checks.append(_check("epoch_stats", stats_ok, "per-episode stats of the epoch column in meta/episodes are "
                                                  "the release's for the episode's row; meta/stats.json and every "
                                                  "train-only stats file are exact over their train episodes",
                         episodes=len(per_episode), stats_files=len(fitted)))
    same = True
    for rel in rewritten:
        new, old = pq.read_table(dataset / rel), pq.read_table(parent_dataset / rel)
        keep = [c for c in old.column_names if c != CALIBRATION_EPOCH_KEY and not c.startswith(STATS_PREFIX)]
        same = same and new.schema.equals(old.schema, check_metadata=True) and new.select(keep).equals(old.select(keep))
    checks.append(_check("other_columns_unchanged", same, "rewritten parquet files keep the parent's schema, row "
                                                          "order and every other column", files=len(rewritten)))
    return checks
