"""The paper's experiment (Bais et al., Section 3): trials, observation, estimation,
statistics, verdicts, figures and report.

Modules, in the order a run goes through them:

* :mod:`.config`: :class:`ExperimentConfig` (the defaults are the paper's setup);
* :mod:`.keys`: :class:`RunKey` ``(mode, method)``, the typed key of a run;
* :mod:`.pointing`: where the pivoted head looks at each step;
* :mod:`.observation`: every trial observed through the shared sensors of :mod:`sim.sensors`;
* :mod:`.estimation`: the snapshot estimators, and the EKF track through
  :class:`localization.pipeline.LocalizationPipeline`;
* :mod:`.statistics`: errors, coverage, NEES, pixel error, propagation comparison;
* :mod:`.schema`: the shape of ``summary.json`` and its validator;
* :mod:`.verdicts`: the verdicts on the paper's claims, pure functions of the numbers;
* :mod:`.figures`, :mod:`.report`: the figures and ``report.md``;
* :mod:`.run`: :func:`run_experiment`, all of it.

The research on how to judge the criteria (the perfect-pixel-model reference, the seed
studies and their bands) is :mod:`sim.studies`, run only when asked.
"""
from ..trajectories import CATEGORIES
from .config import ExperimentConfig
from .estimation import (Estimates, choose_landmarks, estimate, estimator_call, track,
                         track_active)
from .keys import AXES, METHODS, MODES, RUN_METHODS, RUN_MODES, RunKey
from .observation import Observations, exposure_motion, observe_all, run_trial
from .pointing import landmark_bearings, pan_for_single, pan_for_two, point_head
from .run import run_experiment
from .schema import Summary, validate
from .statistics import (PROPAGATION_COMPARISON, calibrated_sigma_u2, error_stats, grouped_stats,
                         pixel_error_stats, pixel_errors, propagation_coverage, range_labels,
                         summarise)

__all__ = ["CATEGORIES", "ExperimentConfig", "Estimates", "choose_landmarks", "estimate",
           "estimator_call", "track", "track_active", "AXES", "METHODS", "MODES",
           "RUN_METHODS", "RUN_MODES", "RunKey", "Observations", "exposure_motion", "observe_all", "run_trial",
           "landmark_bearings", "pan_for_single", "pan_for_two", "point_head", "run_experiment",
           "Summary", "validate", "PROPAGATION_COMPARISON", "calibrated_sigma_u2", "error_stats",
           "grouped_stats", "pixel_error_stats", "pixel_errors", "propagation_coverage",
           "range_labels", "summarise"]
