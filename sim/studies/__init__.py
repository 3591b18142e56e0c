"""Research on how to judge the experiment's criteria, off the default reproduction's path.

* :mod:`.reference`: what a perfect pixel-noise model would score at the experiment's own
  views (:func:`perfect_model_reference`; ``stereo-soccer reproduce --reference``);
* :mod:`.seeds`: how the consistency figures vary over root seeds
  (:func:`synthetic_seed_study`, ``stereo-soccer reproduce --seed-study N``;
  :func:`rendered_seed_study`, ``stereo-soccer seed-study``);
* :mod:`.bands`: the coverage bands those studies mark figures against.

:func:`run_studies` adds the asked-for studies to a summary of
:func:`sim.experiment.run_experiment`, :func:`report_sections` gives their report sections
(for :func:`sim.experiment.report.write_outputs`). The default reproduction runs neither.
"""
from __future__ import annotations

from .bands import BANDS
from .reference import (REFERENCE_DRAWS, correlated_normals, perfect_model_reference,
                        reference_coverage, reference_pixels, reference_section)
from .seeds import (RENDERED_SNAPSHOTS, RENDERED_TRACKS, pool_reference,
                    rendered_seed_study, rendered_seed_study_markdown, seed_study_section,
                    synthetic_seed_study)


def run_studies(cfg, summary: dict, ests: dict, *, reference: bool = False,
                progress: bool = True) -> dict:
    """Add the asked-for criteria studies to ``summary`` (in place; returned too).

    Args:
        cfg: the :class:`sim.experiment.ExperimentConfig` the summary was run with.
        summary, ests: what :func:`sim.experiment.run_experiment` returned for ``cfg``.
        reference: add ``summary["reference"]`` (:func:`perfect_model_reference`; needs the
            rendered_modelled runs, else nothing is added).

    ``cfg.seed_study`` = N > 0 adds ``summary["seed_study"]``, the synthetic ekf for root seeds
    ``cfg.seed .. cfg.seed + N - 1`` (:func:`synthetic_seed_study`, seeds as strings; needs
    the synthetic mode and tracking).
    """
    if cfg.seed_study and cfg.tracking and "synthetic" in cfg.modes:
        study = synthetic_seed_study(cfg, range(cfg.seed, cfg.seed + cfg.seed_study),
                                     progress=progress)
        study["per_seed"] = {str(k): v for k, v in study["per_seed"].items()}  # JSON keys
        summary["seed_study"] = study
    if reference:
        ref = perfect_model_reference(cfg, ests)
        if ref:
            summary["reference"] = ref
    return summary


def report_sections(summary: dict) -> list:
    """The report sections of the studies ``summary`` holds (callables ``f(summary) ->
    list[str]``, for ``write_outputs(..., sections=)``)."""
    return [f for key, f in (("reference", reference_section),
                             ("seed_study", seed_study_section)) if summary.get(key)]


__all__ = ["BANDS", "REFERENCE_DRAWS", "RENDERED_SNAPSHOTS", "RENDERED_TRACKS",
           "correlated_normals", "perfect_model_reference", "pool_reference",
           "reference_coverage", "reference_pixels", "reference_section", "rendered_seed_study",
           "rendered_seed_study_markdown", "report_sections", "run_studies",
           "seed_study_section", "synthetic_seed_study"]
