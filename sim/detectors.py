"""A landmark detector, the scene's own or a user's, as the sensors, the env, the experiment
and the scorecard take it.

A detector is any callable ``detect(left, right) -> {name: record}`` over a rendered stereo
pair (``(H, W, 3)`` uint8 RGB each). A record has the landmark's sub-pixel centre in both
images in *ideal pinhole* pixels (undistorted), as attributes or mapping keys ``ul, vl, ur,
vr``, and optionally ``cov``, the ``(4, 4)`` covariance (px^2) of ``(u_l, v_l, u_r, v_r)``.
The scene's detector (:attr:`sim.scene.SoccerScene.detector`) returns
:class:`localization.vision.Detection` records that carry ``cov``.

Where a user's record has no ``cov``, :class:`CheckedDetector` gives it the scene's
pixel-noise model's prediction (:meth:`localization.pixelnoise.PixelNoiseModel.predict`,
the model shipped for the scene's camera preset and world) for a blob of the landmark's
apparent size at the record's disparity, ``area = pi (f r / Z)^2`` with ``Z = f b / d``, and
the model's typical image noise and colour core; with no model shipped (a custom camera),
or a disparity <= 0, it stays None and the estimators use their constant ``sigma_u2``.

A detector is given as the callable itself or as the string ``"package.module:function"``
(which pickles into a vector-env worker and names itself in a report); ``None`` or
``"builtin"`` is the scene's own.
"""
from __future__ import annotations

import importlib
import math
from collections.abc import Mapping

import numpy as np

#: The fields every detection record has (attributes or keys); ``cov`` is optional.
DETECTION_FIELDS = ("ul", "vl", "ur", "vr")
#: The name that selects the scene's own detector.
BUILTIN = "builtin"

__all__ = ["DETECTION_FIELDS", "BUILTIN", "load_detector", "detector_name", "as_detections",
           "CheckedDetector"]


def load_detector(detect):
    """The callable a detector spec stands for: ``None`` or ``"builtin"`` -> None (the
    scene's own), a callable -> itself, ``"package.module:function"`` -> that function.

    Raises:
        ValueError: a string that is not ``module:function``, a module that cannot be
            imported, a function it does not have, or an object that is not callable.
    """
    if detect is None or detect == BUILTIN:
        return None
    if isinstance(detect, str):
        mod, sep, fn = detect.partition(":")
        if not sep or not mod or not fn:
            raise ValueError(f"detect must be a callable, 'package.module:function' or "
                             f"{BUILTIN!r}, got {detect!r}")
        try:
            module = importlib.import_module(mod)
        except ImportError as err:
            raise ValueError(f"detect={detect!r}: module {mod!r} not found ({err})") from None
        try:
            detect_fn = getattr(module, fn)
        except AttributeError:
            raise ValueError(f"detect={detect!r}: module {mod!r} has no attribute {fn!r}"
                             ) from None
        if not callable(detect_fn):
            raise ValueError(f"detect={detect!r} is not callable "
                             f"({type(detect_fn).__name__})")
        return detect_fn
    if not callable(detect):
        raise ValueError(f"detect must be a callable detect(left, right) -> {{name: "
                         f"detection}}, 'package.module:function' or {BUILTIN!r}, got "
                         f"{type(detect).__name__}")
    return detect


def detector_name(detect) -> str:
    """A short name of a detector spec for reports: ``"builtin"``, the string as given, or
    the callable's ``module:qualname``."""
    if detect is None or isinstance(detect, str):
        return BUILTIN if detect is None else detect
    mod = getattr(detect, "__module__", None)
    name = getattr(detect, "__qualname__", None) or type(detect).__name__
    return f"{mod}:{name}" if mod else name


def _field_of(det, name):
    if isinstance(det, Mapping):
        return det[name]
    return getattr(det, name)


def _expected_fields() -> str:
    return (f"{', '.join(DETECTION_FIELDS)} (numbers, pixels) and optionally cov ((4, 4) px^2), "
            "as attributes or keys")


def as_detections(out, landmark_names) -> dict:
    """``{name: (uv (4,), cov (4, 4) or None)}`` of one call's result ``out`` of a detector.

    Raises:
        TypeError: ``out`` is not a Mapping, or a record lacks numbers ``ul, vl, ur, vr``
            (the message names the expected fields).
        ValueError: a name is not one of ``landmark_names`` (the message lists them), a
            pixel is not finite, or ``cov`` is not a finite ``(4, 4)`` array.
    """
    if not isinstance(out, Mapping):
        raise TypeError(f"a detector must return a Mapping name -> detection record with "
                        f"{_expected_fields()}; got {type(out).__name__}")
    names = list(landmark_names)
    parsed = {}
    for name, det in out.items():
        if name not in names:
            raise ValueError(f"the detector returned the landmark name {name!r}, which the "
                             f"scene does not have; its landmarks are {names}")
        try:
            uv = np.array([float(_field_of(det, k)) for k in DETECTION_FIELDS])
        except (TypeError, ValueError, KeyError, AttributeError):
            raise TypeError(f"detection {name!r} must be a Detection-like record with "
                            f"{_expected_fields()}; got {det!r}") from None
        if not np.all(np.isfinite(uv)):
            raise ValueError(f"detection {name!r} has non-finite pixels {uv}")
        try:
            cov = _field_of(det, "cov")
        except (KeyError, AttributeError):
            cov = None
        if cov is not None:
            cov = np.asarray(cov, dtype=float)
            if cov.shape != (4, 4) or not np.all(np.isfinite(cov)):
                raise ValueError(f"detection {name!r}: cov must be a finite (4, 4) array (px^2) "
                                 f"of (u_l, v_l, u_r, v_r), got shape {cov.shape}")
        parsed[str(name)] = (uv, cov)
    return parsed


class CheckedDetector:
    """A user's detector bound to a scene: each call runs it, refuses what the estimators
    could not use and returns ``{name: localization.vision.Detection}`` with a ``cov`` for
    every detection (the module docstring says where a missing one comes from).

    Args:
        detect: the user's callable (see :func:`load_detector`).
        scene: the :class:`sim.scene.SoccerScene` it detects in (landmark names, rig,
            landmark radii and the pixel-noise model shipped for its camera and world).
        rig: the rig the robot believes (e.g. a calibrated one) for the apparent size of a
            record without ``cov``; None: the scene's.

    Raises (at call time): what :func:`as_detections` raises, and ValueError for a ``cov``
    that is not symmetric.
    """

    #: The pixel errors of two landmarks in one frame are unknown for a user's detector.
    frame_corr = 0.0

    def __init__(self, detect, scene, rig=None):
        fn = load_detector(detect)
        if fn is None:
            raise ValueError("CheckedDetector wraps a user's detector; the scene's own is "
                             "scene.detector")
        from .vision_presets import shipped_pixel_noise_model

        self.detect = fn
        self.__name__ = detector_name(detect)
        self.names = tuple(scene.landmarks)
        self.rig = scene.rig if rig is None else rig
        self.radii = {lm.name: float(lm.radius) for lm in scene.config.landmarks}
        self.noise_model = shipped_pixel_noise_model(scene.config.camera,
                                                     getattr(scene.config, "world", "plain"))

    def __call__(self, left, right, **_):
        from localization.vision import Detection  # lazy: OpenCV

        out = {}
        for name, (uv, cov) in as_detections(self.detect(left, right), self.names).items():
            if cov is not None and not np.allclose(cov, cov.T):
                raise ValueError(f"detection {name!r}: cov must be symmetric, got {cov}")
            area = self._apparent_area(name, uv[0] - uv[2])
            det = Detection(*(float(c) for c in uv), area, area)
            if cov is None and self.noise_model is not None and area > 0:
                cov = self.noise_model.predict(det)
            out[name] = det._replace(cov=cov)
        return out

    def _apparent_area(self, name, disparity) -> int:
        """Whole pixels of the landmark's sphere at ``disparity`` (0 where d <= 0)."""
        if not disparity > 0:
            return 0
        depth = self.rig.f * self.rig.baseline / disparity
        return max(1, int(round(math.pi * (self.rig.f * self.radii[name] / depth) ** 2)))
