"""Vision in the robocup world, against MuJoCo's segmentation: colour calibration
(sim.calibration), distractors, the occlusion policy and the scorecard's cluttered protocol
(sim.evaluate, clutter-v1). Fixed seeds, a few views each."""
import math

import numpy as np
import pytest

from localization.vision import ColourClass, OcclusionPolicy, Palette, detect_landmarks
from sim.calibration import calibrate_palette, calibration_views, shipped_palette
from sim.evaluate import CLUTTER_VERSION, View, evaluate, make_clutter_views
from sim.config import SceneConfig
from sim.lighting import Lighting, LightingRandomization
from sim.vision_presets import WORLD_GATES, collect_pixel_errors, default_pixel_noise_model, \
    landmark_shapes, pixel_noise_path, scene_detector


@pytest.fixture(scope="module")
def robocup():
    from sim.scene import SoccerScene

    with SoccerScene(SceneConfig(world="robocup")) as s:
        yield s


def _recalls(scene, palettes, views, seed):
    """Share of the landmarks fully inside both images (>= 20 segmented pixels, not at the
    border) that each palette's detector finds within 3 px of the true pixels; and the
    number of its other detections."""
    shapes, gate = landmark_shapes(scene.config), WORLD_GATES["robocup"]
    hits, false, n = dict.fromkeys(palettes, 0), dict.fromkeys(palettes, 0), 0
    for i, v in enumerate(views):
        scene.set_lighting(v.lighting or Lighting())
        kw = {"robots": v.robots, "ball": v.ball}
        left, right = scene.render_stereo(v.pose, v.pan, rng=np.random.default_rng(seed + i), **kw)
        labels = scene.segment_stereo(v.pose, v.pan, **kw)
        tp = scene.true_pixels(v.pose, v.pan)
        expected = [name for j, name in enumerate(scene.landmarks) if all(
            np.count_nonzero(lab == j) >= 20
            and j not in np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]) for lab in labels)]
        n += len(expected)
        for key, pal in palettes.items():
            dets = detect_landmarks(left, right, pal, rig=scene.rig, shapes=shapes, **gate)
            ok = {nm for nm, d in dets.items() if nm in expected
                  and np.all(np.abs(np.array(d[:4]) - tp[nm]) < 3)}
            hits[key] += len(ok)
            false[key] += len(dets) - len(ok)
    scene.set_lighting(Lighting())
    return {k: h / n for k, h in hits.items()}, false, n


def test_palette_calibrated_on_four_frames_finds_the_landmarks_under_that_lighting(robocup):
    """(i) The documented calibration step: 4 labelled frames under the hall's lighting,
    then 16 new views (new poses, clutter and camera noise) under the same lighting."""
    fitted = calibrate_palette(robocup, 4, np.random.default_rng(1))
    rec, false, n = _recalls(robocup, {"fitted": fitted, "nominal": robocup.nominal_palette},
                             calibration_views(robocup, 16, np.random.default_rng(11)), 100)
    assert n >= 15
    assert rec["fitted"] >= 0.85 and false["fitted"] == 0
    assert rec["fitted"] > rec["nominal"]  # calibration is worth doing (nominal: ~0.7)


def test_shipped_palette_survives_warm_lighting_where_fixed_fits_degrade(robocup):
    """(ii) Warm halogen light (3500-3800 K, within the default randomisation): the shipped
    palette (fitted over the default randomisation) keeps its recall; one fitted under the
    neutral lighting alone, and the nominal ``Palette.from_rgb``, lose much of theirs."""
    fixed = calibrate_palette(robocup, 4, np.random.default_rng(1))
    warm = LightingRandomization(colour_temperature_k=(3500.0, 3800.0))
    views = calibration_views(robocup, 16, np.random.default_rng(13), lighting_randomization=warm)
    rec, false, n = _recalls(robocup, {"shipped": shipped_palette("robocup"), "fixed": fixed,
                                       "nominal": robocup.nominal_palette}, views, 300)
    assert n >= 15
    assert rec["shipped"] >= 0.9 and false["shipped"] == 0
    assert rec["fixed"] <= rec["shipped"] - 0.3  # measured 0.29 vs 1.0
    assert rec["nominal"] <= rec["shipped"] - 0.3  # measured 0.47


def _look(cam_xy, target_xy):
    d = np.asarray(target_xy, float) - cam_xy
    return (float(cam_xy[0]), float(cam_xy[1]), math.atan2(d[1], d[0]))


def _distractor_views(scene):
    """The camera aims at the red, yellow and blue landmarks (the goals behind the last two)
    with the orange ball just in front of the landmark, beside it in the image, and the
    three robots (red and blue team markers) in view."""
    views = []
    for k in range(9):
        name = ("red", "yellow", "blue")[k % 3]
        lm = np.asarray(scene.landmarks[name].position[:2])
        toward = -np.sign(lm[0])  # from the landmark into the field
        cam = lm + np.array([toward * (0.5 + 0.1 * k), 0.2 * ((k % 5) - 2)])
        fwd = (lm - cam) / np.linalg.norm(lm - cam)
        side = np.array([-fwd[1], fwd[0]])
        ball = lm - 0.25 * fwd + (0.06 if k % 2 else -0.06) * side
        robots = np.array([[*(cam + 0.45 * fwd + 0.15 * side), 0.3 * k],
                           [*(cam + 0.7 * fwd - 0.2 * side), 1.0 + k],
                           [*(cam + 0.9 * fwd + 0.3 * side), 2.0]])
        views.append(View(_look(cam, lm), 0.0, kind="aimed", target=name, image_seed=k,
                          robots=robots, ball=ball))
    return views


def _ball_views(scene):
    """The ball alone in mid-field, 0.4-0.8 m ahead (the other robots at home)."""
    return [View((-d, 0.3, 0.0), 0.0, kind="random", image_seed=20 + i,
                 robots=np.array(scene.robot_home), ball=np.array([0.0, 0.3]))
            for i, d in enumerate((0.4, 0.6, 0.8))]


def test_ball_goals_and_robots_are_never_reported(robocup):
    """Every detection of the scene's detector sits on its landmark in the segmentation;
    a detector without the colour table and the physical gates (an orange-accepting red
    class, no sphere size or height check) reports the ball there: the check can fail."""
    views = _distractor_views(robocup) + _ball_views(robocup)
    card = _clutter_card(scene_detector(robocup), robocup, views)
    assert card.false_by_surface() == {} and card.wrong_assignments() == 0
    assert card.distractor_reports() == 0
    assert card.recall(min_visible=0.8) >= 0.85
    nominal = robocup.nominal_palette.classes
    lax = Palette.from_classes([ColourClass("red", 12.0, 30.0)] + list(nominal[1:]))
    naive = _clutter_card(lambda l, r: detect_landmarks(l, r, lax, rig=robocup.rig,
                                                        min_core_fraction=0.0), robocup, views)
    assert naive.false_by_surface().get("ball", 0) >= 1 and naive.distractor_reports() >= 1
    # ... and the card names the landmark the false detections were reported as
    assert naive.false_by_landmark()["red"] >= 1
    assert set(naive.false_by_landmark()) == set(robocup.landmarks)


def _clutter_card(detect, scene, views):
    return evaluate(detect, scene=scene, views=views, protocol=CLUTTER_VERSION)


def test_robot_hiding_more_than_half_a_landmark_gives_no_confident_wrong_centroid(robocup):
    """A robot between the camera and the red landmark (0.6 m away), moved along and across
    the line of sight: wherever MuJoCo says less than half of the sphere is visible in an
    image (and some of it in view), the landmark is not reported or its error is within
    3 sigma of its cov in every coordinate."""
    lm = np.asarray(robocup.landmarks["red"].position[:2])
    cam = lm + np.array([0.6, 0.05])
    pose = np.array(_look(cam, lm))
    fwd = (lm - cam) / np.linalg.norm(lm - cam)
    side = np.array([-fwd[1], fwd[0]])
    detect = scene_detector(robocup)
    tp = robocup.true_pixels(pose, 0.0)["red"]
    places = [(a, 0.0) for a in (0.2, 0.23, 0.26, 0.29)] + \
        [(0.2, lat) for lat in (-0.02, -0.015, -0.01, 0.01, 0.015, 0.02)]
    hidden = 0
    for along, lateral in places:
        robots = np.vstack([[*(cam + along * fwd + lateral * side), 0.0],
                            robocup.robot_home[1:]])
        frac = robocup.visible_fraction(pose, 0.0, robots=robots)["red"]
        if not (min(frac) < 0.5 and max(frac) > 0.0):
            continue
        hidden += 1
        left, right = robocup.render_stereo(pose, 0.0, rng=np.random.default_rng(7),
                                            robots=robots)
        det = detect(left, right).get("red")
        if det is not None:
            z = np.abs(np.array(det[:4]) - tp) / np.sqrt(np.diag(det.cov))
            assert np.all(z <= 3.0), (along, lateral, frac, z)
    assert hidden >= 6  # the placements do hide most of it


def test_clutter_views_are_seeded_and_place_occluders(robocup):
    a = make_clutter_views(robocup, 30, 3, lighting_randomization=LightingRandomization())
    b = make_clutter_views(robocup, 30, 3, lighting_randomization=LightingRandomization())
    assert all(np.array_equal(x.robots, y.robots) and x.pose == y.pose and x.lighting == y.lighting
               for x, y in zip(a, b))
    assert 3 <= sum(v.occluded is not None for v in a) <= 15
    assert len({v.lighting for v in a}) == 30
    with pytest.raises(ValueError, match="n must be"):
        make_clutter_views(robocup, 0)
    assert {v.kind for v in a} <= {"aimed", "random"}
    assert all(v.target is not None for v in a if v.kind == "aimed")


def test_occluded_views_are_scored_against_the_segmentation(robocup):
    """The scorecard on a few views: its truth rows match MuJoCo's visible fractions, the
    occluded views hide part of their landmark, and the policy's criterion holds."""
    views = [v for v in make_clutter_views(robocup, 60, 5) if v.occluded][:6]
    card = _clutter_card(scene_detector(robocup), robocup, views)
    t = card.truth
    fracs = [min(robocup.visible_fraction(np.asarray(v.pose), v.pan, robots=v.robots,
                                          ball=v.ball)[v.occluded]) for v in views]
    assert min(fracs) < 0.9  # some occluder does hide part of its landmark
    for vi, v in enumerate(views):
        row = (t["view"] == vi) & (t["name"] == v.occluded)
        if row.any():
            assert t["visible"][row][0] <= fracs[vi] + 1e-9
    assert card.occluded_confident_wrong() == 0 and card.wrong_assignments() == 0
    assert card.summary()["criteria"]["no_distractor_reported"]
    assert default_pixel_noise_model("robot_qvga") is not None


def test_robocup_detector_reports_the_robocup_pixel_noise_model(robocup):
    """The robocup scene's detector carries the model fitted in the robocup world (its own
    file), not the plain world's: a detection's cov is the robocup model's prediction and
    differs from the plain model's for the same detection. A world without a fitted file
    for a camera is a clear error that names the fit command."""
    plain = default_pixel_noise_model("robot_qvga")
    world = default_pixel_noise_model("robot_qvga", "robocup")
    assert pixel_noise_path("robot_qvga", "robocup").parent.name == "robocup"
    detect = scene_detector(robocup)
    assert detect.noise_model == world and world != plain
    lm = np.asarray(robocup.landmarks["red"].position[:2])
    pose = _look(lm + np.array([1.0, 0.1]), lm)
    det = detect(*robocup.render_stereo(pose, 0.0, rng=np.random.default_rng(2)))["red"]
    assert np.allclose(det.cov, world.predict(det))
    assert not np.allclose(det.cov[np.ix_([0, 2], [0, 2])],
                           plain.predict(det)[np.ix_([0, 2], [0, 2])], rtol=0.05)
    with pytest.raises(ValueError, match="fit_pixel_noise.py --preset webcam_jpeg --world robocup"):
        default_pixel_noise_model("webcam_jpeg", "robocup")
    with pytest.raises(ValueError, match="world must be"):
        default_pixel_noise_model("robot_qvga", "../robocup")


def test_pixel_error_views_in_robocup_draw_clutter_and_lights_and_restore_them(robocup):
    """collect_pixel_errors in the robocup world: seeded, every pair within 3 px of the
    truth, and the scene's lighting restored after the per-view draws."""
    before = robocup.lighting
    a = collect_pixel_errors(robocup, 3, 2, np.random.default_rng(5))
    assert robocup.lighting == before
    b = collect_pixel_errors(robocup, 3, 2, np.random.default_rng(5))
    assert len(a[0]) >= 2 and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert np.all(np.abs(np.array([d[:4] for d in a[0]]) - a[1]) < 3)


def test_trial_actors_move_seeded_and_only_in_the_robocup_world():
    from sim.experiment.observation import actor_tracks

    cfg = SceneConfig(world="robocup")
    r1, b1 = actor_tracks(cfg, 6, 0.1, np.random.default_rng(4))
    r2, b2 = actor_tracks(cfg, 6, 0.1, np.random.default_rng(4))
    assert r1.shape == (6, cfg.robot_count, 3) and b1.shape == (6, 2)
    assert np.array_equal(r1, r2) and np.array_equal(b1, b2)
    step = np.linalg.norm(np.diff(r1[:, :, :2], axis=0), axis=-1)
    assert np.all(step > 0) and np.all(step <= 0.25 * 0.1 + 1e-9)  # moving, at most top speed
    assert actor_tracks(SceneConfig(), 6, 0.1, np.random.default_rng(4)) == (None, None)
