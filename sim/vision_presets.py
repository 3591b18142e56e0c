"""What the scene knows that the vision module needs: landmark shapes for the physical gates
and the pixel-noise model fitted for each camera preset (shipped under ``assets/pixel_noise``).

``localization`` never imports ``sim``; this module turns the scene's configuration into the
plain arguments of :func:`localization.vision.detect_landmarks`.
"""
from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

from localization.vision import LandmarkShape, PixelNoiseModel

from ._assets import assets_dir

#: Shape-gate options of :func:`localization.vision.find_blobs` per world, where they differ
#: from the defaults. In the robocup world the calibrated colour table refuses rim pixels
#: that blend a landmark with a goal, wall or carpet of similar colour, and the camera's
#: 4:2:2 chroma notches the rim in column pairs: a sphere's blob overlaps the ellipse of its
#: moments by 0.65-0.85 instead of > 0.85. Distractors are refused by the colour table, the
#: elongation gate and the physical gates (sphere size and height against the disparity).
WORLD_GATES = MappingProxyType({"robocup": MappingProxyType({"min_ellipse_iou": 0.6})})

__all__ = ["WORLD_GATES", "landmark_shapes", "default_pixel_noise_model",
           "shipped_pixel_noise_model", "pixel_noise_path",
           "collect_pixel_errors", "scene_detector",
           "scene_palette"]


def landmark_shapes(config) -> dict[str, LandmarkShape]:
    """``{name: LandmarkShape(radius, height)}`` of a :class:`sim.config.SceneConfig`'s
    landmarks (for ``detect_landmarks(..., shapes=)``)."""
    return {lm.name: LandmarkShape(float(lm.radius), float(lm.position[2]))
            for lm in config.landmarks}


def pixel_noise_path(preset: str, world: str = "plain") -> Path:
    """The shipped model file of a camera preset: ``assets/pixel_noise/<preset>.json`` in
    the plain world, ``assets/pixel_noise/<world>/<preset>.json`` in another (each world's
    carpet, background and lights change the errors: the plain model covered 60 % of
    robocup detections in its 95 % gate)."""
    if not isinstance(world, str) or not world or "/" in world or world.startswith("."):
        raise ValueError(f"world must be a world name ('plain', 'robocup'), got {world!r}")
    folder = assets_dir() / "pixel_noise"
    return (folder if world == "plain" else folder / world) / f"{preset}.json"


def default_pixel_noise_model(preset, world: str = "plain") -> PixelNoiseModel:
    """The pixel-noise model fitted for a camera preset (a name in ``sim.camera.PRESETS`` or
    a :class:`~sim.camera.CameraModel` of that name) in ``world`` (:func:`pixel_noise_path`),
    for ``detect_landmarks(noise_model=)``."""
    name = getattr(preset, "name", preset)
    if not isinstance(name, str):
        raise ValueError(f"preset must be a camera preset name or CameraModel, got {preset!r}")
    path = pixel_noise_path(name, world)
    if not path.is_file():
        have = sorted(p.stem for p in path.parent.glob("*.json"))
        raise ValueError(f"no pixel noise model shipped for camera {name!r} in world {world!r} "
                         f"(have {have}); fit one with scripts/fit_pixel_noise.py --preset "
                         f"{name} --world {world}")
    return PixelNoiseModel.load(path)


def shipped_pixel_noise_model(preset, world: str = "plain") -> PixelNoiseModel | None:
    """:func:`default_pixel_noise_model`, or None where none is shipped for ``preset`` in
    ``world`` (e.g. a custom camera): the scene detector then reports no covariance and no
    frame term."""
    try:
        return default_pixel_noise_model(preset, world)
    except ValueError:
        return None


def collect_pixel_errors(scene, n_views: int, n_seeds: int, rng: np.random.Generator, *,
                         progress=None):
    """Render ``n_views`` random views (:func:`sim.views.random_pose`) ``n_seeds`` times each
    with independent camera noise, detect with the scene's palette and gates
    (:func:`scene_palette`, :data:`WORLD_GATES`), and pair each detection with the exact
    projection of its landmark.

    In a world other than ``plain`` each view also places the other robots and the ball at
    random (:func:`sim.calibration.random_clutter`) and draws the hall lights from the
    default :class:`sim.lighting.LightingRandomization` (restored afterwards), as the
    scorecard's views do; the plain world draws neither (its fit is unchanged).

    Returns:
        ``(detections, true_pixels (n, 4), view_ids (n,))`` for :meth:`PixelNoiseModel.fit`
        (one view id per landmark and view). ``progress(i)`` is called after each view.
    """
    from .calibration import _clutter_kw, random_clutter
    from .lighting import LightingRandomization
    from .views import random_pose

    world = getattr(scene.config, "world", "plain")
    lights = None if world == "plain" else LightingRandomization()
    before = getattr(scene, "lighting", None)
    probe = PixelNoiseModel(noise=[[0, 1, 0]] * 4, systematic=[[0, 0]] * 4)  # measures noise
    detect = scene_detector(scene, probe)
    dets, truth, ids = [], [], []
    names = list(scene.landmarks)
    try:
        for i in range(n_views):
            pose, pan = random_pose(scene, rng)
            kw = {}
            if lights is not None:
                kw = _clutter_kw(*random_clutter(scene, rng, keep_clear=pose[:2]))
                scene.set_lighting(lights.sample(rng))
            tp = scene.true_pixels(pose, pan)
            for _ in range(n_seeds):
                left, right = scene.render_stereo(pose, pan, rng=rng, **kw)
                found = detect(left, right)
                for name, det in found.items():
                    if np.all(np.abs(np.array(det[:4]) - tp[name]) < 3):  # a true detection
                        dets.append(det._replace(cov=None))
                        truth.append(tp[name])
                        ids.append(i * len(names) + names.index(name))
            if progress is not None:
                progress(i)
    finally:
        if lights is not None and before is not None:
            scene.set_lighting(before)
    return dets, np.array(truth).reshape(-1, 4), np.array(ids, dtype=int)


def scene_palette(scene):
    """The palette the scene's detector uses: in a world other than ``plain`` the palette
    calibrated for that world and shipped (:func:`sim.calibration.shipped_palette`: fitted
    over the default lighting randomisation, with the world's distractors as background),
    else (or where none is shipped) the nominal ``scene.nominal_palette``."""
    world = getattr(scene.config, "world", "plain")
    if world != "plain":
        from .calibration import palette_path, shipped_palette
        if palette_path(world).is_file():
            return shipped_palette(world)
    return scene.nominal_palette


def scene_detector(scene, noise_model=None, rig=None):
    """``detect(left, right, return_blobs=False) -> {name: Detection}``:
    :func:`localization.vision.detect_landmarks` with everything the scene knows bound: its
    palette (:func:`scene_palette`), its rig (undistorted pixels, the physical gates), the
    landmark shapes, its world's gates (:data:`WORLD_GATES`) and ``noise_model`` (None: the
    pixel-noise model shipped for its camera preset in its world; None where none is shipped,
    e.g. a custom camera). The one detector the rendered sensor, the experiment, the
    noise-model fits and the scorecard's built-in entry use. ``rig``: the rig the robot
    believes (e.g. a calibrated one, :meth:`localization.StereoRig.with_calibration`) in place
    of ``scene.rig`` for undistorting and gating."""
    from localization.vision import detect_landmarks

    palette, rig = scene_palette(scene), scene.rig if rig is None else rig
    shapes = landmark_shapes(scene.config)
    world = getattr(scene.config, "world", "plain")
    model = noise_model
    if model is None:
        model = shipped_pixel_noise_model(scene.config.camera, world)

    gate = dict(WORLD_GATES.get(world, {}))

    def detect(left, right, return_blobs=False):
        return detect_landmarks(left, right, palette, rig=rig, shapes=shapes, noise_model=model,
                                return_blobs=return_blobs, **gate)

    detect.__name__ = "builtin"
    detect.noise_model = model
    return detect
