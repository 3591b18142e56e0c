"""How much a synthetic EKF run's NEES gate coverage varies from seed to seed.

A category of the paper's experiment has few trials (linear: 6), and the NEES of one trial is
correlated in time (a track that is off stays off for tens of steps), so one seed's
per-category gate coverage is a noisy number. :func:`synthetic_seed_study` runs the synthetic
``ekf`` for several root seeds and reports each seed's and the pooled per-category figures:
a shortfall that appears in one seed only is a fluctuation; one that persists when pooled is
a bias of the filter.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..trajectories import CATEGORIES
from .config import ExperimentConfig
from .estimation import track
from .observation import observe_all
from .statistics import error_stats


def synthetic_seed_study(cfg: ExperimentConfig, seeds, progress: bool = True, **track_kw) -> dict:
    """The synthetic ``ekf`` run (:func:`~sim.experiment.estimation.track` on the *single*
    method's observations) for each root seed in ``seeds``.

    ``track_kw`` go to ``track`` (e.g. ``update="iplf"``). Returns ``{"seeds": [...],
    "per_seed": {seed: {group: G}}, "pooled": {group: G}}`` with groups ``all`` and each
    category, ``G = {"steps", "estimates", "nees_within_95", "mean_nees"}`` (full-pose NEES,
    95 % gate; pooled: over all seeds' estimates together).
    """
    from tqdm import tqdm

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    rig = cfg.scene.make_rig()
    lm = cfg.scene.landmark_positions()
    names = [spec.name for spec in cfg.scene.landmarks]
    per_seed, parts = {}, []
    for seed in tqdm(seeds, desc="seeds", unit="seed", disable=not progress):
        sub = replace(cfg, modes=("synthetic",), seed=seed)
        obs = observe_all(sub, progress=False)["synthetic", "single"]
        e = track(obs, rig, lm, names, sigma_u2=cfg.sigma_u2, sigma_theta2=cfg.sigma_theta2,
                  sigma_v=cfg.odometry_sigma_v, sigma_omega=cfg.odometry_sigma_omega,
                  dt=cfg.odometry_dt, **track_kw)
        parts.append((e.err, e.cov, e.valid, obs.category))
        per_seed[seed] = _groups(*parts[-1])
    pooled = _groups(*(np.concatenate(a) for a in zip(*parts)))
    return {"seeds": seeds, "per_seed": per_seed, "pooled": pooled}


def _groups(err, cov, valid, category) -> dict:
    keep = ("steps", "estimates", "nees_within_95", "mean_nees")
    masks = {"all": np.ones(len(valid), bool),
             **{c: category == i for i, c in enumerate(CATEGORIES)}}
    out = {}
    for name, m in masks.items():
        s = error_stats(err[m], cov[m], valid[m])
        out[name] = {k: s[k] for k in keep}
    return out
