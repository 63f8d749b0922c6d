"""Rendered chessboard views for camera calibration, with the ground truth the calibrator should recover.

A chessboard image (white border, `inner_corners` inner corners) is generated as a PNG, loaded as a MuJoCo
texture on a thin mocap box, and rendered in the cell's own model (robot at home, table, fixture, peg), so
the calibration images show what the episodes' cameras see. Three kinds of capture are rendered:

- free-held board at random poses in front of a camera (intrinsics, `render_board_views`);
- the board on a surveyed stand (`FixtureSpec`) seen by the scene camera (extrinsics, drift probes);
- the same stand seen by the wrist camera while the arm visits planned joint configurations (hand-eye,
  `plan_hand_eye_poses`).

Conventions (shared with demogate.calibration, which defines the board frame):

- board frame: origin at the board centre, x along the inner-corner columns, y along the rows toward the
  printed top, z out of the printed face; `board_corner_points` lists the inner corners row-major from the
  (-x, +y) corner. The printed top-left square is black.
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
import mink  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demogate.calibration import chessboard_corners, invert, make_transform, rotation  # noqa: E402
from demogate.sim.scene import (  # noqa: E402
    GROUP_ENV,
    ROBOT_PREFIX,
    PegSpec,
    RobotSpec,
    SceneSpec,
    SCENES,
    build_cell,
    build_spec,
    get_robot,
    mat_to_quat,
    quat_to_mat,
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


@dataclass(frozen=True)
class FixtureSpec:
    """A calibration board on a stand whose pose in the world was surveyed, as a cell's fixture would be.

    The stand is mounted for calibrations and probes only (on locating pins that reproduce its pose), so
    the episodes' images never show it. Its face is turned `tilt_deg` from straight up toward +x, the side
    the scene cameras look from, so the scene camera sees it at a moderate angle while the wrist camera can
    still look down on it from poses the arm reaches."""

    fixture_id: str = "board_stand"
    version: str = "stand-v1"
    centre_m: tuple[float, float, float] = (0.20, 0.0, 0.06)  # world
    tilt_deg: float = 20.0
    yaw_deg: float = 0.0  # about world z, applied after the tilt

    def T_world_board(self) -> np.ndarray:
        tilt = rotation([0.0, np.deg2rad(self.tilt_deg), 0.0])
        yaw = rotation([0.0, 0.0, np.deg2rad(self.yaw_deg)])
        return make_transform(yaw @ tilt, self.centre_m)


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
    """(cols*rows, 3) inner-corner coordinates in the board frame, row-major from the (-x, +y) corner."""
    return chessboard_corners(board.inner_corners, board.square_m)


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


def mujoco_camera_mount(T_parent_camera: np.ndarray) -> tuple[float, ...]:
    """T_parent_camera (OpenCV axes) -> (x, y, z, qw, qx, qy, qz) of a MuJoCo camera in its parent body's
    frame, the form `SceneSpec.scene_camera_mount` (world body) and `wrist_camera_mount` (gripper root) take."""
    quat = mat_to_quat(np.asarray(T_parent_camera)[:3, :3] @ _CV_FROM_MJ)
    return tuple(float(v) for v in (*np.asarray(T_parent_camera)[:3, 3], *quat))


def camera_mount_transform(pos, quat) -> np.ndarray:
    """(position, MuJoCo wxyz quaternion) of a camera in its parent body -> T_parent_camera, OpenCV axes."""
    return make_transform(quat_to_mat(quat) @ _CV_FROM_MJ, pos)


def _board_model(robot: RobotSpec, scene: SceneSpec, board: BoardSpec, width: int, height: int) -> mujoco.MjModel:
    spec = build_spec(robot, scene, PegSpec())
    spec.visual.global_.offwidth = width
    spec.visual.global_.offheight = height
    png = board_png(board)
    img = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    tex = spec.add_texture(name="chessboard", type=mujoco.mjtTexture.mjTEXTURE_2D)
    tex.width, tex.height, tex.nchannel = img.shape[1], img.shape[0], 3
    # MuJoCo samples 2D textures with v pointing up the face, the image's rows go down: flip rows, so the
    # printed top lies toward board +y.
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


class CalibrationRig:
    """The cell's model with a chessboard body and the robot at home: renders every calibration capture.

    Images come out at `image_size` (H, W), rendered `supersample` times larger and area-averaged, as a
    lens and pixel footprint would average: without it the square edges alias into staircases that bias
    sub-pixel corners. Intrinsics at the output size are exact (`camera_intrinsics(rig.model, ...)` scaled
    by `rig.K`)."""

    def __init__(self, robot: str | RobotSpec = "panda", scene: str | SceneSpec | None = None,
                 board: BoardSpec = BoardSpec(), image_size: tuple[int, int] = (480, 640),
                 supersample: int | None = None):
        self.robot = get_robot(robot) if isinstance(robot, str) else robot
        self.scene = SCENES[scene] if isinstance(scene, str) else (scene or SceneSpec())
        self.board = board
        self.height, self.width = image_size
        self.ss = supersample or max(2, int(np.ceil(480 / min(self.height, self.width))))
        self.model = _board_model(self.robot, self.scene, board, self.width * self.ss, self.height * self.ss)
        self.data = mujoco.MjData(self.model)
        # The board model adds only a mocap body, so the cell's home configuration fits its qpos.
        self.home_qpos = build_cell(self.robot, SceneSpec(), PegSpec()).home_qpos()
        self.data.qpos[:] = self.home_qpos
        jids = [self.model.joint(n).id for n in self.robot.model_joint_names]
        self.arm_qpos_adr = np.array([self.model.jnt_qposadr[j] for j in jids])
        self.arm_dof_adr = np.array([self.model.jnt_dofadr[j] for j in jids])
        self._mocap = self.model.body("board").mocapid[0]
        self._board_geom = self.model.geom("board_geom").id
        self._env_geoms = {i for i in range(self.model.ngeom) if self.model.geom_group[i] == GROUP_ENV} - {
            self._board_geom}
        self._renderer: mujoco.Renderer | None = None
        self.option = mujoco.MjvOption()
        # What the episodes draw: environment plus the robot's collision meshes, no sites.
        self.option.geomgroup[:] = 0
        self.option.geomgroup[0] = self.option.geomgroup[GROUP_ENV] = 1
        self.option.sitegroup[:] = 0
        mujoco.mj_forward(self.model, self.data)

    # -- state -------------------------------------------------------------------------------------

    def K(self, camera: str) -> np.ndarray:
        return camera_intrinsics(self.model, camera, self.width, self.height)

    def T_world_camera(self, camera: str) -> np.ndarray:
        return camera_pose_world(self.model, self.data, camera)

    def T_world_site(self, site: str) -> np.ndarray:
        s = self.data.site(site)
        return make_transform(s.xmat.reshape(3, 3), s.xpos)

    def set_scene_camera(self, T_world_camera: np.ndarray) -> None:
        """Move the (world-mounted) scene camera, e.g. to the perturbed pose of a calibration epoch."""
        cid = self.model.camera("scene").id
        if self.model.cam_bodyid[cid] != 0:
            raise ValueError("the scene camera is expected on the world body")
        pose = mujoco_camera_mount(T_world_camera)
        self.model.cam_pos[cid] = pose[:3]
        self.model.cam_quat[cid] = pose[3:]
        mujoco.mj_forward(self.model, self.data)

    def set_wrist_camera(self, T_tcp_camera: np.ndarray) -> None:
        """Remount the wrist camera so that its pose in the tool (tcp) frame is `T_tcp_camera`: the true
        hand-eye of a perturbed bracket. The camera stays on its gripper body and moves with the arm."""
        cid = self.model.camera("wrist").id
        body = self.data.body(int(self.model.cam_bodyid[cid]))
        T_body_tcp = invert(make_transform(body.xmat.reshape(3, 3), body.xpos)) @ self.T_world_site("tcp")
        pose = mujoco_camera_mount(T_body_tcp @ np.asarray(T_tcp_camera, float))
        self.model.cam_pos[cid] = pose[:3]
        self.model.cam_quat[cid] = pose[3:]
        mujoco.mj_forward(self.model, self.data)

    def place_board(self, T_world_board: np.ndarray) -> None:
        self.data.mocap_pos[self._mocap] = T_world_board[:3, 3]
        self.data.mocap_quat[self._mocap] = mat_to_quat(T_world_board[:3, :3])
        mujoco.mj_forward(self.model, self.data)

    def set_arm(self, q: np.ndarray) -> None:
        self.data.qpos[:] = self.home_qpos
        self.data.qpos[self.arm_qpos_adr] = q
        mujoco.mj_forward(self.model, self.data)

    def arm_q(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos_adr].copy()

    # -- checks ------------------------------------------------------------------------------------

    def board_in_view(self, camera: str, T_world_board: np.ndarray, margin: float = 0.0125) -> bool:
        """True when the whole board outline projects inside the image (keeping `margin` of the image
        size clear at the edges) and nothing hides its corners."""
        margin_px = max(2.0, margin * min(self.width, self.height))
        w, h = self.board.size_m
        outline = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]])
        T_cw = invert(self.T_world_camera(camera))
        pts_c = (T_cw[:3, :3] @ (T_world_board[:3, :3] @ outline.T + T_world_board[:3, 3:4]) + T_cw[:3, 3:4]).T
        if np.any(pts_c[:, 2] < 0.05):
            return False
        # The printed face must point at the camera.
        normal_c = T_cw[:3, :3] @ T_world_board[:3, 2]
        centre_c = T_cw[:3, :3] @ T_world_board[:3, 3] + T_cw[:3, 3]
        if np.dot(normal_c, centre_c) >= 0:
            return False
        uv = (self.K(camera) @ (pts_c / pts_c[:, 2:3]).T).T[:, :2]
        if np.any(uv < margin_px) or np.any(uv[:, 0] > self.width - 1 - margin_px) or np.any(
                uv[:, 1] > self.height - 1 - margin_px):
            return False
        return self.board_unoccluded(self.T_world_camera(camera), T_world_board)

    def board_unoccluded(self, T_wc: np.ndarray, T_wb: np.ndarray) -> bool:
        """True when rays from the camera to every inner corner and outline corner hit the board first."""
        w, h = self.board.size_m
        inset = 0.98
        outline = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]]) * inset
        pts_b = np.vstack([board_corner_points(self.board), outline])
        pts_w = (T_wb[:3, :3] @ pts_b.T).T + T_wb[:3, 3]
        origin = T_wc[:3, 3].copy()
        geomid = np.zeros(1, np.int32)
        # Only what the cameras draw can occlude (robot collision meshes, environment, board).
        groups = np.array([1, 0, 1, 0, 0, 0], np.uint8)
        for p in pts_w:
            mujoco.mj_ray(self.model, self.data, origin, p - origin, groups, 1, -1, geomid)
            if geomid[0] != self._board_geom:
                return False
        return True

    def robot_touches_environment(self) -> bool:
        """True when a robot geom penetrates the table, fixture or peg (a pose the arm cannot take)."""
        robot_geoms = {i for i in range(self.model.ngeom)
                       if self.model.body(self.model.geom_bodyid[i]).name.startswith(ROBOT_PREFIX)}
        for c in self.data.contact[: self.data.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if pair & robot_geoms and pair & self._env_geoms and c.dist < 0:
                return True
        return False

    # -- rendering ---------------------------------------------------------------------------------

    def render(self, camera: str, noise_sigma: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        """RGB uint8 (H, W, 3); `noise_sigma` adds Gaussian sensor noise (8-bit DN) after area averaging."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height * self.ss, self.width * self.ss)
        self._renderer.update_scene(self.data, camera=camera, scene_option=self.option)
        img = self._renderer.render()
        if self.ss > 1:
            # Integer area averaging keeps the pinhole model: K at (W, H) is exact for the result.
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)
        if noise_sigma > 0:
            if rng is None:
                raise ValueError("sensor noise needs a seeded generator (raw records must be reproducible)")
            img = np.clip(np.round(img + rng.normal(0.0, noise_sigma, img.shape)), 0, 255).astype(np.uint8)
        return img.copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> "CalibrationRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- captures ----------------------------------------------------------------------------------

    def free_board_views(self, n_views: int, rng: np.random.Generator, camera: str = "scene",
                         noise_sigma: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
        """A hand-held board at `n_views` random poses in front of `camera`: [(image, T_world_board)]."""
        K, T_wc = self.K(camera), self.T_world_camera(camera)
        views = []
        for _ in range(n_views):
            for _attempt in range(100):
                T_wb = _random_board_pose(rng, T_wc, K, self.board, self.width, self.height)
                self.place_board(T_wb)
                if self.board_unoccluded(T_wc, T_wb):
                    break
            else:
                raise RuntimeError(f"no unoccluded chessboard pose for camera {camera!r}")
            views.append((self.render(camera, noise_sigma, rng), T_wb))
        return views


def plan_hand_eye_poses(rig: CalibrationRig, T_world_board: np.ndarray, n_poses: int, rng: np.random.Generator,
                        distance_m: tuple[float, float] = (0.24, 0.36), tilt_deg: tuple[float, float] = (10.0, 35.0),
                        roll_deg: float = 35.0, max_tries: int = 400) -> list[np.ndarray]:
    """Arm joint configurations from which the wrist camera sees the whole board, for hand-eye calibration.

    A cell's operator jogs the arm to such poses; here the wrist camera is placed on a cap of viewpoints
    around the board normal (tilt, azimuth, distance and roll varied, since hand-eye rotation is only
    observable from rotations about different axes), the gripper pose that puts it there is solved with
    mink, and a pose is kept when the arm reaches it, touches nothing and no link hides the board."""
    rig.set_arm(rig.home_qpos[rig.arm_qpos_adr])
    T_tcp_camera = invert(rig.T_world_site("tcp")) @ rig.T_world_camera("wrist")
    R_home_camera = rig.T_world_camera("wrist")[:3, :3]
    centre, normal = T_world_board[:3, 3], T_world_board[:3, 2]
    in_plane = (T_world_board[:3, 0], T_world_board[:3, 1])
    config = mink.Configuration(rig.model)
    frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-3)
    posture = mink.PostureTask(rig.model, cost=1e-3)
    posture.set_target(rig.home_qpos)
    arm_dofs = set(int(a) for a in rig.arm_dof_adr)
    frozen = [mink.DofFreezingTask(rig.model, dof_indices=[i for i in range(rig.model.nv) if i not in arm_dofs])]
    limits = [mink.ConfigurationLimit(rig.model)]
    poses: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(poses) == n_poses:
            break
        azimuth = rng.uniform(0, 2 * np.pi)
        axis = np.cos(azimuth) * in_plane[0] + np.sin(azimuth) * in_plane[1]
        view_dir = rotation(axis * np.deg2rad(rng.uniform(*tilt_deg))) @ normal
        position = centre + rng.uniform(*distance_m) * view_dir
        aim = centre + rng.uniform(-0.02, 0.02) * in_plane[0] + rng.uniform(-0.02, 0.02) * in_plane[1]
        z_cam = (aim - position) / np.linalg.norm(aim - position)
        # Smallest rotation taking the home optical axis onto the new one keeps the wrist near home, then roll.
        z_home = R_home_camera[:, 2]
        cross = np.cross(z_home, z_cam)
        angle = np.arctan2(np.linalg.norm(cross), np.dot(z_home, z_cam))
        align = rotation(cross / max(np.linalg.norm(cross), 1e-12) * angle)
        R_cam = rotation(z_cam * np.deg2rad(rng.uniform(-roll_deg, roll_deg))) @ align @ R_home_camera
        T_target = make_transform(R_cam, position) @ invert(T_tcp_camera)
        config.update(rig.home_qpos.copy())
        frame.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(T_target[:3, :3]),
                                                                T_target[:3, 3]))
        for _it in range(150):
            vel = mink.solve_ik(config, [frame, posture], 0.05, solver="daqp", damping=1e-4, limits=limits,
                                constraints=frozen)
            config.integrate_inplace(vel, 0.05)
            err = frame.compute_error(config)
            if np.linalg.norm(err[:3]) < 5e-4 and np.linalg.norm(err[3:]) < 2e-3:
                break
        else:
            continue
        rig.set_arm(config.q[rig.arm_qpos_adr])
        if rig.robot_touches_environment() or not rig.board_in_view("wrist", T_world_board):
            continue
        poses.append(rig.arm_q())
    rig.set_arm(rig.home_qpos[rig.arm_qpos_adr])
    if len(poses) < n_poses:
        raise RuntimeError(f"only {len(poses)} of {n_poses} hand-eye poses reachable with the board in view")
    return poses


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
    size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    with CalibrationRig(robot, scene, board, size, supersample) as rig:
        return rig.free_board_views(n_views, np.random.default_rng([seed, 31]), camera)


def board_model_for(robot: str | RobotSpec = "panda", scene: str | SceneSpec | None = None,
                    image_size: tuple[int, int] = (480, 640), board: BoardSpec = BoardSpec()) -> mujoco.MjModel:
    """The model render_board_views renders (same cameras as the episode model), for intrinsics/pose look-ups."""
    robot = get_robot(robot) if isinstance(robot, str) else robot
    scene = SCENES[scene] if isinstance(scene, str) else (scene or SceneSpec())
    return _board_model(robot, scene, board, image_size[1], image_size[0])


__all__ = [
    "BoardSpec",
    "CalibrationRig",
    "FixtureSpec",
    "board_corner_points",
    "board_image",
    "board_model_for",
    "board_png",
    "camera_intrinsics",
    "camera_mount_transform",
    "camera_pose_world",
    "mujoco_camera_mount",
    "plan_hand_eye_poses",
    "render_board_views",
]
