"""Rendered seed study: the rendered experiment (25 trials x 100 steps through the camera and
the vision) for several root seeds, each seed's and the pooled figures of the EKF tracks
(rendered_calibrated/ekf, rendered_modelled/ekf: full-pose NEES gate share per category) and
of the per-detection snapshot fixes (rendered_modelled/single, /two: coverage per range bin),
marked against the target bands (sim.studies.bands), with what a perfect pixel-noise model
scores there pooled over the same seeds. Writes OUT (markdown) and, with --json, the numbers (--from-json rebuilds
OUT from them without rendering). About 3-4 minutes per seed with 2 workers on a 2-core
machine.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path


from sim.camera import PRESETS  # noqa: E402
from sim.config import SceneConfig  # noqa: E402
from sim.experiment import ExperimentConfig  # noqa: E402
from sim.studies.seeds import rendered_seed_study, rendered_seed_study_markdown  # noqa: E402


def _seeds(text: str) -> list[int]:
    """``"0-7"`` or ``"0,3,5"`` -> the seeds."""
    try:
        if "-" in text:
            a, b = (int(x) for x in text.split("-", 1))
            seeds = list(range(a, b + 1))
        else:
            seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must be 'A-B' or 'A,B,...', got {text!r}")
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0 and at least one, got {text!r}")
    return seeds


def _jitter(text: str) -> tuple[float, float, float]:
    """``"0.1,0.1,0.2"`` -> ``(0.1, 0.1, 0.2)``."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(x >= 0 for x in v):
        raise argparse.ArgumentTypeError(f"trial jitter must be DX,DY,DTHETA (3 numbers >= 0), "
                                         f"got {text!r}")
    return v


def main(argv=None, prog=None) -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="markdown file to write")
    ap.add_argument("--seeds", type=_seeds, default=_seeds("0-7"),
                    help="root seeds: A-B or A,B,...")
    ap.add_argument("--camera", default="robot_qvga", choices=sorted(PRESETS),
                    help="camera preset")
    ap.add_argument("--world", default="plain",
                    help="plain or robocup (robocup: the hall lights drawn per trial, as "
                         "stereo-soccer reproduce --world robocup)")
    ap.add_argument("--trials-scale", type=float, default=1.0,
                    help="scale in (0, 1]: fewer trials per category and fewer steps")
    ap.add_argument("--trial-jitter", type=_jitter, default=(0.0, 0.0, 0.0),
                    metavar="DX,DY,DTHETA",
                    help="move each trial by its own random offset within +-DX m, +-DY m, "
                         "+-DTHETA rad, drawn per seed: every seed sees its own views (e.g. "
                         "0.1,0.1,0.2); 0,0,0: the paper's trials in every seed")
    ap.add_argument("--workers", type=int, default=1, help="trials in parallel processes")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                    help="rebuild OUT from a study written with --json (no rendering: the "
                         "page of the saved numbers, with the saved command)")
    args = ap.parse_args(argv)
    if args.from_json is not None:
        try:
            saved = json.loads(args.from_json.read_text())
            command = saved.pop("command")
            page = rendered_seed_study_markdown(
                saved, camera=saved.get("camera", args.camera),
                world=saved.get("world", args.world),
                n_trials=saved.get("n_trials") or len(ExperimentConfig(
                    trials_scale=args.trials_scale).trials()), command=command)
        except (OSError, ValueError, KeyError, TypeError) as err:
            ap.error(f"--from-json {args.from_json}: not a saved seed study ({err!r})")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(page)
        print(f"wrote {args.out}")
        return 0
    if not 0 < args.trials_scale <= 1:
        ap.error(f"--trials-scale must be in (0, 1], got {args.trials_scale}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    try:
        scene = SceneConfig(camera=args.camera, world=args.world)
    except ValueError as err:
        ap.error(str(err))
    lighting = None
    if args.world != "plain":  # as stereo-soccer reproduce --world: the hall lights drawn per trial
        from sim.lighting import LightingRandomization
        lighting = LightingRandomization()
    try:
        cfg = replace(ExperimentConfig(trials_scale=args.trials_scale), scene=scene,
                      lighting_randomization=lighting, trial_jitter=args.trial_jitter)
        for seed in args.seeds:  # a jitter that moves a trial onto a landmark: say so now
            replace(cfg, seed=seed).trials()
    except ValueError as err:
        ap.error(str(err))
    study = rendered_seed_study(cfg, args.seeds, workers=args.workers, progress=not args.quiet)
    command = "stereo-soccer seed-study " + shlex.join(sys.argv[1:] if argv is None else argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(rendered_seed_study_markdown(
        study, camera=args.camera, world=args.world, n_trials=len(cfg.trials()),
        command=command))
    if args.json is not None:
        args.json.write_text(json.dumps({"command": command, "camera": args.camera,
                                         "world": args.world, "n_trials": len(cfg.trials()),
                                         **study}, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
