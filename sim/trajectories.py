"""Deterministic robot trajectories for the paper's experiment (Bais et al., Section 3).

Every generator returns true poses ``(n_steps, 3)`` ``[x, y, theta]`` in the world frame
(metres, radians; theta wrapped to ``[-pi, pi)``). :func:`paper_trials` assembles the
paper's 25 trials in its four categories on the 2.2 m x 1.8 m field:

* ``rect`` (4): rectangles of different sizes, heading fixed at 0 or 180 deg;
* ``rotation`` (10): rotation on the spot in small steps (one full turn per trial);
* ``motion_rotation`` (5): rectangles with one full 360 deg turn spread over the trial;
* ``linear`` (6): straight paths with the heading along +x.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from localization import wrap_angle

CATEGORIES = ("rect", "rotation", "motion_rotation", "linear")
PAPER_COUNTS = {"rect": 4, "rotation": 10, "motion_rotation": 5, "linear": 6}


@dataclass(frozen=True)
class Trial:
    """One trial: a name, its category (one of :data:`CATEGORIES`) and true poses ``(n, 3)``."""

    name: str
    category: str
    poses: np.ndarray

    def __post_init__(self):
        if self.category not in CATEGORIES:
            raise ValueError(f"Trial.category must be one of {CATEGORIES}, got {self.category!r}")
        p = np.asarray(self.poses)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1 or not np.all(np.isfinite(p)):
            raise ValueError(f"Trial.poses must be a finite (n, 3) array, got shape {p.shape}")


def _check_steps(n_steps) -> int:
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    return int(n_steps)


def _heading(theta, n_steps: int) -> np.ndarray:
    """``theta`` as a wrapped ``(n_steps,)`` array (scalar broadcasts)."""
    return wrap_angle(np.broadcast_to(np.asarray(theta, dtype=float), (n_steps,)))


def rectangle_path(center, size, n_steps: int = 100) -> np.ndarray:
    """``(n_steps, 2)`` points evenly spaced along a rectangle's perimeter.

    Starts at the lower-left corner and runs counter-clockwise; the start point is not
    repeated at the end. ``center`` (2,) and ``size`` (width along x, height along y) in m.
    """
    n_steps = _check_steps(n_steps)
    cx, cy = (float(v) for v in center)
    w, h = (float(v) for v in size)
    if not (w > 0 and h > 0):
        raise ValueError(f"size must be two positive lengths, got {size}")
    corners = np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                        [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2],
                        [cx - w / 2, cy - h / 2]])
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, cum[-1], n_steps, endpoint=False)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, 3)
    t = (s - cum[i]) / seg[i]
    return corners[i] + t[:, None] * (corners[i + 1] - corners[i])


def rectangle(center, size, theta: float = 0.0, n_steps: int = 100) -> np.ndarray:
    """Rectangular path with the heading fixed at ``theta``: ``(n_steps, 3)``."""
    xy = rectangle_path(center, size, n_steps)
    return np.column_stack([xy, _heading(theta, len(xy))])


def rectangle_with_rotation(center, size, theta0: float = 0.0, n_steps: int = 100,
                            turns: float = 1.0) -> np.ndarray:
    """Rectangular path while the heading turns ``turns`` full circles (counter-clockwise)
    from ``theta0`` over the trial: ``(n_steps, 3)``."""
    xy = rectangle_path(center, size, n_steps)
    theta = theta0 + 2 * math.pi * turns * np.arange(len(xy)) / len(xy)
    return np.column_stack([xy, wrap_angle(theta)])


def rotation(position, theta0: float = 0.0, n_steps: int = 100, turns: float = 1.0) -> np.ndarray:
    """Rotation on the spot at ``position`` (2,): the heading advances by
    ``2 pi turns / n_steps`` per step from ``theta0``. ``(n_steps, 3)``."""
    n_steps = _check_steps(n_steps)
    x, y = (float(v) for v in position)
    theta = theta0 + 2 * math.pi * turns * np.arange(n_steps) / n_steps
    return np.column_stack([np.full(n_steps, x), np.full(n_steps, y), wrap_angle(theta)])


def linear(start, end, theta: float = 0.0, n_steps: int = 100) -> np.ndarray:
    """Straight path from ``start`` to ``end`` (both (2,), inclusive) with the heading fixed
    at ``theta``: ``(n_steps, 3)``."""
    n_steps = _check_steps(n_steps)
    t = np.linspace(0.0, 1.0, n_steps)[:, None]
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    if a.shape != (2,) or b.shape != (2,):
        raise ValueError(f"start and end must be (2,) points, got {a.shape} and {b.shape}")
    return np.column_stack([a + t * (b - a), _heading(theta, n_steps)])


def _paper_catalogue(n_steps: int) -> dict[str, list[Trial]]:
    """All 25 trials at full size, by category (field 2.2 x 1.8 m, paths >= 0.2 m inside)."""
    pi = math.pi
    rect = [((0.0, 0.0), (1.6, 1.2), 0.0), ((0.0, 0.0), (1.0, 0.8), pi),
            ((-0.3, 0.1), (0.8, 0.6), 0.0), ((0.2, -0.1), (1.4, 1.0), pi)]
    spots = [(-0.8, -0.5), (-0.4, 0.5), (0.0, 0.0), (0.4, -0.5), (0.8, 0.5),
             (-0.8, 0.3), (-0.3, -0.2), (0.3, 0.2), (0.8, -0.3), (0.0, -0.6)]
    motion = [((0.0, 0.0), (1.6, 1.2)), ((0.0, 0.0), (1.0, 0.6)), ((-0.4, 0.2), (0.8, 0.8)),
              ((0.4, -0.2), (0.8, 0.8)), ((0.0, 0.0), (1.8, 1.4))]
    lines = [((0.9, -0.6), (-0.9, -0.6)), ((0.9, -0.2), (-0.9, -0.2)),
             ((0.9, 0.2), (-0.9, 0.2)), ((0.9, 0.6), (-0.9, 0.6)),
             ((0.9, 0.7), (-0.9, -0.7)), ((-0.9, 0.7), (0.9, -0.7))]
    return {
        "rect": [Trial(f"rect{i}", "rect", rectangle(c, s, th, n_steps))
                 for i, (c, s, th) in enumerate(rect)],
        "rotation": [Trial(f"rotation{i}", "rotation",
                           rotation(p, theta0=i * 2 * pi / len(spots), n_steps=n_steps))
                     for i, p in enumerate(spots)],
        "motion_rotation": [Trial(f"motion_rotation{i}", "motion_rotation",
                                  rectangle_with_rotation(c, s, theta0=i * pi / 2,
                                                          n_steps=n_steps))
                            for i, (c, s) in enumerate(motion)],
        "linear": [Trial(f"linear{i}", "linear", linear(a, b, 0.0, n_steps))
                   for i, (a, b) in enumerate(lines)],
    }


def paper_trials(scale: float = 1.0, n_steps: int | None = None) -> list[Trial]:
    """The paper's trial set: 4 ``rect``, 10 ``rotation``, 5 ``motion_rotation`` and 6
    ``linear`` trials of 100 steps each at ``scale=1``.

    ``scale`` in (0, 1] shrinks the experiment for quick runs: each category keeps
    ``max(1, round(count * scale))`` of its trials (spread over the catalogue) and every
    trial ``max(4, round(100 * scale))`` steps; ``n_steps`` overrides the step count.
    Trials are returned in category order, each category in catalogue order.
    """
    if not (isinstance(scale, (int, float)) and 0 < scale <= 1):
        raise ValueError(f"scale must be a number in (0, 1], got {scale!r}")
    steps = max(4, int(round(100 * scale))) if n_steps is None else _check_steps(n_steps)
    catalogue = _paper_catalogue(steps)
    out = []
    for cat in CATEGORIES:
        trials = catalogue[cat]
        k = max(1, int(round(PAPER_COUNTS[cat] * scale)))
        idx = np.unique(np.round(np.linspace(0, len(trials) - 1, k)).astype(int))
        out.extend(trials[i] for i in idx)
    return out
