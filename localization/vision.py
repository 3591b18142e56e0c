"""Colour-landmark detection in a rectified stereo pair (the only OpenCV module).

Pipeline, per image (robot-soccer style colour segmentation):

1. *Classify* pixels with one look-up table for all colours: RGB is quantised
   to ``bits`` bits per channel and indexes a precomputed class table
   (:class:`Palette`; 0 = background, ``k + 1`` = landmark ``k``).
2. A *coarse pass* classifies every 2nd pixel of every 2nd row and gives one
   region of interest (ROI) per colour; only ROIs are classified at full
   resolution. Any blob containing a 2x2 pixel square is seen by the coarse
   pass, so nothing the shape gate would accept is missed. (Cost: one compiled loop,
   :mod:`localization._vision_kernels`; the right image is searched only in the rows where
   a blob that can pair with a left one lies.)
3. *Clean* each class mask: holes (specular highlights) are filled, specks
   below ``min_area`` are dropped; then 8-connected components (numbered, and measured, as
   ``cv2.connectedComponentsWithStats`` and ``cv2.moments`` would; one compiled loop).
4. *Shape gate* (the landmark is a sphere, so its blob is an ellipse close to
   a disc): elongation ``sqrt(lambda_max / lambda_min)`` of the second
   moments at most ``max_elongation`` and, for blobs of at least
   ``shape_min_area`` pixels, overlap (IoU) with the ellipse of the same
   moments at least ``min_ellipse_iou``. Lines, bars, rectangles and heavily
   occluded discs fail it. *Colour evidence*: at least ``min_core_fraction`` of the
   blob's pixels must be strong members of the class (``Palette.core``); a landmark's
   blob is, a speck of sensor noise that falls in a class mostly is not. (Not a large
   ``min_area``: far landmarks are small.)
5. *Sub-pixel centroid* (of the two blobs of each detection, once paired in 6 and gated in
   7, which judge the binary mask's centroid) from the pixels' coverage of the landmark's
   colour (:func:`soft_centroid`: the rim's partial pixels weighted by how much of the
   colour they hold), not the binary mask's moments, whose error is periodic in the blob's
   sub-pixel position (period 1 px, and 2 px with a Bayer mosaic or 4:2:2 chroma) and
   biases the disparity. The shape measures stay the binary mask's.
6. *Stereo pairing by identity*: for each colour the left/right candidate pair
   with ``|v_l - v_r| <= max_dv``, disparity ``u_l - u_r > 0`` and area ratio
   at least ``min_area_ratio`` is kept (largest area wins if several pass).
7. *Physical gates* (with ``rig=``; :class:`PhysicalGate`): the disparity lies in
   ``[rig.min_disparity, f b / Z_min]``; with the landmark's :class:`LandmarkShape`
   (``shapes=``) also the image radius ``sqrt(area / pi)`` of each blob agrees with the
   sphere's ``f R / Z = R d / b`` and the row ``v`` with its height,
   ``o_v + (h_cam - h) d / b`` (the head does not tilt), within tolerances that the
   camera's blur and noise explain.

Documented behaviour for hard cases:

* **Image border**: a blob whose bounding box touches the image border (its
  centroid would be biased) is *dropped*, never reported.
* **Partial occlusion** (:class:`OcclusionPolicy`): a landmark whose blob misses
  more than half of its disc (estimated from the blob's major axis and the
  disparity's sphere size) is dropped; a less occluded one that still looks like
  an ellipse and agrees in area with the other image is reported, its ``cov``
  grown by the centroid shift the hidden part can cause. Heavier occlusion also
  fails the shape gate or the left/right area check.
* **Light level**: classification uses hue and saturation with a low value
  floor, so a uniformly dimmer or brighter scene gives the same detections.
* **Distractors** of a landmark's colour: rejected when their blob is not
  disc-like (see 4). A same-coloured *disc* cannot be told apart by shape.

Pixel convention as in :mod:`localization.rig`: pixel centres at integers,
u to the right, v down.
"""
from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict, dataclass
from typing import Mapping, NamedTuple, Sequence

import cv2
import numpy as np

from .pixelnoise import PixelNoiseModel

__all__ = ["ColourClass", "Palette", "Detection", "Blob", "LandmarkShape", "PhysicalGate",
           "OcclusionPolicy", "missing_fraction", "occlusion_cov",
           "PixelNoiseModel", "blob_noise", "classify", "find_blobs", "segment", "soft_centroid",
           "sphere_centre", "detect_landmarks"]

_COARSE_STEP = 2
# The four 2x2 squares of a coarse sample's 3x3 full-resolution neighbourhood (row-major
# indices into the nine) that contain its centre, and which 9-bit neighbourhood patterns
# (bit i: neighbour i is of the class) hold one of them.
_SQUARES = np.array([[0, 1, 3, 4], [1, 2, 4, 5], [3, 4, 6, 7], [4, 5, 7, 8]])
_HAS_SQUARE = (((np.arange(512)[:, None, None] >> _SQUARES) & 1).all(axis=2).any(axis=1))
_HAS_SQUARE.flags.writeable = False


def _kernels():
    """The compiled loops (:mod:`localization._vision_kernels`), imported on first use: Numba's
    import (~0.5 s) is paid only by a process that detects something."""
    from . import _vision_kernels
    return _vision_kernels


# cv2.undistortPoints runs 5 fixed iterations by default, too few for k1 ~ -0.2 at the corners
# (sim.camera builds its distortion map with the same criteria).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)


# --------------------------------------------------------------------------- colours
def rgb_to_hsv(rgb):
    """Float RGB ``(..., 3)`` in [0, 1] -> ``(hue_deg in [0, 360), saturation, value)``."""
    rgb = np.asarray(rgb, dtype=float)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx = rgb.max(axis=-1)
    mn = rgb.min(axis=-1)
    c = mx - mn
    safe_c = np.where(c > 0, c, 1.0)
    h = np.where(mx == r, ((g - b) / safe_c) % 6.0,
                 np.where(mx == g, (b - r) / safe_c + 2.0, (r - g) / safe_c + 4.0))
    h = np.where(c > 0, h * 60.0, 0.0) % 360.0
    s = np.where(mx > 0, c / np.where(mx > 0, mx, 1.0), 0.0)
    return h, s, mx


def _hue_distance(h1, h2):
    """Absolute circular hue difference in degrees, in [0, 180]."""
    d = np.abs(np.asarray(h1, dtype=float) - np.asarray(h2, dtype=float)) % 360.0
    return np.minimum(d, 360.0 - d)


@dataclass(frozen=True)
class ColourClass:
    """One landmark colour as a box in HSV: ``|hue - hue_deg| <= hue_tol_deg``
    (circular), ``saturation >= min_saturation``, ``value >= min_value``."""

    name: str
    hue_deg: float
    hue_tol_deg: float
    min_saturation: float = 0.45
    min_value: float = 0.10

    def __post_init__(self):
        for attr in ("hue_deg", "hue_tol_deg", "min_saturation", "min_value"):
            v = getattr(self, attr)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"ColourClass {self.name!r}: {attr} must be finite, got {v!r}")
        if not 0 < self.hue_tol_deg <= 180:
            raise ValueError(f"ColourClass {self.name!r}: hue_tol_deg must be in (0, 180]")
        if not (0 <= self.min_saturation <= 1 and 0 <= self.min_value <= 1):
            raise ValueError(f"ColourClass {self.name!r}: min_saturation and min_value must "
                             "be in [0, 1]")

    def contains(self, h, s, v):
        """Membership of HSV values (arrays broadcast) in this class."""
        return ((_hue_distance(h, self.hue_deg) <= self.hue_tol_deg)
                & (s >= self.min_saturation) & (v >= self.min_value))


@dataclass(frozen=True, eq=False)
class Palette:
    """Landmark colour classes and the RGB class look-up table built from them.

    Attributes:
        classes: one :class:`ColourClass` per landmark; class index ``k`` (in
            this order) is stored in the table as ``k + 1``; 0 is background.
        lut: ``(2 ** (3 * bits),)`` uint8, read-only: class of each quantised
            RGB cell, indexed by ``(r >> s) << 2b | (g >> s) << b | (b >> s)``
            with ``s = 8 - bits``.
        bits: bits per channel of the quantisation.
        core: ``(2 ** (3 * bits),)`` bool, read-only: the cell is a *strong* member of its
            class (hue within half the class's tolerance, saturation at least halfway
            from the class's floor to 1). Built from ``classes`` when not given. A real
            landmark's blob is mostly core pixels; a speck of sensor noise that happens
            to fall in a class is not (see :class:`Blob`, ``core_fraction``).
    """

    classes: tuple
    lut: np.ndarray
    bits: int = 6
    core: np.ndarray | None = None

    def __post_init__(self):
        if not 1 <= len(self.classes) <= 254:
            raise ValueError("Palette.classes: need 1 to 254 colour classes")
        names = [c.name for c in self.classes]
        if len(set(names)) != len(names):
            raise ValueError(f"Palette.classes: names must be unique, got {names}")
        if not (isinstance(self.bits, int) and 3 <= self.bits <= 8):
            raise ValueError(f"Palette.bits must be an int in [3, 8], got {self.bits!r}")
        lut = self.lut
        if (not isinstance(lut, np.ndarray) or lut.dtype != np.uint8
                or lut.shape != (1 << (3 * self.bits),)):
            raise ValueError(f"Palette.lut must be a uint8 array of shape "
                             f"({1 << (3 * self.bits)},) for bits={self.bits}")
        if not all(isinstance(c, ColourClass) for c in self.classes):
            raise ValueError("Palette.classes must be ColourClass objects")
        if self.core is None:
            object.__setattr__(self, "core", _class_tables(self.classes, self.bits)[1])
        elif (not isinstance(self.core, np.ndarray) or self.core.dtype != bool
              or self.core.shape != lut.shape):
            raise ValueError(f"Palette.core must be a bool array of shape {lut.shape}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.classes)

    # --- construction --------------------------------------------------------------
    @classmethod
    def from_classes(cls, classes: Sequence[ColourClass], *, bits: int = 6) -> "Palette":
        """Build the look-up table for the given HSV classes. A cell that falls in
        several classes goes to the one whose hue is nearest."""
        classes = tuple(classes)
        if not classes or not all(isinstance(c, ColourClass) for c in classes):
            raise ValueError("classes must be a non-empty sequence of ColourClass")
        if not (isinstance(bits, int) and 3 <= bits <= 8):
            raise ValueError(f"bits must be an int in [3, 8], got {bits!r}")
        lut, core = _class_tables(classes, bits)
        return cls(classes=classes, lut=lut, bits=bits, core=core)

    @classmethod
    def from_rgb(cls, colours: Mapping[str, Sequence[float]], *, hue_tol_deg: float | None = None,
                 min_saturation: float = 0.45, min_value: float = 0.10,
                 avoid_hues_deg: Sequence[float] = (120.0,), bits: int = 6) -> "Palette":
        """Palette from nominal landmark colours ``{name: (r, g, b[, a])}`` in [0, 1].

        Each class is centred on its colour's hue. The hue tolerance defaults to
        half the gap to the nearest other landmark hue or ``avoid_hues_deg``
        (default: the field's green, 120 deg), at most 25 deg.
        """
        if not isinstance(colours, Mapping) or not colours:
            raise ValueError("colours must be a non-empty mapping name -> (r, g, b)")
        hues = {}
        for name, rgb in colours.items():
            rgb = np.asarray(rgb, dtype=float)
            if rgb.shape not in ((3,), (4,)) or not np.all(np.isfinite(rgb)) \
                    or rgb.min() < 0 or rgb.max() > 1:
                raise ValueError(f"colours[{name!r}] must be 3 (or 4) numbers in [0, 1], "
                                 f"got {rgb.tolist()}")
            h, s, v = rgb_to_hsv(rgb[:3])
            if s < min_saturation or v < min_value:
                raise ValueError(f"colours[{name!r}] = {rgb[:3].tolist()} is not a saturated "
                                 f"colour (saturation {float(s):.2f}, value {float(v):.2f})")
            hues[name] = float(h)
        classes = []
        for name, h in hues.items():
            others = [o for n, o in hues.items() if n != name] + list(avoid_hues_deg)
            gap = min((float(_hue_distance(h, o)) for o in others), default=360.0)
            tol = min(25.0, 0.5 * gap) if hue_tol_deg is None else float(hue_tol_deg)
            if tol <= 0:
                raise ValueError(f"colour {name!r} has the same hue as another colour")
            classes.append(ColourClass(name, h, tol, min_saturation, min_value))
        return cls.from_classes(classes, bits=bits)

    @classmethod
    def fit(cls, images: Sequence[np.ndarray], masks_by_name: Sequence[Mapping[str, np.ndarray]],
            *, hue_quantile: float = 0.02, margin_deg: float = 4.0, bits: int = 6,
            background: Sequence[np.ndarray] | None = None,
            max_background_ratio: float = 1.0, prior: "Palette | None" = None) -> "Palette":
        """Fit HSV classes to labelled images (e.g. a few real-camera frames).

        Args:
            images: RGB uint8 images ``(H, W, 3)``.
            masks_by_name: per image, ``{name: bool mask (H, W)}`` of that landmark's pixels.
            hue_quantile: fraction of labelled pixels allowed outside each class's
                hue range and below its saturation / value floors (edge pixels).
            margin_deg: extra hue tolerance on each side.
            background: optional, per image, a bool mask ``(H, W)`` of pixels known NOT to
                be a landmark (distractors of a landmark's hue included: a goal, a ball, a
                team marker). Then each look-up-table cell that the HSV boxes give to a
                class is cleared back to background where the labelled background pixels
                in it outnumber that class's labelled pixels ``max_background_ratio`` to one
                (:func:`_carve_background`): a colour table, as teams calibrate on site.
                With ``background`` the core table is learnt too: a class's cells
                within one quantisation step (in R, G and B) of a cell its labelled pixels
                fell in (an HSV box spans every lighting it was fitted under; the core says
                what the landmark looked like).
            max_background_ratio: see ``background``.
            prior: optional palette (e.g. ``Palette.from_rgb`` of the nominal colours)
                whose classes of the same names each fitted class is widened to contain:
                the fit adds what the frames show (a hall's colour cast), the carving
                removes what the distractors claim.
        """
        if len(images) != len(masks_by_name) or not images:
            raise ValueError("images and masks_by_name must be non-empty and of equal length")
        if background is not None and len(background) != len(images):
            raise ValueError(f"background must have one mask per image ({len(images)}), got "
                             f"{len(background)}")
        if not (isinstance(max_background_ratio, (int, float)) and max_background_ratio > 0):
            raise ValueError(f"max_background_ratio must be a number > 0, got "
                             f"{max_background_ratio!r}")
        pixels: dict[str, list] = {}
        for img, masks in zip(images, masks_by_name):
            _check_image(img, "images[i]")
            for name, m in masks.items():
                m = np.asarray(m)
                if m.shape != img.shape[:2]:
                    raise ValueError(f"mask {name!r} has shape {m.shape}, image {img.shape[:2]}")
                pixels.setdefault(name, []).append(img[m.astype(bool)])
        classes = []
        for name, chunks in pixels.items():
            px = np.concatenate(chunks).astype(float) / 255.0
            if len(px) < 10:
                raise ValueError(f"landmark {name!r}: need at least 10 labelled pixels")
            h, s, v = rgb_to_hsv(px)
            # Circular mean hue, then the spread around it.
            ang = np.radians(h)
            centre = math.degrees(math.atan2(np.sin(ang).mean(), np.cos(ang).mean())) % 360.0
            tol = float(np.quantile(_hue_distance(h, centre), 1.0 - hue_quantile)) + margin_deg
            c = ColourClass(name, centre, min(tol, 180.0),
                            float(np.quantile(s, hue_quantile)) * 0.9,
                            float(np.quantile(v, hue_quantile)) * 0.8)
            if prior is not None and name in prior.names:
                c = _widened(c, prior.classes[prior.names.index(name)])
            classes.append(c)
        if prior is not None and not isinstance(prior, Palette):
            raise ValueError(f"prior must be a Palette, got {type(prior).__name__}")
        palette = cls.from_classes(classes, bits=bits)
        if background is None:
            return palette
        bg = []
        for img, m in zip(images, background):
            m = np.asarray(m)
            if m.shape != img.shape[:2]:
                raise ValueError(f"background mask has shape {m.shape}, image {img.shape[:2]}")
            bg.append(img[m.astype(bool)])
        return _carve_background(palette, {n: np.concatenate(c) for n, c in pixels.items()},
                                 np.concatenate(bg), max_background_ratio)

    # --- files ---------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the palette (classes, look-up table, core table) to ``path`` (``.npz``,
        compressed: a few kB)."""
        meta = json.dumps({"bits": self.bits, "classes": [asdict(c) for c in self.classes]})
        with open(path, "wb") as fh:  # a file object: numpy would append .npz to a name
            np.savez_compressed(fh, meta=np.array(meta), lut=self.lut, core=self.core)

    @classmethod
    def load(cls, path) -> "Palette":
        """Read a palette written by :meth:`save`; ValueError if it is not one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                lut, core = z["lut"].copy(), z["core"].copy()
            classes = tuple(ColourClass(**c) for c in meta["classes"])
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{path}: not a palette file written by Palette.save ({exc})") \
                from None
        lut.flags.writeable = False
        core.flags.writeable = False
        return cls(classes=classes, lut=lut, bits=int(meta["bits"]), core=core)

    # --- use -----------------------------------------------------------------------
    def classify(self, image: np.ndarray) -> np.ndarray:
        """Class image ``(H, W)`` uint8 of an RGB uint8 image ``(H, W, 3)`` (any strides)."""
        return self.lut.take(self._cells(image))

    def is_core(self, pixels: np.ndarray) -> np.ndarray:
        """Bool ``(...)``: which RGB uint8 pixels ``(..., 3)`` are strong members of their
        class (see ``core``)."""
        return self.core.take(self._cells(pixels))

    def _cells(self, image):
        """Look-up table index ``(...)`` int32 of RGB uint8 pixels ``(..., 3)``."""
        shift = 8 - self.bits
        q = image >> shift if shift else image
        idx = q[..., 0].astype(np.int32)  # <= 24 bits; half the traffic of intp
        idx <<= self.bits
        idx |= q[..., 1]
        idx <<= self.bits
        idx |= q[..., 2]
        return idx


def _dilate3(a):
    """Binary dilation of a 3-D uint8 array by its 3x3x3 neighbourhood."""
    out = a.copy()
    for axis in range(3):
        o = np.moveaxis(out, axis, 0)
        g = o.copy()
        g[1:] |= o[:-1]
        g[:-1] |= o[1:]
        out = np.moveaxis(g, 0, axis)
    return out


def _widened(a: ColourClass, b: ColourClass) -> ColourClass:
    """The smallest :class:`ColourClass` (one hue interval) containing ``a`` and ``b``."""
    lo_a, lo_b = a.hue_deg - a.hue_tol_deg, b.hue_deg - b.hue_tol_deg
    # Both intervals as [lo, lo + width] on the circle, measured from a's start.
    start_b = (lo_b - lo_a) % 360.0
    end = max(2 * a.hue_tol_deg, start_b + 2 * b.hue_tol_deg)
    start = 0.0
    if start_b + 2 * b.hue_tol_deg > 360.0 or start_b > 180.0:  # b starts before a
        start = start_b - 360.0
        end = max(2 * a.hue_tol_deg, start + 2 * b.hue_tol_deg)
    tol = min(180.0, (end - start) / 2)
    return ColourClass(a.name, (lo_a + start + tol) % 360.0, tol,
                       min(a.min_saturation, b.min_saturation), min(a.min_value, b.min_value))


def _carve_background(palette, class_pixels, background_pixels, ratio):
    """``palette`` with every class cell cleared where the labelled background is more
    likely than the class: ``n_bg(cell) / N_bg > ratio * n_k(cell) / N_k``, with ``N_k`` the
    class's labelled pixels and ``N_bg`` the background pixels inside the class's cells (its
    confusers: a goal of its hue, not the carpet), so that a large distractor does not
    outvote a small landmark by its area alone. Core cells follow their class cells."""
    n = palette.lut.size
    bg = np.bincount(palette._cells(background_pixels).ravel(), minlength=n).astype(float)
    lut, core = palette.lut.copy(), palette.core.copy()
    for k, name in enumerate(palette.names):
        mine = lut == k + 1
        own = np.bincount(palette._cells(class_pixels[name]).ravel(), minlength=n)
        n_bg = bg[mine].sum()
        if n_bg == 0:
            continue
        clear = mine & (bg / n_bg > ratio * own / max(own.sum(), 1))
        lut[clear] = 0
        # Core: near what the landmark's own pixels looked like.
        b = palette.bits
        seen = (own > 0).reshape((1 << b,) * 3).astype(np.uint8)
        near = _dilate3(seen).ravel().astype(bool)
        core[mine] = near[mine]
        core[clear] = False
    lut.flags.writeable = False
    core.flags.writeable = False
    return type(palette)(classes=palette.classes, lut=lut, bits=palette.bits, core=core)


def _class_tables(classes, bits):
    """``(lut, core)`` over the ``2 ** (3 * bits)`` RGB cells (see :class:`Palette`)."""
    n = 1 << bits
    centres = (np.arange(n) * (1 << (8 - bits)) + ((1 << (8 - bits)) - 1) / 2.0) / 255.0
    r, g, b = np.meshgrid(centres, centres, centres, indexing="ij")
    h, s, v = rgb_to_hsv(np.stack([r, g, b], axis=-1).reshape(-1, 3))
    best = np.full(h.shape, np.inf)
    lut = np.zeros(h.shape, dtype=np.uint8)
    core = np.zeros(h.shape, dtype=bool)
    for k, c in enumerate(classes):
        d = _hue_distance(h, c.hue_deg)
        take = c.contains(h, s, v) & (d < best)
        lut[take] = k + 1
        best[take] = d[take]
        strong = (d <= 0.5 * c.hue_tol_deg) & (s >= 0.5 * (1.0 + c.min_saturation))
        core[take] = strong[take]
    lut.flags.writeable = False
    core.flags.writeable = False
    return lut, core


# --------------------------------------------------------------------------- blobs
class Blob(NamedTuple):
    """One connected component of a colour class in one image.

    ``u, v``: sub-pixel centroid; ``bbox``: ``(x, y, w, h)`` in the image;
    ``elongation``: ``sqrt(lambda_max / lambda_min)`` of the second moments;
    ``ellipse_iou``: overlap with the ellipse of the same moments (NaN when the
    blob is too small to judge); ``at_border``: bounding box touches the image
    border; ``ok``: passes the shape gate and is not at the border.
    ``mask``: bool ``(h, w)`` over ``bbox``; ``moments``: central second
    moments ``(mu20, mu11, mu02) / area`` (pixels^2); ``core_fraction``: the fraction
    of its pixels that are strong members of the class (:meth:`Palette.is_core`; about
    0.6-1 for a landmark, whatever its size, 0.3 on average for a speck of noise); NaN
    where the blob already failed the shape or border check (not computed).
    """

    u: float
    v: float
    area: int
    bbox: tuple
    elongation: float
    ellipse_iou: float
    at_border: bool
    ok: bool
    mask: np.ndarray
    moments: tuple
    core_fraction: float = 1.0


class Detection(NamedTuple):
    """A landmark found in both images: sub-pixel centroids (pixels) and blob areas.

    ``noise_left``, ``noise_right``: the image noise measured inside each blob (8-bit DN,
    :func:`blob_noise`; NaN where the blob has no interior, None where no noise model that
    uses it was given; None, not NaN, keeps detections comparable with ``==``).
    ``core_left``, ``core_right``: the blobs' ``core_fraction``. ``cov``: ``(4, 4)`` predicted
    covariance (px^2) of ``(u_l, v_l, u_r, v_r)`` from the ``noise_model`` given to
    :func:`detect_landmarks` (:class:`PixelNoiseModel`), None without one. The first four
    fields unpack as ``ul, vl, ur, vr = det[:4]``.
    """

    ul: float
    vl: float
    ur: float
    vr: float
    area_left: int
    area_right: int
    noise_left: float | None = None
    noise_right: float | None = None
    core_left: float | None = None
    core_right: float | None = None
    cov: np.ndarray | None = None

    @property
    def disparity(self) -> float:
        return self.ul - self.ur

    def __eq__(self, other):
        # Field by field: tuple equality would compare the cov arrays element-wise and raise.
        if not isinstance(other, tuple) or len(other) != len(self):
            return NotImplemented
        return all(np.array_equal(a, b) if isinstance(a, np.ndarray) or isinstance(b, np.ndarray)
                   else a == b for a, b in zip(self, other))

    def __ne__(self, other):
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = tuple.__hash__  # hashable while cov is None, as before


class LandmarkShape(NamedTuple):
    """What the physical gates know of a landmark: its sphere's ``radius`` (m) and the
    ``height`` (m) of its centre above the ground (world z of the feature point)."""

    radius: float
    height: float


@dataclass(frozen=True)
class PhysicalGate:
    """Tolerances of the physical gates of :func:`detect_landmarks` (used with ``rig=``).

    Attributes:
        min_range: closest depth (m) of a landmark centre to the cameras; the largest
            disparity accepted is ``f b / Z_min`` with ``Z_min`` this or, with the
            landmark's shape, the depth at which its sphere just fills the image height
            (a bigger image would touch the border and be dropped anyway).
        radius_frac, radius_below_px, radius_above_px: the blob's radius
            ``sqrt(area / pi)`` must lie in ``[(1 - frac) r - below, (1 + frac) r + above]``
            around the sphere's ``r = R d / b`` (px). Blur, Bayer and 4:2:2 chroma grow a
            blob by about 1.2 px of radius on robot_qvga; partial occlusion shrinks it.
        height_px, height_frac: ``|v - v_expected| <= height_px + height_frac |v_expected
            - o_v|`` in both images (the second term covers the disparity's error).
    """

    min_range: float = 0.06
    radius_frac: float = 0.25
    radius_below_px: float = 1.0
    radius_above_px: float = 2.0
    height_px: float = 4.0
    height_frac: float = 0.2

    def __post_init__(self):
        for name in ("min_range", "radius_frac", "radius_below_px", "radius_above_px",
                     "height_px", "height_frac"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"PhysicalGate.{name} must be a finite number >= 0, got {v!r}")
        if self.min_range <= 0:
            raise ValueError(f"PhysicalGate.min_range must be > 0 m, got {self.min_range}")
        if self.radius_frac >= 1:
            raise ValueError(f"PhysicalGate.radius_frac must be < 1, got {self.radius_frac}")


@dataclass(frozen=True)
class OcclusionPolicy:
    """What :func:`detect_landmarks` does with a landmark that is partly hidden (by a robot,
    the ball, a pole) — policy *drop below half, inflate above*:

    * Each chosen blob's *missing share* is estimated (:func:`missing_fraction`): the
      occluded part of the disc that the blob's major axis (an occluder cuts a chord but
      leaves the full width across it) and, with the landmark's shape, its disparity
      predict (less ``rim_px``: a small blob loses its blended rim to the colour table,
      which is not occlusion).
    * A landmark whose blob misses more than ``max_missing`` in either image is **not
      reported** (a less than half visible landmark is dropped).
    * Every other detection's ``cov`` grows by the centroid shift such a cut can cause
      (:func:`occlusion_cov`): a disc of radius ``r`` cut by a chord loses a segment whose
      centroid lies at most ``r`` from the centre, so the visible part's centroid moves by at
      most ``m r / (1 - m)``; that bound times ``sigma_per_bound`` is added as a standard
      deviation to ``u`` and ``v`` of that image. Estimated shares up to ``deadzone`` add nothing: a
      whole disc's estimate scatters up to ~0.22 (pixelisation, blur along the motion; 0.3
      in a fast pan), so a cut below ~25 % cannot be told from none and is not inflated
      (measured: a 10-20 % cut biases a 12 px disc's centroid by 1-2 px, beyond its
      cov). Above it the whole share counts (a threshold, not an offset).

    So a partially occluded landmark is never reported with a confident, wrong centroid.
    """

    max_missing: float = 0.5
    deadzone: float = 0.2
    sigma_per_bound: float = 0.5
    rim_px: float = 0.7

    def __post_init__(self):
        for name in ("max_missing", "deadzone", "sigma_per_bound", "rim_px"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"OcclusionPolicy.{name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.max_missing < 1 or self.deadzone >= 1:
            raise ValueError("OcclusionPolicy: max_missing must be in (0, 1) and deadzone < 1")


def missing_fraction(blob: Blob, expected_radius_px: float | None = None) -> float:
    """Estimated share of a landmark's disc that is hidden, from one blob: ``1 - area /
    (pi r^2)`` with ``r`` = ``expected_radius_px`` (e.g. ``R d / b`` from the disparity) when
    given, else the blob's semi-major axis ``2 sqrt(lambda_max)``; clipped to [0, 1]."""
    if expected_radius_px:
        # Known from the disparity: the blob's own axes are no yardstick when motion blur
        # stretches it (a blurred whole disc would read as a cut one).
        r = expected_radius_px
    else:
        r = 2.0 * math.sqrt(max(_eig2(*blob.moments)[1], 0.0))
    if r <= 0:
        return 0.0
    return float(min(1.0, max(0.0, 1.0 - blob.area / (math.pi * r * r))))


def occlusion_cov(missing: Sequence[float], radii_px: Sequence[float],
                  policy: OcclusionPolicy) -> np.ndarray:
    """``(4, 4)`` px^2 added to a detection's covariance of ``(u_l, v_l, u_r, v_r)`` for the
    estimated ``missing`` shares and disc radii ``radii_px`` (left, right) of its blobs
    (see :class:`OcclusionPolicy`). Zero for whole discs."""
    var = []
    for m, r in zip(missing, radii_px):
        m_eff = m if m > policy.deadzone else 0.0
        bound = m_eff * r / max(1.0 - m_eff, 1e-6)
        var.append((policy.sigma_per_bound * bound) ** 2)
    return np.diag([var[0], var[0], var[1], var[1]])


def _occlusion(a, b, rig, shape, d, policy):
    """``(missing (2,), radii (2,))`` of the chosen left/right blobs."""
    exp = None
    if shape is not None and rig is not None and hasattr(rig, "baseline"):
        exp = max(0.0, shape.radius * d / rig.baseline - policy.rim_px)
    miss = (missing_fraction(a, exp), missing_fraction(b, exp))
    radii = tuple(max(2.0 * math.sqrt(max(_eig2(*x.moments)[1], 0.0)), exp or 0.0)
                  for x in (a, b))
    return miss, radii


def _check_shapes(shapes, palette):
    """``{name: LandmarkShape}`` from ``shapes`` (None -> {}); ValueError if malformed."""
    if shapes is None:
        return {}
    if not isinstance(shapes, Mapping):
        raise ValueError("shapes must be a mapping name -> LandmarkShape(radius, height), got "
                         f"{type(shapes).__name__}")
    out = {}
    for name, sh in shapes.items():
        if name not in palette.names:
            raise ValueError(f"shapes[{name!r}]: no such landmark in the palette "
                             f"{palette.names}")
        try:
            sh = LandmarkShape(*(float(x) for x in sh))
        except (TypeError, ValueError):
            raise ValueError(f"shapes[{name!r}] must be (radius_m, height_m), got {sh!r}") \
                from None
        if not (math.isfinite(sh.radius) and sh.radius > 0 and math.isfinite(sh.height)):
            raise ValueError(f"shapes[{name!r}]: radius must be > 0 and height finite, got {sh}")
        out[name] = sh
    return out


def _physically_plausible(a, b, ul, vl, ur, vr, rig, shape, gate):
    """The physical gates for one left/right candidate (ideal-pinhole coordinates)."""
    d = ul - ur
    z_min = gate.min_range
    if shape is not None:
        z_min = max(z_min, rig.f * shape.radius / (0.5 * rig.height))
    if not rig.min_disparity <= d <= rig.f * rig.baseline / z_min:
        return False
    if shape is None:
        return True
    r = shape.radius * d / rig.baseline
    lo = (1.0 - gate.radius_frac) * r - gate.radius_below_px
    hi = (1.0 + gate.radius_frac) * r + gate.radius_above_px
    if not all(lo <= math.sqrt(blob.area / math.pi) <= hi for blob in (a, b)):
        return False
    dv = (rig.cam_height - shape.height) * d / rig.baseline
    tol = gate.height_px + gate.height_frac * abs(dv)
    return abs(vl - rig.ov - dv) <= tol and abs(vr - rig.ov - dv) <= tol


@dataclass(frozen=True)
class _Gate:
    min_area: int
    max_elongation: float
    min_ellipse_iou: float
    shape_min_area: int
    min_core_fraction: float


def _check_image(image, name):
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must have dtype uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 4 or image.shape[1] < 4:
        raise ValueError(f"{name} must have shape (H, W, 3) RGB, got {image.shape}")


def _check_palette(palette):
    if not isinstance(palette, Palette):
        raise ValueError(f"palette must be a localization.vision.Palette, got "
                         f"{type(palette).__name__}")


def classify(image: np.ndarray, palette: Palette) -> np.ndarray:
    """Full-resolution class image ``(H, W)`` uint8 (0 background, ``k + 1`` class ``k``)."""
    _check_image(image, "image")
    _check_palette(palette)
    return palette.classify(image)


def _epipolar_rows(rois, max_dv, H):
    """``(y0, y1)``, y0 even: the rows of the right image where a blob that can pair with
    one in the left ``rois`` lies. Rectified images share rows up to ``max_dv``; a paired
    blob may be up to ~25 % larger (area ratio >= 0.6); and the 8 rows more cover the rows
    lens distortion moves a point between the two images (<= 4.6 px for webcam_jpeg's strong
    barrel at 60 px disparity, the nearest landmark on the field)."""
    y0, y1 = min(r[1] for r in rois), max(r[3] for r in rois)
    m = math.ceil(max_dv) + 8 + max(r[3] - r[1] for r in rois) // 4
    return max(0, y0 - m) & ~1, min(H, y1 + m)


def _coarse_rois(image, palette, only=None, rows=None):
    """``{class index k: (x0, y0, x1, y1)}`` full-resolution ROIs (exclusive ends)
    around every coarse sample (every 2nd pixel of every 2nd row) of class k (of the classes
    in ``only``, if given; ``rows = (y0, y1)``, y0 even, restricts the samples to those image
    rows).

    Where a class's coarse pixels are scattered (sensor noise, demosaicing fringes along
    lines), only those that lie in a 2x2 full-resolution square of their class count:
    isolated pixels and one-pixel lines cannot belong to a blob the shape gate accepts,
    and would otherwise stretch the ROI over the whole image (:func:`.coarse_boxes`)."""
    H, W = image.shape[:2]
    s = _COARSE_STEP
    y0, y1 = (0, H) if rows is None else rows
    want = np.ones(len(palette.classes) + 1, bool)
    if only is not None:
        want[:] = False
        want[[k + 1 for k in only]] = True
    boxes = _kernels().coarse_boxes(np.ascontiguousarray(image), palette.lut, palette.bits,
                                    y0, y1, want, _HAS_SQUARE).tolist()
    rois = {}
    for k1 in range(1, len(boxes)):
        x0, y0, x1, y1 = boxes[k1]
        if x0 >= 0:
            # A blob pixel lies within s - 1 pixels of a sampled pixel of its blob
            # (for blobs of convex-ish shape); one more for safety.
            rois[k1 - 1] = (max(0, x0 * s - s), max(0, y0 * s - s),
                            min(W, x1 * s + 2 * s), min(H, y1 * s + 2 * s))
    return rois


def _eig2(cxx, cxy, cyy):
    """Eigenvalues ``(lam_min, lam_max)`` of the symmetric 2x2 ``[[cxx, cxy], [cxy, cyy]]``."""
    mean = 0.5 * (cxx + cyy)
    rad = math.hypot(0.5 * (cxx - cyy), cxy)
    return mean - rad, mean + rad


def _ellipse_iou(mask, area, cx, cy, cxx, cxy, cyy):
    """IoU of a blob mask (in its bbox frame; ``area`` pixels) with the ellipse of its
    moments (the set ``(p - c)^T C^-1 (p - c) <= 4``, which has the same area as a
    filled ellipse with covariance ``C``; :func:`.ellipse_iou`)."""
    r = 2.0 * math.sqrt(_eig2(cxx, cxy, cyy)[1]) + 1.0
    return _kernels().ellipse_iou(mask, area, cx, cy, cxx, cxy, cyy, r)


def _reaches_inner_edge(stats, roi, W, H):
    """Whether any component (``stats`` rows ``(x, y, width, height, area)``, ROI frame:
    an array, or a list of row lists) touches an edge of the ROI that is not the image
    border."""
    x0, y0, x1, y1 = roi
    if isinstance(stats, list):  # a few components: a Python loop beats numpy's overhead
        return any((bx == 0 and x0 > 0) or (by == 0 and y0 > 0) or (bx + bw == x1 - x0 and x1 < W)
                   or (by + bh == y1 - y0 and y1 < H) for bx, by, bw, bh, _ in stats)
    # Vectorised: sensor noise can give thousands of one-pixel components.
    bx, by, bw, bh = (stats[:, i] for i in range(4))
    return bool((((bx == 0) & (x0 > 0)) | ((by == 0) & (y0 > 0))
                 | ((bx + bw == x1 - x0) & (x1 < W)) | ((by + bh == y1 - y0) & (y1 < H))).any())


def _blobs_in_roi(image, palette, k, roi, gate):
    """Blobs of class ``k`` inside ``roi``; grows the ROI when a blob reaches its
    inner edge (a thin shape the coarse pass under-sampled)."""
    H, W = image.shape[:2]
    x0, y0, x1, y1 = roi
    for attempt in range(4):
        # Class mask, holes filled, components, their moments and strong pixels: one loop.
        labels, stats, moments, strong = _kernels().class_components(
            image[y0:y1, x0:x1], palette.lut, palette.core, palette.bits, k + 1)
        # The usual few components as Python lists, which beat numpy's per-call overhead.
        comps = stats.tolist() if len(stats) <= 32 else None
        inner = _reaches_inner_edge(stats if comps is None else comps, (x0, y0, x1, y1), W, H)
        if not inner or attempt == 3:
            break  # the labels below belong to this ROI
        x0, y0, x1, y1 = max(0, x0 - 8), max(0, y0 - 8), min(W, x1 + 8), min(H, y1 + 8)
    if comps is None:  # thousands of specks (sensor noise): select them in numpy
        big = np.flatnonzero(stats[:, 4] >= gate.min_area).tolist()
        comps = [stats[i].tolist() for i in big]
    else:
        big = [i for i, c in enumerate(comps) if c[4] >= gate.min_area]
        comps = [comps[i] for i in big]
    blobs = []
    for i, (bx, by, bw, bh, area) in zip(big, comps):
        m = labels[by:by + bh, bx:bx + bw] == i + 1
        m00, m10, m01, mu20, mu11, mu02 = moments[i].tolist()
        cx, cy = m10 / m00, m01 / m00
        # Central second moments; +1/12 per axis is the variance of a unit pixel
        # (keeps one-pixel-thick lines from being singular).
        mxx, mxy, myy = mu20 / area, mu11 / area, mu02 / area
        cxx, cxy, cyy = mxx + 1 / 12, mxy, myy + 1 / 12
        lo, hi = _eig2(cxx, cxy, cyy)
        elong = math.sqrt(hi / lo)
        e_iou = (_ellipse_iou(m, area, cx, cy, cxx, cxy, cyy)
                 if area >= gate.shape_min_area and elong <= gate.max_elongation else math.nan)
        gx, gy = x0 + bx, y0 + by
        at_border = gx == 0 or gy == 0 or gx + bw == W or gy + bh == H
        shape_ok = elong <= gate.max_elongation and not (e_iou < gate.min_ellipse_iou)
        core = math.nan  # only judged where it decides the verdict
        if shape_ok and not at_border:
            # Filled holes (highlights) count as not core: a few percent of a landmark's blob.
            core = int(strong[i]) / area
            shape_ok = core >= gate.min_core_fraction
        blobs.append(Blob(float(gx + cx), float(gy + cy), area, (gx, gy, bw, bh), elong, e_iou,
                          at_border,
                          bool(shape_ok and not at_border), m, (mxx, mxy, myy), core))
    return blobs


def sphere_centre(u, v, moments, f, ou, ov):
    """Image of a sphere's centre from the centroid of its (elliptical) image.

    A sphere seen at angle ``alpha`` off the optical axis, with angular radius
    ``beta``, images as an ellipse whose major axis is radial and whose ends
    lie at ``f tan(alpha +- beta)``; its centroid is therefore farther from the
    principal point than ``f tan(alpha)``, the image of the centre (by about
    0.3 px at 0.4 m near the image edge here). The edge angles follow from the
    centroid and the radial semi-axis ``a = 2 sqrt(var_radial)``; ``alpha`` is
    their mean. Exact for a full silhouette; a small correction otherwise.

    Args:
        u, v: blob centroid (pixels); moments: ``(mu20, mu11, mu02) / area``.
        f, ou, ov: focal length and principal point of that camera (pixels).
    Returns:
        ``(u, v)`` corrected.
    """
    du, dv = u - ou, v - ov
    rho = math.hypot(du, dv)
    if rho < 1e-9:
        return u, v
    cu, cv = du / rho, dv / rho
    mxx, mxy, myy = moments
    a = 2.0 * math.sqrt(max(mxx * cu * cu + 2 * mxy * cu * cv + myy * cv * cv, 0.0))
    alpha = 0.5 * (math.atan((rho + a) / f) + math.atan((rho - a) / f))
    rho_c = f * math.tan(alpha)
    return ou + cu * rho_c, ov + cv * rho_c


def find_blobs(image: np.ndarray, palette: Palette, *, min_area: int = 6,
               max_elongation: float = 1.5, min_ellipse_iou: float = 0.85,
               shape_min_area: int = 30,
               min_core_fraction: float = 0.45) -> dict[str, list[Blob]]:
    """All blobs of every landmark colour in one RGB image, with their shape verdicts.

    Returns ``{name: [Blob, ...]}`` (names with no pixels are absent). See the
    module docstring for the shape gate.
    """
    _check_image(image, "image")
    _check_palette(palette)
    gate = _make_gate(min_area, max_elongation, min_ellipse_iou, shape_min_area,
                      min_core_fraction)
    return _blobs_of(image, palette, _coarse_rois(image, palette), gate)


def _make_gate(min_area=6, max_elongation=1.5, min_ellipse_iou=0.85, shape_min_area=30,
               min_core_fraction=0.45) -> _Gate:
    """The shape gate of :func:`find_blobs`' options (the same defaults)."""
    if not 0.0 <= min_core_fraction <= 1.0:
        raise ValueError(f"min_core_fraction must be in [0, 1], got {min_core_fraction!r}")
    return _Gate(int(min_area), float(max_elongation), float(min_ellipse_iou),
                 int(shape_min_area), float(min_core_fraction))


def _blobs_of(image, palette, rois, gate):
    """``{name: [Blob, ...]}`` of the classes of ``rois`` (:func:`_coarse_rois`)."""
    out = {}
    for k, roi in rois.items():
        blobs = _blobs_in_roi(image, palette, k, roi, gate)
        if blobs:
            out[palette.classes[k].name] = blobs
    return out


def _best(blobs):
    good = [b for b in blobs if b.ok]
    return max(good, key=lambda b: b.area) if good else None


def segment(image: np.ndarray, palette: Palette, **gate) -> dict[str, np.ndarray]:
    """Per-landmark bool masks ``(H, W)`` of the blob each landmark would be
    detected from in this one image (largest blob passing the shape gate)."""
    H, W = image.shape[:2] if isinstance(image, np.ndarray) else (0, 0)
    out = {}
    for name, blobs in find_blobs(image, palette, **gate).items():
        b = _best(blobs)
        if b is not None:
            m = np.zeros((H, W), bool)
            x, y, w, h = b.bbox
            m[y:y + h, x:x + w] = b.mask
            out[name] = m
    return out


_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def blob_noise(image: np.ndarray, blob: Blob) -> float:
    """Image noise inside a blob (8-bit DN): the RMS difference of horizontally adjacent
    pixels of its interior (the mask eroded by one pixel, away from the blob's edge), of
    the channel mean, over sqrt(2). Smooth shading adds little; NaN without an interior."""
    x, y, w, h = blob.bbox
    inner = cv2.erode(blob.mask.astype(np.uint8), _CROSS).astype(bool)
    pair = inner[:, 1:] & inner[:, :-1]
    if not pair.any():
        return math.nan
    g = image[y:y + h, x:x + w].astype(np.int16).sum(axis=2)
    diff = (g[:, 1:] - g[:, :-1])[pair] / 3.0
    return float(math.sqrt(float(np.mean(diff * diff)) / 2.0))


_SOFT_PAD = 2  # px around the mask where the rim's partial pixels lie (PSF, demosaic, 4:2:2)
_SOFT_MAX_SHIFT = 0.5  # px: the most soft_centroid moves a centroid from the binary one, per axis


def soft_centroid(image: np.ndarray, blob: Blob) -> tuple[float, float]:
    """Sub-pixel centroid ``(u, v)`` of a blob from its pixels' *coverage*, not its binary mask.

    The binary mask's centroid moves in steps as the blob slides over the pixel grid: a rim
    pixel is in or out, and with a Bayer mosaic and 4:2:2 chroma (one colour per 2 pixels)
    whole column pairs flip together. Its error is periodic in the true position (period 1
    and 2 px, about +-0.15 px on robot_qvga at 1.5-2 m), and as the two images see the blob at
    phases ``d`` apart it does not cancel in the disparity. Here every pixel within
    ``_SOFT_PAD`` px of the blob's bounding box gets the share ``alpha`` of the landmark's
    colour ``C`` in it, its colour projected on the line from the background ``B`` to ``C``:
    ``alpha = (p - B) . (C - B) / |C - B|^2`` clipped to [0, 1] (1 inside the mask eroded by
    one pixel; ``C`` the mean there, ``B`` the mean of the one-pixel frame around that box),
    and the centroid is the ``alpha``-weighted mean position. The projection uses luma and chroma
    together (display values: the ISP's demosaic and 4:2:2 mix them there). Falls back to
    the binary centroid for a blob without interior, one cut by the image border, or one whose
    colour equals the background's. The shift from the binary centroid is clamped to ``_SOFT_MAX_SHIFT`` (0.5
    px) per axis: the binary error is smaller than that, a larger shift means that another
    object of a similar colour lies within reach (seen in the robocup world: without the
    clamp the disparity error of close landmarks had outliers to 1.9 px). Pixel convention
    as the module's (centres at integers).

    Args:
        image: the RGB uint8 image ``(H, W, 3)`` the blob was found in.
        blob: a :class:`Blob` of it (e.g. from :func:`find_blobs`).
    """
    _check_image(image, "image")
    if not isinstance(blob, Blob):
        raise ValueError(f"blob must be a localization.vision.Blob, got {type(blob).__name__}")
    x, y, w, h = blob.bbox
    if (x < 0 or y < 0 or x + w > image.shape[1] or y + h > image.shape[0]
            or np.shape(blob.mask) != (h, w)):
        raise ValueError(f"blob (bbox {blob.bbox}, mask {np.shape(blob.mask)}) does not lie in "
                         f"the image {image.shape[:2]}")
    return _soft_centroid(image, blob._replace(mask=np.ascontiguousarray(blob.mask, bool)))


def _soft_centroid(image, blob):
    """:func:`soft_centroid` without the checks (``blob.mask`` C-contiguous bool)."""
    H, W = image.shape[:2]
    x, y, w, h = blob.bbox
    if x == 0 or y == 0 or x + w == W or y + h == H:
        return blob.u, blob.v  # cut by the image border: its rim and background are unseen
    p = _SOFT_PAD + 1
    x0, y0, x1, y1 = max(0, x - p), max(0, y - p), min(W, x + w + p), min(H, y + h + p)
    kern = _kernels()
    inner, n_inner, c, b = kern.coverage_frame(image, x, y, w, h, blob.mask, x0, y0, x1, y1)
    if not n_inner or y1 - y0 < 3 or x1 - x0 < 3:
        return blob.u, blob.v  # no interior to take the landmark's colour from
    # The background B: the crop's outermost pixels (``_SOFT_PAD + 1`` px off the bounding box).
    b0, b1, b2 = b.tolist()
    c0, c1, c2 = c.tolist()
    cb0, cb1, cb2 = c0 - b0, c1 - b1, c2 - b2
    norm = cb0 * cb0 + cb1 * cb1 + cb2 * cb2
    if norm < 1.0:  # no contrast: no coverage to measure
        return blob.u, blob.v
    # 255 alpha = 255 (p - B) . (C - B) / |C - B|^2 over the box _SOFT_PAD px around the
    # bounding box, as one affine transform to uint8 (which rounds and clips to [0, 255]);
    # 255 in the interior.
    g = 255.0 / norm
    k = np.array([[cb0 * g, cb1 * g, cb2 * g, -(b0 * cb0 + b1 * cb1 + b2 * cb2) * g]])
    alpha = cv2.transform(image[y0 + 1:y1 - 1, x0 + 1:x1 - 1], k)
    m00, m10, m01 = kern.coverage_moments(alpha, inner, y - y0 - 1, x - x0 - 1)
    # The binary centroid errs by at most ~0.35 px (4:2:2 on a small disc); a larger shift is
    # another object of similar colour within _SOFT_PAD px (a goal, a marker): clamp it.
    du = x0 + 1 + m10 / m00 - blob.u
    dv = y0 + 1 + m01 / m00 - blob.v
    lim = _SOFT_MAX_SHIFT
    return blob.u + min(lim, max(-lim, du)), blob.v + min(lim, max(-lim, dv))


def _undistorted(pts, rig):
    """``(n, 2)`` pixel points undistorted to the ideal pinhole image when ``rig`` has lens
    distortion (``rig.dist_coeffs``; one ``cv2.undistortPoints`` call), else as given."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    dist = getattr(rig, "dist_coeffs", None)
    if dist is None or not any(c != 0.0 for c in dist) or not len(pts):
        return pts
    try:
        K, dist = _lens_arrays(rig.f, rig.ou, rig.ov, tuple(dist))
    except TypeError:  # unhashable intrinsics: build them here
        K, dist = _lens_arrays.__wrapped__(rig.f, rig.ou, rig.ov, dist)
    return cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist, P=K,
                               criteria=UNDISTORT_CRITERIA).reshape(-1, 2)


@functools.lru_cache(maxsize=16)
def _lens_arrays(f, ou, ov, dist):
    """``(K, dist_coeffs)`` read-only float arrays of a camera, for cv2.undistortPoints
    (cached: two per stereo pair otherwise)."""
    K = np.array([[f, 0.0, ou], [0.0, f, ov], [0.0, 0.0, 1.0]])
    dist = np.asarray(dist, dtype=float).copy()
    K.flags.writeable = dist.flags.writeable = False
    return K, dist


def _centroids(left, right, rig):
    """``({name: [(u, v), ...]}, ...)`` parallel to the blobs of ``left`` and ``right``: the
    blobs' binary centroids, undistorted (:func:`_undistorted`; both images in one call).
    What the pairing and the gates judge; the reported centroids are :func:`soft_centroid`."""
    outs = [{name: [(b.u, b.v) for b in bs] for name, bs in blobs.items()}
            for blobs in (left, right)]
    where = [(o, name, i) for o in outs for name, cs in o.items() for i in range(len(cs))]
    ideal = _undistorted([o[name][i] for o, name, i in where], rig)
    for (o, name, i), (u, v) in zip(where, ideal):
        o[name][i] = (float(u), float(v))
    return outs


def detect_landmarks(left: np.ndarray, right: np.ndarray, palette: Palette, *,
                     max_dv: float = 1.5, min_area_ratio: float = 0.6, rig=None,
                     shapes: Mapping[str, LandmarkShape] | None = None,
                     physical: PhysicalGate = PhysicalGate(),
                     noise_model: PixelNoiseModel | None = None,
                     occlusion: OcclusionPolicy = OcclusionPolicy(),
                     return_blobs: bool = False, **gate):
    """Detect the palette's landmarks in a rectified stereo pair.

    Args:
        left, right: RGB uint8 images ``(H, W, 3)`` of equal shape.
        palette: the landmark colours.
        max_dv: epipolar tolerance ``|v_l - v_r|`` (pixels).
        min_area_ratio: smaller / larger blob area must be at least this.
        rig: optional camera intrinsics (anything with ``f``, ``ou``, ``ov``, e.g. a
            :class:`~localization.rig.StereoRig`): if given, centroids are corrected
            to the image of the sphere's centre (:func:`sphere_centre`); if it has
            non-zero ``dist_coeffs`` (OpenCV order), centroids are first undistorted to
            the ideal pinhole image (``cv2.undistortPoints``), and the epipolar and
            disparity checks use those coordinates. With a rig the physical gates
            apply (module docstring, 7): the disparity range always, radius and
            height for the landmarks in ``shapes``. A full rig
            (:class:`~localization.rig.StereoRig`) is needed for them.
        shapes: ``{name: LandmarkShape(radius_m, height_m)}`` (or plain pairs) of the
            landmarks, for the radius and height gates (e.g. from the scene config:
            ``sim.vision_presets.landmark_shapes``); ignored without ``rig``.
        physical: the gates' tolerances.
        occlusion: what happens to partly hidden landmarks (:class:`OcclusionPolicy`):
            more than ``max_missing`` hidden in an image: dropped; otherwise the
            centroid shift the hidden part can cause is added to ``cov`` (with a
            ``noise_model``; without one ``cov`` stays None).
        noise_model: a :class:`PixelNoiseModel` (e.g. the camera preset's,
            ``sim.vision_presets.default_pixel_noise_model``): each detection's ``cov``
            is its prediction; None leaves ``cov`` None.
        return_blobs: also return the chosen ``{name: (Blob_left, Blob_right)}``.
        **gate: shape-gate options of :func:`find_blobs`.

    Returns:
        ``{name: Detection}`` for landmarks found in both images, disc-shaped,
        away from the border, on the same epipolar line and with positive
        disparity (and the chosen blobs if ``return_blobs``).
    """
    _check_image(left, "left")
    _check_image(right, "right")
    if left.shape != right.shape:
        raise ValueError(f"left and right must have the same shape, got {left.shape} and "
                         f"{right.shape}")
    if rig is not None and not all(hasattr(rig, a) for a in ("f", "ou", "ov")):
        raise ValueError(f"rig must have f, ou and ov (e.g. a StereoRig), got {type(rig).__name__}")
    _check_palette(palette)
    shapes = _check_shapes(shapes, palette)
    if not isinstance(physical, PhysicalGate):
        raise ValueError(f"physical must be a PhysicalGate, got {type(physical).__name__}")
    if not isinstance(occlusion, OcclusionPolicy):
        raise ValueError(f"occlusion must be an OcclusionPolicy, got {type(occlusion).__name__}")
    if noise_model is not None and not isinstance(noise_model, PixelNoiseModel):
        raise ValueError(f"noise_model must be a PixelNoiseModel, got "
                         f"{type(noise_model).__name__}")
    gated = rig is not None and all(hasattr(rig, a) for a in
                                    ("baseline", "min_disparity", "cam_height", "height"))
    try:
        g = _make_gate(**gate)
    except TypeError as exc:
        raise TypeError(f"detect_landmarks: {exc}") from None
    # A landmark must be in both images: the right image is searched only for the colours
    # the left one has, and blobs are measured only for colours that both have (most frames
    # hold no landmark or one).
    rois_l = _coarse_rois(left, palette)
    rois_r = (_coarse_rois(right, palette, only=rois_l.keys(),
                           rows=_epipolar_rows(rois_l.values(), max_dv, left.shape[0]))
              if rois_l else {})
    both = rois_l.keys() & rois_r.keys()
    bl = _blobs_of(left, palette, {k: rois_l[k] for k in both}, g)
    br = _blobs_of(right, palette, {k: rois_r[k] for k in both}, g)
    cl, cr = _centroids(bl, br, rig)
    picked = []
    for name in palette.names:
        cands = []
        for a, (au, av) in zip(bl.get(name, ()), cl.get(name, ())):
            if not a.ok:
                continue
            for b, (bu, bv) in zip(br.get(name, ()), cr.get(name, ())):
                if (b.ok and abs(av - bv) <= max_dv and au - bu > 0
                        and min(a.area, b.area) >= min_area_ratio * max(a.area, b.area)
                        and (not gated or _physically_plausible(
                            a, b, au, av, bu, bv, rig, shapes.get(name), physical))):
                    cands.append((a.area + b.area, a, b, au - bu))
        if cands:
            _, a, b, d = max(cands, key=lambda t: t[0])
            miss, radii = _occlusion(a, b, rig, shapes.get(name), d, occlusion)
            if max(miss) > occlusion.max_missing:
                continue  # less than half of it in view: its centroid says little
            picked.append((name, a, b, miss, radii))
    # The reported centroids: the chosen blobs' coverage centroids (step 5), undistorted in
    # one call; the pairing and the gates above judged the binary ones (the same choices).
    ideal = _undistorted([_soft_centroid(img, blob) for _, a, b, _, _ in picked
                          for img, blob in ((left, a), (right, b))], rig)
    dets, chosen = {}, {}
    for (name, a, b, miss, radii), (ul, vl), (ur, vr) in zip(picked, ideal[0::2], ideal[1::2]):
        if rig is not None:
            ul, vl = sphere_centre(ul, vl, a.moments, rig.f, rig.ou, rig.ov)
            ur, vr = sphere_centre(ur, vr, b.moments, rig.f, rig.ou, rig.ov)
        det = Detection(float(ul), float(vl), float(ur), float(vr), a.area, b.area,
                        core_left=a.core_fraction, core_right=b.core_fraction)
        if noise_model is not None:
            if noise_model.uses_noise_level:  # measured only where it is used (cost)
                det = det._replace(noise_left=blob_noise(left, a),
                                   noise_right=blob_noise(right, b))
            det = det._replace(cov=noise_model.predict(det)
                               + occlusion_cov(miss, radii, occlusion))
        dets[name] = det
        chosen[name] = (a, b)
    return (dets, chosen) if return_blobs else dets
