import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np
import pytest

from demogate.lerobot_io import AlignedEpisodeFrames, build_features, subset_stats, write_dataset
from demogate.policy import TRAIN_MANIFEST, ACTTrainConfig, load_policy, predict_actions, train_act

FPS = 10
H = W = 32
REPO = "demogate/policy_test"


def _episode(ep: int, n: int) -> AlignedEpisodeFrames:
    rng = np.random.default_rng(100 + ep)
    state = np.cumsum(rng.normal(scale=0.05, size=(n, 8)), axis=0).astype(np.float32)
    action = np.roll(state, -1, axis=0)
    yy, xx = np.mgrid[0:H, 0:W]
    images = {}
    for c, cam in enumerate(("front", "wrist")):
        frames = np.empty((n, H, W, 3), np.uint8)
        for f in range(n):
            frames[f, ..., 0] = (xx * 8 + f * 4) % 256
            frames[f, ..., 1] = (yy * 8 + c * 60 + ep * 10) % 256
            frames[f, ..., 2] = 90
        images[cam] = frames
    return AlignedEpisodeFrames(
        episode_uuid=f"ep-{ep}",
        t=np.arange(n) / FPS,
        state=state,
        action=action,
        images=images,
        extras={"demogate.mask_missing_joint_state": np.zeros((n, 1), bool)},
        task="insert the peg",
    )


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("policy") / "ds"
    features = build_features(
        [f"s{i}" for i in range(8)],
        [f"a{i}" for i in range(8)],
        {"front": (H, W, 3), "wrist": (H, W, 3)},
        {"demogate.mask_missing_joint_state": ("bool", (1,), None)},
    )
    write_dataset(root, REPO, FPS, features, [_episode(i, 30) for i in range(3)], robot_type="panda",
                  video_codec="libx264")
    return root


def tiny_cfg(**overrides) -> ACTTrainConfig:
    base = dict(
        steps=2, batch_size=4, lr=1e-4, chunk_size=5, n_action_steps=5, dim_model=32,
        n_encoder_layers=1, n_decoder_layers=1, n_heads=2, dim_feedforward=64,
        n_vae_encoder_layers=1, latent_dim=8, seed=3, log_every=1,
    )
    base.update(overrides)
    return ACTTrainConfig(**base)


@pytest.fixture(scope="module")
def trained(dataset_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "act"
    logged = []
    stats = subset_stats(dataset_root, [0, 1])
    result = train_act(dataset_root, REPO, [0, 1], tiny_cfg(), out, progress=lambda s, l: logged.append(s),
                       stats=stats)
    return out, result, logged


def test_config_forbids_unknown_keys():
    with pytest.raises(ValueError):
        ACTTrainConfig(steps=1, split="split_in_domain")


def test_train_two_steps_and_save(trained):
    out, result, logged = trained
    assert len(result.losses) == 2 and all(np.isfinite(result.losses))
    assert result.final_loss == result.losses[-1]
    assert result.steps_per_s > 0
    assert result.n_train_episodes == 2 and result.n_train_frames == 60
    assert logged == [1, 2]
    assert result.stats_source == {
        "observation.state": "override",
        "observation.images.front": "override",
        "observation.images.wrist": "override",
        "action": "override",
    }
    for name in ("config.json", "model.safetensors", TRAIN_MANIFEST,
                 "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (out / name).is_file(), name
    config = json.loads((out / "config.json").read_text())
    assert config["pretrained_backbone_weights"] is None
    cams = {"observation.images.front", "observation.images.wrist"}
    assert set(config["input_features"]) == {"observation.state", *cams}
    assert json.loads((out / TRAIN_MANIFEST).read_text())["train_episode_indices"] == [0, 1]


def test_checkpoint_reloads_with_train_only_stats(trained, dataset_root):
    out, _, _ = trained
    loaded = load_policy(out)
    assert loaded.policy.config.chunk_size == 5
    assert loaded.image_keys == ["observation.images.front", "observation.images.wrist"]
    # The saved normaliser must carry the train-split stats, not meta/stats.json over all episodes.
    expected = subset_stats(dataset_root, [0, 1])["action"]["mean"]
    saved = {k: v for step in loaded.postprocessor.steps for k, v in step.state_dict().items()}
    np.testing.assert_allclose(saved["action.mean"].numpy(), expected, rtol=1e-5)


@pytest.mark.parametrize("mode", ["chunk_first", "select_action"])
def test_predict_actions_shapes(trained, dataset_root, mode):
    out, _, _ = trained
    preds = predict_actions(out, dataset_root, REPO, [2], mode=mode, batch_size=16)
    assert list(preds) == [2]
    pred, target = preds[2]
    assert pred.shape == target.shape == (30, 8)
    assert pred.dtype == np.float32 and np.all(np.isfinite(pred))
    np.testing.assert_array_equal(target, _episode(2, 30).action)


def test_training_is_deterministic_and_respects_image_keys(dataset_root, tmp_path):
    # Camera names and full keys both select the camera, and the run repeats exactly.
    a = train_act(dataset_root, REPO, [0, 1], tiny_cfg(image_keys=["front"]), tmp_path / "a")
    b_cfg = tiny_cfg(image_keys=["observation.images.front"])
    b = train_act(dataset_root, REPO, [0, 1], b_cfg, tmp_path / "b")
    assert a.losses == b.losses
    assert a.stats_source["observation.images.front"] == "meta"
    assert load_policy(tmp_path / "a").image_keys == ["observation.images.front"]
    with pytest.raises(ValueError, match="side"):
        train_act(dataset_root, REPO, [0], tiny_cfg(image_keys=["side"]), tmp_path / "c")
