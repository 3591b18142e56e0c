"""Colour calibration on site: fit the landmark palette from a few labelled frames.

Real teams calibrate their colour tables at the venue, under its lights, from a few frames
in which a person marks the landmarks. Here MuJoCo's segmentation is that person:

1. :func:`calibration_views` draws views that aim at a landmark, with the world's other
   robots and ball placed at random (the distractors a colour table must learn to refuse);
   with ``lighting_randomization`` each frame gets its own hall lighting.
2. :func:`labelled_frame` renders one view through the scene's camera and labels it from the
   segmentation: the landmark spheres' pixels (eroded by one pixel: the blurred rim mixes
   with what is behind) are their class; everything else, the goals, ball and team markers
   included, is background, except a two-pixel ring around each sphere (ambiguous).
3. :func:`calibrate_palette` fits :meth:`localization.vision.Palette.fit` with those labels:
   HSV classes from the landmark pixels, widened to contain the nominal colours' classes
   (``prior=scene.nominal_palette``), then each look-up-table cell where the background is more
   likely than the class is cleared and the core table is learnt from the landmark pixels
   (``background=``).

A palette fitted over the environment's default lighting randomisation survives it without
re-fitting; ``scripts/calibrate_palette.py`` writes one (``Palette.save``), and
``assets/palettes/robocup.npz`` is the shipped robocup palette (:func:`shipped_palette`).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from localization.geometry import angle_residual

from ._assets import assets_dir

__all__ = ["calibration_views", "labelled_frame", "calibrate_palette", "palette_path",
           "shipped_palette", "random_clutter", "CalibrationView"]

_ERODE = np.ones((3, 3), np.uint8)
_RING = np.ones((5, 5), np.uint8)


class CalibrationView(tuple):
    """``(pose (3,), pan, robots (n, 3) or None, ball (2,) or None, lighting or None)``."""

    __slots__ = ()

    def __new__(cls, pose, pan, robots=None, ball=None, lighting=None):
        return super().__new__(cls, (pose, pan, robots, ball, lighting))

    pose = property(lambda self: self[0])
    pan = property(lambda self: self[1])
    robots = property(lambda self: self[2])
    ball = property(lambda self: self[3])
    lighting = property(lambda self: self[4])


def random_clutter(scene, rng: np.random.Generator, *, keep_clear=None, clearance: float = 0.25):
    """Random poses of the world's other robots ``(n, 3)`` and the ball ``(2,)`` on the field
    (``(None, None)`` in the plain world). ``keep_clear``: an ``(x, y)`` (the camera robot)
    that nothing is placed within ``clearance`` m of."""
    n = int(getattr(scene, "n_robots", 0))
    has_ball = getattr(scene, "ball_home", None) is not None
    if n == 0 and not has_ball:
        return None, None
    cfg = scene.config
    hl, hw = cfg.field_length / 2, cfg.field_width / 2

    def spot():
        for _ in range(100):
            xy = rng.uniform([-hl, -hw], [hl, hw])
            if keep_clear is None or math.hypot(*(xy - np.asarray(keep_clear)[:2])) >= clearance:
                return xy
        return xy
    robots = np.array([[*spot(), rng.uniform(-math.pi, math.pi)] for _ in range(n)],
                      dtype=float).reshape(-1, 3)
    return robots, (spot() if has_ball else None)


def calibration_views(scene, n_frames: int, rng: np.random.Generator, *,
                      lighting_randomization=None, max_range: float = 2.0):
    """``n_frames`` :class:`CalibrationView` s aiming at the landmarks in turn, from 0.3 m to
    ``max_range`` m, with random clutter and, with ``lighting_randomization`` (anything with
    ``sample(rng)``), a lighting drawn per frame."""
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if lighting_randomization is not None and not hasattr(lighting_randomization, "sample"):
        raise ValueError("lighting_randomization must have sample(rng) (a "
                         f"LightingRandomization), got {type(lighting_randomization).__name__}")
    cfg, rig = scene.config, scene.rig
    hl, hw = cfg.field_length / 2, cfg.field_width / 2
    pan_lim = 0.9 * math.radians(cfg.pan_limit_deg)
    names = list(scene.landmarks)
    views = []
    for i in range(int(n_frames)):
        lm = np.asarray(scene.landmarks[names[i % len(names)]].position[:2])
        for _ in range(200):  # a stand-point on the field
            d = rng.uniform(0.3, max_range)
            direction = rng.uniform(-math.pi, math.pi)
            xy = lm - d * np.array([math.cos(direction), math.sin(direction)])
            if abs(xy[0]) <= hl and abs(xy[1]) <= hw:
                break
        pan = float(rng.uniform(-pan_lim, pan_lim))
        theta = float(angle_residual(direction - pan + rng.uniform(-0.35, 0.35) * rig.hfov, 0.0))
        robots, ball = random_clutter(scene, rng, keep_clear=xy)
        lighting = None if lighting_randomization is None else lighting_randomization.sample(rng)
        views.append(CalibrationView(np.array([xy[0], xy[1], theta]), pan, robots, ball, lighting))
    return views


def _clutter_kw(robots, ball):
    """The scene's clutter keywords, only where given (the plain world takes none)."""
    kw = {}
    if robots is not None:
        kw["robots"] = robots
    if ball is not None:
        kw["ball"] = ball
    return kw


def labelled_frame(scene, view, rng: np.random.Generator):
    """Render ``view`` (a :class:`CalibrationView`; its lighting is set on the scene) and
    label it from the segmentation.

    Returns:
        ``[(image, {name: class mask}, background mask), ...]`` for the left and right image.
    """
    if view.lighting is not None:
        scene.set_lighting(view.lighting)
    kw = _clutter_kw(view.robots, view.ball)
    images = scene.render_stereo(view.pose, view.pan, rng=rng, **kw)
    labels = scene.segment_stereo(view.pose, view.pan, **kw)
    out = []
    for img, lab in zip(images, labels):
        masks, any_lm = {}, (lab >= 0).astype(np.uint8)
        for k, name in enumerate(scene.landmarks):
            m = (lab == k).astype(np.uint8)
            if m.any():
                masks[name] = cv2.erode(m, _ERODE).astype(bool)
        background = cv2.dilate(any_lm, _RING) == 0
        out.append((img, masks, background))
    return out


def calibrate_palette(scene, n_frames: int, rng: np.random.Generator, *,
                      lighting_randomization=None, views=None, progress=None, **fit_kw):
    """Fit the scene's landmark palette from ``n_frames`` labelled frames (module docstring).

    Args:
        scene: a :class:`sim.scene.SoccerScene` (plain or robocup world).
        n_frames: stereo frames to render (each gives two labelled images).
        rng: draws the views, clutter, lighting and camera noise.
        lighting_randomization: e.g. the env's default ``LightingRandomization``: each frame
            its own lighting (a palette that survives it); None: the scene's current lighting.
        views: explicit :class:`CalibrationView` s instead of drawing ``n_frames``.
        progress: optional ``progress(iterable) -> iterable`` (e.g. ``tqdm``).
        **fit_kw: options of :meth:`localization.vision.Palette.fit`.

    The scene's lighting is restored afterwards.
    """
    from localization.vision import Palette

    if views is None:
        views = calibration_views(scene, n_frames, rng,
                                  lighting_randomization=lighting_randomization)
    before = getattr(scene, "lighting", None)
    images, masks, background = [], [], []
    try:
        for view in (progress(views) if progress is not None else views):
            for img, m, bg in labelled_frame(scene, view, rng):
                images.append(img)
                masks.append(m)
                background.append(bg)
    finally:
        if before is not None and any(v.lighting is not None for v in views):
            scene.set_lighting(before)
    missing = [n for n in scene.landmarks if not any(n in m for m in masks)]
    if missing:
        raise ValueError(f"no labelled pixels of {missing} in {len(views)} frames: use more "
                         "frames")
    fit_kw.setdefault("background", background)
    # the nominal colours' boxes, widened by the data
    fit_kw.setdefault("prior", scene.nominal_palette)
    # A rim pixel blends landmark and background: refuse a cell only where the background
    # is twice as likely (measured: ratio 1 notches far blobs into failing the shape gate).
    fit_kw.setdefault("max_background_ratio", 2.0)
    return Palette.fit(images, masks, **fit_kw)


def palette_path(world: str) -> "Path":  # noqa: F821
    """The shipped palette file of a world (``assets/palettes/<world>.npz``)."""
    return assets_dir() / "palettes" / f"{world}.npz"


def shipped_palette(world: str):
    """The palette shipped for ``world`` (fitted over the default lighting randomisation by
    ``scripts/calibrate_palette.py``)."""
    from localization.vision import Palette

    path = palette_path(world)
    if not path.is_file():
        raise ValueError(f"no palette shipped for world {world!r} ({path}); fit one with "
                         "scripts/calibrate_palette.py")
    return Palette.load(path)
