"""Trajectory quality, gripper anomalies and shadow discontinuities: each measure on its defect and on a clean case."""

import numpy as np
import pytest

from demogate import trajectory_qa as tq

RATE = 100.0


def _line(seconds=4.0, speed_m_s=0.1):
    t = np.arange(0, seconds, 1 / RATE)
    return t, np.column_stack([speed_m_s * t, np.zeros_like(t), np.full_like(t, 0.3)])


def _tremor(t, amplitude_m, hz):
    return np.column_stack([np.zeros_like(t), amplitude_m * np.sin(2 * np.pi * hz * t), np.zeros_like(t)])


def test_straight_motion_is_straight_and_tremor_is_not():
    t, pos = _line()
    clean, windows = tq.local_straightness(pos, RATE, 0.25, 0.005)
    assert clean > 0.999 and windows == 16
    shaky, _ = tq.local_straightness(pos + _tremor(t, 0.004, 8.0), RATE, 0.25, 0.005)
    assert shaky < 0.8


def test_straightness_ignores_holds():
    rng = np.random.default_rng(0)
    pos = np.full((400, 3), 0.3) + rng.normal(0, 0.0003, (400, 3))  # a still TCP with sensor noise
    straightness, windows = tq.local_straightness(pos, RATE, 0.25, 0.005)
    assert windows == 0 and np.isnan(straightness)


def test_high_frequency_rms_sees_tremor_not_slow_motion():
    t = np.arange(0, 10, 1 / RATE)
    slow = np.column_stack([0.1 * np.sin(2 * np.pi * 0.3 * t), 0.05 * np.cos(2 * np.pi * 0.2 * t), 0.3 + 0 * t])
    # 100 mm of slow motion cut off mid-swing at both ends leaks a little at the edges, far below 1 mm.
    assert tq.high_frequency_rms(slow, RATE, 2.0) < 2e-4
    shaky = slow + _tremor(t, 0.002, 10.0)
    # A sine of amplitude A has RMS A / sqrt(2); the high-pass keeps all of it at 5x the cutoff.
    assert tq.high_frequency_rms(shaky, RATE, 2.0) == pytest.approx(0.002 / np.sqrt(2), rel=0.05)


def test_high_frequency_rms_of_a_too_short_path_is_unknown():
    assert np.isnan(tq.high_frequency_rms(np.zeros((10, 3)), RATE, 2.0))


def test_lost_samples_are_bridged_on_the_sequence_grid():
    seq = np.array([0, 1, 2, 5, 6])
    values = np.array([[0.0], [1.0], [2.0], [5.0], [6.0]])
    np.testing.assert_allclose(tq.on_seq_grid(seq, values)[:, 0], np.arange(7.0))
    np.testing.assert_array_equal(tq.on_seq_grid(np.arange(3), values[:3]), values[:3])  # no gap: unchanged


def test_width_outside_the_gripper_range():
    width = np.array([0.0, 0.04, 0.0805, 0.095, -0.004, np.nan])
    np.testing.assert_array_equal(tq.width_out_of_range(width, 0.08, 0.002), [3, 4])
    assert tq.width_out_of_range(width[:3], 0.08, 0.002).size == 0


def _command(t, closes_at, opens_at):
    """Closed-fraction command ramped at the mapper's 4/s, closed between the two times."""
    up = np.clip((t - closes_at) * 4.0, 0, 1)
    down = np.clip((t - opens_at) * 4.0, 0, 1)
    return up - down


def test_gripper_edges_with_hysteresis():
    t = np.arange(0, 10, 0.02)
    edges = tq.gripper_edges(t, _command(t, 2.0, 7.0))
    assert [(e.direction, round(e.t, 2)) for e in edges] == [("close", 2.2), ("open", 7.2)]
    hovering = 0.5 + 0.2 * np.sin(t)  # stays inside the hysteresis band: no edge
    assert tq.gripper_edges(t, hovering) == []


def test_a_followed_command_is_quiet_and_a_held_width_is_stuck():
    t = np.arange(0, 10, 0.02)
    edges = tq.gripper_edges(t, _command(t, 2.0, 7.0))
    t_width = np.arange(0, 10, 0.1)
    closed = (t_width > 2.3) & (t_width < 7.3)
    following = np.where(closed, 0.02, 0.08)
    assert tq.unfollowed_edges(edges, t_width, following, 1.0, 0.005) == []
    held = np.full_like(t_width, 0.08) + np.random.default_rng(1).normal(0, 1e-4, t_width.size)
    stuck = tq.unfollowed_edges(edges, t_width, held, 1.0, 0.005)
    assert [e.direction for e in stuck] == ["close", "open"]
    late = np.where((t_width > 4.0) & (t_width < 7.3), 0.02, 0.08)  # closes 1.8 s after the command
    assert [e.direction for e in tq.unfollowed_edges(edges, t_width, late, 1.0, 0.005)] == ["close"]


def test_an_edge_without_measurements_is_not_judged():
    edges = [tq.GripperEdge(0, 5.0, "close")]
    t_width = np.array([1.0, 2.0, 9.0])  # nothing inside the budget after the command
    assert tq.unfollowed_edges(edges, t_width, np.full(3, 0.08), 1.0, 0.005) == []


def test_chattering_fills_a_window_and_a_regrasp_does_not():
    t = np.arange(0, 10, 0.02)
    chatter = ((t > 3.0) & (t < 4.5) & (np.floor((t - 3.0) / 0.25) % 2 == 0)).astype(float)
    count, at = tq.busiest_window(tq.gripper_edges(t, chatter), 2.0)
    assert count >= 6 and 3.0 <= at < 3.1
    regrasp = _command(t, 2.0, 3.0) + _command(t, 3.8, 8.0)
    count, _ = tq.busiest_window(tq.gripper_edges(t, regrasp), 2.0)
    assert count == 3


def test_step_speed_takes_time_from_seq():
    q = np.array([[0.0], [0.01], [0.03]])
    np.testing.assert_allclose(tq.step_speed(q, np.array([0, 1, 3]), 50.0)[:, 0], [0.5, 0.5])


def test_transition_jump_is_quiet_on_steady_motion_and_sees_a_bump():
    t, pos = _line(2.0, 0.2)
    assert tq.transition_jump(pos, 100) < 1e-9
    bumped = pos.copy()
    bumped[100:, 1] += 0.02
    assert tq.transition_jump(bumped, 100) == pytest.approx(0.02, rel=1e-6)
    # A bump a cycle after the transition (a mapper applying the new mode late) is still at the transition.
    assert tq.transition_jump(bumped, 99) == pytest.approx(0.02, rel=1e-6)


def test_transition_jumps_skip_transitions_outside_the_stream():
    t, pos = _line(2.0, 0.2)
    jumps = tq.transition_jumps(pos, t, [("start", 0.0), ("mode coarse->fine", 1.0), ("after", 5.0)])
    assert [j.name for j in jumps] == ["mode coarse->fine"] and jumps[0].row == 100
