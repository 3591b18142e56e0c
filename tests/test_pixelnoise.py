"""localization.pixelnoise: the per-detection pixel covariance. Fitting against synthetic errors
of a known distribution, files, and the shipped preset model against Monte Carlo renders of the
same view under independent camera noise."""
import dataclasses
import math
import numpy as np
import pytest

from localization.vision import Detection, PixelNoiseModel, detect_landmarks

TRUE = PixelNoiseModel(noise=[[0.006, 2e-4, 0.02]] * 4, systematic=[[0.006, 0.2], [0.05, 0.0],
                                                               [0.008, 0.1], [0.05, 0.0]],
                       rho=(0.5, 0.0), typical_noise=5.0, typical_core=0.8,
                       disparity=(0.004, 0.02, 0.05, 0.0, 0.2, 0.5))


def synthetic(model, n_views, n_seeds, rng):
    """Errors drawn from the distribution the model describes (its definition, written out):
    per view a systematic (u_l, u_r) pair with correlation rho, per draw independent noise."""
    dets, truth, ids = [], [], []
    for i in range(n_views):
        r = rng.uniform(2.5, 12.0) * rng.uniform(0.9, 1.1, size=2)  # both images alike
        area = np.round(math.pi * r * r).astype(int)
        r = np.sqrt(area / math.pi)
        sig = rng.uniform(2.0, 12.0, size=2)
        core = rng.uniform(0.5, 1.0, size=2)
        c = np.asarray(model.systematic)
        sd = np.sqrt(c[:, 0] + c[:, 1] / r[[0, 0, 1, 1]] ** 2)
        z = rng.standard_normal(4)
        z[3] = model.rho[1] * z[1] + math.sqrt(1 - model.rho[1] ** 2) * z[3]
        bias = sd * z
        # (u_l, u_r): their covariance from the disparity's variance c_d + f_d/r + e_d/r^2.
        cd, fd, ed, pd, qd, psi = model.disparity
        rm = r.mean()
        t = rng.uniform(20, 200, size=4)
        vd = (cd + fd / rm + ed / rm ** 2
              + (pd + qd / rm) * (1 - math.cos(math.pi * (t[0] - t[2]) - psi)))
        bound = 0.999 * sd[0] * sd[2]
        c_lr = np.clip(0.5 * (sd[0] ** 2 + sd[2] ** 2 - vd), -bound, bound)
        bias[[0, 2]] = np.linalg.cholesky([[sd[0] ** 2, c_lr], [c_lr, sd[2] ** 2]]) @ z[[0, 2]]
        a = np.asarray(model.noise)
        s4 = [0, 0, 1, 1]
        nsd = np.sqrt((a[:, 0] + a[:, 1] * sig[s4] ** 2 + a[:, 2] * (1 - core[s4])) / r[s4])
        for _ in range(n_seeds):
            e = bias + nsd * rng.standard_normal(4)
            dets.append(Detection(*(t + e), int(area[0]), int(area[1]), float(sig[0]),
                                  float(sig[1]), float(core[0]), float(core[1])))
            truth.append(t)
            ids.append(i)
    return dets, np.array(truth), np.array(ids)


def test_fit_recovers_a_known_model():
    dets, truth, ids = synthetic(TRUE, 3000, 8, np.random.default_rng(0))
    fit = PixelNoiseModel.fit(dets, truth, view_ids=ids)
    for area, sig, core in ((40, 3.0, 0.6), (80, 8.0, 0.9), (400, 12.0, 0.7)):
        d = Detection(0, 0, 0, 0, area, area, sig, sig, core, core)
        want, got = TRUE.predict(d), fit.predict(d)
        assert np.diag(got) == pytest.approx(np.diag(want), rel=0.12)
        assert np.diag(fit.predict(d, systematic=False)) == pytest.approx(
            np.diag(TRUE.predict(d, systematic=False)), rel=0.12)
    # The disparity term: each view's squared disparity error against the fitted prediction.
    assert np.isfinite(fit.disparity).all() and fit.disparity_variance(4.0, 5.0) > 0


def test_disparity_term_follows_the_colour_period():
    """Squared disparity errors whose variance follows the 2-px period (the distribution the
    term describes, drawn directly): the fit finds the phase and the amplitude, and its
    prediction has unit ratio to the errors' second moment on every phase, which no model
    without the periodic term has."""
    from localization.pixelnoise import _fit_disparity

    rng = np.random.default_rng(3)
    n = 4000
    r, d = rng.uniform(2.5, 12.0, n), rng.uniform(3.0, 30.0, n)
    cd, fd, ed, pd, qd, psi = TRUE.disparity
    var = cd + fd / r + ed / r ** 2 + (pd + qd / r) * (1 - np.cos(np.pi * d - psi))
    y = var * rng.standard_normal(n) ** 2
    fit = _fit_disparity(r, d, y)
    assert fit[5] == pytest.approx(psi, abs=0.2) and fit[4] == pytest.approx(qd, rel=0.25)
    model = PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, disparity=fit)
    z2 = y / model.disparity_variance(r, d)
    flat = y / np.mean(y)  # the best constant
    phase = np.mod(d, 2.0)
    bins = [(phase >= lo) & (phase < lo + 0.5) for lo in (0.0, 0.5, 1.0, 1.5)]
    assert all(abs(z2[b].mean() - 1) < 0.12 for b in bins), [z2[b].mean() for b in bins]
    assert max(abs(flat[b].mean() - 1) for b in bins) > 0.3


def _random_view(rng, ou, ov):
    """A random landmark image for the synthetic fits: blob radius ``r`` (px), its area and
    the true ``(u_l, v_l, u_r, v_r)`` at a random disparity (4-30 px) and image position."""
    r = rng.uniform(3.0, 10.0)
    d = rng.uniform(4.0, 30.0)
    u, v = ou + rng.uniform(-150, 150), ov + rng.uniform(-60, 60)
    return r, int(round(math.pi * r * r)), np.array([u + d / 2, v, u - d / 2, v])


def test_offaxis_term_recovers_a_shared_radial_error():
    """Errors with a radial part ``b (u - o_u) / f`` shared by both images (``b ~ N(0, k)``
    per view, the off-axis term's cause written out) on top of a model without it: the fit
    with the intrinsics recovers ``k``, the prediction whitens the mean-u error at the image
    side as at its centre, and the shared part leaves the disparity's variance alone."""
    rng = np.random.default_rng(5)
    f, ou, ov, k_true = 290.0, 160.0, 120.0, 0.06
    base = PixelNoiseModel(noise=[[0.006, 0, 0.02]] * 4, systematic=[[0.006, 0.2]] * 4,
                           typical_core=0.9, disparity=(0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    dets, truth, ids = [], [], []
    for i in range(3000):
        r, area, t = _random_view(rng, ou, ov)
        sd = math.sqrt(0.006 + 0.2 / r ** 2)
        c_lr = sd * sd - 0.005  # disparity variance 0.01
        e = np.zeros(4)
        e[[0, 2]] = np.linalg.cholesky([[sd ** 2, c_lr], [c_lr, sd ** 2]]) @ rng.standard_normal(2)
        e[[1, 3]] = sd * rng.standard_normal(2)
        b = math.sqrt(k_true) * rng.standard_normal()
        e += b * (t - (ou, ov, ou, ov)) / f  # the shared radial error
        for _ in range(2):
            n = np.sqrt(0.006 / r + 0.02 * 0.1 / r) * rng.standard_normal(4)
            dets.append(Detection(*(t + e + n), area, area, None, None, 0.9, 0.9))
            truth.append(t)
            ids.append(i)
    truth, ids = np.array(truth), np.array(ids)
    fit = PixelNoiseModel.fit(dets, truth, view_ids=ids, intrinsics=(f, ou, ov))
    assert fit.offaxis[0] == pytest.approx(k_true, rel=0.25)
    assert PixelNoiseModel.from_dict(fit.to_dict()) == fit
    plain = PixelNoiseModel.fit(dets, truth, view_ids=ids)  # format 3's terms only
    assert plain.offaxis is None
    err = np.array([d[:4] for d in dets]) - truth
    side = np.abs((truth[:, 0] + truth[:, 2]) / 2 - ou) > 100
    centre = np.abs((truth[:, 0] + truth[:, 2]) / 2 - ou) < 40

    def whitened_mean_u(model, mask):
        cov = np.array([model.predict(dets[i]) for i in np.flatnonzero(mask)])
        var = (cov[:, 0, 0] + cov[:, 2, 2] + 2 * cov[:, 0, 2]) / 4
        return float(np.mean(((err[mask, 0] + err[mask, 2]) / 2) ** 2 / var))

    assert whitened_mean_u(fit, side) == pytest.approx(1.0, abs=0.15)
    assert whitened_mean_u(fit, centre) == pytest.approx(1.0, abs=0.15)
    assert whitened_mean_u(plain, side) > 1.25  # without the term the sides are too tight
    d = dets[int(np.flatnonzero(side)[0])]
    c, c0 = fit.predict(d), plain.predict(d)
    vd = lambda m: m[0, 0] + m[2, 2] - 2 * m[0, 2]  # noqa: E731
    at_centre = d._replace(ul=ou + d.disparity / 2, ur=ou - d.disparity / 2)
    assert c[0, 0] > c0[0, 0]  # the side detection: wider than without the term
    assert vd(c) == pytest.approx(vd(fit.predict(at_centre)), rel=0.05)



def test_edge_term_recovers_a_disparity_error_growing_towards_the_sides():
    """Disparity errors whose systematic variance is ``0.01 + k rho^4`` (``rho`` the mean
    position's angle off the principal point: the edge term's definition, drawn directly).
    Given the other terms, the likelihood fit recovers ``k``; in the model's fit the term
    comes on top of the other terms as they are fitted (they take part of the sides'
    variance, so ``k`` comes out lower), and whitens the disparity at the sides without
    changing the centre, where it vanishes; without it the sides are too tight. Format 5
    still loads."""
    from localization.pixelnoise import _fit_edge

    rng = np.random.default_rng(11)
    n = 20000
    rho4 = rng.uniform(0.0, 0.55, n) ** 4
    v0 = rng.uniform(0.005, 0.02, n)
    y = (v0 + 0.1 * rho4) * rng.standard_normal(n) ** 2
    assert _fit_edge(v0, rho4, y) == pytest.approx(0.1, rel=0.15)
    assert _fit_edge(v0, rho4, v0 * rng.standard_normal(n) ** 2) < 0.02
    assert _fit_edge(v0, np.zeros(n), y) == 0.0
    f, ou, ov, k_true = 290.0, 160.0, 120.0, 0.1
    dets, truth, ids = [], [], []
    for i in range(3000):
        r, area, t = _random_view(rng, ou, ov)
        rho2 = (((t[0] + t[2]) / 2 - ou) ** 2 + (t[1] - ov) ** 2) / f ** 2
        vd = 0.01 + k_true * rho2 ** 2
        sd = math.sqrt(0.006 + 0.2 / r ** 2)
        c_lr = sd * sd - vd / 2
        e = np.zeros(4)
        e[[0, 2]] = np.linalg.cholesky([[sd ** 2, c_lr], [c_lr, sd ** 2]]) @ rng.standard_normal(2)
        e[[1, 3]] = sd * rng.standard_normal(2)
        for _ in range(2):
            n = np.sqrt(0.006 / r) * rng.standard_normal(4)
            dets.append(Detection(*(t + e + n), area, area, None, None, 0.9, 0.9))
            truth.append(t)
            ids.append(i)
    truth, ids = np.array(truth), np.array(ids)
    fit = PixelNoiseModel.fit(dets, truth, view_ids=ids, intrinsics=(f, ou, ov))
    assert 0.3 * k_true < fit.disparity_edge < 1.2 * k_true
    assert PixelNoiseModel.from_dict(fit.to_dict()) == fit
    without = dataclasses.replace(fit, disparity_edge=None)
    err = np.array([d[:4] for d in dets]) - truth
    rho = np.sqrt(np.array([fit.edge_rho2(d) for d in dets]))

    def whitened_disparity(model, mask):
        cov = np.array([model.predict(dets[i]) for i in np.flatnonzero(mask)])
        var = cov[:, 0, 0] + cov[:, 2, 2] - 2 * cov[:, 0, 2]
        return float(np.mean((err[mask, 0] - err[mask, 2]) ** 2 / var))

    side, centre = rho > 0.4, rho < 0.15
    assert whitened_disparity(fit, side) == pytest.approx(1.0, abs=0.12)
    assert whitened_disparity(without, side) > 1.2
    assert whitened_disparity(fit, centre) == pytest.approx(
        whitened_disparity(without, centre), abs=0.01)
    d = dets[0]._replace(ul=ou + 3.0, ur=ou - 3.0, vl=ov, vr=ov)
    assert np.allclose(fit.predict(d), without.predict(d), atol=1e-5)  # ~0 at the centre
    old = {**fit.to_dict(), "format": "pixel_noise_model/5"}
    del old["disparity_edge"]
    assert PixelNoiseModel.from_dict(old) == without
    for bad in (-0.1, math.nan, "0.1", True):
        with pytest.raises(ValueError, match="disparity_edge"):
            dataclasses.replace(fit, disparity_edge=bad)
    with pytest.raises(ValueError, match="disparity_edge needs"):
        dataclasses.replace(fit, disparity_edge=0.1, intrinsics=None, offaxis=None, common=None)

def test_prediction_is_a_covariance():
    for area in (15, 60, 500):
        cov = TRUE.predict(Detection(0, 0, 0, 0, area, int(area * 0.8), math.nan, 4.0))
        assert cov.shape == (4, 4) and np.allclose(cov, cov.T)
        assert np.linalg.eigvalsh(cov).min() > 0
        assert cov[0, 1] == 0 and cov[0, 3] == 0  # u-v cross terms are not modelled
    small, big = (TRUE.predict(Detection(0, 0, 0, 0, a, a, 5.0, 5.0))[0, 0] for a in (20, 300))
    assert small > big  # smaller blobs, larger error


def test_save_load_and_bad_input(tmp_path):
    path = tmp_path / "m.json"
    TRUE.save(path)
    assert PixelNoiseModel.load(path) == TRUE
    # Format 2 (no disparity term; rho sets the (u_l, u_r) correlation) still loads.
    old = {**TRUE.to_dict(), "format": "pixel_noise_model/2"}
    del old["disparity"]
    two = PixelNoiseModel.from_dict(old)
    three = PixelNoiseModel.from_dict({**TRUE.to_dict(), "format": "pixel_noise_model/3",
                                       "offaxis": None, "intrinsics": None})
    assert three == TRUE and three.offaxis is None
    with pytest.raises(ValueError, match="intrinsics"):
        PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, offaxis=(0.1, 0.0))
    with pytest.raises(ValueError, match="intrinsics"):
        PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, common=(0.1, 0, 0, 0))
    for bad in ((0.1, -1, 0, 0), (0, 0, 0, 0), (1, 2)):
        with pytest.raises(ValueError, match="common"):
            PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, common=bad,
                            intrinsics=(290.0, 160.0, 120.0))
    four = PixelNoiseModel.from_dict({**TRUE.to_dict(), "format": "pixel_noise_model/4"})
    assert four == TRUE and four.common is None
    assert two.disparity is None
    c = two.predict(Detection(0, 0, 0, 0, 50, 50, 5.0, 5.0))
    assert c[0, 2] == pytest.approx(0.5 * math.sqrt(c[0, 0] * c[2, 2]), rel=0.2)
    with pytest.raises(ValueError, match="disparity"):
        PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, disparity=(1, -1, 0))
    with pytest.raises(ValueError, match="disparity"):
        PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, disparity=(1, 1, 0))
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a pixel noise model"):
        PixelNoiseModel.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="no pixel noise model"):
        PixelNoiseModel.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="noise"):
        PixelNoiseModel(noise=[[-1, 0, 0]] * 4, systematic=[[0, 0]] * 4)
    with pytest.raises(ValueError, match="rho"):
        PixelNoiseModel(noise=[[0, 0, 0]] * 4, systematic=[[0, 0]] * 4, rho=(2.0, 0.0))
    with pytest.raises(ValueError, match="true_pixels"):
        PixelNoiseModel.fit([Detection(0, 0, 0, 0, 9, 9, 1, 1)] * 10, np.zeros((9, 4)))
    with pytest.raises(ValueError, match="area_left"):
        TRUE.predict((1.0, 2.0, 3.0, 4.0))


def test_shipped_models_load_for_the_presets():
    from sim.camera import PRESETS
    from sim.vision_presets import default_pixel_noise_model

    for name in ("robot_qvga", "low_light"):
        m = default_pixel_noise_model(name)
        assert m.camera == name
        assert default_pixel_noise_model(PRESETS[name]) == m
    with pytest.raises(ValueError, match="no pixel noise model shipped"):
        default_pixel_noise_model("no_such_camera")


def test_predicted_noise_matches_monte_carlo_over_camera_noise(scene):
    """Same views, independent camera-noise draws: the spread of the detections (their
    Monte Carlo variance) against the model's frame-to-frame variance, pooled over views."""
    from sim.views import random_pose
    from sim.vision_presets import default_pixel_noise_model, landmark_shapes

    model = default_pixel_noise_model(scene.config.camera)
    shapes = landmark_shapes(scene.config)
    rng = np.random.default_rng(77)
    mc, pred = [], []
    views = 0
    # The model is a mean over views: pool many. Per view the coverage centroid's variance
    # scatters 0.1-7x around it (it depends on the landmark's colour, which the model
    # does not see): 24 views gave pooled ratios of 0.88-1.46 over three seeds, 48 views
    # 0.93-1.01.
    while views < 48:
        pose, pan = random_pose(scene, rng)
        runs = {}
        for _ in range(6):
            left, right = scene.render_stereo(pose, pan, rng=rng)
            for name, det in detect_landmarks(left, right, scene.palette, rig=scene.rig,
                                              shapes=shapes, noise_model=model).items():
                runs.setdefault(name, []).append(det)
        for name, ds in runs.items():
            if len(ds) < 6:
                continue
            u = np.array([[d.ul, d.ur] for d in ds])
            mc.append(u.var(axis=0, ddof=1))
            pred.append(np.mean([np.diag(model.predict(d, systematic=False))[[0, 2]]
                                 for d in ds], axis=0))
            assert isinstance(ds[0], Detection)
            # cov = the model's prediction + the occlusion policy's diagonal term (>= 0,
            # zero for a whole disc; localization.vision.OcclusionPolicy).
            extra = ds[0].cov - model.predict(ds[0])
            assert np.array_equal(extra, np.diag(np.diag(extra))) and np.all(np.diag(extra) >= 0)
            views += 1
    # u_l and u_r pooled (independent noise) over the 48 views.
    ratio = np.mean(mc) / np.mean(pred)
    assert ratio == pytest.approx(1.0, abs=0.2), (ratio, np.mean(mc, axis=0), np.mean(pred, axis=0))


def test_common_mode_term_whitens_the_bearing_where_the_image_terms_cannot():
    """Errors built from a common part ``m ~ N(0, var_m(r))`` and a difference part
    ``delta ~ N(0, var_d(r))`` (``e_l = m + delta / 2``, ``e_r = m - delta / 2``) whose
    disparity variance has a ``1 / r`` term: each image's variance ``var_m + var_d / 4`` is
    then not of the per-image form ``c + e / r^2``, so the bearing's variance those terms
    imply, ``(var_l + var_r + 2 cov) / 4``, is wrong for small and large blobs. The
    common-mode term, fitted on the mean directly, whitens the mean's error to 1 for both and
    leaves the disparity's variance as the disparity term gives it."""
    rng = np.random.default_rng(11)
    f, ou, ov = 290.0, 160.0, 120.0
    dets, truth = [], []
    for _ in range(4000):
        r, area, t = _random_view(rng, ou, ov)
        vm, vd = 0.001 + 0.02 / r ** 2, 0.005 + 0.3 / r
        m, delta = math.sqrt(vm) * rng.standard_normal(), math.sqrt(vd) * rng.standard_normal()
        e = np.array([m + delta / 2, 0.0, m - delta / 2, 0.0])
        e[[1, 3]] = 0.1 * rng.standard_normal(2)
        dets.append(Detection(*(t + e), area, area, None, None, 0.9, 0.9))
        truth.append(t)
    truth = np.array(truth)
    fit = PixelNoiseModel.fit(dets, truth, intrinsics=(f, ou, ov))
    assert fit.common is not None and PixelNoiseModel.from_dict(fit.to_dict()) == fit
    without = dataclasses.replace(fit, common=None)
    err = np.array([d[:4] for d in dets]) - truth
    radius = np.sqrt(np.array([d.area_left for d in dets]) / math.pi)
    small, large = radius < 4.5, radius > 8.5

    def whitened(model, mask):
        cov = np.array([model.predict(dets[i]) for i in np.flatnonzero(mask)])
        vm = (cov[:, 0, 0] + cov[:, 2, 2] + 2 * cov[:, 0, 2]) / 4
        vd = cov[:, 0, 0] + cov[:, 2, 2] - 2 * cov[:, 0, 2]
        return (float(np.mean(((err[mask, 0] + err[mask, 2]) / 2) ** 2 / vm)),
                float(np.mean((err[mask, 0] - err[mask, 2]) ** 2 / vd)))

    for mask in (small, large):
        wm, wd = whitened(fit, mask)
        assert wm == pytest.approx(1.0, abs=0.15) and wd == pytest.approx(1.0, abs=0.15)
    worst = max(abs(whitened(without, mask)[0] - 1.0) for mask in (small, large))
    assert worst > 0.3  # the per-image terms' bearing variance is off for one size
    vdis = lambda m: m[0, 0] + m[2, 2] - 2 * m[0, 2]  # noqa: E731
    for det in dets[:50]:
        c, c0 = fit.predict(det), without.predict(det)
        assert np.linalg.eigvalsh(c).min() > 0
        assert vdis(c) == pytest.approx(vdis(c0), rel=1e-9)  # the disparity term's, unchanged


def test_frame_term_recovers_the_correlation_of_two_landmarks_disparity_errors():
    """Pairs of detections of one frame whose disparity errors correlate at kappa (drawn from
    the joint covariance of the model's own predictions and the frame term's cross block):
    the likelihood fit recovers kappa, and 0 where the pairs are independent. The cross block
    gives corr(d_a, d_b) = kappa exactly and a positive semi-definite joint covariance for any
    |kappa| <= 1; format 6 files load with kappa 0; bad values are refused."""
    from localization.pixelnoise import frame_cross_cov
    from sim.vision_presets import default_pixel_noise_model

    model = default_pixel_noise_model("robot_qvga")
    f, ou, ov = model.intrinsics
    rng = np.random.default_rng(12)
    w = np.array([1.0, -1.0])
    for kappa in (-1.0, 0.3, 1.0):  # the definition, on random covariances
        A = rng.standard_normal((200, 2, 2)) * 0.2
        B = rng.standard_normal((200, 2, 2)) * 0.2
        ca, cb = A @ A.transpose(0, 2, 1), B @ B.transpose(0, 2, 1)
        x = frame_cross_cov(ca, cb, kappa)
        corr = (w @ x @ w) / np.sqrt((w @ ca @ w) * (w @ cb @ w))
        np.testing.assert_allclose(corr, kappa, rtol=1e-12)
        joint = np.block([[ca, x], [x.transpose(0, 2, 1), cb]])
        assert np.linalg.eigvalsh(joint).min() > -1e-12
    assert not frame_cross_cov(np.eye(2), np.eye(2), 0.0).any()

    def pairs(kappa, n):
        da, db, ta, tb = [], [], [], []
        for _ in range(n):
            views = [_random_view(rng, ou, ov) for _ in range(2)]
            dets = [Detection(*t, area, area, None, None, 0.9, 0.9) for _, area, t in views]
            c = [model.predict(d)[np.ix_((0, 2), (0, 2))] for d in dets]
            joint = np.block([[c[0], frame_cross_cov(c[0], c[1], kappa)],
                              [frame_cross_cov(c[1], c[0], kappa), c[1]]])
            e = np.linalg.cholesky(joint) @ rng.standard_normal(4)
            for d, (_, _, t), ei, out_d, out_t in ((dets[0], views[0], e[:2], da, ta),
                                                    (dets[1], views[1], e[2:], db, tb)):
                out_d.append(d._replace(ul=d.ul + ei[0], ur=d.ur + ei[1]))
                out_t.append(t)
        return da, db, np.array(ta), np.array(tb)

    fitted = model.fit_frame_correlation(*pairs(0.3, 2500))
    assert fitted.frame_disparity_corr == pytest.approx(0.3, abs=0.06)
    assert abs(model.fit_frame_correlation(*pairs(0.0, 2500)).frame_disparity_corr) < 0.06
    # The model's own cross block: its kappa on the detections' (u_l, u_r) covariances.
    d1, d2 = pairs(0.0, 1)[:2]
    want = frame_cross_cov(model.predict(d1[0])[np.ix_((0, 2), (0, 2))],
                           model.predict(d2[0])[np.ix_((0, 2), (0, 2))], fitted.frame_corr)
    np.testing.assert_allclose(fitted.frame_cross_cov(d1[0], d2[0]), want, rtol=1e-12)
    assert PixelNoiseModel.from_dict(fitted.to_dict()) == fitted
    old = {**fitted.to_dict(), "format": "pixel_noise_model/6"}
    del old["frame_disparity_corr"]
    assert PixelNoiseModel.from_dict(old).frame_corr == 0.0
    for bad in (1.0, -1.5, math.nan, "0.2", True):
        with pytest.raises(ValueError, match="frame_disparity_corr"):
            dataclasses.replace(model, frame_disparity_corr=bad)
    with pytest.raises(ValueError, match="kappa"):
        frame_cross_cov(np.eye(2), np.eye(2), 1.5)
    with pytest.raises(ValueError, match="at least 8 pairs"):
        model.fit_frame_correlation(*pairs(0.0, 3))
