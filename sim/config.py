"""Scene configuration: one dataclass from which the MJCF model *and* the StereoRig are made."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from localization import StereoRig

from .camera import PRESETS, CameraModel
from .lighting import Lighting

#: The worlds a scene can be built in: ``"plain"`` (scene.xml as it is) and ``"robocup"``
#: (scene.xml plus assets/robocup.xml: carpet, lines, coloured goals, walls with clutter,
#: a ball and other robots).
WORLDS = ("plain", "robocup")
#: Other robots in the robocup world when ``SceneConfig.n_robots`` is None, and the most.
DEFAULT_ROBOTS, MAX_ROBOTS = 3, 4


@dataclass(frozen=True)
class LandmarkSpec:
    """A globally distinct landmark: a coloured sphere on a thin grey pole.

    ``position`` is the sphere centre (world, m): the landmark's feature point.
    """

    name: str
    position: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    radius: float = 0.025

    def __post_init__(self):
        if len(self.position) != 3 or not all(math.isfinite(v) for v in self.position):
            raise ValueError(f"landmark {self.name!r}: position must be 3 finite numbers")
        if len(self.rgba) != 4 or not all(0.0 <= v <= 1.0 for v in self.rgba):
            raise ValueError(f"landmark {self.name!r}: rgba must be 4 numbers in [0, 1]")
        if not self.radius > 0:
            raise ValueError(f"landmark {self.name!r}: radius must be > 0")


def default_landmarks(field_length: float = 2.2, field_width: float = 1.8,
                      height: float = 0.15) -> tuple[LandmarkSpec, ...]:
    """Four beacons, two at each goal end (the paper's 'left and right sides'),
    each identified by its single, saturated hue (none of them green or white)."""
    x = field_length / 2 + 0.05
    y = field_width / 2 - 0.35
    return (
        LandmarkSpec("red", (-x, y, height), (0.9, 0.05, 0.05, 1.0)),
        LandmarkSpec("yellow", (-x, -y, height), (0.9, 0.85, 0.05, 1.0)),
        LandmarkSpec("blue", (x, y, height), (0.05, 0.15, 0.9, 1.0)),
        LandmarkSpec("magenta", (x, -y, height), (0.85, 0.05, 0.85, 1.0)),
    )


@dataclass(frozen=True)
class SceneConfig:
    """Everything that shapes the scene and its stereo rig.

    Defaults: a 2.2 m x 1.8 m small-league field, the paper's 3 cm baseline and
    320x240 images, MuJoCo's default 45 deg vertical field of view (f ~ 290 px).
    Give ``focal_px`` to set the focal length instead of ``fovy_deg``.

    ``camera`` is a :class:`sim.camera.CameraModel` or the name of one in
    ``sim.camera.PRESETS`` (a name is replaced by its model). ``seed`` seeds the scene's
    own random generator, which the camera's noise draws from when ``render_stereo`` is
    given no ``rng``: the same config and the same calls give the same images.

    ``world``: one of :data:`WORLDS`. ``n_robots``: other robots in the robocup world
    (0-4; ``None``: 3 in robocup, 0 in plain; :attr:`robot_count` is the resolved number).
    ``lighting``: the hall lights (:class:`sim.lighting.Lighting`; the default is
    scene.xml's lights exactly); ``light_level`` multiplies its intensity.
    """

    field_length: float = 2.2
    field_width: float = 1.8
    landmarks: tuple[LandmarkSpec, ...] = field(default_factory=default_landmarks)
    fovy_deg: float = 45.0
    focal_px: float | None = None
    baseline: float = 0.03
    xc: float = 0.03
    cam_height: float = 0.10
    width: int = 320
    height: int = 240
    min_disparity: float = 2.0
    light_level: float = 1.0
    pan_limit_deg: float = 120.0  # the pan hinge turns within +-pan_limit_deg
    camera: CameraModel | str = "robot_qvga"
    seed: int = 0
    world: str = "plain"
    n_robots: int | None = None
    lighting: Lighting = Lighting()

    def __post_init__(self):
        if isinstance(self.camera, str):
            if self.camera not in PRESETS:
                raise ValueError(f"SceneConfig.camera: unknown camera preset {self.camera!r}; "
                                 f"the presets are {sorted(PRESETS)}")
            object.__setattr__(self, "camera", PRESETS[self.camera])
        elif not isinstance(self.camera, CameraModel):
            raise ValueError("SceneConfig.camera must be a sim.camera.CameraModel or a preset "
                             f"name ({sorted(PRESETS)}), got {type(self.camera).__name__}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ValueError(f"SceneConfig.seed must be an integer >= 0, got {self.seed!r}")
        for name in ("field_length", "field_width", "baseline", "cam_height", "light_level"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SceneConfig.{name} must be a positive number, got {v!r}")
        if self.focal_px is None and not (0 < self.fovy_deg < 180):
            raise ValueError(f"SceneConfig.fovy_deg must be in (0, 180), got {self.fovy_deg}")
        if self.focal_px is not None and not self.focal_px > 0:
            raise ValueError(f"SceneConfig.focal_px must be > 0, got {self.focal_px}")
        if not 90.0 <= self.pan_limit_deg < 180.0:
            raise ValueError("SceneConfig.pan_limit_deg must be in [90, 180) (the head "
                             f"must reach at least +-90 deg), got {self.pan_limit_deg}")
        if self.world not in WORLDS:
            raise ValueError(f"SceneConfig.world must be one of {WORLDS}, got {self.world!r}")
        if self.n_robots is not None:
            n = self.n_robots
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) \
                    or not 0 <= n <= MAX_ROBOTS:
                raise ValueError(f"SceneConfig.n_robots must be None or an integer in "
                                 f"0..{MAX_ROBOTS}, got {n!r}")
            if self.world == "plain" and n != 0:
                raise ValueError("SceneConfig.n_robots: the plain world has no other robots "
                                 "(use world='robocup')")
        if not isinstance(self.lighting, Lighting):
            raise ValueError(f"SceneConfig.lighting must be a sim.lighting.Lighting, got "
                             f"{type(self.lighting).__name__}")
        names = [lm.name for lm in self.landmarks]
        if len(set(names)) != len(names):
            raise ValueError(f"SceneConfig.landmarks: names must be unique, got {names}")
        if len(self.landmarks) < 1:
            raise ValueError("SceneConfig.landmarks: need at least one landmark")

    @property
    def robot_count(self) -> int:
        """The number of other robots in the scene (``n_robots`` resolved)."""
        if self.n_robots is not None:
            return int(self.n_robots)
        return DEFAULT_ROBOTS if self.world == "robocup" else 0

    @property
    def effective_fovy_deg(self) -> float:
        """The vertical field of view MuJoCo renders with."""
        if self.focal_px is not None:
            return math.degrees(2 * math.atan((self.height / 2) / self.focal_px))
        return float(self.fovy_deg)

    def make_rig(self) -> StereoRig:
        """The StereoRig that both the rendered cameras and the estimators use, with the
        camera's lens distortion."""
        return StereoRig.from_fovy(self.effective_fovy_deg, self.baseline, self.xc,
                                   self.cam_height, self.width, self.height,
                                   min_disparity=self.min_disparity,
                                   dist_coeffs=self.camera.dist_coeffs)

    def landmark_positions(self) -> np.ndarray:
        """``(n, 3)`` feature points in config order."""
        return np.array([lm.position for lm in self.landmarks], dtype=float)

    def replace(self, **changes) -> "SceneConfig":
        return replace(self, **changes)
