"""Score a landmark detector on the testbed's standard view set: writes card.json, card.md, card.png.

    stereo-soccer evaluate --detector builtin --out cards/
    stereo-soccer evaluate --detector mypkg.vision:detect --camera webcam_jpeg --out cards/
    stereo-soccer evaluate --all-presets --out docs/scorecards   # the built-in baseline

A detector is ``detect(left, right) -> Mapping[name, Detection-like]`` (``ul, vl, ur, vr``
in ideal pinhole pixels, optional ``cov`` (4, 4) px^2); see :mod:`sim.evaluate`.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path


import sim  # noqa: E402,F401  (chooses the GL backend before mujoco is imported)
from sim.camera import PRESETS  # noqa: E402
from sim.evaluate import WORLDS, builtin_detector, evaluate, make_scene  # noqa: E402


def load_detector(ref: str):
    """``"module:function"`` -> the callable; ``"builtin"`` is returned as is."""
    if ref == "builtin":
        return ref
    mod, sep, fn = ref.partition(":")
    if not sep or not mod or not fn:
        raise SystemExit(f"--detector must be 'module:function' or 'builtin', got {ref!r}")
    try:
        obj = getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as err:
        raise SystemExit(f"--detector {ref!r}: {err}") from None
    if not callable(obj):
        raise SystemExit(f"--detector {ref!r} is not callable")
    return obj


def run_one(detector, camera, world, views, seed, out: Path, quiet=False):
    from tqdm import tqdm
    out.mkdir(parents=True, exist_ok=True)
    scene = make_scene(camera, world)
    try:
        det = builtin_detector(scene) if detector == "builtin" else detector
        c0, t0 = time.process_time(), time.perf_counter()
        card = evaluate(det, world=world, views=views, seed=seed, scene=scene,
                        progress=lambda it: tqdm(it, desc=camera, unit="view", disable=quiet))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        scene.close()
    (out / "card.json").write_text(card.to_json())
    (out / "card.md").write_text(card.to_markdown())
    card.figure(out / "card.png")
    print(f"{camera}: {len(card.meta['view_kinds'])} views in {wall:.1f} s wall, "
          f"{cpu:.1f} s CPU -> {out}", file=sys.stderr)
    return card


def table(cards) -> str:
    """The baseline table: one row per camera preset."""
    f = lambda v, p=2: "–" if v is None else f"{v:.{p}f}"  # noqa: E731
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
    ap.add_argument("--views", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all-presets", action="store_true",
                    help="every camera preset, one card each in OUT/<camera>/, plus OUT/README.md")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    detector = load_detector(a.detector)
    if not a.all_presets:
        run_one(detector, a.camera, a.world, a.views, a.seed, a.out, a.quiet)
        return 0
    cards = {cam: run_one(detector, cam, a.world, a.views, a.seed, a.out / cam, a.quiet)
             for cam in PRESETS}
    first = next(iter(cards.values())).summary()["meta"]
    cmd = (f"stereo-soccer evaluate --all-presets --detector {a.detector} --world {a.world} "
           f"--views {a.views} --seed {a.seed} --out {a.out}")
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
