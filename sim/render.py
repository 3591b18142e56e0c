"""A stereo renderer: both cameras of a pair into one off-screen buffer.

With a software GL (llvmpipe) reading pixels back costs more than drawing them, and
each ``mjr_readPixels`` pays a fixed synchronisation cost. Where the buffer holds both
images side by side (``2W x H``: the pinhole camera, the segmentation), the left camera is
drawn into the left half and the right camera into the right half, then read once. Where
it holds one (a supersampled render with a distortion margin: there a buffer twice as
wide costs llvmpipe more per frame than the second read-back saves), the cameras are drawn
one after the other into the same corner, and the caller's work on the left image runs
while the right one rasterizes (:meth:`StereoRenderer.render_each`). Either way the pixels
are exactly those of two separate ``mujoco.Renderer`` calls (a test checks that). Built on
MuJoCo's public low-level API (``GLContext``, ``MjrContext``, ``MjvScene``), created on
first use and freed by :meth:`close`.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

import mujoco
import numpy as np

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)


def _gl_flush():
    """``glFlush`` of the current context (EGL through GLVND's libOpenGL/libGL), or a no-op
    where there is none: it hands the queued draw to the rasterizer's threads now, so that
    the CPU's next work overlaps it (llvmpipe otherwise waits for the read-back)."""
    if os.environ.get("MUJOCO_GL", "").lower() != "egl":
        return lambda: None
    for name in ("OpenGL", "GL"):
        path = ctypes.util.find_library(name)
        if path:
            try:
                fn = ctypes.CDLL(path).glFlush
            except (OSError, AttributeError):
                continue
            fn.restype, fn.argtypes = None, []
            return fn
    return lambda: None


def fixed_camera(model: mujoco.MjModel, name: str) -> mujoco.MjvCamera:
    """An ``MjvCamera`` that looks through the model's fixed camera ``name``."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = model.camera(name).id
    return cam


class StereoRenderer:
    """Renders two fixed cameras of ``model`` as an ``(H, W, 3)`` pair.

    ``height`` x ``width`` is the cameras' image size at the model's ``fovy``. A render
    may also be made ``scale`` times larger (the same field of view: the focal length in
    pixels scales by ``scale``) and with ``margin`` extra pixels of view on every side
    (the same focal length: the frustum grows), for supersampling and lens distortion.
    The model's off-screen buffer must hold the largest pair asked for, and at least
    ``2W x H``.
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, cameras,
                 max_geom: int = 2000, principal_shift_px=(0.0, 0.0)):
        glob = model.vis.global_
        if glob.offwidth < 2 * width or glob.offheight < height:
            raise ValueError(
                f"the model's off-screen buffer {glob.offwidth}x{glob.offheight} is too small "
                f"for a side-by-side stereo pair of {width}x{height}: it needs "
                f"<visual><global offwidth=\"{2 * width}\" offheight=\"{height}\"/></visual>")
        self.height, self.width = int(height), int(width)
        # Moves both cameras' principal point by (du, dv) pixels of the (H, W) image
        # (u right, v down); (0, 0), the default, draws exactly the model's cameras.
        self._shift = tuple(float(c) for c in principal_shift_px)
        self._model = model
        self._cameras = [fixed_camera(model, c) for c in cameras]
        self._gl = mujoco.GLContext(int(glob.offwidth), int(glob.offheight))
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._scn = mujoco.MjvScene(model, maxgeom=max_geom)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._layouts = {}  # (scale, margin) -> (half rects, full rect, read-back buffer)
        self._flush = _gl_flush()

    def _layout(self, scale: int, margin: int):
        key = (scale, margin)
        if key not in self._layouts:
            w = scale * (self.width + 2 * margin)
            h = scale * (self.height + 2 * margin)
            glob = self._model.vis.global_
            if w > glob.offwidth or h > glob.offheight:
                raise ValueError(
                    f"a stereo pair at scale {scale} with a {margin} px margin needs an "
                    f"off-screen buffer of at least {w}x{h}; the model's is "
                    f"{glob.offwidth}x{glob.offheight}")
            if 2 * w > glob.offwidth:  # one camera at a time, each read into its own array
                self._layouts[key] = ([mujoco.MjrRect(0, 0, w, h)] * 2, None,
                                      [np.empty((h, w, 3), np.uint8) for _ in range(2)])
                return self._layouts[key]
            halves = [mujoco.MjrRect(0, 0, w, h), mujoco.MjrRect(w, 0, w, h)]
            self._layouts[key] = (halves, mujoco.MjrRect(0, 0, 2 * w, h),
                                  np.empty((h, 2 * w, 3), np.uint8))
        return self._layouts[key]

    def side_by_side(self, scale: int = 1, margin: int = 0) -> bool:
        """Whether a pair at ``scale`` and ``margin`` is drawn side by side (the buffer
        holds both) rather than one camera after the other."""
        w = scale * (self.width + 2 * margin)
        return 2 * w <= self._model.vis.global_.offwidth

    def _begin(self, segmentation: bool, scale: int, margin: int):
        """Make the context current, set the segmentation flags and return the layout
        ``(rects, full rect, buffers)`` of a pair at ``scale`` and ``margin``."""
        if self._con is None:
            raise RuntimeError("StereoRenderer used after close()")
        layout = self._layout(scale, margin)
        self._gl.make_current()
        flags = self._scn.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segmentation
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segmentation
        return layout

    def _draw(self, datas, segmentation: bool, scale: int = 1, margin: int = 0):
        halves, full, rgb = self._begin(segmentation, scale, margin)
        segmap = []
        for cam, rect, data in zip(self._cameras, halves, datas):
            self._update(cam, data, margin)
            if segmentation:  # segment ids are per scene update: keep each half's map
                n = self._scn.ngeom
                lut = np.full(n + 1, -1, np.int64)
                for g in self._scn.geoms[:n]:
                    if g.segid != -1 and g.objtype == _GEOM:
                        lut[g.segid + 1] = g.objid
                segmap.append(lut)
            mujoco.mjr_render(rect, self._scn, self._con)
        mujoco.mjr_readPixels(rgb, None, full, self._con)
        return rgb[::-1], segmap  # GL rows run bottom-up

    def render(self, data, data_right=None, *, scale: int = 1, margin: int = 0,
               out=None) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)``: two new ``uint8`` arrays ``(scale (H + 2 margin),
        scale (W + 2 margin), 3)``, row 0 at the top (or written into ``out``, a pair of
        such arrays, and returned).

        The left camera is drawn from ``data``, the right one from ``data_right``
        (default: ``data`` too), so the two may show different instants. The principal
        point stays at the centre: at ``((W + 2m) s - 1) / 2`` etc. in pixel-centre
        coordinates, i.e. the ideal image's shifted by ``m`` and scaled about pixel
        corners by ``s``.
        """
        datas = (data, data if data_right is None else data_right)
        if out is None:
            return tuple(self.render_each(datas, lambda i, img: img.copy(), scale=scale,
                                          margin=margin))
        return tuple(self.render_each(datas, lambda i, img: np.copyto(out[i], img) or out[i],
                                      scale=scale, margin=margin))

    def render_each(self, datas, fn, *, scale: int = 1, margin: int = 0) -> list:
        """``[fn(0, left), fn(1, right)]`` for the cameras drawn from ``datas[0]`` and
        ``datas[1]``: ``left``, ``right`` are ``uint8`` views ``(scale (H + 2 margin),
        scale (W + 2 margin), 3)``, row 0 at the top, of the renderer's read-back buffers
        (valid only during the call: ``fn`` copies what it keeps). Drawn one after the
        other, ``fn(0, left)`` runs while the right camera rasterizes."""
        scale, margin = int(scale), int(margin)
        if self.side_by_side(scale, margin):
            img, _ = self._draw(datas, False, scale, margin)
            w = img.shape[1] // 2
            return [fn(0, img[:, :w]), fn(1, img[:, w:])]
        rects, _, bufs = self._begin(False, scale, margin)
        results = []
        for i, (cam, data) in enumerate(zip(self._cameras, datas)):
            self._update(cam, data, margin)
            mujoco.mjr_render(rects[i], self._scn, self._con)
            if i:
                self._flush()  # the right camera rasterizes while fn works on the left
                results.append(fn(0, bufs[0][::-1]))
            mujoco.mjr_readPixels(bufs[i], None, rects[i], self._con)
        results.append(fn(1, bufs[1][::-1]))  # GL rows run bottom-up
        return results

    def _update(self, cam, data, margin):
        mujoco.mjv_updateScene(self._model, data, self._opt, self._pert, cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scn)
        if margin:
            # The margin widens the view at a fixed focal length: the frustum's vertical
            # extent grows by (H + 2m) / H (its width follows the viewport's aspect ratio).
            grow = (self.height + 2 * margin) / self.height
            for glcam in self._scn.camera:
                glcam.frustum_bottom *= grow
                glcam.frustum_top *= grow
        if self._shift != (0.0, 0.0):
            for glcam in self._scn.camera:
                # Near-plane units per image pixel; the window moves against the principal
                # point (GL's y runs up, image v down).
                unit = (glcam.frustum_top - glcam.frustum_bottom) / (self.height + 2 * margin)
                glcam.frustum_center -= self._shift[0] * unit
                glcam.frustum_bottom += self._shift[1] * unit
                glcam.frustum_top += self._shift[1] * unit

    def render_geom_ids(self, data) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)``: ``int64 (H, W)`` id of the geom seen at each pixel, -1 where
        there is none (MuJoCo's segmentation rendering, at ``scale = 1``, no margin)."""
        img, maps = self._draw((data, data), True)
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
