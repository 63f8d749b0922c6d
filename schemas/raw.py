"""Raw session contract: what the recorder writes and ingest validates.

A raw episode is a directory holding ``episode.json`` (an :class:`EpisodeRecord`),
one Parquet table per stream and one video per camera. Every stream row carries
``seq``, ``t_event`` (in the stream's own clock domain), ``t_arrival`` (host clock)
and ``clock_domain``: a shared row index never implies simultaneity.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.common import (
    AuthorityState,
    Provenance,
    SafetyEventKind,
    StrictModel,
    TaskFailure,
)

RAW_EPISODE_SCHEMA = "demogate.raw_episode/1"
RAW_SESSION_SCHEMA = "demogate.raw_session/1"

# Columns every stream table has, whatever it measures.
TIME_COLUMNS = ("seq", "t_event", "t_arrival", "clock_domain")


class ColumnSpec(StrictModel):
    """One value column of a stream table: the action/observation dictionary entry."""

    dtype: Literal["float64", "int64", "bool", "string"]
    width: int = Field(ge=1, description="fixed vector width; 1 for scalars")
    unit: str
    frame: str | None = None
    range: tuple[float, float] | None = None
    enum: list[str] | None = None
    names: list[str] | None = None
    nan_means: str | None = Field(default=None, description="what a NaN stands for; None: NaN is a defect")


class StreamSpec(StrictModel):
    name: str
    file: str
    clock_domain: str
    nominal_rate_hz: float = Field(gt=0)
    columns: dict[str, ColumnSpec]
    provenance: Provenance = Provenance.NATIVE


class CameraSpec(StrictModel):
    name: str
    video_file: str
    stream: str = Field(description="stream whose rows index the video frames")
    width: int
    height: int
    codec: str


class ClockDomain(StrictModel):
    """A clock and the recorder's estimate of it relative to the host clock.

    host_time = (t_event - offset_s) / (1 + drift_ppm * 1e-6)
    """

    name: str
    offset_s: float
    offset_uncertainty_s: float = Field(ge=0)
    drift_ppm: float = 0.0
    source: str = Field(description="how the estimate was obtained, e.g. 'sync_probe'")


class AuthorityTransition(StrictModel):
    from_state: AuthorityState | None
    to_state: AuthorityState
    requester: str
    approver: str
    reason: str
    t_event: float = Field(description="host clock, s")
    sent_seq: int | None = Field(description="sequence of the first action.sent under the new owner")


class SafetyEvent(StrictModel):
    kind: SafetyEventKind
    t_event: float
    sent_seq: int | None = None
    code: str
    detail: str = ""


class ResetRecord(StrictModel):
    reset_policy_version: str
    reset_actor: Literal["human", "script", "robot"]
    initial_state_bin: str
    reset_duration_s: float = Field(ge=0)
    manual_adjustment: bool
    reason: str


class OperatorOutcome(StrictModel):
    """What the operator says happened; the evaluator's verdict is computed separately."""

    operator_success: bool
    failure: TaskFailure | None = None
    termination: Literal["success", "failure", "timeout", "stop"]


class SafetyLimitsRecord(StrictModel):
    """The safety envelope the projection enforced during the episode."""

    workspace_min_m: tuple[float, float, float]
    workspace_max_m: tuple[float, float, float]
    velocity_scale: float
    force_limit_n: float
    bounded: bool = Field(description="reduced workspace and speed of a bounded-teleoperation block (Gate C)")


class EvaluatorOutcome(StrictModel):
    """Physical success computed by the task evaluator from the cell's state, against the task card."""

    evaluator_version: str
    task_card_version: str
    success: bool
    peg_depth_m: float
    lateral_error_m: float
    tilt_deg: float
    failure: TaskFailure | None = None


class EpisodeRecord(StrictModel):
    schema_version: Literal["demogate.raw_episode/1"] = RAW_EPISODE_SCHEMA
    episode_uuid: str
    session_id: str
    block_id: str
    index_in_block: int = Field(ge=0)
    operator_id: str
    object_instance: str
    scene_id: str
    robot: str
    dof: int
    joint_names: list[str]
    task_card_version: str
    t_start: float = Field(description="host clock, s")
    t_end: float
    clock_domains: list[ClockDomain]
    streams: list[StreamSpec]
    cameras: list[CameraSpec]
    authority_transitions: list[AuthorityTransition]
    safety_events: list[SafetyEvent]
    outcome: OperatorOutcome
    evaluation: EvaluatorOutcome | None = Field(description="None where no evaluator ran (imported data)")
    reset: ResetRecord
    safety_limits: SafetyLimitsRecord | None = Field(description="None where unknown (imported data)")
    mapper_version: str
    recorder_version: str
    provenance: Provenance = Provenance.NATIVE
    unknown_fields: list[str] = Field(default_factory=list, description="fields an importer could not convert")

    def stream(self, name: str) -> StreamSpec:
        for spec in self.streams:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def clock(self, name: str) -> ClockDomain:
        for domain in self.clock_domains:
            if domain.name == name:
                return domain
        raise KeyError(name)


class BoardFixture(StrictModel):
    """A calibration board on a stand whose pose in the world was surveyed (a cell's calibration fixture)."""

    fixture_id: str
    fixture_version: str
    T_world_board: list[list[float]] = Field(
        description="4x4, m; board frame: origin at the board centre, x along the inner-corner columns, "
                    "y toward the printed top, z out of the printed face")


class CalibrationCapture(StrictModel):
    """Images of a fiducial board taken for a calibration or a drift probe.

    `purpose` says why it was taken; `target` what was seen: a board held at free poses (intrinsics) or
    the board on its surveyed fixture (extrinsics, hand-eye, drift probes)."""

    capture_id: str
    purpose: Literal["calibration", "probe_open", "probe_close"]
    camera: str
    images: list[str]
    board_inner_corners: tuple[int, int]
    board_square_m: float
    t_host: float
    target: Literal["free_board", "fixture_board"] = "free_board"
    fixture: BoardFixture | None = Field(default=None, description="the fixture seen; set when target is fixture_board")
    robot_joint_positions: list[list[float]] | None = Field(
        default=None, description="per image, the arm's measured joint positions (rad, robot joint order) when "
                                  "the camera rides on the arm (hand-eye captures)")
    operator: str | None = Field(default=None, description="who took the capture")

    @model_validator(mode="after")
    def _target_has_what_it_needs(self) -> "CalibrationCapture":
        if (self.target == "fixture_board") != (self.fixture is not None):
            raise ValueError(f"capture {self.capture_id}: fixture must be given exactly when target is fixture_board")
        if self.robot_joint_positions is not None and len(self.robot_joint_positions) != len(self.images):
            raise ValueError(f"capture {self.capture_id}: {len(self.robot_joint_positions)} joint positions for "
                             f"{len(self.images)} images")
        return self


class CollectionBlock(StrictModel):
    block_id: str
    episode_uuids: list[str]
    captures: list[CalibrationCapture]


class SessionRecord(StrictModel):
    schema_version: Literal["demogate.raw_session/1"] = RAW_SESSION_SCHEMA
    session_id: str
    robot: str
    task_card_version: str
    recorder_version: str
    blocks: list[CollectionBlock]
