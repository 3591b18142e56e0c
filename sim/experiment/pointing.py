"""Head pointing in the paper's experiment: where the pivoted head looks at each step.

*single*: pan towards the nearest landmark whose bearing (from the pan axis) lies within
the pan limits (if none does, towards the nearest one, clipped to the limit). *two*: among
the landmark pairs whose angular separation fits in the camera's horizontal field of view
less a margin on each side, and whose mid-bearing is within the pan limits, pan to the
mid-bearing of the pair whose farther landmark is closest; if no pair fits, point as for
*single* (the robot then sees one landmark and makes no two-landmark estimate).
"""
from __future__ import annotations

import math

import numpy as np

from localization import angle_residual, world_to_robot


def landmark_bearings(rig, poses, landmarks_xy):
    """Bearing (rad, robot frame, from the pan axis) and range (m) of every landmark.

    ``poses (n, 3)``, ``landmarks_xy (L, 2)`` -> ``(bearing (n, L), ranges (n, L))``.
    """
    rel = world_to_robot(np.asarray(poses)[:, None, :], np.asarray(landmarks_xy)[None, :, :2])
    dx, dy = rel[..., 0] - rig.xc, rel[..., 1]
    return np.arctan2(dy, dx), np.hypot(dx, dy)


def pan_for_single(rig, poses, landmarks_xy, pan_limit):
    """Pan towards the nearest landmark within ``+-pan_limit`` (rad).

    Returns ``(pan (n,), target (n, 2) int)``; ``target[:, 1]`` is -1.
    """
    bearing, ranges = landmark_bearings(rig, poses, landmarks_xy)
    reachable = np.abs(bearing) <= pan_limit
    cost = np.where(reachable, ranges, np.inf)
    nearest_any = np.argmin(ranges, axis=1)
    pick = np.where(reachable.any(axis=1), np.argmin(cost, axis=1), nearest_any)
    rows = np.arange(len(pick))
    pan = np.clip(bearing[rows, pick], -pan_limit, pan_limit)
    return pan, np.column_stack([pick, np.full_like(pick, -1)])


def pan_for_two(rig, poses, landmarks_xy, pan_limit, fov_margin):
    """Pan to the mid-bearing of the closest landmark pair that fits in the field of view.

    A pair fits when its angular separation is at most ``rig.hfov - 2 fov_margin`` and its
    mid-bearing lies within ``+-pan_limit``; "closest" minimises the farther landmark's
    range. Steps where no pair fits fall back to :func:`pan_for_single`.
    Returns ``(pan (n,), target (n, 2) int)``.
    """
    bearing, ranges = landmark_bearings(rig, poses, landmarks_xy)
    L = bearing.shape[1]
    pairs = [(i, j) for i in range(L) for j in range(i + 1, L)]
    if not pairs:
        return pan_for_single(rig, poses, landmarks_xy, pan_limit)
    pi, pj = np.array(pairs).T
    half = angle_residual(bearing[:, pi], bearing[:, pj]) / 2
    mid = angle_residual(bearing[:, pj] + half, 0.0)
    fits = (2 * np.abs(half) <= rig.hfov - 2 * fov_margin) & (np.abs(mid) <= pan_limit)
    cost = np.where(fits, np.maximum(ranges[:, pi], ranges[:, pj]), np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(best))
    pan1, target1 = pan_for_single(rig, poses, landmarks_xy, pan_limit)
    ok = fits.any(axis=1)
    pan = np.where(ok, mid[rows, best], pan1)
    target = np.where(ok[:, None], np.column_stack([pi[best], pj[best]]), target1)
    return pan, target


def point_head(method: str, rig, poses, landmarks, cfg):
    """The head pointing of ``method`` (``"single"`` or ``"two"``) for ``cfg``:
    ``(pan (n,), target (n, 2))``."""
    limit = math.radians(cfg.scene.pan_limit_deg)
    if method == "single":
        return pan_for_single(rig, poses, landmarks, limit)
    return pan_for_two(rig, poses, landmarks, limit, math.radians(cfg.fov_margin_deg))
