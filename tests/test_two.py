"""two_landmark_pose (eqs. 5-7): exact recovery (landmarks at equal y and equal x included), the
paper's own eq. (5) with a re-derived D and a generic 2-D root finder as independent checks, the
mirror rejection, analytic Jacobian vs finite differences, invalid geometry and malformed calls."""
import numpy as np
import pytest
from scipy.optimize import least_squares
from test_single import random_pixel_covs
from test_triangulation import random_head_points, random_rig

from localization import (PoseEstimate, StereoRig, angle_residual, pose_residual, robot_to_world,
                          triangulate, two_landmark_jacobian, two_landmark_pose, unscented)
from localization.two import two_landmark_mean

RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)


def _subtended(pose, l1, l2):
    """Angle between the two landmarks as seen from the robot centre."""
    w1, w2 = l1[..., :2] - pose[..., :2], l2[..., :2] - pose[..., :2]
    return np.abs(np.arctan2(w1[..., 0] * w2[..., 1] - w1[..., 1] * w2[..., 0],
                             (w1 * w2).sum(-1)))


def two_landmark_scene(rng, rig, n, mode="free", min_angle=0.05):
    """Poses, pans, landmarks 1 and 2 ``(m, 3)`` (world) and their projections ``(m, 4)``, m <= n.

    ``mode``: "free" (both random in front of the head), "equal_y" / "equal_x" (landmark 2 is
    landmark 1 shifted along world x / y). Keeps geometries where both disparities exceed
    ``min_disparity + 0.5`` and the landmarks are at least ``min_angle`` apart as seen.
    """
    pose = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    pan = rng.uniform(-1.5, 1.5, n)
    l1 = robot_to_world(pose, rig.head_to_robot(random_head_points(rng, rig, n), pan))
    if mode == "free":
        l2 = robot_to_world(pose, rig.head_to_robot(random_head_points(rng, rig, n), pan))
    else:
        shift = rng.choice([-1, 1], n) * rng.uniform(0.2, 1.5, n)
        l2 = l1.copy()
        l2[:, 0 if mode == "equal_y" else 1] += shift
    uv1, uv2 = rig.project_world(pose, l1, pan), rig.project_world(pose, l2, pan)
    keep = ((uv1[:, 0] - uv1[:, 2] > rig.min_disparity + 0.5)
            & (uv2[:, 0] - uv2[:, 2] > rig.min_disparity + 0.5)
            & (_subtended(pose, l1, l2) > min_angle))
    return pose[keep], pan[keep], l1[keep], l2[keep], uv1[keep], uv2[keep]


def _estimate(rig, pan, l1, l2, uv1, uv2, **kw):
    return two_landmark_pose(rig, uv1[:, 0], uv1[:, 2], uv2[:, 0], uv2[:, 2], l1[:, :2],
                             l2[:, :2], pan=pan, sigma_u2=kw.pop("sigma_u2", 0.9), **kw)


@pytest.mark.parametrize("mode", ["free", "equal_y", "equal_x"])
def test_exact_projections_give_the_pose_back(mode):
    rng = np.random.default_rng(30)
    total = 0
    for _ in range(8):
        rig = random_rig(rng)
        pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, rig, 1500, mode)
        est = _estimate(rig, pan, l1, l2, uv1, uv2, sigma_pan2=1e-4)
        assert est.valid.all()
        np.testing.assert_allclose(pose_residual(est.mean, pose), 0.0, atol=1e-7)
        total += len(pose)
    assert total > 2000


def _paper_eq5(l1, l2, r1, r2):
    """The paper's eq. (5) with D re-derived: both roots ``(n, 2, 2)`` (needs y_l1 != y_l2).

    Substituting y = A + B x into circle 1 gives C x^2 + D x + E = 0 with C = B^2 + 1,
    D = 2AB - 2 y_l1 B - 2 x_l1 (the printed "-2 x_l1 A" is a typo), E as printed.
    """
    (x1, y1), (x2, y2) = l1[:, :2].T, l2[:, :2].T
    a = y2 - y1
    A = (r1 ** 2 - r2 ** 2 + x2 ** 2 - x1 ** 2 + y2 ** 2 - y1 ** 2) / (2 * a)
    B = (x1 - x2) / a
    C, D = B ** 2 + 1, 2 * A * B - 2 * y1 * B - 2 * x1
    E = A ** 2 + x1 ** 2 + y1 ** 2 - 2 * y1 * A - r1 ** 2
    roots = [(-D + sgn * np.sqrt(D ** 2 - 4 * C * E)) / (2 * C) for sgn in (1, -1)]
    return np.stack([np.c_[x, A + B * x] for x in roots], axis=1)


def test_noisy_inputs_match_the_papers_equation_5_and_a_generic_root_finder():
    rng = np.random.default_rng(31)
    rig = RIG
    pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, rig, 600, min_angle=0.3)
    uv1 = uv1 + rng.normal(0, 0.3, uv1.shape)
    uv2 = uv2 + rng.normal(0, 0.3, uv2.shape)
    est = _estimate(rig, pan, l1, l2, uv1, uv2)
    P1 = triangulate(rig, uv1[:, 0], uv1[:, 2], pan=pan)
    P2 = triangulate(rig, uv2[:, 0], uv2[:, 2], pan=pan)
    r1, r2 = np.hypot(P1[:, 0], P1[:, 1]), np.hypot(P2[:, 0], P2[:, 1])
    with np.errstate(invalid="ignore"):
        roots = _paper_eq5(l1, l2, r1, r2)
    # Noise can pull the circles apart: both formulations then agree that they do not meet.
    ok = np.isfinite(roots).all(axis=(1, 2))
    assert np.array_equal(est.valid, ok) and ok.mean() > 0.8
    # The right root: landmark 2 on the same side of landmark 1 in the world as in the robot frame.
    w1, w2 = l1[:, None, :2] - roots, l2[:, None, :2] - roots
    world_cross = w1[..., 0] * w2[..., 1] - w1[..., 1] * w2[..., 0]
    robot_cross = P1[:, 0] * P2[:, 1] - P1[:, 1] * P2[:, 0]
    pick = np.argmax(np.sign(world_cross) == np.sign(robot_cross)[:, None], axis=1)
    paper_xy = roots[np.arange(len(pick)), pick]
    np.testing.assert_allclose(est.mean[ok, :2], paper_xy[ok], atol=1e-8)
    theta = np.angle((l1[:, 0] - est.mean[:, 0]) + 1j * (l1[:, 1] - est.mean[:, 1])) \
        - np.angle(P1[:, 0] + 1j * P1[:, 1])
    np.testing.assert_allclose(angle_residual(est.mean[ok, 2], theta[ok]), 0.0, atol=1e-10)
    # A generic nonlinear solver, started at the true position, finds the same intersection.
    for i in np.flatnonzero(ok)[:60]:
        sol = least_squares(lambda p: [np.hypot(*(p - l1[i, :2])) - r1[i],
                                       np.hypot(*(p - l2[i, :2])) - r2[i]],
                            pose[i, :2], xtol=1e-14, ftol=1e-14, gtol=1e-14)
        np.testing.assert_allclose(est.mean[i, :2], sol.x, atol=1e-8)


def test_mirror_solution_is_rejected_and_landmark_order_does_not_matter():
    rng = np.random.default_rng(32)
    pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, RIG, 500, min_angle=0.1)
    est = _estimate(RIG, pan, l1, l2, uv1, uv2)
    # The mirror image of the true position across the landmarks' baseline meets both circles.
    e = (l2[:, :2] - l1[:, :2]) / np.linalg.norm(l2[:, :2] - l1[:, :2], axis=1, keepdims=True)
    rel = pose[:, :2] - l1[:, :2]
    mirror = l1[:, :2] + 2 * (rel * e).sum(1, keepdims=True) * e - rel
    for lm in (l1, l2):
        np.testing.assert_allclose(np.linalg.norm(mirror - lm[:, :2], axis=1),
                                   np.linalg.norm(pose[:, :2] - lm[:, :2], axis=1), atol=1e-12)
    gap = np.linalg.norm(mirror - pose[:, :2], axis=1)
    assert np.all(np.linalg.norm(est.mean[:, :2] - pose[:, :2], axis=1) < 1e-3 * gap + 1e-9)
    swapped = _estimate(RIG, pan, l2, l1, uv2, uv1)
    np.testing.assert_allclose(pose_residual(swapped.mean, est.mean), 0.0, atol=1e-8)


def test_analytic_jacobian_matches_central_differences():
    rng = np.random.default_rng(33)
    for _ in range(8):
        rig = random_rig(rng)
        pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, rig, 400, min_angle=0.1)
        uv1 = uv1 + rng.normal(0, 0.2, uv1.shape)
        x0 = np.c_[uv1[:, 0], uv1[:, 2], uv2[:, 0], uv2[:, 2], pan]
        J, valid = two_landmark_jacobian(rig, *x0[:, :4].T, l1[:, :2], l2[:, :2], pan=pan)
        assert valid.mean() > 0.9
        x0, J, a, b = x0[valid], J[valid], l1[valid, :2], l2[valid, :2]

        def f(x):
            return two_landmark_mean(rig, *x[:, :4].T, a, b, pan=x[:, 4])[0]
        fd = np.empty_like(J)
        h = 1e-5
        for k in range(5):
            e = np.zeros(5)
            e[k] = h
            hi, lo = f(x0 + e), f(x0 - e)
            fd[:, :, k] = pose_residual(hi, lo) / (2 * h)
        scale = np.abs(J).max(axis=(1, 2), keepdims=True)
        assert np.max(np.abs(J - fd) / scale) < 1e-6


def test_covariance_is_j_sigma_jt():
    rng = np.random.default_rng(34)
    pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, RIG, 200)
    est = _estimate(RIG, pan, l1, l2, uv1, uv2, sigma_u2=0.7, sigma_pan2=2e-4)
    J, _ = two_landmark_jacobian(RIG, uv1[:, 0], uv1[:, 2], uv2[:, 0], uv2[:, 2], l1[:, :2],
                                 l2[:, :2], pan=pan)
    S = np.diag([0.7, 0.7, 0.7, 0.7, 2e-4])
    np.testing.assert_allclose(est.cov, J @ S @ J.transpose(0, 2, 1), rtol=1e-12, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(est.cov) > 0)


def test_shapes():
    est = two_landmark_pose(RIG, 180.0, 170.0, 140.0, 130.0, [1.0, 0.5], [1.0, -0.5],
                            sigma_u2=0.9)
    assert isinstance(est, PoseEstimate) and bool(est.valid)
    assert (est.mean.shape, est.cov.shape, est.valid.shape) == ((3,), (3, 3), ())
    b = two_landmark_pose(RIG, np.full((6, 1), 180.0), 170.0, np.full((1, 7), 140.0), 130.0,
                          [1.0, 0.5], np.tile([1.0, -0.5], (7, 1)), sigma_u2=0.9)
    assert (b.mean.shape, b.cov.shape, b.valid.shape) == ((6, 7, 3), (6, 7, 3, 3), (6, 7))
    np.testing.assert_allclose(b.mean[2, 3], est.mean)


def test_variances_with_batch_axes_broadcast_like_the_observations():
    # Scalar observations with a (k,) sigma_u2 or sigma_pan2 used to crash building the result.
    args = (RIG, 180.0, 170.0, 140.0, 130.0, [1.0, 0.5], [1.0, -0.5])
    su2, sp2 = np.array([0.9, 0.1, 0.0]), np.array([[0.0], [1e-4]])
    est = two_landmark_pose(*args, sigma_u2=su2, pan=0.1, sigma_pan2=sp2)
    assert (est.mean.shape, est.cov.shape, est.valid.shape) == ((2, 3, 3), (2, 3, 3, 3), (2, 3))
    for i in range(2):
        for j in range(3):
            one = two_landmark_pose(*args, sigma_u2=su2[j], pan=0.1, sigma_pan2=sp2[i, 0])
            np.testing.assert_array_equal(est.mean[i, j], one.mean)
            np.testing.assert_array_equal(est.cov[i, j], one.cov)
    assert np.all(est.cov[0, 2] == 0) and np.any(est.cov[1, 2] != 0)  # no noise, only pan noise
    ut = unscented(two_landmark_pose, *args, sigma_u2=su2, pan=0.1, sigma_pan2=1e-4)
    assert ut.mean.shape == (3, 3) and ut.valid.all()


def test_invalid_geometry_is_flagged_with_nan():
    d_half_m = RIG.f * RIG.baseline / 0.5                  # disparity at 0.5 m depth
    ul = np.array([170.0, 170.0, 170.0])
    ur1 = ul - np.array([d_half_m, d_half_m, 1.0])         # third: disparity below the minimum
    # Landmarks 3 m apart, both seen at about 0.5 m: the range circles cannot meet.
    est = two_landmark_pose(RIG, ul, ur1, 150.0, 150.0 - d_half_m,
                            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
                            [[0.3, 0.2], [3.0, 0.0], [0.3, 0.2]], sigma_u2=0.9)
    assert est.valid.tolist() == [True, False, False]
    assert np.isfinite(est.mean[0]).all() and np.isfinite(est.cov[0]).all()
    assert np.isnan(est.mean[1:]).all() and np.isnan(est.cov[1:]).all()


@pytest.mark.parametrize("kw, name", [
    (dict(rig="not a rig"), "rig"), (dict(ul1=np.nan), "ul1"), (dict(ur2=np.inf), "ur2"),
    (dict(landmark1_xy=[1.0]), "landmark1_xy"), (dict(landmark2_xy=[[1, 2, 3]]), "landmark2_xy"),
    (dict(landmark2_xy=[1.0, 0.5]), "coincide"), (dict(sigma_u2=-1.0), "sigma_u2"),
    (dict(pan=np.nan), "pan"), (dict(sigma_pan2=-1e-3), "sigma_pan2"),
    (dict(ul1=np.ones(2), ul2=np.ones(3)), "ul1"),
])
def test_malformed_calls_raise_naming_the_argument(kw, name):
    args = dict(rig=RIG, ul1=180.0, ur1=170.0, ul2=140.0, ur2=130.0, landmark1_xy=[1.0, 0.5],
                landmark2_xy=[1.0, -0.5], sigma_u2=0.9)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        two_landmark_pose(**args)


# --------------------------------------------------------------------------- correlated pixel noise
def test_pixel_covs_give_j_blockdiag_jt_with_finite_difference_jacobians():
    rng = np.random.default_rng(35)
    rig = random_rig(rng)
    pose, pan, l1, l2, uv1, uv2 = two_landmark_scene(rng, rig, 300, min_angle=0.1)
    n = len(pose)
    P1, P2 = random_pixel_covs(rng, n), random_pixel_covs(rng, n)
    est = two_landmark_pose(rig, uv1[:, 0], uv1[:, 2], uv2[:, 0], uv2[:, 2], l1[:, :2],
                            l2[:, :2], pan=pan, sigma_pan2=1e-4, pixel_cov1=P1, pixel_cov2=P2)
    x0 = np.c_[uv1[:, 0], uv1[:, 2], uv2[:, 0], uv2[:, 2], pan]
    h = 1e-5
    fd = np.empty((n, 3, 5))
    for k in range(5):
        e = np.zeros(5)
        e[k] = h
        hi = two_landmark_mean(rig, *(x0 + e)[:, :4].T, l1[:, :2], l2[:, :2], pan=(x0 + e)[:, 4])[0]
        lo = two_landmark_mean(rig, *(x0 - e)[:, :4].T, l1[:, :2], l2[:, :2], pan=(x0 - e)[:, 4])[0]
        fd[:, :, k] = pose_residual(hi, lo) / (2 * h)
    S = np.zeros((n, 5, 5))
    S[:, :2, :2], S[:, 2:4, 2:4], S[:, 4, 4] = P1, P2, 1e-4
    want = fd @ S @ fd.transpose(0, 2, 1)
    ok = est.valid
    assert ok.mean() > 0.9
    scale = np.abs(want[ok]).max(axis=(1, 2), keepdims=True)
    assert np.max(np.abs(est.cov[ok] - want[ok]) / scale) < 1e-5


def test_pixel_covs_match_monte_carlo_and_diagonal_equals_sigma_u2():
    rng = np.random.default_rng(36)
    l1, l2 = np.array([1.15, 0.55]), np.array([1.15, -0.55])
    u = np.array([230.0, 214.0, 90.0, 74.0])  # both landmarks near (disparity 16 px)
    P1 = np.array([[0.04, 0.03], [0.03, 0.05]])
    P2 = np.array([[0.05, -0.02], [-0.02, 0.03]])
    est = two_landmark_pose(RIG, *u, l1, l2, pixel_cov1=P1, pixel_cov2=P2)
    assert est.valid
    S = np.zeros((4, 4))
    S[:2, :2], S[2:, 2:] = P1, P2
    e = rng.multivariate_normal(u, S, 40000)
    m, ok = two_landmark_mean(RIG, *e.T, l1, l2)
    assert ok.all()
    r = pose_residual(m, est.mean)
    np.testing.assert_allclose(np.cov(r.T), est.cov, rtol=0.06, atol=1e-3 * est.cov.max())
    a = two_landmark_pose(RIG, *u, l1, l2, sigma_u2=0.3)
    b = two_landmark_pose(RIG, *u, l1, l2, pixel_cov1=0.3 * np.eye(2), pixel_cov2=0.3 * np.eye(2))
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-12)


@pytest.mark.parametrize("kw, match", [
    (dict(pixel_cov1=np.eye(2)), "both pixel_cov1 and pixel_cov2"),
    (dict(sigma_u2=0.9, pixel_cov1=np.eye(2), pixel_cov2=np.eye(2)), "exactly one"),
    (dict(), "exactly one"),
    (dict(pixel_cov1=np.eye(2), pixel_cov2=[[1.0, 0.0], [0.5, 1.0]]), "pixel_cov2.*symmetric"),
])
def test_pixel_covs_malformed(kw, match):
    with pytest.raises(ValueError, match=match):
        two_landmark_pose(RIG, 230.0, 214.0, 90.0, 74.0, [1.15, 0.55], [1.15, -0.55], **kw)


def _frame_joint(rng, kappa):
    """Two (u_l, u_r) covariances and the frame term's cross-covariance between them."""
    from localization.pixelnoise import frame_cross_cov
    P1 = np.array([[0.04, 0.03], [0.03, 0.05]])
    P2 = np.array([[0.05, -0.01], [-0.01, 0.06]])
    return P1, P2, frame_cross_cov(P1, P2, kappa)


def test_cross_covariance_of_one_frame_matches_monte_carlo_and_finite_differences():
    """With pixel_cov12 the first-order covariance is J S J^T of the full (4, 4) (finite-
    difference Jacobian), matches Monte Carlo of correlated draws, moves variance between the
    directions across and along the landmarks' baseline as the disparities' correlation
    says, and the sampling propagations perturb with the same joint covariance."""
    from localization.propagation import gauss_hermite, monte_carlo
    rng = np.random.default_rng(37)
    l1, l2 = np.array([1.15, 0.55]), np.array([1.15, -0.55])
    u = np.array([230.0, 214.0, 90.0, 74.0])
    P1, P2, C12 = _frame_joint(rng, 0.6)
    d12 = C12 @ [1, -1] @ [1, -1]  # cov(d1, d2): corr(d1, d2) is the kappa asked for
    v1, v2 = P1 @ [1, -1] @ [1, -1], P2 @ [1, -1] @ [1, -1]
    assert d12 / np.sqrt(v1 * v2) == pytest.approx(0.6)
    est = two_landmark_pose(RIG, *u, l1, l2, pixel_cov1=P1, pixel_cov2=P2, pixel_cov12=C12)
    S = np.zeros((4, 4))
    S[:2, :2], S[2:, 2:], S[:2, 2:], S[2:, :2] = P1, P2, C12, C12.T
    h, fd = 1e-5, np.empty((3, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        fd[:, k] = pose_residual(two_landmark_mean(RIG, *(u + e), l1, l2)[0],
                                 two_landmark_mean(RIG, *(u - e), l1, l2)[0]) / (2 * h)
    np.testing.assert_allclose(est.cov, fd @ S @ fd.T, rtol=1e-5, atol=1e-12)
    draws = rng.multivariate_normal(u, S, 40000)
    m, ok = two_landmark_mean(RIG, *draws.T, l1, l2)
    assert ok.all()
    np.testing.assert_allclose(np.cov(pose_residual(m, est.mean).T), est.cov, rtol=0.06,
                               atol=1e-3 * est.cov.max())
    # The baseline runs along world y: a positive disparity correlation makes the ranges'
    # sum (x, across) vary more and their difference (y, along) less.
    free = two_landmark_pose(RIG, *u, l1, l2, pixel_cov1=P1, pixel_cov2=P2)
    assert est.cov[0, 0] > 1.3 * free.cov[0, 0] and est.cov[1, 1] < 0.7 * free.cov[1, 1]
    kw = dict(pixel_cov1=P1, pixel_cov2=P2, pixel_cov12=C12)
    gh = gauss_hermite(two_landmark_pose, RIG, *u, l1, l2, n_nodes=5, **kw)
    mc = monte_carlo(two_landmark_pose, RIG, *u, l1, l2, rng=np.random.default_rng(1),
                     n_samples=40000, **kw)
    for other in (gh, mc):
        np.testing.assert_allclose(other.cov[:2, :2], est.cov[:2, :2], rtol=0.06)


def test_cross_covariance_malformed():
    P1, P2, C12 = _frame_joint(None, 0.5)
    base = (RIG, 230.0, 214.0, 90.0, 74.0, [1.15, 0.55], [1.15, -0.55])
    with pytest.raises(ValueError, match="needs pixel_cov1 and pixel_cov2"):
        two_landmark_pose(*base, sigma_u2=0.9, pixel_cov12=C12)
    with pytest.raises(ValueError, match="pixel_cov12 must have shape"):
        two_landmark_pose(*base, pixel_cov1=P1, pixel_cov2=P2, pixel_cov12=np.ones(2))
    with pytest.raises(ValueError, match="not a covariance"):  # |corr| > 1 between them
        two_landmark_pose(*base, pixel_cov1=P1, pixel_cov2=P2, pixel_cov12=3 * C12)
    with pytest.raises(ValueError, match="finite"):
        two_landmark_pose(*base, pixel_cov1=P1, pixel_cov2=P2, pixel_cov12=np.full((2, 2), np.nan))
