"""What a perfect pixel-noise model would score at the experiment's own views.

The reference for judging the coverage of each detection's own covariance
(``rendered_modelled``): the same estimators fed pixels drawn from the covariances the vision
reported, as correlated between the detections of a frame and in time as the measured errors
are. Its draws' median tells the estimator apart from the pixel model; their 5-95 % range is
a range bin's sampling noise. Run only when asked (``stereo-soccer reproduce --reference``,
the seed study); the default reproduction neither computes nor reports it.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..experiment.estimation import estimate
from ..experiment.keys import RunKey
from ..experiment.observation import Observations
from ..experiment.report import _fmt
from ..experiment.statistics import (_by_range, error_stats, pixel_error_correlation,
                                     pixel_error_decay, range_labels)
from ..experiment.verdicts import MIN_BIN
from .bands import BANDS

#: Draws of the perfect-pixel-model reference (``summary["reference"]``).
REFERENCE_DRAWS = 40


def _corr_keys(r: dict):
    """``(pixel_corr, pixel_decay)`` of one reference entry (older files: ``rho``, ``phi``)."""
    return r.get("pixel_corr", r.get("rho", 0.0)), r.get("pixel_decay", r.get("phi"))


def perfect_model_reference(cfg, ests: dict, n_draws: int = REFERENCE_DRAWS) -> dict:
    """``{"rendered_modelled/<method>": R}`` for ``single`` and ``two``: :func:`reference_coverage`
    of each rendered_modelled run's observations (``ests[key].obs``, from
    :func:`sim.experiment.run_experiment`), seed stream ``SeedSequence([cfg.seed, 3])`` (one
    child per method), the draws as correlated in time as the measured errors of the same
    observations (``pixel_corr``, ``pixel_decay``). ``R`` as :func:`reference_coverage`
    returns it plus ``pixel_corr`` and ``pixel_decay``. Empty without rendered_modelled runs."""
    rig = cfg.scene.make_rig()
    lm = cfg.scene.landmark_positions()
    keys = {m: RunKey("rendered_modelled", m) for m in ("single", "two")}
    if not all(k in ests for k in keys.values()):
        return {}
    out = {}
    for (m, key), s in zip(keys.items(), np.random.SeedSequence([cfg.seed, 3]).spawn(2)):
        o = ests[key].obs
        corr = pixel_error_correlation(o) or 0.0
        decay = pixel_error_decay(o)  # None where corr is 0
        out[str(key)] = {
            **reference_coverage(o, m, rig, lm, sigma_theta2=cfg.sigma_theta2,
                                 rng=np.random.default_rng(s), edges=cfg.range_edges,
                                 n_draws=n_draws, pixel_corr=corr, pixel_decay=decay),
            "pixel_corr": float(corr), "pixel_decay": None if decay is None else float(decay)}
    return out


def correlated_normals(trial, k: int, rng: np.random.Generator, pixel_corr: float = 0.0,
                       pixel_decay: float | None = None) -> np.ndarray:
    """``(n, k)`` standard normals, independent across the ``k`` columns, whose rows ``i`` and
    ``i - lag`` of the same ``trial`` correlate at ``rho phi^(lag - 1)`` with ``rho =
    pixel_corr`` and ``phi = pixel_decay`` (the pixel errors' time correlation:
    :func:`sim.experiment.statistics.pixel_error_correlation`, ``pixel_error_decay``) and
    rows of different trials not at all (rows in step order, a trial's rows consecutive).

    A white part plus an AR(1) of coefficient ``phi`` with weights ``1 - w`` and ``w = rho /
    phi``: correlation ``w phi^lag``. ``phi`` None: ``rho`` (an AR(1)); ``rho`` 0: white."""
    rho, phi = pixel_corr, pixel_decay
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    phi = rho if phi is None else phi
    try:
        ok = 0.0 <= float(rho) < 1.0 and float(rho) <= float(phi) < 1.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"need 0 <= pixel_corr <= pixel_decay < 1 (a correlation "
                         f"pixel_corr pixel_decay^(lag-1) that decays), got pixel_corr={rho!r}, "
                         f"pixel_decay={phi!r}")
    trial = np.asarray(trial)
    n = len(trial)
    white = rng.standard_normal((n, k))
    if rho == 0.0:
        return white
    w = rho / phi
    innov = rng.standard_normal((n, k))
    ar = np.empty((n, k))
    new = np.ones(n, dtype=bool)
    new[1:] = trial[1:] != trial[:-1]
    g = math.sqrt(1.0 - phi * phi)
    for i in range(n):  # a trial's first row starts the stationary AR(1) afresh
        ar[i] = innov[i] if new[i] else phi * ar[i - 1] + g * innov[i]
    return math.sqrt(1.0 - w) * white + math.sqrt(w) * ar


def reference_pixels(obs: Observations, rng: np.random.Generator, *, pixel_corr: float = 0.0,
                     pixel_decay: float | None = None) -> Observations:
    """``obs`` with every detection's ``(u_l, u_r)`` replaced by its true projection plus a
    Gaussian draw from the covariance the sensor reported for it (``pixel_cov``), the
    detections of one step correlated as the sensor's frame term says (``frame_corr``,
    :func:`localization.pixelnoise.frame_cross_cov`): the pixels of a perfect pixel-noise
    model at the same views, steps, headings and odometry. ``v`` is the truth's. Detections
    without a finite covariance keep their measured pixels.

    ``pixel_corr``, ``pixel_decay``: the draws' time correlation, ``pixel_corr
    pixel_decay^(lag - 1)`` between a landmark's whitened errors ``lag`` steps apart in one
    trial (:func:`correlated_normals`; the measured errors' ``pixel_error_correlation`` and
    ``pixel_error_decay`` of :mod:`sim.experiment.statistics`): a
    view's systematic error stays while the view does, so a bin's estimates are far fewer
    independent samples than their count, and the reference's spread must say so. 0: each
    step drawn afresh."""
    from localization.pixelnoise import frame_cross_cov

    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    n, L = obs.pixels.shape[:2]
    C = np.asarray(obs.pixel_cov, dtype=float)
    seen = (np.isfinite(obs.pixels[..., 0]) & np.isfinite(obs.true_pixels[..., 0])
            & np.isfinite(C).all(axis=(-2, -1)))
    eye = np.broadcast_to(np.eye(2), (n, L, 2, 2))
    blocks = np.where(seen[..., None, None], np.nan_to_num(C), eye)
    kappa = np.broadcast_to(np.asarray(obs.frame_corr, dtype=float), (n,))
    full = np.zeros((n, 2 * L, 2 * L))
    for a in range(L):
        full[:, 2 * a:2 * a + 2, 2 * a:2 * a + 2] = blocks[:, a]
        for b in range(a + 1, L):
            # kappa 0 where either is unseen: frame_cross_cov gives zeros there.
            both = seen[:, a] & seen[:, b]
            x = frame_cross_cov(blocks[:, a], blocks[:, b], np.where(both, kappa, 0.0))
            full[:, 2 * a:2 * a + 2, 2 * b:2 * b + 2] = x
            full[:, 2 * b:2 * b + 2, 2 * a:2 * a + 2] = np.swapaxes(x, -1, -2)
    # Cholesky roots: they change smoothly with the covariance from step to step, so the
    # time correlation of the normals carries over to the pixels (symmetric roots from eigh
    # can flip sign or rotate between steps). Eigh roots only where a block is singular.
    w = np.linalg.eigvalsh(full)
    pd = w.min(axis=-1) > 1e-12 * np.maximum(w.max(axis=-1), 1e-300)
    root = np.empty_like(full)
    root[pd] = np.linalg.cholesky(full[pd])
    if not pd.all():
        ws, V = np.linalg.eigh(full[~pd])
        root[~pd] = V * np.sqrt(np.maximum(ws, 0.0))[:, None, :]
    normals = correlated_normals(obs.trial, 2 * L, rng, pixel_corr, pixel_decay)
    z = np.einsum("nij,nj->ni", root, normals).reshape(n, L, 2)
    px = obs.pixels.copy()
    truth = obs.true_pixels
    for k, col in enumerate((0, 2)):
        px[..., col] = np.where(seen, truth[..., col] + z[..., k], obs.pixels[..., col])
    for col in (1, 3):
        px[..., col] = np.where(seen, truth[..., col], obs.pixels[..., col])
    return replace(obs, pixels=px)


def reference_coverage(obs: Observations, method: str, rig, landmarks, *, sigma_theta2,
                       rng: np.random.Generator, edges, n_draws: int = 40,
                       pixel_corr: float = 0.0, pixel_decay: float | None = None) -> dict:
    """What a perfect pixel-noise model would score: the position coverage of ``method``
    (per-detection covariances) on ``n_draws`` sets of :func:`reference_pixels`, per range
    bin. Separates the three things a coverage figure mixes: the pixel model (the measured
    figure against these), the estimator and its propagation (these against the nominal
    68.3 / 95.4 / 95 %), and the sampling noise of a bin (these draws' spread).
    ``pixel_corr``, ``pixel_decay``: the draws' time correlation (:func:`reference_pixels`);
    the spread is the bin's sampling noise only where they are the measured errors'.

    Returns ``{"draws": n, "by_range": {label: {"within_1sigma": [[x, y] per draw],
    "within_2sigma": [...], "gate": [frac per draw], "n": the first draw's estimates}}}``
    (bins with no estimates absent)."""
    if not (isinstance(n_draws, (int, np.integer)) and n_draws >= 1):
        raise ValueError(f"n_draws must be an integer >= 1, got {n_draws!r}")
    labels = range_labels(edges)
    out = {"draws": int(n_draws), "by_range": {}}
    for _ in range(int(n_draws)):
        e = estimate(reference_pixels(obs, rng, pixel_corr=pixel_corr,
                                      pixel_decay=pixel_decay), method, rig, landmarks,
                     sigma_u2=None, sigma_theta2=sigma_theta2)
        bins = _by_range(e.range, edges)
        for i, lab in enumerate(labels):
            m = e.valid & (bins == i)
            if not m.any():
                continue
            # The position's figures as the run's own (error_stats on x, y: a 2-dof gate).
            st = error_stats(e.err[m][:, :2], e.err_cov[m][:, :2, :2], e.valid[m])
            cell = out["by_range"].setdefault(lab, {"within_1sigma": [], "within_2sigma": [],
                                                    "gate": [], "n": st["estimates"]})
            cell["within_1sigma"].append(st["within_1sigma"])
            cell["within_2sigma"].append(st["within_2sigma"])
            cell["gate"].append(st["nees_within_95"])
    return out


def _draws_pct(draws, k=None):
    """A reference's draws of a share in %, of axis ``k`` where they are per axis."""
    a = 100 * np.asarray(draws, dtype=float)
    return a if k is None else a[:, k]


def _draws_span(draws, k=None) -> str:
    """``median [5-95 %]`` of a reference's draws, in %."""
    lo, mid, hi = np.percentile(_draws_pct(draws, k), [5, 50, 95])
    return f"{mid:.1f} [{lo:.1f}-{hi:.1f}]"


def _draws_outside(measured, draws, k=None) -> bool:
    """Whether a measured share lies outside the 5-95 % range of a reference's draws."""
    lo, hi = np.percentile(_draws_pct(draws, k), [5, 95])
    return measured is not None and not lo <= 100 * measured <= hi


def reference_section(summary: dict) -> list[str]:
    """Markdown lines: per range bin, rendered_modelled's position coverage beside what a
    perfect pixel-noise model scores at the same views (``summary["reference"]``,
    :func:`reference_coverage`): its median and 5-95 % range over
    the draws, and how often it lands in the target bands (:data:`.bands.BANDS`)."""
    ref = summary.get("reference")
    if not ref:
        return []
    runs = summary["runs"]
    b = BANDS
    n_draws = next(iter(ref.values()))["draws"]

    def corr_of(r):  # the draws' time correlation rho phi^(lag - 1), as measured
        rho, phi = _corr_keys(r)
        if not rho:
            return "none"
        return f"ρ {rho:.2f}" + ("" if phi is None else f", φ {phi:.2f}")

    corr = "; ".join(f"{name.split('/')[-1]} {corr_of(r)}" for name, r in ref.items())
    lines = ["", "## What a perfect pixel-noise model would score", "",
             "rendered_modelled's coverage beside the same estimators fed pixels drawn from "
             "the covariances the vision reported (each detection's true projection plus a "
             "Gaussian draw of its `Detection.cov`, the two detections of a frame correlated "
             "by the frame term, a landmark's draws in one trial correlated in time as the "
             "measured errors are, ρφ^(k-1) at lag k with ρ `pixel_corr` and φ `pixel_decay`: "
             f"{corr}), at the same views, headings and odometry: "
             f"{n_draws} draws. "
             "The draws' median tells the estimator and its first-order propagation apart "
             "from the pixel model (where it is off nominal, the estimator is); their 5-95 % "
             "range is the bin's sampling noise (where the measured figure lies outside it, "
             "the pixel model is off); *pass* is the share of draws inside the target band "
             f"(x and y within 1σ {b['within_1sigma'][0]}-{b['within_1sigma'][1]} %, within "
             f"2σ {b['within_2sigma'][0]}-{b['within_2sigma'][1]} %, gate "
             f"{b['gate'][0]}-{b['gate'][1]} %): what a perfect model can promise there.", "",
             "| run | range (m) | estimates | measured: x, y within 1σ / 2σ; gate | "
             "perfect model: median [5-95 %] | pass 1σ / 2σ / gate | measured outside the "
             "5-95 % range |", "|---|---|---|---|---|---|---|"]

    pct, span, outside = _draws_pct, _draws_span, _draws_outside

    def inside(draws, band):  # share of draws in the band (every axis of a draw at once)
        a = pct(draws)
        ok = (a >= band[0]) & (a <= band[1])
        return 100 * float(np.mean(ok.all(axis=1) if ok.ndim > 1 else ok))

    for name, r in ref.items():
        st = runs[name]["all"]["by_range"]
        for lab, c in r["by_range"].items():
            if c["n"] < MIN_BIN or lab not in st:
                continue
            m = st[lab]
            gate = m.get("nees_xy_within_95", m["nees_within_95"])
            one, two = c["within_1sigma"], c["within_2sigma"]
            off = [f"{ax} {lab_}" for lab_, meas, draws in (("1σ", m["within_1sigma"], one),
                                                           ("2σ", m["within_2sigma"], two))
                   for k, ax in enumerate("xy") if outside(meas[k], draws, k)]
            if outside(gate, c["gate"]):
                off.append("gate")
            lines.append(
                f"| {name} | {lab} | {c['n']} | {_fmt(m['within_1sigma'][:2], True)} / "
                f"{_fmt(m['within_2sigma'][:2], True)}; {_fmt(gate, True)} | "
                f"x {span(one, 0)}, y {span(one, 1)} / x {span(two, 0)}, y {span(two, 1)}; "
                f"gate {span(c['gate'])} | {inside(one, b['within_1sigma']):.0f} / "
                f"{inside(two, b['within_2sigma']):.0f} / {inside(c['gate'], b['gate']):.0f} % | "
                f"{', '.join(off) or 'none'} |")
    return lines
