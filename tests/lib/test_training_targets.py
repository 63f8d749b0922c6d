"""Authority-aware targets: only demonstrated and corrected actions are imitated, masked rows are never inputs."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from demogate.lerobot_io import AlignedEpisodeFrames, build_features, load_dataset, write_dataset
from demogate.policy import ACTTrainConfig, predict_actions, train_act
from demogate.training_targets import MaskedTargets, TargetSelection, training_rows
from schemas.aligned import MASK_KINDS
from schemas.common import AUTHORITY_CODES, AuthorityState as S

FPS, H, W, N = 10, 24, 24, 30
REPO = "demogate/targets_test"
STREAMS = ("action.sent", "joint_state", "gripper_state", "camera.scene")
# Episode 1 is a policy rollout with a human intervention: policy rows 0-9, request 10-11, recovery 12-15,
# correction 16-25, return 26-29.
ROLLOUT = [S.POLICY_AUTONOMOUS] * 10 + [S.INTERVENTION_REQUESTED] * 2 + [S.HUMAN_RECOVERY] * 4 + \
    [S.HUMAN_CORRECTION] * 10 + [S.RETURN_PENDING] * 4


def _masks(n: int, **flagged: list[int]) -> np.ndarray:
    masks = np.zeros((n, len(MASK_KINDS)), bool)
    for kind, rows in flagged.items():
        masks[rows, MASK_KINDS.index(kind)] = True
    return masks


def _columns(states, stale_camera=(), missing_sent=()):
    authority = np.array([AUTHORITY_CODES[s] for s in states])
    masks = {s: _masks(len(states)) for s in STREAMS}
    masks["camera.scene"] = _masks(len(states), stale=list(stale_camera))
    masks["action.sent"] = _masks(len(states), missing=list(missing_sent))
    return authority, masks


def test_a_clean_demonstration_masks_nothing():
    authority, masks = _columns([S.HUMAN_DEMO] * N)
    rows = training_rows(authority, masks, selection=TargetSelection())
    assert rows.target.all() and rows.sample.all()
    assert rows.target_excluded == {} and rows.sample_excluded == {}


def test_policy_proposals_and_recovery_are_not_targets_corrections_are():
    authority, masks = _columns(ROLLOUT)
    rows = training_rows(authority, masks, selection=TargetSelection())
    expected = np.array([s == S.HUMAN_CORRECTION for s in ROLLOUT])
    np.testing.assert_array_equal(rows.target, expected)
    assert rows.target_excluded == {"authority:POLICY_AUTONOMOUS": 10, "authority:INTERVENTION_REQUESTED": 2,
                                    "authority:HUMAN_RECOVERY": 4, "authority:RETURN_PENDING": 4}
    # The configured states decide: recovery can be opted in as a target.
    with_recovery = training_rows(authority, masks, selection=TargetSelection(
        authority=[S.HUMAN_DEMO, S.HUMAN_CORRECTION, S.HUMAN_RECOVERY]))
    assert with_recovery.target.sum() == 14


def test_stale_observations_are_never_inputs_and_missing_actions_never_targets():
    authority, masks = _columns([S.HUMAN_DEMO] * N, stale_camera=[3, 4, 5], missing_sent=[20])
    rows = training_rows(authority, masks, selection=TargetSelection())
    assert not rows.sample[[3, 4, 5, 20]].any() and rows.sample.sum() == N - 4
    assert rows.target[[3, 4, 5]].all()  # a stale picture does not make the operator's action wrong
    assert not rows.target[20]
    assert rows.sample_excluded == {"target not imitable": 1, "camera.scene:stale": 3}
    assert rows.target_excluded == {"action.sent:missing": 1}
    # Interpolated values are real (bracketed by two samples) unless configured otherwise.
    masks["joint_state"] = _masks(N, interpolated=list(range(N)))
    assert training_rows(authority, masks, selection=TargetSelection()).sample.sum() == N - 4
    strict = TargetSelection(excluded_masks=["pad", "missing", "stale", "interpolated"])
    assert training_rows(authority, masks, selection=strict).sample.sum() == 0


def test_a_stream_the_release_lacks_is_an_error():
    authority, masks = _columns([S.HUMAN_DEMO] * N)
    del masks["camera.scene"]
    with pytest.raises(ValueError, match="camera.scene"):
        training_rows(authority, masks, selection=TargetSelection())


def _episode(ep: int, states) -> AlignedEpisodeFrames:
    rng = np.random.default_rng(ep)
    state = np.cumsum(rng.normal(scale=0.05, size=(N, 8)), axis=0).astype(np.float32)
    authority, masks = _columns(states, stale_camera=[7] if ep == 0 else [])
    extras = {"demogate.authority": authority.reshape(N, 1).astype(np.int64)}
    extras.update({"demogate.mask_" + s.replace(".", "_"): masks[s] for s in STREAMS})
    frame = np.full((N, H, W, 3), 40 * ep + 60, np.uint8)
    return AlignedEpisodeFrames(episode_uuid=f"ep-{ep}", t=np.arange(N) / FPS, state=state,
                                action=np.roll(state, -1, axis=0), images={"scene": frame}, extras=extras,
                                task="insert the peg")


@pytest.fixture(scope="module")
def release_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("targets") / "ds"
    extras = {"demogate.authority": ("int64", (1,), None)}
    extras.update({"demogate.mask_" + s.replace(".", "_"): ("bool", (len(MASK_KINDS),), list(MASK_KINDS))
                   for s in STREAMS})
    features = build_features([f"s{i}" for i in range(8)], [f"a{i}" for i in range(8)], {"scene": (H, W, 3)}, extras)
    write_dataset(root, REPO, FPS, features, [_episode(0, [S.HUMAN_DEMO] * N), _episode(1, ROLLOUT)],
                  robot_type="panda", video_codec="libx264")
    return root


def _cfg(**kw) -> ACTTrainConfig:
    return ACTTrainConfig(steps=2, batch_size=4, chunk_size=5, n_action_steps=5, dim_model=32, n_encoder_layers=1,
                          n_heads=2, dim_feedforward=64, n_vae_encoder_layers=1, latent_dim=8, seed=2, log_every=1,
                          **kw)


def test_masked_actions_reach_act_as_padding_inside_each_chunk(release_root):
    dataset = load_dataset(release_root, REPO, delta_timestamps={"action": [i / FPS for i in range(5)]})
    target = np.ones(2 * N, bool)
    target[N + 10:N + 16] = False  # request + recovery rows of episode 1
    view = MaskedTargets(dataset, target, chunk_size=5)
    item = view[N + 8]  # a chunk over rows 38..42: 38, 39 targets, 40..42 masked
    assert item["action_is_pad"].tolist() == [False, False, True, True, True]
    end = view[N - 2]  # the last rows of episode 0: LeRobot's own pad past the end survives
    assert end["action_is_pad"].tolist() == [False, False, True, True, True]
    assert not dataset[N + 8]["action_is_pad"].any()  # the underlying dataset is unchanged


def test_training_samples_only_real_rows_and_says_what_it_masked(release_root, tmp_path):
    result = train_act(release_root, REPO, [0, 1], _cfg(targets=TargetSelection()), tmp_path / "act")
    rows = result.rows
    assert rows["rows"] == 2 * N and rows["target_rows"] == N + 10  # episode 0 + the correction rows
    assert rows["sample_rows"] == N + 10 - 1  # minus episode 0's stale camera row
    assert rows["sample_excluded"]["camera.scene:stale"] == 1
    assert rows["target_excluded"]["authority:POLICY_AUTONOMOUS"] == 10
    # Offline scoring with the same selection skips the policy's own rows.
    preds = predict_actions(tmp_path / "act", release_root, REPO, [1], targets=TargetSelection())
    assert len(preds[1][0]) == 10


def test_targets_need_the_release_columns(release_root, tmp_path):
    cfg = _cfg(targets=TargetSelection(observation_streams=["camera.wrist"]))
    with pytest.raises(ValueError, match="demogate.mask_camera_wrist"):
        train_act(release_root, REPO, [0], cfg, tmp_path / "act")
