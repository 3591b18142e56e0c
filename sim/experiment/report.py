"""The markdown report of the paper's experiment, and writing every output of a run.

``report.md`` sets the measured numbers beside the paper's claims; every verdict is a pure
function of the summary (:mod:`.verdicts`).
"""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

from localization.constants import SIGMA_U2_PAPER
from localization.metrics import average_nees_band, chi2_gate, chi2_median

from ..config import SceneConfig
from ..trajectories import CATEGORIES
from .figures import (fig3, fig4, fig_cameras, fig_ekf, fig_error_vs_range, fig_pixel_error,
                      fig_propagation)
from .keys import METHODS, MODES, RUN_MODES, RunKey
from .worlds import worlds_section
from .verdicts import (MIN_BIN, constant_pixel_noise_verdict, coverage_verdict,
                       fewer_locations_verdict, pixel_verdict, pose_propagation_verdict,
                       propagation_verdict, range_trend, trend_verdict)


def _fmt(v, pct=False):
    if v is None:
        return "n/a"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, pct) for x in v)
    return f"{100 * v:.1f} %" if pct else f"{v:.3g}"


def _pos_rmse(stats):
    return math.hypot(*stats["rmse"][:2]) if stats["estimates"] else None


def _sigma_label(sigma_u2) -> str:
    return "per detection" if sigma_u2 is None else f"{sigma_u2:.4g} px²"


def _memory_text(runs) -> str:
    """``(measured: rho 0.66, phi 0.92)`` of the first EKF run inflated for correlated pixel
    errors (:func:`.statistics.pixel_error_decay`), or an empty string."""
    for r in runs.values():
        if r.get("pixel_corr"):
            phi = r.get("pixel_decay")
            return (f"(measured on the rendered single run: ρ {r['pixel_corr']:.3f}, φ "
                    + (f"{phi:.3f})" if phi is not None else "none: AR(1))"))
    return ""


def ekf_section(summary: dict) -> list[str]:
    """Markdown lines: per mode and category, the EKF tracks (nearest-landmark pointing and,
    where run, ``best_pan`` pointing) against the single fixes."""
    runs, cfg = summary["runs"], summary["config"]
    modes = [m for m in RUN_MODES
             if str(RunKey(m, "ekf")) in runs and str(RunKey(m, "single")) in runs]
    if not modes:
        return []
    lo, hi = average_nees_band(int(cfg.get("n_trials", 25)), 3)
    lines = ["", "## EKF tracking against the single-landmark global fixes", "",
             "Run `<mode>/ekf`: the EKF (`localization.ekf.EKFTracker`: Gauss-Hermite sigma-point "
             "update of the stereo pixels) per trial on "
             "the *single* run's observations (same images, detections and heading "
             "measurements; the head points at the nearest landmark, from the true pose), "
             "initialised from the first valid global fix (`localization.globalfix.global_fix`, "
             "Gauss-Hermite covariance), then each step predicted with odometry and updated "
             "with every detected landmark's stereo pixels (u_l, u_r) and the measured heading, "
             "chi-square gated (99.9 %). Run `<mode>/ekf_active`: the same filter, but at each "
             "step the head is pointed by `localization.active.best_pan` on the robot's own "
             "predicted track (61 candidate pans, smallest predicted position-covariance "
             "trace) and the step is observed anew at that pan through the mode's sensor (its "
             "own pixel/camera noise stream; the same poses, heading and odometry; the first "
             "view is the nearest-landmark run's). "
             "Odometry: the robot-frame velocities [v_x, v_y, ω] between consecutive true "
             f"poses over {cfg.get('odometry_dt', 0.1)} s per step, plus N(0, "
             f"({cfg.get('odometry_sigma_v', 0.02)} m/s)²) on v_x and v_y and N(0, "
             f"({cfg.get('odometry_sigma_omega', 0.05)} rad/s)²) on ω (the tracker's Q uses "
             "the same σ; holonomic, because the paper's rectangle trials move sideways). "
             "Position RMSE = sqrt(RMSE_x² + RMSE_y²); NEES of the full pose (3 dof: median "
             f"{chi2_median(3):.2f}, mean 3, 95 % gate {chi2_gate(3):.2f}; two-sided 95 % band "
             f"of the average NEES of {int(cfg.get('n_trials', 25))} runs {lo:.2f}-{hi:.2f}). "
             "rendered_calibrated/ekf assumes the calibrated σ_u², rendered_modelled/ekf each "
             "detection's own covariance, both inflated for the time correlation of the "
             "rendered pixel errors, ρ (`pixel_corr`) at lag 1 and ρφ^(k-1) at lag k "
             "(φ: `pixel_decay`) "
             f"{_memory_text(runs)}, by the factor 1 + 2ρλ/(1 - φλ) of each update's own "
             "memory λ = 1 - gain (`localization.ekf.correlated_R`; φ = ρ would be an AR(1), "
             "(1 + ρλ)/(1 - ρλ)); rendered/ekf "
             f"σ_u² = {cfg['sigma_u2']} px², no inflation. NEES values of one trial are correlated in time, "
             "so a category's gate coverage from a few trials varies a lot between seeds.", "",
             "| Run | category | position RMSE (m) | single position RMSE (m) | / single "
             "| median / mean NEES | NEES in 95 % gate | estimates: track / single / steps |",
             "|---|---|---|---|---|---|---|---|"]
    ratios = []
    for mode in modes:
        si = runs[str(RunKey(mode, "single"))]
        for method in ("ekf", "ekf_active"):
            name = str(RunKey(mode, method))
            if name not in runs:
                continue
            ek = runs[name]
            for cat in ("all",) + tuple(CATEGORIES):
                a = ek["all"] if cat == "all" else ek["categories"][cat]
                b = si["all"] if cat == "all" else si["categories"][cat]
                re, rs = _pos_rmse(a), _pos_rmse(b)
                ratio = f"{re / rs:.2f}" if re is not None and rs else "n/a"
                lines.append(f"| {name} | {cat} | {_fmt(re)} | {_fmt(rs)} | {ratio} | "
                             f"{_fmt(a['median_nees'])} / {_fmt(a['mean_nees'])} | "
                             f"{_fmt(a['nees_within_95'], True)} | {a['estimates']} / "
                             f"{b['estimates']} / {a['steps']} |")
        act, ekf = str(RunKey(mode, "ekf_active")), str(RunKey(mode, "ekf"))
        if act in runs:
            ra, rn = _pos_rmse(runs[act]["all"]), _pos_rmse(runs[ekf]["all"])
            if ra is not None and rn:
                ratios.append(f"{mode}: {ra:.4f} / {rn:.4f} m = {ra / rn:.2f}")
    if ratios:
        lines += ["", "Position RMSE, `best_pan` pointing / nearest-landmark pointing: "
                  + "; ".join(ratios) + "."]
    starts = [f"{name} {r['steps_to_gate']['worst']} (trial {r['steps_to_gate']['worst_trial']}"
              f", median {_fmt(r['steps_to_gate']['median'])})" for name, r in runs.items()
              if r.get("steps_to_gate", {}).get("worst") is not None]
    if starts:
        lines += ["", "Steps from a trial's first estimate until its full-pose NEES is first "
                  "inside the 95 % gate, worst trial (median over trials): "
                  + "; ".join(starts) + "."]
    lines += _heading_draw_lines(runs)
    return lines


def _heading_draw_lines(runs) -> list[str]:
    """Per EKF run, its trials' heading draws (:func:`.statistics.heading_draws`): the far
    ones named with their gate coverage."""
    parts, n = [], 0
    for name, r in runs.items():
        d = r.get("heading_draws")
        if not d or not d.get("z"):
            continue
        n = len(d["z"])
        far = [f"{t} ({c}, z {v:+.2f}, {_fmt(g, True)} in gate)"
               for t, (v, c, g) in enumerate(zip(d["z"], d["category"], d["in_gate"]))
               if abs(v) > 1.8]
        parts.append(f"{name}: mean z² {d['mean_z2']:.2f}; |z| > 1.8: "
                     + (", ".join(far) if far else "none"))
    if not parts:
        return []
    return ["", "Heading draws: the mean heading error of each trial's readings in units of "
            "the standard deviation of a mean of that many white readings (z, N(0, 1) per "
            f"trial; mean z² over {n} trials 1 ± {math.sqrt(2 / n):.2f}). With one landmark in "
            "view only the heading fixes the rotation about it, so a track follows its trial's "
            "draw: a far draw can take a consistent filter's NEES out of the gate for much of a "
            "trial that keeps one landmark in view. " + "; ".join(parts) + "."]


def camera_section(summary: dict) -> list[str]:
    """Markdown lines: per camera, the pixel error of the full pipeline (render, camera model,
    vision) against the true projections, the recall, and the verdict on sigma_u2 = 0.9."""
    cams = summary.get("cameras", {})
    if not cams:
        return []
    lines = ["", "## Is σ_u² = 0.9 px² right? Each camera's pixel error", "",
             "The rendered modes through each camera model (`sim.camera.PRESETS`), over the "
             "same trajectories: detected minus true pixels of every detection (u second "
             "moment pooled over u_l and u_r, bias included; disparity u_l − u_r), recall of "
             "the landmarks the visibility rule says are in view, and the σ_u² calibrated "
             "from the measured error. The scene's own camera is the first row.", "",
             "| camera | detections | recall (≤ 2 m) | u error second moment (px²) | "
             "bias u_l, u_r (px) | disparity error mean / var (px, px²) | u second moment by "
             "range (px²) | calibrated σ_u² | verdict on 0.9 px² |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, st in cams.items():
        pe, rec = st["pixel_error"], st["recall"]
        if not pe["n"]:
            lines.append(f"| {name} | 0 | {_fmt(rec['recall_within'], True)} | n/a | n/a | n/a "
                         "| n/a | n/a | no detections |")
            continue
        by = "; ".join(f"{b}: {v['sigma_u2']:.4f}" for b, v in pe["by_range"].items()
                       if v["n"] >= MIN_BIN)
        lines.append(
            f"| {name} | {pe['n']} | {_fmt(rec['recall_within'], True)} | {pe['sigma_u2']:.4f} "
            f"| {pe['mean'][0]:+.3f}, {pe['mean'][2]:+.3f} | {pe['disparity_mean']:+.3f} / "
            f"{pe['disparity_std'] ** 2:.4f} | {by} | {st['calibrated_sigma_u2']:.4f} | "
            f"{pixel_verdict(pe['sigma_u2'], SIGMA_U2_PAPER)} |")
    return lines


def noise_model_section(summary: dict) -> list[str]:
    """Markdown lines: per range bin, the position coverage of the paper's constant σ_u², the
    calibrated constant and each detection's own covariance (the vision's noise model)."""
    runs = summary["runs"]
    modes = [m for m in ("rendered", "rendered_calibrated", "rendered_modelled")
             if str(RunKey(m, "single")) in runs]
    if "rendered_modelled" not in modes:
        return []
    lines = ["", "## One σ_u² or each detection's own covariance", "",
             "The same rendered detections, three pixel-noise models: the paper's σ_u² "
             f"({summary['config']['sigma_u2']} px²), one constant calibrated from the measured "
             "error (rendered_calibrated), and each detection's own (u_l, u_r) covariance from "
             "the vision's fitted noise model (rendered_modelled; `Detection.cov`). Position "
             "coverage per range bin (x, y within 1σ / 2σ; expected 68.3 / 95.4 %) and the "
             f"position χ² gate (2 dof, {chi2_gate(2):.2f}; expected 95 %).", "",
             "| method | range (m) | " + " | ".join(modes) + " |",
             "|---|---|" + "---|" * len(modes)]
    for method in METHODS:
        first = runs[str(RunKey(modes[0], method))]["all"]["by_range"]
        for b in first:
            if first[b]["estimates"] < MIN_BIN:
                continue
            cells = []
            for m in modes:
                st = runs[str(RunKey(m, method))]["all"]["by_range"][b]
                gate = st.get("nees_xy_within_95", st["nees_within_95"])
                cells.append(f"{_fmt(st['within_1sigma'][:2], True)} / "
                             f"{_fmt(st['within_2sigma'][:2], True)}; gate {_fmt(gate, True)}")
            lines.append(f"| {method} | {b} | " + " | ".join(cells) + " |")
    return lines


def estimated_rig_section(summary: dict) -> list[str]:
    """With ``summary["true_rig_runs"]`` (the same run with the true rig: ``reproduce
    --calibration``), each run's error and consistency with the estimated rig beside the
    true rig's: position RMSE, x and y within 1σ, mean NEES and the share in the 95 % gate
    (for an EKF: its track's)."""
    true_runs = summary.get("true_rig_runs")
    if not true_runs:
        return []
    lines = ["", "## Estimated rig beside the true rig", "",
             "The same views and the same renders (the same seeds); only the rig the robot's "
             "detector and estimators believe differs: the calibration file above, or the "
             "scene's true camera.", "",
             "| Run | rig | estimates / steps | position RMSE (m) | x, y within 1σ | mean NEES | "
             "in 95 % gate |", "|---|---|---|---|---|---|---|"]
    for name, run in summary["runs"].items():
        if name not in true_runs:
            continue
        for label, r in (("true", true_runs[name]), ("estimated", run)):
            a = r["all"]
            lines.append(f"| {name} | {label} | {a['estimates']} / {a['steps']} | "
                         f"{_fmt(_pos_rmse(a))} | {_fmt(a['within_1sigma'][:2], True)} | "
                         f"{_fmt(a['mean_nees'])} | {_fmt(a['nees_within_95'], True)} |")
    return lines


def report_markdown(summary: dict, figures: dict, wall_time_s: float | None = None,
                    command: str | None = None, fig_prefix: str = "", sections=()) -> str:
    """The report: figures, and a table of the paper's claims beside this run's numbers.

    ``sections``: callables ``section(summary) -> list[str]`` of markdown lines added after
    the EKF section (the criteria studies' own, :func:`sim.studies.report_sections`)."""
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
    if cfg.get("detect", "builtin") != "builtin":
        lines.append(f"Rendered modes detect with the user's detector `{cfg['detect']}` "
                     "(its detections drive every rendered fix, track and figure).")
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
    if cfg.get("calibration"):
        lines += ["", f"Estimated rig: the detector, estimators and EKF of every mode use the "
                  f"rig calibrated in `{cfg['calibration']}` (`stereo-soccer calibrate`); the "
                  "scene renders, and the synthetic sensor projects, with the true camera. "
                  "Every row below is an estimated-rig row (the seed study keeps the true rig); "
                  "the section 'Estimated rig beside the true rig' sets them beside the same "
                  "run's true-rig rows."]
    lines += ["", "## Claims and findings", "",
              "| Paper's claim | Run | Measured | Verdict |", "|---|---|---|---|"]
    for name, run in runs.items():
        a = run["all"]
        meas = (f"within 1σ {_fmt(a['within_1sigma'], True)} (expect 68.3); within 2σ "
                f"{_fmt(a['within_2sigma'], True)} (expect 95.4); median NEES "
                f"{_fmt(a['median_nees'])} (χ²({a['nees_dof']}) median "
                f"{chi2_median(a['nees_dof']):.3g})")
        if "median_nees_xy" in a:
            meas += (f"; position-only median NEES {_fmt(a['median_nees_xy'])} (expect "
                     f"{chi2_median(2):.3g})")
        lines.append(f"| the error is well bounded by ±σ | {name} | {meas} | "
                     f"{coverage_verdict(a)} |")
    for name, run in runs.items():
        tr = range_trend(run["all"])
        verdict = trend_verdict(tr)
        if tr is None:
            lines.append(f"| error grows with distance and is captured by the uncertainty | "
                         f"{name} | fewer than two range bins with >= {MIN_BIN} estimates | "
                         f"{verdict} |")
            continue
        near, far, e0, e1, s0, s1, worst = tr
        lines.append(f"| error grows with distance and is captured by the uncertainty | {name} | "
                     f"position RMSE {e0:.3f} m ({near} m) -> {e1:.3f} m ({far} m); median σ "
                     f"{s0:.3f} -> {s1:.3f} m; worst per-bin 2σ coverage "
                     f"{100 * worst:.1f} % | {verdict} |")
    for mode in MODES:
        single, two = str(RunKey(mode, "single")), str(RunKey(mode, "two"))
        if single in runs and two in runs:
            n1 = runs[single]["all"]["estimates"]
            n2 = runs[two]["all"]["estimates"]
            steps = runs[single]["all"]["steps"]
            lines.append(f"| two landmarks give estimates at fewer locations (Fig. 4) | {mode} | "
                         f"single {n1} / two {n2} of {steps} steps | "
                         f"{fewer_locations_verdict(n1, n2)} |")
    pe = summary.get("pixel_error")
    if pe and pe.get("n"):
        s2 = pe["sigma_u2"]
        d2 = pe["disparity_std"] ** 2 + pe["disparity_mean"] ** 2
        lines.append(
            f"| σ_u² = {SIGMA_U2_PAPER} px² (the pixel noise) | rendered detections vs true "
            "projections | "
            f"{pe['n']} detections: u error second moment {s2:.4f} px² (rms {math.sqrt(s2):.3f} px),"
            f" disparity error second moment {d2:.4f} px² (independent model: 2σ_u²), "
            f"corr(u_l, u_r) {_fmt(pe['corr_ul_ur'])}; calibrated σ_u² = "
            f"{summary.get('calibrated_sigma_u2', float('nan')):.4f} px² | "
            f"{pixel_verdict(s2, summary['config']['sigma_u2'])} |")
        rows = [(b, v) for b, v in pe["by_range"].items() if v["n"] >= MIN_BIN]
        if len(rows) >= 2:
            vals = "; ".join(f"{b} m: {v['sigma_u2']:.4f} px² (n {v['n']})" for b, v in rows)
            lines.append(f"| one constant σ_u² for all pixels | rendered, u error second moment by "
                         f"range | {vals} | " + constant_pixel_noise_verdict(
                             rows[0][1]["sigma_u2"], rows[-1][1]["sigma_u2"]) + " |")
    prop = summary.get("propagation", {})
    for name, res in prop.items():
        fo, ut, mc = res["first_order"], res["unscented"], res["monte_carlo"]
        far = [b for b in fo["by_range"] if fo["n"][b] >= MIN_BIN and mc["n"][b] >= MIN_BIN]
        if not far:
            continue
        b = far[-1]
        f, m = fo["by_range"][b], mc["by_range"][b]
        verdict = propagation_verdict(f, m, synthetic=RunKey.parse(name).mode == "synthetic")
        lines.append(f"| first-order propagation suffices (Taylor, eq. 4) | {name} | 95 % gate "
                     f"coverage of position at {b} m: first-order {_fmt(f, True)}, unscented "
                     f"{_fmt(ut['by_range'][b], True)}, Monte Carlo {_fmt(m, True)}; overall "
                     f"first-order {_fmt(fo['all'], True)}, Monte Carlo {_fmt(mc['all'], True)} | "
                     f"{verdict} |")
        if "pose" in fo:
            fp, up, mp = fo["pose"]["all"], ut["pose"]["all"], mc["pose"]["all"]
            lines.append(
                f"| (same, full pose x, y, θ) | {name} | 95 % gate coverage of the 3-D pose: "
                f"first-order {_fmt(fp, True)}, unscented {_fmt(up, True)}, Monte Carlo "
                f"{_fmt(mp, True)} | {pose_propagation_verdict(fp, mp)} |")
    lines += camera_section(summary)
    lines += worlds_section(summary)
    lines += noise_model_section(summary)
    lines += ekf_section(summary)
    lines += estimated_rig_section(summary)
    for section in sections:
        lines += section(summary)
    lines += ["", "## Per run (all steps)", "",
              "| Run | σ_u² (px²) | estimates / steps | within 1σ | within 2σ | median NEES | "
              "RMSE | median abs error |", "|---|---|---|---|---|---|---|---|"]
    for name, run in runs.items():
        a = run["all"]
        axes = "/".join(run["axes"])
        s2 = "per detection" if run["sigma_u2"] is None else f"{run['sigma_u2']:.4g}"
        lines.append(f"| {name} ({axes}) | {s2} | {a['estimates']} / "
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
                  wall_time_s=None, command=None, docs_dir=None, sections=()) -> dict:
    """Write ``summary.json``, the figures and ``report.md`` into ``out_dir``; return the
    figure paths by caption. With ``docs_dir``, also copy the figures to
    ``docs_dir/figures/`` and write ``docs_dir/report.md`` that links them there.
    ``sections``: extra report sections (:func:`report_markdown`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=1, allow_nan=False)
    figs = {}
    for mode in RUN_MODES:
        single, two = RunKey(mode, "single"), RunKey(mode, "two")
        if single in ests and mode != "rendered_calibrated":
            f = f"fig3_{mode}.png"
            fig3(ests[single], scene_cfg, out / f,
                 f"Fig. 3 ({mode}): single-landmark position error and ±σ bound")
            figs[f"Fig. 3, {mode}: single landmark"] = f
        if single in ests and mode == "rendered_calibrated":
            f = "fig3_rendered_calibrated.png"
            s2 = summary["runs"][str(single)]["sigma_u2"]
            fig3(ests[single], scene_cfg, out / f,
                 f"Fig. 3 (rendered, calibrated σ_u² = {s2:.4f} px²)")
            figs["Fig. 3, rendered with calibrated σ_u²"] = f
        if two in ests and mode != "rendered_calibrated":
            f = f"fig4_{mode}.png"
            fig4(ests[two], scene_cfg, out / f,
                 f"Fig. 4 ({mode}): two-landmark estimates, true (+) and computed (·)")
            figs[f"Fig. 4, {mode}: two landmarks"] = f
    if summary.get("propagation"):
        fig_propagation(summary, out / "fig_propagation_coverage.png")
        figs["Coverage against range: first-order, unscented, Monte Carlo"] = \
            "fig_propagation_coverage.png"
    for mode in RUN_MODES:
        ekf, single = RunKey(mode, "ekf"), RunKey(mode, "single")
        if ekf in ests and single in ests:
            f = f"fig_ekf_{mode}.png"
            fig_ekf(ests[ekf], ests[single], out / f,
                    f"EKF track vs single-landmark fixes ({mode}, σ_u² = "
                    f"{_sigma_label(summary['runs'][str(ekf)]['sigma_u2'])})")
            figs[f"EKF tracking vs single-landmark fixes, {mode}"] = f
    fig_error_vs_range(summary, out / "fig_error_vs_range.png")
    figs["Error and predicted uncertainty against range"] = "fig_error_vs_range.png"
    if len(summary.get("cameras", {})) > 1:
        fig_cameras(summary, out / "fig_cameras.png")
        figs["Pixel error and recall of each camera against range"] = "fig_cameras.png"
    if any(key.mode == "rendered" for key in ests):
        fig_pixel_error(ests, scene_cfg, out / "fig_pixel_error.png",
                        summary.get("calibrated_sigma_u2"))
        figs["Rendered pixel error against range"] = "fig_pixel_error.png"
    (out / "report.md").write_text(report_markdown(summary, figs, wall_time_s, command,
                                                   sections=sections))
    if docs_dir is not None:
        docs = Path(docs_dir)
        (docs / "figures").mkdir(parents=True, exist_ok=True)
        for f in figs.values():
            shutil.copyfile(out / f, docs / "figures" / f)
        (docs / "report.md").write_text(report_markdown(summary, figs, wall_time_s, command,
                                                        fig_prefix="figures/",
                                                        sections=sections))
    return figs
