"""How much the experiment's consistency figures vary from seed to seed.

A category of the paper's experiment has few trials (linear: 6), and the NEES of one trial is
correlated in time (a track that is off stays off for tens of steps), so one seed's
per-category gate coverage is a noisy number; a range bin of the two-landmark method may hold
a few dozen estimates from a handful of places. :func:`synthetic_seed_study` runs the
synthetic ``ekf`` for several root seeds, :func:`rendered_seed_study` the rendered runs
(rendered images through the vision: the EKF tracks with the calibrated and the per-detection
pixel covariance, and the per-detection snapshot fixes per range bin). Each reports every
seed's and the pooled figures: a shortfall that appears in one seed only is a fluctuation; one
that persists when pooled is a bias (of the filter, or of the pixel covariance).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..trajectories import CATEGORIES
from .config import ExperimentConfig
from .estimation import track
from .observation import observe_all
from .statistics import _by_range, error_stats, range_labels

#: The rendered runs :func:`rendered_seed_study` follows: EKF tracks (per category) and
#: snapshot fixes (per range bin).
RENDERED_TRACKS = ("rendered_calibrated/ekf", "rendered_modelled/ekf")
RENDERED_SNAPSHOTS = ("rendered_modelled/single", "rendered_modelled/two")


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


def rendered_seed_study(cfg: ExperimentConfig, seeds, *, workers: int = 1,
                        progress: bool = True) -> dict:
    """The rendered experiment (:func:`~sim.experiment.run.run_experiment` with ``modes =
    ("rendered",)``, no ``best_pan`` runs, no propagation study, no extra cameras) for each
    root seed in ``seeds``, on ``cfg``'s scene and camera (with ``cfg.trial_jitter``, each
    seed moves the trials by its own offsets: a set of views of its own).

    Returns ``{"seeds": [...], "trial_jitter": [dx, dy, dtheta], "tracks": {run:
    {"per_seed": {seed: {group: G}}, "pooled": {group: G}}}, "snapshots": {run: {"per_seed":
    {seed: {bin: B}}, "pooled": {bin: B}}}, "reference": {run: R}}``
    for the runs of :data:`RENDERED_TRACKS` (groups ``all`` and each category; ``G`` as
    :func:`synthetic_seed_study`'s) and :data:`RENDERED_SNAPSHOTS` (range bins of
    ``cfg.range_edges``, ``B = {"estimates", "within_1sigma", "within_2sigma", "gate"}``:
    per axis of the position, and the position chi-square gate (2 dof) share). Pooled: over
    all seeds' estimates together. ``R``: the perfect-pixel-model reference of the snapshot
    runs pooled over the seeds (:func:`pool_reference`), what their pooled cells would be
    with pixels exactly as the vision reports them. A run the seeds did not produce (no
    rendered detections with covariances) is absent.
    """
    from tqdm import tqdm

    from .run import run_experiment

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    base = replace(cfg, modes=("rendered",), active=False, extra_cameras=(), seed_study=0,
                   world_views=0)
    parts = {name: [] for name in RENDERED_TRACKS + RENDERED_SNAPSHOTS}
    refs: dict[str, list] = {}
    for seed in tqdm(seeds, desc="seeds", unit="seed", disable=not progress):
        summary, ests = run_experiment(replace(base, seed=seed), workers=workers,
                                       progress=False, propagation=False)
        for name, r in summary.get("reference", {}).items():
            refs.setdefault(name, []).append(r)
        by_name = {str(k): e for k, e in ests.items()}
        for name in parts:
            if name in by_name:
                e = by_name[name]
                parts[name].append((seed, e.err, e.err_cov, e.valid, e.obs.category,
                                    e.range))
    out = {"seeds": seeds, "trial_jitter": list(cfg.trial_jitter), "tracks": {}, "snapshots": {}}
    for name, got in parts.items():
        if not got:
            continue
        track_run = name in RENDERED_TRACKS  # full-pose NEES (3 dof), per category
        fn = (lambda *a: _groups(*a[:4])) if track_run else (
            lambda *a: _bins(*a, cfg.range_edges))
        per = {seed: fn(*arrays) for seed, *arrays in got}
        pooled = fn(*(np.concatenate(a) for a in zip(*(g[1:] for g in got))))
        out["tracks" if track_run else "snapshots"][name] = {"per_seed": per, "pooled": pooled}
    if refs:
        out["reference"] = {name: pool_reference(rs) for name, rs in refs.items()}
    return out


def pool_reference(refs) -> dict:
    """The perfect-pixel-model reference (:func:`.statistics.reference_coverage`, one per
    seed, as ``summary["reference"]`` holds it) pooled over seeds: draw ``j`` of the pool is
    the estimate-weighted mean of every seed's draw ``j`` (the seeds' draws are independent),
    so its spread is the pooled figure's sampling noise. Same shape as one seed's: ``{"draws",
    "by_range": {bin: {"within_1sigma": [[x, y] per draw], "within_2sigma", "gate", "n"}}}``
    (``n``: the seeds' estimates together)."""
    refs = list(refs)
    if not refs:
        raise ValueError("pool_reference needs at least one seed's reference")
    draws = min(int(r["draws"]) for r in refs)
    out = {"draws": draws, "by_range": {}}
    labels = dict.fromkeys(lab for r in refs for lab in r["by_range"])
    for lab in labels:
        cells = [r["by_range"][lab] for r in refs if lab in r["by_range"]]
        w = np.array([c["n"] for c in cells], dtype=float)
        if not w.sum():
            continue
        pooled = {"n": int(w.sum())}
        for key in ("within_1sigma", "within_2sigma", "gate"):
            a = np.array([np.asarray(c[key], dtype=float)[:draws] for c in cells])
            pooled[key] = np.tensordot(w / w.sum(), a, axes=1).tolist()
        out["by_range"][lab] = pooled
    return out


def _bins(err, cov, valid, category, ranges, edges) -> dict:
    """Per range bin: estimates, per-axis 1- and 2-sigma coverage, position gate share
    (the position ``(x, y)`` only: the two-landmark heading follows from it)."""
    err, cov = err[:, :2], cov[:, :2, :2]
    b = _by_range(ranges, edges)
    out = {}
    for i, label in enumerate(range_labels(edges)):
        s = error_stats(err[b == i], cov[b == i], valid[b == i])
        out[label] = {"estimates": s["estimates"], "within_1sigma": s["within_1sigma"],
                      "within_2sigma": s["within_2sigma"], "gate": s["nees_within_95"]}
    return out
