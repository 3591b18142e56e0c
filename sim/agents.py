"""Train agents with stable-baselines3 (extra ``.[agents]``) in ``StereoSoccer-v0``.

* :class:`SB3VecEnv`: an SB3 ``VecEnv`` over any gymnasium ``VectorEnv`` (the native
  :class:`sim.vector.StereoSoccerVectorEnv`, ``gymnasium.vector.SyncVectorEnv`` /
  ``AsyncVectorEnv`` of single envs, a rendered vector env): SB3's step convention (an
  ended env is reset at once and its next episode's first observation returned, the last
  one in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]``), a
  list of per-env info dicts, ``seed``, ``env_method``, ``get_attr``, ``set_attr``,
  ``render``. ``VecNormalize``, ``VecMonitor`` and the algorithms take it as it is.
* :func:`make_sb3_vec_env`: one in a line.
* :class:`ModelPolicy`: a saved model as a ``policy(obs, info) -> action`` of
  :mod:`sim.policies` (evaluation, :func:`sim.video.record`).

    from stable_baselines3 import PPO
    from sim.agents import make_sb3_vec_env
    venv = make_sb3_vec_env(16, seed=0, sensor="synthetic", obs_mode="agent",
                            task="waypoints")
    PPO("MlpPolicy", venv).learn(100_000)
"""
from __future__ import annotations

import copy
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv
from stable_baselines3.common.vec_env import VecEnv

#: ``make_sb3_vec_env(vectorization=...)`` choices
VECTORIZATIONS = ("auto", "native", "sync", "async")
#: attribute of a saved model that holds the env keywords it was trained with
ENV_KWARGS_ATTR = "stereo_soccer_env_kwargs"


def _take(obs, i: int):
    """Env ``i``'s observation of a batched observation (a dict of arrays or an array)."""
    if isinstance(obs, dict):
        return {k: _take(v, i) for k, v in obs.items()}
    return obs[i]


def _put(batch, i: int, single) -> None:
    """Write env ``i``'s observation ``single`` into ``batch`` in place."""
    if isinstance(batch, dict):
        for k in batch:
            _put(batch[k], i, single[k])
    else:
        batch[i] = single


def list_infos(info: dict, num_envs: int) -> list[dict]:
    """Gymnasium's batched info (arrays with ``"_<key>"`` masks, nested dicts) -> SB3's
    list of ``num_envs`` per-env dicts (a key only where its mask is True)."""
    out: list[dict] = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get(f"_{key}")
        mask = np.ones(num_envs, bool) if mask is None else np.asarray(mask, bool)
        if isinstance(value, dict):
            sub = list_infos(value, num_envs)
            for i in np.flatnonzero(mask):
                out[i][key] = sub[i]
        else:
            for i in np.flatnonzero(mask):
                out[i][key] = value[i]
    return out


def _single_envs(venv: VectorEnv):
    """The sub-environments of a sync vector env (None for any other)."""
    return venv.envs if isinstance(venv, SyncVectorEnv) else None


class SB3VecEnv(VecEnv):
    """stable-baselines3's ``VecEnv`` over a gymnasium ``VectorEnv``.

    Args:
        vector_env: any ``gymnasium.vector.VectorEnv`` with ``single_observation_space``,
            ``single_action_space`` and one of gymnasium's autoreset modes
            (``metadata["autoreset_mode"]``). ``SAME_STEP``: the ended envs' final
            observation and info are taken from ``info["final_obs"/"final_info"]``;
            ``NEXT_STEP`` (gymnasium's default) or ``DISABLED``: the ended envs are reset
            right away with ``reset(options={"reset_mask": done})``, so the vector env's
            own next-step reset never happens.

    ``step`` returns ``(obs, rewards (N,) float32, dones (N,) bool, infos)``: ``obs`` as
    the vector env batches it (``(N, D)`` array or dict of ``(N, ...)``); where an env
    ended, ``obs`` holds the first observation of its next episode, ``infos[i]`` is the
    final step's info plus ``"terminal_observation"`` (its last observation) and
    ``"TimeLimit.truncated"`` (ended by truncation, not termination); the reset's info is
    in ``reset_infos[i]``.

    ``seed(s)`` seeds the next reset: env ``i`` of a sync/async vector env gets ``s + i``,
    a natively batched env (one generator for the batch) gets ``s``. ``get_attr`` /
    ``set_attr`` / ``env_method`` reach the sub-envs of a sync vector env (through
    gymnasium wrappers), all envs of an async one (``indices`` then selects from the
    results; ``set_attr`` sets it everywhere), and the vector env itself when it has no
    sub-envs (the native batch: one value, repeated per index).
    """

    def __init__(self, vector_env: VectorEnv):
        if not isinstance(vector_env, VectorEnv):
            raise ValueError(f"vector_env must be a gymnasium.vector.VectorEnv, got "
                             f"{type(vector_env).__name__}")
        self.venv = vector_env
        try:
            self.autoreset_mode = AutoresetMode(vector_env.metadata.get(
                "autoreset_mode", AutoresetMode.NEXT_STEP))
        except ValueError:
            raise ValueError(f"unknown autoreset mode {vector_env.metadata['autoreset_mode']!r}"
                             ) from None
        self._actions = None
        super().__init__(vector_env.num_envs, vector_env.single_observation_space,
                         vector_env.single_action_space)

    # --- reset / step -------------------------------------------------------------------
    def _reset_seed(self):
        if all(s is None for s in self._seeds):
            return None
        if isinstance(self.venv, (SyncVectorEnv, AsyncVectorEnv)):
            return [None if s is None else int(s) for s in self._seeds]
        return int(self._seeds[0])

    def _reset_options_arg(self) -> dict | None:
        opts = self._options
        if all(not o for o in opts):
            return None
        if any(o != opts[0] for o in opts):
            raise ValueError("SB3VecEnv passes one options dict to the vector env's reset: "
                             "set_options with the same options for every env")
        return dict(opts[0])

    def reset(self):
        obs, info = self.venv.reset(seed=self._reset_seed(), options=self._reset_options_arg())
        self.reset_infos = list_infos(info, self.num_envs)
        self._reset_seeds()
        super()._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        terminated = np.asarray(terminated, bool)
        truncated = np.asarray(truncated, bool)
        dones = terminated | truncated
        info = dict(info)
        final_obs, final_info = info.pop("final_obs", None), info.pop("final_info", None)
        info.pop("_final_obs", None), info.pop("_final_info", None)
        infos = list_infos(info, self.num_envs)
        ended = np.flatnonzero(dones)
        if len(ended):
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                if final_obs is None:
                    raise RuntimeError("a SAME_STEP vector env ended an episode without "
                                       "info['final_obs']")
                finals = (list_infos(final_info, self.num_envs) if final_info is not None
                          else [{} for _ in range(self.num_envs)])
                for i in ended:
                    self.reset_infos[i] = infos[i]
                    infos[i] = finals[i]
                    infos[i]["terminal_observation"] = final_obs[i]
            else:
                for i in ended:
                    infos[i]["terminal_observation"] = _take(obs, i)
                obs_new, reset_info = self.venv.reset(options={"reset_mask": dones.copy()})
                resets = list_infos(reset_info, self.num_envs)
                for i in ended:
                    self.reset_infos[i] = resets[i]
                obs = obs_new
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # --- attributes and methods -----------------------------------------------------------
    def _indices(self, indices) -> list[int]:
        return [int(i) for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        idx = self._indices(indices)
        envs = _single_envs(self.venv)
        if envs is not None:
            return [envs[i].get_wrapper_attr(attr_name) for i in idx]
        if isinstance(self.venv, AsyncVectorEnv):
            values = self.venv.get_attr(attr_name)
            return [values[i] for i in idx]
        return [getattr(self.venv, attr_name)] * len(idx)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        idx = self._indices(indices)
        envs = _single_envs(self.venv)
        if envs is not None:
            for i in idx:
                envs[i].set_wrapper_attr(attr_name, value)
        elif isinstance(self.venv, AsyncVectorEnv):
            self.venv.set_attr(attr_name, value)
        else:
            setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None,
                   **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        envs = _single_envs(self.venv)
        if envs is not None:
            return [envs[i].get_wrapper_attr(method_name)(*method_args, **method_kwargs)
                    for i in idx]
        if isinstance(self.venv, AsyncVectorEnv):
            values = self.venv.call(method_name, *method_args, **method_kwargs)
            return [values[i] for i in idx]
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result] * len(idx)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        idx = self._indices(indices)
        envs = _single_envs(self.venv)
        if envs is None:
            return [False] * len(idx)
        from stable_baselines3.common.env_util import is_wrapped
        return [is_wrapped(envs[i], wrapper_class) for i in idx]

    def get_images(self) -> Sequence[np.ndarray | None]:
        envs = _single_envs(self.venv)
        if envs is not None:
            return [env.render() for env in envs]
        if isinstance(self.venv, AsyncVectorEnv):
            return list(self.venv.call("render"))
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)


def _single_env(env_kwargs: dict):
    from .env import StereoSoccerEnv
    return StereoSoccerEnv(**env_kwargs)


def _native_possible(env_kwargs: dict) -> bool:
    """True when the native vector env steps these env keywords (synthetic sensor, feature or
    agent observation, no tracking, no frames), judged on the single env they make."""
    if env_kwargs.get("render_mode") is not None:
        return False
    env = _single_env(env_kwargs)
    try:
        c = env.config
        return c.sensor == "synthetic" and c.obs_mode in ("features", "agent") and not c.tracking
    finally:
        env.close()


def make_vector_env(num_envs: int, *, vectorization: str = "auto",
                    autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
                    **env_kwargs) -> VectorEnv:
    """A gymnasium vector env of ``num_envs`` ``StereoSoccer-v0`` envs with ``env_kwargs``
    (keywords of :class:`sim.env.StereoSoccerEnv`).

    ``vectorization``: ``"native"`` (:class:`sim.vector.StereoSoccerVectorEnv`, synthetic
    sensor without tracking), ``"sync"`` / ``"async"`` (single envs; async workers are
    spawned, never forked) or ``"auto"``: native where it can step these settings, else
    sync."""
    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got "
                         f"{vectorization!r}")
    if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    if vectorization == "auto":
        vectorization = "native" if _native_possible(env_kwargs) else "sync"
    if vectorization == "native":
        from .vector import StereoSoccerVectorEnv
        return StereoSoccerVectorEnv(int(num_envs), autoreset_mode=autoreset_mode,
                                     **env_kwargs)
    fns = [_EnvFactory(env_kwargs) for _ in range(int(num_envs))]
    if vectorization == "sync":
        return SyncVectorEnv(fns, autoreset_mode=autoreset_mode)
    return AsyncVectorEnv(fns, context="spawn", autoreset_mode=autoreset_mode)


class _EnvFactory:
    """A picklable ``() -> StereoSoccerEnv(**env_kwargs)`` (for async workers). Each env gets
    its own copy of the keywords, so a ``task=`` object (which holds the episode's state) is
    never shared between envs."""

    def __init__(self, env_kwargs: dict):
        self.env_kwargs = dict(env_kwargs)

    def __call__(self):
        return _single_env(copy.deepcopy(self.env_kwargs))


def make_sb3_vec_env(num_envs: int, seed: int | None = 0, *, vectorization: str = "auto",
                     **env_kwargs) -> SB3VecEnv:
    """:class:`SB3VecEnv` over :func:`make_vector_env` ``(num_envs, vectorization=...,
    **env_kwargs)``, seeded with ``seed`` at its first reset (None: unseeded). Any env
    keyword passes through (e.g. ``synthetic_noise=...`` where the env has it)."""
    venv = SB3VecEnv(make_vector_env(num_envs, vectorization=vectorization, **env_kwargs))
    if seed is not None:
        venv.seed(int(seed))
    return venv


class ModelPolicy:
    """A saved stable-baselines3 model (``.zip``) as a ``policy(obs, info) -> action``:
    the deterministic action of its policy network on the env's observation.

    Attributes:
        model: the loaded algorithm (PPO by default: ``algorithm`` names another class of
            ``stable_baselines3``).
        env_kwargs: the env keywords it was trained with (saved with the model by
            :func:`sim.cli.train.main`; ``{}`` if the model has none), which the env it
            plays in needs (``obs_mode``, ``task``, ...).
    """

    def __init__(self, path, algorithm: str = "PPO", device: str = "cpu"):
        import stable_baselines3
        cls = getattr(stable_baselines3, algorithm, None)
        if cls is None:
            raise ValueError(f"unknown stable-baselines3 algorithm {algorithm!r}")
        self.path = str(path)
        self.model = cls.load(self.path, device=device)
        self.env_kwargs = dict(getattr(self.model, ENV_KWARGS_ATTR, None) or {})

    def reset(self, env):
        space = env.observation_space
        if space.shape != self.model.observation_space.shape:
            raise ValueError(f"the model expects observations of shape "
                             f"{self.model.observation_space.shape}, the env gives "
                             f"{space.shape}: make the env with {self.env_kwargs}")

    def __call__(self, obs, info):
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)


# ------------------------------------------------------------------------------- evaluation
def run_episode(env, policy, seed: int) -> dict:
    """One episode of ``policy`` (``policy(obs, info) -> action``, optional ``reset(env)``)
    in ``env`` from ``env.reset(seed=seed)``, to its end. Returns ``{"return",
    "waypoints", "steps", "track_errors" (per-step EKF track position error, m; the global
    fix's where the env has no track), "fix_errors"}``; the same seed gives the same start
    on every sensor and for every policy."""
    obs, info = env.reset(seed=int(seed))
    if hasattr(policy, "reset"):
        policy.reset(env)
    total, steps, track_err, fix_err = 0.0, 0, [], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += float(reward)
        steps += 1
        fix_err.append(float(info.get("position_error", np.nan)))
        track_err.append(float(info.get("track_position_error", fix_err[-1])))
        if terminated or truncated:
            break
    return {"return": total, "waypoints": int(info.get("waypoints_reached", 0)),
            "steps": steps, "track_errors": track_err, "fix_errors": fix_err}


def summarize(episodes: list[dict]) -> dict:
    """``{"episodes", "return_mean", "return_sem", "waypoints_mean",
    "position_error_median", "fix_error_median", "returns"}`` of :func:`run_episode`
    results (position errors: the median over every step of every episode, NaN steps left
    out; the track's, and the global fix's)."""
    r = np.array([e["return"] for e in episodes], dtype=float)
    n = len(r)

    def med(key):
        v = np.concatenate([np.asarray(e[key], float) for e in episodes]) if n else np.array([])
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else float("nan")

    return {"episodes": n, "return_mean": float(r.mean()) if n else float("nan"),
            "return_sem": float(r.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"),
            "waypoints_mean": float(np.mean([e["waypoints"] for e in episodes])) if n
            else float("nan"),
            "position_error_median": med("track_errors"), "fix_error_median": med("fix_errors"),
            "returns": r.tolist()}


def paired_difference(a: Sequence[float], b: Sequence[float]) -> dict:
    """``{"mean", "se", "z", "episodes"}`` of the per-episode differences ``a - b`` (episodes
    paired by start state), ``se = std(ddof=1) / sqrt(n)``, ``z = mean / se``."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if d.ndim != 1 or len(d) < 2:
        raise ValueError(f"need two equal-length sequences of >= 2 returns, got {d.shape}")
    se = float(d.std(ddof=1) / np.sqrt(len(d)))
    mean = float(d.mean())
    return {"mean": mean, "se": se, "z": mean / se if se > 0 else float("inf") * np.sign(mean),
            "episodes": int(len(d))}
