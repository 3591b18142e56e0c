"""The robot camera model: what turns MuJoCo's ideal pinhole render into a camera's image.

SKELETON (to be completed): the field names below are a contract between the scene
(stages 1-2, applied while rendering) and :meth:`CameraModel.process` (stages 3-5).

The chain, in physical order; each stage is configurable and "off" is exactly no effect:

1. Pixel integration (scene): ``supersample`` k renders k x larger, then
   ``cv2.INTER_AREA`` down, so edge pixels carry fractional coverage.
2. Exposure (scene): the image integrates over ``exposure_s`` along the robot's and the
   head's motion; ``subframes`` >= 2 renders that many sub-frames (exact), 0 uses the
   image-space approximation; ``readout_s`` > 0 is a rolling shutter; ``stereo_offset_s``
   delays the right camera's exposure.
3. Optics (process): lens distortion ``dist_coeffs`` (OpenCV order k1, k2, p1, p2, k3),
   Gaussian point-spread function ``psf_sigma_px``.
4. Sensor (process): RGGB Bayer mosaic, signal-dependent noise, gain, clipping, 8 bits.
5. Image pipeline (process): demosaicing, gamma, YUV 4:2:2, JPEG.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """A camera's physics and image pipeline (see the module docstring for the stages).

    Attributes (stages 1-3 here; stages 4-5 are completed with :meth:`process`):
        name: a label for reports.
        supersample: stage 1, integer k >= 1 (1 = off).
        exposure_s: stage 2, exposure time (s); 0 = instantaneous.
        subframes: stage 2, 0 = image-space motion-blur approximation, >= 2 = exact by
            that many sub-frame renders.
        readout_s: stage 2, rolling-shutter readout time of all rows (s); 0 = global shutter.
        stereo_offset_s: stage 2, the right exposure starts this long after the left (s).
        dist_coeffs: stage 3, ``(k1, k2, p1, p2, k3)``; zeros = no distortion.
        psf_sigma_px: stage 3, standard deviation (px) of the Gaussian PSF; 0 = off.
    """

    name: str = "custom"
    supersample: int = 1
    exposure_s: float = 0.0
    subframes: int = 0
    readout_s: float = 0.0
    stereo_offset_s: float = 0.0
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    psf_sigma_px: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.supersample, (int, np.integer)) and 1 <= self.supersample <= 8):
            raise ValueError(f"CameraModel.supersample must be an integer in 1..8, got "
                             f"{self.supersample!r}")
        if not (isinstance(self.subframes, (int, np.integer))
                and (self.subframes == 0 or 2 <= self.subframes <= 64)):
            raise ValueError(f"CameraModel.subframes must be 0 (approximation) or 2..64, got "
                             f"{self.subframes!r}")
        for name in ("exposure_s", "readout_s", "stereo_offset_s", "psf_sigma_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"CameraModel.{name} must be a finite number >= 0, got {v!r}")
        d = tuple(float(c) for c in self.dist_coeffs)
        if len(d) != 5 or not all(math.isfinite(c) for c in d):
            raise ValueError(f"CameraModel.dist_coeffs must be 5 finite numbers (k1, k2, p1, p2, "
                             f"k3), got {self.dist_coeffs!r}")
        object.__setattr__(self, "dist_coeffs", d)

    @property
    def is_ideal(self) -> bool:
        """True when every stage is off: the render is returned unchanged."""
        return self == CameraModel(name=self.name)

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.dist_coeffs)

    def render_margin_px(self, camera_matrix, width: int, height: int) -> int:
        """Pixels the scene must render beyond each image border so that the distortion
        map never samples outside the render (0 without distortion)."""
        if not self.has_distortion:
            return 0
        raise NotImplementedError("distortion: to be completed")

    def process(self, image: np.ndarray, rng: np.random.Generator | None = None, *,
                camera_matrix=None, margin: int = 0) -> np.ndarray:
        """Stages 3-5 on one ideal RGB uint8 image ``(H + 2 margin, W + 2 margin, 3)``;
        returns ``(H, W, 3)`` uint8. ``camera_matrix`` (3x3, of the output image) is needed
        only with distortion."""
        if self.is_ideal and margin == 0:
            return image
        raise NotImplementedError("stages 3-5: to be completed")


PRESETS: dict[str, CameraModel] = {
    "ideal": CameraModel(name="ideal"),
}
