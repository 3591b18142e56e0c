"""The global fix of one observation: every single- and two-landmark estimate, and the choice.

Candidates (two vectorised estimator calls):

* every detected landmark alone, with the measured heading:
  :func:`localization.single_landmark_pose` (paper eqs. 2-4), method ``"single"``;
* every pair of detected landmarks: :func:`localization.two_landmark_pose` (eqs. 5-7),
  method ``"two"``.

**Choice** (:func:`best_fix`). Of the *valid* candidates, the one with the smallest trace of
its position covariance (the top-left 2x2 block: the estimate's own predicted mean squared
position error) wins; on a tie a pair beats a single landmark. Choosing by the predicted,
not the actual, error needs no ground truth and barely biases the chosen estimate's NEES,
since the covariance depends on the measurements only smoothly. With no valid candidate the
method is ``"none"`` and mean/cov are NaN.

This is the one implementation of that choice: ``localization.pipeline`` (the per-step
estimate) and :class:`localization.ekf.EKFTracker` (initialisation and re-initialisation)
both call :func:`global_fix`.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .estimate import PoseEstimate
from .geometry import pose_residual
from .pixelnoise import frame_cross_cov
from .propagation import gauss_hermite, unscented
from .rig import StereoRig
from .single import single_landmark_pose
from .two import two_landmark_pose

#: The snapshot estimators: one landmark + heading (eqs. 2-4), two landmarks (eqs. 5-7).
LANDMARK_METHODS = ("single", "two")
#: What a fix can be: an estimator, or ``"none"`` (no fix).
METHODS = LANDMARK_METHODS + ("none",)


@dataclass(frozen=True)
class Fix:
    """One global pose estimate.

    Attributes:
        mean: ``(3,)`` estimated ``[x, y, theta]``, NaN when ``method == "none"``.
        cov: ``(3, 3)`` its covariance (from the propagation asked for), NaN when
            ``method == "none"``.
        method: ``"single"``, ``"two"`` or ``"none"`` (``localization.pipeline`` also labels an EKF
            track ``"track"``).
        landmarks: names of the landmarks the estimate used (empty for ``"none"``).
    """

    mean: np.ndarray
    cov: np.ndarray
    method: str
    landmarks: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        return self.method != "none"

    @property
    def position_sigma(self) -> float:
        """``sqrt(trace Sigma_p)`` (m): the RMS position error the estimate predicts."""
        return math.sqrt(self.cov[0, 0] + self.cov[1, 1]) if self.valid else math.nan

    @staticmethod
    def none() -> "Fix":
        return Fix(np.full(3, np.nan), np.full((3, 3), np.nan), "none", ())


def detection_pixels(det) -> tuple[float, float]:
    """``(u_l, u_r)`` from a Detection-like object (``.ul``, ``.ur``) or a ``(u_l, u_r)`` pair."""
    if hasattr(det, "ul") and hasattr(det, "ur"):
        return float(det.ul), float(det.ur)
    ul, ur = det
    return float(ul), float(ur)


#: How a global fix's covariance is computed (:func:`fix_candidates`).
PROPAGATIONS = ("first_order", "unscented", "gauss_hermite")
#: Which pixel noise the estimators assume (:func:`fix_candidates`): ``"detection"``, each
#: detection's own ``Detection.cov`` (``sigma_u2`` where a detection has none), or
#: ``"constant"``, the paper's one ``sigma_u2`` for every pixel.
PIXEL_NOISE = ("detection", "constant")


def check_frame_corr(frame_corr) -> float:
    """``frame_corr`` as a float; ValueError unless it is a correlation in [-1, 1]."""
    if isinstance(frame_corr, bool) or not (isinstance(frame_corr, (int, float))
                                            and -1.0 <= frame_corr <= 1.0):
        raise ValueError(f"frame_corr must be a correlation in [-1, 1], got {frame_corr!r}")
    return float(frame_corr)


def detection_pixel_cov(det, sigma_u2: float, pixel_noise: str = "detection"):
    """The ``(2, 2)`` covariance (px^2) of a detection's ``(u_l, u_r)`` the estimators assume:
    the ``(u_l, u_r)`` block of its ``cov`` (``(4, 4)`` over ``(u_l, v_l, u_r, v_r)``) with
    ``pixel_noise="detection"``, else (or without a ``cov``) ``sigma_u2 I``; and whether it
    came from the detection."""
    cov = getattr(det, "cov", None) if pixel_noise == "detection" else None
    if cov is None:
        return float(sigma_u2) * np.eye(2), False
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (4, 4):
        raise ValueError(f"a detection's cov must be (4, 4) over (u_l, v_l, u_r, v_r), got "
                         f"shape {cov.shape}")
    return cov[np.ix_((0, 2), (0, 2))], True
#: Gauss-Hermite nodes per noisy input of ``"gauss_hermite"``: 125 points for one landmark
#: and the heading, 625 for a pair. 3 nodes are enough for the single-landmark pose at the
#: Fig. 3 heading noise, but in a seeded env rollout the two-landmark candidates' 3-D gate
#: coverage was ~0.90 with 3 nodes, ~0.94 with 5 and ~0.95 with 3000 Monte Carlo samples.
FIX_NODES = 5


def _estimate(estimator, propagation, *args, **kwargs) -> PoseEstimate:
    """``estimator(*args, **kwargs)`` with its covariance from ``propagation``.

    ``"first_order"``: the estimator's own ``J Sigma_i J^T`` (the paper's). Otherwise the
    estimator's own mean, and the second moment of the pose about it under the rule's
    points: their covariance plus the outer product of their mean's offset (the estimate's
    bias). ``"gauss_hermite"`` (:func:`localization.propagation.gauss_hermite`,
    :data:`FIX_NODES` nodes per input, cross points included) keeps the mixed second-order terms the first-order
    covariance drops: the range x heading product of the single-landmark pose, which lands
    in the direction where its 3x3 is nearly singular (at 1 m the full-pose NEES mean is
    ~19 first-order, ~16 unscented, ~2.7 Gauss-Hermite and Monte Carlo), and the same for
    the near-singular 3x3 of the two-landmark pose. ``"unscented"`` perturbs one input at a
    time and misses those terms; where a sigma point is invalid (an input near the rig's
    minimum disparity) its first-order covariance is kept.
    """
    first = estimator(*args, **kwargs)
    if propagation == "first_order":
        return first
    if propagation == "unscented":
        est = unscented(estimator, *args, **kwargs)
    else:
        est = gauss_hermite(estimator, *args, n_nodes=FIX_NODES, **kwargs)
    d = pose_residual(est.mean, first.mean)
    second = est.cov + d[..., :, None] * d[..., None, :]
    second = 0.5 * (second + np.swapaxes(second, -1, -2))  # exactly symmetric
    cov = np.where((est.valid & first.valid)[..., None, None], second, first.cov)
    return PoseEstimate(first.mean, cov, first.valid)


def fix_candidates(rig: StereoRig, detections: Mapping, landmarks_xy: Mapping, heading, pan,
                   *, sigma_u2: float, sigma_theta2: float, sigma_pan2: float = 0.0,
                   propagation: str = "first_order",
                   pixel_noise: str = "detection", frame_corr: float = 0.0) -> list[Fix]:
    """All valid single-landmark and pair estimates of one observation (in no set order).

    Args:
        rig: the stereo rig.
        detections: landmark name -> Detection (``.ul``, ``.ur``) or ``(u_l, u_r)`` pair.
        landmarks_xy: landmark name -> world position (only x, y are used).
        heading: measured absolute heading (rad), or None (then no single-landmark fixes).
        pan: head pan (rad); sigma_u2 (px^2), sigma_theta2 (rad^2), sigma_pan2 (rad^2): the
            noise the estimators assume.
        propagation: how each candidate's covariance is computed: ``"first_order"`` (the
            paper's ``J Sigma_i J^T``), ``"unscented"`` or ``"gauss_hermite"`` (see
            :func:`_estimate`); each propagates the full pixel covariance.
        pixel_noise: ``"detection"`` (default): each detection's own ``(u_l, u_r)``
            covariance (``Detection.cov``, :func:`detection_pixel_cov`), ``sigma_u2 I``
            for a detection without one; ``"constant"``: ``sigma_u2`` for every pixel.
        frame_corr: with the detections' own covariances, the correlation of two landmarks'
            disparity errors in one frame (the noise model's frame term,
            :attr:`localization.pixelnoise.PixelNoiseModel.frame_corr`): the pairs' cross-
            covariance :func:`localization.pixelnoise.frame_cross_cov`; 0: independent.

    Raises ValueError for a detection of a landmark not in ``landmarks_xy``, an unknown
    propagation or pixel_noise, a frame_corr outside [-1, 1].
    """
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if pixel_noise not in PIXEL_NOISE:
        raise ValueError(f"pixel_noise must be one of {PIXEL_NOISE}, got {pixel_noise!r}")
    frame_corr = check_frame_corr(frame_corr)
    names = list(detections)
    unknown = [n for n in names if n not in landmarks_xy]
    if unknown:
        raise ValueError(f"detections: unknown landmark(s) {unknown}; known: "
                         f"{sorted(landmarks_xy)}")
    if not names:
        return []
    px = np.array([detection_pixels(detections[n]) for n in names])  # (k, 2)
    xy = np.array([np.asarray(landmarks_xy[n], dtype=float)[:2] for n in names])
    pcs = [detection_pixel_cov(detections[n], sigma_u2, pixel_noise) for n in names]
    pc = np.array([c for c, _ in pcs])                                 # (k, 2, 2)
    own = any(mine for _, mine in pcs)  # none of its own: sigma_u2, exactly as the paper
    out = []
    if heading is not None:
        noise = {"pixel_cov": pc} if own else {"sigma_u2": sigma_u2}
        single = _estimate(single_landmark_pose, propagation, rig, px[:, 0], px[:, 1], heading,
                           xy, **noise, sigma_theta2=sigma_theta2, pan=pan,
                           sigma_pan2=sigma_pan2)
        out += [Fix(single.mean[k], single.cov[k], "single", (names[k],))
                for k in np.flatnonzero(single.valid)]
    if len(names) >= 2:
        i, j = np.triu_indices(len(names), k=1)
        noise = ({"pixel_cov1": pc[i], "pixel_cov2": pc[j]} if own
                 else {"sigma_u2": sigma_u2})
        if own and frame_corr != 0:
            noise["pixel_cov12"] = frame_cross_cov(pc[i], pc[j], frame_corr)
        two = _estimate(two_landmark_pose, propagation, rig, px[i, 0], px[i, 1], px[j, 0],
                        px[j, 1], xy[i], xy[j], **noise, pan=pan, sigma_pan2=sigma_pan2)
        out += [Fix(two.mean[k], two.cov[k], "two", (names[i[k]], names[j[k]]))
                for k in np.flatnonzero(two.valid)]
    return out


def best_fix(candidates) -> Fix:
    """The candidate with the smallest finite position-covariance trace, pairs winning
    ties; :meth:`Fix.none` when there is none."""
    best, best_key = None, None
    for c in candidates:
        key = (c.cov[0, 0] + c.cov[1, 1], c.method != "two")
        if not (c.valid and np.isfinite(key[0])):
            continue
        if best_key is None or key < best_key:
            best, best_key = c, key
    return Fix.none() if best is None else best


def global_fix(rig: StereoRig, detections: Mapping, landmarks_xy: Mapping, heading, pan, *,
               sigma_u2: float, sigma_theta2: float, sigma_pan2: float = 0.0,
               propagation: str = "first_order", pixel_noise: str = "detection",
               frame_corr: float = 0.0) -> Fix:
    """:func:`best_fix` of :func:`fix_candidates` (same arguments)."""
    return best_fix(fix_candidates(rig, detections, landmarks_xy, heading, pan,
                                   sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                                   sigma_pan2=sigma_pan2, propagation=propagation,
                                   pixel_noise=pixel_noise, frame_corr=frame_corr))


#: ``METHODS[code]`` is the method of a :func:`global_fix_batch` code.
METHOD_CODES = {name: code for code, name in enumerate(METHODS)}


def global_fix_batch(rig: StereoRig, pixels, landmarks_xy, heading, pan, *, sigma_u2: float,
                     sigma_theta2: float, sigma_pan2: float = 0.0, pixel_cov=None):
    """:func:`global_fix` of ``N`` observations at once, with the same rule and candidates.

    The single-landmark candidates (of the ``N x L`` observation-landmark slots) are one
    vectorised :func:`~localization.single_landmark_pose` call and the pairs (of the
    ``N x P`` slots, ``P = L(L-1)/2`` in ``numpy.triu_indices`` order) one
    :func:`~localization.two_landmark_pose` call, each over the detected slots only; the
    choice is :func:`best_fix`'s (smallest finite position-covariance trace, pairs winning
    ties, then the first candidate in :func:`fix_candidates`' order).

    Args:
        rig: the stereo rig.
        pixels: ``(N, L, 4)`` ``[u_l, v_l, u_r, v_r]`` of each landmark (only ``u_l``,
            ``u_r`` are used), NaN where the landmark is not detected (a row with any NaN
            counts as not detected, like a missing entry in ``global_fix``'s detections).
        landmarks_xy: ``(L, 2)`` (or ``(L, 3)``: only x, y are used) world positions, in the
            order of ``pixels``' second axis.
        heading: ``(N,)`` measured headings (rad), or None (then no single-landmark fixes).
        pan: ``(N,)`` head pans (rad) (a scalar broadcasts).
        sigma_u2, sigma_theta2, sigma_pan2: as for :func:`global_fix`.
        pixel_cov: ``(N, L, 2, 2)`` each detection's own ``(u_l, u_r)`` covariance (px^2),
            used in place of ``sigma_u2 I`` (``pixel_noise="detection"``; finite where
            detected), or None (default): ``sigma_u2`` for every pixel.

    Returns:
        ``(mean (N, 3), cov (N, 3, 3), method (N,) int8, landmarks (N, 2) int)``: ``method``
        indexes :data:`METHODS` (:data:`METHOD_CODES`), mean/cov are NaN for ``"none"``;
        ``landmarks`` holds the indices into ``landmarks_xy`` of the landmarks used, ``-1``
        where unused (``(k, -1)`` for a single landmark, ``(i, j)`` with ``i < j`` for a pair).
    """
    px = np.asarray(pixels, dtype=float)
    if px.ndim != 3 or px.shape[2] != 4:
        raise ValueError(f"pixels must have shape (N, L, 4) [u_l, v_l, u_r, v_r], got "
                         f"{px.shape}")
    n, n_lm = px.shape[:2]
    lm = np.asarray(landmarks_xy, dtype=float)
    if lm.ndim != 2 or lm.shape[0] != n_lm or lm.shape[1] not in (2, 3):
        raise ValueError(f"landmarks_xy must have shape ({n_lm}, 2) to match pixels "
                         f"{px.shape}, got {lm.shape}")
    lm = lm[:, :2]
    pan = np.broadcast_to(np.asarray(pan, dtype=float), (n,))
    # (N, L); column by column: numpy reduces a short last axis about 10x slower
    seen = ~(np.isnan(px[..., 0]) | np.isnan(px[..., 1]) | np.isnan(px[..., 2])
             | np.isnan(px[..., 3]))
    if np.isinf(px).any():
        raise ValueError("pixels must be finite where detected (NaN marks 'not detected')")
    ul, ur = px[..., 0], px[..., 2]
    # Candidates in best_fix's tie order: pairs (in fix_candidates' order), then singles.
    # Only detected ones are computed, as one flat batch per estimator: the rest could
    # never be valid, and most observations of a batch see few landmarks.
    i, j = np.triu_indices(n_lm, k=1)
    used = [np.stack([i, j], axis=1)]                              # (C, 2) per column
    rows, cols, ests = [], [], []
    r, c = np.nonzero(seen[:, i] & seen[:, j])                     # (M,) rows, pair columns
    if len(r):
        a, b = i[c], j[c]
        noise = ({"sigma_u2": sigma_u2} if pixel_cov is None else
                 {"pixel_cov1": pixel_cov[r, a], "pixel_cov2": pixel_cov[r, b]})
        ests.append(two_landmark_pose(rig, ul[r, a], ur[r, a], ul[r, b], ur[r, b], lm[a],
                                      lm[b], pan=pan[r], sigma_pan2=sigma_pan2, **noise))
        rows.append(r), cols.append(c)
    if heading is not None:
        heading = np.broadcast_to(np.asarray(heading, dtype=float), (n,))
        used.append(np.stack([np.arange(n_lm), np.full(n_lm, -1)], axis=1))
        r, k = np.nonzero(seen)
        if len(r):
            noise = ({"sigma_u2": sigma_u2} if pixel_cov is None
                     else {"pixel_cov": pixel_cov[r, k]})
            ests.append(single_landmark_pose(rig, ul[r, k], ur[r, k], heading[r], lm[k],
                                             sigma_theta2=sigma_theta2, pan=pan[r],
                                             sigma_pan2=sigma_pan2, **noise))
            rows.append(r), cols.append(len(i) + k)
    used = np.concatenate(used)                                    # (C, 2)
    if not ests:
        return (np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan),
                np.full(n, METHOD_CODES["none"], np.int8), np.full((n, 2), -1))
    # Flat candidates, and a NaN sentinel at index M for the rows without any.
    mean = np.concatenate([e.mean for e in ests] + [np.full((1, 3), np.nan)])
    cov = np.concatenate([e.cov for e in ests] + [np.full((1, 3, 3), np.nan)])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    with np.errstate(invalid="ignore"):
        tr = cov[:-1, 0, 0] + cov[:-1, 1, 1]
    ok = np.concatenate([e.valid for e in ests]) & np.isfinite(tr)
    trace = np.full((n, len(used)), np.inf)                        # (N, C); inf: no candidate
    trace[rows[ok], cols[ok]] = tr[ok]
    where = np.full((n, len(used)), len(rows))                     # (N, C) -> flat candidate
    where[rows, cols] = np.arange(len(rows))
    best = np.argmin(trace, axis=1)                                # first of the smallest
    at = np.arange(n), best
    found = trace[at] < np.inf
    pick = np.where(found, where[at], len(rows))
    col_method = np.where(np.arange(len(used)) < len(i), METHOD_CODES["two"],
                          METHOD_CODES["single"])
    method = np.where(found, col_method[best], METHOD_CODES["none"]).astype(np.int8)
    landmarks = np.where(found[:, None], used[best], -1)
    out_mean, out_cov = mean[pick], cov[pick]
    return out_mean, out_cov, method, landmarks


@dataclass(frozen=True)
class FixBatch:
    """``N`` global fixes: the batched :class:`Fix` (what :func:`global_fix_batch` returns).

    Attributes:
        mean: ``(N, 3)``, NaN where the method is ``"none"``.
        cov: ``(N, 3, 3)``, NaN where the method is ``"none"``.
        method: ``(N,)`` int8 codes into :data:`METHODS`.
        landmarks: ``(N, 2)`` indices into ``names`` of the landmarks used, ``-1`` unused.
        names: the landmark names, in the order of the indices.
    """

    mean: np.ndarray
    cov: np.ndarray
    method: np.ndarray
    landmarks: np.ndarray
    names: tuple[str, ...] = ()

    @property
    def valid(self) -> np.ndarray:
        """``(N,)`` bool: a fix exists."""
        return self.method != METHOD_CODES["none"]

    @property
    def position_sigma(self) -> np.ndarray:
        """``(N,)`` ``sqrt(trace Sigma_p)`` (m), NaN where none."""
        return np.sqrt(self.cov[:, 0, 0] + self.cov[:, 1, 1])

    def __len__(self) -> int:
        return len(self.method)

    def fix(self, k: int) -> Fix:
        """Observation ``k``'s :class:`Fix` (landmark names from :attr:`names`)."""
        if not self.valid[k]:
            return Fix.none()
        used = tuple(self.names[i] for i in self.landmarks[k] if i >= 0)
        return Fix(self.mean[k].copy(), self.cov[k].copy(), METHODS[self.method[k]], used)
