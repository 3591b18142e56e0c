"""The robocup world's moving actors: the other robots and the ball, driven by a seeded
random walk (no collisions, no physics: they are mocap bodies that the renderer places).

Each step every actor's velocity takes a Gaussian kick (``accel_sigma`` m/s^2 per axis) and
is capped at its top speed; it moves along it and bounces off the field's edges (the field
minus ``margin``, mirrored). A robot faces where it goes. Every draw comes from the
generator passed in, the same number per step whatever the state, so the same seed gives
the same motion.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActorState:
    """Poses and velocities of the actors.

    Attributes:
        robots: ``(n, 3)`` world poses ``[x, y, theta]`` of the other robots.
        robot_velocity: ``(n, 2)`` their world velocities (m/s).
        ball: ``(2,)`` the ball's ``[x, y]``, or None without a ball.
        ball_velocity: ``(2,)`` its velocity (m/s), or None.
    """

    robots: np.ndarray
    robot_velocity: np.ndarray
    ball: np.ndarray | None
    ball_velocity: np.ndarray | None


def _bounce(pos: np.ndarray, vel: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Mirror positions beyond ``[lo, hi]`` back inside and flip those velocity components."""
    pos, vel = pos.copy(), vel.copy()
    for bound, beyond in ((lo, pos < lo), (hi, pos > hi)):
        pos = np.where(beyond, 2 * bound - pos, pos)
        vel = np.where(beyond, -vel, vel)
    return np.clip(pos, lo, hi), vel  # a step longer than the field stays inside too


def _cap(vel: np.ndarray, top: float) -> np.ndarray:
    speed = np.linalg.norm(vel, axis=-1, keepdims=True)
    return np.where(speed > top, vel * (top / np.maximum(speed, 1e-12)), vel)


class RandomWalkActors:
    """A seeded random-walk policy for ``n_robots`` robots and (optionally) a ball.

    Args:
        field_length, field_width: the field (m), centred on the origin.
        n_robots: the number of other robots (0 or more).
        ball: whether there is a ball.
        robot_speed, ball_speed: top speeds (m/s).
        accel_sigma: the velocity kick's standard deviation per axis (m/s^2).
        margin: actors stay this far (m) inside the field's edges.
    """

    def __init__(self, field_length: float, field_width: float, n_robots: int, ball: bool,
                 *, robot_speed: float = 0.25, ball_speed: float = 0.4,
                 accel_sigma: float = 0.5, margin: float = 0.1):
        for name, v in (("field_length", field_length), ("field_width", field_width),
                        ("robot_speed", robot_speed), ("ball_speed", ball_speed),
                        ("accel_sigma", accel_sigma)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not (isinstance(n_robots, (int, np.integer)) and n_robots >= 0):
            raise ValueError(f"n_robots must be an integer >= 0, got {n_robots!r}")
        half = np.array([field_length / 2, field_width / 2]) - margin
        if not np.all(half > 0):
            raise ValueError(f"margin={margin} leaves no room on a {field_length} x "
                             f"{field_width} m field")
        self.n_robots, self.has_ball = int(n_robots), bool(ball)
        self.robot_speed, self.ball_speed = float(robot_speed), float(ball_speed)
        self.accel_sigma = float(accel_sigma)
        self._lo, self._hi = -half, half

    def reset(self, rng: np.random.Generator) -> ActorState:
        """Uniform positions in the field, uniform headings, velocities along them at up to
        the top speed; draws ``4 (n_robots + 1)`` numbers."""
        n = self.n_robots + 1  # the ball's draws are made even without a ball
        xy = rng.uniform(self._lo, self._hi, size=(n, 2))
        heading = rng.uniform(-math.pi, math.pi, size=n)
        speed = rng.uniform(0.0, 1.0, size=n) * np.r_[np.full(n - 1, self.robot_speed),
                                                      self.ball_speed]
        vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        robots = np.column_stack([xy[:-1], heading[:-1]])
        return ActorState(robots, vel[:-1],
                          xy[-1] if self.has_ball else None, vel[-1] if self.has_ball else None)

    def step(self, state: ActorState, dt: float, rng: np.random.Generator) -> ActorState:
        """The actors ``dt`` seconds later; draws ``2 (n_robots + 1)`` normals."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        kick = self.accel_sigma * dt * rng.standard_normal((self.n_robots + 1, 2))
        vel = _cap(state.robot_velocity + kick[:-1], self.robot_speed)
        xy, vel = _bounce(state.robots[:, :2] + vel * dt, vel, self._lo, self._hi)
        moving = np.linalg.norm(vel, axis=-1) > 1e-9
        theta = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), state.robots[:, 2])
        robots = np.column_stack([xy, theta])
        if not self.has_ball:
            return ActorState(robots, vel, None, None)
        bvel = _cap(state.ball_velocity + kick[-1], self.ball_speed)
        ball, bvel = _bounce(state.ball + bvel * dt, bvel, self._lo, self._hi)
        return ActorState(robots, vel, ball, bvel)
