"""Stereo triangulation (paper eq. 1) in the head frame, then pan and ``xc`` into the robot frame.

With ``d = u_l - u_r``, the head-frame point is ``X_h = f b / d``,
``Y_h = -b (u_l + u_r - 2 o_u) / (2 d)``, ``Z_h = -b (v_r - o_v) / d``; the robot frame adds
the pan rotation ``phi`` and the offset ``(xc, 0, cam_height)``. With ``phi = 0`` this is the
paper's equation (1) (whose Z is relative to the camera height). It is the exact inverse of
:meth:`StereoRig.project`.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .estimate import batch_shape, check_rig, finite_array
from .rig import StereoRig


class PlanarTriangulation(NamedTuple):
    """Robot-frame planar coordinates of a stereo match and their derivatives.

    All fields broadcast to the inputs' shape. ``valid`` is ``d > rig.min_disparity``; where
    it is False the numbers are meaningless (possibly inf/NaN). Derivatives with respect to the
    pan angle follow from the rotation: ``dX/dphi = -Y``, ``dY/dphi = X - xc``.
    """

    X: np.ndarray
    Y: np.ndarray
    dX_dul: np.ndarray
    dX_dur: np.ndarray
    dY_dul: np.ndarray
    dY_dur: np.ndarray
    valid: np.ndarray


def triangulate_planar(rig: StereoRig, ul, ur, pan=0.0) -> PlanarTriangulation:
    """Eq. (1) for X, Y only, with its analytic Jacobian; no validation (internal fast path).

    Args: float arrays ``ul, ur, pan`` that broadcast together.
    """
    d = ul - ur
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = 1.0 / d
    fb = rig.f * rig.baseline
    xh = fb * inv_d
    yh = (-0.5 * rig.baseline) * (ul + ur - 2.0 * rig.ou) * inv_d
    # d/du of the head coordinates: dXh/dul = -fb/d^2, dYh/dul = b (u_r - o_u)/d^2, ...
    inv_d2 = inv_d * inv_d
    dxh_dul = -fb * inv_d2
    dyh_dul = rig.baseline * (ur - rig.ou) * inv_d2
    dyh_dur = -rig.baseline * (ul - rig.ou) * inv_d2
    c, s = np.cos(pan), np.sin(pan)
    X = rig.xc + c * xh - s * yh
    Y = s * xh + c * yh
    return PlanarTriangulation(
        X=X, Y=Y,
        dX_dul=c * dxh_dul - s * dyh_dul, dX_dur=-c * dxh_dul - s * dyh_dur,
        dY_dul=s * dxh_dul + c * dyh_dul, dY_dur=-s * dxh_dul + c * dyh_dur,
        valid=d > rig.min_disparity)


def triangulate(rig: StereoRig, ul, ur, vr=None, pan=0.0) -> np.ndarray:
    """Robot-frame point ``[X, Y, Z] (..., 3)`` of a stereo match (eq. 1, then pan and xc).

    Args:
        rig: the StereoRig.
        ul, ur: u of the point in the left / right image (pixels), any broadcastable shapes.
        vr: v in the right image (pixels) or None, in which case Z is NaN.
        pan: head pan angle phi (rad).

    Where the disparity ``ul - ur`` is at or below ``rig.min_disparity`` the point is NaN.
    """
    check_rig(rig)
    ul, ur = finite_array("ul", ul), finite_array("ur", ur)
    pan = finite_array("pan", pan)
    vr = np.nan if vr is None else finite_array("vr", vr)
    batch_shape(ul=ul, ur=ur, vr=vr, pan=pan)  # ValueError naming the shapes
    d = ul - ur
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(d > rig.min_disparity, rig.baseline / d, np.nan)
        head = np.stack(np.broadcast_arrays(rig.f * scale, -0.5 * (ul + ur - 2.0 * rig.ou) * scale,
                                            -(vr - rig.ov) * scale), axis=-1)
    return rig.head_to_robot(head, pan)


def triangulation_jacobian(rig: StereoRig, ul, ur, pan=0.0) -> np.ndarray:
    """Jacobian ``(..., 2, 3)`` of the robot-frame ``[X, Y]`` with respect to ``(u_l, u_r, phi)``.

    NaN where the disparity is at or below ``rig.min_disparity``.
    """
    check_rig(rig)
    ul, ur = finite_array("ul", ul), finite_array("ur", ur)
    pan = finite_array("pan", pan)
    batch_shape(ul=ul, ur=ur, pan=pan)
    t = triangulate_planar(rig, ul, ur, pan)
    J = np.stack(np.broadcast_arrays(t.dX_dul, t.dX_dur, -t.Y, t.dY_dul, t.dY_dur, t.X - rig.xc),
                 axis=-1)
    J = J.reshape(J.shape[:-1] + (2, 3))
    J[~np.broadcast_to(t.valid, J.shape[:-2])] = np.nan
    return J
