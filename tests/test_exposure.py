"""Stages 1-2 of the camera in ``SoccerScene.render_stereo``: pixel integration
(supersampling) and the exposure along the motion, each against its physical definition.

Independent truth: the geometry of the sphere's image (an ellipse whose centre follows
from the rig's parameters), the variance ``L^2/12`` of a box blur of length ``L`` (with
``L`` from the rig's projection at the start and at the end of the exposure), the rolling
shutter's slant ``f omega t_readout``, and MuJoCo's own renderer, which every camera with
its stages off must reproduce bit for bit. Each test turns on only the stage under test.
"""
import math
import pickle

import sim  # first: it chooses the headless GL backend before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from localization import world_to_robot  # noqa: E402
from sim import LandmarkSpec, SceneConfig, SoccerScene  # noqa: E402
from sim import exposure as xp  # noqa: E402
from sim.camera import PRESETS, CameraModel, _inverse_oetf, _oetf  # noqa: E402
from sim.render import StereoRenderer  # noqa: E402
from sim.scene import build_spec  # noqa: E402

RED = (0.9, 0.05, 0.05, 1.0)
RADIUS = 0.025


def _red_only(height=0.15):
    """One red landmark (nothing else can enter its window)."""
    return (LandmarkSpec("red", (-1.15, 0.55, height), RED, radius=RADIUS),)


def _flat(camera, **kw):
    """A scene lit only by the landmark's emission: the sphere is a flat disc of colour on
    black, so the pixel values are its coverage."""
    return SoccerScene(SceneConfig(camera=camera, landmarks=_red_only(), light_level=1e-4, **kw))


def _facing(scene, dist, offset_px=0.0, pan=0.0, approach=0.0):
    """A pose ``dist`` m from the red landmark, from direction ``approach`` (rad, 0 = from
    +x), turned so that the landmark appears about ``offset_px`` right of the centre."""
    lm = scene.landmarks["red"].position
    xy = lm[:2] + dist * np.array([math.cos(approach), math.sin(approach)])
    bearing = math.atan2(lm[1] - xy[1], lm[0] - xy[0])
    return np.array([xy[0], xy[1], bearing - pan + math.atan(offset_px / scene.rig.f)])


def sphere_image_centre(rig, pose, pan, centre, radius):
    """``[u_l, v_l, u_r, v_r]``: the centre (= area centroid) of the ellipse a sphere
    projects to. Its silhouette is a cone of half-angle ``asin(radius / distance)`` about
    the direction of the centre; the ellipse's major axis runs radially from
    ``tan(alpha - beta)`` to ``tan(alpha + beta)`` (``alpha``: the centre's angle off the
    optical axis), so the centre lies slightly outward of the centre's projection."""
    h = rig.robot_to_head(world_to_robot(pose, centre), pan)
    out = []
    for side in (1.0, -1.0):  # left camera at head Y = +b/2
        X, Y, Z = h[0], h[1] - side * rig.baseline / 2, h[2]
        p = np.array([-Y / X, -Z / X])  # normalised image coordinates along u, v
        rho = math.hypot(*p)
        alpha, beta = math.atan(rho), math.asin(radius / math.sqrt(X * X + Y * Y + Z * Z))
        q = p * (0.5 * (math.tan(alpha + beta) + math.tan(alpha - beta)) / rho)
        out += [rig.ou + rig.f * q[0], rig.ov + rig.f * q[1]]
    return np.array(out)


def _disc_px(scene, pose, pan=0.0):
    X = scene.rig.robot_to_head(world_to_robot(pose, scene.landmarks["red"].position), pan)[0]
    return scene.rig.f * RADIUS / X


def _window(uv, r, pad_u, pad_v=4):
    u, v = uv
    return (int(v - r - pad_v), int(v + r + pad_v + 1), int(u - r - pad_u), int(u + r + pad_u + 1))


def _moments(w, box):
    """Centroid ``(u, v)`` and central second moments ``(uu, vv)`` of weights ``w`` on ``box``."""
    v0, v1, u0, u1 = box
    vs, us = np.mgrid[v0:v1, u0:u1]
    total = w.sum()
    cu, cv = (w * us).sum() / total, (w * vs).sum() / total
    return (np.array([cu, cv]),
            np.array([(w * (us - cu) ** 2).sum() / total, (w * (vs - cv) ** 2).sum() / total]))


def _redness(img, box, gamma=1.0):
    """Red minus the larger of green and blue, in linear light (the camera's decoding of
    its ``gamma``): zero on black, on grey
    (poles, goals) and on the carpet; a blur mixes it linearly where a red sphere meets
    black or grey."""
    v0, v1, u0, u1 = box
    x = xp.to_linear(np.ascontiguousarray(img[v0:v1, u0:u1]), gamma).astype(float)
    return np.clip(x[..., 0] - np.maximum(x[..., 1], x[..., 2]), 0.0, None)


def _reference(model, pose, pan, height, width, data=None):
    """``(left, right)`` from a bare mujoco.Renderer (one camera at a time)."""
    d = mujoco.MjData(model) if data is None else data
    d.qpos[[model.jnt_qposadr[model.joint(j).id] for j in
            ("robot_x", "robot_y", "robot_yaw", "head_pan")]] = (*pose, pan)
    mujoco.mj_kinematics(model, d)
    mujoco.mj_camlight(model, d)
    out = []
    with mujoco.Renderer(model, height, width) as ref:
        for cam in ("cam_left", "cam_right"):
            ref.update_scene(d, camera=cam)
            out.append(ref.render())
    return out


# --- every stage off: MuJoCo's render, bit for bit ------------------------------
@pytest.mark.parametrize("camera, motion", [
    ("ideal", (0.3, 0.1, 1.5, 1.5)),
    (CameraModel(), None),
    (CameraModel(subframes=16), (0.3, 0.1, 1.5, 1.5)),  # no exposure time: an instant
    (CameraModel(exposure_s=0.01, subframes=16), None),  # still: nothing moves
    (CameraModel(exposure_s=0.01, readout_s=0.02), (0.0, 0.0, 0.0, 0.0)),
])
def test_stages_off_are_bit_identical_to_mujoco(camera, motion):
    with SoccerScene(SceneConfig(camera=camera)) as s:
        rig = s.rig
        for pose, pan in (([0.2, -0.1, 2.8], 0.3), ([-0.5, 0.4, 0.2], -1.0)):
            got = s.render_stereo(pose, pan, motion=motion, rng=np.random.default_rng(0))
            for a, b in zip(got, _reference(s.model, pose, pan, rig.height, rig.width)):
                np.testing.assert_array_equal(a, b)


def test_camera_presets_resolve():
    default = SceneConfig.__dataclass_fields__["camera"].default  # a preset's name
    assert SceneConfig().camera is PRESETS[default]
    cfg = SceneConfig(camera="robot_qvga")
    assert cfg.camera is PRESETS["robot_qvga"]
    assert cfg.make_rig().dist_coeffs == PRESETS["robot_qvga"].dist_coeffs
    assert SceneConfig(camera="ideal").make_rig().dist_coeffs == (0.0,) * 5
    assert cfg.replace(seed=3).camera is PRESETS["robot_qvga"]
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    with pytest.raises(ValueError, match="robot_qvga"):  # the message lists the presets
        SceneConfig(camera="no_such_camera")
    with pytest.raises(ValueError, match="camera"):
        SceneConfig(camera=3)
    for seed in (-1, 1.5, True, "0"):
        with pytest.raises(ValueError, match="seed"):
            SceneConfig(seed=seed)


# --- stage 1: pixel integration -------------------------------------------------
def test_supersampling_integrates_the_pixel_area():
    """With k x k samples per pixel a sphere's edge pixels carry fractional coverage and
    its coverage centroid lands on the exact centre of its image: area sampling is
    unbiased and the k-times render keeps the principal point where the rig has it."""
    rng = np.random.default_rng(5)
    views = []
    with _flat(CameraModel(supersample=1)) as s1, _flat(CameraModel(supersample=4)) as s4:
        for _ in range(6):
            pan = rng.uniform(-1.0, 1.0)
            pose = _facing(s4, rng.uniform(0.5, 1.5), rng.uniform(-100, 100), pan,
                           rng.uniform(-1.2, 1.2))
            views.append((pose, pan))
        errors = {1: [], 4: []}
        for k, s in ((1, s1), (4, s4)):
            for pose, pan in views:
                truth = sphere_image_centre(s.rig, pose, pan, s.landmarks["red"].position, RADIUS)
                r = _disc_px(s, pose, pan)
                for img, uv in zip(s.render_stereo(pose, pan), (truth[:2], truth[2:])):
                    box = _window(uv, r, 3, 3)
                    w = img[box[0]:box[1], box[2]:box[3], 0].astype(float)
                    full = w.max()
                    partial = np.count_nonzero((w > 0) & (w < full))
                    if k == 1:
                        assert partial == 0  # point sampling: in or out
                    else:  # most of the ~2 pi r edge pixels are partly covered
                        assert partial >= 0.8 * 2 * math.pi * r
                    errors[k].append(_moments(w, box)[0] - uv)
    err1, err4 = np.abs(errors[1]), np.abs(errors[4])
    assert err4.max() <= 0.05
    assert err1.max() > 2 * err4.max()  # the 1x render is visibly worse: the test can fail


# --- stage 2: exposure ------------------------------------------------------------
@pytest.mark.parametrize("subframes", [16, 0])
@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_motion_blur_second_moment_grows_by_L2_over_12(subframes, gamma):
    """A pan during the exposure smears the blob along u by the box of length ``L``, the
    image displacement over the exposure: its variance along u grows by ``L^2/12`` (in
    linear light), its centroid and its variance along v stay."""
    T, rate = 0.010, 4.0
    cam = CameraModel(exposure_s=T, subframes=subframes, gamma=gamma,
                      raw_bits=8 if gamma == 1.0 else 12)
    with SoccerScene(SceneConfig(camera=cam)) as s:
        pose = _facing(s, 0.8)
        p = world_to_robot(pose, s.landmarks["red"].position)
        L = s.rig.project(p, rate * T / 2)[0] - s.rig.project(p, -rate * T / 2)[0]
        assert L > 10  # a long blur, so that 2 % is a sharp test
        uv = s.true_pixels(pose)["red"][:2]
        box = _window(uv, _disc_px(s, pose), L / 2 + 4)
        still, _ = s.render_stereo(pose)
        moving, _ = s.render_stereo(pose, motion=(0.0, 0.0, 0.0, rate))
        c0, m0 = _moments(_redness(still, box, gamma), box)
        c1, m1 = _moments(_redness(moving, box, gamma), box)
    assert m1[0] - m0[0] == pytest.approx(L * L / 12, rel=0.02)
    assert abs(m1[1] - m0[1]) < 0.2
    assert np.all(np.abs(c1 - c0) < 0.05)


@pytest.mark.parametrize("subframes", [16, 0])
def test_rolling_shutter_slants_a_pole(subframes):
    """Rows read out over ``R`` while the head pans at ``omega``: row r sees the pole
    ``f omega R (r/(H-1) - 1/2)`` further right, a slant of ``f omega R`` over the image
    height, and the middle row sees it where the still picture does."""
    R, rate = 0.030, 4.0
    cam = CameraModel(readout_s=R, subframes=subframes)
    with SoccerScene(SceneConfig(camera=cam, landmarks=_red_only(height=0.40))) as s:
        rig = s.rig
        pose = _facing(s, 1.0)
        uv = s.true_pixels(pose)["red"]
        still, _ = s.render_stereo(pose)
        moving, _ = s.render_stereo(pose, motion=(0.0, 0.0, 0.0, rate))
    uc = int(round(uv[0]))
    # Rows where the pole stands against the black sky: below the sphere, above the surround.
    background = still[:, uc - 45:uc - 25].max(axis=(1, 2))
    top = int(uv[1] + _disc_px(s, pose)) + 3
    bottom = top + int(np.argmax(background[top:] > 0)) - 2
    assert bottom - top > 60
    rows = np.arange(top, bottom)

    def pole_u(img):
        us = np.arange(uc - 22, uc + 23)
        w = img[top:bottom, us[0]:us[-1] + 1].astype(float).sum(-1)
        return (w * us).sum(1) / w.sum(1)

    fit_still = np.polyfit(rows, pole_u(still), 1)
    fit = np.polyfit(rows, pole_u(moving), 1)
    assert abs(fit_still[0]) * (rig.height - 1) < 0.1  # a vertical pole
    assert fit[0] * (rig.height - 1) == pytest.approx(rig.f * rate * R, rel=0.02)
    assert abs(np.polyval(fit, rig.ov) - np.polyval(fit_still, rig.ov)) < 0.1


@pytest.mark.parametrize("exposure_s", [PRESETS["robot_qvga"].exposure_s, 0.010])
def test_image_space_approximation_matches_subframes(exposure_s):
    """``subframes = 0`` (one render at mid-exposure, blurred along the image motion of
    the centre) puts blob centroids within 0.05 px of the exact sub-frame integration, at
    the env's fastest motion (0.3 m/s, 1.5 rad/s turn + 1.5 rad/s pan), near and far, at
    the centre and towards the image edge. Both renders are 3x supersampled: a single 1x
    render's own aliasing (~0.1 px) would hide what is compared."""
    motion = (0.3, 0.0, 1.5, 1.5)
    models = {n: CameraModel(supersample=3, exposure_s=exposure_s, subframes=n) for n in (8, 0)}
    scenes = {n: SoccerScene(SceneConfig(camera=c)) for n, c in models.items()}
    try:
        diffs = []
        for dist, offset, pan in ((0.55, -100, 0.0), (0.9, 60, 0.3), (0.6, 110, 0.8)):
            pose = _facing(scenes[0], dist, offset, pan)
            truth = scenes[0].true_pixels(pose, pan)["red"]
            r = _disc_px(scenes[0], pose, pan)
            images = {n: s.render_stereo(pose, pan, motion=motion) for n, s in scenes.items()}
            for i in (0, 1):
                box = _window(truth[2 * i:2 * i + 2], r, 15)
                c = {n: _moments(_redness(images[n][i], box), box)[0] for n in images}
                diffs.append(c[0] - c[8])
    finally:
        for s in scenes.values():
            s.close()
    assert np.abs(diffs).max() <= 0.05


def test_stereo_offset_delays_the_right_exposure():
    """The right camera's exposure is centred ``stereo_offset_s`` after the left one's
    (which is at the pose given): during a pan its landmark moves by
    ``f pan_rate offset`` (times the projection's 1 + x^2), the left image stays."""
    offset, rate, pan = 0.010, 3.0, 0.2
    with _flat(CameraModel(supersample=4, stereo_offset_s=offset)) as s:
        pose = _facing(s, 0.8, 20.0, pan)
        centre = s.landmarks["red"].position
        still = s.render_stereo(pose, pan)
        moving = s.render_stereo(pose, pan, motion=(0.0, 0.0, 0.0, rate))
        np.testing.assert_array_equal(moving[0], still[0])
        now = sphere_image_centre(s.rig, pose, pan, centre, RADIUS)[2:]
        later = sphere_image_centre(s.rig, pose, pan + rate * offset, centre, RADIUS)[2:]
        r = _disc_px(s, pose, pan)
        box = _window(now, r, 12, 3)
        shift = (_moments(moving[1][box[0]:box[1], box[2]:box[3], 0].astype(float), box)[0]
                 - _moments(still[1][box[0]:box[1], box[2]:box[3], 0].astype(float), box)[0])
    assert later[0] - now[0] == pytest.approx(s.rig.f * rate * offset, rel=0.02)
    np.testing.assert_allclose(shift, later - now, atol=0.05)


def test_subframes_use_the_exact_arc():
    """A sub-frame render of a robot that only drives sideways (no turning) equals the
    average of still pictures along the straight line: the same mid-exposure convention,
    the same times."""
    T, n = 0.01, 4
    motion = (0.0, 0.5, 0.0, 0.0)
    with SoccerScene(SceneConfig(camera=CameraModel(exposure_s=T, subframes=n))) as s:
        pose, pan = _facing(s, 0.7), 0.0
        left, right = s.render_stereo(pose, pan, motion=motion)
        c, si = math.cos(pose[2]), math.sin(pose[2])
        acc = [np.zeros(left.shape) for _ in range(2)]
        for t in ((np.arange(n) + 0.5) / n - 0.5) * T:  # midpoints of n equal cells
            p = pose + [-si * 0.5 * t, c * 0.5 * t, 0.0]  # the robot's left is (-sin, cos)
            for a, img in zip(acc, _reference(s.model, p, pan, s.rig.height, s.rig.width)):
                a += img / n
    for got, want in zip((left, right), acc):
        assert np.abs(got - np.rint(want)).max() <= 1


# --- stage 3 wiring: the distortion margin -----------------------------------------
def test_distortion_margin_render_is_mujocos_wider_view():
    """With lens distortion the scene renders ``m`` extra pixels on every side at the same
    focal length and hands them to ``process``: exactly what processing a bare MuJoCo
    render of the wider field of view gives."""
    cam = CameraModel(dist_coeffs=(-0.2, 0.0, 0.0, 0.0, 0.0))
    with SoccerScene(SceneConfig(camera=cam)) as s:
        rig = s.rig
        m = cam.render_margin_px(rig.camera_matrix, rig.width, rig.height)
        assert m > 5
        glob = s.model.vis.global_
        # One camera's render with the margin, or the 1x pair side by side if wider.
        assert (glob.offwidth, glob.offheight) == (max(2 * rig.width, rig.width + 2 * m),
                                                   rig.height + 2 * m)
        spec = build_spec(s.config, buffer_size=(rig.height + 2 * m, rig.width + 2 * m))
        for name in ("cam_left", "cam_right"):
            spec.camera(name).fovy = math.degrees(2 * math.atan((rig.height / 2 + m) / rig.f))
        wide = spec.compile()
        for pose, pan in (([0.2, 0.1, 3.0], 0.2), ([-0.3, -0.2, 0.5], -0.7)):
            got = s.render_stereo(pose, pan)
            ref = _reference(wide, pose, pan, rig.height + 2 * m, rig.width + 2 * m)
            for a, b in zip(got, ref):
                assert a.shape == (rig.height, rig.width, 3)
                np.testing.assert_array_equal(
                    a, cam.process(b, camera_matrix=rig.camera_matrix, margin=m))
        # Ground truth stays ideal: segmentation at the camera resolution, no margin.
        labels, _ = s.segment_stereo([0.2, 0.0, math.pi])
        assert labels.shape == (rig.height, rig.width)


def test_stereo_renderer_draws_each_half_from_its_own_state():
    with SoccerScene(SceneConfig(camera="ideal")) as s:  # a buffer for the 1x pair only
        m = s.model
        a, b = mujoco.MjData(m), mujoco.MjData(m)
        ref_a = _reference(m, [0.2, 0.0, 3.0], 0.1, 240, 320, a)
        ref_b = _reference(m, [-0.4, 0.3, 0.5], -0.6, 240, 320, b)
        r = StereoRenderer(m, 240, 320, ("cam_left", "cam_right"))
        try:
            left, right = r.render(a, b)
            np.testing.assert_array_equal(left, ref_a[0])
            np.testing.assert_array_equal(right, ref_b[1])
            with pytest.raises(ValueError, match="off-screen buffer"):
                r.render(a, scale=2)  # this model's buffer holds only the 1x pair
        finally:
            r.close()


# --- randomness -------------------------------------------------------------------
def test_same_seed_same_images_other_seed_other_images():
    cam = CameraModel(full_well_e=2000.0)  # shot noise only
    pose, pan = [0.2, 0.0, math.pi], 0.1
    with SoccerScene(SceneConfig(camera=cam)) as a, SoccerScene(SceneConfig(camera=cam)) as b, \
            SoccerScene(SceneConfig(camera=cam, seed=1)) as c:
        a1, a2 = a.render_stereo(pose, pan), a.render_stereo(pose, pan)
        b1 = b.render_stereo(pose, pan)
        x1 = b.render_stereo(pose, pan, rng=np.random.default_rng(7))
        x2 = a.render_stereo(pose, pan, rng=np.random.default_rng(7))
        b2 = b.render_stereo(pose, pan)  # an explicit rng leaves the scene's own alone
        c1 = c.render_stereo(pose, pan)
    for same in ((a1, b1), (a2, b2), (x1, x2)):
        for u, v in zip(*same):
            np.testing.assert_array_equal(u, v)
    for other in ((a1, a2), (a1, c1), (a1, x1)):
        assert not np.array_equal(other[0][0], other[1][0])


# --- bad input ----------------------------------------------------------------------
@pytest.mark.parametrize("motion", [(0, 0, 0), (0, 0, 0, 0, 0), (0, np.nan, 0, 0),
                                    (0, 0, np.inf, 0), "abcd", [[0, 0, 0, 0]], 1.0])
def test_bad_motion_raises(motion):
    with SoccerScene(SceneConfig(camera=CameraModel(exposure_s=0.01))) as s:
        with pytest.raises(ValueError, match="motion"):
            s.render_stereo([0, 0, 0], motion=motion)


def test_bad_rng_raises():
    with SoccerScene() as s:
        for rng in (42, np.random.RandomState(0), "x"):
            with pytest.raises(ValueError, match="rng"):
                s.render_stereo([0, 0, 0], rng=rng)


# --- the pure functions of sim.exposure -----------------------------------------------
@pytest.mark.parametrize("length", [0.2, 0.9, 1.0, 2.5, 3.0, 7.3, 12.0])
def test_line_kernel_has_the_box_variance(length):
    k = xp.line_kernel(length)[0].astype(float)
    i = np.arange(len(k)) - len(k) // 2
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    assert (k * i).sum() == pytest.approx(0.0, abs=1e-6)
    assert (k * i * i).sum() == pytest.approx(length**2 / 12, rel=1e-5)
    assert np.all(k >= 0) and len(k) <= length + 3


@pytest.mark.parametrize("exposure_s, readout_s", [(0.01, 0.0), (0.0, 0.03), (0.004, 0.03),
                                                   (0.02, 0.01)])
def test_row_weights_centre_each_row_on_its_time(exposure_s, readout_s):
    """Each row's weights sum to 1 and are centred on the row's exposure time: exactly
    where the window is one sub-frame cell (linear interpolation between sub-frames) or
    the whole span (global shutter), else within ``cell^2 / (4 T)`` (each sub-frame
    stands for its cell, and a window may cover the cells at its ends in part)."""
    n, height = 16, 240
    t_rows = xp.row_times(height, height, readout_s)
    times = xp.subframe_times(n, exposure_s, t_rows[-1] - t_rows[0])
    w = xp.row_weights(times, t_rows, exposure_s).astype(float)
    cell = times[1] - times[0]
    window = max(exposure_s, cell)
    np.testing.assert_allclose(times.mean(), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.diff(times), cell, rtol=1e-9)
    assert times[-1] - times[0] + cell == pytest.approx(readout_s + window)  # the span
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    exact = readout_s == 0 or window == cell
    bound = 1e-6 * window + (0.0 if exact else cell**2 / (4 * window))
    assert np.abs(w @ times - t_rows).max() <= bound
    assert t_rows[0] == pytest.approx(-readout_s / 2) and t_rows[-1] == pytest.approx(readout_s / 2)
    if readout_s == 0:
        np.testing.assert_allclose(w, 1.0 / n, rtol=1e-6)  # global shutter: a plain average


@pytest.mark.parametrize("gamma", [0.2, 1.0, 2.2, 5.0])
def test_linear_light_round_trip_is_exact(gamma):
    img = np.arange(256, dtype=np.uint8).reshape(16, 16, 1).repeat(3, axis=-1)
    lin = xp.to_linear(img, gamma)
    # The camera's decoding of a render (its transfer curve, linear toe and all).
    np.testing.assert_allclose(lin, _inverse_oetf(img / 255.0, gamma), rtol=1e-6, atol=1e-9)
    assert lin[0, 0, 0] == 0.0 and lin[-1, -1, 0] == pytest.approx(1.0)
    assert np.all(np.diff(lin[..., 0].ravel()) > 0)
    np.testing.assert_array_equal(xp.to_display(lin, gamma), img)
    # Between the codes: the camera's encoding curve, rounded (ties aside).
    x = np.random.default_rng(0).random((64, 64, 3), dtype=np.float32) ** 3
    want = np.rint(255.0 * _oetf(x.astype(float), gamma))
    got = xp.to_display(x, gamma).astype(float)
    assert np.abs(got - want).max() <= 1 and np.mean(got == want) > 0.999
