"""The hall lights: intensity, colour temperature and direction, and their randomisation.

A :class:`Lighting` describes the lights of ``assets/scene.xml`` relative to the file's own
values: ``Lighting()`` (intensity 1, 6500 K, light from straight above) reproduces them
exactly. :class:`HallLights` holds the file's values and writes a lighting into an
``MjSpec`` (before compiling) or into a compiled ``MjModel``'s light and headlight arrays
in place (no recompile: ``mjv_updateScene`` reads them each frame, ``mj_camlight`` turns
``light_dir`` into the world direction). :class:`LightingRandomization` draws a lighting
per episode (domain randomisation). Shadows stay off (``castshadow`` is never touched).

Colour temperature -> RGB: the blackbody colour of Tanner Helland's fit to Mitchell
Charity's blackbody table (sRGB, accurate to a few per cent between 1000 K and 40000 K),
divided by the colour at 6500 K (the sRGB white point D65, i.e. today's neutral white),
then scaled to the luminance of white (Rec. 709 weights), so that the temperature changes
the hue only and ``intensity`` alone the brightness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The neutral colour temperature (K): ``Lighting()`` is white at this temperature.
REFERENCE_K = 6500.0
#: The light that ``azimuth_deg``/``elevation_deg`` point (scene.xml's key light); every
#: other directional light keeps its direction relative to it (turned by the azimuth).
KEY_LIGHT = "sun"
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance of linear RGB
_K_RANGE = (1000.0, 40000.0)


def _blackbody_rgb(kelvin: float) -> np.ndarray:
    """Tanner Helland's approximation of a blackbody's sRGB colour, channels in [0, 1]."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = (99.4708025861 * math.log(t) - 161.1195681661 if t <= 66
         else 288.1221695283 * (t - 60) ** -0.0755148492)
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10)
                               - 305.0447927307)
    return np.clip([r, g, b], 0.0, 255.0) / 255.0


def colour_rgb(kelvin: float) -> np.ndarray:
    """``(3,)`` RGB multiplier of a light of colour temperature ``kelvin``: exactly ones at
    :data:`REFERENCE_K`, warmer (redder) below it, bluer above, luminance 1 throughout."""
    if kelvin == REFERENCE_K:
        return np.ones(3)  # exactly today's white (no rounding of the ratio below)
    rgb = _blackbody_rgb(kelvin) / _blackbody_rgb(REFERENCE_K)
    return rgb / float(_LUMA @ rgb)


def _finite(name, v, lo=-math.inf, hi=math.inf):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"Lighting.{name} must be a finite number in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class Lighting:
    """The hall lights.

    Attributes:
        intensity: scales every light's diffuse and the headlight's ambient and diffuse
            (1 = scene.xml's values); ``SceneConfig.light_level`` multiplies it.
        colour_temperature_k: the lights' colour temperature (K), 1000-40000; 6500 K is
            neutral white (:func:`colour_rgb`).
        azimuth_deg, elevation_deg: where the key light (:data:`KEY_LIGHT`) comes from:
            elevation 90 = straight above (scene.xml's), azimuth counter-clockwise from
            world +x. The other directional lights turn about z by the azimuth with it.
    """

    intensity: float = 1.0
    colour_temperature_k: float = REFERENCE_K
    azimuth_deg: float = 0.0
    elevation_deg: float = 90.0

    def __post_init__(self):
        _finite("intensity", self.intensity, 0.0)
        _finite("colour_temperature_k", self.colour_temperature_k, *_K_RANGE)
        _finite("azimuth_deg", self.azimuth_deg)
        _finite("elevation_deg", self.elevation_deg, 0.0, 90.0)

    def key_direction(self) -> np.ndarray:
        """``(3,)`` unit direction the key light shines in (towards the floor)."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        d = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        return np.round(d, 12) + 0.0  # cos(90 deg) is 6e-17: keep scene.xml's exact (0, 0, -1)


@dataclass(frozen=True)
class LightingRandomization:
    """A per-episode range of hall lights (domain randomisation); :meth:`sample` draws one.

    Defaults: intensity x0.7-1.3 (+-30 %), 3500-6500 K (warm halogen to daylight), and the
    key light tilted up to 30 deg from straight above towards a uniform azimuth.
    """

    intensity: tuple[float, float] = (0.7, 1.3)
    colour_temperature_k: tuple[float, float] = (3500.0, 6500.0)
    max_tilt_deg: float = 30.0

    def __post_init__(self):
        for name, lo_ok in (("intensity", 0.0), ("colour_temperature_k", _K_RANGE[0])):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo_ok <= lo <= hi):
                raise ValueError(f"LightingRandomization.{name} must be (low, high) with "
                                 f"{lo_ok} <= low <= high, got {getattr(self, name)!r}")
        if self.colour_temperature_k[1] > _K_RANGE[1]:
            raise ValueError("LightingRandomization.colour_temperature_k must stay <= "
                             f"{_K_RANGE[1]} K")
        if not 0.0 <= self.max_tilt_deg <= 90.0:
            raise ValueError(f"LightingRandomization.max_tilt_deg must be in [0, 90], got "
                             f"{self.max_tilt_deg!r}")

    def sample(self, rng: np.random.Generator) -> Lighting:
        """One :class:`Lighting`, uniform in each range; draws 4 numbers from ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        u = rng.uniform(size=4)
        lerp = lambda lohi, t: float(lohi[0] + (lohi[1] - lohi[0]) * t)  # noqa: E731
        return Lighting(intensity=lerp(self.intensity, u[0]),
                        colour_temperature_k=lerp(self.colour_temperature_k, u[1]),
                        azimuth_deg=360.0 * float(u[2]),
                        elevation_deg=90.0 - self.max_tilt_deg * float(u[3]))


def _turn_z(v: np.ndarray, degrees: float) -> np.ndarray:
    if degrees == 0.0:
        return v.copy()  # exactly scene.xml's direction
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class HallLights:
    """scene.xml's lights (read once from the spec) and the values a :class:`Lighting`
    gives them.

    Args:
        spec: the ``mujoco.MjSpec`` before any lighting was applied.
    """

    def __init__(self, spec):
        self.names = tuple(light.name for light in spec.lights)
        if KEY_LIGHT not in self.names:
            raise RuntimeError(f"assets/scene.xml must define the key light {KEY_LIGHT!r}")
        self._diffuse = np.array([light.diffuse for light in spec.lights], dtype=float)
        self._dir = np.array([light.dir for light in spec.lights], dtype=float)
        head = spec.visual.headlight
        self._head = (np.array(head.ambient, dtype=float), np.array(head.diffuse, dtype=float))

    def values(self, lighting: Lighting, light_level: float = 1.0):
        """``(diffuse (n, 3), dir (n, 3), head_ambient (3,), head_diffuse (3,))``."""
        if not isinstance(lighting, Lighting):
            raise ValueError(f"lighting must be a sim.lighting.Lighting, got "
                             f"{type(lighting).__name__}")
        # One product per value, in the order today's light_level scaling used (v * k).
        k = float(light_level) * lighting.intensity
        rgb = colour_rgb(lighting.colour_temperature_k)
        diffuse = self._diffuse * k * rgb
        dirs = np.array([lighting.key_direction() if name == KEY_LIGHT
                         else _turn_z(d, lighting.azimuth_deg)
                         for name, d in zip(self.names, self._dir)])
        return diffuse, dirs, self._head[0] * k * rgb, self._head[1] * k * rgb

    def apply_to_spec(self, spec, lighting: Lighting, light_level: float = 1.0) -> None:
        """Write the lighting into ``spec``'s lights and headlight (before compiling)."""
        diffuse, dirs, amb, dif = self.values(lighting, light_level)
        for light, d, u in zip(spec.lights, diffuse, dirs):
            light.diffuse = d.tolist()
            light.dir = u.tolist()
        spec.visual.headlight.ambient = amb.tolist()
        spec.visual.headlight.diffuse = dif.tolist()

    def apply_to_model(self, model, lighting: Lighting, light_level: float = 1.0) -> None:
        """Write the lighting into a compiled model in place (the renderer picks it up at
        the next ``mjv_updateScene``; ``mj_camlight`` must run after it for the direction)."""
        diffuse, dirs, amb, dif = self.values(lighting, light_level)
        for name, d, u in zip(self.names, diffuse, dirs):
            i = model.light(name).id
            model.light_diffuse[i] = d
            model.light_dir[i] = u / np.linalg.norm(u)  # compiled models hold unit vectors
        model.vis.headlight.ambient[:] = amb
        model.vis.headlight.diffuse[:] = dif
