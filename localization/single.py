"""Pose from one landmark and the measured heading (paper eqs. 2-4), with its covariance.

Eq. (2): the landmark seen at robot-frame ``(X, Y)`` (range ``r``, bearing ``atan2(Y, X)``)
lies at ``p_l = p + R(theta) [X, Y]``, so ``p = p_l - R(theta) [X, Y]``, which is the paper's
``[x_l - r c, y_l - r s]`` with ``c, s = cos, sin(atan2(Y, X) + theta)``. The heading of the
estimate is the measured one. Inputs ``i = (u_l, u_r, theta, phi)`` with
``Sigma_i = diag(sigma_u2, sigma_u2, sigma_theta2, sigma_pan2)`` (eq. 3, plus the pan angle),
or with a correlated ``(u_l, u_r)`` block ``pixel_cov`` in place of ``sigma_u2 I_2`` (e.g. a
detection's ``Detection.cov[[0, 2]][:, [0, 2]]``);
``Sigma = J Sigma_i J^T`` (eq. 4). The Jacobian is analytic: with ``w = R(theta) [X, Y]``,
``dp/dq = -R(theta) d[X, Y]/dq`` for ``q`` in ``(u_l, u_r, phi)`` and
``dp/dtheta = [w_y, -w_x]``.
"""
from __future__ import annotations

import numpy as np

from .estimate import (NoiseSpec, PoseEstimate, batch_shape, check_rig, finite_array,
                       invalid_to_nan, pixel_noise, point_array, variance_array)
from .geometry import wrap_angle
from .triangulation import triangulate_planar


def _prepare(rig, ul, ur, theta, landmark_xy, sigma_u2, sigma_theta2, pan, sigma_pan2,
             pixel_cov=None):
    """Validate once, vectorised; returns the float arrays and the batch shape. ``a["pix"]``
    is ``(var_l, cov_lr, var_r)`` of the pixel noise."""
    check_rig(rig)
    a = dict(ul=finite_array("ul", ul), ur=finite_array("ur", ur),
             theta=finite_array("theta", theta), pan=finite_array("pan", pan),
             sigma_theta2=variance_array("sigma_theta2", sigma_theta2),
             sigma_pan2=variance_array("sigma_pan2", sigma_pan2))
    pix = pixel_noise("pixel_cov", sigma_u2, pixel_cov)
    lm = point_array("landmark_xy", landmark_xy)
    shape = batch_shape(landmark_xy=lm[..., 0], pixel_noise=pix[0], **a)
    a["pix"] = pix
    return a, lm, shape


def _landmark_terms(rig, ul, ur, theta, lm, pan):
    """Eq. (2) pieces: triangulation, ``cos/sin theta``, ``w = R(theta)[X, Y]``, position."""
    t = triangulate_planar(rig, ul, ur, pan)
    ct, st = np.cos(theta), np.sin(theta)
    wx = ct * t.X - st * t.Y
    wy = st * t.X + ct * t.Y
    return t, ct, st, wx, wy, lm[..., 0] - wx, lm[..., 1] - wy


def _jacobian_columns(rig, t, ct, st, wx, wy):
    """Rows x and y of eq. (4)'s Jacobian, each a tuple over ``(u_l, u_r, theta, phi)``."""
    jx = (st * t.dY_dul - ct * t.dX_dul, st * t.dY_dur - ct * t.dX_dur, wy, wy - st * rig.xc)
    jy = (-st * t.dX_dul - ct * t.dY_dul, -st * t.dX_dur - ct * t.dY_dur, -wx, ct * rig.xc - wx)
    return jx, jy


def single_landmark_pose(rig, ul, ur, theta, landmark_xy, *, sigma_u2=None, sigma_theta2, pan=0.0,
                         sigma_pan2=0.0, pixel_cov=None) -> PoseEstimate:
    """Pose ``[x, y, theta]`` from one landmark and the heading, with its 3x3 covariance.

    Args:
        rig: StereoRig.
        ul, ur: the landmark's u in the left / right image (pixels), shape ``(...)``.
        theta: measured absolute heading (rad), ``(...)``.
        landmark_xy: the landmark's world position ``(..., 2)`` (m).
        sigma_u2: pixel variance of each of ``u_l`` and ``u_r`` (px^2), independent.
        sigma_theta2: heading variance (rad^2).
        pan: head pan angle (rad); sigma_pan2 its variance (rad^2).
        pixel_cov: instead of ``sigma_u2``, the covariance ``(..., 2, 2)`` of ``(u_l, u_r)``
            (px^2), e.g. per detection from :class:`localization.vision.PixelNoiseModel`.
            The sampling methods of :mod:`localization.propagation` perturb with it too.

    All inputs broadcast. Returns a PoseEstimate with ``mean (..., 3)``, ``cov (..., 3, 3)``
    (first-order, its top-left 2x2 block is the paper's Sigma_p) and ``valid (...)``, False
    (with NaN) where the disparity is at or below ``rig.min_disparity``.
    """
    a, lm, shape = _prepare(rig, ul, ur, theta, landmark_xy, sigma_u2, sigma_theta2, pan,
                            sigma_pan2, pixel_cov)
    with np.errstate(divide="ignore", invalid="ignore"):
        t, ct, st, wx, wy, x, y = _landmark_terms(rig, a["ul"], a["ur"], a["theta"], lm, a["pan"])
        (jxl, jxr, jxt, jxp), (jyl, jyr, jyt, jyp) = _jacobian_columns(rig, t, ct, st, wx, wy)
        (pll, plr, prr), st2, sp2 = a["pix"], a["sigma_theta2"], a["sigma_pan2"]
        mean = np.empty(shape + (3,))
        mean[..., 0], mean[..., 1], mean[..., 2] = x, y, wrap_angle(a["theta"])
        cov = np.empty(shape + (3, 3))
        # J_u P J_u^T with J_u the (u_l, u_r) columns, P = [[pll, plr], [plr, prr]].
        cxx = pll * jxl * jxl + 2 * plr * jxl * jxr + prr * jxr * jxr + st2 * (jxt * jxt)
        cyy = pll * jyl * jyl + 2 * plr * jyl * jyr + prr * jyr * jyr + st2 * (jyt * jyt)
        cxy = (pll * jxl * jyl + plr * (jxl * jyr + jxr * jyl) + prr * jxr * jyr
               + st2 * (jxt * jyt))
        if sp2.any():
            cxx = cxx + sp2 * (jxp * jxp)
            cyy = cyy + sp2 * (jyp * jyp)
            cxy = cxy + sp2 * (jxp * jyp)
        cov[..., 0, 0], cov[..., 1, 1], cov[..., 2, 2] = cxx, cyy, st2
        cov[..., 0, 1] = cov[..., 1, 0] = cxy
        cov[..., 0, 2] = cov[..., 2, 0] = st2 * jxt
        cov[..., 1, 2] = cov[..., 2, 1] = st2 * jyt
    valid = np.broadcast_to(t.valid, shape).copy()
    invalid_to_nan(mean, cov, valid)
    return PoseEstimate(mean, cov, valid)


def single_landmark_jacobian(rig, ul, ur, theta, landmark_xy, *, pan=0.0):
    """Eq. (4)'s Jacobian ``(..., 3, 4)`` of ``(x, y, theta)`` with respect to
    ``(u_l, u_r, theta, phi)``, and ``valid (...)``; NaN where invalid."""
    a, lm, shape = _prepare(rig, ul, ur, theta, landmark_xy, 0.0, 0.0, pan, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        t, ct, st, wx, wy, _, _ = _landmark_terms(rig, a["ul"], a["ur"], a["theta"], lm, a["pan"])
        jx, jy = _jacobian_columns(rig, t, ct, st, wx, wy)
    J = np.zeros(shape + (3, 4))
    for k in range(4):
        J[..., 0, k], J[..., 1, k] = jx[k], jy[k]
    J[..., 2, 2] = 1.0
    valid = np.broadcast_to(t.valid, shape).copy()
    J[~valid] = np.nan
    return J, valid


def single_landmark_mean(rig, ul, ur, theta, landmark_xy, *, sigma_u2=None, sigma_theta2=0.0,
                         pan=0.0, sigma_pan2=0.0, pixel_cov=None):
    """Eq. (2) only: ``(mean (..., 3), valid (...))`` without the covariance (for sampling).

    Takes (and validates, then ignores) the variances so that it shares the estimator's call.
    """
    if sigma_u2 is None and pixel_cov is None:
        sigma_u2 = 0.0
    a, lm, shape = _prepare(rig, ul, ur, theta, landmark_xy, sigma_u2, sigma_theta2, pan,
                            sigma_pan2, pixel_cov)
    with np.errstate(divide="ignore", invalid="ignore"):
        t, _, _, _, _, x, y = _landmark_terms(rig, a["ul"], a["ur"], a["theta"], lm, a["pan"])
    mean = np.empty(shape + (3,))
    mean[..., 0], mean[..., 1], mean[..., 2] = x, y, wrap_angle(a["theta"])
    valid = np.broadcast_to(t.valid, shape).copy()
    if not valid.all():
        mean[~valid] = np.nan
    return mean, valid


single_landmark_pose.noise_spec = NoiseSpec(
    noisy={"ul": "sigma_u2", "ur": "sigma_u2", "theta": "sigma_theta2", "pan": "sigma_pan2"},
    points=("landmark_xy",), mean=single_landmark_mean, blocks={"pixel_cov": ("ul", "ur")})
