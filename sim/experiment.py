"""The paper's experiment (Bais et al., Section 3): trials, observation, estimation, statistics.

Pipeline, per trial and localization method (``single`` / ``two``):

1. **Head pointing** (:func:`pan_for_single`, :func:`pan_for_two`). *single*: pan towards
   the nearest landmark whose bearing (from the pan axis) lies within the pan limits (if
   none does, towards the nearest one, clipped to the limit). *two*: among the landmark
   pairs whose angular separation fits in the camera's horizontal field of view less a
   margin on each side, and whose mid-bearing is within the pan limits, pan to the
   mid-bearing of the pair whose farther landmark is closest; if no pair fits, point as
   for *single* (the robot then sees one landmark and makes no two-landmark estimate).
2. **Observation** of ``[u_l, v_l, u_r, v_r]`` for every landmark, NaN where unseen:
   ``synthetic``: exact projections (``rig.project_world``) plus Gaussian pixel noise of
   variance ``sigma_u2``, seen when inside both images (``image_margin_px``);
   ``rendered``: MuJoCo images -> ``localization.vision.detect_landmarks``. The measured
   heading is the true one plus Gaussian noise of variance ``sigma_theta2``.
3. **Estimation**, vectorised over all steps: *single* uses the seen landmark with the
   largest disparity (the nearest, as the robot judges it) and the measured heading;
   *two* uses the two seen landmarks with the largest disparities.
4. **Tracking** (:func:`track`, run ``ekf``): an :class:`localization.ekf.EKFTracker` per
   trial on the *single* method's observations (the same images, detections and heading
   measurements: the head points at the nearest landmark), initialised from the first
   valid global fix (:func:`localization.globalfix.global_fix`), then per step predicted
   with odometry and updated with every detected landmark's stereo pixels and the measured
   heading. Odometry: the robot-frame velocities ``[v_x, v_y, omega]`` that take each true
   pose to the next in ``odometry_dt`` seconds (:func:`localization.ekf.odometry_from_poses`;
   the paper's trials move sideways, so the model is holonomic) plus
   ``N(0, odometry_sigma_v^2)`` on ``v_x``, ``v_y`` and ``N(0, odometry_sigma_omega^2)`` on
   ``omega``; the tracker's Q uses the same sigmas.
5. **Statistics** of errors against the truth, overall, per category and per range bin,
   where the range is the true distance from the pan axis to the landmark used (for two
   landmarks, the farther one), or to the head's target when nothing was estimated (and
   always for ``ekf``).

Randomness: one ``SeedSequence(seed).spawn`` child per trial, and a fixed set of grand-
children per trial (one per mode and method, and one for the odometry noise, shared by
the modes), so results do not depend on ``workers`` or on which modes run.
"""
from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
import multiprocessing as mp

import numpy as np

from localization import angle_residual, pose_residual, world_to_robot
from localization.metrics import chi2_gate, mahalanobis2

from .config import SceneConfig
from .trajectories import CATEGORIES, Trial, paper_trials

METHODS = ("single", "two")
MODES = ("synthetic", "rendered")
# Grandchild seed index per (mode, method): fixed so that streams never depend on what runs.
_STREAM = {("synthetic", "single"): 0, ("synthetic", "two"): 1,
           ("rendered", "single"): 2, ("rendered", "two"): 3}
_ODOMETRY_STREAM = 4
AXES = {"single": ("x", "y"), "two": ("x", "y", "theta"), "ekf": ("x", "y", "theta")}


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that defines a run; the defaults are the paper's setup.

    Attributes:
        sigma_u2: pixel variance the estimators assume and (synthetic) add (px^2).
        sigma_theta2: heading variance (rad^2); default (3.5 deg)^2 = 12.25 deg^2 (Fig. 3).
            The paper's text says pi/20; pass that to compare.
        seed: root seed.
        trials_scale: ``paper_trials(scale)`` (fewer trials and steps when < 1).
        n_steps: steps per trial, overriding the scaled count (None: scaled 100).
        modes: observation modes to run (``synthetic``, ``rendered``).
        range_edges: range-bin edges (m) of the by-range statistics.
        image_margin_px: synthetic visibility: feature this far inside both images.
        fov_margin_deg: head pointing keeps landmarks this far inside the field of view.
        odometry_dt: seconds between a trial's steps (for the odometry's velocities).
        odometry_sigma_v: odometry error (m/s) on each robot-frame velocity ``v_x``, ``v_y``.
        odometry_sigma_omega: odometry error (rad/s) on the turn rate.
        scene: the SceneConfig of the rig and (rendered) scene.
    """

    sigma_u2: float = 0.9
    sigma_theta2: float = math.radians(3.5) ** 2
    seed: int = 0
    trials_scale: float = 1.0
    n_steps: int | None = None
    modes: tuple[str, ...] = MODES
    range_edges: tuple[float, ...] = (0.0, 1.0, 1.5, 2.0, 2.5, math.inf)
    image_margin_px: float = 3.0
    fov_margin_deg: float = 5.0
    odometry_dt: float = 0.1
    odometry_sigma_v: float = 0.02
    odometry_sigma_omega: float = 0.05
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self):
        for name in ("sigma_u2", "sigma_theta2", "odometry_sigma_v", "odometry_sigma_omega"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ExperimentConfig.{name} must be a finite number >= 0, got {v!r}")
        bad = [m for m in self.modes if m not in MODES]
        if bad or not self.modes:
            raise ValueError(f"ExperimentConfig.modes must be a non-empty subset of {MODES}, "
                             f"got {self.modes!r}")
        e = np.asarray(self.range_edges, dtype=float)
        if e.ndim != 1 or len(e) < 2 or np.any(np.diff(e) <= 0) or e[0] < 0:
            raise ValueError(f"ExperimentConfig.range_edges must increase from >= 0, got {e}")
        if not (isinstance(self.odometry_dt, (int, float)) and math.isfinite(self.odometry_dt)
                and self.odometry_dt > 0):
            raise ValueError(f"ExperimentConfig.odometry_dt must be a number > 0, got "
                             f"{self.odometry_dt!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"ExperimentConfig.seed must be an integer >= 0, got {self.seed!r}")

    def trials(self) -> list[Trial]:
        return paper_trials(self.trials_scale, self.n_steps)

    def to_json(self) -> dict:
        d = asdict(self)
        d["scene"] = {k: v for k, v in d["scene"].items() if k != "landmarks"}
        d["landmarks"] = {lm.name: list(lm.position) for lm in self.scene.landmarks}
        d["sigma_theta2_deg2"] = math.degrees(math.sqrt(self.sigma_theta2)) ** 2
        d["range_edges"] = _nan_to_none(self.range_edges)  # inf -> null (valid JSON)
        d["modes"] = list(self.modes)
        return d


# ---------------------------------------------------------------------------------------------
# head pointing

def landmark_bearings(rig, poses, landmarks_xy):
    """Bearing (rad, robot frame, from the pan axis) and range (m) of every landmark.

    ``poses (n, 3)``, ``landmarks_xy (L, 2)`` -> ``(bearing (n, L), range (n, L))``.
    """
    rel = world_to_robot(np.asarray(poses)[:, None, :], np.asarray(landmarks_xy)[None, :, :2])
    dx, dy = rel[..., 0] - rig.xc, rel[..., 1]
    return np.arctan2(dy, dx), np.hypot(dx, dy)


def pan_for_single(rig, poses, landmarks_xy, pan_limit):
    """Pan towards the nearest landmark within ``+-pan_limit`` (rad).

    Returns ``(pan (n,), target (n, 2) int)``; ``target[:, 1]`` is -1.
    """
    bearing, rng = landmark_bearings(rig, poses, landmarks_xy)
    reachable = np.abs(bearing) <= pan_limit
    cost = np.where(reachable, rng, np.inf)
    nearest_any = np.argmin(rng, axis=1)
    pick = np.where(reachable.any(axis=1), np.argmin(cost, axis=1), nearest_any)
    rows = np.arange(len(pick))
    pan = np.clip(bearing[rows, pick], -pan_limit, pan_limit)
    return pan, np.column_stack([pick, np.full_like(pick, -1)])


def pan_for_two(rig, poses, landmarks_xy, pan_limit, fov_margin):
    """Pan to the mid-bearing of the closest landmark pair that fits in the field of view.

    A pair fits when its angular separation is at most ``rig.hfov - 2 fov_margin`` and its
    mid-bearing lies within ``+-pan_limit``; "closest" minimises the farther landmark's
    range. Steps where no pair fits fall back to :func:`pan_for_single`.
    Returns ``(pan (n,), target (n, 2) int)``.
    """
    bearing, rng = landmark_bearings(rig, poses, landmarks_xy)
    L = bearing.shape[1]
    pairs = [(i, j) for i in range(L) for j in range(i + 1, L)]
    if not pairs:
        return pan_for_single(rig, poses, landmarks_xy, pan_limit)
    pi, pj = np.array(pairs).T
    half = angle_residual(bearing[:, pi], bearing[:, pj]) / 2
    mid = angle_residual(bearing[:, pj] + half, 0.0)
    fits = (2 * np.abs(half) <= rig.hfov - 2 * fov_margin) & (np.abs(mid) <= pan_limit)
    cost = np.where(fits, np.maximum(rng[:, pi], rng[:, pj]), np.inf)
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(best))
    pan1, target1 = pan_for_single(rig, poses, landmarks_xy, pan_limit)
    ok = fits.any(axis=1)
    pan = np.where(ok, mid[rows, best], pan1)
    target = np.where(ok[:, None], np.column_stack([pi[best], pj[best]]), target1)
    return pan, target


# ---------------------------------------------------------------------------------------------
# observation

@dataclass
class Observations:
    """What the robot saw in a batch of steps (one method, one mode).

    Attributes:
        poses: true poses ``(n, 3)``.
        pan: head pan ``(n,)`` (rad).
        heading: measured heading ``(n,)`` (rad).
        pixels: measured ``[u_l, v_l, u_r, v_r]`` ``(n, L, 4)``, NaN where not seen.
        true_pixels: exact projections ``(n, L, 4)``.
        target: landmarks the head pointed at ``(n, 2)`` (-1: none).
        category: category index into :data:`CATEGORIES` ``(n,)``.
        trial: trial index ``(n,)``.
        odometry: ``(n, 3)`` measured ``[v_x, v_y, omega]`` over the interval that ends at
            each step (NaN on a trial's first step).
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

    @staticmethod
    def concatenate(parts: list["Observations"]) -> "Observations":
        return Observations(**{k: np.concatenate([getattr(p, k) for p in parts])
                               for k in Observations.__dataclass_fields__})


def _point_head(method, rig, poses, landmarks, cfg):
    limit = math.radians(cfg.scene.pan_limit_deg)
    if method == "single":
        return pan_for_single(rig, poses, landmarks, limit)
    return pan_for_two(rig, poses, landmarks, limit, math.radians(cfg.fov_margin_deg))


def observe_synthetic(rig, landmarks, poses, pan, rng, cfg):
    """Exact projections ``(n, L, 4)`` and noisy ones (NaN outside the images)."""
    true = rig.project_world(poses[:, None, :], landmarks[None], pan[:, None])
    noisy = true + rng.normal(0.0, math.sqrt(cfg.sigma_u2), true.shape)
    seen = rig.in_image(true, margin=cfg.image_margin_px)
    return true, np.where(seen[..., None], noisy, np.nan)


def observe_rendered(scene, poses, pan):
    """Render every step and detect the landmarks: ``(true (n, L, 4), measured (n, L, 4))``."""
    from localization.vision import detect_landmarks

    names = list(scene.landmarks)
    n = len(poses)
    measured = np.full((n, len(names), 4), np.nan)
    true = np.empty((n, len(names), 4))
    palette = scene.palette
    for k in range(n):
        left, right = scene.render_stereo(poses[k], float(pan[k]))
        dets = detect_landmarks(left, right, palette)
        tp = scene.true_pixels(poses[k], float(pan[k]))
        for i, name in enumerate(names):
            true[k, i] = tp[name]
            d = dets.get(name)
            if d is not None:
                measured[k, i] = (d.ul, d.vl, d.ur, d.vr)
    return true, measured


def measured_odometry(poses, cfg: ExperimentConfig, rng: np.random.Generator) -> np.ndarray:
    """Noisy odometry of one trial: ``(n, 3)`` ``[v_x, v_y, omega]`` per interval.

    Row ``k`` is the motion from pose ``k - 1`` to pose ``k`` (exact, via
    :func:`localization.ekf.odometry_from_poses` over ``cfg.odometry_dt``) plus Gaussian noise
    of ``cfg.odometry_sigma_v`` (each linear component) and ``cfg.odometry_sigma_omega``;
    row 0 is NaN. Draws ``(n, 3)`` normals from ``rng``.
    """
    from localization.ekf import odometry_from_poses

    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    noise = rng.standard_normal((n, 3)) * [cfg.odometry_sigma_v, cfg.odometry_sigma_v,
                                           cfg.odometry_sigma_omega]
    odo = np.full((n, 3), np.nan)
    for k in range(1, n):
        odo[k] = odometry_from_poses(poses[k - 1], poses[k], cfg.odometry_dt) + noise[k]
    return odo


def run_trial(trial: Trial, trial_index: int, seed_seq: np.random.SeedSequence,
              cfg: ExperimentConfig, scene=None) -> dict:
    """Observe one trial in every mode and method of ``cfg``.

    ``scene`` (a ``SoccerScene``) is needed for the rendered mode; it is made from
    ``cfg.scene`` (and closed again) if not given. Returns ``{(mode, method): Observations}``.
    """
    rig = cfg.scene.make_rig()
    landmarks = cfg.scene.landmark_positions()
    streams = seed_seq.spawn(len(_STREAM) + 1)
    poses = np.asarray(trial.poses, dtype=float)
    n = len(poses)
    odometry = measured_odometry(poses, cfg, np.random.default_rng(streams[_ODOMETRY_STREAM]))
    own_scene = scene is None and "rendered" in cfg.modes
    if own_scene:
        from .scene import SoccerScene
        scene = SoccerScene(cfg.scene)
    out = {}
    try:
        for method in METHODS:
            pan, target = _point_head(method, rig, poses, landmarks, cfg)
            for mode in cfg.modes:
                rng = np.random.default_rng(streams[_STREAM[mode, method]])
                noise = rng.normal(0.0, math.sqrt(cfg.sigma_theta2), n)
                heading = angle_residual(poses[:, 2] + noise, 0.0)
                if mode == "synthetic":
                    true, meas = observe_synthetic(rig, landmarks, poses, pan, rng, cfg)
                else:
                    true, meas = observe_rendered(scene, poses, pan)
                out[mode, method] = Observations(
                    poses, pan, heading, meas, true, target,
                    np.full(n, CATEGORIES.index(trial.category)), np.full(n, trial_index),
                    odometry)
    finally:
        if own_scene:
            scene.close()
    return out


def _trial_task(args):
    return run_trial(*args)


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
    results = [None] * len(trials)
    if workers == 1:
        scene = None
        if "rendered" in cfg.modes:
            from .scene import SoccerScene
            scene = SoccerScene(cfg.scene)
        try:
            for i, (t, s) in enumerate(zip(trials, seeds)):
                results[i] = run_trial(t, i, s, cfg, scene)
                bar.update()
        finally:
            if scene is not None:
                scene.close()
    else:
        ctx = mp.get_context("spawn")  # a fresh interpreter: no GL context crosses a fork
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = [pool.submit(_trial_task, (t, i, s, cfg)) for i, (t, s)
                       in enumerate(zip(trials, seeds))]
            for i, f in enumerate(futures):
                results[i] = f.result()
                bar.update()
    bar.close()
    keys = results[0].keys()
    return {k: Observations.concatenate([r[k] for r in results]) for k in keys}


# ---------------------------------------------------------------------------------------------
# estimation

@dataclass
class Estimates:
    """Pose estimates of one run, aligned with its Observations.

    Attributes:
        method: ``single``, ``two`` or ``ekf``.
        mean: estimated pose ``(n, 3)`` (NaN where none).
        cov: ``(n, 3, 3)``; valid: ``(n,)`` an estimate was made.
        err: ``(n, k)`` error against the truth on the method's axes (:data:`AXES`).
        err_cov: ``(n, k, k)`` the matching covariance block.
        range: ``(n,)`` true range (m) of the landmark used (two: the farther).
        used: ``(n, 2)`` landmark indices used (-1: none).
        obs: the Observations.
    """

    method: str
    mean: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    err: np.ndarray
    err_cov: np.ndarray
    range: np.ndarray
    used: np.ndarray
    obs: Observations


def choose_landmarks(pixels, k):
    """The ``k`` seen landmarks with the largest measured disparity, per step.

    ``pixels (n, L, 4)`` (NaN where unseen) -> ``(idx (n, k) int, ok (n,) bool)``; ``ok``
    is False where fewer than ``k`` were seen. Landmarks are ordered by disparity.
    """
    disp = pixels[..., 0] - pixels[..., 2]
    key = np.where(np.isfinite(disp), disp, -np.inf)
    idx = np.argsort(-key, axis=1, kind="stable")[:, :k]
    ok = np.isfinite(np.take_along_axis(key, idx, axis=1)).all(axis=1)
    return idx, ok


def estimator_call(obs: Observations, method: str, rig, landmarks, *, sigma_u2: float,
                   sigma_theta2: float):
    """The estimator call for every step where ``method`` has the landmarks it needs.

    Returns ``(rows (m,), used (n, 2), estimator, args, kwargs)``: calling
    ``estimator(*args, **kwargs)`` gives the estimates of steps ``rows``; the same call
    works with ``localization.propagation.unscented`` / ``monte_carlo``.
    """
    import localization

    n = len(obs.poses)
    k = 1 if method == "single" else 2
    idx, ok = choose_landmarks(obs.pixels, k)
    rows = np.flatnonzero(ok)
    px = obs.pixels[rows[:, None], idx[ok]]            # (m, k, 4)
    lm = np.asarray(landmarks)[idx[ok]][..., :2]       # (m, k, 2)
    used = np.full((n, 2), -1)
    used[ok, :k] = idx[ok]
    if method == "single":
        fn = localization.single_landmark_pose
        args = (rig, px[:, 0, 0], px[:, 0, 2], obs.heading[rows], lm[:, 0])
        kwargs = dict(sigma_u2=sigma_u2, sigma_theta2=sigma_theta2, pan=obs.pan[rows])
    else:
        fn = localization.two_landmark_pose
        args = (rig, px[:, 0, 0], px[:, 0, 2], px[:, 1, 0], px[:, 1, 2], lm[:, 0], lm[:, 1])
        kwargs = dict(sigma_u2=sigma_u2, pan=obs.pan[rows])
    return rows, used, fn, args, kwargs


def estimate(obs: Observations, method: str, rig, landmarks, *, sigma_u2: float,
             sigma_theta2: float) -> Estimates:
    """Run the ``method`` estimator on every step of ``obs`` (vectorised)."""
    n = len(obs.poses)
    rows, used, fn, args, kwargs = estimator_call(obs, method, rig, landmarks, sigma_u2=sigma_u2,
                                                  sigma_theta2=sigma_theta2)
    mean = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    valid = np.zeros(n, bool)
    if len(rows):
        e = fn(*args, **kwargs)
        mean[rows], cov[rows], valid[rows] = e.mean, e.cov, e.valid
    used[~valid] = -1
    # Range: of the landmarks used, else of the head's target.
    ref = np.where(valid[:, None], used, obs.target)
    _, rng_all = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    r = np.where(ref >= 0, np.take_along_axis(rng_all, np.maximum(ref, 0), axis=1), -np.inf)
    ax = len(AXES[method])
    err = pose_residual(mean, obs.poses)[:, :ax]
    return Estimates(method, mean, cov, valid, err, cov[:, :ax, :ax], r.max(axis=1), used, obs)


def track(obs: Observations, rig, landmarks, names, *, sigma_u2: float, sigma_theta2: float,
          sigma_v: float, sigma_omega: float, dt: float) -> Estimates:
    """Run an :class:`localization.ekf.EKFTracker` through every trial of ``obs`` (method
    ``ekf``; a fresh tracker per trial).

    Each step: initialise from the global fix if there is no track yet, else predict with
    ``obs.odometry`` and fuse every detected landmark's ``(u_l, u_r)`` and ``obs.heading``
    (gated; re-initialisation after repeated rejections). The estimate of a step is the
    track after its update (none before the first valid global fix). ``used`` holds up to
    two of the landmarks fused in the step (-1: none); the range is the head's target's.
    """
    from localization.ekf import EKFTracker

    names = list(names)
    table = dict(zip(names, np.asarray(landmarks, dtype=float)))
    n = len(obs.poses)
    mean = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    used = np.full((n, 2), -1)
    tracker = None
    for k in range(n):
        if k == 0 or obs.trial[k] != obs.trial[k - 1]:
            tracker = EKFTracker(rig, table, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2,
                                 sigma_v=sigma_v, sigma_omega=sigma_omega)
        px = obs.pixels[k]
        dets = {names[i]: (px[i, 0], px[i, 2]) for i in range(len(names))
                if np.isfinite(px[i, [0, 2]]).all()}
        u = obs.odometry[k]
        rep = tracker.step(np.zeros(3) if not np.all(np.isfinite(u)) else u,
                           dt if np.all(np.isfinite(u)) else 0.0, dets, pan=float(obs.pan[k]),
                           heading=float(obs.heading[k]))
        if tracker.initialized:
            mean[k], cov[k] = tracker.x, tracker.P
        acc = [names.index(a) for a in rep.accepted][:2]
        used[k, :len(acc)] = acc
    valid = np.isfinite(mean[:, 0])
    _, rng_all = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    tgt = obs.target[:, 0]
    r = np.where(tgt >= 0, np.take_along_axis(rng_all, np.maximum(tgt, 0)[:, None], 1)[:, 0],
                 np.nan)
    err = pose_residual(mean, obs.poses)
    return Estimates("ekf", mean, cov, valid, err, cov, r, used, obs)


# ---------------------------------------------------------------------------------------------
# statistics

def _nan_to_none(x):
    """Floats (or lists of them) with NaN/inf replaced by None, for valid JSON."""
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_nan_to_none(v) for v in x]
    x = float(x)
    return x if math.isfinite(x) else None


def error_stats(err, err_cov, valid) -> dict:
    """STATS of one group: ``err (n, k)``, ``err_cov (n, k, k)``, ``valid (n,)``.

    Coverage counts an axis as covered when ``|e| <= m sigma`` (marginal sigma). NEES is
    ``e^T Sigma^-1 e`` with ``k`` degrees of freedom; ``nees_within_95`` is the fraction under
    the 95 % chi-square gate.
    """
    k = err.shape[1]
    e, c = err[valid], err_cov[valid]
    out = {"steps": int(len(valid)), "estimates": int(valid.sum()), "nees_dof": k}
    nan_k = [None] * k
    if len(e) == 0:
        out.update(within_1sigma=nan_k, within_2sigma=nan_k, median_nees=None, mean_nees=None,
                   nees_within_95=None, rmse=nan_k, median_abs_error=nan_k, median_sigma=nan_k)
        if k > 2:
            out.update(median_nees_xy=None, nees_xy_within_95=None)
        return out
    sig = np.sqrt(np.diagonal(c, axis1=1, axis2=2))
    q = mahalanobis2(e, c)
    out.update(
        within_1sigma=_nan_to_none(np.mean(np.abs(e) <= sig, axis=0)),
        within_2sigma=_nan_to_none(np.mean(np.abs(e) <= 2 * sig, axis=0)),
        median_nees=_nan_to_none(np.median(q)), mean_nees=_nan_to_none(np.mean(q)),
        nees_within_95=_nan_to_none(np.mean(q <= chi2_gate(k))),
        rmse=_nan_to_none(np.sqrt(np.mean(e ** 2, axis=0))),
        median_abs_error=_nan_to_none(np.median(np.abs(e), axis=0)),
        median_sigma=_nan_to_none(np.median(sig, axis=0)))
    if k > 2:  # position-only NEES: the heading of the two-landmark method is nearly
        # a deterministic function of the position, which makes the 3x3 cov near-singular
        q2 = mahalanobis2(e[:, :2], c[:, :2, :2])
        out.update(median_nees_xy=_nan_to_none(np.median(q2)),
                   nees_xy_within_95=_nan_to_none(np.mean(q2 <= chi2_gate(2))))
    return out


def range_labels(edges) -> list[str]:
    return [f"{a:.1f}-{b:.1f}" if math.isfinite(b) else f"{a:.1f}-inf"
            for a, b in zip(edges[:-1], edges[1:])]


def _by_range(values_range, edges):
    """Bin index per entry (-1 outside the edges)."""
    b = np.digitize(values_range, edges) - 1
    return np.where((b >= 0) & (b < len(edges) - 1), b, -1)


def grouped_stats(est: Estimates, mask, edges) -> dict:
    """STATS of ``mask``'s steps, with ``by_range``."""
    s = error_stats(est.err[mask], est.err_cov[mask], est.valid[mask])
    bins = _by_range(est.range, edges)
    s["by_range"] = {lab: error_stats(est.err[mask & (bins == i)],
                                      est.err_cov[mask & (bins == i)],
                                      est.valid[mask & (bins == i)])
                     for i, lab in enumerate(range_labels(edges))}
    return s


def summarise(est: Estimates, edges) -> dict:
    """RUN: ``{"all": STATS, "categories": {name: STATS}, "axes": [...]}``."""
    everything = np.ones(len(est.valid), bool)
    return {"axes": list(AXES[est.method]),
            "all": grouped_stats(est, everything, edges),
            "categories": {c: grouped_stats(est, est.obs.category == i, edges)
                           for i, c in enumerate(CATEGORIES)}}


def pixel_errors(obs: Observations, rig, landmarks):
    """Measured minus true ``[u_l, v_l, u_r, v_r]`` of every detection, with its range.

    Returns ``(err (m, 4), range (m,))``.
    """
    seen = np.all(np.isfinite(obs.pixels), axis=-1) & np.all(np.isfinite(obs.true_pixels), -1)
    _, rng = landmark_bearings(rig, obs.poses, np.asarray(landmarks)[:, :2])
    return (obs.pixels - obs.true_pixels)[seen], rng[seen]


def pixel_error_stats(err, rng, edges) -> dict:
    """Pixel error statistics: per coordinate mean/std/rms, pooled u variance, disparity.

    ``sigma_u2`` is the pooled second moment of the u errors (left and right, bias
    included): the number the estimators' ``sigma_u2`` stands for.
    """
    def one(e):
        if len(e) == 0:
            return {"n": 0, "sigma_u2": None}
        u = e[:, [0, 2]]
        d = e[:, 0] - e[:, 2]
        return {"n": int(len(e)),
                "mean": _nan_to_none(e.mean(0)), "std": _nan_to_none(e.std(0)),
                "rms": _nan_to_none(np.sqrt((e ** 2).mean(0))),
                "sigma_u2": _nan_to_none(np.mean(u ** 2)),
                "var_u_about_mean": _nan_to_none(u.var()),
                "disparity_mean": _nan_to_none(d.mean()), "disparity_std": _nan_to_none(d.std()),
                "corr_ul_ur": _nan_to_none(np.corrcoef(u.T)[0, 1]) if len(e) > 2 else None,
                "max_abs_u": _nan_to_none(np.abs(u).max())}
    out = one(err)
    out["columns"] = ["ul", "vl", "ur", "vr"]
    bins = _by_range(rng, edges)
    out["by_range"] = {lab: one(err[bins == i]) for i, lab in enumerate(range_labels(edges))}
    return out


def calibrated_sigma_u2(pixel_stats: dict) -> float:
    """sigma_u2 that makes the estimators' model match the measured pixel error.

    The estimators assume independent u_l, u_r errors of variance ``sigma_u2``, so the
    disparity (which sets the range, the dominant error) has variance ``2 sigma_u2``. Rendered
    u_l and u_r errors are correlated, so the larger of the pooled u second moment and half
    the disparity second moment is taken: the model is then not overconfident on either.
    """
    d2 = pixel_stats["disparity_std"] ** 2 + pixel_stats["disparity_mean"] ** 2
    return float(max(pixel_stats["sigma_u2"], d2 / 2))


# ---------------------------------------------------------------------------------------------
# propagation comparison

PROPAGATIONS = ("first_order", "unscented", "monte_carlo")


def propagation_coverage(obs: Observations, method: str, rig, landmarks, *, sigma_u2,
                         sigma_theta2, rng, edges, n_samples: int = 1000,
                         chunk: int = 200) -> dict:
    """Coverage of the position error by the covariances of three propagation methods.

    For every step the estimator runs on (the same measured inputs), the position (x, y)
    covariance is computed by first-order propagation (the estimator's own), the unscented
    transform and Monte Carlo (``n_samples`` draws), each centred on the first-order
    estimate; coverage is the fraction of steps whose position NEES is within the 95 %
    chi-square gate (2 dof), overall and by range; for the two-landmark method also of the
    full pose (3 dof) under ``"pose"``. Returns
    ``{propagation: {"all": frac, "by_range": {label: frac}, "n": {label: count}[, "pose":
    {...}]}}``.
    """
    from localization.propagation import monte_carlo, unscented

    est = estimate(obs, method, rig, landmarks, sigma_u2=sigma_u2, sigma_theta2=sigma_theta2)
    rows, _, fn, args, kwargs = estimator_call(obs, method, rig, landmarks, sigma_u2=sigma_u2,
                                               sigma_theta2=sigma_theta2)
    ax = len(AXES[method])
    covs = {p: np.full((len(rows), ax, ax), np.nan) for p in PROPAGATIONS}
    covs["first_order"] = est.err_cov[rows]
    for a in range(0, len(rows), chunk):
        sl = slice(a, a + chunk)
        cargs = [x if isinstance(x, type(rig)) else x[sl] for x in args]
        ckw = {k: (v[sl] if np.ndim(v) else v) for k, v in kwargs.items()}
        covs["unscented"][sl] = unscented(fn, *cargs, **ckw).cov[:, :ax, :ax]
        covs["monte_carlo"][sl] = monte_carlo(fn, *cargs, rng=rng, n_samples=n_samples,
                                              **ckw).cov[:, :ax, :ax]
    err = est.err[rows]
    ok = est.valid[rows]
    bins = _by_range(est.range[rows], edges)
    labels = range_labels(edges)

    def coverage(q, dof):
        inside = np.where(np.isfinite(q), q <= chi2_gate(dof), False)
        good = ok & np.isfinite(q)

        def frac(m):
            return _nan_to_none(inside[m].mean()) if m.any() else None

        return {"all": frac(good),
                "by_range": {lab: frac(good & (bins == i)) for i, lab in enumerate(labels)},
                "n": {lab: int((good & (bins == i)).sum()) for i, lab in enumerate(labels)}}

    out = {}
    for p, c in covs.items():
        out[p] = coverage(mahalanobis2(err[:, :2], c[:, :2, :2]), 2)
        if ax > 2:  # the full pose, heading included
            out[p]["pose"] = coverage(mahalanobis2(err, c), ax)
    return out


# ---------------------------------------------------------------------------------------------
# the whole experiment

def run_experiment(cfg: ExperimentConfig, workers: int = 1, progress: bool = True,
                   propagation: bool = True, n_mc_samples: int = 1000):
    """Observe every trial, estimate with both methods, track with the EKF, summarise.

    Returns ``(summary, estimates)``: ``summary`` is the JSON-ready dict (``config``,
    ``runs``: ``"{mode}/{method}" -> RUN`` with methods ``single``, ``two`` and ``ekf``
    (:func:`track` on the single method's observations; only when ``sigma_u2`` and
    ``sigma_theta2`` are > 0, as the EKF needs), ``pixel_error``, ``propagation``) and
    ``estimates`` maps the same run names to :class:`Estimates` (for the figures).
    """
    rig = cfg.scene.make_rig()
    lm = cfg.scene.landmark_positions()
    obs = observe_all(cfg, workers=workers, progress=progress)
    runs, ests = {}, {}

    names = [spec.name for spec in cfg.scene.landmarks]
    tracking = cfg.sigma_u2 > 0 and cfg.sigma_theta2 > 0  # the EKF needs R > 0

    def add(name, o, method, sigma_u2):
        if method == "ekf":
            e = track(o, rig, lm, names, sigma_u2=sigma_u2, sigma_theta2=cfg.sigma_theta2,
                      sigma_v=cfg.odometry_sigma_v, sigma_omega=cfg.odometry_sigma_omega,
                      dt=cfg.odometry_dt)
        else:
            e = estimate(o, method, rig, lm, sigma_u2=sigma_u2, sigma_theta2=cfg.sigma_theta2)
        ests[name] = e
        runs[name] = summarise(e, cfg.range_edges)
        runs[name]["sigma_u2"] = float(sigma_u2)

    summary = {"config": {**cfg.to_json(), "n_trials": len(cfg.trials()),
                          "n_steps_total": int(len(obs[cfg.modes[0], "single"].poses)),
                          "workers": int(workers)}, "runs": runs}
    for mode in cfg.modes:
        for method in METHODS:
            add(f"{mode}/{method}", obs[mode, method], method, cfg.sigma_u2)
        if tracking:
            add(f"{mode}/ekf", obs[mode, "single"], "ekf", cfg.sigma_u2)
    if "rendered" in cfg.modes:
        per = {m: pixel_errors(obs["rendered", m], rig, lm) for m in METHODS}
        for m in METHODS:
            runs[f"rendered/{m}"]["pixel_error"] = pixel_error_stats(*per[m], cfg.range_edges)
        pooled = pixel_error_stats(np.concatenate([per[m][0] for m in METHODS]),
                                   np.concatenate([per[m][1] for m in METHODS]),
                                   cfg.range_edges)
        summary["pixel_error"] = pooled
        if pooled["n"] > 0:
            s2 = calibrated_sigma_u2(pooled)
            summary["calibrated_sigma_u2"] = s2
            for m in METHODS:
                add(f"rendered_calibrated/{m}", obs["rendered", m], m, s2)
                runs[f"rendered_calibrated/{m}"]["pixel_error"] = runs[f"rendered/{m}"][
                    "pixel_error"]
            if tracking and s2 > 0:
                add("rendered_calibrated/ekf", obs["rendered", "single"], "ekf", s2)
    if propagation:
        snapshots = [(n, e) for n, e in ests.items() if e.method != "ekf"]
        seeds = np.random.SeedSequence([cfg.seed, 1]).spawn(2 * len(snapshots))
        summary["propagation"] = {}
        for i, (name, e) in enumerate(snapshots):
            if name.startswith("rendered/"):  # same inputs as rendered_calibrated; skip
                continue
            mode = name.split("/")[0]
            o = obs["synthetic" if mode == "synthetic" else "rendered", e.method]
            summary["propagation"][name] = propagation_coverage(
                o, e.method, rig, lm, sigma_u2=runs[name]["sigma_u2"],
                sigma_theta2=cfg.sigma_theta2, rng=np.random.default_rng(seeds[i]),
                edges=cfg.range_edges, n_samples=n_mc_samples)
    return summary, ests
