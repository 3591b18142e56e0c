#!/usr/bin/env python
"""Score the scene's detector on seeded random views of a cluttered world (issue 15's
done-when: recall of landmarks >= 80 % visible within 2 m, wrong landmarks, occluded
detections beyond 3 sigma, false positives by the distractor they sit on) and write
OUT/clutter_<world>.md and .json (``sim.clutter_eval``).

    python scripts/evaluate_clutter.py --world robocup --views 500 --out /tmp/clutter
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout too
import sim  # noqa: F401,E402  (chooses the GL backend before mujoco is imported)
from sim.camera import PRESETS  # noqa: E402
from sim.clutter_eval import evaluate_clutter, make_clutter_views  # noqa: E402
from sim.config import SceneConfig  # noqa: E402
from sim.lighting import LightingRandomization  # noqa: E402
from sim.scene import SoccerScene  # noqa: E402
from sim.vision_presets import scene_detector  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--world", default="robocup", help="plain or robocup")
    ap.add_argument("--camera", default=SceneConfig().camera.name, choices=sorted(PRESETS))
    ap.add_argument("--views", type=int, default=500, help="random views")
    ap.add_argument("--seed", type=int, default=0, help="seed of the view set")
    ap.add_argument("--fixed-lighting", action="store_true",
                    help="the scene's lighting for every view (default: drawn per view from "
                         "the default LightingRandomization)")
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.views < 1 or args.seed < 0:
        ap.error("need --views >= 1 and --seed >= 0")
    from tqdm import tqdm

    try:
        cfg = SceneConfig(camera=args.camera, world=args.world)
    except ValueError as err:
        ap.error(str(err))
    lighting = None if args.fixed_lighting else LightingRandomization()
    with SoccerScene(cfg) as scene:
        views = make_clutter_views(scene, args.views, args.seed, lighting_randomization=lighting)
        card = evaluate_clutter(scene_detector(scene), scene, views, seed=args.seed,
                                progress=lambda it: tqdm(it, desc="views", file=sys.stderr,
                                                         disable=args.quiet))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"clutter_{args.world}.json").write_text(json.dumps(card.summary(), indent=1))
    text = card.to_markdown()
    (args.out / f"clutter_{args.world}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
