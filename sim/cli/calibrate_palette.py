"""Calibrate the landmark colour palette of a world, as teams do on site, and write it
(``Palette.save``; by default the shipped ``assets/palettes/<world>.npz``).

Frames aimed at the landmarks, among the world's robots and ball, are rendered through the
camera and labelled from MuJoCo's segmentation: landmark pixels are their class, everything
else (goals, ball, team markers included) background (``sim.calibration``). With the default
lighting randomisation each frame has its own hall lighting, so the palette survives it
without re-fitting; ``--fixed-lighting`` fits under the scene's lighting only.

    stereo-soccer calibrate-palette --world robocup
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import sim  # noqa: F401,E402  (chooses the GL backend before mujoco is imported)
from sim.calibration import calibrate_palette, palette_path  # noqa: E402
from sim.camera import PRESETS  # noqa: E402
from sim.config import SceneConfig  # noqa: E402
from sim.scene import SoccerScene  # noqa: E402


def main(argv=None, prog=None) -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--world", default="robocup", help="plain or robocup")
    ap.add_argument("--camera", default=SceneConfig().camera.name, choices=sorted(PRESETS),
                    help="camera preset the frames are taken with")
    ap.add_argument("--frames", type=int, default=80, help="stereo frames to label")
    ap.add_argument("--seed", type=int, default=0, help="seed of views, lighting and noise")
    ap.add_argument("--fixed-lighting", action="store_true",
                    help="fit under the scene's lighting only (no randomisation)")
    ap.add_argument("--out", type=Path, default=None,
                    help="palette file (default: the shipped assets/palettes/<world>.npz)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error("--frames must be >= 1")
    from tqdm import tqdm

    try:
        cfg = SceneConfig(camera=args.camera, **({} if args.world == "plain"
                                                   else {"world": args.world}))
    except (TypeError, ValueError) as err:
        ap.error(f"--world {args.world!r}: {err}")
    lighting = None
    if not args.fixed_lighting:
        from sim.lighting import LightingRandomization
        lighting = LightingRandomization()
    out = args.out or palette_path(args.world)
    out.parent.mkdir(parents=True, exist_ok=True)
    with SoccerScene(cfg) as scene:
        palette = calibrate_palette(
            scene, args.frames, np.random.default_rng(args.seed),
            lighting_randomization=lighting,
            progress=lambda it: tqdm(it, desc="frames", file=sys.stderr, disable=args.quiet))
    palette.save(out)
    for c in palette.classes:
        print(f"{c.name}: hue {c.hue_deg:.1f} +- {c.hue_tol_deg:.1f} deg, saturation >= "
              f"{c.min_saturation:.2f}, value >= {c.min_value:.2f}; "
              f"{int(np.sum(palette.lut == palette.names.index(c.name) + 1))} table cells")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
