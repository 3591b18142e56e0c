"""Fitting the synthetic camera-noise model (:mod:`sim.synthetic_noise`) on rendered env
episodes, and measuring the synthetic sensor against the rendered one on the same
trajectories (``python -m sim.synthetic_fit --seeds 0-59``; ``stereo-soccer fit-noise
--synthetic`` fits and ships a model).

Apart from the model itself because it runs the env, which runs the synthetic sensor.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from localization.pixelnoise import PixelNoiseModel

from .synthetic_noise import (SyntheticNoiseModel, _bin, _ndtri, border_clearance, check_mode,
                              landmark_depth, predict_cov)

__all__ = ["ScanDrivePolicy", "collect_episodes", "fit_synthetic_model", "compare_sensors",
           "comparison_table"]


# ----------------------------------------------------------------------------- episodes
class ScanDrivePolicy:
    """The measurement's trajectories: drive and turn by piecewise-constant commands (new ones
    every ``hold`` steps), and point the head at a landmark plus an offset of up to ``offset``
    of the half field of view (so landmarks land across the whole image, edges included): the
    nearest landmark, or with probability ``far`` (drawn every ``hold`` steps) one chosen at
    random (so far ranges are seen too). All from the **true** pose and the policy's own
    generator seeded per episode: the same seed gives the same trajectory whatever the sensor
    sees. ``policy(info) -> action (3,)``."""

    def __init__(self, offset: float = 0.9, hold: int = 15, far: float = 0.4):
        self.offset, self.hold, self.far = float(offset), int(hold), float(far)

    def reset(self, env, seed: int) -> None:
        u = env.unwrapped
        self._rng = np.random.default_rng([int(seed), 7])
        self._robot, self._rig = u.robot, u.rig
        self._landmarks = u.config.scene.landmark_positions()
        self._dt, self._k = u.config.dt, 0
        self._cmd = self._off = self._which = None

    def __call__(self, info) -> np.ndarray:
        from localization.active import nearest_landmark_pan
        from localization.geometry import world_to_robot
        if self._k % self.hold == 0:
            self._cmd = np.array([self._rng.uniform(-0.3, 1.0), self._rng.uniform(-0.7, 0.7)])
            self._off = self._rng.uniform(-self.offset, self.offset) * 0.5 * self._rig.hfov
            pick = int(self._rng.integers(len(self._landmarks)))
            self._which = pick if self._rng.uniform() < self.far else None
        self._k += 1
        lim = self._robot.pan_limit
        pose = np.asarray(info["pose"])
        if self._which is None:
            target = nearest_landmark_pan(pose, self._rig, self._landmarks, lim)
        else:
            head = self._rig.robot_to_head(world_to_robot(pose, self._landmarks[self._which]), 0.0)
            target = math.atan2(head[1], head[0])
        target = float(np.clip(target + self._off, -lim, lim))
        pan_action = (target - float(info["pan"])) / (self._robot.max_pan_rate * self._dt)
        return np.array([*self._cmd, np.clip(pan_action, -1.0, 1.0)], dtype=np.float32)


def collect_episodes(seeds, steps: int = 100, *, sensor: str = "rendered",
                     synthetic_noise: str = "camera", progress=None, **env_kwargs) -> dict:
    """Run one env episode per seed (``tracking=True``, ``obs_mode="features"``, driven by
    :class:`ScanDrivePolicy` from the true pose) and record what it saw.

    Returns:
        a dict of arrays over episodes ``E``, steps ``S = steps + 1`` (the reset's included)
        and landmarks ``L``: ``true (E, S, L, 4)`` exact pixels, ``seen (E, S, L)`` the
        visibility rule, ``measured (E, S, L, 4)`` (NaN where not detected), ``cov (E, S, L,
        4, 4)`` (the detections' reported covariances, NaN where none), ``area (E, S, L)``
        (the left blob's area), ``pose (E, S, 3)``, ``fix_mean``, ``fix_cov``, ``track_mean``,
        ``track_cov`` ``(E, S, 3[, 3])`` (NaN where none), ``track_on (E, S)``; plus
        ``radii (L,)``, ``names``, ``rig``.
    """
    from localization.visibility import visible
    from .env import StereoSoccerEnv

    seeds = [int(s) for s in seeds]
    env = StereoSoccerEnv(sensor=sensor, obs_mode="features", tracking=True,
                          synthetic_noise=synthetic_noise, **env_kwargs)
    rig, names = env.rig, env.landmark_names
    lms = env.config.scene.landmark_positions()
    L, S, E = len(names), steps + 1, len(seeds)
    out = {"true": np.full((E, S, L, 4), np.nan), "seen": np.zeros((E, S, L), bool),
           "measured": np.full((E, S, L, 4), np.nan), "cov": np.full((E, S, L, 4, 4), np.nan),
           "area": np.full((E, S, L), np.nan), "pose": np.full((E, S, 3), np.nan)}
    for key in ("fix_mean", "track_mean"):
        out[key] = np.full((E, S, 3), np.nan)
    for key in ("fix_cov", "track_cov"):
        out[key] = np.full((E, S, 3, 3), np.nan)
    out["track_on"] = np.zeros((E, S), bool)
    policy = ScanDrivePolicy()
    try:
        for e, seed in enumerate(seeds):
            _, info = env.reset(seed=seed)
            policy.reset(env, seed)
            for k in range(S):
                if k:
                    _, _, _, _, info = env.step(policy(info))
                pose, pan = info["pose"], info["pan"]
                true = rig.project_world(pose[None], lms, pan)
                out["true"][e, k], out["seen"][e, k] = true, visible(rig, true)
                out["pose"][e, k] = pose
                for i, name in enumerate(names):
                    d = info["detections"].get(name)
                    if d is not None:
                        out["measured"][e, k, i] = d[:4]
                        out["area"][e, k, i] = d.area_left
                        if d.cov is not None:
                            out["cov"][e, k, i] = d.cov
                out["fix_mean"][e, k], out["fix_cov"][e, k] = info["estimate_mean"], \
                    info["estimate_cov"]
                out["track_on"][e, k] = info["track_initialized"]
                if info["track_initialized"]:
                    out["track_mean"][e, k], out["track_cov"][e, k] = info["track_mean"], \
                        info["track_cov"]
            if progress is not None:
                progress(e)
    finally:
        env.close()
    out["radii"] = np.array([lm.radius for lm in env.config.scene.landmarks])
    out["names"], out["rig"] = names, rig
    return out


# ----------------------------------------------------------------------------- fitting
RANGE_EDGES = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
#: Border clearance edges (apparent radii): the rendered detector drops a sphere cut by the
#: border, a step at ``q ~ 1`` (robot_qvga below 0.5 m: 15 % detected at 0.75-1, all at 1-1.25).
CLEARANCE_EDGES = (0.0, 0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.25, 2.0, 1e9)
#: Pixel errors beyond this (px, any coordinate) are taken as a wrong blob, not noise.
GROSS_PX = 3.0


def _lag_corr(z, ok, lag: int):
    """Pooled correlation of ``z (E, S, L, c)`` with itself ``lag`` steps earlier, over the
    pairs where ``ok (E, S, L)`` holds at both; (value, pairs)."""
    a, b = z[:, lag:], z[:, :-lag]
    m = ok[:, lag:] & ok[:, :-lag]
    if not m.any():
        return math.nan, 0
    a, b = a[m], b[m]
    return float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b))), int(m.sum())


def _fit_decay(c) -> tuple[float, float]:
    """``(rho, phi)`` of ``c(k) = rho phi^(k-1)`` fitted to correlations ``c`` at lags
    ``1..K`` (least squares over a grid of ``phi``, ``rho`` in closed form), ``rho <= phi``."""
    c = np.asarray(c, dtype=float)
    k = np.arange(1, len(c) + 1)
    ok = np.isfinite(c)
    best = (math.inf, 0.0, 0.0)
    for phi in np.linspace(0.0, 0.98, 197):
        basis = phi ** (k[ok] - 1.0)
        rho = float(np.clip(basis @ c[ok] / (basis @ basis), 0.0, phi))
        err = float(np.sum((c[ok] - rho * basis) ** 2))
        if err < best[0]:
            best = (err, rho, float(phi))
    return best[1], best[2]


def _fit_drop_rho(p1, p2, d1, d2) -> float:
    """Lag-1 correlation of the dropouts' Gaussian copula: maximum likelihood over a grid,
    from consecutive pairs' probabilities ``p1, p2`` and outcomes ``d1, d2`` (bool)."""
    from scipy.stats import multivariate_normal

    p1, p2 = np.clip(p1, 1e-4, 1 - 1e-4), np.clip(p2, 1e-4, 1 - 1e-4)
    keys, inv = np.unique(np.round(np.stack([p1, p2], 1), 3), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    outcome = 2 * d1.astype(int) + d2.astype(int)
    counts = np.zeros((len(keys), 4))
    np.add.at(counts, (inv, outcome), 1)
    best = (-math.inf, 0.0)
    for r in np.linspace(0.0, 0.95, 20):
        mvn = multivariate_normal([0.0, 0.0], [[1.0, r], [r, 1.0]])
        p11 = mvn.cdf(_ndtri(keys)).reshape(-1)
        q1, q2 = keys[:, 0], keys[:, 1]
        probs = np.stack([1 - q1 - q2 + p11, q2 - p11, q1 - p11, p11], 1)
        ll = float(np.sum(counts * np.log(np.maximum(probs, 1e-12))))
        if ll > best[0]:
            best = (ll, float(r))
    return best[1]


def fit_synthetic_model(data: dict, pixel_noise: PixelNoiseModel, *, camera: str,
                        fitted_on: dict | None = None) -> SyntheticNoiseModel:
    """Fit :class:`SyntheticNoiseModel` to rendered episodes (:func:`collect_episodes` with
    ``sensor="rendered"``) around the detector's ``pixel_noise`` model (module docstring):
    the blob area scale (median over uncut blobs), the per-range scales of the disparity,
    bearing and ``v`` second moments against the model's prediction (errors within
    :data:`GROSS_PX`), the whitened errors' decay ``rho phi^(k-1)`` over lags 1-10, the
    detection table (with 4 pseudo-counts at the range bin's own rate) and the dropouts'
    copula correlation."""
    rig, radii = data["rig"], data["radii"]
    true, seen, meas = data["true"], data["seen"], data["measured"]
    det = seen & np.isfinite(meas[..., 0])
    depth = landmark_depth(rig, true)
    r_nom = rig.f * radii / depth                                    # (E, S, L)
    q_nom = border_clearance(rig, true, r_nom)
    uncut = det & (q_nom > 2.0)
    ratio = data["area"][uncut] / (math.pi * r_nom[uncut] ** 2)
    area_scale = float(np.median(ratio)) if ratio.size else 1.0
    r_mod = math.sqrt(area_scale) * r_nom
    q = border_clearance(rig, true, r_mod)

    err = meas - true
    good = det & np.all(np.abs(np.nan_to_num(err, nan=1e9)) < GROSS_PX, axis=-1)
    C = predict_cov(pixel_noise, np.where(seen[..., None], true, 100.0),
                    np.where(seen, r_mod, 5.0))
    vd = C[..., 0, 0] + C[..., 2, 2] - 2 * C[..., 0, 2]
    vm = 0.25 * (C[..., 0, 0] + C[..., 2, 2] + 2 * C[..., 0, 2])
    ed, em = err[..., 0] - err[..., 2], 0.5 * (err[..., 0] + err[..., 2])
    b = _bin(np.where(np.isfinite(depth), depth, 1.0), RANGE_EDGES)
    nb = len(RANGE_EDGES) - 1
    scales = {"d": [], "m": [], "v": []}
    counts = []
    for j in range(nb):
        m = good & (b == j)
        counts.append(int(m.sum()))
        if m.sum() < 20:
            for key in scales:
                scales[key].append(math.nan)
            continue
        scales["d"].append(float(np.mean(ed[m] ** 2 / vd[m])))
        scales["m"].append(float(np.mean(em[m] ** 2 / vm[m])))
        scales["v"].append(float(np.mean(np.concatenate([err[..., 1][m] ** 2 / C[..., 1, 1][m],
                                                         err[..., 3][m] ** 2 / C[..., 3, 3][m]]
                                                        ))))
    for key, v in scales.items():  # bins without data take the nearest bin's scale
        v = np.array(v)
        have = np.flatnonzero(np.isfinite(v))
        if not len(have):
            v[:] = 1.0
        else:
            v = v[have[np.argmin(np.abs(np.arange(nb)[:, None] - have[None]), axis=1)]]
        scales[key] = v

    # The whitened errors (under the scaled covariance) and their decay over lags 1-10.
    model0 = SyntheticNoiseModel(camera=camera, pixel_noise=pixel_noise,
                                 range_edges=RANGE_EDGES, scale_d=scales["d"],
                                 scale_m=scales["m"], scale_v=scales["v"],
                                 clearance_edges=CLEARANCE_EDGES,
                                 detect_prob=np.ones((nb, len(CLEARANCE_EDGES) - 1)),
                                 rho=0.0, phi=0.0, drop_rho=0.0, area_scale=area_scale)
    T = model0.scale_matrix(depth)
    chol = np.linalg.cholesky(T @ C @ np.swapaxes(T, -1, -2) + 1e-12 * np.eye(4))
    z = np.linalg.solve(chol, np.nan_to_num(err)[..., None])[..., 0]
    z = np.where(good[..., None], z, 0.0)[..., [0, 2]]  # (u_l, u_r): what the estimators use
    lags = [_lag_corr(z, good, k) for k in range(1, 11)]
    rho, phi = _fit_decay([c for c, _ in lags])

    # Detection probability per (range, clearance) cell, shrunk (4 pseudo-counts) to the
    # clearance bin's rate over all ranges (the border's step is the same at every range).
    bq = _bin(np.nan_to_num(q, nan=0.0), CLEARANCE_EDGES)
    ne = len(CLEARANCE_EDGES) - 1
    prob = np.zeros((nb, ne))
    n_cell = np.zeros((nb, ne), int)
    for i in range(ne):
        mi = seen & (bq == i)
        base = float(det[mi].mean()) if mi.any() else 1.0
        for j in range(nb):
            m = mi & (b == j)
            n_cell[j, i] = int(m.sum())
            prob[j, i] = (det[m].sum() + 4.0 * base) / (m.sum() + 4.0)
    pcell = prob[b, bq]
    pair = seen[:, 1:] & seen[:, :-1]
    drop_rho = _fit_drop_rho(pcell[:, 1:][pair], pcell[:, :-1][pair], det[:, 1:][pair],
                             det[:, :-1][pair])
    extra = ~seen & np.isfinite(meas[..., 0])
    info = dict(fitted_on or {})
    info.update({"episodes": int(true.shape[0]), "steps_per_episode": int(true.shape[1]),
                 "detections": int(det.sum()), "gross_errors": int((det & ~good).sum()),
                 "detections_outside_rule": int(extra.sum()),
                 "detections_per_range_bin": counts, "landmark_steps_per_cell":
                 n_cell.tolist(), "lag_correlations": [None if not math.isfinite(c) else
                                                       round(c, 4) for c, _ in lags]})
    return SyntheticNoiseModel(camera=camera, pixel_noise=pixel_noise, range_edges=RANGE_EDGES,
                               scale_d=scales["d"], scale_m=scales["m"], scale_v=scales["v"],
                               clearance_edges=CLEARANCE_EDGES, detect_prob=prob, rho=rho,
                               phi=max(phi, rho), drop_rho=drop_rho, area_scale=area_scale,
                               fitted_on=info)


# ----------------------------------------------------------------------------- measuring
#: Range bins (m) of the comparison's detection rates.
COMPARE_EDGES = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)


def _episode_stats(data: dict, edges=COMPARE_EDGES) -> dict:
    """Per-episode sums of :func:`compare_sensors`' quantities (so that they pool and
    bootstrap over episodes)."""
    from localization import wrap_angle

    rig = data["rig"]
    E = data["true"].shape[0]
    pose = data["pose"]
    terr = np.hypot(*(data["track_mean"][..., :2] - pose[..., :2]).transpose(2, 0, 1))
    res = data["track_mean"] - pose
    res[..., 2] = wrap_angle(res[..., 2])
    on = data["track_on"] & np.all(np.isfinite(data["track_cov"]), axis=(-1, -2))
    P = np.where(on[..., None, None], data["track_cov"], np.eye(3))
    nees = np.einsum("...i,...ij,...j->...", np.nan_to_num(res),
                     np.linalg.inv(P), np.nan_to_num(res))
    fe = data["fix_mean"][..., :2] - pose[..., :2]
    fs = np.sqrt(np.stack([data["fix_cov"][..., 0, 0], data["fix_cov"][..., 1, 1]], -1))
    fvalid = np.all(np.isfinite(fe), -1) & np.all(np.isfinite(fs), -1)
    within = np.abs(np.nan_to_num(fe)) <= np.nan_to_num(fs)
    depth = landmark_depth(rig, data["true"])
    b = np.searchsorted(np.asarray(edges), np.nan_to_num(depth, nan=-1.0), side="right") - 1
    det = data["seen"] & np.isfinite(data["measured"][..., 0])
    nb = len(edges) - 1
    seen_b = np.stack([(data["seen"] & (b == j)).sum(axis=(1, 2)) for j in range(nb)], 1)
    det_b = np.stack([(det & (b == j)).sum(axis=(1, 2)) for j in range(nb)], 1)
    return {"track_errors": [terr[e][on[e]] for e in range(E)],
            "nees_in_gate": (on & (nees <= 7.815)).sum(1), "nees_sum": np.where(on, nees, 0)
            .sum(1), "track_steps": on.sum(1), "fix_within": (within & fvalid[..., None])
            .sum(axis=(1, 2)), "fix_axes": 2 * fvalid.sum(1), "fix_steps": fvalid.sum(1),
            "steps": np.full(E, data["true"].shape[1]), "seen_bins": seen_b, "det_bins": det_b}


def _pooled(st: dict, idx) -> dict:
    """The comparison's quantities pooled over episodes ``idx``."""
    te = np.concatenate([st["track_errors"][i] for i in idx])
    ts = st["track_steps"][idx].sum()
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"track_error_median": float(np.median(te)) if te.size else math.nan,
                "track_nees_in_95_gate": float(st["nees_in_gate"][idx].sum() / ts),
                "track_nees_mean": float(st["nees_sum"][idx].sum() / ts),
                "fix_within_1sigma": float(st["fix_within"][idx].sum()
                                           / st["fix_axes"][idx].sum()),
                "fix_rate": float(st["fix_steps"][idx].sum() / st["steps"][idx].sum()),
                "detection_rate": (st["det_bins"][idx].sum(0)
                                   / st["seen_bins"][idx].sum(0)).tolist(),
                "landmark_steps": st["seen_bins"][idx].sum(0).tolist()}


def compare_sensors(seeds, steps: int = 100, *, camera: str = "robot_qvga",
                    sensors=("rendered", "camera", "paper"), n_boot: int = 1000,
                    boot_seed: int = 0, data: dict | None = None, progress=None) -> dict:
    """The rendered and the synthetic sensors on the same trajectories: one episode per
    seed for each (:func:`collect_episodes`: the same start, the same
    :class:`ScanDrivePolicy` path from the true pose, ``tracking=True``).

    Quantities (pooled over episodes): the EKF track's median position error, its 3-DOF
    NEES within the 95 % gate (7.81) and mean NEES; the global fix's within-1-sigma fraction
    (``|e_x| <= sigma_x`` and the same for y, both axes pooled) and the share of steps with
    a fix; the detection rate (detections of the landmarks the visibility rule admits) per
    range bin of :data:`COMPARE_EDGES`. For each synthetic sensor the ratios to the rendered
    one (and the detection rates' differences, points) with 5-95 % bootstrap bands over
    episodes (resampled in pairs: the same episodes for both).

    Args:
        seeds: the episodes' seeds; steps: steps per episode after the reset.
        sensors: ``"rendered"`` and any of :data:`NOISE_MODES` (synthetic).
        data: already collected episodes by sensor name (skips collecting those).
    Returns:
        ``{"seeds", "steps", "camera", "range_edges", "results": {sensor: pooled}, "vs_rendered":
        {sensor: {quantity: {"value", "band"}}}}``.
    """
    seeds = [int(s) for s in seeds]
    data = dict(data or {})
    for name in sensors:
        if name not in data:
            kw = ({"sensor": "rendered"} if name == "rendered"
                  else {"sensor": "synthetic", "synthetic_noise": check_mode(name)})
            data[name] = collect_episodes(seeds, steps, camera=camera, progress=progress, **kw)
    stats = {name: _episode_stats(data[name]) for name in sensors}
    E = len(seeds)
    out = {"seeds": seeds, "steps": int(steps), "camera": camera,
           "range_edges": list(COMPARE_EDGES),
           "results": {n: _pooled(stats[n], np.arange(E)) for n in sensors}, "vs_rendered": {}}
    if "rendered" not in sensors:
        return out
    rng = np.random.default_rng(boot_seed)
    boots = [rng.integers(0, E, E) for _ in range(n_boot)]
    ref = out["results"]["rendered"]
    for name in sensors:
        if name == "rendered":
            continue
        res = out["results"][name]
        cmp = {}
        for key in ("track_error_median", "fix_within_1sigma", "track_nees_in_95_gate"):
            band = []
            for idx in boots:
                a, r = _pooled(stats[name], idx)[key], _pooled(stats["rendered"], idx)[key]
                band.append(a / r)
            cmp[key + "_ratio"] = {"value": res[key] / ref[key],
                                   "band": np.nanpercentile(band, [5, 95]).tolist()}
        diff = 100 * (np.array(res["detection_rate"]) - np.array(ref["detection_rate"]))
        bands = []
        for idx in boots:
            bands.append(100 * (np.array(_pooled(stats[name], idx)["detection_rate"])
                                - np.array(_pooled(stats["rendered"], idx)["detection_rate"])))
        with np.errstate(invalid="ignore"):
            lo, hi = np.nanpercentile(np.array(bands), [5, 95], axis=0)
        cmp["detection_rate_points"] = {"value": diff.tolist(),
                                        "band": [lo.tolist(), hi.tolist()]}
        out["vs_rendered"][name] = cmp
    return out


def _f(x, fmt="{:.3f}"):
    return "—" if x is None or not math.isfinite(x) else fmt.format(x)


def comparison_table(result: dict) -> str:
    """A markdown table of :func:`compare_sensors`' result."""
    sensors = list(result["results"])
    lines = ["| quantity | " + " | ".join(sensors) + " |",
             "|---|" + "---|" * len(sensors)]
    rows = (("EKF median position error (m)", "track_error_median", "{:.4f}"),
            ("EKF NEES in 95 % gate", "track_nees_in_95_gate", "{:.3f}"),
            ("EKF mean NEES (3-DOF)", "track_nees_mean", "{:.2f}"),
            ("fix within 1 sigma (x, y pooled)", "fix_within_1sigma", "{:.3f}"),
            ("steps with a fix", "fix_rate", "{:.3f}"))
    for label, key, fmt in rows:
        cells = []
        for n in sensors:
            cell = _f(result["results"][n][key], fmt)
            v = result["vs_rendered"].get(n, {}).get(key + "_ratio")
            if v is not None:
                cell += f" (x{v['value']:.2f}, {v['band'][0]:.2f}-{v['band'][1]:.2f})"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    edges = result["range_edges"]
    ref = result["results"].get("rendered")
    for j in range(len(edges) - 1):
        cells = []
        for n in sensors:
            r = result["results"][n]
            cell = f"{_f(100 * r['detection_rate'][j], '{:.1f}')} %"
            v = result["vs_rendered"].get(n, {}).get("detection_rate_points")
            if v is not None and math.isfinite(v["value"][j]):
                cell += (f" ({v['value'][j]:+.1f}, {v['band'][0][j]:+.1f} to "
                         f"{v['band'][1][j]:+.1f})")
            cells.append(cell)
        n_ls = ref["landmark_steps"][j] if ref else ""
        lines.append(f"| detected, {edges[j]:g}-{edges[j + 1]:g} m (n = {n_ls}) | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def _seed_list(text: str) -> list[int]:
    """``"0-29"`` or ``"1,4,7"`` -> seeds."""
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def main(argv=None) -> int:
    """``python -m sim.synthetic_fit --seeds 0-59``: :func:`compare_sensors` on the
    rendered camera and the synthetic sensors, printed as a markdown table (and saved with
    ``--json``)."""
    import argparse
    import shlex
    import sys

    ap = argparse.ArgumentParser(prog="python -m sim.synthetic_fit",
                                 description="rendered vs synthetic sensors on the same "
                                             "trajectories")
    ap.add_argument("--seeds", default="0-59", help="episode seeds, e.g. 0-59 or 1,2,3")
    ap.add_argument("--steps", type=int, default=100, help="steps per episode")
    ap.add_argument("--camera", default="robot_qvga", help="camera preset")
    ap.add_argument("--json", default=None, help="also write the result here")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    try:
        seeds = _seed_list(args.seeds)
    except ValueError:
        ap.error(f"--seeds: need e.g. 0-59 or 1,2,3, got {args.seeds!r}")
    from tqdm import tqdm

    with tqdm(total=3 * len(seeds), file=sys.stderr, disable=args.quiet) as bar:
        res = compare_sensors(seeds, args.steps, camera=args.camera,
                              progress=lambda i: bar.update())
    res["command"] = "python -m sim.synthetic_fit " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    print(comparison_table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
