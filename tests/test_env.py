"""StereoSoccer-v0: API conformance, determinism, kinematics, pipeline choice, consistency."""
import math
import pickle
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401  (registers StereoSoccer-v0)
from localization import PoseEstimate, StereoRig, single_landmark_pose, wrap_angle
from localization.metrics import chi2_gate, gate_coverage, nees
from localization.vision import Detection
from sim.config import SceneConfig
from localization.constants import SIGMA_THETA2_TEXT
from localization.visibility import visible
from localization.pipeline import LocalizationPipeline
from sim.env import EnvConfig, StereoSoccerEnv
from sim.robot import KinematicRobot, RobotState
from sim.tasks import ActiveLocalizationTask, Task

ENV_ID = "sim:StereoSoccer-v0"


def make(**kw):
    kw.setdefault("max_episode_steps", 10**6)
    return gym.make(ENV_ID, **kw)


def aim_policy(env, info, rng):
    """Random speed; the head (and, when the pan saturates, the base) turns toward the
    nearest landmark, so that most steps see one."""
    e = env.unwrapped
    x, y, th = info["pose"]
    d = e._landmark_xy - [x, y]
    tgt = d[np.argmin(np.hypot(d[:, 0], d[:, 1]))]
    want = float(wrap_angle(math.atan2(tgt[1], tgt[0]) - th))
    lim = 0.8 * e.robot.pan_limit
    turn = rng.uniform(-1, 1) if abs(want) < lim else math.copysign(1.0, want)
    a2 = np.clip((np.clip(want, -lim, lim) - info["pan"]) / (e.config.max_pan_rate * e.config.dt),
                 -1, 1)
    return np.array([rng.uniform(-1, 1), turn, a2], np.float32)


def fix_range(env, info):
    """Largest distance (m) from the true robot position to a landmark the estimate used."""
    e = env.unwrapped
    idx = [e.landmark_names.index(n) for n in info["estimate_landmarks"]]
    return float(np.hypot(*(e._landmark_xy[idx] - info["pose"][:2]).T).max())


def position_nees(means, covs, truths):
    est = PoseEstimate(np.array(means), np.array(covs), np.ones(len(means), bool))
    return nees(est, np.array(truths), dims=(0, 1))


# --- API ----------------------------------------------------------------------------------
@pytest.mark.parametrize("sensor,obs_mode", [("synthetic", "features"), ("rendered", "stereo")])
def test_check_env_passes(sensor, obs_mode):
    env = gym.make(ENV_ID, sensor=sensor, obs_mode=obs_mode, max_episode_steps=5,
                   render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped)
    env.close()


def test_spaces_follow_config_and_render_frame():
    scene = SceneConfig(width=160, height=120)
    env = make(scene=scene, render_mode="rgb_array", control_hz=8.0)
    sp = env.observation_space
    assert sp["left"].shape == sp["right"].shape == (120, 160, 3)
    assert sp["pan"].high[0] == pytest.approx(math.radians(scene.pan_limit_deg))
    assert env.action_space == gym.spaces.Box(-1, 1, (3,), np.float32)
    assert env.metadata["render_fps"] == 8.0
    obs, _ = env.reset(seed=0)
    assert obs["left"].shape == (120, 160, 3) and obs in sp
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0
    assert frame.shape[0] > 120 and frame.shape[1] > 2 * 160  # + top-down and text
    env.close()
    feat = make(sensor="synthetic", obs_mode="features")
    assert feat.observation_space["features"].shape == (4, 4)
    assert feat.observation_space["visible"].n == 4
    feat.close()


def test_config_keywords_and_bad_arguments():
    env = StereoSoccerEnv(config=EnvConfig(max_speed=0.2), sigma_theta2=SIGMA_THETA2_TEXT,
                          sensor="synthetic", obs_mode="features")
    assert env.config.max_speed == 0.2 and env.config.sigma_theta2 == pytest.approx(math.pi / 20)
    assert EnvConfig().sigma_theta2 == pytest.approx(math.radians(3.5) ** 2)
    for kw, name in [(dict(sensor="lidar"), "sensor"), (dict(obs_mode="rgb"), "obs_mode"),
                     (dict(control_hz=0.0), "control_hz"), (dict(sigma_u2=-1.0), "sigma_u2"),
                     (dict(max_episode_steps=1), "max_episode_steps")]:
        with pytest.raises(ValueError, match=name):
            StereoSoccerEnv(**kw)
    with pytest.raises(ValueError, match="render_mode"):
        StereoSoccerEnv(render_mode="human")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="unknown"):
        env.reset(options={"speed": 1.0})


def test_keywords_come_from_the_configs_once():
    # Every EnvConfig and SceneConfig field is a keyword; nothing else is.
    env = StereoSoccerEnv(sensor="synthetic", obs_mode="features", baseline=0.06,
                          border_margin_px=5.0)
    assert env.config.scene.baseline == 0.06 and env.rig.baseline == 0.06
    assert env.config.border_margin_px == 5.0 and env.sensor.border_margin_px == 5.0
    cam = gym.make(ENV_ID, camera="low_light").unwrapped  # a scene field, by preset name
    assert cam.config.scene.camera.name == "low_light"
    assert cam.rig.dist_coeffs == cam.config.scene.camera.dist_coeffs  # one rig, distortion in it
    with pytest.raises(ValueError, match="unknown camera preset"):
        StereoSoccerEnv(camera="fisheye")
    with pytest.raises(ValueError, match="unknown keyword 'sigma_uu2'") as err:
        StereoSoccerEnv(sigma_uu2=0.5)
    for field_name in ("sigma_u2", "tracking", "baseline"):  # env and scene fields listed
        assert field_name in str(err.value)
    with pytest.warns(DeprecationWarning, match="pixel_var= is now sigma_u2="):
        old = StereoSoccerEnv(sensor="synthetic", obs_mode="features", pixel_var=0.5)
    assert old.config.sigma_u2 == 0.5
    with pytest.raises(ValueError, match="sensor object"):
        StereoSoccerEnv(sensor="custom")
    with pytest.raises(ValueError, match="sensor must be"):
        StereoSoccerEnv(sensor=object())


def test_a_sensor_object_replaces_the_built_in_one():
    """A user's sensor (here the synthetic one with a corruptor that shifts every u by +2 px)
    is what the pipeline localizes from."""
    from sim.sensors import SyntheticStereoSensor

    cfg = SceneConfig()

    def shift(uv, rng):
        return uv + np.array([2.0, 0.0, 2.0, 0.0])

    mine = SyntheticStereoSensor(cfg.make_rig(), cfg.landmarks, noise=shift)
    env = StereoSoccerEnv(sensor=mine, obs_mode="features", sigma_theta2=1e-12)
    assert env.sensor is mine and env.config.sensor == "custom"
    _, info = env.reset(seed=4)
    uv = env.rig.project_world(info["pose"], cfg.landmark_positions(), info["pan"])
    for i, name in enumerate(env.landmark_names):
        if name in info["detections"]:
            d = info["detections"][name]
            assert (d.ul, d.ur) == pytest.approx((uv[i, 0] + 2.0, uv[i, 2] + 2.0))
    env.close()


def test_synthetic_stereo_renders_images_but_uses_synthetic_detections():
    env = make(sensor="synthetic", obs_mode="stereo")
    obs, info = env.reset(seed=3)
    assert obs["left"].shape == (240, 320, 3) and obs["left"].std() > 0
    e = env.unwrapped
    uv = e.rig.project_world(info["pose"], e.config.scene.landmark_positions(), info["pan"])
    ok = visible(e.rig, uv)  # the one visibility rule
    assert set(info["detections"]) == {e.landmark_names[i] for i in np.flatnonzero(ok)}
    env.close()


def test_pixel_noise_option_and_synthetic_detections_carry_their_noise():
    """The synthetic sensor's detections carry the covariance of the noise they were given,
    so ``pixel_noise="detection"`` (the default) and ``"constant"`` give the same fixes; a
    detection with its own ``cov`` is what the env's pipeline propagates."""
    env = StereoSoccerEnv(sensor="synthetic", obs_mode="features", sigma_u2=0.5,
                          synthetic_noise="paper")
    const = StereoSoccerEnv(sensor="synthetic", obs_mode="features", sigma_u2=0.5,
                            pixel_noise="constant", synthetic_noise="paper")
    assert env.config.pixel_noise == "detection" and env.pipeline.pixel_noise == "detection"
    assert const.pipeline.pixel_noise == "constant"
    _, a = env.reset(seed=5)
    _, b = const.reset(seed=5)
    assert a["detections"]
    for d in a["detections"].values():
        np.testing.assert_array_equal(d.cov, 0.5 * np.eye(4))
    np.testing.assert_allclose(a["estimate_cov"], b["estimate_cov"], rtol=1e-12)
    tight = {n: d._replace(cov=0.01 * np.eye(4)) for n, d in a["detections"].items()}
    fix = env.pipeline.fix(tight, a["heading"], a["pan"])
    p = env.pipeline
    ref = LocalizationPipeline(p.rig, {lm.name: lm.position for lm in env.config.scene.landmarks},
                               sigma_u2=0.01, sigma_theta2=p.sigma_theta2,
                               pixel_noise="constant").fix(a["detections"], a["heading"], a["pan"])
    np.testing.assert_allclose(fix.cov, ref.cov, rtol=1e-9)
    assert not np.allclose(fix.cov, a["estimate_cov"], rtol=0.05)
    with pytest.raises(ValueError, match="pixel_noise"):
        EnvConfig(pixel_noise="per_blob")
    env.close(), const.close()


# --- kinematics ---------------------------------------------------------------------------
def test_unicycle_arc_matches_circle_and_limits():
    robot = KinematicRobot(2.2, 1.8, 0.1, math.radians(120), 0.3, 1.5, 1.5)
    v, w, dt = 0.2, 0.8, 0.1
    st = robot.reset([0.0, -0.25, 0.0])
    for _ in range(10):
        st = robot.step(st, [v, w, 0.0], dt)
    # Independent truth: a circle of radius v/w about (0, -0.25 + v/w).
    R, t = v / w, 10 * dt
    np.testing.assert_allclose(st.pose, [R * math.sin(w * t), -0.25 + R * (1 - math.cos(w * t)),
                                         w * t], atol=1e-12)
    env = StereoSoccerEnv(sensor="synthetic", obs_mode="features")
    env.reset(seed=0, options={"pose": [0.0, 0.0, 0.3], "pan": 0.0})
    for _ in range(60):  # full speed, over-range actions (clipped), head turning left
        _, _, _, _, info = env.step(np.array([5.0, 0.0, 3.0], np.float32))
    b = env.robot.bounds
    assert b[0, 0] <= info["pose"][0] <= b[0, 1] and b[1, 0] <= info["pose"][1] <= b[1, 1]
    assert info["pose"][0] == pytest.approx(b[0, 1]) or info["pose"][1] == pytest.approx(b[1, 1])
    assert info["pan"] == pytest.approx(math.radians(120))
    # Clipping: an over-range action moves exactly like the saturated one.
    a, c = StereoSoccerEnv(sensor="synthetic", obs_mode="features"), \
        StereoSoccerEnv(sensor="synthetic", obs_mode="features")
    a.reset(seed=1)
    c.reset(seed=1)
    ia = a.step(np.array([3.0, -2.0, 1.5], np.float32))[4]
    ic = c.step(np.array([1.0, -1.0, 1.0], np.float32))[4]
    np.testing.assert_array_equal(ia["pose"], ic["pose"])
    assert ia["pose"][0] != pytest.approx(ic["pose"][0] + 1.0)  # it did move


# --- determinism and memory ---------------------------------------------------------------
def _rollout(seed, n=8, **kw):
    env = make(**kw)
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [(obs, info, 0.0)]
    for _ in range(n):
        obs, r, _, _, info = env.step(env.action_space.sample())
        out.append((obs, info, r))
    env.close()
    return out


def test_same_seed_same_rollout_and_fresh_arrays():
    a, b, c = _rollout(5), _rollout(5), _rollout(6)
    for (oa, ia, ra), (ob, ib, rb) in zip(a, b):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        np.testing.assert_array_equal(ia["estimate_mean"], ib["estimate_mean"])
        np.testing.assert_array_equal(ia["estimate_cov"], ib["estimate_cov"])
        assert ia["detections"] == ib["detections"] and ra == rb
    assert any(not np.array_equal(x[0]["left"], y[0]["left"]) for x, y in zip(a, c))
    for (o1, i1, _), (o2, i2, _) in zip(a[:-1], a[1:]):
        for k in o1:
            assert not np.shares_memory(o1[k], o2[k]), k
        for k in ("pose", "estimate_mean", "estimate_cov"):
            assert not np.shares_memory(i1[k], i2[k]), k


def test_pickles_before_and_after_render():
    env = make(render_mode="rgb_array")
    clone = pickle.loads(pickle.dumps(env))
    env.reset(seed=2)
    env.render()
    clone2 = pickle.loads(pickle.dumps(env))  # the live renderer is not pickled
    o1, _ = clone.reset(seed=2)
    o2, _ = clone2.reset(seed=2)
    np.testing.assert_array_equal(o1["left"], o2["left"])
    for e in (env, clone, clone2):
        e.close()


# --- pipeline and task ----------------------------------------------------------------------
def test_pipeline_choice_and_none():
    rig = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
    lms = {"a": np.array([1.0, 0.2, 0.1]), "b": np.array([1.2, -0.3, 0.1]),
           "c": np.array([4.0, 0.0, 0.1])}
    pipe = LocalizationPipeline(rig, lms, sigma_u2=0.9, sigma_theta2=math.radians(3.5) ** 2,
                                propagation="first_order")  # the estimators' own covariances
    pose, pan = np.array([0.0, 0.0, 0.05]), 0.1
    uv = rig.project_world(pose, np.array(list(lms.values())), pan)
    dets = {n: Detection(*uv[i], 10, 10) for i, n in enumerate(lms)}
    cands = pipe.candidates(dets, pose[2], pan)
    assert sorted(c.method for c in cands) == ["single"] * 3 + ["two"] * 3
    best = pipe.fix(dets, pose[2], pan)
    traces = [c.cov[0, 0] + c.cov[1, 1] for c in cands]
    assert best.cov[0, 0] + best.cov[1, 1] == min(traces)
    np.testing.assert_allclose(best.mean[:2], pose[:2], atol=1e-9)  # exact pixels -> exact pose
    # A large heading variance makes the pair beat any single landmark.
    loose = LocalizationPipeline(rig, lms, sigma_u2=0.9, sigma_theta2=1.0)
    assert loose.fix({k: dets[k] for k in "ab"}, pose[2], pan).method == "two"
    # One landmark -> single, same as calling the estimator directly.
    one = pipe.fix({"a": dets["a"]}, pose[2], pan)
    ref = single_landmark_pose(rig, dets["a"].ul, dets["a"].ur, pose[2], lms["a"][:2],
                               sigma_u2=0.9, sigma_theta2=math.radians(3.5) ** 2, pan=pan)
    assert one.method == "single"
    np.testing.assert_allclose(one.cov, ref.cov)
    none = pipe.fix({}, 0.0, 0.0)
    assert none.method == "none" and np.isnan(none.mean).all() and np.isnan(none.cov).all()
    # Beyond the rig's range the only landmark is unusable -> none.
    far = Detection(dets["c"].ul, dets["c"].vl, dets["c"].ul - 1.0, dets["c"].vr, 3, 3)
    assert pipe.fix({"c": far}, 0.0, 0.0).method == "none"


def test_reward_is_sum_of_terms_and_custom_task():
    env = make(sensor="synthetic", obs_mode="features")
    obs, info = env.reset(seed=4)
    env.action_space.seed(4)  # the action space has its own generator
    rng = np.random.default_rng(4)
    methods = set()
    for _ in range(150):
        obs, r, term, trunc, info = env.step(aim_policy(env, info, rng) if rng.random() < .7
                                             else env.action_space.sample())
        terms = [info[f"reward_{t}"] for t in ActiveLocalizationTask.reward_terms]
        assert r == pytest.approx(sum(terms))
        methods.add(info["estimate_method"])
        if info["estimate_method"] == "none":
            assert np.isnan(info["estimate_mean"]).all() and info["reward_error"] == -1.0
        else:
            err = np.hypot(*(info["estimate_mean"][:2] - info["pose"][:2]))
            assert info["reward_error"] == pytest.approx(-min(err / 0.25, 1.0))
    assert {"single", "none"} <= methods
    env.close()

    class Corner(Task):
        reward_terms = ("x",)

        def reward(self, state: RobotState, estimate):
            return {"x": float(state.pose[0])}

        def terminated(self, state, estimate):
            return state.pose[0] > 0.5

    env = make(sensor="synthetic", obs_mode="features", task=Corner())
    env.reset(seed=0, options={"pose": [0.0, 0.0, 0.0]})
    for _ in range(30):
        _, r, term, _, info = env.step(np.array([1, 0, 0], np.float32))
        assert r == info["reward_x"] == pytest.approx(info["pose"][0])
        if term:
            break
    assert term and info["pose"][0] > 0.5


# --- statistics ---------------------------------------------------------------------------
def _short_range_nees(sensor, seed, steps, max_range=1.2):
    """Position NEES of the fixes within ``max_range`` of their landmarks along an aimed
    random walk (the paper's first-order covariances)."""
    env = make(sensor=sensor, obs_mode="features", propagation="first_order")
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    m, c, t = [], [], []
    for _ in range(steps):
        obs, _, _, _, info = env.step(aim_policy(env, info, rng))
        if info["estimate_method"] != "none" and fix_range(env, info) < max_range:
            m.append(info["estimate_mean"]), c.append(info["estimate_cov"]), t.append(info["pose"])
    env.close()
    return position_nees(m, c, t)


def test_synthetic_estimates_are_consistent():
    """Short-range fixes of the paper's simulation: position NEES ~ chi2(2)."""
    q = _short_range_nees("synthetic", seed=2, steps=800)
    assert len(q) > 300
    assert 0.91 <= gate_coverage(q, 2, 0.95) <= 0.98
    assert 0.60 <= gate_coverage(q, 2, 0.683) <= 0.76


def _aimed_poses(rng, n, env):
    """Random poses 0.3-1.0 m from a random landmark with the head aimed at it."""
    e = env.unwrapped
    b = e.robot.bounds
    out = []
    while len(out) < n:
        lm = e._landmark_xy[rng.integers(len(e._landmark_xy))]
        r, a = rng.uniform(0.3, 1.0), rng.uniform(-math.pi, math.pi)
        xy = lm + r * np.array([math.cos(a), math.sin(a)])
        if not (b[0, 0] < xy[0] < b[0, 1] and b[1, 0] < xy[1] < b[1, 1]):
            continue
        pan = rng.uniform(-1.0, 1.0)
        bearing = math.atan2(lm[1] - xy[1], lm[0] - xy[0]) + rng.uniform(-0.3, 0.3)
        out.append((np.array([xy[0], xy[1], float(wrap_angle(bearing - pan))]), pan))
    return out


def test_rendered_and_synthetic_sensors_agree_at_short_range():
    """Same poses, heading noise off so only the pixels differ: the rendered estimate sits
    inside the synthetic estimate's covariance as often as the truth does (the rendered
    pixel error is far below the paper's 0.9 px^2), and it is at least as accurate."""
    kw = dict(sigma_theta2=1e-12, obs_mode="features")
    syn = make(sensor="synthetic", synthetic_noise="paper", **kw)
    ren = make(sensor="rendered", **kw)
    poses = _aimed_poses(np.random.default_rng(7), 160, syn)
    rows = []
    for k, (pose, pan) in enumerate(poses):
        _, i_s = syn.reset(seed=k, options={"pose": pose, "pan": pan})
        _, i_r = ren.reset(seed=k, options={"pose": pose, "pan": pan})
        if i_s["estimate_method"] == "single" and i_r["estimate_method"] == "single":
            rows.append((i_s, i_r))
    syn.close(), ren.close()
    assert len(rows) > 110
    ms, cs = [r[0]["estimate_mean"] for r in rows], [r[0]["estimate_cov"] for r in rows]
    q_truth = position_nees(ms, cs, [r[0]["pose"] for r in rows])
    q_rendered = position_nees(ms, cs, [r[1]["estimate_mean"] for r in rows])
    assert 0.88 <= gate_coverage(q_truth, 2) <= 0.99
    assert 0.88 <= gate_coverage(q_rendered, 2) <= 0.99
    assert abs(gate_coverage(q_truth, 2) - gate_coverage(q_rendered, 2)) < 0.06
    err_s = np.median([r[0]["position_error"] for r in rows])
    err_r = np.median([r[1]["position_error"] for r in rows])
    assert err_r <= err_s


def test_rendered_estimates_not_overconfident_on_a_trajectory():
    q = _short_range_nees("rendered", seed=2, steps=150)
    assert len(q) > 80
    assert gate_coverage(q, 2, 0.95) >= 0.93
    assert np.median(q) < chi2_gate(2, 0.5) * 1.2


# --- processes ------------------------------------------------------------------------------
def test_fresh_interpreter_make_async_vector_and_clean_close():
    code = textwrap.dedent("""
        import gymnasium as gym, numpy as np
        env = gym.make("sim:StereoSoccer-v0", render_mode="rgb_array")
        env.reset(seed=0)
        env.action_space.seed(0)
        env.step(env.action_space.sample())
        assert env.render().ndim == 3
        env.close()
        env.close()
        venv = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async",
                            vector_kwargs={"context": "spawn"}, max_episode_steps=5)
        obs, _ = venv.reset(seed=1)
        venv.action_space.seed(1)
        assert obs["left"].shape == (2, 240, 320, 3)
        for _ in range(2):
            obs, r, te, tr, info = venv.step(venv.action_space.sample())
        assert r.shape == (2,) and info["estimate_method"].shape == (2,)
        venv.close()
        print("OK")
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().endswith("OK")
    for bad in ("GL", "EGL", "Error", "Traceback", "Exception"):
        assert bad not in p.stderr, p.stderr


def test_overlay_geometry():
    from sim import overlay
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    pts = overlay.ellipse_points([0.3, -0.2], cov, k=2.0)
    d = pts - [0.3, -0.2]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d), 4.0)
    sc = SceneConfig()
    xy = sc.landmark_positions()[:, :2]
    view = overlay.TopdownView.fit(sc.field_length, sc.field_width, xy, 240)
    px = view.to_px(xy)
    assert view.height == 240 and view.width % 2 == 0
    assert (px >= 0).all() and (px[:, 0] < view.width).all() and (px[:, 1] < view.height).all()
    # +x to the right, +y up.
    a, b = view.to_px([[0.0, 0.0], [0.5, 0.5]])
    assert b[0] > a[0] and b[1] < a[1]


# --- EKF tracking ---------------------------------------------------------------------------
TRACK_KEYS = {"track_mean", "track_cov", "track_initialized", "track_position_error",
              "track_landmarks_accepted", "track_landmarks_rejected", "track_n_accepted",
              "track_n_rejected", "track_n_heading_accepted", "track_n_heading_rejected",
              "track_n_reinit"}


def _tracking_rollout(seed, steps, p_aim=0.7):
    """Synthetic features env with tracking; a mix of aimed and random actions (so some
    steps see no landmark). Returns the infos after each step."""
    env = make(sensor="synthetic", obs_mode="features", tracking=True)
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    infos = []
    for _ in range(steps):
        a = aim_policy(env, info, rng) if rng.random() < p_aim else env.action_space.sample()
        _, _, _, _, info = env.step(a)
        infos.append(info)
    env.close()
    return infos


def test_tracking_info_starts_nan_and_initialises_from_the_global_fix():
    env = make(sensor="synthetic", obs_mode="features", tracking=True)
    # centre of the field facing +y, head straight: no landmark in view -> no track yet
    _, info = env.reset(seed=0, options={"pose": [0.0, 0.0, math.pi / 2], "pan": 0.0})
    assert TRACK_KEYS <= set(info)
    assert info["estimate_method"] == "none" and not info["track_initialized"]
    assert np.isnan(info["track_mean"]).all() and np.isnan(info["track_cov"]).all()
    assert math.isnan(info["track_position_error"])
    # turn the head towards the +x landmarks until one is seen: the track starts there, at
    # that step's global fix with 3x its covariance (EKFTracker's init_inflation)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.0, 0.0, -1.0], np.float32))
        if info["estimate_method"] != "none":
            break
    assert info["track_initialized"] and info["track_n_reinit"] == 0
    np.testing.assert_array_equal(info["track_mean"], info["estimate_mean"])
    np.testing.assert_allclose(info["track_cov"], 3.0 * info["estimate_cov"], rtol=1e-12)
    # next step: predicted with odometry and updated with the detections (counted)
    _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.0], np.float32))
    assert info["track_n_accepted"] + info["track_n_rejected"] == len(info["detections"]) > 0
    assert set(info["track_landmarks_accepted"]) <= set(info["detections"])
    assert info["track_n_heading_accepted"] + info["track_n_heading_rejected"] == 1
    # a new episode clears the track and its counters
    _, info = env.reset(seed=1, options={"pose": [0.0, 0.0, math.pi / 2], "pan": 0.0})
    assert not info["track_initialized"] and info["track_n_accepted"] == 0
    env.close()
    # without tracking nothing of it is reported
    env = make(sensor="synthetic", obs_mode="features")
    _, info = env.reset(seed=0)
    assert not TRACK_KEYS & set(info)
    env.close()
    with pytest.raises(ValueError, match="odometry_sigma_v"):
        EnvConfig(odometry_sigma_v=-0.1)
    with pytest.raises(ValueError, match="tracking"):
        EnvConfig(tracking="yes")


def test_tracking_is_deterministic_and_leaves_the_untracked_env_alone():
    a, b, c = _tracking_rollout(3, 40), _tracking_rollout(3, 40), _tracking_rollout(4, 40)
    for ia, ib in zip(a, b):
        np.testing.assert_array_equal(ia["track_mean"], ib["track_mean"])
        np.testing.assert_array_equal(ia["track_cov"], ib["track_cov"])
        assert ia["track_n_accepted"] == ib["track_n_accepted"]
    assert not np.allclose(a[-1]["track_mean"], c[-1]["track_mean"])
    # The odometry noise is drawn only when tracking: same seed, same truth and fixes.
    env = make(sensor="synthetic", obs_mode="features")
    env.action_space.seed(3)
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(3)
    for ia in a[:10]:
        act = aim_policy(env, info, rng) if rng.random() < 0.7 else env.action_space.sample()
        _, _, _, _, info = env.step(act)
        np.testing.assert_array_equal(info["pose"], ia["pose"])
    env.close()


def test_track_beats_the_per_step_fixes_and_is_always_available():
    infos = [i for seed in (0, 1) for i in _tracking_rollout(seed, 150)]
    assert all(i["track_initialized"] for i in infos)
    no_fix = [i for i in infos if i["estimate_method"] == "none"]
    assert len(no_fix) >= 10  # the random actions lose the landmarks now and then
    err_track = np.array([i["track_position_error"] for i in infos])
    err_fix = np.array([i["position_error"] for i in infos if i["estimate_method"] != "none"])
    rmse_track, rmse_fix = (math.sqrt(np.mean(e ** 2)) for e in (err_track, err_fix))
    print(f"position RMSE: track {rmse_track:.3f} m over {len(err_track)} steps "
          f"({len(no_fix)} without a fix), fixes {rmse_fix:.3f} m over {len(err_fix)}")
    assert rmse_track <= 0.5 * rmse_fix
    # and its covariance is honest: position NEES mostly inside the 95 % gate
    q = position_nees([i["track_mean"] for i in infos], [i["track_cov"] for i in infos],
                      [i["pose"] for i in infos])
    assert gate_coverage(q, 2, 0.95) >= 0.85
