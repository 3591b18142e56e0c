"""localization.vision: synthetic images with known truth, then the rendered scene
against the rig projection (scene.true_pixels) and MuJoCo's segmentation."""
import math

import cv2
import numpy as np
import pytest

from localization.vision import (Detection, Palette, classify, detect_landmarks, find_blobs,
                                 segment, soft_centroid, sphere_centre)
from sim.config import SceneConfig, default_landmarks

COLOURS = {lm.name: lm.rgba[:3] for lm in default_landmarks()}
RGB8 = {n: tuple(int(round(255 * c)) for c in rgb) for n, rgb in COLOURS.items()}
FIELD = (33, 115, 41)
SUB = 256  # cv2 drawing with shift=8: 1/256 px resolution


@pytest.fixture(scope="module")
def scene(ideal_scene):
    """These tests check exact geometry against MuJoCo and the rig: the ideal camera (the
    realistic default camera is measured in test_pixel_error, test_camera, test_exposure)."""
    return ideal_scene


@pytest.fixture(scope="module")
def palette():
    return Palette.from_rgb(COLOURS)


def field_image(h=240, w=320):
    """Green field with white lines (a side line, a centre line and a circle)."""
    img = np.full((h, w, 3), FIELD, np.uint8)
    cv2.line(img, (0, 200), (w - 1, 170), (235, 235, 235), 3)
    cv2.line(img, (160, 130), (150, h - 1), (235, 235, 235), 2)
    cv2.ellipse(img, (160, 200), (80, 20), 0, 0, 360, (235, 235, 235), 2)
    return img


def draw_disc(img, u, v, r, rgb):
    cv2.circle(img, (round(u * SUB), round(v * SUB)), round(r * SUB), rgb, -1, cv2.LINE_AA, 8)
    return img


def stereo_discs(discs, disparity=9.0):
    """``discs``: list of (name, u_left, v, radius); the right image is shifted by ``disparity``."""
    left, right = field_image(), field_image()
    for name, u, v, r in discs:
        draw_disc(left, u, v, r, RGB8[name])
        draw_disc(right, u - disparity, v, r, RGB8[name])
    return left, right


# --------------------------------------------------------------------------- palette
def test_palette_classifies_landmark_colours_across_brightness_not_field_or_lines(palette):
    assert palette.names == tuple(COLOURS)
    for k, (name, rgb) in enumerate(COLOURS.items()):
        for gain in (0.35, 0.7, 1.0, 1.1):
            px = np.clip(np.array(rgb) * gain * 255, 0, 255).astype(np.uint8)
            img = np.broadcast_to(px, (4, 4, 3)).copy()
            assert classify(img, palette)[0, 0] == k + 1, (name, gain)
    others = np.array([[FIELD, (235, 235, 235), (140, 140, 140), (10, 10, 10)]], np.uint8)
    assert not classify(others.repeat(4, 0).repeat(1, 1).reshape(4, 4, 3), palette).any()


def test_palette_rejects_bad_colours():
    with pytest.raises(ValueError, match="saturated"):
        Palette.from_rgb({"grey": (0.5, 0.5, 0.5)})
    with pytest.raises(ValueError, match="colours"):
        Palette.from_rgb({"bad": (1.2, 0.0, 0.0)})
    with pytest.raises(ValueError, match="colours"):
        Palette.from_rgb({})


def test_palette_fit_from_labelled_images(palette):
    rng = np.random.default_rng(3)
    images, masks = [], []
    for _ in range(3):
        img, lab = field_image(), {}
        for i, n in enumerate(COLOURS):  # one column of the image each: no overlaps
            u, v, r = rng.uniform(25 + 70 * i, 75 + 70 * i), rng.uniform(30, 150), rng.uniform(4, 9)
            draw_disc(img, u, v, r, RGB8[n])
            yy, xx = np.mgrid[:240, :320]
            lab[n] = (xx - u) ** 2 + (yy - v) ** 2 <= (r - 0.5) ** 2  # interior, no edge pixels
        images.append(img)
        masks.append(lab)
    fitted = Palette.fit(images, masks)
    assert fitted.names == palette.names
    for c_fit, c_nom in zip(fitted.classes, palette.classes):
        assert abs((c_fit.hue_deg - c_nom.hue_deg + 180) % 360 - 180) < 3.0
    left, right = stereo_discs([("red", 60.3, 80.7, 6), ("blue", 220.6, 90.2, 5)])
    dets = detect_landmarks(left, right, fitted)
    assert dets.keys() == {"red", "blue"}
    assert dets["red"][:4] == pytest.approx((60.3, 80.7, 51.3, 80.7), abs=0.2)
    assert dets["blue"][:4] == pytest.approx((220.6, 90.2, 211.6, 90.2), abs=0.2)
    assert not classify(field_image(), fitted).any()


# --------------------------------------------------------------------------- synthetic detection
@pytest.mark.parametrize("radius", [2.5, 4.0, 8.0])
def test_subpixel_centroids_of_antialiased_discs(palette, radius):
    rng = np.random.default_rng(int(radius * 10))
    errs = []
    for _ in range(15):
        discs = [(n, rng.uniform(25 + 70 * i, 75 + 70 * i), rng.uniform(25, 150), radius)
                 for i, n in enumerate(COLOURS)]
        d = rng.uniform(3, 20)
        left, right = stereo_discs(discs, disparity=d)
        dets = detect_landmarks(left, right, palette)
        assert dets.keys() == set(COLOURS)
        for name, u, v, _ in discs:
            det = dets[name]
            assert isinstance(det, Detection)
            assert det.disparity == pytest.approx(det.ul - det.ur)
            errs.append([det.ul - u, det.vl - v, det.ur - (u - d), det.vr - v, det.disparity - d])
    errs = np.abs(errs)
    assert np.median(errs) < 0.12
    assert errs.max() < 0.35


def coverage_disc(u, v, r, rgb, bg=FIELD, h=48, w=64, k=8):
    """An image of a disc whose pixels hold its exact coverage: drawn k times larger without
    anti-aliasing, then averaged over each k x k block (pixel centres at integers)."""
    big = np.full((h * k, w * k, 3), bg, np.uint8)
    cx, cy = (u + 0.5) * k - 0.5, (v + 0.5) * k - 0.5
    cv2.circle(big, (round(cx * 16), round(cy * 16)), round(r * k * 16), rgb, -1, cv2.LINE_8, 4)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("bg", [FIELD, (0, 0, 0)])
def test_soft_centroid_follows_coverage_where_the_binary_mask_snaps(palette, bg):
    """A disc of radius 4 px slid over 2 px in 0.1 px steps: the binary mask's centroid errs
    periodically (to 0.07-0.12 px; through 4:2:2 chroma, whose column pairs flip together,
    0.2-0.33 px), the coverage centroid follows the disc (< 0.01 px; 4:2:2 leaves < 0.06 px).
    Red and blue (chroma on the field, luma on black carry the contrast)."""
    from sim.camera import _yuv422

    for yuv, soft_tol, binary_min in ((False, 0.01, 0.06), (True, 0.08, 0.18)):
        soft_err, binary_err = [], []
        for name in ("red", "blue"):
            for j in range(20):
                u, v = 30 + j / 10, 24.3
                img = coverage_disc(u, v, 4.0, RGB8[name], bg)
                img = _yuv422(img) if yuv else img
                blob = max(find_blobs(img, palette)[name], key=lambda b: b.area)
                su, sv = soft_centroid(img, blob)
                soft_err.append((su - u, sv - v))
                binary_err.append(blob.u - u)
        assert np.abs(soft_err).max() < soft_tol, yuv
        assert np.abs(binary_err).max() > binary_min, yuv  # what the fix is for


def test_soft_centroid_shift_is_bounded_next_to_a_similar_colour(palette):
    """An orange bar (not of the red class, but 0.87 of the way from the field to red) 1 px
    beside a red disc would pull the coverage centroid by ~1 px towards it; the shift from the
    binary centroid is clamped to 0.5 px, more than the binary centroid's own error."""
    img = coverage_disc(30.2, 24.3, 4.0, RGB8["red"])
    img[16:33, 36:39] = (255, 128, 0)
    blob = max(find_blobs(img, palette)["red"], key=lambda b: b.area)
    su, sv = soft_centroid(img, blob)
    assert abs(su - blob.u) <= 0.5 + 1e-9 and abs(sv - blob.v) <= 0.5 + 1e-9
    assert su - blob.u == pytest.approx(0.5)  # it did pull, as far as allowed


def test_soft_centroid_falls_back_to_the_binary_centroid(palette):
    """Without an interior (a blob 2 px thin), cut by the image border or without contrast,
    the binary centroid; a blob that is not of the image is an error."""
    img = np.zeros((20, 20, 3), np.uint8)
    img[5:15, 9:11] = RGB8["red"]
    blob = find_blobs(img, palette, max_elongation=10.0)["red"][0]
    assert soft_centroid(img, blob) == (blob.u, blob.v)
    cut = coverage_disc(2.0, 24.3, 4.0, RGB8["red"])  # a disc cut by the left border
    blob = max(find_blobs(cut, palette)["red"], key=lambda b: b.area)
    assert blob.bbox[0] == 0 and soft_centroid(cut, blob) == (blob.u, blob.v)
    flat = np.full((20, 20, 3), RGB8["red"], np.uint8)
    blob = find_blobs(flat, palette)["red"][0]  # the whole image: the frame is the colour
    assert soft_centroid(flat, blob) == (blob.u, blob.v)
    with pytest.raises(ValueError, match="does not lie in"):
        soft_centroid(img[:10], find_blobs(img, palette, max_elongation=10.0)["red"][0])
    with pytest.raises(ValueError, match="Blob"):
        soft_centroid(img, (10.0, 10.0))


def test_field_lines_alone_give_nothing(palette):
    left, right = field_image(), field_image()
    assert detect_landmarks(left, right, palette) == {}
    assert find_blobs(left, palette) == {}


def test_same_colour_non_disc_distractors_are_rejected(palette):
    left, right = stereo_discs([("red", 200.4, 60.6, 6)])
    for img, du in ((left, 0), (right, -9)):
        cv2.rectangle(img, (40 + du, 40), (60 + du, 60), RGB8["red"], -1)  # a square
        cv2.line(img, (90 + du, 120), (150 + du, 110), RGB8["red"], 4)  # a bar
        cv2.rectangle(img, (250 + du, 150), (262 + du, 190), RGB8["red"], -1)  # a post
    dets = detect_landmarks(left, right, palette)
    assert set(dets) == {"red"}
    assert dets["red"].ul == pytest.approx(200.4, abs=0.2)
    verdicts = sorted((b.ok, round(b.u)) for b in find_blobs(left, palette)["red"])
    assert verdicts == [(False, 50), (False, 120), (False, 256), (True, 200)]


def test_border_blobs_are_dropped(palette):
    # Cut by the left border of the left image (and the top of the right one).
    left, right = stereo_discs([("yellow", 3.0, 100.0, 6), ("blue", 120.0, 2.0, 5),
                                ("red", 200.0, 100.0, 6)], disparity=0.0)
    right = field_image()
    draw_disc(right, 0.5 + 3.0, 100.0, 6, RGB8["yellow"])
    draw_disc(right, 120.0 - 5, 2.0, 5, RGB8["blue"])
    draw_disc(right, 190.0, 100.0, 6, RGB8["red"])
    blobs = find_blobs(left, palette)
    assert blobs["yellow"][0].at_border and not blobs["yellow"][0].ok
    assert blobs["blue"][0].at_border and not blobs["blue"][0].ok
    assert set(detect_landmarks(left, right, palette)) == {"red"}


def test_epipolar_and_disparity_checks(palette):
    left = draw_disc(field_image(), 100.0, 100.0, 6, RGB8["magenta"])
    off_line = draw_disc(field_image(), 92.0, 104.0, 6, RGB8["magenta"])
    negative = draw_disc(field_image(), 106.0, 100.0, 6, RGB8["magenta"])
    ok = draw_disc(field_image(), 92.0, 100.6, 6, RGB8["magenta"])
    assert detect_landmarks(left, off_line, palette) == {}
    assert detect_landmarks(left, negative, palette) == {}
    assert set(detect_landmarks(left, ok, palette)) == {"magenta"}
    assert set(detect_landmarks(left, off_line, palette, max_dv=5.0)) == {"magenta"}


def test_input_validation(palette):
    left, right = stereo_discs([("red", 100, 100, 5)])
    with pytest.raises(ValueError, match="left.*uint8"):
        detect_landmarks(left.astype(float), right, palette)
    with pytest.raises(ValueError, match=r"right.*\(H, W, 3\)"):
        detect_landmarks(left, right[..., 0], palette)
    with pytest.raises(ValueError, match="same shape"):
        detect_landmarks(left, right[:200], palette)
    with pytest.raises(ValueError, match="palette"):
        detect_landmarks(left, right, {"red": (1, 0, 0)})
    with pytest.raises(ValueError, match="rig"):
        detect_landmarks(left, right, palette, rig=(290.0, 159.5, 119.5))
    with pytest.raises(ValueError, match="numpy array"):
        detect_landmarks(left.tolist(), right, palette)


def test_blob_shape_measures_match_a_direct_count(palette):
    """find_blobs' ellipse IoU and core fraction (computed inside the blob's bounding box,
    from the ROI's own look-up) against a direct count over the whole image."""
    img = field_image()
    cv2.ellipse(img, (80, 60), (14, 10), 30, 0, 360, RGB8["red"], -1, cv2.LINE_AA)
    draw_disc(img, 200.3, 80.6, 9.0, RGB8["blue"])
    cv2.rectangle(img, (240, 150), (290, 170), RGB8["yellow"], -1)
    # A red speck in the corner of the ellipse's bounding box, not part of its blob.
    x, y, w, h = find_blobs(img, palette)["red"][0].bbox
    img[y:y + 2, x:x + 2] = RGB8["red"]
    assert find_blobs(img, palette)["red"][0].bbox == (x, y, w, h)
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    checked = 0
    for name, blobs in find_blobs(img, palette, max_elongation=3.0).items():
        for b in blobs:
            if math.isnan(b.ellipse_iou):
                continue
            x, y, w, h = b.bbox
            mask = np.zeros(img.shape[:2], bool)
            mask[y:y + h, x:x + w] = b.mask
            cxx, cxy, cyy = b.moments[0] + 1 / 12, b.moments[1], b.moments[2] + 1 / 12
            dx, dy = xs - b.u, ys - b.v
            ell = (cyy * dx * dx - 2 * cxy * dx * dy + cxx * dy * dy
                   <= 4.0 * (cxx * cyy - cxy * cxy))
            iou = np.count_nonzero(ell & mask) / np.count_nonzero(ell | mask)
            assert b.ellipse_iou == pytest.approx(iou, abs=0.01), name
            if b.ok or not math.isnan(b.core_fraction):
                assert b.core_fraction == np.count_nonzero(palette.is_core(img[mask])) / b.area
            checked += 1
    assert checked == 3


def test_sphere_centre_inverts_the_exact_sphere_image():
    f, ou, ov = 290.0, 159.5, 119.5
    for alpha, beta, psi in [(0.3, 0.06, 2.0), (0.45, 0.03, -0.7), (0.1, 0.1, 0.3)]:
        # Ellipse ends along the radial direction at f tan(alpha +- beta).
        lo, hi = f * math.tan(alpha - beta), f * math.tan(alpha + beta)
        rho_c, a = 0.5 * (lo + hi), 0.5 * (hi - lo)
        b = 0.8 * a  # the minor axis does not enter
        c, s = math.cos(psi), math.sin(psi)
        rot = np.array([[c, -s], [s, c]])
        cov = rot @ np.diag([a * a / 4, b * b / 4]) @ rot.T
        u, v = sphere_centre(ou + c * rho_c, ov + s * rho_c, (cov[0, 0], cov[0, 1], cov[1, 1]),
                             f, ou, ov)
        assert u == pytest.approx(ou + c * f * math.tan(alpha), abs=1e-9)
        assert v == pytest.approx(ov + s * f * math.tan(alpha), abs=1e-9)


# --------------------------------------------------------------------------- rendered scene
def pose_seeing(scene, name, dist, bearing, pan=0.0, approach=None):
    """Robot pose from which landmark ``name`` is at horizontal distance ``dist`` from
    the stereo centre and at head-frame bearing ``bearing`` (rad, left positive)."""
    lm = scene.landmarks[name].position
    if approach is None:  # come from the field side
        approach = math.atan2(-lm[1], -lm[0])
    head = lm[:2] + dist * np.array([math.cos(approach), math.sin(approach)])
    head_heading = approach + math.pi - bearing
    theta = head_heading - pan
    centre = head - scene.rig.xc * np.array([math.cos(theta), math.sin(theta)])
    return np.array([centre[0], centre[1], theta])


def ground_truth_run(scene, n_poses, seed):
    """Detections vs truth for landmarks fully in view within 2 m."""
    from sim.views import fully_in_view, random_pose
    rng = np.random.default_rng(seed)
    errs, ious, hits, n_vis, spurious = [], [], 0, 0, 0
    for _ in range(n_poses):
        pose, pan = random_pose(scene, rng)
        left, right = scene.render_stereo(pose, pan)
        dets = detect_landmarks(left, right, scene.palette, rig=scene.rig)
        truth = scene.true_pixels(pose, pan)
        in_view, ranges = fully_in_view(scene, pose, pan)
        masks = scene.landmark_masks(pose, pan)
        ours = segment(left, scene.palette)
        for i, name in enumerate(scene.landmarks):
            det = dets.get(name)
            if det is not None and not (in_view[i] and
                                        np.all(np.abs(np.array(det[:4]) - truth[name]) < 3)):
                spurious += 1
            if not (in_view[i] and ranges[i] <= 2.0):
                continue
            n_vis += 1
            mine, true_mask = ours.get(name), masks[name][0]
            ious.append(0.0 if mine is None else
                        np.count_nonzero(mine & true_mask) / np.count_nonzero(mine | true_mask))
            if det is not None:
                hits += 1
                e = np.array(det[:4]) - truth[name]
                errs.append([e[0], e[2], e[0] - e[2], e[1]])
    return np.array(errs), np.array(ious), hits, n_vis, spurious


def check_accuracy(errs, ious, hits, n_vis, spurious):
    assert n_vis >= 40
    assert hits / n_vis >= 0.95
    assert spurious == 0
    abs_u = np.abs(errs[:, :2]).ravel()
    assert np.median(abs_u) <= 0.3
    assert np.percentile(abs_u, 95) <= 1.0
    assert np.median(np.abs(errs[:, 2])) <= 0.3
    assert np.median(np.abs(errs[:, 3])) <= 0.3
    assert ious.min() >= 0.9


def test_scene_ground_truth_recall_accuracy_and_masks(scene):
    check_accuracy(*ground_truth_run(scene, 80, seed=11))


@pytest.mark.parametrize("light", [0.5, 1.5])
def test_scene_dim_and_bright_light(light):
    from sim.scene import SoccerScene
    with SoccerScene(SceneConfig(light_level=light, camera="ideal")) as s:
        check_accuracy(*ground_truth_run(s, 50, seed=12))


def test_scene_sphere_correction_removes_close_range_bias(scene):
    raw, corrected = [], []
    for name in scene.landmarks:
        for bearing in (0.35, -0.35):
            pose = pose_seeing(scene, name, 0.35, bearing)
            left, right = scene.render_stereo(pose)
            t = scene.true_pixels(pose)[name]
            a = detect_landmarks(left, right, scene.palette)[name]
            b = detect_landmarks(left, right, scene.palette, rig=scene.rig)[name]
            raw.append(abs(a.ul - t[0]))
            corrected.append(abs(b.ul - t[0]))
    assert np.mean(raw) > 0.2  # the perspective bias is real at 35 cm, 20 deg off-axis
    assert np.mean(corrected) < 0.5 * np.mean(raw)


def test_scene_landmark_at_border_is_dropped(scene):
    rig = scene.rig
    # Bearing that puts the sphere centre 2 px inside the left image's left edge.
    dist = 0.6
    bearing = math.atan((rig.ou - 2.0) / rig.f) + math.atan(0.5 * rig.baseline / dist)
    pose = pose_seeing(scene, "blue", dist, bearing)
    left, right = scene.render_stereo(pose)
    t = scene.true_pixels(pose)["blue"]
    assert 0 < t[0] < 4 and t[2] < 0  # cut in the left image, outside the right
    masks = scene.landmark_masks(pose)["blue"]
    assert masks[0][:, 0].any()  # MuJoCo agrees it touches the border
    blob = find_blobs(left, scene.palette)["blue"][0]
    assert blob.at_border and not blob.ok
    assert "blue" not in detect_landmarks(left, right, scene.palette)


def test_scene_partial_occlusion(scene):
    pose = pose_seeing(scene, "red", 0.7, 0.05)
    left, right = scene.render_stereo(pose)
    mask = scene.landmark_masks(pose)["red"][0]
    t = scene.true_pixels(pose)["red"]
    ys, xs = np.nonzero(mask)
    grey = (140, 140, 140)

    def occlude(frac):
        # A grey post in front of the sphere, covering its leftmost `frac` of width
        # in the left image only (the right camera sees past it).
        img = left.copy()
        cut = int(round(xs.min() + frac * (xs.max() - xs.min() + 1)))
        img[:, :cut][mask[:, :cut]] = grey
        return img

    slight = detect_landmarks(occlude(0.1), right, scene.palette)
    assert "red" in slight  # still disc-like and of similar area: reported
    assert abs(slight["red"].ul - t[0]) < 1.0  # biased away from the occluder, boundedly
    assert slight["red"].ul > detect_landmarks(left, right, scene.palette)["red"].ul
    assert "red" not in detect_landmarks(occlude(0.5), right, scene.palette)  # half: dropped


def test_scene_red_distractors_drawn_into_the_image(scene):
    pose = pose_seeing(scene, "red", 0.9, 0.0)
    left, right = scene.render_stereo(pose)
    t = scene.true_pixels(pose)["red"]
    red = RGB8["red"]
    for img, du in ((left, 0), (right, -6)):
        cv2.rectangle(img, (30 + du, 150), (48 + du, 168), red, -1)  # a red box on the field
        cv2.line(img, (200 + du, 40), (280 + du, 60), red, 3)  # a red stripe
    dets = detect_landmarks(left, right, scene.palette, rig=scene.rig)
    assert set(dets) == {"red"}
    assert np.allclose(np.array(dets["red"][:4]), t, atol=0.5)


# --------------------------------------------------------------------------- physical gates
from localization.vision import LandmarkShape, PhysicalGate  # noqa: E402

IDEAL_RIG = SceneConfig(camera="ideal").make_rig()
SHAPES = {lm.name: LandmarkShape(lm.radius, lm.position[2]) for lm in default_landmarks()}


def landmark_view(d):
    """Where the rig images a default landmark (R = 2.5 cm, centre 15 cm high) at disparity
    ``d``: ``(v, radius_px)`` from Z = f b / d (the rig's projection, independently)."""
    lm = default_landmarks()[0]
    z = IDEAL_RIG.f * IDEAL_RIG.baseline / d
    v = IDEAL_RIG.project_head(np.array([z, 0.0, lm.position[2] - IDEAL_RIG.cam_height]))[1]
    return float(v), IDEAL_RIG.f * lm.radius / z


def test_landmark_view_helper_matches_the_rig_projection():
    # The sphere centre's two images differ by d, and its image radius is f R / Z.
    v, r = landmark_view(9.0)
    z = IDEAL_RIG.f * IDEAL_RIG.baseline / 9.0
    uv = IDEAL_RIG.project_head(np.array([z, 0.0, 0.05]))
    assert uv[0] - uv[2] == pytest.approx(9.0) and uv[1] == pytest.approx(v)
    assert r == pytest.approx(0.025 * 9.0 / 0.03)


def test_plausible_landmark_passes_every_gate(palette):
    for d in (3.5, 9.0, 20.0):
        v, r = landmark_view(d)
        left, right = stereo_discs([("red", 160.0, v, r)], disparity=d)
        det = detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=SHAPES)
        assert set(det) == {"red"}, d
        assert det["red"].disparity == pytest.approx(d, abs=0.3)


def test_gate_rejects_a_wrong_size_blob(palette):
    v, r = landmark_view(9.0)  # r = 7.5 px
    for wrong in (3.0, 13.0):
        left, right = stereo_discs([("blue", 160.0, v, wrong)], disparity=9.0)
        assert set(detect_landmarks(left, right, palette, rig=IDEAL_RIG)) == {"blue"}  # no shape
        assert detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=SHAPES) == {}
    # A wrong-size blob beside the right one does not hide it.
    left, right = stereo_discs([("blue", 100.0, v, r), ("red", 230.0, v, 3.0)], disparity=9.0)
    assert set(detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=SHAPES)) == {"blue"}


def test_gate_rejects_an_impossible_disparity(palette):
    # Too large for any landmark that fits in the image (> f b / Z_min): a near-field speck.
    left = draw_disc(field_image(), 280.0, 100.0, 4, RGB8["yellow"])
    right = draw_disc(field_image(), 280.0 - 170.0, 100.0, 4, RGB8["yellow"])
    assert IDEAL_RIG.f * IDEAL_RIG.baseline / PhysicalGate().min_range < 170.0
    assert set(detect_landmarks(left, right, palette)) == {"yellow"}
    assert detect_landmarks(left, right, palette, rig=IDEAL_RIG) == {}
    # Below the rig's minimum disparity (beyond its range): dropped, not passed on.
    left, right = stereo_discs([("yellow", 160.0, 100.0, 4)], disparity=1.5)
    assert set(detect_landmarks(left, right, palette)) == {"yellow"}
    assert detect_landmarks(left, right, palette, rig=IDEAL_RIG) == {}


def test_gate_rejects_an_impossible_height(palette):
    v, r = landmark_view(9.0)  # a 15 cm high centre seen from 10 cm is 15 px above o_v
    for dv in (-25.0, 12.0):
        left, right = stereo_discs([("magenta", 160.0, v + dv, r)], disparity=9.0)
        assert set(detect_landmarks(left, right, palette, rig=IDEAL_RIG)) == {"magenta"}
        assert detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=SHAPES) == {}


def test_colour_evidence_rejects_weakly_coloured_specks(palette):
    # A disc of pixels that are just inside the red class (hue at 0.8 of its tolerance,
    # saturation just above the floor), as sensor noise makes them: shape-perfect, not core.
    red = palette.classes[palette.names.index("red")]
    h = (red.hue_deg + 0.8 * red.hue_tol_deg) / 60.0
    s, val = red.min_saturation + 0.05, 0.9
    rgb = (val, val * (1 - s * (1 - (h % 1))), val * (1 - s))  # HSV -> RGB for hue in [0, 60)
    weak = tuple(int(round(255 * c)) for c in rgb)
    assert classify(np.full((4, 4, 3), weak, np.uint8), palette)[0, 0] == 1
    left = draw_disc(field_image(), 160.0, 100.0, 6, weak)
    right = draw_disc(field_image(), 151.0, 100.0, 6, weak)
    blob = find_blobs(left, palette)["red"][0]
    assert blob.core_fraction < 0.1 and not blob.ok
    assert find_blobs(left, palette, min_core_fraction=0.0)["red"][0].ok
    assert detect_landmarks(left, right, palette) == {}
    assert set(detect_landmarks(left, right, palette, min_core_fraction=0.0)) == {"red"}


def test_no_ghosts_in_random_noise_or_flat_images(palette):
    rng = np.random.default_rng(2024)
    found = 0
    for _ in range(20):
        left, right = (rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(2))
        found += len(detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=SHAPES))
    assert found <= 2
    flats = [(0, 0, 0), (255, 255, 255), (128, 128, 128)] + list(RGB8.values())
    for colour in flats:
        img = np.full((240, 320, 3), colour, np.uint8)
        assert detect_landmarks(img, img.copy(), palette) == {}
        assert detect_landmarks(img, img.copy(), palette, rig=IDEAL_RIG, shapes=SHAPES) == {}


def test_gate_options_are_validated(palette):
    left, right = stereo_discs([("red", 100, 100, 5)])
    with pytest.raises(ValueError, match="no such landmark"):
        detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes={"green": (0.02, 0.1)})
    with pytest.raises(ValueError, match=r"shapes\['red'\]"):
        detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes={"red": (-0.02, 0.1)})
    with pytest.raises(ValueError, match="mapping"):
        detect_landmarks(left, right, palette, rig=IDEAL_RIG, shapes=[(0.02, 0.1)])
    with pytest.raises(ValueError, match="PhysicalGate"):
        detect_landmarks(left, right, palette, physical={"min_range": 0.1})
    with pytest.raises(ValueError, match="min_range"):
        PhysicalGate(min_range=0.0)
    with pytest.raises(ValueError, match="min_core_fraction"):
        find_blobs(left, palette, min_core_fraction=1.5)


@pytest.mark.parametrize("camera", ["robot_qvga", "low_light"])
def test_scene_recall_with_the_physical_gates(camera, scene):
    """Realistic cameras: every gate on (shapes from the config), recall within 2 m and no
    spurious detection, against the rig's projection of the true landmark positions."""
    from sim.scene import SoccerScene
    from sim.views import fully_in_view, random_pose
    from sim.vision_presets import landmark_shapes

    own = None if camera == "robot_qvga" else SoccerScene(SceneConfig(camera=camera))
    s = scene if own is None else own
    try:
        shapes = landmark_shapes(s.config)
        rng = np.random.default_rng(31)
        hits = n_vis = spurious = 0
        for _ in range(40):
            pose, pan = random_pose(s, rng)
            left, right = s.render_stereo(pose, pan, rng=rng)
            dets = detect_landmarks(left, right, s.palette, rig=s.rig, shapes=shapes)
            truth = s.true_pixels(pose, pan)
            in_view, ranges = fully_in_view(s, pose, pan)
            for i, name in enumerate(s.landmarks):
                det = dets.get(name)
                if det is not None and not (in_view[i] and
                                            np.all(np.abs(np.array(det[:4]) - truth[name]) < 3)):
                    spurious += 1
                if in_view[i] and ranges[i] <= 2.0:
                    n_vis += 1
                    hits += det is not None
        assert n_vis >= 30
        assert hits / n_vis >= (0.95 if camera == "robot_qvga" else 0.90)
        assert spurious == 0
    finally:
        if own is not None:
            own.close()


# --------------------------------------------------------------------------- issue 15 additions
def test_palette_save_load_round_trip(tmp_path, palette):
    path = tmp_path / "p.npz"
    palette.save(path)
    back = Palette.load(path)
    assert back.classes == palette.classes and back.bits == palette.bits
    assert np.array_equal(back.lut, palette.lut) and np.array_equal(back.core, palette.core)
    assert path.stat().st_size < 50_000
    (tmp_path / "bad.npz").write_bytes(b"not a palette")
    with pytest.raises(ValueError, match="palette file"):
        Palette.load(tmp_path / "bad.npz")


def test_palette_fit_background_carves_a_distractor_of_the_same_hue_out():
    """An orange ball labelled background beside a red landmark: the HSV box fitted to the
    red pixels alone would reach the ball's colour once widened; the carved table refuses
    the cells where the ball's pixels outnumber the landmark's, and keeps the landmark."""
    red, ball = (200, 20, 15), (205, 60, 10)  # hue 2 deg and 14 deg
    img = field_image()
    draw_disc(img, 80, 100, 10, red)
    draw_disc(img, 200, 100, 10, ball)
    yy, xx = np.mgrid[:240, :320]
    lm = (xx - 80) ** 2 + (yy - 100) ** 2 <= 81
    bg = (xx - 80) ** 2 + (yy - 100) ** 2 > 144
    wide = Palette.fit([img], [{"red": lm}], margin_deg=20.0)
    assert classify(img, wide)[100, 200] == 1  # the widened box takes the ball
    carved = Palette.fit([img], [{"red": lm}], margin_deg=20.0, background=[bg])
    assert classify(img, carved)[100, 200] == 0
    assert classify(img, carved)[100, 80] == 1
    with pytest.raises(ValueError, match="background"):
        Palette.fit([img], [{"red": lm}], background=[bg, bg])


def _occluded_pair(cut_fraction, r=9.0, disparity=9.0):
    """A red disc at (100, 120) in the left image (shifted by the disparity in the right)
    whose lower part is hidden by a grey bar: ``cut_fraction`` of the disc's height."""
    left, right = stereo_discs([("red", 100.0, 120.0, r)], disparity)
    top = int(round(120 + r - 2 * r * cut_fraction))
    for img, u in ((left, 100.0), (right, 100.0 - disparity)):
        img[top:, int(u - 2 * r):int(u + 2 * r)] = (90, 90, 90)
    return left, right


def test_occlusion_policy_drops_less_than_half_visible_and_inflates_cov_otherwise(palette):
    """A disc hidden by a straight edge (a robot in front): whole -> the model's cov; a
    quarter hidden -> reported, its cov grown to cover the centroid shift (error within
    3 sigma); more than half hidden -> not reported. True centre (100, 120)."""
    from localization.vision import OcclusionPolicy, PixelNoiseModel, missing_fraction

    model = PixelNoiseModel(noise=[[0.0, 0.0, 0.0]] * 4, systematic=[[0.01, 0.0]] * 4)
    out = {}
    for cut in (0.0, 0.3, 0.65):
        left, right = _occluded_pair(cut)
        dets, blobs = detect_landmarks(left, right, palette, noise_model=model,
                                       return_blobs=True, max_elongation=3.0,
                                       min_ellipse_iou=0.5)
        out[cut] = (dets.get("red"), blobs.get("red"))
    whole, _ = out[0.0]
    assert whole.cov[0, 0] == pytest.approx(0.01)
    part, (bl, _) = out[0.3]
    assert part is not None and 0.15 < missing_fraction(bl) < 0.4
    err = np.array(part[:4]) - (100.0, 120.0, 91.0, 120.0)
    assert abs(err[1]) > 1.0  # the centroid is biased upwards ...
    assert np.all(np.abs(err) <= 3 * np.sqrt(np.diag(part.cov)))  # ... and says so
    assert out[0.65][0] is None  # more than half hidden: not reported
    # With the drop threshold lifted it would be reported, its cov larger still.
    left, right = _occluded_pair(0.65)
    lax = detect_landmarks(left, right, palette, noise_model=model, max_elongation=3.0,
                           min_ellipse_iou=0.5, occlusion=OcclusionPolicy(max_missing=0.95))
    assert lax["red"].cov[1, 1] > part.cov[1, 1]
    with pytest.raises(ValueError, match="OcclusionPolicy"):
        detect_landmarks(left, right, palette, occlusion=0.5)


def test_motion_blur_is_not_mistaken_for_occlusion():
    """A whole landmark smeared by a fast turn (yaw + pan ~4.4 rad/s) is longer than it is
    wide; the occlusion policy must judge the missing share against the disc its disparity
    predicts, not against the blob's stretched major axis, so its cov is the noise model's
    (a x20-170 inflation here before), and its error lies well within it."""
    from localization.vision import OcclusionPolicy
    from sim.scene import SoccerScene
    from sim.vision_presets import default_pixel_noise_model, landmark_shapes, scene_palette

    pose, pan = [-0.141, 0.296, -2.159], -0.851
    with SoccerScene() as scene:  # the default camera: its exposure blurs the motion
        left, right = scene.render_stereo(pose, pan, motion=(-0.069, 0.0, -1.921, -2.509),
                                          rng=np.random.default_rng(0))
        truth = scene.true_pixels(pose, pan)["red"]
    kw = dict(rig=scene.rig, shapes=landmark_shapes(scene.config),
              noise_model=default_pixel_noise_model(scene.config.camera))
    pal = scene_palette(scene)
    det = detect_landmarks(left, right, pal, **kw)["red"]
    plain = detect_landmarks(left, right, pal, **kw,
                             occlusion=OcclusionPolicy(max_missing=0.999, deadzone=0.999))["red"]
    np.testing.assert_allclose(det.cov, plain.cov)
    err = np.array(det[:4]) - truth
    assert np.all(np.abs(err) <= 3 * np.sqrt(np.diag(det.cov)))


# --------------------------------------------------------------------------- coarse pass
def _coarse_rois_by_definition(img, palette, rows=None):
    """The coarse pass's ROIs from their definition, in numpy: per class, the bounding box of
    its samples (every 2nd pixel of every 2nd row, within ``rows``); where the box is far
    sparser than a disc (area > 4 samples + 16), of the samples alone that lie in a 2x2
    full-resolution square of their class; then 2 px more on the low side and 4 on the high
    (clipped). Also returns the classes that were sparse. The image must have a background
    frame 1 px wide (no neighbour outside it is read)."""
    H, W = img.shape[:2]
    y0, y1 = rows or (0, H)
    full = palette.classify(img)
    sq = np.zeros((H + 1, W + 1), np.int16)  # class of the 2x2 square anchored at (y, x), -1 mixed
    a, b, c, d = full[:-1, :-1], full[:-1, 1:], full[1:, :-1], full[1:, 1:]
    sq[1:H, 1:W] = np.where((a == b) & (a == c) & (a == d), a, -1)
    rois, sparse = {}, set()
    for k1 in range(1, len(palette.classes) + 1):
        ys, xs = np.nonzero(full[y0:y1:2, ::2] == k1)
        ys = ys + y0 // 2
        if not len(ys):
            continue
        if (np.ptp(xs) + 1) * (np.ptp(ys) + 1) > 4 * len(xs) + 16:
            sparse.add(k1)
            fy, fx = 2 * ys, 2 * xs  # the four squares that hold the sample (shifted by one)
            keep = ((sq[fy, fx] == k1) | (sq[fy, fx + 1] == k1) | (sq[fy + 1, fx] == k1)
                    | (sq[fy + 1, fx + 1] == k1))
            ys, xs = ys[keep], xs[keep]
            if not len(ys):
                continue
        rois[k1 - 1] = (max(0, 2 * int(xs.min()) - 2), max(0, 2 * int(ys.min()) - 2),
                        min(W, 2 * int(xs.max()) + 4), min(H, 2 * int(ys.max()) + 4))
    return rois, sparse


def test_coarse_rois_follow_their_definition(palette):
    """Against the definition (in numpy, above): discs of three sizes, a one-pixel line and a
    scatter of one-pixel specks of landmark colours (the sparse case) on a noisy field, in
    the whole image, in row bands and for some classes only, contiguous or not."""
    from localization.vision import _coarse_rois

    left, _ = stereo_discs([("red", 100.3, 80.6, 7), ("blue", 200.8, 150.2, 4),
                            ("yellow", 40.1, 30.9, 2.5)])
    rng = np.random.default_rng(9)
    img = np.clip(left + rng.normal(0, 12, left.shape), 0, 255).astype(np.uint8)
    cv2.line(img, (20, 220), (300, 205), RGB8["magenta"], 1)
    ys, xs = rng.integers(1, 239, 60), rng.integers(1, 319, 60)
    img[ys, xs] = RGB8["yellow"]
    img[[0, -1]] = img[:, [0, -1]] = FIELD  # the background frame the definition needs
    sparse_seen = set()
    for rows in (None, (60, 171), (0, 240), (200, 230)):
        want, sparse = _coarse_rois_by_definition(img, palette, rows)
        sparse_seen |= sparse
        assert _coarse_rois(img, palette, rows=rows) == want
        assert _coarse_rois(img, palette, only={0, 3}, rows=rows) == {
            k: v for k, v in want.items() if k in (0, 3)}
    full, _ = _coarse_rois_by_definition(img, palette)
    assert _coarse_rois(np.ascontiguousarray(img[:, ::-1])[:, ::-1], palette) == full
    # Every branch was taken: compact classes (red, blue), scattered ones kept for the squares
    # in them (yellow: specks and a small disc) or dropped (magenta: a one-pixel line).
    assert set(full) == {0, 1, 2} and {2, 4} <= sparse_seen
    assert _coarse_rois(np.full((240, 320, 3), FIELD, np.uint8), palette) == {}


def test_class_components_match_opencv_on_random_masks():
    """The compiled blob pass against OpenCV on random images (any strides): the class mask
    with holes filled (cv2.floodFill from outside), its 8-connected components, labels and
    stats (cv2.connectedComponentsWithStats, same numbering), each component's moments
    (cv2.moments, to the bit) and its strong pixels."""
    from localization._vision_kernels import class_components

    bits, rng = 6, np.random.default_rng(1)
    cells = np.arange(1 << 18)
    lut = np.where(cells >> 12 >= 32, 1, 0).astype(np.uint8)  # class 1: red channel >= 128
    core = cells >> 12 >= 48
    for trial in range(300):
        h, w = rng.integers(3, 60, 2)
        img = np.zeros((h, w, 3), np.uint8)
        if trial % 3 == 0:  # speckle: many components
            img[..., 0] = rng.integers(0, 256, (h, w))
        else:  # discs with holes
            yy, xx = np.mgrid[:h, :w]
            for _ in range(rng.integers(1, 5)):
                cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(1, 20)
                img[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r, 0] = rng.integers(128, 256)
            img[rng.random((h, w)) < (0.05 if trial % 3 == 1 else 0.3), 0] = 0
        crop = img if trial % 2 else img[:, ::-1]
        labels, stats, moments, strong = class_components(crop, lut, core, bits, 1)
        idx = ((crop[..., 0] >> 2).astype(int) << 12) | ((crop[..., 1] >> 2).astype(int) << 6) \
            | (crop[..., 2] >> 2)
        pad = np.zeros((h + 2, w + 2), np.uint8)
        pad[1:-1, 1:-1] = lut[idx] == 1
        cv2.floodFill(pad, None, (0, 0), 2)
        n, ref_labels, ref_stats, _ = cv2.connectedComponentsWithStats(
            (pad[1:-1, 1:-1] != 2).view(np.uint8), connectivity=8)
        assert np.array_equal(labels, ref_labels) and np.array_equal(stats, ref_stats[1:])
        for i, (bx, by, bw, bh, _) in enumerate(ref_stats[1:]):
            m = ref_labels[by:by + bh, bx:bx + bw] == i + 1
            mo = cv2.moments(m.view(np.uint8), binaryImage=True)
            assert moments[i].tolist() == [mo[k] for k in ("m00", "m10", "m01", "mu20", "mu11",
                                                           "mu02")]
            assert strong[i] == np.count_nonzero(core[idx][by:by + bh, bx:bx + bw] & m)


def test_coverage_kernels_match_the_opencv_computation():
    """The compiled parts of soft_centroid against the OpenCV calls that define them, to the
    bit, on random blobs in random images (discs on a smooth background, and pure noise):
    the interior (cv2.erode), its mean colour (cv2.mean), the background frame's mean
    (cv2.sumElems) and the moments of the coverage image with the interior at 255
    (cv2.moments)."""
    from localization._vision_kernels import coverage_frame, coverage_moments

    rng = np.random.default_rng(4)
    for trial in range(200):
        H, W = 60, 80
        img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        if trial % 2:
            img = cv2.GaussianBlur(img, (9, 9), 3)
            draw_disc(img, rng.uniform(15, 65), rng.uniform(15, 45), rng.uniform(2, 9),
                      tuple(int(c) for c in rng.integers(0, 256, 3)))
        h, w = (int(v) for v in rng.integers(2, 20, 2))
        x, y = int(rng.integers(1, W - w)), int(rng.integers(1, H - h))
        mask = rng.random((h, w)) < 0.9
        x0, y0, x1, y1 = max(0, x - 3), max(0, y - 3), min(W, x + w + 3), min(H, y + h + 3)
        inner, n, c, b = coverage_frame(img, x, y, w, h, mask, x0, y0, x1, y1)
        ref_inner = cv2.erode(mask.view(np.uint8), np.ones((3, 3), np.uint8),
                              borderType=cv2.BORDER_CONSTANT, borderValue=0)
        assert np.array_equal(inner, ref_inner.view(bool)) and n == cv2.countNonZero(ref_inner)
        crop = img[y0:y1, x0:x1]
        s_all, s_in = cv2.sumElems(crop), cv2.sumElems(crop[1:-1, 1:-1])
        frame = crop.shape[0] * crop.shape[1] - (crop.shape[0] - 2) * (crop.shape[1] - 2)
        assert b.tolist() == [(s_all[i] - s_in[i]) / frame for i in range(3)]
        if n:
            assert c.tolist() == list(cv2.mean(img[y:y + h, x:x + w], ref_inner)[:3])
        alpha = rng.integers(0, 256, (y1 - y0 - 2, x1 - x0 - 2), dtype=np.uint8)
        ref = alpha.copy()
        iy, ix = y - y0 - 1, x - x0 - 1
        ref[iy:iy + h, ix:ix + w][inner] = 255
        mo = cv2.moments(ref)
        assert coverage_moments(alpha, inner, iy, ix) == (mo["m00"], mo["m10"], mo["m01"])


def test_ellipse_iou_of_its_own_ellipse_and_of_parts_of_it():
    """The blob gate's IoU against its definition: the mask of pixel centres inside the
    moments' ellipse ``(p - c)^T C^-1 (p - c) <= 4`` has IoU 1; with k of its pixels removed,
    (A - k) / A; a disjoint blob beside it, 0."""
    from localization.vision import _ellipse_iou

    cx, cy, cxx, cxy, cyy = 9.3, 7.8, 9.0, 2.5, 5.0
    yy, xx = np.mgrid[:20, :22]
    dx, dy = xx - cx, yy - cy
    det = cxx * cyy - cxy * cxy
    ell = (cyy * dx * dx - 2 * cxy * dx * dy + cxx * dy * dy) <= 4 * det
    area = int(ell.sum())
    assert area > 60 and _ellipse_iou(ell, area, cx, cy, cxx, cxy, cyy) == 1.0
    part = ell.copy()
    part[np.nonzero(ell)[0][:7], np.nonzero(ell)[1][:7]] = False
    assert _ellipse_iou(part, area - 7, cx, cy, cxx, cxy, cyy) == pytest.approx((area - 7) / area)
    # The ellipse in a grid offset from the mask's (it reaches beyond the mask's frame).
    small = np.ones((3, 3), bool)
    assert _ellipse_iou(small, 9, 30.0, 30.0, cxx, cxy, cyy) == 0.0


def test_right_image_rows_hold_every_pairable_blob():
    """The right image is searched only in the rows a blob that can pair with a left one
    occupies (_epipolar_rows). Checked where lens distortion moves rows most (webcam_jpeg's
    strong barrel): every right blob that passes the epipolar and disparity checks against a
    left blob, found by searching the whole right image, lies inside those rows."""
    from localization.vision import _blobs_of, _centroids, _coarse_rois, _epipolar_rows, _make_gate
    from sim.scene import SoccerScene
    from sim.views import random_pose

    gate, checked = _make_gate(), 0
    with SoccerScene(SceneConfig(camera="webcam_jpeg")) as sc:
        pal, rng = sc.palette, np.random.default_rng(12)
        for _ in range(30):
            left, right = sc.render_stereo(*random_pose(sc, rng))
            rois = _coarse_rois(left, pal)
            if not rois:
                continue
            y0, y1 = _epipolar_rows(rois.values(), 1.5, left.shape[0])
            bl, br = _blobs_of(left, pal, rois, gate), _blobs_of(right, pal, _coarse_rois(right, pal), gate)
            cl, cr = _centroids(bl, br, sc.rig)
            for name in bl.keys() & br.keys():
                for a, (_, av) in zip(bl[name], cl[name]):
                    for b, (bu, bv) in zip(br[name], cr[name]):
                        if a.ok and b.ok and abs(av - bv) <= 1.5 and a.u > b.u:
                            assert y0 <= b.bbox[1] and b.bbox[1] + b.bbox[3] <= y1
                            checked += 1
    assert checked >= 15
    # The worst case the 8 extra rows are for: a point and the same point 60 px (the nearest
    # landmark's disparity) to the side, projected through webcam_jpeg's lens by OpenCV.
    rig = sc.rig
    K = np.array([[rig.f, 0, rig.ou], [0, rig.f, rig.ov], [0, 0, 1.0]])
    u, v = np.meshgrid(np.linspace(0, 319, 81), np.linspace(0, 239, 61))
    ray = np.stack([(u.ravel() - rig.ou) / rig.f, (v.ravel() - rig.ov) / rig.f, np.ones(u.size)], 1)
    shifted = ray - [60 / rig.f, 0, 0]
    dv = [cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, np.array(rig.dist_coeffs))[0][:, 0, 1]
          for p in (ray, shifted)]
    assert 2.0 < np.abs(dv[0] - dv[1]).max() < 8 - 1.5
