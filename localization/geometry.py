"""Planar frames and angles: the one place where angles are wrapped.

Frames (see DESIGN.md): world z up, robot pose ``[x, y, theta]`` with theta
counter-clockwise from world x; robot frame X forward, Y left, Z up.
"""
from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles to ``[-pi, pi)``. Works on scalars and arrays of any shape."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def angle_residual(a, b):
    """``a - b`` for angles, wrapped to ``[-pi, pi)``: the single residual function
    that estimators, filters and metrics use for heading differences."""
    return wrap_angle(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def pose_residual(a, b):
    """Residual ``a - b`` of poses ``(..., 3)`` with the heading wrapped."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    r = a - b
    r[..., 2] = angle_residual(a[..., 2], b[..., 2])
    return r


def _frame_args(pose, points, name):
    """``pose (..., 3)`` and ``points (..., 2 or 3)`` as float arrays; ValueError naming the
    argument otherwise (any other trailing size would silently be read as planar)."""
    pose = np.asarray(pose, dtype=float)
    p = np.asarray(points, dtype=float)
    if pose.shape[-1:] != (3,):
        raise ValueError(f"pose must have shape (..., 3) [x, y, theta], got {pose.shape}")
    if p.shape[-1:] not in ((2,), (3,)):
        raise ValueError(f"{name} must have shape (..., 2) or (..., 3), got {p.shape}")
    return pose, p


def world_to_robot(pose, points_world):
    """Express world points ``(..., 2 or 3)`` in the robot frame of ``pose (..., 3)``.

    z (if given) is unchanged: the robot frame's origin is on the ground.
    """
    pose, p = _frame_args(pose, points_world, "points_world")
    dx = p[..., 0] - pose[..., 0]
    dy = p[..., 1] - pose[..., 1]
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    X = c * dx + s * dy
    Y = -s * dx + c * dy
    if p.shape[-1] == 3:
        return np.stack([X, Y, np.broadcast_to(p[..., 2], X.shape)], axis=-1)
    return np.stack([X, Y], axis=-1)


def robot_to_world(pose, points_robot):
    """Inverse of :func:`world_to_robot`."""
    pose, p = _frame_args(pose, points_robot, "points_robot")
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * p[..., 0] - s * p[..., 1]
    y = pose[..., 1] + s * p[..., 0] + c * p[..., 1]
    if p.shape[-1] == 3:
        return np.stack([x, y, np.broadcast_to(p[..., 2], x.shape)], axis=-1)
    return np.stack([x, y], axis=-1)
