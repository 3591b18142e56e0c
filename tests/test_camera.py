"""sim.camera stages 3-5, each effect against its physical definition: noise variance
against signal, the PSF's width from an edge, the colour filter layout, 4:2:2 chroma,
the distortion map against OpenCV's forward model and the detected landmark positions."""
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

import sim.camera as camera
from localization import StereoRig
from localization.vision import UNDISTORT_CRITERIA, Palette, detect_landmarks, sphere_centre
from sim.camera import PRESETS, CameraModel
from sim.config import default_landmarks

RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
K = RIG.camera_matrix
COLOURS = {lm.name: lm.rgba[:3] for lm in default_landmarks()}
RGB8 = {n: tuple(int(round(255 * c)) for c in rgb) for n, rgb in COLOURS.items()}
FIELD = (33, 115, 41)


def smooth_image(seed, h=240, w=320):
    """A smooth random RGB image (blurred noise), no clipping."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 3)
    img = (img - img.min()) / (img.max() - img.min()) * 200 + 25
    return img.astype(np.uint8)


# --------------------------------------------------------------------------- sensor noise
@pytest.mark.parametrize("cam, extra_q", [
    (CameraModel(full_well_e=4000.0, read_noise_e=8.0, gain=2.0, white_fill=0.5), 0.0),
    # 10-bit raw, then the 8-bit output rounds once more (another 1/12 DN^2).
    (CameraModel(full_well_e=6000.0, read_noise_e=20.0, gain=1.0, raw_bits=10), 1 / 12),
])
def test_noise_variance_is_linear_in_the_signal_with_the_model_coefficients(cam, extra_q):
    a, b = cam.noise_coefficients()
    assert a == pytest.approx(cam.gain * 255 / cam.full_well_e)
    means, variances = [], []
    for level in (5, 10, 20, 40, 60, 90, 120, 150, 180, 210, 230):
        out = cam.process(np.full((240, 320, 3), level, np.uint8), np.random.default_rng(level))
        x = out.astype(float)
        means.append(x.mean())
        variances.append(x.var())
        # Mean: the linear response, white (255) -> white_fill * gain of full scale (to
        # 1/8 DN with a 10-bit raw: 1023 / 255 raw codes per output code round unevenly).
        assert x.mean() == pytest.approx(level * cam.white_fill * cam.gain,
                                         abs=0.05 if cam.raw_bits == 8 else 0.13)
    means, variances = np.array(means), np.array(variances)
    slope, intercept = np.polyfit(means, variances, 1, w=1.0 / variances)
    assert slope == pytest.approx(a, rel=0.1)
    assert intercept == pytest.approx(b + extra_q, rel=0.1)


def test_noise_needs_an_rng_and_is_seeded():
    cam = PRESETS["robot_qvga"]
    m = cam.render_margin_px(K, 320, 240)
    img = smooth_image(0, 240 + 2 * m, 320 + 2 * m)
    with pytest.raises(ValueError, match="rng"):
        cam.process(img, camera_matrix=K, margin=m)
    with pytest.raises(ValueError, match="Generator"):
        cam.process(img, 42, camera_matrix=K, margin=m)


def test_low_light_is_noisier_by_its_gain_and_keeps_the_brightness():
    # 3x less light, 2x the exposure, 1.5x the gain: the same mean, 1.5x the shot noise.
    bright, dim = PRESETS["robot_qvga"], PRESETS["low_light"]
    assert dim.white_fill * dim.gain == pytest.approx(bright.white_fill * bright.gain)
    light = {c.name: c.white_fill / c.exposure_s for c in (bright, dim)}  # fill per second
    assert light["low_light"] == pytest.approx(light["robot_qvga"] / 3)
    flat = np.full((240, 320, 3), 150, np.uint8)
    lin = {name: replace(PRESETS[name], dist_coeffs=(0.0,) * 5, psf_sigma_px=0.0, bayer=False,
                         gamma=1.0, yuv422=False)
           for name in ("robot_qvga", "low_light")}
    var = {n: c.process(flat, np.random.default_rng(1)).astype(float).var() for n, c in lin.items()}
    a_ratio = var["low_light"] / var["robot_qvga"]
    assert a_ratio == pytest.approx(1.5, rel=0.1)


# --------------------------------------------------------------------------- optics: PSF
@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_psf_width_from_the_line_spread_of_an_edge(sigma):
    img = np.zeros((64, 96, 3), np.uint8)
    img[:, 48:] = 255  # an edge at u = 47.5 (pixel centres at integers): a one-pixel line spread
    out = CameraModel(psf_sigma_px=sigma).process(img).astype(float)
    lsf = np.diff(out[32, :, 1])  # the derivative of the edge-spread function
    x = np.arange(len(lsf)) + 0.5
    mu = (lsf * x).sum() / lsf.sum()
    width = math.sqrt((lsf * (x - mu) ** 2).sum() / lsf.sum())
    assert mu == pytest.approx(47.5, abs=0.02)
    assert width == pytest.approx(sigma, rel=0.1)
    # Away from the edge the image is unchanged (the PSF conserves flux).
    assert np.all(out[:, :40] == 0) and np.all(out[:, 56:] == 255)


# --------------------------------------------------------------------------- Bayer
BAYER = CameraModel(bayer=True, gamma=2.2, raw_bits=10)


@pytest.mark.parametrize("channel, sites", [(0, [(0, 0)]), (1, [(0, 1), (1, 0)]), (2, [(1, 1)])])
def test_colour_filter_layout_is_rggb(channel, sites):
    # Light of one colour only on the sites of its filter: the sensor sees all of it.
    # On the other sites it is filtered out: the camera sees black.
    for on_sites, expect in ((sites, 255), ([s for s in [(0, 0), (0, 1), (1, 0), (1, 1)]
                                             if s not in sites], 0)):
        img = np.zeros((40, 40, 3), np.uint8)
        for i, j in on_sites:
            img[i::2, j::2, channel] = 255
        out = CameraModel(bayer=True).process(img)
        assert np.abs(out[8:-8, 8:-8, channel].astype(int) - expect).max() <= 1, on_sites


def colour_errors():
    """Max error (DN) of flat colour interiors through mosaic + demosaic."""
    errs = []
    for rgb in list(RGB8.values()) + [FIELD, (128, 128, 128), (240, 240, 240)]:
        out = BAYER.process(np.full((24, 32, 3), rgb, np.uint8))
        errs.append(np.abs(out[4:-4, 4:-4].astype(int) - rgb).max())
    return max(errs)


def test_flat_colours_survive_mosaic_and_demosaic():
    assert colour_errors() <= 2


@pytest.mark.parametrize("wrong", [cv2.COLOR_BayerGB2RGB, cv2.COLOR_BayerGR2RGB,
                                   cv2.COLOR_BayerRG2RGB, cv2.COLOR_BayerBG2BGR])
def test_a_wrong_bayer_code_fails_the_colour_check(monkeypatch, wrong):
    monkeypatch.setattr(camera, "BAYER_TO_RGB", wrong)
    assert colour_errors() > 50


# --------------------------------------------------------------------------- YUV 4:2:2
def test_yuv422_chroma_is_shared_by_each_horizontal_pixel_pair():
    rng = np.random.default_rng(4)
    blocks = rng.integers(60, 190, (80, 107, 3)).astype(np.uint8)
    img = np.repeat(blocks, 3, axis=1)[:, :320]  # colour changes inside some pairs
    img = np.repeat(img, 3, axis=0)[:240]
    out = CameraModel(yuv422=True).process(img)

    def pair_chroma_diff(x, start):
        yuv = cv2.cvtColor(x, cv2.COLOR_RGB2YUV).astype(int)  # per pixel, full range
        a, b = yuv[:, start:-1:2], yuv[:, start + 1::2]
        n = min(a.shape[1], b.shape[1])
        return np.abs(a[:, :n, 1:] - b[:, :n, 1:]).max(axis=-1)

    assert pair_chroma_diff(img, 0).max() > 40  # the input does differ within pairs
    unclipped = ((out[:, 0::2] > 0) & (out[:, 0::2] < 255) & (out[:, 1::2] > 0)
                 & (out[:, 1::2] < 255)).all(axis=-1)
    assert unclipped.mean() > 0.9
    assert pair_chroma_diff(out, 0)[unclipped].max() <= 2  # pairs (0, 1), (2, 3), ...
    assert pair_chroma_diff(out, 1).max() > 20  # but not (1, 2), (3, 4), ...
    # Luma stays per pixel.
    y_in = cv2.cvtColor(img, cv2.COLOR_RGB2YUV)[..., 0].astype(int)
    y_out = cv2.cvtColor(out, cv2.COLOR_RGB2YUV)[..., 0].astype(int)
    assert np.abs(y_in - y_out)[unclipped.repeat(2, axis=1)].max() <= 3


# --------------------------------------------------------------------------- transfer curve, JPEG
def test_transfer_curve_is_bt709_at_its_gamma_and_round_trips():
    alpha, slope = camera._oetf_params(1 / 0.45)
    assert alpha == pytest.approx(0.099, abs=1e-3)  # ITU-R BT.709 (its rounded constants)
    assert slope == pytest.approx(4.5, abs=0.01)
    assert camera._oetf(np.array([0.018, 1.0]), 1 / 0.45) == pytest.approx([0.081, 1.0],
                                                                          abs=1e-3)
    img = smooth_image(1)
    out = CameraModel(gamma=2.2, raw_bits=10).process(img)
    assert np.abs(out.astype(int) - img).max() <= 1


def test_jpeg_quality():
    img = smooth_image(2)
    cv2.circle(img, (160, 120), 30, RGB8["red"], -1)
    err = {q: np.abs(CameraModel(jpeg_quality=q).process(img).astype(float) - img).mean()
           for q in (30, 75, 95)}
    assert 0 < err[95] < err[75] < err[30] < 10


# --------------------------------------------------------------------------- distortion
def test_distort_pixels_is_opencvs_forward_model():
    dist = (-0.2, 0.05, 0.001, -0.002, 0.01)
    rig = replace(RIG, dist_coeffs=dist)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [320, 240], (200, 2))
    rays = np.c_[(uv - [rig.ou, rig.ov]) / rig.f, np.ones(len(uv))]
    ref, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.array(dist))
    np.testing.assert_allclose(rig.distort_pixels(uv), ref.reshape(-1, 2), atol=1e-9)
    np.testing.assert_array_equal(RIG.distort_pixels(uv), uv)  # no distortion: identity


@pytest.mark.parametrize("dist", [(-0.2, 0.0, 0.0, 0.0, 0.0), (-0.25, 0.08, 0.0, 0.0, 0.0),
                                  (-0.1, 0.02, 0.002, -0.001, 0.0)])
def test_undistort_round_trip_and_the_map(dist):
    rig = replace(RIG, dist_coeffs=dist)
    rng = np.random.default_rng(1)
    ideal = rng.uniform([-10, -10], [330, 250], (500, 2))
    seen = rig.distort_pixels(ideal).reshape(-1, 1, 2)
    back = cv2.undistortPoints(seen, K, np.array(dist), P=K,
                               criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
    assert np.abs(back - ideal).max() < 1e-3
    # The map: each output pixel sees the ideal pixel that the lens images onto it.
    mx, my = camera._ideal_coords(320, 240, camera._camera_matrix_key(K), dist)
    grid = np.stack(np.meshgrid(np.arange(320.0), np.arange(240.0)), axis=-1)
    assert np.abs(rig.distort_pixels(np.stack([mx, my], axis=-1)) - grid).max() < 1e-3


def test_zero_distortion_map_is_the_identity_and_the_margin_is_cropped():
    mx, my = camera._ideal_coords(320, 240, camera._camera_matrix_key(K), (0.0,) * 5)
    xs, ys = np.meshgrid(np.arange(320.0), np.arange(240.0))
    assert np.abs(mx - xs).max() < 1e-9 and np.abs(my - ys).max() < 1e-9
    img = smooth_image(3, 250, 330)
    out = CameraModel(psf_sigma_px=0.0).process(img, margin=5)
    np.testing.assert_array_equal(out, img[5:-5, 5:-5])
    assert CameraModel().render_margin_px(K, 320, 240) == 0


def test_render_margin_keeps_the_border_out():
    cam = CameraModel(dist_coeffs=(-0.2, 0.0, 0.0, 0.0, 0.0))
    m = cam.render_margin_px(K, 320, 240)
    # Barrel distortion: the output corner sees the ideal ray through the farthest point.
    corner = replace(RIG, dist_coeffs=cam.dist_coeffs)
    ideal_corner = cv2.undistortPoints(np.array([[[-0.0, -0.0]]]), K, np.array(cam.dist_coeffs),
                                       P=K, criteria=UNDISTORT_CRITERIA).ravel()
    assert np.abs(corner.distort_pixels(ideal_corner)).max() < 1e-3
    assert m == math.ceil(-ideal_corner.min()) + 2
    white = np.full((240 + 2 * m, 320 + 2 * m, 3), 200, np.uint8)
    out = cam.process(white, camera_matrix=K, margin=m)
    assert np.all(out == 200)  # nothing from outside the render
    with pytest.raises(ValueError, match="margin"):
        cam.process(white[1:-1, 1:-1], camera_matrix=K, margin=m - 1)
    with pytest.raises(ValueError, match="camera_matrix"):
        cam.process(white, margin=m)
    # Pincushion pulls the map inside the image: only the interpolation's reserve.
    assert CameraModel(dist_coeffs=(0.2, 0, 0, 0, 0)).render_margin_px(K, 320, 240) == 2


def render_discs(discs, m, k=8):
    """Ideal render with margin ``m``: anti-aliased discs ``(name, u, v, r)`` (output
    pixel coordinates) on the field, by area sampling at ``k`` x."""
    h, w = 240 + 2 * m, 320 + 2 * m
    big = np.full((h * k, w * k, 3), FIELD, np.uint8)
    for name, u, v, r in discs:
        c = ((u + m + 0.5) * k - 0.5, (v + m + 0.5) * k - 0.5)
        cv2.circle(big, (round(c[0] * 16), round(c[1] * 16)), round(r * k * 16), RGB8[name], -1,
                   cv2.LINE_AA, 4)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def test_detections_with_the_distorting_rig_are_ideal_pinhole_positions():
    cam = CameraModel(dist_coeffs=(-0.2, 0.0, 0.0, 0.0, 0.0))
    rig = replace(RIG, dist_coeffs=cam.dist_coeffs)
    m = cam.render_margin_px(K, 320, 240)
    palette = Palette.from_rgb(COLOURS)
    rng = np.random.default_rng(7)
    errs, errs_ignoring = [], []
    r, d = 6.0, 8.0
    for _ in range(4):
        # One disc of each colour, one per image quadrant, out to the corners.
        discs = [(n, rng.uniform(30, 140) + 160 * (i % 2), rng.uniform(25, 100) + 120 * (i // 2),
                  r) for i, n in enumerate(COLOURS)]
        left = cam.process(render_discs(discs, m), camera_matrix=K, margin=m)
        right = cam.process(render_discs([(n, u - d, v, r) for n, u, v, r in discs], m),
                            camera_matrix=K, margin=m)
        dets = detect_landmarks(left, right, palette, rig=rig)
        plain = detect_landmarks(left, right, palette, rig=RIG)
        assert dets.keys() == set(COLOURS)
        for name, u, v, _ in discs:
            # The truth for a flat disc: its centre, moved as detect_landmarks moves a
            # sphere's centroid (sphere_centre, tested in test_vision) with a disc's moments.
            mo = (r * r / 4, 0.0, r * r / 4)
            tl = sphere_centre(u, v, mo, rig.f, rig.ou, rig.ov)
            tr = sphere_centre(u - d, v, mo, rig.f, rig.ou, rig.ov)
            errs.append(np.array(dets[name][:4]) - [*tl, *tr])
            if name in plain:
                errs_ignoring.append(np.array(plain[name][:4]) - [*tl, *tr])
    errs = np.abs(errs)
    assert np.median(errs) < 0.1
    assert errs.max() < 0.4
    assert np.median(np.abs(errs_ignoring)) > 1.0  # the distortion is far from negligible


# --------------------------------------------------------------------------- presets, contract
def test_ideal_returns_the_input_bit_identical():
    img = smooth_image(5)
    out = PRESETS["ideal"].process(img)
    assert out is not img and out.dtype == np.uint8
    np.testing.assert_array_equal(out, img)
    assert PRESETS["ideal"].is_ideal and not PRESETS["robot_qvga"].is_ideal


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_deterministic_under_a_seed(name):
    cam = PRESETS[name]
    m = cam.render_margin_px(K, 320, 240)
    img = smooth_image(6, 240 + 2 * m, 320 + 2 * m)
    cv2.circle(img, (100 + m, 100 + m), 8, RGB8["blue"], -1, cv2.LINE_AA)
    before = img.copy()
    a = cam.process(img, np.random.default_rng(3), camera_matrix=K, margin=m)
    b = cam.process(img, np.random.default_rng(3), camera_matrix=K, margin=m)
    c = cam.process(img, np.random.default_rng(4), camera_matrix=K, margin=m)
    np.testing.assert_array_equal(img, before)  # the input is not touched
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert cam.has_noise == (name != "ideal")
    assert (not np.array_equal(a, c)) == cam.has_noise


def test_default_preset_has_every_stage_on():
    cam = PRESETS["robot_qvga"]
    assert cam.supersample >= 2 and 0.004 <= cam.exposure_s <= 0.008 and cam.readout_s == 0
    assert -0.1 <= cam.dist_coeffs[0] <= -0.05 and cam.psf_sigma_px > 0
    assert cam.bayer and cam.has_noise and cam.read_noise_e > 0 and cam.yuv422
    assert PRESETS["rolling_shutter"].readout_s > 0.01
    assert 70 <= PRESETS["webcam_jpeg"].jpeg_quality <= 80
    for name, c in PRESETS.items():
        assert c.name == name
        hash(c)  # frozen and hashable (a cache key)


@pytest.mark.parametrize("kw", [
    dict(supersample=0), dict(subframes=1), dict(exposure_s=-1.0), dict(psf_sigma_px=float("nan")),
    dict(dist_coeffs=(0.1, 0.0, 0.0, 0.0)), dict(dist_coeffs=(0.1, 0, 0, 0, float("inf"))),
    dict(dist_coeffs="abcde"), dict(bayer="yes"), dict(full_well_e=-1.0),
    dict(read_noise_e=5.0), dict(gain=0.0), dict(gain=float("nan")), dict(white_fill=0.0),
    dict(raw_bits=7), dict(raw_bits=13), dict(raw_bits=10.0), dict(gamma=0.0),
    dict(jpeg_quality=101), dict(jpeg_quality=-1), dict(jpeg_quality=75.0),
    dict(yuv422=1), dict(psf_sigma_px=11.0)])
def test_bad_camera_parameters_raise(kw):
    field = next(iter(kw))
    with pytest.raises(ValueError, match=field if field != "read_noise_e" else "full_well_e"):
        CameraModel(**kw)


def test_bad_process_arguments_raise():
    img = smooth_image(8)
    cam = CameraModel(psf_sigma_px=0.5)
    with pytest.raises(ValueError, match="uint8"):
        cam.process(img.astype(float))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        cam.process(img[..., 0])
    with pytest.raises(ValueError, match="margin"):
        cam.process(img, margin=-1)
    with pytest.raises(ValueError, match="too small"):
        cam.process(img, margin=120)
    with pytest.raises(ValueError, match="even"):
        CameraModel(yuv422=True).process(img[:, :319])
    dist = CameraModel(dist_coeffs=(-0.1, 0, 0, 0, 0))
    m = dist.render_margin_px(K, 320, 240)
    big = smooth_image(8, 240 + 2 * m, 320 + 2 * m)
    for bad in (np.eye(2), [[290, 0, 160], [0, 290, 120], [0, 0, 2]], np.full((3, 3), np.nan)):
        with pytest.raises(ValueError, match="camera_matrix"):
            dist.process(big, camera_matrix=bad, margin=m)
    with pytest.raises(ValueError, match="width and height"):
        dist.render_margin_px(K, 0, 240)
