"""External checks: the release in stock LeRobot, and peer checkers run from their own environment."""

import json
import subprocess

import numpy as np
import pytest
import torch

from benchmarks import peer_checks
from demogate.io import read_model
from schemas.release import ReleaseManifest
from tests.helpers import ROOT


def test_release_loads_in_stock_lerobot_dataset_with_delta_timestamps(tiny_project):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    manifest = read_model(tiny_project / "data/release/manifest.json", ReleaseManifest)
    root = tiny_project / "data/release" / manifest.dataset_dir
    fps = manifest.fps
    windows = {"observation.state": [-1 / fps, 0.0], "observation.images.wrist": [-1 / fps, 0.0],
               "action": [0.0, 1 / fps, 2 / fps], "demogate.t_event": [-1 / fps, 0.0]}
    dataset = LeRobotDataset(manifest.repo_id, root=root, delta_timestamps=windows, video_backend="pyav")
    assert dataset.num_episodes == len(manifest.episodes) and dataset.fps == fps
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False)))
    n_joints = len(manifest.features["action"].names)
    assert tuple(batch["action"].shape) == (4, 3, n_joints)
    assert tuple(batch["observation.images.wrist"].shape) == (4, 2, 3, *manifest.features[
        "observation.images.wrist"].shape[:2])
    assert batch["observation.state_is_pad"][0].tolist() == [True, False]  # frame 0 has no predecessor
    assert batch["task"][0] == manifest.task_card["instruction"]
    # The stats stock LeRobot hands to a policy are the train-only ones of the primary split.
    stats = json.loads((root / "meta/demogate_stats/split_in_domain.json").read_text())
    assert stats["replaces_meta_stats"]
    np.testing.assert_array_equal(dataset.meta.stats["action"]["mean"], np.asarray(stats["stats"]["action"]["mean"]))


@pytest.mark.slow
def test_a_clean_release_gives_no_error_finding_in_two_peer_checkers(tiny_project, tmp_path):
    subprocess.run(["bash", str(ROOT / "benchmarks/peers/setup.sh")], check=True, capture_output=True, timeout=900)
    out = tmp_path / "peers.json"
    code = peer_checks.main([str(tiny_project / "data/release/dataset"), "--json", str(out)])
    result = json.loads(out.read_text())
    assert code == 0, result
    clean = [tool for tool, r in result.items() if r["clean"] and r["unchanged"]]
    assert len(clean) >= 2
    for tool, r in result.items():
        assert r["unchanged"], f"{tool} changed the dataset"
        # A peer that is not clean is wrong in a documented way only; it does not count as clean.
        assert all(e["false_positive"] for e in r["errors"]), (tool, r["errors"])
