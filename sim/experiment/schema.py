"""The schema of ``summary.json``, written down once, and a validator for it.

:class:`Summary` is what :func:`sim.experiment.run_experiment` returns and
``scripts/reproduce_paper.py`` writes; :func:`validate` checks a loaded file (or the dict)
against it, key by key and type by type, and says where it differs. Runs are keyed by
``str(RunKey)`` (``"synthetic/single"``, ...). Floats that are not finite are written as
``null`` (valid JSON), so most numbers are ``float | None``.
"""
from __future__ import annotations

import types
import typing
from typing import Any, TypedDict, Union

Num = Union[float, None]


class Stats(TypedDict):
    """Error statistics of one group of steps on a run's axes (``k = nees_dof`` of them)."""

    steps: int
    estimates: int
    nees_dof: int
    within_1sigma: list[Num]
    within_2sigma: list[Num]
    median_nees: Num
    mean_nees: Num
    nees_within_95: Num
    rmse: list[Num]
    median_abs_error: list[Num]
    median_sigma: list[Num]


class PoseStats(Stats, total=False):
    """Two-landmark and EKF runs (3 axes) also report the position-only NEES."""

    median_nees_xy: Num
    nees_xy_within_95: Num


class GroupStats(PoseStats):
    """:class:`Stats` with the same statistics per range bin (label -> stats)."""

    by_range: dict[str, PoseStats]


class PixelErrorBin(TypedDict, total=False):
    """Pixel error of one range bin (only ``n`` and ``sigma_u2`` when it is empty)."""

    n: int
    sigma_u2: Num
    mean: list[Num]
    std: list[Num]
    rms: list[Num]
    var_u_about_mean: Num
    disparity_mean: Num
    disparity_std: Num
    corr_ul_ur: Num
    max_abs_u: Num


class PixelError(PixelErrorBin, total=False):
    """Detected minus true ``[u_l, v_l, u_r, v_r]``: overall and per range bin."""

    columns: list[str]
    by_range: dict[str, PixelErrorBin]


class _RunRequired(TypedDict):
    axes: list[str]
    all: GroupStats
    categories: dict[str, GroupStats]
    sigma_u2: Num  # None: each detection's own covariance (rendered_modelled)


class Run(_RunRequired, total=False):
    """One run (``<mode>/<method>``); rendered runs carry their pixel error, EKF runs the
    lag-1 pixel-error correlation their pixel noise is inflated for and its decay past lag 1
    (None: AR(1); :func:`.statistics.pixel_error_decay`), how many steps their
    trials take to bring the NEES inside its gate (:func:`.statistics.steps_to_gate`) and
    their trials' heading draws (:func:`.statistics.heading_draws`)."""

    pixel_error: PixelError
    pixel_corr: float
    pixel_decay: Num
    steps_to_gate: dict[str, Num]
    heading_draws: dict[str, Any]


class _CoverageRequired(TypedDict):
    all: Num
    by_range: dict[str, Num]
    n: dict[str, int]


class Coverage(_CoverageRequired, total=False):
    """Fraction of estimates inside the 95 % chi-square gate, overall and per range bin
    (``n``: estimates per bin); two-landmark runs add the full pose under ``pose``."""

    pose: _CoverageRequired


class RecallBin(TypedDict):
    """Landmarks visible by the visibility rule, and how many of them were detected."""

    visible: int
    detected: int
    recall: Num


class Recall(RecallBin):
    """Detection recall overall, within ``max_range`` m and per range bin."""

    recall_within: Num
    max_range: float
    by_range: dict[str, RecallBin]


class CameraStudy(TypedDict):
    """What one camera's pixels are worth: pixel error, recall, calibrated sigma_u2."""

    pixel_error: PixelError
    recall: Recall
    calibrated_sigma_u2: Num


class Config(TypedDict, total=False):
    """The :class:`~sim.experiment.config.ExperimentConfig` as written (plus run facts)."""

    sigma_u2: float
    sigma_theta2: float
    sigma_theta2_deg2: float
    seed: int
    trials_scale: float
    n_steps: int | None
    modes: list[str]
    methods: list[str]
    extra_cameras: list[str]
    range_edges: list[Num]
    border_margin_px: float
    fov_margin_deg: float
    odometry_dt: float
    odometry_sigma_v: float
    odometry_sigma_omega: float
    max_pan_rate: float
    active: bool
    scene: dict[str, Any]
    landmarks: dict[str, list[float]]
    n_trials: int
    n_steps_total: int
    workers: int
    lighting_randomization: dict[str, Any] | None
    world_views: int
    seed_study: int
    trial_jitter: list[float]
    detect: str
    calibration: str | None


class _SummaryRequired(TypedDict):
    config: Config
    runs: dict[str, Run]


class Summary(_SummaryRequired, total=False):
    """The whole ``summary.json``."""

    pixel_error: PixelError
    calibrated_sigma_u2: float
    cameras: dict[str, CameraStudy]
    propagation: dict[str, dict[str, Coverage]]
    wall_time_s: float
    worlds: dict[str, dict[str, Any]]
    seed_study: dict[str, Any]
    reference: dict[str, dict[str, Any]]
    true_rig_runs: dict[str, Run]


def validate(value, schema=Summary, where: str = "summary") -> None:
    """Raise ValueError (saying where) unless ``value`` has the shape ``schema`` declares:
    every required key of a TypedDict present, no undeclared key, every value of its type
    (an int passes for a float, a bool for neither)."""
    origin = typing.get_origin(schema)
    if schema is Any:
        return
    if origin in (Union, types.UnionType):
        errors = []
        for option in typing.get_args(schema):
            try:
                return validate(value, option, where)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(f"{where}: {value!r:.60} matches none of {schema}")
    if schema is type(None):
        if value is not None:
            raise ValueError(f"{where}: expected null, got {type(value).__name__}")
        return
    if typing.is_typeddict(schema):
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected an object, got {type(value).__name__}")
        hints = typing.get_type_hints(schema)
        missing = schema.__required_keys__ - set(value)
        if missing:
            raise ValueError(f"{where}: missing keys {sorted(missing)}")
        extra = set(value) - set(hints)
        if extra:
            raise ValueError(f"{where}: undeclared keys {sorted(extra)} (declare them in "
                             "sim.experiment.schema)")
        for key, v in value.items():
            validate(v, hints[key], f"{where}.{key}")
        return
    if origin is list:
        if not isinstance(value, list):
            raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
        (item,) = typing.get_args(schema)
        for i, v in enumerate(value):
            validate(v, item, f"{where}[{i}]")
        return
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected an object, got {type(value).__name__}")
        key_t, val_t = typing.get_args(schema)
        for k, v in value.items():
            validate(k, key_t, f"{where} key")
            validate(v, val_t, f"{where}[{k!r}]")
        return
    ok = {float: (int, float), int: (int,), str: (str,), bool: (bool,)}.get(schema)
    if ok is None:
        raise TypeError(f"schema type {schema!r} is not supported by validate()")
    if isinstance(value, bool) and schema is not bool or not isinstance(value, ok):
        raise ValueError(f"{where}: expected {schema.__name__}, got {type(value).__name__}")
