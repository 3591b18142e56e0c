"""``StereoSoccer-v0``: the gymnasium environment over scene, sensor, pipeline and task.

Pieces (dm_control style, each replaceable):
``sim.robot`` (kinematic "physics"), ``sim.sensors`` (stereo, heading and odometry
sensors, shared with the experiment), ``localization.pipeline`` (detections -> global fix
and EKF track: the loop a real robot runs), ``sim.tasks`` (start, reward, termination) and
``sim.overlay`` (the ``rgb_array`` frame).
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field, fields, replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from localization.constants import (BORDER_MARGIN_PX, ODOMETRY_SIGMA_OMEGA, ODOMETRY_SIGMA_V,
                                    SIGMA_THETA2_FIG3, SIGMA_U2_PAPER)
from localization.ekf import EKFTracker
from localization.globalfix import PIXEL_NOISE, PROPAGATIONS
from localization.pipeline import Fix, LocalizationPipeline

from . import overlay
from .actors import ActorState, RandomWalkActors
from .config import SceneConfig
from .detectors import load_detector
from .lighting import LightingRandomization
from .robot import KinematicRobot, RobotState
from .sensors import (HeadingSensor, LazyScene, OdometrySensor, RenderedStereoSensor,
                      StereoSensor, SyntheticStereoSensor)
from .synthetic_noise import check_mode as check_synthetic_noise
from .tasks import ActiveLocalizationTask, Task, make_task

SENSORS = ("rendered", "synthetic", "custom")
OBS_MODES = ("stereo", "features", "agent")
#: Keywords renamed in round 2 (one name per quantity): old -> new. Still accepted, with a
#: DeprecationWarning.
RENAMED = {"pixel_var": "sigma_u2", "heading_var": "sigma_theta2",
           "visibility_margin_px": "border_margin_px"}


@dataclass(frozen=True)
class EnvConfig:
    """All settings of :class:`StereoSoccerEnv`; each is also a keyword of the env (and of
    ``gym.make``), and so is each field of :class:`sim.config.SceneConfig` (e.g.
    ``camera="low_light"``), which goes into ``scene``.

    Attributes:
        scene: the scene and its stereo rig (image size, landmarks, pan limit, camera, ...).
        control_hz: control rate (Hz); one step lasts ``1 / control_hz`` s.
        max_speed: forward speed (m/s) at action[0] = +-1.
        max_turn_rate: base turn rate (rad/s) at action[1] = +-1.
        max_pan_rate: head pan rate (rad/s) at action[2] = +-1.
        field_margin: the robot centre stays this far (m) inside the field boundary.
        sigma_theta2: heading-sensor noise variance (rad^2); default
            :data:`localization.constants.SIGMA_THETA2_FIG3`, the text's value is
            :data:`localization.constants.SIGMA_THETA2_TEXT`.
        sigma_u2: sigma_u^2 (px^2) the estimators assume; the synthetic sensor with
            ``synthetic_noise="paper"`` also adds exactly this noise.
        sensor: ``"rendered"`` (MuJoCo images through the camera model -> vision ->
            estimators) or ``"synthetic"`` (exact projection + pixel noise of
            ``synthetic_noise``, no rendering, ignores occlusion); ``"custom"`` when a
            sensor object was given.
        obs_mode: ``"stereo"`` (the images), ``"features"`` (pixel coordinates + mask) or
            ``"agent"`` (one flat float32 vector in ``[-1, 1]`` of what the robot knows:
            :mod:`sim.agent_obs`).
        max_episode_steps: the env truncates the episode after this many steps; ``None``
            (default) leaves it to gymnasium's ``TimeLimit`` wrapper, which
            ``gym.make("sim:StereoSoccer-v0", max_episode_steps=N)`` adds (N = 200 unless
            given). Set it only when constructing the class directly.
        border_margin_px: synthetic sensor only: the visibility rule's margin
            (:func:`localization.visibility.visible`).
        tracking: also run the EKF tracker (:class:`localization.ekf.EKFTracker`) and
            report its track in ``info["track_*"]``. Its landmark updates assume the constant
            ``sigma_u2`` (the paper's 0.9 px^2 is conservative for rendered images); the
            per-detection covariance needs the time-correlation factor of the rendered pixel
            errors, which depends on the motion (the reproduction measures it per run:
            ``rendered_modelled/ekf``).
        odometry_sigma_v: tracking only: standard deviation (m/s) of the odometry's error on
            each of the robot-frame velocities ``v_x``, ``v_y`` (the tracker's ``sigma_v``).
        odometry_sigma_omega: tracking only: the same for the turn rate (rad/s).
        propagation: how the global fix's ``estimate_cov`` (and the track's first
            covariance) is computed: ``"gauss_hermite"`` (consistent full-pose NEES, also for
            the two-landmark 3x3), ``"first_order"`` (the paper's) or ``"unscented"``
            (:data:`localization.globalfix.PROPAGATIONS`).
        pixel_noise: which pixel noise the global fix assumes: ``"detection"`` (default),
            each detection's own covariance ``Detection.cov`` (the rendered sensor's fitted
            noise model of the camera; the synthetic sensor's exact ``sigma_u2 I``; a
            detection without one gets ``sigma_u2``), or ``"constant"``, the paper's
            ``sigma_u2`` for every pixel (:data:`localization.globalfix.PIXEL_NOISE`).
        lighting_randomization: a :class:`sim.lighting.LightingRandomization` to draw the
            hall lights from ``np_random`` at every ``reset`` (domain randomisation; its
            default range is intensity x0.7-1.3, 3500-6500 K, key light tilted up to 30
            deg), or ``None`` (default): the scene's ``lighting`` throughout. Rendered
            images only (the synthetic sensor sees no light).
        detect: the rendered sensor's landmark detector: None (default) or ``"builtin"``,
            the scene's own (:attr:`sim.scene.SoccerScene.detector`), or a user's callable
            ``detect(left, right) -> {name: record with ul, vl, ur, vr[, cov]}`` or its
            ``"package.module:function"`` (:mod:`sim.detectors`: records checked; one
            without ``cov`` gets the scene's pixel-noise model's). Its detections drive the
            global fix, the track, the observation, ``info`` and the reward. A string
            pickles into vector-env workers; a callable must be picklable to go there.
        calibration: ``None`` (default: the robot knows its true camera) or the path of a
            ``rig.json`` (``stereo-soccer calibrate``): the scene still renders with the true
            camera, the robot's detector and estimators use the rig it estimated
            (:meth:`localization.StereoRig.with_calibration`: the mounting ``xc``,
            ``cam_height`` and ``min_disparity`` come from the scene where the file has
            none; an image size other than the scene's is an error).
        synthetic_noise: synthetic sensor only: ``"camera"`` (default), the pixel errors,
            dropouts, their correlation in time and the reported covariances fitted to the
            rendered camera (:mod:`sim.synthetic_noise`, ``assets/synthetic_noise/<camera>
            .json``; the AR(1) states start afresh at ``reset``), or ``"paper"``: exactly
            ``N(0, sigma_u2)`` on every pixel, no dropouts, ``cov = sigma_u2 I``.
    """

    scene: SceneConfig = field(default_factory=SceneConfig)
    control_hz: float = 10.0
    max_speed: float = 0.3
    max_turn_rate: float = 1.5
    max_pan_rate: float = 1.5
    field_margin: float = 0.1
    sigma_theta2: float = SIGMA_THETA2_FIG3
    sigma_u2: float = SIGMA_U2_PAPER
    sensor: str = "rendered"
    obs_mode: str = "stereo"
    max_episode_steps: int | None = None
    border_margin_px: float = BORDER_MARGIN_PX
    tracking: bool = False
    odometry_sigma_v: float = ODOMETRY_SIGMA_V
    odometry_sigma_omega: float = ODOMETRY_SIGMA_OMEGA
    propagation: str = "gauss_hermite"
    pixel_noise: str = "detection"
    lighting_randomization: LightingRandomization | None = None
    detect: object = None
    calibration: str | os.PathLike | None = None
    synthetic_noise: str = "camera"

    def __post_init__(self):
        if not isinstance(self.scene, SceneConfig):
            raise ValueError(f"scene must be a SceneConfig, got {type(self.scene).__name__}")
        for name in ("control_hz", "max_speed", "max_turn_rate", "max_pan_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("field_margin", "sigma_theta2", "sigma_u2", "border_margin_px",
                     "odometry_sigma_v", "odometry_sigma_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.tracking, (bool, np.bool_)):
            raise ValueError(f"tracking must be a bool, got {self.tracking!r}")
        if self.sensor not in SENSORS:
            raise ValueError(f"sensor must be one of {SENSORS[:2]} or a sensor object, got "
                             f"{self.sensor!r}")
        if self.propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got "
                             f"{self.propagation!r}")
        if self.pixel_noise not in PIXEL_NOISE:
            raise ValueError(f"pixel_noise must be one of {PIXEL_NOISE}, got "
                             f"{self.pixel_noise!r}")
        if self.lighting_randomization is not None and not isinstance(
                self.lighting_randomization, LightingRandomization):
            raise ValueError("lighting_randomization must be a sim.lighting."
                             "LightingRandomization or None, got "
                             f"{type(self.lighting_randomization).__name__}")
        if load_detector(self.detect) is not None and self.sensor == "synthetic":
            raise ValueError("detect= runs on rendered images; the synthetic sensor has "
                             "none: use sensor='rendered'")
        if self.calibration is not None:
            if not isinstance(self.calibration, (str, os.PathLike)):
                raise ValueError(f"calibration must be None or the path of a rig.json, got "
                                 f"{type(self.calibration).__name__}")
            self.scene.make_rig().with_calibration(self.calibration)  # fail early and clearly
        check_synthetic_noise(self.synthetic_noise)
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {self.obs_mode!r}")
        if self.max_episode_steps is not None and not (
                isinstance(self.max_episode_steps, (int, np.integer))
                and self.max_episode_steps >= 2):
            raise ValueError(f"max_episode_steps must be an integer >= 2, got "
                             f"{self.max_episode_steps!r}")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    def updated(self, **overrides) -> "EnvConfig":
        """This config with ``overrides`` applied: :class:`EnvConfig` fields, and
        :class:`SceneConfig` fields (applied to ``scene``). Raises ValueError for an unknown
        keyword, listing the valid ones; renamed keywords (:data:`RENAMED`) still work, with a
        DeprecationWarning."""
        env_fields = {f.name for f in fields(EnvConfig)}
        scene_fields = {f.name for f in fields(SceneConfig)}
        mine, scene = {}, {}
        for key, value in overrides.items():
            if key in RENAMED:
                warnings.warn(f"{key}= is now {RENAMED[key]}=", DeprecationWarning, stacklevel=3)
                key = RENAMED[key]
            if key in env_fields:
                mine[key] = value
            elif key in scene_fields:
                scene[key] = value
            else:
                raise ValueError(
                    f"unknown keyword {key!r} for StereoSoccer-v0; EnvConfig fields: "
                    f"{sorted(env_fields)}; SceneConfig fields: {sorted(scene_fields)}")
        if scene:
            mine["scene"] = replace(mine.get("scene", self.scene), **scene)
        return replace(self, **mine)


class StereoSoccerEnv(gym.Env):
    """A soccer robot with a pivoted stereo head localizes itself from landmarks.

    Each step moves the robot, takes a stereo observation, runs the localization pipeline
    (:mod:`localization.pipeline`: one landmark + measured heading -> ``single_landmark_pose``; two
    -> ``two_landmark_pose``; of all valid candidates the smallest position-covariance
    trace wins, pairs win ties; none -> no estimate) and scores it with the task.

    ======================= ==============================================================
    Action space            ``Box(-1, 1, (3,), float32)``: forward speed, turn rate, pan
                            rate, scaled by ``max_speed``, ``max_turn_rate``,
                            ``max_pan_rate``. Out-of-range values are clipped, NaN raises
                            ``ValueError``. Unicycle kinematics (exact arcs); the robot is
                            clipped to the field minus ``field_margin``, the head to
                            ``+-scene.pan_limit_deg``.
    Observation space       ``obs_mode="stereo"``: ``Dict(left, right: Box(0, 255, (H, W,
                            3), uint8), pan: Box((1,)), heading: Box((1,)))``.
                            ``obs_mode="features"``: ``Dict(features: Box((n, 4)) [u_l,
                            v_l, u_r, v_r] per landmark in config order (0 where unseen),
                            visible: MultiBinary(n), pan, heading)``. ``pan`` is the
                            encoder angle (rad), ``heading`` the *noisy* absolute heading
                            (rad, variance ``sigma_theta2``) that the single-landmark
                            method uses.
                            ``obs_mode="agent"``: ``Box(-1, 1, (D,), float32)``
                            (:class:`sim.agent_obs.AgentObservation`: fix, track,
                            heading, pan, target from the estimate, landmarks in view,
                            time left; never the true pose).
    Reward                  the sum of the task's terms, each in ``info["reward_<term>"]``.
                            Default :class:`sim.tasks.ActiveLocalizationTask`: ``error``
                            (position error / 0.25 m, capped at 1, negated), ``uncertainty``
                            (sqrt(trace Sigma_p) / 0.25 m, capped, negated), both -1 with
                            no estimate, and ``motion`` (0.1 x speed / 0.2 m/s, capped).
    Starting state          the task's: uniform on the field, head pan uniform in
                            ``+-pan_limit/2``, nearest landmark straight ahead of the head.
                            ``reset(options={"pose": [x, y, theta], "pan": phi})`` sets it
                            (either key alone; clipped to the field and pan limits).
    Episode end             terminated when the task says so (never for the default
                            task); truncated after 200 steps (``gym.make(...,
                            max_episode_steps=N)``: gymnasium's ``TimeLimit``).
    Arguments               ``render_mode`` (None or ``"rgb_array"``), ``config``
                            (:class:`EnvConfig`), ``task`` (:class:`sim.tasks.Task` or
                            a name in :data:`sim.tasks.TASKS`: ``"active"``, the default,
                            or ``"waypoints"``, which also sets the task's
                            ``env_defaults`` unless given: ``tracking=True``,
                            ``max_episode_steps=300``, a slipping base's odometry),
                            ``sensor`` (``"rendered"``, ``"synthetic"`` or a
                            :class:`sim.sensors.StereoSensor` object), and any field of
                            :class:`EnvConfig` or :class:`sim.config.SceneConfig` as a
                            keyword (overrides ``config``; e.g. ``camera="low_light"``,
                            ``tracking=True``); an unknown keyword raises ``ValueError``
                            listing the valid ones.
    Pixel noise             ``pixel_noise="detection"`` (default): the global fix
                            propagates each detection's own pixel covariance
                            (``Detection.cov``: the camera's fitted noise model, rendered;
                            ``sigma_u2 I``, synthetic) with ``propagation``;
                            ``"constant"``: the paper's one ``sigma_u2``.
    Tracking                ``tracking=True``: an EKF (:class:`localization.ekf.EKFTracker`,
                            Q from :func:`localization.ekf.odometry_Q`) is initialised from
                            the first valid global fix, then each step predicts with the
                            *odometry* and fuses every detection's stereo pixels and the
                            measured heading (chi-square gated; kidnapped-robot
                            re-initialisation). The robot moves exactly by the (clipped)
                            command; the odometry (:class:`sim.sensors.OdometrySensor`) is
                            the executed motion as robot-frame velocities ``[v_x, v_y,
                            omega]`` (``v_y = 0`` unless the field boundary makes it slide)
                            plus ``N(0, odometry_sigma_v^2)`` on ``v_x`` and ``v_y`` and
                            ``N(0, odometry_sigma_omega^2)`` on ``omega``, drawn from
                            ``env.np_random`` (same seed, same track).
                            The reward still scores the global fix.
    World                   ``world="robocup"`` (a :class:`sim.config.SceneConfig` field):
                            the other robots (``n_robots``, default 3) and the ball move
                            each step by a seeded random walk
                            (:class:`sim.actors.RandomWalkActors`: uniform start, Gaussian
                            velocity kicks, top speeds 0.25 / 0.4 m/s, bouncing off the
                            field edges; no collisions), drawn from ``env.np_random``; the
                            rendered sensor sees them (they occlude). The synthetic sensor
                            and the native vector env ignore them (no occlusion there).
    Lighting                ``lighting_randomization=LightingRandomization()``: the hall
                            lights are drawn from ``env.np_random`` at each ``reset``
                            (intensity x0.7-1.3, 3500-6500 K, key light up to 30 deg off
                            vertical); default ``None``: the scene's ``lighting``.
    ======================= ==============================================================

    ``info`` (reset and step): ``pose`` (true ``[x, y, theta]``), ``pan``, ``heading``
    (the measurement), ``estimate_mean (3,)``, ``estimate_cov (3, 3)`` (NaN when none),
    ``estimate_method`` in ``{"single", "two", "none"}``, ``estimate_landmarks``,
    ``position_error`` and ``position_sigma`` (m, NaN when none), ``detections`` (name ->
    ``localization.vision.Detection``); step adds ``reward_<term>`` for each task term.
    With ``tracking=True`` also: ``track_mean (3,)``, ``track_cov (3, 3)`` (NaN until the
    track is initialised), ``track_initialized``, ``track_position_error`` (m, NaN before
    initialisation), ``track_landmarks_accepted`` / ``track_landmarks_rejected`` (names
    fused / gated out this step) and the episode's counts ``track_n_accepted``,
    ``track_n_rejected`` (landmark updates), ``track_n_heading_accepted``,
    ``track_n_heading_rejected`` and ``track_n_reinit`` (re-initialisations).
    The task's own entries (:meth:`sim.tasks.Task.info`; ``task="waypoints"``: ``target
    (2,)``, the current target, and ``waypoints_reached``).
    In the robocup world also ``robots`` (``(n_robots, 3)`` poses) and ``ball`` (``(2,)``);
    with ``lighting_randomization`` also ``lighting`` (the episode's
    :class:`sim.lighting.Lighting`).

    ``sensor="synthetic"`` with ``obs_mode="stereo"`` renders the images for the
    observation, but the pipeline uses the synthetic detections (images and detections
    then disagree by the added noise and by occlusion). For fast RL use
    ``sensor="synthetic", obs_mode="features"``: nothing is rendered until ``render()``.

    ``render_mode="rgb_array"``: top-down view (true robot, estimate with its 2-sigma
    ellipse, landmarks, field of view) beside the left and right images with detections
    marked, over a status line; even dimensions; ``metadata["render_fps"] = control_hz``.
    The renderer is created lazily, so the env pickles (and starts in a vector-env
    worker) before its first render; ``close()`` frees it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, *, config: EnvConfig | None = None,
                 task: Task | str | None = None, sensor: str | StereoSensor | None = None,
                 **overrides):
        if task is not None and not isinstance(task, Task):
            task = make_task(task)  # ValueError for an unknown name
            for key, value in getattr(task, "env_defaults", {}).items():
                if key not in overrides and (config is None or getattr(config, key) ==
                                             getattr(EnvConfig, key)):
                    overrides[key] = value
        if config is None:
            config = EnvConfig()
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        sensor_object = None
        if isinstance(sensor, str):
            overrides["sensor"] = sensor
        elif sensor is not None:
            if not isinstance(sensor, StereoSensor):
                raise ValueError("sensor must be 'rendered', 'synthetic' or an object with "
                                 "measure(pose, pan, rng, motion=None) and renders, got "
                                 f"{type(sensor).__name__}")
            sensor_object = sensor
            overrides["sensor"] = "custom"
        config = config.updated(**overrides)
        if config.sensor == "custom" and sensor_object is None:
            raise ValueError("sensor='custom' needs a sensor object: pass sensor=<StereoSensor>")
        _check_render_mode(render_mode, self.metadata["render_modes"])
        if task is None:
            task = ActiveLocalizationTask()
        if not isinstance(task, Task):
            raise ValueError(f"task must be a sim.tasks.Task, got {type(task).__name__}")
        self.config = config
        self.task = task
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": config.control_hz}

        sc = config.scene
        # The renderer keeps the true camera; the robot believes the calibrated rig.
        self.true_rig = sc.make_rig()
        self.rig = (self.true_rig if config.calibration is None
                    else self.true_rig.with_calibration(config.calibration))
        self.landmark_names = tuple(lm.name for lm in sc.landmarks)
        self._landmark_xy = sc.landmark_positions()[:, :2]
        self.robot = KinematicRobot(sc.field_length, sc.field_width, config.field_margin,
                                    math.radians(sc.pan_limit_deg), config.max_speed,
                                    config.max_turn_rate, config.max_pan_rate)
        self._scene = LazyScene(sc)
        if sensor_object is not None:
            self.sensor = sensor_object
        elif config.sensor == "rendered":
            self.sensor = RenderedStereoSensor(self._scene, config.detect, rig=self.rig)
        else:
            self.sensor = SyntheticStereoSensor.from_config(sc, config.synthetic_noise,
                                                            config.sigma_u2,
                                                            config.border_margin_px)
        # The robocup world's other robots and ball (None: a world without actors).
        self.actors = (RandomWalkActors(sc.field_length, sc.field_width, sc.robot_count,
                                        ball=True, margin=config.field_margin)
                       if sc.world == "robocup" else None)
        self._actor_state: ActorState | None = None
        self._lighting = None
        self.heading_sensor = HeadingSensor(config.sigma_theta2)
        self.odometry_sensor = OdometrySensor(config.odometry_sigma_v,
                                              config.odometry_sigma_omega)
        landmarks = {lm.name: lm.position for lm in sc.landmarks}
        tracker = None
        if config.tracking:
            tracker = EKFTracker(self.rig, landmarks, sigma_u2=config.sigma_u2,
                                 sigma_theta2=config.sigma_theta2,
                                 sigma_v=config.odometry_sigma_v,
                                 sigma_omega=config.odometry_sigma_omega,
                                 propagation=config.propagation)
        self.pipeline = LocalizationPipeline(self.rig, landmarks, sigma_u2=config.sigma_u2,
                                             sigma_theta2=config.sigma_theta2, tracker=tracker,
                                             propagation=config.propagation,
                                             pixel_noise=config.pixel_noise,
                                             frame_corr=float(getattr(self.sensor, "frame_corr",
                                                                      0.0)))

        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = self._make_observation_space()
        self._state: RobotState | None = None
        self._fix: Fix | None = None
        self._reading = None
        self._images = None
        self._render_rng = None
        self._steps = 0

    # --- spaces ---------------------------------------------------------------
    def _make_observation_space(self) -> spaces.Dict:
        sc, rig = self.config.scene, self.rig
        pan_lim = np.float32(math.radians(sc.pan_limit_deg))
        common = {"pan": spaces.Box(-pan_lim, pan_lim, (1,), np.float32),
                  "heading": spaces.Box(-np.float32(math.pi), np.float32(math.pi), (1,),
                                        np.float32)}
        if self.config.obs_mode == "stereo":
            img = spaces.Box(0, 255, (rig.height, rig.width, 3), np.uint8)
            return spaces.Dict({"left": img, "right": img, **common})
        n = len(self.landmark_names)
        if self.config.obs_mode == "agent":
            from .agent_obs import AgentObservation
            self._agent_obs = AgentObservation.from_config(self.config, rig)
            return self._agent_obs.space
        self._feat_low = np.tile(np.array([-1, -1, -1, -1], np.float32), (n, 1))
        self._feat_high = np.tile(np.array([rig.width, rig.height, rig.width, rig.height],
                                           np.float32), (n, 1))
        return spaces.Dict({"features": spaces.Box(self._feat_low, self._feat_high,
                                                   dtype=np.float32),
                            "visible": spaces.MultiBinary(n), **common})

    # --- gymnasium API --------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"pose", "pan"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; use 'pose', 'pan'")
        pose, pan = self.task.initial_state(self.robot, self._landmark_xy, self.np_random)
        if "pose" in options:
            pose = np.asarray(options["pose"], dtype=float)
            if pose.shape != (3,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"options['pose'] must be 3 finite numbers [x, y, theta], "
                                 f"got {options['pose']!r}")
        if "pan" in options:
            pan = float(options["pan"])
            if not math.isfinite(pan):
                raise ValueError(f"options['pan'] must be a finite angle, got {options['pan']!r}")
        self._state = self.robot.reset(pose, pan)
        self.task.begin(self.robot, self._state.pose, self.np_random)
        # Draws only where enabled, so a plain env's random stream is what it always was.
        if self.config.lighting_randomization is not None:
            self._lighting = self.config.lighting_randomization.sample(self.np_random)
            self._scene.set_lighting(self._lighting)
        if self.actors is not None:
            self._actor_state = self.actors.reset(self.np_random)
        self._render_rng = self.np_random.spawn(1)[0]  # spawning draws nothing from the stream
        self._steps = 0
        self.pipeline.reset()
        if isinstance(self.sensor, SyntheticStereoSensor):
            self.sensor.reset()  # the camera noise's AR(1) states start afresh
        obs, info = self._observe(None)
        return obs, info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        command = self.robot.scale_action(action)  # ValueError for NaN / wrong shape
        before = self._state.pose
        self._state = self.robot.step(self._state, command, self.config.dt)
        if self.actors is not None:
            self._actor_state = self.actors.step(self._actor_state, self.config.dt,
                                                 self.np_random)
        self._steps += 1
        odometry = (self.odometry_sensor.measure(before, self._state.pose, self.config.dt,
                                                 self.np_random)
                    if self.config.tracking else None)
        obs, info = self._observe(odometry)
        terms = self.task.reward(self._state, self._fix)
        for name, value in terms.items():
            info[f"reward_{name}"] = float(value)
        reward = float(sum(terms.values()))
        info.update(self.task.info())  # after the reward: the task may have moved on
        if self.config.obs_mode == "agent":
            obs = self.agent_observation()
        terminated = bool(self.task.terminated(self._state, self._fix))
        limit = self.config.max_episode_steps
        truncated = limit is not None and self._steps >= limit
        return obs, reward, terminated, truncated, info

    @staticmethod
    def _motion(st: RobotState):
        """The commanded motion during the exposure, ``(v_x, v_y, omega, pan_rate)``."""
        v, omega, pan_rate = st.command
        return np.array([v, 0.0, omega, pan_rate])

    def _actor_kwargs(self) -> dict:
        """``robots=``, ``ball=`` for the sensor and the scene (empty without actors, so a
        plain world's sensor is called as it always was)."""
        a = self._actor_state
        return {} if a is None else {"robots": a.robots, "ball": a.ball}

    def _observe(self, odometry):
        """Sense at the current state: heading measurement, detections, estimate, obs."""
        st = self._state
        actors = self._actor_kwargs()
        heading = self.heading_sensor.measure(st.pose[2], self.np_random)
        reading = self.sensor.measure(st.pose, st.pan, self.np_random, self._motion(st),
                                      **actors)
        fix = self.pipeline.step(reading.detections, heading, st.pan, odometry, self.config.dt)
        self._reading, self._fix = reading, fix
        self._images = None if reading.left is None else (reading.left, reading.right)

        self._heading = heading
        obs = {"pan": np.array([st.pan], np.float32), "heading": np.array([heading], np.float32)}
        if self.config.obs_mode == "agent":
            obs = self.agent_observation()
        elif self.config.obs_mode == "stereo":
            if self._images is None:  # synthetic sensor: render for the observation only
                self._images = self._scene.get().render_stereo(
                    st.pose, st.pan, rng=self.np_random, motion=self._motion(st), **actors)
            obs["left"], obs["right"] = self._images
        else:
            feats = np.zeros(self._feat_low.shape, np.float32)
            vis = np.zeros(len(self.landmark_names), np.int8)
            for i, name in enumerate(self.landmark_names):
                d = reading.detections.get(name)
                if d is not None:
                    feats[i] = (d.ul, d.vl, d.ur, d.vr)
                    vis[i] = 1
            obs["features"] = np.clip(feats, self._feat_low, self._feat_high)
            obs["visible"] = vis

        info = {"pose": st.pose.copy(), "pan": float(st.pan), "heading": heading,
                "estimate_mean": np.array(fix.mean, dtype=float),
                "estimate_cov": np.array(fix.cov, dtype=float),
                "estimate_method": fix.method, "estimate_landmarks": fix.landmarks,
                "position_error": _position_error(fix, st), "position_sigma": fix.position_sigma,
                "detections": dict(reading.detections)}
        if self.config.tracking:
            info.update(self._track_info(st))
        info.update(self.task.info())
        if actors:
            info["robots"] = actors["robots"].copy()
            info["ball"] = actors["ball"].copy()
        if self._lighting is not None:
            info["lighting"] = self._lighting
        return obs, info

    def agent_observation(self) -> np.ndarray:
        """The ``obs_mode="agent"`` vector ``(D,)`` of the current step, from the robot's own
        quantities only: this step's fix and detections, the track, the measured heading, the
        pan, the task's target and the step count (:mod:`sim.agent_obs`)."""
        fix = self._fix
        track = self.pipeline.track if self.config.tracking else Fix.none()
        visible = np.array([n in self._reading.detections for n in self.landmark_names])
        target = np.asarray(self.task.info().get("target", (np.nan, np.nan)), dtype=float)
        horizon = (self.config.max_episode_steps
                   or getattr(self.task, "max_episode_steps", None) or 200)
        return self._agent_obs(fix.mean[None], fix.cov[None], track.mean[None],
                               track.cov[None], [self._heading], [self._state.pan],
                               visible[None], target[None],
                               [1.0 - self._steps / horizon])[0]

    def _track_info(self, st: RobotState) -> dict:
        tr, track = self.pipeline.tracker, self.pipeline.track
        rep = self.pipeline.last_report
        return {"track_mean": np.array(track.mean, dtype=float),
                "track_cov": np.array(track.cov, dtype=float),
                "track_initialized": bool(tr.initialized),
                "track_position_error": _position_error(track, st),
                "track_landmarks_accepted": tuple(rep.accepted) if rep else (),
                "track_landmarks_rejected": tuple(rep.rejected) if rep else (),
                "track_n_accepted": int(tr.n_landmark_accepted),
                "track_n_rejected": int(tr.n_landmark_rejected),
                "track_n_heading_accepted": int(tr.n_heading_accepted),
                "track_n_heading_rejected": int(tr.n_heading_rejected),
                "track_n_reinit": int(tr.n_reinit)}

    # --- rendering ------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass "
                            "render_mode='rgb_array' to the env to get frames")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        st, fix = self._state, self._fix
        scene = self._scene.get()
        if self._images is None:  # nothing rendered this step: its own generator, so that
            # rendering does not change the episode's random stream
            self._images = scene.render_stereo(st.pose, st.pan, rng=self._render_rng,
                                               motion=self._motion(st), **self._actor_kwargs())
        left, right = self._images
        sc = self.config.scene
        view = overlay.TopdownView.fit(sc.field_length, sc.field_width, self._landmark_xy,
                                       left.shape[0])
        track = self.pipeline.track if self.config.tracking else None
        top = overlay.draw_topdown(view, sc.field_length, sc.field_width,
                                   scene.landmarks.values(), st.pose, st.pan, self.rig,
                                   fix.mean, fix.cov,
                                   track_mean=None if track is None else track.mean,
                                   track_cov=None if track is None else track.cov,
                                   **self._actor_kwargs())
        target = self.task.info().get("target")
        if target is not None:  # the task's target, e.g. the waypoints task's
            overlay.draw_target(top, view, target, getattr(self.task, "reach_radius", 0.05))
        colors = {n: lm.rgba for n, lm in scene.landmarks.items()}
        true_uv = scene.true_pixels(st.pose, st.pan)
        dets = self._reading.detections
        panels = [top, overlay.draw_detections(left, dets, colors, "left", true_uv),
                  overlay.draw_detections(right, dets, colors, "right", true_uv)]
        text = overlay.status_line(
            self._steps, fix.method, _position_error(fix, st), fix.position_sigma,
            *(() if track is None else (_position_error(track, st), track.position_sigma)))
        return overlay.compose_frame(panels, text)

    def close(self):
        self._scene.close()
        super().close()


def _check_render_mode(render_mode, modes) -> None:
    if render_mode == "human":
        raise ValueError("render_mode='human' is not supported: the env renders headless "
                         "and opens no window. Use render_mode='rgb_array' (env.render() "
                         "returns the frame) or write a video with 'stereo-soccer video'")
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be None or one of {list(modes)}, got "
                         f"{render_mode!r}")


def make_env(render_mode: str | None = None, **kwargs) -> StereoSoccerEnv:
    """``StereoSoccer-v0``'s registered entry point: :class:`StereoSoccerEnv` itself.

    A function rather than the class, so that ``gym.make(..., render_mode="human")`` reaches
    the env, which refuses it with what to use instead; given the class, gymnasium would
    wrap an ``"rgb_array"`` env in ``HumanRendering``, which fails only at the first frame
    (it needs pygame and a display)."""
    return StereoSoccerEnv(render_mode, **kwargs)


def _position_error(fix: Fix, state: RobotState) -> float:
    """Euclidean position error (m) of the estimate; NaN without one."""
    return float(np.hypot(*(fix.mean[:2] - state.pose[:2]))) if fix.valid else math.nan
