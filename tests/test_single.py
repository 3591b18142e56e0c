"""single_landmark_pose (eqs. 2-4): exact recovery from the rig's projection, an independent
re-derivation, analytic Jacobian vs finite differences and the paper's printed entries, shapes,
invalid geometry and malformed calls."""
import numpy as np
import pytest
from test_triangulation import random_observations, random_rig

from localization import (PoseEstimate, StereoRig, angle_residual, pose_residual,
                          single_landmark_jacobian, single_landmark_pose, triangulate, wrap_angle)
from localization.single import single_landmark_mean

RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
KW = dict(sigma_u2=0.9, sigma_theta2=np.radians(3.5) ** 2)


def test_exact_projections_give_the_pose_back_over_thousands_of_geometries():
    rng = np.random.default_rng(20)
    for _ in range(10):
        rig = random_rig(rng)
        pose, pan, world, uv = random_observations(rng, rig, 500)
        est = single_landmark_pose(rig, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan,
                                   sigma_u2=0.5, sigma_theta2=0.01, sigma_pan2=1e-4)
        assert est.valid.all()
        np.testing.assert_allclose(pose_residual(est.mean, pose), 0.0, atol=1e-9)


def test_noisy_inputs_match_an_independent_rederivation():
    """Eq. (2) as printed (range r, bearing atan2(Y, X)), through the public triangulate."""
    rng = np.random.default_rng(21)
    rig = random_rig(rng)
    pose, pan, world, uv = random_observations(rng, rig, 2000)
    ul, ur = uv[:, 0] + rng.normal(0, 0.5, 2000), uv[:, 2] + rng.normal(0, 0.5, 2000)
    theta = pose[:, 2] + rng.normal(0, 0.05, 2000)
    P = triangulate(rig, ul, ur, pan=pan)
    r, beta = np.hypot(P[:, 0], P[:, 1]), np.arctan2(P[:, 1], P[:, 0])
    expected = np.c_[world[:, 0] - r * np.cos(beta + theta), world[:, 1] - r * np.sin(beta + theta),
                     wrap_angle(theta)]
    est = single_landmark_pose(rig, ul, ur, theta, world[:, :2], pan=pan, **KW)
    ok = np.isfinite(P[:, 0])
    assert np.array_equal(est.valid, ok)
    np.testing.assert_allclose(est.mean[ok], expected[ok], atol=1e-10)


def _fd_jacobian(rig, x0, landmark, h=1e-5):
    """Central differences of eq. (2) in (u_l, u_r, theta, phi): ``(n, 3, 4)``."""
    def f(x):
        return single_landmark_mean(rig, x[:, 0], x[:, 1], x[:, 2], landmark, pan=x[:, 3])[0]
    fd = np.empty(x0.shape[:1] + (3, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        d = f(x0 + e) - f(x0 - e)
        d[:, 2] = angle_residual(f(x0 + e)[:, 2], f(x0 - e)[:, 2])
        fd[:, :, k] = d / (2 * h)
    return fd


def test_analytic_jacobian_matches_central_differences():
    rng = np.random.default_rng(22)
    for _ in range(10):
        rig = random_rig(rng)
        pose, pan, world, uv = random_observations(rng, rig, 300)
        ul = uv[:, 0] + rng.normal(0, 1, 300)  # away from the exact projection too
        x0 = np.c_[ul, uv[:, 2], pose[:, 2], pan]
        J, valid = single_landmark_jacobian(rig, ul, uv[:, 2], pose[:, 2], world[:, :2], pan=pan)
        keep = valid
        fd = _fd_jacobian(rig, x0[keep], world[keep, :2])
        scale = np.abs(J[keep]).max(axis=(1, 2), keepdims=True)
        assert keep.mean() > 0.95
        assert np.max(np.abs(J[keep] - fd) / scale) < 1e-6


def test_jacobian_agrees_with_the_papers_printed_entries_at_zero_pan():
    rng = np.random.default_rng(23)
    rig = StereoRig(f=290.0, baseline=0.03, ou=159.5, ov=119.5, xc=0.05, cam_height=0.1)
    pose, _, world, uv = random_observations(rng, rig, 200, pan_range=0.0)
    ul, ur, theta = uv[:, 0], uv[:, 2], pose[:, 2]
    d, uro, ulo, fb, b = ul - ur, ur - rig.ou, ul - rig.ou, rig.f * rig.baseline, rig.baseline
    X = rig.xc + fb / d
    Y = -b / 2 * (ul + ur - 2 * rig.ou) / d
    r = np.hypot(X, Y)
    s, c = np.sin(np.arctan2(Y, X) + theta), np.cos(np.arctan2(Y, X) + theta)
    paper = np.stack([
        np.c_[(uro * (b * s * X - c * b * Y) + fb * (s * Y + c * X)) / (r * d ** 2),
              -(ulo * (b * s * X - c * b * Y) + fb * (s * Y + c * X)) / (r * d ** 2), r * s],
        np.c_[-(uro * (b * c * X + s * b * Y) + fb * (c * Y - s * X)) / (r * d ** 2),
              (ulo * (b * c * X + s * b * Y) + fb * (c * Y - s * X)) / (r * d ** 2), -r * c]],
        axis=1)
    J, _ = single_landmark_jacobian(rig, ul, ur, theta, world[:, :2])
    np.testing.assert_allclose(J[:, :2, :3], paper, rtol=1e-10, atol=1e-12)
    # Sigma_p of the paper (eq. 4, no pan noise) is the top-left block of the covariance.
    est = single_landmark_pose(rig, ul, ur, theta, world[:, :2], **KW)
    sigma_i = np.diag([KW["sigma_u2"], KW["sigma_u2"], KW["sigma_theta2"]])
    np.testing.assert_allclose(est.cov[:, :2, :2], paper @ sigma_i @ paper.transpose(0, 2, 1),
                               rtol=1e-10, atol=1e-15)


def test_covariance_is_j_sigma_jt_including_heading_and_pan():
    rng = np.random.default_rng(24)
    rig = random_rig(rng)
    pose, pan, world, uv = random_observations(rng, rig, 100)
    var = dict(sigma_u2=rng.uniform(0.1, 2, 100), sigma_theta2=0.02, sigma_pan2=3e-4)
    est = single_landmark_pose(rig, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan, **var)
    J, _ = single_landmark_jacobian(rig, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan)
    S = np.zeros((100, 4, 4))
    S[:, 0, 0] = S[:, 1, 1] = var["sigma_u2"]
    S[:, 2, 2], S[:, 3, 3] = var["sigma_theta2"], var["sigma_pan2"]
    np.testing.assert_allclose(est.cov, J @ S @ J.transpose(0, 2, 1), rtol=1e-12, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(est.cov) > 0)


def test_shapes_scalar_broadcast_and_a_million():
    est = single_landmark_pose(RIG, 170.0, 160.0, 0.3, [1.0, 0.5], **KW)
    assert isinstance(est, PoseEstimate)
    assert (est.mean.shape, est.cov.shape, est.valid.shape) == ((3,), (3, 3), ())
    b = single_landmark_pose(RIG, np.full((4, 1), 170.0), np.full((1, 5), 160.0), 0.3,
                             np.zeros((5, 2)), **KW)
    assert (b.mean.shape, b.cov.shape, b.valid.shape) == ((4, 5, 3), (4, 5, 3, 3), (4, 5))
    n = 10 ** 6
    big = single_landmark_pose(RIG, np.full(n, 170.0), 160.0, np.linspace(-3, 3, n), [1.0, 0.5],
                               **KW)
    assert (big.mean.shape, big.cov.shape, big.valid.shape) == ((n, 3), (n, 3, 3), (n,))
    np.testing.assert_allclose(big.mean[n // 2], single_landmark_pose(
        RIG, 170.0, 160.0, np.linspace(-3, 3, n)[n // 2], [1.0, 0.5], **KW).mean)


def test_small_disparity_is_invalid_with_nan_not_an_error():
    ur = np.array([160.0, 168.0, 170.0, 175.0])  # d = 10, 2 (= min_disparity), 0, -5
    est = single_landmark_pose(RIG, 170.0, ur, 0.3, [1.0, 0.5], **KW)
    assert est.valid.tolist() == [True, False, False, False]
    assert np.isfinite(est.mean[0]).all() and np.isfinite(est.cov[0]).all()
    assert np.isnan(est.mean[1:]).all() and np.isnan(est.cov[1:]).all()
    one = single_landmark_pose(RIG, 170.0, 170.0, 0.3, [1.0, 0.5], **KW)
    assert not one.valid and np.isnan(one.mean).all()


@pytest.mark.parametrize("kw, name", [
    (dict(rig=None), "rig"), (dict(ul=np.nan), "ul"), (dict(ur=[160.0, np.inf]), "ur"),
    (dict(theta=np.nan), "theta"), (dict(landmark_xy=[1.0, 2.0, 3.0]), "landmark_xy"),
    (dict(landmark_xy=1.0), "landmark_xy"), (dict(sigma_u2=-0.1), "sigma_u2"),
    (dict(sigma_theta2=-1.0), "sigma_theta2"), (dict(pan=np.inf), "pan"),
    (dict(sigma_pan2=np.nan), "sigma_pan2"), (dict(ul=np.ones(3), ur=np.ones(4)), "ul"),
])
def test_malformed_calls_raise_naming_the_argument(kw, name):
    args = dict(rig=RIG, ul=170.0, ur=160.0, theta=0.2, landmark_xy=[1.0, 0.5], **KW)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        single_landmark_pose(**args)


# --------------------------------------------------------------------------- correlated pixel noise
def random_pixel_covs(rng, n):
    """``(n, 2, 2)`` covariances of (u_l, u_r) with correlations in (-0.9, 0.9)."""
    sl, sr = rng.uniform(0.05, 0.4, (2, n))
    rho = rng.uniform(-0.9, 0.9, n)
    return np.stack([np.stack([sl * sl, rho * sl * sr], -1),
                     np.stack([rho * sl * sr, sr * sr], -1)], -2)


def test_pixel_cov_is_j_p_jt_with_finite_difference_jacobians():
    rng = np.random.default_rng(40)
    rig = random_rig(rng)
    pose, pan, world, uv = random_observations(rng, rig, 300)
    P = random_pixel_covs(rng, 300)
    st2 = 0.004
    est = single_landmark_pose(rig, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan,
                               sigma_theta2=st2, pixel_cov=P)
    h = 1e-5
    J = np.empty((300, 2, 3))
    for k, (dl, dr, dt) in enumerate(((h, 0, 0), (0, h, 0), (0, 0, h))):
        plus = single_landmark_mean(rig, uv[:, 0] + dl, uv[:, 2] + dr, pose[:, 2] + dt,
                                    world[:, :2], pan=pan)[0]
        minus = single_landmark_mean(rig, uv[:, 0] - dl, uv[:, 2] - dr, pose[:, 2] - dt,
                                     world[:, :2], pan=pan)[0]
        J[:, :, k] = (plus[:, :2] - minus[:, :2]) / (2 * h)
    S = np.zeros((300, 3, 3))
    S[:, :2, :2], S[:, 2, 2] = P, st2
    want = J @ S @ np.swapaxes(J, 1, 2)
    ok = est.valid
    assert ok.mean() > 0.9
    np.testing.assert_allclose(est.cov[ok, :2, :2], want[ok], rtol=1e-5,
                               atol=1e-9 * np.abs(want[ok]).max())


def test_pixel_cov_matches_monte_carlo():
    """Correlated Gaussian (u_l, u_r) noise through eq. (2): the sample covariance of the
    position against the first-order prediction (small noise, near range: linear regime)."""
    rng = np.random.default_rng(41)
    lm = np.array([1.1, 0.5])
    theta, ul, ur = 0.3, 180.0, 165.0  # disparity 15 px: about 0.6 m
    P = np.array([[0.04, 0.03], [0.03, 0.05]])
    est = single_landmark_pose(RIG, ul, ur, theta, lm, sigma_theta2=0.0, pixel_cov=P)
    e = rng.multivariate_normal([ul, ur], P, 40000)
    m, ok = single_landmark_mean(RIG, e[:, 0], e[:, 1], theta, lm)
    assert ok.all()
    sample = np.cov(m[:, :2].T)
    np.testing.assert_allclose(sample, est.cov[:2, :2], rtol=0.05)
    # Ignoring the correlation would be measurably wrong here.
    diag = single_landmark_pose(RIG, ul, ur, theta, lm, sigma_theta2=0.0,
                                pixel_cov=np.diag(np.diag(P)))
    assert abs(diag.cov[0, 0] / sample[0, 0] - 1) > 0.2 or abs(diag.cov[1, 1] / sample[1, 1] - 1) > 0.2


def test_pixel_cov_diagonal_equals_sigma_u2_and_broadcasts():
    rng = np.random.default_rng(42)
    pose, pan, world, uv = random_observations(rng, RIG, 50)
    a = single_landmark_pose(RIG, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan, **KW)
    b = single_landmark_pose(RIG, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan,
                             sigma_theta2=KW["sigma_theta2"], pixel_cov=0.9 * np.eye(2))
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-12, equal_nan=True)
    P = random_pixel_covs(rng, 50)
    c = single_landmark_pose(RIG, uv[:, 0], uv[:, 2], pose[:, 2], world[:, :2], pan=pan,
                             sigma_theta2=0.0, pixel_cov=P)
    one = single_landmark_pose(RIG, uv[7, 0], uv[7, 2], pose[7, 2], world[7, :2], pan=pan[7],
                               sigma_theta2=0.0, pixel_cov=P[7])
    assert c.cov.shape == (50, 3, 3) and one.cov.shape == (3, 3)
    np.testing.assert_allclose(c.cov[7], one.cov, rtol=1e-12, equal_nan=True)


@pytest.mark.parametrize("kw, match", [
    (dict(sigma_u2=0.9, pixel_cov=np.eye(2)), "exactly one"),
    (dict(), "exactly one"),
    (dict(pixel_cov=np.eye(3)), r"\(\.\.\., 2, 2\)"),
    (dict(pixel_cov=[[1.0, 0.5], [0.2, 1.0]]), "symmetric"),
    (dict(pixel_cov=[[1.0, 2.0], [2.0, 1.0]]), "positive semi-definite"),
    (dict(pixel_cov=[[np.nan, 0.0], [0.0, 1.0]]), "finite"),
])
def test_pixel_cov_malformed(kw, match):
    with pytest.raises(ValueError, match=match):
        single_landmark_pose(RIG, 170.0, 160.0, 0.0, [1.0, 0.0], sigma_theta2=0.01, **kw)


def test_propagation_takes_pixel_cov_too():
    from localization import unscented
    args = (RIG, 170.0, 160.0, 0.0, [1.0, 0.0])
    a = unscented(single_landmark_pose, *args, sigma_theta2=0.01, pixel_cov=np.eye(2))
    b = unscented(single_landmark_pose, *args, sigma_theta2=0.01, sigma_u2=1.0)
    assert a.valid and np.allclose(a.cov, b.cov, rtol=1e-12, atol=0)
