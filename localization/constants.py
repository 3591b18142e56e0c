"""The paper's constants and the project's shared defaults, each named once.

Every default elsewhere points here (estimators, tracker, sensors, environment,
experiment, scripts), so a changed value changes everywhere at once.
"""
from __future__ import annotations

import math

#: Pixel-coordinate noise variance the paper assumes (px^2): "sigma_u^2 = 0.9".
SIGMA_U2_PAPER = 0.9

#: Heading-sensor variance (rad^2) of the paper's Fig. 3, "12.25 deg variance" (sigma 3.5 deg):
#: the project's default.
SIGMA_THETA2_FIG3 = math.radians(3.5) ** 2

#: Heading-sensor variance (rad^2) as the paper's text gives it, pi/20 (sigma ~ 22.7 deg).
SIGMA_THETA2_TEXT = math.pi / 20

#: How far (px) inside both images' borders a landmark's exact projection must lie to count
#: as seen by the synthetic sensor and by active-pan planning. About the image radius of a
#: far landmark (2.5 cm sphere at 2.5-3 m, f ~ 290 px): the vision drops blobs that touch
#: the border, so a centre closer than this to it is rarely detected.
BORDER_MARGIN_PX = 3.0

#: Odometry error (standard deviation) on each robot-frame linear velocity (m/s) and on the
#: turn rate (rad/s): a small wheeled robot's encoders over a 0.1 s interval.
ODOMETRY_SIGMA_V = 0.02
ODOMETRY_SIGMA_OMEGA = 0.05


def deg2_to_rad2(variance_deg2: float) -> float:
    """A variance in deg^2 (the paper's unit for the heading) in rad^2."""
    return math.radians(math.sqrt(variance_deg2)) ** 2


def rad2_to_deg2(variance_rad2: float) -> float:
    """A variance in rad^2 in deg^2."""
    return math.degrees(math.sqrt(variance_rad2)) ** 2
