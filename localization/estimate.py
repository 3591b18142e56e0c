"""The estimators' common result type and their shared, vectorised input validation.

Validation runs once per call on whole arrays (one ``isfinite`` pass per argument), so a
batched call costs little more than its arithmetic; malformed calls raise ``ValueError``
naming the argument, while geometrically impossible observations are left to the
estimators to flag as invalid.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from .rig import StereoRig


@dataclass(frozen=True)
class PoseEstimate:
    """A batch of pose estimates ``[x, y, theta]`` with their covariances.

    Attributes:
        mean: ``(..., 3)`` pose; NaN where invalid.
        cov: ``(..., 3, 3)`` covariance of ``(x, y, theta)``; NaN where invalid.
        valid: ``(...)`` bool, False where the observation was geometrically unusable.
    """

    mean: np.ndarray
    cov: np.ndarray
    valid: np.ndarray

    def __post_init__(self):
        mean, cov, valid = np.asarray(self.mean), np.asarray(self.cov), np.asarray(self.valid)
        if mean.shape[-1:] != (3,) or cov.shape != mean.shape + (3,) or \
                valid.shape != mean.shape[:-1]:
            raise ValueError("PoseEstimate: need mean (..., 3), cov (..., 3, 3), valid (...); got "
                             f"{mean.shape}, {cov.shape}, {valid.shape}")

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape (``()`` for a single estimate)."""
        return np.shape(self.valid)

    def __getitem__(self, index) -> "PoseEstimate":
        """Index the batch: ``est[3]``, ``est[mask]``, ``est[:, 0]``."""
        if not isinstance(index, tuple):
            index = (index,)
        return PoseEstimate(self.mean[index], self.cov[index], np.asarray(self.valid)[index])


@dataclass(frozen=True)
class NoiseSpec:
    """How an estimator's noisy inputs are named, so that propagation methods can perturb them.

    Attributes:
        noisy: input argument name -> name of the keyword that holds its variance, in the
            order of the estimator's Jacobian columns.
        points: arguments that carry a trailing coordinate axis (e.g. ``landmark_xy``).
        mean: function with the estimator's own signature that returns ``(mean (..., 3),
            valid (...))`` without the covariance (the cheap path for sampling).
        blocks: keyword of a correlated covariance ``(..., n, n)`` -> the ``n`` noisy inputs
            it covers (e.g. ``pixel_cov`` -> ``(ul, ur)``); given, it replaces those inputs'
            variances (their keyword is then None).
        cross: keyword of a cross-covariance ``(..., n, m)`` -> the two ``blocks`` keywords
            whose inputs it correlates (e.g. ``pixel_cov12`` -> ``(pixel_cov1, pixel_cov2)``).
    """

    noisy: Mapping[str, str]
    points: tuple[str, ...]
    mean: Callable
    blocks: Mapping[str, tuple] = field(default_factory=dict)
    cross: Mapping[str, tuple] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# validation helpers (each names the argument it rejects)

def check_rig(rig) -> StereoRig:
    if not isinstance(rig, StereoRig):
        raise ValueError(f"rig must be a localization.StereoRig, got {type(rig).__name__}")
    return rig


def finite_array(name: str, value) -> np.ndarray:
    """``value`` as a float array; ValueError naming ``name`` if it is not numeric or not finite."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return a


def variance_array(name: str, value) -> np.ndarray:
    """A finite, non-negative variance (scalar or array)."""
    a = finite_array(name, value)
    if (a < 0).any():
        raise ValueError(f"{name} must be >= 0 (it is a variance), got a minimum of {a.min()}")
    return a


def pixel_cov_array(name: str, value) -> np.ndarray:
    """A batch of ``(u_l, u_r)`` covariances ``(..., 2, 2)`` (px^2): finite, symmetric,
    positive semi-definite."""
    a = finite_array(name, value)
    if a.ndim < 2 or a.shape[-2:] != (2, 2):
        raise ValueError(f"{name} must have shape (..., 2, 2) over (u_l, u_r), got {a.shape}")
    ll, lr, rl, rr = a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1]
    scale = np.maximum(np.abs(ll) + np.abs(rr), 1e-300)
    if (np.abs(lr - rl) > 1e-9 * scale).any():
        raise ValueError(f"{name} must be symmetric")
    if (ll < 0).any() or (rr < 0).any() or (ll * rr - lr * rl < -1e-9 * scale * scale).any():
        raise ValueError(f"{name} must be positive semi-definite (a covariance)")
    return a


def pixel_noise(name: str, sigma_u2, pixel_cov):
    """``(var_l, cov_lr, var_r)`` arrays from either a scalar-per-pixel ``sigma_u2`` or a
    correlated ``pixel_cov (..., 2, 2)``; exactly one of them must be given."""
    if (sigma_u2 is None) == (pixel_cov is None):
        raise ValueError(f"{name}: give exactly one of sigma_u2 (px^2, each of u_l and u_r) and "
                         "pixel_cov ((..., 2, 2) over (u_l, u_r))")
    if pixel_cov is None:
        su2 = variance_array("sigma_u2", sigma_u2)
        return su2, np.zeros_like(su2), su2
    pc = pixel_cov_array(name, pixel_cov)
    return pc[..., 0, 0], 0.5 * (pc[..., 0, 1] + pc[..., 1, 0]), pc[..., 1, 1]


def point_array(name: str, value) -> np.ndarray:
    """Planar points ``(..., 2)``."""
    a = finite_array(name, value)
    if a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2) (planar x, y), got {a.shape}")
    return a


def batch_shape(**arrays: np.ndarray) -> tuple[int, ...]:
    """Common broadcast shape of the arguments (give points as their ``[..., 0]`` slice)."""
    try:
        return np.broadcast_shapes(*(np.shape(a) for a in arrays.values()))
    except ValueError:
        shapes = ", ".join(f"{k} {np.shape(v)}" for k, v in arrays.items())
        raise ValueError(f"inputs do not broadcast together: {shapes}") from None


def invalid_to_nan(mean: np.ndarray, cov: np.ndarray, valid: np.ndarray) -> None:
    """Set ``mean`` and ``cov`` to NaN in place where ``valid`` is False."""
    if not valid.all():
        bad = ~valid
        mean[bad] = np.nan
        cov[bad] = np.nan
