"""Pose from two landmarks (paper eqs. 5-7): intersection of two range circles, with its covariance.

The robot centre lies at range ``r_i = |(X_i, Y_i)|`` (robot frame) from landmark ``i``. The paper's
eq. (5) solves for x and y in world coordinates and divides by ``y_l2 - y_l1``; here the
intersection is written along and across the landmarks' baseline instead, which has no such
singularity. With ``D = |p_l2 - p_l1|``, unit vector ``e`` from landmark 1 to 2 and ``n = e``
turned by +90 deg,

    a = (r1^2 - r2^2 + D^2) / (2 D),   h = sqrt(r1^2 - a^2),   p = p_l1 + a e + s h n,

and the circles meet only where ``r1^2 - a^2 > 0``. Of the two mirror solutions, ``s = +1`` is
the one from which landmark 2 appears counter-clockwise of landmark 1: the world cross product
``(p_l1 - p) x (p_l2 - p) = s h D`` must have the sign of the robot-frame ``X1 Y2 - Y1 X2``
(rotations keep cross products). The heading is the world bearing of landmark 1 minus its
robot-frame bearing, ``theta = atan2(y_l1 - y, x_l1 - x) - atan2(Y1, X1)``. Inputs
``(u_l1, u_r1, u_l2, u_r2, phi)``, ``Sigma_i = diag(sigma_u2 I_4, sigma_pan2)`` (eq. 6, plus the
pan), ``Sigma = J Sigma_i J^T`` (eq. 7) with the analytic Jacobian below; with per-landmark
correlated pixel covariances ``pixel_cov1``, ``pixel_cov2`` (``(u_l, u_r)`` of each landmark)
``Sigma_i = blockdiag(P_1, P_2, sigma_pan2)`` (the two landmarks' errors independent), and with
their cross-covariance ``pixel_cov12`` (two landmarks of one frame, e.g.
:func:`localization.pixelnoise.frame_cross_cov`) the full ``[[P_1, P_12], [P_12^T, P_2]]``.
"""
from __future__ import annotations

import numpy as np

from .estimate import (NoiseSpec, PoseEstimate, batch_shape, check_rig, finite_array,
                       invalid_to_nan, pixel_noise, point_array, variance_array)
from .geometry import angle_residual
from .triangulation import triangulate_planar


def _prepare(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, sigma_u2, pan, sigma_pan2,
             pixel_cov1=None, pixel_cov2=None, pixel_cov12=None):
    """Validate once, vectorised; returns the float arrays and the batch shape. ``a["pix"]``
    is ``((var_l, cov_lr, var_r) of landmark 1, the same of landmark 2)``, ``a["cross"]``
    the ``(..., 2, 2)`` cross-covariance or None."""
    check_rig(rig)
    a = dict(ul1=finite_array("ul1", ul1), ur1=finite_array("ur1", ur1),
             ul2=finite_array("ul2", ul2), ur2=finite_array("ur2", ur2),
             pan=finite_array("pan", pan), sigma_pan2=variance_array("sigma_pan2", sigma_pan2))
    if (pixel_cov1 is None) != (pixel_cov2 is None):
        raise ValueError("give both pixel_cov1 and pixel_cov2 (one per landmark), or neither")
    pix = (pixel_noise("pixel_cov1", sigma_u2, pixel_cov1),
           pixel_noise("pixel_cov2", sigma_u2, pixel_cov2))
    cross = None
    if pixel_cov12 is not None:
        if pixel_cov1 is None:
            raise ValueError("pixel_cov12 (the two landmarks' cross-covariance) needs "
                             "pixel_cov1 and pixel_cov2")
        cross = finite_array("pixel_cov12", pixel_cov12)
        if cross.ndim < 2 or cross.shape[-2:] != (2, 2):
            raise ValueError(f"pixel_cov12 must have shape (..., 2, 2): (u_l1, u_r1) x "
                             f"(u_l2, u_r2), got {cross.shape}")
        _check_joint(np.asarray(pixel_cov1, float), np.asarray(pixel_cov2, float), cross)
    l1 = point_array("landmark1_xy", landmark1_xy)
    l2 = point_array("landmark2_xy", landmark2_xy)
    shape = batch_shape(landmark1_xy=l1[..., 0], landmark2_xy=l2[..., 0], pixel_noise1=pix[0][0],
                        pixel_noise2=pix[1][0], **a)
    if (np.hypot(*np.moveaxis(l2 - l1, -1, 0)) == 0).any():
        raise ValueError("landmark1_xy and landmark2_xy coincide: two distinct landmarks "
                         "are needed")
    a["pix"] = pix
    a["cross"] = cross
    return a, l1, l2, shape


def _check_joint(c1, c2, c12):
    """ValueError unless ``[[c1, c12], [c12^T, c2]]`` is a covariance (positive
    semi-definite, to rounding)."""
    c1, c2, c12 = np.broadcast_arrays(c1, c2, c12)
    joint = np.concatenate([np.concatenate([c1, c12], -1),
                            np.concatenate([np.swapaxes(c12, -1, -2), c2], -1)], -2)
    lam = np.linalg.eigvalsh(0.5 * (joint + np.swapaxes(joint, -1, -2)))
    scale = np.maximum(np.abs(lam).max(axis=-1, initial=0.0), 1e-300)
    if (lam.min(axis=-1, initial=0.0) < -1e-9 * scale).any():
        raise ValueError("pixel_cov12 with pixel_cov1 and pixel_cov2 is not a covariance: the "
                         "joint (4, 4) over (u_l1, u_r1, u_l2, u_r2) must be positive "
                         "semi-definite")


def _circle_terms(rig, a, l1, l2, with_jacobian):
    """Eq. (5) by the baseline formulation, optionally with the Jacobian ``(..., 3, 5)``."""
    t1 = triangulate_planar(rig, a["ul1"], a["ur1"], a["pan"])
    t2 = triangulate_planar(rig, a["ul2"], a["ur2"], a["pan"])
    ex, ey = l2[..., 0] - l1[..., 0], l2[..., 1] - l1[..., 1]
    D = np.hypot(ex, ey)
    ex, ey = ex / D, ey / D                     # e; n = (-ey, ex)
    r1s = t1.X * t1.X + t1.Y * t1.Y
    r2s = t2.X * t2.X + t2.Y * t2.Y
    along = (r1s - r2s + D * D) / (2.0 * D)
    h2 = r1s - along * along
    h = np.sqrt(np.where(h2 > 0, h2, np.nan))
    s = np.where(t1.X * t2.Y - t1.Y * t2.X >= 0, 1.0, -1.0)
    sh = s * h
    x = l1[..., 0] + along * ex - sh * ey
    y = l1[..., 1] + along * ey + sh * ex
    wx, wy = l1[..., 0] - x, l1[..., 1] - y      # robot -> landmark 1, |w|^2 = r1^2
    theta = angle_residual(np.arctan2(wy, wx), np.arctan2(t1.Y, t1.X))
    valid = t1.valid & t2.valid & (h2 > 0)
    if not with_jacobian:
        return x, y, theta, valid, None
    # Per input q: d(r1^2)/dq, d(r2^2)/dq and the robot-frame bearing's d(beta1)/dq.
    z = np.zeros(())
    dr1s = [2 * (t1.X * t1.dX_dul + t1.Y * t1.dY_dul), 2 * (t1.X * t1.dX_dur + t1.Y * t1.dY_dur),
            z, z, -2 * rig.xc * t1.Y]
    dr2s = [z, z, 2 * (t2.X * t2.dX_dul + t2.Y * t2.dY_dul),
            2 * (t2.X * t2.dX_dur + t2.Y * t2.dY_dur), -2 * rig.xc * t2.Y]
    dbeta = [(t1.X * t1.dY_dul - t1.Y * t1.dX_dul) / r1s,
             (t1.X * t1.dY_dur - t1.Y * t1.dX_dur) / r1s,
             z, z, 1.0 - rig.xc * t1.X / r1s]
    # Chain rule: da = d(r1^2 - r2^2) / (2 D), dh = (d(r1^2) / 2 - a da) / h, dp = da e + s dh n,
    # dtheta = (w_y dx - w_x dy) / r1^2 - dbeta1 (|w| = r1 at the intersection).
    shape = np.shape(x)
    J = np.empty(shape + (3, 5))
    for k in range(5):
        da = (dr1s[k] - dr2s[k]) / (2.0 * D)
        dsh = s * (0.5 * dr1s[k] - along * da) / h
        dx = da * ex - dsh * ey
        dy = da * ey + dsh * ex
        J[..., 0, k], J[..., 1, k] = dx, dy
        J[..., 2, k] = (wy * dx - wx * dy) / r1s - dbeta[k]
    return x, y, theta, valid, J


def two_landmark_pose(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, *, sigma_u2=None,
                      pan=0.0, sigma_pan2=0.0, pixel_cov1=None, pixel_cov2=None,
                      pixel_cov12=None) -> PoseEstimate:
    """Pose ``[x, y, theta]`` from two landmarks (no heading needed), with its 3x3 covariance.

    Args:
        rig: StereoRig.
        ul1, ur1, ul2, ur2: u of landmarks 1 and 2 in the left / right image (pixels), ``(...)``.
        landmark1_xy, landmark2_xy: world positions ``(..., 2)`` (m); they must differ.
        sigma_u2: variance of each pixel coordinate (px^2), independent.
        pan: head pan angle (rad); sigma_pan2 its variance (rad^2).
        pixel_cov1, pixel_cov2: instead of ``sigma_u2``, the covariance ``(..., 2, 2)`` of
            ``(u_l, u_r)`` of landmark 1 and of landmark 2 (px^2), e.g. per detection from
            :class:`localization.vision.PixelNoiseModel` (the sampling methods of
            :mod:`localization.propagation` perturb with it too).
        pixel_cov12: with ``pixel_cov1`` and ``pixel_cov2``, the cross-covariance
            ``(..., 2, 2)`` ``E[(u_l1, u_r1)^T (u_l2, u_r2)]`` of two landmarks of one frame
            (:func:`localization.pixelnoise.frame_cross_cov`); None: independent.

    Returns a PoseEstimate (``mean (..., 3)``, first-order ``cov (..., 3, 3)``, ``valid (...)``);
    invalid with NaN where a disparity is at or below ``rig.min_disparity`` or the range
    circles do not meet.
    """
    a, l1, l2, shape = _prepare(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, sigma_u2, pan,
                                sigma_pan2, pixel_cov1, pixel_cov2, pixel_cov12)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y, theta, valid, J = _circle_terms(rig, a, l1, l2, with_jacobian=True)
        (p1l, p1c, p1r), (p2l, p2c, p2r) = a["pix"]
        var = np.stack(np.broadcast_arrays(p1l, p1r, p2l, p2r, a["sigma_pan2"]), axis=-1)
        cov = (J * var[..., None, :]) @ np.swapaxes(J, -1, -2)
        # The (u_l, u_r) cross terms of each landmark: J_a c J_b^T + J_b c J_a^T.
        for c, (i, j) in ((p1c, (0, 1)), (p2c, (2, 3))):
            if np.any(c != 0):
                ji, jj = J[..., :, i], J[..., :, j]
                cross = ji[..., :, None] * jj[..., None, :]
                cov = cov + np.asarray(c)[..., None, None] * (cross + np.swapaxes(cross, -1, -2))
        if a["cross"] is not None:  # between the landmarks: J_1 P_12 J_2^T + its transpose
            both = J[..., :, 0:2] @ a["cross"] @ np.swapaxes(J[..., :, 2:4], -1, -2)
            cov = cov + both + np.swapaxes(both, -1, -2)
    # The variances may carry batch axes that the observations lack: broadcast to ``shape``.
    mean = np.broadcast_to(np.stack(np.broadcast_arrays(x, y, theta), axis=-1),
                           shape + (3,)).copy()
    cov = np.broadcast_to(cov, shape + (3, 3)).copy()
    valid = np.broadcast_to(valid, shape).copy()
    invalid_to_nan(mean, cov, valid)
    return PoseEstimate(mean, cov, valid)


def two_landmark_jacobian(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, *, pan=0.0):
    """Eq. (7)'s Jacobian ``(..., 3, 5)`` of ``(x, y, theta)`` with respect to
    ``(u_l1, u_r1, u_l2, u_r2, phi)``, and ``valid (...)``; NaN where invalid."""
    a, l1, l2, shape = _prepare(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, 0.0, pan, 0.0,
                                None, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        _, _, _, valid, J = _circle_terms(rig, a, l1, l2, with_jacobian=True)
    J = np.broadcast_to(J, shape + (3, 5)).copy()
    valid = np.broadcast_to(valid, shape).copy()
    J[~valid] = np.nan
    return J, valid


def two_landmark_mean(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, *, sigma_u2=None,
                      pan=0.0, sigma_pan2=0.0, pixel_cov1=None, pixel_cov2=None,
                      pixel_cov12=None):
    """Eq. (5) only: ``(mean (..., 3), valid (...))`` without the covariance (for sampling;
    the noise arguments are checked, not used)."""
    if sigma_u2 is None and pixel_cov1 is None and pixel_cov2 is None:
        sigma_u2 = 0.0
    a, l1, l2, shape = _prepare(rig, ul1, ur1, ul2, ur2, landmark1_xy, landmark2_xy, sigma_u2, pan,
                                sigma_pan2, pixel_cov1, pixel_cov2, pixel_cov12)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y, theta, valid, _ = _circle_terms(rig, a, l1, l2, with_jacobian=False)
    mean = np.stack(np.broadcast_arrays(x, y, theta), axis=-1)
    mean = np.broadcast_to(mean, shape + (3,)).copy()
    valid = np.broadcast_to(valid, shape).copy()
    if not valid.all():
        mean[~valid] = np.nan
    return mean, valid


two_landmark_pose.noise_spec = NoiseSpec(
    noisy={"ul1": "sigma_u2", "ur1": "sigma_u2", "ul2": "sigma_u2", "ur2": "sigma_u2",
           "pan": "sigma_pan2"},
    points=("landmark1_xy", "landmark2_xy"), mean=two_landmark_mean,
    blocks={"pixel_cov1": ("ul1", "ur1"), "pixel_cov2": ("ul2", "ur2")},
    cross={"pixel_cov12": ("pixel_cov1", "pixel_cov2")})
