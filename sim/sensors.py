"""The sensor layer: every observation the environment, the experiment and the video make.

In the spirit of dm_control's observables, the exact measurement and the noise added to it
(the *corruptor*) are separate, swappable pieces, and each sensor exists once:

* :class:`RenderedStereoSensor`: MuJoCo renders the stereo pair through the scene's camera
  model (:meth:`sim.scene.SoccerScene.render_stereo`) and
  :func:`localization.vision.detect_landmarks` segments it (undistorted, sphere-centre
  corrected pixels, physical gates, and each detection's pixel covariance ``cov`` from the
  camera's fitted noise model). The camera model is the only noise.
* :class:`SyntheticStereoSensor`: the paper's own simulation. Exact projection
  (:meth:`localization.StereoRig.project_world`), the one visibility rule
  (:func:`localization.visibility.visible`), then a pixel-noise corruptor
  (:class:`GaussianPixelNoise` by default). It **ignores occlusion** (a landmark behind
  another landmark's pole, or behind the robot's own body, is still "seen") and the
  landmark's apparent size (a partly visible sphere at the border is in or out by its
  centre). Batched: :meth:`SyntheticStereoSensor.observe` takes ``(n, 3)`` poses.
* :class:`HeadingSensor`: the absolute heading plus ``N(0, sigma_theta2)``, wrapped.
* :class:`OdometrySensor`: the executed motion as robot-frame velocities ``[v_x, v_y,
  omega]`` (:func:`localization.motion.odometry_from_poses`) plus ``N(0, sigma_v^2)`` on
  each linear component and ``N(0, sigma_omega^2)`` on the turn rate.

Stereo sensors share one interface: ``measure(pose, pan, rng, motion=None, *, robots=None,
ball=None) -> SensorReading`` for one step (the robocup world's actors, which only the
rendered sensor sees) and ``observe(poses, pans, rng, motions=None) -> (true,
measured)`` for a batch (``(n, L, 4)`` pixels, NaN where unseen). Every random draw comes
from the ``rng`` passed in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from localization import StereoRig, wrap_angle
from localization.constants import (BORDER_MARGIN_PX, ODOMETRY_SIGMA_OMEGA, ODOMETRY_SIGMA_V,
                                    SIGMA_THETA2_FIG3, SIGMA_U2_PAPER)
from localization.motion import odometry_from_poses
from localization.visibility import visible

from .config import LandmarkSpec, SceneConfig
from .exposure import check_motion
from .synthetic_noise import GaussianPixelNoise  # the paper's corruptor (re-exported here)
from .synthetic_noise import check_variance as _variance


# ----------------------------------------------------------------------------- readings
@dataclass(frozen=True)
class SensorReading:
    """One stereo observation.

    Attributes:
        detections: landmark name -> ``localization.vision.Detection``.
        left, right: the rendered ``uint8 (H, W, 3)`` images, or None when the sensor
            renders nothing (synthetic).
    """

    detections: dict
    left: np.ndarray | None = None
    right: np.ndarray | None = None


@runtime_checkable
class StereoSensor(Protocol):
    """What the environment needs of a stereo landmark sensor."""

    #: True when :meth:`measure` returns the images it detected in.
    renders: bool

    def measure(self, pose, pan, rng: np.random.Generator,
                motion=None) -> SensorReading: ...
    # In the robocup world the env also passes robots=, ball= (keywords).


@dataclass(frozen=True)
class HeadingSensor:
    """Absolute heading (compass) of variance ``sigma_theta2`` (rad^2), wrapped to
    ``[-pi, pi)``; default the paper's Fig. 3 value."""

    sigma_theta2: float = SIGMA_THETA2_FIG3

    def __post_init__(self):
        object.__setattr__(self, "sigma_theta2", _variance("sigma_theta2", self.sigma_theta2))

    def measure(self, theta, rng: np.random.Generator):
        """Measured heading: a float for a scalar ``theta``, else an array of its shape."""
        sigma = math.sqrt(self.sigma_theta2)
        if np.ndim(theta) == 0:
            return float(wrap_angle(float(theta) + sigma * rng.standard_normal()))
        theta = np.asarray(theta, dtype=float)
        return wrap_angle(theta + sigma * rng.standard_normal(theta.shape))


@dataclass(frozen=True)
class OdometrySensor:
    """Wheel odometry: the robot-frame velocities ``[v_x, v_y, omega]`` that take one pose
    to the next in ``dt`` plus ``N(0, sigma_v^2)`` on ``v_x``, ``v_y`` (m/s) and
    ``N(0, sigma_omega^2)`` on ``omega`` (rad/s). The EKF's process noise uses the same
    sigmas (:func:`localization.motion.odometry_Q`)."""

    sigma_v: float = ODOMETRY_SIGMA_V
    sigma_omega: float = ODOMETRY_SIGMA_OMEGA

    def __post_init__(self):
        for name in ("sigma_v", "sigma_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")

    def measure(self, before, after, dt: float, rng: np.random.Generator) -> np.ndarray:
        """``(..., 3)`` measured odometry over the ``dt`` seconds from ``before`` to
        ``after`` (poses ``(..., 3)``); draws one normal per component."""
        exact = odometry_from_poses(before, after, dt)
        sig = np.array([self.sigma_v, self.sigma_v, self.sigma_omega])
        return exact + sig * rng.standard_normal(exact.shape)


# ----------------------------------------------------------------------------- helpers
def _poses_pans(poses, pans):
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3), got {poses.shape}")
    pans = np.broadcast_to(np.asarray(pans, dtype=float), poses.shape[:1])
    return poses, pans


def _detections(names, pixels, areas, cov=None):
    """name -> Detection for the finite rows of ``pixels (L, 4)``; ``cov (4, 4)`` (the same
    for each), ``(L, 4, 4)`` (one per landmark) or None."""
    from localization.vision import Detection  # lazy: OpenCV

    out = {}
    for i in np.flatnonzero(np.all(np.isfinite(pixels), axis=-1)):
        ul, vl, ur, vr = (float(c) for c in pixels[i])
        a = int(round(areas[i]))
        c = None if cov is None else (cov[i] if cov.ndim == 3 else cov)  # (L, 4, 4): its own
        out[names[i]] = Detection(ul, vl, ur, vr, a, a, cov=None if c is None else c.copy())
    return out


# ----------------------------------------------------------------------------- stereo
class SyntheticStereoSensor:
    """Exact projection + visibility rule + pixel-noise corruptor (see the module docstring
    for what it ignores).

    Args:
        rig: the stereo rig.
        landmarks: the scene's landmark specs (``name``, ``position``: the feature point,
            ``radius``).
        noise: the corruptor, a callable ``noise(uv, rng) -> uv``; a number is taken as the
            ``sigma_u2`` of :class:`GaussianPixelNoise`. A corruptor with ``draw(true, seen,
            rng, rows) -> (measured, cov)`` (:class:`sim.synthetic_noise.CameraPixelNoise`,
            ``synthetic_noise="camera"``) also drops detections, reports each one's ``cov``
            and carries a state per robot row between steps (:meth:`reset`).
        border_margin_px: the visibility rule's margin (:func:`localization.visibility.visible`).
    """

    renders = False
    #: Its pixel errors are drawn independently for every landmark: no frame term.
    frame_corr = 0.0

    def __init__(self, rig: StereoRig, landmarks: Sequence[LandmarkSpec],
                 noise=GaussianPixelNoise(), border_margin_px: float = BORDER_MARGIN_PX):
        if isinstance(noise, (int, float)):
            noise = GaussianPixelNoise(noise)
        if not (callable(noise) or hasattr(noise, "draw")):
            raise ValueError(f"noise must be a corruptor noise(uv, rng) -> uv or a variance, "
                             f"got {noise!r}")
        if not (math.isfinite(border_margin_px) and border_margin_px >= 0):
            raise ValueError(f"border_margin_px must be >= 0 pixels, got {border_margin_px!r}")
        self.rig = rig
        self.noise = noise
        self.names = tuple(lm.name for lm in landmarks)
        self.positions = np.array([lm.position for lm in landmarks], dtype=float)  # (L, 3)
        self.radii = np.array([lm.radius for lm in landmarks], dtype=float)
        self.border_margin_px = float(border_margin_px)

    def exact(self, poses, pans) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``uv (..., L, 4)`` and the visibility mask ``(..., L)`` at ``poses (..., 3)``
        with head pans ``pans (...)``."""
        poses = np.asarray(poses, dtype=float)
        pans = np.asarray(pans, dtype=float)
        uv = self.rig.project_world(poses[..., None, :], self.positions, pans[..., None])
        return uv, visible(self.rig, uv, self.border_margin_px)

    @classmethod
    def from_config(cls, scene_config: SceneConfig, synthetic_noise: str = "camera",
                    sigma_u2: float = SIGMA_U2_PAPER, border_margin_px: float = BORDER_MARGIN_PX):
        """The sensor of a scene config with the corruptor of ``synthetic_noise``
        (``"camera"`` or ``"paper"``, :func:`sim.synthetic_noise.make_corruptor`)."""
        from .synthetic_noise import make_corruptor
        rig = scene_config.make_rig()
        noise = make_corruptor(synthetic_noise, scene_config, rig, sigma_u2)
        return cls(rig, scene_config.landmarks, noise, border_margin_px)

    def reset(self, rows=None, n_rows: int | None = None) -> None:
        """Start the corruptor's state afresh (all rows, or ``rows`` of ``n_rows`` robots);
        nothing for a corruptor without state."""
        reset = getattr(self.noise, "reset", None)
        if reset is not None:
            reset(rows, n_rows)

    def observe(self, poses, pans, rng: np.random.Generator, motions=None, *,
                return_cov: bool = False, rows=None):
        """Batched observation: ``(true (n, L, 4), measured (n, L, 4))``, measured NaN where
        unseen. Draws the noise of every landmark, seen or not, so the random stream does not
        depend on what is in view. ``motions`` is ignored (no exposure). ``return_cov``: also
        the ``(n, L, 4, 4)`` pixel covariance the corruptor stands for (``sigma_u2 I`` for
        :class:`GaussianPixelNoise`, NaN for another corruptor or where unseen; a corruptor
        with ``draw``: the covariance each detection reports). ``rows``: for a corruptor
        with a state, which robots the ``n`` poses are (None: ``0..n-1``)."""
        poses, pans = _poses_pans(poses, pans)
        true, seen = self.exact(poses, pans)
        if hasattr(self.noise, "draw"):
            measured, cov = self.noise.draw(true, seen, rng, rows)
            return (true, measured, cov) if return_cov else (true, measured)
        noisy = self.noise(true, rng)
        measured = np.where(seen[..., None], noisy, np.nan)
        if not return_cov:
            return true, measured
        s2 = getattr(self.noise, "sigma_u2", np.nan)
        cov = np.where(seen[..., None, None], s2 * np.eye(4), np.nan)
        return true, measured, cov

    def measure(self, pose, pan, rng: np.random.Generator, motion=None, *, robots=None,
                ball=None) -> SensorReading:
        """Noisy detections of the visible landmarks at one ``pose (3,)`` and ``pan``
        (``robots``/``ball`` are accepted and ignored: nothing occludes here); each carries as
        ``cov`` the covariance of the noise it was given (``sigma_u2 I`` for
        :class:`GaussianPixelNoise`; None for a corruptor without a ``sigma_u2``)."""
        check_motion(motion)
        _, measured, covs = self.observe(np.asarray(pose, dtype=float)[None], pan, rng,
                                         return_cov=True)
        measured = measured[0]
        # Apparent sphere area pi (f r / depth)^2 in whole pixels, like the vision's blobs.
        with np.errstate(invalid="ignore", divide="ignore"):
            depth = self.rig.f * self.rig.baseline / (measured[:, 0] - measured[:, 2])
        area = np.where(np.isfinite(depth) & (depth > 0),
                        math.pi * (self.rig.f * self.radii / depth) ** 2, 0.0)
        s2 = getattr(self.noise, "sigma_u2", None)
        cov = None if s2 is None else float(s2) * np.eye(4)
        if hasattr(self.noise, "draw"):
            cov = covs[0]
            area = area * getattr(getattr(self.noise, "model", None), "area_scale", 1.0)
        return SensorReading(_detections(self.names, measured, area, cov))


class LazyScene:
    """A :class:`sim.scene.SoccerScene` made on first use, so that its owner pickles and
    can be sent to a vector-env worker before any GL context exists. Pickles as its
    config only; :meth:`close` frees the scene (a later :meth:`get` makes a new one)."""

    def __init__(self, config: SceneConfig):
        self.config = config
        self._scene = None
        self._lighting = None  # set_lighting before the scene exists: applied when made

    def get(self):
        if self._scene is None:
            from .scene import SoccerScene  # lazy: imports mujoco's renderer
            self._scene = SoccerScene(self.config)
            if self._lighting is not None:
                self._scene.set_lighting(self._lighting)
        return self._scene

    def set_lighting(self, lighting) -> None:
        """:meth:`sim.scene.SoccerScene.set_lighting`, now or when the scene is made."""
        self._lighting = lighting
        if self._scene is not None:
            self._scene.set_lighting(lighting)

    @property
    def created(self) -> bool:
        return self._scene is not None

    def close(self) -> None:
        if self._scene is not None:
            scene, self._scene = self._scene, None
            scene.close()

    def __getstate__(self):
        return {"config": self.config, "_scene": None, "_lighting": self._lighting}


class RenderedStereoSensor:
    """Render with MuJoCo through the scene's camera model, detect with
    :func:`localization.vision.detect_landmarks` (``rig=``: undistorted, sphere-centre
    corrected pixels).

    Args:
        scene: a :class:`LazyScene` (or a ``SoccerScene``, used as it is).
        detect: the detector: None (default) or ``"builtin"``, the scene's own
            (:attr:`sim.scene.SoccerScene.detector`); a user's callable ``detect(left,
            right) -> {name: record}`` or its ``"package.module:function"``, run through
            :class:`sim.detectors.CheckedDetector` (names and records checked, a missing
            ``cov`` predicted by the scene's noise model). ValueError here for a string
            that names nothing or a non-callable.
        rig: the rig the detector undistorts and gates with (e.g. a calibrated one); None:
            the scene's own (the true camera's). The scene renders with its own either way.
    """

    renders = True

    def __init__(self, scene, detect=None, *, rig=None):
        from .detectors import load_detector

        load_detector(detect)  # a bad spec fails here, not at the first render
        self.scene = scene if isinstance(scene, LazyScene) else _Given(scene)
        self.detect = detect
        self.rig = rig
        self._detect = None  # made with the scene: it needs the scene's camera and landmarks

    def __getstate__(self):
        return {"scene": self.scene, "detect": self.detect, "rig": self.rig, "_detect": None}

    def _detector(self, scene):
        if self._detect is None:
            from .detectors import CheckedDetector, load_detector
            if load_detector(self.detect) is not None:
                self._detect = CheckedDetector(self.detect, scene, rig=self.rig)
            elif self.rig is None:
                self._detect = scene.detector
            else:
                from .vision_presets import scene_detector  # lazy: OpenCV
                self._detect = scene_detector(scene, rig=self.rig)
        return self._detect

    @property
    def frame_corr(self) -> float:
        """The correlation of two landmarks' disparity errors in one frame that the
        detector's noise model reports (its frame term; 0 without a model, and for a user's
        detector). Before the detector exists: the model shipped for the scene's camera and
        world, which the detector will use (no scene, and no GL context, is made for it)."""
        from .detectors import load_detector

        if load_detector(self.detect) is not None:
            return 0.0
        if self._detect is not None:
            model = getattr(self._detect, "noise_model", None)
        else:
            from .vision_presets import shipped_pixel_noise_model
            config = getattr(self.scene, "config", None) or self.scene.get().config
            model = shipped_pixel_noise_model(config.camera, getattr(config, "world", "plain"))
        return 0.0 if model is None else model.frame_corr

    def measure(self, pose, pan, rng: np.random.Generator | None = None,
                motion=None, *, robots=None, ball=None) -> SensorReading:
        """Render at ``pose (3,)``/``pan`` (mid-exposure, moving by ``motion``; the robocup
        world's actors at ``robots``/``ball``, None: home) with the camera noise drawn from
        ``rng``, and detect with the sensor's detector (the scene's own by default:
        :attr:`sim.scene.SoccerScene.detector`, physical gates, per-detection ``cov``)."""
        scene = self.scene.get()
        detect = self._detector(scene)
        left, right = scene.render_stereo(pose, pan, rng=rng, motion=check_motion(motion),
                                          robots=robots, ball=ball)
        return SensorReading(detect(left, right), left, right)

    def observe(self, poses, pans, rng: np.random.Generator | None = None, motions=None, *,
                return_cov: bool = False, robots=None, ball=None):
        """Batched observation (a render per step): ``(true (n, L, 4), measured (n, L, 4))``,
        measured NaN where not detected; ``motions (n, 4)`` or None. ``return_cov``: also
        each detection's ``Detection.cov`` ``(n, L, 4, 4)`` (NaN where none). ``robots (n, k,
        3)``, ``ball (n, 2)``: the world's actors at each step (None: at home)."""
        poses, pans = _poses_pans(poses, pans)
        scene = self.scene.get()
        names = scene.landmark_names
        n = len(poses)
        true = np.empty((n, len(names), 4))
        measured = np.full((n, len(names), 4), np.nan)
        cov = np.full((n, len(names), 4, 4), np.nan)
        for k in range(n):
            dets = self.measure(poses[k], float(pans[k]), rng,
                                None if motions is None else motions[k],
                                robots=None if robots is None else robots[k],
                                ball=None if ball is None else ball[k]).detections
            tp = scene.true_pixels(poses[k], float(pans[k]))
            for i, name in enumerate(names):
                true[k, i] = tp[name]
                d = dets.get(name)
                if d is not None:
                    measured[k, i] = (d.ul, d.vl, d.ur, d.vr)
                    if getattr(d, "cov", None) is not None:
                        cov[k, i] = d.cov
        return (true, measured, cov) if return_cov else (true, measured)


class _Given:
    """A scene handed in by the caller: used as it is, closed by its owner."""

    def __init__(self, scene):
        self._scene = scene

    def get(self):
        return self._scene

    def close(self) -> None:
        pass
