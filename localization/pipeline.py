"""The per-step localization loop a real robot runs: detections + heading + odometry -> pose.

Imports neither MuJoCo nor ``sim``: the simulated environment, the paper's experiment and
the video all localize through this one class, exactly as a robot would.

Every step gives the **global fix** (:func:`localization.globalfix.global_fix`: every
detected landmark alone with the measured heading, every pair of detected landmarks; the
valid candidate with the smallest position-covariance trace wins, pairs win ties; none ->
method ``"none"`` with NaN mean/cov).

With a tracker (:class:`localization.ekf.EKFTracker`), each step also runs the EKF: it is
initialised from the first valid global fix (``single_landmark_pose`` /
``two_landmark_pose`` and their covariance), then predicts with the odometry and fuses
every detected landmark's stereo pixels and the measured heading; a global fix that
disagrees with a track whose updates keep failing re-initialises it (the tracker's
kidnapped-robot rule). :meth:`LocalizationPipeline.reset` clears the track.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from .ekf import EKFTracker, StepReport
from .globalfix import (METHODS, PIXEL_NOISE, PROPAGATIONS, Fix, check_frame_corr,
                        fix_candidates, global_fix)
from .rig import StereoRig

__all__ = ["Fix", "METHODS", "PIXEL_NOISE", "LocalizationPipeline"]


class LocalizationPipeline:
    """Turn one step's detections into the global fix and, optionally, the EKF track.

    Args:
        rig: the stereo rig the detections come from.
        landmarks: name -> world position (``(2,)`` or ``(3,)``; only x, y are used).
        sigma_u2: pixel variance the estimators assume (px^2) with
            ``pixel_noise="constant"``, and for a detection without its own ``cov``.
        sigma_theta2: heading-sensor variance (rad^2) for the single-landmark method.
        sigma_pan2: pan-encoder variance (rad^2).
        tracker: an :class:`EKFTracker` to run each step (None: global fixes only). Its
            global fixes come from this pipeline (``fix=`` of :meth:`EKFTracker.step`).
        propagation: how the global fixes' covariances are computed
            (:func:`localization.globalfix.fix_candidates`): ``"gauss_hermite"`` (default; the
            one whose full-pose NEES is consistent, also for the near-singular two-landmark
            3x3), ``"first_order"`` (the paper's ``J Sigma_i J^T``) or ``"unscented"``.
        pixel_noise: ``"detection"`` (default): the global fixes use each detection's own
            pixel covariance (``Detection.cov``, e.g. the vision's fitted noise model; a
            detection without one gets ``sigma_u2``); ``"constant"``: the paper's one
            ``sigma_u2`` (:func:`localization.globalfix.fix_candidates`). The tracker gets
            the detections as they are and decides for itself.
        frame_corr: the correlation of two detections' disparity errors in one frame (the
            vision's noise model's frame term, ``PixelNoiseModel.frame_corr``), for the pair
            fixes from the detections' own covariances; 0 (default): independent.
    """

    def __init__(self, rig: StereoRig, landmarks: Mapping[str, np.ndarray], *, sigma_u2: float,
                 sigma_theta2: float, sigma_pan2: float = 0.0,
                 tracker: EKFTracker | None = None, propagation: str = "gauss_hermite",
                 pixel_noise: str = "detection", frame_corr: float = 0.0):
        for name, v in (("sigma_u2", sigma_u2), ("sigma_theta2", sigma_theta2),
                        ("sigma_pan2", sigma_pan2)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite variance >= 0, got {v!r}")
        if tracker is not None and not isinstance(tracker, EKFTracker):
            raise ValueError(f"tracker must be an EKFTracker or None, got "
                             f"{type(tracker).__name__}")
        self.rig = rig
        self.names = tuple(landmarks)
        self.landmarks_xy = {n: np.asarray(p, dtype=float)[:2] for n, p in landmarks.items()}
        self.sigma_u2 = float(sigma_u2)
        self.sigma_theta2 = float(sigma_theta2)
        self.sigma_pan2 = float(sigma_pan2)
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        self.propagation = propagation
        if pixel_noise not in PIXEL_NOISE:
            raise ValueError(f"pixel_noise must be one of {PIXEL_NOISE}, got {pixel_noise!r}")
        self.pixel_noise = pixel_noise
        self.frame_corr = check_frame_corr(frame_corr)
        self.tracker = tracker
        self.last_report: StepReport | None = None

    def reset(self) -> None:
        """Start of an episode: forget the track (and its counters)."""
        if self.tracker is not None:
            self.tracker.reset()
        self.last_report = None

    def _noise(self):
        return dict(sigma_u2=self.sigma_u2, sigma_theta2=self.sigma_theta2,
                    sigma_pan2=self.sigma_pan2, propagation=self.propagation,
                    pixel_noise=self.pixel_noise, frame_corr=self.frame_corr)

    def candidates(self, detections: Mapping, heading: float, pan: float) -> list[Fix]:
        """All valid single-landmark and pair estimates (in no particular order)."""
        return fix_candidates(self.rig, detections, self.landmarks_xy, heading, pan,
                              **self._noise())

    def fix(self, detections: Mapping, heading: float, pan: float) -> Fix:
        """The chosen global fix: smallest position-covariance trace, pairs winning ties."""
        return global_fix(self.rig, detections, self.landmarks_xy, heading, pan, **self._noise())

    def step(self, detections: Mapping, heading: float, pan: float, odometry=None,
             dt: float = 0.0) -> Fix:
        """One control period; returns the global fix of ``detections``.

        With a tracker, also runs :meth:`EKFTracker.step` with ``odometry`` (the measured
        motion over the ``dt`` seconds that end where ``detections`` were taken: ``(2,)``
        ``[v, omega]`` or ``(3,)`` ``[v_x, v_y, omega]``; None at the start of an episode,
        when only initialisation can happen); its report is :attr:`last_report`.
        """
        fix = self.fix(detections, heading, pan)
        if self.tracker is not None:
            u = np.zeros(3) if odometry is None else odometry
            self.last_report = self.tracker.step(u, dt if odometry is not None else 0.0,
                                                 detections, pan=pan, heading=heading, fix=fix)
        return fix

    @property
    def track(self) -> Fix:
        """The EKF track as a :class:`Fix` (method ``"track"``; ``Fix.none()`` without a
        tracker or before initialisation)."""
        tr = self.tracker
        if tr is None or not tr.initialized:
            return Fix.none()
        return Fix(tr.x.copy(), tr.P.copy(), "track", ())
