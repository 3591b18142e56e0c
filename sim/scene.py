"""The MuJoCo soccer scene and its off-screen stereo renderer.

``SoccerScene`` loads ``assets/scene.xml`` (world ``"plain"``) or
``assets/robocup_scene.xml`` (world ``"robocup"``: scene.xml plus robocup.xml) with
:class:`mujoco.MjSpec`, edits it from a :class:`sim.config.SceneConfig` (camera fovy and
positions, head position, field size, landmarks, the robocup world's layout and robots,
lighting, off-screen buffer) and compiles it. The same config gives the
:class:`localization.StereoRig` (``config.make_rig()``), so the cameras that render and
the estimators that use them share one set of parameters.

Rendering uses ONE lazily created :class:`sim.render.StereoRenderer` (both cameras
side by side in one off-screen buffer, read back once) and two ``MjData`` (the left and
the right camera's instant): a pose is written into the robot joints' ``qpos`` and only
``mj_kinematics`` + ``mj_camlight`` run before the scene update (no dynamics are needed
to take a picture).

``render_stereo`` is the camera of ``config.camera`` (:mod:`sim.camera`): stages 1-2
(pixel integration by supersampling, the exposure along the motion; :mod:`sim.exposure`)
happen while rendering, then :meth:`sim.camera.CameraModel.process` applies the optics,
sensor and image pipeline. The ground truth (``segment_stereo``, ``landmark_masks``,
``true_pixels``) stays the ideal pinhole view at the pose given, i.e. at mid-exposure.

Moving actors (robocup world): the other robots and the ball are mocap bodies; every
render and segmentation takes ``robots`` ``(n_robots, 3)`` poses ``[x, y, theta]`` and
``ball`` ``(2,)`` ``[x, y]`` (``None``: their home positions in robocup.xml), written into
``mocap_pos``/``mocap_quat`` before ``mj_kinematics``. They stand still during an exposure.
``visible_fraction`` is the occlusion ground truth. ``set_lighting`` changes the lights of
the compiled model in place (:mod:`sim.lighting`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ._gl import before_gl_context, gl_help, register_gl_owner

try:
    import mujoco
except ModuleNotFoundError:
    raise
except Exception as _err:  # mujoco loads its GL backend (MUJOCO_GL) on import
    raise RuntimeError(gl_help(_err)) from _err
from . import exposure as xp
from .config import SceneConfig
from .lighting import HallLights, Lighting
from .render import StereoRenderer, fixed_camera

#: Joint names in assets/robot.xml: qpos of the first three is the pose [x, y, theta].
POSE_JOINTS = ("robot_x", "robot_y", "robot_yaw")
PAN_JOINT = "head_pan"
CAMERAS = ("cam_left", "cam_right")
TOP_CAMERA = "top"
_LANDMARK_PREFIX = "landmark_"
_LINE_HALF_WIDTH = 0.01  # 2 cm field lines, drawn inside the field boundary
#: The MJCF file of each world (SceneConfig.world).
WORLD_FILES = {"plain": "scene.xml", "robocup": "robocup_scene.xml"}
BALL = "ball"  # the ball's mocap body (robocup.xml)
ROBOT_PREFIX = "bot_"  # the other robots' mocap bodies: bot_0, bot_1, ...
_PENALTY_DEPTH, _PENALTY_HALF_WIDTH = 0.25, 0.4  # robocup penalty areas (m)
_SURROUND_HALF_THICKNESS = 0.0005
_HIDDEN_GROUP = 5  # a geom group MjvOption does not draw by default
_TOPDOWN_SIZE = (240, 320)  # default (H, W) of render_topdown


def assets_dir() -> Path:
    """The folder holding ``scene.xml``: :func:`sim._assets.assets_dir` (installed or checkout)."""
    from ._assets import assets_dir as find  # local: keeps scene.py's imports as they are
    return find()


@dataclass(frozen=True)
class Landmark:
    """A landmark as placed in the scene.

    Attributes:
        name: the landmark's name (its colour).
        position: ``(3,)`` world position of its feature point (sphere centre), m.
        rgba: its colour, 4 numbers in [0, 1].
    """

    name: str
    position: np.ndarray
    rgba: tuple[float, float, float, float]


def _frozen(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)  # Landmark is frozen: so is its position
    return a


def _as_finite(values, shape):
    """``values`` as a float array of ``shape``, or None if it is not finite numbers of it."""
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == shape and np.all(np.isfinite(a)) else None


def _yaw(quat) -> float:
    """Yaw (rad) of a unit quaternion ``[w, x, y, z]`` that turns about z only."""
    return 2.0 * math.atan2(float(quat[3]), float(quat[0]))


def _layout_field(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """Size carpet, lines, goals and the overhead camera for ``cfg``'s field.

    For the default 2.2 m x 1.8 m field this reproduces the numbers in field.xml.
    """
    hl, hw, lw = cfg.field_length / 2, cfg.field_width / 2, _LINE_HALF_WIDTH
    spec.geom("surround").size[:2] = [hl + 0.9, hw + 0.8]
    spec.geom("carpet").size[:2] = [hl + 0.15, hw + 0.15]
    for sign, suffix in ((1, "pos"), (-1, "neg")):
        side = spec.geom(f"line_side_{suffix}_y")
        side.pos[:2] = [0.0, sign * (hw - lw)]
        side.size[:2] = [hl, lw]
        goal_line = spec.geom(f"line_goal_{suffix}_x")
        goal_line.pos[:2] = [sign * (hl - lw), 0.0]
        goal_line.size[:2] = [lw, hw]
        spec.body(f"goal_{suffix}_x").pos[:2] = [sign * hl, 0.0]
    spec.geom("line_centre").size[:2] = [lw, hw]
    # Overhead camera height grows with the field so that it stays in view.
    spec.camera(TOP_CAMERA).pos[2] = 2.7 * max(cfg.field_length / 2.2, cfg.field_width / 1.8)


def _layout_robocup(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """The robocup world's edits of scene.xml's field, and robocup.xml sized for ``cfg``.

    Textured carpet (and the centre circle's inner disc: both centred at the origin with a
    texuniform material, so the pattern runs on), goals in yellow (-x) and blue (+x), the
    penalty lines and the walls at the surround's edge; the robots beyond
    ``cfg.robot_count`` are deleted. The default field reproduces robocup.xml's numbers.
    """
    hl, hw, lw = cfg.field_length / 2, cfg.field_width / 2, _LINE_HALF_WIDTH
    for name in ("carpet", "centre_circle_inner"):
        spec.geom(name).material = "carpet_textured"
    for suffix, colour in (("neg_x", "goal_yellow"), ("pos_x", "goal_blue")):
        for geom in spec.body(f"goal_{suffix}").geoms:
            geom.material = colour
    half_w = min(_PENALTY_HALF_WIDTH, hw - 0.1)
    x_in, x_out = hl - 2 * lw, hl - _PENALTY_DEPTH + 2 * lw  # between goal and front line
    for sign, suffix in ((-1, "neg_x"), (1, "pos_x")):
        front = spec.geom(f"penalty_{suffix}_front")
        front.pos[:2] = [sign * (hl - _PENALTY_DEPTH + lw), 0.0]
        front.size[:2] = [lw, half_w]
        for side_sign, side in ((1, "pos_y"), (-1, "neg_y")):
            g = spec.geom(f"penalty_{suffix}_side_{side}")
            g.pos[:2] = [sign * (x_in + x_out) / 2, side_sign * (half_w - lw)]
            g.size[:2] = [(x_in - x_out) / 2, lw]
    # The surround as a thin box, not a plane: MuJoCo draws a plane as a grid of quads,
    # which costs ~10 % of a render on the software renderer (its top face stays at z=0).
    surround = spec.geom("surround")
    surround.type = mujoco.mjtGeom.mjGEOM_BOX
    surround.size[2], surround.pos[2] = _SURROUND_HALF_THICKNESS, -_SURROUND_HALF_THICKNESS
    # The walls stand on the surround's edge (see _layout_field), long enough to close it.
    sx, sy = surround.size[:2]
    for name, pos, half_len in (("neg_x", (-sx, 0), sy), ("pos_x", (sx, 0), sy),
                                ("neg_y", (0, -sy), sx), ("pos_y", (0, sy), sx)):
        spec.body(f"wall_{name}").pos[:2] = pos
        for part in ("", "_skirting"):
            spec.geom(f"wall_{name}{part}").size[1] = half_len + 0.04
    robots = sorted((b for b in spec.bodies if b.name.startswith(ROBOT_PREFIX)),
                    key=lambda b: int(b.name[len(ROBOT_PREFIX):]))
    for body in robots[cfg.robot_count:]:
        spec.delete(body)


def _place_landmarks(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """Replace field.xml's landmark bodies by those of ``cfg.landmarks``.

    Each landmark is a body at its feature point with a sphere geom
    ``landmark_<name>_sphere`` (material ``landmark_<name>``) and a grey pole from the
    ground up to the sphere centre, hidden inside the sphere.
    """
    old_bodies = [b for b in spec.bodies if b.name.startswith(_LANDMARK_PREFIX)]
    old_mats = [m for m in spec.materials if m.name.startswith(_LANDMARK_PREFIX)]
    if not old_bodies or not old_mats:
        raise RuntimeError("assets/field.xml must define at least one landmark body/material")
    # The first XML landmark is the template for everything but name, place and colour.
    template = old_mats[0]
    emission, specular, shininess = template.emission, template.specular, template.shininess
    for element in old_bodies + old_mats:
        spec.delete(element)
    sphere_cls = spec.find_default("landmark_sphere")
    pole_cls = spec.find_default("landmark_pole")
    for lm in cfg.landmarks:
        name = _LANDMARK_PREFIX + lm.name
        spec.add_material(name=name, rgba=list(lm.rgba), emission=emission,
                          specular=specular, shininess=shininess)
        body = spec.worldbody.add_body(name=name, pos=list(lm.position))
        body.add_geom(name=name + "_sphere", default=sphere_cls,
                      type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[lm.radius, 0, 0], material=name)
        height = lm.position[2]
        if height > lm.radius:  # a sphere resting on (or below) the ground needs no pole
            body.add_geom(name=name + "_pole", default=pole_cls,
                          type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          fromto=[0, 0, -height, 0, 0, 0], material="pole")


def render_layout(cfg: SceneConfig, rig=None) -> tuple[int, int]:
    """``(scale, margin)`` of ``cfg.camera``'s colour renders: the supersampling factor and
    the pixels rendered beyond each image border for the lens distortion."""
    rig = cfg.make_rig() if rig is None else rig
    cam = cfg.camera
    return int(cam.supersample), int(cam.render_margin_px(rig.camera_matrix, rig.width,
                                                           rig.height))


def stereo_buffer_size(cfg: SceneConfig, rig=None) -> tuple[int, int]:
    """``(H, W)`` of the scene's off-screen buffer: a side-by-side pair at the image size
    (segmentation, the pinhole camera) or ONE camera's colour render at the camera's
    scale with its margin, whichever is larger. (A render larger than the image is drawn
    one camera after the other: on llvmpipe a buffer twice as wide costs more per frame
    than the second read-back; see :mod:`sim.render`.)"""
    k, m = render_layout(cfg, rig)
    return (max(cfg.height, k * (cfg.height + 2 * m)),
            max(2 * cfg.width, k * (cfg.width + 2 * m)))


def build_spec(cfg: SceneConfig, buffer_size=None) -> mujoco.MjSpec:
    """The world's MJCF (:data:`WORLD_FILES`) edited for ``cfg``, lights included (not yet
    compiled).

    The off-screen buffer is :func:`stereo_buffer_size` (a side-by-side pair at ``cfg``'s
    resolution, or one camera's supersampled render with its distortion margin, ``(k (H +
    2m), k (W + 2m))``, see :func:`render_layout`), or ``buffer_size`` ``(H, W)``.
    """
    spec = _unlit_spec(cfg, buffer_size)
    _light(spec, cfg)
    return spec


def _light(spec: mujoco.MjSpec, cfg: SceneConfig) -> HallLights:
    """Apply ``cfg.lighting`` and ``cfg.light_level`` to ``spec``; returns the file's lights."""
    hall = HallLights(spec)
    hall.apply_to_spec(spec, cfg.lighting, cfg.light_level)
    return hall


def _unlit_spec(cfg: SceneConfig, buffer_size=None) -> mujoco.MjSpec:
    """:func:`build_spec` but with the lights as the MJCF has them."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / WORLD_FILES[cfg.world]))
    rig = cfg.make_rig()
    for cam_name, sign in zip(CAMERAS, (1.0, -1.0)):  # left camera at head Y = +b/2
        cam = spec.camera(cam_name)
        cam.fovy = rig.fovy_deg
        cam.pos = [0.0, sign * rig.baseline / 2, 0.0]
    spec.body("head").pos = [rig.xc, 0.0, rig.cam_height]
    pan = spec.joint(PAN_JOINT)
    limit = cfg.pan_limit_deg if spec.compiler.degree else math.radians(cfg.pan_limit_deg)
    pan.range = [-limit, limit]  # in the unit of scene.xml's <compiler angle=...>
    _layout_field(spec, cfg)
    if cfg.world == "robocup":
        _layout_robocup(spec, cfg)
    _place_landmarks(spec, cfg)
    if buffer_size is None:
        buffer_size = stereo_buffer_size(cfg, rig)
    glob = spec.visual.global_
    glob.offheight, glob.offwidth = buffer_size
    return spec


class SoccerScene:
    """The soccer field with landmarks and the stereo robot, rendered off-screen.

    Args:
        config: a :class:`SceneConfig` (default ``SceneConfig()``).

    Attributes:
        config: the config the scene was built from.
        rig: the :class:`StereoRig` of the rendered cameras (``config.make_rig()``).
        model: the compiled ``mujoco.MjModel``.
        landmarks: ``dict`` name -> :class:`Landmark`, in ``config.landmarks`` order.
        n_robots: the number of other robots (``config.robot_count``; 0 in plain).
        robot_home: ``(n_robots, 3)`` their home poses ``[x, y, theta]`` (robocup.xml).
        ball_home: ``(2,)`` the ball's home ``[x, y]``; None in a world without a ball.
        lighting: the :class:`sim.lighting.Lighting` in effect (``config.lighting`` until
            :meth:`set_lighting`).
    """

    def __init__(self, config: SceneConfig | None = None):
        if config is None:
            config = SceneConfig()
        if not isinstance(config, SceneConfig):
            raise ValueError(f"config must be a SceneConfig or None, got {type(config).__name__}")
        self.config = config
        self.rig = config.make_rig()
        spec = _unlit_spec(config)
        self._edit_spec(spec)
        self._hall = _light(spec, config)
        self.model = spec.compile()
        self.lighting = config.lighting
        self.landmarks = {lm.name: Landmark(lm.name, _frozen(lm.position), tuple(lm.rgba))
                          for lm in config.landmarks}
        self._positions = config.landmark_positions()
        m = self.model
        self._pose_qpos = np.array([m.jnt_qposadr[m.joint(j).id] for j in POSE_JOINTS])
        self._pan_qpos = int(m.jnt_qposadr[m.joint(PAN_JOINT).id])
        self._pan_limit = math.radians(config.pan_limit_deg)
        # Geom id -> landmark index (-1 elsewhere); only the sphere is the landmark.
        self._geom_to_landmark = np.full(m.ngeom, -1, dtype=np.int64)
        for i, lm in enumerate(config.landmarks):
            self._geom_to_landmark[m.geom(f"{_LANDMARK_PREFIX}{lm.name}_sphere").id] = i
        # Each landmark's own geoms (sphere, pole): what visible_fraction draws alone.
        self._landmark_parts = [
            np.array([g for g in (f"{_LANDMARK_PREFIX}{lm.name}_sphere",
                                  f"{_LANDMARK_PREFIX}{lm.name}_pole")
                      if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) >= 0
                      for g in [m.geom(g).id]]) for lm in config.landmarks]
        self._top_camera = fixed_camera(m, TOP_CAMERA)
        # The other robots and the ball: mocap ids and home poses from the MJCF.
        self.n_robots = config.robot_count
        bots = [m.body(f"{ROBOT_PREFIX}{i}") for i in range(self.n_robots)]
        self._robot_mocap = np.array([m.body_mocapid[b.id] for b in bots], dtype=np.int64)
        self.robot_home = np.array([[*m.body_pos[b.id][:2], _yaw(m.body_quat[b.id])]
                                    for b in bots]).reshape(-1, 3)
        self.robot_home.setflags(write=False)
        has_ball = config.world == "robocup"
        self._ball_mocap = int(m.body_mocapid[m.body(BALL).id]) if has_ball else None
        self.ball_home = _frozen(m.body_pos[m.body(BALL).id][:2]) if has_ball else None
        self._data = mujoco.MjData(m)
        self._data_right = mujoco.MjData(m)  # the right camera's instant (stage 2)
        self._scale, self._margin = render_layout(config, self.rig)
        self._camera_matrix = self.rig.camera_matrix
        self._rng = np.random.default_rng(config.seed)
        self._work = xp.Workspace()  # scratch arrays of stages 1-5
        self._renderer = None
        self._top = None  # (model, data, renderer) of the overhead view, made on demand
        self._palette = None
        self._nominal_palette = None
        self._detector = None
        register_gl_owner(self)  # close() before a fork: see sim._gl.ForkGuard

    def _edit_spec(self, spec: mujoco.MjSpec) -> None:
        """Subclasses' hook: edit the world's spec before it is lit and compiled (e.g. add
        a calibration target). The scene itself adds nothing."""

    # --- pickling: drop GL resources and MjData, rebuild from the config ---------
    def __getstate__(self):
        return {"config": self.config, "lighting": self.lighting}

    def __setstate__(self, state):
        self.__init__(state["config"])
        if state.get("lighting", self.lighting) != self.lighting:
            self.set_lighting(state["lighting"])

    # --- lifetime -------------------------------------------------------------
    def close(self) -> None:
        """Free the renderers' GL contexts (safe to call more than once)."""
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()
        self.close_topdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    # --- properties -----------------------------------------------------------
    @property
    def nominal_palette(self):
        """``localization.vision.Palette`` of the landmarks' nominal colours (their MJCF
        rgba): the prior a world's colour calibration starts from."""
        if self._nominal_palette is None:
            from localization.vision import Palette  # lazy: vision may be absent
            self._nominal_palette = Palette.from_rgb(
                {n: lm.rgba[:3] for n, lm in self.landmarks.items()})
        return self._nominal_palette

    @property
    def palette(self):
        """The palette :attr:`detector` uses: in the plain world the nominal colours
        (:attr:`nominal_palette`), in another world the colour table calibrated for it and
        shipped (:func:`sim.vision_presets.scene_palette`), which refuses its distractors."""
        if self._palette is None:
            from .vision_presets import scene_palette
            self._palette = scene_palette(self)
        return self._palette

    @property
    def detector(self):
        """The scene's own landmark detector, ``detect(left, right) -> {name: Detection}``
        (:func:`sim.vision_presets.scene_detector`): :attr:`palette`, the rig's distortion
        (undistorted, ideal-pinhole pixels), the physical gates, the world's shape gates and
        the pixel-noise model shipped for the camera preset, so each detection carries its
        ``(4, 4)`` covariance ``cov``. Made once, on first use."""
        if self._detector is None:
            from .vision_presets import scene_detector
            self._detector = scene_detector(self)
        return self._detector

    @property
    def landmark_names(self) -> tuple[str, ...]:
        """Landmark names in config order (the index used by :meth:`segment_stereo`)."""
        return tuple(self.landmarks)

    # --- validation and state -------------------------------------------------
    def _check(self, pose, pan):
        p = _as_finite(pose, (3,))
        if p is None:
            raise ValueError(f"pose must be 3 finite numbers [x, y, theta], got {pose!r}")
        try:
            phi = float(pan)
        except (TypeError, ValueError):
            raise ValueError(f"pan must be a finite number (radians), got {pan!r}") from None
        if not math.isfinite(phi):
            raise ValueError(f"pan must be a finite number (radians), got {pan!r}")
        if abs(phi) > self._pan_limit + 1e-12:
            raise ValueError(f"pan={phi:.4f} rad is outside the head's range "
                             f"+-{self._pan_limit:.4f} rad "
                             f"(pan_limit_deg={self.config.pan_limit_deg})")
        return p, phi

    def _actors(self, robots, ball):
        """Validated ``(robots (n, 3), ball (2,) or None)``; None gives the home poses."""
        n = self.n_robots
        r = self.robot_home if robots is None else _as_finite(robots, (n, 3))
        if r is None:
            raise ValueError(f"robots must be a finite ({n}, 3) array of poses [x, y, theta] "
                             f"(this scene has {n} other robots), got {robots!r}")
        if ball is not None and self._ball_mocap is None:
            raise ValueError(f"ball: the {self.config.world!r} world has no ball "
                             "(use SceneConfig(world='robocup'))")
        b = self.ball_home if ball is None else _as_finite(ball, (2,))
        if b is None and ball is not None:
            raise ValueError(f"ball must be 2 finite numbers [x, y], got {ball!r}")
        return r, b

    def _place_actors(self, actors, datas=None) -> None:
        """Write the actors' poses into the mocap arrays of ``datas`` (default: both
        cameras' ``MjData``); ``mj_kinematics`` then moves their geoms."""
        robots, ball = actors
        for d in (self._data, self._data_right) if datas is None else datas:
            if len(robots):
                d.mocap_pos[self._robot_mocap, :2] = robots[:, :2]
                half = robots[:, 2] / 2
                d.mocap_quat[self._robot_mocap] = np.stack(
                    [np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], -1)
            if ball is not None:
                d.mocap_pos[self._ball_mocap, :2] = ball

    def _set_state(self, pose, pan, model=None, data=None):
        m = self.model if model is None else model
        d = self._data if data is None else data
        d.qpos[self._pose_qpos] = pose
        d.qpos[self._pan_qpos] = pan
        # Positions and camera frames are all a picture needs.
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    @staticmethod
    def _gl(make):
        """``make()`` a renderer; a failing GL backend becomes a RuntimeError that says how
        to choose another (a ValueError, e.g. a too small buffer, passes unchanged)."""
        before_gl_context()  # fork safety and worker thread limit: see sim._gl
        try:
            return make()
        except ValueError:
            raise
        except Exception as err:  # no working GL backend on this machine
            raise RuntimeError(gl_help(err)) from err

    def _stereo_renderer(self) -> StereoRenderer:
        if self._renderer is None:
            self._renderer = self._gl(lambda: StereoRenderer(
                self.model, self.rig.height, self.rig.width, CAMERAS))
        return self._renderer

    def _render_pair(self, pose, pan, segmentation, actors):
        pose, pan = self._check(pose, pan)
        r = self._stereo_renderer()
        self._place_actors(actors)
        self._set_state(pose, pan)
        return r.render_geom_ids(self._data) if segmentation else r.render(self._data)

    # --- rendering ------------------------------------------------------------
    def render_stereo(self, pose, pan=0.0, *, rng=None, motion=None, robots=None, ball=None):
        """Both cameras' images, taken by ``config.camera``, of robot ``pose`` ``[x, y,
        theta]`` with head pan ``pan``.

        ``pose`` and ``pan`` are the state at the middle of the LEFT camera's exposure:
        the ground truth to compare with (``true_pixels``, ``segment_stereo`` at the same
        arguments). ``motion = (v_x, v_y, omega, pan_rate)`` is the robot's velocity in
        its own frame and the head's pan rate during the exposure (m/s, m/s, rad/s,
        rad/s), constant; ``None``: static (the other robots and the ball stand still
        during the exposure). ``robots`` ``(n_robots, 3)`` poses ``[x, y, theta]`` and
        ``ball`` ``(2,)`` ``[x, y]`` place the robocup world's actors (``None``: their home
        positions). The right camera's exposure is centred
        ``camera.stereo_offset_s`` later. ``rng``: the ``numpy.random.Generator`` the
        camera's noise draws from; ``None``: the scene's own (seeded by ``config.seed``
        when the scene is made, so the same scene and the same calls give the same
        images).

        With the ``"ideal"`` camera this is MuJoCo's pinhole render, bit for bit.

        Returns:
            ``(left, right)``: two new ``uint8`` arrays ``(H, W, 3)``, row 0 at the top.
        """
        pose, pan = self._check(pose, pan)
        motion = xp.check_motion(motion)
        actors = self._actors(robots, ball)
        if rng is None:
            rng = self._rng
        elif not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator or None, got "
                             f"{type(rng).__name__}")
        cam = self.config.camera
        if cam.is_ideal:  # exactly today's render: no conversions at all
            return self._render_pair(pose, pan, False, actors)
        self._place_actors(actors)
        m, K, ws = self._margin, self._camera_matrix, self._work

        def finish(img):  # stages 3-5: an integrated exposure comes as linear light planes
            return (cam.process if img.dtype == np.uint8 else cam.process_planes)(
                img, rng, camera_matrix=K, margin=m, work=ws)

        return tuple(self._expose(pose, pan, motion, finish))

    def _expose(self, pose, pan, motion, finish=lambda img: img):
        """Stages 1-2, then ``finish`` of each camera's exposure: ``(left, right)``. An
        exposure has the margin: the uint8 render ``(H + 2m, W + 2m, 3)`` where there was
        nothing to integrate, else float32 linear light as colour planes ``(3, H + 2m,
        W + 2m)`` (the scene's scratch arrays: valid until the next call)."""
        cam, rig = self.config.camera, self.rig
        T, off = cam.exposure_s, cam.stereo_offset_s
        rows = rig.height + 2 * self._margin
        t_rows = xp.row_times(rows, rig.height, cam.readout_s, self._margin)
        readout = float(t_rows[-1] - t_rows[0])
        if motion is None or not np.any(motion) or (T == 0 and readout == 0 and off == 0):
            motion, T, readout, off = None, 0.0, 0.0, 0.0  # a still picture
        if cam.subframes == 0 or (T == 0 and readout == 0):
            return self._expose_approx(pose, pan, motion, t_rows if readout else None, finish)
        times = xp.subframe_times(cam.subframes, T, readout)
        weights = xp.row_weights(times, t_rows, T)  # (rows, n)
        global_shutter = readout == 0  # then every row has the same weights
        ws = self._work
        cols = rig.width + 2 * self._margin
        acc = [ws.get(("acc", i), (3, rows, cols)) for i in (0, 1)]
        for j, t in enumerate(times):
            self._set_state(*xp.state_at(pose, pan, motion, t), data=self._data)
            self._set_state(*xp.state_at(pose, pan, motion, t + off), data=self._data_right)
            for i, img in enumerate(self._render_colour()):
                lin = self._integrate_pixels(img, i).reshape(3 * rows, cols)  # cv2: 2-D
                a = acc[i].reshape(3 * rows, cols)
                if global_shutter:
                    if j == 0:
                        cv2.multiply(lin, float(weights[0, 0]), dst=a)
                    else:
                        cv2.scaleAdd(lin, float(weights[0, j]), a, dst=a)
                else:
                    tmp = np.multiply(lin.reshape(3, rows, cols), weights[None, :, j, None],
                                      out=ws.get(("weighted", i), (3, rows, cols)))
                    if j == 0:
                        np.copyto(acc[i], tmp)
                    else:
                        acc[i] += tmp
        return tuple(finish(a) for a in acc)

    def _expose_approx(self, pose, pan, motion, t_rows, finish):
        """Stage 2 in image space: one render at mid-exposure per camera, blurred (and
        for a rolling shutter sheared) along the image motion of its centre; ``finish``
        of each (the left one's while the right one renders)."""
        cam = self.config.camera
        states = [(pose, pan)]
        states.append(states[0] if motion is None else
                      xp.state_at(pose, pan, motion, cam.stereo_offset_s))
        self._set_state(*states[0], data=self._data)
        self._set_state(*states[1], data=self._data_right)
        k, m = self._scale, self._margin
        if motion is None and k == 1:  # nothing to integrate: the render as it is
            return tuple(finish(img) for img in self._render_colour())

        def expose(i, img):
            lin = self._integrate_pixels(img, i)
            if motion is not None:
                speed = xp.image_speed(self.rig, states[i][1], motion, 1.0 - 2.0 * i)
                blurred = self._work.get(("blurred", i), lin.shape)
                for c in range(3):  # each colour plane on its own, as one 3-channel image
                    dst = blurred[c]
                    plane = xp.blur_and_shear(lin[c], speed, cam.exposure_s, t_rows,
                                              scratch=dst)
                    if plane is not dst:
                        np.copyto(dst, plane)
                lin = blurred
            return finish(lin)

        return self._stereo_renderer().render_each((self._data, self._data_right), expose,
                                                   scale=k, margin=m)

    def _render_colour(self):
        """The pair at the camera's scale and margin, left from ``_data``, right from
        ``_data_right``, into the scene's scratch arrays."""
        k, m, rig = self._scale, self._margin, self.rig
        shape = (k * (rig.height + 2 * m), k * (rig.width + 2 * m), 3)
        out = tuple(self._work.get(("render", i), shape, np.uint8) for i in (0, 1))
        return self._stereo_renderer().render(self._data, self._data_right, scale=k,
                                              margin=m, out=out)

    def _integrate_pixels(self, img, i):
        """Stage 1: camera ``i``'s ``k``-times render -> float32 linear light at the
        sensor's pixels (with the margin) as colour planes ``(3, h, w)``."""
        ws, k, gamma = self._work, self._scale, self.config.camera.gamma
        h, w = img.shape[0] // k, img.shape[1] // k
        planes = ws.get(("planes", i), (3, h, w))
        if k == 2:  # the presets' factor: one compiled pass (sim._camera_kernels)
            from . import _camera_kernels as ck
            ck.area_planes(img, xp._decode_lut16(float(gamma)), np.float32(1.0 / xp._U16),
                           planes)
            return planes
        img = np.ascontiguousarray(img)  # a read-back view runs bottom-up
        if k == 1:
            lin = xp.to_linear(img, gamma, out=ws.get(("linear", i), img.shape))
        else:
            lin = xp.area_downsample_linear(img, gamma, k, out=ws.get(("pixels", i), (h, w, 3)),
                                            work=ws)
        cv2.split(lin, list(planes))
        return planes

    def segment_stereo(self, pose, pan=0.0, *, robots=None, ball=None):
        """Ground-truth landmark labels from MuJoCo's segmentation rendering (with the
        actors at ``robots``/``ball`` as in :meth:`render_stereo`).

        Returns:
            ``(labels_left, labels_right)``: ``int64 (H, W)``, the index of the landmark
            (order of ``config.landmarks``) whose sphere covers the pixel, else -1.
        """
        return self._labels(self.geom_ids(pose, pan, robots=robots, ball=ball))

    def geom_ids(self, pose, pan=0.0, *, robots=None, ball=None):
        """MuJoCo's segmentation: ``(left, right)`` ``int64 (H, W)``, the id of the geom
        seen at each pixel (-1: none; ``model.geom(i).name`` names it, e.g. ``ball``,
        ``bot_0_marker``, ``goal_neg_x_back``, ``wall_pos_x_poster_yellow``), with the
        actors as in :meth:`render_stereo`: the labels for distractors."""
        return self._render_pair(pose, pan, True, self._actors(robots, ball))

    def _labels(self, ids):
        return tuple(np.where(g >= 0, self._geom_to_landmark[np.maximum(g, 0)], -1) for g in ids)

    def landmark_masks(self, pose, pan=0.0, *, robots=None, ball=None):
        """``dict`` name -> ``(mask_left, mask_right)``, bool ``(H, W)`` each."""
        left, right = self.segment_stereo(pose, pan, robots=robots, ball=ball)
        return {name: (left == i, right == i) for i, name in enumerate(self.landmarks)}

    def visible_fraction(self, pose, pan=0.0, *, robots=None, ball=None):
        """Occlusion ground truth: how much of each landmark sphere's image is visible.

        For each camera, the landmark's pixels in the segmentation (:meth:`segment_stereo`)
        over the pixels its sphere covers when nothing else is drawn (a segmentation render
        with every other geom, other landmarks included, moved to a hidden geom group; its
        own pole, which hides a sliver of the sphere from below, stays: a free landmark
        is 1).
        The image border is not occlusion: a sphere half outside the image but otherwise
        free is 1.

        Returns:
            ``dict`` name -> ``(frac_left, frac_right)``, floats in [0, 1], NaN where the
            sphere covers no pixel of that image.
        """
        pose, pan = self._check(pose, pan)
        seen = self.segment_stereo(pose, pan, robots=robots, ball=ball)
        out = {}
        for i, name in enumerate(self.landmarks):
            alone = self._alone_pixels(pose, pan, self._landmark_parts[i])
            fr = [float(np.count_nonzero(lab == i)) / a if a else math.nan
                  for lab, a in zip(seen, alone)]
            out[name] = (fr[0], fr[1])
        return out

    def _alone_pixels(self, pose, pan, parts):
        """``(left, right)`` pixel counts of ``parts[0]`` (a sphere) rendered with no other
        geom but ``parts``."""
        g = self.model.geom_group
        saved = g.copy()
        g[:] = _HIDDEN_GROUP
        g[parts] = saved[parts]
        try:
            ids = self._stereo_renderer().render_geom_ids(self._data)  # state set by caller
        finally:
            g[:] = saved
        return tuple(int(np.count_nonzero(side == parts[0])) for side in ids)

    def true_pixels(self, pose, pan=0.0):
        """Exact projections of the landmarks' feature points.

        Returns:
            ``dict`` name -> ``(4,)`` ``[u_l, v_l, u_r, v_r]`` (NaN if behind the cameras).
        """
        pose, pan = self._check(pose, pan)
        uv = self.rig.project_world(pose, self._positions, pan)
        return {name: uv[i] for i, name in enumerate(self.landmarks)}

    def set_lighting(self, lighting: Lighting) -> None:
        """Change the hall lights in place (:class:`sim.lighting.Lighting`; ``config.
        light_level`` still multiplies the intensity): the compiled models' light and
        headlight arrays are rewritten, nothing is recompiled, the next render shows it."""
        if not isinstance(lighting, Lighting):
            raise ValueError(f"lighting must be a sim.lighting.Lighting, got "
                             f"{type(lighting).__name__}")
        level = self.config.light_level
        self._hall.apply_to_model(self.model, lighting, level)
        if self._top is not None:
            self._hall.apply_to_model(self._top[0], lighting, level)
        self.lighting = lighting

    def render_topdown(self, pose=None, pan=0.0, size=_TOPDOWN_SIZE, *, robots=None,
                       ball=None):
        """The field from the fixed overhead camera ``top`` (image right = world +x,
        image up = world +y).

        Args:
            pose: optional robot pose ``[x, y, theta]``; default: the ``home`` keyframe.
            pan: head pan (radians), used with ``pose``.
            size: ``(H, W)`` of the image (any size: the overhead view has its own
                model copy whose off-screen buffer fits it, so the stereo model's
                buffer stays at the camera resolution).
            robots, ball: the actors, as in :meth:`render_stereo`.

        Returns:
            a new ``uint8 (H, W, 3)`` array.
        """
        if pose is None:
            pose = self.model.key("home").qpos[self._pose_qpos]
        pose, pan = self._check(pose, pan)
        actors = self._actors(robots, ball)
        try:
            h, w = (int(s) for s in size)
        except (TypeError, ValueError):
            raise ValueError(f"size must be (height, width), got {size!r}") from None
        if not (0 < h <= 4096 and 0 < w <= 4096):
            raise ValueError(f"size={size!r} must be (height, width) in 1..4096 pixels")
        if self._top is None or (self._top[2].height, self._top[2].width) != (h, w):
            self.close_topdown()
            model = build_spec(self.config, buffer_size=(h, w)).compile()
            self._hall.apply_to_model(model, self.lighting, self.config.light_level)
            self._top = (model, mujoco.MjData(model),
                         self._gl(lambda: mujoco.Renderer(model, height=h, width=w)))
        model, data, r = self._top
        self._place_actors(actors, (data,))
        self._set_state(pose, pan, model, data)
        r.update_scene(data, camera=self._top_camera)
        return r.render()

    def close_topdown(self) -> None:
        """Free only the overhead view's renderer."""
        top, self._top = getattr(self, "_top", None), None
        if top is not None:
            top[2].close()
