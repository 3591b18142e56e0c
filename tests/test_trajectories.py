import math

import numpy as np
import pytest

from localization import angle_residual
from sim.config import SceneConfig
from sim.trajectories import (CATEGORIES, PAPER_COUNTS, Trial, linear, paper_trials,
                              rectangle, rectangle_path, rectangle_with_rotation, rotation)


def test_paper_trials_counts_shapes_and_field():
    trials = paper_trials()
    assert len(trials) == 25
    for cat in CATEGORIES:
        assert sum(t.category == cat for t in trials) == PAPER_COUNTS[cat]
    cfg = SceneConfig()
    for t in trials:
        assert t.poses.shape == (100, 3)
        assert np.all(np.abs(t.poses[:, 0]) <= cfg.field_length / 2 - 0.1)
        assert np.all(np.abs(t.poses[:, 1]) <= cfg.field_width / 2 - 0.1)
        assert np.all((t.poses[:, 2] >= -math.pi) & (t.poses[:, 2] < math.pi))
    assert len({t.name for t in trials}) == 25
    # deterministic
    again = paper_trials()
    assert all(np.array_equal(a.poses, b.poses) for a, b in zip(trials, again))


def test_paper_trials_category_semantics():
    trials = paper_trials()
    for t in trials:
        step_xy = np.linalg.norm(np.diff(t.poses[:, :2], axis=0), axis=1)
        dth = angle_residual(t.poses[1:, 2], t.poses[:-1, 2])
        if t.category == "rect":
            assert np.allclose(dth, 0)
            assert np.isclose(abs(t.poses[0, 2]), 0) or np.isclose(abs(t.poses[0, 2]), math.pi)
            assert step_xy.min() > 0
        elif t.category == "rotation":
            assert np.allclose(step_xy, 0)
            assert np.allclose(dth, 2 * math.pi / 100)  # small steps, one full turn
        elif t.category == "motion_rotation":
            assert step_xy.min() > 0
            assert np.isclose(dth.sum() + dth.mean(), 2 * math.pi)
        else:
            assert np.allclose(t.poses[:, 2], 0)
            d = np.diff(t.poses[:, :2], axis=0)
            cross = d[1:, 0] * d[:-1, 1] - d[1:, 1] * d[:-1, 0]
            assert np.allclose(cross, 0)  # straight


def test_rectangle_path_is_on_the_perimeter_and_evenly_spaced():
    xy = rectangle_path((0.1, -0.2), (1.0, 0.6), 80)
    on_x = np.isclose(np.abs(xy[:, 0] - 0.1), 0.5)
    on_y = np.isclose(np.abs(xy[:, 1] + 0.2), 0.3)
    assert np.all(on_x | on_y)
    closed = np.vstack([xy, xy[:1]])
    steps = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    # corners cut a step short; the perimeter is still covered evenly
    assert np.isclose(steps.max(), 3.2 / 80)
    assert steps.min() > 0.7 * 3.2 / 80


def test_generators_basic_and_validation():
    r = rectangle((0, 0), (1, 1), math.pi, 10)
    assert r.shape == (10, 3) and np.allclose(r[:, 2], -math.pi)
    rr = rectangle_with_rotation((0, 0), (1, 1), 0.0, 8)
    assert np.allclose(angle_residual(rr[1:, 2], rr[:-1, 2]), math.pi / 4)
    ro = rotation((0.2, 0.3), 0.0, 4)
    assert np.allclose(ro[:, :2], [0.2, 0.3])
    li = linear((0, 0), (1, 0), 0.0, 5)
    assert np.allclose(li[:, 0], [0, 0.25, 0.5, 0.75, 1])
    with pytest.raises(ValueError, match="n_steps"):
        rotation((0, 0), n_steps=0)
    with pytest.raises(ValueError, match="size"):
        rectangle((0, 0), (0, 1))
    with pytest.raises(ValueError, match="scale"):
        paper_trials(scale=0)
    with pytest.raises(ValueError, match="category"):
        Trial("x", "bogus", np.zeros((3, 3)))
    with pytest.raises(ValueError, match="poses"):
        Trial("x", "rect", np.zeros((3, 2)))


def test_paper_trials_scaled_down():
    small = paper_trials(scale=0.2)
    assert {t.category for t in small} == set(CATEGORIES)
    assert all(t.poses.shape == (20, 3) for t in small)
    assert len(small) == 1 + 2 + 1 + 1
    assert all(t.poses.shape == (7, 3) for t in paper_trials(0.2, n_steps=7))
