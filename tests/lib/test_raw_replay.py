"""Native-rate offline replay: non-finite values, frozen sensors, joint speed and one-sample TCP jumps."""

from __future__ import annotations

import numpy as np
import pytest

from demogate.raw_replay import first_deliveries, frozen, joint_motion, longest_repeat, non_finite
from demogate.sim.kinematics import ForwardKinematics
from schemas.streams import expected_streams

RATE = 100.0
SPECS = {s.name: s for s in expected_streams([f"j{i}" for i in range(7)], {
    "device": 100, "control": 50, "joint_state": RATE, "gripper": 10, "force": 100, "camera": 20})}


@pytest.fixture(scope="module")
def fk():
    return ForwardKinematics("panda")


def _joint_state(n=300, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    home = np.array([0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8])
    q = home + 0.2 * np.sin(2 * np.pi * 0.2 * t)[:, None] + rng.normal(0, 1e-5, (n, 7))
    return {"seq": np.arange(n), "position": q, "velocity": rng.normal(0, 2e-3, (n, 7)),
            "effort": rng.normal(0, 0.02, (n, 7))}


def test_a_clean_noisy_stream_raises_nothing(fk):
    cols = _joint_state()
    spec = SPECS["joint_state"]
    assert non_finite("joint_state", cols, spec) == []
    assert frozen("joint_state", cols, spec, 30) == []
    assert joint_motion(cols, RATE, fk, 3.0, 0.05) == []


def test_nan_and_inf_are_found_with_their_first_row():
    cols = _joint_state()
    cols["effort"][120:125, 3] = np.nan
    [finding] = non_finite("joint_state", cols, SPECS["joint_state"])
    assert (finding.field, finding.first_row, finding.rows) == ("effort", 120, 5) and "NaN" in finding.detail
    cols = _joint_state()
    cols["position"][7, 0] = np.inf
    assert [f.field for f in non_finite("joint_state", cols, SPECS["joint_state"])] == ["position"]


def test_a_column_that_declares_its_nan_may_hold_it():
    sent = {"seq": np.arange(10), "deadline": np.arange(10.0), "t_ack": np.full(10, np.nan),
            "joint_target": np.zeros((10, 7)), "gripper_target": np.zeros(10), "projection_delta": np.zeros((10, 7))}
    assert non_finite("action.sent", sent, SPECS["action.sent"]) == []


def test_a_stuck_sensor_is_frozen_and_a_short_repeat_is_not():
    cols = _joint_state()
    cols["position"][100:160] = cols["position"][100]
    [finding] = frozen("joint_state", cols, SPECS["joint_state"], 30)
    assert (finding.field, finding.first_row, finding.rows) == ("position", 100, 60)
    cols = _joint_state()
    cols["position"][100:103] = cols["position"][100]
    assert frozen("joint_state", cols, SPECS["joint_state"], 30) == []
    assert longest_repeat(np.array([1.0, 2.0, 2.0, 2.0, 3.0])) == (1, 3)


def test_command_streams_are_not_checked_for_freezing():
    held = {"seq": np.arange(50), "tcp_pos": np.zeros((50, 3)), "tcp_quat": np.tile([1.0, 0, 0, 0], (50, 1)),
            "joint_target": np.zeros((50, 7)), "gripper_target": np.zeros(50)}
    assert frozen("action.mapped", held, SPECS["action.mapped"], 5) == []  # a held command is legitimate


def test_a_one_sample_spike_is_a_teleport_and_too_fast(fk):
    cols = _joint_state()
    cols["position"][150, 0] += 0.3
    codes = {f.code: f for f in joint_motion(cols, RATE, fk, 3.0, 0.05)}
    assert set(codes) == {"impossible_velocity", "teleport"} and codes["teleport"].first_row in (149, 150)


def test_a_gap_in_seq_is_not_a_teleport(fk):
    cols = _joint_state()
    keep = np.r_[0:100, 160:300]  # 0.6 s of samples lost: the arm moved meanwhile, at a possible speed
    cols = {k: v[keep] for k, v in cols.items()}
    assert joint_motion(cols, RATE, fk, 3.0, 0.05) == []


def test_first_deliveries_sorts_by_seq_and_drops_repeats():
    cols = {"seq": np.array([0, 2, 1, 2, 3]), "v": np.array([0.0, 2.0, 1.0, 2.5, 3.0])}
    out = first_deliveries(cols)
    assert out["seq"].tolist() == [0, 1, 2, 3] and out["v"].tolist() == [0.0, 1.0, 2.0, 3.0]
