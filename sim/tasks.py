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
