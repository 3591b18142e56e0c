"""The camera chain's per-pixel loops (:mod:`sim.camera`, :mod:`sim.exposure`), compiled by Numba.

Why compiled: done as a chain of OpenCV and numpy calls, each stage walked the image once
and wrote a temporary (a 16-bit decode of the supersampled render, its average, a float
copy, the colour planes; the noise's variance, its square root, the rounded raw, the
clipped raw, the encoded image). Each kernel here is one pass doing the same arithmetic
per pixel in float32, in the order the calls did it, writing only its result:

* :func:`area_planes`: stage 1 for a 2x supersampled render: the 16-bit linear decode of
  the four sub-pixels, their rounded mean (``(sum + 2) >> 2``, OpenCV's ``INTER_AREA`` on
  16-bit data at scale 2), times ``scale``, straight into colour planes.
* :func:`noise_encode`: stage 4-5's shot and read noise, rounding, clipping and the
  transfer curve's look-up table.

Compiled on first use and cached beside this file (``cache=True``); imported from a zip
(no cache locator) they are compiled in each process, like ``localization._vision_kernels``.
"""
from __future__ import annotations

import numba
import numpy as np


def _jit(fn):
    """``numba.njit``, cached on disk where Numba can write a cache for the module."""
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True)(fn)


@_jit
def area_planes(img, lut, scale, out):
    """Stage 1 at 2x: ``out[c, y, x] = float32((sum of lut[img] over the 2x2 block + 2) >> 2)
    * scale``.

    Args:
        img: ``(2H, 2W, 3)`` uint8, the supersampled render.
        lut: ``(256,)`` uint16, display value -> 16-bit linear light.
        scale: float32 factor applied to the 16-bit mean.
        out: ``(3, H, W)`` float32, written.
    """
    H, W = out.shape[1], out.shape[2]
    for y in range(H):
        r0 = 2 * y
        for x in range(W):
            c0 = 2 * x
            for c in range(3):
                s = (np.uint32(lut[img[r0, c0, c]]) + np.uint32(lut[img[r0, c0 + 1, c]])
                     + np.uint32(lut[img[r0 + 1, c0, c]])
                     + np.uint32(lut[img[r0 + 1, c0 + 1, c]]))
                out[c, y, x] = np.float32((s + np.uint32(2)) >> np.uint32(2)) * scale
    return out


@_jit
def noise_encode(sig, scale, draws, table, g, r2, top, lut, out):
    """Raw signal -> noisy, quantised, encoded 8-bit values, pixel by pixel (flat arrays).

    ``y = sig * scale``; with noise (``draws`` not empty) ``y += sqrt(max(y, 0) g + r2) *
    table[draws]`` (shot noise ``g`` DN per DN, read-noise variance ``r2``); the raw value
    is ``y`` rounded half to even, clipped to ``[0, top]``; ``out = lut[raw]``.

    Args:
        sig: ``(n,)`` float32 raw signal (DN).
        scale: float32 factor (1: none).
        draws: ``(n,)`` uint16 uniform draws, or ``(0,)`` for no noise.
        table: ``(65536,)`` float32 standard-normal quantiles of the draws.
        g, r2: float32 noise coefficients.
        top: the largest raw value (the clip).
        lut: ``(top + 1,)`` or larger uint8, raw DN -> display value.
        out: ``(n,)`` uint8, written.
    """
    noisy = draws.shape[0] > 0
    for i in range(sig.shape[0]):
        y = sig[i] * scale
        if noisy:
            v = max(y, np.float32(0.0)) * g + r2
            y = y + np.sqrt(v) * table[draws[i]]
        # Clipped as integers (compiled without branches: near black the noise's sign is
        # a coin toss, and mispredicted float branches cost more than the rest).
        r = min(max(np.int64(np.rint(y)), 0), top)
        out[i] = lut[r]
    return out
