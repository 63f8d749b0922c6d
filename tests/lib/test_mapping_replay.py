"""Device replay through the mapper and the IK consistency check: quiet on a clean episode, firing on defects."""

from __future__ import annotations

import numpy as np
import pytest

from demogate.io import column_array, read_table
from demogate.mapping_replay import ik_consistency, replay_mapping
from demogate.sim.kinematics import ForwardKinematics
from demogate.sim.mapper import Mapper
from demogate.stage import load_params
from tests.helpers import edited_params

TOL_M, TOL_RAD = 1e-5, np.deg2rad(0.01)


def _record(tmp_path, faults):
    from stages.capture_sim import CaptureParams, plan_episodes, simulate_and_record

    cfg = load_params(CaptureParams, edited_params(tmp_path, lambda p: p["capture"].update(faults=faults)))
    item = plan_episodes(cfg)[0]
    simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    return tmp_path / "capture/episodes" / item["uuid"]


def _columns(episode, stream, names):
    table = read_table(episode / f"{stream}.parquet")
    return {n: column_array(table, n) for n in names}


def _check(episode):
    device = _columns(episode, "teleop.raw", ("seq", "axes", "buttons", "clutch", "mode", "tracking_confidence"))
    mapped = _columns(episode, "action.mapped", ("seq", "t_event", "raw_seq", "tcp_pos", "tcp_quat", "joint_target",
                                                  "gripper_target"))
    sent = _columns(episode, "action.sent", ("mapped_seq", "owner"))
    owner_of = dict(zip(sent["mapped_seq"].tolist(), sent["owner"].tolist()))
    owner = np.array([owner_of.get(int(s), "unsent") for s in mapped["seq"]], dtype=object)
    fk = ForwardKinematics("panda")
    replay = replay_mapping(Mapper(fk.cell, device_dt=0.01), device, mapped, owner, 0.5, TOL_M, TOL_RAD, 1e-6)
    ik = ik_consistency(fk, mapped, owner, 1e-3, np.deg2rad(0.5))
    return replay, ik


@pytest.fixture(scope="module")
def clean_episode(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("clean"), [])


def test_a_clean_episode_replays_to_float_precision(clean_episode):
    replay, ik = _check(clean_episode)
    assert replay.rows_compared > 200
    assert replay.passed(TOL_M, TOL_RAD, 1e-6) and replay.first_bad_row is None
    assert replay.max_position_error_m < 1e-8
    assert ik.first_bad_row is None and ik.max_position_error_m < 1e-3


def test_a_sign_flipped_device_axis_departs_where_it_was_injected(tmp_path):
    episode = _record(tmp_path, [{"kind": "sign_flip", "episode": 0, "stream": "teleop.raw", "field": "axes",
                                  "channel": 1, "at_s": 3.0}])
    replay, ik = _check(episode)
    assert not replay.passed(TOL_M, TOL_RAD, 1e-6)
    t = column_array(read_table(episode / "action.mapped.parquet"), "t_event")
    assert t[replay.first_bad_row] - t[0] >= 3.0 - 0.05  # nothing before the onset
    assert ik.first_bad_row is None  # the recorded target and its joints still agree with each other


def test_a_permuted_target_quaternion_breaks_ik_consistency(tmp_path):
    episode = _record(tmp_path, [{"kind": "channel_permutation", "episode": 0, "stream": "action.mapped",
                                  "field": "tcp_quat", "channels": [0, 1, 3, 2], "at_s": 0.0}])
    _replay, ik = _check(episode)
    assert ik.first_bad_row is not None and np.rad2deg(ik.max_rotation_error_rad) > 30


def test_a_unit_error_on_the_joint_solution_breaks_ik_consistency(tmp_path):
    episode = _record(tmp_path, [{"kind": "unit_error", "episode": 0, "stream": "action.mapped",
                                  "field": "joint_target", "scale": 57.29578, "at_s": 4.0, "duration_s": 0.5}])
    _replay, ik = _check(episode)
    assert ik.first_bad_row is not None
