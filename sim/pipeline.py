"""The per-step localization pipeline: detections + measured heading -> one pose estimate.

Candidates (all computed in two vectorised estimator calls):

* every detected landmark alone, with the measured heading:
  :func:`localization.single_landmark_pose` (paper eqs. 2-4), method ``"single"``;
* every pair of detected landmarks: :func:`localization.two_landmark_pose`
  (eqs. 5-7), method ``"two"``.

**Choice.** Of the *valid* candidates, the one with the smallest trace of its position
covariance (the top-left 2x2 block: the estimate's own predicted mean squared position
error) wins; on a tie a pair beats a single landmark. Choosing by the predicted, not the
actual, error needs no ground truth and barely biases the chosen estimate's NEES, since
the covariance depends on the measurements only smoothly. With no valid candidate the
method is ``"none"`` and mean/cov are NaN.

Extension point: :meth:`LocalizationPipeline.step` is what the environment calls each
control period, with the odometry command; today it returns the global fix. EKF tracking
(``localization.ekf.EKFTracker``) slots in there: initialise from the fix, predict with the
command, update with the detections, and report the track (method ``"track"``), with
:meth:`LocalizationPipeline.reset` clearing the track at episode start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from localization import StereoRig, single_landmark_pose, two_landmark_pose

METHODS = ("single", "two", "none")


@dataclass(frozen=True)
class Fix:
    """The pipeline's output for one step.

    Attributes:
        mean: ``(3,)`` estimated ``[x, y, theta]``, NaN when ``method == "none"``.
        cov: ``(3, 3)`` its first-order covariance, NaN when ``method == "none"``.
        method: ``"single"``, ``"two"`` or ``"none"``.
        landmarks: names of the landmarks the estimate used (empty for ``"none"``).
    """

    mean: np.ndarray
    cov: np.ndarray
    method: str
    landmarks: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        return self.method != "none"

    @property
    def position_sigma(self) -> float:
        """``sqrt(trace Sigma_p)`` (m): the RMS position error the estimate predicts."""
        return math.sqrt(self.cov[0, 0] + self.cov[1, 1]) if self.valid else math.nan

    @staticmethod
    def none() -> "Fix":
        return Fix(np.full(3, np.nan), np.full((3, 3), np.nan), "none", ())


class LocalizationPipeline:
    """Turn one step's detections into the chosen pose estimate (see the module docstring).

    Args:
        rig: the stereo rig the detections come from.
        landmarks: name -> world position (``(2,)`` or ``(3,)``; only x, y are used).
        sigma_u2: pixel variance the estimators assume (px^2).
        sigma_theta2: heading-sensor variance (rad^2) for the single-landmark method.
        sigma_pan2: pan-encoder variance (rad^2).
    """

    def __init__(self, rig: StereoRig, landmarks: Mapping[str, np.ndarray], *, sigma_u2: float,
                 sigma_theta2: float, sigma_pan2: float = 0.0):
        for name, v in (("sigma_u2", sigma_u2), ("sigma_theta2", sigma_theta2),
                        ("sigma_pan2", sigma_pan2)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite variance >= 0, got {v!r}")
        self.rig = rig
        self.names = tuple(landmarks)
        self.xy = np.array([np.asarray(p, dtype=float)[:2] for p in landmarks.values()])
        self._index = {n: i for i, n in enumerate(self.names)}
        self.sigma_u2 = float(sigma_u2)
        self.sigma_theta2 = float(sigma_theta2)
        self.sigma_pan2 = float(sigma_pan2)

    def reset(self) -> None:
        """Start of an episode. The snapshot pipeline keeps no state; a tracker would."""

    def candidates(self, detections: Mapping, heading: float, pan: float) -> list[Fix]:
        """All valid single-landmark and pair estimates (in no particular order)."""
        idx = [self._index[n] for n in detections if n in self._index]
        if not idx:
            return []
        names = [self.names[i] for i in idx]
        dets = [detections[n] for n in names]
        ul = np.array([d.ul for d in dets])
        ur = np.array([d.ur for d in dets])
        xy = self.xy[idx]
        out = []
        single = single_landmark_pose(self.rig, ul, ur, heading, xy, sigma_u2=self.sigma_u2,
                                      sigma_theta2=self.sigma_theta2, pan=pan,
                                      sigma_pan2=self.sigma_pan2)
        for k in np.flatnonzero(single.valid):
            out.append(Fix(single.mean[k], single.cov[k], "single", (names[k],)))
        if len(idx) >= 2:
            i, j = np.triu_indices(len(idx), k=1)
            two = two_landmark_pose(self.rig, ul[i], ur[i], ul[j], ur[j], xy[i], xy[j],
                                    sigma_u2=self.sigma_u2, pan=pan, sigma_pan2=self.sigma_pan2)
            for k in np.flatnonzero(two.valid):
                out.append(Fix(two.mean[k], two.cov[k], "two", (names[i[k]], names[j[k]])))
        return out

    def fix(self, detections: Mapping, heading: float, pan: float) -> Fix:
        """The chosen global fix: smallest position-covariance trace, pairs winning ties."""
        best, best_key = None, None
        for c in self.candidates(detections, heading, pan):
            key = (c.cov[0, 0] + c.cov[1, 1], c.method != "two")
            if not np.isfinite(key[0]):
                continue
            if best_key is None or key < best_key:
                best, best_key = c, key
        return Fix.none() if best is None else best

    def step(self, detections: Mapping, heading: float, pan: float, command=None,
             dt: float | None = None) -> Fix:
        """One control period. ``command = [v, omega, pan_rate]`` held for ``dt`` seconds
        (unused without tracking) ends at the pose where ``detections`` were taken."""
        return self.fix(detections, heading, pan)
