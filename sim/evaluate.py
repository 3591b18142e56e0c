"""One scorecard for any landmark detector, in either world: fixed, versioned views in, the
testbed's verdict out.

A detector is any callable ``detect(left, right) -> Mapping[name, Detection-like]``: each
record has at least ``ul, vl, ur, vr`` (attributes or keys; ideal pinhole pixels, i.e.
undistorted, as :func:`localization.vision.detect_landmarks` gives with ``rig=``) and
optionally ``cov``, the ``(4, 4)`` px^2 covariance of ``(u_l, v_l, u_r, v_r)``; each name is
one of the scene's landmarks. A name the scene does not have is a ``ValueError``, a record
without those fields a ``TypeError``.

Two view protocols, one card (:class:`Scorecard`):

* ``views-v1`` (:func:`make_views`, the default in the plain world): a seeded view set
  stratified by the target landmark's range (bins :data:`RANGE_BINS`, m, horizontal distance
  from the stereo centre), its bearing in the image (three strata across the field of view)
  and the motion during the exposure (static, moving, fast pan), plus hard cases on purpose:
  a landmark at the image border, one partly hidden behind another landmark's pole (the robot
  stands off the field, on the line through two landmarks), pure-noise frames (uniform random
  images) and blank frames (renders with no landmark in view). ``ViewSpec.version`` is
  ``views-v1+<hash of the generator's parameters>``: same version and seed, same views.
* ``clutter-v1`` (:func:`make_clutter_views`, the default in the robocup world): seeded random
  views among the world's other robots and ball (the camera robot at a random place, most
  views aiming its head near a landmark, the rest anywhere: goals, clutter), in a share of
  them one robot (or the ball) deliberately between the camera and a landmark, offset sideways
  so that it hides none, part or all of it; with a lighting randomisation each view draws its
  own hall lighting.

Ground truth is the scene's: ``true_pixels`` (ideal pinhole projection of each sphere centre)
and MuJoCo's segmentation, which gives each landmark's *visible fraction* (its segmented
pixels over the area of its unoccluded, unclipped silhouette, smaller of the two images; in
``clutter-v1`` also at most ``scene.visible_fraction``, its pixels over those it has with
nothing else drawn) and the *surface* under each detection (the geom kind at its left
centroid: ``ball``, ``goal``, ``robot``, ``marker``, ``field``, ``pole``, ``landmark``,
``clutter``, ``none`` for the sky; ``noise`` on a noise frame).

A detection named A is *correct* when A is in view in both images and the detection lies
within ``max(3 px, A's image radius)`` of A's true pixels in both; *wrong* (a wrong
assignment) when instead it lies at another landmark; otherwise *false*. Recall counts the
landmarks at least ``min_visible`` visible (``views-v1``: 0.9, every landmark; ``clutter-v1``:
0.8, leaving out those whose silhouette touches the image border, which the detector drops by
design). Downstream, each view's detections (by the names the detector gave) go to
:func:`localization.single_landmark_pose` (true heading + N(0, 3.5 deg^2) noise) and
:func:`localization.two_landmark_pose`, with ``sigma_u2`` the paper's 0.9 px^2 or the card's
measured spread (``downstream_sigma_u2="measured"``).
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
from localization.constants import SIGMA_U2_PAPER
from localization.geometry import angle_residual, world_to_robot

from .config import WORLDS
from .detectors import DETECTION_FIELDS, as_detections

VERSION = "views-v1"
CLUTTER_VERSION = "clutter-v1"
#: The view protocols: :func:`make_views`, :func:`make_clutter_views`.
PROTOCOLS = (VERSION, CLUTTER_VERSION)
#: Each world's default protocol.
DEFAULT_PROTOCOL = {"plain": VERSION, "robocup": CLUTTER_VERSION}
RANGE_BINS = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
KINDS = ("normal", "border", "occluded", "blank", "noise")
CLUTTER_KINDS = ("aimed", "random")
MOTIONS = ("static", "moving", "fast_pan")
#: Surfaces a landmark detection must never lie on.
DISTRACTOR_KINDS = ("ball", "goal", "robot", "marker")
HEADING_SIGMA_DEG = 3.5  # the paper's Fig. 3 (12.25 deg^2)
PAPER_SIGMA_U2 = SIGMA_U2_PAPER
CHI2_95 = {2: 5.991, 3: 7.815}
#: Meta keys the card keeps for its methods but does not report.
_INTERNAL_META = ("view_kinds", "landmarks")
#: The fields of a Detection-like record (``cov`` optional).
_COORDS = {name: i for i, name in enumerate(DETECTION_FIELDS)}
#: Each protocol's recall convention: ``(min_visible, count landmarks at the image border)``.
_RECALL = {VERSION: (0.9, True), CLUTTER_VERSION: (0.8, False)}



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
    ``(v_x, v_y, omega, pan_rate)``), its ``kind`` (:data:`KINDS` or :data:`CLUTTER_KINDS`)
    and ``motion_kind``, the landmark it aims at (``target``; None for blank/noise and random
    clutter views), ``image_seed`` (the camera noise / noise image), the world's other
    ``robots (n, 3)`` and ``ball (2,)`` (None: where the scene keeps them), its ``lighting``
    (None: the scene's) and the landmark an occluder was placed in front of (``occluded``)."""

    pose: tuple[float, float, float]
    pan: float
    motion: tuple[float, float, float, float] | None = None
    kind: str = "normal"
    motion_kind: str = "static"
    target: str | None = None
    image_seed: int = 0
    robots: np.ndarray | None = None
    ball: np.ndarray | None = None
    lighting: object = None
    occluded: str | None = None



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
    """``(left, right)`` uint8 images of ``view`` (camera noise from ``view.image_seed``) with
    its actors and lighting (the scene's lighting stays changed: :func:`evaluate` restores
    it)."""
    if view.kind == "noise":
        return noise_pair(view, scene.rig.height, scene.rig.width)
    if view.lighting is not None:
        scene.set_lighting(view.lighting)
    return scene.render_stereo(np.asarray(view.pose), view.pan,
                               rng=np.random.default_rng(view.image_seed), motion=view.motion,
                               robots=view.robots, ball=view.ball)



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
                       max_range: float = 2.5, robot_half_width: float = 0.06) -> list[View]:
    """``n`` seeded ``clutter-v1`` :class:`View` s of ``scene``'s world (module docstring):
    ``aimed_fraction`` of them aim near a landmark (within ``max_range`` m), the rest look
    anywhere; ``lighting_randomization`` (None: the scene's lighting) draws each view's own.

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
    from .calibration import random_clutter
    from .views import random_pose

    names = list(scene.landmarks)
    views = []
    for child in np.random.SeedSequence([int(seed), 0xC1A7]).spawn(int(n)):
        rng = np.random.default_rng(child)
        image_seed = int(rng.integers(2**63))
        occluded, target = None, None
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
        views.append(View(tuple(float(x) for x in pose), float(pan), None,
                          "aimed" if target is not None else "random", "static", target,
                          image_seed, robots, ball, lighting, occluded))
    return views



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
class Scorecard:
    """The verdict on one detector in either world: per-landmark truth rows, per-detection
    rows, timing and downstream pose rows (column arrays), plus ``meta``. Methods summarise
    them; :meth:`summary` and :meth:`to_markdown` give the protocol's report.

    ``truth``: one row per (view, landmark in view in either image): ``view, name, range (m),
    visible (fraction), found, error (4,) px, has_cov, nees (of (u_l, u_r)), at_border``.
    ``dets``: one row per reported detection: ``view, name, kind (the view's), status
    (correct / wrong / false), range (m: the true one, or f b / d for false ones), uv (4,),
    scene_frame (a rendered frame with landmarks: not blank or noise), surface (what it lies
    on), visible (of the landmark it is named after), z (largest |error| / sigma over the 4
    coordinates against that landmark; inf without cov), nees2``.
    """

    meta: dict
    truth: dict = field(repr=False)  # one row per (view, landmark in view)
    dets: dict = field(repr=False)  # one row per reported detection
    poses: dict = field(repr=False)  # one row per downstream estimate
    times_s: np.ndarray = field(repr=False)
    cpu_s: np.ndarray = field(repr=False)

    # --- selection
    @property
    def protocol(self) -> str:
        """The view protocol, :data:`PROTOCOLS`."""
        return self.meta["views_version"].split("+")[0]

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

    def _expected(self, range_bin=None, min_range=0.0, max_range=math.inf, min_visible=None,
                  max_visible=math.inf, border=None):
        t = self.truth
        default_visible, default_border = _RECALL[self.protocol]
        min_visible = default_visible if min_visible is None else min_visible
        m = self._range_mask(t["range"], range_bin, min_range, max_range) & \
            (t["visible"] >= min_visible) & (t["visible"] < max_visible)
        return m if (default_border if border is None else border) else m & ~t["at_border"]

    # --- detection quality
    def recall(self, max_range=math.inf, *, min_range=0.0, range_bin=None,
               min_visible=None, max_visible=math.inf, border=None) -> float:
        """Fraction of landmarks visible in ``[min_visible, max_visible)`` in both images, with
        range in ``[min_range, max_range)`` (or ``range_bin``: index or ``(lo, hi)``), that
        were found correctly. ``min_visible`` None: the protocol's (``views-v1`` 0.9,
        ``clutter-v1`` 0.8); ``border``: count the landmarks whose silhouette touches the image
        border (None: the protocol's, ``views-v1`` yes, ``clutter-v1`` no)."""
        m = self._expected(range_bin, min_range, max_range, min_visible, max_visible, border)
        return float(np.mean(self.truth["found"][m])) if m.any() else math.nan

    def n_expected(self, max_range=math.inf, **sel) -> int:
        """How many landmark rows :meth:`recall` (same arguments) counts."""
        return int(np.sum(self._expected(max_range=max_range, **sel)))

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
        """Fraction of detections inside the 95 % chi-square gate of (u_l, u_r) (0.95 when
        honest)."""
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

    def false_by_landmark(self) -> dict[str, int]:
        """``{landmark name: false detections reported under it}`` over every frame (noise and
        blank ones included; wrong assignments, which lie on another landmark, are not
        false), every landmark of the scene listed."""
        d = self.dets
        false = d["name"][d["status"] == "false"]
        return {nm: int(np.sum(false == nm)) for nm in self.meta["landmarks"]}

    def false_by_surface(self) -> dict[str, int]:
        """``{surface: count}`` of the false detections: the geom kind under each one's left
        centroid (``ball``, ``goal``, ``robot``, ``marker``, ``field``, ``pole``, ``clutter``,
        ``none`` for the sky; ``noise`` on a noise frame). Only surfaces that have some."""
        d = self.dets
        kinds, counts = np.unique(d["surface"][d["status"] == "false"], return_counts=True)
        return {str(k): int(c) for k, c in zip(kinds, counts)}

    def distractor_reports(self) -> int:
        """False detections on a distractor (:data:`DISTRACTOR_KINDS`: ball, goals, robots,
        team markers)."""
        fp = self.false_by_surface()
        return sum(fp.get(k, 0) for k in DISTRACTOR_KINDS)

    def occluded_confident_wrong(self, max_visible=0.5, nsigma=3.0) -> int:
        """Detections of a landmark in view but less than ``max_visible`` visible whose error
        exceeds ``nsigma`` of their reported ``cov`` in some coordinate (or that report no
        ``cov``)."""
        d = self.dets
        m = (d["visible"] > 0) & (d["visible"] < max_visible) & (d["status"] != "wrong")
        return int(np.sum(m & (d["z"] > nsigma)))

    def n_occluded_reported(self, max_visible=0.5) -> int:
        """Detections of a landmark in view but less than ``max_visible`` visible."""
        d = self.dets
        return int(np.sum((d["visible"] > 0) & (d["visible"] < max_visible)))

    def _detection_gate_coverage(self) -> float:
        d = self.dets
        m = (d["status"] == "correct") & np.isfinite(d["nees2"])
        return float(np.mean(d["nees2"][m] <= CHI2_95[2])) if m.any() else math.nan

    def criteria(self) -> dict[str, bool]:
        """The cluttered world's pass criteria: recall >= 95 % of the landmarks at least 80 %
        visible within 2 m (away from the image border); no wrong assignment; no detection
        of a landmark less than half visible beyond 3 sigma of its cov; no distractor
        reported."""
        return {"recall_80pct_visible_2m": self.recall(2.0, min_visible=0.8, border=False)
                >= 0.95,
                "no_wrong_landmark": self.wrong_assignments() == 0,
                "no_occluded_confident_wrong": self.occluded_confident_wrong() == 0,
                "no_distractor_reported": self.distractor_reports() == 0}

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
        """Everything the card reports, as plain JSON-able numbers (NaN -> None): per range
        bin and overall (``views-v1``), or the cluttered world's figures (``clutter-v1``)."""
        if self.protocol == CLUTTER_VERSION:
            return self._clutter_summary()
        out = {
            "meta": {k: v for k, v in self.meta.items() if k not in _INTERNAL_META},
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
            "by_range": self._range_rows(),
        }
        return _clean(out)

    def _range_rows(self) -> list[dict]:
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
        return rows

    def _clutter_summary(self) -> dict:
        return _clean({
            "meta": {k: v for k, v in self.meta.items() if k not in _INTERNAL_META},
            "recall_80pct_visible_2m": self.recall(2.0),
            "n_expected": self.n_expected(2.0),
            "recall_80pct_visible_2m_with_border": self.recall(2.0, border=True),
            "n_expected_with_border": self.n_expected(2.0, border=True),
            "recall_all_visible_50pct": self.recall(min_visible=0.5),
            "precision": self.precision(), "coverage_95": self._detection_gate_coverage(),
            "detections": int(self.dets["status"].size),
            "wrong_assignments": self.wrong_assignments(),
            "occluded_reported": self.n_occluded_reported(),
            "occluded_confident_wrong": self.occluded_confident_wrong(),
            "false_by_surface": self.false_by_surface(),
            "false_by_landmark": self.false_by_landmark(),
            "criteria": self.criteria()})

    def to_json(self, **kw) -> str:
        return json.dumps(self.summary(), indent=kw.pop("indent", 1), **kw)

    def to_markdown(self) -> str:
        """The card as a markdown page."""
        if self.protocol == CLUTTER_VERSION:
            return self._clutter_markdown()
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
                 f"{f(o['time_per_pair_ms_mean'], 1)} ms, max "
                 f"{f(o['time_per_pair_ms_max'], 0)} ms).",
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

    def _clutter_markdown(self) -> str:
        s = self.summary()
        f = lambda v: "–" if v is None else f"{100 * v:.1f} %"  # noqa: E731
        fp = ", ".join(f"{k} {v}" for k, v in s["false_by_surface"].items()) or "none"
        fl = ", ".join(f"{k} {v}" for k, v in s["false_by_landmark"].items() if v) or "none"
        m = s["meta"]
        return "\n".join([
            f"# Scorecard: {m['detector']} · camera `{m['camera']}` · world `{m['world']}`",
            "", f"View set `{m['views_version']}`, seed {m['seed']}, {m['views']} views, "
            f"lighting {m['lighting']}.", "",
            f"- recall (≥ 80 % visible, < 2 m): {f(s['recall_80pct_visible_2m'])} of "
            f"{s['n_expected']} away from the image border (with those at the border: "
            f"{f(s['recall_80pct_visible_2m_with_border'])} of {s['n_expected_with_border']})",
            f"- precision: {f(s['precision'])} of {s['detections']}",
            f"- 95 % gate coverage of correct detections: {f(s['coverage_95'])}",
            f"- wrong landmark: {s['wrong_assignments']}",
            f"- < 50 % visible reported: {s['occluded_reported']}, of them beyond 3σ: "
            f"{s['occluded_confident_wrong']}",
            f"- false detections by what they lie on: {fp}",
            f"- false detections by the landmark they were reported as: {fl}",
            f"- criteria: {s['criteria']}", ""])

    def figure(self, path) -> None:
        """One PNG: recall / precision, pixel bias ± spread and downstream error by range."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        s = _clean(self._range_rows())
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
        fig.suptitle(f"{self.meta['detector']} · {self.meta['camera']} · "
                     f"{self.meta['views_version']}")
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
    """The built-in detector as the rendered sensor runs it: :attr:`sim.scene.SoccerScene.detector`
    (palette, rig, landmark shapes and the camera's pixel-noise model bound), wrapped like
    anyone's."""
    return scene.detector



def make_scene(camera="robot_qvga", world="plain"):
    """The scene a card is computed in; ``world`` must be one of :data:`sim.config.WORLDS`."""
    _check_world(world)
    from .config import SceneConfig
    from .scene import SoccerScene
    return SoccerScene(SceneConfig(camera=camera, world=world))


def _check_world(world):
    if world not in WORLDS:
        raise ValueError(f"world={world!r} is not one of the worlds {list(WORLDS)}")


_DEFAULT = object()


def evaluate(detect, *, camera="robot_qvga", world="plain", views=500, seed=0,
             protocol=None, lighting_randomization=_DEFAULT, scene=None,
             spec: ViewSpec = ViewSpec(), downstream_sigma_u2=PAPER_SIGMA_U2,
             progress=None, name=None) -> Scorecard:
    """Score ``detect(left, right) -> Mapping[name, Detection-like]`` on a standard view set.

    Args:
        detect: the detector, or ``"builtin"`` for :func:`builtin_detector`.
        camera: a :data:`sim.camera.PRESETS` name (or CameraModel); world: one of
            :data:`sim.config.WORLDS`.
        views: the number of views (or a list of :class:`View`); seed: the view set's seed.
        protocol: ``"views-v1"`` (:func:`make_views`) or ``"clutter-v1"``
            (:func:`make_clutter_views`); None: the world's (:data:`DEFAULT_PROTOCOL`).
        lighting_randomization: ``clutter-v1``'s per-view lighting: a
            :class:`sim.lighting.LightingRandomization` (default: its defaults) or None (the
            scene's lighting throughout). ``views-v1`` keeps the scene's lighting.
        scene: an open scene to reuse (its camera and world are used, ``camera`` and
            ``world`` ignored); its lighting is restored afterwards.
        spec: ``views-v1``'s generator parameters.
        downstream_sigma_u2: px^2 for the estimators, or ``"measured"`` (the card's spread).
        progress: optional callable ``progress(iterable) -> iterable`` (e.g. ``tqdm``).
        name: the detector's name on the card (default: its ``__name__``).

    Raises:
        ValueError: a bad argument, or the detector returned a landmark name the scene does
            not have (the message lists the scene's names) or non-finite pixels.
        TypeError: the detector returned something that is not a Mapping of Detection-like
            records (the message names the fields, :data:`DETECTION_FIELDS` and ``cov``).
    """
    if not (isinstance(downstream_sigma_u2, str) and downstream_sigma_u2 == "measured"):
        try:
            ok = float(downstream_sigma_u2) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError("downstream_sigma_u2 must be a positive number (px^2) or "
                             f"'measured', got {downstream_sigma_u2!r}")
    if scene is None:
        _check_world(world)
    else:
        world = getattr(scene.config, "world", "plain")
    protocol = DEFAULT_PROTOCOL[world] if protocol is None else protocol
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol={protocol!r} is not one of {list(PROTOCOLS)}")
    if lighting_randomization is _DEFAULT:
        if protocol == CLUTTER_VERSION:
            from .lighting import LightingRandomization
            lighting_randomization = LightingRandomization()
        else:
            lighting_randomization = None
    elif lighting_randomization is not None and protocol != CLUTTER_VERSION:
        raise ValueError(f"lighting_randomization is a {CLUTTER_VERSION} option; protocol "
                         f"{protocol!r} keeps the scene's lighting")
    own = scene is None
    if own:
        scene = make_scene(camera, world)
    before, vs = scene.lighting, []
    try:
        if isinstance(detect, str) and detect == "builtin":
            detect = builtin_detector(scene)
        if not callable(detect):
            raise ValueError(f"detect must be a callable detect(left, right), got {detect!r}")
        if isinstance(views, Sequence):
            vs = list(views)
        elif protocol == CLUTTER_VERSION:
            vs = make_clutter_views(scene, views, seed,
                                    lighting_randomization=lighting_randomization)
        else:
            vs = make_views(scene, views, seed, spec)
        truth, dets, times, cpu = _run(scene, detect, vs, protocol, progress)
    finally:
        if any(v.lighting is not None for v in vs):
            scene.set_lighting(before)
        if own:
            scene.close()
    meta = {"detector": name or getattr(detect, "__name__", type(detect).__name__),
            "camera": scene.config.camera.name, "world": world,
            "views_version": spec.version if protocol == VERSION else protocol,
            "seed": int(seed), "views": len(vs),
            "range_bins": list(spec.range_bins) + [math.inf],
            "view_kinds": [v.kind for v in vs], "landmarks": list(scene.landmarks)}
    if protocol == CLUTTER_VERSION:
        meta["lighting"] = ("randomised" if any(v.lighting is not None for v in vs)
                            else "fixed")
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


def _view_truth(scene, view, protocol):
    """One rendered view's ground truth: ``(true pixels {name: (4,)}, ids (left, right),
    counts [(n,), (n,)] segmented pixels per landmark, visible (n,), at_border (n,),
    range (n,) m, tolerance (n,) px)``."""
    pose = np.asarray(view.pose)
    tp = scene.true_pixels(pose, view.pan)
    ids = scene.geom_ids(pose, view.pan, robots=view.robots, ball=view.ball)
    labels = scene._labels(ids)  # the scene's geom -> landmark rule
    n = len(scene.landmarks)
    counts = [np.bincount(lab.ravel() + 1, minlength=n + 1)[1:] for lab in labels]
    rng_m, r_px, area = _silhouettes(scene, pose, view.pan)
    with np.errstate(invalid="ignore", divide="ignore"):
        vis = np.minimum(np.nan_to_num(np.minimum(counts[0], counts[1]) / area, nan=0.0), 1.0)
    if protocol == CLUTTER_VERSION:  # also what the occluders hide of it (its alone render)
        vf = scene.visible_fraction(pose, view.pan, robots=view.robots, ball=view.ball)
        occl = np.array([min(vf[nm]) for nm in scene.landmarks], dtype=float)
        vis = np.minimum(vis, np.nan_to_num(occl, nan=0.0))
    edge = [np.isin(np.arange(n), np.concatenate([x[0], x[-1], x[:, 0], x[:, -1]]))
            for x in labels]
    return tp, ids, counts, vis, edge[0] | edge[1], rng_m, np.maximum(3.0, r_px)


def _run(scene, detect, views, protocol, progress):
    rig, names = scene.rig, list(scene.landmarks)
    kinds = geom_kinds(scene)
    T = {k: [] for k in ("view", "name", "range", "visible", "found", "error", "has_cov",
                         "nees", "at_border")}
    D = {k: [] for k in ("view", "name", "kind", "status", "range", "uv", "scene_frame",
                         "surface", "visible", "z", "nees2")}
    times, cpu = [], []
    it = progress(views) if progress is not None else views
    for vi, view in enumerate(it):
        left, right = render_view(scene, view)
        c0, t0 = time.process_time(), time.perf_counter()
        out = detect(left, right)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        parsed = as_detections(out, names)
        if view.kind == "noise":
            for nm, (uv, _) in parsed.items():
                _det_row(D, view=vi, name=nm, kind=view.kind, status="false",
                         range=rig.f * rig.baseline / max(uv[0] - uv[2], 1e-9), uv=uv,
                         scene_frame=False, surface="noise", visible=0.0, z=math.inf,
                         nees2=math.nan)
            continue
        tp, ids, counts, vis, border, rng_m, tol = _view_truth(scene, view, protocol)

        def at(uv, j):
            t = tp[names[j]]
            return bool(counts[0][j] > 0 and counts[1][j] > 0 and np.all(np.isfinite(t))
                        and math.hypot(uv[0] - t[0], uv[1] - t[1]) <= tol[j]
                        and math.hypot(uv[2] - t[2], uv[3] - t[3]) <= tol[j])
        found = {}
        for nm, (uv, cov) in parsed.items():
            j = names.index(nm)
            if at(uv, j):
                status, r = "correct", rng_m[j]
                found[nm] = (uv, cov)
            else:
                other = [k for k in range(len(names)) if k != j and at(uv, k)]
                status = "wrong" if other else "false"
                r = rng_m[other[0]] if other else rig.f * rig.baseline / max(uv[0] - uv[2], 1e-9)
            z, nees2 = math.inf, math.nan
            if cov is not None and np.all(np.isfinite(tp[nm])):
                e = uv - tp[nm]
                z = float(np.max(np.abs(e) / np.sqrt(np.maximum(np.diag(cov), 1e-300))))
                nees2 = _nees2(e, cov)
            _det_row(D, view=vi, name=nm, kind=view.kind, status=status, range=r, uv=uv,
                     scene_frame=view.kind != "blank",
                     surface=_kind_at(ids[0], kinds, uv[0], uv[1]), visible=vis[j], z=z,
                     nees2=nees2)
        for j, nm in enumerate(names):
            if counts[0][j] == 0 and counts[1][j] == 0:
                continue  # not in view
            hit = nm in found
            err = found[nm][0] - tp[nm] if hit else np.full(4, np.nan)
            cov = found[nm][1] if hit else None
            for k, v in (("view", vi), ("name", nm), ("range", rng_m[j]), ("visible", vis[j]),
                         ("found", hit), ("error", err), ("has_cov", cov is not None),
                         ("nees", _nees2(err, cov) if cov is not None else math.nan),
                         ("at_border", bool(border[j]))):
                T[k].append(v)
    truth = {k: np.asarray(v) for k, v in T.items()}
    truth["name"] = np.array(T["name"], dtype=object)
    truth["error"] = np.array(T["error"], dtype=float).reshape(-1, 4)
    for k, dt in (("found", bool), ("has_cov", bool), ("range", float), ("visible", float),
                  ("nees", float), ("view", int), ("at_border", bool)):
        truth[k] = np.asarray(T[k], dtype=dt)
    dets = {k: np.asarray(v) for k, v in D.items()}
    dets["uv"] = np.asarray(D["uv"], dtype=float).reshape(-1, 4)
    for k, dt in (("status", str), ("kind", str), ("surface", str), ("name", str),
                  ("range", float), ("visible", float), ("z", float), ("nees2", float),
                  ("scene_frame", bool), ("view", int)):
        dets[k] = np.asarray(D[k], dtype=dt)
    return truth, dets, np.asarray(times), np.asarray(cpu)


def _nees2(e, cov) -> float:
    """``e[[0, 2]]^T S^-1 e[[0, 2]]`` of the ``(u_l, u_r)`` block ``S`` of ``cov`` (inf where
    singular)."""
    S = cov[np.ix_([0, 2], [0, 2])]
    try:
        return float(e[[0, 2]] @ np.linalg.solve(S, e[[0, 2]]))
    except np.linalg.LinAlgError:
        return math.inf


def _det_row(D, **row):
    for k, v in row.items():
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
