"""Estimation in the paper's experiment: the snapshot estimators and the EKF track per run.

*single* uses the seen landmark with the largest disparity (the nearest, as the robot
judges it) and the measured heading (paper eqs. 2-4); *two* uses the two seen landmarks
with the largest disparities (eqs. 5-7); both vectorised over all steps. *ekf* runs the
robot's own loop, :class:`localization.pipeline.LocalizationPipeline` with an
:class:`localization.ekf.EKFTracker`, step by step through each trial of the *single*
method's observations (the same loop the environment runs).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from localization import pose_residual
from localization.ekf import EKFTracker
from localization.pipeline import LocalizationPipeline

from .keys import AXES
from .observation import Observations
from .pointing import landmark_bearings


@dataclass
class Estimates:
    """Pose estimates of one run, aligned with its Observations.

    Attributes:
        method: ``single``, ``two`` or ``ekf``.
        mean: estimated pose ``(n, 3)`` (NaN where none).
        cov: ``(n, 3, 3)``; valid: ``(n,)`` an estimate was made.
        err: ``(n, k)`` error against the truth on the method's axes (:data:`AXES`).
        err_cov: ``(n, k, k)`` the matching covariance block.
        range: ``(n,)`` true range (m) of the landmark used (two: the farther).
        used: ``(n, 2)`` landmark indices used (-1: none).
        obs: the Observations.
    """

    method: str
    mean: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    err: np.ndarray
    err_cov: np.ndarray
    range: np.ndarray
    used: np.ndarray
    obs: Observations


def choose_landmarks(pixels, k):
    """The ``k`` seen landmarks with the largest measured disparity, per step.

    ``pixels (n, L, 4)`` (NaN where unseen) -> ``(idx (n, k) int, ok (n,) bool)``; ``ok``
    is False where fewer than ``k`` were seen. Landmarks are ordered by disparity.
    """
    disp = pixels[..., 0] - pixels[..., 2]
    key = np.where(np.isfinite(disp), disp, -np.inf)
    idx = np.argsort(-key, axis=1, kind="stable")[:, :k]
    ok = np.isfinite(np.take_along_axis(key, idx, axis=1)).all(axis=1)
    return idx, ok


def estimator_call(obs: Observations, method: str, rig, landmarks, *, sigma_u2: float | None,
                   sigma_theta2: float):
    """The estimator call for every step where ``method`` has the landmarks it needs.

    ``sigma_u2=None``: each detection's own ``(u_l, u_r)`` covariance (``obs.pixel_cov``, the
    vision's noise model) instead of one constant; first-order only.

    Returns ``(rows (m,), used (n, 2), estimator, args, kwargs)``: calling
    ``estimator(*args, **kwargs)`` gives the estimates of steps ``rows``; with a constant
    ``sigma_u2`` the same call works with ``localization.propagation.unscented`` /
    ``monte_carlo``.
    """
    import localization

    n = len(obs.poses)
    k = 1 if method == "single" else 2
    idx, ok = choose_landmarks(obs.pixels, k)
    rows = np.flatnonzero(ok)
    px = obs.pixels[rows[:, None], idx[ok]]            # (m, k, 4)
    lm = np.asarray(landmarks)[idx[ok]][..., :2]       # (m, k, 2)
    used = np.full((n, 2), -1)
    used[ok, :k] = idx[ok]
    if sigma_u2 is None:
        cov = obs.pixel_cov[rows[:, None], idx[ok]]     # (m, k, 2, 2)
        noise = ({"pixel_cov": cov[:, 0]} if method == "single"
                 else {"pixel_cov1": cov[:, 0], "pixel_cov2": cov[:, 1]})
    else:
        noise = {"sigma_u2": sigma_u2}
    if method == "single":
        fn = localization.single_landmark_pose
        args = (rig, px[:, 0, 0], px[:, 0, 2], obs.heading[rows], lm[:, 0])
        kwargs = dict(**noise, sigma_theta2=sigma_theta2, pan=obs.pan[rows])
    else:
        fn = localization.two_landmark_pose
        args = (rig, px[:, 0, 0], px[:, 0, 2], px[:, 1, 0], px[:, 1, 2], lm[:, 0], lm[:, 1])
        kwargs = dict(**noise, pan=obs.pan[rows])
    return rows, used, fn, args, kwargs


def estimate(obs: Observations, method: str, rig, landmarks, *, sigma_u2: float | None,
             sigma_theta2: float) -> Estimates:
    """Run the ``method`` estimator on every step of ``obs`` (vectorised)."""
    n = len(obs.poses)
    rows, used, fn, args, kwargs = estimator_call(obs, method, rig, landmarks, sigma_u2=sigma_u2,
                                                  sigma_theta2=sigma_theta2)
    mean = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    valid = np.zeros(n, bool)
    if len(rows):
        e = fn(*args, **kwargs)
        mean[rows], cov[rows], valid[rows] = e.mean, e.cov, e.valid
    used[~valid] = -1
    # Range: of the landmarks used, else of the head's target.
    ref = np.where(valid[:, None], used, obs.target)
    _, ranges = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    r = np.where(ref >= 0, np.take_along_axis(ranges, np.maximum(ref, 0), axis=1), -np.inf)
    ax = len(AXES[method])
    err = pose_residual(mean, obs.poses)[:, :ax]
    return Estimates(method, mean, cov, valid, err, cov[:, :ax, :ax], r.max(axis=1), used, obs)


def track(obs: Observations, rig, landmarks, names, *, sigma_u2: float, sigma_theta2: float,
          sigma_v: float, sigma_omega: float, dt: float,
          propagation: str = "first_order", update: str = "iterated") -> Estimates:
    """Run the localization pipeline with an EKF through every trial of ``obs`` (method
    ``ekf``; a fresh track per trial).

    Each step: :meth:`LocalizationPipeline.step` with the seen landmarks' ``(u_l, u_r)``,
    ``obs.heading``, ``obs.pan`` and ``obs.odometry`` (initialisation from the global fix,
    prediction, gated updates, re-initialisation). The estimate of a step is the track after
    its update (none before the first valid global fix). ``used`` holds up to two of the
    landmarks fused in the step (-1: none); the range is the head's target's.
    """
    names = list(names)
    table = dict(zip(names, np.asarray(landmarks, dtype=float)))
    pipeline = LocalizationPipeline(
        rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2, propagation=propagation,
        tracker=EKFTracker(rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                           sigma_v=sigma_v, sigma_omega=sigma_omega, update=update))
    n = len(obs.poses)
    mean = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    used = np.full((n, 2), -1)
    seen = np.isfinite(obs.pixels[..., [0, 2]]).all(axis=-1)
    for k in range(n):
        if k == 0 or obs.trial[k] != obs.trial[k - 1]:
            pipeline.reset()
        px = obs.pixels[k]
        dets = {names[i]: (px[i, 0], px[i, 2]) for i in np.flatnonzero(seen[k])}
        u = obs.odometry[k]
        pipeline.step(dets, float(obs.heading[k]), float(obs.pan[k]),
                      u if np.all(np.isfinite(u)) else None, dt)
        trk = pipeline.track
        if trk.valid:
            mean[k], cov[k] = trk.mean, trk.cov
        acc = [names.index(a) for a in pipeline.last_report.accepted][:2]
        used[k, :len(acc)] = acc
    valid = np.isfinite(mean[:, 0])
    _, ranges = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    tgt = obs.target[:, 0]
    r = np.where(tgt >= 0, np.take_along_axis(ranges, np.maximum(tgt, 0)[:, None], 1)[:, 0],
                 np.nan)
    err = pose_residual(mean, obs.poses)
    return Estimates("ekf", mean, cov, valid, err, cov, r, used, obs)
