"""Run keys: which observation mode and which localization method a run is.

``summary.json`` keys its runs by ``str(RunKey)``, ``"<mode>/<method>"`` (e.g.
``"synthetic/single"``, ``"rendered_calibrated/ekf"``); code keys them by :class:`RunKey`.
"""
from __future__ import annotations

from typing import NamedTuple

from localization.globalfix import LANDMARK_METHODS

#: Observation modes an experiment runs (``rendered`` also gives ``rendered_calibrated``).
MODES = ("synthetic", "rendered")
#: Every mode a run can have: ``rendered_calibrated`` re-runs the estimators on the rendered
#: detections with sigma_u2 calibrated from their measured pixel error, ``rendered_modelled``
#: with each detection's own pixel covariance (the vision's noise model).
RUN_MODES = ("synthetic", "rendered", "rendered_calibrated", "rendered_modelled")
#: Snapshot localization methods (the paper's): one landmark + heading, two landmarks.
METHODS = LANDMARK_METHODS
#: Every method a run can have: ``ekf`` tracks on the single method's observations;
#: ``ekf_active`` tracks with the head pointed by ``best_pan`` on the track (its own
#: pixels, the single run's poses, heading and odometry).
RUN_METHODS = METHODS + ("ekf", "ekf_active")
#: The estimated axes of each method (the single method's heading is the measured one).
AXES = {"single": ("x", "y"), "two": ("x", "y", "theta"), "ekf": ("x", "y", "theta"),
        "ekf_active": ("x", "y", "theta")}


class RunKey(NamedTuple):
    """``(mode, method[, camera])`` of one run; ``str(key)`` is its name in ``summary.json``.

    ``camera`` names an extra camera of a camera study (``ExperimentConfig.extra_cameras``):
    ``"rendered[low_light]/single"``; it is empty for the scene's own camera, whose runs keep
    the plain names (``"rendered/single"``).
    """

    mode: str
    method: str
    camera: str = ""

    def __str__(self) -> str:
        cam = f"[{self.camera}]" if self.camera else ""
        return f"{self.mode}{cam}/{self.method}"

    @property
    def axes(self) -> tuple[str, ...]:
        return AXES[self.method]

    @property
    def observed_mode(self) -> str:
        """The mode whose observations the run used (calibrated and modelled runs re-use
        the rendered ones)."""
        return "synthetic" if self.mode == "synthetic" else "rendered"

    @property
    def observed_method(self) -> str:
        """The method whose observations the run used (the EKF runs re-use the single one's;
        ``ekf_active`` takes only its poses, heading and odometry)."""
        return "single" if self.method in ("ekf", "ekf_active") else self.method

    @classmethod
    def parse(cls, name: str) -> "RunKey":
        """The key of a run name ``"<mode>[<camera>]/<method>"`` (camera optional);
        ValueError for anything else."""
        head, sep, method = str(name).partition("/")
        mode, bracket, camera = head.partition("[")
        ok_camera = not bracket or (camera.endswith("]") and len(camera) > 1
                                    and "[" not in camera and mode != "synthetic")
        if not sep or mode not in RUN_MODES or method not in RUN_METHODS or not ok_camera:
            raise ValueError(f"run name must be '<mode>[<camera>]/<method>' with mode in "
                             f"{RUN_MODES} and method in {RUN_METHODS}, got {name!r}")
        return cls(mode, method, camera[:-1] if bracket else "")
