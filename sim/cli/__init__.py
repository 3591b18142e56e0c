"""``stereo-soccer``: one command for every job of the testbed (also ``python -m sim``).

Each subcommand is a module of this package with ``main(argv=None, prog=None) -> int`` and
its own ``--help``; ``scripts/*.py`` in a checkout are thin wrappers around the same
functions. Modules are imported only when their subcommand runs, so ``stereo-soccer --help``
stays fast and needs no GL context.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from types import MappingProxyType

#: subcommand -> (module under ``sim.cli``, one-line summary).
COMMANDS = MappingProxyType({
    "reproduce": ("reproduce", "reproduce the paper's experiment: summary.json, report.md, "
                               "figures"),
    "evaluate": ("evaluate", "score a landmark detector on a fixed view set (plain or robocup "
                             "world)"),
    "video": ("video", "headless MP4/GIF of a policy driving the env"),
    "picture": ("picture", "the overview picture: both images and the field from above"),
    "sweep": ("sweep", "parameter sweeps of the experiment on Ray (extra .[sweep])"),
    "benchmark": ("benchmark", "time every stage; --json writes the figures"),
    "fit-noise": ("fit_noise", "fit a camera preset's per-detection pixel-noise model "
                               "(--synthetic: the synthetic sensor's)"),
    "calibrate-palette": ("calibrate_palette", "fit a world's colour table from labelled "
                                               "renders"),
    "calibrate": ("calibrate", "calibrate the stereo camera with OpenCV from chessboard "
                               "views; writes rig.json"),
    "train": ("train", "train an agent (PPO, extra .[agents]) and evaluate it against the "
                       "baselines"),
    "seed-study": ("seed_study", "criteria research: the rendered runs' statistics over "
                                 "seeds"),
})

PROG = "stereo-soccer"


def _available() -> dict[str, tuple[str, str]]:
    """The subcommands whose module is present (a command another part of the project adds
    appears once its module exists)."""
    out = {}
    for name, (module, summary) in COMMANDS.items():
        if importlib.util.find_spec(f"{__name__}.{module}") is not None:
            out[name] = (module, summary)
    return out


def build_parser(commands=None) -> argparse.ArgumentParser:
    commands = _available() if commands is None else commands
    width = max(len(n) for n in commands)
    listing = "\n".join(f"  {n:<{width}}  {s}" for n, (_, s) in commands.items())
    ap = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Rendered-camera testbed for landmark-based stereo self-localization "
                    "(Bais et al.).",
        epilog=f"subcommands:\n{listing}\n\n'{PROG} SUBCOMMAND --help' is each one's manual.",
        usage=f"{PROG} [-h] SUBCOMMAND [ARGS ...]")
    ap.add_argument("command", metavar="SUBCOMMAND", choices=sorted(commands),
                    help=argparse.SUPPRESS)
    ap.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return ap


def main(argv=None) -> int:
    """Run ``stereo-soccer SUBCOMMAND ARGS``; returns the subcommand's exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _available()
    ap = build_parser(commands)
    if not argv:
        ap.print_help()
        return 2
    ns = ap.parse_args(argv[:1])
    module = importlib.import_module(f"{__name__}.{commands[ns.command][0]}")
    rc = module.main(argv[1:], prog=f"{PROG} {ns.command}")
    return int(rc or 0)
