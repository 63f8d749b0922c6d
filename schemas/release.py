"""Release manifest (seed 000 section 7.3) and its lineage sidecar.

Every section is measured from the release's own inputs (raw records, aligned index, calibration
registry, split manifests, gate reports). A value that cannot be measured is ``None`` with the reason
beside it, never a zero.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel

RELEASE_SCHEMA = "demogate.release_manifest/2"
LINEAGE_SCHEMA = "demogate.release_lineage/1"
CALIBRATION_EPOCH_TABLE_SCHEMA = "demogate.calibration_epoch_table/1"
# Inside the dataset, beside LeRobot's own meta files, so a sample's epoch index travels with the data.
CALIBRATION_EPOCH_TABLE_FILE = "meta/demogate_calibration_epochs.json"
CALIBRATION_EPOCH_KEY = "demogate.calibration_epoch"
# Written by the train-only statistics step; the manifest points at it and records its hash when present.
TRAIN_STATS_DIR = "meta/demogate_stats"


class FeatureRange(StrictModel):
    """Physical range of a feature, per component: what the release holds and what it may hold."""

    measured_min: list[float] | None = Field(description="over every released frame; None: no finite value")
    measured_max: list[float] | None
    limit_min: list[float] | None = Field(description="declared or physical limit; None: none exists")
    limit_max: list[float] | None
    limit_source: str = Field(description="where the limit comes from, or why there is none")


class FeatureEntry(StrictModel):
    """Observation/action dictionary entry of the exported dataset."""

    dtype: str
    shape: list[int]
    names: list[str] | None
    unit: str
    frame: str | None
    source: str = Field(description="raw stream and field this feature comes from")
    range: FeatureRange


class ReleaseEpisode(StrictModel):
    episode_uuid: str
    lerobot_index: int
    operator_id: str
    object_instance: str
    scene_id: str
    block_id: str
    calibration_epochs: dict[str, str]
    calibration_epoch_index: int = Field(description="row of the calibration epoch table (per-frame feature value)")
    verdict: str
    n_frames: int
    raw_hashes: dict[str, str]
    missing_cameras: list[str] = Field(default_factory=list, description="cameras without a recording: their rows "
                                       "are placeholders marked missing in demogate.mask_camera_<name>")


class CalibrationEpochTable(StrictModel):
    """``demogate.calibration_epoch`` value -> the epochs (entity -> epoch id) a frame was recorded under."""

    schema_version: Literal["demogate.calibration_epoch_table/1"] = CALIBRATION_EPOCH_TABLE_SCHEMA
    key: Literal["demogate.calibration_epoch"] = CALIBRATION_EPOCH_KEY
    entries: list[dict[str, str]]


class ReleaseCalibrationEpoch(StrictModel):
    epoch_id: str
    category: Literal["robot", "teleoperator", "camera", "hand_eye"]
    entity: str
    algorithm: str
    algorithm_version: str
    input_sample_hash: str
    residual: dict[str, float] | None
    residual_unknown_reason: str | None = Field(description="set where residual is None")
    operator: str | None
    block_id: str
    first_episode: str | None = Field(description="first affected episode, as registered")
    last_episode: str | None
    released_episodes: int = Field(description="episodes of this release linked to the epoch")


class CalibrationManifest(StrictModel):
    registry_sha256: str
    epochs: list[ReleaseCalibrationEpoch]
    not_calibrated: dict[str, str] = Field(description="category without any epoch in the registry -> why")
    not_applicable: list[str] = Field(description="registry's not-applicable items (block: item: reason)")
    epoch_table_file: str = Field(description="path of the epoch table inside the dataset")
    epoch_table: list[dict[str, str]]


class RecorderEntry(StrictModel):
    recorder_version: str
    recorder_sha256: str = Field(description="sha256 of the recorder version string each episode carries")
    mapper_version: str
    episodes: int


class CodeProvenance(StrictModel):
    commit_location: str = Field(description="where the code commit is recorded; kept out of this DVC-tracked "
                                             "file so a commit alone reruns nothing")
    source_sha256: str = Field(description="sha256 over the stages/, schemas/ and demogate/ Python sources as "
                                           "they were when convert ran")
    lock_file_sha256: str | None
    lock_file_unknown_reason: str | None
    lerobot_version: str
    recorders: list[RecorderEntry]


class StreamSummary(StrictModel):
    """Align's per-episode stream health, over the released episodes."""

    stream: str
    episodes: int
    nominal_rate_hz: float
    measured_rate_hz_median: float | None = Field(description="1 / median inter-arrival; None: no arrival times")
    inter_arrival_p50_s_median: float | None
    inter_arrival_p95_s_max: float | None
    inter_arrival_p99_s_max: float | None
    jitter_p95_s_max: float | None = Field(description="inter-arrival p95 minus p50, worst episode")
    max_arrival_gap_s: float | None
    age_p50_s_max: float
    age_max_s: float
    deliveries: int
    samples: int
    drops: int
    drop_fraction: float | None
    duplicates: int
    reorders: int
    missing_frames: int
    stale_frames: int
    clock_uncertainty_s_max: float | None = Field(description="None: some episode states no bound")
    unknown: list[str] = Field(description="what could not be measured, and why")


class CodeCount(StrictModel):
    count: int
    fraction: float


class Distribution(StrictModel):
    count: int
    p50: float | None
    p95: float | None
    p99: float | None
    max: float | None
    mean: float | None


class SaturationSummary(StrictModel):
    stream: str
    column: str
    limit_source: str
    tolerance: float = Field(description="a sample within this of a bound counts as saturated")
    samples: int
    at_lower: int
    at_upper: int
    fraction: float


class ProjectionSummary(StrictModel):
    """raw -> mapped -> sent: how often and how far the safety projection moved the proposal."""

    sent_commands: int
    projected: int
    projected_fraction: float | None = Field(description="None: no sent command was recorded")
    by_rejection_code: dict[str, CodeCount]
    delta_rad_all: Distribution = Field(description="max |projection delta| over joints, every sent command")
    delta_rad_projected: Distribution = Field(description="the same over projected commands only")
    saturation: list[SaturationSummary]
    unknown: list[str]


class AuthoritySummary(StrictModel):
    duration_s: dict[str, float] = Field(description="authority state -> total time over the release")
    episodes_in_state: dict[str, int]
    interventions: int = Field(description="INTERVENTION_REQUESTED transitions")
    interventions_accepted: int
    intervention_latency_s: Distribution = Field(description="request -> the human holds the device")
    safety_counts: dict[str, int] = Field(description="every SafetyEventKind, 0 included (measured)")
    episodes_with_safety_event: dict[str, int]
    unknown_episodes: dict[str, list[str]] = Field(description="field -> episodes whose source did not record it")


class OutcomeSummary(StrictModel):
    episodes: int
    evaluated: int
    unevaluated: list[str] = Field(description="episodes without an evaluator outcome (imported data)")
    task_success: int
    unassisted_success: int
    assisted_success: int = Field(description="successes with an intervention, recovery or correction segment")
    task_success_rate: float | None
    unassisted_success_rate: float | None = Field(description="over episodes without intervention")
    assisted_success_rate: float | None = Field(description="over episodes with intervention")
    operator_reported_success: int
    operator_evaluator_disagreements: list[str]
    termination: dict[str, int]
    failure: dict[str, int] = Field(description="evaluator failure taxonomy over failed episodes")


class ResetSummary(StrictModel):
    actor: dict[str, int]
    reason: dict[str, int]
    policy_version: dict[str, int]
    initial_state_bin: dict[str, int] = Field(description="every bin of the task card, 0 included")
    empty_initial_state_bins: list[str]
    duration_s: Distribution
    manual_adjustments: int


class ReleaseSplit(StrictModel):
    query_hash: str
    question: str
    holdout_unit: str
    seed: int
    train: int
    test: int
    excluded: int
    overlap_audit_empty: bool
    overlaps: dict[str, list[str]]
    train_stats_file: str = Field(description="train-only normalisation statistics, relative to the release")
    train_stats_sha256: str | None = Field(description="None: the file did not exist when the manifest was written")


class GateEpisode(StrictModel):
    verdict: str
    reasons: list[str]


class GateSummary(StrictModel):
    gate: str
    title: str
    report_file: str
    report_sha256: str
    passed: bool
    checks: dict[str, bool]
    verdict_counts: dict[str, int] = Field(description="over every episode the gate assessed")
    episodes: dict[str, GateEpisode] = Field(description="released episodes")
    not_applicable: list[str]


class ReleaseManifest(StrictModel):
    schema_version: Literal["demogate.release_manifest/2"] = RELEASE_SCHEMA
    version: str
    parent_version: str | None
    repo_id: str
    dataset_dir: str
    fps: int
    robot: str
    task_card: dict
    features: dict[str, FeatureEntry]
    episodes: list[ReleaseEpisode]
    calibration: CalibrationManifest
    code: CodeProvenance
    streams: dict[str, StreamSummary]
    projection: ProjectionSummary
    authority: AuthoritySummary
    outcome: OutcomeSummary
    reset: ResetSummary
    splits: dict[str, ReleaseSplit]
    gates: dict[str, GateSummary]
    params_hash: str
    input_hashes: dict[str, str]

    @property
    def episode_uuids(self) -> list[str]:
        return [e.episode_uuid for e in self.episodes]

    def split_query_hash(self, name: str) -> str | None:
        split = self.splits.get(name)
        return split.query_hash if split else None


class ReleaseLineage(StrictModel):
    """Written beside the manifest: values that change per commit stay out of DVC-tracked outputs."""

    schema_version: Literal["demogate.release_lineage/1"] = LINEAGE_SCHEMA
    version: str
    parent_version: str | None
    manifest_sha256: str
    code_commit: str
    code_dirty: bool
    created_at: str
