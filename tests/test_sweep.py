"""Parameter sweeps on Ray (sim.sweep, scripts/sweep.py): one local Ray instance (2 CPUs)
for the module; tiny synthetic cells. Ray is the ``sweep`` extra, which CI installs: without
it these tests fail (they never skip)."""
import csv
import importlib
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from localization.constants import SIGMA_THETA2_FIG3
from sim import sweep
from sim.camera import PRESETS
from sim.experiment import ExperimentConfig, run_experiment

try:
    import ray
except ImportError:
    ray = None

RAY_MISSING = 'ray is not installed: pip install -e ".[sweep]" (CI installs the extra)'
ROOT = Path(__file__).resolve().parents[1]
BASE = ExperimentConfig(trials_scale=0.1, modes=("synthetic",))
GRID = {"baseline": [0.03, 0.06]}


def load_script(name):
    """The command module behind ``scripts/<name>.py`` (the scripts are thin wrappers)."""
    return importlib.import_module({"reproduce_paper": "sim.cli.reproduce"}.get(
        name, f"sim.cli.{name}"))


@pytest.fixture(scope="module")
def local_ray():
    if ray is None:
        pytest.fail(RAY_MISSING)
    with sweep.ray_session(num_cpus=2) as r:
        assert r.cluster_resources()["CPU"] == 2
        yield r
    assert not ray.is_initialized()  # the session started it, so it shut it down


@pytest.fixture(scope="module")
def swept(local_ray, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return out, sweep.run_sweep(GRID, out, seeds=1, base=BASE, progress=False)


def direct(baseline, seed=0):
    """The same cell run in this process, without Ray."""
    cfg = replace(BASE, scene=replace(BASE.scene, baseline=baseline), seed=seed)
    return run_experiment(cfg, progress=False, propagation=False)


def test_ray_is_installed():
    assert ray is not None, RAY_MISSING


def test_table_rows_and_columns(swept):
    out, res = swept
    assert (res.ran, res.skipped) == (2, 0)
    with open(out / "table.csv", newline="") as f:
        rows = list(csv.DictReader(f))
        f.seek(0)
        header = next(csv.reader(f))
    runs = list(direct(0.03)[0]["runs"])
    assert runs == ["synthetic/single", "synthetic/two", "synthetic/ekf", "synthetic/ekf_active"]
    assert header == ["baseline", "seed"] + [f"{r}.{m}" for r in runs for m in sweep.METRICS]
    assert [(float(r["baseline"]), int(r["seed"])) for r in rows] == [(0.03, 0), (0.06, 0)]
    # each row is its cell's JSON, and the JSON's config is the cell's
    for row, result in zip(rows, res.results):
        assert result["config"]["scene"]["baseline"] == float(row["baseline"])
        for run, ms in result["metrics"].items():
            for m, v in ms.items():
                assert float(row[f"{run}.{m}"]) == v
    # physics: twice the baseline halves the range error, so the single-landmark fix improves
    single = [float(r["synthetic/single.rmse_xy"]) for r in rows]
    assert single[1] < 0.75 * single[0]


def test_identical_to_run_experiment(swept):
    _, res = swept
    for result, b in zip(res.results, GRID["baseline"]):
        summary, ests = direct(b)
        assert result["metrics"] == sweep.headline_metrics(summary)
        assert result["config"] == json.loads(json.dumps(summary["config"]))
        # the headline numbers against the estimates themselves
        for key, e in ests.items():
            m = result["metrics"][str(key)]
            err, cov = e.err[e.valid][:, :2], e.err_cov[e.valid][:, :2, :2]
            sig = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
            assert m["estimates"] == int(e.valid.sum())
            assert math.isclose(m["rmse_xy"], np.sqrt(np.mean(np.sum(err ** 2, axis=1))),
                                rel_tol=1e-12)
            assert math.isclose(m["within_1sigma"], np.mean(np.abs(err) <= sig), rel_tol=1e-12)
            assert math.isclose(m["within_2sigma"], np.mean(np.abs(err) <= 2 * sig),
                                rel_tol=1e-12)


def test_rendered_cell_identical(local_ray, tmp_path):
    # a Ray worker renders with its own GL context, in one llvmpipe thread: same images,
    # same numbers as this process
    cfg = replace(BASE, modes=("rendered",), n_steps=5)
    res = sweep.run_sweep({"sigma_u2": [0.9]}, tmp_path, base=cfg, progress=False,
                          figures=False)
    summary, _ = run_experiment(cfg, progress=False, propagation=False)
    assert "rendered_calibrated/single" in summary["runs"]
    assert res.results[0]["metrics"] == sweep.headline_metrics(summary)


def test_resume_runs_nothing_twice(swept, local_ray):
    out, first = swept
    files = sorted((out / "cells").glob("*.json"))
    assert len(files) == 2
    mtimes = [f.stat().st_mtime_ns for f in files]
    table = (out / "table.csv").read_text()
    again = sweep.run_sweep(GRID, out, seeds=1, base=BASE, progress=False, figures=False)
    assert (again.ran, again.skipped) == (0, 2)
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    assert again.results == first.results and (out / "table.csv").read_text() == table
    # a half-written result is not a result: only that job runs again, to the same numbers
    files[1].write_text(files[1].read_text()[:100])
    third = sweep.run_sweep(GRID, out, seeds=1, base=BASE, progress=False, figures=False)
    assert (third.ran, third.skipped) == (1, 1)
    assert [r["wall_s"] for r in third.results] != [r["wall_s"] for r in first.results]

    def numbers(res):
        return [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s")} for r in res.results]
    assert numbers(third) == numbers(first) and (out / "table.csv").read_text() == table
    # another setting is another job, never an old result
    keys = {j.key for j in sweep.make_jobs(GRID, 1, BASE)}
    assert keys.isdisjoint(j.key for j in sweep.make_jobs(GRID, 1, replace(BASE, n_steps=5)))


def test_figures(swept):
    out, res = swept
    assert res.figures == [out / "sweep_baseline.png"]
    with Image.open(res.figures[0]) as im:
        assert im.format == "PNG" and im.width > 400 and im.height > 300


def test_camera_cells(local_ray, tmp_path):
    # a categorical parameter: cells by preset name, plotted at categorical positions
    names = ["ideal", "robot_qvga"]
    res = sweep.run_sweep({"camera": names}, tmp_path, base=replace(BASE, n_steps=5),
                          progress=False)
    assert [r["parameters"]["camera"] for r in res.results] == names
    assert [r["config"]["scene"]["camera"]["name"] for r in res.results] == names
    with open(tmp_path / "table.csv", newline="") as f:
        assert [r["camera"] for r in csv.DictReader(f)] == names
    assert res.figures == [tmp_path / "sweep_camera.png"]


def test_parameters_set_the_config():
    cfg = sweep.cell_config(BASE, {"baseline": 0.06, "sigma_u2": 0.5, "sigma_theta2_deg2": 12.25,
                                   "trials_scale": 0.2, "modes": "synthetic+rendered"}, seed=3)
    assert cfg.scene.baseline == 0.06 and cfg.sigma_u2 == 0.5 and cfg.seed == 3
    assert cfg.sigma_theta2 == SIGMA_THETA2_FIG3  # 12.25 deg^2 = (3.5 deg)^2
    assert cfg.trials_scale == 0.2 and cfg.modes == ("synthetic", "rendered")
    for name, model in PRESETS.items():
        assert sweep.cell_config(BASE, {"camera": name}, 0).scene.camera == model
    cells = sweep.make_grid({"baseline": ["0.03", 0.06], "sigma_u2": 0.9})
    assert cells == [{"baseline": 0.03, "sigma_u2": 0.9}, {"baseline": 0.06, "sigma_u2": 0.9}]
    assert len(sweep.make_jobs({"baseline": [0.03, 0.06]}, 3, BASE)) == 6


@pytest.mark.parametrize("grid, match", [
    ({"basline": [0.03]}, r"unknown sweep parameter 'basline'.*baseline, camera, sigma_u2"),
    ({"baseline": ["wide"]}, r"baseline: expected a number"),
    ({"baseline": [-0.03]}, r"SceneConfig\.baseline must be a positive"),
    ({"baseline": []}, r"baseline: no values"),
    ({"baseline": [0.03, 0.03]}, r"repeated"),
    ({"sigma_u2": [math.nan]}, r"finite"),
    ({"camera": ["no-such-preset"]}, r"camera"),
    ({"modes": ["synthetic+x"]}, r"modes"),
    ({"trials_scale": [1.5]}, r"scale"),
    ({}, r"grid is empty"),
])
def test_bad_parameters(grid, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        sweep.run_sweep(grid, tmp_path / "never", base=BASE, progress=False)
    assert not (tmp_path / "never").exists()  # checked before anything starts


@pytest.mark.parametrize("kwargs, match", [
    ({"seeds": 0}, "seeds"), ({"seeds": [1, 1]}, "seeds"), ({"num_cpus": 0}, "num_cpus"),
    ({"address": "auto", "num_cpus": 2}, "num_cpus"), ({"base": "paper"}, "ExperimentConfig"),
])
def test_bad_options(kwargs, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        sweep.run_sweep(GRID, tmp_path / "never", progress=False, **{"base": BASE, **kwargs})
    assert not (tmp_path / "never").exists()


def test_grid_files(tmp_path):
    (tmp_path / "g.json").write_text('{"baseline": [0.03, 0.06], "sigma_u2": [0.9]}')
    (tmp_path / "g.yaml").write_text("baseline: [0.03, 0.06]\nsigma_u2: [0.9]\n")
    cells = sweep.make_grid(sweep.load_grid(tmp_path / "g.json"))
    assert sweep.make_grid(sweep.load_grid(tmp_path / "g.yaml")) == cells
    assert len(cells) == 2
    (tmp_path / "g.txt").write_text("{}")
    with pytest.raises(ValueError, match=r"\.json"):
        sweep.load_grid(tmp_path / "g.txt")
    (tmp_path / "bad.json").write_text("{baseline")
    with pytest.raises(ValueError, match="not valid JSON"):
        sweep.load_grid(tmp_path / "bad.json")


def test_script_same_numbers_as_reproduce_paper(local_ray, tmp_path, capsys):
    script = load_script("sweep")
    common = ["--trials-scale", "0.1", "--modes", "synthetic"]
    assert script.main(["--param", "sigma_theta2_deg2=12.25,30", "--seeds", "1", "--quiet",
                        "--no-figures", "--out", str(tmp_path / "s")] + common) == 0
    with open(tmp_path / "s" / "table.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["sigma_theta2_deg2"]) for r in rows] == [12.25, 30.0]
    load_script("reproduce_paper").main(["--out", str(tmp_path / "r"), "--no-propagation",
                                         "--quiet", "--sigma-theta2-deg2", "30", "--seed-study", "0"]
                                        + common)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    (cell,) = (tmp_path / "s" / "cells").glob("sigma_theta2_deg2=30.0-*.json")
    assert json.loads(cell.read_text())["metrics"] == sweep.headline_metrics(summary)
    for run, ms in sweep.headline_metrics(summary).items():
        assert all(float(rows[1][f"{run}.{m}"]) == v for m, v in ms.items())
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        script.main(["--param", "focal=1,2", "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'focal'" in err and "sigma_theta2_deg2" in err


def test_script_help():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for word in ("--param", "--grid", "--seeds", "--address", "--num-cpus", "YAML",
                 "baseline", "camera", "sigma_u2", "sigma_theta2_deg2"):
        assert word in r.stdout
