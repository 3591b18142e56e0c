"""Drawing for the environment's ``rgb_array`` frame and for videos (OpenCV, RGB arrays).

The composite frame is ``[top-down view | left image | right image]`` over one line of
status text. The top-down view is drawn, not rendered: field, landmarks, the true robot
with its heading and the camera's field of view, and the estimate with its 2-sigma
position ellipse. Detections are marked on (copies of) the camera images. Every
function returns a new array and leaves its inputs untouched.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

FIELD_GREEN = (40, 120, 50)
LINE_WHITE = (235, 235, 235)
TRUE_COLOR = (255, 255, 255)
ESTIMATE_COLOR = (255, 160, 0)
FOV_COLOR = (200, 200, 90)
TRACK_COLOR = (90, 200, 255)
TEAM_COLORS = ((225, 20, 15), (20, 50, 225))  # robocup.xml team_red, team_blue
BALL_COLOR = (255, 107, 5)
TEXT_BAR_HEIGHT = 22


def rgb255(rgba) -> tuple[int, int, int]:
    """A ``[0, 1]`` colour as an OpenCV ``(r, g, b)`` int tuple (arrays here are RGB)."""
    return tuple(int(round(255 * float(c))) for c in rgba[:3])


@dataclass(frozen=True)
class TopdownView:
    """Metric-to-pixel map of the top-down view: world +x to the right, +y up.

    Attributes:
        x_min, y_max: world coordinates (m) of the canvas' top-left corner.
        scale: pixels per metre.
        width, height: canvas size (pixels, both even).
    """

    x_min: float
    y_max: float
    scale: float
    width: int
    height: int

    @classmethod
    def fit(cls, field_length: float, field_width: float, landmarks_xy, height: int,
            border: float = 0.15) -> "TopdownView":
        """A view of the field and all landmarks, ``height`` pixels tall."""
        xy = np.asarray(landmarks_xy, dtype=float).reshape(-1, 2)
        hx = max(field_length / 2, float(np.abs(xy[:, 0]).max(initial=0))) + border
        hy = max(field_width / 2, float(np.abs(xy[:, 1]).max(initial=0))) + border
        height = 2 * (int(height) // 2)
        scale = height / (2 * hy)
        width = 2 * int(math.ceil(hx * scale))
        return cls(-width / (2 * scale), hy, scale, width, height)

    def to_px(self, xy) -> np.ndarray:
        """World ``(..., 2)`` -> int pixel ``(..., 2)`` ``[col, row]``."""
        xy = np.asarray(xy, dtype=float)
        col = (xy[..., 0] - self.x_min) * self.scale
        row = (self.y_max - xy[..., 1]) * self.scale
        return np.rint(np.stack([col, row], axis=-1)).astype(np.int32)


def ellipse_points(mean_xy, cov_xy, k: float = 2.0, n: int = 48) -> np.ndarray:
    """``(n, 2)`` world points of the ``k``-sigma ellipse of ``N(mean_xy, cov_xy)``."""
    w, v = np.linalg.eigh(0.5 * (np.asarray(cov_xy) + np.asarray(cov_xy).T))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], axis=-1)
    return np.asarray(mean_xy)[:2] + k * (circle * np.sqrt(np.clip(w, 0, None))) @ v.T


def draw_topdown(view: TopdownView, field_length: float, field_width: float, landmarks,
                 pose, pan: float, rig, estimate_mean=None, estimate_cov=None,
                 fov_length: float = 1.5, track_mean=None, track_cov=None, robots=None,
                 ball=None) -> np.ndarray:
    """The field seen from above.

    Args:
        view: the pixel map (:meth:`TopdownView.fit`).
        landmarks: iterable of objects with ``position`` (world, ``(2+,)``) and ``rgba``.
        pose: true ``[x, y, theta]``; pan: head pan (rad); rig: the StereoRig (for x_c and
            the field of view).
        estimate_mean, estimate_cov: ``(3,)`` and ``(3, 3)``; skipped when None or NaN.
            Drawn as a cross with its 2-sigma ellipse.
        track_mean, track_cov: an EKF track, the same way, as a circle (another colour).
        fov_length: how far (m) to draw the field-of-view wedge.
        robots, ball: the robocup world's other robots ``(n, 3)`` (dark discs with their
            team's colour, red for even indices and blue for odd as in robocup.xml) and ball
            ``(2,)`` (orange); None: not drawn.

    Returns: ``uint8 (view.height, view.width, 3)``.
    """
    img = np.empty((view.height, view.width, 3), np.uint8)
    img[:] = FIELD_GREEN
    hl, hw = field_length / 2, field_width / 2
    corners = view.to_px([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    cv2.polylines(img, [corners], True, LINE_WHITE, 1, cv2.LINE_AA)
    cv2.line(img, tuple(view.to_px([0, -hw])), tuple(view.to_px([0, hw])), LINE_WHITE, 1)
    r_lm = max(2, int(round(0.04 * view.scale)))
    for lm in landmarks:
        cv2.circle(img, tuple(view.to_px(np.asarray(lm.position)[:2])), r_lm, rgb255(lm.rgba),
                   -1, cv2.LINE_AA)
    r_bot = max(2, int(round(0.04 * view.scale)))
    for i, bot in enumerate(() if robots is None else np.asarray(robots, dtype=float)):
        c = tuple(view.to_px(bot[:2]))
        cv2.circle(img, c, r_bot, (45, 45, 50), -1, cv2.LINE_AA)
        cv2.circle(img, c, max(1, r_bot // 2), TEAM_COLORS[i % 2], -1, cv2.LINE_AA)
    if ball is not None:
        cv2.circle(img, tuple(view.to_px(np.asarray(ball, dtype=float))),
                   max(2, int(round(0.025 * view.scale))), BALL_COLOR, -1, cv2.LINE_AA)
    x, y, th = (float(v) for v in pose)
    head = np.array([x + rig.xc * math.cos(th), y + rig.xc * math.sin(th)])
    a = th + pan
    half = rig.hfov / 2
    wedge = [head, head + fov_length * np.array([math.cos(a + half), math.sin(a + half)]),
             head + fov_length * np.array([math.cos(a - half), math.sin(a - half)])]
    cv2.polylines(img, [view.to_px(np.array(wedge))], True, FOV_COLOR, 1, cv2.LINE_AA)
    r_robot = max(3, int(round(0.06 * view.scale)))
    c = tuple(view.to_px([x, y]))
    cv2.circle(img, c, r_robot, TRUE_COLOR, 1, cv2.LINE_AA)
    cv2.line(img, c, tuple(view.to_px([x + 0.1 * math.cos(th), y + 0.1 * math.sin(th)])),
             TRUE_COLOR, 1, cv2.LINE_AA)
    _draw_gaussian(img, view, estimate_mean, estimate_cov, ESTIMATE_COLOR, cv2.MARKER_CROSS)
    _draw_gaussian(img, view, track_mean, track_cov, TRACK_COLOR, cv2.MARKER_DIAMOND)
    return img


def _draw_gaussian(img, view, mean, cov, color, marker) -> None:
    """A position estimate: a marker at the mean and its 2-sigma ellipse (NaN: nothing)."""
    if mean is None or not np.all(np.isfinite(mean)):
        return
    m = np.asarray(mean, dtype=float)
    cv2.drawMarker(img, tuple(view.to_px(m[:2])), color, marker, 9, 1)
    if cov is not None and np.all(np.isfinite(cov)):
        pts = view.to_px(ellipse_points(m[:2], np.asarray(cov)[:2, :2]))
        cv2.polylines(img, [pts], True, color, 1, cv2.LINE_AA)


def draw_detections(image, detections, colors, side: str, true_uv=None) -> np.ndarray:
    """A copy of ``image`` with each detection's centroid marked (a cross in its landmark's
    colour) and, if ``true_uv`` (name -> ``(4,)`` exact ``[u_l, v_l, u_r, v_r]``) is given,
    the exact projection as a small white circle.

    Args:
        side: ``"left"`` (marks ``(ul, vl)``) or ``"right"`` (``(ur, vr)``).
        colors: name -> rgba.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    out = np.array(image, dtype=np.uint8, copy=True)
    k = 0 if side == "left" else 2
    for name, uv in (true_uv or {}).items():
        if np.all(np.isfinite(uv[k:k + 2])):
            cv2.circle(out, (int(round(uv[k])), int(round(uv[k + 1]))), 4, TRUE_COLOR, 1,
                       cv2.LINE_AA)
    for name, d in detections.items():
        u, v = (d.ul, d.vl) if side == "left" else (d.ur, d.vr)
        col = rgb255(colors.get(name, (1, 1, 1, 1)))
        cv2.drawMarker(out, (int(round(u)), int(round(v))), (0, 0, 0), cv2.MARKER_CROSS, 11, 3)
        cv2.drawMarker(out, (int(round(u)), int(round(v))), col, cv2.MARKER_CROSS, 11, 1)
    return out


def status_line(step: int, method: str, error: float, sigma: float,
                track_error: float | None = None, track_sigma: float | None = None) -> str:
    """``"step 12  method two  error 0.043 m  sigma 0.051 m"`` (``-`` for NaN), and
    ``"  track 0.012 m  sigma 0.015 m"`` when a track is given."""
    def fmt(v):
        return "-" if not math.isfinite(v) else f"{v:.3f} m"
    text = f"step {step}  method {method}  error {fmt(error)}  sigma {fmt(sigma)}"
    if track_error is not None:
        text += f"  |  track {fmt(track_error)}  sigma {fmt(track_sigma)}"
    return text


def compose_frame(panels, text: str = "") -> np.ndarray:
    """Panels side by side (top-aligned, black padding) over a text bar.

    Returns: ``uint8 (H, W, 3)`` with H and W even (yuv420p video needs that).
    """
    h = max(p.shape[0] for p in panels)
    w = sum(p.shape[1] for p in panels)
    H, W = h + TEXT_BAR_HEIGHT, w
    H, W = H + H % 2, W + W % 2
    frame = np.zeros((H, W, 3), np.uint8)
    col = 0
    for p in panels:
        frame[:p.shape[0], col:col + p.shape[1]] = p
        col += p.shape[1]
    if text:
        cv2.putText(frame, text, (6, H - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, LINE_WHITE, 1,
                    cv2.LINE_AA)
    return frame


def draw_target(img: np.ndarray, view: TopdownView, target, radius: float = 0.05) -> np.ndarray:
    """Mark a task's target ``(2,)`` (world, m) on a top-down image in place: a white ring of
    the reach ``radius`` (m, at least 3 px) with a cross. NaN: nothing drawn."""
    target = np.asarray(target, dtype=float)
    if target.shape != (2,) or not np.all(np.isfinite(target)):
        return img
    c = tuple(int(v) for v in view.to_px(target))
    r = max(3, int(round(radius * view.scale)))
    cv2.circle(img, c, r, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.drawMarker(img, c, (255, 255, 255), cv2.MARKER_CROSS, 2 * r, 1, cv2.LINE_AA)
    return img
