"""Closed-loop rollouts (demogate.sim.rollout, demogate.policy_runner): the harness, its taxonomy and ACT."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import math  # noqa: E402
from dataclasses import replace  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from demogate.lerobot_io import AlignedEpisodeFrames, build_features, write_dataset  # noqa: E402
from demogate.policy import ACTTrainConfig, train_act  # noqa: E402
from demogate.policy_runner import ACTActionSource, HoldPoseActionSource, ReplayActionSource  # noqa: E402
from demogate.sim.episode import EpisodeSimSpec, simulate_episode, start_cell  # noqa: E402
from demogate.sim.evaluator import (  # noqa: E402
    canonical_contact_pair,
    contact_pairs,
    disallowed_contacts,
    geom_contact_categories,
)
from demogate.sim.kinematics import ForwardKinematics  # noqa: E402
from demogate.sim.rollout import (  # noqa: E402
    RolloutCondition,
    RolloutSettings,
    classify_trial,
    run_conditions,
    run_trial,
    trial_seeds,
    trial_specs,
)
from demogate.sim.scene import PEGS, SCENES, get_robot  # noqa: E402
from schemas.common import TaskFailure  # noqa: E402
from schemas.metrics import ClosedLoopTrial  # noqa: E402

HOME = np.asarray(get_robot("panda").home_qpos, float)


@pytest.fixture(scope="module")
def demo():
    spec = EpisodeSimSpec(seed=4, render=False)
    episode = simulate_episode(spec)
    assert episode.outcome.success, "the scripted demonstration itself must succeed"
    return spec, episode


def test_replayed_demonstration_succeeds(demo):
    spec, episode = demo
    result = run_trial(spec, ReplayActionSource.from_episode(episode))
    assert result.success and result.failure is None and not result.assisted
    assert result.grasped and result.disallowed_contacts == []
    assert "finger-peg" in result.contacts_seen
    assert result.peg_depth_m >= spec.tolerances.min_depth_m
    assert result.lateral_error_m <= spec.tolerances.max_lateral_m
    # It ends once the peg has rested in the hole for success_hold_s, before the time limit.
    assert result.duration_s < spec.max_duration_s
    # A replay runs no model, but every control tick proposes one command.
    assert result.policy_queries == 0
    assert len(result.rejection_codes) == len(result.proposal_t) == result.proposals.shape[0]
    np.testing.assert_allclose(np.diff(result.proposal_t), 1.0 / spec.control_hz, atol=1e-9)
    record = result.to_record("replay", 0)
    assert isinstance(record, ClosedLoopTrial) and record.success and record.failure is None
    assert sum(record.rejection_codes.values()) == record.proposals


def test_replay_into_a_moved_hole_jams(demo):
    spec, episode = demo
    # The fixture 12 mm off where the demonstration put the peg: it lands on the wall's top face.
    hx, hy = spec.scene.hole_xy_base
    moved = replace(spec, scene=replace(spec.scene, hole_xy_base=(hx + 0.012, hy)), max_duration_s=16.0)
    result = run_trial(moved, ReplayActionSource.from_episode(episode))
    assert result.grasped and "peg-fixture" in result.contacts_seen and result.disallowed_contacts == []
    assert result.failure == "insertion_jam" and not result.success


def test_carrying_the_peg_until_the_time_runs_out_is_a_timeout(demo):
    spec, episode = demo
    # Replay up to the end of the lift, then hold the peg in the air.
    t_transport = next(t for t, phase in episode.phases if phase == "transport")
    keep = episode.sent.t <= t_transport
    source = ReplayActionSource(episode.sent.t[keep], episode.sent.joint_target[keep],
                                episode.sent.gripper_target[keep])
    result = run_trial(replace(spec, max_duration_s=t_transport + 1.0), source)
    assert result.grasped and "peg-fixture" not in result.contacts_seen
    assert result.failure == "timeout"


def test_home_hold_fails_as_grasp_miss():
    spec = EpisodeSimSpec(seed=2, render=False, max_duration_s=4.0)
    result = run_trial(spec, HoldPoseActionSource.home("panda"))
    assert not result.success and not result.grasped
    assert result.failure == "grasp_miss"
    assert result.duration_s == pytest.approx(spec.max_duration_s)
    assert result.projected == 0 and result.rejection_counts()["none"] == len(result.rejection_codes)


def _ik_position(fk: ForwardKinematics, q0: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Joint positions putting the TCP at `target` (base frame): damped least squares on position only."""
    q = np.array(q0, float)
    for _ in range(50):
        p, _ = fk.tcp_pose(q)
        err = target - p
        if np.linalg.norm(err) < 1e-4:
            return q
        jac = np.empty((3, len(q)))
        for j in range(len(q)):
            dq = np.zeros(len(q))
            dq[j] = 1e-5
            jac[:, j] = (fk.tcp_pose(q + dq)[0] - p) / 1e-5
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(3), err)
    raise AssertionError(f"IK did not reach {target}")


@pytest.fixture(scope="module")
def press_on_fixture():
    """A closed gripper lowered onto the fixture's wall: 4 mm of the pads below its top face."""
    spec = EpisodeSimSpec(seed=2, render=False, max_duration_s=5.0)
    fk = ForwardKinematics("panda", spec.scene, spec.peg)
    hx, hy = spec.scene.hole_xy_base
    wall_x = hx + spec.scene.hole_side_m / 2 + spec.scene.wall_thickness_m / 2
    q_down = _ik_position(fk, HOME, np.array([wall_x, hy, spec.scene.hole_depth_m - 0.004]))
    t = np.linspace(0.0, 3.0, 151)
    path = HOME + np.clip(t / 3.0, 0.0, 1.0)[:, None] * (q_down - HOME)
    return spec, ReplayActionSource(t, path, np.ones(len(t)))


def test_pressing_into_the_fixture_trips_the_protective_stop(press_on_fixture):
    spec, source = press_on_fixture
    result = run_trial(spec, source)
    # The force gate fired on the pressing command and the protective stop ended the trial there.
    assert result.failure == "safety_stop" and not result.success
    assert result.rejection_codes[-1] == "force" and result.rejection_counts()["force"] == 1
    assert result.stop_t == pytest.approx(result.duration_s) and result.duration_s < spec.max_duration_s
    assert result.max_contact_force_n > spec.safety.force_limit_n
    # The contact behind it is on record: the fingers touched the fixture, which the task card forbids.
    assert result.disallowed_contacts == ["finger-fixture"]


def test_pressing_without_the_stop_is_an_unsatisfied_contact(press_on_fixture):
    spec, source = press_on_fixture
    result = run_trial(spec, source, RolloutSettings(stop_on_force_limit=False))
    # The projection keeps replacing the push by the measured pose, as under teleoperation.
    assert result.rejection_counts()["force"] > 1 and result.stop_t is None
    assert result.duration_s == pytest.approx(spec.max_duration_s)
    assert result.failure == "unsatisfied_contact" and result.disallowed_contacts == ["finger-fixture"]


def test_out_of_limit_proposals_are_projected():
    spec = EpisodeSimSpec(seed=2, render=False, max_duration_s=1.0)
    beyond = HOME.copy()
    beyond[6] = 3.5  # past the last joint's range: the flange only spins, the TCP stays in the workspace
    result = run_trial(spec, HoldPoseActionSource(beyond))
    fk = ForwardKinematics("panda")
    q_hi = fk.joint_limits[6, 1] - spec.safety.joint_margin_rad
    assert result.projected == len(result.rejection_codes) > 0
    assert result.rejection_counts()["joint_limit"] == result.projected
    assert np.all(result.proposals[:, 6] == 3.5)
    assert result.sent[:, 6].max() <= q_hi + 1e-9
    record = result.to_record("limits", 0)
    assert record.projected == record.proposals == record.rejection_codes["joint_limit"]


def test_contact_pairs_name_task_card_pairs():
    # Clean: the peg resting on the table, the gripper in the air.
    start = start_cell(EpisodeSimSpec(seed=1, render=False))
    cell, d = start.cell, start.data
    categories = geom_contact_categories(cell)
    assert contact_pairs(cell, d, categories) == {"peg-table"}
    assert disallowed_contacts({"peg-table"}, ["finger-peg", "peg-fixture", "peg-table"]) == []
    # Defect: move the peg into a finger pad: the pair is named and, not being allowed, reported.
    pad = next(g for g in cell.finger_geoms if "pad" in cell.model.geom(int(g)).name)
    cell.set_peg_pose(d, d.geom_xpos[pad].copy(), np.array([1.0, 0.0, 0.0, 0.0]))
    mujoco.mj_forward(cell.model, d)
    assert "finger-peg" in contact_pairs(cell, d, categories)
    assert disallowed_contacts({"table-finger", "peg-finger"}, ["finger-peg"]) == ["finger-table"]
    assert canonical_contact_pair("fixture-peg") == "peg-fixture"
    with pytest.raises(ValueError, match="gripper"):
        canonical_contact_pair("gripper-table")


def test_failure_precedence():
    assert classify_trial(True, True, True, True, True) == "safety_stop"
    assert classify_trial(False, True, True, True, True) == "unsatisfied_contact"
    assert classify_trial(False, False, True, True, True) is None
    assert classify_trial(False, False, False, False, True) == "grasp_miss"
    assert classify_trial(False, False, False, True, True) == "insertion_jam"
    assert classify_trial(False, False, False, True, False) == "timeout"


def test_assisted_trial_hands_over_to_the_scripted_operator():
    spec = EpisodeSimSpec(seed=3, render=False, max_duration_s=25.0)
    result = run_trial(spec, HoldPoseActionSource.home("panda"), RolloutSettings(assist_after_s=1.0))
    assert result.assisted and result.assist_t == pytest.approx(1.0)
    # Only the policy's own proposals count; the operator's commands start at the handover.
    assert result.proposal_t.max() < 1.0
    assert result.success and result.failure is None and result.grasped
    record = result.to_record("assist", 0)
    assert record.assisted and record.success


def test_run_conditions_varies_layouts_and_summarises(capsys):
    base = EpisodeSimSpec(render=False, max_duration_s=0.5)
    condition = RolloutCondition(
        name="home", policy_split="split_in_domain", source=HoldPoseActionSource.home("panda"),
        object_instances=[PEGS["square20"], PEGS["round18"]], scenes=[SCENES["cell_a"], SCENES["cell_b"]],
        initial_state_bins=(0, 1), trials=5,
    )
    capture_seeds = {7000 + k for k in range(12)}
    metrics, trials = run_conditions([condition], base, "blocking", base_seed=7, capture_seeds=capture_seeds)
    assert [t.trial for t in trials] == list(range(5))
    assert len({t.seed for t in trials}) == 5 and not {t.seed for t in trials} & capture_seeds
    layouts = {(t.scene_id, t.object_instance, t.initial_state_bin) for t in trials}
    assert len(layouts) == 5  # every trial a new layout before any repeats
    summary = metrics.conditions["home"]
    assert summary.trials == 5 and summary.success_unassisted == 0 and summary.success_rate_unassisted == 0.0
    assert set(summary.failures) == set(TaskFailure) and summary.failures[TaskFailure.GRASP_MISS] == 5
    assert summary.object_instances == sorted({PEGS["square20"].instance_id, PEGS["round18"].instance_id})
    assert metrics.execution == "blocking" and metrics.max_duration_s == 0.5
    err = capsys.readouterr().err
    assert err.count("[evaluate] ") == 5 and "[evaluate] 5/5 closed loop home trial 4: grasp_miss" in err


def test_trial_seeds_skip_excluded_seeds():
    first = trial_seeds(7, 0, 3)
    assert trial_seeds(7, 0, 3, exclude={first[0]}) == first[1:] + trial_seeds(7, 0, 4)[3:]
    assert trial_seeds(7, 1, 3) != first
    specs = trial_specs(EpisodeSimSpec(), RolloutCondition(
        name="c", policy_split="s", source=HoldPoseActionSource.home("panda"),
        object_instances=[PEGS["square20"]], scenes=[SCENES["cell_a"]], trials=3), first)
    assert [s.seed for s in specs] == first


# -- a real (tiny) ACT in the loop -------------------------------------------------------------------

IMG = 32
FPS = 20


def _frames_of(episode, spec: EpisodeSimSpec, uuid: str) -> AlignedEpisodeFrames:
    """An episode on its wrist-camera timeline, state and sent action as convert lays them out."""
    t_cam, _ = episode.cameras["wrist"]

    def at(t_stream, values):
        k = np.clip(np.searchsorted(t_stream, t_cam + 1e-9, side="right") - 1, 0, len(t_stream) - 1)
        return np.asarray(values)[k]

    state = np.column_stack([at(episode.joint_state.t, episode.joint_state.position),
                             at(episode.gripper_state.t, episode.gripper_state.width)])
    action = np.column_stack([at(episode.sent.t, episode.sent.joint_target),
                              at(episode.sent.t, episode.sent.gripper_target)])
    return AlignedEpisodeFrames(
        episode_uuid=uuid, t=t_cam, state=state.astype(np.float32), action=action.astype(np.float32),
        images={cam: episode.cameras[cam][1] for cam in ("wrist", "scene")}, extras={}, task="insert the peg",
    )


@pytest.fixture(scope="module")
def tiny_act(tmp_path_factory):
    spec = EpisodeSimSpec(seed=1, image_height=IMG, image_width=IMG, camera_fps=FPS, max_duration_s=3.0)
    episode = simulate_episode(spec)
    root = tmp_path_factory.mktemp("rollout_ds") / "ds"
    names = [*get_robot("panda").joint_names, "gripper"]
    features = build_features(names, names, {"wrist": (IMG, IMG, 3), "scene": (IMG, IMG, 3)}, {})
    write_dataset(root, "demogate/rollout_test", FPS, features, [_frames_of(episode, spec, "ep-0")],
                  robot_type="panda", video_codec="libx264")
    cfg = ACTTrainConfig(steps=2, batch_size=4, chunk_size=6, n_action_steps=4, dim_model=32, n_encoder_layers=1,
                         n_decoder_layers=1, n_heads=2, dim_feedforward=64, n_vae_encoder_layers=1, latent_dim=8,
                         seed=3, log_every=1)
    out = tmp_path_factory.mktemp("rollout_act") / "act"
    train_act(root, "demogate/rollout_test", [0], cfg, out)
    return out, replace(spec, max_duration_s=1.0, seed=91)


def test_act_blocking_queries_once_per_n_action_steps_frames(tiny_act):
    policy_dir, spec = tiny_act
    source = ACTActionSource(policy_dir, execution="blocking")
    assert set(source.cameras) == {"scene", "wrist"}
    result = run_trial(spec, source)
    assert result.frames == int(round(spec.max_duration_s * FPS)) + 1
    assert result.policy_queries == math.ceil(result.frames / 4)
    # Only the frames the policy predicts from are rendered; skipping the others changes nothing.
    assert result.rendered == result.policy_queries
    every_frame = run_trial(spec, ACTActionSource(policy_dir, execution="blocking", skip_unused_frames=False))
    assert every_frame.rendered == every_frame.frames == result.frames
    np.testing.assert_array_equal(every_frame.proposals, result.proposals)
    assert np.all(np.isfinite(result.proposals)) and result.proposals.shape[1] == 8
    # The next trial starts from an empty queue, with its own count.
    again = run_trial(spec, source)
    assert again.policy_queries == result.policy_queries
    np.testing.assert_array_equal(again.proposals, result.proposals)


def test_act_temporal_ensemble_queries_every_frame(tiny_act):
    policy_dir, spec = tiny_act
    source = ACTActionSource(policy_dir, execution="temporal_ensemble")
    assert source.n_action_steps == 1
    result = run_trial(spec, source)
    assert result.policy_queries == result.frames == result.rendered
    assert np.all(np.isfinite(result.proposals)) and result.failure in {f.value for f in TaskFailure}
    blocking = run_trial(spec, ACTActionSource(policy_dir, execution="blocking"))
    # Averaging overlapping chunks changes what is proposed after the first frame.
    assert not np.allclose(result.proposals, blocking.proposals)
    with pytest.raises(ValueError, match="execution"):
        ACTActionSource(policy_dir, execution="async")
    with pytest.raises(ValueError, match="trained on"):
        run_trial(replace(spec, image_height=IMG + 8), ACTActionSource(policy_dir))
