"""The whole experiment: observe every trial, estimate, track, summarise."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .config import ExperimentConfig
from .estimation import Estimates, estimate, track, track_active
from .keys import METHODS, RunKey
from .observation import Observations, observe_all
from .statistics import (calibrated_sigma_u2, detection_recall, heading_draws,
                         pixel_error_correlation, pixel_error_decay, pixel_error_stats,
                         pixel_errors, propagation_coverage, steps_to_gate, summarise)


def run_experiment(cfg: ExperimentConfig, workers: int = 1, progress: bool = True,
                   propagation: bool = True, n_mc_samples: int = 1000):
    """Observe every trial, estimate with both methods, track with the EKF, summarise.

    Returns ``(summary, estimates)``: ``summary`` is the JSON-ready dict of shape
    :class:`sim.experiment.schema.Summary` (``config``, ``runs``: ``str(RunKey) -> Run``
    with methods ``single``, ``two`` and ``ekf`` (:func:`track` on the single method's
    observations; only when ``sigma_u2`` and ``sigma_theta2`` are > 0, as the EKF needs) and,
    with ``cfg.active``, ``<mode>/ekf_active`` for the synthetic and rendered modes
    (:func:`track_active`, seed stream ``SeedSequence([seed, 2])``, one child per mode),
    ``pixel_error``, ``calibrated_sigma_u2``, ``propagation``, ``worlds`` (with
    ``cfg.world_views``), and with the rendered mode
    ``cameras``: per camera, the scene's and each of ``cfg.extra_cameras``, its pixel error,
    detection recall and calibrated sigma_u2; the extra cameras' rendered runs are
    ``rendered[<camera>]/<method>`` and ``rendered_calibrated[<camera>]/<method>``) and
    ``estimates`` maps :class:`RunKey` to :class:`Estimates` (for the figures).

    The criteria studies (the perfect-pixel-model reference, the seed studies, ``seed_study``
    and ``reference`` of the summary) are not run here: :func:`sim.studies.run_studies` adds
    them to a summary when asked.
    """
    rig = cfg.estimator_rig()  # what the robot's estimators believe (calibrated or true)
    lm = cfg.scene.landmark_positions()
    names = [spec.name for spec in cfg.scene.landmarks]
    obs = observe_all(cfg, workers=workers, progress=progress)
    runs: dict[str, dict] = {}
    ests: dict[RunKey, Estimates] = {}

    def add(key: RunKey, sigma_u2: float | None, o=None, pixel_corr: float = 0.0,
            pixel_decay: float | None = None):
        o = obs[key.observed_mode, key.observed_method] if o is None else o
        extra = {}
        if key.method == "ekf":
            # sigma_u2 None: each detection's own covariance (cfg.sigma_u2 where it has none).
            e = track(o, rig, lm, names, sigma_u2=cfg.sigma_u2 if sigma_u2 is None else sigma_u2,
                      sigma_theta2=cfg.sigma_theta2, sigma_v=cfg.odometry_sigma_v,
                      sigma_omega=cfg.odometry_sigma_omega, dt=cfg.odometry_dt,
                      pixel_noise="constant" if sigma_u2 is not None else "detection",
                      pixel_corr=pixel_corr, pixel_decay=pixel_decay)
            extra = {"pixel_corr": float(pixel_corr),
                     "pixel_decay": None if pixel_decay is None else float(pixel_decay),
                     "steps_to_gate": steps_to_gate(e),
                     "heading_draws": heading_draws(e, cfg.sigma_theta2)}
        else:
            e = estimate(o, key.method, rig, lm, sigma_u2=sigma_u2, sigma_theta2=cfg.sigma_theta2)
        ests[key] = e
        runs[str(key)] = {**summarise(e, cfg.range_edges),
                          "sigma_u2": None if sigma_u2 is None else float(sigma_u2), **extra}

    summary = {"config": {**cfg.to_json(), "n_trials": len(cfg.trials()),
                          "n_steps_total": int(len(obs[cfg.modes[0], "single"].poses)),
                          "workers": int(workers)}, "runs": runs}
    for mode in cfg.modes:
        if mode == "synthetic":
            for method in METHODS:
                add(RunKey(mode, method), cfg.sigma_u2)
        else:  # rendered: its snapshot runs, calibrated ones, pixel error and recall
            study = camera_study(cfg, {m: obs["rendered", m] for m in METHODS}, add, runs)
            summary["cameras"] = {cfg.scene.camera.name: study}
            summary["pixel_error"] = study["pixel_error"]
        if cfg.tracking:
            add(RunKey(mode, "ekf"), cfg.sigma_u2)
    if "rendered" in cfg.modes:
        s2 = summary["cameras"][cfg.scene.camera.name]["calibrated_sigma_u2"]
        if s2 is not None:
            summary["calibrated_sigma_u2"] = s2
            if cfg.tracking and s2 > 0:
                # The calibrated and modelled tracks also account for the time correlation
                # of the rendered pixel errors (measured on the same detections as s2).
                # Lag 1 and the decay after it: the errors' correlation falls slowly past
                # the first step (the view's systematic part), far slower than an AR(1).
                corr = pixel_error_correlation(obs["rendered", "single"]) or 0.0
                decay = pixel_error_decay(obs["rendered", "single"])
                add(RunKey("rendered_calibrated", "ekf"), s2, pixel_corr=corr, pixel_decay=decay)
                if str(RunKey("rendered_modelled", "single")) in runs:
                    add(RunKey("rendered_modelled", "ekf"), None, pixel_corr=corr,
                        pixel_decay=decay)
        for cam in cfg.extra_cameras:
            sub = replace(cfg, modes=("rendered",), scene=replace(cfg.scene, camera=cam),
                          extra_cameras=())
            extra = observe_all(sub, workers=workers, progress=progress)
            summary["cameras"][cam.name] = camera_study(
                cfg, {m: extra["rendered", m] for m in METHODS}, add, runs, camera=cam.name)
    if cfg.tracking and cfg.active:
        # Added last, so the earlier runs keep their order (and the figures their colours).
        active_seeds = dict(zip(("synthetic", "rendered"),
                                np.random.SeedSequence([cfg.seed, 2]).spawn(2)))
        for mode in cfg.modes:
            key = RunKey(mode, "ekf_active")
            e = track_active(obs[mode, "single"], cfg, mode, sigma_u2=cfg.sigma_u2,
                             seed_seq=active_seeds[mode], workers=workers)
            ests[key] = e
            runs[str(key)] = {**summarise(e, cfg.range_edges), "sigma_u2": float(cfg.sigma_u2),
                              "steps_to_gate": steps_to_gate(e),
                              "heading_draws": heading_draws(e, cfg.sigma_theta2)}
    if cfg.world_views:
        from .worlds import world_study
        summary["worlds"] = world_study(cfg, progress=progress)
    if propagation:
        # The scene camera's snapshot runs only: the camera study's extra cameras have no
        # propagation. rendered_modelled propagates each detection's own pixel covariance.
        snapshots = [k for k in ests if k.method not in ("ekf", "ekf_active") and not k.camera]
        seeds = np.random.SeedSequence([cfg.seed, 1]).spawn(2 * len(snapshots))
        summary["propagation"] = {}
        for i, key in enumerate(snapshots):
            if key.mode == "rendered":  # same inputs as rendered_calibrated; skip
                continue
            summary["propagation"][str(key)] = propagation_coverage(
                obs[key.observed_mode, key.method], key.method, rig, lm,
                sigma_u2=runs[str(key)]["sigma_u2"], sigma_theta2=cfg.sigma_theta2,
                rng=np.random.default_rng(seeds[i]), edges=cfg.range_edges,
                n_samples=n_mc_samples)
    return summary, ests


def camera_study(cfg: ExperimentConfig, observed: dict, add, runs: dict, camera: str = "") -> dict:
    """The rendered runs of one camera and what its pixels are worth.

    ``observed``: method -> rendered :class:`Observations`; ``add(key, sigma_u2, obs)`` makes
    a run. Adds ``rendered[<camera>]/<method>`` at ``cfg.sigma_u2`` and
    ``rendered_calibrated[<camera>]/<method>`` at the sigma_u2 calibrated from the measured
    pixel error (``camera`` empty: the scene's own camera, plain run names). Returns
    ``{"pixel_error", "recall", "calibrated_sigma_u2"}`` (the last None without detections).
    """
    rig = cfg.scene.make_rig()
    lm = cfg.scene.landmark_positions()
    per = {m: pixel_errors(observed[m], rig, lm) for m in METHODS}
    for m in METHODS:
        key = RunKey("rendered", m, camera)
        add(key, cfg.sigma_u2, observed[m])
        runs[str(key)]["pixel_error"] = pixel_error_stats(*per[m], cfg.range_edges)
    pooled = pixel_error_stats(np.concatenate([per[m][0] for m in METHODS]),
                               np.concatenate([per[m][1] for m in METHODS]), cfg.range_edges)
    recall = detection_recall(Observations.concatenate([observed[m] for m in METHODS]), rig, lm,
                              cfg.range_edges, cfg.border_margin_px)
    s2 = calibrated_sigma_u2(pooled) if pooled["n"] > 0 else None
    if s2 is not None:
        for m in METHODS:
            key = RunKey("rendered_calibrated", m, camera)
            add(key, s2, observed[m])
            runs[str(key)]["pixel_error"] = runs[str(RunKey("rendered", m, camera))]["pixel_error"]
    # Each detection's own covariance, where the vision reported one for every detection.
    seen = np.all(np.isfinite(observed["single"].pixels), axis=-1)
    if seen.any() and np.isfinite(observed["single"].pixel_cov[seen]).all():
        for m in METHODS:
            add(RunKey("rendered_modelled", m, camera), None, observed[m])
    return {"pixel_error": pooled, "recall": recall, "calibrated_sigma_u2": s2}
