"""Propagation of input noise beside the first-order (Jacobian) method: unscented, Gauss-Hermite
and Monte Carlo.

Both take an estimator (``single_landmark_pose``, ``two_landmark_pose``, or any function with a
``noise_spec`` attribute, see :class:`localization.estimate.NoiseSpec`) and the very arguments
one would pass to it. They perturb the noisy inputs (the u's, theta, phi) with the same
``Sigma_i`` that the first-order method uses (diagonal, or with a detection's correlated
``(u_l, u_r)`` block, ``pixel_cov``), evaluate the estimator's mean function vectorised
over the perturbed inputs, and summarise the poses with the heading handled by
:func:`localization.geometry.pose_residual` (circular mean for theta). Comparing the three shows
where the linearisation breaks: at small disparity, range ``f b / d`` is heavy-tailed, so Monte
Carlo means and covariances stop converging while medians stay put.

The unscented transform perturbs one input at a time, so it misses every mixed second-order
term, e.g. the range x heading product of the single-landmark pose (cross-range error
``r dtheta + dr dtheta``), which lies along the direction in which the first-order 3x3
covariance is nearly singular. :func:`gauss_hermite` (the tensor-product rule, 3 nodes per
noisy input: 27 points for one landmark and heading, 81 for a pair) integrates every
polynomial of degree <= 5 in each input exactly, mixed terms included, so it gets that
product right, deterministically and with far fewer points than Monte Carlo.
"""
from __future__ import annotations

import functools
import functools
import inspect
import itertools
import warnings
from dataclasses import dataclass

import numpy as np

from .estimate import PoseEstimate, invalid_to_nan
from .geometry import pose_residual, wrap_angle


@dataclass(frozen=True)
class MonteCarloEstimate(PoseEstimate):
    """A Monte Carlo PoseEstimate with robust summaries.

    Attributes (beside mean, cov, valid; statistics over the valid samples only):
        median: ``(..., 3)`` per-axis median (heading: median residual about the circular mean).
        valid_fraction: ``(...)`` fraction of samples that gave a valid estimate.
        samples: ``(..., n_samples, 3)`` the sampled poses (NaN where invalid) if requested,
            else None.
    """

    median: np.ndarray = None
    valid_fraction: np.ndarray = None
    samples: np.ndarray | None = None


def _noise_spec(estimator):
    spec = getattr(estimator, "noise_spec", None)
    if spec is None:
        raise ValueError(f"estimator {getattr(estimator, '__name__', estimator)!r} has no "
                         "noise_spec: pass single_landmark_pose, two_landmark_pose or a function "
                         "that declares its noisy inputs")
    return spec


_cached_signature = functools.lru_cache(maxsize=64)(inspect.signature)


def _signature(estimator) -> inspect.Signature:
    """``inspect.signature`` of an estimator, once per function (it costs ~0.1 ms a call;
    an unhashable callable is inspected each time)."""
    try:
        return _cached_signature(estimator)
    except TypeError:  # unhashable
        return inspect.signature(estimator)


def _bind(estimator, args, kwargs):
    """First-order estimate (validates the call), the noisy input means ``(..., k)`` and their
    covariance ``(..., k, k)``, and a function that evaluates the mean at perturbed inputs.

    The covariance is diagonal (the variances the estimator's ``noise_spec`` names) except
    where a correlated block is given (``noise_spec.blocks``, e.g. a detection's
    ``pixel_cov`` over ``(u_l, u_r)``): that block replaces those inputs' variances; a cross
    block (``noise_spec.cross``, e.g. ``pixel_cov12``) fills the entries between two blocks."""
    spec = _noise_spec(estimator)
    try:
        bound = _signature(estimator).bind(*args, **kwargs)
    except TypeError as exc:
        raise ValueError(f"bad arguments for {estimator.__name__}: {exc}") from None
    bound.apply_defaults()
    values = dict(bound.arguments)
    nominal = estimator(**values)           # validates every argument once
    shape = nominal.shape
    names = list(spec.noisy)
    k = len(names)
    x = np.stack([np.broadcast_to(np.asarray(values[n], float), shape) for n in names], axis=-1)
    cov = np.zeros(shape + (k, k))
    blocks = {kw: cols for kw, cols in spec.blocks.items() if values.get(kw) is not None}
    in_block = {n for cols in blocks.values() for n in cols}
    for i, (n, v) in enumerate(spec.noisy.items()):
        if n not in in_block:
            cov[..., i, i] = np.broadcast_to(np.asarray(values[v], float), shape)
    for kw, cols in blocks.items():
        idx = [names.index(c) for c in cols]
        block = np.broadcast_to(np.asarray(values[kw], float), shape + (len(idx), len(idx)))
        cov[..., np.array(idx)[:, None], np.array(idx)[None, :]] = block
    for kw, (ka, kb) in spec.cross.items():
        if values.get(kw) is None:
            continue
        ia = np.array([names.index(c) for c in spec.blocks[ka]])
        ib = np.array([names.index(c) for c in spec.blocks[kb]])
        block = np.broadcast_to(np.asarray(values[kw], float), shape + (len(ia), len(ib)))
        cov[..., ia[:, None], ib[None, :]] = block
        cov[..., ib[:, None], ia[None, :]] = np.swapaxes(block, -1, -2)
    variance_names = set(spec.noisy.values()) | set(spec.blocks) | set(spec.cross)

    def evaluate(points):
        """Poses ``(..., m, 3)`` and validity ``(..., m)`` at inputs ``points (..., m, k)``."""
        call = {}
        for name, v in values.items():
            if name in spec.noisy:
                call[name] = points[..., names.index(name)]
            elif name in variance_names:    # the mean function ignores them
                call[name] = (None if name in spec.blocks or name in spec.cross or v is None
                              else 0.0)
            elif name in spec.points:
                call[name] = np.asarray(v, float)[..., None, :]
            elif name != "rig" and np.ndim(v) > 0:
                call[name] = np.asarray(v)[..., None]
            else:
                call[name] = v
        return spec.mean(**call)

    return nominal, x, cov, evaluate


def sqrt_cov(cov: np.ndarray) -> np.ndarray:
    """A square root ``S (..., k, k)`` with ``S S^T = cov`` of positive semi-definite ``cov
    (..., k, k)``: ``sqrt`` of the diagonal where ``cov`` is diagonal (exactly the per-input
    sigmas), else the symmetric root ``V sqrt(L) V^T`` (no Cholesky: a zero variance, e.g. a
    pan without noise, is fine). Perturbing ``x + S t`` with ``t ~ N(0, I)`` gives inputs of
    covariance ``cov``; for a quadrature rule the nodes ``t`` are moved the same way."""
    cov = np.asarray(cov, dtype=float)
    k = cov.shape[-1]
    off = cov - np.eye(k) * cov
    if not off.any():
        return np.sqrt(np.maximum(cov, 0.0))
    lam, vec = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
    return np.einsum("...ij,...j,...kj->...ik", vec, np.sqrt(np.maximum(lam, 0.0)), vec)


def weighted_pose_mean(poses, weights):
    """Weighted mean ``(..., 3)`` of poses ``(..., m, 3)`` over axis -2, weights ``(..., m)``
    summing to one; the heading is the circular mean ``atan2(sum w sin, sum w cos)``."""
    xy = np.einsum("...m,...mj->...j", weights, poses[..., :2])
    th = np.arctan2(np.einsum("...m,...m->...", weights, np.sin(poses[..., 2])),
                    np.einsum("...m,...m->...", weights, np.cos(poses[..., 2])))
    return np.concatenate([xy, wrap_angle(th)[..., None]], axis=-1)


def weighted_pose_cov(poses, mean, weights):
    """``sum_m w_m r_m r_m^T`` ``(..., 3, 3)``, ``r_m = pose_residual(poses[..., m, :], mean)``."""
    r = pose_residual(poses, mean[..., None, :])
    return np.einsum("...m,...mi,...mj->...ij", weights, r, r)


def unscented(estimator, *args, alpha=1.0, beta=2.0, kappa=0.0, **kwargs) -> PoseEstimate:
    """Unscented-transform PoseEstimate of ``estimator(*args, **kwargs)``.

    Sigma points ``x +- sqrt(k + lambda) S e_j`` for the ``k`` noisy inputs (``S S^T`` their
    covariance, :func:`sqrt_cov`: ``sigma_j e_j`` when it is diagonal),
    ``lambda = alpha^2 (k + kappa) - k``; weights
    ``Wm0 = lambda / (k + lambda)``, ``Wc0 = Wm0 + 1 - alpha^2 + beta``,
    ``Wi = 1 / (2 (k + lambda))``.
    The defaults (``alpha = 1, beta = 2, kappa = 0``) give non-negative covariance weights.
    Invalid where the first-order estimate or any sigma point is invalid.
    """
    nominal, x, cov, evaluate = _bind(estimator, args, kwargs)
    k = x.shape[-1]
    lam = alpha ** 2 * (k + kappa) - k
    if not (np.isfinite(lam) and k + lam > 0):
        raise ValueError(f"alpha, kappa: need alpha^2 (k + kappa) > 0 (k = {k}), got "
                         f"alpha={alpha}, kappa={kappa}")
    spread = np.sqrt(k + lam) * np.swapaxes(sqrt_cov(cov), -1, -2)   # (..., k, k) rows: S e_j
    offsets = np.concatenate([np.zeros(cov.shape[:-2] + (1, k)), spread, -spread], axis=-2)
    poses, ok = evaluate(x[..., None, :] + offsets)        # (..., 2k+1, 3)
    wm = np.full(2 * k + 1, 0.5 / (k + lam))
    wc = wm.copy()
    wm[0] = lam / (k + lam)
    wc[0] = wm[0] + 1.0 - alpha ** 2 + beta
    with np.errstate(invalid="ignore"):
        mean = weighted_pose_mean(poses, np.broadcast_to(wm, ok.shape))
        cov = weighted_pose_cov(poses, mean, np.broadcast_to(wc, ok.shape))
    valid = nominal.valid & ok.all(axis=-1)
    invalid_to_nan(mean, cov, valid)
    return PoseEstimate(mean, cov, valid)


@functools.lru_cache(maxsize=16)
def gauss_hermite_rule(n_nodes: int, dim: int):
    """Tensor-product Gauss-Hermite rule for ``N(0, I_dim)``: ``(nodes (m, dim), weights
    (m,))`` with ``m = n_nodes ** dim`` and weights summing to one (probabilists' nodes: for
    ``n_nodes = 3``, ``0, +-sqrt(3)`` with weights ``2/3, 1/6`` per axis). Read-only
    arrays (cached)."""
    if not (isinstance(n_nodes, (int, np.integer)) and n_nodes >= 1):
        raise ValueError(f"n_nodes must be an integer >= 1, got {n_nodes!r}")
    t, w = np.polynomial.hermite_e.hermegauss(int(n_nodes))
    cells = list(itertools.product(range(int(n_nodes)), repeat=int(dim)))
    # dim 0 (no noisy input): the one empty node, weight 1 (the nominal estimate, cov 0).
    grid = np.array(cells, dtype=int).reshape(len(cells), int(dim))
    nodes, weights = t[grid], np.prod(w[grid] / w.sum(), axis=1)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


def gauss_hermite(estimator, *args, n_nodes: int = 3, **kwargs) -> PoseEstimate:
    """Gauss-Hermite (tensor-product cubature) PoseEstimate of ``estimator(*args, **kwargs)``.

    Nodes ``x + S t_a`` on the product grid ``t_a`` of the ``n_nodes``-point probabilists'
    Gauss-Hermite rule over the inputs with a non-zero variance anywhere in the batch, ``S``
    a square root of their covariance (:func:`sqrt_cov`: ``diag(sigma_j)`` when it is
    diagonal; a correlated ``pixel_cov`` block turns the grid with it)
    (``n_nodes ** k`` points; for ``n_nodes = 3``: ``t = 0, +-sqrt(3)`` with weights ``2/3,
    1/6``); mean and covariance are the weighted circular mean and covariance of the poses
    at the nodes. Nodes where the estimator is invalid (an input pushed below the rig's
    minimum disparity) are dropped and the weights renormalised, the deterministic
    counterpart of :func:`monte_carlo` dropping invalid samples. Invalid where the nominal
    estimate is invalid.
    """
    nominal, x, cov, evaluate = _bind(estimator, args, kwargs)
    k = x.shape[-1]
    var = np.diagonal(cov, axis1=-2, axis2=-1)
    noisy = np.flatnonzero(np.any(var.reshape(-1, k) > 0, axis=0))
    t, weights = gauss_hermite_rule(n_nodes, len(noisy))       # (m, len(noisy)), (m,)
    root = sqrt_cov(cov[..., noisy[:, None], noisy[None, :]])  # (..., n, n)
    offsets = np.zeros(x.shape[:-1] + (len(weights), k))
    offsets[..., noisy] = np.einsum("...ij,mj->...mi", root, t)
    poses, ok = evaluate(x[..., None, :] + offsets)
    wv = np.where(ok, weights, 0.0)
    total = wv.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        wv = wv / total[..., None]
        filled = np.where(ok[..., None], poses, 0.0)
        mean = weighted_pose_mean(filled, wv)
        cov = weighted_pose_cov(filled, mean, wv)
    valid = nominal.valid & (total > 0)
    invalid_to_nan(mean, cov, valid)
    return PoseEstimate(mean, cov, valid)


def monte_carlo(estimator, *args, rng: np.random.Generator, n_samples: int = 10_000,
                return_samples: bool = False, **kwargs) -> MonteCarloEstimate:
    """Monte Carlo MonteCarloEstimate of ``estimator(*args, **kwargs)``.

    Draws ``n_samples`` Gaussian perturbations of the noisy inputs (of their full covariance,
    a correlated ``pixel_cov`` included) per batch entry from ``rng``
    (memory ~ ``batch * n_samples * k`` floats), keeps the samples whose estimate is valid, and
    returns their circular-mean pose, sample covariance (``n - 1``), median and valid fraction.
    Invalid where the first-order estimate is invalid or fewer than 2 samples are valid.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (isinstance(n_samples, (int, np.integer)) and n_samples >= 2):
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    nominal, x, cov, evaluate = _bind(estimator, args, kwargs)
    noise = rng.standard_normal(x.shape[:-1] + (int(n_samples), x.shape[-1]))
    root = sqrt_cov(cov)
    if root.ndim < 2 or not (root - np.eye(x.shape[-1]) * root).any():  # diagonal: as before
        offsets = np.diagonal(root, axis1=-2, axis2=-1)[..., None, :] * noise
    else:
        offsets = np.einsum("...ij,...mj->...mi", root, noise)
    poses, ok = evaluate(x[..., None, :] + offsets)
    n_ok = ok.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = ok / n_ok[..., None]
        filled = np.where(ok[..., None], poses, 0.0)
        mean = weighted_pose_mean(filled, w)
        cov = weighted_pose_cov(filled, mean, w) * (n_ok / (n_ok - 1.0))[..., None, None]
        r = pose_residual(poses, mean[..., None, :])        # NaN rows where invalid
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN slices: flagged invalid below
        median = np.nanmedian(r, axis=-2) + mean
    median[..., 2] = wrap_angle(median[..., 2])
    valid = nominal.valid & (n_ok >= 2)
    for a in (mean, cov, median):
        a[~valid] = np.nan
    return MonteCarloEstimate(mean, cov, valid, median=median, valid_fraction=n_ok / n_samples,
                              samples=poses if return_samples else None)
