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

from ..experiment.config import ExperimentConfig
from ..experiment.estimation import track
from ..experiment.observation import observe_all
from ..experiment.report import _fmt
from ..experiment.run import run_experiment
from ..experiment.statistics import _by_range, error_stats, range_labels
from ..trajectories import CATEGORIES
from .bands import BANDS
from .reference import _draws_outside, _draws_span, perfect_model_reference

#: The rendered runs :func:`rendered_seed_study` follows: EKF tracks (per category) and
#: snapshot fixes (per range bin).
RENDERED_TRACKS = ("rendered_calibrated/ekf", "rendered_modelled/ekf")
RENDERED_SNAPSHOTS = ("rendered_modelled/single", "rendered_modelled/two")


def synthetic_seed_study(cfg: ExperimentConfig, seeds, progress: bool = True, **track_kw) -> dict:
    """The synthetic ``ekf`` run (:func:`sim.experiment.track` on the *single*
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
    """The rendered experiment (:func:`sim.experiment.run_experiment` with ``modes =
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

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    base = replace(cfg, modes=("rendered",), active=False, extra_cameras=(), seed_study=0,
                   world_views=0)
    parts = {name: [] for name in RENDERED_TRACKS + RENDERED_SNAPSHOTS}
    refs: dict[str, list] = {}
    for seed in tqdm(seeds, desc="seeds", unit="seed", disable=not progress):
        sub = replace(base, seed=seed)
        summary, ests = run_experiment(sub, workers=workers, progress=False, propagation=False)
        for name, r in perfect_model_reference(sub, ests).items():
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
    """The perfect-pixel-model reference (:func:`.reference.perfect_model_reference`, one
    per seed, as ``summary["reference"]`` holds it) pooled over seeds: draw ``j`` of the pool is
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


def seed_study_section(summary: dict) -> list[str]:
    """Markdown lines: the synthetic EKF's per-category NEES gate coverage for each root seed
    of the seed study and pooled (``summary["seed_study"]``, :func:`synthetic_seed_study`)."""
    study = summary.get("seed_study")
    if not study:
        return []
    groups = ("all",) + tuple(CATEGORIES)
    cell = lambda g: f"{_fmt(g['nees_within_95'], True)} / {_fmt(g['mean_nees'])}"  # noqa: E731
    lines = ["", "### synthetic/ekf over root seeds", "",
             f"The same synthetic ekf run for root seeds {study['seeds'][0]}-"
             f"{study['seeds'][-1]} (each 25 trials; % of steps with the full-pose NEES in its "
             "95 % gate / mean NEES): one seed's shortfall in a category of few trials is a "
             "fluctuation where the pooled figure holds, a bias where it does not.", "",
             "| seed | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for seed, g in study["per_seed"].items():
        lines.append(f"| {seed} | " + " | ".join(cell(g[k]) for k in groups) + " |")
    lines.append("| **pooled** | " + " | ".join(f"**{cell(study['pooled'][k])}**"
                                                 for k in groups) + " |")
    return lines


def _mark(v, band) -> str:
    return "" if v is None else (" ✓" if band[0] <= 100 * v <= band[1] else " ✗")


def _pct(v, pooled: bool) -> str:
    """A share in %: one decimal, two for a pooled cell (whose mark may sit at a band's
    edge)."""
    return "n/a" if v is None else f"{100 * v:.{2 if pooled else 1}f} %"


def rendered_seed_study_markdown(study: dict, *, camera: str, world: str, n_trials: int,
                                 max_range: float = 2.0, command: str = "") -> str:
    """The markdown page of :func:`rendered_seed_study`: per seed and pooled, each
    track's gate share per category and each snapshot run's coverage per range bin (up to
    ``max_range`` m), pooled cells marked against :data:`.bands.BANDS`."""
    b = BANDS
    seeds = study["seeds"]
    jitter = study.get("trial_jitter") or [0.0, 0.0, 0.0]
    if any(jitter):
        views = (f"each seed moves every trial by its own random offset, uniform within "
                 f"±{jitter[0]:g} m, ±{jitter[1]:g} m and ±{jitter[2]:g} rad, and draws its "
                 "own camera noise, heading and odometry errors")
        repeat = ("Each seed sees its own views, so pooling averages the views' systematic "
                  "pixel errors too (fixed for a view: blur, colour phase, shading, where the "
                  "landmark lies in the image): a shortfall that stays when pooled belongs to "
                  "the model, not to the paper's particular views.")
    else:
        views = ("the same trajectories; each seed draws its own camera noise, heading and "
                 "odometry errors")
        repeat = ("The views are the same in every seed, so a view's systematic pixel error "
                  "(fixed for a view: blur, colour phase, shading, where the landmark lies in "
                  "the image) repeats: pooling averages the frame-to-frame noise and the "
                  "heading and odometry draws, not the views.")
    lines = [f"# Rendered seed study ({camera}, {world} world)", "",
             f"The rendered experiment (each seed {n_trials} trials: {views}) for root seeds "
             f"{', '.join(map(str, seeds))}, and pooled over all their estimates. One seed's "
             "figure in a category of 5-6 trials, or in a range bin that a few places fill, is "
             "a noisy number: a shortfall in one seed only is a fluctuation, one that stays "
             f"when pooled is a bias. {repeat} Pooled cells are marked "
             "against the target bands "
             f"(per axis within 1σ {b['within_1sigma'][0]}-{b['within_1sigma'][1]} %, within "
             f"2σ {b['within_2sigma'][0]}-{b['within_2sigma'][1]} %, position gate "
             f"{b['gate'][0]}-{b['gate'][1]} %; a track's full-pose gate share "
             f"{b['track_all'][0]}-{b['track_all'][1]} % overall and ≥ "
             f"{b['track_category'][0]} % per category)."]
    if command:
        lines += ["", f"Command: `{command}`"]
    groups = ("all",) + tuple(CATEGORIES)
    for name, run in study["tracks"].items():
        lines += ["", f"## {name}: full-pose NEES in its 95 % gate / mean NEES", "",
                  "| seed | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
        rows = [(str(s), g, False) for s, g in run["per_seed"].items()]
        for label, g, pooled in rows + [("**pooled**", run["pooled"], True)]:
            cells = []
            for k in groups:
                v = g[k]["nees_within_95"]
                mark = _mark(v, b["track_all"] if k == "all" else b["track_category"]) \
                    if pooled else ""
                cells.append(f"{_pct(v, pooled)}{mark} / {_fmt(g[k]['mean_nees'])}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    refs = study.get("reference") or {}
    if refs:
        lines += ["", "Under each snapshot table, *perfect model, pooled*: the same pooled "
                  "cells with pixels drawn from the covariances the vision reported "
                  "(`summary[\"reference\"]` of each seed's run, draw by draw weighted by the "
                  "seeds' estimates: median [5-95 %] of "
                  f"{next(iter(refs.values()))['draws']} draws). The draws keep each run's "
                  "heading readings, so where the heading rules an axis (y of the "
                  "single-landmark fixes) their range is narrow: it is the pixels' share of "
                  "the sampling noise."]
        if any(jitter):
            lines[-1] += (" A pooled figure marked † lies outside that range: over views of "
                          "the seeds' own, there the pixel model, not the sample, is off.")
        else:
            lines[-1] += (" No figure is marked against it here: every seed repeats the same "
                          "views and so the same systematic pixel errors, which the draws "
                          "draw afresh per seed, so the real pooled figures scatter more than "
                          "the range says (the moved study, `--trial-jitter`, is the test).")
    for name, run in study["snapshots"].items():
        bins = [k for k in run["pooled"] if float(k.split("-")[1]) <= max_range]
        ref = refs.get(name, {}).get("by_range", {})
        lines += ["", f"## {name}: x, y within 1σ / within 2σ; position gate (estimates)", "",
                  "| seed | " + " | ".join(f"{k} m" for k in bins) + " |",
                  "|---" * (len(bins) + 1) + "|"]
        rows = [(str(s), g, False) for s, g in run["per_seed"].items()]
        for label, g, pooled in rows + [("**pooled**", run["pooled"], True)]:
            cells = []
            for k in bins:
                c = g[k]
                if not c["estimates"]:
                    cells.append("-")
                    continue
                r = ref.get(k) if pooled and any(jitter) else None

                def dagger(v, key, ax=None):  # outside the perfect model's pooled range
                    return "†" if r is not None and _draws_outside(v, r[key], ax) else ""

                one = ", ".join(f"{_pct(v, pooled)}"
                                f"{_mark(v, b['within_1sigma']) if pooled else ''}"
                                f"{dagger(v, 'within_1sigma', ax)}"
                                for ax, v in enumerate(c["within_1sigma"]))
                two = ", ".join(f"{_pct(v, pooled)}"
                                f"{_mark(v, b['within_2sigma']) if pooled else ''}"
                                f"{dagger(v, 'within_2sigma', ax)}"
                                for ax, v in enumerate(c["within_2sigma"]))
                gate = (f"{_pct(c['gate'], pooled)}"
                        f"{_mark(c['gate'], b['gate']) if pooled else ''}"
                        f"{dagger(c['gate'], 'gate')}")
                cells.append(f"{one} / {two}; gate {gate} ({c['estimates']})")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        if ref:
            cells = []
            for k in bins:
                r = ref.get(k)
                if r is None:
                    cells.append("-")
                    continue
                one, two = r["within_1sigma"], r["within_2sigma"]
                cells.append(f"x {_draws_span(one, 0)}, y {_draws_span(one, 1)} / x "
                             f"{_draws_span(two, 0)}, y {_draws_span(two, 1)}; gate "
                             f"{_draws_span(r['gate'])}")
            lines.append("| *perfect model, pooled* | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
