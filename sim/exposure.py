"""Stages 1-2 of the camera chain as pure functions: pixel integration and exposure.

:class:`sim.scene.SoccerScene` renders, these functions say *what* to render and how to
combine it:

* **Time.** ``t = 0`` is the middle of the left camera's exposure; ``pose`` and ``pan``
  given to ``render_stereo`` are the state at that instant (the ground truth). During the
  exposure the robot moves at the constant body velocity of ``motion = (v_x, v_y, omega,
  pan_rate)`` (robot frame; m/s, m/s, rad/s, rad/s), along the exact arc of
  :func:`localization.motion.motion_model`, and the head pans at ``pan_rate``. The right
  camera's exposure is centred ``stereo_offset_s`` later than the left one's.
* **Light.** Images are integrated in linear light. As in :meth:`sim.camera.CameraModel.process`
  a render is display-referred, encoded with the camera's transfer curve of exponent
  ``1 / gamma`` (``gamma = 1``: the render is linear), so it is decoded before it is
  averaged and encoded again after.
* **Rows.** With a rolling shutter of readout time ``R`` row ``r`` of an ``H``-row image
  is exposed around ``t_r = (r / (H - 1) - 1/2) R`` (the middle row at ``t = 0``).
* **Exact: sub-frames.** ``n`` renders at the midpoints of ``n`` equal cells of the time
  in which any row integrates light (:func:`subframe_times`); each row averages those in
  its exposure window (:func:`row_weights`).
* **Approximate: image space** (``subframes = 0``). One render at mid-exposure, blurred
  along x by a line of the length the image centre moves during the exposure
  (:func:`image_speed`, :func:`line_kernel`) and, for a rolling shutter, each row shifted
  by that motion at its time. Its centroids are the mid-exposure ones; the exact
  integration differs from them only to second order (the blob's magnification changing
  across the blur, the curvature of its path): under 0.05 px for the env's fastest motion
  with exposures up to 10 ms (tests/test_exposure.py).
"""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from localization.motion import motion_model

# The camera's transfer curve (BT.709 form), so that "linear light" means the same here as
# in CameraModel.process.
from .camera import _TOE, Workspace, _oetf_params  # noqa: F401  (Workspace: re-exported)
from .camera import _decode_lut as _camera_decode_lut

#: Depth (m) at which the image-space approximation evaluates the image motion caused by
#: translation: landmarks are seen from about 0.5 to 3 m, and a translation's image speed
#: goes with 1/depth, whose middle over that range is near 1.5 m. (The blur is symmetric
#: about mid-exposure, so the depth sets the blur length, never a centroid.)
NOMINAL_DEPTH_M = 1.5


def to_linear(image: np.ndarray, gamma: float, out: np.ndarray | None = None) -> np.ndarray:
    """``uint8 (H, W, 3)`` render -> ``float32 (H, W, 3)`` linear light in [0, 1], decoded
    with the camera's transfer curve (exactly as :meth:`CameraModel.process` decodes it)."""
    return cv2.LUT(image, _camera_decode_lut(float(gamma), 1.0), dst=out)


def to_display(linear: np.ndarray, gamma: float, out: np.ndarray | None = None,
               scratch: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Inverse of :func:`to_linear`: ``float32 (H, W, 3)`` -> ``uint8``, rounded and clipped
    (``to_display(to_linear(x, g), g) == x`` exactly for every 8-bit value). ``scratch``:
    two float32 arrays shaped like ``linear`` to work in."""
    if gamma == 1.0:
        return cv2.convertScaleAbs(linear, dst=out, alpha=255.0)
    alpha, slope = _oetf_params(float(gamma))
    high, low = (None, None) if scratch is None else scratch
    toe = (_TOE,) * 4  # a bare number would be cv2.Scalar(toe, 0, 0, 0)
    # V = (1 + alpha) L^(1/gamma) - alpha above the toe, slope L below it, in one
    # expression: the power branch at max(L, toe) plus the toe's line from min(L, toe).
    high = cv2.pow(cv2.max(linear, toe, dst=high), 1.0 / gamma, dst=high)
    low = cv2.min(linear, toe, dst=low)
    v = cv2.addWeighted(high, 1.0 + alpha, low, slope, -alpha - slope * _TOE, dst=high)
    return cv2.convertScaleAbs(v, dst=out, alpha=255.0)


def check_motion(motion) -> np.ndarray | None:
    """``None`` (static) or ``(4,)`` float ``[v_x, v_y, omega, pan_rate]``; ValueError otherwise."""
    if motion is None:
        return None
    try:
        m = np.array(motion, dtype=float)
    except (TypeError, ValueError):
        m = np.empty(0)
    if m.shape != (4,) or not np.all(np.isfinite(m)):
        raise ValueError("motion must be None or 4 finite numbers (v_x, v_y, omega, pan_rate) "
                         f"in the robot frame (m/s, m/s, rad/s, rad/s), got {motion!r}")
    return m


def state_at(pose, pan, motion, t):
    """Robot pose ``(3,)`` and head pan at time ``t`` (s, may be negative) of a constant-velocity
    motion through ``(pose, pan)`` at ``t = 0``."""
    u = np.asarray(motion[:3], dtype=float)
    if t >= 0:
        p = motion_model(pose, u, t)[0]
    else:  # the arc run backwards is the arc of the reversed body velocity
        p = motion_model(pose, -u, -t)[0]
    return p, pan + float(motion[3]) * t


def subframe_times(n: int, exposure_s: float, readout_span_s: float = 0.0) -> np.ndarray:
    """``(n,)`` sub-frame instants: the midpoints of ``n`` equal cells that tile the time
    in which any row integrates light, ``[-(T' + R)/2, (T' + R)/2]``.

    ``readout_span_s`` (``R``) is the time from the first to the last row's exposure centre
    (0 for a global shutter). ``T' = max(T, cell)``: with a short exposure the cells are
    ``R / (n - 1)`` long, so the first and last sub-frames fall exactly on the first and
    last rows and every row's window lies inside the tiled span (see :func:`row_weights`).
    """
    cell = max((exposure_s + readout_span_s) / n, readout_span_s / (n - 1))
    return ((np.arange(n) + 0.5) - 0.5 * n) * cell


def row_times(rows: int, height: int, readout_s: float, margin: int = 0) -> np.ndarray:
    """``(rows,)`` exposure centre of each row of an image with ``margin`` extra rows above
    and below the ``height`` sensor rows (margin rows extend the readout linearly)."""
    r = np.arange(rows) - margin
    return (r / max(height - 1, 1) - 0.5) * readout_s


def row_weights(times: np.ndarray, t_rows: np.ndarray, exposure_s: float) -> np.ndarray:
    """``(rows, n)`` float32 weights (each row sums to 1) with which row ``r`` averages the
    sub-frames ``times`` (from :func:`subframe_times`): the overlap of its exposure window
    ``[t_r - T'/2, t_r + T'/2]`` with each sub-frame's cell, ``T' = max(T, cell)``. Each
    sub-frame stands for its cell (midpoint rule); a window shorter than a cell (e.g.
    ``T = 0``) becomes one cell long, which interpolates linearly between the two nearest
    sub-frames."""
    times = np.asarray(times, dtype=float)
    t_rows = np.asarray(t_rows, dtype=float)
    if len(times) < 2:
        raise ValueError("row_weights needs at least 2 sub-frames")
    cell = times[1] - times[0]
    half = 0.5 * max(exposure_s, cell)
    lo = np.maximum(t_rows[:, None] - half, times[None, :] - cell / 2)
    hi = np.minimum(t_rows[:, None] + half, times[None, :] + cell / 2)
    w = np.clip(hi - lo, 0.0, None)
    total = w.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise ValueError("row_weights: a row's exposure window misses every sub-frame")
    return (w / total).astype(np.float32)


def line_kernel(length_px: float) -> np.ndarray:
    """``(1, K)`` float32, a centred horizontal box whose discrete variance is
    ``length_px**2 / 12``, the variance of a continuous box blur of that length.

    It is the pixel-overlap box of a length ``l`` solved for that variance: for
    ``l`` in ``(2n-1, 2n+1]`` the taps ``|i| < n`` weigh ``1/l`` and ``|i| = n`` weigh
    ``(l - 2n + 1) / (2l)``, giving ``l = n (4n^2 - 1) / (3 (n^2 - c))`` for
    ``c = length_px^2 / 12``. (The plain overlap box of length ``L`` would have
    variance ``(L^2 - 1)/12`` at odd ``L``, and none below ``L = 1``.)"""
    c = float(length_px) ** 2 / 12.0
    if c <= 0:
        return np.ones((1, 1), np.float32)
    n = 1
    while n * (n + 1) / 3.0 < c:  # the variance of the box of length 2n+1 is n(n+1)/3
        n += 1
    length = n * (4 * n * n - 1) / (3.0 * (n * n - c))
    taps = np.full(2 * n + 1, 1.0 / length)
    taps[0] = taps[-1] = (length - 2 * n + 1) / (2 * length)
    return taps[None, :].astype(np.float32)


def image_speed(rig, pan: float, motion: np.ndarray, side: float,
                depth: float = NOMINAL_DEPTH_M) -> float:
    """Horizontal image speed (px/s, + = right) at the centre of one camera.

    The head turns at ``omega + pan_rate``, which moves the centre pixel by
    ``f (omega + pan_rate)``; the optical centre (``side`` +1 left, -1 right, at head
    ``Y = side b/2``) moves sideways at ``v_Y`` (head frame), which moves a point at
    ``depth`` by ``f v_Y / depth``. Vertical image motion at the centre is zero.
    """
    vx, vy, omega, pan_rate = (float(v) for v in motion)
    c, s = math.cos(pan), math.sin(pan)
    ox, oy = -s * side * rig.baseline / 2, c * side * rig.baseline / 2  # R(pan) (0, side b/2)
    cx, cy = rig.xc + ox, oy  # optical centre, robot frame
    # Its velocity (robot frame): body velocity + omega z x centre + pan_rate z x offset.
    wx = vx - omega * cy - pan_rate * oy
    wy = vy + omega * cx + pan_rate * ox
    v_side = -s * wx + c * wy  # head-frame Y
    return rig.f * (omega + pan_rate) + rig.f * v_side / depth


def blur_and_shear(linear: np.ndarray, speed_px_s: float, exposure_s: float,
                   t_rows: np.ndarray | None = None,
                   scratch: np.ndarray | None = None) -> np.ndarray:
    """The image-space exposure: ``linear (H, W, 3)`` rendered at mid-exposure, blurred
    along x by a line of length ``|speed| T``, and, for a rolling shutter, each row ``r``
    shifted by ``speed t_r`` (``t_rows (H,)``, linear interpolation). Returns float32:
    ``linear`` itself if nothing moves, else a new array or ``scratch`` (shaped like
    ``linear``)."""
    out = linear
    length = abs(speed_px_s) * exposure_s
    if length > 0:
        out = cv2.filter2D(out, -1, line_kernel(length), dst=scratch,
                           borderType=cv2.BORDER_REPLICATE)
    if t_rows is not None and speed_px_s != 0:
        h, w = out.shape[:2]
        map_x = np.arange(w, dtype=np.float32)[None, :] - (speed_px_s * t_rows)[:, None]
        map_y = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
        src = out.copy() if out is scratch else out  # remap cannot work in place
        out = cv2.remap(src, map_x.astype(np.float32), np.ascontiguousarray(map_y),
                        cv2.INTER_LINEAR, dst=scratch, borderMode=cv2.BORDER_REPLICATE)
    return out


def area_downsample(linear: np.ndarray, k: int, out: np.ndarray | None = None) -> np.ndarray:
    """Stage 1: average each ``k x k`` block (the pixel's area) of a ``k``-times render
    (``linear`` itself for ``k = 1``)."""
    if k == 1:
        return linear
    h, w = linear.shape[0] // k, linear.shape[1] // k
    return cv2.resize(linear, (w, h), dst=out, interpolation=cv2.INTER_AREA)


_U16 = 65535.0  # full scale of the 16-bit linear light of area_downsample_linear


@lru_cache(maxsize=16)
def _decode_lut16(gamma: float) -> np.ndarray:
    """``(256,)`` uint16: display value -> linear light x 65535 (steps of 1.5e-5 of full
    scale, 1/60 of a 10-bit DN; the darkest nonzero value is still ~60 steps)."""
    lut = np.rint(_U16 * _camera_decode_lut(float(gamma), 1.0).astype(float)).astype(np.uint16)
    lut.flags.writeable = False
    return lut


def area_downsample_linear(image: np.ndarray, gamma: float, k: int,
                           out: np.ndarray | None = None, work: Workspace | None = None
                           ) -> np.ndarray:
    """Stage 1 from the render: ``uint8 (k H, k W, 3)`` -> float32 ``(H, W, 3)`` linear
    light, each pixel the mean of its ``k x k`` block's linear light (as
    ``area_downsample(to_linear(image, gamma), k)``, to 1.5e-5 of full scale).

    Decodes to 16-bit linear light, whose block average OpenCV computes several times
    faster than a float one (a speed-up of the whole camera)."""
    work = Workspace() if work is None else work
    lin = cv2.LUT(image, _decode_lut16(float(gamma)), dst=work.get("lin16", image.shape, np.uint16))
    h, w = image.shape[0] // k, image.shape[1] // k
    small = cv2.resize(lin, (w, h), dst=work.get("area16", (h, w, 3), np.uint16),
                       interpolation=cv2.INTER_AREA)
    # numpy: cv2.multiply converting uint16 to float32 is ~10x slower here.
    return np.multiply(small, np.float32(1.0 / _U16), out=out, dtype=np.float32)
