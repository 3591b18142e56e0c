"""``StereoSoccer-v0``'s native vector env: N robots stepped at once in numpy.

For the fast RL path only (``sensor="synthetic"``, ``obs_mode="features"``, no tracking):
every stage is already an array computation over robots (unicycle kinematics, the batched
:meth:`sim.sensors.SyntheticStereoSensor.observe` and :class:`sim.sensors.HeadingSensor`,
:func:`localization.globalfix.global_fix_batch`, the task's batched twins in
:mod:`sim.tasks`), so a step of 1024 robots costs a few numpy passes instead of 1024
Python env steps. A rendered config (``sensor="rendered"``, the default) constructs
:class:`sim.vector_rendered.RenderedStereoSoccerVectorEnv` instead (single envs in worker
processes).

    envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=1024,
                        vectorization_mode="vector_entry_point",
                        sensor="synthetic", obs_mode="features")
"""
from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from localization import wrap_angle
from localization import motion
from localization.globalfix import METHODS, FixBatch, global_fix_batch

from .env import EnvConfig, StereoSoccerEnv
from .robot import KinematicRobot
from .tasks import Task, make_task

#: Info keys of every observation (reset and step); a step adds ``reward_<term>``.
INFO_KEYS = ("pose", "pan", "heading", "estimate_mean", "estimate_cov", "estimate_method",
             "estimate_landmarks", "position_error", "position_sigma")
RESET_OPTIONS = ("pose", "pan", "reset_mask")


def unicycle_step(robot: KinematicRobot, poses, pans, commands, dt: float):
    """:meth:`sim.robot.KinematicRobot.step` of ``n`` robots: ``poses (n, 3)``, ``pans (n,)``,
    scaled ``commands (n, 3)`` ``[v, omega, pan_rate]`` held for ``dt`` s -> ``(poses,
    pans)`` (exact arcs: :func:`localization.motion.unicycle_step`, the same field and pan
    clipping)."""
    moved = motion.unicycle_step(poses, commands[:, 0], commands[:, 1], dt)
    return clip_poses(robot, moved), clip_pans(robot, pans + commands[:, 2] * dt)


def clip_poses(robot: KinematicRobot, poses) -> np.ndarray:
    """:meth:`KinematicRobot.clip_pose` of ``poses (n, 3)``."""
    b = robot.bounds
    return np.column_stack([np.clip(poses[:, 0], b[0, 0], b[0, 1]),
                            np.clip(poses[:, 1], b[1, 0], b[1, 1]), wrap_angle(poses[:, 2])])


def clip_pans(robot: KinematicRobot, pans) -> np.ndarray:
    """:meth:`KinematicRobot.clip_pan` of ``pans (n,)``."""
    return np.clip(pans, -robot.pan_limit, robot.pan_limit)


class StereoSoccerVectorEnv(VectorEnv):
    """``num_envs`` independent :class:`sim.env.StereoSoccerEnv` robots, stepped as arrays.

    Built from the same :class:`sim.env.EnvConfig` (every keyword of the single env works)
    and the same pieces: the single env's robot, synthetic stereo and heading sensors,
    spaces, task and pipeline noise; the global fix is the same rule
    (:func:`localization.globalfix.global_fix_batch`).

    Arguments: ``num_envs``; ``config``, ``task`` (a :class:`sim.tasks.Task`; its batched
    twins are used) and the single env's keywords; ``autoreset_mode`` (below). Only
    ``sensor="synthetic"``, ``obs_mode="features"`` or ``"agent"`` (the single env's flat
    vector, :mod:`sim.agent_obs`; here always without a track), ``tracking=False`` and
    ``render_mode=None``; anything else raises ValueError (use ``gym.make_vec(...,
    vectorization_mode="sync")`` or ``"async"``, which run single envs).

    Spaces: ``single_observation_space`` / ``single_action_space`` are the single env's, and
    ``observation_space`` / ``action_space`` their ``gymnasium.vector.utils.batch_space``
    (``features (N, L, 4)``, ``visible (N, L)``, ``pan (N, 1)``, ``heading (N, 1)``;
    actions ``(N, 3)``).

    Episodes: truncated after ``max_episode_steps`` (``gym.make_vec`` passes the id's 200
    unless given; ``None`` never truncates), terminated when the task says so.
    ``autoreset_mode`` (``metadata["autoreset_mode"]``, a ``gymnasium.vector.AutoresetMode``
    or its string): all three of gymnasium's modes are supported:

    * ``NEXT_STEP`` (default): the step after an env ended resets it, ignoring its action;
      it returns the reset observation, reward 0, ``terminated = truncated = False`` and
      the reset's info (so the ``_reward_<term>`` masks are False there).
    * ``SAME_STEP``: an ending env resets in the same step; ``info["final_obs"]`` (object
      array, the final observation dict where it ended, None elsewhere) and
      ``info["final_info"]`` (the final step's info, masked to the ended envs) keep what
      it saw; its observation and info are the reset's.
    * ``DISABLED``: nothing resets by itself; ``reset(options={"reset_mask": mask})``
      resets the ``(N,)`` bool ``mask``'s envs, and stepping an ended env raises.

    Seeding: **one** ``numpy.random.Generator`` draws for the whole batch (the vector env's
    ``np_random``, as gymnasium's own ``CartPoleVectorEnv``), since a generator per env
    costs more than the rest of a step. ``reset(seed=s)`` seeds it through
    ``gymnasium.utils.seeding`` (a ``numpy.random.SeedSequence`` of ``s``); the same seed,
    ``num_envs`` and actions give the same numbers, autoresets included. Env ``i`` is
    therefore *not* the single env seeded with ``s + i``: it has the same distributions
    (tests/test_vector.py checks them), not the same random stream.

    ``reset(options=...)``: ``"pose"`` (``(3,)`` or ``(N, 3)``) and ``"pan"`` (scalar or
    ``(N,)``) set the start as in the single env (clipped to the field and pan limits),
    ``"reset_mask"`` resets only those envs (the others keep their state; the returned
    observation holds their last one, the info covers only the reset envs).

    ``info`` (batched; each key with its ``"_<key>"`` bool mask of the envs it holds):
    ``pose (N, 3)``, ``pan (N,)``, ``heading (N,)``, ``estimate_mean (N, 3)``,
    ``estimate_cov (N, 3, 3)``, ``estimate_method (N,)`` str, ``position_error (N,)``,
    ``position_sigma (N,)`` as in the single env, and on steps ``reward_<term> (N,)`` for
    each task term, and the task's entries (:meth:`sim.tasks.Task.infos`; waypoints:
    ``target (N, 2)``, ``waypoints_reached (N,)``). Unlike the single env,
    ``estimate_landmarks`` is ``(N, 2)`` int indices into :attr:`landmark_names` (``-1``
    unused) and there is no ``detections`` (the observation's ``features`` and ``visible``
    hold them).
    """

    metadata = {"render_modes": [], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __new__(cls, *args, config: EnvConfig | None = None, sensor=None, **kwargs):
        """A rendered config (``sensor="rendered"``, the default) gives a
        :class:`sim.vector_rendered.RenderedStereoSoccerVectorEnv` of single envs. (Called
        with no arguments at all, as unpickling does, it is this class.)"""
        rendered = (sensor == "rendered" if isinstance(sensor, str) else
                    sensor is None and (config.sensor if isinstance(config, EnvConfig)
                                        else EnvConfig.sensor) == "rendered")
        called = bool(args or kwargs) or config is not None or sensor is not None
        if cls is StereoSoccerVectorEnv and rendered and called:
            from .vector_rendered import RenderedStereoSoccerVectorEnv
            kw = dict(kwargs, config=config)
            if sensor is not None:
                kw["sensor"] = sensor
            return RenderedStereoSoccerVectorEnv(*args, **kw)
        return super().__new__(cls)

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, *,
                 config: EnvConfig | None = None, task: Task | None = None,
                 sensor: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **overrides):
        if not (isinstance(num_envs, (int, np.integer)) and not isinstance(num_envs, bool)
                and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if sensor is not None:
            if not isinstance(sensor, str):
                raise ValueError("StereoSoccerVectorEnv takes sensor='synthetic' only, not a "
                                 "sensor object: vectorise a custom sensor with gym.make_vec("
                                 "..., vectorization_mode='sync') or 'async'")
            overrides["sensor"] = sensor
        if task is not None and not isinstance(task, Task):
            task = make_task(task)  # a name; its env defaults, but no tracking here
            for key, value in getattr(task, "env_defaults", {}).items():
                if key != "tracking" and key not in overrides and (
                        config is None or getattr(config, key) == getattr(EnvConfig, key)):
                    overrides[key] = value
        config = (EnvConfig() if config is None else config)
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        config = config.updated(**overrides)  # ValueError for unknown keywords
        wrong = [f"{k}={v!r} (need {need!r})" for k, v, need in (
            ("sensor", config.sensor, "synthetic"), ("tracking", config.tracking, False),
            ("render_mode", render_mode, None)) if v != need]
        if config.obs_mode not in ("features", "agent"):
            wrong.append(f"obs_mode={config.obs_mode!r} (need 'features' or 'agent')")
        if wrong:
            raise ValueError(
                "StereoSoccerVectorEnv steps sensor='synthetic', obs_mode='features' robots "
                f"without tracking or rendering; got {', '.join(wrong)}. For rendered images, "
                "a tracking EKF or frames use gym.make_vec('sim:StereoSoccer-v0', num_envs=N, "
                "vectorization_mode='async') (or 'sync'), which runs single envs; without a "
                "vectorization_mode, gym.make_vec picks this native env (or, for "
                "sensor='rendered', sim.vector_rendered's env of single envs)")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[m.value for m in AutoresetMode]}, got {autoreset_mode!r}") \
                from None
        # The single env is the template: the same validation, spaces and pieces.
        single = StereoSoccerEnv(config=config, task=task)
        self.config, self.task = config, single.task
        self.robot, self.rig = single.robot, single.rig
        self.sensor, self.heading_sensor = single.sensor, single.heading_sensor
        self.landmark_names = single.landmark_names
        self._landmark_xy = config.scene.landmark_positions()[:, :2]
        p = single.pipeline
        self._noise = dict(sigma_u2=p.sigma_u2, sigma_theta2=p.sigma_theta2,
                           sigma_pan2=p.sigma_pan2)
        if config.obs_mode == "agent":
            self._agent_obs = single._agent_obs
            n_lm = len(self.landmark_names)
            self._feat_low = np.full((n_lm, 4), -1, np.float32)
            self._feat_high = np.tile(np.array([single.rig.width, single.rig.height] * 2,
                                               np.float32), (n_lm, 1))
        else:
            feats = single.observation_space["features"]
            self._feat_low, self._feat_high = feats.low, feats.high
        single.close()

        self.num_envs = int(num_envs)
        self.render_mode = None
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "render_fps": config.control_hz,
                         "autoreset_mode": mode}
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        n = self.num_envs
        self._poses = np.zeros((n, 3))
        self._pans = np.zeros(n)
        self._commands = np.zeros((n, 3))
        self._steps = np.zeros(n, np.int64)
        self._done = np.zeros(n, bool)
        self._seen = np.zeros((n, len(self.landmark_names)), bool)
        self._obs = None
        self._action_scale = np.array([config.max_speed, config.max_turn_rate,
                                       config.max_pan_rate])

    # --- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not (isinstance(seed, (int, np.integer))
                                     and not isinstance(seed, bool)):
            raise ValueError(f"seed must be an int or None (one generator seeds the whole "
                             f"batch, see StereoSoccerVectorEnv), got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}; use "
                             f"{list(RESET_OPTIONS)}")
        mask = np.ones(self.num_envs, bool)
        if "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a ({self.num_envs},) bool "
                                 f"array with at least one True, got {options['reset_mask']!r}")
            if self._obs is None:
                raise ValueError("options['reset_mask'] resets some envs of a running batch: "
                                 "call reset() without it first")
        idx = np.flatnonzero(mask)
        poses, pans = self._initial_states(len(idx), idx, options)
        self._start(idx, poses, pans)
        obs, info = self._sense(idx)
        if self._obs is None:
            self._obs = obs
        else:
            _assign(self._obs, idx, obs)
        return _copy(self._obs), _masked(info, idx, self.num_envs)

    def step(self, actions):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        commands = self._scale(actions)
        n = self.num_envs
        if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
            raise ValueError(f"envs {np.flatnonzero(self._done).tolist()} ended and "
                             "autoreset_mode is DISABLED: reset them with "
                             "reset(options={'reset_mask': mask}) before stepping")
        restart = (self._done.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP
                   else np.zeros(n, bool))
        self._poses, self._pans = unicycle_step(self.robot, self._poses, self._pans, commands,
                                                self.config.dt)
        self._commands = commands
        self._steps += 1
        restart_idx = np.flatnonzero(restart)
        if len(restart_idx):  # next-step autoreset: these envs' actions are ignored
            self._start(restart_idx, *self._initial_states(len(restart_idx), restart_idx, {}))
        obs, info = self._sense(np.arange(n))
        fixes = info.pop("_fixes")
        terms = self.task.rewards(self._poses, self._pans, self._commands, fixes)
        reward = np.zeros(n)
        for name, value in terms.items():
            value = np.asarray(value, dtype=float).reshape(n)
            info[f"reward_{name}"] = value
            reward = reward + value
        terminated = np.asarray(self.task.terminations(self._poses, self._pans, self._commands,
                                                       fixes), dtype=bool).reshape(n)
        limit = self.config.max_episode_steps
        truncated = (self._steps >= limit) if limit is not None else np.zeros(n, bool)
        reward[restart], terminated[restart], truncated[restart] = 0.0, False, False
        has_reward = ~restart
        self._done = terminated | truncated
        info.update(self.task.infos(n))  # after the rewards: the task may have moved on
        if self.config.obs_mode == "agent":
            obs = self._agent(np.arange(n), info, fixes)
        info = _masked(info, np.arange(n), n)
        for name in terms:
            if has_reward.any():
                info[f"_reward_{name}"] = has_reward.copy()
                info[f"reward_{name}"][restart] = 0.0
            else:  # gymnasium's convention: a key no env holds is absent
                del info[f"reward_{name}"], info[f"_reward_{name}"]
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self._done.any():
            obs, info = self._same_step_reset(obs, info, terms)
        self._obs = obs
        return _copy(obs), reward, terminated, truncated, info

    def close_extras(self, **kwargs):
        self._obs = None

    # --- pieces ---------------------------------------------------------------------------
    def _same_step_reset(self, obs, info, terms):
        """SAME_STEP: keep the ended envs' final observation and info, then reset them."""
        n = self.num_envs
        done = self._done.copy()  # _start clears it
        ended = np.flatnonzero(done)
        final_obs = np.full(n, None, dtype=object)
        for k in ended:
            final_obs[k] = (obs[k].copy() if isinstance(obs, np.ndarray)
                            else {key: value[k].copy() for key, value in obs.items()})
        final_info = {key: value & done if key.startswith("_") else value.copy()
                      for key, value in info.items()}
        self._start(ended, *self._initial_states(len(ended), ended, {}))
        new_obs, new_info = self._sense(ended)
        new_info.pop("_fixes", None)
        _assign(obs, ended, new_obs)
        for key in INFO_KEYS + tuple(self.task.infos(n)):
            info[key][ended] = new_info[key]
        for name in terms:
            info[f"_reward_{name}"][ended] = False
            if not info[f"_reward_{name}"].any():
                del info[f"reward_{name}"], info[f"_reward_{name}"]
        info["final_obs"], info["_final_obs"] = final_obs, done.copy()
        info["final_info"], info["_final_info"] = final_info, done
        return obs, info

    def _scale(self, actions) -> np.ndarray:
        """``actions (N, 3)`` in ``[-1, 1]`` -> commands ``[v, omega, pan_rate]`` (clipped;
        NaN or a wrong shape raises, as in the single env)."""
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3) [speed, turn, pan] "
                             f"per env, got {a.shape}")
        if np.isnan(a).any():
            bad = np.flatnonzero(np.isnan(a).any(axis=1)).tolist()
            raise ValueError(f"actions contain NaN for envs {bad}")
        return np.clip(a, -1.0, 1.0) * self._action_scale

    def _initial_states(self, n: int, idx, options):
        """The task's starts for ``n`` envs, with ``options["pose"/"pan"]`` applied."""
        poses, pans = self.task.initial_states(self.robot, self._landmark_xy, self.np_random, n)
        if "pose" in options:
            pose = np.asarray(options["pose"], dtype=float)
            if pose.shape == (self.num_envs, 3):
                pose = pose[idx]
            if pose.shape not in ((3,), (n, 3)) or not np.all(np.isfinite(pose)):
                raise ValueError(f"options['pose'] must be finite [x, y, theta], shape (3,) or "
                                 f"({self.num_envs}, 3), got {options['pose']!r}")
            poses = np.broadcast_to(pose, (n, 3)).copy()
        if "pan" in options:
            pan = np.asarray(options["pan"], dtype=float)
            if pan.shape == (self.num_envs,):
                pan = pan[idx]
            if pan.shape not in ((), (n,)) or not np.all(np.isfinite(pan)):
                raise ValueError(f"options['pan'] must be finite angles, a scalar or shape "
                                 f"({self.num_envs},), got {options['pan']!r}")
            pans = np.broadcast_to(pan, (n,)).copy()
        return poses, pans

    def _start(self, idx, poses, pans) -> None:
        """Put envs ``idx`` at the start ``poses``/``pans`` (clipped), zero command and count."""
        self._poses[idx] = clip_poses(self.robot, np.asarray(poses, dtype=float).reshape(-1, 3))
        self._pans[idx] = clip_pans(self.robot, np.asarray(pans, dtype=float).reshape(-1))
        self._commands[idx] = 0.0
        self._steps[idx] = 0
        self._done[idx] = False
        self.task.begin_batch(self.robot, np.asarray(idx), self._poses[idx], self.np_random,
                              self.num_envs)
        self.sensor.reset(np.asarray(idx), self.num_envs)  # per-robot noise states afresh

    def _sense(self, idx):
        """Observe envs ``idx`` at their current state: heading measurement, synthetic
        detections, global fix -> (obs, info) for those envs (info's ``"_fixes"``: the
        :class:`~localization.globalfix.FixBatch`)."""
        poses, pans = self._poses[idx], self._pans[idx]
        rng = self.np_random
        heading = self.heading_sensor.measure(poses[:, 2], rng)
        own = {}  # a corruptor that reports each detection's cov: the fix propagates it
        if hasattr(self.sensor.noise, "draw") and self.config.pixel_noise == "detection":
            _, measured, cov = self.sensor.observe(poses, pans, rng, rows=idx, return_cov=True)
            own = {"pixel_cov": np.nan_to_num(cov[..., [0, 2], :][..., [0, 2]], nan=1.0)}
        else:
            _, measured = self.sensor.observe(poses, pans, rng, rows=idx)  # (n, L, 4), NaN unseen
        fixes = FixBatch(*global_fix_batch(self.rig, measured, self._landmark_xy, heading, pans,
                                           **self._noise, **own), names=self.landmark_names)
        seen = ~np.isnan(measured[..., 0])  # the sensor blanks a whole unseen row
        feats = np.where(seen[..., None], measured, 0.0).astype(np.float32)
        obs = {"features": np.clip(feats, self._feat_low, self._feat_high),
               "visible": seen.astype(np.int8),
               "pan": pans.astype(np.float32)[:, None],
               "heading": heading.astype(np.float32)[:, None]}
        with np.errstate(invalid="ignore"):
            error = np.hypot(fixes.mean[:, 0] - poses[:, 0], fixes.mean[:, 1] - poses[:, 1])
        info = {"pose": poses.copy(), "pan": pans.copy(), "heading": heading,
                "estimate_mean": fixes.mean, "estimate_cov": fixes.cov,
                "estimate_method": np.asarray(METHODS)[fixes.method],
                "estimate_landmarks": fixes.landmarks, "position_error": error,
                "position_sigma": fixes.position_sigma, "_fixes": fixes}
        task_info = self.task.infos(self.num_envs)
        info.update({key: value[idx] for key, value in task_info.items()})
        if self.config.obs_mode == "agent":
            obs = self._agent(idx, info, fixes, seen)
        return obs, info

    def _agent(self, idx, info, fixes, seen=None) -> np.ndarray:
        """The ``obs_mode="agent"`` vectors ``(k, D)`` of envs ``idx`` from their ``info``
        (the measured heading, pans, the task's targets) and ``fixes``; no track here.
        ``seen (k, L)``: the detections (None: those of this step's observation)."""
        idx = np.asarray(idx)
        k = len(idx)
        if seen is None:
            seen = self._seen[idx]
        else:
            self._seen[idx] = seen
        limit = self.config.max_episode_steps or getattr(self.task, "max_episode_steps",
                                                         None) or 200
        target = info.get("target", np.full((k, 2), np.nan))
        nan3 = np.full((k, 3), np.nan)
        return self._agent_obs(fixes.mean, fixes.cov, nan3, np.full((k, 3, 3), np.nan),
                               info["heading"], info["pan"], seen, target,
                               1.0 - self._steps[idx] / limit)


def _masked(info: dict, idx, n: int) -> dict:
    """Per-env info of envs ``idx`` as gymnasium's batched info: ``(n, ...)`` arrays with
    ``"_<key>"`` masks (True at ``idx``); other rows are zero."""
    idx = np.asarray(idx)
    mask = np.zeros(n, bool)
    mask[idx] = True
    out = {}
    for key, value in info.items():
        if key == "_fixes":
            continue
        value = np.asarray(value)
        if len(idx) == n:
            full = value
        else:
            full = np.zeros((n,) + value.shape[1:], value.dtype)
            full[idx] = value
        out[key], out[f"_{key}"] = full, mask.copy()
    return out


def _copy(obs):
    if isinstance(obs, np.ndarray):
        return obs.copy()
    return {key: value.copy() for key, value in obs.items()}


def _assign(dst, idx, src) -> None:
    """``dst[idx] = src`` for a batched observation (an array or a dict of arrays)."""
    if isinstance(dst, np.ndarray):
        dst[idx] = src
    else:
        for key in dst:
            dst[key][idx] = src[key]
