"""A synthetic stereo sensor matched to a rendered camera: pixel errors, dropouts, their
correlation in time and the covariance the detector reports, fitted on rendered episodes.

The paper's synthetic sensor (``synthetic_noise="paper"``) adds ``N(0, sigma_u2)`` to every
pixel of every landmark the visibility rule (:func:`localization.visibility.visible`)
admits. The rendered camera differs in four ways, and ``synthetic_noise="camera"`` models
each of them (:class:`SyntheticNoiseModel`, shipped as ``assets/synthetic_noise/<preset>.json``
and fitted by ``stereo-soccer fit-noise --synthetic``):

* **error covariance by range and image position**: the rendered detector reports each
  detection's covariance from its blob (:class:`localization.pixelnoise.PixelNoiseModel`:
  radius, disparity, position off the axis, the common mode of the two images). The
  synthetic detection gets the same model's prediction for the blob it would have (radius
  ``f R / depth`` times a fitted ``area_scale``, the camera's typical image noise), and its
  error is drawn from that covariance with the disparity, bearing ``(u_l + u_r) / 2`` and
  ``v`` parts scaled by what the rendered errors showed against it in each range bin
  (``scale_d``, ``scale_m``, ``scale_v``). The reported ``Detection.cov`` is the prediction
  itself, unscaled, as the rendered detector would report it.
* **dropouts**: the rendered detector misses far landmarks and spheres cut by the image
  border (and occluded ones, which the synthetic sensor does not know about: they are in
  the rates). ``detect_prob`` is a table over range bins and the border clearance ``q`` (the
  distance of the projected centre to the nearest border of either image, in apparent
  sphere radii).
* **correlation in time**: the whitened errors of one landmark are a white part plus an
  AR(1) (``z = sqrt(1 - a) w + sqrt(a) s``, ``s_k = phi s_(k-1) + sqrt(1 - phi^2) n_k``,
  ``a = rho / phi``): the correlation at lag ``k`` is ``rho phi^(k-1)``, the form of
  :func:`sim.experiment.statistics.pixel_error_decay`. Dropouts are correlated in time too:
  a landmark is detected where ``Phi(g) < p`` with ``g`` an AR(1) of lag-1 correlation
  ``drop_rho`` (a Gaussian copula; the marginal rate stays ``p``).
* **the frame term** is not drawn (two landmarks' errors are independent here); the sensor
  reports ``frame_corr = 0``.

State: :class:`CameraPixelNoise` carries the AR(1) states per robot row and landmark; they
start afresh (a stationary draw) at the first step after :meth:`CameraPixelNoise.reset`.
Random stream: every step draws ``(n, L, 9)`` normals (4 white, 4 AR innovations and the
dropout's innovation per landmark) from the ``rng`` passed in, whatever is in view.

Worlds: the model is fitted in the plain world. In another world the plain model of the
camera is used with a warning (the robocup world's clutter occludes and confuses more). A
camera without a shipped model (a custom ``CameraModel``) falls back to ``"paper"`` with a
warning naming the command that fits one.

Fitting the model on rendered episodes and measuring it against the rendered sensor (which
run the env) are :mod:`sim.synthetic_fit`.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from localization.constants import SIGMA_U2_PAPER
from localization.pixelnoise import PixelNoiseModel, _common_columns, _disparity_columns

from ._assets import assets_dir

__all__ = ["NOISE_MODES", "SyntheticNoiseModel", "GaussianPixelNoise", "CameraPixelNoise", "synthetic_noise_path",
           "shipped_synthetic_model", "make_corruptor", "predict_cov", "border_clearance",
           "landmark_depth"]

#: Values of ``EnvConfig.synthetic_noise``.
NOISE_MODES = ("camera", "paper")
_FORMAT = "synthetic_noise/1"
#: Normals drawn per landmark and step by :class:`CameraPixelNoise`.
DRAWS_PER_LANDMARK = 9


def check_mode(mode) -> str:
    """``mode`` if it is one of :data:`NOISE_MODES`, else ValueError naming them."""
    if not isinstance(mode, str) or mode not in NOISE_MODES:
        raise ValueError(f"synthetic_noise must be one of {NOISE_MODES}, got {mode!r}")
    return mode


def synthetic_noise_path(preset: str) -> Path:
    """``assets/synthetic_noise/<preset>.json``: the shipped model of a camera preset."""
    if not isinstance(preset, str) or not preset or "/" in preset or preset.startswith("."):
        raise ValueError(f"preset must be a camera preset name, got {preset!r}")
    return assets_dir() / "synthetic_noise" / f"{preset}.json"


# ----------------------------------------------------------------------------- geometry
def landmark_depth(rig, uv) -> np.ndarray:
    """``(...,)`` depth (m) ``f b / d`` of exact projections ``uv (..., 4)`` (NaN where the
    disparity is not positive)."""
    uv = np.asarray(uv, dtype=float)
    d = uv[..., 0] - uv[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, rig.f * rig.baseline / d, np.nan)


def border_clearance(rig, uv, radius_px) -> np.ndarray:
    """``(...,)`` ``q``: the distance (px) of the projected centre ``uv (..., 4)`` to the
    nearest border of either image, in apparent sphere radii ``radius_px (...)`` (``q < 1``:
    the sphere is cut by the border)."""
    uv = np.asarray(uv, dtype=float)
    lo = uv + 0.5
    hi = np.array([rig.width, rig.height, rig.width, rig.height]) - 0.5 - uv
    dist = np.minimum(lo, hi).min(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return dist / np.asarray(radius_px, dtype=float)


def predict_cov(pm: PixelNoiseModel, uv, radius_px) -> np.ndarray:
    """``(..., 4, 4)`` :meth:`PixelNoiseModel.predict` of detections at ``uv (..., 4)`` whose
    blobs have radius ``radius_px (...)`` in both images and the model's typical image noise
    and core fraction, vectorised (equal to ``predict`` of such a detection)."""
    uv = np.asarray(uv, dtype=float)
    r = np.asarray(radius_px, dtype=float)[..., None]            # (..., 1)
    a = np.asarray(pm.noise)
    s2, weak = pm.typical_noise ** 2, 1.0 - pm.typical_core
    c = np.asarray(pm.systematic)
    var = (a[:, 0] + a[:, 1] * s2 + a[:, 2] * weak) / r + c[:, 0] + c[:, 1] / r ** 2
    ang = None
    if pm.intrinsics is not None:
        f, ou, ov = pm.intrinsics
        ang = (uv - np.array([ou, ov, ou, ov])) / f
    if pm.offaxis is not None:
        var = var + np.asarray(pm.offaxis)[[0, 1, 0, 1]] * ang ** 2
    cov = np.zeros(uv.shape[:-1] + (4, 4))
    for k in range(4):
        cov[..., k, k] = var[..., k]
    rr = r[..., 0]
    for k, (i, j) in enumerate(((0, 2), (1, 3))):
        vi = c[i, 0] + c[i, 1] / rr ** 2
        vj = c[j, 0] + c[j, 1] / rr ** 2
        bound = np.sqrt(vi * vj)
        if k == 0 and pm.disparity is not None:
            rho2 = 0.0
            if ang is not None:
                rho2 = (0.5 * (ang[..., 0] + ang[..., 2])) ** 2 \
                    + (0.5 * (ang[..., 1] + ang[..., 3])) ** 2
            vd = _disparity_columns(rr, uv[..., 0] - uv[..., 2], pm.disparity[5]) \
                @ np.asarray(pm.disparity[:5])
            if pm.disparity_edge is not None:
                vd = vd + pm.disparity_edge * np.square(rho2)
            cij = np.clip(0.5 * (vi + vj - vd), -bound, bound)
        else:
            cij = pm.rho[k] * bound
        if pm.offaxis is not None:
            cij = cij + pm.offaxis[k] * ang[..., i] * ang[..., j]
        cov[..., i, j] = cov[..., j, i] = cij
    if pm.common is not None:
        f, ou, _ = pm.intrinsics
        x = (0.5 * (uv[..., 0] + uv[..., 2]) - ou) / f
        vm = _common_columns(rr, x) @ np.asarray(pm.common)
        c00, c22, c02 = cov[..., 0, 0], cov[..., 2, 2], cov[..., 0, 2]
        vd = c00 + c22 - 2.0 * c02
        lim = 0.99 * np.sqrt(np.maximum(vm * vd, 0.0))
        half = np.clip(0.5 * (c00 - c22), -lim, lim)
        s, cc = vm + 0.25 * vd, vm - 0.25 * vd
        cov[..., 0, 0], cov[..., 2, 2] = s + half, s - half
        cov[..., 0, 2] = cov[..., 2, 0] = cc
    return cov


def _bin(values, edges) -> np.ndarray:
    """Bin index in ``[0, len(edges) - 2]`` of each value (clipped to the outer bins)."""
    idx = np.searchsorted(np.asarray(edges, dtype=float), np.asarray(values, dtype=float),
                          side="right") - 1
    return np.clip(idx, 0, len(edges) - 2)


def _ndtri(p):
    from scipy.special import ndtri
    return ndtri(p)


def _ndtr(x):
    from scipy.special import ndtr
    return ndtr(x)


# ----------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class SyntheticNoiseModel:
    """The fitted pixel-error and dropout model of one camera (module docstring).

    Attributes:
        camera: the camera preset it was fitted on.
        pixel_noise: the detector's per-detection model (predicts the reported ``cov``).
        range_edges: ``(B + 1,)`` range-bin edges (m; depth ``f b / d``); values beyond the
            outer edges use the outer bins.
        scale_d, scale_m, scale_v: ``(B,)`` rendered error second moment over the predicted
            variance, per range bin, of the disparity, of the bearing ``(u_l + u_r) / 2`` and
            of ``v_l``, ``v_r``.
        clearance_edges: ``(E + 1,)`` edges of the border clearance ``q`` (apparent radii).
        detect_prob: ``(B, E)`` probability that the detector reports a landmark the
            visibility rule admits.
        rho: lag-1 correlation of a landmark's whitened errors; ``phi``: its decay
            (``rho phi^(k-1)`` at lag ``k``, ``rho <= phi < 1``).
        drop_rho: lag-1 correlation of the dropout's latent AR(1).
        area_scale: rendered blob area over ``pi (f R / depth)^2`` (median).
        fitted_on: what it was fitted on (camera parameters, rig, counts, command).
    """

    camera: str
    pixel_noise: PixelNoiseModel
    range_edges: tuple
    scale_d: tuple
    scale_m: tuple
    scale_v: tuple
    clearance_edges: tuple
    detect_prob: tuple
    rho: float
    phi: float
    drop_rho: float
    area_scale: float = 1.0
    fitted_on: dict | None = None

    def __post_init__(self):
        if not isinstance(self.pixel_noise, PixelNoiseModel):
            raise ValueError("SyntheticNoiseModel.pixel_noise must be a PixelNoiseModel")
        edges = np.asarray(self.range_edges, dtype=float)
        if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
            raise ValueError(f"range_edges must increase, got {self.range_edges!r}")
        nb = len(edges) - 1
        for name in ("scale_d", "scale_m", "scale_v"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (nb,) or not np.all(np.isfinite(v)) or (v <= 0).any():
                raise ValueError(f"{name} must be {nb} numbers > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(v.tolist()))
        ce = np.asarray(self.clearance_edges, dtype=float)
        if ce.ndim != 1 or len(ce) < 2 or np.any(np.diff(ce) <= 0):
            raise ValueError(f"clearance_edges must increase, got {self.clearance_edges!r}")
        p = np.asarray(self.detect_prob, dtype=float)
        if p.shape != (nb, len(ce) - 1) or not np.all((p >= 0) & (p <= 1)):
            raise ValueError(f"detect_prob must be ({nb}, {len(ce) - 1}) probabilities, got "
                             f"shape {p.shape}")
        object.__setattr__(self, "range_edges", tuple(edges.tolist()))
        object.__setattr__(self, "clearance_edges", tuple(ce.tolist()))
        object.__setattr__(self, "detect_prob", tuple(map(tuple, p.tolist())))
        for name, lo in (("rho", 0.0), ("drop_rho", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v < 1):
                raise ValueError(f"{name} must be in [0, 1), got {v!r}")
        if not (isinstance(self.phi, (int, float)) and self.rho <= self.phi < 1):
            raise ValueError(f"phi must be in [rho, 1) = [{self.rho}, 1), got {self.phi!r}")
        if not (math.isfinite(self.area_scale) and self.area_scale > 0):
            raise ValueError(f"area_scale must be > 0, got {self.area_scale!r}")

    @property
    def ar_weight(self) -> float:
        """``a = rho / phi``: the AR(1) part's share of the whitened error's variance."""
        return 0.0 if self.phi == 0 else self.rho / self.phi

    def correlation(self, lag) -> np.ndarray:
        """The whitened errors' correlation at ``lag`` (steps, >= 1): ``rho phi^(lag-1)``."""
        lag = np.asarray(lag, dtype=float)
        return self.rho * self.phi ** (lag - 1.0)

    def radius_px(self, rig, depth, radius_m) -> np.ndarray:
        """Apparent blob radius (px) ``sqrt(area_scale) f R / depth``."""
        return math.sqrt(self.area_scale) * rig.f * np.asarray(radius_m) / np.asarray(depth)

    def probability(self, depth, clearance) -> np.ndarray:
        """``(...,)`` detection probability at ``depth`` (m) and border ``clearance``."""
        p = np.asarray(self.detect_prob)
        return p[_bin(depth, self.range_edges), _bin(clearance, self.clearance_edges)]

    def scale_matrix(self, depth) -> np.ndarray:
        """``(..., 4, 4)`` ``T``: the error drawn from the predicted covariance ``C`` is
        ``T L z`` (``L L^T = C``), so that the disparity's variance is ``scale_d`` times
        ``C``'s, the bearing's ``scale_m`` times and ``v``'s ``scale_v`` times."""
        b = _bin(np.where(np.isfinite(depth), depth, 1.0), self.range_edges)
        sd = np.sqrt(np.asarray(self.scale_d)[b])
        sm = np.sqrt(np.asarray(self.scale_m)[b])
        sv = np.sqrt(np.asarray(self.scale_v)[b])
        # (u_l, u_r) = M^-1 (m, d): m = (u_l + u_r) / 2, d = u_l - u_r.
        T = np.zeros(np.shape(depth) + (4, 4))
        # T_u = M^-1 diag(sm, sd) M with M = [[.5, .5], [1, -1]], M^-1 = [[1, .5], [1, -.5]].
        T[..., 0, 0] = 0.5 * sm + 0.5 * sd
        T[..., 0, 2] = 0.5 * sm - 0.5 * sd
        T[..., 2, 0] = 0.5 * sm - 0.5 * sd
        T[..., 2, 2] = 0.5 * sm + 0.5 * sd
        T[..., 1, 1] = T[..., 3, 3] = sv
        return T

    def error_cov(self, rig, uv, radius_m) -> np.ndarray:
        """``(..., 4, 4)`` the covariance of the drawn errors at exact ``uv (..., 4)`` of
        spheres of radius ``radius_m (...)``: ``T C T^T`` (:meth:`scale_matrix`)."""
        depth = landmark_depth(rig, uv)
        C = predict_cov(self.pixel_noise, uv, self.radius_px(rig, depth, radius_m))
        T = self.scale_matrix(depth)
        return T @ C @ np.swapaxes(T, -1, -2)

    # --- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": _FORMAT, "camera": self.camera,
                "pixel_noise": self.pixel_noise.to_dict(),
                "range_edges": list(self.range_edges), "scale_d": list(self.scale_d),
                "scale_m": list(self.scale_m), "scale_v": list(self.scale_v),
                "clearance_edges": list(self.clearance_edges),
                "detect_prob": [list(r) for r in self.detect_prob],
                "rho": self.rho, "phi": self.phi, "drop_rho": self.drop_rho,
                "area_scale": self.area_scale, "fitted_on": self.fitted_on}

    @classmethod
    def from_dict(cls, d) -> "SyntheticNoiseModel":
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            raise ValueError(f"not a synthetic noise model (need format {_FORMAT})")
        try:
            return cls(camera=str(d["camera"]),
                       pixel_noise=PixelNoiseModel.from_dict(d["pixel_noise"]),
                       range_edges=d["range_edges"], scale_d=d["scale_d"],
                       scale_m=d["scale_m"], scale_v=d["scale_v"],
                       clearance_edges=d["clearance_edges"], detect_prob=d["detect_prob"],
                       rho=float(d["rho"]), phi=float(d["phi"]),
                       drop_rho=float(d["drop_rho"]), area_scale=float(d["area_scale"]),
                       fitted_on=d.get("fitted_on"))
        except KeyError as exc:
            raise ValueError(f"synthetic noise model: missing field {exc}") from None

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path) -> "SyntheticNoiseModel":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"no synthetic noise model at {path}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not JSON ({exc})") from None
        return cls.from_dict(d)


def shipped_synthetic_model(preset) -> SyntheticNoiseModel | None:
    """The shipped model of a camera preset (a name or a ``CameraModel`` of that name), or
    None where none is shipped."""
    name = getattr(preset, "name", preset)
    if not isinstance(name, str):
        return None
    path = synthetic_noise_path(name)
    return SyntheticNoiseModel.load(path) if path.is_file() else None


# ----------------------------------------------------------------------------- the corruptor
def check_variance(name, v) -> float:
    """``v`` as a float if it is a finite variance >= 0, else ValueError naming ``name``."""
    if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite variance >= 0, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class GaussianPixelNoise:
    """Corruptor: independent ``N(0, sigma_u2)`` on each of ``u_l, v_l, u_r, v_r`` (the
    paper's pixel-noise model, ``sigma_u2`` in px^2)."""

    sigma_u2: float = SIGMA_U2_PAPER

    def __post_init__(self):
        object.__setattr__(self, "sigma_u2", check_variance("sigma_u2", self.sigma_u2))

    def __call__(self, uv: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``uv (..., 4)`` plus noise; draws ``uv.shape`` normals whatever ``uv`` holds."""
        return uv + math.sqrt(self.sigma_u2) * rng.standard_normal(np.shape(uv))


class CameraPixelNoise:
    """The ``"camera"`` corruptor of :class:`sim.sensors.SyntheticStereoSensor`: draws the
    errors, dropouts and reported covariances of :class:`SyntheticNoiseModel` with its AR(1)
    states carried per robot row and landmark between calls (module docstring).

    Args:
        model: the fitted model.
        rig: the stereo rig (the same as the sensor's).
        radii: ``(L,)`` the landmarks' sphere radii (m).
    """

    def __init__(self, model: SyntheticNoiseModel, rig, radii):
        if not isinstance(model, SyntheticNoiseModel):
            raise ValueError(f"model must be a SyntheticNoiseModel, got {type(model).__name__}")
        self.model = model
        self.rig = rig
        self.radii = np.asarray(radii, dtype=float)
        self._s = None        # (N, L, 4) AR(1) states of the whitened errors
        self._g = None        # (N, L) the dropouts' latent AR(1)
        self._started = None  # (N,) bool: the row has a state to carry

    def reset(self, rows=None, n_rows: int | None = None) -> None:
        """Start afresh: every row (``rows=None``), or rows ``rows`` of ``n_rows``."""
        if rows is None:
            self._s = self._g = self._started = None
            return
        self._ensure(int(n_rows) if n_rows is not None else int(np.max(rows)) + 1)
        self._started[np.asarray(rows)] = False

    def _ensure(self, n: int) -> None:
        L = len(self.radii)
        if self._started is None:
            self._s, self._g = np.zeros((n, L, 4)), np.zeros((n, L))
            self._started = np.zeros(n, bool)
        elif len(self._started) < n:
            k = n - len(self._started)
            self._s = np.concatenate([self._s, np.zeros((k, L, 4))])
            self._g = np.concatenate([self._g, np.zeros((k, L))])
            self._started = np.concatenate([self._started, np.zeros(k, bool)])

    def draw(self, true, seen, rng: np.random.Generator, rows=None):
        """One step of robots ``rows`` (None: rows ``0..n-1``).

        Args:
            true: ``(n, L, 4)`` exact projections; seen: ``(n, L)`` the visibility rule.
            rng: draws ``(n, L, 9)`` normals, whatever is in view.
        Returns:
            ``(measured (n, L, 4), cov (n, L, 4, 4))``: NaN where unseen or dropped; ``cov``
            the covariance the rendered detector would report.
        """
        m = self.model
        true = np.asarray(true, dtype=float)
        n, L = true.shape[:2]
        rows = np.arange(n) if rows is None else np.asarray(rows)
        self._ensure(int(rows.max()) + 1 if len(rows) else 0)
        z = rng.standard_normal((n, L, DRAWS_PER_LANDMARK))
        started = self._started[rows][:, None, None]
        s_prev, g_prev = self._s[rows], self._g[rows]
        s = np.where(started, m.phi * s_prev + math.sqrt(1 - m.phi ** 2) * z[..., 4:8],
                     z[..., 4:8])
        g = np.where(started[..., 0], m.drop_rho * g_prev
                     + math.sqrt(1 - m.drop_rho ** 2) * z[..., 8], z[..., 8])
        self._s[rows], self._g[rows] = s, g
        self._started[rows] = True
        a = m.ar_weight
        white = math.sqrt(1.0 - a) * z[..., :4] + math.sqrt(a) * s         # (n, L, 4)

        # Covariances, errors and dropouts of the seen entries only (the draws above are
        # the same whatever is seen).
        seen = np.asarray(seen, dtype=bool)
        tv = true[seen]                                                    # (k, 4)
        depth = landmark_depth(self.rig, tv)
        radius = m.radius_px(self.rig, depth, np.broadcast_to(self.radii, seen.shape)[seen])
        C = predict_cov(m.pixel_noise, tv, radius)
        chol = np.linalg.cholesky(C + 1e-12 * np.eye(4))
        err = (m.scale_matrix(depth) @ (chol @ white[seen][..., None]))[..., 0]
        p = m.probability(depth, border_clearance(self.rig, tv, radius))
        keep = _ndtr(g[seen]) < p
        measured = np.full(true.shape, np.nan)
        cov = np.full(true.shape + (4,), np.nan)
        rows_k, cols_k = np.nonzero(seen)
        measured[rows_k[keep], cols_k[keep]] = tv[keep] + err[keep]
        cov[rows_k[keep], cols_k[keep]] = C[keep]
        return measured, cov

    def __call__(self, uv, rng):
        raise TypeError("CameraPixelNoise needs the visibility mask: use draw(true, seen, rng)")


def make_corruptor(mode: str, scene_config, rig=None, sigma_u2: float | None = None):
    """The pixel-noise corruptor of ``synthetic_noise=mode`` for a scene config: ``"paper"``
    -> :class:`sim.sensors.GaussianPixelNoise` ``(sigma_u2)``; ``"camera"`` ->
    :class:`CameraPixelNoise` of the model shipped for the config's camera (module
    docstring: another world uses the plain model with a warning; a camera without a model
    falls back to ``"paper"`` with a warning)."""
    check_mode(mode)
    s2 = SIGMA_U2_PAPER if sigma_u2 is None else sigma_u2
    if mode == "paper":
        return GaussianPixelNoise(s2)
    camera = scene_config.camera
    name = getattr(camera, "name", str(camera))
    model = shipped_synthetic_model(camera)
    if model is None:
        have = sorted(p.stem for p in (assets_dir() / "synthetic_noise").glob("*.json"))
        warnings.warn(f"synthetic_noise='camera': no synthetic noise model shipped for camera "
                      f"{name!r} (have {have}; fit one with stereo-soccer fit-noise "
                      f"--synthetic --preset {name}); using 'paper' (sigma_u2 {s2} px^2)",
                      UserWarning, stacklevel=3)
        return GaussianPixelNoise(s2)
    world = getattr(scene_config, "world", "plain")
    if world != "plain":
        warnings.warn(f"synthetic_noise='camera': the model of camera {name!r} was fitted in "
                      f"the plain world; using it in world {world!r} (its clutter occludes "
                      "and confuses more than the model knows)", UserWarning, stacklevel=3)
    rig = scene_config.make_rig() if rig is None else rig
    return CameraPixelNoise(model, rig, [lm.radius for lm in scene_config.landmarks])
