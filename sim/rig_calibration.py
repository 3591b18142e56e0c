"""Stereo calibration with OpenCV: rendered chessboard sessions and the calibration itself.

A robot team calibrates its camera before it trusts a pixel; this module lets OpenCV's own
calibration judge the simulated camera, and gives the robot the rig it estimated.

* :func:`render_session` poses the chessboard target (``assets/chessboard.xml``, a mocap
  body added to the scene only here: the default scene's renders do not change) in front of
  the robot's head and renders ``views`` stereo pairs through the full camera chain of a
  preset (:meth:`sim.scene.SoccerScene.render_stereo`).
* :func:`calibrate_pairs` runs OpenCV end to end on any pairs, rendered or a real robot's
  (:func:`load_pairs` reads a folder of ``left_000.png`` / ``right_000.png``):
  ``findChessboardCornersSB`` and ``cornerSubPix`` per image, ``calibrateCamera`` per eye,
  ``stereoCalibrate`` for the pair. The result's :meth:`RigCalibration.save` writes ``rig.json``, which
  :meth:`localization.StereoRig.load` reads.

Frames: a board pose is the transform from the board frame (origin at the board's centre,
x along its columns, y along its rows, z out of its printed face) into the LEFT camera's
OpenCV frame (x right = image u, y down = image v, z forward along the optical axis), the
frame of ``calibrateCamera``'s ``rvecs``/``tvecs``. OpenCV's pixel convention is the
project's: the centre of the top-left pixel is (0, 0).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from localization import StereoRig
from localization.rig import write_json_atomic

from ._assets import assets_dir
from .config import SceneConfig
from .scene import SoccerScene

#: The target's MJCF (in ``assets/``); its ``<numeric name="chessboard">`` holds ``cols rows
#: square_m border_m``.
BOARD_FILE = "chessboard.xml"
BOARD_BODY = "calib_board"  # the mocap body of the attached board
_PREFIX = "calib_"
#: Fewest pairs with the board found in both images that :func:`calibrate_pairs` accepts
#: (six terms per eye, fx, fy, cx, cy, k1, k2, need several tilted views).
MIN_VIEWS = 6
#: Where the robot stands for a session (world = robot frame), head pan 0.
ROBOT_POSE = (0.0, 0.0, 0.0)
#: The robot sits on a bench this high (m) for its calibration, so that the board can hang
#: below the head's horizon without meeting the floor.
BENCH_M = 1.0
# MuJoCo's camera frame (x right, y up, z backward) -> OpenCV's (x right, y down, z forward).
_CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])
#: Depths (m) of the board's centre and its largest tilt (deg) in a rendered session.
DEPTH_M = (0.2, 0.48)
MAX_TILT_DEG = 45.0
#: The smallest side (px) a square of the board may have in a rendered view: below ~10 px
#: the corners' errors grow several-fold (0.15-0.45 px at 5-8 px with robot_qvga); 12
#: rather than 10 halved the k1 error of 40-view robot_qvga calibrations (seeds 0-3).
MIN_SQUARE_PX = 12.0
_SB_FLAGS = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# Default model: k1, k2 radial only. k3 trades off against k1/k2 over a QVGA lens's small
# field, and the tangential p1, p2 against the principal point (its standard deviation is
# ~0.4 px without them, ~0.8 px with them, 40 views); a small M12 lens's are below what
# the corners resolve. calibrate_pairs(..., tangential=True) estimates them.
_CALIB_FLAGS = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
# cornerSubPix's half-window: 0.6 of the nearest corner's distance (its perpendicular edges
# must stay outside; 0.67 doubles the 40-view focal error), at most 8 px.
_SUBPIX_FRACTION, _SUBPIX_MAX = 0.6, 8
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-5)
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_PAIR_NAME = re.compile(r"^(left|right)_(\d+)\.(png|jpg|jpeg|bmp|tif|tiff)$", re.IGNORECASE)


# --------------------------------------------------------------------------- the target
@dataclass(frozen=True)
class Chessboard:
    """A printed chessboard: ``inner_corners = (cols, rows)`` corners where four squares
    meet, ``(cols + 1) x (rows + 1)`` squares of ``square_m`` metres, square (0, 0) (at the
    board frame's -x, -y) black, on a white plate with a ``border_m`` margin around the squares."""

    inner_corners: tuple[int, int] = (9, 6)
    square_m: float = 0.02
    border_m: float = 0.01

    def __post_init__(self):
        cols, rows = self.inner_corners
        if not (int(cols) == cols >= 2 and int(rows) == rows >= 2):
            raise ValueError(f"inner_corners must be two integers >= 2, got "
                             f"{self.inner_corners!r}")
        object.__setattr__(self, "inner_corners", (int(cols), int(rows)))
        for name in ("square_m", "border_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Chessboard.{name} must be a positive number, got {v!r}")

    @property
    def n_corners(self) -> int:
        return self.inner_corners[0] * self.inner_corners[1]

    @property
    def plate_m(self) -> tuple[float, float]:
        """``(width, height)`` of the white plate (m)."""
        cols, rows = self.inner_corners
        return ((cols + 1) * self.square_m + 2 * self.border_m,
                (rows + 1) * self.square_m + 2 * self.border_m)

    def object_points(self) -> np.ndarray:
        """``(cols * rows, 3)`` float32 inner corners in the board frame (m), row by row
        (x fastest), the order of OpenCV's corner finders."""
        cols, rows = self.inner_corners
        x = (np.arange(cols) - (cols - 1) / 2) * self.square_m
        y = (np.arange(rows) - (rows - 1) / 2) * self.square_m
        xx, yy = np.meshgrid(x, y)
        return np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], -1).astype(np.float32)

    def outline(self) -> np.ndarray:
        """``(4, 3)`` the plate's corners in the board frame (m)."""
        w, h = self.plate_m
        return np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0],
                         [-w / 2, h / 2, 0]])


def chessboard_mjcf(board: Chessboard = Chessboard()) -> str:
    """The MJCF text of ``board``: a mocap body ``board`` with a white plate
    ``board_plate`` and one black box ``board_square_<row>_<col>`` per black square.

    Squares are geometry, not a texture: their edges (hence the corners) are exact, with no
    texture filtering. Their faces lie in the board plane z = 0; the plate's face sits 50 um
    behind (no z-fighting; its black side walls are too low to move an edge by 0.05 px).
    """
    cols, rows = board.inner_corners
    s, w, h = board.square_m, *board.plate_m
    lines = [
        "<!-- A printed chessboard calibration target (sim.rig_calibration). Generated by",
        "     sim.rig_calibration.chessboard_mjcf; a test checks the file against it.",
        f"     {cols}x{rows} inner corners, {cols + 1}x{rows + 1} squares of {s} m, a "
        f"{board.border_m} m white border.",
        "     Board frame: origin at the centre, x along the columns, y along the rows, z out",
        "     of the printed face. -->",
        '<mujoco model="chessboard">',
        "  <custom>",
        f'    <numeric name="chessboard" data="{cols} {rows} {s:g} {board.border_m:g}"/>',
        "  </custom>",
        "  <asset>",
        '    <material name="board_white" rgba="0.92 0.92 0.92 1" emission="0.45" '
        'specular="0" shininess="0"/>',
        '    <material name="board_black" rgba="0.04 0.04 0.04 1" specular="0" '
        'shininess="0"/>',
        "  </asset>",
        "  <worldbody>",
        '    <body name="board" mocap="true" pos="0.5 0 0.1">',
        f'      <geom name="board_plate" type="box" size="{w / 2:g} {h / 2:g} 0.001" '
        'pos="0 0 -0.00105" material="board_white" contype="0" conaffinity="0"/>',
    ]
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2:
                continue
            x = (c - cols / 2) * s
            y = (r - rows / 2) * s
            lines.append(f'      <geom name="board_square_{r}_{c}" type="box" '
                         f'size="{s / 2:g} {s / 2:g} 0.0005" pos="{x:g} {y:g} -0.0005" '
                         'material="board_black" contype="0" conaffinity="0"/>')
    lines += ["    </body>", "  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)


def board_path() -> Path:
    return assets_dir() / BOARD_FILE


def load_board(path=None) -> Chessboard:
    """The :class:`Chessboard` that ``path`` (default ``assets/chessboard.xml``) describes."""
    import mujoco
    spec = mujoco.MjSpec.from_file(str(board_path() if path is None else path))
    data = spec.numeric("chessboard").data
    cols, rows, square, border = (float(v) for v in data)
    return Chessboard((int(cols), int(rows)), square, border)


# --------------------------------------------------------------------------- the scene
class _TargetScene(SoccerScene):
    """The soccer scene with the chessboard attached as a mocap body; optionally with a
    renderer whose focal length (``focal_scale``) or principal point
    (``principal_shift_px``) differs from ``scene.rig`` (a planted defect)."""

    def __init__(self, config, board_file, focal_scale=1.0, principal_shift_px=(0.0, 0.0)):
        self._board_file = board_file
        self._focal_scale = float(focal_scale)
        self._shift = (float(principal_shift_px[0]), float(principal_shift_px[1]))
        super().__init__(config)
        self._board_mocap = int(self.model.body_mocapid[self.model.body(BOARD_BODY).id])

    def __getstate__(self):  # pragma: no cover - the session scene is never pickled
        raise TypeError("a calibration scene cannot be pickled")

    def _edit_spec(self, spec):
        import mujoco
        child = mujoco.MjSpec.from_file(str(self._board_file))
        spec.attach(child, prefix=_PREFIX, frame=spec.worldbody.add_frame())
        spec.body("robot").pos = [0.0, 0.0, BENCH_M]
        if self._focal_scale != 1.0:
            f = self.rig.f * self._focal_scale
            for name in ("cam_left", "cam_right"):
                spec.camera(name).fovy = math.degrees(2 * math.atan(self.rig.height / 2 / f))

    def _stereo_renderer(self):
        if self._renderer is None:
            from .render import StereoRenderer
            from .scene import CAMERAS
            self._renderer = self._gl(lambda: StereoRenderer(
                self.model, self.rig.height, self.rig.width, CAMERAS,
                principal_shift_px=self._shift))
        return self._renderer

    def left_camera_pose(self) -> np.ndarray:
        """``(4, 4)`` left camera's OpenCV frame -> world, at :data:`ROBOT_POSE`, pan 0
        (from MuJoCo's own kinematics: the frame it renders from)."""
        self._set_state(np.asarray(ROBOT_POSE, float), 0.0)
        cam = self.model.camera("cam_left").id
        T = np.eye(4)
        T[:3, :3] = self._data.cam_xmat[cam].reshape(3, 3) @ _CV_FROM_MJ
        T[:3, 3] = self._data.cam_xpos[cam]
        return T

    def place_board(self, pos, quat) -> None:
        """Board body at world ``pos (3,)``, orientation ``quat (4,)`` [w, x, y, z]."""
        for d in (self._data, self._data_right):
            d.mocap_pos[self._board_mocap] = pos
            d.mocap_quat[self._board_mocap] = quat


def _quat_from_matrix(R) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` of a rotation matrix ``(3, 3)``."""
    import mujoco
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


# --------------------------------------------------------------------------- sessions
@dataclass(frozen=True)
class CalibrationSession:
    """Rendered stereo pairs of the chessboard.

    Attributes:
        pairs: ``views`` tuples ``(left, right)``, uint8 ``(H, W, 3)`` RGB each.
        board: the :class:`Chessboard` (``.inner_corners == (cols, rows)``, ``.square_m``).
        poses: ``(views, 4, 4)`` the true board poses: board frame -> left camera's OpenCV
            frame (m).
        rig: the rig the scene was built from (its true intrinsics, baseline, distortion).
        camera: the camera preset's name.
        true_corners: ``(views, 2, cols * rows, 2)`` where the rendered camera images each
            inner corner, left then right eye, ``[u, v]`` px (distortion included, and any
            planted defect of the renderer).
        focal_scale, principal_shift_px: the renderer's planted defect (1, (0, 0): none).
    """

    pairs: tuple
    board: Chessboard
    poses: np.ndarray
    rig: StereoRig
    camera: str
    true_corners: np.ndarray
    focal_scale: float = 1.0
    principal_shift_px: tuple[float, float] = (0.0, 0.0)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` px."""
        return self.rig.width, self.rig.height


def _render_rig(rig: StereoRig, focal_scale, shift) -> StereoRig:
    return replace(rig, f=rig.f * focal_scale, ou=rig.ou + shift[0], ov=rig.ov + shift[1])


def _project(rig: StereoRig, render: StereoRig, points_cv) -> np.ndarray:
    """Where the camera chain images left-camera OpenCV points ``(..., 3)``: ``(..., 2, 2)``
    ``[[u_l, v_l], [u_r, v_r]]``. The renderer's pinhole (``render``: f and principal
    point) and then the lens map of the camera model, which is centred on ``rig``'s."""
    p = np.asarray(points_cv, float)
    out = []
    for dx in (0.0, render.baseline):  # the right camera sits at +b along the left's x
        x, y, z = p[..., 0] - dx, p[..., 1], p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            ideal = np.stack([render.ou + render.f * x / z, render.ov + render.f * y / z], -1)
        ideal = np.where((z > 0)[..., None], ideal, np.nan)
        out.append(rig.distort_pixels(ideal))
    return np.stack(out, axis=-2)


def _axis_angle(axis, angle) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about unit ``axis (..., 3)`` by ``angle (...)``."""
    axis, angle = np.asarray(axis, float), np.asarray(angle, float)[..., None, None]
    K = np.zeros(axis.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def sample_board_poses(rig: StereoRig, board: Chessboard, views: int,
                       rng: np.random.Generator, *, depth_m=DEPTH_M, max_tilt_deg=MAX_TILT_DEG,
                       min_square_px=MIN_SQUARE_PX, margin_px=4.0,
                       render: StereoRig | None = None) -> np.ndarray:
    """``(views, 4, 4)`` board -> left-camera poses that cover the image.

    Each view aims the board's centre at a pixel drawn uniformly in one cell of a 3 x 3 grid
    over the image (the cells in turn), at a depth drawn uniformly in ``depth_m`` (near and
    far), tilted about a random in-plane axis by ``max_tilt_deg / 3`` to ``max_tilt_deg``
    and turned in its plane by up to 30 deg; a draw is kept only if the whole plate (white
    border included) lies ``margin_px`` inside both images, the board faces both cameras,
    and no square's side is shorter than ``min_square_px`` in either image. ``render``: the
    rig the renderer draws with (default ``rig``).
    """
    render = rig if render is None else render
    cols, rows = board.inner_corners
    outline = board.outline()
    obj = board.object_points().astype(float)
    size = np.array([rig.width, rig.height], float)
    lo, hi = margin_px - 0.5, size - 0.5 - margin_px
    facing = np.diag([1.0, -1.0, -1.0])  # the board's z (out of its face) along the camera's -z
    batch = 256
    # Views aim at the cells of a 3 x 3 grid in turn (a random order per 9 views): where a
    # corner cell's board does not fit, only the draws nearest the centre survive, so the
    # boards crowd the image's edges and corners as closely as they fit.
    cells = np.concatenate([rng.permutation(9) for _ in range(views // 9 + 1)])[:views]
    poses = []
    for cell in cells:
        lo_cell = np.array([cell % 3, cell // 3]) * size / 3 - 0.5
        for attempt in range(40):
            if attempt < 8:
                target = rng.uniform(lo_cell, lo_cell + size / 3, (batch, 2))
            else:  # a cell no board reaches at these depths: anywhere
                target = rng.uniform([-0.5, -0.5], size - 0.5, (batch, 2))
            depth = rng.uniform(*depth_m, batch)
            t = np.column_stack([(target - [rig.ou, rig.ov]) / rig.f, np.ones(batch)])
            t *= depth[:, None]
            phi = rng.uniform(0.0, 2 * math.pi, batch)
            # Strongly tilted views fix the focal length and principal point.
            tilt = np.radians(rng.uniform(max_tilt_deg / 3, max_tilt_deg, batch))
            roll = np.radians(rng.uniform(-30.0, 30.0, batch))
            tilt_axis = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(batch)])
            R = (_axis_angle(tilt_axis, tilt) @ facing
                 @ _axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (batch, 3)), roll))
            uv = _project(rig, render, outline @ np.swapaxes(R, 1, 2) + t[:, None])
            ok = np.all(np.isfinite(uv) & (uv >= lo) & (uv <= hi), axis=(1, 2, 3))
            for dx in (0.0, rig.baseline):  # not seen from behind or edge-on
                ok &= np.einsum("bi,bi->b", R[:, :, 2], t - [dx, 0.0, 0.0]) < 0
            grid = _project(rig, render, obj @ np.swapaxes(R, 1, 2) + t[:, None])
            grid = grid.reshape(batch, rows, cols, 2, 2)
            with np.errstate(invalid="ignore"):
                sides = np.minimum(
                    np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(axis=(1, 2, 3)),
                    np.linalg.norm(np.diff(grid, axis=2), axis=-1).min(axis=(1, 2, 3)))
            ok &= sides >= min_square_px
            if ok.any():
                k = int(np.argmax(ok))
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R[k], t[k]
                poses.append(T)
                break
        else:
            raise ValueError(f"no board pose fits the {rig.width}x{rig.height} image at depths "
                             f"{depth_m} m with squares of {min_square_px} px or more")
    return np.array(poses)


def render_session(camera="robot_qvga", views: int = 40, seed: int = 0, *,
                   board_file=None, scene_config: SceneConfig | None = None,
                   focal_scale: float = 1.0, principal_shift_px=(0.0, 0.0),
                   depth_m=DEPTH_M, max_tilt_deg=MAX_TILT_DEG, min_square_px=MIN_SQUARE_PX,
                   hand_speed_mps: float = 0.0, progress=None) -> CalibrationSession:
    """Render ``views`` stereo pairs of the chessboard with the camera preset ``camera``.

    The robot stands at the field centre facing +x with the head at pan 0; the board hangs
    in front of it at the poses of :func:`sample_board_poses`. Everything random comes from
    ``seed`` (poses and camera noise on separate streams): the same arguments give the same
    images.

    Args:
        camera: a :data:`sim.camera.PRESETS` name or a :class:`sim.camera.CameraModel`.
        views: number of pairs (>= 1).
        seed: integer >= 0.
        board_file: the target's MJCF (default ``assets/chessboard.xml``).
        scene_config: the scene (default ``SceneConfig()``; ``camera`` replaces its camera).
        focal_scale, principal_shift_px: planted renderer defects: render with the focal
            length times ``focal_scale`` and the principal point moved by ``(du, dv)`` px
            while ``session.rig`` keeps the nominal values.
        depth_m, max_tilt_deg, min_square_px: the pose sampling (:func:`sample_board_poses`).
        hand_speed_mps: a hand-held board: in each view the board moves relative to the
            camera at a speed drawn uniformly up to this (m/s), in a random direction of
            the ground plane (rendered as the robot's motion during the exposure, which
            moves the image alike), so that the exposure, a rolling shutter and the eyes'
            offset in time (``camera.stereo_offset_s``) act; 0: a board on a stand.
            ``poses`` and ``true_corners`` are the board at the left eye's mid-exposure.
        progress: None, or a callable ``progress(n)`` called after each rendered pair
            (e.g. a tqdm bar's ``update``).

    Returns:
        a :class:`CalibrationSession`.
    """
    if isinstance(views, bool) or not isinstance(views, (int, np.integer)) or views < 1:
        raise ValueError(f"views must be an integer >= 1, got {views!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if not (isinstance(focal_scale, (int, float)) and 0.5 < focal_scale < 2.0):
        raise ValueError(f"focal_scale must be a number in (0.5, 2), got {focal_scale!r}")
    shift = tuple(float(c) for c in principal_shift_px)
    if len(shift) != 2 or not all(math.isfinite(c) and abs(c) < 20 for c in shift):
        raise ValueError(f"principal_shift_px must be (du, dv) within +-20 px, got "
                         f"{principal_shift_px!r}")
    cfg = (scene_config or SceneConfig()).replace(camera=camera)
    board_file = Path(board_path() if board_file is None else board_file)
    board = load_board(board_file)
    if not (isinstance(hand_speed_mps, (int, float)) and 0.0 <= hand_speed_mps <= 2.0):
        raise ValueError(f"hand_speed_mps must be a number in [0, 2], got {hand_speed_mps!r}")
    # Separate streams: the poses and the noise do not change with the hand's motion.
    pose_rng, noise_rng, hand_rng = (np.random.default_rng(s)
                                     for s in np.random.SeedSequence(int(seed)).spawn(3))
    rig = cfg.make_rig()
    render = _render_rig(rig, focal_scale, shift)
    poses = sample_board_poses(rig, board, int(views), pose_rng, render=render,
                               depth_m=depth_m, max_tilt_deg=max_tilt_deg,
                               min_square_px=min_square_px)
    pairs = []
    with _TargetScene(cfg, board_file, focal_scale, shift) as scene:
        world_from_cam = scene.left_camera_pose()
        for T in poses:
            W = world_from_cam @ T
            scene.place_board(W[:3, 3], _quat_from_matrix(W[:3, :3]))
            motion = None
            if hand_speed_mps > 0:
                speed = hand_rng.uniform(0.0, hand_speed_mps)
                heading = hand_rng.uniform(0.0, 2 * math.pi)
                motion = (speed * math.cos(heading), speed * math.sin(heading), 0.0, 0.0)
            pairs.append(scene.render_stereo(ROBOT_POSE, 0.0, rng=noise_rng, motion=motion))
            if progress is not None:
                progress(1)
    obj = board.object_points().astype(float)
    truth = _project(rig, render, np.einsum("vij,nj->vni", poses[:, :3, :3], obj)
                     + poses[:, None, :3, 3])  # (views, N, 2, 2)
    truth = np.ascontiguousarray(truth.transpose(0, 2, 1, 3))
    for a in (poses, truth, *(img for pair in pairs for img in pair)):
        a.setflags(write=False)  # the session is frozen: so are its arrays
    return CalibrationSession(tuple(pairs), board, poses, rig, cfg.camera.name, truth,
                              float(focal_scale), shift)


# --------------------------------------------------------------------------- calibration
def find_corners(image, board: Chessboard):
    """The board's inner corners in an RGB or grey uint8 image: ``(cols * rows, 2)``
    float64 ``[u, v]`` px in OpenCV's order, or None where the board is not found whole.

    ``findChessboardCornersSB`` finds the board (robust to blur and noise), then
    ``cornerSubPix`` places each corner at its saddle point, in a half-window of 0.6 of the
    corner spacing: on blurred QVGA images SB's own positions carry a perspective-dependent
    bias (near squares pushed outward) worth -1.4 % of the focal length with robot_qvga,
    which the gradient refinement does not have (+0.1 %).
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ValueError(f"image must be a uint8 (H, W) or (H, W, 3) array, got "
                         f"{img.dtype} {img.shape}")
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    found, corners = cv2.findChessboardCornersSB(gray, board.inner_corners, flags=_SB_FLAGS)
    if not found or corners is None or len(corners) != board.n_corners:
        return None
    cols, rows = board.inner_corners
    grid = corners.reshape(rows, cols, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
    win = int(np.clip(_SUBPIX_FRACTION * spacing, 2, _SUBPIX_MAX))
    corners = cv2.cornerSubPix(gray, np.ascontiguousarray(corners, np.float32), (win, win),
                               (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(float)


def _orders(corners, board: Chessboard):
    """The four ways a corner finder can name the corners ``(N, 2)`` of a board: as found,
    turned by 180 deg, and mirrored along either side."""
    cols, rows = board.inner_corners
    grid = np.asarray(corners).reshape(rows, cols, -1)
    return [g.reshape(-1, grid.shape[-1]) for g in
            (grid, grid[::-1, ::-1], grid[::-1], grid[:, ::-1])]


def _matched(corners, reference, board: Chessboard) -> np.ndarray:
    """``corners (N, 2)`` in the order (of :func:`_orders`) nearest ``reference (N, 2)``:
    the two eyes (3 cm apart) must name each corner alike, and the truth is compared
    corner by corner."""
    options = _orders(corners, board)
    costs = [np.mean(np.linalg.norm(o - reference, axis=1)) for o in options]
    return options[int(np.argmin(costs))].copy()


@dataclass(frozen=True)
class EyeCalibration:
    """One camera's calibration.

    Attributes:
        camera_matrix: ``(3, 3)`` ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` px.
        dist_coeffs: ``(5,)`` ``(k1, k2, p1, p2, k3)``.
        rms_px: ``calibrateCamera``'s RMS reprojection error (px).
        per_view_rms_px: ``(n_views,)`` the RMS of each used view.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray

    def to_json(self) -> dict:
        return {"camera_matrix": self.camera_matrix.tolist(),
                "dist_coeffs": self.dist_coeffs.tolist(), "rms_px": float(self.rms_px)}


@dataclass(frozen=True)
class RigCalibration:
    """The stereo calibration (OpenCV: points of the left camera map into the right camera
    as ``x_r = R x_l + T``; for this rig ``T ~ (-b, 0, 0)``).

    Attributes:
        left, right: each eye's :class:`EyeCalibration` (after the stereo refinement).
        R: ``(3, 3)``; T: ``(3,)`` m.
        stereo_rms_px: ``stereoCalibrate``'s RMS over both eyes (px).
        per_view_stereo_rms_px: ``(n_views, 2)`` left and right RMS of each used view.
        views_used: indices (into the pairs given) of the pairs with the board found in
            both images.
        width, height: image size (px).
        corners: ``(n_views, 2, cols * rows, 2)`` the corners found, left then right.
        board: the :class:`Chessboard`.
    """

    left: EyeCalibration
    right: EyeCalibration
    R: np.ndarray
    T: np.ndarray
    stereo_rms_px: float
    per_view_stereo_rms_px: np.ndarray
    views_used: tuple[int, ...]
    width: int
    height: int
    corners: np.ndarray
    board: Chessboard

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))

    def to_json(self) -> dict:
        """The ``rig.json`` schema (what :meth:`localization.StereoRig.load` reads)."""
        return {"left": self.left.to_json(), "right": self.right.to_json(),
                "baseline_m": self.baseline_m, "R": self.R.tolist(),
                "T": self.T.tolist(), "stereo_rms_px": float(self.stereo_rms_px),
                "views_used": len(self.views_used), "view_indices": list(self.views_used),
                "width": int(self.width), "height": int(self.height),
                "board": {"inner_corners": list(self.board.inner_corners),
                          "square_m": self.board.square_m}}

    def save(self, path) -> Path:
        """Write :meth:`to_json` to ``path`` atomically (a temporary file renamed)."""
        return write_json_atomic(path, self.to_json())

    def rig(self, xc: float, cam_height: float, **kwargs) -> StereoRig:
        """The :class:`StereoRig` of this calibration (:meth:`StereoRig.from_calibration`)."""
        return StereoRig.from_calibration(self.to_json(), xc=xc, cam_height=cam_height,
                                          **kwargs)


def detect_pairs(pairs, board: Chessboard):
    """Corners of every pair: ``(views_used, corners)`` with ``corners (n, 2, N, 2)``,
    only the pairs with the whole board found in both images (right in left's order)."""
    used, found = [], []
    for i, (left, right) in enumerate(pairs):
        cl = find_corners(left, board)
        cr = find_corners(right, board) if cl is not None else None
        if cl is None or cr is None:
            continue
        used.append(i)
        found.append(np.stack([cl, _matched(cr, cl, board)]))
    shape = (0, 2, board.n_corners, 2)
    return tuple(used), (np.array(found) if found else np.zeros(shape))


def calibrate_pairs(pairs, board: Chessboard | None = None, *, min_views: int = MIN_VIEWS,
                    tangential: bool = False) -> RigCalibration:
    """Calibrate a stereo pair from images of ``board`` with OpenCV.

    Args:
        pairs: a sequence of ``(left, right)`` uint8 images (RGB ``(H, W, 3)`` or grey
            ``(H, W)``), all of one size.
        board: the target (default: ``assets/chessboard.xml``'s).
        min_views: fewest pairs with the board found in both images.
        tangential: also estimate the tangential distortion p1, p2 (default: zero; k3 is
            always zero).

    Returns:
        a :class:`RigCalibration`.

    Raises:
        ValueError: no pairs, images of different sizes, or the board found in fewer than
            ``min_views`` pairs (the message says how many were found and needed).
    """
    board = load_board() if board is None else board
    pairs = list(pairs)
    if not pairs:
        raise ValueError("no image pairs to calibrate from")
    sizes = {np.asarray(img).shape[:2] for pair in pairs for img in pair}
    if len(sizes) != 1:
        raise ValueError(f"all images must have one size, got (H, W) = {sorted(sizes)}")
    (height, width), = sizes
    used, corners = detect_pairs(pairs, board)
    if len(used) < min_views:
        raise ValueError(f"the {board.inner_corners[0]}x{board.inner_corners[1]} chessboard "
                         f"was found in both images of {len(used)} of {len(pairs)} pairs; "
                         f"calibration needs at least {min_views}")
    obj = [board.object_points()] * len(used)
    size = (width, height)
    flags = _CALIB_FLAGS & ~cv2.CALIB_ZERO_TANGENT_DIST if tangential else _CALIB_FLAGS
    eyes = []
    for e in range(2):
        pts = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners[:, e]]
        rms, K, dist, _, _ = cv2.calibrateCamera(obj, pts, size, None, None,
                                                 flags=flags, criteria=_CRITERIA)
        eyes.append((rms, K, dist.ravel()))
    pl = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners[:, 0]]
    pr = [c.astype(np.float32).reshape(-1, 1, 2) for c in corners[:, 1]]
    # Both eyes' intrinsics refined together with R, T: every view constrains both.
    out = cv2.stereoCalibrate(obj, pl, pr, eyes[0][1], eyes[0][2], eyes[1][1], eyes[1][2],
                              size, None, None, None, None, None,
                              flags=cv2.CALIB_USE_INTRINSIC_GUESS | flags,
                              criteria=_CRITERIA)
    s_rms, K1, d1, K2, d2, R, T, _E, _F, per_view = out
    per_view = np.asarray(per_view, float).reshape(len(used), 2)
    left = EyeCalibration(K1, d1.ravel().astype(float), float(eyes[0][0]), per_view[:, 0])
    right = EyeCalibration(K2, d2.ravel().astype(float), float(eyes[1][0]), per_view[:, 1])
    return RigCalibration(left, right, np.asarray(R, float), np.asarray(T, float).ravel(),
                          float(s_rms), per_view, used, int(width), int(height), corners,
                          board)


def calibrate_session(session: CalibrationSession, **kwargs) -> RigCalibration:
    """:func:`calibrate_pairs` on a rendered session's pairs and board."""
    return calibrate_pairs(session.pairs, session.board, **kwargs)


# --------------------------------------------------------------------------- folders
def pair_files(folder) -> list[tuple[Path, Path]]:
    """The image pairs in ``folder``: ``left_<n>.<ext>`` with ``right_<n>.<ext>`` (``n``
    digits, e.g. ``left_000.png`` / ``right_000.png``; png, jpg, bmp or tif), sorted by
    ``n``. Raises ValueError for a missing folder, no pairs, or a left without its right
    (or the other way round)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"image folder {str(folder)!r} does not exist")
    sides: dict[str, dict[int, Path]] = {"left": {}, "right": {}}
    for p in folder.iterdir():
        m = _PAIR_NAME.match(p.name)
        if m:
            sides[m.group(1).lower()][int(m.group(2))] = p
    lone = sorted(set(sides["left"]) ^ set(sides["right"]))
    if lone:
        raise ValueError(f"{folder}: image(s) without their pair for index(es) {lone[:10]} "
                         "(every left_<n> needs a right_<n>)")
    if not sides["left"]:
        raise ValueError(f"{folder}: no image pairs (expected left_000.png, right_000.png, "
                         "...)")
    return [(sides["left"][n], sides["right"][n]) for n in sorted(sides["left"])]


def load_pairs(folder) -> list[tuple[np.ndarray, np.ndarray]]:
    """The pairs of :func:`pair_files` as RGB uint8 arrays."""
    out = []
    for lp, rp in pair_files(folder):
        imgs = []
        for p in (lp, rp):
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"cannot read image {str(p)!r}")
            imgs.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        out.append(tuple(imgs))
    return out


def save_pairs(pairs, folder) -> list[tuple[Path, Path]]:
    """Write ``pairs`` as ``folder/left_000.png``, ``right_000.png``, ... (lossless)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, pair in enumerate(pairs):
        paths = (folder / f"left_{i:03d}.png", folder / f"right_{i:03d}.png")
        for p, img in zip(paths, pair):
            if not cv2.imwrite(str(p), cv2.cvtColor(np.asarray(img), cv2.COLOR_RGB2BGR)):
                raise ValueError(f"cannot write {p}")
        out.append(paths)
    return out


# --------------------------------------------------------------------------- checks
def compare(calib: RigCalibration, rig: StereoRig) -> dict:
    """Errors of ``calib`` against a true ``rig``: ``focal_rel`` (max over fx, fy and both
    eyes, relative), ``principal_px`` (largest |c - (ou, ov)|), ``k1`` (largest |k1 error|),
    ``baseline_rel``, ``stereo_rms_px``."""
    f, pp, k1 = [], [], []
    for eye in (calib.left, calib.right):
        K = eye.camera_matrix
        f += [abs(K[0, 0] / rig.f - 1), abs(K[1, 1] / rig.f - 1)]
        pp += [abs(K[0, 2] - rig.ou), abs(K[1, 2] - rig.ov)]
        k1.append(abs(eye.dist_coeffs[0] - rig.dist_coeffs[0]))
    return {"focal_rel": max(f), "principal_px": max(pp), "k1": max(k1),
            "baseline_rel": abs(calib.baseline_m / rig.baseline - 1),
            "stereo_rms_px": calib.stereo_rms_px}


def corner_errors(calib: RigCalibration, session: CalibrationSession) -> np.ndarray:
    """``(n_views, 2, N)`` distances (px) of the corners found from the true ones (each
    view's found order matched to the truth's, which a 180 deg turn may reverse)."""
    truth = session.true_corners[list(calib.views_used)]
    out = np.empty(truth.shape[:3])
    for v in range(len(truth)):
        for e in range(2):
            c = _matched(calib.corners[v, e], truth[v, e], calib.board)
            out[v, e] = np.linalg.norm(c - truth[v, e], axis=1)
    return out


# --------------------------------------------------------------------------- outputs
def plot_calibration(calib: RigCalibration, path) -> Path:
    """The figure of a calibration: each eye's corners over its image (coverage, one
    colour per view) and each view's reprojection RMS in both eyes. Written to a
    temporary file and renamed to ``path`` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [1, 1, 1.2]})
    n = len(calib.views_used)
    colours = plt.cm.viridis(np.linspace(0, 1, max(n, 1)))
    for e, (ax, name) in enumerate(zip(axes[:2], ("left", "right"))):
        for v in range(n):
            c = calib.corners[v, e]
            ax.plot(c[:, 0], c[:, 1], ".", ms=2, color=colours[v])
        ax.add_patch(plt.Rectangle((-0.5, -0.5), calib.width, calib.height, fill=False,
                                   lw=1, color="k"))
        ax.set_xlim(-5, calib.width + 5)
        ax.set_ylim(calib.height + 5, -5)  # v down
        ax.set_aspect("equal")
        eye = getattr(calib, name)
        ax.set_title(f"{name} eye: corners of {n} views (RMS {eye.rms_px:.3f} px)")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
    x = np.arange(n)
    ax = axes[2]
    ax.bar(x - 0.2, calib.per_view_stereo_rms_px[:, 0], 0.4, label="left")
    ax.bar(x + 0.2, calib.per_view_stereo_rms_px[:, 1], 0.4, label="right")
    ax.axhline(calib.stereo_rms_px, color="k", lw=1, ls="--",
               label=f"stereo RMS {calib.stereo_rms_px:.3f} px")
    ax.set_xticks(x[::max(1, n // 10)], [str(calib.views_used[i]) for i in x[::max(1, n // 10)]])
    ax.set_xlabel("view")
    ax.set_ylabel("reprojection RMS (px)")
    ax.set_title(f"per-view reprojection error, baseline {1000 * calib.baseline_m:.2f} mm")
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=72)
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def write_outputs(calib: RigCalibration, out_dir, *, extra: dict | None = None) -> dict:
    """``out_dir/rig.json`` (:meth:`RigCalibration.to_json` plus ``extra``) and
    ``out_dir/calibration.png`` (:func:`plot_calibration`); each file is written whole or
    not at all. Returns the JSON written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = {**calib.to_json(), **(extra or {})}
    # The figure under a temporary name until rig.json is in place: both files or neither.
    tmp = plot_calibration(calib, out / ".calibration.png.part")
    try:
        write_json_atomic(out / "rig.json", data)
        tmp.replace(out / "calibration.png")
    finally:
        tmp.unlink(missing_ok=True)
    return data
