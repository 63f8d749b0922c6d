"""Calibration geometry shared by the calibrate stage, its tests and the accuracy benchmark.

Pure functions on arrays: no files, no simulator. Conventions, fixed here for every caller:

- Transforms are 4x4 homogeneous matrices named ``T_<to>_<from>``: ``T_world_camera`` maps camera
  coordinates into the world. Cameras use OpenCV axes (x right, y down, z forward) and OpenCV pixel
  coordinates (pixel centres at integer coordinates).
- The chessboard frame has its origin at the board centre, x along the inner-corner columns, y along the
  rows, z out of the printed face; corners are listed row-major from the (-x, +y) corner, the one nearest
  the printed top-left square, which is black. With that, the order of detected corners is fixed by the
  print itself, so a board mounted at a surveyed pose gives the camera pose, not one of its mirror images.
- Pose errors are reported as translation in mm and rotation angle in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

ALGORITHM_VERSION = "demogate.calibration/1"
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


# ------------------------------------------------------------------------------------------------
# Rigid transforms
# ------------------------------------------------------------------------------------------------


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, float)
    T[:3, 3] = np.asarray(t, float).ravel()
    return T


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def rotvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def rotation(v: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(v, float).reshape(3, 1))[0]


def pose_delta(T_a: np.ndarray, T_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How pose ``a`` differs from ``b`` (both T_world_x): translation a - b (m) and rotation vector of
    R_a R_b^T (rad), both in the world frame."""
    return T_a[:3, 3] - T_b[:3, 3], rotvec(T_a[:3, :3] @ T_b[:3, :3].T)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two poses of the same frame."""
    dt, dr = pose_delta(T_est, T_true)
    return float(np.linalg.norm(dt) * 1e3), float(np.rad2deg(np.linalg.norm(dr)))


# ------------------------------------------------------------------------------------------------
# The printed board
# ------------------------------------------------------------------------------------------------


def chessboard_corners(inner_corners: tuple[int, int], square_m: float) -> np.ndarray:
    """(cols*rows, 3) inner-corner coordinates in the board frame, row-major from the (-x, +y) corner."""
    nc, nr = inner_corners
    xs = (np.arange(nc) - (nc - 1) / 2) * square_m
    ys = ((nr - 1) / 2 - np.arange(nr)) * square_m
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


def square_is_black(row: int, col: int) -> bool:
    """Square (row from the printed top, column from the left) of the printed board; top-left is black."""
    return (row + col) % 2 == 0


def board_is_asymmetric(inner_corners: tuple[int, int]) -> bool:
    """A board whose print changes under a half turn: its detected corners have a unique order.

    Rotating a board of c x r squares by 180 degrees maps square (i, j) to (r-1-i, c-1-j); the colours
    swap exactly when c + r is odd, which for inner corners (c-1, r-1) means their sum is odd too."""
    return (inner_corners[0] + inner_corners[1]) % 2 == 1


def _square_centres(inner_corners: tuple[int, int], square_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Board-frame centres of the squares that touch the inner-corner grid, with their printed colour."""
    nc, nr = inner_corners
    pts, black = [], []
    for i in range(nr + 1):  # printed rows, top first (board +y)
        for j in range(nc + 1):
            pts.append([(j - nc / 2) * square_m, (nr / 2 - i) * square_m, 0.0])
            black.append(square_is_black(i, j))
    return np.array(pts), np.array(black)


def order_corners(gray: np.ndarray, corners: np.ndarray, inner_corners: tuple[int, int],
                  square_m: float) -> np.ndarray | None:
    """Reorder detected corners into the board-frame order of `chessboard_corners`, or None.

    A detector may start its grid at any outer corner. Of the four grid orders, two are mirror images (the
    printed face would point away from the camera) and are dropped by the sign of the image-space cross
    product; of the two half-turn related ones, the one whose homography puts dark pixels on the black
    squares wins. On a symmetric board the colours cannot decide and the detector's order is kept."""
    nc, nr = inner_corners
    grid = corners.reshape(nr, nc, 2)
    candidates = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    obj = chessboard_corners(inner_corners, square_m)[:, :2]
    centres, black = _square_centres(inner_corners, square_m)
    best, best_score = None, -np.inf
    for cand in candidates:
        flat = cand.reshape(-1, 2)
        e_col, e_row = flat[1] - flat[0], flat[nc] - flat[0]
        # Board +x runs along a row, +y up the print; seen from the front that is a negative 2D cross
        # product in image coordinates (v grows downward).
        if e_col[0] * (-e_row[1]) - e_col[1] * (-e_row[0]) >= 0:
            continue
        H, _ = cv2.findHomography(obj, flat)
        if H is None:
            continue
        uv = cv2.perspectiveTransform(centres[None, :, :2], H)[0]
        inside = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= gray.shape[1] - 1) & (uv[:, 1] <= gray.shape[0] - 1)
        if inside.sum() < 4:
            continue
        values = gray[np.round(uv[inside, 1]).astype(int), np.round(uv[inside, 0]).astype(int)].astype(float)
        score = values[~black[inside]].mean() - values[black[inside]].mean()
        if score > best_score:
            best, best_score = flat, score
    if best is None or (board_is_asymmetric(inner_corners) and best_score <= 0):
        return None
    return best.astype(np.float64)


def detect_corners(gray: np.ndarray, inner_corners: tuple[int, int], square_m: float) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) in board-frame order, or None when the board is not found."""
    # The classic quad detector takes milliseconds on sharp full-resolution captures; the sector-based one
    # (a hundred times slower) still finds boards in the blur of small images, so it is the fallback.
    pattern = tuple(inner_corners)
    found, corners = cv2.findChessboardCorners(
        gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
    if not found:
        found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not found:
        return None
    corners = corners.reshape(-1, 2).astype(np.float32)
    # Saddle-point refinement, once squares are large enough for its window (kept inside the neighbouring
    # squares). The sector detector's own sub-pixel estimate carries a pattern-dependent bias that tilts
    # the pose of a board seen nearly face-on (a few mm at 0.7 m on the renders here); this one does not.
    nc = inner_corners[0]
    grid = corners.reshape(-1, nc, 2)
    square_px = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    if square_px >= 12:
        half = int(np.clip(round(0.25 * square_px), 3, 8))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2), (half, half), (-1, -1), criteria).reshape(-1, 2)
    return order_corners(gray, corners, inner_corners, square_m)


# ------------------------------------------------------------------------------------------------
# Intrinsics
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntrinsicsEstimate:
    K: np.ndarray
    dist: np.ndarray  # OpenCV order k1, k2, p1, p2, k3
    rms_px: float
    image_size: tuple[int, int]  # (width, height)
    std: dict[str, float]  # OpenCV's standard deviations of fx, fy, cx, cy, k1, k2 (px / unitless)
    per_view_rms_px: np.ndarray
    T_camera_board: list[np.ndarray]  # the board pose of every view: the validation poses


def calibrate_intrinsics(corners: list[np.ndarray], board_points: np.ndarray, image_size: tuple[int, int],
                         fix_aspect_ratio: bool, distortion: str) -> IntrinsicsEstimate:
    """OpenCV calibrateCamera on chessboard views (each (N, 2) corners against `board_points`)."""
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0
    if distortion == "k1k2":
        # k3 and the tangential terms are not observable from a few dozen views of a small board and only
        # trade off against the principal point.
        flags |= cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    obj = [board_points.astype(np.float32)] * len(corners)
    img = [c.reshape(-1, 1, 2).astype(np.float32) for c in corners]
    w, h = image_size
    # With FIX_ASPECT_RATIO OpenCV keeps fx/fy of the initial guess, so the guess must be square pixels;
    # a rough focal length also keeps the first iterations away from degenerate solutions.
    K0 = np.array([[float(max(w, h)), 0, (w - 1) / 2], [0, float(max(w, h)), (h - 1) / 2], [0, 0, 1]])
    rms, K, dist, rvecs, tvecs, std_intr, _std_extr, per_view = cv2.calibrateCameraExtended(
        obj, img, (w, h), K0, None, flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    std_intr = std_intr.ravel()
    names = ("fx", "fy", "cx", "cy", "k1", "k2")
    return IntrinsicsEstimate(
        K=K, dist=dist.ravel()[:5], rms_px=float(rms), image_size=(w, h),
        std={n: float(v) for n, v in zip(names, std_intr)}, per_view_rms_px=per_view.ravel(),
        T_camera_board=[make_transform(rotation(r), t) for r, t in zip(rvecs, tvecs)],
    )


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """K of the same camera at another resolution (a binned or resized stream of the same sensor).

    Pixel centres sit at integer coordinates, so a pixel edge is at -0.5: u' = s (u + 0.5) - 0.5."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])
    return S @ K


def project(points_world: np.ndarray, T_camera_world: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    R, t = T_camera_world[:3, :3], T_camera_world[:3, 3]
    uv, _ = cv2.projectPoints(np.asarray(points_world, float), rotvec(R), t, K, np.asarray(dist, float))
    return uv.reshape(-1, 2)


def rms(residuals: np.ndarray) -> float:
    """Root mean square of 2D residual lengths (px)."""
    return float(np.sqrt(np.mean(np.sum(np.asarray(residuals).reshape(-1, 2) ** 2, axis=1))))


# ------------------------------------------------------------------------------------------------
# Absolute pose with covariance (pycolmap)
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseEstimate:
    T_world_camera: np.ndarray
    # 6x6 covariance of the camera pose in the world: [rotation vector of the world-frame perturbation (rad),
    # camera centre (m)], scaled by the measured pixel residual.
    covariance: np.ndarray
    rms_px: float
    n_points: int
    n_inliers: int

    @property
    def sigma_translation_mm(self) -> float:
        """1-sigma of the camera centre along its worst direction."""
        return float(np.sqrt(np.linalg.eigvalsh(self.covariance[3:, 3:]).max()) * 1e3)

    @property
    def sigma_rotation_deg(self) -> float:
        return float(np.rad2deg(np.sqrt(np.linalg.eigvalsh(self.covariance[:3, :3]).max())))


def colmap_camera(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int]) -> pycolmap.Camera:
    """The OpenCV camera as a COLMAP FULL_OPENCV camera.

    COLMAP puts pixel centres at +0.5, OpenCV at integers; 2D points are passed in OpenCV coordinates
    together with an OpenCV principal point, so the half-pixel shift cancels in the projection."""
    d = np.zeros(5)
    d[: len(dist)] = np.asarray(dist, float)[:5]
    k1, k2, p1, p2, k3 = d
    params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]
    return pycolmap.Camera(model="FULL_OPENCV", width=int(image_size[0]), height=int(image_size[1]), params=params)


def estimate_camera_pose(points2d: np.ndarray, points_world: np.ndarray, K: np.ndarray, dist: np.ndarray,
                         image_size: tuple[int, int], ransac_max_error_px: float = 4.0) -> PoseEstimate | None:
    """Camera pose from 2D-3D correspondences: pycolmap's LO-RANSAC P3P + refinement, with covariance.

    pycolmap returns the covariance of cam_from_world for unit pixel noise, with the rotation in the
    tangent space of the unit quaternion (half the rotation-vector angle: verified against Monte Carlo in
    tests/lib/test_calibration.py) perturbed on the left, then translation. It is rescaled here by the
    residual variance and carried over to the camera's pose in the world."""
    points2d = np.asarray(points2d, float).reshape(-1, 2)
    points_world = np.asarray(points_world, float).reshape(-1, 3)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = ransac_max_error_px
    est.ransac.random_seed = 0  # deterministic registry for the same inputs
    result = pycolmap.estimate_and_refine_absolute_pose(
        points2d, points_world, colmap_camera(K, dist, image_size), est, pycolmap.AbsolutePoseRefinementOptions(),
        return_covariance=True)
    if result is None:
        return None
    cam_from_world = result["cam_from_world"]
    R = np.asarray(cam_from_world.rotation.matrix())
    t = np.asarray(cam_from_world.translation)
    T_camera_world = make_transform(R, t)
    inliers = np.asarray(result["inlier_mask"], bool)
    residual = project(points_world[inliers], T_camera_world, K, dist) - points2d[inliers]
    n = int(inliers.sum())
    # Per-coordinate noise variance with the six pose parameters' degrees of freedom removed.
    sigma2 = float(np.sum(residual**2) / max(2 * n - 6, 1))
    half_angle_to_rotvec = np.diag([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    cov_cam = sigma2 * half_angle_to_rotvec @ np.asarray(result["covariance"]) @ half_angle_to_rotvec
    # Camera in the world: R_wc = R^T, C = -R^T t. A left perturbation exp(dr) R, t + dt moves them by
    # dw = -R^T dr (world-frame rotation) and dC = -R^T [t]x dr - R^T dt (first order).
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    J = np.zeros((6, 6))
    J[:3, :3] = -R.T
    J[3:, :3] = -R.T @ tx
    J[3:, 3:] = -R.T
    return PoseEstimate(T_world_camera=invert(T_camera_world), covariance=J @ cov_cam @ J.T,
                        rms_px=rms(residual), n_points=len(points2d), n_inliers=n)


def board_pose_in_camera(corners: np.ndarray, board_points: np.ndarray, K: np.ndarray,
                         dist: np.ndarray) -> np.ndarray:
    """T_camera_board of one view by iterative PnP (the per-view poses hand-eye calibration consumes)."""
    ok, r, t = cv2.solvePnP(board_points.astype(np.float64), corners.astype(np.float64), K, dist,
                            flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("solvePnP failed on a detected board")
    return make_transform(rotation(r), t)


# ------------------------------------------------------------------------------------------------
# Hand-eye
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandEyeEstimate:
    T_gripper_camera: np.ndarray
    # 6x6 bootstrap covariance over the views: [rotation vector (rad), translation (m)] of T_gripper_camera.
    covariance: np.ndarray
    # The board is static, so every view's T_world_board through the chain should agree; their spread
    # measures how well the solution closes the loop.
    board_spread_mm: float
    board_spread_deg: float


def _hand_eye(T_world_gripper: list[np.ndarray], T_camera_board: list[np.ndarray], method: str) -> np.ndarray:
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_world_gripper], [T[:3, 3].reshape(3, 1) for T in T_world_gripper],
        [T[:3, :3] for T in T_camera_board], [T[:3, 3].reshape(3, 1) for T in T_camera_board],
        method=HAND_EYE_METHODS[method])
    return make_transform(R, t)


def calibrate_hand_eye(T_world_gripper: list[np.ndarray], T_camera_board: list[np.ndarray], method: str = "park",
                       bootstrap: int = 32, seed: int = 0) -> HandEyeEstimate:
    """OpenCV calibrateHandEye (eye-in-hand): gripper poses from forward kinematics, board poses from PnP."""
    X = _hand_eye(T_world_gripper, T_camera_board, method)
    boards = [Tg @ X @ Tc for Tg, Tc in zip(T_world_gripper, T_camera_board)]
    ref = boards[0]
    deltas = [pose_delta(Tb, ref) for Tb in boards]
    mean_t = np.mean([d[0] for d in deltas], axis=0)
    mean_r = np.mean([d[1] for d in deltas], axis=0)
    spread_t = [np.linalg.norm(d[0] - mean_t) for d in deltas]
    spread_r = [np.linalg.norm(d[1] - mean_r) for d in deltas]
    rng = np.random.default_rng(seed)
    samples = []
    n = len(T_world_gripper)
    for _ in range(bootstrap):
        idx = rng.choice(n, n, replace=True)
        if len(set(idx.tolist())) < 3:
            continue
        Xb = _hand_eye([T_world_gripper[i] for i in idx], [T_camera_board[i] for i in idx], method)
        samples.append(np.r_[rotvec(Xb[:3, :3] @ X[:3, :3].T), Xb[:3, 3] - X[:3, 3]])
    cov = np.cov(np.array(samples).T) if len(samples) > 6 else np.full((6, 6), np.nan)
    return HandEyeEstimate(T_gripper_camera=X, covariance=cov,
                           board_spread_mm=float(np.sqrt(np.mean(np.square(spread_t))) * 1e3),
                           board_spread_deg=float(np.rad2deg(np.sqrt(np.mean(np.square(spread_r))))))


# ------------------------------------------------------------------------------------------------
# Drift between an opening and a closing probe
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProbeMeasurement:
    """What one drift probe saw against the epoch: reprojection (px) and the re-estimated pose change."""

    t: float
    reprojection_rms_px: float
    translation_delta_m: np.ndarray  # camera centre, probe - epoch, world frame
    rotation_delta_rad: np.ndarray  # rotation vector of R_probe R_epoch^T, world frame


@dataclass(frozen=True)
class DriftLimits:
    max_reprojection_px: float
    max_translation_mm: float
    max_rotation_deg: float


def drift_ratio(reprojection_px: float, translation_m: np.ndarray, rotation_rad: np.ndarray,
                limits: DriftLimits) -> float:
    """Largest measure-to-limit ratio: above 1 the calibration no longer describes the camera."""
    return max(reprojection_px / limits.max_reprojection_px,
               float(np.linalg.norm(translation_m)) * 1e3 / limits.max_translation_mm,
               float(np.rad2deg(np.linalg.norm(rotation_rad))) / limits.max_rotation_deg)


def threshold_crossing(opening: ProbeMeasurement, closing: ProbeMeasurement, limits: DriftLimits,
                       samples: int = 2001) -> float | None:
    """Estimated time at which the drift crossed a limit, assuming it grew linearly between the probes.

    The pose change is interpolated as a vector (a steady drift moves the camera along a line, so the
    distance from the epoch pose is not linear when the opening probe already saw a small offset) and the
    reprojection error as a scalar. None when neither probe nor anything between them crosses a limit;
    the opening time when the opening probe itself already fails."""
    if drift_ratio(opening.reprojection_rms_px, opening.translation_delta_m, opening.rotation_delta_rad, limits) > 1:
        return opening.t
    for s in np.linspace(0.0, 1.0, samples):
        ratio = drift_ratio(
            (1 - s) * opening.reprojection_rms_px + s * closing.reprojection_rms_px,
            (1 - s) * opening.translation_delta_m + s * closing.translation_delta_m,
            (1 - s) * opening.rotation_delta_rad + s * closing.rotation_delta_rad, limits)
        if ratio > 1:
            return float(opening.t + s * (closing.t - opening.t))
    return None


def episodes_after(episodes: list[tuple[str, float, float]], t_cross: float | None) -> list[str]:
    """Episodes (uuid, t_start, t_end) that were still running, or started, after the crossing time."""
    if t_cross is None:
        return []
    return [uuid for uuid, _t0, t1 in episodes if t1 > t_cross]
