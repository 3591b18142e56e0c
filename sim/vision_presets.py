"""What the scene knows that the vision module needs: landmark shapes for the physical gates
and the pixel-noise model fitted for each camera preset (shipped under ``assets/pixel_noise``).

``localization`` never imports ``sim``; this module turns the scene's configuration into the
plain arguments of :func:`localization.vision.detect_landmarks`.
"""
from __future__ import annotations

from localization.vision import LandmarkShape

__all__ = ["landmark_shapes"]


def landmark_shapes(config) -> dict[str, LandmarkShape]:
    """``{name: LandmarkShape(radius, height)}`` of a :class:`sim.config.SceneConfig`'s
    landmarks (for ``detect_landmarks(..., shapes=)``)."""
    return {lm.name: LandmarkShape(float(lm.radius), float(lm.position[2]))
            for lm in config.landmarks}
