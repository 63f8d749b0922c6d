"""Resampling onto the master timeline: values, ages, pad and interpolation marks, no future frames."""

import numpy as np

from demogate.timeline import (
    repeated_mask,
    resample_frame_hold,
    resample_hold,
    resample_linear,
    resample_linear_and_slerp,
    resample_slerp,
    slerp,
)


def test_linear_interpolation_marks_interpolated_and_pad():
    t = np.array([0.0, 1.0, 2.0])
    r = resample_linear(t, np.array([0.0, 10.0, 20.0]), np.array([-0.5, 0.0, 0.25, 2.0, 2.5]))
    np.testing.assert_allclose(r.values[1:4, 0], [0.0, 2.5, 20.0])
    assert r.pad.tolist() == [True, False, False, False, True]
    assert r.interpolated.tolist() == [False, False, True, False, False]
    assert np.isnan(r.values[0, 0]) and np.isnan(r.values[4, 0])
    # The age is that of the older bracketing sample; an interpolated value names both samples it used.
    np.testing.assert_allclose(r.age[1:4], [0.0, 0.25, 0.0])
    assert r.index.tolist() == [-1, 0, 0, 2, -1] and r.neighbour.tolist() == [-1, 0, 1, 2, -1]


def test_exact_hits_return_the_sample_itself():
    t = np.array([0.0, 0.1, 0.3])
    values = np.array([[1.0, 2.0], [np.pi, np.e], [5.0, 6.0]])
    r = resample_linear(t, values, t.copy())
    assert np.array_equal(r.values, values) and not r.interpolated.any()


def test_a_single_sample_has_a_value_only_at_its_own_time():
    r = resample_linear(np.array([1.0]), np.array([3.0]), np.array([0.5, 1.0, 1.5]))
    assert r.pad.tolist() == [True, False, True] and r.values[1, 0] == 3.0


def test_hold_keeps_the_command_in_force_and_reports_its_age():
    r = resample_hold(np.array([0.0, 1.0]), np.array([1.0, 2.0]), np.array([-0.1, 0.5, 1.2]))
    np.testing.assert_allclose(r.values[1:, 0], [1.0, 2.0])
    np.testing.assert_allclose(r.age[1:], [0.5, 0.2])
    assert r.pad.tolist() == [True, False, False] and np.isnan(r.values[0, 0])


def test_rotations_use_slerp_not_componentwise_lerp():
    q0 = np.array([[1.0, 0, 0, 0]])
    q1 = np.array([[np.cos(np.pi / 2), 0, 0, np.sin(np.pi / 2)]])  # 180 deg about z
    mid = slerp(q0, q1, np.array([0.5]))
    np.testing.assert_allclose(mid[0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-9)
    r = resample_slerp(np.array([0.0, 1.0]), np.vstack([q0, q1]), np.array([0.5]))
    np.testing.assert_allclose(np.linalg.norm(r.values, axis=1), 1.0)
    # A quarter of the way is a quarter of the angle (45 deg), which a normalised lerp would miss.
    quarter = slerp(q0, q1, np.array([0.25]))[0]
    assert np.isclose(2 * np.degrees(np.arccos(quarter[0])), 45.0)


def test_frame_hold_takes_the_frame_of_the_instant_and_never_a_later_one():
    frames = np.array([0.0, 0.05, 0.15, 0.20])  # the frame of 0.10 was lost
    query = np.array([0.001, 0.049, 0.10, 0.151, 0.30])
    r = resample_frame_hold(frames, query, tolerance_s=0.025)
    # 0.049 takes the frame exposed 1 ms later (within tolerance); 0.10 gets the earlier frame, not 0.15.
    assert r.index.tolist()[:4] == [0, 1, 1, 2]
    np.testing.assert_allclose(r.age[:4], [0.001, -0.001, 0.05, 0.001], atol=1e-12)
    assert r.pad.tolist() == [False, False, False, False, True]


def test_repeated_mask_flags_reused_frames():
    assert repeated_mask(np.array([0, 1, 1, 2, -1, -1])).tolist() == [False, False, True, False, False, False]


def _awkward_streams():
    """Stamps a recorder produces, and some it should not: jitter, drops, coincident stamps,
    queries on stamps, before and after the stream, between floats, and a NaN stamp sorted last."""
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.005, 0.015, 400))
    t = np.delete(t, rng.choice(len(t), 40, replace=False))
    t[100:103] = t[100]                                   # coincident stamps
    t[-3:] = t[-3]                                        # coincident stamps at the end
    on = t[rng.choice(len(t), 30)]
    q = np.concatenate([rng.uniform(t[0] - 0.1, t[-1] + 0.1, 2000), on, np.nextafter(on, np.inf),
                        np.nextafter(on, -np.inf), [t[0], t[-1], -np.inf, np.inf, t[0] - 1e-12]])
    yield t, np.sort(q)
    yield t, q                                            # unsorted queries: each search starts off the mark
    yield t[:2], np.sort(q)
    yield np.append(t, np.nan), np.sort(q)                # a NaN stamp: searchsorted orders it last
    yield t, np.append(np.sort(q), np.nan)                # a NaN query
    yield t, np.sort(q)[::8]


def test_hold_finds_what_searchsorted_finds():
    for t, q in _awkward_streams():
        np.testing.assert_array_equal(resample_hold(t, np.zeros(len(t)), q).index,
                                      np.searchsorted(t, q, side="right") - 1)


def test_bracket_is_the_first_sample_at_or_after_t_and_the_one_before():
    for t, q in _awkward_streams():
        b = resample_linear(t, np.zeros(len(t)), q)
        right = np.clip(np.searchsorted(t, q, side="left"), 1, len(t) - 1)
        np.testing.assert_array_equal(b.right, right)
        np.testing.assert_array_equal(b.left, right - 1)


