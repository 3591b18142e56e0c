"""The scorecard sees exactly the defects planted in deliberately degraded detectors; the
view sets are deterministic and versioned; the script runs."""
import hashlib
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sim.config import SceneConfig
from sim.evaluate import (RANGE_BINS, ViewSpec, builtin_detector, evaluate, make_views,
                          render_view)
from sim.scene import SoccerScene

N_VIEWS = 70
NBINS = len(RANGE_BINS) - 1


@pytest.fixture(scope="module")
def scene():
    with SoccerScene(SceneConfig(camera="ideal")) as s:
        yield s


@pytest.fixture(scope="module")
def views(scene):
    # Fewer noise frames than the standard set: the built-in detector takes ~1 s on each.
    return make_views(scene, N_VIEWS, seed=3, spec=replace(ViewSpec(), noise_fraction=0.03))


@pytest.fixture(scope="module")
def cached(scene):
    """The built-in detector, memoised on the image bytes (the degraded detectors below all
    wrap it and see the same images)."""
    inner, memo = builtin_detector(scene), {}

    def detect(left, right):
        key = hashlib.blake2b(left.tobytes() + right.tobytes(), digest_size=16).digest()
        if key not in memo:
            memo[key] = inner(left, right)
        return memo[key]
    return detect


@pytest.fixture(scope="module")
def base(scene, views, cached):
    return evaluate(cached, scene=scene, views=views, seed=3)


@pytest.fixture(scope="module")
def wrap(cached):
    return lambda change: (lambda left, right: change(cached(left, right)))


def test_baseline_is_sane(base):
    assert base.recall(max_range=2.0) > 0.9
    assert base.precision() > 0.95
    assert base.wrong_assignments() == 0
    # The built-in detector reports each detection's cov (the camera's fitted noise model):
    # its normalised squared error per dof is near 1, not 4x off either way.
    assert 0.4 < base.nes() < 2.5
    for i in range(NBINS):
        assert base.summary()["by_range"][i]["n_expected"] > 0


def test_u_shifted_by_one_pixel(scene, views, base, wrap):
    card = evaluate(wrap(lambda d: {n: x._replace(ul=x.ul + 1, ur=x.ur + 1)
                                            for n, x in d.items()}),
                    scene=scene, views=views, seed=3)
    assert card.recall() == base.recall()
    for i in range(NBINS):
        assert card.recall(range_bin=i) == base.recall(range_bin=i)
        for c in ("ul", "ur"):
            assert card.bias(c, range_bin=i) - base.bias(c, range_bin=i) == pytest.approx(1, abs=1e-9)
            assert card.spread(c, range_bin=i) == pytest.approx(base.spread(c, range_bin=i))
        assert card.bias("disparity", range_bin=i) == pytest.approx(
            base.bias("disparity", range_bin=i), abs=1e-9)
        assert card.bias("vl", range_bin=i) == base.bias("vl", range_bin=i)


def test_far_landmarks_dropped(scene, views, base, wrap):
    rig = scene.rig

    def near(d):  # horizontal range from the stereo centre, from the detection alone
        out = {}
        for n, x in d.items():
            depth = rig.f * rig.baseline / x.disparity
            if math.hypot(depth, depth * ((x.ul + x.ur) / 2 - rig.ou) / rig.f) < 1.5:
                out[n] = x
        return out
    card = evaluate(wrap(near), scene=scene, views=views, seed=3)
    for i in (3, 4):  # 1.5-2 m and 2-2.5 m
        assert base.recall(range_bin=i) > 0.8
    # The detector judges range from its own disparity (errors ~2 cm at 1.5 m here).
    assert card.recall(range_bin=4) == 0.0 and card.recall(min_range=1.6) == 0.0
    assert card.recall(range_bin=3) <= 0.1
    for i in (0, 1):
        assert card.recall(range_bin=i) == base.recall(range_bin=i)
    assert card.recall(range_bin=2) >= base.recall(range_bin=2) - 0.15
    assert card.precision() == pytest.approx(1.0) and card.wrong_assignments() == 0


def test_wrong_landmark_name(scene, views, base, wrap):
    swap = {"red": "yellow", "yellow": "red"}
    card = evaluate(wrap(lambda d: {swap.get(n, n): x for n, x in d.items()}),
                    scene=scene, views=views, seed=3)
    d = base.dets
    planted = int(np.sum((d["status"] == "correct") & np.isin(d["name"], list(swap))))
    assert planted > 5
    assert card.wrong_assignments() == planted
    assert card.false_detections() == base.false_detections()
    assert card.recall() < base.recall()


def _noisy_with_cov(wrap, var, cov_scale, seed):
    """Adds N(0, var) px to u_l and u_r and reports cov = cov_scale * the true variance."""
    rng = np.random.default_rng(seed)
    cov = np.diag([0.05, 0.05, 0.05, 0.05]) + np.diag([var, 0.0, var, 0.0])

    def change(d):
        out = {}
        for n, x in d.items():
            e = rng.normal(0.0, math.sqrt(var), 2)
            out[n] = {"ul": x.ul + e[0], "vl": x.vl, "ur": x.ur + e[1], "vr": x.vr,
                      "cov": cov_scale * cov}
        return out
    return wrap(change)


def test_covariance_honesty(scene, views, wrap):
    honest = evaluate(_noisy_with_cov(wrap, 1.0, 1.0, 7), scene=scene, views=views, seed=3)
    small = evaluate(_noisy_with_cov(wrap, 1.0, 0.25, 7), scene=scene, views=views, seed=3)
    n = honest.truth["has_cov"].sum()
    assert n > 60
    # Monte Carlo: mean chi2(2)/2 over n samples has sd 1/sqrt(n) ~ 0.1.
    assert honest.nes() == pytest.approx(1.0, abs=0.3)
    assert 0.88 <= honest.gate_coverage() <= 1.0
    assert small.nes() == pytest.approx(4 * honest.nes(), rel=1e-9)
    assert small.gate_coverage() < 0.8


def test_noise_and_blank_frames(scene, views, base):
    kinds = [v.kind for v in views]
    assert {"normal", "border", "occluded", "blank", "noise"} <= set(kinds)
    for v in views:
        if v.kind in ("blank", "noise"):
            t = scene.true_pixels(np.asarray(v.pose), v.pan)
            assert not any(scene.rig.in_image(p[None])[0] for p in t.values())
    # A detector that reports a landmark in the middle of every frame: every noise and
    # blank frame gets exactly one false detection.
    card = evaluate(lambda left, right: {"red": {"ul": 160.0, "vl": 120.0, "ur": 150.0,
                                                 "vr": 120.0}},
                    scene=scene, views=views, seed=3)
    assert card.false_per_noise_frame() == 1.0
    assert card.false_per_blank_frame() == 1.0


def test_occluded_views_are_partly_hidden(base, views):
    t = base.truth
    occ = np.isin(t["view"], [i for i, v in enumerate(views) if v.kind == "occluded"])
    target = np.array([views[i].target == n for i, n in zip(t["view"], t["name"])])
    vis = t["visible"][occ & target]
    assert vis.size > 0 and np.any(vis < 0.9)


def test_views_deterministic_and_versioned():
    with SoccerScene(SceneConfig(camera="robot_qvga")) as s:
        a, b = make_views(s, 60, seed=5), make_views(s, 60, seed=5)
        assert a == b
        assert make_views(s, 60, seed=6) != a
        picks = [next(v for v in a if v.motion_kind == k) for k in ("moving", "fast_pan")]
        for v in [a[0], *picks, a[-1]]:  # static, moving, fast pan and a noise view
            for x, y in zip(render_view(s, v), render_view(s, v)):
                np.testing.assert_array_equal(x, y)
        assert replace(ViewSpec(), pan_rate=5.0).version != ViewSpec().version
        assert ViewSpec().version == ViewSpec().version
        assert ViewSpec().version.startswith("views-v1+")
        assert make_views(s, 60, 5, replace(ViewSpec(), pan_rate=5.0)) != a


def test_bad_input(scene, views):
    with pytest.raises(ValueError, match="worlds"):
        evaluate("builtin", world="mars", views=5)
    with pytest.raises(ValueError, match="protocol"):
        evaluate("builtin", scene=scene, views=views[:2], protocol="views-v0")
    with pytest.raises(ValueError, match="lighting_randomization"):
        evaluate("builtin", scene=scene, views=views[:2], lighting_randomization=object())
    with pytest.raises(TypeError, match="Mapping"):
        evaluate(lambda left, right: [1, 2], scene=scene, views=views[:2])
    # a record without the fields: the message names them
    for bad in ({"ul": 1.0}, (160.0, 120.0), "red", {"ul": "a", "vl": 1, "ur": 1, "vr": 1}):
        with pytest.raises(TypeError, match=r"ul, vl, ur, vr .*cov"):
            evaluate(lambda left, right, d=bad: {"red": d}, scene=scene, views=views[:2])
    with pytest.raises(ValueError, match="non-finite"):
        evaluate(lambda left, right: {"red": {"ul": math.nan, "vl": 1, "ur": 1, "vr": 1}},
                 scene=scene, views=views[:2])
    with pytest.raises(ValueError, match="cov must be"):
        evaluate(lambda left, right: {"red": {"ul": 1, "vl": 1, "ur": 1, "vr": 1,
                                              "cov": np.eye(2)}}, scene=scene, views=views[:2])
    with pytest.raises(ValueError, match="views"):
        make_views(scene, 0)


def test_unknown_landmark_names_are_refused_with_the_scenes_names(scene, views, cached):
    """A detector that names a landmark the scene does not have (here: the built-in one's
    detections renamed) is refused, not scored as false detections; the message lists the
    scene's landmarks."""
    def renamed(left, right):
        return {f"landmark_{n}": d for n, d in cached(left, right).items()}
    names = list(scene.landmarks)
    with pytest.raises(ValueError, match="landmark_") as err:
        evaluate(renamed, scene=scene, views=views[:12], seed=3)
    assert all(repr(n) in str(err.value) for n in names)
    from sim.evaluate import as_detections
    assert as_detections({}, names) == {}
    uv, cov = as_detections({"red": {"ul": 1, "vl": 2, "ur": 0.5, "vr": 2}}, names)["red"]
    assert uv.tolist() == [1, 2, 0.5, 2] and cov is None


def test_false_detections_by_landmark_and_by_surface(scene, views, base, wrap):
    """A detector that adds one fake "blue" at the image centre of every frame: the card
    files every fake that is not at a landmark under "blue", and each lies on what the
    segmentation says is there; the built-in detector's own card has none of them."""
    fake = {"ul": 160.0, "vl": 120.0, "ur": 150.0, "vr": 120.0}
    card = evaluate(wrap(lambda d: {**d, "blue": fake}), scene=scene, views=views, seed=3)
    by_name = card.false_by_landmark()
    assert set(by_name) == set(scene.landmarks)
    d = card.dets
    n_fake_false = int(np.sum((d["name"] == "blue") & (d["status"] == "false")))
    assert n_fake_false > 0.8 * len(views)
    assert by_name["blue"] == n_fake_false
    assert sum(by_name.values()) == int(np.sum(d["status"] == "false"))
    surfaces = card.false_by_surface()
    assert sum(surfaces.values()) == int(np.sum(d["status"] == "false"))
    assert surfaces.get("noise") == sum(v.kind == "noise" for v in views)
    # what the segmentation has at the image centre, for one rendered false fake
    i = int(np.flatnonzero((d["name"] == "blue") & (d["status"] == "false") & d["scene_frame"])[0])
    v = views[int(d["view"][i])]
    ids = scene.geom_ids(np.asarray(v.pose), v.pan)[0]
    from sim.evaluate import geom_kinds
    patch = geom_kinds(scene)[np.where(ids[119:122, 159:162] >= 0, ids[119:122, 159:162], -1)]
    assert d["surface"][i] in set(patch.ravel())
    assert sum(base.false_by_landmark().values()) == int(np.sum(base.dets["status"] == "false"))


def test_script_help_and_tiny_run(tmp_path):
    script = Path(__file__).resolve().parents[1] / "scripts" / "evaluate.py"
    r = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "--detector" in r.stdout
    r = subprocess.run([sys.executable, str(script), "--detector", "builtin", "--camera",
                        "ideal", "--views", "8", "--quiet", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    card = json.loads((tmp_path / "card.json").read_text())
    assert card["meta"]["views"] == 8 and card["meta"]["camera"] == "ideal"
    assert (tmp_path / "card.png").stat().st_size > 1000
    assert "| range m |" in (tmp_path / "card.md").read_text()


def test_one_command_scores_the_robocup_world(tmp_path):
    """stereo-soccer evaluate --world robocup: the cluttered protocol's card (recall,
    wrong landmarks, false detections by surface and by landmark) from the installed
    subcommand; a bad argument leaves nothing on disk."""
    r = subprocess.run([sys.executable, "-m", "sim", "evaluate", "--world", "robocup",
                        "--views", "6", "--seed", "1", "--quiet", "--out", str(tmp_path / "rc")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    card = json.loads((tmp_path / "rc" / "card.json").read_text())
    assert card["meta"]["views_version"] == "clutter-v1" and card["meta"]["world"] == "robocup"
    assert card["meta"]["views"] == 6 and card["meta"]["lighting"] == "randomised"
    for key in ("recall_80pct_visible_2m", "wrong_assignments", "false_by_surface",
                "false_by_landmark", "criteria"):
        assert key in card
    assert "false detections by what they lie on" in (tmp_path / "rc" / "card.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "sim", "evaluate", "--views", "0",
                          "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode != 0 and "--views" in bad.stderr and not (tmp_path / "bad").exists()
