"""Run keys: which observation mode and which localization method a run is.

``summary.json`` keys its runs by ``str(RunKey)``, ``"<mode>/<method>"`` (e.g.
``"synthetic/single"``, ``"rendered_calibrated/ekf"``); code keys them by :class:`RunKey`.
"""
from __future__ import annotations

from typing import NamedTuple

#: Observation modes an experiment runs (``rendered`` also gives ``rendered_calibrated``).
MODES = ("synthetic", "rendered")
#: Every mode a run can have: ``rendered_calibrated`` re-runs the estimators on the rendered
#: detections with sigma_u2 calibrated from their measured pixel error.
RUN_MODES = ("synthetic", "rendered", "rendered_calibrated")
#: Snapshot localization methods (the paper's): one landmark + heading, two landmarks.
METHODS = ("single", "two")
#: Every method a run can have: ``ekf`` tracks on the single method's observations;
#: ``ekf_active`` tracks with the head pointed by ``best_pan`` on the track (its own
#: pixels, the single run's poses, heading and odometry).
RUN_METHODS = METHODS + ("ekf", "ekf_active")
#: The estimated axes of each method (the single method's heading is the measured one).
AXES = {"single": ("x", "y"), "two": ("x", "y", "theta"), "ekf": ("x", "y", "theta"),
        "ekf_active": ("x", "y", "theta")}


class RunKey(NamedTuple):
    """``(mode, method)`` of one run; ``str(key)`` is its name in ``summary.json``."""

    mode: str
    method: str

    def __str__(self) -> str:
        return f"{self.mode}/{self.method}"

    @property
    def axes(self) -> tuple[str, ...]:
        return AXES[self.method]

    @property
    def observed_mode(self) -> str:
        """The mode whose observations the run used (calibrated runs re-use rendered ones)."""
        return "rendered" if self.mode == "rendered_calibrated" else self.mode

    @property
    def observed_method(self) -> str:
        """The method whose observations the run used (the EKF runs re-use the single one's;
        ``ekf_active`` takes only its poses, heading and odometry)."""
        return "single" if self.method in ("ekf", "ekf_active") else self.method

    @classmethod
    def parse(cls, name: str) -> "RunKey":
        """The key of a run name ``"<mode>/<method>"``; ValueError for anything else."""
        mode, sep, method = str(name).partition("/")
        if not sep or mode not in RUN_MODES or method not in RUN_METHODS:
            raise ValueError(f"run name must be '<mode>/<method>' with mode in {RUN_MODES} and "
                             f"method in {RUN_METHODS}, got {name!r}")
        return cls(mode, method)
