"""Fit the per-detection pixel-noise model of camera presets on rendered views and write the
JSON files that ship with the package (``assets/pixel_noise/<preset>.json``; with ``--world
robocup`` ``assets/pixel_noise/robocup/<preset>.json``, on views with the other robots and the
ball placed at random and the hall lights drawn per view, ``collect_pixel_errors``).

Each random view is rendered ``--seeds`` times with independent camera noise: the spread of
its detections fits the noise part, their mean error the systematic part and the disparity
term (``localization.pixelnoise``). The systematic part is ~90 % of the error on robot_qvga
and is measured once per view, so many views with few seeds each beat few views with many
(150 views x 8 seeds fitted one constant u_l/u_r correlation from ~180 landmark views and
under-predicted the disparity error 1.8x at 1.5-2 m).

The random views put landmarks anywhere but never move; the experiment's trajectories put
them at the image centre (single) or near the sides (two) with exposure motion. In the plain
world ``--trajectory-every N`` adds every N-th step of the paper's trials, each trial moved
by a random offset (``collect_trajectory_errors``; not the seed-0 run's views), rendered
once each; they fit the systematic, disparity, off-axis, common-mode and edge terms with the
random views, whose repeats alone fit the noise part, and their two-landmark frames fit the
frame term (format 7: the correlation of two landmarks' disparity errors in one frame).
``--frame-only`` refits only the frame term of the existing file, on the same trajectory
views (the same draws, so the same result as the full fit, in a fifth of the time).

    stereo-soccer fit-noise --preset robot_qvga --preset low_light \
        --views 600 --trajectory-every 4   # the shipped plain-world files (format 7)
    stereo-soccer fit-noise --world robocup --preset robot_qvga

``--synthetic`` fits the synthetic sensor matched to the camera instead
(:mod:`sim.synthetic_noise`, ``assets/synthetic_noise/<preset>.json``, plain world): it runs
``--episodes`` rendered env episodes of ``--steps`` steps (tracking on, the head scanning
around the nearest landmark) and fits the error scales per range, the errors' decay in time,
the dropout table and its correlation around the preset's shipped pixel-noise model; the file
records the camera, the rig and the command.

    stereo-soccer fit-noise --synthetic --preset robot_qvga --episodes 40
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import sim  # noqa: F401,E402  (chooses the GL backend before mujoco is imported)
from localization.pixelnoise import PixelNoiseModel  # noqa: E402
from sim.camera import PRESETS  # noqa: E402
from sim.config import SceneConfig  # noqa: E402
from sim.scene import SoccerScene  # noqa: E402
from sim.experiment.observation import collect_trajectory_errors  # noqa: E402
from sim.vision_presets import collect_pixel_errors, pixel_noise_path  # noqa: E402

def _frame_pairs(info) -> np.ndarray:
    """``(m, 2)`` indices of every two detections of one two-landmark frame (the same
    trial and step of the ``two`` pointing) of ``collect_trajectory_errors``' ``info``."""
    frames = {}
    for i in np.flatnonzero(np.asarray(info["method"]) == 1).tolist():
        frames.setdefault((int(info["trial"][i]), int(info["step"][i])), []).append(i)
    out = [(a, b) for idx in frames.values() for k, a in enumerate(idx) for b in idx[k + 1:]]
    return np.array(out, dtype=int).reshape(-1, 2)


def _with_frame_term(model, dets, truth, pairs):
    """``model`` with its frame term fitted on the detection pairs ``pairs (m, 2)``."""
    return model.fit_frame_correlation([dets[i] for i in pairs[:, 0]],
                                       [dets[j] for j in pairs[:, 1]],
                                       truth[pairs[:, 0]], truth[pairs[:, 1]])


def main(argv=None, prog=None) -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", action="append", choices=sorted(PRESETS),
                    help="camera preset to fit (repeatable; default: robot_qvga and low_light)")
    ap.add_argument("--views", type=int, default=1500, help="random views per preset")
    ap.add_argument("--seeds", type=int, default=2, help="noise draws per view")
    ap.add_argument("--seed", type=int, default=0, help="seed of the views and the noise")
    ap.add_argument("--world", default="plain", help="plain or robocup")
    ap.add_argument("--trajectory-every", type=int, default=4,
                    help="also fit on every N-th step of the paper's trials, moved at random "
                         "(plain world; 0: random views only)")
    ap.add_argument("--frame-only", action="store_true",
                    help="refit only the frame term of the existing file (plain world, "
                         "--trajectory-every > 0): the other terms are kept as they are")
    ap.add_argument("--out-dir", type=Path, default=None,
                    help="where the JSON files go (default: the shipped folder of the world)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--synthetic", action="store_true",
                    help="fit the synthetic sensor matched to the camera "
                         "(assets/synthetic_noise/<preset>.json) on rendered env episodes")
    ap.add_argument("--episodes", type=int, default=40,
                    help="--synthetic: rendered episodes per preset (seeds 1000 + seed * "
                         "episodes + i, apart from the comparison's 0-99)")
    ap.add_argument("--steps", type=int, default=100, help="--synthetic: steps per episode")
    args = ap.parse_args(argv)
    if args.synthetic:
        return _fit_synthetic(ap, args, argv)
    if args.views < 4 or args.seeds < 2:
        ap.error("need --views >= 4 and --seeds >= 2")
    if args.frame_only and (args.world != "plain" or args.trajectory_every < 1):
        ap.error("--frame-only needs the plain world and --trajectory-every >= 1 (the frame "
                 "term is fitted on the trajectory views' two-landmark frames)")
    from tqdm import tqdm

    for preset in args.preset or ["robot_qvga", "low_light"]:
        try:
            cfg = SceneConfig(camera=preset, world=args.world)
        except ValueError as err:
            ap.error(str(err))
        path = (args.out_dir / f"{preset}.json" if args.out_dir is not None
                else pixel_noise_path(preset, args.world))
        path.parent.mkdir(parents=True, exist_ok=True)
        if args.frame_only:
            try:
                base = PixelNoiseModel.load(path)
            except ValueError as err:
                ap.error(f"--frame-only: {err}")
        else:
            with SoccerScene(cfg) as scene, \
                    tqdm(total=args.views, desc=preset, file=sys.stderr,
                         disable=args.quiet) as bar:
                dets, truth, ids = collect_pixel_errors(
                    scene, args.views, args.seeds, np.random.default_rng(args.seed),
                    progress=lambda i: bar.update())
        pairs = None
        if args.trajectory_every > 0 and args.world == "plain":
            from sim.experiment.config import ExperimentConfig
            probe = PixelNoiseModel(noise=[[0, 1, 0]] * 4, systematic=[[0, 0]] * 4)
            ecfg = ExperimentConfig(scene=cfg)
            with SoccerScene(cfg) as scene, tqdm(total=len(ecfg.trials()), file=sys.stderr,
                                                 desc=f"{preset} trials",
                                                 disable=args.quiet) as bar:
                tdets, ttruth, tinfo = collect_trajectory_errors(
                    ecfg, np.random.default_rng([args.seed, 1]), scene=scene,
                    every=args.trajectory_every, noise_model=probe,
                    progress=lambda i: bar.update())
            tdets = [d._replace(cov=None) for d in tdets]
            pairs = _frame_pairs(tinfo)
            if not args.frame_only:
                dets = dets + tdets
                truth = np.concatenate([truth, ttruth])
                ids = np.concatenate([ids, ids.max(initial=-1) + 1 + np.arange(len(tdets))])
        if args.frame_only:
            if len(pairs) < 8:
                ap.error(f"--frame-only: {len(pairs)} two-landmark pairs on {preset}'s "
                         "trajectory views, need 8 (a smaller --trajectory-every gives more)")
            model = _with_frame_term(base, tdets, ttruth, pairs)
            model.save(path)
            print(f"{preset}: frame term kappa {model.frame_disparity_corr:.4f} from "
                  f"{len(pairs)} two-landmark pairs -> {path} (other terms kept)")
            continue
        rig = cfg.make_rig()
        model = PixelNoiseModel.fit(dets, truth, view_ids=ids, camera=preset,
                                    intrinsics=(rig.f, rig.ou, rig.ov))
        if pairs is not None and len(pairs) >= 8:
            model = _with_frame_term(model, tdets, ttruth, pairs)
        model.save(path)
        err2 = np.mean((np.array([d[:4] for d in dets]) - truth) ** 2, axis=0)
        print(f"{preset}: {len(dets)} detections of {len(np.unique(ids))} views -> {path}; "
              f"error second moment (u_l, v_l, u_r, v_r) {np.round(err2, 4).tolist()} px^2")
    return 0


def _fit_synthetic(ap, args, argv) -> int:
    """``--synthetic``: fit and write the synthetic sensor's model of each preset."""
    import dataclasses
    import json
    import shlex

    from tqdm import tqdm

    from sim.synthetic_fit import collect_episodes, fit_synthetic_model
    from sim.synthetic_noise import synthetic_noise_path
    from sim.vision_presets import default_pixel_noise_model

    if args.world != "plain":
        ap.error("--synthetic fits in the plain world only (other worlds use the plain model)")
    if args.episodes < 4 or args.steps < 20:
        ap.error("--synthetic needs --episodes >= 4 and --steps >= 20")
    command = "stereo-soccer fit-noise " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    for preset in args.preset or ["robot_qvga"]:
        cfg = SceneConfig(camera=preset)
        try:
            pm = default_pixel_noise_model(preset)
        except ValueError as err:
            ap.error(str(err))
        seeds = [1000 + args.seed * args.episodes + i for i in range(args.episodes)]
        with tqdm(total=len(seeds), desc=f"{preset} episodes", file=sys.stderr,
                  disable=args.quiet) as bar:
            data = collect_episodes(seeds, args.steps, sensor="rendered", camera=preset,
                                    progress=lambda i: bar.update())
        rig = cfg.make_rig()
        camera = json.loads(json.dumps(dataclasses.asdict(cfg.camera), default=float))
        fitted_on = {"camera": camera, "world": "plain",
                     "rig": {"f": rig.f, "baseline": rig.baseline, "ou": rig.ou, "ov": rig.ov,
                             "width": rig.width, "height": rig.height},
                     "pixel_noise": f"assets/pixel_noise/{preset}.json", "seeds": seeds,
                     "command": command}
        model = fit_synthetic_model(data, pm, camera=preset, fitted_on=fitted_on)
        path = (args.out_dir / f"{preset}.json" if args.out_dir is not None
                else synthetic_noise_path(preset))
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
        print(f"{preset}: {model.fitted_on['detections']} detections in {len(seeds)} episodes "
              f"-> {path}; rho {model.rho:.3f} phi {model.phi:.3f} drop_rho "
              f"{model.drop_rho:.2f} area_scale {model.area_scale:.2f}; scale_d "
              f"{[round(v, 2) for v in model.scale_d]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
