import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from demogate.io import read_model, sha256_file
from demogate.lerobot_io import load_dataset
from demogate.release_stats import QUANTILES, compute_split_stats, quantile_key, stats_path
from schemas.release import ReleaseManifest
from schemas.release_stats import SplitStats
from schemas.split import SplitManifest
from tests.helpers import run_stage, snapshot

SPLIT = "split_in_domain"


def _release(project):
    manifest = read_model(project / "data/release/manifest.json", ReleaseManifest)
    return manifest, project / "data/release" / manifest.dataset_dir


def _raw_rows(root, key):
    """Every row of ``key`` straight from the parquet files, with its episode_index."""
    tables = [pq.read_table(p) for p in sorted((root / "data").glob("*/*.parquet"))]
    episode = np.concatenate([t.column("episode_index").to_numpy() for t in tables])
    values = np.concatenate([np.array(t.column(key).to_pylist(), dtype=np.float64).reshape(t.num_rows, -1)
                             for t in tables])
    return episode, values


def test_stats_are_exact_over_the_train_rows_and_replace_meta_stats(tiny_project):
    manifest, root = _release(tiny_project)
    split = read_model(tiny_project / "data/splits" / f"{SPLIT}.json", SplitManifest)
    stats = read_model(root / stats_path(SPLIT), SplitStats)
    index_of = {e.episode_uuid: e.lerobot_index for e in manifest.episodes}
    assert stats.train_episode_uuids == split.train and stats.query_hash == split.query_hash
    assert stats.train_episode_indices == [index_of[u] for u in split.train]
    assert stats.heldout_episode_uuids == split.test and stats.replaces_meta_stats
    info = json.loads((root / "meta/info.json").read_text())
    assert info["splits"] == {"train": sorted(stats.train_episode_indices),
                              "test": sorted(index_of[u] for u in split.test)}
    train = [index_of[u] for u in split.train]
    for key in ("observation.state", "action", "demogate.wrench", "demogate.t_event", "demogate.mask_joint_state"):
        episode, values = _raw_rows(root, key)
        rows = values[np.isin(episode, train)]
        assert stats.stats[key]["count"] == [len(rows)]
        np.testing.assert_array_equal(np.reshape(stats.stats[key]["mean"], -1), rows.mean(axis=0))
        np.testing.assert_array_equal(np.reshape(stats.stats[key]["min"], -1), rows.min(axis=0))
        for q in QUANTILES:
            np.testing.assert_array_equal(np.reshape(stats.stats[key][quantile_key(q)], -1),
                                          np.quantile(rows, q, axis=0))
    # What stock LeRobot loads as the dataset's stats is the primary split's train-only stats.
    meta_stats = load_dataset(root, manifest.repo_id).meta.stats
    for key, ft in stats.stats.items():
        for name, value in ft.items():
            np.testing.assert_allclose(meta_stats[key][name], np.asarray(value), rtol=0, atol=0)
    image = meta_stats["observation.images.wrist"]
    assert image["mean"].shape == (3, 1, 1) and 0 <= image["min"].min() <= image["max"].max() <= 1


def test_image_stats_equal_numpy_over_the_decoded_train_frames(tiny_project):
    manifest, root = _release(tiny_project)
    stats = read_model(root / stats_path(SPLIT), SplitStats)
    dataset = load_dataset(root, manifest.repo_id, episodes=stats.train_episode_indices)
    key = "observation.images.wrist"
    # LeRobot's own decoder, frame by frame, in [0, 1] CHW: every pixel of every train frame.
    frames = np.stack([np.round(dataset[i][key].numpy() * 255).astype(np.uint8) for i in range(len(dataset))])
    per_channel = frames.transpose(1, 0, 2, 3).reshape(3, -1).astype(np.float64)
    got = {k: np.asarray(v).reshape(3) for k, v in stats.stats[key].items() if k != "count"}
    assert stats.stats[key]["count"] == [len(frames)]
    np.testing.assert_allclose(got["mean"], per_channel.mean(axis=1) / 255, rtol=1e-12)
    np.testing.assert_allclose(got["std"], per_channel.std(axis=1) / 255, rtol=1e-9)
    for q in QUANTILES:
        np.testing.assert_allclose(got[quantile_key(q)], np.quantile(per_channel, q, axis=1) / 255, rtol=1e-12)


def _scale_episode(root, episode_index, key, factor):
    path = next((root / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    values = np.array(table.column(key).to_pylist(), dtype=np.float32)
    rows = table.column("episode_index").to_numpy() == episode_index
    values[rows] *= factor
    column = pa.array(values.tolist(), type=table.schema.field(key).type)
    pq.write_table(table.set_column(table.column_names.index(key), key, column), path)


def test_heldout_episodes_change_no_statistic_and_show_in_the_range_audit(tiny_project, tmp_path):
    manifest, root = _release(tiny_project)
    split = read_model(tiny_project / "data/splits" / f"{SPLIT}.json", SplitManifest)
    uuids = [e.episode_uuid for e in sorted(manifest.episodes, key=lambda e: e.lerobot_index)]
    clean = compute_split_stats(root, {SPLIT: split}, uuids)[SPLIT]
    copy = shutil.copytree(root, tmp_path / "dataset")
    held_out = split.test[0]
    # Joint angles stored in degrees instead of radians in one held-out episode: a unit defect.
    _scale_episode(copy, uuids.index(held_out), "observation.state", 180 / np.pi)
    defective = compute_split_stats(copy, {SPLIT: split}, uuids)[SPLIT]
    assert defective.stats == clean.stats
    worst = {(e.feature, e.dim): e for e in defective.range_audit}
    before = {(e.feature, e.dim): e for e in clean.range_audit}
    shoulder = worst[("observation.state", 1)]
    assert shoulder.heldout_episode_uuid == held_out
    assert shoulder.heldout_max_abs_z > 10 * before[("observation.state", 1)].heldout_max_abs_z
    assert shoulder.train_min == before[("observation.state", 1)].train_min
    # The same edit on a train episode does move the statistics.
    _scale_episode(copy, uuids.index(split.train[0]), "observation.state", 180 / np.pi)
    assert compute_split_stats(copy, {SPLIT: split}, uuids)[SPLIT].stats != clean.stats


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.update(train_episode_uuids=s["train_episode_uuids"][1:]), "train_episode_uuids"),
    (lambda s: s.update(query_hash="0" * 64), "query_hash"),
    (lambda s: s.update(train_episode_indices=s["train_episode_indices"][::-1]), "train_episode_indices"),
])
def test_train_refuses_statistics_that_do_not_match_the_split(project_copy, edit, field):
    path = project_copy / "data/release/dataset" / stats_path(SPLIT)
    stats = json.loads(path.read_text())
    edit(stats)
    path.write_text(json.dumps(stats))
    # Re-hash it into the manifest, so the file passes the sha256 check and its content is what is refused.
    manifest_path = project_copy / "data/release/manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["splits"][SPLIT]["train_stats_sha256"] = sha256_file(path)
    manifest_path.write_text(json.dumps(manifest))
    before = snapshot([project_copy / "models", project_copy / "metrics"])
    proc = run_stage(project_copy, "train", check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert str(stats_path(SPLIT)) in proc.stderr and field in proc.stderr
    assert snapshot([project_copy / "models", project_copy / "metrics"]) == before


def test_per_episode_stats_in_meta_episodes_are_exact(tiny_project):
    _, root = _release(tiny_project)
    meta = pq.read_table(next((root / "meta/episodes").glob("*/*.parquet"))).to_pydict()
    for key in ("demogate.uncertainty", "observation.state"):
        episode, values = _raw_rows(root, key)
        for row, ep in enumerate(meta["episode_index"]):
            rows = values[episode == ep]
            # LeRobot's float32 mean-of-squares leaves ~1e-5 on constant columns; exact is exactly 0 there.
            np.testing.assert_array_equal(meta[f"stats/{key}/std"][row], rows.std(axis=0))
            np.testing.assert_array_equal(meta[f"stats/{key}/q50"][row], np.quantile(rows, 0.5, axis=0))
