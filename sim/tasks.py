"""Tasks: what the agent is asked to do (starting state, reward terms, termination).

A task sees the true robot state and the pipeline's estimate, never images, so another
task is a small subclass of :class:`Task`, not a fork of the environment. The reward is
the sum of the terms that :meth:`Task.reward` returns (the environment puts each term in
``info`` as ``"reward_<name>"``).

The native vector env (:mod:`sim.vector`) calls the batched twins :meth:`Task.initial_states`,
:meth:`Task.rewards` and :meth:`Task.terminations`. By default each loops over the
one-robot method, so every task works there; :class:`ActiveLocalizationTask` has array
versions. An array version is used only while the one-robot method it mirrors is the one
of the class that wrote it, so a subclass that overrides ``reward`` alone is looped over,
never scored by its parent's arrays.
"""
from __future__ import annotations

import math

import numpy as np

from localization import wrap_angle

from localization.globalfix import FixBatch
from localization.pipeline import Fix
from .robot import KinematicRobot, RobotState


def _mirrors(task, method: str, owner: type) -> bool:
    """True when ``task``'s one-robot ``method`` is ``owner``'s own, so that ``owner``'s
    array version of it computes the same thing."""
    return getattr(type(task), method) is getattr(owner, method)


class Task:
    """Base task: uniform random start, zero reward, never terminates."""

    #: names of the reward terms, in the order :meth:`reward` returns them
    reward_terms: tuple[str, ...] = ()

    def initial_state(self, robot: KinematicRobot, landmarks_xy: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """``(pose (3,), pan)``: uniform on the field (inside ``robot.bounds``), uniform
        heading, head straight ahead."""
        b = robot.bounds
        pose = np.array([rng.uniform(b[0, 0], b[0, 1]), rng.uniform(b[1, 0], b[1, 1]),
                         rng.uniform(-math.pi, math.pi)])
        return pose, 0.0

    def reward(self, state: RobotState, estimate: Fix) -> dict[str, float]:
        """Reward terms (name -> float) for arriving in ``state`` with ``estimate``."""
        return {}

    def terminated(self, state: RobotState, estimate: Fix) -> bool:
        return False

    def begin(self, robot: KinematicRobot, pose: np.ndarray, rng: np.random.Generator) -> None:
        """Called by the env once the episode's start ``pose (3,)`` is set (after the reset
        options): a task with an episode state of its own draws it here. Default: nothing
        (draws nothing)."""

    def info(self) -> dict:
        """Extra ``info`` entries of the current step (default: none)."""
        return {}

    # --- batched twins (sim.vector) -----------------------------------------------------
    def initial_states(self, robot: KinematicRobot, landmarks_xy: np.ndarray,
                       rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(poses (n, 3), pans (n,))`` drawn like :meth:`initial_state` (the same
        distribution, not the same random stream)."""
        if _mirrors(self, "initial_state", Task):
            b = robot.bounds
            poses = np.column_stack([rng.uniform(b[0, 0], b[0, 1], n),
                                     rng.uniform(b[1, 0], b[1, 1], n),
                                     rng.uniform(-math.pi, math.pi, n)])
            return poses, np.zeros(n)
        states = [self.initial_state(robot, landmarks_xy, rng) for _ in range(n)]
        poses = np.array([np.asarray(p, dtype=float) for p, _ in states]).reshape(n, 3)
        return poses, np.array([float(pan) for _, pan in states]).reshape(n)

    def rewards(self, poses: np.ndarray, pans: np.ndarray, commands: np.ndarray,
                fixes: FixBatch) -> dict[str, np.ndarray]:
        """:meth:`reward` of ``n`` robots: term name -> ``(n,)`` floats. ``poses (n, 3)``,
        ``pans (n,)``, ``commands (n, 3)`` (as in :class:`sim.robot.RobotState`) and their
        fixes."""
        if _mirrors(self, "reward", Task):
            return {}
        terms = [self.reward(RobotState(poses[k].copy(), float(pans[k]), commands[k].copy()),
                             fixes.fix(k)) for k in range(len(poses))]
        names = list(terms[0]) if terms else list(self.reward_terms)
        return {name: np.array([float(t[name]) for t in terms]) for name in names}

    def begin_batch(self, robot: KinematicRobot, idx: np.ndarray, poses: np.ndarray,
                    rng: np.random.Generator, num_envs: int) -> None:
        """:meth:`begin` of the native vector env's envs ``idx (k,)`` (of ``num_envs``), now
        at ``poses (k, 3)``. Default: nothing."""

    def infos(self, num_envs: int) -> dict[str, np.ndarray]:
        """:meth:`info` of every env of the native vector env: key -> ``(num_envs, ...)``."""
        return {}

    def terminations(self, poses: np.ndarray, pans: np.ndarray, commands: np.ndarray,
                     fixes: FixBatch) -> np.ndarray:
        """:meth:`terminated` of ``n`` robots: ``(n,)`` bool (arguments as :meth:`rewards`)."""
        if _mirrors(self, "terminated", Task):
            return np.zeros(len(poses), bool)
        return np.array([bool(self.terminated(
            RobotState(poses[k].copy(), float(pans[k]), commands[k].copy()), fixes.fix(k)))
            for k in range(len(poses))], dtype=bool)


class ActiveLocalizationTask(Task):
    """Keep a correct, low-uncertainty pose estimate while moving.

    Reward terms (their sum is the reward, in ``[-2, motion_weight]``):

    =============== ===================================================================
    ``error``       ``-min(|p_hat - p| / error_scale, 1)`` (position error, m); -1 with
                    no estimate
    ``uncertainty`` ``-min(sqrt(trace Sigma_p) / sigma_scale, 1)``; -1 with no estimate
    ``motion``      ``motion_weight * min(|v| / speed_scale, 1)``: standing still next
                    to a landmark is not the whole job
    =============== ===================================================================

    Start: uniform position on the field and a random head pan in ``+-pan_limit/2``,
    with the base turned so that the nearest landmark is straight ahead of the head (the
    first observation is localizable). Never terminates (episodes end by truncation).
    """

    reward_terms = ("error", "uncertainty", "motion")

    def __init__(self, error_scale: float = 0.25, sigma_scale: float = 0.25,
                 motion_weight: float = 0.1, speed_scale: float = 0.2):
        for name, v in (("error_scale", error_scale), ("sigma_scale", sigma_scale),
                        ("speed_scale", speed_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not (math.isfinite(motion_weight) and motion_weight >= 0):
            raise ValueError(f"motion_weight must be >= 0, got {motion_weight!r}")
        self.error_scale = float(error_scale)
        self.sigma_scale = float(sigma_scale)
        self.motion_weight = float(motion_weight)
        self.speed_scale = float(speed_scale)

    def initial_state(self, robot, landmarks_xy, rng):
        b = robot.bounds
        xy = np.array([rng.uniform(b[0, 0], b[0, 1]), rng.uniform(b[1, 0], b[1, 1])])
        pan = rng.uniform(-0.5, 0.5) * robot.pan_limit
        d = np.asarray(landmarks_xy, dtype=float) - xy
        near = d[np.argmin(np.hypot(d[:, 0], d[:, 1]))]
        theta = float(wrap_angle(math.atan2(near[1], near[0]) - pan))
        return np.array([xy[0], xy[1], theta]), float(pan)

    def reward(self, state, estimate):
        motion = self.motion_weight * min(abs(float(state.command[0])) / self.speed_scale, 1.0)
        if not estimate.valid:
            return {"error": -1.0, "uncertainty": -1.0, "motion": motion}
        err = float(np.hypot(*(estimate.mean[:2] - state.pose[:2])))
        return {"error": -min(err / self.error_scale, 1.0),
                "uncertainty": -min(estimate.position_sigma / self.sigma_scale, 1.0),
                "motion": motion}

    def initial_states(self, robot, landmarks_xy, rng, n):
        if not _mirrors(self, "initial_state", ActiveLocalizationTask):
            return super().initial_states(robot, landmarks_xy, rng, n)
        b = robot.bounds
        xy = np.column_stack([rng.uniform(b[0, 0], b[0, 1], n), rng.uniform(b[1, 0], b[1, 1], n)])
        pan = rng.uniform(-0.5, 0.5, n) * robot.pan_limit
        d = np.asarray(landmarks_xy, dtype=float)[None] - xy[:, None]     # (n, L, 2)
        near = d[np.arange(n), np.argmin(np.hypot(d[..., 0], d[..., 1]), axis=1)]
        theta = wrap_angle(np.arctan2(near[:, 1], near[:, 0]) - pan)
        return np.column_stack([xy, theta]), pan

    def rewards(self, poses, pans, commands, fixes):
        if not _mirrors(self, "reward", ActiveLocalizationTask):
            return super().rewards(poses, pans, commands, fixes)
        motion = self.motion_weight * np.minimum(np.abs(commands[:, 0]) / self.speed_scale, 1.0)
        valid = fixes.valid
        with np.errstate(invalid="ignore"):  # NaN where there is no fix, replaced by -1
            err = np.hypot(fixes.mean[:, 0] - poses[:, 0], fixes.mean[:, 1] - poses[:, 1])
            error = np.where(valid, -np.minimum(err / self.error_scale, 1.0), -1.0)
            sigma = np.where(valid, -np.minimum(fixes.position_sigma / self.sigma_scale, 1.0),
                             -1.0)
        return {"error": error, "uncertainty": sigma, "motion": motion}


class WaypointsTask(ActiveLocalizationTask):
    """Drive through a seeded sequence of targets on the field.

    Each episode draws ``n_waypoints`` targets ``(x, y)`` uniform on the field shrunk by
    ``target_margin``, each at least ``min_separation`` from the one before (and the first
    from the start). Only the current target counts; it is *reached* when the **true**
    position comes within ``reach_radius`` of it, and the next one becomes current.
    The agent has to stay localized to get there: the target is in field coordinates.

    Reward terms (their sum is the reward):

    =============== ===================================================================
    ``progress``    ``progress_scale x`` (distance to the current target before the
                    step - after it), on the true pose (m; one full-speed step straight
                    at it is ``progress_scale x max_speed x dt``)
    ``reached``     ``reach_bonus`` on the step the target is reached, else 0
    =============== ===================================================================

    Start: as :class:`ActiveLocalizationTask` (uniform, nearest landmark ahead of the head).
    Terminates when the last target is reached; otherwise the episode ends by truncation
    after :attr:`max_episode_steps` (300) steps. ``task="waypoints"`` sets the env's
    :attr:`env_defaults` unless given: ``tracking=True``, 300 steps, odometry errors
    ``odometry_sigma_v=0.1``, ``odometry_sigma_omega=0.4``. ``info``: ``target (2,)`` (the
    current target) and ``waypoints_reached`` (int, this episode).
    """

    reward_terms = ("progress", "reached")
    #: episode length that ``task="waypoints"`` gives the env
    max_episode_steps = 300
    #: env settings that ``task="waypoints"`` implies unless they are given: the EKF track,
    #: 300 steps, and a slipping base (odometry errors 5x and 8x the defaults). With the
    #: default odometry the track stays within ~1 cm and driving from it scores what driving
    #: from the true pose does (goto 79.6 vs 79.4, 10 seeds): nothing to gain by localizing.
    env_defaults = {"tracking": True, "max_episode_steps": 300, "odometry_sigma_v": 0.1,
                    "odometry_sigma_omega": 0.4}

    def __init__(self, n_waypoints: int = 20, reach_radius: float = 0.05,
                 progress_scale: float = 10.0, reach_bonus: float = 2.0,
                 target_margin: float = 0.25, min_separation: float = 0.6):
        super().__init__()
        if not (isinstance(n_waypoints, (int, np.integer)) and n_waypoints >= 1):
            raise ValueError(f"n_waypoints must be an integer >= 1, got {n_waypoints!r}")
        for name, v in (("reach_radius", reach_radius), ("progress_scale", progress_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name, v in (("reach_bonus", reach_bonus), ("target_margin", target_margin),
                        ("min_separation", min_separation)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        self.n_waypoints = int(n_waypoints)
        self.reach_radius = float(reach_radius)
        self.progress_scale = float(progress_scale)
        self.reach_bonus = float(reach_bonus)
        self.target_margin = float(target_margin)
        self.min_separation = float(min_separation)
        # one-robot episode state (env); the batched state lives in self._batch
        self.waypoints = np.full((self.n_waypoints, 2), np.nan)
        self.index = 0
        self._dist = math.nan
        self._batch = None

    # --- drawing ----------------------------------------------------------------------
    def _target_bounds(self, robot: KinematicRobot) -> np.ndarray:
        b = np.array([[-robot.field_length / 2, robot.field_length / 2],
                      [-robot.field_width / 2, robot.field_width / 2]])
        m = min(self.target_margin, 0.49 * robot.field_width, 0.49 * robot.field_length)
        return b + np.array([[m, -m], [m, -m]])

    def draw_waypoints(self, start_xy: np.ndarray, rng: np.random.Generator,
                       bounds: np.ndarray) -> np.ndarray:
        """``(k, n_waypoints, 2)`` targets for ``k`` starts ``start_xy (k, 2)``, each at
        least ``min_separation`` from its predecessor (redrawn until it is; after 50 tries
        the last draw stands)."""
        start_xy = np.asarray(start_xy, dtype=float).reshape(-1, 2)
        k = len(start_xy)
        out = np.empty((k, self.n_waypoints, 2))
        prev = start_xy
        for j in range(self.n_waypoints):
            pts = rng.uniform(bounds[:, 0], bounds[:, 1], (k, 2))
            for _ in range(50):
                close = np.hypot(*(pts - prev).T) < self.min_separation
                if not close.any():
                    break
                pts[close] = rng.uniform(bounds[:, 0], bounds[:, 1], (int(close.sum()), 2))
            out[:, j] = pts
            prev = pts
        return out

    # --- one robot ----------------------------------------------------------------------
    def begin(self, robot, pose, rng):
        pose = np.asarray(pose, dtype=float)
        bounds = self._target_bounds(robot)
        self.waypoints = self.draw_waypoints(pose[None, :2], rng, bounds)[0]
        self.index = 0
        self._dist = float(np.hypot(*(self.waypoints[0] - pose[:2])))

    @property
    def target(self) -> np.ndarray:
        """``(2,)`` the current target (the last one once all are reached)."""
        return self.waypoints[min(self.index, self.n_waypoints - 1)].copy()

    def reward(self, state, estimate):
        d = float(np.hypot(*(self.target - state.pose[:2])))
        progress = self.progress_scale * (self._dist - d)
        reached = 0.0
        if self.index < self.n_waypoints and d <= self.reach_radius:
            reached = self.reach_bonus
            self.index += 1
            d = float(np.hypot(*(self.target - state.pose[:2])))
        self._dist = d
        return {"progress": progress, "reached": reached}

    def terminated(self, state, estimate):
        return self.index >= self.n_waypoints

    def info(self):
        return {"target": self.target, "waypoints_reached": int(self.index)}

    # --- batched twins --------------------------------------------------------------------
    def begin_batch(self, robot, idx, poses, rng, num_envs):
        b = self._batch
        if b is None or len(b["index"]) != num_envs:
            b = self._batch = {"waypoints": np.full((num_envs, self.n_waypoints, 2), np.nan),
                               "index": np.zeros(num_envs, np.int64),
                               "dist": np.full(num_envs, np.nan)}
        idx = np.asarray(idx)
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        b["waypoints"][idx] = self.draw_waypoints(poses[:, :2], rng,
                                                 self._target_bounds(robot))
        b["index"][idx] = 0
        b["dist"][idx] = np.hypot(*(b["waypoints"][idx, 0] - poses[:, :2]).T)

    def _targets(self) -> np.ndarray:
        b = self._batch
        k = np.minimum(b["index"], self.n_waypoints - 1)
        return b["waypoints"][np.arange(len(k)), k]

    def rewards(self, poses, pans, commands, fixes):
        if not _mirrors(self, "reward", WaypointsTask):
            return Task.rewards(self, poses, pans, commands, fixes)
        b = self._batch
        d = np.hypot(*(self._targets() - poses[:, :2]).T)
        progress = self.progress_scale * (b["dist"] - d)
        hit = (b["index"] < self.n_waypoints) & (d <= self.reach_radius)
        b["index"][hit] += 1
        d = np.where(hit, np.hypot(*(self._targets() - poses[:, :2]).T), d)
        b["dist"] = d
        return {"progress": progress, "reached": np.where(hit, self.reach_bonus, 0.0)}

    def terminations(self, poses, pans, commands, fixes):
        if not _mirrors(self, "terminated", WaypointsTask):
            return Task.terminations(self, poses, pans, commands, fixes)
        return self._batch["index"] >= self.n_waypoints

    def infos(self, num_envs):
        if self._batch is None:
            return {}
        return {"target": self._targets(), "waypoints_reached": self._batch["index"].copy()}


#: ``task=`` names of the env: name -> Task class
TASKS = {"active": ActiveLocalizationTask, "waypoints": WaypointsTask}


def make_task(task) -> Task:
    """A :class:`Task` from a name in :data:`TASKS` (or a Task, returned as it is);
    anything else raises ValueError."""
    if isinstance(task, Task):
        return task
    if isinstance(task, str) and task in TASKS:
        return TASKS[task]()
    raise ValueError(f"task must be a sim.tasks.Task or one of {sorted(TASKS)}, got {task!r}")
