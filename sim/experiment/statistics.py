"""Statistics of the paper's experiment: errors against the truth, coverage, NEES, pixel
error, and the propagation comparison, overall, per category and per range bin.

The range of a step is the true distance from the pan axis to the landmark used (for two
landmarks, the farther one), or to the head's target when nothing was estimated (and always
for ``ekf``). The shapes of what these functions return are declared in :mod:`.schema`.
"""
from __future__ import annotations

import math

import numpy as np

from localization import angle_residual
from localization.metrics import chi2_gate, mahalanobis2
from localization.visibility import visible

from ..trajectories import CATEGORIES
from .estimation import Estimates, estimate, estimator_call
from .keys import AXES
from .observation import Observations
from .pointing import landmark_bearings


def nan_to_none(x):
    """Floats (or lists of them) with NaN/inf replaced by None, for valid JSON."""
    if isinstance(x, (list, tuple, np.ndarray)):
        return [nan_to_none(v) for v in x]
    x = float(x)
    return x if math.isfinite(x) else None


def error_stats(err, err_cov, valid) -> dict:
    """STATS of one group: ``err (n, k)``, ``err_cov (n, k, k)``, ``valid (n,)``.

    Coverage counts an axis as covered when ``|e| <= m sigma`` (marginal sigma). NEES is
    ``e^T Sigma^-1 e`` with ``k`` degrees of freedom; ``nees_within_95`` is the fraction under
    the 95 % chi-square gate.
    """
    k = err.shape[1]
    e, c = err[valid], err_cov[valid]
    out = {"steps": int(len(valid)), "estimates": int(valid.sum()), "nees_dof": k}
    nan_k = [None] * k
    if len(e) == 0:
        out.update(within_1sigma=nan_k, within_2sigma=nan_k, median_nees=None, mean_nees=None,
                   nees_within_95=None, rmse=nan_k, median_abs_error=nan_k, median_sigma=nan_k)
        if k > 2:
            out.update(median_nees_xy=None, nees_xy_within_95=None)
        return out
    sig = np.sqrt(np.diagonal(c, axis1=1, axis2=2))
    q = mahalanobis2(e, c)
    out.update(
        within_1sigma=nan_to_none(np.mean(np.abs(e) <= sig, axis=0)),
        within_2sigma=nan_to_none(np.mean(np.abs(e) <= 2 * sig, axis=0)),
        median_nees=nan_to_none(np.median(q)), mean_nees=nan_to_none(np.mean(q)),
        nees_within_95=nan_to_none(np.mean(q <= chi2_gate(k))),
        rmse=nan_to_none(np.sqrt(np.mean(e ** 2, axis=0))),
        median_abs_error=nan_to_none(np.median(np.abs(e), axis=0)),
        median_sigma=nan_to_none(np.median(sig, axis=0)))
    if k > 2:  # position-only NEES: the heading of the two-landmark method is nearly
        # a deterministic function of the position, which makes the 3x3 cov near-singular
        q2 = mahalanobis2(e[:, :2], c[:, :2, :2])
        out.update(median_nees_xy=nan_to_none(np.median(q2)),
                   nees_xy_within_95=nan_to_none(np.mean(q2 <= chi2_gate(2))))
    return out


def _step_nees(est: Estimates) -> np.ndarray:
    """``(n,)`` full-pose NEES of each step's estimate (inf where there is none)."""
    q = np.full(len(est.valid), np.inf)
    q[est.valid] = mahalanobis2(est.err[est.valid], est.err_cov[est.valid])
    return q


def steps_to_gate(est: Estimates) -> dict:
    """How long each trial's track takes to become consistent: the steps from its first
    estimate until the first whose full-pose NEES is inside the 95 % gate (0: at once; a
    trial that never gets there counts its estimates).

    Returns ``{"worst": int, "worst_trial": int, "median": float}`` over the trials with an
    estimate (``worst`` None without any).
    """
    k = est.err.shape[1]
    q, v = _step_nees(est), est.valid
    counts = {}
    for t in np.unique(est.obs.trial).tolist():
        qt = q[(est.obs.trial == t) & v]
        if len(qt):
            inside = np.flatnonzero(qt <= chi2_gate(k))
            counts[t] = int(inside[0]) if len(inside) else len(qt)
    if not counts:
        return {"worst": None, "worst_trial": None, "median": None}
    worst = max(counts, key=counts.get)
    return {"worst": counts[worst], "worst_trial": int(worst),
            "median": float(np.median(list(counts.values())))}


def heading_draws(est: Estimates, sigma_theta2: float) -> dict:
    """How far each trial's heading readings sit from the truth on average, in units of
    the standard deviation of the mean of that many readings: ``z = mean(err) /
    sqrt(sigma_theta2 / n)`` (N(0, 1) for white readings of variance ``sigma_theta2``), with
    the share of the trial's estimates whose full-pose NEES is inside the 95 % gate.

    With one landmark in view only the heading sensor fixes the rotation about it, so a
    track follows a trial whose draw lies far out (its NEES leaves the gate) although the
    filter is consistent.

    Returns ``{"z": [per trial], "category": [per trial], "in_gate": [per trial, None
    without estimates], "mean_z2": float}`` (``mean_z2``: 1 for white readings; its
    sampling sd is ``sqrt(2 / trials)``).
    """
    if not (isinstance(sigma_theta2, (int, float)) and sigma_theta2 > 0):
        raise ValueError(f"sigma_theta2 must be a number > 0, got {sigma_theta2!r}")
    obs, v = est.obs, est.valid
    err = angle_residual(obs.heading, np.asarray(obs.poses)[:, 2])
    q = _step_nees(est)
    gate = chi2_gate(est.err.shape[1])
    z, cat, inside = [], [], []
    for t in np.unique(obs.trial).tolist():
        s = (obs.trial == t) & np.isfinite(err)
        if s.any():
            z.append(float(err[s].mean() / math.sqrt(sigma_theta2 / s.sum())))
            cat.append(CATEGORIES[int(obs.category[s][0])])
            sv = s & v
            inside.append(float(np.mean(q[sv] <= gate)) if sv.any() else None)
    return {"z": z, "category": cat, "in_gate": inside,
            "mean_z2": float(np.mean(np.square(z))) if z else None}


def range_labels(edges) -> list[str]:
    return [f"{a:.1f}-{b:.1f}" if math.isfinite(b) else f"{a:.1f}-inf"
            for a, b in zip(edges[:-1], edges[1:])]


def _by_range(values_range, edges):
    """Bin index per entry (-1 outside the edges)."""
    b = np.digitize(values_range, edges) - 1
    return np.where((b >= 0) & (b < len(edges) - 1), b, -1)


def grouped_stats(est: Estimates, mask, edges) -> dict:
    """STATS of ``mask``'s steps, with ``by_range``."""
    s = error_stats(est.err[mask], est.err_cov[mask], est.valid[mask])
    bins = _by_range(est.range, edges)
    s["by_range"] = {lab: error_stats(est.err[mask & (bins == i)],
                                      est.err_cov[mask & (bins == i)],
                                      est.valid[mask & (bins == i)])
                     for i, lab in enumerate(range_labels(edges))}
    return s


def summarise(est: Estimates, edges) -> dict:
    """RUN: ``{"all": STATS, "categories": {name: STATS}, "axes": [...]}``."""
    everything = np.ones(len(est.valid), bool)
    return {"axes": list(AXES[est.method]),
            "all": grouped_stats(est, everything, edges),
            "categories": {c: grouped_stats(est, est.obs.category == i, edges)
                           for i, c in enumerate(CATEGORIES)}}


def pixel_errors(obs: Observations, rig, landmarks):
    """Measured minus true ``[u_l, v_l, u_r, v_r]`` of every detection, with its range.

    Returns ``(err (m, 4), ranges (m,))``.
    """
    seen = np.all(np.isfinite(obs.pixels), axis=-1) & np.all(np.isfinite(obs.true_pixels), -1)
    _, ranges = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    return (obs.pixels - obs.true_pixels)[seen], ranges[seen]


def pixel_error_stats(err, ranges, edges) -> dict:
    """Pixel error statistics: per coordinate mean/std/rms, pooled u variance, disparity.

    ``sigma_u2`` is the pooled second moment of the u errors (left and right, bias
    included): the number the estimators' ``sigma_u2`` stands for.
    """
    def one(e):
        if len(e) == 0:
            return {"n": 0, "sigma_u2": None}
        u = e[:, [0, 2]]
        d = e[:, 0] - e[:, 2]
        return {"n": int(len(e)),
                "mean": nan_to_none(e.mean(0)), "std": nan_to_none(e.std(0)),
                "rms": nan_to_none(np.sqrt((e ** 2).mean(0))),
                "sigma_u2": nan_to_none(np.mean(u ** 2)),
                "var_u_about_mean": nan_to_none(u.var()),
                "disparity_mean": nan_to_none(d.mean()), "disparity_std": nan_to_none(d.std()),
                "corr_ul_ur": nan_to_none(np.corrcoef(u.T)[0, 1]) if len(e) > 2 else None,
                "max_abs_u": nan_to_none(np.abs(u).max())}
    out = one(err)
    out["columns"] = ["ul", "vl", "ur", "vr"]
    bins = _by_range(ranges, edges)
    out["by_range"] = {lab: one(err[bins == i]) for i, lab in enumerate(range_labels(edges))}
    return out


def detection_recall(obs: Observations, rig, landmarks, edges, border_margin_px: float,
                     max_range: float = 2.0) -> dict:
    """How many of the landmarks the robot could see were detected.

    A landmark counts as visible where its exact projection passes the one visibility rule
    (:func:`localization.visibility.visible`, ``border_margin_px``); detected where the
    observation has its pixels. Returns ``{"visible", "detected", "recall", "recall_within":
    recall of those within ``max_range`` m, "max_range", "by_range": {label: {"visible",
    "detected", "recall"}}}`` (recall None where nothing was visible).
    """
    seen = visible(rig, obs.true_pixels, border_margin_px)              # (n, L)
    found = seen & np.all(np.isfinite(obs.pixels), axis=-1)
    _, ranges = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])

    def one(mask):
        v, d = int(seen[mask].sum()), int(found[mask].sum())
        return {"visible": v, "detected": d, "recall": d / v if v else None}

    bins = _by_range(ranges, edges)
    out = one(np.ones_like(seen))
    out["recall_within"] = one(ranges <= max_range)["recall"]
    out["max_range"] = float(max_range)
    out["by_range"] = {lab: one(bins == i) for i, lab in enumerate(range_labels(edges))}
    return out


def calibrated_sigma_u2(pixel_stats: dict) -> float:
    """sigma_u2 that makes the estimators' model match the measured pixel error.

    The estimators assume independent u_l, u_r errors of variance ``sigma_u2``, so the
    disparity (which sets the range, the dominant error) has variance ``2 sigma_u2``. Rendered
    u_l and u_r errors are correlated, so the larger of the pooled u second moment and half
    the disparity second moment is taken: the model is then not overconfident on either.
    """
    d2 = pixel_stats["disparity_std"] ** 2 + pixel_stats["disparity_mean"] ** 2
    return float(max(pixel_stats["sigma_u2"], d2 / 2))


def _whitened_pixel_errors(obs: Observations) -> np.ndarray:
    """``(n, L, 2)`` each detection's ``(u_l, u_r)`` error against the exact projection,
    whitened by its own ``obs.pixel_cov`` where it has one (else taken as it is); NaN where
    not detected."""
    err = obs.pixels[..., [0, 2]] - obs.true_pixels[..., [0, 2]]             # (n, L, 2)
    cov = obs.pixel_cov
    has = np.isfinite(cov).all(axis=(-1, -2)) & np.isfinite(err).all(axis=-1)
    if has.any():
        white = np.linalg.solve(np.linalg.cholesky(cov[has]), err[has][..., None])[..., 0]
        err = err.copy()
        err[has] = white
    return err


def _lag_correlation(err, trial, lag: int) -> float | None:
    """``sum(e_k . e_{k-lag}) / sqrt(sum |e_k|^2 sum |e_{k-lag}|^2)`` over the pairs of one
    landmark's errors ``lag`` steps apart in the same trial; None without pairs."""
    same = (trial[lag:] == trial[:-lag])[:, None]
    a, b = err[lag:], err[:-lag]
    ok = np.isfinite(a).all(axis=-1) & np.isfinite(b).all(axis=-1) & same
    if not ok.any():
        return None
    a, b = a[ok], b[ok]
    return float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b)))


def pixel_error_correlation(obs: Observations) -> float | None:
    """Lag-1 autocorrelation of a landmark's ``(u_l, u_r)`` error between consecutive steps.

    The error of each detection against the exact projection, whitened by its own
    ``obs.pixel_cov`` where it has one (else taken as it is), paired with the same
    landmark's error one step earlier in the same trial; ``rho = sum(e_k . e_{k-1}) /
    sqrt(sum |e_k|^2 sum |e_{k-1}|^2)`` over all pairs, clipped to ``[0, 0.95]``. None
    without pairs. Rendered errors come from nearly the same view in consecutive steps and
    are strongly correlated (~0.65 with the default camera); the EKF inflates its pixel
    noise for it (:func:`localization.ekf.correlated_R`, with :func:`pixel_error_decay`).
    """
    return _lag1(_whitened_pixel_errors(obs), obs.trial)


def _lag1(err, trial) -> float | None:
    """:func:`pixel_error_correlation` of the whitened errors ``err``."""
    rho = _lag_correlation(err, trial, 1)
    return None if rho is None else min(max(rho, 0.0), 0.95)


def pixel_error_decay(obs: Observations, max_lag: int = 10) -> float | None:
    """How the pixel errors' correlation decays past lag 1: ``phi`` of the model ``c(k) =
    rho phi^(k-1)`` (``rho`` = :func:`pixel_error_correlation`, lag 1) fitted by least
    squares to the correlations at lags ``2..max_lag`` (measured as ``rho`` is), within
    ``[rho, 0.95]``; None where ``rho`` is None or 0, or no lag beyond 1 has pairs.

    ``phi = rho`` is an AR(1). Rendered errors are a white part (the frame's noise) plus a
    part that changes only as the view does (the view's systematic error), so their
    correlation falls fast over the first step and slowly after it: robot_qvga along the
    paper's trajectories (moved views, seeds 0 and 1) 0.66, 0.58, 0.52, 0.47 at lags 1-4 and
    0.41 at 10, ``phi`` 0.92-0.93, where an AR(1) of 0.66 gives 0.016 at lag 10. ``max_lag``
    of 10 steps covers the memory of the tracks' updates.
    """
    from scipy.optimize import minimize_scalar

    if not (isinstance(max_lag, (int, np.integer)) and max_lag >= 2):
        raise ValueError(f"max_lag must be an integer >= 2, got {max_lag!r}")
    err = _whitened_pixel_errors(obs)
    rho = _lag1(err, obs.trial)
    if not rho:
        return None
    lags, corr = [], []
    for lag in range(2, int(max_lag) + 1):
        c = _lag_correlation(err, obs.trial, lag)
        if c is not None:
            lags.append(lag)
            corr.append(c)
    if not lags:
        return None
    k, c = np.array(lags, dtype=float), np.array(corr)
    hi = max(rho, 0.95)
    res = minimize_scalar(lambda phi: float(np.sum((c - rho * phi ** (k - 1)) ** 2)),
                          bounds=(rho, hi), method="bounded", options={"xatol": 1e-6})
    return float(min(max(res.x, rho), hi))


#: The covariances :func:`propagation_coverage` sets side by side: two of the fix's
#: propagations (:data:`localization.globalfix.PROPAGATIONS`) and a Monte Carlo sample's.
PROPAGATION_COMPARISON = ("first_order", "unscented", "monte_carlo")


def propagation_coverage(obs: Observations, method: str, rig, landmarks, *, sigma_u2,
                         sigma_theta2, rng, edges, n_samples: int = 1000,
                         chunk: int = 200) -> dict:
    """Coverage of the position error by the covariances of three propagation methods.

    For every step the estimator runs on (the same measured inputs), the position (x, y)
    covariance is computed by first-order propagation (the estimator's own), the unscented
    transform and Monte Carlo (``n_samples`` draws), each centred on the first-order
    estimate; coverage is the fraction of steps whose position NEES is within the 95 %
    chi-square gate (2 dof), overall and by range; for the two-landmark method also of the
    full pose (3 dof) under ``"pose"``. Returns
    ``{propagation: {"all": frac, "by_range": {label: frac}, "n": {label: count}[, "pose":
    {...}]}}``.
    """
    from localization.propagation import monte_carlo, unscented

    est = estimate(obs, method, rig, landmarks, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2)
    rows, _, fn, args, kwargs = estimator_call(obs, method, rig, landmarks, sigma_u2=sigma_u2,
                                               sigma_theta2=sigma_theta2)
    ax = len(AXES[method])
    covs = {p: np.full((len(rows), ax, ax), np.nan) for p in PROPAGATION_COMPARISON}
    covs["first_order"] = est.err_cov[rows]
    for a in range(0, len(rows), chunk):
        sl = slice(a, a + chunk)
        cargs = [x if isinstance(x, type(rig)) else x[sl] for x in args]
        ckw = {k: (v[sl] if np.ndim(v) else v) for k, v in kwargs.items()}
        covs["unscented"][sl] = unscented(fn, *cargs, **ckw).cov[:, :ax, :ax]
        covs["monte_carlo"][sl] = monte_carlo(fn, *cargs, rng=rng, n_samples=n_samples,
                                              **ckw).cov[:, :ax, :ax]
    err = est.err[rows]
    ok = est.valid[rows]
    bins = _by_range(est.range[rows], edges)
    labels = range_labels(edges)

    def coverage(q, dof):
        inside = np.where(np.isfinite(q), q <= chi2_gate(dof), False)
        good = ok & np.isfinite(q)

        def frac(m):
            return nan_to_none(inside[m].mean()) if m.any() else None

        return {"all": frac(good),
                "by_range": {lab: frac(good & (bins == i)) for i, lab in enumerate(labels)},
                "n": {lab: int((good & (bins == i)).sum()) for i, lab in enumerate(labels)}}

    out = {}
    for p, c in covs.items():
        out[p] = coverage(mahalanobis2(err[:, :2], c[:, :2, :2]), 2)
        if ax > 2:  # the full pose, heading included
            out[p]["pose"] = coverage(mahalanobis2(err, c), ax)
    return out
