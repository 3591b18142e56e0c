"""Random views of the field for tests and measurements: where the robot stands and looks.

:func:`random_pose` draws a pose and head pan that (optionally) aim at a landmark;
:func:`fully_in_view` says which landmarks' spheres lie entirely inside both images, from
the exact projection of the sphere (no rendering).
"""
from __future__ import annotations

import math

import numpy as np

from localization.geometry import angle_residual, world_to_robot


def random_pose(scene, rng: np.random.Generator, *, aim: bool = True):
    """A random pose on the field and head pan.

    Position uniform on the field, pan uniform within the head's range. With
    ``aim`` the heading points the head at a randomly chosen landmark, offset
    uniformly within 90 % of the horizontal field of view (so that most
    renders see a landmark); otherwise it is uniform.

    Returns:
        ``(pose (3,), pan)``.
    """
    cfg = scene.config
    x = rng.uniform(-cfg.field_length / 2, cfg.field_length / 2)
    y = rng.uniform(-cfg.field_width / 2, cfg.field_width / 2)
    limit = math.radians(cfg.pan_limit_deg)
    pan = rng.uniform(-limit, limit)
    if aim:
        lm = list(scene.landmarks.values())[rng.integers(len(scene.landmarks))]
        rig = scene.rig
        # The head's pan axis, approximately at the robot centre for aiming.
        bearing = math.atan2(lm.position[1] - y, lm.position[0] - x)
        theta = bearing - pan + rng.uniform(-0.45, 0.45) * rig.hfov
    else:
        theta = rng.uniform(-math.pi, math.pi)
    return np.array([x, y, float(angle_residual(theta, 0.0))]), float(pan)


def fully_in_view(scene, pose, pan, border_margin_px: float = 1.0):
    """Which landmarks' spheres lie entirely inside both images.

    Uses the exact projection of the centre and the sphere's angular radius
    (``asin(R / distance)``), plus ``border_margin_px`` pixels.

    Returns:
        ``(in_view (n,) bool, range_m (n,))``: range is the distance from the
        stereo centre to the feature point.
    """
    rig = scene.rig
    lms = list(scene.landmarks.values())
    radii = np.array([spec.radius for spec in scene.config.landmarks])
    pts = np.array([lm.position for lm in lms])
    head = rig.robot_to_head(world_to_robot(pose, pts), pan)
    dist = np.linalg.norm(head, axis=-1)
    uv = rig.project_head(head)
    with np.errstate(invalid="ignore"):
        beta = np.arcsin(np.clip(radii / dist, 0.0, 1.0))
        ang = np.arctan2(np.hypot(head[:, 1], head[:, 2]), head[:, 0])
        # Far edge of the silhouette (farther from the optical axis), in pixels.
        far = rig.f * np.tan(np.minimum(ang + beta, 1.5)) - rig.f * np.tan(ang)
        r_px = np.maximum(rig.f * np.tan(beta), far)
    ok = head[:, 0] > 0
    ok &= rig.in_image(uv)
    margin = border_margin_px
    ok &= np.all(uv[:, [0, 2]] - r_px[:, None] - margin >= -0.5, axis=1)
    ok &= np.all(uv[:, [0, 2]] + r_px[:, None] + margin <= rig.width - 0.5, axis=1)
    ok &= np.all(uv[:, [1, 3]] - r_px[:, None] - margin >= -0.5, axis=1)
    ok &= np.all(uv[:, [1, 3]] + r_px[:, None] + margin <= rig.height - 0.5, axis=1)
    return ok, np.hypot(head[:, 0], head[:, 1])
