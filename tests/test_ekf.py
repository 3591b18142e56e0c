"""EKF tracker: Jacobians against finite differences, Monte Carlo consistency (NEES), gating,
kidnapped-robot re-initialisation and accuracy against the paper's global fixes."""
import math

import numpy as np
import pytest
from scipy.stats import binom
from scipy.stats import t as t_dist

from localization import (Fix, PoseEstimate, StereoRig, average_nees_band, best_fix,
                          chi2_gate, nees, pose_residual, single_landmark_pose,
                          two_landmark_pose)
from localization.active import best_pan, nearest_landmark_pan, visible_landmarks
from localization.ekf import (UPDATES, EKFTracker, correlated_R, correlation_factor,
                              covariance_update, detection_R, memory_correlation_factor,
                              memory_lambda,
                              gauss_hermite_stereo_update, heading_h, iplf_stereo_update,
                              iterated_stereo_update,
                              motion_model, odometry_from_poses, odometry_Q, predict, stereo_h,
                              stereo_h_batch, unscented_stereo_update, update)

# sim/config.py defaults, copied so that this test stays free of sim: 45 deg fovy, b = 3 cm,
# xc = 3 cm, camera 10 cm high, 320x240, min disparity 2 px; four beacons 5 cm behind the
# goal lines of a 2.2 m x 1.8 m field, 0.35 m in from the side lines, 15 cm high.
RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.10, 320, 240, min_disparity=2.0)
LANDMARKS = {"red": (-1.15, 0.55, 0.15), "yellow": (-1.15, -0.55, 0.15),
             "blue": (1.15, 0.55, 0.15), "magenta": (1.15, -0.55, 0.15)}
LM = np.array(list(LANDMARKS.values()))
NAMES = list(LANDMARKS)
SIGMA_U2 = 0.9
SIGMA_THETA = math.radians(3.5)
SIGMA_V, SIGMA_OMEGA, FLOOR = 0.02, 0.05, 1e-6
PAN_LIMITS = math.radians(120.0)
DT = 0.1


def central_diff(fun, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.asarray(fun(x + d)) - np.asarray(fun(x - d))) / (2 * eps))
    return np.stack(cols, axis=-1)


def rel_err(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12)


# --- Jacobians ---------------------------------------------------------------------------
@pytest.mark.parametrize("u", [(0.3, 0.8), (0.25, 0.0), (0.2, 1e-5), (-0.1, -2.5), (0.0, 0.4),
                               (0.3, -0.2, 0.8), (0.0, 0.25, 0.0), (-0.1, 0.2, 1e-5)])
def test_motion_jacobians_match_finite_differences(u):
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
        _, F, G = motion_model(x, u, 0.3)
        # Differentiate the unwrapped increment so a heading crossing +-pi cannot spoil FD.
        F_fd = central_diff(lambda s: motion_model(s, u, 0.3)[0] - np.r_[0, 0, s[2]], x)
        F_fd[2, 2] += 1.0
        G_fd = central_diff(lambda w: pose_residual(motion_model(x, w, 0.3)[0], x), u)
        assert rel_err(F, F_fd) <= 1e-6
        assert rel_err(G, G_fd) <= 1e-6


@pytest.mark.parametrize("vy", [None, 0.3])
def test_motion_model_is_the_exact_arc(vy):
    # Integrate the body-frame velocity ODE finely and compare with the closed form.
    x0, (v, w), dt = np.array([0.2, -0.1, 2.9]), (0.4, 1.7), 0.8
    u = (v, w) if vy is None else (v, vy, w)
    vy = vy or 0.0
    x = x0.copy()
    n = 20000
    for _ in range(n):
        th = x[2] + w * dt / n / 2
        x = x + dt / n * np.array([v * math.cos(th) - vy * math.sin(th),
                                   v * math.sin(th) + vy * math.cos(th), w])
    np.testing.assert_allclose(pose_residual(motion_model(x0, u, dt)[0], x), 0, atol=1e-9)


def test_odometry_from_poses_inverts_the_motion_model():
    rng = np.random.default_rng(5)
    for _ in range(50):
        x0 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)])
        u = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)])
        if rng.random() < 0.2:
            u[2] = 0.0
        x1 = motion_model(x0, u, 0.4)[0]
        np.testing.assert_allclose(odometry_from_poses(x0, x1, 0.4), u, atol=1e-9)
        # unicycle: the forward speed whose end point is closest to x1
        uni = odometry_from_poses(x0, x1, 0.4, holonomic=False)
        np.testing.assert_allclose(uni, u[[0, 2]], atol=1e-9)
        vs = uni[0] + np.linspace(-0.01, 0.01, 5)
        d = [np.hypot(*(motion_model(x0, (v, uni[1]), 0.4)[0] - x1)[:2]) for v in vs]
        assert np.argmin(d) == 2
    with pytest.raises(ValueError, match="dt"):
        odometry_from_poses(np.zeros(3), np.ones(3), 0.0)


def test_stereo_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(50):
        x = np.array([*rng.uniform(-0.9, 0.9, 2), rng.uniform(-math.pi, math.pi)])
        lm = LM[rng.integers(4)]
        pan = rng.uniform(-2, 2)
        z, H = stereo_h(x, RIG, lm, pan)
        np.testing.assert_allclose(z, RIG.project_world(x, lm, pan)[[0, 2]])
        if not np.all(np.isfinite(z)):
            assert np.all(np.isnan(H))
            continue
        H_fd = central_diff(lambda s: RIG.project_world(s, lm, pan)[[0, 2]], x)
        assert rel_err(H, H_fd) <= 1e-6
        checked += 1
    assert checked >= 20


def test_heading_model_and_wrapped_residual():
    z, H = heading_h([0.0, 0.0, 3.1])
    assert z[0] == 3.1 and np.array_equal(H, [[0, 0, 1]])
    # Measured heading just across -pi from the state: the correction is small, not ~2 pi.
    x, P = np.array([0.0, 0.0, math.pi - 0.02]), np.diag([0.01, 0.01, 0.01])
    x_new, _, nis = update(x, P, [-math.pi + 0.02], [x[2]], H, [[0.01]], angular=[True])
    assert abs(pose_residual(x_new, x)[2] - 0.02) < 1e-12  # half-way to +0.04
    assert nis == pytest.approx(0.04 ** 2 / 0.02)


def test_update_is_the_information_form_and_joseph_is_symmetric():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    P = A @ A.T + 0.1 * np.eye(3)
    H = rng.normal(size=(2, 3))
    R = np.diag([0.5, 0.9])
    P_new, K, S = covariance_update(P, H, R)
    np.testing.assert_allclose(P_new, np.linalg.inv(np.linalg.inv(P) + H.T @ np.linalg.inv(R) @ H),
                               rtol=1e-10, atol=1e-12)
    assert np.array_equal(P_new, P_new.T)
    # Gating: a measurement beyond the gate leaves x, P untouched.
    x = np.zeros(3)
    z_far = H @ x + 10 * np.sqrt(np.diag(S))
    x2, P2, nis = update(x, P, z_far, H @ x, H, R, gate=chi2_gate(2, 0.99))
    assert nis > chi2_gate(2, 0.99) and np.array_equal(x2, x) and np.array_equal(P2, P)
    # Invalid observation (NaN) is ignored: NaN NIS, nothing changes.
    x3, P3, nis3 = update(x, P, [np.nan, 1.0], H @ x, H, R)
    assert math.isnan(nis3) and np.array_equal(P3, P)


def test_iterated_update_reaches_the_posterior_mode():
    # Far landmark, prior 30 cm off: the iterated update is the MAP estimate (the gradient of
    # the negative log posterior vanishes there); the plain EKF update is not.
    truth = np.array([-0.2, 0.1, 0.1])
    lm = LM[2]
    z = RIG.project_world(truth, lm, 0.0)[[0, 2]]
    x0, P = truth + [-0.3, 0.05, 0.02], np.diag([0.3, 0.15, 0.06]) ** 2
    R = SIGMA_U2 * np.eye(2)

    def grad(x):
        zp, H = stereo_h(x, RIG, lm, 0.0)
        return np.linalg.solve(P, pose_residual(x, x0)) - H.T @ np.linalg.solve(R, z - zp)

    x_plain, P_plain, nis1 = iterated_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=1)
    x_it, P_it, nis10 = iterated_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=20)
    z_pred, H = stereo_h(x0, RIG, lm, 0.0)
    ref = update(x0, P, z, z_pred, H, R)
    np.testing.assert_allclose(x_plain, ref[0]) and np.testing.assert_allclose(P_plain, ref[1])
    assert nis1 == nis10 == ref[2]  # gated on the prior's innovation either way
    scale = np.linalg.norm(np.linalg.solve(P, pose_residual(x_plain, x0)))
    assert np.linalg.norm(grad(x_it)) < 1e-6 * scale < np.linalg.norm(grad(x_plain))
    with pytest.raises(ValueError, match="iterations"):
        iterated_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=0)


def _one_update_nees(rule, n=400, seed=8):
    """Mean full-pose NEES of one stereo update over Monte Carlo draws of the truth from the
    prior and of the pixel noise: the Bayesian consistency test of an update rule. Prior
    10 cm x 6 cm x 60 mrad (a global fix's size) about (0, 0, 0), landmark 1 m ahead."""
    rng = np.random.default_rng(seed)
    x0, sd = np.zeros(3), np.array([0.10, 0.06, 0.06])
    P0, lm, R = np.diag(sd ** 2), np.array([1.03, 0.0, 0.15]), SIGMA_U2 * np.eye(2)
    truth = x0 + sd * rng.standard_normal((n, 3))
    z = RIG.project_world(truth, lm, 0.0)[:, [0, 2]] + math.sqrt(SIGMA_U2) * rng.standard_normal((n, 2))
    q = []
    for t, zz in zip(truth, z):
        x, P, _ = rule(x0, P0, zz, RIG, lm, 0.0, R)
        q.append(nees(PoseEstimate(x, P, np.array(True)), t))
    return float(np.mean(q))


def test_gauss_hermite_update_is_consistent_where_linearised_updates_are_not():
    """The pixel model's mixed range x heading term: the landmark's bearing moves with theta
    and with the cross-range offset over the uncertain range. Linearising (EKF), iterating
    (IEKF) or axis-aligned sigma points (UKF) miss it and one update from a global-fix-sized
    prior is several times overconfident; the tensor-product Gauss-Hermite rule integrates it."""
    lo, hi = average_nees_band(400, 3)
    gh = _one_update_nees(gauss_hermite_stereo_update)
    ekf = _one_update_nees(lambda *a: iterated_stereo_update(*a, iterations=1))
    iekf = _one_update_nees(lambda *a: iterated_stereo_update(*a, iterations=10))
    ukf = _one_update_nees(unscented_stereo_update)
    print(f"mean NEES after one update: GH {gh:.2f}, EKF {ekf:.2f}, IEKF {iekf:.2f}, "
          f"UKF {ukf:.2f} (band {lo:.2f}-{hi:.2f})")
    assert lo <= gh <= hi
    assert min(ekf, ukf) > 2.5 * hi and iekf > 1.3 * hi


def test_sigma_point_updates_reduce_to_the_ekf_for_a_tight_prior():
    x0, P = np.array([0.1, -0.2, 0.3]), np.diag([1e-3, 1e-3, 1e-3]) ** 2
    lm = LM[2]
    R = SIGMA_U2 * np.eye(2)
    z = RIG.project_world(x0 + [5e-4, -5e-4, 1e-3], lm, 0.0)[[0, 2]] + [0.3, -0.2]
    plain = iterated_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=1)
    # the IPLF relinearises about its posterior, as the IEKF does about its estimate
    iekf = iterated_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=10)
    for rule, ref in ((gauss_hermite_stereo_update, plain), (unscented_stereo_update, plain),
                      (iplf_stereo_update, iekf)):
        x, P1, nis = rule(x0, P, z, RIG, lm, 0.0, R)
        np.testing.assert_allclose(x, ref[0], atol=1e-6)  # 0.1 % of the prior sigma
        np.testing.assert_allclose(P1, ref[1], rtol=1e-4, atol=1e-14)
        assert nis == pytest.approx(ref[2], rel=1e-2)
        # gating and an invalid observation behave as in the EKF update
        x2, P2, nis2 = rule(x0, P, z + 50.0, RIG, lm, 0.0, R, gate=chi2_gate(2, 0.999))
        assert nis2 > chi2_gate(2, 0.999) and np.array_equal(x2, x0) and np.array_equal(P2, P)
        assert math.isnan(rule(x0, P, [np.nan, 1.0], RIG, lm, 0.0, R)[2])
    with pytest.raises(ValueError, match="n_nodes"):
        gauss_hermite_stereo_update(x0, P, z, RIG, lm, 0.0, R, n_nodes=1)
    with pytest.raises(ValueError, match="iterations"):
        iplf_stereo_update(x0, P, z, RIG, lm, 0.0, R, iterations=0)


def test_iplf_starts_from_the_gauss_hermite_update_and_relinearises_at_the_posterior():
    # A wide prior 1.5 m from a landmark: one IPLF iteration is the Gauss-Hermite update;
    # at convergence the statistical linearisation about the posterior N(x, P) reproduces
    # that posterior (a fixed point), which the first iterate is not.
    truth = np.array([-0.2, 0.1, 0.1])
    lm = LM[2]
    R = SIGMA_U2 * np.eye(2)
    z = RIG.project_world(truth, lm, 0.0)[[0, 2]] + [0.4, -0.3]
    x0, P0 = truth + [-0.2, 0.05, 0.03], np.diag([0.25, 0.1, 0.06]) ** 2
    gh = gauss_hermite_stereo_update(x0, P0, z, RIG, lm, 0.0, R)
    one = iplf_stereo_update(x0, P0, z, RIG, lm, 0.0, R, iterations=1)
    for a, b in zip(gh, one):
        np.testing.assert_array_equal(a, b)
    x, P, nis = iplf_stereo_update(x0, P0, z, RIG, lm, 0.0, R, iterations=30)
    assert nis == gh[2]  # gated on the prior's innovation

    def shift(x1, P1):  # how far one more iteration moves an iterate, in its own sigmas
        x2, _, _ = _iplf_step(x0, P0, z, lm, R, x1, P1)
        return np.linalg.norm(np.linalg.solve(np.linalg.cholesky(P1), pose_residual(x2, x1)))

    assert shift(x, P) < 1e-6 < 1e-2 < shift(gh[0], gh[1])


def _iplf_step(x0, P0, z, lm, R, xi, Pi):
    """One IPLF iteration written out independently: Gauss-Hermite statistical linear
    regression of h about N(xi, Pi), then the Kalman update of the prior (x0, P0)."""
    from localization.propagation import gauss_hermite_rule
    t, w = gauss_hermite_rule(3, 3)
    chi = xi + t @ np.linalg.cholesky(Pi).T
    zs = RIG.project_world(chi, lm, 0.0)[:, [0, 2]]
    zm = w @ zs
    Pxz = (w[:, None] * (chi - xi)).T @ (zs - zm)
    A = np.linalg.solve(Pi, Pxz).T
    Om = (w[:, None] * (zs - zm)).T @ (zs - zm) - A @ Pi @ A.T
    S = A @ P0 @ A.T + Om + R
    K = P0 @ A.T @ np.linalg.inv(S)
    return x0 + K @ (z - zm - A @ (x0 - xi)), P0 - K @ S @ K.T, S


def test_batched_stereo_model_equals_the_single_one():
    rng = np.random.default_rng(9)
    x = np.array([0.2, -0.1, 0.7])
    pans = rng.uniform(-2, 2, (5, 1))
    z, H = stereo_h_batch(x, RIG, LM, pans)                                  # (5, 4, ...)
    assert z.shape == (5, 4, 2) and H.shape == (5, 4, 2, 3)
    for k in range(5):
        for j in range(4):
            z1, H1 = stereo_h(x, RIG, LM[j], float(pans[k, 0]))
            np.testing.assert_allclose(z[k, j], z1, rtol=1e-12, equal_nan=True)
            if np.all(np.isfinite(z1)):
                np.testing.assert_allclose(H[k, j], H1, rtol=1e-12)


def test_tracker_update_rules():
    assert set(UPDATES) == {"gauss_hermite", "unscented", "iterated", "iplf"}
    assert EKFTracker(RIG, LANDMARKS).update == "gauss_hermite"
    for bad in (dict(update="kalman"), dict(propagation="taylor"), dict(init_inflation=0.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            EKFTracker(RIG, LANDMARKS, **bad)
    # Every rule tracks a standing robot alike: same accepted updates, estimates within 1 mm.
    est = []
    for rule in UPDATES:
        tr = EKFTracker(RIG, LANDMARKS, update=rule)
        tr.initialize(mean=[0.01, -0.01, 0.02], cov=np.diag([0.02, 0.02, 0.03]) ** 2)
        uv = RIG.project_world(np.zeros(3), LM, 0.0)[:, [0, 2]]
        for _ in range(5):
            rep = tr.step((0.0, 0.0), DT, {"blue": tuple(uv[2]), "magenta": tuple(uv[3])},
                          heading=0.0)
            assert rep.accepted == ("blue", "magenta")
        est.append(tr.x)
    est = np.array(est)
    assert np.max(np.ptp(est, axis=0)) < 1e-3 and np.max(np.abs(est)) < 0.02


def test_odometry_Q_matches_sampled_motion_noise():
    rng = np.random.default_rng(4)
    x, u = np.array([0.1, 0.2, 0.7]), np.array([0.3, 0.9])
    Q = odometry_Q(x, u, 0.5, SIGMA_V, SIGMA_OMEGA, floor_rate=0.0)
    du = rng.normal(size=(20000, 2)) * [SIGMA_V, SIGMA_OMEGA]
    x_true = motion_model(x, u, 0.5)[0]
    samples = np.array([pose_residual(motion_model(x, u + d, 0.5)[0], x_true) for d in du])
    C = np.cov(samples.T)
    # Compare on the correlation scale: sampling error ~ 1/sqrt(20000) = 0.007 there.
    scale = np.sqrt(np.outer(np.diag(Q), np.diag(Q)))
    assert np.max(np.abs(C - Q) / scale) < 0.04
    assert np.all(np.linalg.eigvalsh(odometry_Q(x, (0, 0), 0.5, SIGMA_V, SIGMA_OMEGA)) > 0)
    # holonomic odometry: sigma_v on each of v_x, v_y
    u3 = np.array([0.3, -0.1, 0.9])
    Q3 = odometry_Q(x, u3, 0.5, SIGMA_V, SIGMA_OMEGA, floor_rate=0.0)
    du3 = rng.normal(size=(20000, 3)) * [SIGMA_V, SIGMA_V, SIGMA_OMEGA]
    x3 = motion_model(x, u3, 0.5)[0]
    C3 = np.cov(np.array([pose_residual(motion_model(x, u3 + d, 0.5)[0], x3) for d in du3]).T)
    assert np.max(np.abs(C3 - Q3) / np.sqrt(np.outer(np.diag(Q3), np.diag(Q3)))) < 0.04


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="u"):
        motion_model(np.zeros(3), (1.0,), 0.1)
    with pytest.raises(ValueError, match="dt"):
        motion_model(np.zeros(3), (1.0, 0.0), -0.1)
    with pytest.raises(ValueError, match="Q"):
        predict(np.zeros(3), np.eye(3), (1, 0), 0.1, np.eye(2))
    with pytest.raises(ValueError, match="sigma_v"):
        odometry_Q(np.zeros(3), (1, 0), 0.1, -1.0, 0.1)
    # NaN odometry used to give a NaN state that only the next update complained about.
    with pytest.raises(ValueError, match="u must be finite"):
        motion_model(np.zeros(3), (np.nan, 0.1), 0.1)
    # Bad odometry noise used to pass the constructor and fail at the first predict().
    for kw in (dict(sigma_v=-0.01), dict(sigma_omega=math.nan), dict(floor_rate=-1.0)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            EKFTracker(RIG, LANDMARKS, **kw)
    tr = EKFTracker(RIG, LANDMARKS)
    with pytest.raises(ValueError, match="not initialised"):
        tr.predict((0.1, 0.0), 0.1)
    with pytest.raises(ValueError, match="invalid"):
        tr.initialize(PoseEstimate(np.full(3, np.nan), np.full((3, 3), np.nan), np.array(False)))
    tr.initialize(mean=np.zeros(3), cov=np.eye(3))
    with pytest.raises(ValueError, match="unknown landmark"):
        tr.update_landmark("green", 100.0, 90.0)
    with pytest.raises(ValueError, match="u must be finite"):
        tr.predict((0.1, math.inf), 0.1)
    assert np.all(np.isfinite(tr.x))  # the failed predict left the track alone


# --- synthetic driving ---------------------------------------------------------------------
def control(k):
    """Laps of radius 0.6 m around the centre of the field at a varying speed."""
    v = 0.25 * (1.0 + 0.4 * math.sin(0.8 * k * DT))
    return np.array([v, v / 0.6])


def observe(rng, truth, pan):
    """Stereo pixels of the landmarks truly in view (exact projection + N(0, 0.9 px^2)) and a
    noisy heading."""
    vis = visible_landmarks(RIG, truth, LM, pan)
    uv = RIG.project_world(truth, LM, pan)[:, [0, 2]]
    uv = uv + rng.normal(scale=math.sqrt(SIGMA_U2), size=uv.shape)
    dets = {NAMES[i]: (uv[i, 0], uv[i, 1]) for i in np.flatnonzero(vis)}
    return dets, truth[2] + rng.normal(scale=SIGMA_THETA)


def simulate(seed, n_steps=200, init="truth", pan_policy="track", kidnap_at=None,
             kidnap_to=None):
    """One seeded run through ``EKFTracker.step``. Returns a dict: ``truth``, ``track`` (n, 3)
    and ``nees`` (n,) for the steps with an initialised track, the ``tracker``, the step
    ``reports`` and ``fixes``: (truth, single-landmark fix mean) for every valid detection."""
    rng = np.random.default_rng(seed)
    truth = np.array([0.6, 0.0, math.pi / 2])
    tr = EKFTracker(RIG, LANDMARKS, sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA ** 2,
                    sigma_v=SIGMA_V, sigma_omega=SIGMA_OMEGA, floor_rate=FLOOR)
    if init == "truth":
        P0 = np.diag([0.03, 0.03, 0.05]) ** 2
        tr.initialize(mean=truth + rng.multivariate_normal(np.zeros(3), P0), cov=P0)
    out = dict(truth=[], track=[], nees=[], reports=[], fixes=[], tracker=tr)
    pan = 0.0
    for k in range(n_steps):
        u = control(k)
        truth = motion_model(truth, u, DT)[0] + rng.normal(scale=math.sqrt(FLOOR * DT), size=3)
        if k == kidnap_at:
            truth = np.asarray(kidnap_to, dtype=float)
        u_odo = u + rng.normal(size=2) * [SIGMA_V, SIGMA_OMEGA]
        if pan_policy == "scan" or not tr.initialized:
            pan = math.radians([-60.0, 0.0, 60.0][k % 3])
        elif pan_policy == "track":  # at the nearest landmark, by the predicted track
            pan = nearest_landmark_pan(motion_model(tr.x, u_odo, DT)[0], RIG, LM, PAN_LIMITS)
        else:  # "active": where the predicted posterior position covariance is smallest
            pan = best_pan(motion_model(tr.x, u_odo, DT)[0], tr.P, RIG, LM, pan, PAN_LIMITS,
                           np.radians(np.arange(-120.0, 121.0, 10.0)), sigma_u2=SIGMA_U2)
        dets, heading = observe(rng, truth, pan)
        for name, (ul, ur) in dets.items():
            f = single_landmark_pose(RIG, ul, ur, heading, LANDMARKS[name][:2],
                                     sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA ** 2, pan=pan)
            if f.valid:
                out["fixes"].append((truth.copy(), f.mean))
        out["reports"].append(tr.step(u_odo, DT, dets, pan=pan, heading=heading))
        if tr.initialized:
            out["truth"].append(truth.copy())
            out["track"].append(tr.x.copy())
            out["nees"].append(float(nees(tr.estimate, truth)))
    for key in ("truth", "track", "nees"):
        out[key] = np.array(out[key])
    return out


@pytest.fixture(scope="module")
def monte_carlo():
    return [simulate(seed) for seed in range(30)]


def test_synthetic_drive_stays_on_the_field(monte_carlo):
    truth = monte_carlo[0]["truth"]
    assert np.all(np.abs(truth[:, 0]) < 1.1) and np.all(np.abs(truth[:, 1]) < 0.9)


def test_filter_is_consistent_nees_inside_monte_carlo_band(monte_carlo):
    N = np.stack([r["nees"] for r in monte_carlo])  # (M, steps)
    M, n = N.shape
    lo, hi = average_nees_band(M, 3)
    avg = N.mean(axis=0)
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.90, f"only {inside:.0%} of steps inside [{lo:.2f}, {hi:.2f}]"
    # Time-averaged NEES. The chi2(3 M n) / (M n) band assumes NEES independent over time,
    # but a track's errors are correlated over ~2-3 s (lag-1 autocorrelation ~0.7 here), which
    # makes that band ~4x too narrow. The per-trial time averages *are* independent across
    # the seeded trials, so their Student-t 95 % band about the expected value 3 is exact.
    per_trial = N.mean(axis=1)
    half = t_dist.ppf(0.975, M - 1) * per_trial.std(ddof=1) / math.sqrt(M)
    print(f"time-averaged NEES {N.mean():.3f}, 95 % band 3 +- {half:.3f}; "
          f"{inside:.0%} of per-step averages inside [{lo:.2f}, {hi:.2f}]")
    assert abs(N.mean() - 3.0) <= half, f"time-averaged NEES {N.mean():.3f} not in 3 +- {half:.3f}"


def test_correct_detections_pass_the_gate_at_its_rate(monte_carlo):
    acc = sum(r["tracker"].n_landmark_accepted for r in monte_carlo)
    rej = sum(r["tracker"].n_landmark_rejected for r in monte_carlo)
    n = acc + rej
    assert n > 3000  # landmarks were actually seen and fused
    # A consistent filter rejects a fraction 1 - gate_prob of correct measurements.
    rate = 1.0 - monte_carlo[0]["tracker"].gate_prob
    lo, hi = binom.ppf([0.001, 0.999], n, rate)
    assert lo <= rej <= hi, f"{rej} of {n} correct updates gated out"
    assert all(r["tracker"].n_reinit == 0 for r in monte_carlo)


def test_tracking_beats_single_landmark_global_fixes():
    # Initialised from the first global fix (the paper's single-landmark estimate).
    runs = [simulate(100 + s, init="fix") for s in range(10)]
    assert all(r["reports"][0].initialized for r in runs)
    err_track = np.concatenate([np.hypot(*(r["truth"] - r["track"])[:, :2].T) for r in runs])
    fixes = [f for r in runs for f in r["fixes"]]
    err_fix = np.array([np.hypot(*(t[:2] - m[:2])) for t, m in fixes])
    rmse_track = math.sqrt(np.mean(err_track ** 2))
    rmse_fix = math.sqrt(np.mean(err_fix ** 2))
    print(f"position RMSE: track {rmse_track * 100:.2f} cm over {err_track.size} steps, "
          f"single-landmark fixes {rmse_fix * 100:.2f} cm over {err_fix.size} fixes; "
          f"medians {np.median(err_track) * 100:.2f} / {np.median(err_fix) * 100:.2f} cm")
    assert rmse_track <= 0.5 * rmse_fix


def test_active_pan_tracks_better_than_nearest_landmark_pan():
    def rmse(policy):
        runs = [simulate(300 + s, n_steps=120, pan_policy=policy) for s in range(4)]
        err = np.concatenate([np.hypot(*(r["truth"] - r["track"])[:, :2].T) for r in runs])
        return math.sqrt(np.mean(err ** 2))
    nearest, active = rmse("track"), rmse("active")
    print(f"position RMSE: nearest-landmark pan {nearest * 100:.2f} cm, "
          f"best_pan {active * 100:.2f} cm")
    assert active < 0.75 * nearest


# --- wrong detections and the kidnapped robot ---------------------------------------------
def _tracker_at_origin():
    """A settled track at the true pose (0, 0, 0): blue and magenta both in view at pan 0.

    Settled by ten steps standing still with exact pixels and heading; returns the tracker
    (counters reset) and every landmark's exact pixels."""
    tr = EKFTracker(RIG, LANDMARKS, sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA ** 2)
    tr.initialize(mean=[0.01, -0.01, 0.02], cov=np.diag([0.02, 0.02, 0.03]) ** 2)
    uv = RIG.project_world(np.zeros(3), LM, 0.0)[:, [0, 2]]
    assert list(visible_landmarks(RIG, np.zeros(3), LM, 0.0)) == [False, False, True, True]
    px = {name: tuple(uv[i]) for i, name in enumerate(NAMES)}
    for _ in range(10):
        tr.step((0.0, 0.0), DT, {"blue": px["blue"], "magenta": px["magenta"]}, heading=0.0)
    assert tr.n_landmark_accepted == 20 and np.max(np.abs(tr.x)) < 0.01
    tr.n_landmark_accepted = 0
    return tr, px


@pytest.mark.parametrize("kind", ["swapped", "offset"])
def test_planted_wrong_detection_is_gated_out_and_counted(kind):
    tr, px = _tracker_at_origin()
    if kind == "swapped":  # blue's blob labelled magenta and vice versa
        dets = {"blue": px["magenta"], "magenta": px["blue"]}
    else:  # a mis-segmented blob 15 px off
        dets = {"blue": (px["blue"][0] + 15.0, px["blue"][1] + 15.0)}
    x_before, P_before = tr.x.copy(), tr.P.copy()
    report = tr.step((0.0, 0.0), 0.0, dets, pan=0.0)
    print(f"{kind}: NIS", {n: round(tr.last_nis[n], 1) for n in dets})
    assert report.rejected == tuple(dets) and report.accepted == ()
    assert tr.n_landmark_rejected == len(dets) and tr.n_landmark_accepted == 0
    assert all(tr.last_nis[name] > chi2_gate(2, 0.99) for name in dets)
    np.testing.assert_allclose(tr.x, x_before, atol=1e-9)
    np.testing.assert_allclose(tr.P, P_before, atol=1e-9)
    assert not report.reinitialized  # no global fix was given: nothing to re-initialise to
    # The correct pixels are accepted.
    report = tr.step((0.0, 0.0), 0.0, {"blue": px["blue"], "magenta": px["magenta"]}, pan=0.0)
    assert report.accepted == ("blue", "magenta") and tr.n_landmark_accepted == 2


def test_one_wrong_detection_does_not_reinitialise():
    tr, px = _tracker_at_origin()
    fix = PoseEstimate(np.array([0.5, 0.2, 1.0]), np.diag([0.01, 0.01, 0.01]), np.array(True))
    for _ in range(tr.reinit_after - 1):
        tr.step((0.0, 0.0), 0.0, {"blue": px["magenta"]}, fix=fix)
    assert tr.n_reinit == 0 and tr.consecutive_rejected == tr.reinit_after - 1
    # A fix that agrees with the track never re-initialises, however many rejections.
    agree = PoseEstimate(tr.x + 0.001, tr.P.copy(), np.array(True))
    for _ in range(5):
        tr.step((0.0, 0.0), 0.0, {"blue": px["magenta"]}, fix=agree)
    assert tr.n_reinit == 0


def test_kidnapped_robot_is_reinitialised():
    k0 = 60
    run = simulate(11, n_steps=120, pan_policy="scan", kidnap_at=k0,
                   kidnap_to=(-0.6, 0.0, -math.pi / 2))
    tr, reports = run["tracker"], run["reports"]
    reinit_steps = [k for k, r in enumerate(reports) if r.reinitialized]
    assert tr.n_reinit == 1 and len(reinit_steps) == 1
    assert k0 <= reinit_steps[0] <= k0 + 10
    err = np.hypot(*(run["truth"] - run["track"])[:, :2].T)
    assert np.max(err[k0 - 10:k0]) < 0.05  # tracking before the kidnap
    assert np.max(err[reinit_steps[0] + 10:]) < 0.05  # and again after re-initialisation
    assert tr.n_heading_rejected >= 1  # the heading sensor disagreed too


def test_global_fix_is_the_most_precise_estimate_and_initialises_the_track():
    truth = np.array([0.1, -0.2, 0.15])
    pan = 0.0
    uv = RIG.project_world(truth, LM, pan)[:, [0, 2]]
    dets = {"blue": tuple(uv[2]), "magenta": tuple(uv[3])}
    tr = EKFTracker(RIG, LANDMARKS, sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA ** 2,
                    propagation="first_order")  # the paper's covariances, to compare with
    singles = [single_landmark_pose(RIG, *dets[n], truth[2], LANDMARKS[n][:2], sigma_u2=SIGMA_U2,
                                    sigma_theta2=SIGMA_THETA ** 2, pan=pan) for n in dets]
    pair = two_landmark_pose(RIG, *dets["blue"], *dets["magenta"], LANDMARKS["blue"][:2],
                             LANDMARKS["magenta"][:2], sigma_u2=SIGMA_U2, pan=pan)
    cands = singles + [pair]
    best = cands[int(np.argmin([np.trace(c.cov[:2, :2]) for c in cands]))]
    fix = tr.global_fix(dets, truth[2], pan)
    np.testing.assert_allclose(fix.mean, best.mean)
    np.testing.assert_allclose(fix.cov, best.cov)
    # Without a heading only the two-landmark fix is possible; it initialises the track.
    fix2 = tr.global_fix(dets, None, pan)
    np.testing.assert_allclose(fix2.mean, pair.mean)
    np.testing.assert_allclose(pair.mean, truth, atol=1e-9)  # exact pixels: exact pose
    report = tr.step((0.0, 0.0), DT, dets, pan=pan)
    assert report.initialized and tr.initialized
    assert tr.init_inflation == 3.0  # the default: one fix's tails are heavier than its cov
    np.testing.assert_allclose(tr.P, 3.0 * pair.cov)
    assert tr.global_fix({}, 0.0).method == "none"
    assert not tr.global_fix({"blue": (100.0, 100.0)}, 0.0).valid  # zero disparity: invalid
    assert np.isnan(tr.global_fix({}, 0.0).mean).all()


def test_best_fix_prefers_pairs_on_ties_and_skips_invalid_candidates():
    c = np.diag([0.01, 0.01, 0.001])
    single = Fix(np.zeros(3), c, "single", ("blue",))
    pair = Fix(np.ones(3), c, "two", ("blue", "magenta"))
    assert best_fix([single, pair]) is pair and best_fix([pair, single]) is pair
    tighter = Fix(np.zeros(3), c / 2, "single", ("red",))
    assert best_fix([pair, tighter, single]) is tighter
    broken = Fix(np.zeros(3), np.full((3, 3), np.nan), "single", ("red",))
    assert best_fix([broken]).method == "none" and best_fix([]).method == "none"
    assert best_fix([broken, Fix.none(), single]) is single
    with pytest.raises(ValueError, match="detections"):
        EKFTracker(RIG, LANDMARKS).global_fix({"green": (100.0, 90.0)}, 0.0)


def test_correlation_factor_is_the_variance_of_the_mean_of_an_ar1_sequence():
    # Monte Carlo truth: the mean of n AR(1) errors (lag-1 correlation rho, unit variance)
    # has variance factor / n for n >> 1 / (1 - rho).
    rng = np.random.default_rng(0)
    rho, n, m = 0.65, 400, 4000
    e = np.empty((m, n))
    e[:, 0] = rng.standard_normal(m)
    w = rng.standard_normal((m, n)) * math.sqrt(1 - rho ** 2)
    for k in range(1, n):
        e[:, k] = rho * e[:, k - 1] + w[:, k]
    ratio = e.mean(axis=1).var() * n
    # finite n lowers the exact value by ~2 rho / ((1 - rho)^2 n); 4000 draws: ~2.5 % s.e.
    assert ratio == pytest.approx(correlation_factor(rho), rel=0.1)
    assert correlation_factor(0.0) == 1.0
    for bad in (-0.1, 1.0, math.nan):
        with pytest.raises(ValueError, match="rho"):
            correlation_factor(bad)


def _ar1(rng, rho, m, n):
    """``m`` stationary AR(1) sequences of length ``n`` (unit variance, lag-1 corr ``rho``)."""
    e = np.empty((m, n))
    e[:, 0] = rng.standard_normal(m)
    w = rng.standard_normal((m, n)) * math.sqrt(1 - rho ** 2)
    for k in range(1, n):
        e[:, k] = rho * e[:, k - 1] + w[:, k]
    return e


@pytest.mark.parametrize("lam", [0.3, 0.7, 0.9])
def test_memory_factor_is_the_variance_of_an_exponentially_weighted_ar1_mean(lam):
    # Monte Carlo truth: weights (1 - lam) lam^k over AR(1) errors against the same weights
    # over white noise (variance (1 - lam) / (1 + lam)); lam^n negligible.
    rng = np.random.default_rng(1)
    rho, n, m = 0.65, 120, 20000
    w = (1 - lam) * lam ** np.arange(n)
    ratio = (_ar1(rng, rho, m, n) @ w).var() / np.sum(w ** 2)
    # 20000 draws: ~1 % s.e. of a variance
    assert ratio == pytest.approx(memory_correlation_factor(rho, lam), rel=0.04)
    assert memory_correlation_factor(rho, 1.0) == pytest.approx(correlation_factor(rho))
    assert memory_correlation_factor(rho, 0.0) == 1.0
    with pytest.raises(ValueError, match="lam"):
        memory_correlation_factor(rho, 1.5)


def _steady_state_ratio(z, x, q, r, inflate):
    """True over reported error variance of the scalar Kalman filter of the random walks
    ``x (m, n)`` (process variance ``q``) seen as ``z = x + e`` (noise variance ``r``) with
    the noise ``inflate(R, HPHt)`` assumes, after ``n`` steps."""
    m, n = z.shape
    xh, P = np.zeros(m), 1e3
    for k in range(n):
        Pm = P + q
        Rk = float(inflate(np.array([[r]]), np.array([[Pm]]))[0, 0])
        K = Pm / (Pm + Rk)
        xh = xh + K * (z[:, k] - xh)
        P = (1 - K) * Pm
    return np.mean((xh - x[:, -1]) ** 2) / P


def test_gain_aware_inflation_makes_a_steady_state_filter_consistent():
    # Scalar random-walk state (process variance q) seen through AR(1) noise (variance r):
    # the steady-state Kalman filter with R inflated by correlated_R reports its true error
    # variance; the white-noise R is overconfident, the infinite-memory factor too cautious.
    rng = np.random.default_rng(2)
    rho, q, r, m, n = 0.65, 0.5, 1.0, 4000, 300
    e = _ar1(rng, rho, m, n) * math.sqrt(r)
    x = np.cumsum(rng.standard_normal((m, n)) * math.sqrt(q), axis=1)
    z = x + e

    def run(inflate):
        return _steady_state_ratio(z, x, q, r, inflate)

    # 4000 draws: ~2.2 % s.e.
    assert run(lambda R, S: correlated_R(R, S, rho)) == pytest.approx(1.0, abs=0.08)
    assert run(lambda R, S: R) > 1.4
    assert run(lambda R, S: correlation_factor(rho) * R) < 0.85
    # the fixed point: lam = c / (s + c) with c the factor of lam itself
    s = np.array([0.0, 0.05, 1.0, 3.0, 50.0])
    lam = memory_lambda(rho, s)
    c = memory_correlation_factor(rho, lam)
    np.testing.assert_allclose(lam, c / (s + c), atol=1e-12)
    assert lam[0] == 1.0 and np.all(np.diff(lam) < 0)


def _white_plus_ar1(rng, rho, phi, m, n):
    """``m`` unit-variance sequences of length ``n`` whose correlation at lag ``k >= 1`` is
    ``rho phi^(k-1)``: white noise plus an AR(1) of coefficient ``phi`` holding the share
    ``rho / phi`` of the variance."""
    a = rho / phi
    return math.sqrt(1 - a) * rng.standard_normal((m, n)) + math.sqrt(a) * _ar1(rng, phi, m, n)


@pytest.mark.parametrize("lam", [0.5, 0.8, 0.95])
def test_memory_factor_with_a_decay_is_the_variance_of_a_weighted_mean_of_such_errors(lam):
    # Monte Carlo truth as for the AR(1), for errors correlated rho at lag 1 and decaying
    # by phi per step after it (a white part plus a slow one, as rendered pixel errors).
    rng = np.random.default_rng(3)
    rho, phi, n, m = 0.66, 0.93, 300, 20000
    w = (1 - lam) * lam ** np.arange(n)
    ratio = (_white_plus_ar1(rng, rho, phi, m, n) @ w).var() / np.sum(w ** 2)
    assert ratio == pytest.approx(memory_correlation_factor(rho, lam, phi), rel=0.04)
    # a slow decay is more correlation than the AR(1) of the same lag-1 correlation
    assert memory_correlation_factor(rho, lam, phi) > 1.1 * memory_correlation_factor(rho, lam)
    np.testing.assert_allclose(memory_correlation_factor(rho, lam, rho),
                               memory_correlation_factor(rho, lam), rtol=1e-12)
    assert correlation_factor(rho, phi) == pytest.approx(1 + 2 * rho / (1 - phi))
    for bad in (0.5, 1.0, math.nan):  # below rho, at 1, not a number
        with pytest.raises(ValueError, match="decay"):
            memory_correlation_factor(rho, lam, bad)


def test_gain_aware_inflation_with_a_decay_makes_a_steady_state_filter_consistent():
    # As the AR(1) test, with errors of slowly decaying correlation: the AR(1) inflation of
    # the same lag-1 correlation is overconfident, the one with the decay is right.
    rng = np.random.default_rng(4)
    rho, phi, q, r, m, n = 0.66, 0.93, 0.05, 1.0, 4000, 400
    e = _white_plus_ar1(rng, rho, phi, m, n) * math.sqrt(r)
    x = np.cumsum(rng.standard_normal((m, n)) * math.sqrt(q), axis=1)
    z = x + e

    def run(inflate):
        return _steady_state_ratio(z, x, q, r, inflate)

    assert run(lambda R, S: correlated_R(R, S, rho, phi)) == pytest.approx(1.0, abs=0.08)
    assert run(lambda R, S: correlated_R(R, S, rho)) > 1.2
    s = np.array([0.0, 0.05, 1.0, 3.0, 50.0])
    lam = memory_lambda(rho, s, phi)
    c = memory_correlation_factor(rho, lam, phi)
    np.testing.assert_allclose(lam, c / (s + c), atol=1e-12)
    assert lam[0] == 1.0 and np.all(np.diff(lam) < 0)
    np.testing.assert_allclose(memory_lambda(rho, s, rho), memory_lambda(rho, s), rtol=1e-12)


def test_correlated_R_inflates_each_whitened_direction_by_its_own_memory():
    rho = 0.6
    R = np.array([[0.5, 0.1], [0.1, 0.3]])
    C = np.linalg.cholesky(R)
    V = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    s = np.array([0.1, 8.0])                      # a tight and a loose prior direction
    HPHt = C @ V @ np.diag(s) @ V.T @ C.T
    c = memory_correlation_factor(rho, memory_lambda(rho, s))
    np.testing.assert_allclose(correlated_R(R, HPHt, rho), C @ V @ np.diag(c) @ V.T @ C.T,
                               atol=1e-12)
    assert 1 < c[1] < c[0] < correlation_factor(rho)
    np.testing.assert_array_equal(correlated_R(R, HPHt, 0.0), R)


class _Det:
    def __init__(self, ul, ur, cov=None):
        self.ul, self.ur, self.cov = ul, ur, cov


def test_tracker_uses_each_detections_covariance_when_told_to():
    truth = np.array([0.2, -0.1, 0.1])
    z = RIG.project_world(truth, LM[2], 0.0)[[0, 2]] + [0.3, -0.2]
    cov4 = np.diag([0.2, 9.0, 0.5, 9.0])
    cov4[0, 2] = cov4[2, 0] = 0.1
    block = np.array([[0.2, 0.1], [0.1, 0.5]])
    np.testing.assert_array_equal(detection_R(_Det(*z, cov4), 0.9), block)
    np.testing.assert_array_equal(detection_R(_Det(*z), 0.9), 0.9 * np.eye(2))
    with pytest.raises(ValueError, match="cov"):
        detection_R(_Det(*z, np.eye(3)), 0.9)
    P0 = np.diag([0.03, 0.03, 0.05]) ** 2
    x0 = truth + [0.01, -0.02, 0.02]

    def posterior(R):
        return gauss_hermite_stereo_update(x0, P0, z, RIG, LM[2], 0.0, R,
                                           gate=chi2_gate(2, 0.999))[:2]

    rho = 0.5
    _, H = stereo_h(x0, RIG, LM[2], 0.0)
    for noise, det, R, memory in (
            ("detection", _Det(*z, cov4), block, "gain"),
            ("detection", _Det(*z), SIGMA_U2 * np.eye(2), "gain"),  # no cov: sigma_u2
            ("constant", _Det(*z, cov4), SIGMA_U2 * np.eye(2), "gain"),
            ("detection", _Det(*z, cov4), block, "infinite")):
        tr = EKFTracker(RIG, LANDMARKS, sigma_u2=SIGMA_U2, pixel_noise=noise, pixel_corr=rho,
                        pixel_memory=memory)
        tr.initialize(mean=x0, cov=P0)
        tr.step((0.0, 0.0), 0.0, {"blue": det})
        x_ref, P_ref = posterior(correlated_R(R, H @ P0 @ H.T, rho) if memory == "gain"
                                 else correlation_factor(rho) * R)
        # the zero-length predict adds floor * 0 = nothing; the heading is not given
        np.testing.assert_allclose(tr.x, x_ref, atol=1e-12)
        np.testing.assert_allclose(tr.P, P_ref, atol=1e-15)
    with pytest.raises(ValueError, match="pixel_noise"):
        EKFTracker(RIG, LANDMARKS, pixel_noise="vision")
    with pytest.raises(ValueError, match="pixel_memory"):
        EKFTracker(RIG, LANDMARKS, pixel_memory="none")
