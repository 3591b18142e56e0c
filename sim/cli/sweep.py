"""Sweep the paper's experiment over a grid of parameters on Ray: one task per (cell, seed).

Each cell of the grid (the Cartesian product of the --param / --grid values) runs with seeds
0..K-1 exactly as stereo-soccer reproduce would run that configuration. Writes, as each
job finishes, DIR/cells/<cell>-seed<k>-<hash>.json and DIR/table.csv (one row per cell and
seed: the parameters, then <run>.<metric> for every run); at the end DIR/sweep_<param>.png
(coverage, NEES and RMSE against each parameter). Run it again with the same arguments to
resume: finished jobs are skipped.

  stereo-soccer sweep --param baseline=0.03,0.06 --param sigma_u2=0.5,0.9 \\
      --seeds 3 --trials-scale 0.3 --modes synthetic --out sweeps/baseline

Needs Ray: pip install -e ".[sweep]".
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


from sim.experiment import MODES, ExperimentConfig  # noqa: E402
from sim.sweep import METRICS, PARAMETERS, load_grid, make_jobs, run_sweep  # noqa: E402


def parse_param(text: str) -> tuple[str, list[str]]:
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ValueError(f"--param must be NAME=V1,V2,..., got {text!r}")
    if name not in PARAMETERS:
        raise ValueError(f"unknown parameter {name!r}; the parameters are "
                         f"{', '.join(PARAMETERS)}")
    vals = [v.strip() for v in values.split(",") if v.strip()]
    if not vals:
        raise ValueError(f"--param {name}: no values")
    return name, vals


def main(argv=None, prog=None):
    params_help = "; ".join(f"{p.name}: {p.doc}" for p in PARAMETERS.values())
    ap = argparse.ArgumentParser(prog=prog, 
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"Metrics per run (table columns <run>.<metric>): {', '.join(METRICS)}; "
               "see sim.sweep.METRICS.")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=V1,V2,...",
                    help=f"a swept parameter and its values (repeat for more). Parameters: "
                         f"{params_help}")
    ap.add_argument("--grid", type=Path, metavar="FILE",
                    help='the grid as a JSON file {"NAME": [V1, V2, ...], ...}, or YAML '
                         "(.yaml/.yml) where PyYAML is installed (Ray installs it; nothing "
                         "is added for it); --param entries override its names")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..K-1 per cell (default 1)")
    ap.add_argument("--trials-scale", type=float, default=1.0,
                    help="paper_trials scale in (0, 1] of every cell (default 1)")
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per trial (default: 100 x trials-scale)")
    ap.add_argument("--modes", default=",".join(MODES),
                    help=f"comma-separated subset of {','.join(MODES)} (default all)")
    ap.add_argument("--propagation", action="store_true",
                    help="also run the unscented / Monte Carlo comparison (adds gate_* "
                         "metrics; slow)")
    ap.add_argument("--mc-samples", type=int, default=1000,
                    help="Monte Carlo samples per estimate with --propagation (default 1000)")
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--address", default=None,
                    help="join the Ray cluster at ADDR instead of a local instance: auto or "
                         "HOST:PORT from a node of the cluster, or ray://HOST:10001 (needs "
                         "ray[client]); the cluster's nodes need this package installed")
    ap.add_argument("--num-cpus", type=int, default=None,
                    help="CPUs of the local Ray instance (default: all)")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    try:
        grid = dict(load_grid(args.grid)) if args.grid else {}
        given = set()
        for text in args.param:
            name, vals = parse_param(text)
            if name in given:
                raise ValueError(f"--param {name} given twice")
            given.add(name)
            grid[name] = vals
        modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
        base = ExperimentConfig(trials_scale=args.trials_scale, n_steps=args.steps, modes=modes)
        make_jobs(grid, args.seeds, base, propagation=args.propagation,
                  n_mc_samples=args.mc_samples)  # every config checked before Ray starts
    except (ValueError, OSError) as err:
        ap.error(str(err))
    try:
        res = run_sweep(grid, args.out, seeds=args.seeds, base=base,
                        propagation=args.propagation, n_mc_samples=args.mc_samples,
                        address=args.address, num_cpus=args.num_cpus,
                        progress=not args.quiet, figures=not args.no_figures)
    except ImportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        done = len(list((args.out / "cells").glob("*.json")))
        print(f"\ninterrupted; {done} finished jobs are in {args.out}/cells: the same command "
              "resumes", file=sys.stderr)
        return 130
    print(f"{res.ran} jobs run, {res.skipped} already done; wrote {res.table} and "
          f"{len(res.figures)} figures", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
