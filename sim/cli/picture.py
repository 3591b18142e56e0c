"""Overview picture for the README: the rendered stereo pair and a top-down view.

Example (the README's picture: the robocup world, its robots and ball at home):
    stereo-soccer picture --world robocup --out assets/overview.png
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import sim  # chooses a headless GL backend before mujoco is imported

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim.config import WORLDS  # noqa: E402

# Robot near the +x half, body turned, head panned back so it looks at the -x goal
# end and sees the red and yellow landmarks (about 1.5 m away).
DEFAULT_POSE = (0.4, 0.0, math.pi - 0.5)
DEFAULT_PAN = 0.5


def _fov_wedge(scene, pose, pan, length=1.6):
    """World xy ``(3, 2)`` of a ray pair bounding the cameras' horizontal view."""
    origin = np.asarray(pose[:2]) + scene.rig.xc * np.array([math.cos(pose[2]),
                                                             math.sin(pose[2])])
    pts = []
    for side in (1, -1):
        a = pose[2] + pan + side * scene.rig.hfov / 2
        pts.append(origin + length * np.array([math.cos(a), math.sin(a)]))
    return np.array([pts[0], origin, pts[1]])


def _topdown_pixels(scene, size, xy):
    """Pixels (u, v) of ground points ``xy (n, 2)`` in the overhead camera's image
    (it looks straight down: image right = world x, image up = world y)."""
    m = scene.model
    cam = m.camera("top")
    h, w = size
    f = (h / 2) / math.tan(math.radians(m.cam_fovy[cam.id]) / 2)
    height = m.cam_pos[cam.id][2]
    u = (w - 1) / 2 + f * (xy[:, 0] - m.cam_pos[cam.id][0]) / height
    v = (h - 1) / 2 - f * (xy[:, 1] - m.cam_pos[cam.id][1]) / height
    return u, v


def make_figure(scene, pose, pan, topdown_size=(360, 480)):
    """A matplotlib figure: left image, right image, top-down view, labelled."""
    left, right = scene.render_stereo(pose, pan)
    top = scene.render_topdown(pose, pan, size=topdown_size)
    truth = scene.true_pixels(pose, pan)
    fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.5),
                             gridspec_kw={"width_ratios": [4, 4, 4 * 480 / 360 * 240 / 320]})
    rig = scene.rig
    for ax, img, title, cols in ((axes[0], left, "left camera", (0, 1)),
                                 (axes[1], right, "right camera", (2, 3))):
        ax.imshow(img, interpolation="nearest")
        for name, uv in truth.items():
            u, v = uv[cols[0]], uv[cols[1]]
            if rig.in_image(np.r_[u, v, u, v]):
                ax.annotate(name, (u, v), xytext=(u, v - 22), color="white", fontsize=8,
                            ha="center", arrowprops={"arrowstyle": "-", "color": "white",
                                                     "lw": 0.6})
        ax.set_title(f"{title} ({rig.width}x{rig.height}, b = {rig.baseline * 100:.0f} cm)",
                     fontsize=9)
        ax.axis("off")
    axes[2].imshow(top, interpolation="nearest")
    # The head's horizontal field of view, drawn on the ground plane (z = 0).
    u, v = _topdown_pixels(scene, topdown_size, _fov_wedge(scene, pose, pan))
    axes[2].plot(u, v, color="white", lw=0.8, ls="--")
    axes[2].set_title(f"top view: pose ({pose[0]:.1f} m, {pose[1]:.1f} m, "
                      f"{math.degrees(pose[2]):.0f} deg), pan {math.degrees(pan):.0f} deg",
                      fontsize=9)
    axes[2].axis("off")
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.01, top=0.92, wspace=0.02)
    return fig


def main(argv=None, prog=None):
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("assets/overview.png"),
                        help="output PNG (default: assets/overview.png)")
    parser.add_argument("--pose", type=float, nargs=3, default=DEFAULT_POSE,
                        metavar=("X", "Y", "THETA"), help="robot pose (m, m, rad)")
    parser.add_argument("--pan", type=float, default=DEFAULT_PAN, help="head pan (rad)")
    parser.add_argument("--dpi", type=int, default=100, help="PNG resolution")
    parser.add_argument("--world", default="plain", choices=WORLDS,
                        help="the world to show (default: plain)")
    args = parser.parse_args(argv)
    with sim.SoccerScene(sim.SceneConfig(world=args.world)) as scene:
        fig = make_figure(scene, list(args.pose), args.pan)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=args.dpi)
    plt.close(fig)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
