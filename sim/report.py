"""Figures and the markdown report of the paper's experiment (from :mod:`sim.experiment`).

Figures (matplotlib, Agg backend), all PNG:

* ``fig3_<mode>.png``: the paper's Fig. 3 for the single-landmark method: per category the
  true paths, and the stacked x / y errors (black bars) with the +-sigma bound (red curve).
* ``fig4_<mode>.png``: the paper's Fig. 4 for the two-landmark method: true (+) and
  computed (.) positions joined by segments, landmarks as circles.
* ``fig_propagation_coverage.png``: fraction of position errors inside the 95 % chi-square
  gate against range, for first-order, unscented and Monte Carlo propagation.
* ``fig_error_vs_range.png``: position RMSE and median predicted sigma against range.
* ``fig_pixel_error.png`` (rendered mode): detected minus true pixel coordinates vs range.
* ``fig_ekf_<mode>.png``: per category, the position error of the EKF track against that of
  the single-landmark global fixes, step by step, with the track's predicted sigma.

``report.md`` sets the measured numbers beside the paper's claims; every verdict is
computed from the summary.
"""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np

from .experiment import CATEGORIES, Estimates, pixel_errors
from .config import SceneConfig

EXPECTED_1S, EXPECTED_2S = 0.683, 0.954
# A per-axis coverage inside these bands counts as consistent (sampling spread for a few
# hundred correlated steps is a few per cent).
BAND_1S, BAND_2S = (0.60, 0.77), (0.90, 0.99)
MIN_BIN = 20  # estimates a range bin needs to enter a verdict


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    """Lay out, write as PNG at 72 dpi quantised to a 256-colour palette (small files for
    the docs), and close the figure."""
    import io

    from PIL import Image

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=72, format="png")
    _plt().close(fig)
    buf.seek(0)
    Image.open(buf).convert("RGB").quantize(colors=256).save(path, optimize=True)


def _field(ax, scene_cfg: SceneConfig, landmark_marker="o"):
    L, W = scene_cfg.field_length, scene_cfg.field_width
    ax.add_patch(_plt().Rectangle((-L / 2, -W / 2), L, W, fill=False, color="0.5", lw=1))
    for lm in scene_cfg.landmarks:
        ax.plot(lm.position[0], lm.position[1], landmark_marker, ms=9, mfc="none",
                mec=lm.rgba[:3], mew=2)
    ax.set_aspect("equal")
    ax.set_xlim(-L / 2 - 0.25, L / 2 + 0.25)
    ax.set_ylim(-W / 2 - 0.2, W / 2 + 0.2)


def fig3(est: Estimates, scene_cfg: SceneConfig, path, title: str):
    """The paper's Fig. 3 for ``est`` (single-landmark method)."""
    plt = _plt()
    fig, axes = plt.subplots(4, 3, figsize=(15, 13), gridspec_kw={"width_ratios": [1, 1.6, 1.6]})
    obs = est.obs
    sig = np.sqrt(np.diagonal(est.err_cov, axis1=1, axis2=2))
    for r, cat in enumerate(CATEGORIES):
        m = obs.category == r
        ax = axes[r, 0]
        _field(ax, scene_cfg)
        for t in np.unique(obs.trial[m]):
            p = obs.poses[obs.trial == t]
            ax.plot(p[:, 0], p[:, 1], "-", lw=1.2)
            ax.quiver(p[::10, 0], p[::10, 1], np.cos(p[::10, 2]), np.sin(p[::10, 2]),
                      angles="xy", scale=18, width=0.004, color="0.3")
        ax.set_title(f"{cat}: {len(np.unique(obs.trial[m]))} trials (paths, heading)")
        ok = m & est.valid
        for c, axis in ((1, 0), (2, 1)):
            ax = axes[r, c]
            e, s = est.err[ok, axis], sig[ok, axis]
            k = np.arange(len(e))
            ax.bar(k, e, width=1.0, color="k", label="error")
            ax.plot(k, s, "r-", lw=1, label=r"$\pm\sigma$")
            ax.plot(k, -s, "r-", lw=1)
            lim = np.nanpercentile(np.abs(np.concatenate([e, 2 * s])), 99) if len(e) else 1
            ax.set_ylim(-lim, lim)
            ax.set_xlim(-0.5, max(len(e), 1) - 0.5)
            name = "xy"[axis]
            inside = np.mean(np.abs(e) <= s) if len(e) else float("nan")
            ax.set_title(f"{cat}: {name} error, {len(e)} estimates, {100 * inside:.0f} % within "
                         r"$\pm\sigma$")
            ax.set_ylabel(f"{name} error (m)")
            if r == 3:
                ax.set_xlabel("estimate (stacked over the category's trials)")
            if r == 0 and c == 1:
                ax.legend(loc="upper right")
    fig.suptitle(title, fontsize=14)
    _save(fig, path)


def fig4(est: Estimates, scene_cfg: SceneConfig, path, title: str):
    """The paper's Fig. 4 for ``est`` (two-landmark method)."""
    plt = _plt()
    from matplotlib.collections import LineCollection

    fig, axes = plt.subplots(2, 2, figsize=(13, 10.5))
    obs = est.obs
    for ax, (r, cat) in zip(axes.ravel(), enumerate(CATEGORIES)):
        _field(ax, scene_cfg)
        m = (obs.category == r) & est.valid
        true, calc = obs.poses[m, :2], est.mean[m, :2]
        ax.add_collection(LineCollection(np.stack([true, calc], axis=1), colors="tab:blue",
                                         linewidths=0.7))
        ax.plot(true[:, 0], true[:, 1], "k+", ms=6, label="true (+)")
        ax.plot(calc[:, 0], calc[:, 1], ".", color="tab:red", ms=4, label="computed (·)")
        steps = int((obs.category == r).sum())
        ax.set_title(f"{cat}: {int(m.sum())} of {steps} steps estimated")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[0, 0].legend(loc="lower left", fontsize=9)
    fig.suptitle(title, fontsize=14)
    _save(fig, path)


def _bin_x(labels):
    """Bin centres for plotting (the open last bin is drawn half a bin past its start)."""
    xs = []
    for lab in labels:
        a, b = lab.split("-")
        a = float(a)
        xs.append(a + 0.25 if b == "inf" else (a + float(b)) / 2)
    return np.array(xs)


def fig_propagation(summary: dict, path):
    plt = _plt()
    prop = summary.get("propagation", {})
    fig, axes = plt.subplots(1, 3, figsize=(17, 5))
    styles = {"first_order": ("tab:red", "o"), "unscented": ("tab:green", "s"),
              "monte_carlo": ("tab:blue", "^")}
    panels = (("single", None, "single-landmark: position (x, y), 2 dof"),
              ("two", None, "two-landmark: position (x, y), 2 dof"),
              ("two", "pose", "two-landmark: full pose (x, y, θ), 3 dof"))
    for ax, (method, sub, title) in zip(axes, panels):
        lowest = 0.85
        for run, res in prop.items():
            if not run.endswith("/" + method):
                continue
            ls = "-" if run.startswith("synthetic") else "--"
            for p, (col, mk) in styles.items():
                r = res[p] if sub is None else res[p][sub]
                labs = list(r["by_range"])
                y = np.array([np.nan if r["by_range"][b] is None or r["n"][b] < 5
                              else r["by_range"][b] for b in labs])
                if np.isfinite(y).any():
                    lowest = min(lowest, np.nanmin(y))
                ax.plot(_bin_x(labs), y, ls, color=col, marker=mk,
                        label=f"{p.replace('_', ' ')} ({run.split('/')[0]})")
        ax.axhline(0.95, color="k", lw=0.8, ls=":")
        ax.set_title(title)
        ax.set_xlabel("range to the (farther) landmark used (m)")
        ax.set_ylim(max(lowest - 0.05, 0), 1.01)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    axes[0].set_ylabel("fraction of estimates inside the 95 % χ² gate")
    fig.suptitle("Coverage against range: first-order, unscented and Monte Carlo propagation")
    _save(fig, path)


def fig_error_vs_range(summary: dict, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax, method in zip(axes, ("single", "two")):
        snapshot_runs = [(r, v) for r, v in summary["runs"].items() if not r.endswith("/ekf")]
        for i, (run, res) in enumerate(snapshot_runs):  # colours as without the EKF runs
            if not run.endswith("/" + method):
                continue
            br = res["all"]["by_range"]
            labs = [b for b in br if br[b]["estimates"] >= MIN_BIN // 2]
            if not labs:
                continue
            x = _bin_x(labs)
            rmse = [math.hypot(*br[b]["rmse"][:2]) for b in labs]
            sig = [math.hypot(*br[b]["median_sigma"][:2]) for b in labs]
            col = f"C{i}"
            ax.plot(x, rmse, "-", marker="os^"[i % 3], color=col, label=f"{run}: RMSE")
            ax.plot(x, sig, "--", color=col, label=f"{run}: median predicted $\\sigma$")
        ax.set_yscale("log")
        ax.set_xlabel("range to the (farther) landmark used (m)")
        ax.set_ylabel("position error / sigma (m)")
        ax.set_title(f"{method}-landmark method: error and uncertainty vs range")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    _save(fig, path)


def fig_pixel_error(ests: dict, scene_cfg: SceneConfig, path, calibrated_sigma_u2=None):
    plt = _plt()
    rig = scene_cfg.make_rig()
    lm = scene_cfg.landmark_positions()
    parts = [pixel_errors(e.obs, rig, lm) for n, e in ests.items()
             if n.startswith("rendered/") and e.method != "ekf"]  # ekf: the single run's obs
    err = np.concatenate([p[0] for p in parts])
    rng = np.concatenate([p[1] for p in parts])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (lab, e) in zip(axes, (("u_l", err[:, 0]), ("u_r", err[:, 2]),
                                   ("disparity u_l - u_r", err[:, 0] - err[:, 2]))):
        ax.plot(rng, e, ".", ms=2, alpha=0.5)
        ax.axhline(0, color="k", lw=0.5)
        k = 2 if "disp" in lab else 1
        for s in (1, -1):
            ax.axhline(s * math.sqrt(0.9 * k), color="r", ls="--",
                       lw=1, label=r"paper's $\pm\sigma$ (0.9 px$^2$)" if s > 0 else None)
            if calibrated_sigma_u2:
                ax.axhline(s * math.sqrt(calibrated_sigma_u2 * k), color="g", ls="-", lw=1,
                           label=rf"calibrated $\pm\sigma$ ({calibrated_sigma_u2:.4f} px$^2$)"
                           if s > 0 else None)
        ax.set_title(f"{lab}: detected - true, rms {np.sqrt(np.mean(e ** 2)):.3f} px")
        ax.set_xlabel("range (m)")
        ax.set_ylabel("pixels")
        ax.legend(fontsize=8)
    _save(fig, path)


def fig_ekf(ekf: Estimates, single: Estimates, path, title: str):
    """Position error (m) per step of the EKF track and of the single-landmark fixes."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(13, 11))
    obs = ekf.obs
    for ax, (r, cat) in zip(axes, enumerate(CATEGORIES)):
        m = obs.category == r
        k = np.arange(int(m.sum()))
        e_fix = np.hypot(*single.err[m, :2].T)
        e_trk = np.hypot(*ekf.err[m, :2].T)
        s_trk = np.sqrt(ekf.cov[m, 0, 0] + ekf.cov[m, 1, 1])
        ax.plot(k, e_fix, ".", color="0.6", ms=3, label="single-landmark fix")
        ax.plot(k, e_trk, "-", color="tab:blue", lw=1, label="EKF track")
        ax.plot(k, s_trk, "--", color="tab:red", lw=0.8, label=r"EKF $\sqrt{tr\,\Sigma_p}$")
        for b in np.flatnonzero(np.diff(obs.trial[m])) + 0.5:
            ax.axvline(b, color="k", lw=0.4, alpha=0.4)
        top = np.nanpercentile(np.concatenate([e_fix, 2 * s_trk]), 98) if len(k) else 1.0
        ax.set_ylim(0, top if np.isfinite(top) and top > 0 else 1.0)
        ax.set_xlim(-0.5, max(len(k), 1) - 0.5)
        ax.set_title(f"{cat}: position error (trials stacked, separated by thin lines)")
        ax.set_ylabel("m")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("step")
    fig.suptitle(title, fontsize=13)
    _save(fig, path)


def _pos_rmse(stats):
    return math.hypot(*stats["rmse"][:2]) if stats["estimates"] else None


def ekf_section(summary: dict) -> list[str]:
    """Markdown lines: per mode and category, the EKF track against the single fixes."""
    runs, cfg = summary["runs"], summary["config"]
    modes = [m for m in ("synthetic", "rendered", "rendered_calibrated")
             if f"{m}/ekf" in runs and f"{m}/single" in runs]
    if not modes:
        return []
    lines = ["", "## EKF tracking against the single-landmark global fixes", "",
             "Run `<mode>/ekf`: an iterated EKF (`localization.ekf.EKFTracker`) per trial on "
             "the *single* run's observations (same images, detections and heading "
             "measurements; the head points at the nearest landmark, not by `best_pan`), "
             "initialised from the first valid global fix (`localization.globalfix.global_fix`"
             "), then each step predicted with odometry and updated with every detected "
             "landmark's stereo pixels (u_l, u_r) and the measured heading, chi-square gated. "
             "Odometry: the robot-frame velocities [v_x, v_y, ω] between consecutive true "
             f"poses over {cfg.get('odometry_dt', 0.1)} s per step, plus N(0, "
             f"({cfg.get('odometry_sigma_v', 0.02)} m/s)²) on v_x and v_y and N(0, "
             f"({cfg.get('odometry_sigma_omega', 0.05)} rad/s)²) on ω (the tracker's Q uses "
             "the same σ; holonomic, because the paper's rectangle trials move sideways). "
             "Position RMSE = sqrt(RMSE_x² + RMSE_y²); NEES of the full pose (3 dof: median "
             "2.37, mean 3, 95 % gate 7.81). rendered_calibrated/ekf assumes the calibrated "
             "σ_u²; rendered/ekf the paper's 0.9 px², far above the rendered pixel error.", "",
             "| Run | category | EKF position RMSE (m) | single position RMSE (m) | EKF / single "
             "| EKF median / mean NEES | EKF NEES in 95 % gate | estimates: EKF / single / steps |",
             "|---|---|---|---|---|---|---|---|"]
    for mode in modes:
        ek, si = runs[f"{mode}/ekf"], runs[f"{mode}/single"]
        for cat in ("all",) + tuple(CATEGORIES):
            a = ek["all"] if cat == "all" else ek["categories"][cat]
            b = si["all"] if cat == "all" else si["categories"][cat]
            re, rs = _pos_rmse(a), _pos_rmse(b)
            ratio = f"{re / rs:.2f}" if re is not None and rs else "n/a"
            lines.append(f"| {mode}/ekf | {cat} | {_fmt(re)} | {_fmt(rs)} | {ratio} | "
                         f"{_fmt(a['median_nees'])} / {_fmt(a['mean_nees'])} | "
                         f"{_fmt(a['nees_within_95'], True)} | {a['estimates']} / "
                         f"{b['estimates']} / {a['steps']} |")
    return lines


# ---------------------------------------------------------------------------------------------
# verdicts

def _fmt(v, pct=False):
    if v is None:
        return "n/a"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, pct) for x in v)
    return f"{100 * v:.1f} %" if pct else f"{v:.3g}"


def coverage_verdict(stats: dict) -> str:
    """Verdict on the marginal (per-axis) coverage and on the joint NEES gate."""
    c1, c2 = stats["within_1sigma"], stats["within_2sigma"]
    if not c1 or any(v is None for v in c1 + c2):
        return "no estimates"
    if all(BAND_1S[0] <= a <= BAND_1S[1] for a in c1) and all(BAND_2S[0] <= b <= BAND_2S[1]
                                                              for b in c2):
        marg = "consistent"
    elif all(a >= BAND_1S[0] for a in c1) and all(b >= BAND_2S[0] for b in c2):
        marg = "conservative (bound too loose)"
    else:
        marg = "overconfident (errors exceed the bound)"
    gate = stats.get("nees_within_95")
    if gate is not None and gate < 0.85:
        return (f"per axis {marg}; but the joint {stats['nees_dof']}-D NEES is inside its 95 % "
                f"gate for only {100 * gate:.0f} % of estimates (the joint covariance is "
                "overconfident in some direction)")
    return marg


def _pixel_verdict(measured, assumed) -> str:
    """Is the assumed pixel variance right (within a factor of 2) for the measured one?"""
    if measured < assumed / 2:
        return f"{assumed} px² is pessimistic for this pipeline"
    if measured > assumed * 2:
        return f"{assumed} px² is optimistic for this pipeline"
    return f"consistent with {assumed} px²"


def _populated(by_range):
    return [b for b, s in by_range.items() if s["estimates"] >= MIN_BIN]


def range_trend(stats: dict):
    """``(near_bin, far_bin, rmse_near, rmse_far, sigma_near, sigma_far, worst_2sigma)``
    over the populated range bins (position: hypot of x and y), or None."""
    bins = _populated(stats["by_range"])
    if len(bins) < 2:
        return None
    br = stats["by_range"]
    near, far = bins[0], bins[-1]
    pos = lambda b, key: math.hypot(*br[b][key][:2])  # noqa: E731
    worst = min(min(br[b]["within_2sigma"][:2]) for b in bins)
    return near, far, pos(near, "rmse"), pos(far, "rmse"), pos(near, "median_sigma"), \
        pos(far, "median_sigma"), worst


def report_markdown(summary: dict, figures: dict, wall_time_s: float | None = None,
                    command: str | None = None, fig_prefix: str = "") -> str:
    """The report: figures, and a table of the paper's claims beside this run's numbers."""
    runs = summary["runs"]
    cfg = summary["config"]
    lines = ["# Reproduction of Bais et al., Section 3", ""]
    lines.append(f"Trials: {cfg.get('n_trials', '?')} ({cfg.get('n_steps_total', '?')} steps), "
                 f"sigma_u2 = {cfg['sigma_u2']} px^2, sigma_theta^2 = "
                 f"{cfg['sigma_theta2_deg2']:.2f} deg^2, seed {cfg['seed']}, modes "
                 f"{', '.join(cfg['modes'])}.")
    if command:
        lines.append(f"Command: `{command}`" + (
            f" (experiment {wall_time_s:.1f} s wall time, {summary['config'].get('workers', 1)} "
            "worker(s); figures and interpreter start-up come on top)."
            if wall_time_s is not None else "."))
    lines += ["", "Head pointing: for the single-landmark method the head pans to the nearest "
              "landmark whose bearing is within the pan limits "
              f"(±{cfg['scene']['pan_limit_deg']:.0f}°); for the two-landmark method to the "
              "mid-bearing of the closest landmark pair (smallest range to its farther "
              "landmark) whose angular separation fits the horizontal field of view less "
              f"{cfg['fov_margin_deg']:.0f}° on each side (else as for single). The single method "
              "uses the seen landmark with the largest disparity, the two-landmark method the "
              "two with the largest disparities. Synthetic: exact projections + N(0, σ_u²) on "
              "every pixel coordinate, seen when inside both images. Rendered: MuJoCo images -> "
              "localization.vision.detect_landmarks; rendered_calibrated re-runs the estimators on "
              "the same detections with σ_u² calibrated from their error against the true "
              "projections (the larger of the u error second moment and half the disparity "
              "error second moment, since u_l and u_r errors are correlated)."]
    lines += ["", "## Claims and findings", "",
              "| Paper's claim | Run | Measured | Verdict |", "|---|---|---|---|"]
    for name, run in runs.items():
        a = run["all"]
        meas = (f"within 1σ {_fmt(a['within_1sigma'], True)} (expect 68.3); within 2σ "
                f"{_fmt(a['within_2sigma'], True)} (expect 95.4); median NEES "
                f"{_fmt(a['median_nees'])} (χ²({a['nees_dof']}) median "
                f"{[0, 0.455, 1.386, 2.366][a['nees_dof']]})")
        if "median_nees_xy" in a:
            meas += f"; position-only median NEES {_fmt(a['median_nees_xy'])} (expect 1.39)"
        lines.append(f"| the error is well bounded by ±σ | {name} | {meas} | "
                     f"{coverage_verdict(a)} |")
    for name, run in runs.items():
        tr = range_trend(run["all"])
        if tr is None:
            lines.append(f"| error grows with distance and is captured by the uncertainty | "
                         f"{name} | fewer than two range bins with >= {MIN_BIN} estimates | "
                         "not testable |")
            continue
        near, far, e0, e1, s0, s1, worst = tr
        grows = e1 > e0
        captured = s1 > s0 and worst >= BAND_2S[0]
        verdict = ("agrees" if grows and captured else
                   "error grows, but the uncertainty does not keep up" if grows else
                   "error does not grow with range")
        lines.append(f"| error grows with distance and is captured by the uncertainty | {name} | "
                     f"position RMSE {e0:.3f} m ({near} m) -> {e1:.3f} m ({far} m); median σ "
                     f"{s0:.3f} -> {s1:.3f} m; worst per-bin 2σ coverage "
                     f"{100 * worst:.1f} % | {verdict} |")
    for mode in ("synthetic", "rendered"):
        if f"{mode}/single" in runs and f"{mode}/two" in runs:
            n1 = runs[f"{mode}/single"]["all"]["estimates"]
            n2 = runs[f"{mode}/two"]["all"]["estimates"]
            steps = runs[f"{mode}/single"]["all"]["steps"]
            lines.append(f"| two landmarks give estimates at fewer locations (Fig. 4) | {mode} | "
                         f"single {n1} / two {n2} of {steps} steps | "
                         f"{'agrees' if n2 < n1 else 'does not agree'} |")
    pe = summary.get("pixel_error")
    if pe and pe.get("n"):
        s2 = pe["sigma_u2"]
        d2 = pe["disparity_std"] ** 2 + pe["disparity_mean"] ** 2
        lines.append(
            f"| σ_u² = 0.9 px² (the pixel noise) | rendered detections vs true projections | "
            f"{pe['n']} detections: u error second moment {s2:.4f} px² (rms {math.sqrt(s2):.3f} px),"
            f" disparity error second moment {d2:.4f} px² (independent model: 2σ_u²), "
            f"corr(u_l, u_r) {_fmt(pe['corr_ul_ur'])}; calibrated σ_u² = "
            f"{summary.get('calibrated_sigma_u2', float('nan')):.4f} px² | "
            f"{_pixel_verdict(s2, summary['config']['sigma_u2'])} |")
        rows = [(b, v) for b, v in pe["by_range"].items() if v["n"] >= MIN_BIN]
        if len(rows) >= 2:
            vals = "; ".join(f"{b} m: {v['sigma_u2']:.4f} px² (n {v['n']})" for b, v in rows)
            grows = rows[-1][1]["sigma_u2"] > 1.5 * rows[0][1]["sigma_u2"]
            lines.append(f"| one constant σ_u² for all pixels | rendered, u error second moment by "
                         f"range | {vals} | "
                         + ("no: the pixel error grows with range (smaller blobs)" if grows
                            else "yes: roughly constant") + " |")
    prop = summary.get("propagation", {})
    for name, res in prop.items():
        fo, ut, mc = res["first_order"], res["unscented"], res["monte_carlo"]
        far = [b for b in fo["by_range"] if fo["n"][b] >= MIN_BIN and mc["n"][b] >= MIN_BIN]
        if not far:
            continue
        b = far[-1]
        f, m = fo["by_range"][b], mc["by_range"][b]
        if f >= 0.9:
            verdict = "agrees"
        elif m - f > 0.03:
            verdict = "the linearisation under-covers at range (Monte Carlo does better)"
        elif name.startswith("synthetic"):  # the input noise is exactly the assumed one
            verdict = ("all three propagations under-cover alike: the error is heavier-tailed "
                       "than any Gaussian covariance centred on the estimate")
        else:
            verdict = ("all three propagations under-cover alike: the input noise model, "
                       "not the linearisation, is off")
        lines.append(f"| first-order propagation suffices (Taylor, eq. 4) | {name} | 95 % gate "
                     f"coverage of position at {b} m: first-order {_fmt(f, True)}, unscented "
                     f"{_fmt(ut['by_range'][b], True)}, Monte Carlo {_fmt(m, True)}; overall "
                     f"first-order {_fmt(fo['all'], True)}, Monte Carlo {_fmt(mc['all'], True)} | "
                     f"{verdict} |")
        if "pose" in fo:
            fp, up, mp = fo["pose"]["all"], ut["pose"]["all"], mc["pose"]["all"]
            ok = fp is not None and fp >= 0.9
            better = mp is not None and fp is not None and mp - fp > 0.05
            lines.append(
                f"| (same, full pose x, y, θ) | {name} | 95 % gate coverage of the 3-D pose: "
                f"first-order {_fmt(fp, True)}, unscented {_fmt(up, True)}, Monte Carlo "
                f"{_fmt(mp, True)} | " + ("agrees" if ok else
                                          "no: the first-order 3x3 covariance is near-singular "
                                          "(θ follows from the position to first order); the "
                                          "curvature the sampling methods see breaks it"
                                          if better else "no, and sampling does not fix it") + " |")
    lines += ekf_section(summary)
    lines += ["", "## Per run (all steps)", "",
              "| Run | σ_u² (px²) | estimates / steps | within 1σ | within 2σ | median NEES | "
              "RMSE | median abs error |", "|---|---|---|---|---|---|---|---|"]
    for name, run in runs.items():
        a = run["all"]
        axes = "/".join(run["axes"])
        lines.append(f"| {name} ({axes}) | {run['sigma_u2']:.4g} | {a['estimates']} / "
                     f"{a['steps']} | {_fmt(a['within_1sigma'], True)} | "
                     f"{_fmt(a['within_2sigma'], True)} | {_fmt(a['median_nees'])} | "
                     f"{_fmt(a['rmse'])} | {_fmt(a['median_abs_error'])} |")
    lines += ["", "Units: metres for x, y; radians for θ. Coverage counts |error| ≤ kσ per axis "
              "with the marginal σ of the estimate's own covariance. Range bins use the true "
              "distance from the pan axis to the landmark used (two-landmark: the farther; "
              "ekf: the landmark the head points at).", "",
              "## Figures", ""]
    for cap, f in figures.items():
        lines += [f"**{cap}**", "", f"![{cap}]({fig_prefix}{f})", ""]
    return "\n".join(lines) + "\n"


def write_outputs(summary: dict, ests: dict, scene_cfg: SceneConfig, out_dir, *,
                  wall_time_s=None, command=None, docs_dir=None) -> dict:
    """Write ``summary.json``, the figures and ``report.md`` into ``out_dir``; return the
    figure paths by caption. With ``docs_dir``, also copy the figures to
    ``docs_dir/figures/`` and write ``docs_dir/report.md`` that links them there."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=1, allow_nan=False)
    figs = {}
    for mode in ("synthetic", "rendered", "rendered_calibrated"):
        if f"{mode}/single" in ests and mode != "rendered_calibrated":
            f = f"fig3_{mode}.png"
            fig3(ests[f"{mode}/single"], scene_cfg, out / f,
                 f"Fig. 3 ({mode}): single-landmark position error and ±σ bound")
            figs[f"Fig. 3, {mode}: single landmark"] = f
        if f"{mode}/single" in ests and mode == "rendered_calibrated":
            f = "fig3_rendered_calibrated.png"
            s2 = summary["runs"][mode + "/single"]["sigma_u2"]
            fig3(ests[f"{mode}/single"], scene_cfg, out / f,
                 f"Fig. 3 (rendered, calibrated σ_u² = {s2:.4f} px²)")
            figs["Fig. 3, rendered with calibrated σ_u²"] = f
        if f"{mode}/two" in ests and mode != "rendered_calibrated":
            f = f"fig4_{mode}.png"
            fig4(ests[f"{mode}/two"], scene_cfg, out / f,
                 f"Fig. 4 ({mode}): two-landmark estimates, true (+) and computed (·)")
            figs[f"Fig. 4, {mode}: two landmarks"] = f
    if summary.get("propagation"):
        fig_propagation(summary, out / "fig_propagation_coverage.png")
        figs["Coverage against range: first-order, unscented, Monte Carlo"] = \
            "fig_propagation_coverage.png"
    for mode in ("synthetic", "rendered", "rendered_calibrated"):
        if f"{mode}/ekf" in ests and f"{mode}/single" in ests:
            f = f"fig_ekf_{mode}.png"
            fig_ekf(ests[f"{mode}/ekf"], ests[f"{mode}/single"], out / f,
                    f"EKF track vs single-landmark fixes ({mode}, σ_u² = "
                    f"{summary['runs'][mode + '/ekf']['sigma_u2']:.4g} px²)")
            figs[f"EKF tracking vs single-landmark fixes, {mode}"] = f
    fig_error_vs_range(summary, out / "fig_error_vs_range.png")
    figs["Error and predicted uncertainty against range"] = "fig_error_vs_range.png"
    if any(n.startswith("rendered/") for n in ests):
        fig_pixel_error(ests, scene_cfg, out / "fig_pixel_error.png",
                        summary.get("calibrated_sigma_u2"))
        figs["Rendered pixel error against range"] = "fig_pixel_error.png"
    (out / "report.md").write_text(report_markdown(summary, figs, wall_time_s, command))
    if docs_dir is not None:
        docs = Path(docs_dir)
        (docs / "figures").mkdir(parents=True, exist_ok=True)
        for f in figs.values():
            shutil.copyfile(out / f, docs / "figures" / f)
        (docs / "report.md").write_text(report_markdown(summary, figs, wall_time_s, command,
                                                        fig_prefix="figures/"))
    return figs
