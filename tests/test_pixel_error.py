"""The rendered pixel error, measured through the one sensor layer and the experiment's own
statistics (no separate pixel-error pipeline): random views, ``RenderedStereoSensor.observe``
against the rig's exact projections, and ``pixel_error_stats``."""
import numpy as np
import pytest

from sim.experiment import pixel_error_stats
from sim.sensors import RenderedStereoSensor
from sim.views import fully_in_view, random_pose

EDGES = (0.0, 1.0, 1.5, 2.0, 3.0)


@pytest.fixture(scope="module")
def views(scene):
    rng = np.random.default_rng(5)
    return [random_pose(scene, rng) for _ in range(60)]


@pytest.fixture(scope="module")
def observed(scene, views):
    poses = np.array([p for p, _ in views])
    pans = np.array([q for _, q in views])
    true, measured = RenderedStereoSensor(scene).observe(poses, pans, np.random.default_rng(0))
    full = np.array([fully_in_view(scene, p, q)[0] for p, q in views])       # (n, L)
    ranges = np.array([fully_in_view(scene, p, q)[1] for p, q in views])     # (n, L)
    return true, measured, full, ranges


def test_sensor_truth_is_the_rig_projection(scene, views, observed):
    true, _, _, _ = observed
    for k, (pose, pan) in enumerate(views):
        tp = scene.true_pixels(pose, pan)
        assert np.allclose(true[k], [tp[n] for n in scene.landmarks], equal_nan=True)


def test_recall_and_nothing_spurious(observed):
    true, measured, full, _ = observed
    seen = np.all(np.isfinite(measured), axis=-1)
    assert full.sum() >= 40  # aimed views: most renders see a landmark
    assert seen[full].mean() >= 0.95
    # Every detection is of a landmark in view, within 3 px of its true projection.
    err = np.abs(measured - true)[seen]
    assert np.all(err < 3.0)


def test_stats_match_numpy_and_error_is_small(observed):
    true, measured, full, ranges = observed
    ok = full & np.all(np.isfinite(measured), axis=-1)
    err, r = (measured - true)[ok], ranges[ok]
    s = pixel_error_stats(err, r, EDGES)
    u = err[:, [0, 2]]
    assert s["n"] == len(err)
    assert s["sigma_u2"] == pytest.approx(np.mean(u ** 2))
    assert s["disparity_std"] == pytest.approx((err[:, 0] - err[:, 2]).std())
    assert sum(b["n"] for b in s["by_range"].values()) == np.count_nonzero(r < 3.0)
    # No bias in u (what the estimators use). The realistic default camera does bias v by
    # about -0.3 px: its PSF mixes the sphere's lower edge with the grey pole below it, so
    # the blob's colour edge there moves up; v enters no estimator, only the epipolar check.
    assert abs(s["mean"][0]) < 0.1 and abs(s["mean"][2]) < 0.1
    assert abs(s["disparity_mean"]) < 0.1
    assert all(abs(m) < 0.5 for m in s["mean"])
    # Far below the paper's assumed sigma_u^2 = 0.9 px^2 for this camera.
    assert s["sigma_u2"] < 0.1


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


def test_observe_rejects_bad_shapes(scene):
    with pytest.raises(ValueError, match="poses"):
        RenderedStereoSensor(scene).observe(np.zeros(3), 0.0)


def test_centroid_error_does_not_follow_the_colour_period(scene):
    """Issue 14's disparity bias: a landmark straight ahead at 1.7-1.8 m (the single-landmark
    pointing puts it at u_l = o_u + d/2), slid sideways over 2 px in 12 steps, against the
    rig's exact projection. The binary mask's centroid followed the camera's 2-px colour
    period (Bayer mosaic, 4:2:2 chroma) with an amplitude of 0.12-0.14 px per image and a
    disparity error of 0.19 px rms; the coverage centroid (``soft_centroid``) leaves 0.04-0.05
    px and 0.09 px rms, about the error's frame-to-frame part (0.05 px per image)."""
    rig, lm = scene.rig, scene.config.landmarks[0]
    poses = np.array([[lm.position[0] + z + rig.xc, lm.position[1] + (j / 12) * 2.0 * z / rig.f,
                       np.pi] for z in (1.7, 1.8) for j in range(12)])
    true, measured = RenderedStereoSensor(scene).observe(poses, np.zeros(len(poses)),
                                                         np.random.default_rng(0))
    i = scene.landmark_names.index(lm.name)
    true, err = true[:, i], measured[:, i] - true[:, i]
    assert np.isfinite(err).all()  # seen in every view
    for col in (0, 2):  # u_l, u_r: the period-2 (and period-1) harmonics of the error
        ph = np.pi * true[:, col]
        basis = np.stack([np.ones_like(ph), np.cos(ph), np.sin(ph), np.cos(2 * ph),
                          np.sin(2 * ph)], axis=1)
        c = np.linalg.lstsq(basis, err[:, col], rcond=None)[0]
        assert np.hypot(c[1], c[2]) < 0.08, col
        assert np.hypot(c[3], c[4]) < 0.06, col
    disparity_err = err[:, 0] - err[:, 2]
    assert np.sqrt(np.mean(disparity_err ** 2)) < 0.13
