import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np
import pytest

from demogate.io import read_tree
from demogate.lerobot_io import (
    EPISODE_MAP_FILE,
    EPISODE_UUID_INDEX_KEY,
    T_EVENT_KEY,
    AlignedEpisodeFrames,
    build_features,
    load_dataset,
    merge_datasets,
    read_columns,
    read_episode_map,
    subset_stats,
    write_dataset,
)

FPS = 10
H = W = 32
STATE_NAMES = [f"joint_{i}" for i in range(7)] + ["gripper"]
ACTION_NAMES = [f"cmd_joint_{i}" for i in range(7)] + ["cmd_gripper"]
EXTRAS = {
    "demogate.action_mapped": ("float32", (8,), ACTION_NAMES),
    "demogate.action_raw": ("float32", (8,), None),
    "demogate.mask_missing_joint_state": ("bool", (1,), None),
    "demogate.mask_missing_wrist": ("bool", (1,), None),
    "demogate.age_joint_state": ("float32", (1,), None),
    "demogate.authority": ("int64", (1,), None),
}


def _image(f, cam, ep):
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0] = (xx * 8 + f * 3 + ep * 20) % 256
    img[..., 1] = (yy * 8 + (40 if cam == "wrist" else 0)) % 256
    img[..., 2] = 100 + ep * 10
    return img


def make_episode(ep: int, n: int, *, wrist_missing: bool = False) -> AlignedEpisodeFrames:
    rng = np.random.default_rng(ep)
    # Epoch-scale times: float32 would round these to ~100 s, float64 keeps microseconds.
    t = 1.7e9 + ep * 100.0 + np.arange(n) / FPS + rng.uniform(0, 1e-3, n)
    state = rng.normal(size=(n, 8)).astype(np.float32)
    action = (state + 0.1 * rng.normal(size=(n, 8))).astype(np.float32)
    front = np.stack([_image(f, "front", ep) for f in range(n)])
    # The caller owns placeholder frames for a missing camera; the mask says they are not data.
    wrist = np.stack([_image(f, "wrist", ep) for f in range(n)])
    if wrist_missing:
        wrist[:] = 0
    extras = {
        "demogate.action_mapped": action * 2,
        "demogate.action_raw": action + 1,
        "demogate.mask_missing_joint_state": (np.arange(n) % 7 == 3).reshape(n, 1),
        "demogate.mask_missing_wrist": np.full((n, 1), wrist_missing),
        "demogate.age_joint_state": rng.uniform(0, 0.05, (n, 1)).astype(np.float32),
        "demogate.authority": (np.arange(n) // 10).astype(np.int64).reshape(n, 1),
    }
    return AlignedEpisodeFrames(
        episode_uuid=f"uuid-{ep:04d}",
        t=t,
        state=state,
        action=action,
        images={"front": front, "wrist": wrist},
        extras=extras,
        task="insert the peg",
    )


def make_features():
    return build_features(STATE_NAMES, ACTION_NAMES, {"front": (H, W, 3), "wrist": (H, W, 3)}, EXTRAS)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "release"
    episodes = [make_episode(0, 30), make_episode(1, 24, wrist_missing=True), make_episode(2, 30)]
    seen = []
    summary = write_dataset(
        root,
        "demogate/test",
        FPS,
        make_features(),
        iter(episodes),
        robot_type="panda",
        progress=lambda i, uuid, n: seen.append((i, uuid, n)),
        video_codec="libx264",
        crf=10,
    )
    return root, summary, episodes, seen


def test_build_features_layout():
    features = make_features()
    assert features["observation.state"]["names"] == STATE_NAMES
    assert features["observation.images.front"]["dtype"] == "video"
    assert features["observation.images.front"]["names"] == ["height", "width", "channels"]
    assert features[T_EVENT_KEY]["dtype"] == "float64"
    assert features[EPISODE_UUID_INDEX_KEY]["dtype"] == "int64"
    assert features["demogate.mask_missing_wrist"] == {"dtype": "bool", "shape": (1,), "names": None}


@pytest.mark.parametrize("bad", ["action_raw", "observation.age", "demogate.", T_EVENT_KEY])
def test_build_features_rejects_keys_lerobot_would_misread(bad):
    with pytest.raises(ValueError):
        build_features(STATE_NAMES, ACTION_NAMES, {}, {bad: ("float32", (1,), None)})


def test_write_summary_and_episode_map(written):
    root, summary, episodes, seen = written
    assert summary.n_episodes == 3
    assert summary.frames_per_episode == [30, 24, 30]
    assert summary.n_frames == 84
    assert summary.episode_map == {0: "uuid-0000", 1: "uuid-0001", 2: "uuid-0002"}
    assert seen == [(0, "uuid-0000", 30), (1, "uuid-0001", 24), (2, "uuid-0002", 30)]
    assert read_episode_map(root) == summary.episode_map
    assert json.loads((root / EPISODE_MAP_FILE).read_text())["key"] == EPISODE_UUID_INDEX_KEY
    assert not list(root.parent.glob(".release.partial-*"))
    assert not (root / "images").exists()
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 3 and info["robot_type"] == "panda"
    assert info["features"]["observation.images.front"]["info"]["video.codec"] in {"h264", "libx264"}


def test_reload_with_action_window(written):
    root, _, episodes, _ = written
    ds = load_dataset(root, "demogate/test", delta_timestamps={"action": [i / FPS for i in range(4)]})
    assert len(ds) == 84
    last = ds[29]  # last frame of episode 0: three of four window steps lie past the end
    assert last["action"].shape == (4, 8)
    assert last["action_is_pad"].tolist() == [False, True, True, True]
    np.testing.assert_allclose(last["action"][0].numpy(), episodes[0].action[29], rtol=0, atol=0)
    item = ds[30 + 3]  # episode 1, frame 3
    assert item["episode_index"].item() == 1
    assert item["demogate.mask_missing_joint_state"].dtype.is_floating_point is False
    assert bool(item["demogate.mask_missing_joint_state"]) is True
    assert bool(item["demogate.mask_missing_wrist"]) is True
    assert str(item["demogate.authority"].dtype) == "torch.int64"
    assert item["demogate.action_mapped"].shape == (8,)
    assert item[EPISODE_UUID_INDEX_KEY].item() == 1
    assert item["observation.images.front"].shape == (3, H, W)
    front = (item["observation.images.front"].numpy().transpose(1, 2, 0) * 255).astype(int)
    assert np.abs(front - episodes[1].images["front"][3].astype(int)).mean() < 6


def test_extras_survive_exactly_via_read_columns(written):
    root, _, episodes, _ = written
    ds = load_dataset(root, "demogate/test", episodes=[1, 2])
    keys = [*EXTRAS, T_EVENT_KEY, EPISODE_UUID_INDEX_KEY, "observation.state"]
    for ep_index in (1, 2):
        cols = read_columns(ds, keys, episode_index=ep_index)
        ep = episodes[ep_index]
        assert cols[T_EVENT_KEY].dtype == np.float64
        np.testing.assert_array_equal(cols[T_EVENT_KEY][:, 0], ep.t)  # microseconds at 1.7e9 s survive
        np.testing.assert_array_equal(cols[EPISODE_UUID_INDEX_KEY][:, 0], ep_index)
        np.testing.assert_array_equal(cols["observation.state"], ep.state)
        for key in EXTRAS:
            assert cols[key].dtype == ep.extras[key].dtype, key
            assert cols[key].shape == ep.extras[key].shape, key
            np.testing.assert_array_equal(cols[key], ep.extras[key])


def test_subset_stats_cover_only_the_given_episodes(written):
    root, _, episodes, _ = written
    stats = subset_stats(root, [0, 2])
    actions = np.concatenate([episodes[0].action, episodes[2].action])
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], actions.std(0), rtol=1e-4, atol=1e-6)
    assert int(np.asarray(stats["action"]["count"]).sum()) == 60
    assert stats["observation.images.front"]["mean"].shape == (3, 1, 1)
    with pytest.raises(ValueError, match=r"\[7\]"):
        subset_stats(root, [0, 7])


def test_missing_camera_is_refused_not_filled(tmp_path):
    ep = make_episode(0, 10)
    del ep.images["wrist"]
    root = tmp_path / "ds"
    with pytest.raises(ValueError, match="observation.images.wrist"):
        write_dataset(root, "demogate/t", FPS, make_features(), [ep], robot_type="panda")
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_write_leaves_nothing(tmp_path):
    def episodes():
        yield make_episode(0, 10)
        raise RuntimeError("upstream stage crashed")

    root = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="upstream"):
        write_dataset(root, "demogate/t", FPS, make_features(), episodes(), robot_type="panda")
    assert list(tmp_path.iterdir()) == []


def test_bad_extra_dtype_and_existing_root(tmp_path):
    def write(root, episodes, **kw):
        return write_dataset(root, "demogate/t", FPS, make_features(), episodes, robot_type="panda", **kw)

    ep = make_episode(0, 10)
    mask = "demogate.mask_missing_joint_state"
    ep.extras[mask] = ep.extras[mask].astype(np.float32)  # a float mask must not be cast to bool silently
    with pytest.raises(ValueError, match="mask_missing_joint_state"):
        write(tmp_path / "a", [ep])
    (tmp_path / "b").mkdir()
    with pytest.raises(FileExistsError):
        write(tmp_path / "b", [make_episode(0, 5)])
    summary = write(tmp_path / "b", [make_episode(0, 5)], overwrite=True)
    assert summary.n_frames == 5 and (tmp_path / "b" / "meta" / "info.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]


def test_load_dataset_refuses_non_dataset(tmp_path):
    with pytest.raises(ValueError, match="info.json"):
        load_dataset(tmp_path / "nothing", "demogate/none")
    assert not (tmp_path / "nothing").exists()


def _write_shards(tmp_path, episodes, sizes):
    shards, start = [], 0
    for k, size in enumerate(sizes):
        shards.append(write_dataset(tmp_path / f"shard-{k}", "demogate/test", FPS, make_features(),
                                    episodes[start:start + size], robot_type="panda", video_codec="libx264",
                                    crf=10, first_uuid_index=start).root)
        start += size
    return shards


def test_shards_merged_in_order_are_the_release_written_in_one_go(written, tmp_path):
    """Shards joined by LeRobot's aggregation: the same rows (schema included), stats, frames and episode map as
    one write_dataset of all episodes; and the same shards always give the same bytes."""
    import pyarrow.parquet as pq

    from demogate.video import decode_video

    root, summary, episodes, _ = written
    shards = _write_shards(tmp_path, episodes, [2, 1])
    assert read_episode_map(shards[1]) == {2: "uuid-0002"}
    merged = merge_datasets(tmp_path / "merged", shards, "demogate/test")
    assert merged.episode_uuids == summary.episode_uuids and merged.frames_per_episode == [30, 24, 30]
    assert read_episode_map(merged.root) == summary.episode_map
    for rel in ("data/chunk-000/file-000.parquet",):
        whole, joined = pq.read_table(root / rel), pq.read_table(merged.root / rel)
        assert joined.schema.equals(whole.schema, check_metadata=True)
        assert joined.equals(whole)
        assert pq.ParquetFile(merged.root / rel).num_row_groups == 3  # one per episode, as the writer leaves it
    assert json.loads((merged.root / "meta/stats.json").read_text()).keys() == \
        json.loads((root / "meta/stats.json").read_text()).keys()
    ds = load_dataset(merged.root, "demogate/test")
    assert ds.num_episodes == 3 and len(ds) == 84
    for camera in ("front", "wrist"):
        rel = f"videos/observation.images.{camera}/chunk-000/file-000.mp4"
        assert np.array_equal(decode_video(merged.root / rel), decode_video(root / rel))
    again = merge_datasets(tmp_path / "again", shards, "demogate/test")
    assert read_tree(again.root) == read_tree(merged.root)
    assert not list(tmp_path.glob(".merged.partial-*")) and not list(tmp_path.glob(".again.partial-*"))


def test_merge_refuses_shards_out_of_order_or_overlapping_and_leaves_nothing(written, tmp_path):
    _, _, episodes, _ = written
    first, second = _write_shards(tmp_path, episodes, [2, 1])
    with pytest.raises(ValueError, match=r"shard-1/meta/demogate_episodes.json: first_uuid_index: 2, but the "
                                         r"parts before it hold 0 episodes"):
        merge_datasets(tmp_path / "merged", [second, first], "demogate/test")
    with pytest.raises(ValueError, match="shard-0/meta/demogate_episodes.json: first_uuid_index: 0, but the parts "
                                         "before it hold 2 episodes"):
        merge_datasets(tmp_path / "merged", [first, first, second], "demogate/test")
    with pytest.raises(ValueError, match="no datasets to merge"):
        merge_datasets(tmp_path / "merged", [], "demogate/test")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shard-0", "shard-1"]
