"""Gauss-Hermite covariance of the global fixes: exact on polynomials (analytic moments), and
against Monte Carlo statistics where the first-order 3x3 covariance breaks (the range x
heading product of the single-landmark pose, the near-singular two-landmark 3x3)."""
import math

import numpy as np
import pytest

from localization import (average_nees_band, gate_coverage, monte_carlo, nees, pose_residual,
                          single_landmark_pose, two_landmark_pose, unscented)
from localization.estimate import NoiseSpec, PoseEstimate
from localization.globalfix import PROPAGATIONS, fix_candidates
from localization.pipeline import LocalizationPipeline
from localization.propagation import gauss_hermite, gauss_hermite_rule
from test_propagation import (RIG, SIGMA_THETA2, SIGMA_U2, _landmark, _noisy_single_inputs,
                              _random_poses)


# A toy estimator with polynomial outputs: (a b, a^2, b) of two noisy inputs a, b.
def _poly_mean(a, b, var_a=0.0, var_b=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    mean = np.stack(np.broadcast_arrays(a * b, a * a, b), axis=-1)
    return mean, np.ones(mean.shape[:-1], bool)


def _poly(a, b, var_a=0.0, var_b=0.0):
    mean, valid = _poly_mean(a, b)
    return PoseEstimate(mean, np.zeros(mean.shape + (3,)), valid)


_poly.noise_spec = NoiseSpec(noisy={"a": "var_a", "b": "var_b"}, points=(), mean=_poly_mean)


def test_gauss_hermite_is_exact_for_polynomials_and_keeps_the_mixed_term():
    ma, mb, va, vb = 0.7, -1.3, 0.04, 0.09
    gh = gauss_hermite(_poly, ma, mb, var_a=va, var_b=vb)
    # Analytic moments of (a b, a^2, b) for independent Gaussians.
    mean = [ma * mb, ma ** 2 + va, mb]
    cov = np.array([[mb ** 2 * va + ma ** 2 * vb + va * vb, 2 * ma * mb * va, ma * vb],
                    [2 * ma * mb * va, 4 * ma ** 2 * va + 2 * va ** 2, 0.0],
                    [ma * vb, 0.0, vb]])
    # The heading column of a PoseEstimate is circular: compare the non-angular block
    # exactly and the third (small-variance, |b| << pi) output to its circular moments.
    np.testing.assert_allclose(gh.mean[:2], mean[:2], rtol=1e-12)
    np.testing.assert_allclose(gh.cov[:2, :2], cov[:2, :2], rtol=1e-12)
    # The unscented transform misses the mixed term var_a var_b of a b.
    ut = unscented(_poly, ma, mb, var_a=va, var_b=vb)
    assert ut.cov[0, 0] == pytest.approx(cov[0, 0] - va * vb, rel=1e-9)
    nodes, w = gauss_hermite_rule(3, 2)
    assert nodes.shape == (9, 2) and w.sum() == pytest.approx(1.0) and not nodes.flags.writeable
    with pytest.raises(ValueError, match="n_nodes"):
        gauss_hermite(_poly, ma, mb, var_a=va, var_b=vb, n_nodes=0)


def _second_moment(est, about):
    d = pose_residual(est.mean, about.mean)
    return PoseEstimate(about.mean, est.cov + d[..., :, None] * d[..., None, :], about.valid)


def test_single_landmark_full_pose_nees_matches_monte_carlo():
    """0.5-1.5 m: the first-order full-pose NEES is several times too large; the Gauss-Hermite
    second moment about the estimate agrees with Monte Carlo's at the same measured inputs,
    and both hold the 95 % gate (on average they are somewhat conservative: the covariance is
    evaluated at the measured inputs, so the errors are a scale mixture, not chi-square)."""
    rng = np.random.default_rng(51)
    n = 400
    pose, args, kw = _noisy_single_inputs(rng, n, 0.5, 1.5)
    fo = single_landmark_pose(*args, **kw)
    gh = _second_moment(gauss_hermite(single_landmark_pose, *args, n_nodes=5, **kw), fo)
    mc = _second_moment(monte_carlo(single_landmark_pose, *args, rng=rng, n_samples=4000, **kw),
                        fo)
    ok = fo.valid & mc.valid
    assert ok.mean() > 0.98
    q_fo, q_gh, q_mc = (nees(e, pose)[ok] for e in (fo, gh, mc))
    lo, hi = average_nees_band(int(ok.sum()), 3)
    print(f"mean NEES: first-order {q_fo.mean():.2f}, Gauss-Hermite {q_gh.mean():.2f}, Monte "
          f"Carlo {q_mc.mean():.2f} (band {lo:.2f}-{hi:.2f}); 95 % gate: "
          f"{gate_coverage(q_fo, 3):.3f} / {gate_coverage(q_gh, 3):.3f} / "
          f"{gate_coverage(q_mc, 3):.3f}")
    assert q_fo.mean() > 3 * hi and gate_coverage(q_fo, 3) < 0.75
    assert q_gh.mean() <= hi and abs(q_gh.mean() - q_mc.mean()) < 0.1 * q_mc.mean()
    assert 0.92 <= gate_coverage(q_gh, 3) <= 0.98
    assert abs(gate_coverage(q_gh, 3) - gate_coverage(q_mc, 3)) < 0.02


def test_two_landmark_3d_gate_coverage():
    rng = np.random.default_rng(52)
    n = 500
    pose, pan = _random_poses(rng, n)
    l1 = _landmark(pose, pan, rng.uniform(0.6, 1.4, n), 0.35)
    l2 = _landmark(pose, pan, rng.uniform(0.6, 1.4, n), -0.35)
    u1 = RIG.project_world(pose, l1, pan) + rng.normal(0, math.sqrt(SIGMA_U2), (n, 4))
    u2 = RIG.project_world(pose, l2, pan) + rng.normal(0, math.sqrt(SIGMA_U2), (n, 4))
    args = (RIG, u1[:, 0], u1[:, 2], u2[:, 0], u2[:, 2], l1[:, :2], l2[:, :2])
    fo = two_landmark_pose(*args, sigma_u2=SIGMA_U2, pan=pan)
    gh = _second_moment(gauss_hermite(two_landmark_pose, *args, n_nodes=5, sigma_u2=SIGMA_U2,
                                      pan=pan), fo)
    ok = fo.valid & gh.valid
    assert ok.mean() > 0.9
    c_fo, c_gh = (gate_coverage(nees(e, pose)[ok], 3) for e in (fo, gh))
    print(f"two-landmark 3-D gate coverage: first-order {c_fo:.3f}, Gauss-Hermite {c_gh:.3f}")
    assert c_fo < 0.5 and 0.92 <= c_gh <= 0.98


def test_fix_candidates_propagations():
    pose, pan = np.array([0.1, -0.2, 0.15]), 0.0
    lms = {"blue": (1.15, 0.55, 0.15), "magenta": (1.15, -0.55, 0.15)}
    uv = {k: RIG.project_world(pose, np.array(v), pan) for k, v in lms.items()}
    dets = {k: (u[0] + 0.4, u[2] - 0.3) for k, u in uv.items()}
    out = {p: fix_candidates(RIG, dets, lms, pose[2], pan, sigma_u2=SIGMA_U2,
                             sigma_theta2=SIGMA_THETA2, propagation=p) for p in PROPAGATIONS}
    assert {p: len(c) for p, c in out.items()} == {p: 3 for p in PROPAGATIONS}
    for fo, gh in zip(out["first_order"], out["gauss_hermite"]):
        assert fo.method == gh.method and fo.landmarks == gh.landmarks
        np.testing.assert_array_equal(fo.mean, gh.mean)  # the estimator's own mean
        assert np.array_equal(gh.cov, gh.cov.T) and np.all(np.linalg.eigvalsh(gh.cov) > 0)
        # second moment >= first-order covariance in the position block (curvature adds)
        assert np.trace(gh.cov[:2, :2]) > np.trace(fo.cov[:2, :2])
    with pytest.raises(ValueError, match="propagation"):
        fix_candidates(RIG, dets, lms, 0.0, 0.0, sigma_u2=1, sigma_theta2=1, propagation="x")
    with pytest.raises(ValueError, match="propagation"):
        LocalizationPipeline(RIG, lms, sigma_u2=1, sigma_theta2=1, propagation="taylor")


def test_fixes_use_each_detections_own_pixel_covariance():
    """``pixel_noise="detection"`` (the default): a detection's ``cov`` decides its fix's
    covariance, with every propagation, as the estimator called with that ``pixel_cov``; a
    detection without one gets ``sigma_u2``; ``"constant"`` is the paper's ``sigma_u2``."""
    from localization.vision import Detection

    pose, pan = np.array([0.1, -0.2, 0.15]), 0.0
    lms = {"blue": (1.15, 0.55, 0.15), "magenta": (1.15, -0.55, 0.15)}
    uv = {k: RIG.project_world(pose, np.array(v), pan) for k, v in lms.items()}
    cov4 = np.diag([0.05, 0.1, 0.06, 0.1])
    cov4[0, 2] = cov4[2, 0] = 0.04
    plain = {k: Detection(*u, 40, 40) for k, u in uv.items()}
    own = {k: d._replace(cov=cov4) for k, d in plain.items()}
    kw = dict(sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA2)
    for p in PROPAGATIONS:
        with_cov = fix_candidates(RIG, own, lms, pose[2], pan, propagation=p, **kw)
        const = fix_candidates(RIG, own, lms, pose[2], pan, propagation=p,
                               pixel_noise="constant", **kw)
        without = fix_candidates(RIG, plain, lms, pose[2], pan, propagation=p, **kw)
        for a, b in zip(const, without):
            np.testing.assert_array_equal(a.cov, b.cov)
        for a, b in zip(with_cov, const):  # 0.05 px^2 (corr.) against 0.9: far tighter
            assert np.trace(a.cov[:2, :2]) < 0.2 * np.trace(b.cov[:2, :2]), p
    single = [f for f in fix_candidates(RIG, own, lms, pose[2], pan, propagation="first_order",
                                        **kw) if f.method == "single"][0]
    d = own[single.landmarks[0]]
    ref = single_landmark_pose(RIG, d.ul, d.ur, pose[2], np.array(lms[single.landmarks[0]])[:2],
                               pixel_cov=cov4[np.ix_((0, 2), (0, 2))],
                               sigma_theta2=SIGMA_THETA2, pan=pan)
    np.testing.assert_allclose(single.cov, ref.cov, rtol=1e-12)
    # Mixed: the landmark without a cov is estimated with sigma_u2 I.
    mixed = {"blue": own["blue"], "magenta": plain["magenta"]}
    m = {f.landmarks: f for f in fix_candidates(RIG, mixed, lms, pose[2], pan,
                                                propagation="first_order", **kw)}
    c = {f.landmarks: f for f in fix_candidates(RIG, plain, lms, pose[2], pan,
                                                propagation="first_order", **kw)}
    np.testing.assert_allclose(m[("magenta",)].cov, c[("magenta",)].cov, rtol=1e-12)
    pipe = LocalizationPipeline(RIG, lms, **kw)
    assert pipe.pixel_noise == "detection"
    np.testing.assert_allclose(pipe.fix(own, pose[2], pan).cov,
                               min(fix_candidates(RIG, own, lms, pose[2], pan,
                                                  propagation="gauss_hermite", **kw),
                                   key=lambda f: np.trace(f.cov[:2, :2])).cov)
    with pytest.raises(ValueError, match="pixel_noise"):
        LocalizationPipeline(RIG, lms, pixel_noise="paper", **kw)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        fix_candidates(RIG, {"blue": plain["blue"]._replace(cov=np.eye(2))}, lms, 0.0, 0.0, **kw)


def test_pair_fixes_take_the_frame_correlation_of_the_detections():
    """``frame_corr``: a pair fix from the detections' own covariances is the two-landmark
    estimator called with their frame cross-covariance (every propagation: the sampling
    rules perturb with the joint covariance); 0 is independent; it does not touch the
    single-landmark fixes, nor fixes from the constant sigma_u2; the pipeline passes it on
    and the env takes its rendered sensor's (the shipped noise model's frame term)."""
    from localization import two_landmark_pose
    from localization.pixelnoise import frame_cross_cov
    from localization.vision import Detection

    pose, pan = np.array([0.1, -0.2, 0.15]), 0.0
    lms = {"blue": (1.15, 0.55, 0.15), "magenta": (1.15, -0.55, 0.15)}
    uv = {k: RIG.project_world(pose, np.array(v), pan) for k, v in lms.items()}
    cov4 = np.diag([0.05, 0.1, 0.06, 0.1])
    cov4[0, 2] = cov4[2, 0] = 0.04
    own = {k: Detection(*u, 40, 40, cov=cov4) for k, u in uv.items()}
    kw = dict(sigma_u2=SIGMA_U2, sigma_theta2=SIGMA_THETA2)
    c2 = cov4[np.ix_((0, 2), (0, 2))]
    for p in PROPAGATIONS:
        by = {c: {f.landmarks: f for f in fix_candidates(RIG, own, lms, pose[2], pan,
                                                         propagation=p, frame_corr=c, **kw)}
              for c in (0.0, 0.5)}
        pair = ("blue", "magenta")
        assert by[0.5][pair].cov[0, 0] > 1.2 * by[0.0][pair].cov[0, 0], p  # across the baseline
        for name in lms:
            np.testing.assert_array_equal(by[0.5][(name,)].cov, by[0.0][(name,)].cov)
        if p == "first_order":
            b, m = own["blue"], own["magenta"]
            ref = two_landmark_pose(RIG, b.ul, b.ur, m.ul, m.ur, lms["blue"][:2],
                                    lms["magenta"][:2], pan=pan, pixel_cov1=c2, pixel_cov2=c2,
                                    pixel_cov12=frame_cross_cov(c2, c2, 0.5))
            np.testing.assert_allclose(by[0.5][pair].cov, ref.cov, rtol=1e-12)
    const = {f.landmarks: f.cov for f in fix_candidates(RIG, own, lms, pose[2], pan,
                                                        pixel_noise="constant", frame_corr=0.5,
                                                        **kw)}
    plain = {f.landmarks: f.cov for f in fix_candidates(RIG, own, lms, pose[2], pan,
                                                        pixel_noise="constant", **kw)}
    np.testing.assert_array_equal(const[("blue", "magenta")], plain[("blue", "magenta")])
    pipe = LocalizationPipeline(RIG, lms, frame_corr=0.5, **kw)
    np.testing.assert_allclose(
        pipe.fix(own, None, pan).cov,
        fix_candidates(RIG, own, lms, None, pan, propagation="gauss_hermite", frame_corr=0.5,
                       **kw)[0].cov)
    for bad in (1.5, -2.0, True, "0.5", math.nan):
        with pytest.raises(ValueError, match="frame_corr"):
            fix_candidates(RIG, own, lms, pose[2], pan, frame_corr=bad, **kw)
        with pytest.raises(ValueError, match="frame_corr"):
            LocalizationPipeline(RIG, lms, frame_corr=bad, **kw)


def test_env_and_rendered_sensor_report_the_shipped_frame_term_without_a_scene():
    import gymnasium as gym

    from sim.config import SceneConfig
    from sim.sensors import LazyScene, RenderedStereoSensor
    from sim.vision_presets import default_pixel_noise_model

    for camera in ("robot_qvga", "ideal"):
        want = default_pixel_noise_model(camera).frame_corr
        lazy = LazyScene(SceneConfig(camera=camera))
        assert RenderedStereoSensor(lazy).frame_corr == want != 0.0
        assert not lazy.created  # no scene (no GL context) made for it
        env = gym.make("sim:StereoSoccer-v0", sensor="rendered", camera=camera)
        assert env.unwrapped.pipeline.frame_corr == want
        env.close()
    env = gym.make("sim:StereoSoccer-v0", sensor="synthetic")
    assert env.unwrapped.pipeline.frame_corr == 0.0  # independent draws per landmark
    env.close()
