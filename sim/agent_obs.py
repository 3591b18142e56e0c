"""``obs_mode="agent"``: a flat observation of what the robot itself knows.

Built only from the robot's own quantities: the global fix and the EKF track (mean and
uncertainty), the measured heading, the pan encoder, the current target (field
coordinates, given to the robot) seen from the *estimated* pose, which landmarks the
vision sees, where the known landmarks lie from the estimated pose, and the time left.
The true pose never enters: :meth:`AgentObservation.__call__` does not take it.

Every entry is scaled into ``[-1, 1]`` (and clipped); a missing quantity (no fix, no track,
no target) is 0 with its flag at -1. Layout of the ``(D,)`` vector, ``L`` landmarks in
config order (:attr:`AgentObservation.names` lists it):

==========  ===========================================================================
0-5         fix: valid flag (+-1), x / (L_f/2), y / (W_f/2), cos theta, sin theta,
            sigma (``2 sqrt(min(sqrt(trace Sigma_p) / 1 m, 1)) - 1``)
6-11        the EKF track, the same six (flag -1 without tracking or before the track
            starts)
12-14       measured heading cos, sin; pan / pan_limit
15-21       target: flag, x / (L_f/2), y / (W_f/2); seen from the best estimate (the track,
            else the fix) in the robot frame: dx / diag, dy / diag, cos and sin of its
            bearing
22          distance to the target ``2 min(d / diag, 1) - 1``
23          time left ``2 (1 - step / max_steps) - 1``
24-...      per landmark: in view (+-1); from the best estimate: bearing from the head
            axis / pi, distance ``2 min(r / diag, 1) - 1``
==========  ===========================================================================
"""
from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from localization import wrap_angle

#: entries before the per-landmark block
HEAD = ("fix_valid", "fix_x", "fix_y", "fix_cos", "fix_sin", "fix_sigma",
        "track_valid", "track_x", "track_y", "track_cos", "track_sin", "track_sigma",
        "heading_cos", "heading_sin", "pan",
        "target_valid", "target_x", "target_y", "target_dx", "target_dy", "target_cos",
        "target_sin", "target_distance", "time_left")
PER_LANDMARK = ("visible", "bearing", "distance")


class AgentObservation:
    """The ``obs_mode="agent"`` vector of ``n`` robots (batched; the single env uses
    ``n = 1``).

    Args:
        field_length, field_width: the field (m).
        pan_limit: the head's pan limit (rad).
        xc: the pan axis' forward offset in the robot frame (m).
        landmarks_xy: ``(L, 2)`` known landmark positions (m).
        landmark_names: their names (for :attr:`names`).
    """

    def __init__(self, field_length: float, field_width: float, pan_limit: float, xc: float,
                 landmarks_xy, landmark_names=()):
        self.half = np.array([field_length / 2, field_width / 2], dtype=float)
        self.diag = float(math.hypot(field_length, field_width))
        self.pan_limit = float(pan_limit)
        self.xc = float(xc)
        self.landmarks_xy = np.asarray(landmarks_xy, dtype=float).reshape(-1, 2)
        L = len(self.landmarks_xy)
        lm_names = tuple(landmark_names) or tuple(str(i) for i in range(L))
        self.names = HEAD + tuple(f"{lm}_{k}" for lm in lm_names for k in PER_LANDMARK)
        self.space = spaces.Box(-1.0, 1.0, (len(self.names),), np.float32)

    @classmethod
    def from_config(cls, config, rig) -> "AgentObservation":
        """From an :class:`sim.env.EnvConfig` and its rig."""
        sc = config.scene
        return cls(sc.field_length, sc.field_width, math.radians(sc.pan_limit_deg), rig.xc,
                   sc.landmark_positions()[:, :2], tuple(lm.name for lm in sc.landmarks))

    def _pose_block(self, mean, cov):
        mean = np.asarray(mean, dtype=float)
        cov = np.asarray(cov, dtype=float)
        valid = np.all(np.isfinite(mean), axis=1) & np.isfinite(cov[:, 0, 0] + cov[:, 1, 1])
        m = np.where(valid[:, None], mean, 0.0)
        with np.errstate(invalid="ignore"):
            sigma = np.sqrt(np.clip(np.where(valid, cov[:, 0, 0] + cov[:, 1, 1], 0.0), 0, None))
        out = np.column_stack([np.where(valid, 1.0, -1.0), m[:, 0] / self.half[0],
                               m[:, 1] / self.half[1], np.cos(m[:, 2]), np.sin(m[:, 2]),
                               2.0 * np.sqrt(np.minimum(sigma, 1.0)) - 1.0])
        out[~valid, 1:] = 0.0
        return out, valid, m

    def __call__(self, fix_mean, fix_cov, track_mean, track_cov, heading, pan, visible,
                 target, time_left) -> np.ndarray:
        """``(n, D)`` float32 in ``[-1, 1]``.

        Args:
            fix_mean, fix_cov: ``(n, 3)``, ``(n, 3, 3)`` the global fix (NaN: none).
            track_mean, track_cov: the same for the EKF track (NaN: none).
            heading: ``(n,)`` measured heading (rad). pan: ``(n,)`` pan encoder (rad).
            visible: ``(n, L)`` bool, the landmarks detected this step.
            target: ``(n, 2)`` current target (NaN: none).
            time_left: ``(n,)`` fraction of the episode left, in ``[0, 1]``.
        """
        fix, fix_ok, fm = self._pose_block(fix_mean, fix_cov)
        track, track_ok, tm = self._pose_block(track_mean, track_cov)
        n = len(fix)
        heading = np.asarray(heading, dtype=float).reshape(n)
        pan = np.asarray(pan, dtype=float).reshape(n)
        best_ok = track_ok | fix_ok
        best = np.where(track_ok[:, None], tm, fm)                       # (n, 3)
        c, s = np.cos(best[:, 2]), np.sin(best[:, 2])

        target = np.asarray(target, dtype=float).reshape(n, 2)
        t_ok = np.all(np.isfinite(target), axis=1)
        tg = np.where(t_ok[:, None], target, 0.0)
        d = tg - best[:, :2]
        tx, ty = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]   # robot frame
        dist = np.hypot(tx, ty)
        bearing = np.arctan2(ty, tx)
        rel_ok = t_ok & best_ok
        tgt = np.column_stack([np.where(t_ok, 1.0, -1.0), tg[:, 0] / self.half[0],
                               tg[:, 1] / self.half[1],
                               np.where(rel_ok, tx / self.diag, 0.0),
                               np.where(rel_ok, ty / self.diag, 0.0),
                               np.where(rel_ok, np.cos(bearing), 0.0),
                               np.where(rel_ok, np.sin(bearing), 0.0),
                               np.where(rel_ok, 2.0 * np.minimum(dist / self.diag, 1.0) - 1.0,
                                        0.0)])

        # Landmarks from the best estimate: bearing from the head's axis, distance.
        head_xy = best[:, :2] + self.xc * np.column_stack([c, s])
        rel = self.landmarks_xy[None] - head_xy[:, None]                  # (n, L, 2)
        lm_bearing = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0])
                                - (best[:, 2] + pan)[:, None]) / math.pi
        lm_dist = 2.0 * np.minimum(np.hypot(rel[..., 0], rel[..., 1]) / self.diag, 1.0) - 1.0
        vis = np.asarray(visible, dtype=bool).reshape(n, -1)
        lm = np.stack([np.where(vis, 1.0, -1.0), np.where(best_ok[:, None], lm_bearing, 0.0),
                       np.where(best_ok[:, None], lm_dist, 0.0)], axis=-1).reshape(n, -1)

        t_left = 2.0 * np.clip(np.asarray(time_left, dtype=float).reshape(n), 0.0, 1.0) - 1.0
        out = np.column_stack([fix, track, np.cos(heading), np.sin(heading),
                               pan / self.pan_limit, tgt, t_left, lm])
        return np.clip(out, -1.0, 1.0).astype(np.float32)
