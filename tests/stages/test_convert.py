import numpy as np

from demogate.io import column_array, read_model, read_table
from demogate.lerobot_io import load_dataset, read_columns
from schemas.release import ReleaseManifest


def test_release_loads_with_windows_and_action_is_the_sent_action(tiny_project):
    manifest = read_model(tiny_project / "data/release/manifest.json", ReleaseManifest)
    root = tiny_project / "data/release" / manifest.dataset_dir
    ds = load_dataset(root, manifest.repo_id, delta_timestamps={"action": [0.0, 1 / manifest.fps]})
    assert ds.num_episodes == len(manifest.episodes)
    item = ds[0]
    assert item["action_is_pad"].shape == (2,)
    for key in ds.features:
        assert not (key.startswith("action") and key != "action")
        assert not (key.startswith("observation") and key not in ("observation.state",)
                    and not key.startswith("observation.images."))
    episode = manifest.episodes[0]
    aligned = read_table(tiny_project / "data/aligned/episodes" / f"{episode.episode_uuid}.parquet")
    sent = np.hstack([column_array(aligned, "action.sent.joint_target"),
                      column_array(aligned, "action.sent.gripper_target").reshape(-1, 1)])
    cols = read_columns(ds, ["action", "demogate.t_event", "demogate.action_mapped"], episode_index=0)
    np.testing.assert_allclose(cols["action"], sent.astype(np.float32))
    np.testing.assert_allclose(cols["demogate.t_event"][:, 0], column_array(aligned, "t"))
    assert manifest.features["action"].source.startswith("action.sent")
    assert manifest.lock_file_sha256 != "missing" and manifest.params_hash
    assert {"wrist", "scene"} == {k.split(".")[-1] for k in ds.meta.video_keys}
