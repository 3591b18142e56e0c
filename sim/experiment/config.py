"""What defines a run of the paper's experiment: :class:`ExperimentConfig`."""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from localization.constants import (BORDER_MARGIN_PX, ODOMETRY_SIGMA_OMEGA, ODOMETRY_SIGMA_V,
                                    SIGMA_THETA2_FIG3, SIGMA_U2_PAPER, rad2_to_deg2)
from localization.geometry import wrap_angle

from ..config import SceneConfig
from ..trajectories import Trial, paper_trials
from .keys import METHODS, MODES


#: The closest a trial moved by ``ExperimentConfig.trial_jitter`` may bring the robot's
#: centre to a landmark's (m): the chassis' half-diagonal (0.05 m) and a landmark's radius
#: (0.025 m) with a margin. The paper's trials keep 0.25 m.
MIN_LANDMARK_CLEARANCE = 0.1


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that defines a run; the defaults are the paper's setup.

    Attributes:
        sigma_u2: pixel variance the estimators assume and (synthetic) add (px^2).
        sigma_theta2: heading variance (rad^2); default (3.5 deg)^2 = 12.25 deg^2 (Fig. 3).
            The paper's text says pi/20 (:data:`localization.constants.SIGMA_THETA2_TEXT`).
        seed: root seed.
        trials_scale: ``paper_trials(scale)`` (fewer trials and steps when < 1).
        n_steps: steps per trial, overriding the scaled count (None: scaled 100).
        modes: observation modes to run (``synthetic``, ``rendered``).
        range_edges: range-bin edges (m) of the by-range statistics.
        border_margin_px: the synthetic sensor's visibility rule
            (:func:`localization.visibility.visible`).
        fov_margin_deg: head pointing keeps landmarks this far inside the field of view.
        odometry_dt: seconds between a trial's steps (for the odometry's velocities and the
            motion during a rendered exposure).
        odometry_sigma_v: odometry error (m/s) on each robot-frame velocity ``v_x``, ``v_y``.
        odometry_sigma_omega: odometry error (rad/s) on the turn rate.
        max_pan_rate: the head follows its target at up to this rate (rad/s) during a
            rendered exposure; a faster change of pan between steps is a slew that ends
            before the picture is taken.
        active: also run ``<mode>/ekf_active`` (synthetic and rendered modes): the EKF with
            the head pointed by ``localization.active.best_pan`` on the robot's own track
            (:func:`sim.experiment.estimation.track_active`), when the EKF runs at all.
        scene: the SceneConfig of the rig and (rendered) scene; its ``camera`` renders the
            ``rendered`` runs.
        extra_cameras: more cameras (:class:`sim.camera.CameraModel` or preset names) whose
            rendered runs, pixel error and recall the camera study adds
            (``rendered[<camera>]/<method>``).
        lighting_randomization: None (the scene's lighting throughout) or a
            ``sim.lighting.LightingRandomization``: each rendered trial and each world-study
            view draws its own hall lighting from it.
        seed_study: root seeds of the synthetic EKF seed study (:mod:`sim.studies.seeds`: the
            per-category NEES gate coverage for seeds ``seed .. seed + seed_study - 1``, to
            tell a one-seed fluctuation from a bias); 0: none. Needs the synthetic mode. Run
            by :func:`sim.studies.run_studies` only, not by ``run_experiment``.
        world_views: views per world of the world study (:mod:`.worlds`: the vision's recall,
            precision and coverage in the plain world and in ``scene.world``); 0: none.
        trial_jitter: ``(dx m, dy m, dtheta rad)``: each trial moved by its own offset, uniform
            within ``+-trial_jitter``, drawn from the root seed (stream ``SeedSequence([seed,
            3])``), so that each seed sees its own set of views (a view's systematic pixel
            error is fixed for the view: with the paper's trials every seed repeats it). Zero
            (the default): the paper's trials as they are.
        detect: the rendered mode's landmark detector: None (the scene's own), a user's
            callable or its ``"package.module:function"`` (:mod:`sim.detectors`; a string
            pickles into the workers, a callable must be picklable for ``workers > 1``).
        calibration: None (the robot knows its true camera) or the path of a ``rig.json``
            (``stereo-soccer calibrate``): the scene renders and the synthetic sensor
            projects with the true camera, while the detector, the estimators and the EKF of
            every mode use the estimated rig (:meth:`estimator_rig`); the synthetic seed
            study keeps the true rig.
    """

    sigma_u2: float = SIGMA_U2_PAPER
    sigma_theta2: float = SIGMA_THETA2_FIG3
    seed: int = 0
    trials_scale: float = 1.0
    n_steps: int | None = None
    modes: tuple[str, ...] = MODES
    range_edges: tuple[float, ...] = (0.0, 1.0, 1.5, 2.0, 2.5, math.inf)
    border_margin_px: float = BORDER_MARGIN_PX
    fov_margin_deg: float = 5.0
    odometry_dt: float = 0.1
    odometry_sigma_v: float = ODOMETRY_SIGMA_V
    odometry_sigma_omega: float = ODOMETRY_SIGMA_OMEGA
    max_pan_rate: float = 1.5
    active: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)
    extra_cameras: tuple = ()
    lighting_randomization: object = None
    world_views: int = 0
    seed_study: int = 0
    trial_jitter: tuple = (0.0, 0.0, 0.0)
    detect: object = None
    calibration: str | None = None

    def __post_init__(self):
        from ..detectors import load_detector

        load_detector(self.detect)  # ValueError now for a detector that names nothing
        for name in ("sigma_u2", "sigma_theta2", "odometry_sigma_v", "odometry_sigma_omega",
                     "border_margin_px", "max_pan_rate"):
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
        if isinstance(self.world_views, bool) or not isinstance(self.world_views, (int, np.integer)) \
                or self.world_views < 0:
            raise ValueError(f"ExperimentConfig.world_views must be an integer >= 0, got "
                             f"{self.world_views!r}")
        if isinstance(self.seed_study, bool) or not isinstance(self.seed_study, (int, np.integer)) \
                or self.seed_study < 0:
            raise ValueError(f"ExperimentConfig.seed_study must be an integer >= 0, got "
                             f"{self.seed_study!r}")
        if self.lighting_randomization is not None \
                and not hasattr(self.lighting_randomization, "sample"):
            raise ValueError("ExperimentConfig.lighting_randomization must be None or a "
                             "LightingRandomization (with sample(rng)), got "
                             f"{type(self.lighting_randomization).__name__}")
        if not isinstance(self.active, (bool, np.bool_)):
            raise ValueError(f"ExperimentConfig.active must be a bool, got {self.active!r}")
        if not isinstance(self.scene, SceneConfig):
            raise ValueError(f"ExperimentConfig.scene must be a SceneConfig, got "
                             f"{type(self.scene).__name__}")
        # Names become models (SceneConfig resolves and checks them, with its message).
        cams = tuple(replace(self.scene, camera=c).camera for c in self.extra_cameras)
        names = [self.scene.camera.name] + [c.name for c in cams]
        if len(set(names)) != len(names):
            raise ValueError(f"ExperimentConfig: every camera must have its own name, got "
                             f"{names} (the scene's camera first)")
        object.__setattr__(self, "extra_cameras", cams)
        try:
            jitter = tuple(float(v) for v in self.trial_jitter)
        except (TypeError, ValueError):
            jitter = ()
        if len(jitter) != 3 or not all(math.isfinite(v) and v >= 0 for v in jitter):
            raise ValueError(f"ExperimentConfig.trial_jitter must be 3 finite numbers >= 0 "
                             f"(dx m, dy m, dtheta rad), got {self.trial_jitter!r}")
        object.__setattr__(self, "trial_jitter", jitter)
        if self.calibration is not None:
            if not isinstance(self.calibration, (str, os.PathLike)):
                raise ValueError(f"ExperimentConfig.calibration must be None or the path of a "
                                 f"rig.json, got {type(self.calibration).__name__}")
            object.__setattr__(self, "calibration", os.fspath(self.calibration))
            self.estimator_rig()  # a missing or malformed file fails here, with its name

    def estimator_rig(self):
        """The :class:`localization.StereoRig` the robot's detector and estimators use: the
        scene's (true) rig, or with :attr:`calibration` the one it estimated
        (:meth:`localization.StereoRig.with_calibration`)."""
        rig = self.scene.make_rig()
        return rig if self.calibration is None else rig.with_calibration(self.calibration)

    @property
    def tracking(self) -> bool:
        """Whether the EKF runs (it needs R > 0)."""
        return self.sigma_u2 > 0 and self.sigma_theta2 > 0

    def trials(self) -> list[Trial]:
        """The paper's trials (:func:`sim.trajectories.paper_trials`), each moved by its
        ``trial_jitter`` offset. Raises ValueError where an offset brings the robot within
        :data:`MIN_LANDMARK_CLEARANCE` of a landmark."""
        trials = paper_trials(self.trials_scale, self.n_steps)
        if not any(self.trial_jitter):
            return trials
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 3]))
        offsets = rng.uniform(-1.0, 1.0, (len(trials), 3)) * np.asarray(self.trial_jitter)
        landmarks = self.scene.landmark_positions()[:, :2]
        moved = []
        for trial, off in zip(trials, offsets):
            poses = np.asarray(trial.poses, dtype=float) + off
            poses[:, 2] = wrap_angle(poses[:, 2])
            gap = np.hypot(*(poses[:, None, :2] - landmarks[None]).transpose(2, 0, 1)).min()
            if gap < MIN_LANDMARK_CLEARANCE:
                raise ValueError(f"ExperimentConfig.trial_jitter {self.trial_jitter} moves trial "
                                 f"{trial.name!r} (seed {self.seed}) to {gap:.2f} m of a "
                                 f"landmark (< {MIN_LANDMARK_CLEARANCE} m): use a smaller jitter")
            moved.append(replace(trial, poses=poses))
        return moved

    def to_json(self) -> dict:
        """The config as it is written into ``summary.json`` (``config``)."""
        d = asdict(replace(self, detect=None))  # asdict would deep-copy a callable
        d["scene"] = {k: v for k, v in d["scene"].items() if k != "landmarks"}
        d["landmarks"] = {lm.name: list(lm.position) for lm in self.scene.landmarks}
        d["sigma_theta2_deg2"] = rad2_to_deg2(self.sigma_theta2)
        d["range_edges"] = [v if math.isfinite(v) else None for v in self.range_edges]
        d["modes"] = list(self.modes)
        d["extra_cameras"] = [c.name for c in self.extra_cameras]
        d["methods"] = list(METHODS)
        from ..detectors import detector_name
        d["detect"] = detector_name(self.detect)  # a callable is written as module:name
        return json.loads(json.dumps(d, allow_nan=False))  # JSON types only (tuples -> lists)
