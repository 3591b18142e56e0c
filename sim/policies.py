"""Policies worth filming: random, the paper's four trajectory categories, and head control.

A policy is ``policy(obs, info) -> action`` (``Box(-1, 1, (3,))``: forward speed, turn
rate, pan rate). ``reset(env)`` is called after every ``env.reset``; a policy with a
``reset_options`` attribute asks :func:`sim.video.record` to start there.

The trajectory policies are *demonstrations*: they steer the true robot (``info["pose"]``,
ground truth) along the paper's paths. The env's robot is a unicycle, so where a path
asks for sideways motion at a fixed heading (the ``rect`` category) it turns, drives the
side and turns back, rather than strafing. The head, in contrast, is steered the way a
real robot would steer it: from the robot's own *estimate*, never from ground truth.
"""
from __future__ import annotations

import math

import numpy as np

from localization import angle_residual, wrap_angle
from localization.active import best_pan, nearest_landmark_pan

from .trajectories import CATEGORIES, paper_trials

POLICIES = ("random", "track", "active") + CATEGORIES
#: Policies of the waypoints task (``task="waypoints"``), by name: the baselines ``goto``,
#: ``goto_active``, ``zero`` (and ``random``); ``goto_reverse`` also backs up to a target
#: behind it; ``goto_true*`` steer by the true pose (upper bounds, not baselines).
GOTO_POLICIES = ("goto", "goto_active", "goto_reverse", "goto_true", "goto_true_reverse",
                 "zero")


def _env_parts(env):
    u = env.unwrapped
    return u.robot, u.rig, u.config.scene.landmark_positions(), u.config.dt


class PanTracker:
    """Turn the head toward the nearest landmark, as seen from the robot's own estimate.

    Without any estimate yet, the head sweeps back and forth across its range to find a
    landmark; afterwards it aims from the latest valid estimate (stale while no landmark
    is seen, which is what a robot without tracking has).
    """

    def __init__(self, sweep_rate: float = 0.6):
        self.sweep_rate = float(sweep_rate)  # fraction of the max pan rate while searching
        self._last = None
        self._dir = 1.0

    def reset(self, env):
        self.robot, self.rig, self.landmarks, self.dt = _env_parts(env)
        self._last = None
        self._dir = 1.0

    def __call__(self, info) -> float:
        """Pan action in ``[-1, 1]`` for this step."""
        pan = float(info["pan"])
        mean = np.asarray(info["estimate_mean"], dtype=float)
        if np.all(np.isfinite(mean)):
            self._last = mean
        if self._last is None:
            lim = self.robot.pan_limit * 0.95
            if abs(pan) >= lim:
                self._dir = -math.copysign(1.0, pan)
            return self._dir * self.sweep_rate
        target = nearest_landmark_pan(self._last, self.rig, self.landmarks, self.robot.pan_limit)
        step = self.robot.max_pan_rate * self.dt
        return float(np.clip((target - pan) / step, -1.0, 1.0))


class ActivePanTracker(PanTracker):
    """Turn the head toward the pan that most reduces the EKF track's predicted position
    covariance (:func:`localization.active.best_pan`); needs an env made with
    ``tracking=True``. Until the track exists it behaves as :class:`PanTracker`."""

    def reset(self, env):
        super().reset(env)
        if not env.unwrapped.config.tracking:
            raise ValueError("ActivePanTracker needs the env's EKF track: make the env with "
                             "tracking=True")
        self.sigma_u2 = env.unwrapped.config.sigma_u2
        # The vision drops blobs cut by the border: keep a landmark's image radius at
        # 0.5 m (and 2 px) clear of it for the landmark to count.
        r = max(lm.radius for lm in env.unwrapped.config.scene.landmarks)
        self.margin = self.rig.f * r / 0.5 + 2.0

    def __call__(self, info) -> float:
        mean, cov = np.asarray(info["track_mean"]), np.asarray(info["track_cov"])
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            return super().__call__(info)
        pan = float(info["pan"])
        target = best_pan(mean, cov, self.rig, self.landmarks, pan, self.robot.pan_limit,
                          sigma_u2=self.sigma_u2, border_margin_px=self.margin)
        return float(np.clip((target - pan) / (self.robot.max_pan_rate * self.dt), -1.0, 1.0))


class RandomPolicy:
    """Uniform random actions from its own seeded Generator (seed fixed at construction)."""

    def __init__(self, seed: int | None = 0):
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, env):
        self._rng = np.random.default_rng(self.seed)

    def __call__(self, obs, info):
        return self._rng.uniform(-1.0, 1.0, 3).astype(np.float32)


class WaypointPolicy:
    """Steer the base through the poses ``(n, 3)`` of a path, one waypoint per step,
    looping when it ends, with the head from a :class:`PanTracker` (or fixed at 0)."""

    def __init__(self, poses, track_pan: bool = True, tolerance: float = 0.02):
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2:
            raise ValueError(f"poses must be an (n >= 2, 3) array, got shape {poses.shape}")
        self.poses = poses
        self.tolerance = float(tolerance)
        self.pan = PanTracker() if track_pan else None
        self.reset_options = {"pose": poses[0].tolist(), "pan": 0.0}
        self._k = 0

    def reset(self, env):
        self.robot, _, _, self.dt = _env_parts(env)
        self._k = 0
        if self.pan is not None:
            self.pan.reset(env)

    def _base(self, pose):
        target = self.poses[self._k % len(self.poses)]
        d = target[:2] - pose[:2]
        dist = float(np.hypot(*d))
        if dist > self.tolerance:
            bearing = math.atan2(d[1], d[0])
            err = float(angle_residual(bearing, pose[2]))
            if abs(err) > math.pi / 2:  # target behind: back up instead of turning around
                err = float(wrap_angle(err + math.pi))
                dist = -dist
            v = dist / (self.robot.max_speed * self.dt) * max(0.0, math.cos(err))
        else:
            err, v = float(angle_residual(target[2], pose[2])), 0.0
        w = err / (self.robot.max_turn_rate * self.dt)
        # Move on once the waypoint is (nearly) reachable in this step.
        if dist <= self.tolerance + self.robot.max_speed * self.dt and abs(err) < 0.2:
            self._k += 1
        return float(np.clip(v, -1, 1)), float(np.clip(w, -1, 1))

    def __call__(self, obs, info):
        v, w = self._base(np.asarray(info["pose"], dtype=float))
        if self.pan is None:  # hold the head straight ahead
            p = float(np.clip(-info["pan"] / (self.robot.max_pan_rate * self.dt), -1, 1))
        else:
            p = self.pan(info)
        return np.array([v, w, p], dtype=np.float32)


class TrackingWander:
    """Drive a slow, seeded random walk that turns back toward the field centre near the
    boundary (steered from the true pose, like the trajectory policies), while the head
    tracks the nearest landmark (``active=False``) or points where the EKF track gains
    most (``active=True``)."""

    def __init__(self, seed: int | None = 0, active: bool = False, wall_distance: float = 0.3):
        self.seed = seed
        self.wall_distance = float(wall_distance)
        self.pan = ActivePanTracker() if active else PanTracker()

    def reset(self, env):
        self._rng = np.random.default_rng(self.seed)
        self._vw = np.zeros(2)
        self.robot, _, _, self.dt = _env_parts(env)
        self.pan.reset(env)

    def __call__(self, obs, info):
        # A smoothed random command around slow forward motion.
        self._vw = 0.9 * self._vw + 0.1 * self._rng.uniform([-0.2, -1.0], [1.0, 1.0])
        v, w = self._vw
        x, y, th = np.asarray(info["pose"], dtype=float)
        (x_lo, x_hi), (y_lo, y_hi) = self.robot.bounds - [[-self.wall_distance,
                                                            self.wall_distance]]
        if not (x_lo < x < x_hi and y_lo < y < y_hi):
            err = float(angle_residual(math.atan2(-y, -x), th))  # head for the centre
            w = float(np.clip(err / (self.robot.max_turn_rate * self.dt), -1, 1))
            v = 0.5 * max(0.0, math.cos(err))
        return np.array([v, w, self.pan(info)], dtype=np.float32)


class ZeroPolicy:
    """Stand still, head still: the zero action."""

    def reset(self, env):
        pass

    def __call__(self, obs, info):
        return np.zeros(3, dtype=np.float32)


def best_estimate(info) -> np.ndarray | None:
    """The robot's best pose estimate in ``info``: the EKF track when it exists, else this
    step's global fix, else None (``(3,)``)."""
    for key in ("track_mean", "estimate_mean"):
        mean = info.get(key)
        if mean is not None and np.all(np.isfinite(mean)):
            return np.asarray(mean, dtype=float)
    return None


class GotoPolicy:
    """Drive at the task's current target (``info["target"]``) from the robot's estimate
    (:func:`best_estimate`), turning toward it and driving forward as the heading error
    allows; the head follows a :class:`PanTracker` (nearest landmark, ``pan="nearest"``)
    or an :class:`ActivePanTracker` (``pan="active"``; needs ``tracking=True``).

    ``reverse=True`` backs up to a target behind the robot instead of turning round.
    ``pose="true"`` steers by the true pose ``info["pose"]`` instead: an upper bound of
    what perfect localization gives, for measuring, not a policy a robot could run.
    Without an estimate the base turns slowly on the spot while the head searches.
    """

    def __init__(self, pan: str = "nearest", pose: str = "estimate", search_turn: float = 0.3,
                 reverse: bool = False):
        if pan not in ("nearest", "active"):
            raise ValueError(f"pan must be 'nearest' or 'active', got {pan!r}")
        if pose not in ("estimate", "true"):
            raise ValueError(f"pose must be 'estimate' or 'true', got {pose!r}")
        self.pose = pose
        self.search_turn = float(search_turn)
        self.reverse = bool(reverse)
        self.pan = ActivePanTracker() if pan == "active" else PanTracker()

    def reset(self, env):
        self.robot, _, _, self.dt = _env_parts(env)
        self.pan.reset(env)

    def __call__(self, obs, info):
        est = (np.asarray(info["pose"], dtype=float) if self.pose == "true"
               else best_estimate(info))
        pan_info = dict(info)
        if est is not None:
            pan_info["estimate_mean"] = est
        p = self.pan(pan_info)
        target = np.asarray(info.get("target", (np.nan, np.nan)), dtype=float)
        if est is None or not np.all(np.isfinite(target)):
            return np.array([0.0, self.search_turn, p], dtype=np.float32)
        d = target - est[:2]
        dist = float(np.hypot(*d))
        err = float(angle_residual(math.atan2(d[1], d[0]), est[2]))
        sign = 1.0
        if self.reverse and abs(err) > math.pi / 2:  # target behind: back up to it
            err, sign = float(wrap_angle(err + math.pi)), -1.0
        w = float(np.clip(err / (self.robot.max_turn_rate * self.dt), -1.0, 1.0))
        v = float(np.clip(dist / (self.robot.max_speed * self.dt), 0.0, 1.0)
                  * max(0.0, math.cos(err)))
        return np.array([sign * v, w, p], dtype=np.float32)


def make_policy(name: str, *, seed: int | None = 0, trial: int = 0):
    """A policy by name: one of :data:`POLICIES` or :data:`GOTO_POLICIES`, or
    ``"model:PATH"`` (a saved agent, :class:`sim.agents.ModelPolicy`). For a trajectory
    category, ``trial`` picks which of the paper's trials of that category to follow."""
    if name.startswith("model:"):
        from .agents import ModelPolicy  # lazy: stable-baselines3 (extra .[agents])
        return ModelPolicy(name[len("model:"):])
    if name == "goto":
        return GotoPolicy()
    if name == "goto_active":
        return GotoPolicy(pan="active")
    if name == "goto_true":
        return GotoPolicy(pose="true")
    if name == "goto_true_reverse":
        return GotoPolicy(pose="true", reverse=True)
    if name == "goto_reverse":
        return GotoPolicy(reverse=True)
    if name == "zero":
        return ZeroPolicy()
    if name == "random":
        return RandomPolicy(seed)
    if name == "track":
        return TrackingWander(seed)
    if name == "active":
        return TrackingWander(seed, active=True)
    if name in CATEGORIES:
        trials = [t for t in paper_trials() if t.category == name]
        return WaypointPolicy(trials[trial % len(trials)].poses)
    raise ValueError(f"unknown policy {name!r}; choose one of {POLICIES + GOTO_POLICIES} or "
                     "model:PATH")
