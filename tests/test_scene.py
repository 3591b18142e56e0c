"""SoccerScene: the MJCF assets, the config edits, and rendering checked against the rig.

The independent truth is MuJoCo's own segmentation rendering: the centroid of each
landmark sphere's mask must sit on the StereoRig's exact projection of its centre.
"""
import math
import os
import pickle
import subprocess
import sys

import sim  # first: it chooses the headless GL backend before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from localization import world_to_robot
from sim import SceneConfig, SoccerScene
from sim.scene import assets_dir

IDEAL = SceneConfig(camera="ideal")  # exact renders, for comparisons with MuJoCo's own


@pytest.fixture(scope="module")
def scene(ideal_scene):
    """These tests check exact geometry against MuJoCo and the rig: the ideal camera (the
    realistic default camera is measured in test_pixel_error, test_camera, test_exposure)."""
    return ideal_scene


def _names(model, objtype, count):
    return [mujoco.mj_id2name(model, objtype, i) for i in range(count)]


def sample_views(scene, rng, n):
    """``n`` random (pose, pan) in the field, each aimed so that some landmark is
    roughly in view, with a non-zero pan over the whole pan range."""
    cfg, rig = scene.config, scene.rig
    pos = cfg.landmark_positions()
    views = []
    for _ in range(n):
        xy = rng.uniform([-cfg.field_length / 2, -cfg.field_width / 2],
                         [cfg.field_length / 2, cfg.field_width / 2]) * 0.9
        target = pos[rng.integers(len(pos))]
        bearing = math.atan2(target[1] - xy[1], target[0] - xy[0])
        pan = rng.uniform(-1, 1) * math.radians(cfg.pan_limit_deg)
        heading = bearing - pan + rng.uniform(-0.4, 0.4) * rig.hfov
        views.append((np.array([xy[0], xy[1], heading]), pan))
    return views


def centroid_errors(scene, views, min_range=0.5, max_range=2.5, margin=4.0):
    """Rendered mask centroid minus projected feature point, ``(k, 4)`` over the
    landmarks fully in view (inside both images by ``margin`` px, mask off the border,
    mask area within 25 % of the sphere's disc), plus the number of candidates."""
    rig = scene.rig
    radii = {lm.name: lm.radius for lm in scene.config.landmarks}
    errors, candidates, points = [], 0, []
    for pose, pan in views:
        truth = scene.true_pixels(pose, pan)
        masks = scene.landmark_masks(pose, pan)
        for name, uv in truth.items():
            head = rig.robot_to_head(
                world_to_robot(pose, scene.landmarks[name].position), pan)
            if not (min_range <= head[0] <= max_range):
                continue
            # Ignore landmarks whose disc could touch the border.
            disc = rig.f * radii[name] / head[0]
            if not rig.in_image(uv, margin + disc):
                continue
            candidates += 1
            err = []
            for mask, (u, v) in zip(masks[name], (uv[:2], uv[2:])):
                vs, us = np.nonzero(mask)
                edge = (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
                if edge or abs(len(us) / (math.pi * disc**2) - 1) > 0.25:
                    break  # partly hidden by another landmark: not a clean sample
                err += [us.mean() - u, vs.mean() - v]
            else:
                errors.append(err)
                points.append(uv)
    return np.array(errors).reshape(-1, 4), candidates, np.array(points).reshape(-1, 4)


def scale_error(rig, err, points):
    """Least-squares slope of the u centroid error against ``u - ou``: about
    ``-(relative error of f)``. (u has the lever arm; pixels are square. A sphere's
    image is centred slightly outward of its centre's image, by ~(r/X)^2, ~0.1 %.)"""
    du = np.r_[points[:, 0], points[:, 2]] - rig.ou
    eu = np.r_[err[:, 0], err[:, 2]]
    return du @ eu / (du @ du)


# --- the model --------------------------------------------------------------
def test_compiles_without_warnings_and_everything_is_named():
    messages = []
    old = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        with SoccerScene(IDEAL) as s:
            m = s.model
            d = mujoco.MjData(m)
            mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
            mujoco.mj_forward(m, d)
    finally:
        mujoco.set_mju_user_warning(old)
    assert messages == []
    assert all(w.number == 0 for w in d.warning)
    kinds = [(mujoco.mjtObj.mjOBJ_BODY, m.nbody), (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom),
             (mujoco.mjtObj.mjOBJ_JOINT, m.njnt), (mujoco.mjtObj.mjOBJ_CAMERA, m.ncam),
             (mujoco.mjtObj.mjOBJ_LIGHT, m.nlight), (mujoco.mjtObj.mjOBJ_MATERIAL, m.nmat)]
    for objtype, count in kinds:
        names = _names(m, objtype, count)
        assert all(names), (objtype, names)
        assert len(set(names)) == len(names)
    assert {"cam_left", "cam_right", "top"} <= set(_names(m, mujoco.mjtObj.mjOBJ_CAMERA, m.ncam))
    # No shadows, no MSAA; the pan hinge reaches at least +-90 deg.
    assert m.vis.quality.shadowsize == 0 and m.vis.quality.offsamples == 0
    assert m.jnt_range[m.joint("head_pan").id][1] >= math.pi / 2
    assert not np.any(m.light_castshadow)


def test_assets_standalone_match_default_config():
    """field.xml/robot.xml carry the default config's numbers: compiling scene.xml
    as it is gives the same geometry as SoccerScene() builds through MjSpec."""
    raw = mujoco.MjModel.from_xml_path(str(assets_dir() / "scene.xml"))
    with SoccerScene(IDEAL) as s:
        built = s.model
        for objtype, count, fields in [
                (mujoco.mjtObj.mjOBJ_GEOM, raw.ngeom, ("geom_size", "geom_pos", "geom_rgba")),
                (mujoco.mjtObj.mjOBJ_BODY, raw.nbody, ("body_pos",)),
                (mujoco.mjtObj.mjOBJ_CAMERA, raw.ncam, ("cam_pos", "cam_fovy", "cam_quat"))]:
            names = _names(raw, objtype, count)
            assert sorted(names) == sorted(_names(built, objtype, count))
            for i, name in enumerate(names):
                j = mujoco.mj_name2id(built, objtype, name)
                for f in fields:
                    np.testing.assert_allclose(getattr(raw, f)[i], getattr(built, f)[j],
                                               atol=1e-9, err_msg=f"{name}.{f}")
        for i, name in enumerate(_names(raw, mujoco.mjtObj.mjOBJ_MATERIAL, raw.nmat)):
            np.testing.assert_allclose(raw.mat_rgba[i], built.material(name).rgba)
            assert raw.mat_specular[i] == 0  # no highlights that wash colours out
        assert raw.key("home").qpos.tolist() == [0, 0, 0, 0]


@pytest.mark.parametrize("name", ["field.xml", "robot.xml"])
def test_each_asset_loads_on_its_own(name):
    m = mujoco.MjModel.from_xml_path(str(assets_dir() / name))
    assert m.ngeom > 0


def test_landmarks_and_rig_come_from_config(scene):
    cfg = scene.config
    assert scene.rig == cfg.make_rig()
    assert list(scene.landmarks) == [lm.name for lm in cfg.landmarks]
    assert len(scene.landmarks) >= 4
    for lm in cfg.landmarks:
        got = scene.landmarks[lm.name]
        np.testing.assert_array_equal(got.position, lm.position)
        assert got.rgba == lm.rgba
        np.testing.assert_allclose(scene.model.body("landmark_" + lm.name).pos, lm.position)
    # Globally distinct by colour: no two landmark hues alike, none white/grey.
    rgb = np.array([lm.rgba[:3] for lm in cfg.landmarks])
    assert np.all(rgb.max(1) - rgb.min(1) > 0.5)
    d = np.linalg.norm(rgb[:, None] - rgb[None], axis=-1)
    assert np.all(d[~np.eye(len(rgb), dtype=bool)] > 0.5)
    with pytest.raises(ValueError):
        scene.landmarks["red"].position[0] = 0.0  # read-only
    m = scene.model
    # Goals, lines and poles are white/grey: never a landmark hue.
    for name in ("line", "goal", "goal_net", "pole"):
        rgba = m.material(name).rgba
        assert rgba[:3].max() - rgba[:3].min() < 0.05, name
    head = m.body("head")
    np.testing.assert_allclose(head.pos, [scene.rig.xc, 0, scene.rig.cam_height])
    np.testing.assert_allclose(m.camera("cam_left").pos, [0, scene.rig.baseline / 2, 0])
    np.testing.assert_allclose(m.camera("cam_right").pos, [0, -scene.rig.baseline / 2, 0])
    # The stereo pair is drawn side by side into one buffer (sim.render.StereoRenderer).
    assert (m.vis.global_.offheight, m.vis.global_.offwidth) == (scene.rig.height,
                                                                 2 * scene.rig.width)


# --- rendering --------------------------------------------------------------
def test_render_basics(scene):
    pose = [0.2, -0.1, 2.8]
    left, right = scene.render_stereo(pose, 0.3)
    assert left.shape == right.shape == (240, 320, 3)
    assert left.dtype == right.dtype == np.uint8
    assert not np.array_equal(left, right)  # two viewpoints 3 cm apart
    assert not np.shares_memory(left, right)
    left2, right2 = scene.render_stereo(pose, 0.3)
    np.testing.assert_array_equal(left, left2)  # deterministic
    np.testing.assert_array_equal(right, right2)
    assert not np.shares_memory(left, left2)
    keep = left2.copy()
    left.fill(0)  # a caller scribbling on one result must not touch the next
    left3, _ = scene.render_stereo(pose, 0.3)
    np.testing.assert_array_equal(left3, keep)
    # The pan joint moves the view.
    panned, _ = scene.render_stereo(pose, -0.3)
    assert np.mean(np.any(panned != keep, axis=-1)) > 0.01


def test_image_orientation_and_pan_direction(scene):
    """Row 0 is the top (a landmark above the cameras has v < ov), u points right
    (a landmark to the robot's left has small u) and a positive (left) pan moves
    the image content right."""
    red = scene.landmarks["red"].position
    pose = np.array([red[0] + 1.0, red[1], math.pi])  # 1 m in front, facing it
    def centroid(pan):
        mask = scene.landmark_masks(pose, pan)["red"][0]
        vs, us = np.nonzero(mask)
        return us.mean(), vs.mean()
    u0, v0 = centroid(0.0)
    assert v0 < scene.rig.ov - 5  # above the horizon: up in the image
    u1, _ = centroid(0.2)
    assert u1 > u0 + 30
    # Step the robot to its right: the landmark is now to its left, left in the image.
    pose_r = pose + [0.0, 0.2, 0.0]  # facing -x, the robot's left is -y; +y is its right
    mask = scene.landmark_masks(pose_r, 0.0)["red"][0]
    assert np.nonzero(mask)[1].mean() < u0 - 30


def test_segmentation_is_the_sphere_only(scene):
    red = scene.landmarks["red"].position
    pose = np.array([red[0] + 0.8, red[1], math.pi])
    labels_l, labels_r = scene.segment_stereo(pose)
    assert labels_l.shape == (240, 320) and np.issubdtype(labels_l.dtype, np.integer)
    assert set(np.unique(labels_l)) <= {-1, 0, 1, 2, 3}
    vs, us = np.nonzero(labels_l == 0)
    disc = scene.rig.f * scene.config.landmarks[0].radius / (0.8 - scene.rig.xc)
    # The pole (below the sphere) is not labelled: the mask is a disc, not a stick.
    assert vs.max() - vs.min() == pytest.approx(2 * disc, abs=2.0)
    assert len(us) == pytest.approx(math.pi * disc**2, rel=0.1)
    # The colour image shows the landmark's colour where the mask is.
    left, _ = scene.render_stereo(pose)
    mean_rgb = left[labels_l == 0].mean(0)
    assert mean_rgb[0] > 2 * max(mean_rgb[1], mean_rgb[2])


def test_mask_centroids_match_rig_projection(scene):
    """Pins f, the principal point (pixel-centre convention), the baseline sign and
    the pan direction to within a fraction of a pixel."""
    views = sample_views(scene, np.random.default_rng(0), 120)
    err, candidates, points = centroid_errors(scene, views)
    assert len(err) >= 80 and len(err) >= 0.8 * candidates
    dist = np.hypot(np.r_[err[:, 0], err[:, 2]], np.r_[err[:, 1], err[:, 3]])
    assert np.median(dist) <= 0.35
    assert np.percentile(dist, 95) <= 1.0
    # No systematic offset in either axis (a half-pixel convention error would show)
    # and no scale error: f is right to 0.2 % (0.3 px at the image edge).
    assert np.all(np.abs(np.median(err, axis=0)) <= 0.15)
    assert abs(scale_error(scene.rig, err, points)) <= 0.002


def test_config_change_changes_render_and_rig():
    cfg = SceneConfig(baseline=0.06, fovy_deg=60.0, width=160, height=120)
    with SoccerScene(cfg) as s, SoccerScene(IDEAL) as ref:
        assert s.rig.baseline == 0.06 and s.rig.width == 160 and s.rig.height == 120
        assert s.rig.f == pytest.approx(60 / math.tan(math.radians(30)))
        assert s.rig.f != ref.rig.f
        pose = [0.0, 0.0, math.pi]
        left, right = s.render_stereo(pose)
        assert left.shape == (120, 160, 3)
        np.testing.assert_allclose(s.model.camera("cam_left").pos[1], 0.03)
        assert s.model.cam_fovy[s.model.camera("cam_left").id] == pytest.approx(60.0)
        views = sample_views(s, np.random.default_rng(1), 40)
        err, candidates, _ = centroid_errors(s, views, margin=2.0)
        assert len(err) >= 20 and len(err) >= 0.8 * candidates
        dist = np.hypot(np.r_[err[:, 0], err[:, 2]], np.r_[err[:, 1], err[:, 3]])
        assert np.median(dist) <= 0.35


def test_other_field_and_landmarks():
    lms = (sim.LandmarkSpec("cyan", (0.0, 1.2, 0.2), (0.05, 0.8, 0.9, 1.0), radius=0.04),
           sim.LandmarkSpec("orange", (1.5, 0.0, 0.2), (0.95, 0.45, 0.05, 1.0)))
    cfg = SceneConfig(field_length=3.0, field_width=2.2, landmarks=lms, light_level=0.5,
                      focal_px=250.0)
    with SoccerScene(cfg) as s:
        assert list(s.landmarks) == ["cyan", "orange"]
        assert s.rig.f == pytest.approx(250.0)
        m = s.model
        assert m.geom("line_side_pos_y").size[0] == pytest.approx(1.5)
        assert m.body("goal_pos_x").pos[0] == pytest.approx(1.5)
        assert m.geom("landmark_cyan_sphere").size[0] == pytest.approx(0.04)
        with pytest.raises(KeyError):
            m.body("landmark_red")
        with SoccerScene(IDEAL) as ref:
            assert m.light("sun").diffuse[0] == pytest.approx(0.5 * ref.model.light("sun").diffuse[0])
        pose = [0.0, 0.0, math.pi / 2]  # facing cyan
        uv = s.true_pixels(pose)["cyan"]
        vs, us = np.nonzero(s.landmark_masks(pose)["cyan"][0])
        assert us.mean() == pytest.approx(uv[0], abs=0.5)
        assert vs.mean() == pytest.approx(uv[1], abs=0.5)
        assert np.all(np.isnan(s.true_pixels(pose)["orange"]))  # behind, to the right
        top = s.render_topdown(pose)
        assert top.shape == (240, 320, 3)


def test_palette_detects_rendered_landmarks(scene):
    from localization.vision import detect_landmarks
    assert scene.palette is scene.palette  # built once, lazily
    assert tuple(scene.palette.names) == tuple(scene.landmarks)
    pose, pan = [0.2, 0.0, math.pi], 0.0  # red and yellow in view, about 1.3 m away
    dets = detect_landmarks(*scene.render_stereo(pose, pan), scene.palette)
    assert set(dets) == {"red", "yellow"}
    truth = scene.true_pixels(pose, pan)
    for name, det in dets.items():
        np.testing.assert_allclose([det.ul, det.vl, det.ur, det.vr], truth[name], atol=0.5)


def test_true_pixels_nan_behind(scene):
    red = scene.landmarks["red"].position
    tp = scene.true_pixels([red[0] + 1.0, red[1], 0.0])  # facing away from red
    assert np.all(np.isnan(tp["red"]))
    tp = scene.true_pixels([red[0] + 1.0, red[1], math.pi])
    assert np.all(np.isfinite(tp["red"])) and tp["red"][0] > tp["red"][2]  # u_l > u_r


def test_topdown_shows_robot(scene):
    a = scene.render_topdown([0.0, 0.0, 0.0])
    b = scene.render_topdown([0.5, 0.3, 1.0])
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    assert not np.array_equal(a, b)
    assert scene.render_topdown(size=(120, 160)).shape == (120, 160, 3)
    assert scene.render_topdown(size=(480, 640)).shape == (480, 640, 3)  # beyond the camera buffer
    with pytest.raises(ValueError, match="size"):
        scene.render_topdown(size=(0, 100))
    with pytest.raises(ValueError, match="size"):
        scene.render_topdown(size=240)


# --- errors, pickling, lifetime ----------------------------------------------
@pytest.mark.parametrize("pose", [[0, 0], [0, 0, 0, 0], [0, np.nan, 0], [np.inf, 0, 0],
                                  "abc", [[0, 0, 0]]])
def test_bad_pose_raises(scene, pose):
    with pytest.raises(ValueError, match="pose"):
        scene.render_stereo(pose)


@pytest.mark.parametrize("pan", [np.nan, np.inf, math.radians(121), -math.radians(121), "x",
                                 [0.1, 0.2]])
def test_bad_pan_raises(scene, pan):
    for method in (scene.render_stereo, scene.segment_stereo, scene.true_pixels):
        with pytest.raises(ValueError, match="pan"):
            method([0, 0, 0], pan)


def test_bad_config_raises():
    with pytest.raises(ValueError, match="config"):
        SoccerScene({"baseline": 0.03})


def test_pan_limit_from_config():
    with SoccerScene(SceneConfig(pan_limit_deg=90.0, camera="ideal")) as s:
        assert s.model.jnt_range[s.model.joint("head_pan").id][1] == pytest.approx(math.pi / 2)
        s.true_pixels([0, 0, 0], math.radians(90))
        with pytest.raises(ValueError, match="pan"):
            s.true_pixels([0, 0, 0], math.radians(91))


def test_pickle_fresh_and_used_scene():
    cfg = SceneConfig(width=160, height=120)
    s = SoccerScene(cfg)
    s2 = pickle.loads(pickle.dumps(s))  # before the first render
    assert s2.config == cfg and s2.rig == s.rig
    a = s.render_stereo([0.1, 0.2, 3.0], 0.1)
    s3 = pickle.loads(pickle.dumps(s))  # after it: the renderer is not pickled
    b = s3.render_stereo([0.1, 0.2, 3.0], 0.1)
    np.testing.assert_array_equal(a[0], b[0])
    for x in (s, s2, s3):
        x.close()
        x.close()  # idempotent


def _run(code, **env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM",
                                                              "DISPLAY", "WAYLAND_DISPLAY")}
    env.update(env_changes)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("close", ["s.close()", "pass", "del s"])
def test_headless_subprocess_has_clean_stderr(close):
    code = ("import sim; s = sim.SoccerScene(); l, r = s.render_stereo([0, 0, 0]); "
            f"s.render_topdown(); assert l.shape == (240, 320, 3); {close}")
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""


def test_user_gl_choice_is_respected_and_failure_is_clear():
    # GLFW needs a display; there is none in this environment, so the user's
    # choice must be kept (not silently replaced by EGL) and fail clearly.
    code = ("import os, sim; assert os.environ['MUJOCO_GL'] == 'glfw'\n"
            "try:\n    sim.SoccerScene().render_stereo([0, 0, 0])\n"
            "except RuntimeError as e:\n    print('RuntimeError:', e)\n")
    res = _run(code, MUJOCO_GL="glfw")
    assert res.returncode == 0, res.stderr
    assert "RuntimeError:" in res.stdout and "MUJOCO_GL=glfw" in res.stdout
    res = _run("import sim; sim.SoccerScene()", MUJOCO_GL="bogus")
    assert res.returncode != 0
    assert "RuntimeError" in res.stderr and "MUJOCO_GL=bogus" in res.stderr


# --- the side-by-side stereo renderer against mujoco.Renderer -----------------
def test_side_by_side_pair_equals_mujoco_renderer(scene):
    """sim.render.StereoRenderer draws both cameras into one buffer; the pixels and the
    segmentation must be exactly those of mujoco.Renderer drawing each camera alone."""
    import mujoco

    m = scene.model
    rng = np.random.default_rng(7)
    with mujoco.Renderer(m, scene.rig.height, scene.rig.width) as ref:
        for _ in range(4):
            pose = [rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi)]
            pan = rng.uniform(-1.5, 1.5)
            left, right = scene.render_stereo(pose, pan)
            lab_l, lab_r = scene.segment_stereo(pose, pan)
            d = mujoco.MjData(m)
            d.qpos[[m.jnt_qposadr[m.joint(j).id] for j in
                    ("robot_x", "robot_y", "robot_yaw", "head_pan")]] = (*pose, pan)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for cam, img, lab in (("cam_left", left, lab_l), ("cam_right", right, lab_r)):
                ref.update_scene(d, camera=cam)
                np.testing.assert_array_equal(img, ref.render())
                ref.enable_segmentation_rendering()
                seg = ref.render()
                ref.disable_segmentation_rendering()
                is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
                sphere = np.zeros(m.ngeom, bool)
                for name in scene.landmarks:
                    sphere[m.geom(f"landmark_{name}_sphere").id] = True
                expect = is_geom & sphere[np.where(is_geom, seg[..., 0], 0)]
                np.testing.assert_array_equal(lab >= 0, expect)


def test_one_camera_after_the_other_equals_mujoco_renderer():
    """A render wider than half the buffer (the default camera's supersampled size) is
    drawn one camera after the other into the buffer's corner: exactly mujoco.Renderer's
    pixels, in the textured robocup world too."""
    import mujoco

    from sim.scene import SoccerScene

    with SoccerScene(SceneConfig(world="robocup")) as s:
        r = s._stereo_renderer()
        assert not r.side_by_side(2, 0)
        m = s.model
        d = mujoco.MjData(m)
        d.qpos[[m.jnt_qposadr[m.joint(j).id] for j in
                ("robot_x", "robot_y", "robot_yaw", "head_pan")]] = (0.3, -0.2, 2.8, 0.3)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        left, right = r.render(d, scale=2)
        seen = []
        got = r.render_each((d, d), lambda i, img: seen.append(i) or img.copy(), scale=2)
        assert seen == [0, 1]
        with mujoco.Renderer(m, 2 * s.rig.height, 2 * s.rig.width) as ref:
            for cam, img, again in (("cam_left", left, got[0]), ("cam_right", right, got[1])):
                ref.update_scene(d, camera=cam)
                expect = ref.render()
                np.testing.assert_array_equal(img, expect)
                np.testing.assert_array_equal(again, expect)
