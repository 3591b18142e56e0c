"""Active pan selection for the pivoted stereo head.

Two policies over a track ``(x (3,), P (3, 3))``:

* :func:`best_pan`: information-driven; among candidate pan angles (within the pan limits)
  choose the one whose *predicted* posterior covariance, after a hypothetical EKF update
  with every landmark visible at that pan, has the smallest trace (or determinant) of its
  position block. Visibility is judged at the track's mean: the landmark projects inside
  both images and its disparity exceeds the rig's minimum (it is inside the rig's range).
* :func:`nearest_landmark_pan`: the simple tracker; point the head at the nearest landmark,
  clipped to the pan limits.
"""
from __future__ import annotations

import math

import numpy as np

from ._validate import finite_state as _finite_state
from .constants import BORDER_MARGIN_PX, SIGMA_U2_PAPER
from .ekf import covariance_update, stereo_h, stereo_h_batch
from .geometry import world_to_robot
from .rig import StereoRig
from .visibility import visible


def _pan_limits(pan_limits):
    """``(lo, hi)`` from a pair or from a scalar half-range ``L`` (meaning ``(-L, L)``)."""
    lim = np.asarray(pan_limits, dtype=float)
    if lim.shape == ():
        lim = np.array([-abs(float(lim)), abs(float(lim))])
    if lim.shape != (2,) or not np.all(np.isfinite(lim)) or lim[0] > lim[1]:
        raise ValueError(f"pan_limits must be a finite (lo, hi) with lo <= hi or a scalar "
                         f"half-range, got {pan_limits!r}")
    return float(lim[0]), float(lim[1])


def _landmark_array(landmarks_world):
    lms = np.asarray(landmarks_world, dtype=float)
    if lms.ndim != 2 or lms.shape[1] != 3 or lms.shape[0] == 0:
        raise ValueError(f"landmarks_world must have shape (n, 3), n >= 1; got {lms.shape}")
    if not np.all(np.isfinite(lms)):
        raise ValueError("landmarks_world must be finite")
    return lms


def visible_landmarks(rig: StereoRig, x, landmarks_world, pan=0.0,
                      border_margin_px=BORDER_MARGIN_PX):
    """``(n,)`` bool: landmarks ``(n, 3)`` seen from pose ``x (3,)`` at ``pan`` by the one
    visibility rule (:func:`localization.visibility.visible`)."""
    lms = _landmark_array(landmarks_world)
    return visible(rig, rig.project_world(np.asarray(x, dtype=float), lms, pan),
                   border_margin_px)


def _posterior_information(x, P, rig: StereoRig, lms, pans, sigma_u2, border_margin_px):
    """Predicted posterior information matrix ``(k, 3, 3)`` at each of ``pans (k,)``, batched
    over the pans: ``P^-1 + sum_j H_j^T H_j / sigma_u2`` over the landmarks visible at each
    pan, the inverse of the matrix sequential Joseph updates with the linearised ``H_j``
    give (they do not depend on the measured values; no validation).
    """
    pans = np.asarray(pans, dtype=float)
    z, H = stereo_h_batch(x, rig, lms, pans[:, None])                # (k, L, 2), (k, L, 2, 3)
    # v of both images from the disparity (d = f b / depth): no second projection.
    v = rig.ov - (lms[:, 2] - rig.cam_height) * (z[..., 0] - z[..., 1]) / rig.baseline
    seen = visible(rig, np.stack([z[..., 0], v, z[..., 1], v], axis=-1), border_margin_px)
    H = np.where(seen[..., None, None], H, 0.0).reshape(len(pans), -1, 3)  # NaN-free too
    return np.linalg.inv(P) + (np.swapaxes(H, 1, 2) @ H) / sigma_u2


def _position_block_of_inverse(A):
    """``(inv00, inv01, inv11)``, each ``(k,)``: the position block of ``A^-1`` for symmetric
    ``A (k, 3, 3)``, from the cofactors (cheaper than k 3x3 inverses, and all that is
    scored)."""
    a00, a01, a02 = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    a11, a12, a22 = A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    c00, c01, c11 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a00 * a22 - a02 * a02
    det = a00 * c00 + a01 * c01 + a02 * (a01 * a12 - a11 * a02)
    return c00 / det, c01 / det, c11 / det


def posterior_covariance(x, P, rig: StereoRig, landmarks_world, pan=0.0, *,
                         sigma_u2=SIGMA_U2_PAPER, border_margin_px=BORDER_MARGIN_PX):
    """Predicted EKF posterior ``P+ (3, 3)`` after fusing every landmark visible at ``pan``
    (at least ``border_margin_px`` inside the image border: a blob the border cuts is
    dropped by the vision, so the margin should cover a landmark's image radius).

    The covariance of an EKF update does not depend on the measured values, so this is
    exact for the linearised filter: sequential Joseph updates
    (:func:`~localization.ekf.covariance_update`) with ``H`` of
    :func:`~localization.ekf.stereo_h` at ``x`` and ``R = sigma_u2 I_2``.
    """
    lms = _landmark_array(landmarks_world)
    x, P_post = _finite_state(x, P)  # a NaN track would score every pan NaN
    R = sigma_u2 * np.eye(2)
    for lm in lms[visible_landmarks(rig, x, lms, pan, border_margin_px)]:
        _, H = stereo_h(x, rig, lm, pan)
        P_post, _, _ = covariance_update(P_post, H, R)
    return P_post


def pan_scores(x, P, rig: StereoRig, landmarks_world, candidates, *,
               sigma_u2=SIGMA_U2_PAPER, criterion="trace",
               border_margin_px=BORDER_MARGIN_PX):
    """``(k,)`` score of each candidate pan: ``trace`` or ``det`` of the position block
    ``P+[:2, :2]`` of :func:`posterior_covariance` (smaller is better), vectorised over the
    candidates."""
    if criterion not in ("trace", "det"):
        raise ValueError(f"criterion must be 'trace' or 'det', got {criterion!r}")
    cands = np.atleast_1d(np.asarray(candidates, dtype=float))
    if cands.ndim != 1 or cands.size == 0 or not np.all(np.isfinite(cands)):
        raise ValueError("candidates must be a non-empty 1-D array of finite pan angles")
    lms = _landmark_array(landmarks_world)
    x, P = _finite_state(x, P)
    p00, p01, p11 = _position_block_of_inverse(
        _posterior_information(x, P, rig, lms, cands, float(sigma_u2), border_margin_px))
    if criterion == "trace":
        return p00 + p11
    return p00 * p11 - p01 * p01


def best_pan(x, P, rig: StereoRig, landmarks_world, current_pan, pan_limits, candidates=None,
             *, sigma_u2=SIGMA_U2_PAPER, criterion="trace",
             border_margin_px=BORDER_MARGIN_PX):
    """The pan angle (rad) that most reduces the predicted position covariance.

    Args:
        x, P: the track, ``(3,)`` and ``(3, 3)``.
        rig: the stereo rig; landmarks_world: ``(n, 3)`` known landmark positions.
        current_pan: the head's pan now (rad); always a candidate, and ties go to the
            candidate closest to it (no needless head motion, e.g. when nothing is visible).
        pan_limits: ``(lo, hi)`` or a scalar half-range (rad); candidates are clipped to it.
        candidates: ``(k,)`` pan angles; default 61 evenly spaced over the limits.
        criterion: ``"trace"`` or ``"det"`` of the posterior position block.
        border_margin_px: pixels a landmark's projection must keep from the image border
            to count.
    """
    lo, hi = _pan_limits(pan_limits)
    current_pan = float(current_pan)
    if not math.isfinite(current_pan):
        raise ValueError(f"current_pan must be finite, got {current_pan}")
    cands = np.linspace(lo, hi, 61) if candidates is None else np.asarray(candidates, float)
    cands = np.clip(np.append(np.atleast_1d(cands), current_pan), lo, hi)
    scores = pan_scores(x, P, rig, landmarks_world, cands, sigma_u2=sigma_u2,
                        criterion=criterion, border_margin_px=border_margin_px)
    best = scores.min()
    ties = np.flatnonzero(scores <= best + 1e-12 * abs(best))
    return float(cands[ties[np.argmin(np.abs(cands[ties] - current_pan))]])


def nearest_landmark_pan(x, rig: StereoRig, landmarks_world, pan_limits):
    """Pan (rad) that centres the nearest landmark (planar distance from the pan axis)
    in the images, clipped to ``pan_limits`` (``(lo, hi)`` or a scalar half-range)."""
    lo, hi = _pan_limits(pan_limits)
    x = np.asarray(x, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x must be a finite (3,) pose, got shape {x.shape}")
    lms = _landmark_array(landmarks_world)
    head = rig.robot_to_head(world_to_robot(x, lms), 0.0)
    i = int(np.argmin(np.hypot(head[:, 0], head[:, 1])))
    return float(np.clip(math.atan2(head[i, 1], head[i, 0]), lo, hi))
