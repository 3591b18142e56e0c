"""Extended Kalman filter that tracks the robot pose ``[x, y, theta]`` after a global fix.

The paper ends with "Global position estimate and its covariance matrix is required to
initialize extended Kalman filter for tracking robot position"; this module is that filter.

Textbook (filterpy-style) names: state ``x (3,)``, covariance ``P (3, 3)``, motion Jacobian
``F (3, 3)``, input Jacobian ``G (3, 2)``, process noise ``Q (3, 3)``, measurement Jacobian
``H (m, 3)``, measurement noise ``R (m, m)``, innovation covariance ``S (m, m)``.

Models
------
* Motion and process noise: :mod:`localization.motion` (:func:`motion_model`, the exact
  arc of a constant body-frame velocity ``u = [v, omega]`` or ``[v_x, v_y, omega]``;
  :func:`odometry_Q`, ``Q = G diag(sigma_v^2, sigma_omega^2) G^T`` plus a small random-walk
  floor ``floor_rate * dt`` that keeps ``Q`` positive definite when the robot stands still).
* Landmark measurement (:func:`stereo_h`): the landmark's stereo pixels ``z = [u_l, u_r]``
  *directly*, ``h(x) = StereoRig.project_world(x, landmark, pan)`` with the analytic
  Jacobian, ``R = sigma_u^2 I_2`` or each detection's own ``(u_l, u_r)`` covariance
  (:func:`detection_R`), inflated by :func:`correlated_R` where the pixel errors are
  correlated in time (the variance factor of the update's own memory, ``1 - gain``, for
  errors whose correlation is ``rho`` at lag 1 and decays by ``phi`` per step after it).
  Filtering in image coordinates avoids the range bias of triangulated points (Sibley,
  Matthies & Sukhatme 2005).
* Heading sensor (:func:`heading_h`): ``z = theta_meas``, ``R = sigma_theta^2``; its residual
  is wrapped with :func:`localization.geometry.angle_residual`.

Landmark updates (:data:`UPDATES`): Gauss-Hermite sigma points of the prior (the default,
:func:`gauss_hermite_stereo_update`), unscented (:func:`unscented_stereo_update`), iterated
(IEKF, :func:`iterated_stereo_update`) or iterated posterior linearisation (IPLF,
:func:`iplf_stereo_update`; over synthetic seeds 0-9 no more consistent than the default:
94.5 % of steps in the NEES gate against 94.9 %, at 1.3x the CPU). Why the default: the pixel model's dominant
nonlinearity is a *mixed* term, range x heading (the landmark's bearing moves with ``theta``
and with the cross-range offset divided by the uncertain range); the linearised, iterated
and unscented updates miss it and are overconfident after a wide prior (a far first fix),
the tensor-product rule integrates it. The EKF covariance updates are in Joseph form; every
innovation can be gated with a chi-square test on the normalised innovation squared (NIS)
(:func:`chi2_gate`).

:class:`EKFTracker` is a thin stateful layer for a per-step loop: initialisation from a
:class:`~localization.PoseEstimate` (a global fix), gating counters and the kidnapped-robot
re-initialisation rule (see :meth:`EKFTracker.maybe_reinitialize`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from .estimate import PoseEstimate
from .geometry import angle_residual, pose_residual, world_to_robot, wrap_angle
from .metrics import chi2_gate, mahalanobis2
from .propagation import gauss_hermite_rule
from .rig import StereoRig
from ._validate import finite_state as _finite_state, mat as _mat, vec as _vec
from .constants import (ODOMETRY_SIGMA_OMEGA, ODOMETRY_SIGMA_V, SIGMA_THETA2_FIG3,
                        SIGMA_U2_PAPER)
from .globalfix import (PIXEL_NOISE, PROPAGATIONS, Fix, detection_pixel_cov, detection_pixels,
                        global_fix)
# The motion model lives in its own module; re-exported here because the filter is built on it.
from .motion import motion_model, odometry_from_poses, odometry_Q  # noqa: F401


#: Stereo-pixel update rules of :class:`EKFTracker`.
UPDATES = ("gauss_hermite", "unscented", "iterated", "iplf")
#: How :class:`EKFTracker` inflates correlated pixel noise: by the memory of each update
#: (:func:`correlated_R`) or by the infinite-memory limit (:func:`correlation_factor`).
PIXEL_MEMORY = ("gain", "infinite")


def _check_rho(rho) -> float:
    if not (isinstance(rho, (int, float, np.floating)) and 0 <= rho < 1):
        raise ValueError(f"rho must be a lag-1 correlation in [0, 1), got {rho!r}")
    return float(rho)


def _check_decay(rho: float, decay) -> float | None:
    """``decay`` (``phi``) validated against the lag-1 correlation ``rho``; None: AR(1)."""
    if decay is None:
        return None
    if not (isinstance(decay, (int, float, np.floating)) and rho <= decay < 1):
        raise ValueError(f"decay must lie in [rho, 1) = [{rho}, 1) (the correlation's decay "
                         f"per step past lag 1; None: rho, an AR(1)), got {decay!r}")
    return float(decay)


def correlation_factor(rho: float, decay: float | None = None) -> float:
    """Variance factor ``(1 + rho) / (1 - rho)`` for a measurement error whose lag-1
    autocorrelation between consecutive steps is ``rho`` (``0 <= rho < 1``); with
    ``decay`` (``phi``), ``1 + 2 rho / (1 - phi)`` for the correlation ``rho phi^(k-1)`` at
    lag ``k`` (:func:`memory_correlation_factor`).

    A filter that fuses ``n`` errors of an AR(1) sequence as if they were independent takes
    their mean to have variance ``sigma^2 / n``; its true variance is ``sigma^2 / n *
    (1 + rho) / (1 - rho)`` for large ``n`` (the effective sample size ``n (1 - rho) /
    (1 + rho)``). This is the limit of infinite memory (:func:`memory_correlation_factor` at
    ``lam = 1``); a filter with process noise forgets, see :func:`correlated_R`.
    """
    return memory_correlation_factor(rho, 1.0, decay)


def memory_correlation_factor(rho: float, lam, decay: float | None = None) -> np.ndarray | float:
    """Variance factor of an exponentially weighted mean (weights ``(1 - lam) lam^k``,
    ``k = 0, 1, ...``) of a correlated error sequence, against the same mean of white noise
    of equal variance.

    For a sequence with correlation ``c(k)`` at lag ``k`` the factor is ``1 + 2 sum_{k>=1}
    c(k) lam^k`` (``sum_ij lam^(i+j) c(|i-j|)`` over ``sum_i lam^(2i)``). AR(1) (``decay``
    None): ``c(k) = rho^k``, factor ``(1 + rho lam) / (1 - rho lam)``. With ``decay``
    ``phi`` (``rho <= phi < 1``): ``c(k) = rho phi^(k-1)``, a white part plus an AR(1) of
    coefficient ``phi`` holding the share ``rho / phi`` of the variance, factor ``1 + 2 rho
    lam / (1 - phi lam)``. Why: rendered pixel errors are such a sum, the frame's noise (white)
    and the view's systematic error, which changes only as the view does (along the paper's
    trajectories, robot_qvga: correlation 0.66 at lag 1, 0.47 at 4, 0.41 at 10, where an
    AR(1) of 0.66 gives 0.19 and 0.016). A Kalman filter in steady state is such a mean with
    ``lam = 1 - K`` (``K`` its gain). ``lam`` in ``[0, 1]`` (array or scalar); ``lam = 1``:
    :func:`correlation_factor`.
    """
    rho = _check_rho(rho)
    phi = _check_decay(rho, decay)
    lam = np.asarray(lam, dtype=float)
    if not np.all((lam >= 0) & (lam <= 1)):
        raise ValueError(f"lam must lie in [0, 1], got {lam!r}")
    if phi is None:
        out = (1.0 + rho * lam) / (1.0 - rho * lam)
    else:
        out = 1.0 + 2.0 * rho * lam / (1.0 - phi * lam)
    return float(out) if out.ndim == 0 else out


def memory_lambda(rho: float, s, decay: float | None = None) -> np.ndarray | float:
    """The prior's weight ``lam = c / (s + c)`` of an update whose noise ``R`` is inflated by
    its own :func:`memory_correlation_factor` ``c(lam)`` (the self-consistent fixed point).

    ``s = H P H^T / R`` (the prior's pixel variance in units of the noise's, one whitened
    direction, ``>= 0``; array or scalar). Substituting ``c = lam s / (1 - lam)`` gives, for
    the correlation ``rho phi^(k-1)`` (``phi = decay``, None: ``rho``), ``(phi (1 + s) - 2
    rho) lam^2 - (1 + s + phi - 2 rho) lam + 1 = 0``, whose root in ``[0, 1]`` is ``lam = 2 /
    (B + sqrt(B^2 - 4 A))`` with ``A``, ``B`` those coefficients (the discriminant is ``>= 8
    rho (1 - phi) > 0``; ``s = 0``: ``lam = 1``; ``s -> inf``: ``lam -> 0``). AR(1): ``b = 1
    + s - rho``, ``lam = 2 / (b + sqrt(b^2 + 4 rho (1 - s)))``. For a scalar random-walk
    state the steady-state filter with this inflation reports its true error variance
    (``tests/test_ekf.py``).
    """
    rho = _check_rho(rho)
    phi = _check_decay(rho, decay)
    s = np.asarray(s, dtype=float)
    if not np.all(s >= 0):
        raise ValueError(f"s must be >= 0, got {s!r}")
    if phi is None:
        b = 1.0 + s - rho
        lam = 2.0 / (b + np.sqrt(b * b + 4.0 * rho * (1.0 - s)))
    else:
        a, b = phi * (1.0 + s) - 2.0 * rho, 1.0 + s + phi - 2.0 * rho
        lam = 2.0 / (b + np.sqrt(b * b - 4.0 * a))
    lam = np.clip(lam, 0.0, 1.0)
    return float(lam) if lam.ndim == 0 else lam


def correlated_R(R, HPHt, rho: float, decay: float | None = None) -> np.ndarray:
    """Measurement noise ``R (m, m)`` inflated for time-correlated errors (lag-1
    correlation ``rho``; ``decay`` the correlation's decay past lag 1, None: AR(1), see
    :func:`memory_correlation_factor`) by the memory of the update that fuses it.

    In the directions that whiten ``R`` (``R = C C^T``), the prior's pixel covariance
    ``C^-1 H P H^T C^-T = V diag(s) V^T``; each direction ``i`` keeps the prior weight
    ``lam_i`` (:func:`memory_lambda`) and is inflated by ``c_i =``
    :func:`memory_correlation_factor` ``(rho, lam_i, decay)``: ``R' = C V diag(c) V^T C^T``.
    A tight prior (long memory) gets nearly :func:`correlation_factor`, a loose one (just
    initialised, or after a fast move) nearly 1. Approximation: the prior counts as an
    exponentially weighted mean of this same error sequence; where its information comes from
    other sensors (heading, other landmarks) the factor is somewhat too large.
    ``HPHt (m, m)``: the prior's covariance of the predicted measurement.
    """
    rho = _check_rho(rho)
    _check_decay(rho, decay)
    R = np.asarray(R, dtype=float)
    HPHt = np.asarray(HPHt, dtype=float)
    if rho == 0.0:
        return R.copy()
    C = np.linalg.cholesky(0.5 * (R + R.T))
    A = np.linalg.solve(C, np.linalg.solve(C, 0.5 * (HPHt + HPHt.T)).T)  # C^-1 HPHt C^-T
    s, V = np.linalg.eigh(0.5 * (A + A.T))
    c = memory_correlation_factor(rho, memory_lambda(rho, np.maximum(s, 0.0), decay), decay)
    CV = C @ V
    out = (CV * c) @ CV.T
    return 0.5 * (out + out.T)


def detection_R(det, sigma_u2: float) -> np.ndarray:
    """The ``(u_l, u_r)`` noise ``R (2, 2)`` of one detection: the ``[0, 2]`` block of its own
    covariance where it has one (``det.cov``, ``(4, 4)`` over ``(u_l, v_l, u_r, v_r)``), else
    ``sigma_u2 I`` (:func:`localization.globalfix.detection_pixel_cov`, the global fixes'
    rule: the track and the fixes assume the same pixel noise)."""
    R, _ = detection_pixel_cov(det, sigma_u2)
    if not np.all(np.isfinite(R)):
        raise ValueError("a detection's cov must be finite")
    return 0.5 * (R + R.T)


# --- prediction ------------------------------------------------------------------------

def predict(x, P, u, dt, Q):
    """EKF prediction: ``x' = f(x, u, dt)``, ``P' = F P F^T + Q``.

    Args: ``x (3,)``, ``P (3, 3)``, ``u (2,) = [v, omega]`` or ``(3,) = [v_x, v_y,
    omega]``, ``dt`` (s), ``Q (3, 3)``
    (e.g. from :func:`odometry_Q`). Returns ``(x (3,), P (3, 3))``.
    """
    x, P = _finite_state(x, P)
    Q = _mat(Q, 3, "Q")
    x_new, F, _ = motion_model(x, u, dt)
    P_new = F @ P @ F.T + Q
    return x_new, 0.5 * (P_new + P_new.T)


# --- measurements ----------------------------------------------------------------------
def stereo_h_batch(x, rig: StereoRig, landmarks_world, pan=0.0):
    """:func:`stereo_h` broadcast over landmarks and pans (no validation; for planners).

    Args: ``x (3,)`` pose; ``landmarks_world (..., 3)``; ``pan`` broadcasting with
    ``landmarks_world[..., 0]`` (e.g. ``(L, 3)`` landmarks and ``(k, 1)`` pans give a
    ``(k, L)`` batch). Returns ``(z_pred (B, 2), H (B, 2, 3))`` for the broadcast batch
    shape ``B``, NaN where the landmark lies at or behind the head's image plane.
    """
    rel = world_to_robot(x, np.asarray(landmarks_world, dtype=float)[..., :2])
    X, Y = rel[..., 0], rel[..., 1]
    pan = np.asarray(pan, dtype=float)
    c, s = math.cos(x[2]), math.sin(x[2])
    cp, sp = np.cos(pan), np.sin(pan)
    hx = cp * (X - rig.xc) + sp * Y
    hy = -sp * (X - rig.xc) + cp * Y
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(hx > 0, 1.0 / hx, np.nan)
    half_b = 0.5 * rig.baseline
    # u = ou - f (hy -+ b/2) / hx  for the left (-) and right (+) camera.
    shape = hx.shape
    z_pred = np.empty(shape + (2,))
    z_pred[..., 0] = rig.ou - rig.f * (hy - half_b) * inv
    z_pred[..., 1] = rig.ou - rig.f * (hy + half_b) * inv
    # d[hx, hy]/d[x, y, theta]: d[X, Y]/d state = [[-c, -s, Y], [s, -c, -X]], rotated by pan.
    dhx = (-cp * c + sp * s, -cp * s - sp * c, cp * Y - sp * X)
    dhy = (sp * c + cp * s, sp * s - cp * c, -sp * Y - cp * X)
    b = rig.f * inv
    H = np.empty(shape + (2, 3))
    for row, a in enumerate((b * (hy - half_b) * inv, b * (hy + half_b) * inv)):
        for col in range(3):
            H[..., row, col] = a * dhx[col] - b * dhy[col]
    return z_pred, H


def stereo_h(x, rig: StereoRig, landmark_world, pan=0.0):
    """Predicted stereo pixels of a known landmark and their Jacobian.

    Args:
        x: ``(3,)`` robot pose.
        rig: the stereo rig.
        landmark_world: ``(3,)`` landmark feature point in the world (m).
        pan: head pan angle (rad), taken as exactly known.

    Returns:
        ``(z_pred (2,) = [u_l, u_r], H (2, 3))``. Both are NaN where the landmark lies at or
        behind the head's image plane (no projection exists).
    """
    x = _vec(x, 3, "x")
    lm = _vec(landmark_world, 3, "landmark_world")
    z_pred, H = stereo_h_batch(x, rig, lm, float(pan))
    if not np.all(np.isfinite(z_pred)):
        return np.full(2, np.nan), np.full((2, 3), np.nan)
    return z_pred, H


def heading_h(x):
    """Heading sensor model: ``(z_pred (1,) = [theta], H (1, 3) = [[0, 0, 1]])``."""
    x = _vec(x, 3, "x")
    return x[2:3].copy(), np.array([[0.0, 0.0, 1.0]])


def covariance_update(P, H, R):
    """Joseph-form posterior covariance with the optimal gain.

    ``K = P H^T S^-1``, ``P+ = (I - K H) P (I - K H)^T + K R K^T``: stays symmetric positive
    semi-definite under rounding. Args ``P (3, 3)``, ``H (m, 3)``, ``R (m, m)``; returns
    ``(P+ (3, 3), K (3, m), S (m, m))``.
    """
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T  # P H^T S^-1, with S and P symmetric
    IKH = np.eye(P.shape[0]) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return 0.5 * (P_new + P_new.T), K, S


def update(x, P, z, z_pred, H, R, *, angular=None, gate=None):
    """EKF measurement update with optional chi-square gating.

    Args:
        x: ``(3,)`` prior state; ``P (3, 3)`` its covariance.
        z: ``(m,)`` measurement; ``z_pred (m,)`` its prediction ``h(x)``; ``H (m, 3)`` the
            Jacobian of ``h`` at ``x``; ``R (m, m)`` the measurement noise.
        angular: optional ``(m,)`` bool, components whose residual is an angle (wrapped
            with :func:`angle_residual`).
        gate: NIS threshold (e.g. ``metrics.chi2_gate(m, 0.99)``); a measurement with a
            larger NIS is rejected and ``x, P`` come back unchanged.

    Returns:
        ``(x (3,), P (3, 3), nis)``; accepted iff ``nis <= gate`` (always when no gate).
        ``nis`` is NaN, and nothing changes, when ``z`` is not finite (an invalid
        observation); it is ``inf`` when ``z_pred`` is not finite (the state predicts no
        observation, e.g. the landmark behind the camera): that is a rejection.
    """
    x, P = _finite_state(x, P)
    z = np.atleast_1d(np.asarray(z, dtype=float))
    m = z.shape[0]
    z_pred = _vec(np.atleast_1d(z_pred), m, "z_pred")
    H = np.asarray(H, dtype=float)
    if H.shape != (m, 3):
        raise ValueError(f"H must have shape ({m}, 3), got {H.shape}")
    R = _mat(np.atleast_2d(R), m, "R")
    if not np.all(np.isfinite(z)):
        return x.copy(), P.copy(), math.nan
    if not (np.all(np.isfinite(z_pred)) and np.all(np.isfinite(H))):
        return x.copy(), P.copy(), math.inf
    y = z - z_pred
    if angular is not None:
        ang = np.asarray(angular, dtype=bool)
        y[ang] = angle_residual(z[ang], z_pred[ang])
    P_new, K, S = covariance_update(P, H, R)
    nis = float(mahalanobis2(y, S))
    if gate is not None and nis > gate:
        return x.copy(), P.copy(), nis
    x_new = x + K @ y
    x_new[2] = wrap_angle(x_new[2])
    return x_new, P_new, nis


def iterated_stereo_update(x, P, z, rig: StereoRig, landmark_world, pan, R, *, gate=None,
                           iterations=1):
    """Stereo-pixel update of an iterated EKF (Gauss-Newton on the posterior mode).

    The first iterate is the plain EKF update (:func:`update` with :func:`stereo_h` at the
    prior ``x``), and its NIS gates the measurement. Each further iterate relinearises
    ``h`` at the latest estimate ``x_i``: ``x_{i+1} = x + K_i (z - h(x_i) - H_i (x - x_i))``
    with ``K_i`` from ``H_i`` and the prior ``P``; the covariance is the Joseph form at
    the last ``H_i``. Far landmarks make ``h`` (inverse depth) strongly curved, and a
    prior far from the truth then gives a plain EKF an overconfident posterior; the
    iterations remove most of that. ``iterations=1`` is the plain EKF.

    Args: ``x (3,)``, ``P (3, 3)``, ``z (2,) = [u_l, u_r]``, ``landmark_world (3,)``,
    ``pan`` (rad), ``R (2, 2)``, ``gate`` (NIS threshold or None), ``iterations >= 1``.
    Returns ``(x (3,), P (3, 3), nis)`` as :func:`update`.
    """
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 1):
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    z_pred, H = stereo_h(x, rig, landmark_world, pan)
    x_new, P_new, nis = update(x, P, z, z_pred, H, R, gate=gate)
    if not (math.isfinite(nis) and (gate is None or nis <= gate)):
        return x_new, P_new, nis
    x0 = np.asarray(x, dtype=float)
    for _ in range(iterations - 1):
        zp, Hi = stereo_h(x_new, rig, landmark_world, pan)
        if not (np.all(np.isfinite(zp)) and np.all(np.isfinite(Hi))):
            break  # the iterate put the landmark behind the camera: keep the last one
        x_next, P_next, _ = update(x0, P, z, zp + Hi @ pose_residual(x0, x_new), Hi, R)
        step = pose_residual(x_next, x_new)
        x_new, P_new = x_next, P_next
        if np.max(np.abs(step)) < 1e-9:
            break
    return x_new, P_new, nis


def _sigma_point_update(x, P, z, rig: StereoRig, lm, pan, R, chi, wm, wc, gate):
    """Kalman update from sigma points ``chi (m, 3)`` of the prior with mean weights ``wm``
    and covariance weights ``wc`` (both ``(m,)``): ``z_hat = sum wm h(chi)``,
    ``S = sum wc dz dz^T + R``, ``P_xz = sum wc dx dz^T``, ``K = P_xz S^-1``,
    ``x+ = x + K (z - z_hat)``, ``P+ = P - K S K^T``; gated on the NIS
    ``(z - z_hat)^T S^-1 (z - z_hat)``. None where a point sees the landmark behind the
    camera (the caller falls back)."""
    zs = rig.project_world(chi, lm, pan)[:, [0, 2]]                       # (m, 2)
    if not np.all(np.isfinite(zs)):
        return None
    z_hat = wm @ zs
    dz = zs - z_hat
    dx = pose_residual(chi, x)  # the heading differences wrapped
    S = (wc[:, None] * dz).T @ dz + R
    Pxz = (wc[:, None] * dx).T @ dz
    y = z - z_hat
    nis = float(mahalanobis2(y, S))
    if gate is not None and nis > gate:
        return x.copy(), P.copy(), nis
    K = np.linalg.solve(S, Pxz.T).T
    x_new = x + K @ y
    x_new[2] = wrap_angle(x_new[2])
    P_new = P - K @ S @ K.T
    return x_new, 0.5 * (P_new + P_new.T), nis


def _prior_sqrt(x, P, z, R, landmark_world):
    """Validated ``(x, P, z, R, lm)`` and a square root ``L`` of ``P`` (None if not PD)."""
    x, P = _finite_state(x, P)
    z = _vec(z, 2, "z")
    R = _mat(R, 2, "R")
    lm = _vec(landmark_world, 3, "landmark_world")
    try:
        L = np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        L = None
    return x, P, z, R, lm, L


def unscented_stereo_update(x, P, z, rig: StereoRig, landmark_world, pan, R, *, gate=None,
                            alpha=1.0, beta=2.0, kappa=0.0):
    """Stereo-pixel update of an unscented Kalman filter (sigma points of the prior).

    The prior ``N(x, P)`` is represented by ``2n + 1`` sigma points (``n = 3``); each is
    projected (``rig.project_world``), and the predicted pixels ``z_hat``, their covariance
    ``S = P_zz + R`` and the cross-covariance ``P_xz`` come from the weighted points
    (:func:`_sigma_point_update`). The points lie along the columns of ``sqrt(P)``, one
    direction at a time, so the transform misses the *mixed* second-order terms of the pixel
    model; the dominant one is the range x heading product (the bearing of the landmark
    moves with ``theta`` and with the cross-range position divided by the uncertain range),
    and a prior wide in both makes this update nearly as overconfident as the plain EKF
    (see :func:`gauss_hermite_stereo_update`). Where a sigma point sees the landmark behind
    the camera, the iterated EKF update (:func:`iterated_stereo_update`) is used instead.

    Args and returns as :func:`iterated_stereo_update`; ``alpha, beta, kappa``: the usual
    scaling parameters (defaults give non-negative weights).
    """
    x, P, z, R, lm, L = _prior_sqrt(x, P, z, R, landmark_world)
    if not np.all(np.isfinite(z)):
        return x.copy(), P.copy(), math.nan
    n = 3
    lam = alpha ** 2 * (n + kappa) - n
    out = None
    if L is not None:
        S = math.sqrt(n + lam) * L
        chi = np.concatenate([x[None], x[None] + S.T, x[None] - S.T])     # (7, 3)
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = wm[0] + 1.0 - alpha ** 2 + beta
        out = _sigma_point_update(x, P, z, rig, lm, pan, R, chi, wm, wc, gate)
    if out is None:
        return iterated_stereo_update(x, P, z, rig, lm, pan, R, gate=gate, iterations=10)
    return out


def gauss_hermite_stereo_update(x, P, z, rig: StereoRig, landmark_world, pan, R, *, gate=None,
                                n_nodes=3):
    """Stereo-pixel update of a Gauss-Hermite Kalman filter (the default of
    :class:`EKFTracker`).

    The prior ``N(x, P)`` is represented by the tensor-product Gauss-Hermite rule,
    ``x + L t`` with ``L L^T = P`` and ``t`` on the ``n_nodes^3`` grid (27 points for 3
    nodes: ``0, +-sqrt(3)`` per axis, the cross points included), and the moments ``z_hat``,
    ``S`` and ``P_xz`` are the rule's weighted sums (:func:`_sigma_point_update`). The rule
    integrates every polynomial of degree <= 5 in each coordinate exactly, so it keeps the
    mixed terms the plain, iterated and unscented updates drop, above all the range x
    heading product: with a prior 10 cm x 6 cm x 60 mrad at 1 m, one update leaves the plain
    EKF and UKF with a mean NEES of ~10 over Monte Carlo draws of truth and measurement, the
    IEKF ~5, this one ~2.9 (``tests/test_ekf.py``). Where a point sees the landmark behind
    the camera, :func:`iterated_stereo_update` is used instead.

    Args and returns as :func:`iterated_stereo_update`; ``n_nodes >= 2`` per axis.
    """
    if not (isinstance(n_nodes, (int, np.integer)) and n_nodes >= 2):
        raise ValueError(f"n_nodes must be an integer >= 2, got {n_nodes!r}")
    x, P, z, R, lm, L = _prior_sqrt(x, P, z, R, landmark_world)
    if not np.all(np.isfinite(z)):
        return x.copy(), P.copy(), math.nan
    out = None
    if L is not None:
        t, w = gauss_hermite_rule(int(n_nodes), 3)
        out = _sigma_point_update(x, P, z, rig, lm, pan, R, x + t @ L.T, w, w, gate)
    if out is None:
        return iterated_stereo_update(x, P, z, rig, lm, pan, R, gate=gate, iterations=10)
    return out


def iplf_stereo_update(x, P, z, rig: StereoRig, landmark_world, pan, R, *, gate=None,
                       iterations=3, n_nodes=3):
    """Stereo-pixel update by iterated posterior linearisation (IPLF; Garcia-Fernandez,
    Svensson, Morelande & Sarkka 2015) with the Gauss-Hermite rule.

    Iteration ``i`` linearises ``h`` statistically around the current posterior
    ``N(x_i, P_i)``: from the rule's points (as :func:`gauss_hermite_stereo_update`),
    ``z_i = E h``, ``A = Psi^T P_i^-1`` (``Psi = cov(x, h)``) and the linearisation error
    ``Omega = cov(h) - A P_i A^T``; then a Kalman update of the *prior* ``(x, P)`` with
    ``z ~ z_i + A (x - x_i) + N(0, Omega + R)``. The first iterate (``x_0 = x``) is the
    Gauss-Hermite update, and its NIS gates the measurement; later ones regress where the
    posterior puts its mass, which matters where the prior is wide against the curvature
    of ``h`` (a far landmark's small disparity). A point behind the camera stops the
    iterations (the last iterate stays). Args and returns as
    :func:`gauss_hermite_stereo_update`; ``iterations >= 1``.
    """
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 1):
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    x_new, P_new, nis = gauss_hermite_stereo_update(x, P, z, rig, landmark_world, pan, R,
                                                    gate=gate, n_nodes=n_nodes)
    if not (math.isfinite(nis) and (gate is None or nis <= gate)):
        return x_new, P_new, nis
    x0, P0 = _finite_state(x, P)
    z = _vec(z, 2, "z")
    R = _mat(R, 2, "R")
    lm = _vec(landmark_world, 3, "landmark_world")
    t, w = gauss_hermite_rule(int(n_nodes), 3)
    for _ in range(iterations - 1):
        try:
            L = np.linalg.cholesky(P_new)
        except np.linalg.LinAlgError:
            break
        chi = x_new + t @ L.T
        zs = rig.project_world(chi, lm, pan)[:, [0, 2]]
        if not np.all(np.isfinite(zs)):
            break
        z_i = w @ zs
        dz = zs - z_i
        dx = pose_residual(chi, x_new)
        A = np.linalg.solve(P_new, (w[:, None] * dx).T @ dz).T           # (2, 3)
        Omega = (w[:, None] * dz).T @ dz - A @ P_new @ A.T
        P_next, K, S = covariance_update(P0, A, 0.5 * (Omega + Omega.T) + R)
        y = z - z_i - A @ pose_residual(x0, x_new)
        x_next = x0 + K @ y
        x_next[2] = wrap_angle(x_next[2])
        step = pose_residual(x_next, x_new)
        x_new, P_new = x_next, P_next
        if np.max(np.abs(step)) < 1e-9:
            break
    return x_new, P_new, nis


# --- the stateful tracker --------------------------------------------------------------
def _landmark_table(landmarks) -> dict[str, np.ndarray]:
    """``name -> (3,)`` world position from a mapping of positions or of objects with
    ``.position`` (e.g. ``sim`` landmarks)."""
    if not isinstance(landmarks, Mapping) or len(landmarks) == 0:
        raise ValueError("landmarks must be a non-empty mapping name -> world position (3,)")
    table = {}
    for name, val in landmarks.items():
        pos = np.asarray(getattr(val, "position", val), dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"landmarks[{name!r}] must be a finite (3,) world position")
        table[name] = pos
    return table


@dataclass(frozen=True)
class StepReport:
    """What one :meth:`EKFTracker.step` did: landmark names whose update was accepted or
    gated out, whether the heading was accepted (None: no heading given), and whether the
    track was (re-)initialised from a global fix."""

    accepted: tuple[str, ...]
    rejected: tuple[str, ...]
    heading_accepted: bool | None
    initialized: bool
    reinitialized: bool


class EKFTracker:
    """EKF pose tracker: initialised from a global fix, fed odometry, stereo pixels and heading.

    Attributes:
        x: ``(3,)`` pose estimate, ``P``: ``(3, 3)`` covariance (None before initialisation).
        n_landmark_accepted, n_landmark_rejected: landmark updates passed / gated out.
        n_heading_accepted, n_heading_rejected: the same for the heading sensor.
        n_reinit: kidnapped-robot re-initialisations.
        consecutive_rejected: gated-out landmark updates since the last accepted one.

    Landmark updates: ``update`` (one of :data:`UPDATES`; default ``"gauss_hermite"``, see
    the module docstring); ``"iterated"`` takes up to ``iterations`` Gauss-Newton steps (1
    is the plain EKF). ``propagation`` is the covariance rule of the tracker's own global
    fixes (:meth:`global_fix`; :data:`localization.globalfix.PROPAGATIONS`).

    Gating: ``gate_prob = 0.999`` (NIS gate of each landmark and heading update). A gate
    rejects the largest innovations, which are most often those of a track that is already
    off, so it keeps such a track off for longer: at 0.99 the near-linear case (sigma_u^2 =
    0.01 px^2, sigma_theta^2 = 1e-6 rad^2) lost ~1.5 points of NEES gate coverage against
    no gate; 0.999 still rejects a wrong detection a few pixels off.

    Re-initialisation rule (:meth:`maybe_reinitialize`): when at least ``reinit_after``
    consecutive landmark updates were gated out (no accepted one in between) *and* a valid
    global fix disagrees with the track, ``d^T (P + P_fix)^-1 d > chi2.ppf(reinit_prob, 3)``
    with ``d = pose_residual(fix, x)``, the track is replaced by the fix. The defaults
    (5 rejections, 99.9 %) are conservative because a track's errors are correlated in time:
    with 3 and 99 % a correct track was re-initialised about once per 100 runs of 200 steps
    in the synthetic test, whereas a kidnapped robot fails every update and is caught in
    ``reinit_after`` steps either way.

    Initialisation (``init_inflation``, default 3): the track starts from a global fix with
    the fix's covariance times ``init_inflation``. One fix is one stereo measurement and one
    heading reading: its error has heavier tails than its Gaussian covariance (the range is
    ``f b / d`` of a small disparity, and a 3-sigma heading reading moves the whole pose), and
    a track started beyond its gate needs many steps to come back along the weakly observed
    direction (a rotation about the one landmark in view, which only the heading sensor pins
    down). In the paper's 25 synthetic trials (seed 0) one first fix had NEES 24 (a 40 cm
    range error at 1.3 m, 3 sigma) and its track took 17 steps to enter the 95 % gate; with
    the covariance times 3 it took 2, and the gate coverage of all steps rose from 93.1 to
    94.2 % (the later updates soon outweigh the loose start; RMSE 0.054 -> 0.058 m).

    Pixel noise of a landmark update (``pixel_noise``): ``"constant"`` (default)
    ``R = sigma_u2 I``; ``"detection"``: each detection's own ``(u_l, u_r)`` covariance
    (:func:`detection_R`, ``sigma_u2 I`` for a detection without ``cov``). Either is
    inflated for the lag-1 correlation ``pixel_corr`` (default 0) of the pixel errors:
    rendered pixel errors of a landmark are correlated from one step to the next (nearly the
    same view, nearly the same error), and a white-noise filter would count them as
    independent. ``pixel_decay`` (``phi``, in ``[pixel_corr, 1)``): the correlation at lag
    ``k`` is ``pixel_corr phi^(k-1)`` (a white part and a slowly changing one); None (default):
    AR(1), ``phi = pixel_corr`` (:func:`memory_correlation_factor`). ``pixel_memory="gain"``
    (default): :func:`correlated_R`, the variance
    factor of an exponentially weighted mean whose weight ``1 - gain`` is the update's own
    (from the prior ``H P H^T`` at the track); ``"infinite"``: the constant
    :func:`correlation_factor` ``(1 + rho) / (1 - rho)``, the limit of a filter that never
    forgets. With process noise the filter forgets, and the constant factor made the rendered
    tracks (rho = 0.65, seed 0) too conservative: 97.7 % of steps in the 95 % NEES gate,
    mean NEES 2.0 (rendered_modelled/ekf).
    """

    def __init__(self, rig: StereoRig, landmarks, *, sigma_u2=SIGMA_U2_PAPER,
                 sigma_theta2=SIGMA_THETA2_FIG3, sigma_v=ODOMETRY_SIGMA_V,
                 sigma_omega=ODOMETRY_SIGMA_OMEGA,
                 floor_rate=1e-6, gate_prob=0.999, reinit_after=5, reinit_prob=0.999,
                 iterations=10, update="gauss_hermite", propagation="gauss_hermite",
                 init_inflation=3.0, pixel_noise="constant",
                 pixel_corr=0.0, pixel_memory="gain", pixel_decay=None):
        if not isinstance(rig, StereoRig):
            raise ValueError(f"rig must be a StereoRig, got {type(rig).__name__}")
        for name, val in (("sigma_u2", sigma_u2), ("sigma_theta2", sigma_theta2)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a finite variance > 0, got {val}")
        for name, val in (("sigma_v", sigma_v), ("sigma_omega", sigma_omega),
                          ("floor_rate", floor_rate)):  # else only the first predict() says so
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {val}")
        if not (isinstance(reinit_after, (int, np.integer)) and reinit_after >= 1):
            raise ValueError(f"reinit_after must be an integer >= 1, got {reinit_after!r}")
        self.rig = rig
        self.landmarks = _landmark_table(landmarks)
        self.sigma_u2 = float(sigma_u2)
        self.sigma_theta2 = float(sigma_theta2)
        self.sigma_v = float(sigma_v)
        self.sigma_omega = float(sigma_omega)
        self.floor_rate = float(floor_rate)
        self.gate_prob = float(gate_prob)
        self.gate_stereo = chi2_gate(2, gate_prob)
        self.gate_heading = chi2_gate(1, gate_prob)
        self.gate_reinit = chi2_gate(3, reinit_prob)
        self.reinit_after = int(reinit_after)
        if not (isinstance(iterations, (int, np.integer)) and iterations >= 1):
            raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
        self.iterations = int(iterations)
        if update not in UPDATES:
            raise ValueError(f"update must be one of {UPDATES}, got {update!r}")
        self.update = update
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        self.propagation = propagation
        if not (math.isfinite(init_inflation) and init_inflation >= 1):
            raise ValueError(f"init_inflation must be a finite number >= 1, got {init_inflation!r}")
        self.init_inflation = float(init_inflation)
        if pixel_noise not in PIXEL_NOISE:
            raise ValueError(f"pixel_noise must be one of {PIXEL_NOISE}, got {pixel_noise!r}")
        self.pixel_noise = pixel_noise
        self.pixel_corr = float(pixel_corr)
        # validates pixel_corr and pixel_decay
        self.pixel_factor = correlation_factor(pixel_corr, pixel_decay)
        self.pixel_decay = None if pixel_decay is None else float(pixel_decay)
        if pixel_memory not in PIXEL_MEMORY:
            raise ValueError(f"pixel_memory must be one of {PIXEL_MEMORY}, got {pixel_memory!r}")
        self.pixel_memory = pixel_memory
        self.reset()

    def reset(self) -> None:
        """Forget the track and zero the counters (a new episode)."""
        self.x = None
        self.P = None
        self.n_landmark_accepted = 0
        self.n_landmark_rejected = 0
        self.n_heading_accepted = 0
        self.n_heading_rejected = 0
        self.n_reinit = 0
        self.consecutive_rejected = 0
        self.last_nis = {}

    @property
    def initialized(self) -> bool:
        return self.x is not None

    @property
    def estimate(self) -> PoseEstimate:
        """The track as a PoseEstimate (``mean (3,)``, ``cov (3, 3)``; invalid before
        initialisation), e.g. for :func:`localization.metrics.nees`."""
        if self.x is None:
            return PoseEstimate(np.full(3, np.nan), np.full((3, 3), np.nan), np.array(False))
        return PoseEstimate(self.x.copy(), self.P.copy(), np.array(True))

    def initialize(self, estimate=None, *, mean=None, cov=None):
        """Start (or restart) the track from a valid :class:`PoseEstimate` (a global fix),
        or from explicit ``mean (3,)`` and ``cov (3, 3)``."""
        if estimate is not None:
            if not bool(np.all(estimate.valid)):
                raise ValueError("estimate: cannot initialise from an invalid PoseEstimate")
            mean, cov = estimate.mean, estimate.cov
        if mean is None or cov is None:
            raise ValueError("initialize needs a PoseEstimate or both mean and cov")
        x, P = _finite_state(mean, cov)
        if np.any(np.linalg.eigvalsh(0.5 * (P + P.T)) <= 0):
            raise ValueError("cov must be symmetric positive definite")
        self.x = x.copy()
        self.x[2] = wrap_angle(self.x[2])
        self.P = 0.5 * (P + P.T)
        self.consecutive_rejected = 0

    def _start(self, fix) -> None:
        """(Re-)initialise from a global fix, its covariance times ``init_inflation``."""
        self.initialize(mean=fix.mean, cov=self.init_inflation * np.asarray(fix.cov, float))

    def _require_init(self):
        if self.x is None:
            raise ValueError("tracker is not initialised: call initialize(fix) first")

    def predict(self, u, dt):
        """Propagate with odometry ``u`` (``(2,)`` or ``(3,)``, see :func:`motion_model`)
        over ``dt`` seconds."""
        self._require_init()
        Q = odometry_Q(self.x, u, dt, self.sigma_v, self.sigma_omega, self.floor_rate)
        self.x, self.P = predict(self.x, self.P, u, dt, Q)

    def pixel_R(self, det) -> np.ndarray:
        """The white-noise ``R (2, 2)`` of detection ``det`` (``pixel_noise``, see the class
        docstring); :meth:`update_landmark` inflates it for ``pixel_corr``."""
        return (detection_R(det, self.sigma_u2) if self.pixel_noise == "detection"
                else self.sigma_u2 * np.eye(2))

    def correlated_R(self, name, R, pan=0.0) -> np.ndarray:
        """``R`` inflated for the pixel errors' time correlation (``pixel_corr``,
        ``pixel_decay``, ``pixel_memory``) at the current prior, for landmark ``name`` seen
        at ``pan``."""
        if self.pixel_corr == 0.0:
            return R
        if self.pixel_memory == "gain":
            _, H = stereo_h(self.x, self.rig, self.landmarks[name], pan)
            if np.all(np.isfinite(H)):
                return correlated_R(R, H @ self.P @ H.T, self.pixel_corr, self.pixel_decay)
        return self.pixel_factor * R  # infinite memory (or no projection: the upper bound)

    def update_landmark(self, name, ul, ur, pan=0.0, R=None) -> bool:
        """Fuse landmark ``name``'s stereo pixels; False (and counted) if gated out.

        ``R (2, 2)``: their white noise (None: ``pixel_R`` of a detection without ``cov``),
        inflated by :meth:`correlated_R`. A non-finite pixel pair is ignored (returns False,
        not counted)."""
        self._require_init()
        if name not in self.landmarks:
            raise ValueError(f"unknown landmark {name!r}; known: {sorted(self.landmarks)}")
        R = self.pixel_R(None) if R is None else _mat(R, 2, "R")
        R = self.correlated_R(name, R, pan)
        args = (self.x, self.P, [ul, ur], self.rig, self.landmarks[name], pan, R)
        if self.update == "gauss_hermite":
            self.x, self.P, nis = gauss_hermite_stereo_update(*args, gate=self.gate_stereo)
        elif self.update == "unscented":
            self.x, self.P, nis = unscented_stereo_update(*args, gate=self.gate_stereo)
        elif self.update == "iplf":
            self.x, self.P, nis = iplf_stereo_update(*args, gate=self.gate_stereo)
        else:
            self.x, self.P, nis = iterated_stereo_update(*args, gate=self.gate_stereo,
                                                         iterations=self.iterations)
        self.last_nis[name] = nis
        if math.isnan(nis):
            return False
        if nis <= self.gate_stereo:
            self.n_landmark_accepted += 1
            self.consecutive_rejected = 0
            return True
        self.n_landmark_rejected += 1
        self.consecutive_rejected += 1
        return False

    def update_heading(self, theta_meas) -> bool:
        """Fuse an absolute heading measurement (rad); False (and counted) if gated out."""
        self._require_init()
        z_pred, H = heading_h(self.x)
        self.x, self.P, nis = update(self.x, self.P, [theta_meas], z_pred, H,
                                     [[self.sigma_theta2]], angular=[True],
                                     gate=self.gate_heading)
        self.last_nis["heading"] = nis
        if math.isnan(nis):
            return False
        ok = nis <= self.gate_heading
        if ok:
            self.n_heading_accepted += 1
        else:
            self.n_heading_rejected += 1
        return ok

    def fix_disagrees(self, fix) -> bool:
        """True when a valid fix's pose is outside the track's chi-square gate (3 dof)."""
        self._require_init()
        if fix is None or not bool(np.all(fix.valid)):
            return False
        d = pose_residual(np.asarray(fix.mean, dtype=float), self.x)
        return float(mahalanobis2(d, self.P + np.asarray(fix.cov, dtype=float))) > self.gate_reinit

    def maybe_reinitialize(self, fix) -> bool:
        """Apply the kidnapped-robot rule (see the class docstring); True if re-initialised."""
        if self.consecutive_rejected >= self.reinit_after and self.fix_disagrees(fix):
            self._start(fix)
            self.n_reinit += 1
            return True
        return False

    def global_fix(self, detections, heading=None, pan=0.0) -> Fix:
        """The global fix of this step's observations alone, with this tracker's noise
        model: :func:`localization.globalfix.global_fix` (single-landmark poses, eqs. 2-4,
        when a ``heading`` is given; two-landmark poses, eqs. 5-7, of every pair; smallest
        position-covariance trace wins). ``Fix.none()`` when no candidate is valid."""
        return global_fix(self.rig, detections, self.landmarks, heading, pan,
                          sigma_u2=self.sigma_u2, sigma_theta2=self.sigma_theta2,
                          propagation=self.propagation)

    def step(self, u, dt, detections, pan=0.0, heading=None, fix=None) -> StepReport:
        """One loop iteration: initialise if needed, predict, update, maybe re-initialise.

        Args:
            u: odometry over the interval that just ended, ``(2,)`` ``[v, omega]`` or
                ``(3,)`` ``[v_x, v_y, omega]`` (see :func:`motion_model`); ``dt`` (s).
            detections: mapping landmark name -> Detection (``.ul``, ``.ur``) or ``(u_l, u_r)``
                pair, taken with head pan ``pan`` at the end of the interval.
            heading: absolute heading measurement (rad) or None.
            fix: a :class:`PoseEstimate` or :class:`~localization.globalfix.Fix` from this
                step's observations (any estimator's);
                None: :meth:`global_fix` of this step, computed only when needed. It
                initialises an uninitialised tracker and drives re-initialisation; the
                observations themselves are *not* fused again after a (re-)initialisation.
                Each detection's noise:
                :meth:`pixel_R`.
        """
        if not self.initialized:
            fix = self.global_fix(detections, heading, pan) if fix is None else fix
            if fix is not None and bool(np.all(fix.valid)):
                self._start(fix)
                return StepReport((), (), None, True, False)
            return StepReport((), (), None, False, False)
        self.predict(u, dt)
        accepted, rejected = [], []
        for name, det in detections.items():
            ul, ur = detection_pixels(det)
            ok = self.update_landmark(name, ul, ur, pan, self.pixel_R(det))
            if ok:
                accepted.append(name)
            elif not math.isnan(self.last_nis[name]):
                rejected.append(name)
        heading_ok = None if heading is None else self.update_heading(heading)
        reinit = False
        if self.consecutive_rejected >= self.reinit_after:
            fix = self.global_fix(detections, heading, pan) if fix is None else fix
            reinit = self.maybe_reinitialize(fix)
        return StepReport(tuple(accepted), tuple(rejected), heading_ok, False, reinit)
