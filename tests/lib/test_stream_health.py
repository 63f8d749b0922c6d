"""Stream health (seed 000 section 1.1): drops from seq, duplicates, reorders, inter-arrival tail."""

import numpy as np
import pytest

from demogate.stream_health import (
    drop_ranges,
    duplicate_seq,
    reordered_seq,
    runs,
    stream_health,
    timestamp_health,
)


def test_drops_are_the_gaps_in_seq_and_a_clean_stream_has_none():
    assert drop_ranges(np.arange(10)) == []
    assert drop_ranges(np.array([0, 1, 4, 5, 5, 6, 9])) == [(2, 3), (7, 8)]


def test_runs_group_consecutive_numbers():
    assert runs(np.array([3, 4, 5, 9, 11, 12])) == [(3, 5), (9, 9), (11, 12)] and runs(np.array([], int)) == []


def test_duplicates_are_extra_deliveries_of_one_number():
    assert duplicate_seq(np.arange(5)).tolist() == []
    assert duplicate_seq(np.array([0, 1, 1, 2, 3, 3, 3])).tolist() == [1, 3, 3]


def test_a_sample_overtaken_by_a_later_one_is_reordered():
    seq = np.arange(6)
    arrival = seq * 0.05 + 0.04
    assert reordered_seq(seq, arrival).tolist() == []
    arrival[2] += 0.08  # arrives after sample 3 (and 4): it was overtaken
    arrival[4] += 0.01  # late, but nothing with a higher number came before it
    assert reordered_seq(seq, arrival).tolist() == [2]


def test_a_duplicate_counts_at_its_first_arrival_and_is_no_reorder():
    seq = np.array([0, 1, 1, 2])
    arrival = np.array([0.0, 0.1, 0.25, 0.2])  # the second copy of 1 comes after 2: still no reorder
    assert reordered_seq(seq, arrival).tolist() == []


def test_health_reports_the_tail_not_just_the_mean():
    rng = np.random.default_rng(0)
    seq = np.array([i for i in range(400) if not 100 <= i < 110])
    t_event = seq * 0.05
    arrival = t_event + 0.03 + rng.exponential(0.003, len(seq))
    h = stream_health(seq, arrival, t_event, 20.0, stuck_seq=np.zeros(0, int), bad_stamps=0, steps=[],
                      latency=arrival - t_event)
    assert abs(h.inter_arrival_p50_s - 0.05) < 0.005 and h.inter_arrival_p99_s > h.inter_arrival_p95_s
    assert abs(h.max_arrival_gap_s - 0.55) < 0.02 and abs(h.max_event_gap_s - 0.55) < 1e-9
    assert h.drops == 10 and h.drop_ranges == [[100, 109]] and h.duplicates == 0 and h.reorders == 0
    assert h.arrived_before_event == 0 and 0.03 < h.latency_p50_s < h.latency_p95_s


def test_events_stamped_after_their_arrival_betray_an_uncorrected_delay():
    seq = np.arange(50)
    t_true = seq * 0.05
    arrival = t_true + 0.05
    stamped = t_true + 0.333  # seed 002: the encoder stamps a third of a second late
    h = stream_health(seq, arrival, stamped, 20.0, np.zeros(0, int), 0, [], arrival - stamped)
    assert h.arrived_before_event == 50


# ------------------------------------------------------------------------------------------------
# Event-time-only streams (imported recordings: no seq, no arrival)
# ------------------------------------------------------------------------------------------------


def test_timestamp_health_reads_drops_duplicates_and_reversals_from_event_times():
    period = 1 / 30
    t = np.arange(40) * period
    t = np.delete(t, [10, 11, 25])          # three frames lost: gaps of 3 and 2 periods
    t = np.insert(t, 5, t[5])               # one stamp repeated
    t[30], t[31] = t[31], t[30]             # two rows reversed
    h = timestamp_health(t, 30.0)
    assert h.basis == "t_event"
    assert h.drops == 3 and len(h.drop_ranges) == 2
    assert h.duplicates == 1 and h.duplicate_seq == [6]
    assert h.reorders == 1
    assert h.inter_arrival_p50_s is None and h.latency_p50_s is None  # unknown without arrivals, not zero
    assert h.max_event_gap_s == pytest.approx(3 * period)


def test_timestamp_health_of_a_clean_grid_is_quiet():
    h = timestamp_health(np.arange(100) / 30.0, 30.0)
    assert (h.drops, h.duplicates, h.reorders, h.drop_ranges) == (0, 0, 0, [])
    assert h.samples == 100 and h.max_event_gap_s == pytest.approx(1 / 30)
