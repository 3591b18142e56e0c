"""The measured pixel-error model of the rendered camera + OpenCV detector.

The paper assumes Gaussian pixel noise with ``sigma_u^2 = 0.9 px^2``. Here the
error of :func:`localization.vision.detect_landmarks` is measured against the
exact rig projection of each landmark's feature point (``scene.true_pixels``)
over random robot poses, overall and by range.
"""
from __future__ import annotations

import math

import numpy as np

from localization.geometry import angle_residual, world_to_robot
from localization.vision import detect_landmarks

DEFAULT_RANGE_BINS = (0.0, 1.0, 1.5, 2.0, 3.0)
_QUANTITIES = ("ul", "vl", "ur", "vr", "disparity")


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


def fully_in_view(scene, pose, pan, margin: float = 1.0):
    """Which landmarks' spheres lie entirely inside both images.

    Uses the exact projection of the centre and the sphere's angular radius
    (``asin(R / distance)``), plus ``margin`` pixels.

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
    ok &= rig.in_image(uv, margin=0.0)
    ok &= np.all(uv[:, [0, 2]] - r_px[:, None] - margin >= -0.5, axis=1)
    ok &= np.all(uv[:, [0, 2]] + r_px[:, None] + margin <= rig.width - 0.5, axis=1)
    ok &= np.all(uv[:, [1, 3]] - r_px[:, None] - margin >= -0.5, axis=1)
    ok &= np.all(uv[:, [1, 3]] + r_px[:, None] + margin <= rig.height - 0.5, axis=1)
    return ok, np.hypot(head[:, 0], head[:, 1])


def error_stats(err) -> dict:
    """Statistics of signed errors ``(n,)``: count, mean, std, var, median and
    95th percentile of ``|err|`` (NaN where empty)."""
    e = np.asarray(err, dtype=float)
    if e.size == 0:
        nan = float("nan")
        return {"count": 0, "mean": nan, "std": nan, "var": nan, "median_abs": nan,
                "p95_abs": nan}
    a = np.abs(e)
    return {"count": int(e.size), "mean": float(e.mean()), "std": float(e.std()),
            "var": float(e.var()), "median_abs": float(np.median(a)),
            "p95_abs": float(np.percentile(a, 95))}


def measure_pixel_error(scene, n_poses: int, rng: np.random.Generator, *,
                        range_bins=DEFAULT_RANGE_BINS, aim: bool = True, correct_sphere=True,
                        spurious_px: float = 3.0, **detect_kwargs) -> dict:
    """Render ``n_poses`` random poses and compare detections with ground truth.

    Args:
        scene: a :class:`sim.scene.SoccerScene`.
        n_poses: number of rendered stereo pairs.
        rng: the random generator (poses from :func:`random_pose`).
        range_bins: increasing bin edges (m) of the stereo-centre-to-landmark range.
        aim: see :func:`random_pose`.
        correct_sphere: pass ``rig=scene.rig`` to the detector (sphere-centre correction).
        spurious_px: a detection farther than this from the truth (any coordinate),
            or of a landmark that is not fully in view, counts as spurious.
        **detect_kwargs: passed to :func:`~localization.vision.detect_landmarks`.

    Returns:
        dict with ``overall`` ``{quantity: error_stats}`` for ``ul, vl, ur, vr,
        disparity`` (detected minus true, fully-in-view landmarks only),
        ``by_range`` (list of ``{"lo", "hi", "recall", quantity: stats}``),
        ``recall`` (detected / fully in view), ``n_visible``, ``n_detected``,
        ``n_spurious`` (reported but not fully in view or far off),
        ``n_poses`` and ``samples`` (``errors (n, 5)`` in the quantity order,
        ``range_m (n,)``, ``name`` list, of the detected fully-in-view landmarks).
    """
    if not isinstance(n_poses, (int, np.integer)) or n_poses < 1:
        raise ValueError(f"n_poses must be a positive integer, got {n_poses!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    edges = np.asarray(range_bins, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"range_bins must be increasing edges, got {range_bins!r}")
    names = list(scene.landmarks)
    palette = scene.palette
    rig = scene.rig if correct_sphere else None
    errors, ranges, hit_names = [], [], []
    vis_ranges, vis_hit = [], []
    n_spurious = 0
    for _ in range(int(n_poses)):
        pose, pan = random_pose(scene, rng, aim=aim)
        left, right = scene.render_stereo(pose, pan)
        dets = detect_landmarks(left, right, palette, rig=rig, **detect_kwargs)
        truth = scene.true_pixels(pose, pan)
        in_view, rng_m = fully_in_view(scene, pose, pan)
        for i, name in enumerate(names):
            det = dets.get(name)
            t = truth[name]
            if det is not None:
                d = np.array([det.ul, det.vl, det.ur, det.vr]) - t
                if not in_view[i] or not np.all(np.abs(d) <= spurious_px):
                    n_spurious += 1
                    det = None if not in_view[i] else det
            if not in_view[i]:
                continue
            vis_ranges.append(rng_m[i])
            vis_hit.append(det is not None)
            if det is not None:
                e = np.array([det.ul, det.vl, det.ur, det.vr]) - t
                errors.append(np.append(e, e[0] - e[2]))
                ranges.append(rng_m[i])
                hit_names.append(name)
    errors = np.array(errors, dtype=float).reshape(-1, len(_QUANTITIES))
    ranges = np.array(ranges, dtype=float)
    vis_ranges = np.array(vis_ranges, dtype=float)
    vis_hit = np.array(vis_hit, dtype=bool)

    def block(sel_err, sel_vis):
        out = {q: error_stats(errors[sel_err, j]) for j, q in enumerate(_QUANTITIES)}
        nv = int(np.count_nonzero(sel_vis))
        out["n_visible"] = nv
        out["recall"] = float(np.count_nonzero(vis_hit[sel_vis]) / nv) if nv else float("nan")
        return out

    by_range = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        b = block((ranges >= lo) & (ranges < hi), (vis_ranges >= lo) & (vis_ranges < hi))
        by_range.append({"lo": float(lo), "hi": float(hi), **b})
    overall = block(np.ones(len(ranges), bool), np.ones(len(vis_ranges), bool))
    return {"overall": {q: overall[q] for q in _QUANTITIES}, "by_range": by_range,
            "recall": overall["recall"], "n_visible": overall["n_visible"],
            "n_detected": int(len(ranges)), "n_spurious": int(n_spurious),
            "n_poses": int(n_poses),
            "samples": {"errors": errors, "range_m": ranges, "name": hit_names}}
