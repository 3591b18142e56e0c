"""Score a landmark detector on a fixed view set, in the plain or the robocup world: writes
card.json, card.md, card.png.

    stereo-soccer evaluate --detector builtin --out cards/
    stereo-soccer evaluate --detector mypkg.vision:detect --camera webcam_jpeg --out cards/
    stereo-soccer evaluate --all-presets --out docs/scorecards   # the built-in baseline
    stereo-soccer evaluate --world robocup --views 500 --seed 0 --out cards/robocup

The plain world's cards use the stratified view set views-v1 (recall and pixel error per
range bin, noise and blank frames, downstream fixes); the robocup world's the cluttered one,
clutter-v1 (random views among robots and ball, occluders placed on purpose, lighting drawn
per view unless --fixed-lighting; false detections by the surface they lie on). --protocol
picks either in either world. A detector is ``detect(left, right) -> Mapping[name,
Detection-like]`` (``ul, vl, ur, vr`` in ideal pinhole pixels, optional ``cov`` (4, 4) px^2,
names among the scene's landmarks); see :mod:`sim.evaluate`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


import sim  # noqa: E402,F401  (chooses the GL backend before mujoco is imported)
from sim.camera import PRESETS  # noqa: E402
from sim.config import WORLDS  # noqa: E402
from sim.detectors import BUILTIN, load_detector  # noqa: E402
from sim.evaluate import (CLUTTER_VERSION, PROTOCOLS, builtin_detector, evaluate,  # noqa: E402
                          make_scene)


def run_one(detector, camera, world, views, seed, out: Path, quiet=False, protocol=None,
            fixed_lighting=False):
    from tqdm import tqdm
    kw = {"lighting_randomization": None} if fixed_lighting else {}
    scene = make_scene(camera, world)
    try:
        det = builtin_detector(scene) if detector == "builtin" else detector
        c0, t0 = time.process_time(), time.perf_counter()
        card = evaluate(det, world=world, views=views, seed=seed, scene=scene,
                        protocol=protocol, **kw,
                        progress=lambda it: tqdm(it, desc=camera, unit="view", disable=quiet))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        scene.close()
    out.mkdir(parents=True, exist_ok=True)  # only once the card exists: nothing half-written
    (out / "card.json").write_text(card.to_json())
    (out / "card.md").write_text(card.to_markdown())
    card.figure(out / "card.png")
    print(f"{camera}: {len(card.meta['view_kinds'])} views in {wall:.1f} s wall, "
          f"{cpu:.1f} s CPU -> {out}", file=sys.stderr)
    return card


def table(cards) -> str:
    """The baseline table: one row per camera preset."""
    f = lambda v, p=2: "–" if v is None else f"{v:.{p}f}"  # noqa: E731
    if next(iter(cards.values())).protocol == CLUTTER_VERSION:
        rows = ["| camera | recall (≥ 80 % visible, < 2 m) | n | precision | coverage 95 % | "
                "wrong | < 50 % visible reported / beyond 3σ | false by surface |",
                "|---|" + "---|" * 7]
        for cam, c in cards.items():
            s = c.summary()
            fp = ", ".join(f"{k} {v}" for k, v in s["false_by_surface"].items()) or "none"
            rows.append(f"| `{cam}` | {f(s['recall_80pct_visible_2m'])} | {s['n_expected']} | "
                        f"{f(s['precision'])} | {f(s['coverage_95'])} | "
                        f"{s['wrong_assignments']} | {s['occluded_reported']} / "
                        f"{s['occluded_confident_wrong']} | {fp} |")
        return "\n".join(rows) + "\n"
    rows = ["| camera | recall | recall < 2 m | precision | sd u_l px (0.5–1 m) | "
            "sd d px (1.5–2 m) | false / noise frame | false / blank frame | wrong | "
            "single-fix error m (median) | single coverage 95 % | ms / pair |",
            "|---|" + "---|" * 11]
    for cam, c in cards.items():
        s = c.summary()
        o, b = s["overall"], s["by_range"]
        rows.append(f"| `{cam}` | {f(o['recall'])} | {f(o['recall_max_2m'])} | "
                    f"{f(o['precision'])} | {f(b[1]['spread_ul'])} | "
                    f"{f(b[3]['spread_disparity'])} | {f(o['false_per_noise_frame'])} | "
                    f"{f(o['false_per_blank_frame'])} | {o['wrong_assignments']} | "
                    f"{f(o['single_pos_err_median_m'], 3)} | {f(o['single_coverage_95'])} | "
                    f"{f(o['time_per_pair_ms_median'], 1)} |")
    return "\n".join(rows) + "\n"


def main(argv=None, prog=None) -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[1:]))
    ap.add_argument("--detector", default="builtin",
                    help="'module:function' (detect(left, right)) or 'builtin' (default)")
    ap.add_argument("--camera", default="robot_qvga", choices=sorted(PRESETS))
    ap.add_argument("--world", default="plain", choices=WORLDS)
    ap.add_argument("--protocol", default=None, choices=PROTOCOLS,
                    help="view protocol (default: the world's, views-v1 in plain, clutter-v1 "
                         "in robocup)")
    ap.add_argument("--fixed-lighting", action="store_true",
                    help="clutter-v1: the scene's lighting for every view (default: drawn per "
                         "view from the default LightingRandomization)")
    ap.add_argument("--views", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all-presets", action="store_true",
                    help="every camera preset, one card each in OUT/<camera>/, plus OUT/README.md")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    try:
        detector = load_detector(a.detector) or BUILTIN  # ValueError: names nothing
    except ValueError as err:
        ap.error(f"--detector: {err}")
    if a.views < 1 or a.seed < 0:
        ap.error("need --views >= 1 and --seed >= 0")
    opts = {"protocol": a.protocol, "fixed_lighting": a.fixed_lighting}
    if not a.all_presets:
        card = run_one(detector, a.camera, a.world, a.views, a.seed, a.out, a.quiet, **opts)
        if card.protocol == CLUTTER_VERSION:
            print(card.to_markdown())
        return 0
    cards = {cam: run_one(detector, cam, a.world, a.views, a.seed, a.out / cam, a.quiet, **opts)
             for cam in PRESETS}
    first = next(iter(cards.values())).summary()["meta"]
    extra = "".join(f" {flag}" for flag, on in ((f"--protocol {a.protocol}", a.protocol),
                                                 ("--fixed-lighting", a.fixed_lighting)) if on)
    cmd = (f"stereo-soccer evaluate --all-presets --detector {a.detector} --world {a.world} "
           f"--views {a.views} --seed {a.seed}{extra} --out {a.out}")
    text = (f"# Scorecards: `{a.detector}` detector, world `{a.world}`\n\n"
            f"View set `{first['views_version']}`, seed {a.seed}, {a.views} views per camera; "
            f"regenerate with\n\n    {cmd}\n\nPer-camera cards (JSON, markdown, figure) are in "
            "the sub-folders.\n\n" + table(cards))
    (a.out / "README.md").write_text(text)
    (a.out / "all.json").write_text(json.dumps({c: k.summary() for c, k in cards.items()},
                                               indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
