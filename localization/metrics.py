"""Consistency of estimates with their covariances: NEES, NIS, chi-square gates and coverage.

A consistent Gaussian estimate of dimension n has NEES ~ chi2(n): its 95 % gate is
``chi2.ppf(0.95, n)`` (5.99 for n = 2, 7.81 for n = 3), and the average NEES of N independent
runs lies in ``chi2.ppf([0.025, 0.975], N n) / N`` with probability 0.95. Heading residuals are
wrapped by :func:`localization.geometry.angle_residual`. All functions are batched; entries
with a NaN (invalid) estimate or a singular covariance give NaN and are left out of fractions.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaincinv

from .geometry import angle_residual


def _residual(value, reference, angle_dims):
    r = np.asarray(value, float) - np.asarray(reference, float)
    for j in angle_dims:
        r[..., j] = angle_residual(np.asarray(value, float)[..., j],
                                   np.asarray(reference, float)[..., j])
    return r


def mahalanobis2(residual, cov):
    """``r^T C^-1 r`` for ``residual (..., n)`` and ``cov (..., n, n)``: ``(...)``.

    NaN where the residual or covariance is not finite or the covariance is singular (not
    positive definite), so a batch never raises for one bad entry.
    """
    r = np.asarray(residual, float)
    c = np.asarray(cov, float)
    if c.shape[-2:] != (r.shape[-1], r.shape[-1]):
        raise ValueError(f"cov must be (..., {r.shape[-1]}, {r.shape[-1]}) for residual "
                         f"{r.shape}, got {c.shape}")
    shape = np.broadcast_shapes(r.shape[:-1], c.shape[:-2])
    r = np.broadcast_to(r, shape + r.shape[-1:])
    c = np.broadcast_to(c, shape + c.shape[-2:])
    out = np.full(shape, np.nan)
    ok = np.isfinite(r).all(axis=-1) & np.isfinite(c).all(axis=(-2, -1))
    if ok.any():
        eig_min = np.full(shape, -np.inf)
        eig_min[ok] = np.linalg.eigvalsh(c[ok])[..., 0]
        scale = np.abs(np.diagonal(c, axis1=-2, axis2=-1)).max(axis=-1)
        ok &= eig_min > 1e-12 * scale
    if ok.any():
        out[ok] = np.einsum("...i,...i->...", r[ok],
                            np.linalg.solve(c[ok], r[ok][..., None])[..., 0])
    return out


def nees(estimate, truth, dims=(0, 1, 2)):
    """Normalised estimation error squared ``(...)`` of a PoseEstimate against true poses.

    Args:
        estimate: PoseEstimate (``mean (..., 3)``, ``cov (..., 3, 3)``).
        truth: true poses ``(..., 3)``.
        dims: the pose components to score, e.g. ``(0, 1)`` for position only (the paper's
            Sigma_p); NEES then ~ chi2(len(dims)).
    """
    dims = list(dims)
    r = _residual(estimate.mean, truth, angle_dims=(2,))[..., dims]
    c = np.asarray(estimate.cov)[..., dims, :][..., :, dims]
    return mahalanobis2(r, c)


def nis(measured, predicted, S, angle_dims=()):
    """Normalised innovation squared ``(...)``: ``nu^T S^-1 nu`` with ``nu = measured - predicted``
    (``(..., m)``; components in ``angle_dims`` wrapped), ``S (..., m, m)``."""
    return mahalanobis2(_residual(measured, predicted, tuple(angle_dims)), S)


def _chi2_ppf(prob, dof):
    """``scipy.stats.chi2.ppf(prob, dof)`` by the formula it evaluates, ``2 gammaincinv(dof / 2,
    prob)`` (the same numbers): importing scipy.stats costs 1-2 s in every process."""
    return 2 * gammaincinv(np.asarray(dof, dtype=float) / 2, prob)


def chi2_gate(dof, prob=0.95):
    """The chi-square gate: ``chi2.ppf(prob, dof)`` (7.81 for dof 3, prob 0.95)."""
    _check_prob(prob)
    _check_dof(dof)
    return float(_chi2_ppf(prob, dof))


def chi2_median(dof):
    """The median of ``chi2(dof)`` (0.455, 1.386, 2.366 for dof 1, 2, 3): the median NEES of
    a consistent ``dof``-dimensional estimate."""
    return chi2_gate(dof, 0.5)


def average_nees_band(n_runs, dof, prob=0.95):
    """Two-sided ``prob`` band ``(lo, hi)`` of the average NEES over ``n_runs`` independent runs
    of a consistent ``dof``-dimensional estimator: ``chi2.ppf([(1-p)/2, (1+p)/2], N dof) / N``."""
    _check_prob(prob)
    _check_dof(dof)
    if not (isinstance(n_runs, (int, np.integer)) and n_runs >= 1):
        raise ValueError(f"n_runs must be a positive integer, got {n_runs!r}")
    q = _chi2_ppf(np.array([(1 - prob) / 2, (1 + prob) / 2]), n_runs * dof) / n_runs
    return float(q[0]), float(q[1])


def gate_coverage(nees_values, dof, prob=0.95):
    """Fraction of the finite ``nees_values`` inside the ``prob`` chi-square gate (ideally prob)."""
    v = np.asarray(nees_values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    return float(np.mean(v <= chi2_gate(dof, prob)))


def sigma_coverage(estimate, truth, k=1.0):
    """Per-axis fraction ``(3,)`` of valid estimates whose error is within ``k`` standard
    deviations (68.3 % for k = 1 and 95.4 % for k = 2 if consistent and Gaussian)."""
    if not k > 0:
        raise ValueError(f"k must be > 0, got {k}")
    r = _residual(estimate.mean, truth, angle_dims=(2,))
    sd = np.sqrt(np.diagonal(estimate.cov, axis1=-2, axis2=-1))
    r, sd = (a.reshape(-1, 3) for a in np.broadcast_arrays(r, sd))  # truth may add batch axes
    ok = np.isfinite(r).all(axis=1) & np.isfinite(sd).all(axis=1)
    if not ok.any():
        return np.full(3, np.nan)
    return np.mean(np.abs(r[ok]) <= k * sd[ok], axis=0)


def _check_prob(prob):
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob must be in (0, 1), got {prob}")


def _check_dof(dof):
    # The quantile is NaN (no error) for dof <= 0: a gate of NaN rejects everything silently.
    if not (isinstance(dof, (int, float, np.integer, np.floating)) and math.isfinite(dof)
            and dof > 0):
        raise ValueError(f"dof must be a finite number > 0, got {dof!r}")
