"""Observation in the paper's experiment: every trial seen through the shared sensors.

Per trial and localization method the head is pointed (:mod:`.pointing`), then each mode
observes through the one sensor layer of :mod:`sim.sensors` (the environment's):

* ``synthetic``: :class:`sim.sensors.SyntheticStereoSensor` (exact projection, the one
  visibility rule, Gaussian pixel noise of variance ``sigma_u2``);
* ``rendered``: :class:`sim.sensors.RenderedStereoSensor` (MuJoCo images through the
  scene's camera model, moving as the trial moves during the exposure, then
  ``detect_landmarks(..., rig=)``);

with the heading from :class:`sim.sensors.HeadingSensor` and the odometry from
:class:`sim.sensors.OdometrySensor` (the exact robot-frame velocities between consecutive
true poses over ``odometry_dt`` plus noise; the paper's trials move sideways, so the model
is holonomic).

Randomness: one ``SeedSequence(seed).spawn`` child per trial, and a fixed set of
grandchildren per trial (one per mode and method, and one for the odometry noise, shared by
the modes), so results do not depend on ``workers`` or on which modes run.
"""
from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from localization import angle_residual
from localization.motion import odometry_from_poses

from ..sensors import (HeadingSensor, OdometrySensor, RenderedStereoSensor,
                       SyntheticStereoSensor)
from ..trajectories import CATEGORIES, Trial
from .config import ExperimentConfig
from .keys import METHODS
from .pointing import point_head

# Grandchild seed index per (mode, method): fixed so that streams never depend on what runs.
_STREAM = {("synthetic", "single"): 0, ("synthetic", "two"): 1,
           ("rendered", "single"): 2, ("rendered", "two"): 3}
_ODOMETRY_STREAM = 4
_LIGHTING_STREAM = 5  # spawned after the others: their streams stay as they were
_ACTOR_STREAM = 6


def actor_tracks(scene_cfg, n_steps: int, dt: float, rng: np.random.Generator):
    """``(robots (n, k, 3), ball (n, 2))`` of the world's other robots and ball over a
    trial's ``n_steps`` steps (:class:`sim.actors.RandomWalkActors`, as the env moves them),
    or ``(None, None)`` in a world without actors."""
    from ..actors import RandomWalkActors

    n_robots = scene_cfg.robot_count
    has_ball = scene_cfg.world != "plain"
    if n_robots == 0 and not has_ball:
        return None, None
    actors = RandomWalkActors(scene_cfg.field_length, scene_cfg.field_width, n_robots, has_ball)
    state = actors.reset(rng)
    robots, ball = [], []
    for _ in range(n_steps):
        robots.append(state.robots)
        ball.append(state.ball)
        state = actors.step(state, dt, rng)
    return np.array(robots).reshape(n_steps, n_robots, 3), \
        (np.array(ball) if has_ball else None)


@dataclass
class Observations:
    """What the robot saw in a batch of steps (one method, one mode).

    Attributes:
        poses: true poses ``(n, 3)`` (mid-exposure).
        pan: head pan ``(n,)`` (rad).
        heading: measured heading ``(n,)`` (rad).
        pixels: measured ``[u_l, v_l, u_r, v_r]`` ``(n, L, 4)``, NaN where not seen.
        true_pixels: exact projections ``(n, L, 4)``.
        target: landmarks the head pointed at ``(n, 2)`` (-1: none).
        category: category index into :data:`sim.trajectories.CATEGORIES` ``(n,)``.
        trial: trial index ``(n,)``.
        odometry: ``(n, 3)`` measured ``[v_x, v_y, omega]`` over the interval that ends at
            each step (NaN on a trial's first step).
        pixel_cov: ``(n, L, 2, 2)`` the covariance of each detection's ``(u_l, u_r)`` as the
            sensor reports it (the vision's noise model; the synthetic sensor's exact
            ``sigma_u2 I``), NaN where not seen or not reported.
        frame_corr: ``(n,)`` the correlation of two landmarks' disparity errors in each
            step's frame as the sensor reports it (the noise model's frame term, 0 for the
            synthetic sensor: :func:`localization.pixelnoise.frame_cross_cov`); None: 0.
    """

    poses: np.ndarray
    pan: np.ndarray
    heading: np.ndarray
    pixels: np.ndarray
    true_pixels: np.ndarray
    target: np.ndarray
    category: np.ndarray
    trial: np.ndarray
    odometry: np.ndarray
    pixel_cov: np.ndarray
    frame_corr: np.ndarray | None = None

    def __post_init__(self):
        if self.frame_corr is None:
            self.frame_corr = np.zeros(len(self.poses))

    @staticmethod
    def concatenate(parts: list["Observations"]) -> "Observations":
        return Observations(**{k: np.concatenate([getattr(p, k) for p in parts])
                               for k in Observations.__dataclass_fields__})


def exposure_motion(poses, pan, dt: float, max_pan_rate: float) -> np.ndarray:
    """``(n, 4)`` motion ``(v_x, v_y, omega, pan_rate)`` during each step's exposure.

    The robot-frame velocities of the interval that ends at the step (the first step uses
    the first interval); the head's pan rate likewise, except where the pan changes faster
    than ``max_pan_rate`` (the head slewed to a new target and settled before the picture):
    0 there.
    """
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    if n < 2:
        return np.zeros((n, 4))
    vel = odometry_from_poses(poses[:-1], poses[1:], dt)
    rate = angle_residual(pan[1:], pan[:-1]) / dt
    rate = np.where(np.abs(rate) <= max_pan_rate, rate, 0.0)
    out = np.column_stack([vel, rate])
    return np.concatenate([out[:1], out])


def measured_odometry(poses, sensor: OdometrySensor, dt: float,
                      rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` measured odometry of one trial, row ``k`` over the interval from pose
    ``k - 1`` to pose ``k`` (row 0 NaN)."""
    poses = np.asarray(poses, dtype=float)
    odo = np.full((len(poses), 3), np.nan)
    if len(poses) > 1:
        odo[1:] = sensor.measure(poses[:-1], poses[1:], dt, rng)
    return odo


def run_trial(trial: Trial, trial_index: int, seed_seq: np.random.SeedSequence,
              cfg: ExperimentConfig, scene=None) -> dict:
    """Observe one trial in every mode and method of ``cfg``.

    ``scene`` (a ``SoccerScene``) is needed for the rendered mode; it is made from
    ``cfg.scene`` (and closed again) if not given. Returns ``{(mode, method): Observations}``.
    """
    rig = cfg.scene.make_rig()
    landmarks = cfg.scene.landmark_positions()
    streams = seed_seq.spawn(len(_STREAM) + 3)
    poses = np.asarray(trial.poses, dtype=float)
    n = len(poses)
    odometry = measured_odometry(poses, OdometrySensor(cfg.odometry_sigma_v,
                                                       cfg.odometry_sigma_omega),
                                 cfg.odometry_dt, np.random.default_rng(streams[_ODOMETRY_STREAM]))
    heading_sensor = HeadingSensor(cfg.sigma_theta2)
    own_scene = scene is None and "rendered" in cfg.modes
    if own_scene:
        from ..scene import SoccerScene
        scene = SoccerScene(cfg.scene)
    sensors = {"synthetic": SyntheticStereoSensor(rig, cfg.scene.landmarks, cfg.sigma_u2,
                                                  cfg.border_margin_px)}
    if "rendered" in cfg.modes:
        sensors["rendered"] = RenderedStereoSensor(scene, cfg.detect, rig=cfg.estimator_rig())
    out = {}
    clutter = {}
    if "rendered" in cfg.modes:  # the robocup world's robots and ball move through the trial
        robots, ball = actor_tracks(cfg.scene, n, cfg.odometry_dt,
                                    np.random.default_rng(streams[_ACTOR_STREAM]))
        clutter = {k: v for k, v in (("robots", robots), ("ball", ball)) if v is not None}
    before = None
    if "rendered" in cfg.modes and cfg.lighting_randomization is not None:
        # This trial's hall lighting (domain randomisation, as the env draws it at reset).
        before = scene.lighting
        scene.set_lighting(cfg.lighting_randomization.sample(
            np.random.default_rng(streams[_LIGHTING_STREAM])))
    try:
        for method in METHODS:
            pan, target = point_head(method, rig, poses, landmarks, cfg)
            motion = exposure_motion(poses, pan, cfg.odometry_dt, cfg.max_pan_rate)
            for mode in cfg.modes:
                rng = np.random.default_rng(streams[_STREAM[mode, method]])
                heading = heading_sensor.measure(poses[:, 2], rng)
                true, meas, cov = sensors[mode].observe(
                    poses, pan, rng, motion, return_cov=True,
                    **(clutter if mode == "rendered" else {}))
                out[mode, method] = Observations(
                    poses, pan, heading, meas, true, target,
                    np.full(n, CATEGORIES.index(trial.category)), np.full(n, trial_index),
                    odometry, cov[..., [0, 2], :][..., [0, 2]],
                    np.full(n, sensors[mode].frame_corr))
    finally:
        if before is not None:
            scene.set_lighting(before)
        if own_scene:
            scene.close()
    return out


def map_trials(task, jobs, workers: int, scene_config=None, bar=None) -> list:
    """``[task(job, scene) for job in jobs]``, in order, for every per-trial loop.

    ``workers == 1``: in this process, all tasks sharing one scene made from
    ``scene_config`` (None: no scene) and closed at the end. ``workers > 1``: in spawned
    processes (a fresh interpreter: no GL context crosses a fork), each task given
    ``scene=None`` to make its own; ``task`` must then be a module-level function. Results
    are identical either way. ``bar``: a progress bar updated per finished job.
    """
    out = []
    if workers == 1:
        scene = None
        if scene_config is not None:
            from ..scene import SoccerScene
            scene = SoccerScene(scene_config)
        try:
            for job in jobs:
                out.append(task(job, scene))
                if bar is not None:
                    bar.update()
        finally:
            if scene is not None:
                scene.close()
        return out
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        for f in [pool.submit(task, job, None) for job in jobs]:
            out.append(f.result())
            if bar is not None:
                bar.update()
    return out


def _trial_task(job, scene):
    return run_trial(*job, scene)


def observe_all(cfg: ExperimentConfig, workers: int = 1, progress: bool = True) -> dict:
    """Run every trial; ``{(mode, method): Observations}`` over all trials, in trial order.

    ``workers > 1`` runs trials in separate processes (spawned, each with its own scene);
    the result is identical to ``workers=1``.
    """
    from tqdm import tqdm

    trials = cfg.trials()
    seeds = np.random.SeedSequence(cfg.seed).spawn(len(trials))
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    bar = tqdm(total=len(trials), desc="trials", unit="trial", disable=not progress)
    jobs = [(t, i, s, cfg) for i, (t, s) in enumerate(zip(trials, seeds))]
    results = map_trials(_trial_task, jobs, workers,
                         cfg.scene if "rendered" in cfg.modes else None, bar)
    bar.close()
    keys = results[0].keys()
    return {k: Observations.concatenate([r[k] for r in results]) for k in keys}


def collect_trajectory_errors(cfg, rng: np.random.Generator, *, scene=None, every: int = 1,
                              jitter=(0.2, 0.2, 0.2), noise_model=None, progress=None):
    """Detections on views like the experiment's (:func:`run_trial`):
    each of ``cfg``'s trials moved by a random offset (uniform within ``+-jitter`` = ``(dx m,
    dy m, dtheta rad)``, one per trial, so its views are not the seed-0 run's), the head
    pointed by each method (``single``: the landmark near the image centre; ``two``: a pair
    near the image sides), each ``every``-th step rendered once with the trial's exposure
    motion (:func:`exposure_motion`) and detected by the scene's
    detector with ``noise_model`` (None: the shipped one).

    Returns:
        ``(detections, true_pixels (n, 4), info)``: ``info`` a dict of ``(n,)`` arrays:
        ``method`` (0 single, 1 two), ``range`` (m, the landmark's depth from its true
        disparity), ``blur`` (px, the
        exposure's blur length at the image centre, left camera), ``trial``, ``step``,
        and ``blob_moments`` ``(n, 2, 3)`` (the left and right blobs' central moments).
    """
    from ..exposure import image_speed
    from ..scene import SoccerScene
    from ..vision_presets import default_pixel_noise_model, scene_detector

    own = scene is None
    scene = SoccerScene(cfg.scene) if own else scene
    try:
        rig = scene.rig
        landmarks = cfg.scene.landmark_positions()
        detect = scene_detector(scene, noise_model if noise_model is not None else
                                default_pixel_noise_model(cfg.scene.camera, cfg.scene.world))
        exposure = float(cfg.scene.camera.exposure_s)
        dets, truth = [], []
        info = {k: [] for k in ("method", "range", "blur", "trial", "step", "blob_moments")}
        for t, trial in enumerate(cfg.trials()):
            poses = np.asarray(trial.poses, dtype=float) + rng.uniform(-1, 1, 3) * jitter
            for m, method in enumerate(METHODS):
                pan, _ = point_head(method, rig, poses, landmarks, cfg)
                motion = exposure_motion(poses, pan, cfg.odometry_dt, cfg.max_pan_rate)
                for k in range(0, len(poses), every):
                    left, right = scene.render_stereo(poses[k], float(pan[k]), rng=rng,
                                                      motion=motion[k])
                    found, blobs = detect(left, right, return_blobs=True)
                    tp = scene.true_pixels(poses[k], float(pan[k]))
                    blur = abs(image_speed(rig, float(pan[k]), motion[k], 1.0)) * exposure
                    for name, det in found.items():
                        if not np.all(np.abs(np.array(det[:4]) - tp[name]) < 3):
                            continue  # not this landmark
                        dets.append(det)
                        truth.append(tp[name])
                        z = rig.f * rig.baseline / max(tp[name][0] - tp[name][2], 1e-9)
                        info["method"].append(m)
                        info["range"].append(z)
                        info["blur"].append(blur)
                        info["trial"].append(t)
                        info["step"].append(k)
                        info["blob_moments"].append([b.moments for b in blobs[name]])
            if progress is not None:
                progress(t)
    finally:
        if own:
            scene.close()
    return dets, np.array(truth).reshape(-1, 4), {k: np.array(v) for k, v in info.items()}
