"""Which gate fails each injected defect class, with which verdict and reason: the corruption suite's table.

One table serves the test that checks it against a real run of ``experiment=faults``
(tests/stages/test_corruption_suite.py) and the release report that prints it. The gate is the
first that decides in seed 000's diagnosis order; later gates may add findings of their own.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.common import Verdict


@dataclass(frozen=True)
class Detection:
    defect: str  # a FaultSpec kind, or a scripted scenario for the classes that are not stream faults
    gate: str  # ingest, A, B, C or D
    verdict: Verdict | None  # None: the stage refuses the input outright
    reason: str
    injected_by: str  # how the suite produces the defect


DETECTIONS: tuple[Detection, ...] = (
    Detection("nan", "ingest", Verdict.QUARANTINE, "non_finite", "capture.faults"),
    Detection("inf", "ingest", Verdict.QUARANTINE, "non_finite", "capture.faults"),
    Detection("unit_error", "ingest", Verdict.QUARANTINE, "value_out_of_range", "capture.faults"),
    Detection("timestamp_duplicate", "ingest", Verdict.QUARANTINE, "event_time_repeated", "capture.faults"),
    Detection("missing_modality", "ingest", Verdict.CONDITIONAL, "missing_modality", "capture.faults"),
    Detection("truncated_video", "ingest", None, "video_file", "capture.faults (refused: a structural defect)"),
    Detection("sign_flip", "A", Verdict.REJECT, "mapping_mismatch", "capture.faults"),
    Detection("channel_permutation", "A", Verdict.REJECT, "ik_target_mismatch", "capture.faults"),
    Detection("clock_offset", "B", Verdict.QUARANTINE, "arrival_before_event", "capture.faults"),
    Detection("reorder", "B", Verdict.QUARANTINE, "reordered_delivery", "capture.faults"),
    Detection("clock_jump", "D", Verdict.REJECT, "clock_jump", "capture.faults"),
    Detection("frame_drop", "D", Verdict.QUARANTINE, "long_gap", "capture.faults"),
    Detection("teleport", "D", Verdict.QUARANTINE, "teleport_native_rate", "capture.faults"),
    Detection("velocity_spike", "D", Verdict.QUARANTINE, "impossible_velocity_native_rate", "capture.faults"),
    Detection("frozen", "D", Verdict.QUARANTINE, "frozen_stream", "capture.faults"),
    Detection("calibration_drift", "C", Verdict.QUARANTINE, "closing_probe_failed",
              "capture.calibration.mount.loose_blocks"),
    Detection("stop_inside_success", "C", Verdict.REJECT, "stop_hidden_in_success",
              "capture.scenarios protective_stop_at_s"),
)

STREAM_FAULTS = {d.defect: d for d in DETECTIONS if d.injected_by == "capture.faults"}
