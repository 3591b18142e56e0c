import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.config import SceneConfig
from localization import average_nees_band
from sim.experiment import (CATEGORIES, ExperimentConfig, RunKey, calibrated_sigma_u2,
                            choose_landmarks, error_stats, observe_all, pan_for_single,
                            pan_for_two, run_experiment, track_active, validate)

K = RunKey.parse

ROOT = Path(__file__).resolve().parents[1]
STATS_KEYS = {"steps", "estimates", "within_1sigma", "within_2sigma", "median_nees", "mean_nees",
              "nees_dof", "rmse", "median_abs_error", "by_range"}


def _check_stats(s, k, nested=True):
    assert STATS_KEYS - ({"by_range"} if not nested else set()) <= set(s)
    assert s["nees_dof"] == k
    for key in ("within_1sigma", "within_2sigma", "rmse", "median_abs_error"):
        assert len(s[key]) == k
    if nested:
        assert sum(b["steps"] for b in s["by_range"].values()) <= s["steps"]
        for b in s["by_range"].values():
            _check_stats(b, k, nested=False)


def _check_run(run, k):
    _check_stats(run["all"], k)
    assert set(run["categories"]) == set(CATEGORIES)
    for c in run["categories"].values():
        _check_stats(c, k)
    assert sum(c["steps"] for c in run["categories"].values()) == run["all"]["steps"]


@pytest.fixture(scope="module")
def synthetic_full():
    """The paper's full trial set in synthetic mode (cheap: vectorised projections)."""
    return run_experiment(ExperimentConfig(modes=("synthetic",)), progress=False,
                          propagation=False)


def test_synthetic_summary_shape_and_consistency(synthetic_full):
    summary, _ = synthetic_full
    json.dumps(summary, allow_nan=False)
    runs = summary["runs"]
    assert set(runs) == {"synthetic/single", "synthetic/two", "synthetic/ekf",
                         "synthetic/ekf_active"}
    _check_run(runs["synthetic/single"], 2)
    _check_run(runs["synthetic/two"], 3)
    _check_run(runs["synthetic/ekf"], 3)
    _check_run(runs["synthetic/ekf_active"], 3)
    single = runs["synthetic/single"]
    assert single["all"]["steps"] == 2500
    # Exact projections + the noise the estimator assumes: at short range the first-order
    # covariance is right, so the 1-D coverage is ~68 % / ~95 % and the NEES ~ chi2(2).
    near = single["all"]["by_range"]["0.0-1.0"]
    assert near["estimates"] > 500
    for c1, c2 in zip(near["within_1sigma"], near["within_2sigma"]):
        assert 0.63 <= c1 <= 0.74
        assert 0.92 <= c2 <= 0.98
    assert 1.1 <= near["median_nees"] <= 1.7  # chi2(2) median 1.386
    # error grows with range, and so does the predicted sigma
    far = single["all"]["by_range"]["1.5-2.0"]
    assert math.hypot(*far["rmse"]) > 2 * math.hypot(*near["rmse"])
    assert math.hypot(*far["median_sigma"]) > 2 * math.hypot(*near["median_sigma"])
    # the two-landmark method needs both landmarks in view: fewer estimates (paper, Fig. 4)
    assert 0 < runs["synthetic/two"]["all"]["estimates"] < single["all"]["estimates"]


def _pos_rmse(stats):
    return math.hypot(*stats["rmse"][:2])


def _check_track_available(est, single):
    """The EKF has an estimate at every step from its trial's first valid global fix on,
    wherever the single fix is missing too; returns how many steps it covered that way."""
    o = est.obs
    covered = 0
    for t in np.unique(o.trial):
        m = np.flatnonzero(o.trial == t)
        first = m[np.argmax(single.valid[m])]
        assert single.valid[m].any()
        assert est.valid[first:m[-1] + 1].all() and not est.valid[m[0]:first].any()
        covered += int((~single.valid[first:m[-1] + 1]).sum())
    return covered


def test_synthetic_ekf_tracks_at_least_twice_as_well_as_the_single_fixes(synthetic_full):
    summary, ests = synthetic_full
    runs = summary["runs"]
    ekf, single = runs["synthetic/ekf"], runs["synthetic/single"]
    assert ekf["axes"] == ["x", "y", "theta"] and ekf["sigma_u2"] == 0.9
    _check_track_available(ests[K("synthetic/ekf")], ests[K("synthetic/single")])
    assert ekf["all"]["estimates"] >= single["all"]["estimates"]
    for cat in ("all",) + CATEGORIES:
        a = ekf["all"] if cat == "all" else ekf["categories"][cat]
        b = single["all"] if cat == "all" else single["categories"][cat]
        print(f"{cat}: EKF {_pos_rmse(a):.3f} m, single {_pos_rmse(b):.3f} m, EKF median "
              f"NEES {a['median_nees']:.2f}, in 95 % gate {a['nees_within_95']:.2f}")
        assert _pos_rmse(a) <= 0.5 * _pos_rmse(b), cat
    # Consistency of the track's 3-D pose covariance: chi2(3) median 2.37, mean 3. Seed 0's
    # overall gate coverage is 93 % (8 seeds: 93-96 %, mean 94.7 %); a category's coverage
    # from its 4-10 trials varies far more between seeds (errors correlated in time).
    a = ekf["all"]
    lo, hi = average_nees_band(25, 3)
    assert 1.8 <= a["median_nees"] <= 2.9 and lo <= a["mean_nees"] <= hi
    assert a["nees_within_95"] >= 0.92
    # the estimates are the tracker's own: its first estimate in a trial is the global fix
    e = ests[K("synthetic/ekf")]
    assert np.all(np.isfinite(e.cov[e.valid])) and np.all(np.isnan(e.mean[~e.valid]))


def test_synthetic_active_pan_tracks_better_than_nearest_landmark_pointing(synthetic_full):
    summary, ests = synthetic_full
    runs = summary["runs"]
    act, ekf = runs["synthetic/ekf_active"], runs["synthetic/ekf"]
    print(f"position RMSE: best_pan {_pos_rmse(act['all']):.4f} m, nearest landmark "
          f"{_pos_rmse(ekf['all']):.4f} m; best_pan NEES in gate {act['all']['nees_within_95']:.3f}")
    assert _pos_rmse(act["all"]) <= 0.8 * _pos_rmse(ekf["all"])
    assert act["all"]["nees_within_95"] >= 0.92
    e, s = ests[K("synthetic/ekf_active")], ests[K("synthetic/single")]
    # Same poses, heading and odometry; its own pan and pixels.
    np.testing.assert_array_equal(e.obs.poses, s.obs.poses)
    np.testing.assert_array_equal(e.obs.heading, s.obs.heading)
    limit = math.radians(SceneConfig().pan_limit_deg)
    assert np.all(np.abs(e.obs.pan) <= limit + 1e-12)
    assert np.mean(np.abs(e.obs.pan - s.obs.pan) > 0.05) > 0.3  # it does point elsewhere
    seen = np.isfinite(e.obs.pixels[..., 0])
    assert seen.sum(axis=1).mean() > 1.1  # best_pan often frames two landmarks
    for t in np.unique(e.obs.trial):  # once started, the track has an estimate every step
        v = e.valid[e.obs.trial == t]
        assert v.any() and v[np.argmax(v):].all()


def test_active_run_is_deterministic_and_its_own_stream():
    cfg = ExperimentConfig(modes=("synthetic",), trials_scale=0.1, n_steps=15)
    o = observe_all(cfg, progress=False)["synthetic", "single"]
    runs = [track_active(o, cfg, "synthetic", sigma_u2=cfg.sigma_u2,
                         seed_seq=np.random.SeedSequence(s)) for s in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].obs.pixels, runs[1].obs.pixels)
    np.testing.assert_array_equal(runs[0].mean, runs[1].mean)
    assert not np.array_equal(runs[0].obs.pixels, runs[2].obs.pixels, equal_nan=True)
    with pytest.raises(ValueError, match="mode"):
        track_active(o, cfg, "rendered_calibrated", sigma_u2=1.0,
                     seed_seq=np.random.SeedSequence(0))


def test_noise_free_synthetic_recovers_the_true_poses():
    cfg = ExperimentConfig(modes=("synthetic",), sigma_u2=0.0, sigma_theta2=0.0,
                           trials_scale=0.5)
    summary, ests = run_experiment(cfg, progress=False, propagation=False)
    json.dumps(summary, allow_nan=False)
    assert {str(k) for k in ests} == {"synthetic/single", "synthetic/two"}  # no EKF, R = 0
    for name, e in ests.items():
        assert e.method == name.method
        assert e.valid.sum() > 0.3 * len(e.valid), name
        assert np.max(np.abs(e.err[e.valid])) < 1e-9, name
        assert np.all(np.isnan(e.mean[~e.valid]))


def test_head_pointing_centres_the_targets():
    cfg = SceneConfig()
    rig = cfg.make_rig()
    lm = cfg.landmark_positions()
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-0.9, 0.9, 400), rng.uniform(-0.7, 0.7, 400),
                             rng.uniform(-math.pi, math.pi, 400)])
    limit = math.radians(cfg.pan_limit_deg)
    pan, target = pan_for_single(rig, poses, lm[:, :2], limit)
    assert np.all(np.abs(pan) <= limit) and np.all(target[:, 1] == -1)
    uv = rig.project_world(poses, lm[target[:, 0]], pan)
    dist = np.linalg.norm(poses[:, None, :2] - lm[None, :, :2], axis=-1)
    reachable = np.abs(np.abs(pan) - limit) > 1e-9
    # the target sits on the image's centre column (the head points at it)...
    assert np.allclose((uv[reachable, 0] + uv[reachable, 2]) / 2, rig.ou, atol=1e-6)
    # ...and it is the nearest landmark whenever the nearest is within the pan limits
    nearest = np.argmin(dist, axis=1)
    assert np.mean(target[:, 0] == nearest) > 0.6
    pan2, target2 = pan_for_two(rig, poses, lm[:, :2], limit, math.radians(5))
    pair = target2[:, 1] >= 0
    assert pair.any() and np.all(np.abs(pan2) <= limit + 1e-12)
    both = rig.project_world(poses[pair, None, :], lm[target2[pair]], pan2[pair, None])
    assert np.all(rig.in_image(both, 5))


def test_choose_landmarks_by_disparity():
    px = np.full((3, 4, 4), np.nan)
    px[0, 1] = [100, 0, 90, 0]     # disparity 10
    px[0, 2] = [100, 0, 95, 0]     # disparity 5
    px[1, 3] = [10, 0, 7, 0]
    idx, ok = choose_landmarks(px, 2)
    assert ok.tolist() == [True, False, False]
    assert idx[0].tolist() == [1, 2]
    idx1, ok1 = choose_landmarks(px, 1)
    assert ok1.tolist() == [True, True, False] and idx1[1, 0] == 3


def test_error_stats_against_seeded_gaussian():
    rng = np.random.default_rng(0)
    C = np.array([[0.04, 0.01], [0.01, 0.02]])
    e = rng.multivariate_normal([0, 0], C, 20000)
    s = error_stats(e, np.broadcast_to(C, (len(e), 2, 2)), np.ones(len(e), bool))
    assert np.allclose(s["within_1sigma"], 0.683, atol=0.015)
    assert np.allclose(s["within_2sigma"], 0.954, atol=0.01)
    assert abs(s["mean_nees"] - 2) < 0.06 and abs(s["median_nees"] - 1.386) < 0.06
    assert np.allclose(s["rmse"], np.sqrt(np.diag(C)), rtol=0.03)
    empty = error_stats(e[:0], np.zeros((0, 2, 2)), np.zeros(0, bool))
    assert empty["estimates"] == 0 and empty["median_nees"] is None
    json.dumps(empty, allow_nan=False)


def test_calibrated_sigma_u2_covers_the_disparity():
    # u errors anti-correlated: u variance 0.01, disparity variance 0.036 -> 0.018
    assert calibrated_sigma_u2({"sigma_u2": 0.01, "disparity_std": 0.18,
                                "disparity_mean": 0.06}) == pytest.approx(0.018)
    assert calibrated_sigma_u2({"sigma_u2": 0.5, "disparity_std": 0.1,
                                "disparity_mean": 0.0}) == 0.5


def test_config_validation():
    with pytest.raises(ValueError, match="modes"):
        ExperimentConfig(modes=("bogus",))
    with pytest.raises(ValueError, match="sigma_u2"):
        ExperimentConfig(sigma_u2=-1)
    with pytest.raises(ValueError, match="range_edges"):
        ExperimentConfig(range_edges=(1.0, 0.5))
    with pytest.raises(ValueError, match="workers"):
        observe_all(ExperimentConfig(modes=("synthetic",), trials_scale=0.1), workers=0,
                    progress=False)


@pytest.fixture(scope="module")
def rendered_small():
    cfg = ExperimentConfig(trials_scale=0.1, n_steps=12)
    return cfg, run_experiment(cfg, progress=False, n_mc_samples=200)


def test_rendered_small_run(rendered_small):
    cfg, (summary, ests) = rendered_small
    json.dumps(summary, allow_nan=False)
    validate(json.loads(json.dumps(summary)))
    runs = summary["runs"]
    for mode in ("synthetic", "rendered", "rendered_calibrated"):
        _check_run(runs[f"{mode}/single"], 2)
        _check_run(runs[f"{mode}/two"], 3)
        _check_run(runs[f"{mode}/ekf"], 3)
        _check_track_available(ests[RunKey(mode, "ekf")], ests[RunKey(mode, "single")])
        ekf, single = runs[f"{mode}/ekf"]["all"], runs[f"{mode}/single"]["all"]
        assert ekf["estimates"] >= single["estimates"]
        assert _pos_rmse(ekf) < _pos_rmse(single), mode
    for mode in ("synthetic", "rendered"):  # best_pan runs: their own observations
        _check_run(runs[f"{mode}/ekf_active"], 3)
        assert ests[RunKey(mode, "ekf_active")].obs is not ests[RunKey(mode, "single")].obs
    assert "rendered_calibrated/ekf_active" not in runs
    assert runs["rendered_calibrated/ekf"]["sigma_u2"] == summary["calibrated_sigma_u2"]
    # the calibrated and per-detection tracks inflate R for the measured time correlation
    rho = runs["rendered_calibrated/ekf"]["pixel_corr"]
    phi = runs["rendered_calibrated/ekf"]["pixel_decay"]
    assert 0.0 <= rho < 1.0 and runs["synthetic/ekf"]["pixel_corr"] == 0.0
    assert phi is None or rho <= phi < 1.0
    assert runs["synthetic/ekf"]["pixel_decay"] is None
    if "rendered_modelled/single" in runs:
        assert runs["rendered_modelled/ekf"]["sigma_u2"] is None
        assert runs["rendered_modelled/ekf"]["pixel_corr"] == rho
        assert runs["rendered_modelled/ekf"]["pixel_decay"] == phi
        _check_run(runs["rendered_modelled/ekf"], 3)
        # the default run has no criteria research; asked for, the perfect-pixel-model
        # reference: its draws, per bin of the run's estimates
        from sim.experiment.report import report_markdown
        from sim.experiment.statistics import pixel_error_correlation, pixel_error_decay
        from sim.studies import REFERENCE_DRAWS, report_sections, run_studies
        assert "reference" not in summary and "seed_study" not in summary
        assert "perfect pixel-noise model" not in report_markdown(summary, {})
        studied = run_studies(cfg, dict(summary), ests, reference=True, progress=False)
        validate(json.loads(json.dumps(studied)))
        ref = studied["reference"]
        assert set(ref) == {"rendered_modelled/single", "rendered_modelled/two"}
        for name, r in ref.items():
            assert r["draws"] == REFERENCE_DRAWS
            for lab, c in r["by_range"].items():
                assert len(c["within_1sigma"]) == len(c["gate"]) == REFERENCE_DRAWS
                est = runs[name]["all"]["by_range"][lab]["estimates"]
                assert abs(c["n"] - est) <= max(2, 0.02 * est)  # the same steps, redrawn
            # the draws are as correlated in time as the measured errors of the same steps
            o = ests[RunKey.parse(name)].obs
            assert r["pixel_corr"] == (pixel_error_correlation(o) or 0.0)
            assert r["pixel_corr"] > 0.3 and r["pixel_decay"] == pixel_error_decay(o)
        text = report_markdown(studied, {}, sections=report_sections(studied))
        assert "## What a perfect pixel-noise model would score" in text
        assert "rendered_modelled/single" in text
    # the rendered EKF run fuses the single run's detections, not new ones
    assert ests[K("rendered/ekf")].obs is ests[K("rendered/single")].obs
    for m in ("single", "two"):
        pe = runs[f"rendered/{m}"]["pixel_error"]
        assert pe["n"] > 0 and len(pe["mean"]) == 4
    # the rendered pipeline finds the landmark the head points at
    single = runs["rendered/single"]["all"]
    assert single["estimates"] >= 0.9 * single["steps"]
    pe = summary["pixel_error"]
    assert 0 < pe["sigma_u2"] < 1.0          # sub-pixel centroids of a clean render
    assert runs["rendered_calibrated/single"]["sigma_u2"] == summary["calibrated_sigma_u2"]
    # detections vs the exact projections: recompute from the stored observations
    o = ests[K("rendered/single")].obs
    seen = np.all(np.isfinite(o.pixels), axis=-1)
    err = (o.pixels - o.true_pixels)[seen]
    assert runs["rendered/single"]["pixel_error"]["n"] == len(err)
    assert np.isclose(runs["rendered/single"]["pixel_error"]["rms"][0],
                      np.sqrt(np.mean(err[:, 0] ** 2)))
    prop = summary["propagation"]
    assert {"first_order", "unscented", "monte_carlo"} <= set(prop["synthetic/single"])


def test_workers_give_identical_results():
    cfg = ExperimentConfig(trials_scale=0.1, n_steps=6)
    s1, _ = run_experiment(cfg, workers=1, progress=False, propagation=False)
    s2, _ = run_experiment(cfg, workers=2, progress=False, propagation=False)
    assert s1["runs"] == s2["runs"]
    assert s1["pixel_error"] == s2["pixel_error"]


def test_script_help_and_small_run(tmp_path):
    script = ROOT / "scripts" / "reproduce_paper.py"
    h = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                       timeout=60)
    assert h.returncode == 0 and "--trials-scale" in h.stdout and "--workers" in h.stdout
    # The default reproduction: the user's results, no criteria research.
    plain = tmp_path / "default"
    r = subprocess.run([sys.executable, str(script), "--out", str(plain), "--modes",
                        "synthetic", "--trials-scale", "0.1", "--no-propagation"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    default = json.loads((plain / "summary.json").read_text())
    assert "seed_study" not in default and "reference" not in default
    text = (plain / "report.md").read_text()
    assert "over root seeds" not in text and "perfect pixel-noise model" not in text
    r = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--modes",
                        "synthetic", "--trials-scale", "0.1", "--mc-samples", "100",
                        "--seed-study", "2"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    validate(summary)  # the written file has the schema's shape, key by key
    assert set(summary["runs"]) == {"synthetic/single", "synthetic/two", "synthetic/ekf",
                                    "synthetic/ekf_active"}
    for f in ("fig3_synthetic.png", "fig4_synthetic.png", "fig_propagation_coverage.png",
              "fig_ekf_synthetic.png", "report.md"):
        assert (tmp_path / f).stat().st_size > 1000
    report = (tmp_path / "report.md").read_text()
    assert "well bounded" in report and "synthetic/single" in report
    assert "## EKF tracking" in report and "| synthetic/ekf | linear |" in report
    assert "| synthetic/ekf_active | linear |" in report
    # Asked for (criteria research): the seed study, seed 0's row the synthetic/ekf run.
    study = summary["seed_study"]
    assert study["seeds"] == [0, 1] and "### synthetic/ekf over root seeds" in report
    assert study["per_seed"]["0"]["linear"]["nees_within_95"] == \
        summary["runs"]["synthetic/ekf"]["categories"]["linear"]["nees_within_95"]
    bad = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--modes",
                          "nope"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "modes" in bad.stderr


def test_schema_rejects_what_it_does_not_declare(synthetic_full):
    summary = json.loads(json.dumps(synthetic_full[0]))
    validate(summary)
    broken = json.loads(json.dumps(summary))
    del broken["runs"]["synthetic/single"]["all"]["rmse"]
    with pytest.raises(ValueError, match=r"runs\['synthetic/single'\]\.all.*rmse"):
        validate(broken)
    broken = json.loads(json.dumps(summary))
    broken["runs"]["synthetic/two"]["all"]["steps"] = "many"
    with pytest.raises(ValueError, match="steps: expected int"):
        validate(broken)
    broken = json.loads(json.dumps(summary))
    broken["runs"]["synthetic/two"]["surprise"] = 1
    with pytest.raises(ValueError, match="undeclared keys"):
        validate(broken)


def test_run_keys_round_trip_and_reject_strings_they_do_not_name():
    for name in ("synthetic/single", "rendered/two", "rendered_calibrated/ekf",
                 "rendered/ekf_active"):
        key = K(name)
        assert str(key) == name and K(str(key)) == key
    assert K("rendered_calibrated/ekf").observed_mode == "rendered"
    assert K("synthetic/ekf").observed_method == "single"
    assert K("rendered/ekf_active").observed_method == "single"
    for bad in ("synthetic", "synthetic/", "rendered/three", "x/single", "synthetic/single/x"):
        with pytest.raises(ValueError, match="run name"):
            K(bad)


def _ar1_errors(rng, rho, n_trials, n, shape):
    """``(n_trials * n, *shape)`` unit-variance errors: an independent stationary AR(1)
    sequence (lag-1 correlation ``rho``) per trial of ``n`` steps and element of ``shape``."""
    out = np.empty((n_trials * n, *shape))
    for t in range(n_trials):
        e = out[t * n:(t + 1) * n]
        e[0] = rng.standard_normal(shape)
        for k in range(1, n):
            e[k] = rho * e[k - 1] + math.sqrt(1 - rho ** 2) * rng.standard_normal(shape)
    return out


def test_pixel_error_correlation_recovers_the_lag1_correlation_of_ar1_errors():
    from sim.experiment.observation import Observations
    from sim.experiment.statistics import pixel_error_correlation

    rng = np.random.default_rng(3)
    rho, n_trials, n, L = 0.6, 40, 50, 2
    N = n_trials * n
    err = _ar1_errors(rng, rho, n_trials, n, (L, 4))
    cov = np.array([[0.04, 0.01], [0.01, 0.09]])  # each detection's (u_l, u_r) covariance
    chol = np.linalg.cholesky(cov)
    true = rng.uniform(100, 200, (N, L, 4))
    pixels = true.copy()
    pixels[..., [0, 2]] += np.einsum("ij,nlj->nli", chol, err[..., [0, 2]])
    pixels[::7, 1] = np.nan  # gaps: unseen steps break the pairs, not the estimate
    obs = Observations(np.zeros((N, 3)), np.zeros(N), np.zeros(N), pixels, true,
                       np.full((N, 2), -1), np.zeros(N, int), np.repeat(np.arange(n_trials), n),
                       np.zeros((N, 3)), np.broadcast_to(cov, (N, L, 2, 2)).copy())
    assert pixel_error_correlation(obs) == pytest.approx(rho, abs=0.03)
    # white errors: ~0; no pairs: None
    obs.pixels[..., [0, 2]] = true[..., [0, 2]] + rng.standard_normal((N, L, 2)) * 0.2
    assert pixel_error_correlation(obs) == pytest.approx(0.0, abs=0.03)
    obs.pixels[1::2] = np.nan  # every other step unseen: no consecutive pair
    assert pixel_error_correlation(obs) is None


def test_pixel_error_decay_recovers_how_slowly_the_correlation_falls_past_lag_1():
    """Errors that are a white part plus an AR(1) of coefficient phi (correlation rho phi^(k-1)
    at lag k, as rendered pixel errors: frame noise plus the view's systematic error) give
    back phi; AR(1) errors give back about rho; white errors none."""
    from sim.experiment.observation import Observations
    from localization.ekf import memory_correlation_factor
    from sim.experiment.statistics import pixel_error_correlation, pixel_error_decay

    rng = np.random.default_rng(5)
    n_trials, n, L = 60, 80, 2
    N = n_trials * n

    def obs_of(rho, phi):
        a = rho / phi
        slow = _ar1_errors(rng, phi, n_trials, n, (L, 2))
        err = math.sqrt(1 - a) * rng.standard_normal((N, L, 2)) + math.sqrt(a) * slow
        true = rng.uniform(100, 200, (N, L, 4))
        pixels = true.copy()
        pixels[..., [0, 2]] += 0.3 * err
        return Observations(np.zeros((N, 3)), np.zeros(N), np.zeros(N), pixels, true,
                            np.full((N, 2), -1), np.zeros(N, int),
                            np.repeat(np.arange(n_trials), n), np.zeros((N, 3)),
                            np.full((N, L, 2, 2), np.nan))

    obs = obs_of(0.6, 0.9)
    assert pixel_error_correlation(obs) == pytest.approx(0.6, abs=0.03)
    assert pixel_error_decay(obs) == pytest.approx(0.9, abs=0.03)
    ar1 = obs_of(0.6, 0.6)
    assert pixel_error_decay(ar1) == pytest.approx(pixel_error_correlation(ar1), abs=0.04)
    # white errors: the decay (if any is fitted to a rho ~ 0) leaves their noise as it is
    ar1.pixels[..., [0, 2]] = ar1.true_pixels[..., [0, 2]] + rng.standard_normal((N, L, 2))
    rho, phi = pixel_error_correlation(ar1), pixel_error_decay(ar1)
    assert rho < 0.03
    assert phi is None or memory_correlation_factor(rho, 0.9, phi) < 1.1
    with pytest.raises(ValueError, match="max_lag"):
        pixel_error_decay(obs, max_lag=1)


def _two_landmarks_ahead(rig, lm):
    """Three steps at pose (0.2, 0, 0), pan 0, seeing exactly the two landmarks ahead (x =
    +1.15) at their exact pixels with one (u_l, u_r) covariance each: ``(pixels (3, L, 4),
    cov (3, L, 2, 2), the Observations fields but frame_corr)``."""
    pose, pan = np.array([[0.2, 0.0, 0.0]] * 3), np.zeros(3)
    true = rig.project_world(pose[:, None, :], lm[None], pan[:, None])  # (3, L, 4)
    pixels = true.copy()
    pixels[:, :2] = np.nan
    cov = np.broadcast_to(np.array([[0.04, 0.01], [0.01, 0.06]]), true.shape[:2] + (2, 2))
    base = (pose, pan, np.zeros(3), pixels, true, np.full((3, 2), -1), np.zeros(3, int),
            np.zeros(3, int), np.zeros((3, 3)), cov.copy())
    return pixels, cov, base


def test_two_landmark_estimates_take_the_frame_correlation_the_sensor_reports():
    """``obs.frame_corr`` (the sensor's frame term) becomes the two-landmark estimator's
    cross-covariance of the two detections' (u_l, u_r) with the per-detection covariances;
    0 (the synthetic sensor's, and the default) leaves them independent; the constant
    sigma_u2 ignores it; the rendered observations carry the camera model's value."""
    from localization import two_landmark_pose
    from localization.pixelnoise import frame_cross_cov
    from sim.experiment.estimation import estimate
    from sim.experiment.observation import Observations

    cfg = ExperimentConfig(trials_scale=0.1, n_steps=4)
    rig, lm = cfg.scene.make_rig(), cfg.scene.landmark_positions()
    pixels, cov, base = _two_landmarks_ahead(rig, lm)
    with_k = estimate(Observations(*base, np.full(3, 0.4)), "two", rig, lm, sigma_u2=None,
                      sigma_theta2=cfg.sigma_theta2)
    without = estimate(Observations(*base), "two", rig, lm, sigma_u2=None,
                       sigma_theta2=cfg.sigma_theta2)
    assert with_k.valid.all() and without.valid.all()
    a, b = with_k.used[0]
    ref = two_landmark_pose(rig, *pixels[0, a, [0, 2]], *pixels[0, b, [0, 2]], lm[a, :2],
                            lm[b, :2], pan=0.0, pixel_cov1=cov[0, a], pixel_cov2=cov[0, b],
                            pixel_cov12=frame_cross_cov(cov[0, a], cov[0, b], 0.4))
    np.testing.assert_allclose(with_k.cov[0], ref.cov, rtol=1e-12)
    assert not np.allclose(with_k.cov, without.cov)
    const = [estimate(Observations(*base, k), "two", rig, lm, sigma_u2=0.9,
                      sigma_theta2=cfg.sigma_theta2).cov for k in (np.full(3, 0.4), None)]
    np.testing.assert_array_equal(const[0], const[1])
    obs = observe_all(ExperimentConfig(trials_scale=0.1, n_steps=2, active=False),
                      progress=False)
    from sim.vision_presets import default_pixel_noise_model
    assert np.all(obs["rendered", "two"].frame_corr
                  == default_pixel_noise_model("robot_qvga").frame_corr)
    assert not obs["synthetic", "two"].frame_corr.any()


def test_ekf_tracks_hand_the_sensors_frame_correlation_to_their_pair_fixes():
    """track() sets the pipeline's frame term from ``obs.frame_corr`` each step: with two
    landmarks ahead (their baseline along y) a positive correlation of their disparity errors
    moves the first fix's variance from along the baseline (y) to across it (x); the constant
    sigma_u2 ignores it."""
    from sim.experiment.estimation import track
    from sim.experiment.observation import Observations

    cfg = ExperimentConfig(trials_scale=0.1, n_steps=4)
    rig, lm = cfg.scene.make_rig(), cfg.scene.landmark_positions()
    names = [m.name for m in cfg.scene.landmarks]
    _, _, base = _two_landmarks_ahead(rig, lm)
    kw = dict(sigma_u2=0.9, sigma_theta2=cfg.sigma_theta2, sigma_v=0.05, sigma_omega=0.1,
              dt=0.1)
    runs = {(mode, k): track(Observations(*base, None if k == 0 else np.full(3, k)), rig, lm,
                             names, pixel_noise=mode, **kw)
            for mode in ("detection", "constant") for k in (0.0, 0.4)}
    with_k, without = runs["detection", 0.4].cov[0], runs["detection", 0.0].cov[0]
    assert with_k[0, 0] > 1.2 * without[0, 0] and with_k[1, 1] < 0.8 * without[1, 1]
    np.testing.assert_array_equal(runs["constant", 0.4].cov, runs["constant", 0.0].cov)


def test_seed_study_is_each_seeds_own_ekf_run_and_pools_their_steps():
    from dataclasses import replace

    from sim.studies import synthetic_seed_study

    cfg = ExperimentConfig(modes=("synthetic",), trials_scale=0.1, n_steps=15, active=False)
    study = synthetic_seed_study(cfg, [3, 4], progress=False)
    assert study["seeds"] == [3, 4]
    for seed in (3, 4):  # the same numbers as the experiment's own synthetic/ekf run
        runs = run_experiment(replace(cfg, seed=seed), progress=False, propagation=False)[0]["runs"]
        ekf = runs["synthetic/ekf"]
        for group in ("all", *CATEGORIES):
            want = ekf["all"] if group == "all" else ekf["categories"][group]
            got = study["per_seed"][seed][group]
            assert got == {k: want[k] for k in got}
    for group in ("all", *CATEGORIES):
        per = [study["per_seed"][s][group] for s in (3, 4)]
        n = sum(p["estimates"] for p in per)
        assert study["pooled"][group]["estimates"] == n
        if n:
            ok = [p for p in per if p["estimates"]]
            assert study["pooled"][group]["nees_within_95"] == pytest.approx(
                sum(p["nees_within_95"] * p["estimates"] for p in ok) / n)
    with pytest.raises(ValueError, match="seed"):
        synthetic_seed_study(cfg, [], progress=False)


def test_rendered_seed_study_is_each_seeds_own_rendered_run_and_pools_their_estimates():
    """Each seed's figures are that seed's own rendered experiment's (tracks per category,
    snapshot fixes per range bin); pooled counts add up and pooled shares are the
    estimate-weighted means of the seeds'."""
    from dataclasses import replace

    from sim.studies.seeds import RENDERED_SNAPSHOTS, RENDERED_TRACKS, rendered_seed_study

    cfg = ExperimentConfig(trials_scale=0.1, n_steps=8, active=False)
    study = rendered_seed_study(cfg, [0, 1], progress=False)
    assert study["seeds"] == [0, 1]
    assert set(study["tracks"]) == set(RENDERED_TRACKS)
    assert set(study["snapshots"]) == set(RENDERED_SNAPSHOTS)
    sub = replace(cfg, modes=("rendered",), seed=1)
    one, ests = run_experiment(sub, progress=False, propagation=False)
    runs = one["runs"]
    # the perfect-model reference of the snapshot runs, pooled over the seeds
    from sim.studies import REFERENCE_DRAWS, perfect_model_reference
    ref_one = perfect_model_reference(sub, ests)
    assert set(study["reference"]) == set(RENDERED_SNAPSHOTS)
    for name, r in study["reference"].items():
        assert r["draws"] == REFERENCE_DRAWS
        for label, c in ref_one[name]["by_range"].items():
            assert r["by_range"][label]["n"] >= c["n"]  # seed 1's estimates and seed 0's
            assert len(r["by_range"][label]["within_1sigma"]) == REFERENCE_DRAWS
    for name in RENDERED_TRACKS:
        for group in ("all", *CATEGORIES):
            want = runs[name]["all"] if group == "all" else runs[name]["categories"][group]
            got = study["tracks"][name]["per_seed"][1][group]
            assert got == {k: want[k] for k in got}
    for name in RENDERED_SNAPSHOTS:
        for label, got in study["snapshots"][name]["per_seed"][1].items():
            want = runs[name]["all"]["by_range"][label]
            assert got["estimates"] == want["estimates"]
            assert got["within_1sigma"] == want["within_1sigma"][:2]
            assert got["within_2sigma"] == want["within_2sigma"][:2]
            assert got["gate"] == want.get("nees_xy_within_95", want["nees_within_95"])
        for label, pooled in study["snapshots"][name]["pooled"].items():
            per = [study["snapshots"][name]["per_seed"][s][label] for s in (0, 1)]
            n = sum(p["estimates"] for p in per)
            assert pooled["estimates"] == n
            if n:
                assert pooled["gate"] == pytest.approx(
                    sum(p["gate"] * p["estimates"] for p in per if p["estimates"]) / n)
    for name in RENDERED_TRACKS:
        per = [study["tracks"][name]["per_seed"][s]["all"] for s in (0, 1)]
        n = sum(p["estimates"] for p in per)
        assert study["tracks"][name]["pooled"]["all"]["estimates"] == n > 0
        assert study["tracks"][name]["pooled"]["all"]["nees_within_95"] == pytest.approx(
            sum(p["nees_within_95"] * p["estimates"] for p in per) / n)
    with pytest.raises(ValueError, match="seed"):
        rendered_seed_study(cfg, [], progress=False)


def test_pool_reference_weighs_each_draw_by_the_seeds_estimates():
    """Draw j of the pooled reference is the estimate-weighted mean of the seeds' draws j; a
    bin only one seed has is that seed's; the draws are as many as the fewest seed's; the
    seed study's page shows the pooled range and marks a pooled figure outside it."""
    from sim.studies.seeds import rendered_seed_study_markdown
    from sim.studies.seeds import pool_reference

    a = {"draws": 3, "by_range": {
        "1.0-1.5": {"n": 100, "within_1sigma": [[0.6, 0.7], [0.7, 0.7], [0.8, 0.6]],
                    "within_2sigma": [[0.9, 0.9]] * 3, "gate": [0.9, 0.95, 1.0]},
        "1.5-2.0": {"n": 10, "within_1sigma": [[0.5, 0.5]] * 3,
                    "within_2sigma": [[0.9, 0.9]] * 3, "gate": [0.9] * 3}}}
    b = {"draws": 2, "by_range": {
        "1.0-1.5": {"n": 300, "within_1sigma": [[0.7, 0.6], [0.6, 0.7]],
                    "within_2sigma": [[1.0, 0.9]] * 2, "gate": [0.95, 0.9]}}}
    p = pool_reference([a, b])
    assert p["draws"] == 2
    c = p["by_range"]["1.0-1.5"]
    assert c["n"] == 400
    np.testing.assert_allclose(c["within_1sigma"], [[0.675, 0.625], [0.625, 0.7]])
    np.testing.assert_allclose(c["within_2sigma"], [[0.975, 0.9]] * 2)
    np.testing.assert_allclose(c["gate"], [0.9375, 0.9125])
    assert p["by_range"]["1.5-2.0"]["n"] == 10
    np.testing.assert_allclose(p["by_range"]["1.5-2.0"]["gate"], [0.9, 0.9])
    with pytest.raises(ValueError, match="at least one"):
        pool_reference([])
    cell = {"estimates": 400, "within_1sigma": [0.55, 0.66], "within_2sigma": [0.95, 0.9],
            "gate": 0.92}
    study = {"seeds": [0, 1], "trial_jitter": [0.1, 0.1, 0.2], "tracks": {},
             "snapshots": {"rendered_modelled/two": {"per_seed": {0: {"1.0-1.5": cell}},
                                                     "pooled": {"1.0-1.5": cell}}},
             "reference": {"rendered_modelled/two": p}}
    page = rendered_seed_study_markdown(study, camera="robot_qvga", world="plain", n_trials=25)
    row = next(line for line in page.splitlines() if line.startswith("| **pooled**"))
    assert "55.00 % ✗†" in row and "66.00 % ✓ /" in row  # x outside [62.5-67.5], y inside
    assert "| *perfect model, pooled* |" in page and "gate 92.5 [91.4-93.6]" in page
    # the same views in every seed: the range is shown, nothing is marked against it
    fixed = rendered_seed_study_markdown({**study, "trial_jitter": [0, 0, 0]},
                                         camera="robot_qvga", world="plain", n_trials=25)
    assert "†" not in fixed.split("## ")[1] and "gate 92.5 [91.4-93.6]" in fixed


def test_trial_jitter_moves_each_trial_by_its_own_offset_drawn_from_the_seed():
    """Zero jitter: the paper's trials. Otherwise each trial is the paper's moved by one
    constant offset within +-jitter (heading wrapped), the same for the same seed, another
    for another seed and another per trial; the observations follow the moved poses; a
    jitter that brings the robot onto a landmark or a malformed one is refused."""
    from sim.experiment.config import MIN_LANDMARK_CLEARANCE
    from sim.trajectories import paper_trials

    from localization.geometry import wrap_angle

    paper = paper_trials(0.2, 10)
    base = dict(trials_scale=0.2, n_steps=10)
    for t, p in zip(ExperimentConfig(**base).trials(), paper):
        np.testing.assert_array_equal(t.poses, p.poses)
    jitter = (0.1, 0.05, 0.2)
    moved = ExperimentConfig(**base, seed=3, trial_jitter=jitter).trials()
    offsets = []
    for t, p in zip(moved, paper):
        assert (t.name, t.category) == (p.name, p.category)
        d = t.poses - p.poses
        d[:, 2] = wrap_angle(d[:, 2])
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)  # rigid
        assert np.all(np.abs(d[0]) <= jitter) and np.all(np.abs(t.poses[:, 2]) <= np.pi)
        offsets.append(d[0])
    offsets = np.array(offsets)
    assert len(np.unique(offsets[:, 0])) == len(offsets)  # one offset per trial
    assert np.all(np.abs(offsets).max(axis=0) > 0.5 * np.array(jitter))  # spread out
    again = ExperimentConfig(**base, seed=3, trial_jitter=jitter).trials()
    other = ExperimentConfig(**base, seed=4, trial_jitter=jitter).trials()
    np.testing.assert_array_equal(again[0].poses, moved[0].poses)
    assert not np.allclose(other[0].poses, moved[0].poses)
    cfg = ExperimentConfig(**base, seed=3, trial_jitter=jitter, modes=("synthetic",))
    obs = observe_all(cfg, progress=False)["synthetic", "single"]
    np.testing.assert_allclose(obs.poses, np.concatenate([t.poses for t in moved]))
    assert cfg.to_json()["trial_jitter"] == list(jitter)
    for bad in ((0.1, 0.1), (-0.1, 0, 0), (np.nan, 0, 0), "abc", None):
        with pytest.raises(ValueError, match="trial_jitter"):
            ExperimentConfig(trial_jitter=bad)
    with pytest.raises(ValueError, match=f"< {MIN_LANDMARK_CLEARANCE} m"):
        ExperimentConfig(trial_jitter=(0.3, 0.3, 0.0)).trials()
    # The seed study's page says which views it pooled.
    from sim.studies.seeds import rendered_seed_study_markdown
    page = {j: rendered_seed_study_markdown(
        {"seeds": [0, 1], "trial_jitter": list(j), "tracks": {}, "snapshots": {}},
        camera="robot_qvga", world="plain", n_trials=25) for j in ((0, 0, 0), jitter)}
    assert "the same trajectories" in page[0, 0, 0] and "moves every trial" not in page[0, 0, 0]
    assert "moves every trial" in page[jitter] and "±0.05 m" in page[jitter]


def test_steps_to_gate_counts_steps_until_the_nees_is_first_inside():
    from types import SimpleNamespace

    from sim.experiment.estimation import Estimates
    from sim.experiment.statistics import steps_to_gate

    # Three trials of 5 steps, identity covariance (NEES = |e|^2, 3-dof gate 7.81):
    # trial 0 enters at its 3rd estimate (index 2, after an invalid first step), trial 1 at
    # once, trial 2 never (counts its 5 estimates).
    nees = [[np.nan, 20, 9, 1, 1], [1, 30, 30, 30, 30], [50, 50, 50, 50, 50]]
    q = np.array(nees, float).ravel()
    valid = np.isfinite(q)
    err = np.zeros((15, 3))
    err[valid, 0] = np.sqrt(q[valid])
    cov = np.broadcast_to(np.eye(3), (15, 3, 3)).copy()
    obs = SimpleNamespace(trial=np.repeat([0, 1, 2], 5))
    est = Estimates("ekf", err, cov, valid, err, cov, np.zeros(15), np.zeros((15, 2)), obs)
    assert steps_to_gate(est) == {"worst": 5, "worst_trial": 2, "median": 2.0}
    none = Estimates("ekf", err, cov, np.zeros(15, bool), err, cov, np.zeros(15),
                     np.zeros((15, 2)), obs)
    assert steps_to_gate(none)["worst"] is None


def test_heading_draws_measure_each_trials_mean_heading_error():
    """z of a trial = its mean heading error / (sigma / sqrt(n)): exact for a planted
    constant error (wrapped across +-pi), N(0, 1) for white readings of the stated variance
    (mean z^2 over many trials within its sampling error); the category is the trial's and
    the gate share that of its estimates' NEES."""
    from types import SimpleNamespace

    from sim.experiment.estimation import Estimates
    from sim.experiment.statistics import heading_draws

    rng = np.random.default_rng(8)
    n_trials, n, sigma = 400, 50, math.radians(3.5)
    N = n_trials * n
    truth = rng.uniform(-math.pi, math.pi, N)
    heading = truth + sigma * rng.standard_normal(N)
    heading[:n] = truth[:n] + 0.01  # trial 0: a planted constant error
    heading = np.angle(np.exp(1j * heading))  # wrapped, as the sensor reports it
    obs = SimpleNamespace(heading=heading, poses=np.column_stack([np.zeros((N, 2)), truth]),
                          trial=np.repeat(np.arange(n_trials), n),
                          category=np.repeat(np.arange(n_trials) % len(CATEGORIES), n))
    err = np.zeros((N, 3))
    err[:n // 5, 0] = 3.0  # trial 0: NEES 9 > 7.81 on its first 10 steps
    cov = np.broadcast_to(np.eye(3), (N, 3, 3))
    valid = np.ones(N, bool)
    valid[n:2 * n] = False  # trial 1: no estimates
    est = Estimates("ekf", err, cov, valid, err, cov, np.zeros(N), np.zeros((N, 2)), obs)
    d = heading_draws(est, sigma ** 2)
    assert d["z"][0] == pytest.approx(0.01 / (sigma / math.sqrt(n)), rel=1e-6)
    assert d["category"][:len(CATEGORIES)] == list(CATEGORIES)
    assert d["in_gate"][:3] == [pytest.approx(0.8), None, 1.0]
    white = np.square(d["z"][1:])
    assert np.mean(white) == pytest.approx(1.0, abs=3 * math.sqrt(2 / len(white)))
    # half the stated variance: readings look twice as far out
    assert heading_draws(est, sigma ** 2 / 2)["mean_z2"] > 1.6
    with pytest.raises(ValueError, match="sigma_theta2"):
        heading_draws(est, 0.0)


def test_reference_pixels_draw_the_reported_covariance_with_the_frame_term():
    """A perfect pixel-noise model's pixels: the (u_l, u_r) errors of the two detections of
    a step have the reported blocks as covariance and frame_cross_cov's cross-covariance
    (Monte Carlo over 4000 steps), v is the truth's, unseen landmarks stay NaN, and the same
    generator state gives the same pixels."""
    from localization.pixelnoise import frame_cross_cov
    from sim.experiment.observation import Observations
    from sim.studies.reference import reference_pixels

    cfg = ExperimentConfig(trials_scale=0.1, n_steps=4)
    rig, lm = cfg.scene.make_rig(), cfg.scene.landmark_positions()
    _, _, base = _two_landmarks_ahead(rig, lm)
    n = 4000
    fields = [np.repeat(f[:1], n, axis=0) for f in base]
    obs = Observations(*fields, np.full(n, 0.4))
    ref = reference_pixels(obs, np.random.default_rng(3))
    seen = np.flatnonzero(np.isfinite(obs.pixels[0, :, 0]))
    assert len(seen) == 2
    assert np.isnan(ref.pixels[:, np.setdiff1d(np.arange(len(lm)), seen)]).all()
    np.testing.assert_array_equal(ref.pixels[:, seen][..., [1, 3]],
                                  obs.true_pixels[:, seen][..., [1, 3]])
    e = (ref.pixels - obs.true_pixels)[:, seen][..., [0, 2]].reshape(n, 4)
    a, b = obs.pixel_cov[0, seen[0]], obs.pixel_cov[0, seen[1]]
    want = np.zeros((4, 4))
    want[:2, :2], want[2:, 2:] = a, b
    want[:2, 2:] = frame_cross_cov(a, b, 0.4)
    want[2:, :2] = want[:2, 2:].T
    got = np.cov(e.T)
    # Standard error of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / n).
    se = np.sqrt((np.outer(np.diag(want), np.diag(want)) + want ** 2) / n)
    assert np.all(np.abs(got - want) < 4 * se), (got, want)
    assert abs(np.corrcoef(e[:, 0] - e[:, 1], e[:, 2] - e[:, 3])[0, 1] - 0.4) < 0.06
    again = reference_pixels(obs, np.random.default_rng(3))
    np.testing.assert_array_equal(np.nan_to_num(again.pixels), np.nan_to_num(ref.pixels))
    with pytest.raises(ValueError, match="Generator"):
        reference_pixels(obs, 3)


def _lag_corr(x, trial, lag):
    """Correlation of the rows of ``x (n, k)`` ``lag`` apart within one trial (an independent
    count, not the project's ``_lag_correlation``)."""
    same = trial[lag:] == trial[:-lag]
    a, b = x[lag:][same].ravel(), x[:-lag][same].ravel()
    return np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b))


def test_correlated_normals_have_the_stated_time_correlation():
    """Unit normals whose rows lag steps apart in one trial correlate at rho phi^(lag - 1),
    across trials and across columns not at all; rho 0 is white; a correlation that does
    not decay, or a seed that is not a Generator, is refused."""
    from sim.studies.reference import correlated_normals

    rng = np.random.default_rng(5)
    trial = np.repeat(np.arange(300), 100)
    x = correlated_normals(trial, 3, rng, pixel_corr=0.6, pixel_decay=0.9)
    assert x.shape == (30000, 3)
    assert np.all(np.abs(x.var(axis=0) - 1.0) < 0.08)
    for lag in (1, 2, 5, 10):
        assert abs(_lag_corr(x, trial, lag) - 0.6 * 0.9 ** (lag - 1)) < 0.05, lag
    assert np.all(np.abs(np.corrcoef(x.T)[np.triu_indices(3, 1)]) < 0.05)  # columns apart
    pairs = np.repeat(np.arange(8000), 2)  # two-step trials: only the first pair is within
    y = correlated_normals(pairs, 2, rng, pixel_corr=0.6, pixel_decay=0.9)
    assert abs(_lag_corr(y, pairs, 1) - 0.6) < 0.03
    a, b = y[2::2].ravel(), y[1:-1:2].ravel()  # each trial's first row after the last one's
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.03
    assert abs(_lag_corr(correlated_normals(trial, 3, rng), trial, 1)) < 0.03
    ar1 = correlated_normals(trial, 3, rng, pixel_corr=0.5)  # phi None: an AR(1)
    assert abs(_lag_corr(ar1, trial, 3) - 0.125) < 0.04
    for bad in ({"pixel_corr": 0.6, "pixel_decay": 0.5}, {"pixel_corr": 1.0},
                {"pixel_corr": -0.1}):
        with pytest.raises(ValueError, match="pixel_corr"):
            correlated_normals(trial, 3, rng, **bad)
    with pytest.raises(ValueError, match="Generator"):
        correlated_normals(trial, 3, 5)


def test_reference_pixels_carry_the_time_correlation():
    """With rho and phi, a landmark's whitened (u_l, u_r) draws lag steps apart in a trial
    correlate at rho phi^(lag - 1), also where the reported covariance changes from step to
    step (its correlation from -0.5 to +0.5 over each trial), and their covariance is still
    the reported block."""
    from sim.experiment.observation import Observations
    from sim.studies.reference import reference_pixels

    cfg = ExperimentConfig(trials_scale=0.1, n_steps=4)
    rig, lm = cfg.scene.make_rig(), cfg.scene.landmark_positions()
    _, _, base = _two_landmarks_ahead(rig, lm)
    n = 6000
    fields = [np.repeat(f[:1], n, axis=0) for f in base]
    trial = np.repeat(np.arange(n // 60), 60)
    fields[7] = trial
    cov = fields[9].copy()
    cov[..., 0, 1] = cov[..., 1, 0] = (np.tile(np.linspace(-0.5, 0.5, 60), n // 60)[:, None]
                                       * np.sqrt(0.04 * 0.06))
    fields[9] = cov
    obs = Observations(*fields, np.full(n, 0.4))
    ref = reference_pixels(obs, np.random.default_rng(4), pixel_corr=0.7, pixel_decay=0.9)
    seen = np.flatnonzero(np.isfinite(obs.pixels[0, :, 0]))
    for j in seen:
        e = (ref.pixels - obs.true_pixels)[:, j][:, [0, 2]]
        np.testing.assert_allclose(np.cov(e.T), cov[:, j].mean(axis=0), rtol=0.12, atol=0.004)
        white = np.linalg.solve(np.linalg.cholesky(cov[:, j]), e[..., None])[..., 0]
        for lag in (1, 4):
            assert abs(_lag_corr(white, trial, lag) - 0.7 * 0.9 ** (lag - 1)) < 0.06, lag
    # a singular block (u_l and u_r errors equal: no disparity error) is drawn as it says
    cov[:, seen[0]] = 0.04
    ref = reference_pixels(Observations(*fields[:9], cov, np.zeros(n)),
                           np.random.default_rng(4), pixel_corr=0.7, pixel_decay=0.9)
    e = (ref.pixels - obs.true_pixels)[:, seen[0]]
    np.testing.assert_allclose(e[:, 0], e[:, 2], atol=1e-9)
    assert abs(np.var(e[:, 0]) / 0.04 - 1.0) < 0.25


def test_reference_coverage_of_exact_gaussian_pixels_is_nominal():
    """On the synthetic sensor's observations (pixels exactly Gaussian with the reported
    covariance; sigma_u2 as small as a rendered detection's, where the estimators are close
    to linear) the perfect-model reference scores what a consistent estimator scores:
    pooled over its draws and bins, within 1 sigma ~68.3 % and 2 sigma ~95.4 % per axis."""
    from sim.studies.reference import reference_coverage

    cfg = ExperimentConfig(modes=("synthetic",), trials_scale=0.4, active=False,
                           sigma_u2=0.01)
    obs = observe_all(cfg, progress=False)
    rig, lm = cfg.scene.make_rig(), cfg.scene.landmark_positions()
    for method in ("single", "two"):
        o = obs["synthetic", method]
        r = reference_coverage(o, method, rig, lm, sigma_theta2=cfg.sigma_theta2,
                               rng=np.random.default_rng(0), edges=cfg.range_edges, n_draws=6)
        assert r["draws"] == 6
        cells = [c for c in r["by_range"].values() if c["n"] >= 50]
        assert cells and all(len(c["gate"]) == 6 for c in cells)
        w = np.array([c["n"] for c in cells], float)
        one = np.average([np.mean(c["within_1sigma"], axis=0) for c in cells], axis=0, weights=w)
        two = np.average([np.mean(c["within_2sigma"], axis=0) for c in cells], axis=0, weights=w)
        assert np.all(np.abs(one - 0.683) < 0.03), (method, one)
        assert np.all(np.abs(two - 0.954) < 0.02), (method, two)
    with pytest.raises(ValueError, match="n_draws"):
        reference_coverage(o, "two", rig, lm, sigma_theta2=cfg.sigma_theta2,
                           rng=np.random.default_rng(0), edges=cfg.range_edges, n_draws=0)
