"""calibrate: estimate calibration epochs from fiducial captures and link every episode to them.

Each collection block is one calibration epoch per entity, estimated from the block's captures:

- scene-camera intrinsics: OpenCV calibrateCamera on a free-held chessboard;
- scene-camera extrinsics: pycolmap absolute pose (with covariance) of the chessboard on its surveyed
  fixture, under those intrinsics;
- wrist-camera intrinsics and hand-eye: calibrateCamera on the wrist views of the fixture, then OpenCV
  calibrateHandEye between the gripper poses (MuJoCo forward kinematics of the recorded joint positions)
  and the board poses in the camera.

Drift probes at the start and end of each block project the fixture's corners with the epoch's
intrinsics *and* camera pose held fixed, so a camera that moved shows as reprojection error, and also
re-estimate the camera pose to report the move in mm and degrees: the scene camera against its
extrinsics epoch (in the world), the wrist camera, from known arm poses, against its hand-eye epoch (in
the gripper frame: the fixture's corners are carried into it by forward kinematics, so one pose problem
gives the probe's hand-eye). A failing closing probe of either camera quarantines the episodes after the
estimated threshold crossing (drift taken as linear between the two probes); it deletes nothing.

Imported recordings carry no fiducial captures: per distinct source camera_info an intrinsics epoch is
registered as taken from the source (residual unknown), and extrinsics, hand-eye and drift probes are
listed as not applicable, with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pycolmap
from pydantic import Field

from demogate import calibration as cal
from demogate.errors import InputError
from demogate.io import sha256_file, sha256_json, write_json, write_model
from demogate.rawstore import RawStore
from demogate.stage import atomic_outputs, load_params, progress, run_stage
from schemas.calibration import (
    CalibrationEpoch,
    CalibrationNotApplicable,
    CalibrationRegistry,
    DriftProbe,
    DriftTrend,
    EpisodeCalibrationLink,
    ValidationPose,
)
from schemas.common import StrictModel
from schemas.imported import ImportedEpisodeRecord, ImportedSessionRecord
from schemas.raw import CalibrationCapture, CollectionBlock

STORE = Path("data/raw_store")
OUT = Path("data/calibration")
SUMMARY = Path("summaries/calibrate.json")
OPENCV_VERSION = f"opencv-{cv2.__version__}+{cal.ALGORITHM_VERSION}"
PYCOLMAP_VERSION = f"pycolmap-{pycolmap.__version__}+{cal.ALGORITHM_VERSION}"
# The hand-eye gripper frame: the tool frame forward kinematics reports (ForwardKinematics.tcp_pose).
GRIPPER_FRAME = "tcp"
POSE_TERMS = ["rot_x_rad", "rot_y_rad", "rot_z_rad", "x_m", "y_m", "z_m"]


class ProbeLimits(StrictModel):
    max_reprojection_px: float = Field(gt=0, description="at the calibration-capture resolution")
    max_translation_mm: float = Field(gt=0)
    max_rotation_deg: float = Field(gt=0)


class CalibrateConfig(StrictModel):
    min_views: int = Field(ge=3, description="views with a detected board needed for intrinsics")
    fix_aspect_ratio: bool = Field(description="assume square pixels (fx = fy)")
    distortion: Literal["k1k2", "full"] = Field(description="k1k2: radial k1, k2 only; full: OpenCV's 5 terms")
    ransac_max_error_px: float = Field(gt=0, description="pycolmap absolute-pose inlier threshold")
    hand_eye_method: Literal["tsai", "park", "horaud", "andreff", "daniilidis"]
    hand_eye_min_views: int = Field(ge=3)
    probe: ProbeLimits = Field(description="scene-camera drift probe, against the extrinsics epoch")
    wrist_probe: ProbeLimits = Field(description="wrist-camera drift probe, against the hand-eye epoch")
    operator: str = Field(description="recorded when a capture names no operator")


class CalibrateParams(StrictModel):
    calibrate: CalibrateConfig


# ------------------------------------------------------------------------------------------------
# Detection
# ------------------------------------------------------------------------------------------------


@dataclass
class Detections:
    capture: CalibrationCapture
    names: list[str]  # images in which the board was found, in capture order
    corners: list[np.ndarray]
    image_size: tuple[int, int]  # (width, height)
    digests: dict[str, str]  # image -> content sha256 (the raw store names objects by their digest)

    @property
    def board_points(self) -> np.ndarray:
        return cal.chessboard_corners(tuple(self.capture.board_inner_corners), self.capture.board_square_m)

    def joint_positions(self, name: str) -> list[float] | None:
        q = self.capture.robot_joint_positions
        return None if q is None else q[self.capture.images.index(name)]

    def sample_hash(self, **extra) -> str:
        return sha256_json({"images": self.digests, "joint_positions": self.capture.robot_joint_positions,
                            "fixture": self.capture.fixture.model_dump() if self.capture.fixture else None,
                            "board": [list(self.capture.board_inner_corners), self.capture.board_square_m], **extra})


def detect_capture(store: RawStore, capture: CalibrationCapture) -> Detections:
    files = store.capture_files(capture.capture_id)
    names, corners, size = [], [], None
    for name in capture.images:
        if name not in files:
            raise InputError(store.root / "manifest.json", f"capture {capture.capture_id} lacks image {name}",
                             field=f"captures.{capture.capture_id}.files")
        # Raw objects are named by their content hash: an estimate must never rest on an altered image.
        if sha256_file(files[name]) != files[name].name:
            raise InputError(files[name], "raw object altered since ingest (content no longer matches its hash)",
                             field=f"captures.{capture.capture_id}.images")
        gray = cv2.imread(str(files[name]), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise InputError(files[name], "unreadable calibration image", field=f"captures.{capture.capture_id}")
        if size is not None and gray.shape[::-1] != size:
            raise InputError(files[name], f"image size {gray.shape[::-1]} differs from the capture's {size}",
                             field=f"captures.{capture.capture_id}.images")
        size = gray.shape[::-1]
        found = cal.detect_corners(gray, tuple(capture.board_inner_corners), capture.board_square_m)
        if found is not None:
            names.append(name)
            corners.append(found)
    return Detections(capture, names, corners, size, {n: files[n].name for n in capture.images})


# ------------------------------------------------------------------------------------------------
# Epochs
# ------------------------------------------------------------------------------------------------


@dataclass
class BlockContext:
    block: CollectionBlock
    episodes: list[tuple[str, float, float]]  # (uuid, t_start, t_end), host clock
    stream_sizes: dict[str, tuple[int, int]]  # camera -> (width, height) of the episodes' stream
    cfg: CalibrateConfig
    manifest: Path  # the raw store's manifest, which bad-input errors name

    def epoch(self, entity: str, capture: CalibrationCapture, **fields) -> CalibrationEpoch:
        uuids = self.block.episode_uuids
        return CalibrationEpoch(
            epoch_id=f"{entity}@{self.block.block_id}", entity=entity, operator=capture.operator or self.cfg.operator,
            time=capture.t_host, first_episode=uuids[0] if uuids else None, last_episode=uuids[-1] if uuids else None,
            block_id=self.block.block_id, **fields)


def _pose(T: np.ndarray) -> list[list[float]]:
    return np.asarray(T, float).round(9).tolist()


def intrinsics_epoch(ctx: BlockContext, det: Detections) -> tuple[CalibrationEpoch, cal.IntrinsicsEstimate]:
    capture, cfg = det.capture, ctx.cfg
    if len(det.corners) < cfg.min_views:
        raise InputError(ctx.manifest, f"board found in {len(det.corners)} of {len(capture.images)} views, "
                                       f"need {cfg.min_views}", field=f"captures.{capture.capture_id}")
    est = cal.calibrate_intrinsics(det.corners, det.board_points, det.image_size, cfg.fix_aspect_ratio, cfg.distortion)
    stream = ctx.stream_sizes.get(capture.camera, det.image_size)
    epoch = ctx.epoch(
        f"camera.{capture.camera}.intrinsics", capture, algorithm="opencv.calibrateCamera",
        algorithm_version=OPENCV_VERSION, input_sample_hash=det.sample_hash(), input_captures=[capture.capture_id],
        parameters={"K": cal.scale_intrinsics(est.K, det.image_size, stream).tolist(), "dist": est.dist.tolist(),
                    "image_size": [float(v) for v in stream], "K_capture": est.K.tolist(),
                    "capture_image_size": [float(v) for v in det.image_size]},
        settings={"fix_aspect_ratio": cfg.fix_aspect_ratio, "distortion": cfg.distortion,
                  "detector": "findChessboardCornersSB+cornerSubPix"},
        residual={"rms_px": est.rms_px, **{f"sigma_{k}": v for k, v in est.std.items()},
                  "views_used": float(len(det.corners)), "views_total": float(len(capture.images))},
        validation_poses=len(det.corners),
        validation_pose_records=[ValidationPose(image=n, T_camera_board=_pose(T), rms_px=float(r),
                                                joint_positions=det.joint_positions(n))
                                 for n, T, r in zip(det.names, est.T_camera_board, est.per_view_rms_px)],
    )
    return epoch, est


def fixture_points_world(capture: CalibrationCapture) -> np.ndarray:
    T_wb = np.asarray(capture.fixture.T_world_board)
    pts = cal.chessboard_corners(tuple(capture.board_inner_corners), capture.board_square_m)
    return (T_wb[:3, :3] @ pts.T).T + T_wb[:3, 3]


def extrinsics_epoch(ctx: BlockContext, det: Detections, intr: cal.IntrinsicsEstimate,
                     intr_epoch: CalibrationEpoch) -> tuple[CalibrationEpoch, cal.PoseEstimate]:
    capture = det.capture
    if not det.corners:
        raise InputError(ctx.manifest, "fixture board not found in any view", field=f"captures.{capture.capture_id}")
    world = fixture_points_world(capture)
    # Frames of a still camera: their corners stack into one pose problem (averaging the sensor noise).
    est = cal.estimate_camera_pose(np.vstack(det.corners), np.vstack([world] * len(det.corners)), intr.K, intr.dist,
                                   det.image_size, ctx.cfg.ransac_max_error_px)
    if est is None:
        raise InputError(ctx.manifest, "pycolmap found no pose for the fixture board",
                         field=f"captures.{capture.capture_id}")
    T_cw = cal.invert(est.T_world_camera)
    T_cb = T_cw @ np.asarray(capture.fixture.T_world_board)
    epoch = ctx.epoch(
        f"camera.{capture.camera}.extrinsics", capture, algorithm="pycolmap.estimate_and_refine_absolute_pose",
        algorithm_version=PYCOLMAP_VERSION, input_sample_hash=det.sample_hash(), input_captures=[capture.capture_id],
        depends_on=[intr_epoch.epoch_id],
        parameters={"T_world_camera": _pose(est.T_world_camera)},
        settings={"ransac_max_error_px": ctx.cfg.ransac_max_error_px, "fixture_id": capture.fixture.fixture_id,
                  "fixture_version": capture.fixture.fixture_version, "frames": len(det.corners)},
        residual={"rms_px": est.rms_px, "sigma_translation_mm": est.sigma_translation_mm,
                  "sigma_rotation_deg": est.sigma_rotation_deg, "inliers": float(est.n_inliers),
                  "points": float(est.n_points)},
        covariance=est.covariance.tolist(), covariance_terms=[f"world.{t}" for t in POSE_TERMS],
        validation_poses=len(det.corners),
        validation_pose_records=[ValidationPose(image=n, T_camera_board=_pose(T_cb), rms_px=cal.rms(
            cal.project(world, T_cw, intr.K, intr.dist) - c)) for n, c in zip(det.names, det.corners)],
    )
    return epoch, est


def gripper_poses(det: Detections, fk) -> list[np.ndarray]:
    """T_world_gripper of every detected view: forward kinematics of its recorded joint positions."""
    from demogate.sim.scene import quat_to_mat

    poses = []
    for name in det.names:
        pos, quat = fk.tcp_pose(np.asarray(det.joint_positions(name), float), frame="world")
        poses.append(cal.make_transform(quat_to_mat(quat), pos))
    return poses


@dataclass
class HandEyeResult:
    intrinsics_epoch: CalibrationEpoch
    intrinsics: cal.IntrinsicsEstimate
    epoch: CalibrationEpoch
    T_gripper_camera: np.ndarray


def hand_eye_epochs(ctx: BlockContext, det: Detections, fk) -> HandEyeResult:
    """Wrist intrinsics from the hand-eye views themselves, then calibrateHandEye on the same corners."""
    capture, cfg = det.capture, ctx.cfg
    if capture.robot_joint_positions is None:
        raise InputError(ctx.manifest, "hand-eye capture has no joint positions",
                         field=f"captures.{capture.capture_id}.robot_joint_positions")
    if len(det.corners) < cfg.hand_eye_min_views:
        raise InputError(ctx.manifest, f"board found in {len(det.corners)} of {len(capture.images)} hand-eye "
                                       f"views, need {cfg.hand_eye_min_views}", field=f"captures.{capture.capture_id}")
    intr_epoch, intr = intrinsics_epoch(ctx, det)
    pts = det.board_points
    T_cam_board = [cal.board_pose_in_camera(c, pts, intr.K, intr.dist) for c in det.corners]
    T_world_gripper = gripper_poses(det, fk)
    he = cal.calibrate_hand_eye(T_world_gripper, T_cam_board, cfg.hand_eye_method)
    # Independent check against the survey: the fixture's corners through FK x hand-eye, per view.
    world = fixture_points_world(capture)
    per_view, chain_boards = [], []
    for Tg, c in zip(T_world_gripper, det.corners):
        T_cw = cal.invert(Tg @ he.T_gripper_camera)
        per_view.append(cal.rms(cal.project(world, T_cw, intr.K, intr.dist) - c))
    for Tg, Tc in zip(T_world_gripper, T_cam_board):
        chain_boards.append(Tg @ he.T_gripper_camera @ Tc)
    survey_mm, survey_deg = zip(*[cal.pose_error(Tb, np.asarray(capture.fixture.T_world_board))
                                  for Tb in chain_boards])
    all_residuals = np.concatenate([
        cal.project(world, cal.invert(Tg @ he.T_gripper_camera), intr.K, intr.dist) - c
        for Tg, c in zip(T_world_gripper, det.corners)])
    cov = he.covariance
    epoch = ctx.epoch(
        f"camera.{capture.camera}.hand_eye", capture, algorithm=f"opencv.calibrateHandEye({cfg.hand_eye_method})",
        algorithm_version=OPENCV_VERSION, input_sample_hash=det.sample_hash(robot=fk.robot.name),
        input_captures=[capture.capture_id], depends_on=[intr_epoch.epoch_id],
        parameters={"T_gripper_camera": _pose(he.T_gripper_camera)},
        settings={"method": cfg.hand_eye_method, "gripper_frame": GRIPPER_FRAME, "robot_model": fk.robot.name,
                  "fixture_id": capture.fixture.fixture_id, "fixture_version": capture.fixture.fixture_version},
        residual={"rms_px": cal.rms(all_residuals), "board_spread_mm": he.board_spread_mm,
                  "board_spread_deg": he.board_spread_deg,
                  "fixture_disagreement_mm": float(np.mean(survey_mm)),
                  "fixture_disagreement_deg": float(np.mean(survey_deg)),
                  "sigma_translation_mm": float(np.sqrt(np.linalg.eigvalsh(cov[3:, 3:]).max()) * 1e3),
                  "sigma_rotation_deg": float(np.rad2deg(np.sqrt(np.linalg.eigvalsh(cov[:3, :3]).max())))},
        covariance=cov.tolist(), covariance_terms=[f"gripper.{t}" for t in POSE_TERMS],
        validation_poses=len(det.corners),
        validation_pose_records=[ValidationPose(image=n, T_camera_board=_pose(T), rms_px=float(r),
                                                joint_positions=det.joint_positions(n))
                                 for n, T, r in zip(det.names, T_cam_board, per_view)],
    )
    return HandEyeResult(intr_epoch, intr, epoch, he.T_gripper_camera)


# ------------------------------------------------------------------------------------------------
# Drift probes
# ------------------------------------------------------------------------------------------------


@dataclass
class ProbeReference:
    """What a camera's drift probes measure against: its pose epoch and the intrinsics under it."""

    camera: str
    frame: str  # "world": T_world_camera of the scene camera; "gripper": T_gripper_camera (hand-eye)
    T_frame_camera: np.ndarray
    epoch: CalibrationEpoch
    intrinsics_epoch: CalibrationEpoch
    intrinsics: cal.IntrinsicsEstimate
    limits: ProbeLimits

    @property
    def drift_limits(self) -> cal.DriftLimits:
        return cal.DriftLimits(self.limits.max_reprojection_px, self.limits.max_translation_mm,
                               self.limits.max_rotation_deg)


def fixture_points_in_frame(det: Detections, frame: str, fk) -> list[np.ndarray]:
    """The fixture's corners in the reference frame, per detected view: the world for a still camera; for
    the wrist camera, the gripper frame of each view (through forward kinematics of its joint positions)."""
    world = fixture_points_world(det.capture)
    if frame == "world":
        return [world] * len(det.corners)
    return [(T[:3, :3] @ world.T).T + T[:3, 3] for T in map(cal.invert, gripper_poses(det, fk))]


def run_probe(ctx: BlockContext, det: Detections, ref: ProbeReference,
              fk) -> tuple[DriftProbe, cal.ProbeMeasurement | None]:
    capture, limits = det.capture, ref.limits
    common = dict(capture_id=capture.capture_id, camera=ref.camera, frame=ref.frame, block_id=ctx.block.block_id,
                  purpose=capture.purpose, epoch_id=ref.epoch.epoch_id,
                  intrinsics_epoch_id=ref.intrinsics_epoch.epoch_id, t_host=capture.t_host,
                  frames_used=len(det.corners), threshold_px=limits.max_reprojection_px,
                  threshold_mm=limits.max_translation_mm, threshold_deg=limits.max_rotation_deg)
    intr = ref.intrinsics
    points = fixture_points_in_frame(det, ref.frame, fk) if det.corners else []
    probe_pose = None
    if det.corners:
        # All views see one rigid fixture from one camera pose in the reference frame: one pose problem.
        probe_pose = cal.estimate_camera_pose(np.vstack(det.corners), np.vstack(points), intr.K, intr.dist,
                                              det.image_size, ctx.cfg.ransac_max_error_px)
    if probe_pose is None:
        return DriftProbe(**common, reprojection_rms_px=None, translation_delta_mm=None, rotation_delta_deg=None,
                          camera_centre_delta_mm=None, rotation_delta_rotvec_deg=None, passed=False,
                          failures=["board_not_found"]), None
    # The epoch's intrinsics and camera pose both held fixed: any camera motion shows here.
    T_camera_frame = cal.invert(ref.T_frame_camera)
    reprojection = cal.rms(np.vstack([c - cal.project(p, T_camera_frame, intr.K, intr.dist)
                                      for c, p in zip(det.corners, points)]))
    dt, dr = cal.pose_delta(probe_pose.T_world_camera, ref.T_frame_camera)
    t_mm, r_deg = float(np.linalg.norm(dt) * 1e3), float(np.rad2deg(np.linalg.norm(dr)))
    failures = [name for name, value, limit in (("reprojection", reprojection, limits.max_reprojection_px),
                                                ("translation", t_mm, limits.max_translation_mm),
                                                ("rotation", r_deg, limits.max_rotation_deg)) if value > limit]
    probe = DriftProbe(**common, reprojection_rms_px=reprojection, translation_delta_mm=t_mm, rotation_delta_deg=r_deg,
                       camera_centre_delta_mm=(dt * 1e3).tolist(), rotation_delta_rotvec_deg=np.rad2deg(dr).tolist(),
                       passed=not failures, failures=failures)
    return probe, cal.ProbeMeasurement(t=capture.t_host, reprojection_rms_px=reprojection, translation_delta_m=dt,
                                       rotation_delta_rad=dr)


def drift_trend(ctx: BlockContext, ref: ProbeReference, opening: tuple[DriftProbe, cal.ProbeMeasurement | None],
                closing: tuple[DriftProbe, cal.ProbeMeasurement | None]) -> DriftTrend:
    """Quarantine from episode times and the drift trend; a passing closing probe quarantines nothing."""
    (p_open, m_open), (p_close, m_close) = opening, closing
    rate_t = rate_r = None
    if m_open is not None and m_close is not None:
        t_cross = (cal.threshold_crossing(m_open, m_close, ref.drift_limits)
                   if not (p_open.passed and p_close.passed) else None)
        minutes = max(m_close.t - m_open.t, 1e-9) / 60.0
        rate_t = float(np.linalg.norm(m_close.translation_delta_m - m_open.translation_delta_m) * 1e3 / minutes)
        rate_r = float(np.rad2deg(np.linalg.norm(m_close.rotation_delta_rad - m_open.rotation_delta_rad)) / minutes)
    elif not p_open.passed:
        t_cross = p_open.t_host  # no board at the opening probe: nothing in the block is vouched for
    elif not p_close.passed:
        # The board vanished by the close: the camera moved by an unknown amount at an unknown time after
        # the opening probe, so everything after it is suspect.
        t_cross = p_open.t_host
    else:
        t_cross = None
    quarantined = cal.episodes_after(ctx.episodes, t_cross)
    return DriftTrend(block_id=ctx.block.block_id, camera=ref.camera, epoch_id=ref.epoch.epoch_id,
                      t_open=p_open.t_host, t_close=p_close.t_host,
                      translation_rate_mm_per_min=rate_t, rotation_rate_deg_per_min=rate_r,
                      t_threshold_crossing=t_cross, first_quarantined_episode=quarantined[0] if quarantined else None,
                      last_quarantined_episode=quarantined[-1] if quarantined else None,
                      quarantined_episodes=quarantined)


# ------------------------------------------------------------------------------------------------
# Session
# ------------------------------------------------------------------------------------------------


def _one(ctx: BlockContext, purpose: str, camera: str, target: str) -> CalibrationCapture:
    block = ctx.block
    found = [c for c in block.captures if (c.purpose, c.camera, c.target) == (purpose, camera, target)]
    if len(found) != 1:
        raise InputError(ctx.manifest, f"block {block.block_id} has {len(found)} {purpose} captures of camera "
                                       f"{camera} on a {target}, expected 1", field="captures")
    return found[0]


@dataclass
class BlockResult:
    epochs: list[CalibrationEpoch]
    probes: list[DriftProbe] = field(default_factory=list)
    trends: list[DriftTrend] = field(default_factory=list)
    links: list[EpisodeCalibrationLink] = field(default_factory=list)
    not_applicable: list[CalibrationNotApplicable] = field(default_factory=list)
    unlinked_episodes: list[str] = field(default_factory=list)


def calibrate_block(store: RawStore, ctx: BlockContext, fk) -> BlockResult:
    block = ctx.block
    det = detect_capture(store, _one(ctx, "calibration", "scene", "free_board"))
    intr_epoch, intr = intrinsics_epoch(ctx, det)
    det = detect_capture(store, _one(ctx, "calibration", "scene", "fixture_board"))
    ext_epoch, ext = extrinsics_epoch(ctx, det, intr, intr_epoch)
    wrist = hand_eye_epochs(ctx, detect_capture(store, _one(ctx, "calibration", "wrist", "fixture_board")), fk)
    references = [
        ProbeReference("scene", "world", ext.T_world_camera, ext_epoch, intr_epoch, intr, ctx.cfg.probe),
        ProbeReference("wrist", "gripper", wrist.T_gripper_camera, wrist.epoch, wrist.intrinsics_epoch,
                       wrist.intrinsics, ctx.cfg.wrist_probe),
    ]
    result = BlockResult([intr_epoch, ext_epoch, wrist.intrinsics_epoch, wrist.epoch])
    for ref in references:
        measured = {purpose: run_probe(ctx, detect_capture(store, _one(ctx, purpose, ref.camera, "fixture_board")),
                                       ref, fk) for purpose in ("probe_open", "probe_close")}
        result.probes.extend(p for p, _m in measured.values())
        result.trends.append(drift_trend(ctx, ref, measured["probe_open"], measured["probe_close"]))
    result.links = [EpisodeCalibrationLink(episode_uuid=u, epochs={e.entity: e.epoch_id for e in result.epochs})
                    for u in block.episode_uuids]
    return result


# Why an imported block gets no estimate of each kind: the reasons the registry reports.
IMPORTED_NOT_APPLICABLE = {
    "extrinsics": "the source holds no views of a surveyed fixture: no camera pose in the world can be estimated",
    "hand_eye": "the source holds no fiducial views with arm joint positions: no camera-to-gripper transform can "
                "be estimated",
    "drift_probes": "the source holds no probe captures at the start and end of its recording: camera motion "
                    "during it is unknown, and nothing is quarantined for it",
    "intrinsics_estimate": "the source holds no fiducial captures: intrinsics, where linked, are the source's "
                           "camera_info as recorded, unverified (residual unknown)",
}


def imported_block(store: RawStore, ctx: BlockContext, session: ImportedSessionRecord) -> BlockResult:
    """Intrinsics epochs taken from the source's camera_info, one per distinct camera_info; nothing invented."""
    block = ctx.block
    groups: dict[tuple[str, str], list[ImportedEpisodeRecord]] = {}
    records = [store.record(u) for u in block.episode_uuids]
    for record in records:
        for camera, info in getattr(record, "camera_info", {}).items():
            groups.setdefault((camera, sha256_json(info.model_dump())), []).append(record)
    epochs, by_episode = [], {r.episode_uuid: {} for r in records}
    for (camera, digest), carriers in groups.items():
        info = carriers[0].camera_info[camera]
        refs = sorted({(r.source.file, r.source.sha256, r.source.locator) for r in carriers})
        size = next((c.width, c.height) for c in carriers[0].cameras if c.name == camera)
        entity = f"camera.{camera}.intrinsics"
        epoch = CalibrationEpoch(
            epoch_id=f"{entity}@{block.block_id}#{digest[:12]}", entity=entity, algorithm="source_camera_info",
            algorithm_version=f"{session.source.format}-{session.source.format_version}"
                              f"+{session.source.importer_version}",
            input_sample_hash=sha256_json({"camera_info": info.model_dump(), "sources": refs}),
            input_sources=[f"{file}#{locator}" if locator else file for file, _sha, locator in refs],
            parameters={"K": info.K, "dist": info.distortion, "image_size": [float(v) for v in size]},
            settings={"distortion_model": info.distortion_model, "source_field": info.source},
            residual=None, validation_poses=0, operator=None, time=None,
            first_episode=carriers[0].episode_uuid, last_episode=carriers[-1].episode_uuid, block_id=block.block_id)
        epochs.append(epoch)
        for record in carriers:
            by_episode[record.episode_uuid][entity] = epoch.epoch_id
    unlinked = [uuid for uuid, linked in by_episode.items() if not linked]
    not_applicable = [CalibrationNotApplicable(block_id=block.block_id, item=item, reason=reason)
                      for item, reason in IMPORTED_NOT_APPLICABLE.items()]
    if unlinked:
        not_applicable.append(CalibrationNotApplicable(
            block_id=block.block_id, item="camera_info",
            reason=f"{len(unlinked)} of {len(records)} episodes carry no camera_info: linked to no epoch"))
    return BlockResult(epochs, links=[EpisodeCalibrationLink(episode_uuid=u, epochs=e) for u, e in by_episode.items()],
                       not_applicable=not_applicable, unlinked_episodes=unlinked)


def calibrate_session(store_root: Path, cfg: CalibrateConfig) -> CalibrationRegistry:
    # The robot model turns recorded joint positions into gripper poses, as a cell's controller would.
    from demogate.sim.kinematics import ForwardKinematics

    store = RawStore(store_root)
    session = store.session()
    fk = None
    results, uncalibrated = [], []
    for b, block in enumerate(session.blocks):
        records = [store.record(u) for u in block.episode_uuids]
        ctx = BlockContext(block, [(r.episode_uuid, r.t_start, r.t_end) for r in records],
                           {c.name: (c.width, c.height) for c in records[0].cameras} if records else {}, cfg,
                           store_root / "manifest.json")
        if not block.captures:
            # Imported recordings carry no fiducial captures: nothing can be estimated, nothing is invented.
            uncalibrated.append(block.block_id)
            results.append(imported_block(store, ctx, session) if isinstance(session, ImportedSessionRecord)
                           else BlockResult([], links=[EpisodeCalibrationLink(episode_uuid=u, epochs={})
                                                       for u in block.episode_uuids],
                                            unlinked_episodes=list(block.episode_uuids)))
            continue
        if fk is None:
            if not session.robot:
                raise InputError(store_root / "manifest.json", "hand-eye needs the robot model; session names none",
                                 field="robot")
            fk = ForwardKinematics(session.robot)
        results.append(calibrate_block(store, ctx, fk))
        progress("calibrate", b + 1, len(session.blocks), block.block_id)
    drift = [t for r in results for t in r.trends]
    # An episode quarantined by both cameras' trends is listed once, in session order.
    quarantined = list(dict.fromkeys(u for t in drift for u in t.quarantined_episodes))
    return CalibrationRegistry(epochs=[e for r in results for e in r.epochs],
                               probes=[p for r in results for p in r.probes],
                               links=[link for r in results for link in r.links], quarantined_episodes=quarantined,
                               drift=drift, uncalibrated_blocks=uncalibrated,
                               unlinked_episodes=[u for r in results for u in r.unlinked_episodes],
                               not_applicable=[n for r in results for n in r.not_applicable])


def summary(registry: CalibrationRegistry) -> dict:
    """A few scalars for `dvc exp show`; per-epoch detail stays in the registry."""
    def worst(entity_suffix: str, key: str) -> float | None:
        values = [e.residual[key] for e in registry.epochs
                  if e.entity.endswith(entity_suffix) and e.residual and key in e.residual]
        return round(max(values), 4) if values else None

    return {
        "epochs": len(registry.epochs),
        "max_rms_px": worst("", "rms_px"),
        "scene_extrinsics_sigma_mm_max": worst("scene.extrinsics", "sigma_translation_mm"),
        "hand_eye_fixture_disagreement_mm_max": worst("hand_eye", "fixture_disagreement_mm"),
        "probes_failed": sum(not p.passed for p in registry.probes),
        "wrist_probes_failed": sum(not p.passed for p in registry.probes if p.camera == "wrist"),
        "quarantined_episodes": len(registry.quarantined_episodes),
        "source_intrinsics_epochs": sum(e.algorithm == "source_camera_info" for e in registry.epochs),
        "uncalibrated_blocks": len(registry.uncalibrated_blocks),
        "unlinked_episodes": len(registry.unlinked_episodes),
    }


def main() -> None:
    params = load_params(CalibrateParams)
    with atomic_outputs(OUT, SUMMARY) as (out, summary_file):
        registry = calibrate_session(STORE, params.calibrate)
        write_model(out / "registry.json", registry)
        write_json(summary_file, summary(registry))


if __name__ == "__main__":
    run_stage("calibrate", main)
