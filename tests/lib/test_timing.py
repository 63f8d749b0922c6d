"""demogate.timing: spans add up inside a recording and cost nothing outside one."""

from __future__ import annotations

import time

from demogate.timing import recording, span


def test_spans_of_one_name_add_up_inside_a_recording():
    with recording() as timings:
        for _ in range(2):
            with span("video_encode"):
                time.sleep(0.02)
        with span("simulate_render"):
            time.sleep(0.01)
        summary = timings.summary()
    assert summary["video_encode_s"] >= 0.04 and summary["simulate_render_s"] >= 0.01
    assert summary["total_s"] >= summary["video_encode_s"] + summary["simulate_render_s"]


def test_a_span_outside_a_recording_records_nothing_and_a_failing_block_still_counts():
    with span("video_encode"):
        pass
    with recording() as timings:
        try:
            with span("video_encode"):
                raise ValueError("encoder failed")
        except ValueError:
            pass
    assert set(timings.summary()) == {"total_s", "video_encode_s"}
    with recording() as fresh:
        pass
    assert fresh.summary().keys() == {"total_s"}
