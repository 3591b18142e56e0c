"""Robot motion from odometry: the exact constant-velocity arc, its inverse and its noise.

* :func:`unicycle_step`: the pose after ``dt`` at a constant body-frame velocity, batched:
  the one integration of the robot's base (:class:`sim.robot.KinematicRobot`), the native
  vector env (:mod:`sim.vector`) and :func:`motion_model`.
* :func:`motion_model`: odometry input ``u = [v, omega]`` (unicycle: forward speed m/s, turn
  rate rad/s) or ``u = [v_x, v_y, omega]`` (holonomic, robot-frame velocities), held
  constant over ``dt``; *exact arc integration*, written with ``sinc`` so that it has no
  singularity at ``omega = 0``, with its Jacobians ``F`` (state) and ``G`` (input).
* :func:`odometry_from_poses`: its inverse, the velocities that take one pose to the next
  (batched over poses).
* :func:`odometry_Q`: process noise of one prediction from the odometry's noise model,
  ``Q = G diag(sigma_v^2, [sigma_v^2,] sigma_omega^2) G^T`` plus a small random-walk floor.

The odometry *sensor* of the simulation (exact motion + Gaussian noise of the same sigmas)
is :class:`sim.sensors.OdometrySensor`; the filter that consumes it is
:mod:`localization.ekf`.
"""
from __future__ import annotations

import math

import numpy as np

from ._validate import vec
from .geometry import angle_residual, wrap_angle


def _sinc_and_derivative(a):
    """``s(a) = sin(a)/a`` and ``s'(a)``, accurate near ``a = 0`` (series there)."""
    if abs(a) < 1e-2:
        a2 = a * a
        return 1.0 - a2 / 6.0 + a2 * a2 / 120.0, -a / 3.0 + a * a2 / 30.0 - a * a2 * a2 / 840.0
    return math.sin(a) / a, (a * math.cos(a) - math.sin(a)) / (a * a)


def _odometry(u):
    """``(vx, vy, omega, n)`` from ``u (2,) = [v, omega]`` or ``u (3,) = [v_x, v_y, omega]``."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"u must be finite, got {u.tolist()}")  # else a NaN state, later
    if u.shape == (2,):
        return float(u[0]), 0.0, float(u[1]), 2
    if u.shape == (3,):
        return float(u[0]), float(u[1]), float(u[2]), 3
    raise ValueError(f"u must have shape (2,) [v, omega] or (3,) [v_x, v_y, omega], "
                     f"got {u.shape}")


def unicycle_step(poses, v, omega, dt, v_y=0.0) -> np.ndarray:
    """Exact integration over ``dt`` of a constant body-frame velocity, batched.

    With ``a = omega dt / 2`` the displacement is the body velocity ``(v, v_y)`` rotated to
    the mid-heading ``theta + a`` and scaled by ``dt sin(a)/a`` (the chord of the arc;
    ``sin(a)/a = 1`` where ``|a| <= 1e-9``, so a straight line has no 0/0).

    Args:
        poses: ``(..., 3)`` poses ``[x, y, theta]`` (m, m, rad).
        v: ``(...)`` forward speed (m/s, robot frame X); ``omega``: ``(...)`` turn rate (rad/s);
            ``v_y``: ``(...)`` leftward speed (m/s, robot frame Y; 0 for a unicycle). All
            broadcast against ``poses[..., 0]``.
        dt: the interval (s).

    Returns:
        ``(..., 3)`` the poses after ``dt``; the heading is ``theta + omega dt``, *not*
        wrapped (callers wrap or clip it as they need).
    """
    poses = np.asarray(poses, dtype=float)
    v, omega, v_y = (np.asarray(a, dtype=float) for a in (v, omega, v_y))
    th = poses[..., 2]
    half = 0.5 * omega * dt
    with np.errstate(divide="ignore", invalid="ignore"):  # sinc: the 0/0 lanes are replaced
        sinc = np.where(np.abs(half) > 1e-9, np.sin(half) / half, 1.0)
    cx, cy = v * dt * sinc, v_y * dt * sinc  # the chord, body frame
    c, s = np.cos(th + half), np.sin(th + half)
    # A zero v_y adds exact zeros: the unicycle's numbers are those of its own formula.
    return np.stack([poses[..., 0] + cx * c - cy * s, poses[..., 1] + cx * s + cy * c,
                     th + omega * dt], axis=-1)


def motion_model(x, u, dt):
    """Exact integration over ``dt`` of a constant body-frame velocity ``u``.

    ``u = [v, omega]`` (unicycle: forward speed, turn rate) or ``u = [v_x, v_y, omega]``
    (holonomic: forward and leftward speed in the robot frame, turn rate). With
    ``a = omega dt / 2`` the displacement is the body velocity rotated to the mid-heading
    ``theta + a`` and scaled by ``dt sin(a)/a`` (the chord of the arc); for the unicycle this
    is ``x + v/omega (sin theta' - sin theta)`` etc. without the division by ``omega``.

    Args:
        x: ``(3,)`` pose ``[x, y, theta]``.
        u: ``(2,)`` or ``(3,)`` odometry, as above (m/s, rad/s).
        dt: interval (s), ``>= 0``.

    Returns:
        ``(x_new (3,), F (3, 3), G (3, m))``: the predicted pose (heading wrapped), and the
        Jacobians with respect to the state and to the input (``m = len(u)``).
    """
    x = vec(x, 3, "x")
    vx, vy, omega, m_in = _odometry(u)
    dt = float(dt)
    if not (math.isfinite(dt) and dt >= 0):
        raise ValueError(f"dt must be a finite number >= 0, got {dt}")
    a = 0.5 * omega * dt
    s, ds = _sinc_and_derivative(a)
    m = x[2] + a
    cm, sm = math.cos(m), math.sin(m)
    wx, wy = vx * cm - vy * sm, vx * sm + vy * cm  # body velocity in the mid-heading frame
    Dx, Dy = dt * s * wx, dt * s * wy  # the chord
    x_new = unicycle_step(x, vx, omega, dt, v_y=vy)
    x_new[2] = wrap_angle(x_new[2])
    F = np.array([[1.0, 0.0, -Dy], [0.0, 1.0, Dx], [0.0, 0.0, 1.0]])
    h = 0.5 * dt
    G = np.array([[dt * s * cm, -dt * s * sm, h * (dt * ds * wx - Dy)],
                  [dt * s * sm, dt * s * cm, h * (dt * ds * wy + Dx)],
                  [0.0, 0.0, dt]])
    return x_new, F, (G[:, [0, 2]] if m_in == 2 else G)


def odometry_from_poses(x0, x1, dt, holonomic=True):
    """The constant body-frame velocity that :func:`motion_model` takes from ``x0`` to ``x1``.

    The inverse of :func:`motion_model`: ``[v_x, v_y, omega] (..., 3)`` (exact for any pair
    of poses, the turn taken as the wrapped heading change), or with ``holonomic=False``
    ``[v_x, omega] (..., 2)``, the unicycle input whose end point is closest to ``x1`` (the
    sideways part of the motion is dropped). ``x0``, ``x1`` ``(..., 3)`` (broadcast);
    ``dt > 0`` (s).
    """
    x0, x1 = np.asarray(x0, dtype=float), np.asarray(x1, dtype=float)
    if x0.shape[-1:] != (3,) or x1.shape[-1:] != (3,):
        raise ValueError(f"x0 and x1 must be poses (..., 3), got shapes {x0.shape} and {x1.shape}")
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt}")
    dtheta = angle_residual(x1[..., 2], x0[..., 2])
    a = 0.5 * dtheta
    s = np.sinc(a / np.pi)  # sin(a) / a, exact at a = 0
    m = x0[..., 2] + a
    cm, sm = np.cos(m), np.sin(m)
    dx, dy = x1[..., 0] - x0[..., 0], x1[..., 1] - x0[..., 1]
    vx = (cm * dx + sm * dy) / (dt * s)
    vy = (-sm * dx + cm * dy) / (dt * s)
    w = dtheta / dt
    return np.stack([vx, vy, w] if holonomic else [vx, w], axis=-1)


def odometry_Q(x, u, dt, sigma_v, sigma_omega, floor_rate=1e-6):
    """Process noise ``Q (3, 3)`` of one prediction step from the odometry noise model.

    ``Q = G diag(sigma_v^2, [sigma_v^2,] sigma_omega^2) G^T + floor_rate * dt * I_3`` with
    ``G`` the input Jacobian of :func:`motion_model` at ``(x, u, dt)``. ``sigma_v`` (m/s, on
    each linear velocity component) and ``sigma_omega`` (rad/s) are the standard deviations
    of the odometry's *mean* velocities over the interval (independent between intervals);
    ``floor_rate`` (units^2 per second) is a small random walk on each of x, y, theta.
    """
    for name, val in (("sigma_v", sigma_v), ("sigma_omega", sigma_omega),
                      ("floor_rate", floor_rate)):
        if not (math.isfinite(val) and val >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {val}")
    _, _, G = motion_model(x, u, dt)
    var = [sigma_v ** 2] * (G.shape[1] - 1) + [sigma_omega ** 2]
    return G @ np.diag(var) @ G.T + floor_rate * dt * np.eye(3)

