"""The pivoted stereo rig: camera parameters and the exact forward projection.

Head frame: origin at the stereo centre, on the vertical pan axis at ``(xc, 0,
cam_height)`` in the robot frame; X along the (parallel) optical axes, Y left,
Z up. The left camera sits at head ``Y = +b/2``, the right at ``-b/2``. Image u
points right (opposite to Y), v down (opposite to Z); pixel *centres* are at
integer coordinates. A head point is rotated by the pan angle ``phi`` (counter-
clockwise about Z) and shifted by ``xc`` (and ``cam_height``) into the robot
frame.

This module is the single source of truth for f, b, o_u, o_v and x_c: the MuJoCo
scene is built from a ``StereoRig`` and the estimators read the same object.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .geometry import world_to_robot


def as_dist_coeffs(value, owner: str = "dist_coeffs") -> tuple[float, ...]:
    """Validated lens distortion ``(k1, k2, p1, p2, k3)`` (OpenCV order) as a tuple of 5
    floats; ``owner`` names the object in the error message."""
    try:
        d = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        d = ()
    if len(d) != 5 or not all(math.isfinite(c) for c in d):
        raise ValueError(f"{owner}.dist_coeffs must be 5 finite numbers (k1, k2, p1, p2, k3), "
                         f"got {value!r}")
    return d


def write_json_atomic(path, data) -> Path:
    """``json.dump`` ``data`` into a temporary file beside ``path``, then rename it over
    ``path``: a reader never sees a half-written file, and an error leaves none behind."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2)
            fh.write("\n")
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _read_json(path):
    """The JSON in ``path``; ValueError naming the path if it is missing or not JSON."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"calibration file {str(p)!r} does not exist")
    try:
        return json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"calibration file {str(p)!r} is not valid JSON: {err}") from None


def _field(data, key, source):
    if not isinstance(data, dict) or key not in data:
        raise ValueError(f"{source}: missing field {key!r}")
    return data[key]


def _matrix(value, shape, name, source) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"{source}: field {name!r} must be {shape} finite numbers, got "
                         f"{value!r}")
    return a


@dataclass(frozen=True)
class StereoRig:
    """Parameters of an ideal, rectified, pivoted stereo pair.

    Attributes:
        f: focal length in pixels (both cameras, square pixels).
        baseline: distance between the optical centres (m).
        ou, ov: principal point (pixels; pixel centres at integers).
        xc: forward offset of the pan axis from the robot centre (m).
        cam_height: height of the optical centres above the ground (m).
        width, height: image size in pixels.
        min_disparity: observations with ``u_l - u_r`` at or below this (pixels)
            are geometrically unusable and flagged invalid by the estimators.
        dist_coeffs: lens distortion of both cameras, OpenCV order ``(k1, k2, p1, p2,
            k3)``; zeros = none. :meth:`project` stays the ideal pinhole projection;
            :meth:`distort_pixels` maps it to where the lens images a point.
    """

    f: float
    baseline: float
    ou: float
    ov: float
    xc: float
    cam_height: float
    width: int = 320
    height: int = 240
    min_disparity: float = 2.0
    dist_coeffs: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("f", "baseline", "ou", "ov", "xc", "cam_height", "min_disparity"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"StereoRig.{name} must be a finite number, got {v!r}")
        if self.f <= 0:
            raise ValueError(f"StereoRig.f must be > 0 pixels, got {self.f}")
        if self.baseline <= 0:
            raise ValueError(f"StereoRig.baseline must be > 0 m, got {self.baseline}")
        if self.min_disparity < 0:
            raise ValueError(f"StereoRig.min_disparity must be >= 0, got {self.min_disparity}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"StereoRig.{name} must be a positive integer, got {v!r}")
        # A tuple of floats: the frozen rig stays hashable.
        object.__setattr__(self, "dist_coeffs", as_dist_coeffs(self.dist_coeffs, "StereoRig"))

    @classmethod
    def from_fovy(cls, fovy_deg, baseline, xc, cam_height, width=320, height=240, **kwargs):
        """Rig whose cameras have MuJoCo's vertical field of view ``fovy_deg``.

        ``f = (H/2) / tan(fovy/2)``, principal point at the image centre in the
        pixel-centre convention, ``((W-1)/2, (H-1)/2)``.
        """
        if not (0.0 < float(fovy_deg) < 180.0):
            raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
        f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(f=f, baseline=float(baseline), ou=(width - 1) / 2.0, ov=(height - 1) / 2.0,
                   xc=float(xc), cam_height=float(cam_height), width=int(width),
                   height=int(height), **kwargs)

    # --- calibration files (rig.json) ---------------------------------------
    @classmethod
    def from_calibration(cls, data: dict, *, xc=None, cam_height=None, min_disparity=None,
                         width=None, height=None, source: str = "calibration") -> "StereoRig":
        """The rig of a stereo calibration in the ``rig.json`` schema (a dict).

        Schema: ``left`` and ``right`` each ``{"camera_matrix": 3x3, "dist_coeffs": 5
        numbers (k1, k2, p1, p2, k3), "rms_px"}``, ``baseline_m``, ``R`` (3x3), ``T`` (3,),
        ``stereo_rms_px``, ``views_used``, ``width``, ``height`` (px); optional ``xc``,
        ``cam_height`` (m) and ``min_disparity`` (px), which a camera calibration does not
        measure. The rig is the ideal parallel pair of this model: ``f`` the mean of both
        eyes' ``fx`` and ``fy``, ``(ou, ov)`` and ``dist_coeffs`` the two eyes' means,
        ``baseline`` = ``baseline_m``; ``R`` is not used (the rig assumes parallel axes).

        Keywords: ``xc``, ``cam_height``, ``min_disparity`` override the file's (needed
        where the file has none: the head's mounting comes from the robot's drawings);
        ``width``, ``height``: the camera's image size, checked against the file's.
        ``source`` names the data in error messages. Raises ValueError naming the missing
        or malformed field, or both sizes where they differ.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{source}: a calibration must be a JSON object, got "
                             f"{type(data).__name__}")
        K, dist = [], []
        for eye in ("left", "right"):
            e = _field(data, eye, source)
            K.append(_matrix(_field(e, "camera_matrix", f"{source}: {eye}"), (3, 3),
                             f"{eye}.camera_matrix", source))
            dist.append(_matrix(_field(e, "dist_coeffs", f"{source}: {eye}"), (5,),
                                f"{eye}.dist_coeffs", source))
        size = []
        for key in ("width", "height"):
            v = _field(data, key, source)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{source}: field {key!r} must be a positive integer, "
                                 f"got {v!r}")
            size.append(v)
        if (width is not None and width != size[0]) or (height is not None
                                                          and height != size[1]):
            raise ValueError(f"{source}: calibrated for {size[0]}x{size[1]} images, but the "
                             f"camera's are {width}x{height}")
        baseline = _field(data, "baseline_m", source)
        mount = {}
        for key, given in (("xc", xc), ("cam_height", cam_height),
                           ("min_disparity", min_disparity)):
            if given is not None:
                mount[key] = given
            elif data.get(key) is not None:
                mount[key] = data[key]
            elif key != "min_disparity":
                raise ValueError(f"{source}: missing field {key!r} (a camera calibration does "
                                 f"not measure it: pass {key}=... to load it)")
        f = float(np.mean([k[0, 0] for k in K] + [k[1, 1] for k in K]))
        try:
            return cls(f=f, baseline=baseline, ou=float(np.mean([k[0, 2] for k in K])),
                       ov=float(np.mean([k[1, 2] for k in K])), width=size[0],
                       height=size[1], dist_coeffs=tuple(np.mean(dist, axis=0)), **mount)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None

    @classmethod
    def load(cls, path, **kwargs) -> "StereoRig":
        """The rig in the ``rig.json`` file ``path`` (:meth:`from_calibration`, whose
        keywords ``xc``, ``cam_height``, ``min_disparity``, ``width``, ``height`` it
        takes). Raises ValueError naming the path when it does not exist or is not JSON."""
        return cls.from_calibration(_read_json(path), source=str(path), **kwargs)

    def with_calibration(self, path) -> "StereoRig":
        """The rig of the calibration file ``path`` for this rig's camera: :meth:`load` with
        the image size checked against this rig's, and the mounting (``xc``,
        ``cam_height``, ``min_disparity``) this rig's wherever the file has none (a camera
        calibration measures the optics, not where the head sits on the robot)."""
        data = _read_json(path)
        mount = {k: getattr(self, k) for k in ("xc", "cam_height", "min_disparity")
                 if not isinstance(data, dict) or data.get(k) is None}
        return self.from_calibration(data, source=str(path), width=self.width,
                                     height=self.height, **mount)

    def to_calibration(self) -> dict:
        """This rig in the ``rig.json`` schema (:meth:`from_calibration` gives it back):
        both eyes with :attr:`camera_matrix` and :attr:`dist_coeffs`, ``R`` = I, ``T`` =
        ``(-b, 0, 0)`` (OpenCV: the right camera sits at +b along the left's x), the
        mounting ``xc``, ``cam_height``, ``min_disparity``; the fit's figures
        (``rms_px``, ``stereo_rms_px``, ``views_used``) are null."""
        eye = {"camera_matrix": self.camera_matrix.tolist(),
               "dist_coeffs": list(self.dist_coeffs), "rms_px": None}
        return {"left": dict(eye), "right": dict(eye), "baseline_m": self.baseline,
                "R": np.eye(3).tolist(), "T": [-self.baseline, 0.0, 0.0],
                "stereo_rms_px": None, "views_used": None, "width": self.width,
                "height": self.height, "xc": self.xc, "cam_height": self.cam_height,
                "min_disparity": self.min_disparity}

    def save(self, path) -> Path:
        """Write :meth:`to_calibration` to ``path`` as JSON, atomically."""
        return write_json_atomic(path, self.to_calibration())

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view (degrees) that MuJoCo needs for this f and height."""
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.f))

    @property
    def hfov(self) -> float:
        """Horizontal field of view (radians) of one camera."""
        return 2.0 * math.atan((self.width / 2.0) / self.f)

    @property
    def max_range(self) -> float:
        """Depth (m) at which the disparity equals ``min_disparity`` (inf if 0)."""
        return math.inf if self.min_disparity == 0 else self.f * self.baseline / self.min_disparity

    @property
    def camera_matrix(self) -> np.ndarray:
        """``(3, 3)`` pinhole matrix ``[[f, 0, ou], [0, f, ov], [0, 0, 1]]`` (a new array)."""
        return np.array([[self.f, 0.0, self.ou], [0.0, self.f, self.ov], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.dist_coeffs)

    def distort_pixels(self, uv):
        """Ideal pinhole pixels ``(..., 2)`` ``[u, v]`` (of either camera) -> where the
        lens images them (OpenCV's radial-tangential model); the identity without
        distortion."""
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise ValueError(f"uv must have shape (..., 2), got {uv.shape}")
        if not self.has_distortion:
            return uv.copy()
        k1, k2, p1, p2, k3 = self.dist_coeffs
        x, y = (uv[..., 0] - self.ou) / self.f, (uv[..., 1] - self.ov) / self.f
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([self.ou + self.f * xd, self.ov + self.f * yd], axis=-1)

    # --- frames -----------------------------------------------------------
    def robot_to_head(self, points_robot, pan=0.0):
        """Robot-frame points ``(..., 3)`` into the head frame at pan ``pan``."""
        p = np.asarray(points_robot, dtype=float)
        pan = np.asarray(pan, dtype=float)
        dx = p[..., 0] - self.xc
        c, s = np.cos(pan), np.sin(pan)
        return np.stack([c * dx + s * p[..., 1], -s * dx + c * p[..., 1],
                         p[..., 2] - self.cam_height], axis=-1)

    def head_to_robot(self, points_head, pan=0.0):
        """Head-frame points ``(..., 3)`` into the robot frame at pan ``pan``."""
        p = np.asarray(points_head, dtype=float)
        pan = np.asarray(pan, dtype=float)
        c, s = np.cos(pan), np.sin(pan)
        return np.stack([self.xc + c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1],
                         p[..., 2] + self.cam_height], axis=-1)

    # --- projection -------------------------------------------------------
    def project_head(self, points_head):
        """Exact pinhole projection of head-frame points ``(..., 3)``.

        Returns ``(..., 4)``: ``[u_l, v_l, u_r, v_r]`` (pixels). Points at or behind
        the image plane (``X <= 0``) give NaN.
        """
        p = np.asarray(points_head, dtype=float)
        X, Y, Z = p[..., 0], p[..., 1], p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(X > 0, 1.0 / X, np.nan)
        half_b = 0.5 * self.baseline
        ul = self.ou - self.f * (Y - half_b) * inv
        ur = self.ou - self.f * (Y + half_b) * inv
        v = self.ov - self.f * Z * inv
        return np.stack([ul, v, ur, v], axis=-1)

    def project(self, points_robot, pan=0.0):
        """Project robot-frame points ``(..., 3)`` seen with head pan ``pan``: ``(..., 4)``
        ``[u_l, v_l, u_r, v_r]``."""
        return self.project_head(self.robot_to_head(points_robot, pan))

    def project_world(self, pose, points_world, pan=0.0):
        """Project world points ``(..., 3)`` from robot ``pose (..., 3)``: ``(..., 4)``."""
        return self.project(world_to_robot(pose, points_world), pan)

    def in_image(self, uv, border_margin_px=0.0):
        """True where ``[u_l, v_l, u_r, v_r] (..., 4)`` lie inside both images, at least
        ``border_margin_px`` pixels from the border (pixel-centre convention). The
        visibility rule built on it is :func:`localization.visibility.visible`."""
        uv = np.asarray(uv, dtype=float)
        m = border_margin_px
        lo = -0.5 + m
        hi = (self.width - 0.5 - m, self.height - 0.5 - m, self.width - 0.5 - m,
              self.height - 0.5 - m)
        # Column by column: numpy reduces a length-4 last axis ~10x slower. NaN compares
        # False, so a projection behind the camera is never inside.
        with np.errstate(invalid="ignore"):
            ok = (uv[..., 0] >= lo) & (uv[..., 0] <= hi[0])
            for j in (1, 2, 3):
                ok &= (uv[..., j] >= lo) & (uv[..., j] <= hi[j])
        return ok
