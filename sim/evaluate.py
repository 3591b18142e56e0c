"""A scorecard for any landmark detector: fixed, versioned views in, the testbed's verdict out.

Protocol (``views-v1``):

* :func:`make_views` draws a seeded view set, stratified by the target landmark's range
  (bins :data:`RANGE_BINS`, m, horizontal distance from the stereo centre), its bearing in
  the image (three strata across the field of view) and the motion during the exposure
  (static, moving, fast pan), plus hard cases on purpose: a landmark at the image border,
  one partly hidden behind another landmark's pole (the robot stands off the field, on the
  line through two landmarks), pure-noise frames (uniform random images) and blank frames
  (renders with no landmark in view). ``ViewSpec.version`` is ``views-v1+<hash of the
  generator's parameters>``: same version and seed give the same views and images.
* A detector is any callable ``detect(left, right) -> Mapping[name, Detection-like]`` with at
  least ``ul, vl, ur, vr`` (attributes or keys; ideal pinhole pixels, i.e. undistorted as
  :func:`localization.vision.detect_landmarks` gives with ``rig=``) and optionally ``cov``,
  the ``(4, 4)`` px^2 covariance of ``(u_l, v_l, u_r, v_r)``.
* Ground truth is the scene's: ``true_pixels`` (ideal pinhole projection of each sphere
  centre) and MuJoCo's segmentation, which gives each landmark's *visible fraction* (its
  segmented pixels over the area of its unoccluded, unclipped silhouette).
* A detection named A is *correct* when A is visible and the detection lies within
  ``max(3 px, A's image radius)`` of A's true pixels in both images; a *wrong assignment*
  when it is not at A but at another visible landmark; otherwise *false*. Recall counts
  landmarks visible at least ``min_visible`` (default 0.9) in both images.
* Downstream, each view's detections (by the names the detector gave) go to
  :func:`localization.single_landmark_pose` (true heading + N(0, 3.5 deg^2) noise) and
  :func:`localization.two_landmark_pose`, with ``sigma_u2`` the paper's 0.9 px^2 or the
  card's measured spread (``downstream_sigma_u2="measured"``).
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from localization import single_landmark_pose, two_landmark_pose
from localization.geometry import angle_residual, world_to_robot

VERSION = "views-v1"
RANGE_BINS = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
WORLDS = ("plain", "robocup")  # robocup: views-v1 poses among its clutter at home poses;
# the cluttered-world protocol (random robots, ball, lighting) is sim.clutter_eval
KINDS = ("normal", "border", "occluded", "blank", "noise")
MOTIONS = ("static", "moving", "fast_pan")
PAPER_SIGMA_U2 = 0.9
HEADING_SIGMA_DEG = 3.5  # the paper's Fig. 3 (12.25 deg^2)
CHI2_95 = {2: 5.991, 3: 7.815}
_COORDS = {"ul": 0, "vl": 1, "ur": 2, "vr": 3}


@dataclass(frozen=True)
class ViewSpec:
    """The view generator's parameters; any change changes :attr:`version`.

    Fractions are of the whole set; the rest are normal views. Speeds are magnitudes (their
    signs are drawn): ``moving = (v_x, 0, omega, 0)``, ``fast_pan = (0, 0, 0, pan_rate)``.
    """

    range_bins: tuple[float, ...] = RANGE_BINS
    min_range: float = 0.2
    bearing_strata: int = 3
    bearing_span: float = 0.45  # of the horizontal field of view, each side
    motion_mix: tuple[int, int, int] = (5, 3, 2)  # static, moving, fast_pan out of 10
    v_x: float = 0.3
    omega: float = 1.0
    pan_rate: float = 4.0
    border_fraction: float = 0.10
    occluded_fraction: float = 0.08
    blank_fraction: float = 0.05
    noise_fraction: float = 0.05

    @property
    def version(self) -> str:
        digest = hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()
        return f"{VERSION}+{digest[:8]}"


@dataclass(frozen=True)
class View:
    """One view: robot ``pose (3,)`` ``[x, y, theta]``, head ``pan`` (rad), ``motion`` (None or
    ``(v_x, v_y, omega, pan_rate)``), its ``kind`` and ``motion_kind``, the landmark it
    aims at (None for blank/noise) and ``image_seed`` (the camera noise / noise image)."""

    pose: tuple[float, float, float]
    pan: float
    motion: tuple[float, float, float, float] | None
    kind: str
    motion_kind: str
    target: str | None
    image_seed: int


# --------------------------------------------------------------------------- view sets
def _kind_counts(n, spec):
    counts = {k: int(round(getattr(spec, f"{k}_fraction") * n))
              for k in ("border", "occluded", "blank", "noise")}
    counts["normal"] = n - sum(counts.values())
    if counts["normal"] < 0:
        raise ValueError(f"views={n}: the hard-case fractions of {spec} leave no normal views")
    return counts


def _head_pose(lm_xy, rng_dist, direction, bearing, pan, xc):
    """Robot pose whose stereo centre is ``rng_dist`` from ``lm_xy`` looking along world
    ``direction`` at it, with the landmark at head-frame ``bearing`` (left +) and ``pan``."""
    head = np.asarray(lm_xy) - rng_dist * np.array([math.cos(direction), math.sin(direction)])
    theta = float(angle_residual(direction - pan - bearing, 0.0))
    # The stereo centre sits on the pan axis at (xc, 0) in the robot frame.
    xy = head - xc * np.array([math.cos(theta), math.sin(theta)])
    return (float(xy[0]), float(xy[1]), theta)


def _motion(kind, spec, rng):
    s = lambda: float(rng.choice((-1.0, 1.0)))  # noqa: E731
    if kind == "moving":
        return (s() * spec.v_x, 0.0, s() * spec.omega, 0.0)
    if kind == "fast_pan":
        return (0.0, 0.0, 0.0, s() * spec.pan_rate)
    return None


def _landmark_in_image(scene, pose, pan, margin_px):
    """``(n,)`` bool: the landmark's sphere (grown by ``margin_px``) reaches into an image."""
    rig = scene.rig
    pts = scene.config.landmark_positions()
    radii = np.array([lm.radius for lm in scene.config.landmarks])
    head = rig.robot_to_head(world_to_robot(np.asarray(pose), pts), pan)
    uv = rig.project_head(head)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = rig.f * radii / np.maximum(head[:, 0], 1e-9) + margin_px
        inside = ((uv[:, [0, 2]] + r[:, None] >= 0) & (uv[:, [0, 2]] - r[:, None] <= rig.width)
                  & (uv[:, [1, 3]] + r[:, None] >= 0) & (uv[:, [1, 3]] - r[:, None] <= rig.height))
    return (head[:, 0] > 0) & np.any(inside, axis=1)


def make_views(scene, n: int = 500, seed: int = 0, spec: ViewSpec = ViewSpec()) -> list[View]:
    """The seeded view set ``spec.version`` of ``n`` views for ``scene``'s field and rig.

    Deterministic: the same scene config, ``n``, ``seed`` and ``spec`` give the same list.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"views must be an integer >= 1, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    counts = _kind_counts(int(n), spec)
    cfg, rig = scene.config, scene.rig
    names = list(scene.landmarks)
    xy = {nm: np.asarray(lm.position[:2]) for nm, lm in scene.landmarks.items()}
    hl, hw = cfg.field_length / 2, cfg.field_width / 2
    pan_lim = 0.95 * math.radians(cfg.pan_limit_deg)
    mix = [m for m, k in zip(MOTIONS, spec.motion_mix) for _ in range(k)]
    nbins = len(spec.range_bins) - 1
    children = np.random.SeedSequence([int(seed), 0x5C0AE]).spawn(int(n))
    views, i = [], 0
    for kind in KINDS:
        for j in range(counts[kind]):
            rng = np.random.default_rng(children[i])
            image_seed = int(rng.integers(2**63))
            mkind = mix[(j // nbins) % len(mix)] \
                if kind in ("normal", "border") else "static"
            motion = _motion(mkind, spec, rng)
            pan = float(rng.uniform(-pan_lim, pan_lim))
            target = None
            if kind == "normal":
                b, s = j % nbins, (j // nbins) % spec.bearing_strata
                lo = max(spec.range_bins[b], spec.min_range)
                edges = np.linspace(-spec.bearing_span, spec.bearing_span, spec.bearing_strata + 1)
                target = names[int(rng.integers(len(names)))]
                for _ in range(500):  # a stand-point on the field
                    r = float(rng.uniform(lo, spec.range_bins[b + 1]))
                    bearing = float(rng.uniform(edges[s], edges[s + 1])) * rig.hfov
                    pose = _head_pose(xy[target], r, rng.uniform(-math.pi, math.pi), bearing,
                                      pan, rig.xc)
                    if abs(pose[0]) <= hl and abs(pose[1]) <= hw:
                        break
            elif kind == "border":
                target = names[int(rng.integers(len(names)))]
                for _ in range(500):
                    r = float(rng.uniform(spec.min_range, spec.range_bins[-1]))
                    r_px = rig.f * cfg.landmarks[names.index(target)].radius / r
                    # Centre from half a radius outside to 1.5 radii inside the left or right edge.
                    u = float(rng.uniform(-0.5, 1.5)) * r_px - 0.5
                    u = u if rng.random() < 0.5 else rig.width - 1 - u
                    bearing = math.atan((rig.ou - u) / rig.f)
                    pose = _head_pose(xy[target], r, rng.uniform(-math.pi, math.pi), bearing,
                                      pan, rig.xc)
                    if abs(pose[0]) <= hl and abs(pose[1]) <= hw:
                        break
            elif kind == "occluded":
                # Off the field, on the line through two landmarks of one goal end, beyond the
                # near one: its pole (or sphere) covers part of the far one.
                pairs = [(a, c) for a in names for c in names if a != c
                         and abs(xy[a][0] - xy[c][0]) < 1e-6]
                if not pairs:
                    raise ValueError("occluded views need two landmarks at the same x")
                near, target = pairs[int(rng.integers(len(pairs)))]
                along = (xy[near] - xy[target]) / np.linalg.norm(xy[near] - xy[target])
                head_xy = (xy[near] + float(rng.uniform(0.2, 0.6)) * along
                           + float(rng.uniform(-0.012, 0.012)) * np.array([-along[1], along[0]]))
                d = xy[target] - head_xy
                direction = math.atan2(d[1], d[0])
                pose = _head_pose(xy[target], float(np.linalg.norm(d)), direction,
                                  float(rng.uniform(-0.3, 0.3)) * rig.hfov, pan, rig.xc)
            else:  # blank / noise: a pose on the field with no landmark in view
                for _ in range(1000):
                    pose = (float(rng.uniform(-hl, hl)), float(rng.uniform(-hw, hw)),
                            float(rng.uniform(-math.pi, math.pi)))
                    if not np.any(_landmark_in_image(scene, pose, pan, 4.0)):
                        break
            views.append(View(pose, pan, motion, kind, mkind, target, image_seed))
            i += 1
    return views


def noise_pair(view: View, height: int, width: int):
    """A pure-noise frame pair: uniform random uint8 ``(H, W, 3)`` from ``view.image_seed``."""
    rng = np.random.default_rng(view.image_seed)
    return (rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
            rng.integers(0, 256, (height, width, 3), dtype=np.uint8))


def render_view(scene, view: View):
    """``(left, right)`` uint8 images of ``view`` (camera noise from ``view.image_seed``)."""
    if view.kind == "noise":
        return noise_pair(view, scene.rig.height, scene.rig.width)
    return scene.render_stereo(np.asarray(view.pose), view.pan,
                               rng=np.random.default_rng(view.image_seed), motion=view.motion)


# --------------------------------------------------------------------------- ground truth
def _silhouettes(scene, pose, pan):
    """``(range (n,), radius_px (n,), area_px (n,))``: each landmark's horizontal range from
    the stereo centre and its full sphere silhouette in the (ideal) image."""
    rig = scene.rig
    pts = scene.config.landmark_positions()
    radii = np.array([lm.radius for lm in scene.config.landmarks])
    head = rig.robot_to_head(world_to_robot(np.asarray(pose), pts), pan)
    dist = np.linalg.norm(head, axis=1)
    with np.errstate(invalid="ignore"):
        beta = np.arcsin(np.clip(radii / dist, 0, 1))
        alpha = np.arctan2(np.hypot(head[:, 1], head[:, 2]), head[:, 0])
        # The image of a sphere: an ellipse, radial ends at f tan(alpha +- beta).
        a = rig.f * (np.tan(alpha + beta) - np.tan(alpha - beta)) / 2
        b = rig.f * np.sin(beta) / np.sqrt(np.cos(alpha) ** 2 - np.sin(beta) ** 2)
        area = np.where((head[:, 0] > 0) & (alpha + beta < 1.5), math.pi * a * b, np.nan)
    return np.hypot(head[:, 0], head[:, 1]), rig.f * np.tan(beta), area


def _field_of(det, name):
    v = det[name] if isinstance(det, Mapping) else getattr(det, name, None)
    return v


def _as_detection(name, det):
    """``(uv (4,), cov (4, 4) or None)`` of one user detection; ValueError if malformed."""
    try:
        uv = np.array([float(_field_of(det, k)) for k in ("ul", "vl", "ur", "vr")])
    except (TypeError, ValueError, KeyError):
        raise ValueError(f"detection {name!r} must have numbers ul, vl, ur, vr (attributes or "
                         f"keys), got {det!r}") from None
    if not np.all(np.isfinite(uv)):
        raise ValueError(f"detection {name!r} has non-finite pixels {uv}")
    try:
        cov = _field_of(det, "cov")
    except KeyError:
        cov = None
    if cov is not None:
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (4, 4) or not np.all(np.isfinite(cov)):
            raise ValueError(f"detection {name!r}: cov must be a finite (4, 4) array (px^2) of "
                             f"(u_l, v_l, u_r, v_r), got shape {cov.shape}")
    return uv, cov


# --------------------------------------------------------------------------- the card
def _bin_index(r, bins):
    i = np.searchsorted(np.asarray(bins), r, side="right") - 1
    return np.where((r >= bins[0]) & (r < bins[-1]), i, len(bins) - 1)  # last: beyond the bins


@dataclass(frozen=True)
class Scorecard:
    """The verdict on one detector: per-landmark truth rows, per-detection rows, timing and
    downstream pose rows (column arrays), plus ``meta``. Methods summarise them."""

    meta: dict
    truth: dict = field(repr=False)  # one row per (view, landmark in view)
    dets: dict = field(repr=False)  # one row per reported detection
    poses: dict = field(repr=False)  # one row per downstream estimate
    times_s: np.ndarray = field(repr=False)
    cpu_s: np.ndarray = field(repr=False)

    # --- selection
    def _bins(self):
        return tuple(self.meta["range_bins"])

    def _range_mask(self, r, range_bin, min_range, max_range):
        if range_bin is not None:
            bins = self._bins()
            if isinstance(range_bin, (int, np.integer)):
                if not 0 <= range_bin < len(bins) - 1:
                    raise ValueError(f"range_bin index {range_bin} outside 0..{len(bins) - 2}")
                min_range, max_range = bins[range_bin], bins[range_bin + 1]
            else:
                min_range, max_range = (float(v) for v in range_bin)
        return (r >= min_range) & (r < max_range)

    def _expected(self, range_bin=None, min_range=0.0, max_range=math.inf, min_visible=0.9,
                  max_visible=math.inf):
        t = self.truth
        return self._range_mask(t["range"], range_bin, min_range, max_range) & \
            (t["visible"] >= min_visible) & (t["visible"] < max_visible)

    # --- detection quality
    def recall(self, max_range=math.inf, *, min_range=0.0, range_bin=None,
               min_visible=0.9, max_visible=math.inf) -> float:
        """Fraction of landmarks visible in ``[min_visible, max_visible)`` in both images, with
        range in ``[min_range, max_range)`` (or ``range_bin``: index or ``(lo, hi)``), that
        were found correctly."""
        m = self._expected(range_bin, min_range, max_range, min_visible, max_visible)
        return float(np.mean(self.truth["found"][m])) if m.any() else math.nan

    def precision(self, max_range=math.inf, *, min_range=0.0, range_bin=None) -> float:
        """Fraction of detections on rendered frames with landmarks (not blank/noise) that are
        correct; range is the true one, or the claimed one (``f b / d``) for false ones."""
        d = self.dets
        m = self._range_mask(d["range"], range_bin, min_range, max_range) & d["scene_frame"]
        return float(np.mean(d["status"][m] == "correct")) if m.any() else math.nan

    def errors(self, coord="ul", *, range_bin=None, min_range=0.0, max_range=math.inf,
               min_visible=0.9) -> np.ndarray:
        """Pixel errors (detected - true) of correct detections: ``coord`` in ul, vl, ur, vr,
        disparity."""
        m = self._expected(range_bin, min_range, max_range, min_visible) & self.truth["found"]
        e = self.truth["error"][m]
        if coord == "disparity":
            return e[:, 0] - e[:, 2]
        if coord not in _COORDS:
            raise ValueError(f"coord must be one of {[*_COORDS, 'disparity']}, got {coord!r}")
        return e[:, _COORDS[coord]]

    def bias(self, coord="ul", **sel) -> float:
        e = self.errors(coord, **sel)
        return float(np.mean(e)) if e.size else math.nan

    def spread(self, coord="ul", **sel) -> float:
        """Standard deviation (px) of the error."""
        e = self.errors(coord, **sel)
        return float(np.std(e, ddof=1)) if e.size > 1 else math.nan

    def _nees(self, sel):
        m = self._expected(**sel) & self.truth["found"] & self.truth["has_cov"]
        return self.truth["nees"][m]

    def nes(self, **sel) -> float:
        """Mean normalised squared error of (u_l, u_r) against the detection's ``cov``, per
        degree of freedom: 1 for an honest covariance, k for one k times too small."""
        n = self._nees(sel)
        return float(np.mean(n) / 2) if n.size else math.nan

    def gate_coverage(self, **sel) -> float:
        """Fraction of detections inside the 95 % chi-square gate of (u_l, u_r) (0.95 when honest)."""
        n = self._nees(sel)
        return float(np.mean(n <= CHI2_95[2])) if n.size else math.nan

    def _frames(self, kind):
        return int(np.sum(np.asarray(self.meta["view_kinds"]) == kind))

    def false_per_noise_frame(self) -> float:
        k = self._frames("noise")
        return float(np.sum(self.dets["kind"] == "noise") / k) if k else math.nan

    def false_per_blank_frame(self) -> float:
        k = self._frames("blank")
        return float(np.sum(self.dets["kind"] == "blank") / k) if k else math.nan

    def wrong_assignments(self) -> int:
        """Detections named after a landmark that is not there, placed on another landmark."""
        return int(np.sum(self.dets["status"] == "wrong"))

    def false_detections(self) -> int:
        """Detections on rendered landmark frames that are at no landmark."""
        return int(np.sum((self.dets["status"] == "false") & self.dets["scene_frame"]))

    def time_per_pair_ms(self, stat="median") -> float:
        return float(getattr(np, stat)(self.times_s) * 1e3)

    # --- downstream
    def pose_error(self, method="single", *, range_bin=None, q=50.0) -> float:
        """Percentile ``q`` of the position error (m) of valid ``method`` ("single"/"two") fixes."""
        m = self._pose_mask(method, range_bin)
        return float(np.percentile(self.poses["pos_err"][m], q)) if m.any() else math.nan

    def pose_coverage(self, method="single", *, range_bin=None) -> float:
        """Fraction of valid fixes whose (x, y) NEES is inside the 95 % gate (5.99)."""
        m = self._pose_mask(method, range_bin)
        return float(np.mean(self.poses["nees"][m] <= CHI2_95[2])) if m.any() else math.nan

    def pose_valid(self, method="single") -> float:
        m = self.poses["method"] == method
        return float(np.mean(self.poses["valid"][m])) if m.any() else math.nan

    def _pose_mask(self, method, range_bin):
        if method not in ("single", "two"):
            raise ValueError(f"method must be 'single' or 'two', got {method!r}")
        p = self.poses
        m = (p["method"] == method) & p["valid"]
        if range_bin is not None:
            m &= self._range_mask(p["range"], range_bin, 0.0, math.inf)
        return m

    # --- output
    def summary(self) -> dict:
        """Everything the card reports, as plain JSON-able numbers (NaN -> None)."""
        bins = self._bins()
        rows = []
        for i in range(len(bins) - 1):
            sel = {"range_bin": i}
            rows.append({
                "range_m": [bins[i], bins[i + 1]],
                "n_expected": int(self._expected(**sel).sum()),
                "recall": self.recall(**sel), "precision": self.precision(**sel),
                "recall_partial": self.recall(range_bin=i, min_visible=0.3, max_visible=0.9),
                **{f"{stat}_{c}": getattr(self, stat)(c, **sel)
                   for c in ("ul", "ur", "disparity") for stat in ("bias", "spread")},
                "nes": self.nes(**sel), "gate_95": self.gate_coverage(**sel),
                "single_pos_err_median_m": self.pose_error("single", range_bin=i),
                "single_coverage_95": self.pose_coverage("single", range_bin=i),
            })
        out = {
            "meta": {k: v for k, v in self.meta.items() if k != "view_kinds"},
            "overall": {
                "recall": self.recall(), "recall_max_2m": self.recall(max_range=2.0),
                "precision": self.precision(), "false_detections": self.false_detections(),
                "wrong_assignments": self.wrong_assignments(),
                "false_per_noise_frame": self.false_per_noise_frame(),
                "false_per_blank_frame": self.false_per_blank_frame(),
                "nes": self.nes(), "gate_95": self.gate_coverage(),
                "time_per_pair_ms_median": self.time_per_pair_ms(),
                "time_per_pair_ms_mean": self.time_per_pair_ms("mean"),
                "time_per_pair_ms_max": self.time_per_pair_ms("max"),
                "cpu_per_pair_ms_median": float(np.median(self.cpu_s) * 1e3),
                **{f"{m}_{k}": f(m) for m in ("single", "two") for k, f in (
                    ("pos_err_median_m", self.pose_error),
                    ("pos_err_p90_m", lambda m: self.pose_error(m, q=90.0)),
                    ("coverage_95", self.pose_coverage), ("valid", self.pose_valid))},
            },
            "by_range": rows,
        }
        return _clean(out)

    def to_json(self, **kw) -> str:
        return json.dumps(self.summary(), indent=kw.pop("indent", 1), **kw)

    def to_markdown(self) -> str:
        s = self.summary()
        m, o = s["meta"], s["overall"]
        f = lambda v, p=2: "–" if v is None else f"{v:.{p}f}"  # noqa: E731
        lines = [f"# Scorecard: {m['detector']} · camera `{m['camera']}` · world `{m['world']}`",
                 "", f"View set `{m['views_version']}`, seed {m['seed']}, {m['views']} views; "
                 f"downstream sigma_u2 = {f(m['sigma_u2'], 3)} px² ({m['sigma_u2_source']}).", "",
                 f"Recall {f(o['recall'])} (< 2 m: {f(o['recall_max_2m'])}), precision "
                 f"{f(o['precision'])}, false {o['false_detections']}, wrong landmark "
                 f"{o['wrong_assignments']}, false per noise frame "
                 f"{f(o['false_per_noise_frame'])}, per blank frame "
                 f"{f(o['false_per_blank_frame'])}; NES {f(o['nes'])}, χ² 95 % gate "
                 f"{f(o['gate_95'])}; {f(o['time_per_pair_ms_median'], 1)} ms per pair "
                 f"(median; CPU {f(o['cpu_per_pair_ms_median'], 1)} ms; mean "
                 f"{f(o['time_per_pair_ms_mean'], 1)} ms, max {f(o['time_per_pair_ms_max'], 0)} ms).",
                 "",
                 f"Downstream position error median / p90 / 95 % coverage: single "
                 f"{f(o['single_pos_err_median_m'], 3)} / {f(o['single_pos_err_p90_m'], 3)} m / "
                 f"{f(o['single_coverage_95'])}; two {f(o['two_pos_err_median_m'], 3)} / "
                 f"{f(o['two_pos_err_p90_m'], 3)} m / {f(o['two_coverage_95'])}.", "",
                 "| range m | n | recall | partial | precision | bias u_l | sd u_l | bias u_r | "
                 "sd u_r | bias d | sd d | NES | gate | pose err m | coverage |",
                 "|---|" + "---|" * 14]
        for r in s["by_range"]:
            lo, hi = r["range_m"]
            label = f"{lo}–{hi}" if hi is not None else f"≥ {lo}"
            lines.append(f"| {label} | {r['n_expected']} | "
                         + " | ".join(f(r[k], p) for k, p in (
                             ("recall", 2), ("recall_partial", 2), ("precision", 2),
                             ("bias_ul", 2), ("spread_ul", 2), ("bias_ur", 2), ("spread_ur", 2),
                             ("bias_disparity", 2), ("spread_disparity", 2), ("nes", 2),
                             ("gate_95", 2), ("single_pos_err_median_m", 3),
                             ("single_coverage_95", 2))) + " |")
        return "\n".join(lines) + "\n"

    def figure(self, path) -> None:
        """One PNG: recall / precision, pixel bias ± spread and downstream error by range."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        s = self.summary()["by_range"]
        nan = lambda v: math.nan if v is None else v  # noqa: E731
        x = np.array([(r["range_m"][0] + (r["range_m"][1] or r["range_m"][0] + 0.5)) / 2
                      for r in s])
        fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
        for k in ("recall", "recall_partial", "precision"):  # partial: 30-90 % visible
            ax[0].plot(x, [nan(r[k]) for r in s], "o-", label=k)
        ax[0].set(ylim=(0, 1.05), xlabel="range (m)", title="detection")
        for j, c in enumerate(("ul", "ur", "disparity")):
            ax[1].errorbar(x + (j - 1) * 0.04, [nan(r[f"bias_{c}"]) for r in s],
                           [nan(r[f"spread_{c}"]) for r in s], fmt="o", capsize=3, label=c)
        ax[1].axhline(0, color="k", lw=0.5)
        ax[1].set(xlabel="range (m)", ylabel="px", title="pixel error: bias ± sd")
        ax[2].plot(x, [nan(r["single_pos_err_median_m"]) for r in s], "o-",
                   label="single: median |error|")
        ax[2].set(xlabel="range (m)", ylabel="m", title="downstream pose")
        for a in ax:
            a.legend(fontsize=7)
        fig.suptitle(f"{self.meta['detector']} · {self.meta['camera']} · {self.meta['views_version']}")
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if not math.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


# --------------------------------------------------------------------------- evaluation
def builtin_detector(scene) -> Callable:
    """The built-in detector as the rendered sensor runs it
    (:func:`sim.vision_presets.scene_detector`: palette, rig, landmark shapes and the camera's
    pixel-noise model bound), wrapped like anyone's."""
    from .vision_presets import scene_detector
    return scene_detector(scene)


def make_scene(camera="robot_qvga", world="plain"):
    """The scene a card is computed in; ``world`` must be one of :data:`WORLDS`."""
    if world not in WORLDS:
        raise ValueError(f"world={world!r} is not one of the worlds {list(WORLDS)}")
    from .config import SceneConfig
    from .scene import SoccerScene
    return SoccerScene(SceneConfig(camera=camera, world=world))


def evaluate(detect, *, camera="robot_qvga", world="plain", views=500, seed=0,
             scene=None, spec: ViewSpec = ViewSpec(), downstream_sigma_u2=PAPER_SIGMA_U2,
             progress=None, name=None) -> Scorecard:
    """Score ``detect(left, right) -> Mapping[name, Detection-like]`` on a standard view set.

    Args:
        detect: the detector, or ``"builtin"`` for :func:`builtin_detector`.
        camera: a :data:`sim.camera.PRESETS` name (or CameraModel); world: see :data:`WORLDS`.
        views: the number of views (or a list of :class:`View`); seed: the view set's seed.
        scene: an open scene to reuse (its camera is used and ``camera``/``world`` ignored).
        downstream_sigma_u2: px^2 for the estimators, or ``"measured"`` (the card's spread).
        progress: optional callable ``progress(iterable) -> iterable`` (e.g. ``tqdm``).
    """
    if not (isinstance(downstream_sigma_u2, str) and downstream_sigma_u2 == "measured"):
        try:
            ok = float(downstream_sigma_u2) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError("downstream_sigma_u2 must be a positive number (px^2) or "
                             f"'measured', got {downstream_sigma_u2!r}")
    own = scene is None
    if own:
        scene = make_scene(camera, world)
    elif world not in WORLDS:
        raise ValueError(f"world={world!r} is not one of the worlds {list(WORLDS)}")
    try:
        if isinstance(detect, str) and detect == "builtin":
            detect = builtin_detector(scene)
        if not callable(detect):
            raise ValueError(f"detect must be a callable detect(left, right), got {detect!r}")
        vs = make_views(scene, views, seed, spec) if not isinstance(views, Sequence) else list(views)
        rows = _run(scene, detect, vs, progress)
    finally:
        if own:
            scene.close()
    truth, dets, times, cpu = rows
    meta = {"detector": name or getattr(detect, "__name__", type(detect).__name__),
            "camera": scene.config.camera.name, "world": world,
            "views_version": spec.version, "seed": int(seed), "views": len(vs),
            "range_bins": list(spec.range_bins) + [math.inf],
            "view_kinds": [v.kind for v in vs]}
    card = Scorecard(meta, truth, dets, {}, times, cpu)
    if downstream_sigma_u2 == "measured":
        su2 = float(np.nanmean([card.spread("ul") ** 2, card.spread("ur") ** 2]))
        src = "measured spread of u_l, u_r"
        if not su2 > 0:
            su2, src = PAPER_SIGMA_U2, "the paper's (nothing measured)"
    else:
        su2, src = float(downstream_sigma_u2), ("the paper's" if float(downstream_sigma_u2)
                                                 == PAPER_SIGMA_U2 else "given")
    meta.update(sigma_u2=su2, sigma_u2_source=src, heading_sigma_deg=HEADING_SIGMA_DEG)
    poses = _downstream(scene.rig, scene, vs, dets, su2, seed)
    return Scorecard(meta, truth, dets, poses, times, cpu)


def _run(scene, detect, views, progress):
    rig, names = scene.rig, list(scene.landmarks)
    index = {nm: i for i, nm in enumerate(names)}
    T = {k: [] for k in ("view", "name", "range", "visible", "found", "error", "has_cov", "nees")}
    D = {k: [] for k in ("view", "name", "kind", "status", "range", "uv", "scene_frame")}
    times, cpu = [], []
    it = progress(views) if progress is not None else views
    for vi, view in enumerate(it):
        left, right = render_view(scene, view)
        c0, t0 = time.process_time(), time.perf_counter()
        out = detect(left, right)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if not isinstance(out, Mapping):
            raise ValueError(f"detect must return a Mapping name -> detection, got {type(out).__name__}")
        parsed = {str(k): _as_detection(k, d) for k, d in out.items()}
        if view.kind == "noise":
            for nm, (uv, _) in parsed.items():
                _det_row(D, vi, nm, view.kind, "false", rig.f * rig.baseline / max(uv[0] - uv[2], 1e-9), uv, False)
            continue
        pose = np.asarray(view.pose)
        tp = scene.true_pixels(pose, view.pan)
        labels = scene.segment_stereo(pose, view.pan)
        counts = [np.bincount(lab.ravel() + 1, minlength=len(names) + 1)[1:] for lab in labels]
        rng_m, r_px, area = _silhouettes(scene, pose, view.pan)
        with np.errstate(invalid="ignore", divide="ignore"):
            vis = np.nan_to_num(np.minimum(counts[0], counts[1]) / area, nan=0.0)
        vis = np.minimum(vis, 1.0)
        tol = np.maximum(3.0, r_px)

        def at(uv, j):
            t = tp[names[j]]
            return bool(counts[0][j] > 0 and counts[1][j] > 0 and np.all(np.isfinite(t))
                        and math.hypot(uv[0] - t[0], uv[1] - t[1]) <= tol[j]
                        and math.hypot(uv[2] - t[2], uv[3] - t[3]) <= tol[j])
        found = {}
        for nm, (uv, cov) in parsed.items():
            j = index.get(nm)
            if j is not None and at(uv, j):
                status, r = "correct", rng_m[j]
                found[nm] = (uv, cov)
            else:
                other = [k for k in range(len(names)) if k != j and at(uv, k)]
                status = "wrong" if other else "false"
                r = rng_m[other[0]] if other else rig.f * rig.baseline / max(uv[0] - uv[2], 1e-9)
            _det_row(D, vi, nm, view.kind, status, r, uv, view.kind != "blank")
        for j, nm in enumerate(names):
            if counts[0][j] == 0 and counts[1][j] == 0 and not np.isfinite(area[j]):
                continue
            if counts[0][j] == 0 and counts[1][j] == 0:
                continue  # not in view
            T["view"].append(vi)
            T["name"].append(nm)
            T["range"].append(rng_m[j])
            T["visible"].append(vis[j])
            hit = nm in found
            T["found"].append(hit)
            err = found[nm][0] - tp[nm] if hit else np.full(4, np.nan)
            T["error"].append(err)
            cov = found[nm][1] if hit else None
            T["has_cov"].append(cov is not None)
            if cov is not None:
                S = cov[np.ix_([0, 2], [0, 2])]
                e = err[[0, 2]]
                try:
                    T["nees"].append(float(e @ np.linalg.solve(S, e)))
                except np.linalg.LinAlgError:
                    T["nees"].append(math.inf)
            else:
                T["nees"].append(math.nan)
    truth = {k: np.array(v, dtype=object if k == "name" else None) for k, v in T.items()}
    truth["error"] = np.array(T["error"], dtype=float).reshape(-1, 4)
    for k, dt in (("found", bool), ("has_cov", bool), ("range", float), ("visible", float),
                  ("nees", float), ("view", int)):
        truth[k] = np.asarray(T[k], dtype=dt)
    dets = {k: np.asarray(v) for k, v in D.items()}
    dets["uv"] = np.asarray(D["uv"], dtype=float).reshape(-1, 4)
    dets["status"] = np.asarray(D["status"], dtype=str)
    dets["kind"] = np.asarray(D["kind"], dtype=str)
    dets["range"] = np.asarray(D["range"], dtype=float)
    dets["scene_frame"] = np.asarray(D["scene_frame"], dtype=bool)
    dets["view"] = np.asarray(D["view"], dtype=int)
    return truth, dets, np.asarray(times), np.asarray(cpu)


def _det_row(D, vi, name, kind, status, r, uv, scene_frame):
    for k, v in (("view", vi), ("name", name), ("kind", kind), ("status", status), ("range", r),
                 ("uv", uv), ("scene_frame", scene_frame)):
        D[k].append(v)


def _downstream(rig, scene, views, dets, sigma_u2, seed):
    """Single- and two-landmark fixes from each rendered view's detections (by their names)."""
    P = {k: [] for k in ("method", "valid", "pos_err", "nees", "range")}
    lm_xy = {nm: np.asarray(lm.position[:2]) for nm, lm in scene.landmarks.items()}
    st2 = math.radians(HEADING_SIGMA_DEG) ** 2
    rng = np.random.default_rng([int(seed), 0xD0])
    for vi, view in enumerate(views):
        if view.kind == "noise":
            continue
        sel = np.flatnonzero((dets["view"] == vi) & np.isin(dets["name"], list(lm_xy)))
        if sel.size == 0:
            continue
        pose = np.asarray(view.pose)
        uv, names, ranges = dets["uv"][sel], dets["name"][sel], dets["range"][sel]
        theta = pose[2] + rng.normal(0.0, math.sqrt(st2), size=len(sel))
        est = single_landmark_pose(rig, uv[:, 0], uv[:, 2], theta,
                                   np.array([lm_xy[n] for n in names]), sigma_u2=sigma_u2,
                                   sigma_theta2=st2, pan=view.pan)
        _pose_rows(P, "single", est, pose, ranges)
        if len(sel) >= 2:
            a, b = 0, 1
            est2 = two_landmark_pose(rig, uv[a, 0], uv[a, 2], uv[b, 0], uv[b, 2],
                                     lm_xy[names[a]], lm_xy[names[b]], sigma_u2=sigma_u2,
                                     pan=view.pan)
            _pose_rows(P, "two", est2, pose, np.atleast_1d(max(ranges[a], ranges[b])))
    return {"method": np.asarray(P["method"], dtype=str),
            "valid": np.asarray(P["valid"], dtype=bool),
            "pos_err": np.asarray(P["pos_err"], dtype=float),
            "nees": np.asarray(P["nees"], dtype=float),
            "range": np.asarray(P["range"], dtype=float)}


def _pose_rows(P, method, est, pose, ranges):
    mean = np.atleast_2d(est.mean)
    cov = est.cov.reshape(-1, 3, 3)
    valid = np.atleast_1d(est.valid)
    for k in range(len(valid)):
        e = mean[k, :2] - pose[:2]
        P["method"].append(method)
        P["valid"].append(bool(valid[k]))
        P["range"].append(float(ranges[k]))
        if valid[k]:
            P["pos_err"].append(float(np.hypot(*e)))
            try:
                P["nees"].append(float(e @ np.linalg.solve(cov[k, :2, :2], e)))
            except np.linalg.LinAlgError:
                P["nees"].append(math.inf)
        else:
            P["pos_err"].append(math.nan)
            P["nees"].append(math.nan)
