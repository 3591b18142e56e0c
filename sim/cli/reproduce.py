"""Reproduce the experiment of Bais et al. (Section 3): 25 trials x 100 steps, single- and
two-landmark localization, in synthetic (exact projections + Gaussian pixel noise) and
rendered (MuJoCo images through a camera model -> OpenCV vision) modes, plus EKF tracking
(<mode>/ekf: odometry + stereo pixels + heading, initialised from the global fix), and with
--camera a study of each camera's pixel error; --world robocup renders the cluttered world
(moving robots, per-trial lighting) and adds the plain-vs-robocup vision table. Writes DIR/summary.json, the figures and
DIR/report.md.
"""
from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path


from localization.constants import (SIGMA_THETA2_FIG3, SIGMA_THETA2_TEXT,  # noqa: E402
                                    SIGMA_U2_PAPER, deg2_to_rad2, rad2_to_deg2)
from sim.camera import PRESETS  # noqa: E402
from sim.config import SceneConfig  # noqa: E402
from sim.experiment import MODES, ExperimentConfig, run_experiment  # noqa: E402
from sim.experiment.report import write_outputs  # noqa: E402


def main(argv=None, prog=None):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--seed", type=int, default=0, help="root seed (SeedSequence)")
    ap.add_argument("--trials-scale", type=float, default=1.0,
                    help="scale in (0, 1]: fewer trials per category and fewer steps")
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per trial (default: 100 x trials-scale)")
    ap.add_argument("--modes", default=",".join(MODES),
                    help=f"comma-separated subset of {','.join(MODES)} (rendered also runs "
                         "rendered_calibrated)")
    ap.add_argument("--workers", type=int, default=1, help="trials in parallel processes")
    ap.add_argument("--sigma-u2", type=float, default=SIGMA_U2_PAPER,
                    help="pixel variance (px^2)")
    ap.add_argument("--sigma-theta2-deg2", type=float, default=rad2_to_deg2(SIGMA_THETA2_FIG3),
                    help="heading variance (deg^2); the paper's text gives pi/20 rad^2 = "
                         f"{rad2_to_deg2(SIGMA_THETA2_TEXT):.0f} deg^2")
    ap.add_argument("--camera", action="append", default=None, metavar="NAME",
                    help="camera preset of the rendered modes (repeatable: the first renders "
                         "the rendered runs, each further one adds its camera study "
                         f"rendered[NAME]/...); presets: {', '.join(PRESETS)}; default: the "
                         f"scene's ({SceneConfig().camera.name})")
    ap.add_argument("--world", default="plain",
                    help="world the rendered modes render (plain or robocup); in robocup the "
                         "other robots and the ball move through each trial (seeded random "
                         "walk), the hall lighting is drawn per trial (unless --fixed-lighting) "
                         "and the run "
                         "adds the world study (plain vs robocup vision, --world-views views each)")
    ap.add_argument("--world-views", type=int, default=None,
                    help="views per world of the world study (default: 500 with --world "
                         "robocup, else 0 = none)")
    ap.add_argument("--fixed-lighting", action="store_true",
                    help="keep the scene's lighting (no per-trial lighting randomisation)")
    ap.add_argument("--seed-study", type=int, default=0, metavar="N",
                    help="criteria research (sim.studies): root seeds SEED..SEED+N-1 of the "
                         "synthetic EKF seed study (per-category NEES gate coverage per seed "
                         "and pooled; ~15 s CPU per seed; needs the synthetic mode) in the "
                         "summary and the report; 0: none")
    ap.add_argument("--reference", action="store_true",
                    help="criteria research (sim.studies): add what a perfect pixel-noise "
                         "model scores at the same views (40 draws of the rendered_modelled "
                         "snapshot runs) to the summary and the report")
    ap.add_argument("--mc-samples", type=int, default=1000,
                    help="Monte Carlo samples per estimate for the propagation figure")
    ap.add_argument("--no-propagation", action="store_true",
                    help="skip the unscented / Monte Carlo comparison")
    ap.add_argument("--docs", type=Path, default=None,
                    help="also copy the figures to DOCS/figures/ and write DOCS/report.md")
    ap.add_argument("--detector", default="builtin", metavar="MODULE:FUNCTION",
                    help="the rendered modes' landmark detector: 'builtin' (the scene's own) "
                         "or a function detect(left, right) -> {name: record with ul, vl, ur, "
                         "vr[, cov]} importable as package.module:function (a record without "
                         "cov gets the scene's pixel-noise model's)")
    ap.add_argument("--calibration", type=Path, default=None, metavar="RIG_JSON",
                    help="the robot's detector and estimators use the rig calibrated in "
                         "RIG_JSON (stereo-soccer calibrate); the scene renders with the true "
                         "camera. The run is repeated with the true rig for the report's "
                         "estimated-vs-true rows (twice the time)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    try:
        cams = args.camera or [SceneConfig().camera.name]
        unknown = [c for c in cams if c not in PRESETS]
        if unknown:
            raise ValueError(f"--camera: unknown preset(s) {unknown}; presets: {list(PRESETS)}")
        scene_kw = {} if args.world == "plain" else {"world": args.world}
        cluttered = args.world != "plain"
        views = args.world_views if args.world_views is not None else (500 if cluttered else 0)
        lighting = None
        if cluttered and not args.fixed_lighting:
            from sim.lighting import LightingRandomization
            lighting = LightingRandomization()
        cfg = ExperimentConfig(sigma_u2=args.sigma_u2,
                               sigma_theta2=deg2_to_rad2(args.sigma_theta2_deg2),
                               scene=SceneConfig(camera=cams[0], **scene_kw),
                               lighting_randomization=lighting, world_views=views,
                               seed_study=args.seed_study,
                               extra_cameras=tuple(cams[1:]),
                               seed=args.seed, trials_scale=args.trials_scale,
                               n_steps=args.steps, modes=modes,
                               detect=None if args.detector == "builtin" else args.detector,
                               calibration=args.calibration)
        cfg.trials()
    except ValueError as err:
        ap.error(str(err))
    t0 = time.perf_counter()
    summary, ests = run_experiment(cfg, workers=args.workers, progress=not args.quiet,
                                   propagation=not args.no_propagation,
                                   n_mc_samples=args.mc_samples)
    if cfg.calibration is not None:
        # The same run with the true rig, for the report's estimated-vs-true rows.
        true_summary, _ = run_experiment(replace(cfg, calibration=None), workers=args.workers,
                                         progress=not args.quiet, propagation=False,
                                         n_mc_samples=args.mc_samples)
        summary["true_rig_runs"] = true_summary["runs"]
    sections = ()
    if args.reference or args.seed_study:
        from sim.studies import report_sections, run_studies
        run_studies(cfg, summary, ests, reference=args.reference, progress=not args.quiet)
        sections = report_sections(summary)
    wall = time.perf_counter() - t0
    summary["wall_time_s"] = wall
    command = "stereo-soccer reproduce " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    write_outputs(summary, ests, cfg.scene, args.out, wall_time_s=wall, command=command,
                  docs_dir=args.docs, sections=sections)
    print(f"wrote {args.out}/summary.json, report.md and figures in {wall:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
