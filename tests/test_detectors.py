"""The scene's own detector (scene.detector) and a user's detector end to end: through the
rendered sensor, the env (observation, info, reward, track) and the reproduction command."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sim  # noqa: F401  (registers the env, picks the GL backend)
from localization import single_landmark_pose
from localization.vision import Detection
from sim.config import SceneConfig
from sim.detectors import CheckedDetector, load_detector
from sim.scene import SoccerScene
from sim.sensors import RenderedStereoSensor

ROOT = Path(__file__).resolve().parents[1]
POSE, PAN = np.array([0.3, 0.1, np.pi]), 0.07


@pytest.fixture(scope="module")
def scene():
    with SoccerScene() as s:
        yield s


@pytest.fixture(scope="module")
def pair(scene):
    return scene.render_stereo(POSE, PAN, rng=np.random.default_rng(0))


def blind(left, right):
    return {}


class Shrunk:
    """A user's detector: the scene's own with every disparity scaled by ``k`` (the right
    image's u moved; a range bias of 1/k; picklable)."""

    def __init__(self, k):
        self.k = k
        self._scene = None

    def __call__(self, left, right):
        if self._scene is None:
            self._scene = SoccerScene()
        return {n: {"ul": d.ul, "vl": d.vl, "ur": d.ul - self.k * (d.ul - d.ur), "vr": d.vr}
                for n, d in self._scene.detector(left, right).items()}

    def __getstate__(self):
        return {"k": self.k, "_scene": None}


def test_scene_detector_is_the_good_estimate_of_the_readme(scene, pair):
    """scene.detector gives undistorted pixels with a (4, 4) cov: the README's one-landmark
    estimate lands within 3 cm of the truth; the bare detector on the distorted images
    without the rig is off by several cm (what the README used to do)."""
    from localization.vision import detect_landmarks

    dets = scene.detector(*pair)
    assert scene.detector is scene.detector and set(dets) <= set(scene.landmarks)
    assert dets and all(d.cov.shape == (4, 4) for d in dets.values())
    name, d = next(iter(dets.items()))
    xy = scene.landmarks[name].position[:2]

    def error(det):
        est = single_landmark_pose(scene.rig, det.ul, det.ur, POSE[2], xy, sigma_u2=0.9,
                                   sigma_theta2=np.radians(3.5) ** 2, pan=PAN)
        return float(np.hypot(*(est.mean[:2] - POSE[:2])))

    bare = detect_landmarks(*pair, scene.palette)[name]
    assert error(d) < 0.03 and error(bare) > error(d) + 0.02


def test_robocup_palette_is_the_detectors():
    """In the robocup world scene.palette is the calibrated colour table the detector uses,
    not the nominal colours (which report distractors)."""
    from sim.calibration import shipped_palette

    with SoccerScene(SceneConfig(world="robocup")) as s:
        assert s.palette is not s.nominal_palette
        assert np.array_equal(s.palette.lut, shipped_palette("robocup").lut)


def test_load_detector_refuses_what_names_nothing():
    assert load_detector(None) is None and load_detector("builtin") is None
    assert load_detector("os.path:join") is os.path.join
    for bad, what in [("no_such_module_xyz:f", "not found"), ("os:no_such_fn", "no attribute"),
                      ("os:sep", "not callable"), ("join", "module:function"),
                      (3, "callable")]:
        with pytest.raises(ValueError, match=what):
            load_detector(bad)
    with pytest.raises(ValueError, match="not found"):
        gym.make("sim:StereoSoccer-v0", detect="no_such_module_xyz:f")
    with pytest.raises(ValueError, match="synthetic"):
        gym.make("sim:StereoSoccer-v0", detect=blind, sensor="synthetic")


def test_checked_detector_refuses_unknown_names_and_bad_records(scene, pair):
    names = list(scene.landmarks)
    with pytest.raises(ValueError, match=str(names).replace("[", r"\[").replace("]", r"\]")):
        CheckedDetector(lambda l, r: {"goal": {"ul": 1, "vl": 1, "ur": 0, "vr": 1}}, scene)(*pair)
    with pytest.raises(TypeError, match="ul, vl, ur, vr"):
        CheckedDetector(lambda l, r: {names[0]: (1.0, 2.0)}, scene)(*pair)
    with pytest.raises(TypeError, match="ul, vl, ur, vr"):
        CheckedDetector(lambda l, r: {names[0]: {"ul": 1.0}}, scene)(*pair)
    with pytest.raises(TypeError, match="Mapping"):
        CheckedDetector(lambda l, r: [1, 2], scene)(*pair)
    with pytest.raises(ValueError, match="cov"):
        CheckedDetector(lambda l, r: {names[0]: {"ul": 9, "vl": 1, "ur": 1, "vr": 1,
                                                 "cov": np.eye(3)}}, scene)(*pair)


def test_a_detection_without_cov_gets_the_scene_noise_models(scene, pair):
    """A user's record without cov gets the shipped model's prediction for a sphere of the
    landmark's apparent size at its disparity: the same covariance the scene's detector
    reports; a given cov is kept."""
    own = scene.detector(*pair)
    name, d = next(iter(own.items()))
    user = CheckedDetector(lambda l, r: {name: {k: getattr(d, k) for k in
                                                ("ul", "vl", "ur", "vr")}}, scene)(*pair)
    u = user[name]
    assert isinstance(u, Detection) and u.cov.shape == (4, 4)
    # The sphere's geometric area pi (f r / Z)^2 at the record's disparity ...
    z = scene.rig.f * scene.rig.baseline / (d.ul - d.ur)
    assert u.area_left == round(np.pi * (scene.rig.f * 0.025 / z) ** 2)
    # ... is what the model predicts for, and that is near what the scene's detector
    # reports for its own blob (whose area counts the blurred rim too).
    model = scene.detector.noise_model
    np.testing.assert_allclose(u.cov, model.predict(u), rtol=1e-12)
    np.testing.assert_allclose(np.diag(u.cov), np.diag(d.cov), rtol=0.3)
    given = CheckedDetector(lambda l, r: {name: {"ul": d.ul, "vl": d.vl, "ur": d.ur,
                                                 "vr": d.vr, "cov": 2 * np.eye(4)}}, scene)
    np.testing.assert_array_equal(given(*pair)[name].cov, 2 * np.eye(4))


def test_rendered_sensor_runs_a_string_detector(scene):
    sensor = RenderedStereoSensor(scene, "tests.test_detectors:blind")
    reading = sensor.measure(POSE, PAN, np.random.default_rng(0))
    assert reading.detections == {} and reading.left is not None
    assert sensor.frame_corr == 0.0


@pytest.fixture(scope="module")
def episodes():
    """Five steps of the same seeded episode with the scene's, a blind and a biased
    detector (tracking on)."""
    out = {}
    for label, detect in (("builtin", None), ("blind", blind), ("biased", Shrunk(0.8))):
        env = gym.make("sim:StereoSoccer-v0", detect=detect, tracking=True)
        obs, info = env.reset(seed=3)
        infos, rewards = [info], []
        for _ in range(4):
            obs, r, *_, info = env.step(np.array([0.5, 0.0, 0.0], np.float32))
            infos.append(info)
            rewards.append(r)
        env.close()
        out[label] = (infos, rewards)
    return out


def test_blind_detector_gives_no_estimate(episodes):
    infos, rewards = episodes["blind"]
    assert all(i["estimate_method"] == "none" and not i["detections"] for i in infos)
    assert not any(i["track_initialized"] for i in infos)
    assert all(np.isnan(i["estimate_mean"]).all() for i in infos)
    assert max(rewards) < min(episodes["builtin"][1])  # no estimate: the worst reward


def test_biased_detector_moves_the_estimate(episodes):
    """Same episode (same truth, same noise), every disparity 20 % short (the range 25 %
    long): the fix moves by more than 5 cm and is worse than the scene's own."""
    base, bias = episodes["builtin"][0], episodes["biased"][0]
    for b, s in zip(base, bias):
        assert np.array_equal(b["pose"], s["pose"])
        assert b["estimate_method"] != "none" and s["estimate_method"] != "none"
        moved = np.hypot(*(s["estimate_mean"][:2] - b["estimate_mean"][:2]))
        assert moved > 0.05 and s["position_error"] > b["position_error"]
    assert all(i["detections"] for i in bias)


def test_reproduce_writes_a_report_from_a_user_detector(tmp_path):
    """stereo-soccer reproduce --detector pkg.mod:fn: the rendered runs use it (a blind one
    gives no rendered estimates) and the report names it."""
    (tmp_path / "mydet.py").write_text(textwrap.dedent("""
        def blind(left, right):
            return {}
    """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "sim", "reproduce", "--out", str(out),
                        "--modes", "rendered", "--trials-scale", "0.04", "--steps", "3",
                        "--no-propagation", "--seed-study", "0", "--quiet",
                        "--detector", "mydet:blind"], capture_output=True, text=True,
                       env=env, timeout=240, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["detect"] == "mydet:blind"
    rendered = {k: v for k, v in summary["runs"].items() if k.startswith("rendered/")}
    assert rendered and all(v["all"]["estimates"] == 0 for k, v in rendered.items()
                            if k.endswith(("/single", "/two")))
    assert "mydet:blind" in (out / "report.md").read_text()
    r = subprocess.run([sys.executable, "-m", "sim", "reproduce", "--out", str(tmp_path / "x"),
                        "--detector", "mydet:nothing"], capture_output=True, text=True,
                       env=env, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and "no attribute 'nothing'" in r.stderr
    assert not (tmp_path / "x").exists()


def test_async_vector_env_workers_run_the_users_detector():
    """detect= as a string reaches gymnasium's async workers (each imports it): a blind
    detector there gives no estimate in any env."""
    envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async",
                        detect="tests.test_detectors:blind", camera="ideal")
    try:
        _, info = envs.reset(seed=0)
        assert list(info["estimate_method"]) == ["none", "none"]
        _, _, _, _, info = envs.step(np.zeros((2, 3), np.float32))
        assert list(info["estimate_method"]) == ["none", "none"]
    finally:
        envs.close()


def test_evaluate_command_refuses_a_detector_that_names_nothing(tmp_path, capsys):
    from sim.cli.evaluate import main

    with pytest.raises(SystemExit) as exc:
        main(["--detector", "os:no_such_fn", "--out", str(tmp_path / "cards")])
    assert exc.value.code == 2 and "no attribute 'no_such_fn'" in capsys.readouterr().err
    assert not (tmp_path / "cards").exists()
