"""Parameter sweeps of the paper's experiment on Ray: a grid of cells x seeds, one task each.

A *grid* maps parameter names (:data:`PARAMETERS`) to lists of values; its *cells* are the
Cartesian product (a cell is a dict ``name -> value``, in the grid's order), and each cell
runs once per seed ``0 .. K-1`` (the :class:`~sim.experiment.ExperimentConfig` seed). Every
``(cell, seed)`` is one Ray task that runs :func:`sim.experiment.run_experiment` on the
cell's config, exactly as ``scripts/reproduce_paper.py`` would with the same settings, and
returns the headline metrics of every run (:func:`headline_metrics`).

Ray runs a local instance by default (:func:`ray_session`: ``num_cpus`` of this machine, no
dashboard, worker logs not forwarded) or joins a cluster with ``address=`` (its nodes need
this package installed); a process already connected to Ray keeps its connection. As each task finishes the driver writes ``DIR/cells/<slug>-seed<k>-<hash>.json``
(parameters, seed, metrics, config; the hash is of the full config, so a changed setting
never reuses an old result) and rewrites ``DIR/table.csv``; a sweep run again over the same
``DIR`` skips every job whose JSON exists and is valid, so an interrupted sweep resumes.
At the end, ``DIR/sweep_<param>.png`` plots coverage, NEES and RMSE against each parameter.

Needs Ray: ``pip install -e ".[sweep]"`` (imported only when a sweep runs).
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import itertools
import json
import math
import os
import re
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from localization.constants import deg2_to_rad2
from localization.metrics import chi2_median

from .config import SceneConfig
from .experiment import RUN_METHODS, RUN_MODES, ExperimentConfig, run_experiment
from .experiment.statistics import PROPAGATION_COMPARISON

RAY_HINT = 'sim.sweep needs Ray: pip install -e ".[sweep]" (or pip install "ray>=2.9")'


# --- parameters ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One sweepable parameter: its value type, meaning, and how it changes a config."""

    name: str
    type: type  # float or str
    doc: str
    apply: Callable[[ExperimentConfig, Any], ExperimentConfig] = field(repr=False)


def _experiment_field(name):
    return lambda cfg, v: replace(cfg, **{name: v})


def _scene_field(name):
    def apply(cfg, v):
        # Generic, so that a SceneConfig field added later needs no change here.
        if name not in {f.name for f in fields(SceneConfig)}:
            raise ValueError(f"parameter {name!r} sets SceneConfig.{name}, which this version "
                             "of sim.config.SceneConfig does not have")
        return replace(cfg, scene=replace(cfg.scene, **{name: v}))
    return apply


def _modes(cfg, v):
    return replace(cfg, modes=tuple(m.strip() for m in v.split("+")))


PARAMETERS: Mapping[str, Parameter] = MappingProxyType({p.name: p for p in (
    Parameter("baseline", float, "stereo baseline (m), SceneConfig.baseline",
              _scene_field("baseline")),
    Parameter("camera", str, "camera preset name (sim.camera.PRESETS), SceneConfig.camera",
              _scene_field("camera")),
    Parameter("sigma_u2", float, "pixel variance (px^2), ExperimentConfig.sigma_u2",
              _experiment_field("sigma_u2")),
    Parameter("sigma_theta2_deg2", float,
              "heading variance (deg^2), ExperimentConfig.sigma_theta2 in rad^2",
              lambda cfg, v: replace(cfg, sigma_theta2=deg2_to_rad2(v))),
    Parameter("trials_scale", float, "paper_trials scale in (0, 1], ExperimentConfig.trials_scale",
              _experiment_field("trials_scale")),
    Parameter("modes", str, "observation modes joined by '+' (e.g. synthetic+rendered), "
              "ExperimentConfig.modes", _modes),
)})


def parse_value(name: str, value) -> float | str:
    """``value`` (a string from the command line, or a JSON/YAML value) as parameter
    ``name``'s type; ValueError for an unknown name or a value of the wrong kind."""
    if name not in PARAMETERS:
        raise ValueError(f"unknown sweep parameter {name!r}; the parameters are "
                         f"{', '.join(PARAMETERS)}")
    p = PARAMETERS[name]
    if p.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise ValueError(f"{name}: expected a number, got {value!r}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{name}: expected a number, got {value!r}") from None
        if not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
        return v
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{name}: expected a non-empty name, got {value!r}")
    return value.strip()


def make_grid(params: Mapping[str, Sequence]) -> list[dict]:
    """The cells of a grid ``{name: [values]}``: the Cartesian product, first name slowest.

    Values are parsed with :func:`parse_value` (a scalar counts as a one-value list);
    ValueError for an empty grid, an unknown name, an empty or repeated value list."""
    if not params:
        raise ValueError(f"the sweep grid is empty; give at least one of {', '.join(PARAMETERS)}")
    names, columns = [], []
    for name, values in params.items():
        if isinstance(values, (str, bytes, int, float)):
            values = [values]
        vals = [parse_value(name, v) for v in values]
        if not vals:
            raise ValueError(f"{name}: no values")
        if len(set(vals)) != len(vals):
            raise ValueError(f"{name}: repeated values in {vals}")
        names.append(name)
        columns.append(vals)
    return [dict(zip(names, combo)) for combo in itertools.product(*columns)]


def load_grid(path) -> dict[str, list]:
    """A grid from a JSON file (``{"baseline": [0.03, 0.06], "camera": ["ideal"]}``) or a
    YAML file (``.yaml``/``.yml``, only where PyYAML is installed)."""
    path = Path(path)
    text = path.read_text()
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ValueError(f"{path}: reading YAML needs PyYAML, which is not installed; "
                             "write the grid as JSON") from None
        data = yaml.safe_load(text)
    elif path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
    else:
        raise ValueError(f"{path}: a grid file must be .json (or .yaml/.yml), got "
                         f"{path.suffix or 'no suffix'}")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a grid file must map parameter names to lists of values")
    return data


# --- jobs ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Job:
    """One ``(cell, seed)`` of a sweep and the config it runs."""

    cell: dict
    seed: int
    config: ExperimentConfig
    key: str  # hash of the config and the run options: the job's identity on disk
    name: str  # file stem of its JSON in DIR/cells/


def cell_config(base: ExperimentConfig, cell: Mapping, seed: int) -> ExperimentConfig:
    """``base`` with the cell's parameters applied and ``seed``; ValueError (naming the
    cell) for a value the config rejects."""
    cfg = base
    try:
        for name, value in cell.items():
            cfg = PARAMETERS[name].apply(cfg, value)
        cfg = replace(cfg, seed=seed)
        cfg.trials()  # paper_trials checks the scale
    except (ValueError, TypeError) as err:
        raise ValueError(f"sweep cell {dict(cell)}, seed {seed}: {err}") from None
    return cfg


def _slug(cell: Mapping) -> str:
    text = "_".join(f"{k}={v}" for k, v in cell.items())
    return re.sub(r"[^A-Za-z0-9.=+_-]", "-", text)[:120]


def make_jobs(grid: Mapping[str, Sequence], seeds: int | Sequence[int] = 1,
              base: ExperimentConfig | None = None, *, propagation: bool = False,
              n_mc_samples: int = 1000) -> list[Job]:
    """Every ``(cell, seed)`` of ``grid`` (cell-major), each config built and checked."""
    base = ExperimentConfig() if base is None else base
    if not isinstance(base, ExperimentConfig):
        raise ValueError(f"base must be an ExperimentConfig, got {type(base).__name__}")
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        seeds = range(int(seeds))
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be a count >= 1 or distinct integers, got {seeds}")
    if not (isinstance(n_mc_samples, int) and n_mc_samples >= 2):
        raise ValueError(f"n_mc_samples must be an integer >= 2, got {n_mc_samples!r}")
    jobs = []
    for cell in make_grid(grid):
        for seed in seeds:
            cfg = cell_config(base, cell, seed)
            ident = {"config": cfg.to_json(), "propagation": bool(propagation),
                     "n_mc_samples": n_mc_samples if propagation else None}
            key = hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()
                               ).hexdigest()[:12]
            jobs.append(Job(cell, seed, cfg, key, f"{_slug(cell)}-seed{seed}-{key}"))
    return jobs


# --- one job ------------------------------------------------------------------------------

#: Headline metrics of a run, in table order. ``rmse_xy``: position RMSE (m), the hypot of
#: the x and y RMSE; ``within_1sigma`` / ``within_2sigma``: fraction of errors within 1 / 2
#: marginal sigma, the mean of the x and y fractions; ``median_nees``, ``nees_within_95``:
#: median NEES and the fraction inside the 95 % chi-square gate, on the run's axes (2 dof for
#: ``single``, 3 for ``two`` and ``ekf``); ``estimates``: steps with an estimate.
METRICS = ("rmse_xy", "within_1sigma", "within_2sigma", "median_nees", "nees_within_95",
           "estimates")


def _mean_xy(pair):
    return None if pair[0] is None or pair[1] is None else (pair[0] + pair[1]) / 2


def headline_metrics(summary: Mapping) -> dict[str, dict]:
    """``{run name: {metric: value}}`` (:data:`METRICS`) of a ``summary`` from
    :func:`run_experiment`, over all steps; with propagation also ``gate_<propagation>``,
    the position NEES gate coverage under each of :data:`PROPAGATION_COMPARISON`."""
    out = {}
    for run, r in summary["runs"].items():
        s = r["all"]
        rx, ry = s["rmse"][:2]
        out[run] = {"rmse_xy": None if rx is None or ry is None else math.hypot(rx, ry),
                    "within_1sigma": _mean_xy(s["within_1sigma"]),
                    "within_2sigma": _mean_xy(s["within_2sigma"]),
                    "median_nees": s["median_nees"], "nees_within_95": s["nees_within_95"],
                    "estimates": s["estimates"]}
    for run, cov in summary.get("propagation", {}).items():
        out[run].update({f"gate_{p}": cov[p]["all"] for p in PROPAGATION_COMPARISON})
    return out


def run_job(cfg: ExperimentConfig, propagation: bool = False, n_mc_samples: int = 1000) -> dict:
    """One job, in this process: ``{"metrics", "config", "wall_s", "cpu_s"}`` (``config`` is
    the summary's, as ``reproduce_paper.py`` writes it; ``cpu_s`` this process's CPU time,
    which against ``wall_s`` shows how much the job had to share its core)."""
    t, c = time.perf_counter(), time.process_time()
    summary, _ = run_experiment(cfg, progress=False, propagation=propagation,
                                n_mc_samples=n_mc_samples)
    return {"metrics": headline_metrics(summary), "config": summary["config"],
            "wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c}


def _ray_job(cfg, propagation, n_mc_samples):
    # A task holds one CPU, so a rendered run rasterises in one llvmpipe thread (read when
    # the worker's first GL display starts) instead of competing with the other tasks.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    return run_job(cfg, propagation, n_mc_samples)


# --- results on disk ----------------------------------------------------------------------

def _write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)  # atomic: an interrupted write never leaves a half file


def load_result(path, key: str | None = None) -> dict | None:
    """A job's JSON if it is complete (and of ``key``), else None."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(data, dict) and isinstance(data.get("metrics"), dict)
            and isinstance(data.get("parameters"), dict) and "seed" in data):
        return None
    return data if key is None or data.get("key") == key else None


def run_order(names) -> list[str]:
    """Run names in the order of :data:`RUN_MODES` x :data:`RUN_METHODS`."""
    def rank(n):
        mode, _, method = n.partition("/")
        return (RUN_MODES.index(mode) if mode in RUN_MODES else len(RUN_MODES),
                RUN_METHODS.index(method) if method in RUN_METHODS else len(RUN_METHODS), n)
    return sorted(names, key=rank)


def table_rows(results: Sequence[Mapping]) -> tuple[list[str], list[dict]]:
    """``(columns, rows)`` of the table: the parameters, ``seed``, then ``<run>.<metric>``
    for every run and metric present in any result (blank where a job has none)."""
    params = list(dict.fromkeys(k for r in results for k in r["parameters"]))
    runs = run_order({run for r in results for run in r["metrics"]})
    metrics = {run: list(dict.fromkeys(m for r in results for m in r["metrics"].get(run, {})))
               for run in runs}
    cols = params + ["seed"] + [f"{run}.{m}" for run in runs for m in metrics[run]]
    rows = []
    for r in results:
        row = {**r["parameters"], "seed": r["seed"]}
        for run, ms in r["metrics"].items():
            row.update({f"{run}.{m}": v for m, v in ms.items()})
        rows.append(row)
    return cols, rows


def write_table(path, results: Sequence[Mapping]) -> None:
    """``table.csv`` of ``results`` (one row per job; floats round-trip exactly)."""
    cols, rows = table_rows(results)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, restval="")
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    os.replace(tmp, path)


# --- figures ------------------------------------------------------------------------------

#: The panels of a sweep figure: (title, [(metric, line style)], reference lines, y scale).
#: The references are the consistent values: the Gaussian 1 / 2 sigma fractions, the gate's
#: 95 %, and the chi-square medians for 2 and 3 dof.
PANELS = (("coverage within 1 / 2 sigma (mean of x, y)",
           [("within_1sigma", "-"), ("within_2sigma", "--")], (0.6827, 0.9545), "linear"),
          ("NEES 95 % gate coverage", [("nees_within_95", "-")], (0.95,), "linear"),
          ("median NEES", [("median_nees", "-")], (chi2_median(2), chi2_median(3)), "log"),
          ("position RMSE (m)", [("rmse_xy", "-")], (), "linear"))


def plot_sweep(results: Sequence[Mapping], out) -> list[Path]:
    """``sweep_<param>.png`` for each parameter of ``results``: each panel of :data:`PANELS`
    against the parameter's values, a line per run; a point is the mean over the seeds and
    the other parameters' values at that value, its error bar their standard deviation."""
    from .experiment.figures import _plt, _save

    plt = _plt()
    out = Path(out)
    _, rows = table_rows(results)
    runs = run_order({run for r in results for run in r["metrics"]})
    params = list(dict.fromkeys(k for r in results for k in r["parameters"]))
    paths = []
    for p in params:
        values = list(dict.fromkeys(r[p] for r in rows))
        numeric = PARAMETERS[p].type is float
        if numeric:
            values.sort()
        xs = values if numeric else list(range(len(values)))
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        for ax, (title, lines, refs, scale) in zip(axes.flat, PANELS):
            for i, run in enumerate(runs):
                for metric, style in lines:
                    col = f"{run}.{metric}"
                    ys = [[r[col] for r in rows if r[p] == v and r.get(col) is not None]
                          for v in values]
                    if not any(ys):
                        continue
                    mean = [np.mean(y) if y else np.nan for y in ys]
                    std = [np.std(y) if y else np.nan for y in ys]
                    ax.errorbar(xs, mean, yerr=std, fmt="o" + style, color=f"C{i}", capsize=3,
                                label=f"{run} {metric}" if len(lines) > 1 else run)
            for ref in refs:
                ax.axhline(ref, color="0.6", lw=0.8, ls=":")
            ax.set_yscale(scale)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel(p)
            if not numeric:
                ax.set_xticks(xs, [str(v) for v in values])
        for ax in axes.flat[:2]:
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
        fig.suptitle(f"sweep over {p}: mean over seeds and the other parameters, "
                     "error bars one standard deviation", fontsize=10)
        path = out / f"sweep_{p}.png"
        _save(fig, path)
        paths.append(path)
    return paths


# --- the sweep ----------------------------------------------------------------------------

def _check_ray_args(address, num_cpus) -> None:
    if num_cpus is not None and not (isinstance(num_cpus, int) and num_cpus >= 1):
        raise ValueError(f"num_cpus must be an integer >= 1, got {num_cpus!r}")
    if address is not None and num_cpus is not None:
        raise ValueError("num_cpus is the local instance's; a cluster (address=) has its own")
    if address is not None and not (isinstance(address, str) and address.strip()):
        raise ValueError(f"address must be a non-empty string, got {address!r}")


@contextlib.contextmanager
def _workers_import_this_sim():
    """While a local Ray instance starts, PYTHONPATH leads with the folder this ``sim`` was
    imported from: the processes it starts (and so its workers) inherit the environment,
    and Ray itself only adds the driver's working directory, so a checkout run from
    elsewhere, or one shadowing an installed copy, would otherwise run another ``sim``."""
    root = str(Path(__file__).resolve().parents[1])
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([root] + ([old] if old else []))
    try:
        yield
    finally:
        if old is None:
            del os.environ["PYTHONPATH"]
        else:
            os.environ["PYTHONPATH"] = old


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None):
    """Ray for the block: the instance this process is already connected to, else a new
    local one (``num_cpus``, no dashboard, worker logs kept out of this terminal, workers
    at this process's priority) or the cluster at ``address``; whatever it started, it
    shuts down at the end. Yields ``ray``."""
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_HINT) from None
    if ray.is_initialized():
        yield ray
        return
    _check_ray_args(address, num_cpus)
    if address is None:
        # Ray renices its workers by 15 so that its driver stays responsive; here they do
        # all the work, and at +15 any other busy process on the machine starves them.
        # 0 keeps the driver's priority.
        with _workers_import_this_sim():
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     logging_level="ERROR", _system_config={"worker_niceness": 0})
    else:
        ray.init(address=address, log_to_driver=False, logging_level="ERROR")
    try:
        yield ray
    finally:
        ray.shutdown()


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did: every job's result (grid order), and what it wrote."""

    results: list[dict]
    table: Path
    figures: list[Path]
    ran: int  # jobs run as Ray tasks (submitted) in this call
    skipped: int  # jobs whose valid JSON was already there


def run_sweep(grid: Mapping[str, Sequence], out, *, seeds: int | Sequence[int] = 1,
              base: ExperimentConfig | None = None, propagation: bool = False,
              n_mc_samples: int = 1000, address: str | None = None,
              num_cpus: int | None = None, progress: bool = True,
              figures: bool = True) -> SweepResult:
    """Run every ``(cell, seed)`` of ``grid`` (``{name: [values]}``, names in
    :data:`PARAMETERS`) on ``base`` (default: the paper's config) as one Ray task each,
    writing ``out/cells/*.json`` and ``out/table.csv`` as each finishes, skipping jobs
    already done, then the figures. Every config is built (and bad values raise ValueError)
    before Ray starts. The table and figures hold this grid's jobs only (other JSON in
    ``out/cells`` is left alone). With every job done, Ray is not needed at all. See the
    module docstring for Ray and the files."""
    _check_ray_args(address, num_cpus)
    jobs = make_jobs(grid, seeds, base, propagation=propagation, n_mc_samples=n_mc_samples)
    out = Path(out)
    cells = out / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    results: list[dict | None] = [load_result(cells / f"{j.name}.json", j.key) for j in jobs]
    todo = [i for i, r in enumerate(results) if r is None]
    skipped = len(jobs) - len(todo)
    table = out / "table.csv"
    failures = []
    if todo:
        from tqdm import tqdm

        with ray_session(address, num_cpus) as ray, \
                tqdm(total=len(jobs), initial=skipped, desc="sweep", unit="job",
                     disable=not progress) as bar:
            task = ray.remote(num_cpus=1)(_ray_job)
            pending = {task.remote(jobs[i].config, propagation, n_mc_samples): i for i in todo}
            try:
                while pending:
                    (ref,), _ = ray.wait(list(pending), num_returns=1)
                    i = pending.pop(ref)
                    j = jobs[i]
                    try:
                        res = ray.get(ref)
                    except Exception as err:  # keep the others; report at the end
                        failures.append(f"{j.name}: {err}")
                        continue
                    finally:
                        bar.update()
                    record = {"key": j.key, "parameters": j.cell, "seed": j.seed, **res,
                              "propagation": propagation,
                              "n_mc_samples": n_mc_samples if propagation else None}
                    # as it will read back (lists, not tuples): a resumed sweep's equal
                    results[i] = json.loads(json.dumps(record))
                    _write_json(cells / f"{j.name}.json", results[i])
                    write_table(table, [r for r in results if r is not None])
            finally:
                for ref in pending:  # interrupted: stop what has not finished
                    ray.cancel(ref, force=True)
    done = [r for r in results if r is not None]
    write_table(table, done)
    if failures:
        raise RuntimeError(f"{len(failures)} of {len(jobs)} sweep jobs failed (the others are "
                           f"saved in {cells}; run again to retry):\n" + "\n".join(failures))
    figs = plot_sweep(done, out) if figures and done else []
    return SweepResult(done, table, figs, len(todo), skipped)
