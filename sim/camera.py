"""The robot camera model: what turns MuJoCo's ideal pinhole render into a camera's image.

The field names below are a contract between the scene (stages 1-2, applied while
rendering) and :meth:`CameraModel.process` (stages 3-5).

The chain, in physical order; each stage is configurable and "off" is exactly no effect:

1. Pixel integration (scene): ``supersample`` k renders k x larger, then
   ``cv2.INTER_AREA`` down, so edge pixels carry fractional coverage.
2. Exposure (scene): the image integrates over ``exposure_s`` along the robot's and the
   head's motion; ``subframes`` >= 2 renders that many sub-frames (exact), 0 uses the
   image-space approximation; ``readout_s`` > 0 is a rolling shutter; ``stereo_offset_s``
   delays the right camera's exposure.
3. Optics (process): Gaussian point-spread function ``psf_sigma_px``, lens distortion
   ``dist_coeffs`` (OpenCV order k1, k2, p1, p2, k3) by an inverse map.
4. Sensor (process): RGGB Bayer mosaic (``bayer``); photo-electrons (a white render pixel
   collects ``white_fill * full_well_e``), shot and read noise (variance ``a y + b`` in DN,
   Foi et al. 2008), analog ``gain``, clipping and ``raw_bits`` quantisation.
5. Image pipeline (process): ``gamma`` encoding, demosaicing (bilinear), YUV 4:2:2
   (``yuv422``), JPEG (``jpeg_quality``).

Signal model of :meth:`CameraModel.process`. The ideal render is display-referred: a value
``v`` is decoded to linear light ``x = L(v / 255)`` with the inverse of the camera's transfer
curve (BT.709's form, exponent ``1 / gamma``, linear toe). Optics act on linear light
(the PSF in the ideal image, then the distortion map: the map's local scale is within ~10 %
of 1 for robot_qvga, so the PSF's width changes little). The sensor collects
``e = x * white_fill * full_well_e`` electrons and reads ``y = e * gain * FS / full_well_e``
raw DN (``FS = 2**raw_bits - 1``; unit gain maps the full well to full scale) with Gaussian
noise of variance
``gain * FS / full_well_e * y + (read_noise_e * gain * FS / full_well_e) ** 2``; the raw is
clipped to ``[0, min(1, gain) * FS]`` (ADC range, full well) and rounded. The image pipeline
encodes the raw mosaic with the transfer curve to 8 bits and demosaics it (cheap ISPs do it
in this order; it only shapes colour edges), then applies 4:2:2 and JPEG. Without noise and
with every other stage off the chain returns the render (to a DN where ``raw_bits > 8``).
:meth:`CameraModel.noise_coefficients` gives ``a, b`` on the 8-bit scale.

Presets (:data:`PRESETS`):

* ``"ideal"``: every stage off, today's exact pinhole renders (bit-identical).
* ``"robot_qvga"`` (the default): a global-shutter QVGA CMOS (6 um pixels, 10k e- well,
  8 e- read noise, 10-bit ADC) behind a small M12 lens (mild barrel, ~0.5 px blur) in a
  well-lit hall, where a 5 ms exposure fills 80 % of the well; its ISP delivers YUYV 4:2:2
  like classic robot-soccer cameras.
* ``"low_light"``: the same camera with 3x less light: auto-exposure doubles the exposure
  (more motion blur) and adds 1.5x gain for the rest (1.5x fewer electrons, the same
  brightness, 1.5x the shot-noise variance per DN).
* ``"rolling_shutter"``: the same camera read out row by row over 20 ms (a rolling-shutter
  CMOS at 30 fps reads its rows over most of the frame time).
* ``"webcam_jpeg"``: two cheap, unsynchronised USB webcams: small pixels (4k e- well) at 2x
  gain behind a wide plastic lens (strong barrel, softer PSF), longer indoor exposure,
  rolling shutter, MJPEG at quality 75.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from statistics import NormalDist

import cv2
import numpy as np

from localization.rig import as_dist_coeffs
from localization.vision import UNDISTORT_CRITERIA

__all__ = ["CameraModel", "PRESETS", "BAYER_TO_RGB"]

# OpenCV names a Bayer pattern by the second row's second and third pixels, so R at (0, 0)
# (RGGB) is "BG"; cv2.COLOR_BayerRGGB2RGB is the same code under its OpenCV 5 name.
BAYER_TO_RGB = cv2.COLOR_BayerBG2RGB
_NORMAL_BITS = 16  # noise draws: inverse normal CDF on 16-bit uniforms (tails to 4.4 sigma)
_RGGB = ((0, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 2))  # (row, column, colour) of the 2x2 sites
_NO_DRAWS = np.zeros(0, np.uint16)
_STAGES_3_5 = ("dist_coeffs", "psf_sigma_px", "bayer", "full_well_e", "white_fill",
               "read_noise_e", "gain", "raw_bits", "gamma", "yuv422", "jpeg_quality")


def _is_number(v) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(v))


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@dataclass(frozen=True)
class CameraModel:
    """A camera's physics and image pipeline (see the module docstring for the stages).

    Attributes:
        name: a label for reports.
        supersample: stage 1, integer k >= 1 (1 = off).
        exposure_s: stage 2, exposure time (s); 0 = instantaneous.
        subframes: stage 2, 0 = image-space motion-blur approximation, >= 2 = exact by
            that many sub-frame renders.
        readout_s: stage 2, rolling-shutter readout time of all rows (s); 0 = global shutter.
        stereo_offset_s: stage 2, the right exposure starts this long after the left (s).
        dist_coeffs: stage 3, ``(k1, k2, p1, p2, k3)``; zeros = no distortion.
        psf_sigma_px: stage 3, standard deviation (px) of the Gaussian PSF; 0 = off.
        bayer: stage 4, sample through an RGGB colour filter array (R at (0, 0), G at
            (0, 1) and (1, 0), B at (1, 1)) and demosaic in stage 5.
        full_well_e: stage 4, electrons of a full pixel; 0 = no photon or read noise.
        white_fill: stage 4, fraction of the full well a white (255) render pixel fills
            during the exposure (scene light x exposure time x aperture); > 1 saturates.
        read_noise_e: stage 4, read noise (electrons rms, before the gain).
        gain: stage 4, analog gain; 1 maps the full well to the raw full scale.
        raw_bits: stage 4, bits of the raw signal (8..12).
        gamma: stage 5 (and the render's decoding): the transfer curve's exponent is
            ``1 / gamma``, in BT.709's form with a linear toe below 1.8 % (gamma = 1/0.45
            is BT.709 itself; 1 = linear, no curve).
        yuv422: stage 5, average the chroma of each horizontal pixel pair (BT.601 YUYV).
        jpeg_quality: stage 5, JPEG quality 1..100; 0 = no JPEG.
    """

    name: str = "custom"
    supersample: int = 1
    exposure_s: float = 0.0
    subframes: int = 0
    readout_s: float = 0.0
    stereo_offset_s: float = 0.0
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    psf_sigma_px: float = 0.0
    bayer: bool = False
    full_well_e: float = 0.0
    white_fill: float = 1.0
    read_noise_e: float = 0.0
    gain: float = 1.0
    raw_bits: int = 8
    gamma: float = 1.0
    yuv422: bool = False
    jpeg_quality: int = 0

    def __post_init__(self):
        if not (_is_int(self.supersample) and 1 <= self.supersample <= 8):
            raise ValueError(f"CameraModel.supersample must be an integer in 1..8, got "
                             f"{self.supersample!r}")
        if not (_is_int(self.subframes) and (self.subframes == 0 or 2 <= self.subframes <= 64)):
            raise ValueError(f"CameraModel.subframes must be 0 (approximation) or 2..64, got "
                             f"{self.subframes!r}")
        for name in ("exposure_s", "readout_s", "stereo_offset_s", "psf_sigma_px",
                     "full_well_e", "read_noise_e"):
            v = getattr(self, name)
            if not (_is_number(v) and v >= 0):
                raise ValueError(f"CameraModel.{name} must be a finite number >= 0, got {v!r}")
        for name in ("white_fill", "gain"):
            v = getattr(self, name)
            if not (_is_number(v) and v > 0):
                raise ValueError(f"CameraModel.{name} must be a finite number > 0, got {v!r}")
        if self.psf_sigma_px > 10:
            raise ValueError(f"CameraModel.psf_sigma_px must be <= 10 px, got "
                             f"{self.psf_sigma_px!r}")
        if self.read_noise_e > 0 and self.full_well_e == 0:
            raise ValueError("CameraModel.read_noise_e > 0 needs full_well_e > 0 (electrons "
                             "set the noise scale)")
        if not (_is_number(self.gamma) and 0.2 <= self.gamma <= 5):
            raise ValueError(f"CameraModel.gamma must be a number in [0.2, 5], got "
                             f"{self.gamma!r}")
        if not (_is_int(self.raw_bits) and 8 <= self.raw_bits <= 12):
            raise ValueError(f"CameraModel.raw_bits must be an integer in 8..12, got "
                             f"{self.raw_bits!r}")
        if not (_is_int(self.jpeg_quality) and 0 <= self.jpeg_quality <= 100):
            raise ValueError(f"CameraModel.jpeg_quality must be an integer in 0..100 (0 = no "
                             f"JPEG), got {self.jpeg_quality!r}")
        for name in ("bayer", "yuv422"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"CameraModel.{name} must be a bool, got "
                                 f"{getattr(self, name)!r}")
        object.__setattr__(self, "dist_coeffs", as_dist_coeffs(self.dist_coeffs, "CameraModel"))
        for name in ("bayer", "yuv422"):
            object.__setattr__(self, name, bool(getattr(self, name)))
        # process() is the identity when every field it reads has its default (not a
        # dataclass field: eq, hash and repr ignore it).
        object.__setattr__(self, "_identity", all(
            getattr(self, f.name) == f.default for f in fields(self) if f.name in _STAGES_3_5))

    # --- what is on --------------------------------------------------------------
    @property
    def is_ideal(self) -> bool:
        """True when every stage is off: the render is returned unchanged."""
        return self == CameraModel(name=self.name)

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.dist_coeffs)

    @property
    def has_noise(self) -> bool:
        """True when :meth:`process` draws random numbers (needs an ``rng``)."""
        return self.full_well_e > 0

    @property
    def _full_scale(self) -> int:
        return (1 << self.raw_bits) - 1

    def noise_coefficients(self) -> tuple[float, float]:
        """``(a, b)``: the raw signal's variance is ``a * y + b`` (DN^2) at mean ``y`` (DN),
        both on the 8-bit scale (255 = raw full scale), before the gamma encoding.

        ``a = gain * 255 / full_well_e`` (shot noise); ``b`` is the read noise,
        ``(read_noise_e * a) ** 2``, plus the raw quantisation's ``(255 / FS) ** 2 / 12``
        (valid where the noise spans a DN or more). With ``gamma = 1``, no Bayer mosaic,
        PSF, 4:2:2 or JPEG and ``raw_bits = 8`` this is the variance of the output pixels;
        with ``raw_bits > 8`` the 8-bit output adds its own 1/12.
        """
        scale = 255.0 / self._full_scale
        q = scale * scale / 12.0
        if not self.has_noise:
            return 0.0, q
        a = self.gain * 255.0 / self.full_well_e
        return a, (self.read_noise_e * a) ** 2 + q

    # --- geometry ----------------------------------------------------------------
    def render_margin_px(self, camera_matrix, width: int, height: int) -> int:
        """Pixels the scene must render beyond each image border so that the distortion
        map never samples outside the render (0 without distortion).

        ``camera_matrix``: 3x3 of the ``(height, width)`` output image. The render with
        the margin has the same focal length and its principal point shifted by the
        margin. Returns the largest excursion of the map outside the image, rounded up,
        plus 2 (bilinear interpolation and the PSF's reach).
        """
        if not self.has_distortion:
            return 0
        k = _camera_matrix_key(camera_matrix)
        _check_size(width, height)
        return _margin(int(width), int(height), k, self.dist_coeffs)

    # --- stages 3-5 --------------------------------------------------------------
    def process(self, image: np.ndarray, rng: np.random.Generator | None = None, *,
                camera_matrix=None, margin: int = 0, work: Workspace | None = None
                ) -> np.ndarray:
        """Stages 3-5 on one ideal RGB uint8 image ``(H + 2 margin, W + 2 margin, 3)``;
        returns a new ``(H, W, 3)`` uint8 array. ``camera_matrix`` (3x3, of the output
        image) is needed only with distortion; without it the margin is cropped.
        ``work``: a :class:`Workspace` for the intermediate arrays (only a speed-up).

        A pure function of its arguments: all randomness comes from ``rng`` (required
        when :attr:`has_noise`).
        """
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
                or image.shape[2] != 3:
            raise ValueError(f"image must be an RGB uint8 array (H, W, 3), got "
                             f"{getattr(image, 'dtype', type(image).__name__)} "
                             f"{getattr(image, 'shape', '')}")
        m, H, W, k = self._check_process(image, rng, camera_matrix, margin)
        if self._identity:
            return image[m:m + H, m:m + W].copy()
        # Decode to linear raw DN straight into the colour planes.
        work = Workspace() if work is None else work
        lut = _decode_lut(self.gamma, self.white_fill * self.gain * self._full_scale)
        planes = work.get("planes", (3,) + image.shape[:2])
        for c, p in enumerate(cv2.split(np.ascontiguousarray(image))):
            cv2.LUT(p, lut, dst=planes[c])
        return self._stages_3_5(planes, 1.0, m, H, W, k, rng, work)

    def process_linear(self, linear: np.ndarray, rng: np.random.Generator | None = None, *,
                       camera_matrix=None, margin: int = 0, work: Workspace | None = None
                       ) -> np.ndarray:
        """:meth:`process` for an image already in linear light: ``linear`` float32
        ``(H + 2 margin, W + 2 margin, 3)`` in [0, 1], as
        :func:`sim.exposure.to_linear` decodes a render (the scene hands its integrated
        exposure over like this, saving an encode to 8 bits and a decode). Equal to
        ``process(to_display(linear))`` but for that 8-bit rounding."""
        if not isinstance(linear, np.ndarray) or linear.dtype != np.float32 \
                or linear.ndim != 3 or linear.shape[2] != 3:
            raise ValueError(f"linear must be a float32 array (H, W, 3), got "
                             f"{getattr(linear, 'dtype', type(linear).__name__)} "
                             f"{getattr(linear, 'shape', '')}")
        m, H, W, k = self._check_process(linear, rng, camera_matrix, margin)
        if self._identity:  # gamma 1: the display value is 255 x the linear light
            return cv2.convertScaleAbs(linear[m:m + H, m:m + W], alpha=255.0)
        work = Workspace() if work is None else work
        planes = work.get("planes", (3,) + linear.shape[:2])
        cv2.split(np.ascontiguousarray(linear), list(planes))  # written in place
        return self._stages_3_5(planes, self.white_fill * self.gain * self._full_scale, m, H,
                                W, k, rng, work)

    def process_planes(self, planes: np.ndarray, rng: np.random.Generator | None = None, *,
                       camera_matrix=None, margin: int = 0, work: Workspace | None = None
                       ) -> np.ndarray:
        """:meth:`process_linear` for linear light as colour planes: ``planes`` float32
        ``(3, H + 2 margin, W + 2 margin)`` in [0, 1] (R, G, B), which it overwrites (the
        scene's stage 1 writes its pixels like this). The same result as
        ``process_linear(planes.transpose(1, 2, 0))`` without the split into planes."""
        if not isinstance(planes, np.ndarray) or planes.dtype != np.float32 \
                or planes.ndim != 3 or planes.shape[0] != 3 or not planes.flags.c_contiguous:
            raise ValueError(f"planes must be a C-contiguous float32 array (3, H, W), got "
                             f"{getattr(planes, 'dtype', type(planes).__name__)} "
                             f"{getattr(planes, 'shape', '')}")
        m, H, W, k = self._check_process(planes.transpose(1, 2, 0), rng, camera_matrix,
                                         margin)
        if self._identity:
            return cv2.convertScaleAbs(cv2.merge(list(planes[:, m:m + H, m:m + W])),
                                       alpha=255.0)
        work = Workspace() if work is None else work
        return self._stages_3_5(planes, self.white_fill * self.gain * self._full_scale, m, H,
                                W, k, rng, work)

    def _check_process(self, image, rng, camera_matrix, margin) -> tuple:
        """Validate process()'s arguments; ``(margin, H, W, key)``: the output's size and
        the camera matrix as a key of the map caches (None without distortion)."""
        if not (_is_int(margin) and margin >= 0):
            raise ValueError(f"margin must be an integer >= 0, got {margin!r}")
        m = int(margin)
        H, W = image.shape[0] - 2 * m, image.shape[1] - 2 * m
        if H < 2 or W < 2:
            raise ValueError(f"image {image.shape[:2]} is too small for margin {m}")
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if self.has_noise and rng is None:
            raise ValueError(f"camera {self.name!r} has sensor noise: process() needs an rng "
                             "(numpy.random.Generator)")
        if self.yuv422 and W % 2:
            raise ValueError(f"yuv422 needs an even image width, got {W}")
        k = None
        if self.has_distortion:
            if camera_matrix is None:
                raise ValueError(f"camera {self.name!r} has lens distortion: process() needs "
                                 "the output image's camera_matrix")
            k = _camera_matrix_key(camera_matrix)
            need = _margin(W, H, k, self.dist_coeffs)
            if m < need:
                raise ValueError(f"margin {m} px is too small for this distortion: render "
                                 f"with render_margin_px(...) = {need}")
        return m, H, W, k

    def _stages_3_5(self, planes, scale, m, H, W, k, rng, work) -> np.ndarray:
        """Stages 3-5 from the colour planes ``planes`` float32 ``(3, H + 2m, W + 2m)``
        (overwritten) of linear light times ``1 / scale`` in raw DN; ``k``: the camera
        matrix key (None: no distortion).

        OpenCV runs single-threaded meanwhile: on images this small its thread pool's
        waiting workers cost more CPU than they save time (measured: 1.4 against 0.9 ms of
        CPU per default-camera pair on 2 cores, the same wall time), and the renderer's
        threads want the other cores. The setting is restored on return."""
        threads = cv2.getNumThreads()
        if threads == 1:
            return self._stages_3_5_now(planes, scale, m, H, W, k, rng, work)
        cv2.setNumThreads(1)
        try:
            return self._stages_3_5_now(planes, scale, m, H, W, k, rng, work)
        finally:
            cv2.setNumThreads(threads)

    def _stages_3_5_now(self, planes, scale, m, H, W, k, rng, work) -> np.ndarray:
        # Stage 3, per colour plane, on linear light (the PSF also applies ``scale``).
        if self.psf_sigma_px > 0:
            kernel = _psf_kernel(self.psf_sigma_px)
            for p in planes:  # each plane on its own: its borders reflect
                cv2.sepFilter2D(p, -1, kernel, kernel * np.float32(scale), dst=p,
                                borderType=cv2.BORDER_REFLECT_101)
            scale = 1.0
        # Stage 4: sample each output pixel through the distortion map (only the colour
        # its filter passes, with a Bayer mosaic), add noise, quantise.
        if self.bayer:
            sig = work.get("signal", (H, W))
            if k is not None:  # one remap from the stacked planes samples the mosaic
                stack = planes.reshape(-1, planes.shape[2])
                cv2.remap(stack, *_bayer_stack_maps(W, H, k, self.dist_coeffs, m),
                          cv2.INTER_LINEAR, dst=sig)
            else:
                for i, j, c in _RGGB:
                    sig[i::2, j::2] = planes[c][m + i:m + H:2, m + j:m + W:2]
        elif k is not None:
            maps = _remap_maps(W, H, k, self.dist_coeffs, m)
            sig = cv2.merge([cv2.remap(p, *maps, cv2.INTER_LINEAR) for p in planes])
        else:
            sig = cv2.merge([p[m:m + H, m:m + W] for p in planes])
        out = self._noise_encode(sig, scale, rng, work)
        # Stage 5 (the transfer curve came with the quantisation).
        if self.bayer:
            out = _demosaic(out)
        if self.yuv422:
            out = _yuv422(out)
        if self.jpeg_quality:
            out = _jpeg(out, self.jpeg_quality)
        return out

    def _noise_encode(self, sig: np.ndarray, scale: float, rng, work: Workspace
                      ) -> np.ndarray:
        """Stage 4's noise and quantisation and stage 5's transfer curve in one pass:
        the raw signal ``sig * scale`` (float32 DN, ``(H, W)`` or ``(H, W, 3)``) plus shot
        and read noise, rounded, clipped to the ADC range, encoded to 8 bits."""
        from . import _camera_kernels as ck  # lazy: compiled on first use

        top = int(math.floor(min(1.0, self.gain) * self._full_scale))
        top = min(top, (1 << self.raw_bits) - 1)
        if self.has_noise:
            g = self.gain * self._full_scale / self.full_well_e  # DN per electron
            # 16-bit uniforms: the raw 64-bit output of the Generator's bit generator (its
            # cheapest path here), four per draw.
            count = sig.size
            draws = rng.bit_generator.random_raw(-(-count // 4)).view(np.uint16)[:count]
            r2 = (self.read_noise_e * g) ** 2
        else:
            draws, g, r2 = _NO_DRAWS, 0.0, 0.0
        out = np.empty(sig.shape, np.uint8)
        ck.noise_encode(sig.reshape(-1), np.float32(scale), draws, _normal_table(),
                        np.float32(g), np.float32(r2), top,
                        _encode_lut(self.gamma, self.raw_bits), out.reshape(-1))
        return out


class Workspace:
    """Scratch arrays reused between calls, by name. (Here a fresh megabyte-sized array
    costs more in page faults than the arithmetic done on it.) Hold one per caller, e.g.
    per scene: results never live in it, so only speed depends on it."""

    def __init__(self):
        self._arrays = {}

    def get(self, name, shape, dtype=np.float32) -> np.ndarray:
        """An uninitialised array ``shape``/``dtype``, the same one for the same name."""
        a = self._arrays.get(name)
        if a is None or a.shape != tuple(shape) or a.dtype != dtype:
            a = self._arrays[name] = np.empty(shape, dtype)
        return a


# --------------------------------------------------------------------------- helpers
def _check_size(width, height):
    if not (_is_int(width) and _is_int(height) and width >= 2 and height >= 2):
        raise ValueError(f"width and height must be integers >= 2, got {width!r}, {height!r}")


def _camera_matrix_key(camera_matrix) -> tuple:
    """Validated 3x3 pinhole matrix as a hashable tuple of 9 floats."""
    try:
        k = np.asarray(camera_matrix, dtype=float)
    except (TypeError, ValueError):
        k = np.zeros(0)
    if (k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0
            or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1):
        raise ValueError(f"camera_matrix must be a finite 3x3 [[fx, s, cx], [0, fy, cy], "
                         f"[0, 0, 1]] with fx, fy > 0, got {camera_matrix!r}")
    return tuple(float(v) for v in k.ravel())


@lru_cache(maxsize=32)
def _ideal_coords(width: int, height: int, k: tuple, dist: tuple) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of the distorted ``(height, width)`` image, the ideal (pinhole)
    pixel it sees, in the same image frame: ``(map_x, map_y)``, float64 ``(H, W)``."""
    K = np.array(k).reshape(3, 3)
    xs, ys = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    grid = np.stack([xs.ravel(), ys.ravel()], axis=-1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(grid, K, np.array(dist), P=K,
                                criteria=UNDISTORT_CRITERIA).reshape(height, width, 2)
    mx, my = ideal[..., 0].copy(), ideal[..., 1].copy()
    mx.flags.writeable = my.flags.writeable = False
    return mx, my


@lru_cache(maxsize=32)
def _margin(width: int, height: int, k: tuple, dist: tuple) -> int:
    mx, my = _ideal_coords(width, height, k, dist)
    excursion = max(0.0, -mx.min(), mx.max() - (width - 1), -my.min(), my.max() - (height - 1))
    return int(math.ceil(excursion)) + 2


@lru_cache(maxsize=32)
def _remap_maps(width: int, height: int, k: tuple, dist: tuple, margin: int):
    """``cv2.remap`` maps from the output image into the render with ``margin``."""
    mx, my = _ideal_coords(width, height, k, dist)
    fx, fy = (mx + margin).astype(np.float32), (my + margin).astype(np.float32)
    fx.flags.writeable = fy.flags.writeable = False
    return fx, fy


@lru_cache(maxsize=32)
def _bayer_stack_maps(width: int, height: int, k: tuple, dist: tuple, margin: int):
    """The maps of :func:`_remap_maps` into the colour planes stacked vertically
    (``(3 (H + 2m), W + 2m)``): each pixel samples the plane its filter passes. The
    margin keeps every bilinear sample inside its own plane."""
    mx, my = _remap_maps(width, height, k, dist, margin)
    my = my.copy()
    rows = height + 2 * margin
    for i, j, c in _RGGB:
        my[i::2, j::2] += c * rows
    my.flags.writeable = False
    return mx, my


_TOE = 0.018  # BT.709: the transfer curve is linear below this linear level


@lru_cache(maxsize=16)
def _oetf_params(gamma: float) -> tuple[float, float]:
    """``(alpha, slope)`` of the BT.709-form transfer curve with exponent ``1 / gamma``:
    ``V = (1 + alpha) L ** (1 / gamma) - alpha`` above ``_TOE``, ``V = slope L`` below,
    continuous in value and slope (``gamma = 1 / 0.45`` gives BT.709's 0.099 and 4.5;
    ``gamma = 1`` the identity). The linear toe bounds the noise gain in the blacks,
    which a pure power law makes infinite."""
    p = 1.0 / gamma
    tp = _TOE ** p * (1.0 - p)
    alpha = tp / (1.0 - tp)
    return alpha, (1.0 + alpha) * p * _TOE ** (p - 1.0)


def _oetf(lin: np.ndarray, gamma: float) -> np.ndarray:
    """Linear light in [0, 1] -> encoded value in [0, 1]."""
    alpha, slope = _oetf_params(gamma)
    lin = np.asarray(lin, dtype=float)
    return np.where(lin < _TOE, slope * lin,
                    (1.0 + alpha) * np.maximum(lin, _TOE) ** (1.0 / gamma) - alpha)


def _inverse_oetf(v: np.ndarray, gamma: float) -> np.ndarray:
    """Encoded value in [0, 1] -> linear light in [0, 1]."""
    alpha, slope = _oetf_params(gamma)
    v = np.asarray(v, dtype=float)
    return np.where(v < slope * _TOE, v / slope,
                    ((np.maximum(v, slope * _TOE) + alpha) / (1.0 + alpha)) ** gamma)


@lru_cache(maxsize=16)
def _decode_lut(gamma: float, scale: float) -> np.ndarray:
    """``(256,)`` float32: display value -> linear raw DN, ``scale * L(v / 255)``."""
    lut = (scale * _inverse_oetf(np.arange(256) / 255.0, gamma)).astype(np.float32)
    lut.flags.writeable = False
    return lut


@lru_cache(maxsize=16)
def _encode_lut(gamma: float, raw_bits: int) -> np.ndarray:
    """``(2**raw_bits,)`` uint8: raw DN -> display value ``255 V(y / FS)``."""
    fs = (1 << raw_bits) - 1
    lut = np.rint(255.0 * _oetf(np.arange(fs + 1) / fs, gamma)).astype(np.uint8)
    lut.flags.writeable = False
    return lut


@lru_cache(maxsize=16)
def _psf_kernel(sigma: float) -> np.ndarray:
    """1-D float32 kernel: a sampled Gaussian whose discrete variance is exactly
    ``sigma**2``, so a blob's second moments grow by ``sigma**2`` per axis (a kernel
    sampled at ``sigma`` itself falls 7 % short at 0.5 px)."""
    radius = max(1, int(round(2.5 * sigma)))  # the variance match makes up for the tails
    n = np.arange(-radius, radius + 1, dtype=float)

    def var(s):
        w = np.exp(-0.5 * (n / s) ** 2)
        return float((w * n * n).sum() / w.sum())

    lo, hi = 1e-3, sigma + 1.0
    for _ in range(60):  # var(s) is increasing in s
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if var(mid) < sigma * sigma else (lo, mid)
    w = np.exp(-0.5 * (n / (0.5 * (lo + hi))) ** 2)
    k = (w / w.sum()).astype(np.float32).reshape(-1, 1)
    k.flags.writeable = False
    return k


@lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """``(2**16,)`` float32 standard-normal quantiles at the cell centres, rescaled to
    unit variance: a table look-up on uniform 16-bit draws is ~4x cheaper than
    ``Generator.standard_normal`` here."""
    n = 1 << _NORMAL_BITS
    inv = NormalDist().inv_cdf
    t = np.array([inv((i + 0.5) / n) for i in range(n // 2)])
    t = np.concatenate([t, -t[::-1]])
    t /= math.sqrt(np.mean(t * t))
    t = t.astype(np.float32)
    t.flags.writeable = False
    return t


def _demosaic(mosaic: np.ndarray) -> np.ndarray:
    """Bilinear demosaicing of an RGGB mosaic ``(H, W)`` uint8 -> RGB ``(H, W, 3)``."""
    return cv2.cvtColor(mosaic, BAYER_TO_RGB)


def _yuv422(rgb: np.ndarray) -> np.ndarray:
    """Through BT.601 YUYV (4:2:2: one U, V per horizontal pixel pair, their average)."""
    return cv2.cvtColor(cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_YUY2), cv2.COLOR_YUV2RGB_YUY2)


def _jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV without a JPEG codec
        raise RuntimeError("cv2.imencode could not write a JPEG")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------- presets
_ROBOT_QVGA = CameraModel(
    name="robot_qvga", supersample=2, exposure_s=0.005, subframes=0,
    dist_coeffs=(-0.08, 0.0, 0.0, 0.0, 0.0), psf_sigma_px=0.5, bayer=True,
    full_well_e=10000.0, white_fill=0.8, read_noise_e=8.0, gain=1.0, raw_bits=10,
    gamma=2.2, yuv422=True)

PRESETS: dict[str, CameraModel] = {  # one line of physics each in the module docstring
    "ideal": CameraModel(name="ideal"),
    "robot_qvga": _ROBOT_QVGA,
    "low_light": replace(_ROBOT_QVGA, name="low_light", exposure_s=0.010,
                         white_fill=0.8 * 2.0 / 3.0, gain=1.5),
    "rolling_shutter": replace(_ROBOT_QVGA, name="rolling_shutter", readout_s=0.020),
    "webcam_jpeg": replace(_ROBOT_QVGA, name="webcam_jpeg", exposure_s=0.012,
                           readout_s=0.030, stereo_offset_s=0.008,
                           dist_coeffs=(-0.25, 0.08, 0.0, 0.0, 0.0), psf_sigma_px=0.8,
                           full_well_e=4000.0, white_fill=0.4, read_noise_e=6.0, gain=2.0,
                           jpeg_quality=75),
}
