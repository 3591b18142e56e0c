"""sim.pixel_error: the measured pixel-error model on a small, seeded pose set."""
import numpy as np
import pytest

from sim.pixel_error import error_stats, fully_in_view, measure_pixel_error, random_pose


@pytest.fixture(scope="module")
def scene():
    from sim.scene import SoccerScene
    with SoccerScene() as s:
        yield s


@pytest.fixture(scope="module")
def result(scene):
    return measure_pixel_error(scene, 60, np.random.default_rng(5))


def test_error_stats_against_numpy():
    e = np.array([-1.0, 0.5, 2.0, -0.25])
    s = error_stats(e)
    assert s["count"] == 4
    assert s["mean"] == pytest.approx(e.mean()) and s["var"] == pytest.approx(e.var())
    assert s["median_abs"] == pytest.approx(0.75)
    assert s["p95_abs"] == pytest.approx(np.percentile(np.abs(e), 95))
    assert error_stats([])["count"] == 0 and np.isnan(error_stats([])["mean"])


def test_result_is_consistent_with_its_samples(result):
    assert result["n_poses"] == 60
    errs, rng_m = result["samples"]["errors"], result["samples"]["range_m"]
    assert errs.shape == (result["n_detected"], 5) == (len(rng_m), 5)
    assert result["n_detected"] >= 40  # aimed poses: most renders see a landmark
    assert result["recall"] == pytest.approx(result["n_detected"] / result["n_visible"])
    assert result["overall"]["ul"]["var"] == pytest.approx(errs[:, 0].var())
    assert np.allclose(errs[:, 4], errs[:, 0] - errs[:, 2])  # disparity error
    bins = result["by_range"]
    assert [b["lo"] for b in bins] == [0.0, 1.0, 1.5, 2.0]
    assert sum(b["ul"]["count"] for b in bins) == np.count_nonzero(rng_m < 3.0)
    for b in bins:
        sel = (rng_m >= b["lo"]) & (rng_m < b["hi"])
        if sel.any():
            assert b["disparity"]["median_abs"] == pytest.approx(np.median(np.abs(errs[sel, 4])))


def test_measured_error_is_small_and_nothing_spurious(result):
    assert result["recall"] >= 0.95
    assert result["n_spurious"] == 0
    for q in ("ul", "ur", "vl", "vr", "disparity"):
        s = result["overall"][q]
        assert abs(s["mean"]) < 0.1
        assert s["median_abs"] <= 0.3 and s["p95_abs"] <= 1.0
    # Far below the paper's assumed sigma_u^2 = 0.9 px^2 for this ideal camera.
    assert result["overall"]["ul"]["var"] < 0.1


def test_fully_in_view_agrees_with_mujoco_masks(scene):
    rng = np.random.default_rng(8)
    n_in = 0
    for _ in range(20):
        pose, pan = random_pose(scene, rng)
        in_view, _ = fully_in_view(scene, pose, pan)
        masks = scene.landmark_masks(pose, pan)
        for i, name in enumerate(scene.landmarks):
            ml, mr = masks[name]
            if in_view[i]:
                n_in += 1
                for m in (ml, mr):
                    assert m.any()
                    border = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
                    assert not border.any()
    assert n_in >= 10


def test_bad_arguments(scene):
    with pytest.raises(ValueError, match="n_poses"):
        measure_pixel_error(scene, 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        measure_pixel_error(scene, 3, 42)
    with pytest.raises(ValueError, match="range_bins"):
        measure_pixel_error(scene, 3, np.random.default_rng(0), range_bins=(1.0, 0.5))
