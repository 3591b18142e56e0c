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

__all__ = ["DETECTION_FIELDS", "BUILTIN", "load_detector", "detector_name", "CheckedDetector"]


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


def _field(record, key):
    if isinstance(record, Mapping):
        return record[key]
    return getattr(record, key)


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

    Raises (at call time):
        TypeError: the detector returned something that is not a mapping, or a record
            without numbers ``ul, vl, ur, vr``.
        ValueError: a landmark name the scene does not have (the message lists the scene's
            names), non-finite pixels, or a ``cov`` that is not a finite ``(4, 4)``
            symmetric matrix.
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
        found = self.detect(left, right)
        if not isinstance(found, Mapping):
            raise TypeError(f"detector {self.__name__} must return a mapping landmark name "
                            f"-> detection, got {type(found).__name__}")
        unknown = sorted(set(found) - set(self.names))
        if unknown:
            raise ValueError(f"detector {self.__name__} returned unknown landmark names "
                             f"{unknown}; the scene's landmarks are {list(self.names)}")
        return {name: self._detection(name, rec) for name, rec in found.items()}

    def _detection(self, name, record):
        from localization.vision import Detection  # lazy: OpenCV

        try:
            ul, vl, ur, vr = (float(_field(record, k)) for k in DETECTION_FIELDS)
        except (KeyError, AttributeError, TypeError, ValueError):
            raise TypeError(f"detector {self.__name__}: the detection of {name!r} must have "
                            f"numbers {', '.join(DETECTION_FIELDS)} (attributes or keys; "
                            f"optional cov (4, 4)), got {type(record).__name__}") from None
        if not all(math.isfinite(c) for c in (ul, vl, ur, vr)):
            raise ValueError(f"detector {self.__name__}: the detection of {name!r} has "
                             f"non-finite pixels {(ul, vl, ur, vr)}")
        try:
            cov = _field(record, "cov")
        except (KeyError, AttributeError):
            cov = None
        area = self._apparent_area(name, ul - ur)
        if cov is not None:
            cov = np.array(cov, dtype=float)
            if (cov.shape != (4, 4) or not np.all(np.isfinite(cov))
                    or not np.allclose(cov, cov.T)):
                raise ValueError(f"detector {self.__name__}: the cov of {name!r} must be a "
                                 f"finite symmetric (4, 4) matrix (px^2), got shape "
                                 f"{cov.shape}")
        det = Detection(ul, vl, ur, vr, area, area)
        if cov is None and self.noise_model is not None and area > 0:
            cov = self.noise_model.predict(det)
        return det._replace(cov=cov)

    def _apparent_area(self, name, disparity) -> int:
        """Whole pixels of the landmark's sphere at ``disparity`` (0 where d <= 0)."""
        if not disparity > 0:
            return 0
        depth = self.rig.f * self.rig.baseline / disparity
        return max(1, int(round(math.pi * (self.rig.f * self.radii[name] / depth) ** 2)))
