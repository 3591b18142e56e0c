"""Stereo landmark sensors: where the environment's detections come from.

Two interchangeable sensors with one method, ``measure(pose, pan, rng) -> SensorReading``:

* :class:`RenderedStereoSensor`: MuJoCo renders the stereo pair
  (:meth:`sim.scene.SoccerScene.render_stereo`) and
  :func:`localization.vision.detect_landmarks` segments it. Deterministic given the pose.
* :class:`SyntheticStereoSensor`: the paper's own simulation. Exact projection
  (:meth:`localization.StereoRig.project_world`) plus independent Gaussian noise of
  variance ``pixel_var`` on each of ``u_l, v_l, u_r, v_r``; no rendering. A landmark is
  visible when its exact projection lies inside both images at least ``margin_px`` from
  the border and its exact disparity exceeds ``rig.min_disparity``. It **ignores
  occlusion** (a landmark behind another landmark's pole, or behind the robot's own
  body, is still "seen") and the landmark's apparent size (a partly visible sphere
  at the border is either in or out, by its centre).

Both report ``Detection`` records of :mod:`localization.vision` keyed by landmark name.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from localization import StereoRig

from .config import LandmarkSpec, SceneConfig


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


class LazyScene:
    """A :class:`sim.scene.SoccerScene` made on first use, so that its owner pickles and
    can be sent to a vector-env worker before any GL context exists. Pickles as its
    config only; :meth:`close` frees the scene (a later :meth:`get` makes a new one)."""

    def __init__(self, config: SceneConfig):
        self.config = config
        self._scene = None

    def get(self):
        if self._scene is None:
            from .scene import SoccerScene  # lazy: imports mujoco's renderer
            self._scene = SoccerScene(self.config)
        return self._scene

    @property
    def created(self) -> bool:
        return self._scene is not None

    def close(self) -> None:
        if self._scene is not None:
            scene, self._scene = self._scene, None
            scene.close()

    def __getstate__(self):
        return {"config": self.config, "_scene": None}


class RenderedStereoSensor:
    """Render with MuJoCo, detect with :func:`localization.vision.detect_landmarks`."""

    renders = True

    def __init__(self, scene: LazyScene):
        self.scene = scene

    def measure(self, pose, pan, rng=None) -> SensorReading:
        """Render at ``pose (3,)``/``pan`` and segment; ``rng`` is unused (no added noise)."""
        from localization.vision import detect_landmarks
        scene = self.scene.get()
        left, right = scene.render_stereo(pose, pan)
        return SensorReading(detect_landmarks(left, right, scene.palette, rig=scene.rig), left, right)


class SyntheticStereoSensor:
    """Exact projection + Gaussian pixel noise (see the module docstring for what it ignores).

    Args:
        rig: the stereo rig.
        landmarks: the scene's landmark specs (their ``position`` is the feature point).
        pixel_var: variance (px^2) of the noise added to each pixel coordinate.
        margin_px: how far inside the image border (pixels) the exact projection must be.
    """

    renders = False

    def __init__(self, rig: StereoRig, landmarks: Sequence[LandmarkSpec], pixel_var: float,
                 margin_px: float = 2.0):
        if not (math.isfinite(pixel_var) and pixel_var >= 0):
            raise ValueError(f"pixel_var must be a finite variance >= 0, got {pixel_var!r}")
        if not (math.isfinite(margin_px) and margin_px >= 0):
            raise ValueError(f"margin_px must be >= 0 pixels, got {margin_px!r}")
        self.rig = rig
        self.names = tuple(lm.name for lm in landmarks)
        self.positions = np.array([lm.position for lm in landmarks], dtype=float)  # (n, 3)
        self.radii = np.array([lm.radius for lm in landmarks], dtype=float)
        self.sigma = math.sqrt(pixel_var)
        self.margin_px = float(margin_px)

    def visible(self, pose, pan) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``uv (n, 4)`` and the visibility mask ``(n,)`` at ``pose``/``pan``."""
        uv = self.rig.project_world(pose, self.positions, pan)
        with np.errstate(invalid="ignore"):
            ok = self.rig.in_image(uv, self.margin_px) & (uv[:, 0] - uv[:, 2] >
                                                          self.rig.min_disparity)
        return uv, ok

    def measure(self, pose, pan, rng: np.random.Generator) -> SensorReading:
        """Noisy detections of the visible landmarks.

        Always draws ``(n, 4)`` normals from ``rng`` (visible or not), so the random stream
        does not depend on what is in view.
        """
        from localization.vision import Detection
        uv, ok = self.visible(pose, pan)
        noisy = uv + self.sigma * rng.standard_normal(uv.shape)
        # Apparent sphere area pi (f r / depth)^2 in whole pixels, like the vision's blobs.
        depth = self.rig.f * self.rig.baseline / np.where(ok, uv[:, 0] - uv[:, 2], np.nan)
        area = math.pi * (self.rig.f * self.radii / depth) ** 2
        dets = {}
        for i in np.flatnonzero(ok):
            ul, vl, ur, vr = (float(c) for c in noisy[i])
            a = int(round(area[i]))
            dets[self.names[i]] = Detection(ul, vl, ur, vr, a, a)
        return SensorReading(dets)
