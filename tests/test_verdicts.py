"""The report's verdicts, as pure functions of the numbers (no markdown parsing)."""
import pytest
from scipy.stats import norm

from sim.experiment import verdicts as v


def stats(c1, c2, gate=None, dof=2):
    return {"within_1sigma": list(c1), "within_2sigma": list(c2), "nees_within_95": gate,
            "nees_dof": dof}


def test_expected_gaussian_coverage():
    assert v.EXPECTED_1S == pytest.approx(0.6827, abs=1e-4)
    assert v.EXPECTED_2S == pytest.approx(0.9545, abs=1e-4)
    assert v.BAND_1S[0] < v.EXPECTED_1S < v.BAND_1S[1]
    assert v.BAND_2S[0] < v.EXPECTED_2S < v.BAND_2S[1]
    assert norm.cdf(1) > 0.5  # scipy present: the expectations are computed, not typed


@pytest.mark.parametrize("c1, c2, gate, expected", [
    ((0.69, 0.70), (0.95, 0.96), 0.95, "consistent"),
    ((0.95, 0.90), (1.0, 0.995), 0.99, "conservative (bound too loose)"),
    ((0.50, 0.70), (0.85, 0.95), 0.90, "overconfident (errors exceed the bound)"),
    ((0.69, 0.70), (0.95, 0.96), None, "consistent"),
])
def test_coverage_verdict(c1, c2, gate, expected):
    assert v.coverage_verdict(stats(c1, c2, gate)) == expected


def test_coverage_verdict_flags_a_bad_joint_gate_and_no_estimates():
    out = v.coverage_verdict(stats((0.69, 0.70, 0.7), (0.95, 0.96, 0.95), 0.14, dof=3))
    assert out.startswith("per axis consistent") and "3-D NEES" in out and "14 %" in out
    assert v.coverage_verdict(stats((None, None), (None, None))) == "no estimates"
    assert v.coverage_verdict(stats((), ())) == "no estimates"


@pytest.mark.parametrize("measured, expected", [(0.1, "pessimistic"), (0.9, "consistent"),
                                                (2.5, "optimistic")])
def test_pixel_verdict(measured, expected):
    assert expected in v.pixel_verdict(measured, 0.9)


def _bins(rmse_sigma_cov):
    return {"by_range": {f"b{i}": {"estimates": n, "rmse": [r, 0.0], "median_sigma": [s, 0.0],
                                   "within_2sigma": [c, c]}
                         for i, (n, r, s, c) in enumerate(rmse_sigma_cov)}}


def test_range_trend_and_its_verdict():
    grows = _bins([(100, 0.05, 0.05, 0.95), (5, 9.0, 9.0, 0.1), (100, 0.2, 0.2, 0.93)])
    t = v.range_trend(grows)  # the unpopulated middle bin is ignored
    assert t[:2] == ("b0", "b2") and t[2] == pytest.approx(0.05) and t[6] == pytest.approx(0.93)
    assert v.trend_verdict(t) == "agrees"
    lagging = _bins([(100, 0.05, 0.05, 0.95), (100, 0.2, 0.06, 0.7)])
    assert v.trend_verdict(v.range_trend(lagging)) == \
        "error grows, but the uncertainty does not keep up"
    flat = _bins([(100, 0.05, 0.05, 0.95), (100, 0.04, 0.06, 0.95)])
    assert v.trend_verdict(v.range_trend(flat)) == "error does not grow with range"
    assert v.range_trend(_bins([(100, 0.05, 0.05, 0.95)])) is None
    assert v.trend_verdict(None) == "not testable"


def test_small_verdicts():
    assert v.fewer_locations_verdict(100, 60) == "agrees"
    assert v.fewer_locations_verdict(60, 60) == "does not agree"
    assert v.constant_pixel_noise_verdict(0.003, 0.010).startswith("no")
    assert v.constant_pixel_noise_verdict(0.003, 0.004).startswith("yes")


def test_propagation_verdicts():
    assert v.propagation_verdict(0.94, 0.95, synthetic=True) == "agrees"
    assert "linearisation" in v.propagation_verdict(0.80, 0.90, synthetic=False)
    assert "heavier-tailed" in v.propagation_verdict(0.80, 0.81, synthetic=True)
    assert "input noise model" in v.propagation_verdict(0.80, 0.81, synthetic=False)
    assert v.pose_propagation_verdict(0.95, 0.95) == "agrees"
    assert "near-singular" in v.pose_propagation_verdict(0.14, 0.90)
    assert v.pose_propagation_verdict(0.14, 0.16) == "no, and sampling does not fix it"
    assert v.pose_propagation_verdict(None, None) == "no, and sampling does not fix it"
