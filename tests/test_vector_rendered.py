"""The rendered vector env (sim.vector_rendered) behind gym.make_vec: the single env's
observations and infos, env for env, for the same seeds and actions."""
import os

import gymnasium as gym
import numpy as np
import pytest

import sim  # noqa: F401  (registers StereoSoccer-v0)
from sim.vector_rendered import RenderedStereoSoccerVectorEnv

ENV_ID = "sim:StereoSoccer-v0"
SMALL = dict(max_episode_steps=3)  # an autoreset within a few steps
INFO_KEYS = ("pose", "pan", "heading", "estimate_mean", "estimate_cov", "position_error",
             "position_sigma")


def _run_vector(envs, seed, actions):
    out = [envs.reset(seed=seed)]
    out += [envs.step(a) for a in actions]
    envs.close()
    return out


def _compare(vector_out, actions, seed, n):
    """Env ``i`` of the vector env against the single env reset with ``seed + i``, stepped
    with its actions and reset (gymnasium's NEXT_STEP) after its episode ends."""
    single = gym.make(ENV_ID, **SMALL)
    for i in range(n):
        obs, info = single.reset(seed=seed + i)
        ended = False
        for t, step in enumerate([None] + list(actions)):
            if t and ended:
                obs, info = single.reset()
                reward, term, trunc = 0.0, False, False
            elif t:
                obs, reward, term, trunc, info = single.step(step[i])
            v = vector_out[t]
            v_obs, v_info = (v[0], v[1]) if t == 0 else (v[0], v[4])
            for k in obs:
                np.testing.assert_array_equal(v_obs[k][i], obs[k], err_msg=f"env {i} t {t} {k}")
            for k in INFO_KEYS:
                np.testing.assert_array_equal(v_info[k][i], info[k], err_msg=f"{i} {t} {k}")
            assert v_info["estimate_method"][i] == info["estimate_method"]
            dets = v_info.get("detections", {})  # gymnasium's nested info: name -> array
            seen = {k for k in dets if not k.startswith("_") and dets["_" + k][i]}
            assert seen == set(info["detections"])
            for name, d in info["detections"].items():
                got = dets[name][i]
                assert (got.ul, got.vl, got.ur, got.vr) == (d.ul, d.vl, d.ur, d.vr)
            if t:
                assert v[1][i] == reward and v[2][i] == term and v[3][i] == trunc
                ended = term or trunc
    single.close()


def test_plain_make_vec_gives_the_rendered_vector_env_with_single_env_numbers():
    """gymnasium's defaults (vector_entry_point, the id's rendered config): worker
    processes, each env the single env of seed + i."""
    envs = gym.make_vec(ENV_ID, num_envs=2, **SMALL)
    assert isinstance(envs, RenderedStereoSoccerVectorEnv)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert len(envs._groups) == min(2, cores)  # a worker per core, at most one per env
    assert envs.observation_space["left"].shape == (2, 240, 320, 3)
    actions = np.random.default_rng(1).uniform(-1, 1, (4, 2, 3)).astype(np.float32)
    out = _run_vector(envs, 11, actions)
    assert out[3][3].all()  # truncated at step 3, reset on step 4
    _compare(out, actions, 11, 2)


def test_in_process_groups_give_the_same_numbers():
    envs = RenderedStereoSoccerVectorEnv(2, workers=0, **SMALL)
    actions = np.random.default_rng(2).uniform(-1, 1, (2, 2, 3)).astype(np.float32)
    _compare(_run_vector(envs, 4, actions), actions, 4, 2)


def test_clear_errors_and_no_hang_when_a_worker_dies():
    with pytest.raises(ValueError, match="render_mode"):
        RenderedStereoSoccerVectorEnv(2, "rgb_array")
    with pytest.raises(ValueError, match="next_step"):
        RenderedStereoSoccerVectorEnv(2, autoreset_mode="same_step", workers=0)
    with pytest.raises(ValueError, match="workers"):
        RenderedStereoSoccerVectorEnv(2, workers=3)
    with pytest.raises(ValueError, match="num_envs"):
        RenderedStereoSoccerVectorEnv(0)
    with pytest.raises(ValueError, match="unknown keyword"):
        RenderedStereoSoccerVectorEnv(2, workers=0, pixel_sigma=1.0)
    envs = RenderedStereoSoccerVectorEnv(2, workers=1, timeout_s=60)
    try:
        envs.reset(seed=0)
        with pytest.raises(ValueError, match="2 actions"):
            envs.step(np.zeros((3, 3), np.float32))
        envs._groups[0].proc.kill()
        with pytest.raises(RuntimeError, match="worker died"):
            envs.step(np.zeros((2, 3), np.float32))
    finally:
        envs.close()
