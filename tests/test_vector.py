"""The native vector env (sim.vector) and the batched global fix, against their one-robot
truths: localization.global_fix, N single StereoSoccerEnv's, gymnasium's SyncVectorEnv."""
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space
from scipy.stats import chi2_contingency, ks_2samp

import sim  # noqa: F401  (registers StereoSoccer-v0)
from localization import PoseEstimate, fix_candidates, global_fix, nees
from localization.constants import SIGMA_THETA2_FIG3, SIGMA_THETA2_TEXT
from localization.globalfix import METHODS, global_fix_batch
from localization.visibility import visible
from sim.config import SceneConfig
from sim.env import EnvConfig, StereoSoccerEnv
from sim.sensors import SyntheticStereoSensor
from sim.tasks import ActiveLocalizationTask, Task
from sim.vector import StereoSoccerVectorEnv, clip_pans, clip_poses, unicycle_step

ENV_ID = "sim:StereoSoccer-v0"
FAST = dict(sensor="synthetic", obs_mode="features", synthetic_noise="paper")
SC = SceneConfig()
RIG = SC.make_rig()
NAMES = tuple(lm.name for lm in SC.landmarks)
LM_XY = SC.landmark_positions()[:, :2]


def vec(num_envs, **kw):
    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        **{**FAST, **kw})


# --- the batched global fix ---------------------------------------------------------------
def _observations(rng, n):
    """``n`` observations of the default scene: exact pixels + 1 px noise at poses aimed at a
    landmark (one or two in view), plus rows of arbitrary pixels for all four landmarks
    (many pairs, negative disparities, range circles that miss)."""
    sensor = SyntheticStereoSensor(RIG, SC.landmarks, 1.0)
    m = n // 2
    xy = np.column_stack([rng.uniform(-1.0, 1.0, m), rng.uniform(-0.8, 0.8, m)])
    target = LM_XY[rng.integers(len(LM_XY), size=m)]
    pan = rng.uniform(-1.0, 1.0, m)
    theta = np.arctan2(*(target - xy).T[::-1]) - pan + rng.uniform(-0.4, 0.4, m)
    poses = np.column_stack([xy, theta])
    _, aimed = sensor.observe(poses, pan, rng)
    ul = rng.uniform(0, 320, (n - m, len(LM_XY)))
    arbitrary = np.stack([ul, np.full_like(ul, 120.0), ul - rng.uniform(-3, 25, ul.shape),
                          np.full_like(ul, 120.0)], axis=-1)
    arbitrary[rng.random(ul.shape) < rng.uniform(0, 1.2, (n - m, 1))] = np.nan  # 0-4 seen
    pixels = np.concatenate([aimed, arbitrary])
    heading = np.concatenate([poses[:, 2], rng.uniform(-math.pi, math.pi, n - m)])
    pans = np.concatenate([pan, rng.uniform(-2, 2, n - m)])
    return pixels, heading, pans


@pytest.mark.parametrize("sigma_u2, sigma_theta2, with_heading, winners", [
    (0.9, SIGMA_THETA2_FIG3, True, {"single", "none"}),
    (0.9, SIGMA_THETA2_TEXT, True, {"single", "two", "none"}),
    (0.0, 0.0, True, {"single", "two", "none"}),
    (0.9, 0.01, False, {"two", "none"})])
def test_global_fix_batch_agrees_with_global_fix(sigma_u2, sigma_theta2, with_heading, winners):
    """Every row equals global_fix of the same detections. With the text's heading noise
    pairs and singles each win often (the trace comparison goes both ways); with no noise
    every trace is 0, so the pairs-first, first-in-order tie rule decides."""
    rng = np.random.default_rng(1)
    pixels, heading, pans = _observations(rng, 400)
    kw = dict(sigma_u2=sigma_u2, sigma_theta2=sigma_theta2)
    mean, cov, method, used = global_fix_batch(RIG, pixels, LM_XY,
                                               heading if with_heading else None, pans, **kw)
    assert mean.shape == (400, 3) and cov.shape == (400, 3, 3) and used.shape == (400, 2)
    landmarks = dict(zip(NAMES, LM_XY))
    methods, contested = [], 0
    for k in range(len(pixels)):
        dets = {NAMES[i]: (pixels[k, i, 0], pixels[k, i, 2]) for i in range(len(NAMES))
                if np.isfinite(pixels[k, i]).all()}
        h = heading[k] if with_heading else None
        fix = global_fix(RIG, dets, landmarks, h, pans[k], **kw)
        assert METHODS[method[k]] == fix.method, k
        assert tuple(NAMES[i] for i in used[k] if i >= 0) == fix.landmarks, k
        np.testing.assert_allclose(mean[k], fix.mean, rtol=1e-12, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(cov[k], fix.cov, rtol=1e-12, atol=1e-15, equal_nan=True)
        methods.append(fix.method)
        kinds = [c.method for c in fix_candidates(RIG, dets, landmarks, h, pans[k], **kw)]
        contested += kinds.count("two") >= 2 or len(set(kinds)) == 2
    counts = {m: methods.count(m) for m in METHODS}
    assert {m for m, c in counts.items() if c >= 20} == winners, counts
    assert contested >= 15, contested  # rows with several valid candidates: the choice matters


def test_global_fix_batch_rejects_bad_input():
    px = np.full((5, 4, 4), np.nan)
    kw = dict(sigma_u2=0.9, sigma_theta2=0.01)
    mean, cov, method, used = global_fix_batch(RIG, px, LM_XY, np.zeros(5), 0.0, **kw)
    assert (method == METHODS.index("none")).all() and np.isnan(mean).all() and (used == -1).all()
    with pytest.raises(ValueError, match="pixels must have shape"):
        global_fix_batch(RIG, px[..., :2], LM_XY, np.zeros(5), 0.0, **kw)
    with pytest.raises(ValueError, match="landmarks_xy must have shape"):
        global_fix_batch(RIG, px, LM_XY[:3], np.zeros(5), 0.0, **kw)
    px[0, 0] = [100, 100, np.inf, 100]
    with pytest.raises(ValueError, match="finite"):
        global_fix_batch(RIG, px, LM_XY, np.zeros(5), 0.0, **kw)
    px[0, 0] = [100, 100, 90, 100]
    with pytest.raises(ValueError, match="sigma_u2"):
        global_fix_batch(RIG, px, LM_XY, np.zeros(5), 0.0, sigma_u2=-1.0, sigma_theta2=0.0)


def test_batched_kinematics_equal_the_robot_step():
    """unicycle_step equals KinematicRobot.step robot by robot: straight lines (omega = 0
    exactly), arcs, commands beyond the limits, field-edge and pan-limit clipping."""
    robot = StereoSoccerEnv(**FAST).robot
    rng = np.random.default_rng(4)
    n = 500
    b = robot.bounds
    poses = np.column_stack([rng.uniform(1.1 * b[0, 0], 1.1 * b[0, 1], n),
                             rng.uniform(1.1 * b[1, 0], 1.1 * b[1, 1], n),
                             rng.uniform(-math.pi, math.pi, n)])
    pans = rng.uniform(-1.1, 1.1, n) * robot.pan_limit
    commands = rng.uniform(-1.5, 1.5, (n, 3)) * [robot.max_speed, robot.max_turn_rate,
                                                 robot.max_pan_rate]
    commands[::5, 1] = 0.0
    starts = [robot.reset(p, a) for p, a in zip(poses, pans)]
    new_poses, new_pans = unicycle_step(robot, clip_poses(robot, poses), clip_pans(robot, pans),
                                        commands, 0.1)
    ref = [robot.step(s, c, 0.1) for s, c in zip(starts, commands)]
    np.testing.assert_allclose(new_poses, [r.pose for r in ref], rtol=0, atol=1e-12)
    np.testing.assert_allclose(new_pans, [r.pan for r in ref], rtol=0, atol=1e-12)
    assert (np.abs(new_pans) == robot.pan_limit).sum() > 20
    assert ((new_poses[:, 0] == b[0, 0]) | (new_poses[:, 0] == b[0, 1])).sum() >= 10


# --- construction, spaces, errors ---------------------------------------------------------
def test_make_vec_gives_the_native_env_with_the_single_env_spaces():
    """Spaces come from the config (no reset or step needed) and are the single env's,
    batched; make_vec passes the id's episode limit."""
    kw = dict(width=160, height=120, pan_limit_deg=100.0, landmarks=SC.landmarks[:3])
    envs = vec(7, **kw)
    assert isinstance(envs, StereoSoccerVectorEnv) and envs.num_envs == 7
    single = StereoSoccerEnv(**FAST, **kw)
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.observation_space == batch_space(single.observation_space, 7)
    assert envs.action_space == batch_space(single.action_space, 7)
    feats = envs.observation_space["features"]
    assert feats.shape == (7, 3, 4) and (feats.high == [160, 120, 160, 120]).all()
    assert envs.observation_space["pan"].high[0, 0] == pytest.approx(math.radians(100.0))
    assert envs.config.max_episode_steps == 200 and envs.config.scene.width == 160
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec(2, max_episode_steps=5).config.max_episode_steps == 5


def test_unsupported_configurations_raise_clear_errors():
    # (sensor="rendered", the id's default, gives the rendered vector env:
    # tests/test_vector_rendered.py)
    for bad in (dict(obs_mode="stereo"), dict(tracking=True)):
        with pytest.raises(ValueError, match=f"{next(iter(bad))}=.*async"):
            vec(2, **bad)
    with pytest.raises(ValueError, match="render_mode"):
        StereoSoccerVectorEnv(2, "rgb_array", **FAST)
    with pytest.raises(ValueError, match="sensor object"):
        StereoSoccerVectorEnv(2, sensor=SyntheticStereoSensor(RIG, SC.landmarks), obs_mode="features")
    with pytest.raises(ValueError, match="unknown keyword 'pixel_sigma'"):
        vec(2, pixel_sigma=1.0)
    with pytest.raises(ValueError, match="num_envs"):
        StereoSoccerVectorEnv(0, **FAST)
    with pytest.raises(ValueError, match="autoreset_mode"):
        StereoSoccerVectorEnv(2, autoreset_mode="sometimes", **FAST)
    envs = vec(3)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((3, 3)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        envs.step(np.zeros(3))
    a = np.zeros((3, 3))
    a[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN for envs \[1\]"):
        envs.step(a)
    with pytest.raises(ValueError, match="seed must be an int"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="unknown keys"):
        envs.reset(options={"speed": 1})
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.zeros(3, bool)})
    with pytest.raises(ValueError, match="options\\['pose'\\]"):
        envs.reset(options={"pose": [0.0, np.nan, 0.0]})


# --- API conformance ----------------------------------------------------------------------
def test_api_seeding_fresh_data_and_info_masks():
    """What gymnasium's single-env checker checks, for the batch: observations in the space,
    sampled actions accepted, same seed -> same data, returned arrays are fresh, every info
    key has its all-True mask."""
    envs, twin = vec(16), vec(16)
    envs.action_space.seed(3)
    obs, info = envs.reset(seed=3)
    obs2, info2 = twin.reset(seed=3)
    assert envs.observation_space.contains(obs)
    np.testing.assert_equal((obs, info), (obs2, info2))  # exact, NaN == NaN
    assert not any(f"reward_{t}" in info for t in ActiveLocalizationTask.reward_terms)
    for _ in range(20):
        actions = envs.action_space.sample()
        out = envs.step(actions)
        out2 = twin.step(actions)
        np.testing.assert_equal(out, out2)
        obs, reward, term, trunc, info = out
        assert envs.observation_space.contains(obs)
        assert reward.shape == term.shape == trunc.shape == (16,) and reward.dtype == float
        for key in [k for k in info if not k.startswith("_")]:
            assert info[f"_{key}"].dtype == bool and info[f"_{key}"].all(), key
            assert len(info[key]) == 16
        terms = sum(info[f"reward_{t}"] for t in ActiveLocalizationTask.reward_terms)
        np.testing.assert_allclose(reward, terms)
        obs["features"][:] = -7.0  # the env must not hand out (or keep) its own arrays
        info["pose"][:] = 99.0
    nxt, _, _, _, info = envs.step(envs.action_space.sample())
    assert (nxt["features"] != -7.0).all() and (info["pose"] != 99.0).all()
    obs3, _ = envs.reset(seed=4)
    assert not np.array_equal(obs3["pan"], twin.reset(seed=3)[0]["pan"])


def test_next_step_autoreset_after_truncation():
    """max_episode_steps=2: the second step truncates every env, the third resets them all
    (reward 0, not ended, a fresh start instead of the commanded motion, no reward keys at
    all since no env has one), and the episode clock restarts."""
    envs = vec(6, max_episode_steps=2)
    envs.reset(seed=8)
    drive = np.tile([1.0, 0.0, 0.0], (6, 1))
    for t in range(2):
        _, reward, term, trunc, info = envs.step(drive)
        assert not term.any() and trunc.all() == (t == 1) and info["_reward_error"].all()
    before = info["pose"]
    _, reward, term, trunc, info = envs.step(drive)
    assert (reward == 0).all() and not (term | trunc).any()
    assert not any(k.startswith(("reward_", "_reward_")) for k in info) and info["_pose"].all()
    moved = np.hypot(*(info["pose"][:, :2] - before[:, :2]).T)
    assert (moved > 0.05).sum() >= 4  # driving on would move 3 cm; a new start jumps
    assert not envs.step(drive)[3].any() and envs.step(drive)[3].all()


def _single_env_rollout(envs, info, actions, **kw):
    """Step ``len(info['pose'])`` single envs from the vector env's start states."""
    n = len(info["pose"])
    singles = [gym.make(ENV_ID, **FAST, max_episode_steps=10**6, **kw) for _ in range(n)]
    starts = [s.reset(seed=i, options={"pose": info["pose"][i], "pan": info["pan"][i]})
              for i, s in enumerate(singles)]
    per_step = [[s.step(a[i]) for i, s in enumerate(singles)] for a in actions]
    return starts, per_step


@pytest.mark.parametrize("noise", [0.0, 1e-14])
def test_noise_off_matches_single_envs_step_for_step(noise):
    """With the sensors' noise off (or negligible), N single envs started where the vector
    env's robots start and given the same actions have the same poses, observations,
    estimates (method, landmarks, mean, covariance) and rewards at every step."""
    n, steps = 12, 50
    kw = dict(sigma_u2=noise, sigma_theta2=noise)
    envs = vec(n, max_episode_steps=10**6, **kw)
    obs, info = envs.reset(seed=5)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (steps, n, 3))
    actions[:, :, 2] *= 0.3  # a slowly panning head keeps landmarks in view longer
    starts, per_step = _single_env_rollout(envs, info, actions, **kw)
    atol = 1e-9 if noise == 0 else 1e-5
    methods = set()
    for i, (o, inf) in enumerate(starts):
        np.testing.assert_allclose(info["estimate_mean"][i], inf["estimate_mean"], atol=atol,
                                   equal_nan=True)
    for t in range(steps):
        obs, reward, term, trunc, info = envs.step(actions[t])
        for i, (o, r, te, tr, inf) in enumerate(per_step[t]):
            np.testing.assert_allclose(info["pose"][i], inf["pose"], rtol=0, atol=1e-12)
            assert info["pan"][i] == pytest.approx(inf["pan"], abs=1e-12)
            assert obs["visible"][i].tolist() == o["visible"].tolist()
            np.testing.assert_allclose(obs["features"][i], o["features"], atol=1e-3)
            assert info["estimate_method"][i] == inf["estimate_method"], (t, i)
            assert tuple(NAMES[k] for k in info["estimate_landmarks"][i] if k >= 0) == \
                inf["estimate_landmarks"]
            np.testing.assert_allclose(info["estimate_mean"][i], inf["estimate_mean"],
                                       atol=atol, equal_nan=True)
            np.testing.assert_allclose(info["estimate_cov"][i], inf["estimate_cov"],
                                       rtol=1e-3, atol=1e-12 if noise == 0 else 0,
                                       equal_nan=True)
            assert reward[i] == pytest.approx(r, abs=atol)
            for name in ActiveLocalizationTask.reward_terms:
                assert info[f"reward_{name}"][i] == pytest.approx(inf[f"reward_{name}"],
                                                                  abs=atol)
            assert (term[i], trunc[i]) == (te, tr) == (False, False)
            methods.add(inf["estimate_method"])
    assert methods == {"single", "two", "none"}


def _episode_statistics(reward, error, method, mean, cov, pose):
    """Per-episode summaries (i.i.d. across episodes, unlike the steps within one): mean
    reward, mean position error and mean position NEES of the valid fixes (NaN without
    one), number of valid fixes. Arrays ``(episodes, length, ...)``."""
    valid = method != "none"
    q = nees(PoseEstimate(mean, cov, valid), pose, dims=(0, 1))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an episode without a fix: NaN
        out = {"reward": reward.mean(axis=1), "position_error": np.nanmean(error, axis=1),
               "nees": np.nanmean(q, axis=1), "n_valid": valid.sum(axis=1)}
    return {k: v[np.isfinite(v)] for k, v in out.items()}


def _vector_statistics(seed, episodes, length, **kw):
    envs = vec(episodes, max_episode_steps=length, **kw)
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(length):  # exactly one episode each: no autoreset step in the sample
        _, r, _, _, info = envs.step(rng.uniform(-1, 1, (episodes, 3)))
        rows.append((r, info["position_error"], info["estimate_method"], info["estimate_mean"],
                     info["estimate_cov"], info["pose"]))
    return _episode_statistics(*(np.stack(c, axis=1) for c in zip(*rows)))


def _single_statistics(seed, episodes, length):
    env = gym.make(ENV_ID, **FAST, max_episode_steps=length)
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(episodes):
        env.reset(seed=seed + 1 + e)
        for _ in range(length):
            _, r, _, _, info = env.step(rng.uniform(-1, 1, 3))
            rows.append((r, info["position_error"], info["estimate_method"],
                         info["estimate_mean"], info["estimate_cov"], info["pose"]))
    return _episode_statistics(*(np.array(c).reshape((episodes, length) + np.shape(c[0]))
                                 for c in zip(*rows)))


def _p_values(ref, stats):
    """Two-sample KS p-values of the continuous summaries, chi-square of the counts."""
    p = {k: ks_2samp(ref[k], stats[k]).pvalue for k in ("reward", "position_error", "nees")}
    bins = np.arange(max(ref["n_valid"].max(), stats["n_valid"].max()) + 2)
    table = np.array([np.histogram(s["n_valid"], bins)[0] for s in (ref, stats)])
    p["n_valid"] = chi2_contingency(table[:, table.sum(axis=0) > 0]).pvalue
    return p


def test_noise_on_distributions_match_the_single_env():
    """Default noise, i.i.d. random actions, 5-step episodes: per episode, the mean reward,
    position error and position NEES and the number of fixes of the vector env and of the
    single env have the same distributions (two-sample tests at fixed seeds); the same tests
    reject a vector env whose pixels are 4x noisier (they can fail)."""
    length = 5
    ref = _single_statistics(20, 300, length)
    same = _vector_statistics(12, 2048, length)
    noisier = _vector_statistics(12, 2048, length, sigma_u2=4 * EnvConfig().sigma_u2)
    assert len(ref["nees"]) > 250 and len(same["nees"]) > 1500
    p = _p_values(ref, same)
    assert min(p.values()) > 0.01, p
    p = _p_values(ref, noisier)
    assert p["reward"] < 1e-3 and p["position_error"] < 1e-3, p


# --- autoreset against gymnasium's SyncVectorEnv --------------------------------------------
class _FromCentre(ActiveLocalizationTask):
    """A deterministic start, its own reward and an ending: with the noise off the episodes
    are fully determined by the actions, so the vector env's autoresets can be compared to
    SyncVectorEnv's; the overrides also run the Task's looped batch twins."""

    reward_terms = ("x",)

    def initial_state(self, robot, landmarks_xy, rng):
        return np.array([0.0, 0.0, math.pi]), 0.3

    def reward(self, state, estimate):
        return {"x": float(state.pose[0]) + (0.0 if estimate.valid else -1.0)}

    def terminated(self, state, estimate):
        return bool(state.pose[0] < -0.25)


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_autoreset_matches_sync_vector_env(mode):
    """Terminations, truncations (max_episode_steps=12), rewards, observations and every info
    mask (the ``_key`` arrays, ``final_obs``/``final_info`` of SAME_STEP) equal
    SyncVectorEnv's over single envs, in each autoreset mode."""
    n, steps = 5, 40
    kw = dict(sigma_u2=0.0, sigma_theta2=0.0, max_episode_steps=12)
    envs = vec(n, task=_FromCentre(), autoreset_mode=mode, **kw)
    sync = SyncVectorEnv([lambda: gym.make(ENV_ID, **FAST, task=_FromCentre(), **kw)] * n,
                         autoreset_mode=mode)
    assert envs.metadata["autoreset_mode"] == mode
    actions = np.random.default_rng(2).uniform(-1, 1, (steps, n, 3))
    actions[:, :3, 0] = 1.0  # three robots drive away from the centre (and terminate)
    actions[:, :, 1] *= 0.2
    _same(envs.reset(seed=0), sync.reset(seed=0))
    ended = np.zeros(2, int)
    for t in range(steps):
        if mode == AutoresetMode.DISABLED and t > 0 and (term | trunc).any():
            mask = term | trunc
            _same(envs.reset(options={"reset_mask": mask}),
                  sync.reset(options={"reset_mask": mask.copy()}), mask=mask)
        out, ref = envs.step(actions[t]), sync.step(actions[t])
        _same((out[0], out[4]), (ref[0], ref[4]))
        np.testing.assert_allclose(out[1], ref[1], atol=1e-9)
        term, trunc = out[2], out[3]
        assert (term == ref[2]).all() and (trunc == ref[3]).all(), t
        ended += term.sum(), trunc.sum()
    assert (ended >= 6).all() and term.dtype == trunc.dtype == bool


def _same(ours, ref, mask=None):
    """Observation and info equal to SyncVectorEnv's (info: same keys and masks, values
    where masked; our estimate_landmarks are indices, theirs names; no detections)."""
    (obs, info), (obs_ref, info_ref) = ours, ref
    rows = slice(None) if mask is None else mask
    for key in obs_ref:
        np.testing.assert_allclose(obs[key][rows], obs_ref[key][rows], atol=1e-3)
    info_ref = {k: v for k, v in info_ref.items() if k not in ("detections", "_detections")}
    assert set(info) == set(info_ref)
    for key, value in info_ref.items():
        if key.startswith("_"):
            assert (info[key] == value).all(), key
        elif key == "final_obs":
            for k in np.flatnonzero(info["_final_obs"]):
                for name in value[k]:
                    np.testing.assert_allclose(info[key][k][name], value[k][name], atol=1e-3)
        elif key == "final_info":
            _same(({"x": np.zeros(1)}, info[key]), ({"x": np.zeros(1)}, value))
        elif key == "estimate_landmarks":
            for k in np.flatnonzero(info["_" + key]):
                assert tuple(NAMES[i] for i in info[key][k] if i >= 0) == value[k]
        elif key == "estimate_method":
            m = info["_" + key]
            assert info[key][m].tolist() == list(value[m])
        else:
            m = info["_" + key]
            np.testing.assert_allclose(np.asarray(info[key][m], float),
                                       np.asarray(value[m], float), atol=1e-9, equal_nan=True,
                                       err_msg=key)


def test_batched_task_starts_follow_the_single_env_rule():
    """ActiveLocalizationTask.initial_states: inside the field, pan within half the limit,
    the nearest landmark straight ahead of the head (the one-robot rule), not the same
    point twice; the base Task's: inside the field, head straight, uniform heading."""
    env = StereoSoccerEnv(**FAST)
    poses, pans = env.task.initial_states(env.robot, LM_XY, np.random.default_rng(0), 2000)
    b = env.robot.bounds
    assert ((poses[:, 0] >= b[0, 0]) & (poses[:, 0] <= b[0, 1])).all()
    assert ((poses[:, 1] >= b[1, 0]) & (poses[:, 1] <= b[1, 1])).all()
    assert (np.abs(pans) <= env.robot.pan_limit / 2).all()
    d = LM_XY[None] - poses[:, None, :2]
    near = d[np.arange(2000), np.argmin(np.hypot(d[..., 0], d[..., 1]), axis=1)]
    bearing = np.arctan2(near[:, 1], near[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (poses[:, 2] + pans - bearing))), 0,
                               atol=1e-12)
    assert len(np.unique(poses[:, 0])) == 2000
    poses, pans = Task().initial_states(env.robot, LM_XY, np.random.default_rng(0), 2000)
    assert (pans == 0).all() and (np.abs(poses[:, :2]) <= b[:, 1]).all()
    assert ks_2samp(poses[:, 2], np.linspace(-math.pi, math.pi, 2000)).pvalue > 0.01
