"""Rendered chessboard views for camera calibration, with the ground truth the calibrator should recover.

A chessboard image (white border, `inner_corners` inner corners) is generated as a PNG, loaded as a MuJoCo
texture on a thin mocap box, and rendered from the `scene` camera at varied poses. Conventions:

- board frame: origin at the board centre, x along the inner-corner columns, y along the rows, z out of the
  printed face (toward the camera); `board_corner_points` lists the inner corners in this frame, row-major.
- `camera_pose_world` returns T_world_camera in the OpenCV camera convention (x right, y down, z forward),
  not MuJoCo's (which looks along -z with y up), because that is what cv2/pycolmap calibrators estimate.
- `camera_intrinsics` follows OpenCV pixel coordinates (pixel centres at integer coordinates), so the
  principal point of a centred pinhole is ((W - 1) / 2, (H - 1) / 2).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demogate.sim.scene import (  # noqa: E402
    GROUP_ENV,
    PegSpec,
    RobotSpec,
    SceneSpec,
    SCENES,
    build_spec,
    get_robot,
    mat_to_quat,
)

_CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class BoardSpec:
    inner_corners: tuple[int, int] = (7, 5)  # (columns, rows), as cv2.findChessboardCorners' patternSize
    square_m: float = 0.02
    border_squares: float = 1.0  # white margin around the squares, in squares
    px_per_square: int = 40

    @property
    def squares(self) -> tuple[int, int]:
        return self.inner_corners[0] + 1, self.inner_corners[1] + 1

    @property
    def size_m(self) -> tuple[float, float]:
        c, r = self.squares
        return (c + 2 * self.border_squares) * self.square_m, (r + 2 * self.border_squares) * self.square_m


def board_image(board: BoardSpec = BoardSpec()) -> np.ndarray:
    """RGB uint8 image of the printed board; the top-left square is black."""
    c, r = board.squares
    p = board.px_per_square
    b = int(round(board.border_squares * p))
    img = np.full((r * p + 2 * b, c * p + 2 * b, 3), 255, np.uint8)
    for i in range(r):
        for j in range(c):
            if (i + j) % 2 == 0:
                img[b + i * p : b + (i + 1) * p, b + j * p : b + (j + 1) * p] = 0
    return img


def board_png(board: BoardSpec = BoardSpec()) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(board_image(board), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding of the chessboard failed")
    return buf.tobytes()


def board_corner_points(board: BoardSpec = BoardSpec()) -> np.ndarray:
    """(cols*rows, 3) inner-corner coordinates in the board frame, row-major from the (-x, -y) corner."""
    nc, nr = board.inner_corners
    xs = (np.arange(nc) - (nc - 1) / 2) * board.square_m
    ys = (np.arange(nr) - (nr - 1) / 2) * board.square_m
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


def camera_intrinsics(model: mujoco.MjModel, camera: str, width: int, height: int) -> np.ndarray:
    cid = model.camera(camera).id
    fovy = np.deg2rad(model.cam_fovy[cid])
    f = 0.5 * height / np.tan(fovy / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def camera_pose_world(model: mujoco.MjModel, data: mujoco.MjData, camera: str) -> np.ndarray:
    """T_world_camera (4x4), OpenCV axes. Needs kinematics computed on `data` (mj_forward/mj_kinematics)."""
    cid = model.camera(camera).id
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cid].reshape(3, 3) @ _CV_FROM_MJ
    T[:3, 3] = data.cam_xpos[cid]
    return T


def _board_model(robot: RobotSpec, scene: SceneSpec, board: BoardSpec, width: int, height: int) -> mujoco.MjModel:
    spec = build_spec(robot, scene, PegSpec())
    spec.visual.global_.offwidth = width
    spec.visual.global_.offheight = height
    png = board_png(board)
    img = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    tex = spec.add_texture(name="chessboard", type=mujoco.mjtTexture.mjTEXTURE_2D)
    tex.width, tex.height, tex.nchannel = img.shape[1], img.shape[0], 3
    # MuJoCo samples 2D textures with v pointing up the face, the image's rows go down: flip rows.
    tex.data = np.ascontiguousarray(img[::-1]).tobytes()
    mat = spec.add_material(name="chessboard", specular=0.0, shininess=0.0, emission=0.35)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "chessboard"
    w, h = board.size_m
    body = spec.worldbody.add_body(name="board", mocap=True, pos=[0, 0, -1.0])
    body.add_geom(
        name="board_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[w / 2, h / 2, 0.002], pos=[0, 0, -0.002],
        material="chessboard", contype=0, conaffinity=0, group=GROUP_ENV,
    )
    return spec.compile()


def _random_board_pose(rng, T_wc: np.ndarray, K: np.ndarray, board: BoardSpec, width: int, height: int):
    """A board pose facing the camera, fully inside the image (rejection sampling)."""
    w, h = board.size_m
    outline = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]])
    f = K[0, 0]
    # Depths at which the board spans roughly 55-90% of the shorter image side.
    span_px = f * max(w, h)
    d_near = span_px / (0.90 * min(width, height))
    d_far = span_px / (0.55 * min(width, height))
    for _ in range(200):
        depth = rng.uniform(d_near, d_far)
        # Keep the board within ~70% of the field of view at that depth.
        u = rng.uniform(0.15, 0.85) * width
        v = rng.uniform(0.15, 0.85) * height
        p_c = np.array([(u - K[0, 2]) / f * depth, (v - K[1, 2]) / f * depth, depth])
        # Board z must point at the camera: in camera coordinates that is -z_cam, then tilt and spin it.
        tilt_axis = rng.normal(size=2)
        tilt_axis = np.array([*tilt_axis / np.linalg.norm(tilt_axis), 0.0])
        tilt = np.deg2rad(rng.uniform(5, 35))
        spin = np.deg2rad(rng.uniform(-25, 25))
        r_face = np.diag([1.0, -1.0, -1.0])  # board x = cam x, board y = -cam y, board z = -cam z
        r_spin = cv2.Rodrigues(np.array([0.0, 0.0, spin]))[0]
        r_tilt = cv2.Rodrigues(tilt_axis * tilt)[0]
        R_cb = r_tilt @ r_face @ r_spin
        pts_c = (R_cb @ outline.T).T + p_c
        if np.any(pts_c[:, 2] < 0.1):
            continue
        uv = (K @ (pts_c / pts_c[:, 2:3]).T).T[:, :2]
        margin = 4
        if np.all(uv[:, 0] > margin) and np.all(uv[:, 0] < width - margin) and np.all(uv[:, 1] > margin) and np.all(
            uv[:, 1] < height - margin
        ):
            T_cb = np.eye(4)
            T_cb[:3, :3], T_cb[:3, 3] = R_cb, p_c
            return T_wc @ T_cb
    raise RuntimeError("could not place the chessboard inside the camera view")


def _board_unoccluded(model, data, T_wc: np.ndarray, T_wb: np.ndarray, board: BoardSpec) -> bool:
    """True when rays from the camera to every inner corner and outline corner hit the board first."""
    w, h = board.size_m
    inset = 0.98
    outline = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]]) * inset
    pts_b = np.vstack([board_corner_points(board), outline])
    pts_w = (T_wb[:3, :3] @ pts_b.T).T + T_wb[:3, 3]
    board_geom = model.geom("board_geom").id
    origin = T_wc[:3, 3].copy()
    geomid = np.zeros(1, np.int32)
    for p in pts_w:
        vec = p - origin
        mujoco.mj_ray(model, data, origin, vec, None, 1, -1, geomid)
        if geomid[0] != board_geom:
            return False
    return True


def render_board_views(
    robot: str | RobotSpec = "panda",
    scene: str | SceneSpec | None = None,
    n_views: int = 12,
    image_size: tuple[int, int] | int = (480, 640),
    seed: int = 0,
    board: BoardSpec = BoardSpec(),
    camera: str = "scene",
    supersample: int | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Render the board at `n_views` poses. Returns [(RGB uint8 image (H, W, 3), T_world_board 4x4)].

    Use `camera_intrinsics(model, camera, W, H)` at the returned image size (not the supersampled one)."""
    robot = get_robot(robot) if isinstance(robot, str) else robot
    scene = SCENES[scene] if isinstance(scene, str) else (scene or SceneSpec())
    height, width = (image_size, image_size) if isinstance(image_size, int) else image_size
    # Supersample then area-average, as a lens and pixel footprint would: without it, small images alias the
    # square edges into staircases the corner detectors reject.
    ss = supersample or max(1, int(np.ceil(480 / min(height, width))))
    model = _board_model(robot, scene, board, width * ss, height * ss)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    K = camera_intrinsics(model, camera, width, height)
    T_wc = camera_pose_world(model, data, camera)
    rng = np.random.default_rng([seed, 31])
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.geomgroup[0] = opt.geomgroup[GROUP_ENV] = 1
    opt.sitegroup[:] = 0
    mocap = model.body("board").mocapid[0]
    views = []
    with mujoco.Renderer(model, height * ss, width * ss) as renderer:
        for _ in range(n_views):
            for _attempt in range(100):
                T_wb = _random_board_pose(rng, T_wc, K, board, width, height)
                data.mocap_pos[mocap] = T_wb[:3, 3]
                data.mocap_quat[mocap] = mat_to_quat(T_wb[:3, :3])
                mujoco.mj_forward(model, data)
                if _board_unoccluded(model, data, T_wc, T_wb, board):
                    break
            else:
                raise RuntimeError(f"no unoccluded chessboard pose for camera {camera!r}")
            renderer.update_scene(data, camera=camera, scene_option=opt)
            img = renderer.render()
            if ss > 1:
                # Integer area averaging keeps the pinhole model: K at (W, H) is exact for the result.
                img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
            views.append((img.copy(), T_wb))
    return views


def board_model_for(robot: str | RobotSpec = "panda", scene: str | SceneSpec | None = None,
                    image_size: tuple[int, int] = (480, 640), board: BoardSpec = BoardSpec()) -> mujoco.MjModel:
    """The model render_board_views renders (same cameras as the episode model), for intrinsics/pose look-ups."""
    robot = get_robot(robot) if isinstance(robot, str) else robot
    scene = SCENES[scene] if isinstance(scene, str) else (scene or SceneSpec())
    return _board_model(robot, scene, board, image_size[1], image_size[0])


__all__ = [
    "BoardSpec",
    "board_corner_points",
    "board_image",
    "board_model_for",
    "board_png",
    "camera_intrinsics",
    "camera_pose_world",
    "render_board_views",
]
