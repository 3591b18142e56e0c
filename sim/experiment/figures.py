"""Figures of the paper's experiment (matplotlib, Agg backend), all PNG.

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
"""
from __future__ import annotations

import math

import numpy as np

from localization.constants import SIGMA_U2_PAPER

from ..config import SceneConfig
from ..trajectories import CATEGORIES
from .estimation import Estimates
from .keys import METHODS, RunKey
from .statistics import pixel_errors, range_labels
from .verdicts import MIN_BIN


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


def _bin_x(summary: dict) -> dict[str, float]:
    """Range-bin label -> the bin's centre for plotting (an open last bin is drawn a quarter
    metre past its start)."""
    edges = [math.inf if e is None else e for e in summary["config"]["range_edges"]]
    return {lab: (a + 0.25 if math.isinf(b) else (a + b) / 2)
            for lab, a, b in zip(range_labels(edges), edges[:-1], edges[1:])}


def fig_propagation(summary: dict, path):
    plt = _plt()
    prop = summary.get("propagation", {})
    fig, axes = plt.subplots(1, 3, figsize=(17, 5))
    styles = {"first_order": ("tab:red", "o"), "unscented": ("tab:green", "s"),
              "monte_carlo": ("tab:blue", "^")}
    panels = (("single", None, "single-landmark: position (x, y), 2 dof"),
              ("two", None, "two-landmark: position (x, y), 2 dof"),
              ("two", "pose", "two-landmark: full pose (x, y, θ), 3 dof"))
    centre = _bin_x(summary)
    for ax, (method, sub, title) in zip(axes, panels):
        lowest = 0.85
        for run, res in prop.items():
            key = RunKey.parse(run)
            if key.method != method:
                continue
            ls = {"synthetic": "-", "rendered_modelled": ":"}.get(key.mode, "--")
            for p, (col, mk) in styles.items():
                r = res[p] if sub is None else res[p][sub]
                labs = list(r["by_range"])
                y = np.array([np.nan if r["by_range"][b] is None or r["n"][b] < 5
                              else r["by_range"][b] for b in labs])
                if np.isfinite(y).any():
                    lowest = min(lowest, np.nanmin(y))
                ax.plot([centre[b] for b in labs], y, ls, color=col, marker=mk,
                        label=f"{p.replace('_', ' ')} ({key.mode})")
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
    centre = _bin_x(summary)
    snapshot_runs = [(RunKey.parse(r), v) for r, v in summary["runs"].items()
                     if RunKey.parse(r).method != "ekf"]
    for ax, method in zip(axes, METHODS):
        for i, (key, res) in enumerate(snapshot_runs):  # colours as without the EKF runs
            if key.method != method:
                continue
            run = str(key)
            br = res["all"]["by_range"]
            labs = [b for b in br if br[b]["estimates"] >= MIN_BIN // 2]
            if not labs:
                continue
            x = [centre[b] for b in labs]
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
    parts = [pixel_errors(e.obs, rig, lm) for key, e in ests.items()
             if key.mode == "rendered" and key.method != "ekf" and not key.camera]
    err = np.concatenate([p[0] for p in parts])
    ranges = np.concatenate([p[1] for p in parts])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (lab, e) in zip(axes, (("u_l", err[:, 0]), ("u_r", err[:, 2]),
                                   ("disparity u_l - u_r", err[:, 0] - err[:, 2]))):
        ax.plot(ranges, e, ".", ms=2, alpha=0.5)
        ax.axhline(0, color="k", lw=0.5)
        k = 2 if "disp" in lab else 1
        for s in (1, -1):
            ax.axhline(s * math.sqrt(SIGMA_U2_PAPER * k), color="r", ls="--", lw=1,
                       label=rf"paper's $\pm\sigma$ ({SIGMA_U2_PAPER} px$^2$)" if s > 0 else None)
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


def fig_cameras(summary: dict, path):
    """Per camera: the u error second moment and the disparity error variance against range,
    and the detection recall against range."""
    plt = _plt()
    cams = summary.get("cameras", {})
    centre = _bin_x(summary)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    for i, (name, st) in enumerate(cams.items()):
        pe, rec = st["pixel_error"], st["recall"]
        labs = [b for b, v in pe["by_range"].items() if v["n"] >= MIN_BIN]
        x = [centre[b] for b in labs]
        col, mk = f"C{i}", "os^vD<>"[i % 7]
        axes[0].plot(x, [pe["by_range"][b]["sigma_u2"] for b in labs], "-", marker=mk,
                     color=col, label=name)
        axes[1].plot(x, [pe["by_range"][b]["disparity_std"] ** 2 for b in labs], "-",
                     marker=mk, color=col, label=name)
        rl = [b for b, v in rec["by_range"].items() if v["visible"] >= MIN_BIN]
        axes[2].plot([centre[b] for b in rl], [rec["by_range"][b]["recall"] for b in rl], "-",
                     marker=mk, color=col, label=name)
    for ax, title in zip(axes[:2], ("u error second moment (px²)",
                                     "disparity error variance (px²)")):
        ax.axhline(SIGMA_U2_PAPER * (2 if "disparity" in title else 1), color="k", ls=":",
                   lw=1, label=f"paper ({SIGMA_U2_PAPER} px² per u)")
        ax.set_yscale("log")
        ax.set_title(title)
    axes[2].set_title("recall (detected / visible by the visibility rule)")
    axes[2].set_ylim(0, 1.02)
    for ax in axes:
        ax.set_xlabel("range (m)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("What each camera's pixels are worth: the full pipeline against the true "
                 "projections")
    _save(fig, path)
