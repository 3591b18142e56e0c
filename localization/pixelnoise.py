"""A per-detection model of the pixel error of a landmark detection (px^2), fitted against truth.

A detection's error has two parts and a term for how the two images' parts go together, all
measured on rendered views (``scripts/fit_pixel_noise.py``):

* **noise** -- what changes from frame to frame of the same view (shot and read noise through
  the segmentation): the variance of a blob centroid whose edge pixels flip at random is
  ``~ q / r`` for a blob of radius ``r`` (edge pixels ``~ 2 pi r``, each moving the centroid by
  ``~ r / area``), with ``q`` growing with the image noise ``sigma`` and with the share of
  edge pixels whose colour lies near the class boundary, measured by ``1 - core`` (the
  blob's pixels that are not strong members of the class, ``Blob.core_fraction``):
  ``var_noise = (a + b sigma^2 + g (1 - core)) / r``. The two images have independent
  noise: no correlation.
* **systematic** -- what is fixed for a view but differs between views (blur mixing the sphere
  with what lies behind it, Bayer and chroma phase, the sphere's tessellation, the centroid's
  perspective and distortion residuals): ``var_sys = c + e / r^2`` per coordinate. For an
  estimator fed one frame of one view it is noise like any other, and on robot_qvga it
  dominates (~90 % of the error's second moment).
* **disparity** -- how the systematic errors of ``u_l`` and ``u_r`` go together, fitted as the
  systematic variance of the disparity error itself (``r`` the mean of the two radii, ``d``
  the detection's disparity)::

      var_sys_d = c_d + f_d / r + e_d / r^2 + (p_d + q_d / r) (1 - cos(pi d - psi))

  and ``cov_sys(u_l, u_r) = (var_sys_l + var_sys_r - var_sys_d) / 2``. The disparity carries
  the range, so this is the term that matters at small disparity. The periodic term is the
  camera's 2-pixel colour period (Bayer mosaic, 4:2:2 chroma): a blob's centroid error
  depends on where the blob lies on that period, and the two images see the blob at phases
  that differ by ``d``, so their errors are alike (cancel in the disparity) at even ``d`` and
  unrelated at odd ``d``. Measured on robot_qvga at 4.5-6.5 px radius: disparity error 0.013
  px^2 at ``d mod 2 ~ 0`` and 0.061 px^2 at ``~ 0.8``. One constant correlation ``rho``
  (format 2, still read; used for ``v``) cannot follow that: it under-predicted the disparity
  error by ~1.8x at 1.5-2 m (``d ~ 5``).

* **off-axis** (format 4) -- a systematic error that grows with the angle off the optical
  axis, the same in both images: the centroid's perspective and lens-distortion corrections
  (``sphere_centre``, ``cv2.undistortPoints`` of the blob's centroid) leave a residual along
  the radius from the principal point, ``b * (u - o_u) / f`` in ``u`` and ``b * (v - o_v) / f``
  in ``v`` with ``b`` fixed for a view. Its variance ``k_u x^2`` (``x = (u - o_u) / f``; ``k_v
  y^2`` for v) adds to each image's variance and, being shared, ``k_u x_l x_r`` to their
  covariance, so the disparity's variance is unchanged. Measured on robot_qvga along the
  experiment's trajectories (``sim.experiment.observation.collect_trajectory_errors``): the mean
  ``(u_l + u_r) / 2`` error second moment is 0.005 px^2 at the image centre and 0.014 px^2
  at ``|u - o_u| > 100`` px, where format 3 predicted 0.009 and 0.010 px^2 (the two-landmark
  method's landmarks sit there: its lateral coverage fell to 63 % within 1 sigma). Needs the
  camera's ``(f, o_u, o_v)``: ``intrinsics``.

* **common mode** (format 5) -- the variance of the mean ``m = (u_l + u_r) / 2`` (the
  bearing) fitted *directly* on the detections' total error, ``var_m = c_m + f_m / r +
  e_m / r^2 + k_m x_m^2`` (``x_m = (m - o_u) / f``), and the ``(u_l, u_r)`` block rebuilt
  from it and the disparity's variance ``var_d`` of the terms above (``var_l + var_r =
  2 var_m + var_d / 2``, ``cov = var_m - var_d / 4``; the images' difference ``var_l -
  var_r`` kept). Why: the bearing's variance inferred as ``(var_l + var_r + 2 cov) / 4`` is a
  small difference of large fitted terms; on held-out trajectory views it came out 1.4x too
  small at the image centre (format 4) or 1.8x too large (format 3), and an EKF that
  fuses many frames follows that error. Fitted directly it whitens to 0.9-1.1 in every
  range and off-axis bin. Needs ``intrinsics``.

* **edge** (format 6) -- the disparity's systematic variance grows towards the image sides:
  ``var_sys_d += k_e rho^4`` with ``rho`` the angle of the detection's mean position
  ``((u_l + u_r) / 2, (v_l + v_r) / 2)`` off the principal point (``/ f``). Measured on
  robot_qvga's held-out trajectory views (the two-landmark pointing puts its landmarks at
  ``|u - o_u| ~ 0.3-0.45 f``): with format 5 the disparity error at 1-1.5 m whitened to 1.5
  beyond ``rho = 0.4`` and to 1.15 at the centre. ``k_e`` is fitted *on top of* the other
  terms (theirs unchanged, by the same Gaussian likelihood): fitted jointly, the random views'
  small centre errors pulled the constant down and the centre's predictions with it. Needs
  ``intrinsics``.

* **frame** (format 7) -- two landmarks seen in the same frame have correlated disparity
  errors: ``corr(d_a, d_b) = kappa`` (``frame_disparity_corr``), one constant, fitted by the
  bivariate Gaussian likelihood of the two-landmark frames of the trajectory views on top of
  the other terms (:meth:`PixelNoiseModel.fit_frame_correlation`). Measured on robot_qvga's
  trajectory views (the two-landmark pointing, both landmarks near the image sides): the
  whitened disparity errors of the two landmarks correlate at +0.4 at 1-1.5 m and +0.17 at
  1.5-2 m. The range circles' intersection moves along the landmarks' baseline with the
  difference of the two ranges and across it with their sum, so a positive correlation
  moves variance from the first to the second: over views of their own (the trials moved
  per seed) the two-landmark fixes at 1.5-2 m covered 62 % within 1 sigma across and 78 %
  along without it, 64.5 and 73.5 % with it. A pairwise term, so not in a detection's ``cov``:
  :func:`frame_cross_cov` gives the ``(u_l, u_r)`` cross-covariance of two detections.

:meth:`PixelNoiseModel.predict` gives the sum as a ``(4, 4)`` covariance over
``(u_l, v_l, u_r, v_r)`` (the cross terms between u and v are not modelled: zeros);
``predict(det, systematic=False)`` gives the frame-to-frame part alone.

Features of a detection (duck-typed, any object with these attributes, e.g.
:class:`localization.vision.Detection`): ``area_left``, ``area_right`` (pixels; ``r =
sqrt(area / pi)``) and ``noise_left``, ``noise_right`` (the image noise measured inside the
blob, 8-bit DN; None or NaN -> the model's ``typical_noise``), ``core_left``, ``core_right`` (None or NaN ->
the model's ``typical_core``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["PixelNoiseModel", "frame_cross_cov"]

_COORDS = ("ul", "vl", "ur", "vr")
_SIDE = (0, 0, 1, 1)  # which image each coordinate comes from
_FORMAT = "pixel_noise_model/7"
# 2: no disparity term (u_l, u_r by rho); 3: no off-axis term; 4: no common-mode term;
# 5: no edge term; 6: no frame term.
_FORMATS = ("pixel_noise_model/2", "pixel_noise_model/3", "pixel_noise_model/4",
            "pixel_noise_model/5", "pixel_noise_model/6", _FORMAT)
_W = np.array([1.0, -1.0])  # the disparity d = u_l - u_r as a combination of (u_l, u_r)


def frame_cross_cov(cov_a, cov_b, kappa) -> np.ndarray:
    """Cross-covariance ``(..., 2, 2)`` ``E[e_a e_b^T]`` (px^2) of the ``(u_l, u_r)`` errors of
    two detections in one frame whose disparity errors correlate at ``kappa`` (the frame
    term, module docstring), from their own ``(u_l, u_r)`` covariances ``cov_a``, ``cov_b``
    ``(..., 2, 2)``.

    Each detection's error is split into its disparity's share ``A = C w / sqrt(w^T C w)``
    (``w = (1, -1)``: the regression of ``(u_l, u_r)`` on ``d``) and an independent rest; the
    shares correlate at ``kappa``: ``kappa A_a A_b^T``. Hence ``corr(d_a, d_b) = kappa`` and
    the joint ``(4, 4)`` covariance is positive semi-definite for ``|kappa| <= 1``. Zeros where
    a disparity variance is 0. ``kappa``: a number or an array that broadcasts with the
    batch."""
    ca, cb = np.asarray(cov_a, dtype=float), np.asarray(cov_b, dtype=float)
    if ca.shape[-2:] != (2, 2) or cb.shape[-2:] != (2, 2):
        raise ValueError(f"cov_a and cov_b must be (..., 2, 2) over (u_l, u_r), got "
                         f"{ca.shape} and {cb.shape}")
    try:
        k = np.asarray(kappa, dtype=float)
    except (TypeError, ValueError):
        k = np.array(np.nan)
    if isinstance(kappa, bool) or not (np.isfinite(k).all() and (np.abs(k) <= 1.0).all()):
        raise ValueError(f"kappa must be a correlation in [-1, 1], got {kappa!r}")
    ga, gb = ca @ _W, cb @ _W                       # (..., 2): C w
    va, vb = ga @ _W, gb @ _W                       # w^T C w: the disparities' variances
    den = np.sqrt(np.maximum(va * vb, 0.0))
    k, den = np.broadcast_arrays(k, den)
    scale = np.divide(k, den, out=np.zeros(den.shape), where=den > 0)
    return scale[..., None, None] * ga[..., :, None] * gb[..., None, :]


def _nonneg_lstsq(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares ``A x ~ y`` with ``x >= 0`` for few columns (exhaustive active sets)."""
    n = A.shape[1]
    best, best_err = np.zeros(n), float(np.sum(y * y))
    for mask in range(1, 1 << n):
        cols = [j for j in range(n) if mask >> j & 1]
        x, *_ = np.linalg.lstsq(A[:, cols], y, rcond=None)
        if (x < 0).any():
            continue
        err = float(np.sum((A[:, cols] @ x - y) ** 2))
        if err < best_err:
            best_err, best = err, np.zeros(n)
            best[cols] = x
    return best


def _features(det, typical_noise, typical_core):
    """``(r (2,), sigma2 (2,), 1 - core (2,))`` of one detection, left and right image."""
    try:
        areas = (float(det.area_left), float(det.area_right))
    except AttributeError:
        raise ValueError("a detection needs area_left and area_right (e.g. a "
                         f"localization.vision.Detection), got {type(det).__name__}") from None
    if not all(a > 0 and math.isfinite(a) for a in areas):
        raise ValueError(f"detection areas must be > 0, got {areas}")
    noise = []
    for attr in ("noise_left", "noise_right"):
        s = getattr(det, attr, None)
        s = math.nan if s is None else float(s)
        noise.append(typical_noise if not math.isfinite(s) else s)
    weak = []
    for attr in ("core_left", "core_right"):
        c = getattr(det, attr, None)
        c = math.nan if c is None else float(c)
        weak.append(1.0 - (typical_core if not math.isfinite(c) else c))
    r = np.sqrt(np.array(areas) / math.pi)
    return r, np.array(noise) ** 2, np.array(weak)


def _fit_disparity(r, d, y, n_psi=48, n_iter=4):
    """``(c_d, f_d, e_d, p_d, q_d, psi)`` of ``var_sys_d`` from per-view squared disparity
    errors ``y`` (noise removed) at radii ``r`` and disparities ``d``: the phase ``psi`` by
    grid search, the coefficients (>= 0) by iteratively reweighted least squares with
    weights ``1 / var^2`` (a squared Gaussian error of variance ``v`` has variance ``2 v^2``:
    the Gaussian likelihood's fit, so that ``y / var`` averages 1 at small and large
    variances alike, which is what coverage needs; plain least squares is ruled by the
    largest errors)."""
    best = None
    for psi in np.linspace(0.0, 2 * math.pi, n_psi, endpoint=False):
        A = _disparity_columns(r, d, psi)
        coef = _fit_variance(A, y, n_iter)
        v = np.maximum(A @ coef, 1e-6)
        nll = float(np.sum(y / v + np.log(v)))  # Gaussian negative log-likelihood (x 2)
        if best is None or nll < best[0]:
            best = (nll, (*coef.tolist(), float(psi)))
    return best[1]


def _fit_edge(v0, rho4, y) -> float:
    """``k_e >= 0`` of the edge term: the Gaussian negative log-likelihood of the per-view
    squared disparity errors ``y`` under variances ``v0 + k_e rho4`` (``v0`` the other terms'
    prediction, held fixed), minimised over ``k_e`` (a scan, then a bounded refinement)."""
    from scipy.optimize import minimize_scalar

    v0, rho4, y = (np.asarray(a, dtype=float) for a in (v0, rho4, y))
    if not (rho4 > 0).any():
        return 0.0

    def nll(k):
        v = np.maximum(v0 + k * rho4, 1e-6)
        return float(np.sum(y / v + np.log(v)))

    kmax = 100.0 * float(np.max(np.maximum(v0, 1e-6))) / float(np.max(rho4))
    grid = np.linspace(0.0, kmax, 201)
    i = int(np.argmin([nll(k) for k in grid]))
    if i == 0 and nll(grid[1]) >= nll(0.0):
        return 0.0
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    return float(minimize_scalar(nll, bounds=(lo, hi), method="bounded").x)


def _fit_variance(A, y, n_iter=4):
    """Coefficients (>= 0) of a variance ``A @ coef`` fitted to squared errors ``y`` by
    iteratively reweighted least squares, rows scaled by ``1 / var`` (weights ``1 / var^2``:
    the Gaussian likelihood's fit, see :func:`_fit_disparity`)."""
    w = np.ones(len(y))
    for _ in range(n_iter):
        coef = _nonneg_lstsq(A * w[:, None], y * w)
        w = 1.0 / np.maximum(A @ coef, 1e-6)
    return coef


def _common_columns(r, x):
    """``(..., 4)`` ``[1, 1/r, 1/r^2, x^2]``: the terms of the common-mode ``var_m``."""
    r, x = np.broadcast_arrays(np.asarray(r, dtype=float), np.asarray(x, dtype=float))
    return np.stack([np.ones_like(r), 1.0 / r, 1.0 / r ** 2, x ** 2], axis=-1)


def _disparity_columns(r, d, psi):
    """``(..., 5)`` ``[1, 1/r, 1/r^2, w, w/r]``, ``w = 1 - cos(pi d - psi)``: the terms of
    ``var_sys_d`` (module docstring)."""
    r, d = np.broadcast_arrays(np.asarray(r, dtype=float), np.asarray(d, dtype=float))
    w = 1.0 - np.cos(math.pi * d - psi)
    return np.stack([np.ones_like(r), 1.0 / r, 1.0 / r ** 2, w, w / r], axis=-1)


@dataclass(frozen=True)
class PixelNoiseModel:
    """Per-detection pixel covariance (see the module docstring).

    Attributes:
        noise: ``(4, 3)`` ``(a, b, g)`` per coordinate ``(u_l, v_l, u_r, v_r)``:
            ``var_noise = (a + b sigma^2 + g (1 - core)) / r`` (px^2; sigma in DN, r in px).
        systematic: ``(4, 2)`` ``(c, e)``: ``var_sys = c + e / r^2``.
        rho: ``(2,)`` correlation of the systematic errors between the images, for u and v
            (for u only where ``disparity`` is None).
        disparity: ``(6,)`` ``(c_d, f_d, e_d, p_d, q_d, psi)`` of ``var_sys_d`` (module
            docstring; psi in rad), the systematic variance of the disparity error ``u_l -
            u_r``, which sets the ``(u_l, u_r)`` covariance; None: ``rho[0]`` does.
        typical_noise: sigma (DN) used where a detection does not carry one.
        typical_core: core fraction used where a detection does not carry one.
        camera: name of what it was fitted on (informational).
        offaxis: ``(2,)`` ``(k_u, k_v)`` (px^2) of the off-axis term (module docstring);
            None (formats 2, 3): none.
        intrinsics: ``(f, o_u, o_v)`` (px) of the camera the off-axis term was fitted on
            (its coordinates of the principal point); needed with ``offaxis``.
        common: ``(4,)`` ``(c_m, f_m, e_m, k_m)`` of the common-mode variance ``var_m``
            (module docstring); None (formats 2-4): the (u_l, u_r) block as the other terms
            give it. Needs ``intrinsics``.
        disparity_edge: ``k_e`` (px^2) of the disparity's edge term ``k_e rho^4`` (module
            docstring); None (formats 2-5): none. Needs ``intrinsics`` and ``disparity``.
        frame_disparity_corr: ``kappa``, the correlation of the disparity errors of two
            landmarks in the same frame (module docstring, :func:`frame_cross_cov`); None
            (formats 2-6): 0.
    """

    noise: tuple
    systematic: tuple
    rho: tuple = (0.0, 0.0)
    typical_noise: float = 0.0
    typical_core: float = 1.0
    camera: str = ""
    disparity: tuple | None = None
    offaxis: tuple | None = None
    intrinsics: tuple | None = None
    common: tuple | None = None
    disparity_edge: float | None = None
    frame_disparity_corr: float | None = None

    def __post_init__(self):
        for name, cols in (("noise", 3), ("systematic", 2)):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (4, cols) or not np.all(np.isfinite(a)) or (a < 0).any():
                raise ValueError(f"PixelNoiseModel.{name} must be (4, {cols}) finite numbers "
                                 f">= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(map(tuple, a.tolist())))
        rho = np.asarray(self.rho, dtype=float)
        if rho.shape != (2,) or not np.all(np.abs(rho) <= 1):
            raise ValueError(f"PixelNoiseModel.rho must be 2 correlations in [-1, 1], got "
                             f"{self.rho!r}")
        object.__setattr__(self, "rho", tuple(rho.tolist()))
        if self.disparity is not None:
            d = np.asarray(self.disparity, dtype=float)
            if d.shape != (6,) or not np.all(np.isfinite(d)) or (d[:5] < 0).any():
                raise ValueError(f"PixelNoiseModel.disparity must be 6 finite numbers (c_d, "
                                 f"f_d, e_d, p_d, q_d >= 0, psi), got {self.disparity!r}")
            object.__setattr__(self, "disparity", tuple(d.tolist()))
        self._check_angle_term("offaxis", "(k_u, k_v)", 2, allow_zero=True)
        self._check_angle_term("common", "(c_m, f_m, e_m, k_m)", 4, allow_zero=False)
        if self.disparity_edge is not None:
            k = self.disparity_edge
            if isinstance(k, bool) or not isinstance(k, (int, float)) or not (
                    math.isfinite(k) and k >= 0):
                raise ValueError(f"PixelNoiseModel.disparity_edge must be a number >= 0 (px^2), "
                                 f"got {k!r}")
            if self.disparity is None or self.intrinsics is None:
                raise ValueError("PixelNoiseModel.disparity_edge needs the disparity term and "
                                 "the camera's intrinsics (f, o_u, o_v)")
            object.__setattr__(self, "disparity_edge", float(k))
        if self.frame_disparity_corr is not None:
            k = self.frame_disparity_corr
            if isinstance(k, bool) or not isinstance(k, (int, float)) or not (
                    math.isfinite(k) and -1.0 < k < 1.0):
                raise ValueError(f"PixelNoiseModel.frame_disparity_corr must be a correlation "
                                 f"in (-1, 1), got {k!r}")
            object.__setattr__(self, "frame_disparity_corr", float(k))
        if self.intrinsics is not None:
            c = np.asarray(self.intrinsics, dtype=float)
            if c.shape != (3,) or not np.all(np.isfinite(c)) or c[0] <= 0:
                raise ValueError(f"PixelNoiseModel.intrinsics must be (f > 0, o_u, o_v) in "
                                 f"pixels, got {self.intrinsics!r}")
            object.__setattr__(self, "intrinsics", tuple(c.tolist()))
        if not (math.isfinite(self.typical_noise) and self.typical_noise >= 0):
            raise ValueError(f"PixelNoiseModel.typical_noise must be >= 0, got "
                             f"{self.typical_noise!r}")
        if not 0 <= self.typical_core <= 1:
            raise ValueError(f"PixelNoiseModel.typical_core must be in [0, 1], got "
                             f"{self.typical_core!r}")

    def _check_angle_term(self, name, labels, n, allow_zero):
        """Validate (and store as a tuple) a term that needs the intrinsics: ``n`` finite
        coefficients >= 0 (not all zero unless ``allow_zero``)."""
        value = getattr(self, name)
        if value is None:
            return
        a = np.asarray(value, dtype=float)
        if a.shape != (n,) or not np.all(np.isfinite(a)) or (a < 0).any() \
                or not (allow_zero or a.any()):
            raise ValueError(f"PixelNoiseModel.{name} must be {n} finite numbers >= 0"
                             f"{'' if allow_zero else ', not all 0'} {labels}, got {value!r}")
        object.__setattr__(self, name, tuple(a.tolist()))
        if self.intrinsics is None:
            raise ValueError(f"PixelNoiseModel.{name} needs the camera's intrinsics (f, o_u, o_v)")

    @property
    def uses_noise_level(self) -> bool:
        """Whether predictions depend on the detection's measured image noise."""
        return any(b > 0 for _, b, _ in self.noise)

    # --- prediction ------------------------------------------------------------------------
    def variances(self, det, *, systematic: bool = True) -> np.ndarray:
        """``(4,)`` variances (px^2) of ``(u_l, v_l, u_r, v_r)`` for one detection, of the
        terms before the common-mode block (:meth:`predict` gives the final ones)."""
        r, s2, weak = _features(det, self.typical_noise, self.typical_core)
        a = np.asarray(self.noise)
        side = np.array(_SIDE)
        var = (a[:, 0] + a[:, 1] * s2[side] + a[:, 2] * weak[side]) / r[side]
        if systematic:
            c = np.asarray(self.systematic)
            var = var + c[:, 0] + c[:, 1] / r[side] ** 2
            if self.offaxis is not None:
                var = var + self.offaxis_variances(det)
        return var

    def _offaxis_angles(self, det) -> np.ndarray:
        """``(4,)`` ``((u_l - o_u)/f, (v_l - o_v)/f, (u_r - o_u)/f, (v_r - o_v)/f)``."""
        f, ou, ov = self.intrinsics
        return (np.array([float(getattr(det, c)) for c in _COORDS])
                - np.array([ou, ov, ou, ov])) / f

    def offaxis_variances(self, det) -> np.ndarray:
        """``(4,)`` the off-axis term's variances (px^2) of ``(u_l, v_l, u_r, v_r)``
        (``k x^2``, module docstring); zeros without the term."""
        if self.offaxis is None:
            return np.zeros(4)
        k = np.asarray(self.offaxis)[[0, 1, 0, 1]]
        return k * self._offaxis_angles(det) ** 2

    def predict(self, det, *, systematic: bool = True) -> np.ndarray:
        """``(4, 4)`` covariance (px^2) over ``(u_l, v_l, u_r, v_r)`` for one detection;
        ``systematic=False``: the frame-to-frame (noise) part alone."""
        cov = np.diag(self.variances(det, systematic=systematic))
        if systematic:
            r = _features(det, self.typical_noise, self.typical_core)[0]
            c = np.asarray(self.systematic)
            for k, (i, j) in enumerate(((0, 2), (1, 3))):  # (u_l, u_r), (v_l, v_r)
                vi = c[i, 0] + c[i, 1] / r[0] ** 2
                vj = c[j, 0] + c[j, 1] / r[1] ** 2
                bound = math.sqrt(vi * vj)
                if k == 0 and self.disparity is not None:
                    # The disparity's own systematic variance: cov = (v_l + v_r - v_d) / 2.
                    vd = float(self.disparity_variance(float(np.mean(r)),
                                                       float(det.ul) - float(det.ur),
                                                       self.edge_rho2(det)))
                    cov[i, j] = min(max(0.5 * (vi + vj - vd), -bound), bound)
                else:
                    cov[i, j] = self.rho[k] * bound
                if self.offaxis is not None:  # one radial error b shared by both images
                    a = self._offaxis_angles(det)
                    cov[i, j] += self.offaxis[k] * a[i] * a[j]
                cov[j, i] = cov[i, j]
            if self.common is not None:
                cov[np.ix_((0, 2), (0, 2))] = self._common_block(det, r, cov)
        return cov

    def common_variance(self, det) -> float:
        """``var_m`` (px^2): the common-mode term's variance of ``(u_l + u_r) / 2``."""
        r = _features(det, self.typical_noise, self.typical_core)[0]
        f, ou, _ = self.intrinsics
        x = (0.5 * (float(det.ul) + float(det.ur)) - ou) / f
        return float(_common_columns(np.mean(r), x) @ np.asarray(self.common))

    def _common_block(self, det, r, cov) -> np.ndarray:
        """The ``(u_l, u_r)`` block with the mean's variance ``var_m`` and the disparity's
        variance of ``cov`` (module docstring)."""
        vm = self.common_variance(det)
        vd = cov[0, 0] + cov[2, 2] - 2.0 * cov[0, 2]
        half = 0.5 * (cov[0, 0] - cov[2, 2])
        half = float(np.clip(half, -0.99 * math.sqrt(vm * vd), 0.99 * math.sqrt(vm * vd)))
        s, c = vm + 0.25 * vd, vm - 0.25 * vd  # det = vm vd - half^2 > 0: positive definite
        return np.array([[s + half, c], [c, s - half]])

    def disparity_variance(self, r, d, rho2=0.0) -> np.ndarray:
        """``var_sys_d`` (px^2, module docstring) at mean blob radius ``r``, disparity ``d``
        (px) and squared off-axis angle ``rho2`` of the edge term (:meth:`edge_rho2`; arrays
        broadcast)."""
        if self.disparity is None:
            raise ValueError("this model has no disparity term (format 2): rho sets (u_l, u_r)")
        var = _disparity_columns(r, d, self.disparity[5]) @ np.asarray(self.disparity[:5])
        if self.disparity_edge is not None:
            var = var + self.disparity_edge * np.square(np.asarray(rho2, dtype=float))
        return var

    def edge_rho2(self, det) -> float:
        """``rho^2`` of the edge term: the squared angle (``/ f``) of the detection's mean
        position ``((u_l + u_r) / 2, (v_l + v_r) / 2)`` off the principal point (0 without
        ``intrinsics``)."""
        if self.intrinsics is None:
            return 0.0
        a = self._offaxis_angles(det)
        return float((0.5 * (a[0] + a[2])) ** 2 + (0.5 * (a[1] + a[3])) ** 2)

    @property
    def frame_corr(self) -> float:
        """``kappa`` of the frame term (0 without it)."""
        return 0.0 if self.frame_disparity_corr is None else self.frame_disparity_corr

    def frame_cross_cov(self, det_a, det_b) -> np.ndarray:
        """``(2, 2)`` cross-covariance (px^2) of the ``(u_l, u_r)`` errors of two detections of
        one frame (:func:`frame_cross_cov` of their ``cov``, or of :meth:`predict` where a
        detection carries none, with this model's ``kappa``)."""
        blocks = []
        for det in (det_a, det_b):
            c = getattr(det, "cov", None)
            c = self.predict(det) if c is None else np.asarray(c, dtype=float)
            blocks.append(c[np.ix_((0, 2), (0, 2))])
        return frame_cross_cov(blocks[0], blocks[1], self.frame_corr)

    # --- fitting ---------------------------------------------------------------------------
    def fit_frame_correlation(self, detections_a: Sequence, detections_b: Sequence, true_a,
                              true_b) -> "PixelNoiseModel":
        """This model with ``frame_disparity_corr`` fitted on pairs of detections of the same
        frame (``detections_a[i]`` and ``detections_b[i]``, two landmarks; their exact
        projections ``true_a``, ``true_b`` ``(n, 4)``): the ``kappa`` in (-0.95, 0.95) that
        maximises the bivariate Gaussian likelihood of the two disparity errors under this
        model's predicted variances (the other terms held as they are). Needs 8 pairs."""
        from scipy.optimize import minimize_scalar

        da, db = list(detections_a), list(detections_b)
        ta, tb = np.asarray(true_a, dtype=float), np.asarray(true_b, dtype=float)
        n = len(da)
        if n < 8 or len(db) != n or ta.shape != (n, 4) or tb.shape != (n, 4) \
                or not (np.isfinite(ta).all() and np.isfinite(tb).all()):
            raise ValueError(f"need at least 8 pairs of detections and true pixels (n, 4) "
                             f"each, finite; got {n}, {len(db)}, {ta.shape}, {tb.shape}")
        z = []
        for dets, truth in ((da, ta), (db, tb)):
            px = np.array([[float(getattr(d, c)) for c in _COORDS] for d in dets])
            err = (px[:, 0] - px[:, 2]) - (truth[:, 0] - truth[:, 2])
            var = np.array([c[0, 0] + c[2, 2] - 2.0 * c[0, 2]
                            for c in (self.predict(d) for d in dets)])
            z.append(err / np.sqrt(np.maximum(var, 1e-12)))
        z1, z2 = z
        s11, s22, s12 = float(z1 @ z1), float(z2 @ z2), float(z1 @ z2)

        def nll(k):  # of the pairs' whitened disparity errors with correlation k
            return (0.5 * (s11 - 2.0 * k * s12 + s22) / (1.0 - k * k)
                    + 0.5 * n * math.log(1.0 - k * k))

        k = float(minimize_scalar(nll, bounds=(-0.95, 0.95), method="bounded").x)
        return replace(self, frame_disparity_corr=k)

    @classmethod
    def fit(cls, detections: Sequence, true_pixels, *, view_ids=None,
            camera: str = "", intrinsics=None) -> "PixelNoiseModel":
        """Fit to detections and the exact projections of their landmarks.

        Args:
            detections: ``n`` detections (objects with ``ul, vl, ur, vr``, the areas and
                the noise levels; e.g. :class:`localization.vision.Detection`).
            true_pixels: ``(n, 4)`` true ``(u_l, v_l, u_r, v_r)`` (e.g. ``scene.true_pixels``).
            view_ids: ``(n,)`` labels; detections with the same label are renders of the
                same landmark in the same view under different noise draws. Their spread
                fits the noise part and their mean error the systematic part. Without it,
                each detection is its own view: the whole error goes to the systematic part.
            camera: a name stored with the model.
            intrinsics: ``(f, o_u, o_v)`` (px) of the camera: fits the off-axis term
                (format 4; best with views whose landmarks lie across the whole image,
                e.g. ``sim.experiment.observation.collect_trajectory_errors``'s); None: none.
        """
        dets = list(detections)
        n = len(dets)
        truth = np.asarray(true_pixels, dtype=float)
        if n < 8 or truth.shape != (n, 4) or not np.all(np.isfinite(truth)):
            raise ValueError(f"need at least 8 detections and true_pixels of shape ({n}, 4), "
                             f"finite; got {n} and {truth.shape}")
        err = np.array([[float(getattr(d, c)) for c in _COORDS] for d in dets]) - truth
        ids = np.arange(n) if view_ids is None else np.asarray(view_ids)
        if ids.shape != (n,):
            raise ValueError(f"view_ids must have shape ({n},), got {ids.shape}")
        raw = [_features(d, math.nan, math.nan) for d in dets]
        sig = np.sqrt(np.array([f[1] for f in raw]))
        typical = float(np.nanmedian(sig)) if np.isfinite(sig).any() else 0.0
        weak = np.array([f[2] for f in raw])
        typical_core = 1.0 - float(np.nanmedian(weak)) if np.isfinite(weak).any() else 1.0
        r = np.array([f[0] for f in raw])
        s2 = np.where(np.isfinite(sig), sig, typical) ** 2
        weak = np.where(np.isfinite(weak), weak, 1.0 - typical_core)
        _, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
        gmean = np.stack([np.bincount(inverse, err[:, k]) / counts for k in range(4)], axis=1)
        resid = err - gmean[inverse]
        m = counts[inverse]
        rep = m > 1
        noise, sysc = np.zeros((4, 3)), np.zeros((4, 2))
        sys_y, sys_a = [], []  # per coordinate: per-view squared mean error, its columns
        for k, side in enumerate(_SIDE):
            rk, sk, wk = r[:, side], s2[:, side], weak[:, side]
            if rep.any():  # unbiased within-view variance, one term per detection
                y = resid[rep, k] ** 2 * (m[rep] / (m[rep] - 1.0))
                A = np.stack([1.0 / rk[rep], sk[rep] / rk[rep], wk[rep] / rk[rep]], axis=1)
                noise[k] = _nonneg_lstsq(A, y)
            # Per view: the squared mean error, less the noise that survives averaging.
            first = np.unique(inverse, return_index=True)[1]
            vn = (noise[k, 0] + noise[k, 1] * sk[first] + noise[k, 2] * wk[first]) / rk[first]
            sys_y.append(gmean[:, k] ** 2 - vn / counts)
            sys_a.append(np.stack([np.ones(len(first)), 1.0 / rk[first] ** 2], axis=1))
        offaxis = None
        if intrinsics is not None:
            # The off-axis variance k x^2 with the other terms, one k per axis (both images
            # see the landmark at nearly the same angle), then (c, e) again with k x^2 out.
            f, ou, ov = (float(v) for v in intrinsics)
            pix = np.array([[float(getattr(d, c)) for c in _COORDS] for d in dets])
            ang = (pix - (ou, ov, ou, ov)) / f
            am = np.stack([np.bincount(inverse, ang[:, k]) / counts for k in range(4)],
                          axis=1)  # per view: the mean angles of (u_l, v_l, u_r, v_r)
            x2 = am ** 2
            kk = [_nonneg_lstsq(np.column_stack([sys_a[k], x2[:, k]]), sys_y[k])[2]
                  for k in range(4)]
            offaxis = (0.5 * (kk[0] + kk[2]), 0.5 * (kk[1] + kk[3]))
            for k in range(4):
                sys_y[k] = sys_y[k] - offaxis[k % 2] * x2[:, k]
        for k in range(4):
            sysc[k] = _nonneg_lstsq(sys_a[k], sys_y[k])
        rho = []
        for i, j in ((0, 2), (1, 3)):
            gi, gj = gmean[:, i], gmean[:, j]
            den = math.sqrt(float(np.mean(gi * gi) * np.mean(gj * gj)))
            rho.append(float(np.clip(np.mean(gi * gj) / den, -1, 1)) if den > 0 else 0.0)
        # The disparity error per view, less the noise of both images that survives averaging.
        first = np.unique(inverse, return_index=True)[1]
        vn = sum((noise[k, 0] + noise[k, 1] * s2[first, side] + noise[k, 2] * weak[first, side])
                 / r[first, side] for k, side in ((0, 0), (2, 1)))
        rd = r[first].mean(axis=1)
        dd = np.bincount(inverse, np.array([float(x.ul) - float(x.ur) for x in dets])) / counts
        y = (gmean[:, 0] - gmean[:, 2]) ** 2 - vn / counts
        if offaxis is not None:  # the shared radial error's small part in the disparity
            y = y - offaxis[0] * (dd / f) ** 2
        disparity = _fit_disparity(rd, dd, y)
        edge = None
        if intrinsics is not None:
            # The edge term on top of the others (theirs fixed), per view at its mean position.
            rho2 = (0.5 * (am[:, 0] + am[:, 2])) ** 2 + (0.5 * (am[:, 1] + am[:, 3])) ** 2
            v0 = _disparity_columns(rd, dd, disparity[5]) @ np.asarray(disparity[:5])
            edge = _fit_edge(v0, rho2 ** 2, y)
        common = None
        if intrinsics is not None:
            # The mean's total error of every detection (noise and systematic together: what
            # predict gives), by the same Gaussian-likelihood reweighting as the disparity.
            xm = 0.5 * (ang[:, 0] + ang[:, 2])
            ym = (0.5 * (err[:, 0] + err[:, 2])) ** 2
            common = tuple(_fit_variance(_common_columns(r.mean(axis=1), xm), ym).tolist())
            if not any(common):
                common = None
        return cls(noise=noise, systematic=sysc, rho=tuple(rho), typical_noise=typical,
                   typical_core=typical_core, camera=camera, disparity=tuple(disparity),
                   offaxis=offaxis,
                   intrinsics=None if intrinsics is None else tuple(map(float, intrinsics)),
                   common=common, disparity_edge=edge)

    # --- files -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": _FORMAT, "camera": self.camera, "coords": list(_COORDS),
                "noise": [list(x) for x in self.noise],
                "systematic": [list(x) for x in self.systematic], "rho": list(self.rho),
                "typical_noise": self.typical_noise, "typical_core": self.typical_core,
                "disparity": None if self.disparity is None else list(self.disparity),
                "offaxis": None if self.offaxis is None else list(self.offaxis),
                "intrinsics": None if self.intrinsics is None else list(self.intrinsics),
                "common": None if self.common is None else list(self.common),
                "disparity_edge": self.disparity_edge,
                "frame_disparity_corr": self.frame_disparity_corr}

    @classmethod
    def from_dict(cls, d) -> "PixelNoiseModel":
        if not isinstance(d, dict) or d.get("format") not in _FORMATS:
            raise ValueError(f"not a pixel noise model (need format {' or '.join(_FORMATS)})")
        try:
            return cls(noise=d["noise"], systematic=d["systematic"], rho=d["rho"],
                       typical_noise=float(d["typical_noise"]),
                       typical_core=float(d["typical_core"]), camera=str(d.get("camera", "")),
                       disparity=d.get("disparity"), offaxis=d.get("offaxis"),
                       intrinsics=d.get("intrinsics"), common=d.get("common"),
                       disparity_edge=d.get("disparity_edge"),
                       frame_disparity_corr=d.get("frame_disparity_corr"))
        except KeyError as exc:
            raise ValueError(f"pixel noise model: missing field {exc}") from None

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path) -> "PixelNoiseModel":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"no pixel noise model at {path}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not JSON ({exc})") from None
        return cls.from_dict(d)
