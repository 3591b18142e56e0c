"""Agents: the SB3 VecEnv over gymnasium vector envs, the agent observation, the waypoints
task, its baselines, PPO through it, and the train command (synthetic sensor only: fast)."""
import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

from sim.agents import SB3VecEnv, list_infos, make_sb3_vec_env, make_vector_env, run_episode
from sim.env import StereoSoccerEnv
from sim.policies import GotoPolicy, make_policy
from sim.tasks import WaypointsTask
from sim.vector import StereoSoccerVectorEnv

torch.set_num_threads(1)
AGENT = dict(sensor="synthetic", obs_mode="agent", task="waypoints")


def _agent_env(**kw):
    return StereoSoccerEnv(**{**AGENT, **kw})


# --------------------------------------------------------------------------- SB3VecEnv
@pytest.mark.parametrize("vectorization, mode", [
    ("native", AutoresetMode.NEXT_STEP), ("native", AutoresetMode.SAME_STEP),
    ("sync", AutoresetMode.NEXT_STEP), ("sync", AutoresetMode.SAME_STEP)])
def test_sb3_step_convention(vectorization, mode):
    """An ended env is reset in the same step: the returned obs is its next episode's first
    one, the last one is infos[i]['terminal_observation'], truncation is flagged."""
    kw = dict(AGENT, tracking=False, max_episode_steps=4)
    venv = SB3VecEnv(make_vector_env(3, vectorization=vectorization, autoreset_mode=mode, **kw))
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (3, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert len(venv.reset_infos) == 3 and "target" in venv.reset_infos[0]
    for k in range(4):
        last = obs
        obs, rew, done, infos = venv.step(np.zeros((3, 3), np.float32))
        assert rew.shape == (3,) and done.shape == (3,) and len(infos) == 3
    assert done.all()
    for i in range(3):
        term = infos[i]["terminal_observation"]
        assert term.shape == obs[i].shape and infos[i]["TimeLimit.truncated"]
        assert not np.array_equal(term, obs[i])  # the next episode's start, not the end
        assert np.all(np.isfinite(infos[i]["pose"]))
        # standing still: the last obs differs from the one before only by noise and time
        assert term[23] < last[i][23]
    # the next step continues the new episodes (no second reset, no zero-reward step)
    obs2, rew2, done2, infos2 = venv.step(np.zeros((3, 3), np.float32))
    assert not done2.any() and "terminal_observation" not in infos2[0]
    venv.close()


def test_sb3_wrappers_and_space_checks():
    venv = make_sb3_vec_env(4, seed=0, **AGENT, tracking=False, max_episode_steps=6)
    assert isinstance(venv.venv, StereoSoccerVectorEnv)  # auto: native where it can
    check_for_correct_spaces(venv, venv.observation_space, venv.action_space)
    wrapped = VecNormalize(VecMonitor(VecCheckNan(venv, raise_exception=True)))
    wrapped.reset()
    episodes = []
    for _ in range(7):
        _, _, done, infos = wrapped.step(np.tile([1.0, 0.2, 0.1], (4, 1)))
        episodes += [i["episode"] for i in infos if "episode" in i]
    assert len(episodes) == 4 and all(e["l"] == 6 for e in episodes)
    wrapped.close()


def test_attributes_methods_and_seeding():
    sync = make_sb3_vec_env(2, seed=3, **AGENT)
    assert isinstance(sync.venv, SyncVectorEnv)  # tracking (the task's default): single envs
    assert sync.get_attr("config")[0].tracking and sync.get_attr("render_mode") == [None] * 2
    sync.set_attr("foo", 7, indices=[1])
    assert sync.get_attr("foo", indices=1) == [7]
    assert sync.env_is_wrapped(VecMonitor) == [False, False]
    a = sync.reset()
    sync.seed(3)
    b = sync.reset()
    np.testing.assert_array_equal(a, b)  # the same seed, the same starts
    assert sync.env_method("agent_observation", indices=[0])[0].shape == a[0].shape
    native = make_sb3_vec_env(2, seed=3, **AGENT, tracking=False)
    assert native.get_attr("num_envs") == [2, 2]
    assert native.env_method("close_extras") == [None, None]
    sync.close()
    native.close()


def test_async_vector_env():
    """Spawned workers (never forked): the next-step reset through reset_mask, attributes."""
    venv = make_sb3_vec_env(2, seed=1, vectorization="async", **AGENT, max_episode_steps=2)
    first = venv.reset()
    for _ in range(2):
        obs, _, done, infos = venv.step(np.zeros((2, 3)))
    assert done.all() and infos[1]["TimeLimit.truncated"]
    assert infos[1]["terminal_observation"].shape == obs[1].shape
    assert venv.get_attr("render_mode") == [None, None]
    assert venv.env_method("agent_observation", indices=[1])[0].shape == first[1].shape
    venv.close()


def test_sync_envs_get_their_own_task():
    venv = make_vector_env(2, vectorization="sync", sensor="synthetic", obs_mode="agent",
                           task=WaypointsTask())
    tasks = [env.unwrapped.task for env in venv.envs]
    assert tasks[0] is not tasks[1]
    _, info = venv.reset(seed=0)
    assert not np.array_equal(info["target"][0], info["target"][1])
    venv.close()


def test_list_infos_masks_and_nesting():
    info = {"a": np.array([1, 2]), "_a": np.array([True, False]),
            "f": {"b": np.array([3.0, 4.0]), "_b": np.array([False, True])},
            "_f": np.array([True, True])}
    assert list_infos(info, 2) == [{"a": 1, "f": {}}, {"f": {"b": 4.0}}]


def test_nan_action_raises_through_the_vec_env():
    venv = make_sb3_vec_env(2, seed=0, **AGENT, tracking=False)
    venv.reset()
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.array([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]]))


def test_ppo_learns_to_drive_at_the_target():
    """A few thousand PPO steps through SB3VecEnv on the native env: the deterministic policy's
    progress toward the target beats the untrained one's on the same held-out starts."""
    kw = dict(AGENT, tracking=False, max_episode_steps=40)
    venv = VecNormalize(VecMonitor(make_sb3_vec_env(16, seed=0, **kw)), norm_obs=False)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, n_epochs=5, learning_rate=1e-3,
                seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]})

    def score():
        env = StereoSoccerVectorEnv(32, **kw)
        obs, _ = env.reset(seed=123)
        total = np.zeros(32)
        for _ in range(40):
            obs, r, *_ = env.step(model.predict(obs, deterministic=True)[0])
            total += r
        return total.mean()

    before = score()
    model.learn(8192)
    after = score()
    assert after > before + 2.0, (before, after)


# ---------------------------------------------------------------------- agent observation
def test_check_env_and_space_from_config():
    env = _agent_env()
    check_env(env)
    space = env.observation_space
    assert space.dtype == np.float32 and space.low.min() == -1 and space.high.max() == 1
    assert space.shape == (24 + 3 * len(env.landmark_names),)
    assert env.config.tracking and env.config.max_episode_steps == 300
    assert StereoSoccerEnv(**AGENT, tracking=False).config.tracking is False  # given: kept
    made = gym.make("sim:StereoSoccer-v0", **AGENT, max_episode_steps=300)
    assert made.observation_space == space and made.unwrapped.config.scene is not None
    assert made.unwrapped.config.dt == pytest.approx(0.1) and made.unwrapped.robot is not None
    made.close()


def test_agent_observation_holds_no_ground_truth():
    """Move the true pose with everything the robot knows fixed: the observation is the same."""
    env = _agent_env()
    obs, info = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, 0.2, 0.1]))
    before = env.agent_observation()
    np.testing.assert_array_equal(before, obs)
    state = env._state
    env._state = replace(state, pose=state.pose + np.array([0.4, -0.3, 1.0]))
    np.testing.assert_array_equal(env.agent_observation(), before)
    env._state = state
    # ... and what it knows does move it: another estimate gives another observation
    env._fix = replace(env._fix, mean=env._fix.mean + 0.2) if env._fix.valid else env._fix
    env.pipeline.tracker.x = env.pipeline.tracker.x + np.array([0.2, 0.0, 0.0])
    assert not np.array_equal(env.agent_observation(), before)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="task"):
        StereoSoccerEnv(task="fetch")
    with pytest.raises(ValueError, match="task"):
        StereoSoccerVectorEnv(2, task="fetch")
    with pytest.raises(ValueError, match="obs_mode"):
        StereoSoccerEnv(obs_mode="pixels")
    with pytest.raises(ValueError, match="obs_mode"):
        StereoSoccerVectorEnv(2, sensor="synthetic", obs_mode="stereo")
    env = _agent_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="pan"):
        GotoPolicy(pan="left")


# ------------------------------------------------------------------------- waypoints task
def test_same_seed_same_episode():
    eps = [run_episode(_agent_env(), make_policy("goto"), seed=11) for _ in range(2)]
    assert eps[0] == eps[1]
    other = run_episode(_agent_env(), make_policy("goto"), seed=12)
    assert other["return"] != eps[0]["return"]
    envs = [StereoSoccerVectorEnv(4, **AGENT) for _ in range(2)]
    (a, ia), (b, ib) = envs[0].reset(seed=4), envs[1].reset(seed=4)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ia["target"], ib["target"])


def test_waypoints_reward_target_and_info():
    env = _agent_env()
    obs, info = env.reset(seed=1)
    assert info["target"].shape == (2,) and info["waypoints_reached"] == 0
    first = info["target"].copy()
    policy = make_policy("goto_true")
    policy.reset(env)
    total = 0.0
    for _ in range(300):
        obs, r, term, trunc, info = env.step(policy(obs, info))
        total += r
        assert r == pytest.approx(info["reward_progress"] + info["reward_reached"])
        if info["waypoints_reached"]:
            break
    assert info["waypoints_reached"] == 1 and info["reward_reached"] == 2.0
    assert not np.array_equal(info["target"], first)
    task = env.task
    assert isinstance(task, WaypointsTask)
    sep = np.hypot(*np.diff(task.waypoints, axis=0).T)
    assert sep.min() >= task.min_separation


def test_native_waypoints_match_the_task():
    """The batched twins: rewards and reach counting as the one-robot task."""
    venv = StereoSoccerVectorEnv(3, **AGENT, max_episode_steps=300)
    obs, info = venv.reset(seed=0)
    total = np.zeros(3)
    for _ in range(300):
        t = info["target"]
        d = t - info["pose"][:, :2]
        err = np.arctan2(d[:, 1], d[:, 0]) - info["pose"][:, 2]
        err = (err + np.pi) % (2 * np.pi) - np.pi
        act = np.column_stack([np.cos(err).clip(0, 1), (err / 0.15).clip(-1, 1), np.zeros(3)])
        obs, r, term, trunc, info = venv.step(act)
        total += r
        if trunc.any():
            break
    assert (info["waypoints_reached"] >= 3).all()
    assert obs.shape == (3, 36) and np.abs(obs).max() <= 1.0


def test_baselines_rank():
    """Goto drives through waypoints from the estimate; zero does nothing; random loses."""
    r = {name: run_episode(_agent_env(), make_policy(name), seed=7)
         for name in ("goto", "goto_active", "zero", "random")}
    assert r["goto"]["waypoints"] >= 3 and r["goto_active"]["waypoints"] >= 3
    assert r["zero"]["return"] == 0.0 and r["random"]["return"] < r["goto"]["return"]


# ---------------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A (barely) trained agent from the train command: its output folder."""
    from sim.cli.train import main

    out = tmp_path_factory.mktemp("agent")
    rc = main(["--out", str(out), "--timesteps", "256", "--num-envs", "2", "--n-steps", "128",
               "--batch-size", "64", "--eval-episodes", "2", "--envs", "synthetic",
               "--baselines", "zero,goto_true", "--quiet"], prog="stereo-soccer train")
    assert rc == 0
    return out


def test_train_command_writes_model_and_eval(trained):
    out = trained
    report = json.loads((out / "eval.json").read_text())
    assert set(report) >= {"command", "train_wall_s", "timesteps", "results", "paired"}
    assert report["command"].startswith("stereo-soccer train --out")
    r = report["results"]["ppo"]["synthetic"]
    assert set(r) >= {"episodes", "return_mean", "return_sem", "waypoints_mean",
                      "position_error_median"} and r["episodes"] == 2
    assert set(report["paired"]["synthetic"]["zero"]) >= {"mean", "se"}
    # a reference asked for as a baseline is evaluated once, as a baseline
    assert report["results"]["goto_true"]["synthetic"]["episodes"] == 2
    assert "goto_true" not in report["references"]
    assert (out / "model.zip").is_file() and (out / "learning_curve.png").is_file()
    policy = make_policy(f"model:{out / 'model.zip'}")
    assert policy.env_kwargs == {"obs_mode": "agent", "task": "waypoints",
                                 "synthetic_noise": "camera"}
    ep = run_episode(_agent_env(), policy, seed=0)
    assert ep["steps"] == 300


def test_video_plays_a_saved_model(trained, tmp_path):
    import imageio.v2 as iio

    from sim.cli.video import main

    path = tmp_path / "agent.mp4"
    assert main(["--out", str(path), "--steps", "3", "--sensor", "synthetic",
                 "--policy", f"model:{trained / 'model.zip'}"]) == 0
    with iio.get_reader(path) as r:
        assert len([f for f in r]) == 4
    with pytest.raises(SystemExit):
        main(["--out", str(path), "--policy", "nonsense"])
