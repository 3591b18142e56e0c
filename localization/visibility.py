"""The visibility rule: when does the robot see a landmark (from its exact projection)?

One rule, used by the synthetic stereo sensor of the simulation, by active-pan planning
(:mod:`localization.active`) and by the paper's experiment: the landmark's feature point
projects inside **both** images at least ``border_margin_px`` from the border, and its
disparity exceeds the rig's ``min_disparity`` (it is within the rig's usable range). It
ignores occlusion and apparent size; rendered images and the vision decide those.
"""
from __future__ import annotations

import numpy as np

from .constants import BORDER_MARGIN_PX
from .rig import StereoRig


def visible(rig: StereoRig, uv, border_margin_px: float = BORDER_MARGIN_PX) -> np.ndarray:
    """``(...,)`` bool: exact projections ``uv (..., 4)`` ``[u_l, v_l, u_r, v_r]`` that the
    robot sees (inside both images by ``border_margin_px``, disparity above the minimum)."""
    uv = np.asarray(uv, dtype=float)
    with np.errstate(invalid="ignore"):  # NaN (behind the camera) compares False
        in_range = (uv[..., 0] - uv[..., 2]) > rig.min_disparity
    return rig.in_image(uv, border_margin_px) & in_range
