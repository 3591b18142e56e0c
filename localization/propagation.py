"""Propagation of input noise beside the first-order (Jacobian) method: unscented and Monte Carlo.

Both take an estimator (``single_landmark_pose``, ``two_landmark_pose``, or any function with a
``noise_spec`` attribute, see :class:`localization.estimate.NoiseSpec`) and the very arguments
one would pass to it. They perturb the noisy inputs (the u's, theta, phi) with the same diagonal
``Sigma_i`` that the first-order method uses, evaluate the estimator's mean function vectorised
over the perturbed inputs, and summarise the poses with the heading handled by
:func:`localization.geometry.pose_residual` (circular mean for theta). Comparing the three shows
where the linearisation breaks: at small disparity, range ``f b / d`` is heavy-tailed, so Monte
Carlo means and covariances stop converging while medians stay put.
"""
from __future__ import annotations

import inspect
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


def _bind(estimator, args, kwargs):
    """First-order estimate (validates the call), the noisy input means ``(..., k)`` and their
    variances ``(..., k)``, and a function that evaluates the mean at perturbed inputs."""
    spec = _noise_spec(estimator)
    try:
        bound = inspect.signature(estimator).bind(*args, **kwargs)
    except TypeError as exc:
        raise ValueError(f"bad arguments for {estimator.__name__}: {exc}") from None
    bound.apply_defaults()
    values = dict(bound.arguments)
    if any(values.get(k) is not None for k in ("pixel_cov", "pixel_cov1", "pixel_cov2")):
        raise ValueError("pixel_cov is first-order only: the sampling methods perturb the "
                         "inputs with sigma_u2 (a variance per pixel coordinate)")
    nominal = estimator(**values)           # validates every argument once
    shape = nominal.shape
    names = list(spec.noisy)
    x = np.stack([np.broadcast_to(np.asarray(values[n], float), shape) for n in names], axis=-1)
    var = np.stack([np.broadcast_to(np.asarray(values[v], float), shape)
                    for v in spec.noisy.values()], axis=-1)
    variance_names = set(spec.noisy.values())

    def evaluate(points):
        """Poses ``(..., m, 3)`` and validity ``(..., m)`` at inputs ``points (..., m, k)``."""
        call = {}
        for name, v in values.items():
            if name in spec.noisy:
                call[name] = points[..., names.index(name)]
            elif name in variance_names:
                call[name] = 0.0            # the mean function ignores them
            elif name in spec.points:
                call[name] = np.asarray(v, float)[..., None, :]
            elif name != "rig" and np.ndim(v) > 0:
                call[name] = np.asarray(v)[..., None]
            else:
                call[name] = v
        return spec.mean(**call)

    return nominal, x, var, evaluate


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

    Sigma points ``x +- sqrt((k + lambda) sigma_j^2) e_j`` for the ``k`` noisy inputs (their
    covariance is diagonal), ``lambda = alpha^2 (k + kappa) - k``; weights
    ``Wm0 = lambda / (k + lambda)``, ``Wc0 = Wm0 + 1 - alpha^2 + beta``,
    ``Wi = 1 / (2 (k + lambda))``.
    The defaults (``alpha = 1, beta = 2, kappa = 0``) give non-negative covariance weights.
    Invalid where the first-order estimate or any sigma point is invalid.
    """
    nominal, x, var, evaluate = _bind(estimator, args, kwargs)
    k = x.shape[-1]
    lam = alpha ** 2 * (k + kappa) - k
    if not (np.isfinite(lam) and k + lam > 0):
        raise ValueError(f"alpha, kappa: need alpha^2 (k + kappa) > 0 (k = {k}), got "
                         f"alpha={alpha}, kappa={kappa}")
    spread = np.sqrt((k + lam) * var)                      # (..., k)
    offsets = np.concatenate([np.zeros(var.shape[:-1] + (1, k)),
                              np.einsum("...j,ij->...ij", spread, np.eye(k)),
                              -np.einsum("...j,ij->...ij", spread, np.eye(k))], axis=-2)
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


def monte_carlo(estimator, *args, rng: np.random.Generator, n_samples: int = 10_000,
                return_samples: bool = False, **kwargs) -> MonteCarloEstimate:
    """Monte Carlo MonteCarloEstimate of ``estimator(*args, **kwargs)``.

    Draws ``n_samples`` Gaussian perturbations of the noisy inputs per batch entry from ``rng``
    (memory ~ ``batch * n_samples * k`` floats), keeps the samples whose estimate is valid, and
    returns their circular-mean pose, sample covariance (``n - 1``), median and valid fraction.
    Invalid where the first-order estimate is invalid or fewer than 2 samples are valid.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (isinstance(n_samples, (int, np.integer)) and n_samples >= 2):
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    nominal, x, var, evaluate = _bind(estimator, args, kwargs)
    noise = rng.standard_normal(x.shape[:-1] + (int(n_samples), x.shape[-1]))
    poses, ok = evaluate(x[..., None, :] + np.sqrt(var)[..., None, :] * noise)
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
