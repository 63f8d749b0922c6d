import json

import numpy as np

from demogate.io import read_model
from schemas.calibration import CalibrationRegistry


def test_every_episode_links_to_an_epoch(tiny_project):
    registry = read_model(tiny_project / "data/calibration/registry.json", CalibrationRegistry)
    manifest = json.loads((tiny_project / "data/raw_store/manifest.json").read_text())
    linked = {link.episode_uuid: link.epochs for link in registry.links}
    assert set(linked) == {e["episode_uuid"] for e in manifest["episodes"]}
    assert all(set(ep.values()) <= registry.epoch_ids() for ep in linked.values())


def test_intrinsics_are_estimated_from_the_board(tiny_project):
    registry = read_model(tiny_project / "data/calibration/registry.json", CalibrationRegistry)
    truth_by_block = json.loads((tiny_project / "data/capture_truth/session.json").read_text())["cameras_by_block"]
    for epoch in registry.epochs:
        truth = np.array(truth_by_block[epoch.block_id]["scene"]["K"])
        K = np.array(epoch.parameters["K"])
        assert epoch.residual["rms_px"] < 1.0
        # At 96x96 px, 24 views pin the focal length to about +-6% (measured over 10 seeds) and the
        # principal point to a few pixels; tighter bounds need higher-resolution calibration images.
        assert abs(K[0, 0] - truth[0, 0]) / truth[0, 0] < 0.08, (K, truth)
        assert np.hypot(K[0, 2] - truth[0, 2], K[1, 2] - truth[1, 2]) < 6.0, (K, truth)
        assert epoch.input_sample_hash and epoch.first_episode and epoch.algorithm_version.startswith("opencv")
    assert registry.probes and all(p.passed for p in registry.probes)
