"""Clock defects: stuck stamps, clock jumps told apart from drops and pauses, offsets from motion.

Every detector is shown firing on its defect and staying quiet on the clean case. Motion is
synthetic here (reach-like moves at random times) so the true offsets are exact; the stage
tests measure the same code against capture_sim's ground truth.
"""

import numpy as np
import pytest

from demogate import clock_sync as cs


def reaches(rng, duration_s=12.0, rate_hz=100.0):
    """A 3D path of minimum-jerk reaches separated by pauses, sampled at ``rate_hz``."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    pos = np.zeros((len(t), 3))
    start = 0.3
    while start < duration_s - 1.0:
        length = rng.uniform(0.4, 1.2)
        step = rng.normal(0.0, 0.1, 3)
        s = np.clip((t - start) / length, 0.0, 1.0)
        pos += step * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)[:, None]
        start += length + rng.uniform(0.1, 0.8)
    return t, pos


def grid(n, period, drops=(), jitter=0.0, rng=None):
    seq = np.array([i for i in range(n) if i not in set(drops)])
    t = seq * period + (rng.uniform(-jitter, jitter, len(seq)) if jitter else 0.0)
    return seq, t


# ---------------------------------------------------------------------------------------- stamps


def test_stuck_stamps_fire_on_a_repeated_event_time_and_not_on_a_clean_stream():
    seq = np.arange(8)
    t = seq * 0.01
    assert not cs.stuck_stamps(seq, t).any()
    t[3:6] = t[2]  # the clock stuck for three samples; the first of the run was genuine
    assert cs.stuck_stamps(seq, t).tolist() == [False, False, False, True, True, True, False, False]


def test_drops_leave_the_grid_intact_and_raise_nothing():
    rng = np.random.default_rng(0)
    seq, t = grid(400, 0.05, drops=[*range(20, 35), 50, 51, 90], jitter=0.001, rng=rng)
    review = cs.review_stamps(seq, t, t + 0.04 + rng.exponential(0.012, len(t)), 0.05)
    assert review.steps == [] and not review.bad.any()


@pytest.mark.parametrize("step", [0.25, -0.15, 0.03])
def test_a_clock_jump_is_found_at_its_sample_with_its_size(step):
    rng = np.random.default_rng(1)
    seq, t = grid(400, 0.05, drops=[*range(100, 112), 250], jitter=0.001, rng=rng)
    arrival = t + 0.04 + rng.exponential(0.012, len(t))  # the host keeps receiving on time
    t = t + np.where(seq >= 200, step, 0.0)
    review = cs.review_stamps(seq, t, arrival, 0.05)
    assert len(review.steps) == 1, review.steps
    jump = review.steps[0]
    assert jump.kind == "clock_jump" and jump.seq == 200 and abs(jump.step_s - step) < 0.003
    fixed, u = cs.remove_clock_jumps(seq, t, review.steps)
    assert np.abs(fixed - seq * 0.05).max() < 0.0012 and (u[seq >= 200] > 0).all() and (u[seq < 200] == 0).all()


def test_a_jump_hidden_in_a_drop_is_still_a_jump():
    seq, t = grid(300, 0.01, drops=range(100, 130))
    t = t + np.where(seq >= 130, 0.2, 0.0)
    review = cs.review_stamps(seq, t, seq * 0.01 + 0.002, 0.01)
    assert [(s.seq, s.kind) for s in review.steps] == [(130, "clock_jump")]


def test_a_source_pause_shows_in_arrivals_too_and_is_not_a_clock_jump():
    seq = np.arange(300)
    t = seq * 0.02 + np.where(seq >= 150, 0.2, 0.0)  # the sender stopped for 200 ms, numbering nothing
    review = cs.review_stamps(seq, t, t + 0.0003, 0.02)
    assert [(s.seq, s.kind) for s in review.steps] == [(150, "source_pause")]
    fixed, _ = cs.remove_clock_jumps(seq, t, review.steps)
    assert np.array_equal(fixed, t)  # a pause is a gap in the data, never undone


def test_a_lone_bad_stamp_is_distrusted_but_is_no_step():
    seq = np.arange(200)
    t = seq * 0.01
    t[77] += 0.05
    review = cs.review_stamps(seq, t, t + 0.001, 0.01)
    assert review.steps == [] and np.flatnonzero(review.bad).tolist() == [77]


# ---------------------------------------------------------------------------------------- motion


def test_speed_ignores_motion_while_the_gate_is_open():
    t = np.arange(5) * 0.1
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    s = cs.speed_signal(t, x, engaged=np.array([True, True, False, True, True]))
    np.testing.assert_allclose(s.value, [10.0, 0.0, 0.0, 10.0])


@pytest.mark.parametrize("offset", [0.0, 0.333, -0.12])
def test_cross_correlation_recovers_a_clock_offset_between_two_views_of_one_motion(offset):
    rng = np.random.default_rng(2)
    t, pos = reaches(rng)
    partner = cs.speed_signal(t, pos)
    # The other stream: slower (20 Hz), noisy, scaled and stamped `offset` late.
    t20 = t[::5]
    view = 37.0 * pos[::5] + rng.normal(0, 2e-3, (len(t20), 3))
    stream = cs.speed_signal(t20 + offset, view)
    est = cs.estimate_lag(partner, stream, window_s=0.6, grid_s=0.004)
    assert abs(est.lag_s - offset) < 0.01 and est.correlation > 0.9 and not est.at_edge
    assert est.sigma_s < 0.02


def test_image_motion_of_rendered_frames_follows_the_speed_that_moved_them():
    rng = np.random.default_rng(3)
    t, pos = reaches(rng, duration_s=10.0)
    t20 = t[::5]
    shift = 200 * pos[::5, 0]  # the scene slides sideways with the path (pixels, sub-pixel exact)
    cols = np.arange(96)[None, :]
    waves = [(k, rng.uniform(0, 2 * np.pi)) for k in (0.11, 0.23, 0.37)]
    image = 128 + sum(40 * np.sin(k * (cols - shift[:, None]) + phase) for k, phase in waves)
    frames = np.repeat(image[:, None, :, None], 96, axis=1).repeat(3, axis=3).clip(0, 255).astype(np.uint8)
    delay = 0.333  # seed 002's encoder delay: frames stamped a third of a second late
    motion = cs.image_motion(frames, np.arange(len(t20)), t20 + delay)
    est = cs.estimate_lag(cs.speed_signal(t, pos[:, :1]), motion, window_s=0.6, grid_s=0.004)
    assert abs(est.lag_s - delay) < 0.05 and est.correlation > 0.8  # within one frame period (50 ms)


def test_a_search_centred_on_a_rough_estimate_finds_the_offset_and_flags_one_outside_its_window():
    rng = np.random.default_rng(12)
    t, pos = reaches(rng)
    partner = cs.speed_signal(t, pos)
    stream = cs.speed_signal(t[::2] + 0.3, pos[::2] + rng.normal(0, 1e-4, (len(t[::2]), 3)))
    near = cs.estimate_lag(partner, stream, window_s=0.05, grid_s=0.004, centre_s=0.28)
    assert abs(near.lag_s - 0.3) < 0.005 and not near.at_edge and near.sigma_s < 0.01
    assert RULE.conclusive(near)
    # Searched around the wrong place, the peak sits on the window's edge: no estimate to apply.
    far = cs.estimate_lag(partner, stream, window_s=0.05, grid_s=0.004, centre_s=0.0)
    assert far.at_edge and not RULE.conclusive(far)
    assert cs.decide("s", "p", far, 0.0, 0.0, 0.005, 0.001, 0.0, 0.0, RULE).status == "inconclusive"


def _curve(lags, peaks):
    """A correlation curve (one row per jackknife replicate, all alike) with Gaussian peaks."""
    row = sum(height * np.exp(-0.5 * ((lags - at) / width) ** 2) for at, height, width in peaks)
    return cs.Correlation(lags_s=lags, corr=np.tile(row, (9, 1)), grid_s=0.004, overlap_s=10.0)


def test_a_broad_curve_picks_the_lobe_of_a_periodic_sharp_one():
    lags = 0.057 + np.arange(-12, 13) * 0.004  # +-48 ms around a rough estimate
    # The sharp signal peaks at its true lag (0.057) and, higher, at a side peak one period later.
    sharp = _curve(lags, [(0.0571, 0.80, 0.006), (0.0571 + 0.044, 0.85, 0.006)])
    alone = cs.peak_of(sharp)
    assert abs(alone.lag_s - 0.1011) < 0.002  # the side peak wins on its own
    # The broad curve of a loosely known delay, ~20 ms off, says which lobe is meant.
    broad = _curve(lags, [(0.057 - 0.020, 0.9, 0.06)])
    picked = cs.peak_of(sharp, broad)
    assert abs(picked.lag_s - 0.0571) < 0.001  # refined on the sharp curve, not pulled by the broad one
    assert picked.correlation == pytest.approx(sharp.corr[-1][np.argmin(np.abs(lags - 0.0571))])
    assert not picked.at_edge and picked.sigma_s < 0.002


@pytest.mark.parametrize("seeds", [(4, 5), (6, 7), (8, 9), (10, 11)])
def test_unrelated_motion_gives_no_clear_peak(seeds):
    # Two different sequences of reaches can line up by chance at some lag (one pair reaches a
    # correlation of 0.54 at -319 ms): neither correlation nor stability lets that through.
    a_t, a = reaches(np.random.default_rng(seeds[0]))
    b_t, b = reaches(np.random.default_rng(seeds[1]))
    est = cs.estimate_lag(cs.speed_signal(a_t, a), cs.speed_signal(b_t, b), 0.6, 0.004)
    decision = cs.decide("s", "p", est, 0.0, 0.0, 0.005, 0.001, 0.0, 0.0, RULE)
    assert decision.status == "inconclusive" and decision.correction_s == 0.0


# ---------------------------------------------------------------------------------------- decide


def _estimate(lag, sigma=0.002, rho=0.9):
    return cs.LagEstimate(lag_s=lag, sigma_s=sigma, correlation=rho, at_edge=False, overlap_s=10.0)


RULE = cs.SyncRule(min_correlation=0.6, significance_z=3.0, max_sigma_s=0.04)


def test_a_significant_offset_is_applied_with_its_uncertainty():
    d = cs.decide("camera.scene", "joint_state", _estimate(0.335), 0.0, 0.0, 0.025, 0.0024, 0.0, 0.0003, RULE)
    assert d.status == "applied" and d.correction_s == pytest.approx(0.335)
    assert d.uncertainty_s == pytest.approx(3 * 0.002 + 0.0003)


def test_a_small_offset_leaves_the_probe_standing():
    d = cs.decide("camera.scene", "joint_state", _estimate(0.012, sigma=0.01), 0.0, 0.0, 0.025, 0.0024, 0.0, 0.0, RULE)
    assert d.status == "not_significant" and d.correction_s == 0.0 and d.uncertainty_s == 0.0024


def test_a_known_processing_delay_is_not_mistaken_for_an_offset():
    # joint motion trails the sent targets by the controller's ~80 ms: that is physics, not a clock error.
    d = cs.decide("joint_state", "action.sent", _estimate(0.095), 0.082, 0.030, 0.01, 0.0003, 0.0, 0.0, RULE)
    assert d.status == "not_significant" and d.estimate_s == pytest.approx(0.013)


def test_a_follower_moves_with_its_corrected_partner():
    d = cs.decide("camera.scene", "joint_state", _estimate(0.004), 0.0, 0.0, 0.025, 0.0024, 0.2, 0.01, RULE)
    assert d.status == "not_significant" and d.correction_s == pytest.approx(0.2)


@pytest.mark.parametrize("estimate,why", [(None, "unavailable"), (_estimate(0.3, rho=0.2), "inconclusive")])
def test_no_evidence_applies_nothing(estimate, why):
    d = cs.decide("s", "p", estimate, 0.0, 0.0, 0.025, 0.0024, 0.0, 0.0, RULE, "video unreadable")
    assert d.status == why and d.correction_s == 0.0 and d.uncertainty_s == 0.0024
