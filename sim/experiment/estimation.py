"""Estimation in the paper's experiment: the snapshot estimators and the EKF track per run.

*single* uses the seen landmark with the largest disparity (the nearest, as the robot
judges it) and the measured heading (paper eqs. 2-4); *two* uses the two seen landmarks
with the largest disparities (eqs. 5-7); both vectorised over all steps. *ekf* runs the
robot's own loop, :class:`localization.pipeline.LocalizationPipeline` with an
:class:`localization.ekf.EKFTracker`, step by step through each trial of the *single*
method's observations (the same loop the environment runs). *ekf_active*
(:func:`track_active`) runs the same loop, but the head is pointed by
:func:`localization.active.best_pan` on the robot's own predicted track, so each step is
observed anew through the mode's sensor at the pan the robot chose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from localization import angle_residual, pose_residual
from localization.active import best_pan
from localization.ekf import EKFTracker, odometry_Q, predict
from localization.motion import odometry_from_poses
from localization.pixelnoise import frame_cross_cov
from localization.pipeline import LocalizationPipeline

from ..sensors import RenderedStereoSensor, SyntheticStereoSensor
from .keys import AXES
from .observation import Observations, map_trials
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
    vision's noise model) instead of one constant, and for two landmarks their
    cross-covariance in the frame (``obs.frame_corr``, the noise model's frame term).

    Returns ``(rows (m,), used (n, 2), estimator, args, kwargs)``: calling
    ``estimator(*args, **kwargs)`` gives the estimates of steps ``rows``; the same call works
    with ``localization.propagation.unscented`` / ``gauss_hermite`` / ``monte_carlo``.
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
        kappa = obs.frame_corr[rows]
        if method != "single" and np.any(kappa != 0):
            noise["pixel_cov12"] = frame_cross_cov(cov[:, 0], cov[:, 1], kappa)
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


class _Pixels(NamedTuple):
    """A detection as the pipeline reads it: ``(u_l, u_r)`` and a ``(4, 4)`` covariance over
    ``(u_l, v_l, u_r, v_r)`` like ``Detection.cov`` (None: not reported)."""

    ul: float
    ur: float
    cov: np.ndarray | None = None


def _detection_cov(c2) -> np.ndarray | None:
    """``Detection.cov`` layout from an observation's ``(2, 2)`` ``(u_l, u_r)`` block (None
    where not finite); the ``v`` variances, which no estimator uses, copy the ``u`` ones."""
    if not np.all(np.isfinite(c2)):
        return None
    cov = np.diag([c2[0, 0], c2[0, 0], c2[1, 1], c2[1, 1]])
    cov[np.ix_([0, 2], [0, 2])] = c2
    return cov


def _pipeline(rig, table, *, sigma_u2, sigma_theta2, sigma_v, sigma_omega, propagation,
              update, pixel_noise="constant", pixel_corr=0.0, pixel_memory="gain",
              pixel_decay=None) -> LocalizationPipeline:
    return LocalizationPipeline(
        rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2, propagation=propagation,
        tracker=EKFTracker(rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                           sigma_v=sigma_v, sigma_omega=sigma_omega, update=update,
                           propagation=propagation, pixel_noise=pixel_noise,
                           pixel_corr=pixel_corr, pixel_memory=pixel_memory,
                           pixel_decay=pixel_decay))


def track(obs: Observations, rig, landmarks, names, *, sigma_u2: float, sigma_theta2: float,
          sigma_v: float, sigma_omega: float, dt: float,
          propagation: str = "gauss_hermite", update: str = "gauss_hermite",
          pixel_noise: str = "constant", pixel_corr: float = 0.0,
          pixel_memory: str = "gain", pixel_decay: float | None = None) -> Estimates:
    """Run the localization pipeline with an EKF through every trial of ``obs`` (method
    ``ekf``; a fresh track per trial).

    ``pixel_noise``: ``"constant"`` (``sigma_u2 I``) or ``"detection"`` (each detection's
    ``obs.pixel_cov``, ``sigma_u2 I`` where it has none, and for the pair fixes the frame term
    ``obs.frame_corr``), inflated for the lag-1 correlation ``pixel_corr`` (decaying by
    ``pixel_decay`` per step after it; None: AR(1)) by the rule ``pixel_memory``
    (:class:`localization.ekf.EKFTracker`).

    Each step: :meth:`LocalizationPipeline.step` with the seen landmarks' ``(u_l, u_r)``,
    ``obs.heading``, ``obs.pan`` and ``obs.odometry`` (initialisation from the global fix,
    prediction, gated updates, re-initialisation). The estimate of a step is the track after
    its update (none before the first valid global fix). ``used`` holds up to two of the
    landmarks fused in the step (-1: none); the range is the head's target's.
    """
    names = list(names)
    table = dict(zip(names, np.asarray(landmarks, dtype=float)))
    pipeline = _pipeline(rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                         sigma_v=sigma_v, sigma_omega=sigma_omega, propagation=propagation,
                         update=update, pixel_noise=pixel_noise, pixel_corr=pixel_corr,
                         pixel_decay=pixel_decay,
                         pixel_memory=pixel_memory)
    n = len(obs.poses)
    mean = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    used = np.full((n, 2), -1)
    seen = np.isfinite(obs.pixels[..., [0, 2]]).all(axis=-1)
    for k in range(n):
        if k == 0 or obs.trial[k] != obs.trial[k - 1]:
            pipeline.reset()
        px, pc = obs.pixels[k], obs.pixel_cov[k]
        # A constant-noise run hands over no covariance, so its global fixes assume sigma_u2 too.
        dets = {names[i]: _Pixels(px[i, 0], px[i, 2], _detection_cov(pc[i])
                                  if pixel_noise == "detection" else None)
                for i in np.flatnonzero(seen[k])}
        # The pair fixes take the frame term the sensor reported with these covariances.
        pipeline.frame_corr = float(obs.frame_corr[k]) if pixel_noise == "detection" else 0.0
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


def _active_task(job, scene) -> dict:
    """:func:`_active_trial` as a :func:`~sim.experiment.observation.map_trials` task."""
    return _active_trial((*job, scene))


def _active_trial(args) -> dict:
    """One trial of :func:`track_active` (top level, so that a worker process can run it).

    ``args = (cfg, mode, sigma_u2, sl (the trial's Observations), seed_seq, scene)``;
    ``scene`` is None in a worker (it makes and closes its own for the rendered mode).
    Returns the per-step arrays of the run.
    """
    cfg, mode, sigma_u2, sl, seed_seq, scene = args
    rig = cfg.scene.make_rig()
    specs = cfg.scene.landmarks
    names = [spec.name for spec in specs]
    lm = cfg.scene.landmark_positions()
    own_scene = mode == "rendered" and scene is None
    if own_scene:
        from ..scene import SoccerScene
        scene = SoccerScene(cfg.scene)
    believed = cfg.estimator_rig()  # the robot's detector, planner and EKF (calibrated)
    sensor = (RenderedStereoSensor(scene, cfg.detect, rig=believed) if mode == "rendered"
              else SyntheticStereoSensor(rig, specs, cfg.sigma_u2, cfg.border_margin_px))
    pipeline = _pipeline(believed, dict(zip(names, lm)), sigma_u2=sigma_u2,
                         sigma_theta2=cfg.sigma_theta2, sigma_v=cfg.odometry_sigma_v,
                         sigma_omega=cfg.odometry_sigma_omega, propagation="gauss_hermite",
                         update="gauss_hermite")
    tracker = pipeline.tracker
    rng = np.random.default_rng(seed_seq)
    limit = math.radians(cfg.scene.pan_limit_deg)
    # The vision drops blobs the image border cuts: the planner counts a landmark only with
    # its image radius at 0.5 m (and 2 px) clear of the border, as the env's active policy.
    margin = max(cfg.border_margin_px, believed.f * max(s.radius for s in specs) / 0.5 + 2.0)
    dt = cfg.odometry_dt
    poses = sl.poses
    n = len(poses)
    vel = np.zeros((n, 3))
    if n > 1:  # the true motion during each exposure (the first step: the first interval)
        vel[1:] = odometry_from_poses(poses[:-1], poses[1:], dt)
        vel[0] = vel[1]
    out = {k: np.full(shape, np.nan) for k, shape in
           (("mean", (n, 3)), ("cov", (n, 3, 3)), ("pan", (n,)), ("pixels", (n, len(names), 4)))}
    out["used"] = np.full((n, 2), -1)
    try:
        for k in range(n):
            u = sl.odometry[k]
            u = u if np.all(np.isfinite(u)) else None
            if tracker.initialized and u is not None:
                # Plan on the predicted track; the pipeline's step predicts again (pure).
                Q = odometry_Q(tracker.x, u, dt, tracker.sigma_v, tracker.sigma_omega,
                               tracker.floor_rate)
                x_pred, P_pred = predict(tracker.x, tracker.P, u, dt, Q)
                pan = best_pan(x_pred, P_pred, believed, lm, out["pan"][k - 1], limit,
                               sigma_u2=sigma_u2, border_margin_px=margin)
            else:  # no track yet: the first view is the nearest-landmark run's
                pan = float(sl.pan[k])
            out["pan"][k] = pan
            rate = 0.0 if k == 0 else float(angle_residual(pan, out["pan"][k - 1])) / dt
            motion = np.r_[vel[k], rate if abs(rate) <= cfg.max_pan_rate else 0.0]
            dets = sensor.measure(poses[k], pan, rng, motion).detections
            for i, name in enumerate(names):
                d = dets.get(name)
                if d is not None:
                    out["pixels"][k, i] = (d.ul, d.vl, d.ur, d.vr)
            pipeline.step({nm: (d.ul, d.ur) for nm, d in dets.items()}, float(sl.heading[k]),
                          pan, u, dt)
            trk = pipeline.track
            if trk.valid:
                out["mean"][k], out["cov"][k] = trk.mean, trk.cov
            acc = [names.index(a) for a in pipeline.last_report.accepted][:2]
            out["used"][k, :len(acc)] = acc
    finally:
        if own_scene:
            scene.close()
    return out


def track_active(obs: Observations, cfg, mode: str, *, sigma_u2: float,
                 seed_seq: np.random.SeedSequence, workers: int = 1) -> Estimates:
    """The EKF track with the head pointed by :func:`localization.active.best_pan` (method
    ``ekf_active``), step by step through each trial of ``obs`` (the *single* run's
    observations of ``mode``: its true poses, heading measurements and odometry).

    Each step of a trial: predict the track with the odometry; choose the pan among 61
    candidates over the pan limits whose predicted posterior position covariance has the
    smallest trace (from the *robot's own* predicted track; before the track exists, the
    nearest-landmark run's pan, so both runs start from the same first view); observe at that
    pan through the mode's sensor (``sim.sensors.SyntheticStereoSensor.measure`` or
    ``RenderedStereoSensor.measure``, moving during the exposure as the trial moves and the
    head turns); then :meth:`LocalizationPipeline.step`. Randomness: one child of
    ``seed_seq`` per trial (pixel noise, camera noise), so the run is deterministic and its
    stream independent of every other run's. ``workers > 1`` runs trials in separate
    (spawned) processes with identical results.
    """
    if mode not in ("synthetic", "rendered"):
        raise ValueError(f"mode must be 'synthetic' or 'rendered', got {mode!r}")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    trials = [np.flatnonzero(obs.trial == t) for t in np.unique(obs.trial)]
    seeds = seed_seq.spawn(len(trials))
    parts = [Observations(**{f: getattr(obs, f)[rows] for f in Observations.__dataclass_fields__})
             for rows in trials]
    jobs = [(cfg, mode, sigma_u2, p, s) for p, s in zip(parts, seeds)]
    results = map_trials(_active_task, jobs, workers,
                         cfg.scene if mode == "rendered" else None)
    cat = {k: np.concatenate([r[k] for r in results]) for k in results[0]}
    rig = cfg.scene.make_rig()
    lm = cfg.scene.landmark_positions()
    true = rig.project_world(obs.poses[:, None, :], lm[None], cat["pan"][:, None])
    # The target: the seen landmark nearest the head's axis (-1: none seen).
    bearing, ranges = landmark_bearings(rig, obs.poses, lm[:, :2])
    off = np.abs(angle_residual(bearing, cat["pan"][:, None]))
    seen = np.isfinite(cat["pixels"][..., 0])
    tgt = np.where(seen.any(axis=1), np.argmin(np.where(seen, off, np.inf), axis=1), -1)
    active_obs = Observations(obs.poses, cat["pan"], obs.heading, cat["pixels"], true,
                              np.column_stack([tgt, np.full_like(tgt, -1)]), obs.category,
                              obs.trial, obs.odometry,
                              np.full(cat["pixels"].shape[:2] + (2, 2), np.nan))
    valid = np.isfinite(cat["mean"][:, 0])
    r = np.where(tgt >= 0, np.take_along_axis(ranges, np.maximum(tgt, 0)[:, None], 1)[:, 0],
                 np.nan)
    err = pose_residual(cat["mean"], obs.poses)
    return Estimates("ekf_active", cat["mean"], cat["cov"], valid, err, cat["cov"], r,
                     cat["used"], active_obs)
