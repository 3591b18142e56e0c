"""The installed distribution: a wheel of this checkout, installed into a fresh virtual
environment outside it, carries the MJCF assets and renders and runs the env from any
working directory.

The dependencies are not reinstalled: a ``.pth`` file in the new environment lists the
running interpreter's import directories (its site-packages), less any inside the checkout.
A ``.pth`` path line only appends the directory to ``sys.path``; it does not execute that
directory's own ``.pth`` files, so an editable install of this project in the running
environment (its import finder) does not leak into the new one, and the ``sim`` the new
environment imports is the wheel's.
"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: What the distribution is built from (pyproject.toml, setup.py's packages, the readme).
DIST_SOURCES = ("pyproject.toml", "setup.py", "README.md", "assets", "localization", "sim")


def _setuptools_builds_wheels() -> bool:
    """The running environment can build the wheel itself (no isolated build, no index):
    setuptools >= 70.1 has bdist_wheel built in, an older one needs the wheel package."""
    if importlib.util.find_spec("setuptools") is None:
        return False
    import setuptools
    major, minor = (int(p) for p in setuptools.__version__.split(".")[:2])
    return (major, minor) >= (70, 1) or importlib.util.find_spec("wheel") is not None


def _run(cmd, cwd, env=None, timeout=120):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=timeout)
    shown = " ".join(str(c) for c in cmd)
    assert p.returncode == 0, f"{shown[:300]} failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    return p.stdout


def _clean_env(**extra):
    """This process's environment without what would point Python at the checkout."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONSAFEPATH")}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", **extra)
    return env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel of the checkout, built from a copy (so nothing is written into the checkout)."""
    src = tmp_path_factory.mktemp("src")
    for name in DIST_SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(REPO / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    offline = ["--no-build-isolation", "--no-index"] if _setuptools_builds_wheels() else []
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *offline, "-w", out, src],
         cwd=out, env=_clean_env(), timeout=300)
    (whl,) = out.glob("*.whl")
    return whl


@pytest.fixture(scope="module")
def fresh_venv(wheel, tmp_path_factory) -> Path:
    """A new virtual environment outside the checkout with the wheel installed (no deps)."""
    root = tmp_path_factory.mktemp("install")
    env_dir = root / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps",
          "--no-index", wheel], cwd=root, env=_clean_env())
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                     cwd=root).strip())
    # Every import directory of the running interpreter (a venv inside the checkout too, as
    # the README makes one), except those holding this project's source packages.
    deps = [p for p in sys.path
            if p and Path(p).is_dir() and Path(p).resolve() != REPO
            and not any((Path(p) / pkg / "__init__.py").exists() for pkg in ("sim", "localization"))]
    (site / "_running_env_deps.pth").write_text("\n".join(deps) + "\n")
    return env_dir


def test_checkout_finds_its_own_assets(tmp_path):
    """From a source tree the assets are the repository's assets/ beside sim/; a tree that
    lacks them gets a FileNotFoundError that names both places it looked."""
    from sim._assets import assets_dir
    assert assets_dir() == REPO / "assets"
    for name in ("sim", "localization"):
        shutil.copytree(REPO / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    code = ("import sim._assets\n"
            "try:\n    sim._assets.assets_dir()\nexcept FileNotFoundError as err:\n"
            "    print('refused:', err)\n")
    out = _run([sys.executable, "-c", code], cwd=tmp_path, env=_clean_env(), timeout=60)
    assert out.startswith("refused: MuJoCo assets not found")
    assert str(tmp_path / "sim" / "assets") in out and str(tmp_path / "assets") in out


def test_wheel_carries_the_assets_byte_for_byte(wheel):
    shipped = {}
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            if name.startswith("sim/assets/"):
                shipped[name.removeprefix("sim/assets/")] = z.read(name)
    source = {p.relative_to(REPO / "assets").as_posix(): p.read_bytes()
              for p in (REPO / "assets").rglob("*") if p.is_file()}
    assert "scene.xml" in source and "overview.png" in source
    assert shipped == source


_INSTALLED_CHECK = textwrap.dedent("""
    import json, sys
    import numpy as np
    import gymnasium as gym
    import sim, sim.scene
    from localization.vision import detect_landmarks

    pose = [0.0, 0.0, 0.0]
    scene = sim.SoccerScene()
    left, right = scene.render_stereo(pose)
    truth = {n: uv for n, uv in scene.true_pixels(pose).items() if np.all(np.isfinite(uv))}
    dets = detect_landmarks(left, right, scene.palette, rig=scene.rig)  # undistorted
    errors = {n: float(np.max(np.abs(np.array([d.ul, d.vl, d.ur, d.vr]) - truth[n])))
              for n, d in dets.items()}
    scene.close()

    env = gym.make("sim:StereoSoccer-v0")
    obs, info = env.reset(seed=0)
    obs2, reward, terminated, truncated, info2 = env.step(np.zeros(3))
    env.close()
    print(json.dumps({
        "sim": sim.__file__, "localization": sys.modules["localization"].__file__,
        "assets": str(sim.scene.assets_dir()),
        "finders": [repr(f) for f in sys.meta_path],
        "shape": list(left.shape), "dtype": str(left.dtype), "std": float(left.std()),
        "truth": sorted(truth), "detected": sorted(dets), "errors": errors,
        "obs": sorted(obs), "left_obs": list(obs2["left"].shape),
        "reward": float(reward), "done": [bool(terminated), bool(truncated)],
    }))
""")


def test_installed_wheel_renders_and_runs_the_env_outside_the_checkout(fresh_venv):
    cwd = fresh_venv.parent
    out = _run([fresh_venv / "bin" / "python", "-c", _INSTALLED_CHECK], cwd=cwd,
               env=_clean_env())
    r = json.loads(out.strip().splitlines()[-1])
    for key in ("sim", "localization", "assets"):
        assert Path(r[key]).resolve().is_relative_to(fresh_venv.resolve()), (key, r[key])
        assert not Path(r[key]).resolve().is_relative_to(REPO), (key, r[key])
    assert not any("editable" in f.lower() for f in r["finders"]), r["finders"]
    # The picture is the scene the assets describe: the landmarks in view are detected
    # where the rig projects them.
    assert r["shape"] == [240, 320, 3] and r["dtype"] == "uint8" and r["std"] > 5
    assert len(r["truth"]) >= 2 and r["detected"] == r["truth"]
    assert max(r["errors"].values()) < 0.5, r["errors"]
    assert r["obs"] == ["heading", "left", "pan", "right"] and r["left_obs"] == [240, 320, 3]
    assert r["done"] == [False, False]


_ZIPPED_CHECK = textwrap.dedent("""
    import json
    import mujoco
    import sim, sim._assets
    try:
        sim._assets.assets_dir()
        refused = ""
    except FileNotFoundError as err:
        refused = str(err)
    with sim._assets.assets_path() as folder:
        model = mujoco.MjSpec.from_file(str(folder / "scene.xml")).compile()
        names = [model.camera(i).name for i in range(model.ncam)]
        files = sorted(p.name for p in folder.iterdir())
    print(json.dumps({"sim": sim.__file__, "refused": refused, "cameras": names,
                      "files": files, "folder": str(folder), "gone": not folder.exists()}))
""")


def test_zipped_wheel_extracts_the_assets_for_mujoco(wheel, fresh_venv):
    """Imported straight from the wheel (a zip), the assets are no files on disk:
    ``assets_dir`` says so, ``assets_path`` extracts a copy that MuJoCo loads."""
    out = _run([fresh_venv / "bin" / "python", "-c", _ZIPPED_CHECK], cwd=fresh_venv.parent,
               env=_clean_env(PYTHONPATH=str(wheel)))
    r = json.loads(out.strip().splitlines()[-1])
    assert r["sim"].startswith(str(wheel)), r["sim"]
    assert "zipped" in r["refused"] and "assets_path" in r["refused"]
    assert {"cam_left", "cam_right"} <= set(r["cameras"])
    assert r["files"] == sorted(p.name for p in (REPO / "assets").iterdir())
    assert r["gone"], "the extracted copy outlives its with-block"


_EVERY_MODULE = textwrap.dedent("""
    import json, pkgutil, importlib
    import sim, localization
    names = []
    for pkg in (sim, localization):
        names.append(pkg.__name__)
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name == "sim.__main__":
                continue  # runs the command line; the tests below run it as a command
            importlib.import_module(info.name)
            names.append(info.name)
    print(json.dumps({"modules": names, "files": {n: importlib.import_module(n).__file__
                                                  for n in names}}))
""")


def _source_modules() -> set[str]:
    """Every module of the checkout's sim and localization, from the files themselves."""
    out = set()
    for pkg in ("sim", "localization"):
        for path in (REPO / pkg).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out.add(".".join(parts))
    return out - {"sim.__main__"}


def test_installed_wheel_imports_every_module(fresh_venv):
    """Every module of sim and localization (walked, not listed) imports from the wheel,
    and they are exactly the checkout's modules: no subpackage is left out."""
    out = _run([fresh_venv / "bin" / "python", "-c", _EVERY_MODULE], cwd=fresh_venv.parent,
               env=_clean_env(), timeout=300)
    r = json.loads(out.strip().splitlines()[-1])
    assert set(r["modules"]) == _source_modules()
    assert {"sim.experiment.run", "sim.cli.reproduce", "sim.detectors"} <= set(r["modules"])
    for name, file in r["files"].items():
        assert Path(file).resolve().is_relative_to(fresh_venv.resolve()), (name, file)


def test_installed_command_runs_from_another_directory(fresh_venv, tmp_path):
    """The installed stereo-soccer (and python -m sim) lists its subcommands, each answers
    --help, and a tiny reproduction (sim.experiment from the wheel) writes its report."""
    bin_dir = fresh_venv / "bin"
    env = _clean_env(PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    listing = _run(["stereo-soccer", "--help"], cwd=tmp_path, env=env)
    from sim.cli import COMMANDS
    for name in ("reproduce", "evaluate", "video", "picture", "sweep", "benchmark",
                 "fit-noise", "calibrate-palette"):
        assert name in COMMANDS and f"  {name} " in listing, (name, listing)
    assert _run([bin_dir / "python", "-m", "sim", "--help"], cwd=tmp_path, env=env) == listing
    for name in ("reproduce", "evaluate"):
        page = _run(["stereo-soccer", name, "--help"], cwd=tmp_path, env=env)
        assert page.startswith(f"usage: stereo-soccer {name}")
    _run(["stereo-soccer", "reproduce", "--out", tmp_path / "r", "--modes", "synthetic",
          "--trials-scale", "0.04", "--steps", "3", "--no-propagation", "--seed-study", "0",
          "--quiet"], cwd=tmp_path, env=env, timeout=240)
    assert "Reproduction of Bais" in (tmp_path / "r" / "report.md").read_text()
