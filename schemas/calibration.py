"""Calibration epochs: episodes reference an epoch id, never a file path.

One epoch per calibrated entity per collection block:

- ``camera.<name>.intrinsics``: K and distortion (OpenCV calibrateCamera); ``K`` is at the episodes'
  stream resolution, ``K_capture`` at the resolution the calibration images were taken at.
- ``camera.scene.extrinsics``: ``T_world_camera`` of the scene camera against the surveyed fixture board
  (pycolmap absolute pose), with its 6x6 covariance.
- ``camera.wrist.hand_eye``: ``T_gripper_camera`` (OpenCV calibrateHandEye; gripper frame named in
  ``settings``), with a bootstrap covariance.

Transforms are 4x4 row lists, metres, OpenCV camera axes (x right, y down, z forward). Covariances are
6x6 over ``covariance_terms`` (rotation vector in rad, then translation in m, in the frame named there).
Drift probes re-measure the fixture at the start and end of each block, with the scene camera against
its extrinsics epoch and with the wrist camera (from known arm poses) against its hand-eye epoch; a
failing closing probe of either quarantines the episodes after the estimated threshold crossing and
deletes nothing.

Imported recordings hold no fiducial captures: an intrinsics epoch is registered per distinct
``camera_info`` the source carries (algorithm ``source_camera_info``, residual unknown: ``None``), and
what cannot be estimated (extrinsics, hand-eye, drift probes) is listed in ``not_applicable``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import StrictModel
from schemas.imported import NotApplicable

CALIBRATION_SCHEMA = "demogate.calibration_registry/3"


class ValidationPose(StrictModel):
    """One view an estimate was checked on: the board's pose in the camera and how well it reprojects."""

    image: str
    T_camera_board: list[list[float]]
    rms_px: float = Field(description="reprojection RMS of this view's corners under the estimate, capture px")
    joint_positions: list[float] | None = Field(default=None, description="arm joints of a hand-eye view, rad")


class CalibrationEpoch(StrictModel):
    epoch_id: str
    entity: str = Field(description="what was calibrated, e.g. camera.scene.intrinsics")
    algorithm: str
    algorithm_version: str
    input_sample_hash: str = Field(description="sha256 over the input images' content hashes (+ joint positions); "
                                               "for values taken from a source, over the source refs and values")
    input_captures: list[str] = Field(default_factory=list, description="capture ids the estimate used")
    input_sources: list[str] = Field(default_factory=list, description="source file[#locator] the values were taken "
                                                                       "from (imported recordings)")
    depends_on: list[str] = Field(default_factory=list, description="epoch ids whose values the estimate used")
    parameters: dict[str, list[float] | list[list[float]] | float]
    settings: dict[str, str | float | int | bool] = Field(default_factory=dict, description="algorithm options")
    residual: dict[str, float] | None = Field(description="has rms_px (capture resolution) for an estimate; None: "
                                                         "unknown (values taken from a source, not estimated)")
    covariance: list[list[float]] | None = None
    covariance_terms: list[str] | None = None
    validation_poses: int = Field(description="views the estimate was validated on")
    validation_pose_records: list[ValidationPose] = Field(default_factory=list)
    operator: str | None = Field(description="None: unknown (imported)")
    time: float | None = Field(description="host clock of the capture, s; None: unknown (imported)")
    first_episode: str | None
    last_episode: str | None
    block_id: str


ProbeFailure = Literal["board_not_found", "reprojection", "translation", "rotation"]
# Frame of a probe's pose deltas: the world for the scene camera, the gripper (tcp) for the wrist camera,
# whose hand-eye is what the probe checks.
ProbeFrame = Literal["world", "gripper"]


class DriftProbe(StrictModel):
    """The fixture board re-measured with the epoch's intrinsics and camera pose held fixed."""

    capture_id: str
    camera: str
    frame: ProbeFrame = Field(description="frame of the pose deltas and of the epoch's pose")
    block_id: str
    purpose: Literal["probe_open", "probe_close"]
    epoch_id: str = Field(description="the epoch the probe measures against: scene extrinsics or wrist hand-eye")
    intrinsics_epoch_id: str
    t_host: float
    frames_used: int
    reprojection_rms_px: float | None = Field(
        description="fixture corners projected with the epoch's K + camera pose (wrist: through forward "
                    "kinematics of the probe's joint positions) vs detected, capture px; None: board not found")
    threshold_px: float
    translation_delta_mm: float | None = Field(description="re-estimated camera centre minus the epoch's, in `frame`")
    rotation_delta_deg: float | None
    threshold_mm: float
    threshold_deg: float
    camera_centre_delta_mm: list[float] | None = Field(description="in `frame`")
    rotation_delta_rotvec_deg: list[float] | None = Field(
        description="rotation vector of R_probe R_epoch^T, in `frame`")
    passed: bool
    failures: list[ProbeFailure] = Field(default_factory=list)


class DriftTrend(StrictModel):
    """A camera's drift over a block, taken as linear between its opening and closing probes, and what it
    quarantines."""

    block_id: str
    camera: str
    epoch_id: str
    t_open: float
    t_close: float
    translation_rate_mm_per_min: float | None
    rotation_rate_deg_per_min: float | None
    t_threshold_crossing: float | None = Field(description="None: no limit crossed before the closing probe")
    first_quarantined_episode: str | None
    last_quarantined_episode: str | None
    quarantined_episodes: list[str]


class CalibrationNotApplicable(NotApplicable):
    """Something calibrate cannot do for a block (e.g. extrinsics of an imported recording), and why."""

    block_id: str


class EpisodeCalibrationLink(StrictModel):
    episode_uuid: str
    epochs: dict[str, str] = Field(description="entity -> epoch id; empty when the block has no calibration")


class CalibrationRegistry(StrictModel):
    schema_version: Literal["demogate.calibration_registry/3"] = CALIBRATION_SCHEMA
    epochs: list[CalibrationEpoch]
    probes: list[DriftProbe]
    links: list[EpisodeCalibrationLink]
    quarantined_episodes: list[str] = Field(default_factory=list)
    drift: list[DriftTrend] = Field(default_factory=list)
    uncalibrated_blocks: list[str] = Field(
        default_factory=list, description="blocks without calibration captures (e.g. imported data): nothing is "
                                          "estimated for them; source camera_info may still give intrinsics epochs")
    unlinked_episodes: list[str] = Field(
        default_factory=list, description="episodes linked to no epoch at all (an imported episode without "
                                          "camera_info): gate A rejects them")
    not_applicable: list[CalibrationNotApplicable] = Field(default_factory=list)

    def epoch_ids(self) -> set[str]:
        return {e.epoch_id for e in self.epochs}
