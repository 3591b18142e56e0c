"""Verdicts on the paper's claims: pure functions of the summary's numbers.

Each returns the words the report prints; :mod:`.report` only lays them out. The bands say
how far a measured coverage may stray from a consistent Gaussian's and still count as
consistent (the sampling spread of a few hundred correlated steps is a few per cent).
"""
from __future__ import annotations

import math

from scipy.stats import norm

#: Expected coverage of a consistent Gaussian estimate within 1 sigma and 2 sigma (1-D).
EXPECTED_1S, EXPECTED_2S = 2 * norm.cdf(1.0) - 1, 2 * norm.cdf(2.0) - 1
#: A per-axis coverage inside these bands counts as consistent.
BAND_1S, BAND_2S = (0.60, 0.77), (0.90, 0.99)
#: Estimates a range bin needs to enter a verdict.
MIN_BIN = 20
#: A joint NEES inside its 95 % gate for fewer estimates than this fails the joint check.
MIN_GATE_COVERAGE = 0.85
#: A propagation with at least this gate coverage in the farthest bin "suffices".
GOOD_GATE_COVERAGE = 0.9


def coverage_verdict(stats: dict) -> str:
    """Verdict on the marginal (per-axis) coverage and on the joint NEES gate of one
    :class:`~sim.experiment.schema.Stats`."""
    c1, c2 = stats["within_1sigma"], stats["within_2sigma"]
    if not c1 or any(v is None for v in c1 + c2):
        return "no estimates"
    if all(BAND_1S[0] <= a <= BAND_1S[1] for a in c1) and all(BAND_2S[0] <= b <= BAND_2S[1]
                                                              for b in c2):
        marg = "consistent"
    elif all(a >= BAND_1S[0] for a in c1) and all(b >= BAND_2S[0] for b in c2):
        marg = "conservative (bound too loose)"
    else:
        marg = "overconfident (errors exceed the bound)"
    gate = stats.get("nees_within_95")
    if gate is not None and gate < MIN_GATE_COVERAGE:
        return (f"per axis {marg}; but the joint {stats['nees_dof']}-D NEES is inside its 95 % "
                f"gate for only {100 * gate:.0f} % of estimates (the joint covariance is "
                "overconfident in some direction)")
    return marg


def pixel_verdict(measured: float, assumed: float) -> str:
    """Is the assumed pixel variance right (within a factor of 2) for the measured one?"""
    if measured < assumed / 2:
        return f"{assumed} px² is pessimistic for this pipeline"
    if measured > assumed * 2:
        return f"{assumed} px² is optimistic for this pipeline"
    return f"consistent with {assumed} px²"


def populated_bins(by_range: dict) -> list[str]:
    """Range bins with at least :data:`MIN_BIN` estimates."""
    return [b for b, s in by_range.items() if s["estimates"] >= MIN_BIN]


def range_trend(stats: dict):
    """``(near_bin, far_bin, rmse_near, rmse_far, sigma_near, sigma_far, worst_2sigma)``
    over the populated range bins (position: hypot of x and y), or None."""
    bins = populated_bins(stats["by_range"])
    if len(bins) < 2:
        return None
    br = stats["by_range"]
    near, far = bins[0], bins[-1]

    def pos(b, key):
        return math.hypot(*br[b][key][:2])

    worst = min(min(br[b]["within_2sigma"][:2]) for b in bins)
    return (near, far, pos(near, "rmse"), pos(far, "rmse"), pos(near, "median_sigma"),
            pos(far, "median_sigma"), worst)


def trend_verdict(trend) -> str:
    """Verdict on "the error grows with distance and is captured by the uncertainty" for a
    :func:`range_trend` (None: not testable)."""
    if trend is None:
        return "not testable"
    _, _, e0, e1, s0, s1, worst = trend
    grows = e1 > e0
    captured = s1 > s0 and worst >= BAND_2S[0]
    if grows and captured:
        return "agrees"
    return "error grows, but the uncertainty does not keep up" if grows else \
        "error does not grow with range"


def fewer_locations_verdict(n_single: int, n_two: int) -> str:
    """Verdict on "two landmarks give estimates at fewer locations" (Fig. 4)."""
    return "agrees" if n_two < n_single else "does not agree"


def constant_pixel_noise_verdict(near_sigma_u2: float, far_sigma_u2: float) -> str:
    """Verdict on "one constant sigma_u2 fits every pixel" from the nearest and farthest
    populated range bins' measured sigma_u2."""
    if far_sigma_u2 > 1.5 * near_sigma_u2:
        return "no: the pixel error grows with range (smaller blobs)"
    return "yes: roughly constant"


def propagation_verdict(first_order: float, monte_carlo: float, synthetic: bool) -> str:
    """Verdict on "first-order propagation suffices" from the 95 % gate coverage of the
    position at the farthest populated range, by first order and by Monte Carlo."""
    if first_order >= GOOD_GATE_COVERAGE:
        return "agrees"
    if monte_carlo - first_order > 0.03:
        return "the linearisation under-covers at range (Monte Carlo does better)"
    if synthetic:  # the input noise is exactly the assumed one
        return ("all three propagations under-cover alike: the error is heavier-tailed than "
                "any Gaussian covariance centred on the estimate")
    return ("all three propagations under-cover alike: the input noise model, not the "
            "linearisation, is off")


def pose_propagation_verdict(first_order, monte_carlo) -> str:
    """The same for the full pose (x, y, theta) of the two-landmark method."""
    if first_order is not None and first_order >= GOOD_GATE_COVERAGE:
        return "agrees"
    if monte_carlo is not None and first_order is not None and monte_carlo - first_order > 0.05:
        return ("no: the first-order 3x3 covariance is near-singular (θ follows from the "
                "position to first order); the curvature the sampling methods see breaks it")
    return "no, and sampling does not fix it"
