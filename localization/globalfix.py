"""The global fix of one observation: every single- and two-landmark estimate, and the choice.

Candidates (two vectorised estimator calls):

* every detected landmark alone, with the measured heading:
  :func:`localization.single_landmark_pose` (paper eqs. 2-4), method ``"single"``;
* every pair of detected landmarks: :func:`localization.two_landmark_pose` (eqs. 5-7),
  method ``"two"``.

**Choice** (:func:`best_fix`). Of the *valid* candidates, the one with the smallest trace of
its position covariance (the top-left 2x2 block: the estimate's own predicted mean squared
position error) wins; on a tie a pair beats a single landmark. Choosing by the predicted,
not the actual, error needs no ground truth and barely biases the chosen estimate's NEES,
since the covariance depends on the measurements only smoothly. With no valid candidate the
method is ``"none"`` and mean/cov are NaN.

This is the one implementation of that choice: ``localization.pipeline`` (the per-step
estimate) and :class:`localization.ekf.EKFTracker` (initialisation and re-initialisation)
both call :func:`global_fix`.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .estimate import PoseEstimate
from .geometry import pose_residual
from .propagation import gauss_hermite, unscented
from .rig import StereoRig
from .single import single_landmark_pose
from .two import two_landmark_pose

METHODS = ("single", "two", "none")


@dataclass(frozen=True)
class Fix:
    """One global pose estimate.

    Attributes:
        mean: ``(3,)`` estimated ``[x, y, theta]``, NaN when ``method == "none"``.
        cov: ``(3, 3)`` its covariance (from the propagation asked for), NaN when
            ``method == "none"``.
        method: ``"single"``, ``"two"`` or ``"none"`` (``localization.pipeline`` also labels an EKF
            track ``"track"``).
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


def detection_pixels(det) -> tuple[float, float]:
    """``(u_l, u_r)`` from a Detection-like object (``.ul``, ``.ur``) or a ``(u_l, u_r)`` pair."""
    if hasattr(det, "ul") and hasattr(det, "ur"):
        return float(det.ul), float(det.ur)
    ul, ur = det
    return float(ul), float(ur)


#: How a global fix's covariance is computed (:func:`fix_candidates`).
PROPAGATIONS = ("first_order", "unscented", "gauss_hermite")
#: Gauss-Hermite nodes per noisy input of ``"gauss_hermite"``: 125 points for one landmark
#: and the heading, 625 for a pair. 3 nodes are enough for the single-landmark pose at the
#: Fig. 3 heading noise, but in a seeded env rollout the two-landmark candidates' 3-D gate
#: coverage was ~0.90 with 3 nodes, ~0.94 with 5 and ~0.95 with 3000 Monte Carlo samples.
FIX_NODES = 5


def _estimate(estimator, propagation, *args, **kwargs) -> PoseEstimate:
    """``estimator(*args, **kwargs)`` with its covariance from ``propagation``.

    ``"first_order"``: the estimator's own ``J Sigma_i J^T`` (the paper's). Otherwise the
    estimator's own mean, and the second moment of the pose about it under the rule's
    points: their covariance plus the outer product of their mean's offset (the estimate's
    bias). ``"gauss_hermite"`` (:func:`localization.propagation.gauss_hermite`,
    :data:`FIX_NODES` nodes per input, cross points included) keeps the mixed second-order terms the first-order
    covariance drops: the range x heading product of the single-landmark pose, which lands
    in the direction where its 3x3 is nearly singular (at 1 m the full-pose NEES mean is
    ~19 first-order, ~16 unscented, ~2.7 Gauss-Hermite and Monte Carlo), and the same for
    the near-singular 3x3 of the two-landmark pose. ``"unscented"`` perturbs one input at a
    time and misses those terms; where a sigma point is invalid (an input near the rig's
    minimum disparity) its first-order covariance is kept.
    """
    first = estimator(*args, **kwargs)
    if propagation == "first_order":
        return first
    if propagation == "unscented":
        est = unscented(estimator, *args, **kwargs)
    else:
        est = gauss_hermite(estimator, *args, n_nodes=FIX_NODES, **kwargs)
    d = pose_residual(est.mean, first.mean)
    second = est.cov + d[..., :, None] * d[..., None, :]
    second = 0.5 * (second + np.swapaxes(second, -1, -2))  # exactly symmetric
    cov = np.where((est.valid & first.valid)[..., None, None], second, first.cov)
    return PoseEstimate(first.mean, cov, first.valid)


def fix_candidates(rig: StereoRig, detections: Mapping, landmarks_xy: Mapping, heading, pan,
                   *, sigma_u2: float, sigma_theta2: float, sigma_pan2: float = 0.0,
                   propagation: str = "first_order") -> list[Fix]:
    """All valid single-landmark and pair estimates of one observation (in no set order).

    Args:
        rig: the stereo rig.
        detections: landmark name -> Detection (``.ul``, ``.ur``) or ``(u_l, u_r)`` pair.
        landmarks_xy: landmark name -> world position (only x, y are used).
        heading: measured absolute heading (rad), or None (then no single-landmark fixes).
        pan: head pan (rad); sigma_u2 (px^2), sigma_theta2 (rad^2), sigma_pan2 (rad^2): the
            noise the estimators assume.
        propagation: how each candidate's covariance is computed: ``"first_order"`` (the
            paper's ``J Sigma_i J^T``), ``"unscented"`` or ``"gauss_hermite"`` (see
            :func:`_estimate`).

    Raises ValueError for a detection of a landmark not in ``landmarks_xy`` or an unknown
    propagation.
    """
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    names = list(detections)
    unknown = [n for n in names if n not in landmarks_xy]
    if unknown:
        raise ValueError(f"detections: unknown landmark(s) {unknown}; known: "
                         f"{sorted(landmarks_xy)}")
    if not names:
        return []
    px = np.array([detection_pixels(detections[n]) for n in names])  # (k, 2)
    xy = np.array([np.asarray(landmarks_xy[n], dtype=float)[:2] for n in names])
    out = []
    if heading is not None:
        single = _estimate(single_landmark_pose, propagation, rig, px[:, 0], px[:, 1], heading,
                           xy, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2, pan=pan,
                           sigma_pan2=sigma_pan2)
        out += [Fix(single.mean[k], single.cov[k], "single", (names[k],))
                for k in np.flatnonzero(single.valid)]
    if len(names) >= 2:
        i, j = np.triu_indices(len(names), k=1)
        two = _estimate(two_landmark_pose, propagation, rig, px[i, 0], px[i, 1], px[j, 0],
                        px[j, 1], xy[i], xy[j], sigma_u2=sigma_u2, pan=pan,
                        sigma_pan2=sigma_pan2)
        out += [Fix(two.mean[k], two.cov[k], "two", (names[i[k]], names[j[k]]))
                for k in np.flatnonzero(two.valid)]
    return out


def best_fix(candidates) -> Fix:
    """The candidate with the smallest finite position-covariance trace, pairs winning
    ties; :meth:`Fix.none` when there is none."""
    best, best_key = None, None
    for c in candidates:
        key = (c.cov[0, 0] + c.cov[1, 1], c.method != "two")
        if not (c.valid and np.isfinite(key[0])):
            continue
        if best_key is None or key < best_key:
            best, best_key = c, key
    return Fix.none() if best is None else best


def global_fix(rig: StereoRig, detections: Mapping, landmarks_xy: Mapping, heading, pan, *,
               sigma_u2: float, sigma_theta2: float, sigma_pan2: float = 0.0,
               propagation: str = "first_order") -> Fix:
    """:func:`best_fix` of :func:`fix_candidates` (same arguments)."""
    return best_fix(fix_candidates(rig, detections, landmarks_xy, heading, pan,
                                   sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                                   sigma_pan2=sigma_pan2, propagation=propagation))
