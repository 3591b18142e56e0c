"""The environment's "physics": a kinematic unicycle base with a pan head.

No dynamics: a command ``(v, omega, pan_rate)`` is held for one control period ``dt`` and
integrated exactly (a circular arc for ``omega != 0``;
:func:`localization.motion.unicycle_step`). The base is clipped to the field
rectangle minus a margin and the head to its pan limits. Nothing here knows about
cameras, landmarks or rewards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from localization import wrap_angle
from localization.motion import unicycle_step


@dataclass(frozen=True)
class RobotState:
    """The robot at one instant.

    Attributes:
        pose: ``(3,)`` true ``[x, y, theta]`` (m, m, rad; theta in ``[-pi, pi)``).
        pan: head pan angle (rad), within the pan limits.
        command: ``(3,)`` the command ``[v, omega, pan_rate]`` (m/s, rad/s, rad/s) that led
            here, after scaling and clipping (zeros after a reset).
    """

    pose: np.ndarray
    pan: float
    command: np.ndarray


@dataclass(frozen=True)
class KinematicRobot:
    """Unicycle base + pan joint on a rectangular field.

    Attributes:
        field_length, field_width: the field (m), centred on the world origin.
        margin: how far (m) the robot centre must stay inside the field boundary.
        pan_limit: the head turns within ``+-pan_limit`` (rad).
        max_speed: forward speed at action 1 (m/s); action -1 drives backwards as fast.
        max_turn_rate: base turn rate at action 1 (rad/s).
        max_pan_rate: head pan rate at action 1 (rad/s).
    """

    field_length: float
    field_width: float
    margin: float
    pan_limit: float
    max_speed: float
    max_turn_rate: float
    max_pan_rate: float

    def __post_init__(self):
        for name in ("field_length", "field_width", "pan_limit", "max_speed", "max_turn_rate",
                     "max_pan_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not (0 <= self.margin < min(self.field_length, self.field_width) / 2):
            raise ValueError(f"margin must be in [0, half the field's smaller side), got "
                             f"{self.margin!r}")

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 2)`` ``[[x_min, x_max], [y_min, y_max]]`` of the robot centre (m)."""
        hx = self.field_length / 2 - self.margin
        hy = self.field_width / 2 - self.margin
        return np.array([[-hx, hx], [-hy, hy]])

    def scale_action(self, action) -> np.ndarray:
        """Map a normalised action ``(3,)`` in ``[-1, 1]`` to ``[v, omega, pan_rate]``.

        Raises ValueError for a wrong shape or NaN; values outside ``[-1, 1]`` are clipped.
        """
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) [speed, turn, pan], got {a.shape}")
        if np.isnan(a).any():
            raise ValueError(f"action contains NaN: {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        return a * np.array([self.max_speed, self.max_turn_rate, self.max_pan_rate])

    def clip_pose(self, pose) -> np.ndarray:
        """``pose (3,)`` with the position clipped to :attr:`bounds` and theta wrapped."""
        hx = self.field_length / 2 - self.margin
        hy = self.field_width / 2 - self.margin
        x, y, th = (float(v) for v in np.asarray(pose, dtype=float))
        # Scalar min/max: np.clip on scalars costs more than the whole kinematics.
        return np.array([min(max(x, -hx), hx), min(max(y, -hy), hy), float(wrap_angle(th))])

    def clip_pan(self, pan) -> float:
        return min(max(float(pan), -self.pan_limit), self.pan_limit)

    def reset(self, pose, pan=0.0) -> RobotState:
        """A state at ``pose``/``pan`` (clipped to the field and the pan limits)."""
        return RobotState(self.clip_pose(pose), self.clip_pan(pan), np.zeros(3))

    def step(self, state: RobotState, command, dt: float) -> RobotState:
        """Integrate ``command = [v, omega, pan_rate]`` (already scaled) for ``dt`` seconds."""
        v, w, pan_rate = (float(c) for c in command)
        pose = self.clip_pose(unicycle_step(state.pose, v, w, dt))  # the exact arc
        return RobotState(pose, self.clip_pan(state.pan + pan_rate * dt),
                          np.array([v, w, pan_rate]))
