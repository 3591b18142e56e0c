"""The synthetic sensor matched to the rendered camera (``synthetic_noise="camera"``): its draws
against the model's own definition, its random stream, and the envs that use it."""
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import sim  # noqa: F401  (registers the env)
from localization.globalfix import global_fix, global_fix_batch
from localization.vision import Detection
from sim.config import SceneConfig
from sim.env import EnvConfig, StereoSoccerEnv
from sim.sensors import GaussianPixelNoise, SyntheticStereoSensor
from sim.synthetic_noise import (CameraPixelNoise, SyntheticNoiseModel, landmark_depth,
                                 make_corruptor, predict_cov, shipped_synthetic_model,
                                 synthetic_noise_path)
from sim.vector import StereoSoccerVectorEnv

SC = SceneConfig()
RIG = SC.make_rig()


@pytest.fixture(scope="module")
def model():
    m = shipped_synthetic_model("robot_qvga")
    assert m is not None and m.camera == "robot_qvga"
    return m


def _uv(depth, u=159.5, v=119.5):
    """Exact ``(u_l, v_l, u_r, v_r)`` of a point at ``depth`` (m) seen at ``(u, v)`` left."""
    d = RIG.f * RIG.baseline / depth
    return np.array([u, v, u - d, v])


def _hand_model(base, **kw):
    """The shipped model with some fields replaced (a known truth for the draws)."""
    d = base.to_dict()
    d["detect_prob"] = np.ones(np.shape(base.detect_prob)).tolist()  # no dropouts
    d.update(kw)
    return SyntheticNoiseModel.from_dict(d)


def _draw(noise, uv, steps, rows, rng, seen=True):
    """``(steps, rows, 4)`` errors of one landmark at ``uv`` for ``rows`` robots."""
    true = np.broadcast_to(uv, (rows, 1, 4)).copy()
    mask = np.full((rows, 1), seen)
    out, covs = [], []
    for _ in range(steps):
        m, c = noise.draw(true, mask, rng)
        out.append(m[:, 0] - true[:, 0])
        covs.append(c[:, 0])
    return np.array(out), np.array(covs)


def test_vectorised_prediction_is_the_detectors_model(model):
    """``predict_cov`` equals ``PixelNoiseModel.predict`` of the same blob, across the image."""
    pm = model.pixel_noise
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, 319, 40), rng.uniform(0, 239, 40)])
    d = rng.uniform(2, 12, 40)
    uv = np.column_stack([uv[:, 0], uv[:, 1], uv[:, 0] - d, uv[:, 1] + rng.normal(0, .1, 40)])
    r = rng.uniform(2, 12, 40)
    got = predict_cov(pm, uv, r)
    for k in range(40):
        a = math.pi * r[k] ** 2
        det = Detection(*uv[k], a, a)
        np.testing.assert_allclose(got[k], pm.predict(det), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("depth", [0.6, 1.6])
def test_error_variance_is_the_models(model, depth):
    """Monte Carlo of 20000 robots' errors at one range: the disparity, bearing and v variances
    are ``error_cov``'s (the predicted covariance times the range bin's scales), within
    3.5 sampling sigmas; the reported cov is the unscaled prediction."""
    model = _hand_model(model)
    noise = CameraPixelNoise(model, RIG, [0.05])
    uv = _uv(depth, u=230.0)
    err, covs = _draw(noise, uv, 1, 20000, np.random.default_rng(1))
    err = err[0]
    C = model.error_cov(RIG, uv, 0.05)
    for w in ([1, 0, -1, 0], [0.5, 0, 0.5, 0], [0, 1, 0, 0]):
        w = np.array(w, float)
        want = w @ C @ w
        got = np.mean((err @ w) ** 2)
        assert abs(got / want - 1) < 3.5 * math.sqrt(2 / len(err)), (w, got, want)
    r = model.radius_px(RIG, landmark_depth(RIG, uv), 0.05)
    np.testing.assert_allclose(covs[0, 0], predict_cov(model.pixel_noise, uv, r), rtol=1e-12)
    assert not np.allclose(C, covs[0, 0], rtol=0.02)  # the scales are not all 1


def test_errors_are_correlated_in_time_as_fitted(model):
    """The whitened errors' lag-k correlation is ``rho phi^(k-1)`` (lags 1, 2, 5; 400 robots x
    60 steps, pooled), and the states start afresh at ``reset``."""
    model = _hand_model(model)
    noise = CameraPixelNoise(model, RIG, [0.05])
    uv = _uv(1.0)
    err, _ = _draw(noise, uv, 60, 400, np.random.default_rng(2))
    L = np.linalg.cholesky(model.error_cov(RIG, uv, 0.05))
    z = np.linalg.solve(L, err[..., None])[..., 0]  # (steps, rows, 4)
    for lag in (1, 2, 5):
        a, b = z[lag:], z[:-lag]
        c = np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b))
        n_eff = a.size / ((1 + model.phi) / (1 - model.phi))
        assert abs(c - model.correlation(lag)) < 4 / math.sqrt(n_eff), (lag, c)
    assert 0.4 < model.rho < 0.8 and model.rho <= model.phi < 1
    assert noise._started.all()
    noise.reset()
    assert noise._started is None
    noise._ensure(3)
    noise.reset([1], 3)
    assert noise._started.tolist() == [False, False, False]


def test_dropouts_follow_range_and_border(model):
    """The detection rate of many robots is ``detect_prob`` of the landmark's range and border
    clearance (a hand-set table: 0.9 near, 0.3 far, 0.1 cut by the border), and a miss is
    followed by a miss more often than the rate says (the copula's correlation)."""
    nb, ne = len(model.range_edges) - 1, len(model.clearance_edges) - 1
    table = np.full((nb, ne), 0.9)
    table[np.searchsorted(model.range_edges, 2.2) - 1] = 0.3
    table[:, 0] = 0.1
    m = _hand_model(model, detect_prob=table.tolist(), drop_rho=0.8)
    rng = np.random.default_rng(3)
    for depth, u, want in ((0.8, 159.5, 0.9), (2.2, 159.5, 0.3), (0.8, 1.0, 0.1)):
        noise = CameraPixelNoise(m, RIG, [0.05])
        err, _ = _draw(noise, _uv(depth, u=u), 20, 1000, rng)
        det = np.isfinite(err[..., 0])
        assert abs(det.mean() - want) < 4 * math.sqrt(want * (1 - want) / det.size * 5), \
            (depth, u, det.mean())
        miss_after_miss = (~det[1:] & ~det[:-1]).sum() / (~det[:-1]).sum()
        assert miss_after_miss > (1 - want) + 0.05
    # Unseen landmarks are never reported, whatever the table says.
    noise = CameraPixelNoise(m, RIG, [0.05])
    err, covs = _draw(noise, _uv(0.8), 3, 50, rng, seen=False)
    assert np.isnan(err).all() and np.isnan(covs).all()


def test_same_seed_same_draws_and_a_fixed_number_of_normals(model):
    """Same seed -> identical draws; a step draws ``(n, L, 9)`` normals whatever is in view, so
    the generator is left in the same state with everything seen or nothing."""
    true = np.broadcast_to(_uv(1.0), (6, 3, 4)).copy()
    out = []
    for seen in (np.ones((6, 3), bool), np.zeros((6, 3), bool), np.ones((6, 3), bool)):
        rng = np.random.default_rng(11)
        noise = CameraPixelNoise(model, RIG, [0.05] * 3)
        m, _ = noise.draw(true, seen, rng)
        out.append((m, rng.standard_normal()))
    np.testing.assert_array_equal(out[0][0], out[2][0])
    assert out[0][1] == out[1][1] == out[2][1]
    ref = np.random.default_rng(11)
    ref.standard_normal((6, 3, 9))
    assert ref.standard_normal() == out[0][1]


def test_paper_mode_is_the_paper_sensor():
    """``synthetic_noise="paper"``: the same corruptor, detections and estimates as the sensor
    built from ``sigma_u2`` alone (the env before the camera model existed)."""
    assert isinstance(make_corruptor("paper", SC, sigma_u2=0.5), GaussianPixelNoise)
    env = StereoSoccerEnv(sensor="synthetic", obs_mode="features", tracking=True,
                          synthetic_noise="paper", sigma_u2=0.5)
    old = SyntheticStereoSensor(env.rig, SC.landmarks, 0.5, env.config.border_margin_px)
    ref = StereoSoccerEnv(sensor=old, obs_mode="features", tracking=True, sigma_u2=0.5)
    assert env.sensor.noise == old.noise
    a, b = env.reset(seed=4)[1], ref.reset(seed=4)[1]
    actions = np.random.default_rng(4).uniform(-1, 1, (40, 3)) * [1, 0.3, 0.2]
    n_det = 0
    for act in actions:
        a, b = env.step(act)[4], ref.step(act)[4]
        assert a["detections"] == b["detections"]
        n_det += len(a["detections"])
        for key in ("estimate_mean", "estimate_cov", "track_mean", "track_cov"):
            np.testing.assert_array_equal(a[key], b[key])
    assert n_det > 20


def test_bad_values_name_the_valid_ones():
    for bad in ("Camera", "gauss", None, 3):
        with pytest.raises(ValueError, match="'camera', 'paper'"):
            EnvConfig(synthetic_noise=bad)
        with pytest.raises(ValueError, match="'camera', 'paper'"):
            make_corruptor(bad, SC)
    with pytest.raises(ValueError, match="synthetic_noise"):
        gym.make("sim:StereoSoccer-v0", sensor="synthetic", synthetic_noise="rendered")
    with pytest.raises(ValueError, match="not a synthetic noise model"):
        SyntheticNoiseModel.from_dict({"format": "pixel_noise_model/7"})
    with pytest.raises(ValueError, match="no synthetic noise model"):
        SyntheticNoiseModel.load(synthetic_noise_path("robot_qvga").with_name("nope.json"))


def test_fallbacks_warn():
    """Another world: the plain model with a warning; a camera without a model: paper."""
    with pytest.warns(UserWarning, match="plain world"):
        noise = make_corruptor("camera", SceneConfig(world="robocup"))
    assert isinstance(noise, CameraPixelNoise)
    from dataclasses import replace
    cam = replace(SC.camera, name="my_camera")
    with pytest.warns(UserWarning, match="no synthetic noise model shipped"):
        noise = make_corruptor("camera", SceneConfig(camera=cam), sigma_u2=0.7)
    assert noise == GaussianPixelNoise(0.7)


def test_model_file_round_trip(model, tmp_path):
    model.save(tmp_path / "m.json")
    back = SyntheticNoiseModel.load(tmp_path / "m.json")
    assert back == model
    assert model.fitted_on["camera"]["name"] == "robot_qvga"


def test_env_uses_the_camera_model_by_default():
    """The default synthetic env draws the camera model: per-detection covariances (not
    ``sigma_u2 I``), the states start afresh at every reset, the same seed repeats."""
    runs = []
    for _ in range(2):
        env = gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features",
                       tracking=True)
        u = env.unwrapped
        assert u.config.synthetic_noise == "camera" and isinstance(u.sensor.noise,
                                                                   CameraPixelNoise)
        _, info = env.reset(seed=2)
        rows = [info]
        for _ in range(30):
            rows.append(env.step(np.array([0.3, 0.2, 0.1]))[4])
        assert u.sensor.noise._started.all()
        env.reset(seed=3)
        runs.append(rows)
    covs = [d.cov for r in runs[0] for d in r["detections"].values()]
    assert covs and all(c.shape == (4, 4) and c[0, 0] < 0.2 for c in covs)
    for a, b in zip(*runs):
        assert a["detections"] == b["detections"]
        np.testing.assert_array_equal(a["track_mean"], b["track_mean"])


def test_native_vector_env_keeps_a_state_per_robot(model):
    """``synthetic_noise=`` reaches the native vector env: its sensor is the camera model with
    one state per robot, a masked reset restarts only those robots' states, and its fixes
    propagate the detections' own covariances (equal to the single fix's rule with
    ``pixel_noise="detection"``); ``"paper"`` still works."""
    envs = StereoSoccerVectorEnv(8, sensor="synthetic", obs_mode="features",
                                 synthetic_noise="camera", max_episode_steps=50,
                                 autoreset_mode=AutoresetMode.DISABLED)
    noise = envs.sensor.noise
    assert isinstance(noise, CameraPixelNoise)
    envs.reset(seed=0)
    for _ in range(5):
        envs.step(np.tile([0.2, 0.1, 0.05], (8, 1)))
    assert noise._started.shape == (8,) and noise._started.all()
    mask = np.zeros(8, bool)
    mask[[2, 5]] = True
    s_before = noise._s.copy()
    envs.reset(options={"reset_mask": mask})
    # The reset robots' states are fresh draws; the others' are untouched.
    np.testing.assert_array_equal(noise._s[~mask], s_before[~mask])
    assert not np.allclose(noise._s[mask], s_before[mask])
    paper = StereoSoccerVectorEnv(4, sensor="synthetic", obs_mode="features",
                                  synthetic_noise="paper")
    assert isinstance(paper.sensor.noise, GaussianPixelNoise)
    paper.reset(seed=0)
    paper.step(np.zeros((4, 3)))


def test_batch_fix_with_detection_covariances_is_the_single_fix(model):
    """``global_fix_batch(pixel_cov=)`` gives ``global_fix``'s first-order fix of the same
    detections with their own covariances (singles and pairs)."""
    sensor = SyntheticStereoSensor.from_config(SC, "camera")
    names = [lm.name for lm in SC.landmarks]
    lm_xy = SC.landmark_positions()[:, :2]
    rng = np.random.default_rng(5)
    env = StereoSoccerEnv(sensor="synthetic", obs_mode="features")
    poses, pans = [], []
    for _ in range(60):
        pose, pan = env.task.initial_state(env.robot, lm_xy, rng)
        poses.append(pose + [0, 0, rng.uniform(-0.4, 0.4)]), pans.append(pan)
    poses, pans = np.array(poses), np.array(pans)
    _, meas, cov = sensor.observe(poses, pans, rng, return_cov=True)
    heading = poses[:, 2]
    pc = np.nan_to_num(cov[..., [0, 2], :][..., [0, 2]], nan=1.0)
    mean, fcov, method, _ = global_fix_batch(RIG, meas, lm_xy, heading, pans, sigma_u2=0.9,
                                             sigma_theta2=0.01, pixel_cov=pc)
    n_two = 0
    for k in range(len(poses)):
        dets = {names[i]: Detection(*meas[k, i], 50, 50, cov=cov[k, i])
                for i in range(len(names)) if np.isfinite(meas[k, i, 0])}
        ref = global_fix(RIG, dets, dict(zip(names, lm_xy)), heading[k], pans[k],
                         sigma_u2=0.9, sigma_theta2=0.01)
        np.testing.assert_allclose(mean[k], ref.mean, rtol=1e-9, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(fcov[k], ref.cov, rtol=1e-9, atol=1e-15, equal_nan=True)
        n_two += ref.method == "two"
    assert n_two >= 3


def test_fit_recovers_the_model_it_is_given(model):
    """Fitted on episodes of the ``"camera"`` sensor itself (the known truth), the fit gives
    back its area scale, its error scales where the data are, its time correlation and its
    border step."""
    from sim.synthetic_fit import collect_episodes, fit_synthetic_model

    data = collect_episodes(range(24), 80, sensor="synthetic", synthetic_noise="camera")
    fit = fit_synthetic_model(data, model.pixel_noise, camera="robot_qvga")
    assert fit.area_scale == pytest.approx(model.area_scale, rel=0.03)
    n = np.array(fit.fitted_on["detections_per_range_bin"])
    for key in ("scale_d", "scale_m"):
        for j in np.flatnonzero(n > 200):
            assert getattr(fit, key)[j] == pytest.approx(getattr(model, key)[j], rel=0.3), key
    assert fit.correlation(1) == pytest.approx(model.correlation(1), abs=0.08)
    assert fit.correlation(5) == pytest.approx(model.correlation(5), abs=0.1)
    p, q = np.array(fit.detect_prob), np.array(model.detect_prob)
    cells = np.array(fit.fitted_on["landmark_steps_per_cell"]) > 150
    assert np.abs(p - q)[cells].max() < 0.1
    assert p[0, 0] < 0.1 and p[1, -1] > 0.95  # cut by the border / well inside, near
