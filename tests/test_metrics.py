"""Consistency metrics against seeded Gaussian samples of known covariance, and chi-square."""
import numpy as np
import pytest
from scipy.stats import chi2

from localization import (PoseEstimate, average_nees_band, chi2_gate, gate_coverage,
                          mahalanobis2, nees, nis, sigma_coverage)


def _random_cov(rng, n, dim=3):
    A = rng.normal(size=(n, dim, dim))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(dim)


def _consistent_batch(rng, n):
    """True poses, and estimates whose errors are drawn from their own covariance."""
    scale = np.sqrt([0.01, 0.01, 0.001])                  # D C D stays positive definite
    cov = _random_cov(rng, n) * scale[:, None] * scale[None, :]
    truth = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    mean = truth + err
    mean[:, 2] = (mean[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return PoseEstimate(mean, cov, np.ones(n, bool)), truth


def test_gates_and_band_are_the_chi_square_quantiles():
    assert chi2_gate(2) == pytest.approx(5.991, abs=1e-3)
    assert chi2_gate(3) == pytest.approx(7.815, abs=1e-3)
    lo, hi = average_nees_band(50, 3)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 150) / 50))


def test_nees_of_a_consistent_estimator_is_chi_square():
    rng = np.random.default_rng(50)
    est, truth = _consistent_batch(rng, 20000)
    e = nees(est, truth)
    assert e.shape == (20000,)
    # Distribution check: Kolmogorov-Smirnov distance to chi2(3) is small.
    grid = np.sort(e)
    ks = np.max(np.abs(chi2.cdf(grid, 3) - np.arange(1, grid.size + 1) / grid.size))
    assert ks < 0.015
    assert abs(gate_coverage(e, 3) - 0.95) < 0.006
    e2 = nees(est, truth, dims=(0, 1))
    assert abs(gate_coverage(e2, 2, prob=0.9) - 0.9) < 0.008
    cov1 = sigma_coverage(est, truth, k=1.0)
    cov2 = sigma_coverage(est, truth, k=2.0)
    np.testing.assert_allclose(cov1, 0.6827, atol=0.01)
    np.testing.assert_allclose(cov2, 0.9545, atol=0.006)


def test_the_average_nees_band_holds_95_percent_of_consistent_runs():
    rng = np.random.default_rng(51)
    inside = 0
    for _ in range(400):
        est, truth = _consistent_batch(rng, 25)
        lo, hi = average_nees_band(25, 3)
        inside += lo < nees(est, truth).mean() < hi
    assert abs(inside / 400 - 0.95) < 0.035


def test_an_overconfident_estimator_fails_the_gate():
    rng = np.random.default_rng(52)
    est, truth = _consistent_batch(rng, 5000)
    shrunk = PoseEstimate(est.mean, est.cov / 4, est.valid)
    assert nees(shrunk, truth).mean() > average_nees_band(5000, 3)[1]
    assert gate_coverage(nees(shrunk, truth), 3) < 0.8


def test_heading_residual_is_wrapped_and_matches_the_formula():
    cov = np.diag([0.01, 0.02, 0.03])
    est = PoseEstimate(np.array([1.0, 2.0, np.pi - 0.05]), cov, np.array(True))
    truth = np.array([1.1, 1.9, -np.pi + 0.05])             # heading error 0.1 rad, not ~2 pi
    r = np.array([-0.1, 0.1, -0.1])
    assert nees(est, truth) == pytest.approx(r @ np.linalg.solve(cov, r))
    innov = nis([0.2, np.pi - 0.01], [0.1, -np.pi + 0.01], np.diag([0.04, 0.01]), angle_dims=[1])
    assert innov == pytest.approx(0.1 ** 2 / 0.04 + 0.02 ** 2 / 0.01)


def test_invalid_or_singular_entries_give_nan_and_are_skipped():
    cov = np.stack([np.eye(3), np.zeros((3, 3)), np.full((3, 3), np.nan), np.eye(3)])
    mean = np.zeros((4, 3))
    est = PoseEstimate(mean, cov, np.array([True, True, False, True]))
    e = nees(est, np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0], [3, 0, 0]]))
    assert e[0] == pytest.approx(1.0) and np.isnan(e[1]) and np.isnan(e[2]) and e[3] == 9.0
    assert gate_coverage(e, 3) == 0.5                         # the two finite ones
    assert np.isnan(gate_coverage([np.nan], 3))
    assert mahalanobis2([1.0, 2.0], 2 * np.eye(2)) == pytest.approx(2.5)


@pytest.mark.parametrize("call, name", [
    (lambda: chi2_gate(3, prob=1.5), "prob"),
    (lambda: average_nees_band(0, 3), "n_runs"),
    (lambda: mahalanobis2(np.zeros(3), np.eye(2)), "cov"),
    (lambda: sigma_coverage(PoseEstimate(np.zeros(3), np.eye(3), np.array(True)), np.zeros(3), k=0),
     "k"),
    # chi2.ppf gives NaN for dof <= 0: a NaN gate would reject everything without a word.
    (lambda: chi2_gate(0), "dof"), (lambda: chi2_gate(-1, 0.9), "dof"),
    (lambda: average_nees_band(10, 0), "dof"), (lambda: gate_coverage([1.0, 2.0], 0), "dof"),
])
def test_bad_arguments_raise(call, name):
    with pytest.raises(ValueError, match=name):
        call()


def test_sigma_coverage_broadcasts_one_estimate_against_many_truths():
    est = PoseEstimate(np.zeros(3), np.diag([1.0, 4.0, 0.01]), np.array(True))
    truth = np.array([[0.5, 1.0, 0.05], [1.5, 1.0, 0.05], [0.5, 3.0, 0.2], [0.0, 0.0, np.pi]])
    # |error| <= 1 sigma per axis (sigma 1, 2, 0.1): x 3 of 4, y 3 of 4, theta 2 of 4.
    np.testing.assert_allclose(sigma_coverage(est, truth), [0.75, 0.75, 0.5])
    many = PoseEstimate(np.zeros((4, 3)), np.broadcast_to(est.cov, (4, 3, 3)), np.ones(4, bool))
    np.testing.assert_allclose(sigma_coverage(est, truth), sigma_coverage(many, truth))
