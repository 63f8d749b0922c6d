"""Fault-injection contract: one deliberately injected defect, and the record of where it landed.

A detector can only be tested against defects whose place is known by construction, so a
fault plan names the episode, stream, field, onset and knobs of every defect, and the
recorder writes an :class:`InjectionRecord` for each one beside the raw session. The
records are ground truth: no pipeline stage may read them, only tests and benchmarks.

Every knob is validated against the kind it belongs to. A knob given to a kind that
ignores it is an error, not a no-op, because a plan that silently injects less than it
says makes every detector look better than it is.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator

from schemas.common import StrictModel
from schemas.raw import TIME_COLUMNS, ColumnSpec
from schemas.streams import CAMERAS, expected_streams

FAULT_LOG_SCHEMA = "demogate.fault_log/1"

FaultKind = Literal[
    "nan", "inf", "unit_error", "sign_flip", "channel_permutation", "teleport", "velocity_spike", "frozen",
    "timestamp_duplicate", "clock_offset", "clock_jump", "frame_drop", "reorder",
    "truncated_video", "missing_modality",
]
# Kinds that rewrite one value column of a stream table.
VALUE_KINDS = frozenset({"nan", "inf", "unit_error", "sign_flip", "channel_permutation", "teleport",
                         "velocity_spike", "frozen"})
# Kinds that rewrite a stream's timing (stamps, arrival order, which rows exist), not its values.
TIMING_KINDS = frozenset({"timestamp_duplicate", "clock_offset", "clock_jump", "frame_drop", "reorder"})
# Timing kinds that need a bounded window: unbounded, a drop is a missing modality and a reorder a delay.
WINDOWED_KINDS = frozenset({"timestamp_duplicate", "frame_drop", "reorder"})
# Kinds that only make sense on a float column: the others would change its dtype or mean nothing.
FLOAT_KINDS = VALUE_KINDS - {"frozen"}
# Kinds that act on a whole camera file rather than on rows, so they have no onset or window.
FILE_KINDS = frozenset({"truncated_video", "missing_modality"})
CAMERA_STREAMS = tuple(f"camera.{name}" for name in CAMERAS)


def _stream_columns(n_joints: int) -> dict[str, dict[str, ColumnSpec]]:
    # Rates do not change the columns; a defaultdict keeps this valid when a stream gains a rate key.
    rates = defaultdict(lambda: 1.0)
    return {s.name: s.columns for s in expected_streams([f"j{i}" for i in range(n_joints)], rates)}


# The stream dictionary is the single source of stream and column names. Joint columns take their
# width from the robot, so a width is only known here when it does not change with the joint count.
STREAM_COLUMNS = _stream_columns(1)
_COLUMNS_7 = _stream_columns(7)
STREAM_NAMES = tuple(STREAM_COLUMNS)
FIXED_WIDTH: dict[tuple[str, str], int] = {
    (stream, name): spec.width
    for stream, cols in STREAM_COLUMNS.items()
    for name, spec in cols.items()
    if _COLUMNS_7[stream][name].width == spec.width
}

# Which knobs each kind reads; "required" ones must be set, "optional" ones may be.
_KNOBS: dict[str, dict[str, tuple[str, ...]]] = {
    "scale": {"required": ("unit_error",), "optional": ()},
    "channel": {"required": ("sign_flip", "teleport", "velocity_spike"), "optional": ("nan", "inf", "unit_error")},
    "channels": {"required": ("channel_permutation",), "optional": ()},
    "offset": {"required": ("teleport", "velocity_spike"), "optional": ()},
    "shift_s": {"required": ("clock_offset", "clock_jump"), "optional": ()},
    "keep_fraction": {"required": ("truncated_video",), "optional": ()},
}


def _knob_applies(knob: str, value: Any, info: ValidationInfo) -> bool:
    """Enforce required/forbidden for a knob; True when the value is set and needs its range checked."""
    kind = info.data.get("kind")
    if kind is None:  # kind itself failed validation and already carries the error
        return False
    rule = _KNOBS[knob]
    if value is None:
        if kind in rule["required"]:
            raise ValueError(f"{knob} is required for kind {kind!r}")
        return False
    if kind not in rule["required"] + rule["optional"]:
        raise ValueError(f"{knob} is not used by kind {kind!r}; remove it")
    return True


class FaultSpec(StrictModel):
    """One injected defect: where (episode, stream, field, true-time window) and how (kind + knobs)."""

    kind: FaultKind
    episode: int = Field(ge=0, description="position of the episode in the session plan")
    stream: str = Field(description="stream name from the stream dictionary, e.g. 'joint_state'")
    field: str | None = Field(
        default=None, validate_default=True,
        description="value column the fault rewrites; required for value faults, None otherwise",
    )
    at_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False, validate_default=True,
                        description="true episode time of onset, s")
    duration_s: float | None = Field(default=None, gt=0.0, allow_inf_nan=False, validate_default=True,
                                     description="window length, s; None: until the end of the episode")
    scale: float | None = Field(default=None, validate_default=True,
                                description="unit_error factor, e.g. 1000 (m->mm) or 57.2958 (rad->deg)")
    channel: int | None = Field(default=None, validate_default=True,
                                description="component of a vector field; None: all components where allowed")
    channels: list[int] | None = Field(default=None, validate_default=True,
                                       description="channel_permutation: new[:, i] = old[:, channels[i]]")
    offset: float | None = Field(default=None, validate_default=True,
                                 description="teleport jump added to one channel, in the field's unit")
    keep_fraction: float | None = Field(default=None, validate_default=True,
                                        description="truncated_video: fraction of the file's bytes kept")
    shift_s: float | None = Field(default=None, validate_default=True,
                                  description="clock_offset / clock_jump: seconds added to the stamps, "
                                              "e.g. 0.333 for seed 002's encoder delay")

    @field_validator("stream")
    @classmethod
    def _known_stream(cls, v: str, info: ValidationInfo) -> str:
        if v not in STREAM_COLUMNS:
            raise ValueError(f"unknown stream {v!r}; known streams: {', '.join(STREAM_NAMES)}")
        kind = info.data.get("kind")
        if kind in FILE_KINDS and v not in CAMERA_STREAMS:
            raise ValueError(f"kind {kind!r} acts on a camera video; stream must be one of {CAMERA_STREAMS}")
        return v

    @field_validator("field")
    @classmethod
    def _field_matches_kind(cls, v: str | None, info: ValidationInfo) -> str | None:
        kind, stream = info.data.get("kind"), info.data.get("stream")
        if kind is None:
            return v
        if kind not in VALUE_KINDS:
            if v is not None:
                # Timing kinds act on the time columns and row set; the file kinds on the whole video.
                raise ValueError(f"field must be omitted for kind {kind!r}, got {v!r}")
            return v
        if v is None:
            raise ValueError(f"field is required for value fault kind {kind!r}")
        if stream is None:  # stream failed validation; its own error says why
            return v
        columns = STREAM_COLUMNS[stream]
        if v in TIME_COLUMNS:
            raise ValueError(f"field {v!r} is a time column; use a timing kind ({', '.join(sorted(TIMING_KINDS))})")
        if v not in columns:
            raise ValueError(f"stream {stream!r} has no column {v!r}; value columns: {', '.join(columns)}")
        if kind in FLOAT_KINDS and columns[v].dtype != "float64":
            raise ValueError(f"kind {kind!r} needs a float64 column; {stream}.{v} is {columns[v].dtype}")
        return v

    @field_validator("at_s")
    @classmethod
    def _file_kinds_have_no_onset(cls, v: float, info: ValidationInfo) -> float:
        kind = info.data.get("kind")
        if kind in FILE_KINDS and v != 0.0:
            raise ValueError(f"kind {kind!r} acts on the whole file; at_s must be 0, got {v}")
        return v

    @field_validator("duration_s")
    @classmethod
    def _file_kinds_have_no_window(cls, v: float | None, info: ValidationInfo) -> float | None:
        kind = info.data.get("kind")
        if kind in FILE_KINDS and v is not None:
            raise ValueError(f"kind {kind!r} acts on the whole file; duration_s must be omitted")
        return v

    @field_validator("duration_s")
    @classmethod
    def _windows_fit_the_kind(cls, v: float | None, info: ValidationInfo) -> float | None:
        kind = info.data.get("kind")
        if kind in WINDOWED_KINDS and v is None:
            raise ValueError(f"kind {kind!r} needs a bounded window; set duration_s")
        if kind == "clock_jump" and v is not None:
            raise ValueError("a clock_jump is a step that persists; duration_s must be omitted")
        return v

    @field_validator("scale")
    @classmethod
    def _scale_range(cls, v: float | None, info: ValidationInfo) -> float | None:
        if _knob_applies("scale", v, info):
            if not math.isfinite(v) or v <= 0.0:
                raise ValueError(f"scale must be finite and > 0 (a sign error is 'sign_flip'), got {v}")
            if v == 1.0:
                raise ValueError("scale 1 injects no defect")
        return v

    @field_validator("channel")
    @classmethod
    def _channel_range(cls, v: int | None, info: ValidationInfo) -> int | None:
        if _knob_applies("channel", v, info):
            if v < 0:
                raise ValueError(f"channel must be >= 0, got {v}")
            width = FIXED_WIDTH.get((info.data.get("stream"), info.data.get("field")))
            if width is not None and v >= width:
                raise ValueError(f"channel {v} out of range: {info.data['stream']}.{info.data['field']} "
                                 f"has {width} component(s)")
        return v

    @field_validator("channels")
    @classmethod
    def _channels_is_permutation(cls, v: list[int] | None, info: ValidationInfo) -> list[int] | None:
        if _knob_applies("channels", v, info):
            if sorted(v) != list(range(len(v))):
                raise ValueError(f"channels must be a permutation of 0..{len(v) - 1}, got {v}")
            if v == sorted(v):
                # The norm-preserving defect of seed 003 only exists if some component moves.
                raise ValueError(f"channels {v} is the identity and injects no defect")
            width = FIXED_WIDTH.get((info.data.get("stream"), info.data.get("field")))
            if width is not None and len(v) != width:
                raise ValueError(f"channels has {len(v)} entries but {info.data['stream']}.{info.data['field']} "
                                 f"has {width} components")
        return v

    @field_validator("offset")
    @classmethod
    def _offset_range(cls, v: float | None, info: ValidationInfo) -> float | None:
        if _knob_applies("offset", v, info):
            if not math.isfinite(v) or v == 0.0:
                raise ValueError(f"offset must be finite and non-zero, got {v}")
        return v

    @field_validator("shift_s")
    @classmethod
    def _shift_range(cls, v: float | None, info: ValidationInfo) -> float | None:
        if _knob_applies("shift_s", v, info):
            if not math.isfinite(v) or v == 0.0 or abs(v) > 60.0:
                raise ValueError(f"shift_s must be finite, non-zero and within 60 s, got {v}")
        return v

    @field_validator("keep_fraction")
    @classmethod
    def _keep_fraction_range(cls, v: float | None, info: ValidationInfo) -> float | None:
        if _knob_applies("keep_fraction", v, info):
            if not 0.0 < v < 1.0:
                raise ValueError(f"keep_fraction must be in (0, 1), got {v}")
        return v

    def params(self) -> dict[str, Any]:
        """The knobs and window this fault was given, for its InjectionRecord."""
        return self.model_dump(exclude={"kind", "episode", "stream", "field"}, exclude_none=True)

    def label(self) -> str:
        where = f"{self.stream}.{self.field}" if self.field else self.stream
        return f"{self.kind} fault on {where} of episode {self.episode} at {self.at_s:g} s"


class InjectionRecord(StrictModel):
    """Ground truth of one injected fault: the rows it changed and the true times they span.

    Rows are positions in the stream table as written (for cameras: table rows, which index the
    video frames, not ``seq``). File faults have no rows: their rows and times are None.
    """

    episode_uuid: str
    kind: FaultKind
    stream: str
    field: str | None
    first_row: int | None = Field(ge=0, description="first table row changed")
    last_row: int | None = Field(ge=0, description="last table row changed (inclusive)")
    t_start_s: float | None = Field(description="true episode time of first_row, s")
    t_end_s: float | None = Field(description="true episode time of last_row, s")
    params: dict[str, Any] = Field(default_factory=dict, description="the fault's knobs, window and measured effect")


class FaultLog(StrictModel):
    """Every injection of a raw session: written beside it, read only by tests and benchmarks."""

    schema_version: Literal["demogate.fault_log/1"] = FAULT_LOG_SCHEMA
    session_id: str
    faults: list[FaultSpec] = Field(description="the plan as configured")
    records: list[InjectionRecord]
