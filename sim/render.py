"""A stereo renderer: both cameras drawn side by side into one off-screen buffer.

With a software GL (llvmpipe) reading pixels back costs more than drawing them, and
each ``mjr_readPixels`` pays a fixed synchronisation cost. Drawing the left camera into
the left half of a ``2W x H`` viewport and the right camera into the right half, then
reading once, gives exactly the pixels of two separate ``mujoco.Renderer`` calls (a
test checks that) for less. Built on MuJoCo's public low-level API (``GLContext``,
``MjrContext``, ``MjvScene``), created on first use and freed by :meth:`close`.
"""
from __future__ import annotations

import mujoco
import numpy as np

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)


def fixed_camera(model: mujoco.MjModel, name: str) -> mujoco.MjvCamera:
    """An ``MjvCamera`` that looks through the model's fixed camera ``name``."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = model.camera(name).id
    return cam


class StereoRenderer:
    """Renders two fixed cameras of ``model`` as an ``(H, W, 3)`` pair.

    The model's off-screen buffer must be at least ``2W x H``.
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, cameras,
                 max_geom: int = 2000):
        glob = model.vis.global_
        if glob.offwidth < 2 * width or glob.offheight < height:
            raise ValueError(
                f"the model's off-screen buffer {glob.offwidth}x{glob.offheight} is too small "
                f"for a side-by-side stereo pair of {width}x{height}: it needs "
                f"<visual><global offwidth=\"{2 * width}\" offheight=\"{height}\"/></visual>")
        self.height, self.width = int(height), int(width)
        self._model = model
        self._cameras = [fixed_camera(model, c) for c in cameras]
        self._gl = mujoco.GLContext(2 * width, height)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._scn = mujoco.MjvScene(model, maxgeom=max_geom)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._halves = [mujoco.MjrRect(0, 0, width, height), mujoco.MjrRect(width, 0, width, height)]
        self._full = mujoco.MjrRect(0, 0, 2 * width, height)
        self._rgb = np.empty((height, 2 * width, 3), np.uint8)

    def _draw(self, data, segmentation: bool) -> np.ndarray:
        if self._con is None:
            raise RuntimeError("StereoRenderer used after close()")
        self._gl.make_current()
        flags = self._scn.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segmentation
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segmentation
        segmap = []
        for cam, rect in zip(self._cameras, self._halves):
            mujoco.mjv_updateScene(self._model, data, self._opt, self._pert, cam,
                                   mujoco.mjtCatBit.mjCAT_ALL.value, self._scn)
            if segmentation:  # segment ids are per scene update: keep each half's map
                n = self._scn.ngeom
                lut = np.full(n + 1, -1, np.int64)
                for g in self._scn.geoms[:n]:
                    if g.segid != -1 and g.objtype == _GEOM:
                        lut[g.segid + 1] = g.objid
                segmap.append(lut)
            mujoco.mjr_render(rect, self._scn, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._full, self._con)
        return self._rgb[::-1], segmap  # GL rows run bottom-up

    def render(self, data) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)``: two new ``uint8 (H, W, 3)`` arrays (row 0 at the top)."""
        img, _ = self._draw(data, False)
        w = self.width
        return np.ascontiguousarray(img[:, :w]), np.ascontiguousarray(img[:, w:])

    def render_geom_ids(self, data) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)``: ``int64 (H, W)`` id of the geom seen at each pixel, -1 where
        there is none (MuJoCo's segmentation rendering)."""
        img, maps = self._draw(data, True)
        seg = (img[..., 0].astype(np.int64) | (img[..., 1].astype(np.int64) << 8)
               | (img[..., 2].astype(np.int64) << 16))
        w = self.width
        out = []
        for half, lut in zip((seg[:, :w], seg[:, w:]), maps):
            out.append(lut[np.minimum(half, len(lut) - 1)])
        return out[0], out[1]

    def close(self) -> None:
        """Free the GL resources (safe to call more than once)."""
        con, self._con = getattr(self, "_con", None), None
        gl, self._gl = getattr(self, "_gl", None), None
        if con is not None and gl is not None:
            gl.make_current()
            con.free()
        if gl is not None:
            gl.free()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass
