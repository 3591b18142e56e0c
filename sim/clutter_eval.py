"""The cluttered-world scorecard: random views among robots, a ball, goals and changing light.

Protocol (``clutter-v1``), the done-when of issue 15:

* :func:`make_clutter_views` draws seeded random views: the camera robot at a random place
  on the field (most views aim its head near a landmark, the rest look anywhere: goals,
  clutter), a random pan, the world's other robots and ball at random, and in a share of
  the views one robot (or the ball) deliberately between the camera and a landmark, offset
  sideways so that it hides part of it; with a lighting randomisation each view draws its
  own lighting.
* Ground truth from MuJoCo: the exact projection of each sphere centre, each landmark's
  visible fraction (``scene.visible_fraction``: its segmented share of its unoccluded
  silhouette; min over the two images) and the geom seen under each detection
  (segmentation), which names the distractor a false detection sits on.
* A detection named A is *correct* when it lies within ``max(3 px, A's image radius)`` of
  A's true pixels in both images and A is in view; *wrong* when instead it lies at another
  landmark; otherwise *false* (a false positive), filed by the geom kind under its left
  centroid (``ball``, ``goal``, ``robot``, ``marker``, ``field``, ``clutter``, ...).
* Criteria (:meth:`ClutterCard.criteria`): recall >= 95 % of landmarks at least 80 % visible
  within 2 m; 0 wrong assignments; 0 detections of a landmark less than 50 % visible whose
  error exceeds 3 sigma of its reported ``cov`` in any coordinate (or that report no
  ``cov``); 0 false positives on the ball, goals or robots.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from .calibration import _clutter_kw, random_clutter
from .evaluate import CHI2_95, _as_detection, _clean, _silhouettes

VERSION = "clutter-v1"
DISTRACTOR_KINDS = ("ball", "goal", "robot", "marker")  # never to be reported as landmarks


@dataclass(frozen=True)
class ClutterView:
    """One view: camera robot ``pose``, ``pan``, other ``robots (n, 3)`` and ``ball (2,)``
    (None in the plain world), ``lighting`` (None: the scene's), ``image_seed`` (camera
    noise) and the landmark an occluder was placed in front of (``occluded``, or None)."""

    pose: tuple
    pan: float
    robots: np.ndarray | None
    ball: np.ndarray | None
    lighting: object
    image_seed: int
    occluded: str | None = None


def _aimed_pose(scene, rng, lm_xy, max_range):
    cfg, rig = scene.config, scene.rig
    hl, hw = cfg.field_length / 2, cfg.field_width / 2
    for _ in range(200):
        d = rng.uniform(0.2, max_range)
        direction = rng.uniform(-math.pi, math.pi)
        xy = lm_xy - d * np.array([math.cos(direction), math.sin(direction)])
        if abs(xy[0]) <= hl and abs(xy[1]) <= hw:
            break
    pan = float(rng.uniform(-0.95, 0.95) * math.radians(cfg.pan_limit_deg))
    theta = direction - pan + rng.uniform(-0.45, 0.45) * rig.hfov
    return np.array([xy[0], xy[1], math.remainder(theta, 2 * math.pi)]), pan


def _between(cam_xy, lm_xy, rng, lateral_m, min_gap=0.12):
    """A point on the way from ``cam_xy`` to ``lm_xy``, ``lateral_m`` (drawn within +-) off
    the line: 5-45 % of the way (robots are lower than the landmarks, so only a near one
    hides part of a sphere) and at least ``min_gap`` m from the camera robot."""
    d = lm_xy - cam_xy
    dist = max(float(np.linalg.norm(d)), 1e-9)
    n = np.array([-d[1], d[0]]) / dist
    along = max(rng.uniform(0.05, 0.45) * dist, min(min_gap, 0.8 * dist))
    return cam_xy + along * d / dist + rng.uniform(-lateral_m, lateral_m) * n


def make_clutter_views(scene, n: int = 500, seed: int = 0, *, lighting_randomization=None,
                       aimed_fraction: float = 0.8, occluder_fraction: float = 0.3,
                       max_range: float = 2.5, robot_half_width: float = 0.06) -> list[ClutterView]:
    """``n`` seeded :class:`ClutterView` s of ``scene``'s world (module docstring).

    ``occluder_fraction`` of the aimed views put one other robot (the ball where the world
    has no robots) between the camera and the aimed landmark, up to ``robot_half_width`` +
    the landmark's radius off the line of sight, so that it hides none, part or all of it.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    for name, v in (("aimed_fraction", aimed_fraction), ("occluder_fraction", occluder_fraction)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {v!r}")
    from .views import random_pose

    names = list(scene.landmarks)
    views = []
    for child in np.random.SeedSequence([int(seed), 0xC1A7]).spawn(int(n)):
        rng = np.random.default_rng(child)
        image_seed = int(rng.integers(2**63))
        occluded = None
        if rng.random() < aimed_fraction:
            target = names[int(rng.integers(len(names)))]
            lm = scene.landmarks[target]
            pose, pan = _aimed_pose(scene, rng, np.asarray(lm.position[:2]), max_range)
            robots, ball = random_clutter(scene, rng, keep_clear=pose[:2])
            if rng.random() < occluder_fraction and (robots is not None or ball is not None):
                lateral = robot_half_width + scene.config.landmarks[names.index(target)].radius
                spot = _between(pose[:2], np.asarray(lm.position[:2]), rng, lateral)
                if robots is not None and len(robots):
                    robots[0, :2] = spot
                else:
                    ball = spot
                occluded = target
        else:
            pose, pan = random_pose(scene, rng, aim=False)
            robots, ball = random_clutter(scene, rng, keep_clear=pose[:2])
        lighting = None if lighting_randomization is None else lighting_randomization.sample(rng)
        views.append(ClutterView(tuple(float(x) for x in pose), float(pan), robots, ball,
                                 lighting, image_seed, occluded))
    return views


# --------------------------------------------------------------------------- ground truth
def geom_kinds(scene) -> np.ndarray:
    """``(ngeom,)`` str: what each geom of the scene's model is, from its and its body's
    names (``landmark``, ``pole``, ``ball``, ``goal``, ``marker``, ``robot``, ``field``,
    ``clutter``); index ``ngeom`` is ``none`` (no geom: the sky)."""
    import mujoco

    m = scene.model
    lm = np.asarray(scene._geom_to_landmark)
    out = []
    for i in range(m.ngeom):
        geom = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "").lower()
        body = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[i])) or "").lower()
        both = geom + " " + body
        if lm[i] >= 0:
            kind = "landmark"
        elif "pole" in geom:
            kind = "pole"
        elif geom.startswith("line") or "carpet" in both or "surround" in both:
            kind = "field"  # before "goal": the goal lines are field lines
        elif "ball" in both:
            kind = "ball"
        elif "goal" in both:
            kind = "goal"
        elif "marker" in both or "team" in both or "band" in both:
            kind = "marker"
        elif any(k in both for k in ("robot", "bot_", "head", "cam", "chassis", "wheel",
                                     "mast")):
            kind = "robot"
        elif any(k in both for k in ("carpet", "line", "surround", "field", "floor", "circle",
                                     "penalty")):
            kind = "field"
        else:
            kind = "clutter"
        out.append(kind)
    return np.array(out + ["none"])


def geom_ids(scene, view: ClutterView):
    """``(left, right)`` int64 geom id images of ``view`` (-1: none), actors placed."""
    return scene.geom_ids(np.asarray(view.pose), view.pan,
                          **_clutter_kw(view.robots, view.ball))


def visible_fractions(scene, view: ClutterView, labels=None) -> np.ndarray:
    """``(n_landmarks,)`` visible fraction of each landmark, the smallest over its two images
    of the share not hidden by anything (``scene.visible_fraction``) and of the share of its
    whole silhouette inside the image (segmented pixels over the sphere's image area: the
    border cuts too). 0 where not in view."""
    kw = _clutter_kw(view.robots, view.ball)
    pose = np.asarray(view.pose)
    labels = scene.segment_stereo(pose, view.pan, **kw) if labels is None else labels
    n = len(scene.landmarks)
    counts = [np.bincount(lab.ravel() + 1, minlength=n + 1)[1:] for lab in labels]
    area = _silhouettes(scene, pose, view.pan)[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        vis = np.minimum(np.nan_to_num(np.minimum(*counts) / area, nan=0.0), 1.0)
    vf = scene.visible_fraction(pose, view.pan, **kw)
    occl = np.array([min(vf[nm]) for nm in scene.landmarks], dtype=float)
    return np.minimum(vis, np.nan_to_num(occl, nan=0.0))


def _kind_at(ids, kinds, u, v):
    """The most common geom kind in the 3x3 pixels around ``(u, v)``."""
    H, W = ids.shape
    x, y = int(round(u)), int(round(v))
    patch = ids[max(0, y - 1):min(H, y + 2), max(0, x - 1):min(W, x + 2)].ravel()
    if patch.size == 0:
        return "outside"
    k = kinds[np.where(patch >= 0, patch, len(kinds) - 1)]
    vals, cnt = np.unique(k, return_counts=True)
    return str(vals[np.argmax(cnt)])


# --------------------------------------------------------------------------- the card
@dataclass(frozen=True)
class ClutterCard:
    """Rows of one evaluation: ``truth`` (one per view and landmark in view: ``view, name,
    range, visible, found``) and ``dets`` (one per detection: ``view, name, status, on``
    (geom kind under it), ``visible`` (of the landmark it is named after), ``z`` (largest
    ``|error| / sigma`` over the 4 coordinates; inf without ``cov``), ``nees2`` of
    ``(u_l, u_r)``), plus ``meta``."""

    meta: dict
    truth: dict = field(repr=False)
    dets: dict = field(repr=False)

    def _expected(self, min_visible, max_range, border):
        t = self.truth
        m = (t["visible"] >= min_visible) & (t["range"] < max_range)
        return m if border else m & ~t["at_border"]

    def recall(self, min_visible=0.8, max_range=2.0, *, border=False) -> float:
        """Share found of the landmarks at least ``min_visible`` visible (occluders and the
        image border both hide) within ``max_range`` m; ``border=False`` leaves out those
        whose silhouette touches the image border, which the detector drops by design
        (``localization.vision``: a border blob's centroid is biased)."""
        m = self._expected(min_visible, max_range, border)
        return float(np.mean(self.truth["found"][m])) if m.any() else math.nan

    def n_expected(self, min_visible=0.8, max_range=2.0, *, border=False) -> int:
        return int(np.sum(self._expected(min_visible, max_range, border)))

    def precision(self) -> float:
        s = self.dets["status"]
        return float(np.mean(s == "correct")) if s.size else math.nan

    def wrong_assignments(self) -> int:
        return int(np.sum(self.dets["status"] == "wrong"))

    def occluded_confident_wrong(self, max_visible=0.5, nsigma=3.0) -> int:
        """Detections of a landmark in view but less than ``max_visible`` visible whose error
        exceeds ``nsigma`` of their reported ``cov`` in some coordinate."""
        d = self.dets
        m = (d["visible"] > 0) & (d["visible"] < max_visible) & (d["status"] != "wrong")
        return int(np.sum(m & (d["z"] > nsigma)))

    def n_occluded_reported(self, max_visible=0.5) -> int:
        d = self.dets
        return int(np.sum((d["visible"] > 0) & (d["visible"] < max_visible)))

    def false_positives(self) -> dict[str, int]:
        """``{geom kind under it: count}`` of the false detections."""
        d = self.dets
        kinds, counts = np.unique(d["on"][d["status"] == "false"], return_counts=True)
        return {str(k): int(c) for k, c in zip(kinds, counts)}

    def distractor_reports(self) -> int:
        fp = self.false_positives()
        return sum(fp.get(k, 0) for k in DISTRACTOR_KINDS)

    def coverage(self) -> float:
        """Share of correct detections inside the 95 % chi-square gate of ``(u_l, u_r)``
        under their ``cov`` (0.95 when honest)."""
        d = self.dets
        m = (d["status"] == "correct") & np.isfinite(d["nees2"])
        return float(np.mean(d["nees2"][m] <= CHI2_95[2])) if m.any() else math.nan

    def criteria(self) -> dict[str, bool]:
        """Issue 15's done-when over these views."""
        return {"recall_80pct_visible_2m": self.recall() >= 0.95,
                "no_wrong_landmark": self.wrong_assignments() == 0,
                "no_occluded_confident_wrong": self.occluded_confident_wrong() == 0,
                "no_distractor_reported": self.distractor_reports() == 0}

    def summary(self) -> dict:
        """Everything the card reports, JSON-ready (NaN -> None)."""
        return _clean({"meta": dict(self.meta), "recall_80pct_visible_2m": self.recall(),
                "n_expected": self.n_expected(),
                "recall_80pct_visible_2m_with_border": self.recall(border=True),
                "n_expected_with_border": self.n_expected(border=True),
                "recall_all_visible_50pct": self.recall(0.5,
                                                                                       math.inf),
                "precision": self.precision(), "coverage_95": self.coverage(),
                "detections": int(self.dets["status"].size),
                "wrong_assignments": self.wrong_assignments(),
                "occluded_reported": self.n_occluded_reported(),
                "occluded_confident_wrong": self.occluded_confident_wrong(),
                "false_positives": self.false_positives(), "criteria": self.criteria()})

    def to_markdown(self) -> str:
        s = self.summary()
        f = lambda v: "–" if v is None or (isinstance(v, float) and math.isnan(v)) \
            else f"{100 * v:.1f} %"  # noqa: E731
        fp = ", ".join(f"{k} {v}" for k, v in s["false_positives"].items()) or "none"
        m = s["meta"]
        return "\n".join([
            f"# Clutter scorecard: world `{m['world']}`, camera `{m['camera']}`",
            "", f"`{m['version']}`, seed {m['seed']}, {m['views']} views, lighting "
            f"{m['lighting']}.", "",
            f"- recall (≥ 80 % visible, < 2 m): {f(s['recall_80pct_visible_2m'])} of "
            f"{s['n_expected']} away from the image border (with those at the border: "
            f"{f(s['recall_80pct_visible_2m_with_border'])} of {s['n_expected_with_border']})",
            f"- precision: {f(s['precision'])} of {s['detections']}",
            f"- 95 % gate coverage of correct detections: {f(s['coverage_95'])}",
            f"- wrong landmark: {s['wrong_assignments']}",
            f"- < 50 % visible reported: {s['occluded_reported']}, of them beyond 3σ: "
            f"{s['occluded_confident_wrong']}",
            f"- false positives by what they sit on: {fp}",
            f"- criteria: {s['criteria']}", ""])


def evaluate_clutter(detect: Callable, scene, views, *, progress=None, seed=None) -> ClutterCard:
    """Score ``detect(left, right) -> Mapping[name, Detection-like]`` on ``views``
    (:class:`ClutterView` list, e.g. :func:`make_clutter_views`) rendered in ``scene``.
    The scene's lighting is restored afterwards."""
    if not callable(detect):
        raise ValueError(f"detect must be a callable detect(left, right), got {detect!r}")
    names = list(scene.landmarks)
    index = {nm: i for i, nm in enumerate(names)}
    kinds = geom_kinds(scene)
    T = {k: [] for k in ("view", "name", "range", "visible", "found", "at_border")}
    D = {k: [] for k in ("view", "name", "status", "on", "visible", "z", "nees2")}
    before = getattr(scene, "lighting", None)
    it = progress(views) if progress is not None else views
    try:
        for vi, view in enumerate(it):
            if view.lighting is not None:
                scene.set_lighting(view.lighting)
            kw = _clutter_kw(view.robots, view.ball)
            pose = np.asarray(view.pose)
            left, right = scene.render_stereo(pose, view.pan,
                                              rng=np.random.default_rng(view.image_seed), **kw)
            out = detect(left, right)
            if not isinstance(out, Mapping):
                raise ValueError(f"detect must return a Mapping, got {type(out).__name__}")
            tp = scene.true_pixels(pose, view.pan)
            ids = geom_ids(scene, view)
            lab = scene._labels(ids)  # the scene's geom -> landmark rule
            seen = [np.bincount(x.ravel() + 1, minlength=len(names) + 1)[1:] > 0 for x in lab]
            vis = visible_fractions(scene, view, lab)
            edge = [np.isin(np.arange(len(names)), np.concatenate(
                [x[0], x[-1], x[:, 0], x[:, -1]])) for x in lab]
            rng_m, r_px, _ = _silhouettes(scene, pose, view.pan)
            tol = np.maximum(3.0, r_px)

            def at(uv, j):
                t = tp[names[j]]
                return bool(seen[0][j] and seen[1][j] and np.all(np.isfinite(t))
                            and math.hypot(uv[0] - t[0], uv[1] - t[1]) <= tol[j]
                            and math.hypot(uv[2] - t[2], uv[3] - t[3]) <= tol[j])
            found = set()
            for nm, det in out.items():
                uv, cov = _as_detection(nm, det)
                j = index.get(str(nm))
                if j is not None and at(uv, j):
                    status = "correct"
                    found.add(nm)
                else:
                    status = "wrong" if any(at(uv, k) for k in range(len(names)) if k != j) \
                        else "false"
                z, nees2 = math.inf, math.nan
                if j is not None and cov is not None and np.all(np.isfinite(tp[names[j]])):
                    e = uv - tp[names[j]]
                    z = float(np.max(np.abs(e) / np.sqrt(np.maximum(np.diag(cov), 1e-300))))
                    S = cov[np.ix_([0, 2], [0, 2])]
                    try:
                        nees2 = float(e[[0, 2]] @ np.linalg.solve(S, e[[0, 2]]))
                    except np.linalg.LinAlgError:
                        nees2 = math.inf
                for k, v in (("view", vi), ("name", str(nm)), ("status", status),
                             ("on", _kind_at(ids[0], kinds, uv[0], uv[1])),
                             ("visible", vis[j] if j is not None else 0.0), ("z", z),
                             ("nees2", nees2)):
                    D[k].append(v)
            for j, nm in enumerate(names):
                if not (seen[0][j] or seen[1][j]):
                    continue
                for k, v in (("view", vi), ("name", nm), ("range", rng_m[j]),
                             ("visible", vis[j]), ("found", nm in found),
                             ("at_border", bool(edge[0][j] or edge[1][j]))):
                    T[k].append(v)
    finally:
        if before is not None and any(v.lighting is not None for v in views):
            scene.set_lighting(before)
    truth = {k: np.asarray(v, dtype=dt) for (k, v), dt in zip(
        T.items(), (int, str, float, float, bool, bool))}
    dets = {k: np.asarray(v, dtype=dt) for (k, v), dt in zip(
        D.items(), (int, str, str, str, float, float, float))}
    meta = {"version": VERSION, "world": getattr(scene.config, "world", "plain"),
            "camera": scene.config.camera.name, "views": len(views), "seed": seed,
            "lighting": "randomised" if any(v.lighting is not None for v in views) else "fixed",
            "detector": getattr(detect, "__name__", type(detect).__name__)}
    return ClutterCard(meta, truth, dets)
