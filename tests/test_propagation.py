"""First-order vs unscented vs Monte Carlo propagation: agreement at small noise, seeded Monte
Carlo consistency at short range, and where the linearisation breaks (documented, not hidden)."""
import numpy as np
import pytest

from localization import (StereoRig, angle_residual, average_nees_band, gate_coverage,
                          monte_carlo, nees, pose_residual, robot_to_world, single_landmark_pose,
                          two_landmark_pose, unscented)
from localization.propagation import gauss_hermite, sqrt_cov
from localization.single import single_landmark_mean
from localization.two import two_landmark_mean

RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
SIGMA_U2, SIGMA_THETA2 = 0.9, np.radians(3.5) ** 2   # the paper's Fig. 3 values


def _landmark(pose, pan, depth, bearing):
    """World landmark seen at head-frame ``depth`` and ``bearing`` (arrays or scalars)."""
    head = np.stack(np.broadcast_arrays(depth * np.cos(bearing), depth * np.sin(bearing), 0.05),
                    axis=-1)
    return robot_to_world(pose, RIG.head_to_robot(head, pan))


def _random_poses(rng, n):
    return np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)], rng.uniform(-1, 1, n)


def _noisy_single_inputs(rng, n, near, far):
    """``n`` random single-landmark observations with the landmark ``near``-``far`` m ahead
    (bearing within +-0.4 rad): ``(pose, args, kwargs)`` for ``single_landmark_pose``, the
    pixels and heading with the noise the estimator assumes."""
    pose, pan = _random_poses(rng, n)
    lm = _landmark(pose, pan, rng.uniform(near, far, n), rng.uniform(-0.4, 0.4, n))
    uv = RIG.project_world(pose, lm, pan) + rng.normal(0, np.sqrt(SIGMA_U2), (n, 4))
    theta = pose[:, 2] + rng.normal(0, np.sqrt(SIGMA_THETA2), n)
    args = (RIG, uv[:, 0], uv[:, 2], theta, lm[:, :2])
    return pose, args, dict(sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA2, pan=pan)


def _single_case(depth=0.75, bearing=0.1):
    pose, pan = np.array([0.2, -0.1, 0.3]), 0.2
    lm = _landmark(pose, pan, depth, bearing)
    uv = RIG.project_world(pose, lm, pan)
    return pose, (RIG, uv[0], uv[2], pose[2], lm[:2]), dict(sigma_u2=SIGMA_U2,
                                                           sigma_theta2=SIGMA_THETA2, pan=pan)


def _two_case(sigma_u2):
    pose, pan = np.array([0.2, -0.1, 2.0]), -0.3
    l1, l2 = _landmark(pose, pan, 0.7, 0.4), _landmark(pose, pan, 0.9, -0.35)
    u1, u2 = RIG.project_world(pose, l1, pan), RIG.project_world(pose, l2, pan)
    return (RIG, u1[0], u1[2], u2[0], u2[2], l1[:2], l2[:2]), dict(sigma_u2=sigma_u2, pan=pan,
                                                                   sigma_pan2=1e-6)


@pytest.mark.parametrize("estimator", [single_landmark_pose, two_landmark_pose])
def test_all_three_agree_when_the_noise_is_small(estimator):
    if estimator is single_landmark_pose:
        _, args, kw = _single_case()
        kw.update(sigma_u2=1e-4, sigma_theta2=1e-8, sigma_pan2=1e-8)
    else:
        args, kw = _two_case(1e-4)
    fo = estimator(*args, **kw)
    ut = unscented(estimator, *args, **kw)
    mc = monte_carlo(estimator, *args, rng=np.random.default_rng(40), n_samples=40_000, **kw)
    sd = np.sqrt(np.diag(fo.cov))
    # Second-order terms shrink relative to the spread as sigma (here 0.01 px) goes to zero.
    assert np.all(np.abs(pose_residual(ut.mean, fo.mean)) < 1e-2 * sd)
    np.testing.assert_allclose(ut.cov, fo.cov, rtol=1e-2, atol=1e-6 * sd.max() ** 2)
    assert np.all(np.abs(pose_residual(mc.mean, fo.mean)) < 5 * sd / np.sqrt(40_000))
    np.testing.assert_allclose(np.diag(mc.cov), np.diag(fo.cov), rtol=0.05)  # ~ 4 sampling SEs


def test_short_range_single_landmark_position_is_consistent():
    """The paper's Sigma_p at 0.5-1 m: average NEES in its 95 % band, 95 % gate coverage."""
    rng = np.random.default_rng(41)
    n = 2000
    pose, pan = _random_poses(rng, n)
    lm = _landmark(pose, pan, rng.uniform(0.5, 1.0, n), rng.uniform(-0.4, 0.4, n))
    uv = RIG.project_world(pose, lm, pan)
    noisy = uv + rng.normal(0, np.sqrt(SIGMA_U2), uv.shape)
    theta = pose[:, 2] + rng.normal(0, np.sqrt(SIGMA_THETA2), n)
    est = single_landmark_pose(RIG, noisy[:, 0], noisy[:, 2], theta, lm[:, :2], pan=pan,
                               sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA2)
    e2 = nees(est, pose, dims=(0, 1))
    assert est.valid.all()
    lo, hi = average_nees_band(n, 2)
    assert lo < e2.mean() < hi
    assert abs(gate_coverage(e2, 2) - 0.95) < 0.02
    assert abs(gate_coverage(nees(est, pose, dims=(2,)), 1) - 0.95) < 0.02


def test_short_range_two_landmark_position_is_consistent():
    rng = np.random.default_rng(42)
    n = 2000
    pose, pan = _random_poses(rng, n)
    l1 = _landmark(pose, pan, rng.uniform(0.5, 0.7, n), 0.45)
    l2 = _landmark(pose, pan, rng.uniform(0.5, 0.7, n), -0.45)
    u1 = RIG.project_world(pose, l1, pan) + rng.normal(0, np.sqrt(SIGMA_U2), (n, 4))
    u2 = RIG.project_world(pose, l2, pan) + rng.normal(0, np.sqrt(SIGMA_U2), (n, 4))
    est = two_landmark_pose(RIG, u1[:, 0], u1[:, 2], u2[:, 0], u2[:, 2], l1[:, :2], l2[:, :2],
                            pan=pan, sigma_u2=SIGMA_U2)
    assert est.valid.all()
    e2 = nees(est, pose, dims=(0, 1))
    lo, hi = average_nees_band(n, 2)
    assert lo < e2.mean() < hi
    assert abs(gate_coverage(e2, 2) - 0.95) < 0.02


def test_full_pose_nees_exposes_the_linearisation():
    """With sigma_theta = 3.5 deg the 3x3 first-order covariance is nearly singular (position
    across the line of sight is tied to theta), and the neglected range x heading product
    lands in that direction: first-order and unscented NEES are several times too large
    (~ 12-18 over seeds), while the Monte Carlo covariance at the same measured inputs brings the
    average back to about 3. The errors are not Gaussian (heavy-tailed NEES, ~ 91 % in the 95 %
    gate), so only the order of magnitude is asserted for Monte Carlo, not the chi-square band."""
    rng = np.random.default_rng(43)
    n = 300
    pose, args, kw = _noisy_single_inputs(rng, n, 0.5, 1.0)
    lo, hi = average_nees_band(n, 3)
    assert nees(single_landmark_pose(*args, **kw), pose).mean() > 2 * hi
    assert nees(unscented(single_landmark_pose, *args, **kw), pose).mean() > 2 * hi
    mc = monte_carlo(single_landmark_pose, *args, rng=rng, n_samples=2000, **kw)
    assert 0.7 * lo < nees(mc, pose).mean() < 1.25 * hi


def test_unscented_captures_the_range_bias_that_first_order_misses():
    """At 0.75 m the mean of f b / d is biased far (E[1/d] > 1/E[d]); UT matches Monte Carlo."""
    pose, args, kw = _single_case(depth=0.75)
    fo = single_landmark_pose(*args, **kw)
    ut = unscented(single_landmark_pose, *args, **kw)
    n = 100_000
    mc = monte_carlo(single_landmark_pose, *args, rng=np.random.default_rng(44), n_samples=n, **kw)
    se = np.sqrt(np.diag(mc.cov)[:2] / n)
    bias_fo = np.linalg.norm(pose_residual(mc.mean, fo.mean)[:2])
    assert bias_fo > 20 * se.max()                        # first order: mean = g(i), no bias
    assert np.all(np.abs(pose_residual(ut.mean, mc.mean)[:2]) < 4 * se)
    # ...and its covariance is closer to Monte Carlo's than the first-order one.
    assert np.linalg.norm(ut.cov - mc.cov) < 0.5 * np.linalg.norm(fo.cov - mc.cov)


def test_long_range_heavy_tail_is_visible_not_hidden():
    """At 2.5 m (d ~ 3.5 px, min_disparity 2) samples fall below the minimum disparity: the
    Monte Carlo sample is truncated and skewed (median far from mean), the default sigma points
    reach invalid disparities and the UT says so; a smaller alpha keeps them valid."""
    pose, args, kw = _single_case(depth=2.5)
    mc = monte_carlo(single_landmark_pose, *args, rng=np.random.default_rng(45),
                     n_samples=50_000, **kw)
    assert 0.5 < mc.valid_fraction < 0.95
    se = np.sqrt(np.diag(mc.cov)[:2] / 50_000)
    assert np.linalg.norm(mc.median[:2] - mc.mean[:2]) > 10 * se.max()
    ut = unscented(single_landmark_pose, *args, **kw)
    assert not ut.valid and np.isnan(ut.mean).all()
    assert unscented(single_landmark_pose, *args, alpha=0.5, **kw).valid


def test_heading_statistics_are_circular_near_pi():
    pose, args, kw = _single_case()
    args = args[:3] + (np.pi - 0.02,) + args[4:]
    kw["sigma_theta2"] = 0.05 ** 2
    mc = monte_carlo(single_landmark_pose, *args, rng=np.random.default_rng(46), n_samples=20_000,
                     **kw)
    ut = unscented(single_landmark_pose, *args, **kw)
    for e in (mc, ut):
        assert abs(angle_residual(e.mean[2], np.pi - 0.02)) < 0.002
        assert e.cov[2, 2] == pytest.approx(0.05 ** 2, rel=0.05)
    assert abs(angle_residual(mc.median[2], np.pi - 0.02)) < 0.002


def test_shapes_seeding_and_samples():
    pose, args, kw = _single_case()
    ul = np.full((2, 3), args[1])
    batch = (args[0], ul) + args[2:]
    a = monte_carlo(single_landmark_pose, *batch, rng=np.random.default_rng(7), n_samples=50,
                    return_samples=True, **kw)
    b = monte_carlo(single_landmark_pose, *batch, rng=np.random.default_rng(7), n_samples=50, **kw)
    assert (a.mean.shape, a.cov.shape, a.valid.shape) == ((2, 3, 3), (2, 3, 3, 3), (2, 3))
    assert a.median.shape == (2, 3, 3) and a.samples.shape == (2, 3, 50, 3) and b.samples is None
    np.testing.assert_array_equal(a.mean, b.mean)
    ut = unscented(single_landmark_pose, *batch, **kw)
    assert (ut.mean.shape, ut.cov.shape, ut.valid.shape) == ((2, 3, 3), (2, 3, 3, 3), (2, 3))
    one = unscented(single_landmark_pose, *args, **kw)
    np.testing.assert_allclose(ut.mean[1, 2], one.mean)


# A detection's (u_l, u_r) covariance with a strong positive correlation: the disparity's
# variance 0.30 + 0.35 - 2 * 0.2 = 0.25 px^2 is far below the 0.65 of independent errors.
PIXEL_COV = np.array([[0.30, 0.20], [0.20, 0.35]])


def _sampled_cov(mean_fn, args, kw, blocks, rng, n=200_000):
    """Independent truth: the pose covariance of ``mean_fn`` at inputs drawn directly from the
    correlated distribution (``blocks``: argument indices of each correlated (u_l, u_r) pair,
    with its 2x2 covariance; ``theta`` at index 3 of the single estimator, if noisy)."""
    a = list(args)
    for (i, j), c in blocks:
        d = rng.multivariate_normal([a[i], a[j]], c, size=n)
        a[i], a[j] = d[:, 0], d[:, 1]
    if "sigma_theta2" in kw:
        a[3] = a[3] + rng.normal(0, np.sqrt(kw["sigma_theta2"]), n)
    poses, ok = mean_fn(*a, pan=kw["pan"])
    return np.cov(poses[ok, :2].T)


@pytest.mark.parametrize("method", ["single", "two"])
def test_sampling_methods_propagate_a_correlated_pixel_covariance(method):
    """Gauss-Hermite, unscented and Monte Carlo with ``pixel_cov`` against the covariance of
    poses at inputs sampled from that correlated distribution (seeded); dropping the
    correlation is measurably wrong, and ``sigma_u2 I`` as a block equals ``sigma_u2``."""
    rng = np.random.default_rng(47)
    if method == "single":
        _, args, kw = _single_case(depth=1.2)
        kw.pop("sigma_u2")
        fn, mean_fn, cov_kw = single_landmark_pose, single_landmark_mean, {"pixel_cov": PIXEL_COV}
        truth = _sampled_cov(mean_fn, args, kw, [((1, 2), PIXEL_COV)], rng)
    else:
        args, kw = _two_case(None)
        kw.pop("sigma_u2"), kw.pop("sigma_pan2")
        fn, mean_fn = two_landmark_pose, two_landmark_mean
        cov_kw = {"pixel_cov1": PIXEL_COV, "pixel_cov2": PIXEL_COV[::-1, ::-1]}
        truth = _sampled_cov(mean_fn, args, kw, [((1, 2), PIXEL_COV),
                                                 ((3, 4), PIXEL_COV[::-1, ::-1])], rng)
    diag = {k: np.diag(np.diag(v)) for k, v in cov_kw.items()}
    ests = {"gh": gauss_hermite(fn, *args, n_nodes=5, **cov_kw, **kw),
            "ut": unscented(fn, *args, **cov_kw, **kw),
            "mc": monte_carlo(fn, *args, rng=rng, n_samples=100_000, **cov_kw, **kw),
            "first": fn(*args, **cov_kw, **kw)}
    for name, e in ests.items():
        assert e.valid, name
        np.testing.assert_allclose(e.cov[:2, :2], truth, rtol=0.1 if name != "first" else 0.25,
                                   atol=0.03 * np.abs(truth).max(), err_msg=name)
    wrong = gauss_hermite(fn, *args, n_nodes=5, **diag, **kw).cov[:2, :2]
    assert np.linalg.norm(wrong - truth) > 0.3 * np.linalg.norm(truth)
    s2 = 0.4
    same = {k: s2 * np.eye(2) for k in cov_kw}
    for rule in (lambda **k: gauss_hermite(fn, *args, **k, **kw),
                 lambda **k: unscented(fn, *args, **k, **kw)):
        np.testing.assert_allclose(rule(**same).cov, rule(sigma_u2=s2).cov, rtol=1e-12,
                                   atol=1e-15)


def test_sqrt_cov_is_a_square_root_also_where_singular():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 4, 3))
    cov = a @ np.swapaxes(a, -1, -2)                      # rank 3 of 4: singular
    root = sqrt_cov(cov)
    np.testing.assert_allclose(root @ np.swapaxes(root, -1, -2), cov, atol=1e-10)
    np.testing.assert_array_equal(sqrt_cov(np.diag([4.0, 0.0, 9.0])), np.diag([2.0, 0.0, 3.0]))


def test_invalid_nominal_gives_invalid_results():
    _, args, kw = _single_case()
    args = (args[0], 170.0, 169.0) + args[3:]               # disparity 1 < min_disparity
    for e in (unscented(single_landmark_pose, *args, **kw),
              monte_carlo(single_landmark_pose, *args, rng=np.random.default_rng(0),
                          n_samples=100, **kw)):
        assert not e.valid and np.isnan(e.mean).all() and np.isnan(e.cov).all()


@pytest.mark.parametrize("call, name", [
    (lambda a, kw: monte_carlo(single_landmark_pose, *a, rng=0, **kw), "rng"),
    (lambda a, kw: monte_carlo(single_landmark_pose, *a, rng=np.random.default_rng(0),
                               n_samples=1, **kw), "n_samples"),
    (lambda a, kw: unscented(lambda *x, **y: None, *a, **kw), "noise_spec"),
    (lambda a, kw: unscented(single_landmark_pose, *a, alpha=0.0, **kw), "alpha"),
    (lambda a, kw: unscented(single_landmark_pose, a[0], np.nan, *a[2:], **kw), "ul"),
    (lambda a, kw: unscented(single_landmark_pose, *a, bogus=1, **kw), "bogus"),
])
def test_bad_calls_raise_naming_the_argument(call, name):
    _, args, kw = _single_case()
    with pytest.raises(ValueError, match=name):
        call(args, kw)
