"""Triangulation (eq. 1 + pan + xc) against the rig's exact projection; random-geometry helpers
that the estimator tests share."""
import numpy as np
import pytest

from localization import StereoRig, robot_to_world, triangulate, triangulation_jacobian
from localization.triangulation import triangulate_planar


def random_rig(rng):
    """A plausible random rig (f, b, principal point, xc, height, minimum disparity)."""
    w, h = int(rng.choice([160, 320, 640])), int(rng.choice([120, 240, 480]))
    return StereoRig(f=float(rng.uniform(150, 700)), baseline=float(rng.uniform(0.02, 0.15)),
                     ou=float((w - 1) / 2 + rng.uniform(-10, 10)),
                     ov=float((h - 1) / 2 + rng.uniform(-10, 10)),
                     xc=float(rng.uniform(-0.05, 0.12)), cam_height=float(rng.uniform(0.05, 0.4)),
                     width=w, height=h, min_disparity=float(rng.uniform(0.0, 2.0)))


def random_head_points(rng, rig, n, depth=(0.3, 2.5), max_bearing=0.5):
    """Head-frame points ``(n, 3)`` in front of the head with disparity > min_disparity + 1."""
    far = min(depth[1], rig.f * rig.baseline / (rig.min_disparity + 1.0))
    near = min(depth[0], 0.5 * far)
    dist = rng.uniform(near, far, n)
    bearing = rng.uniform(-max_bearing, max_bearing, n)
    return np.c_[dist * np.cos(bearing), dist * np.sin(bearing), rng.uniform(-0.2, 0.2, n)]


def random_observations(rng, rig, n, depth=(0.3, 2.5), pan_range=1.5):
    """Random true poses ``(n, 3)``, pans ``(n,)``, world landmarks ``(n, 3)`` and their exact
    projections ``(n, 4)`` ``[u_l, v_l, u_r, v_r]``."""
    pose = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    pan = rng.uniform(-pan_range, pan_range, n)
    world = robot_to_world(pose, rig.head_to_robot(random_head_points(rng, rig, n, depth), pan))
    return pose, pan, world, rig.project_world(pose, world, pan)


def test_triangulate_inverts_projection_over_random_rigs():
    rng = np.random.default_rng(10)
    for _ in range(20):
        rig = random_rig(rng)
        pan = rng.uniform(-2, 2, 300)
        p = rig.head_to_robot(random_head_points(rng, rig, 300), pan)
        uv = rig.project(p, pan)
        got = triangulate(rig, uv[:, 0], uv[:, 2], uv[:, 3], pan=pan)
        np.testing.assert_allclose(got, p, atol=1e-10, rtol=0)


def test_zero_pan_is_the_papers_equation_1():
    rig = StereoRig(f=290.0, baseline=0.03, ou=159.5, ov=119.5, xc=0.04, cam_height=0.1)
    ul, ur, vr = np.array([170.0, 150.0]), np.array([161.0, 139.5]), np.array([100.0, 130.0])
    d = ul - ur
    paper = np.c_[rig.xc + rig.f * rig.baseline / d,
                  -rig.baseline / 2 * (ul + ur - 2 * rig.ou) / d,
                  -rig.baseline * (vr - rig.ov) / d]
    got = triangulate(rig, ul, ur, vr)
    np.testing.assert_allclose(got[:, :2], paper[:, :2], rtol=1e-14)
    # The robot frame's origin is on the ground: Z adds the camera height to eq. (1)'s Z.
    np.testing.assert_allclose(got[:, 2], paper[:, 2] + rig.cam_height, rtol=1e-14)


def test_without_vr_z_is_nan_and_xy_unchanged():
    rng = np.random.default_rng(11)
    rig = random_rig(rng)
    _, pan, _, _ = random_observations(rng, rig, 50)
    p = rig.head_to_robot(random_head_points(rng, rig, 50), pan)
    uv = rig.project(p, pan)
    got = triangulate(rig, uv[:, 0], uv[:, 2], pan=pan)
    assert np.isnan(got[:, 2]).all()
    np.testing.assert_allclose(got[:, :2], p[:, :2], atol=1e-10)


def test_small_or_negative_disparity_is_nan_not_raised():
    rig = StereoRig(f=290.0, baseline=0.03, ou=159.5, ov=119.5, xc=0.0, cam_height=0.1,
                    min_disparity=2.0)
    got = triangulate(rig, [160.0, 160.0, 160.0, 160.0], [150.0, 158.0, 160.0, 165.0], 100.0)
    assert np.isfinite(got[0]).all()
    assert np.isnan(got[1:]).all()   # d = 2 (= min), 0, -5


def test_planar_terms_match_triangulate_and_finite_differences():
    rng = np.random.default_rng(12)
    for _ in range(10):
        rig = random_rig(rng)
        pan = rng.uniform(-2, 2, 200)
        uv = rig.project(rig.head_to_robot(random_head_points(rng, rig, 200), pan), pan)
        ul, ur = uv[:, 0], uv[:, 2]
        t = triangulate_planar(rig, ul, ur, pan)
        np.testing.assert_allclose(np.c_[t.X, t.Y], triangulate(rig, ul, ur, pan=pan)[:, :2],
                                   atol=1e-12)
        J = triangulation_jacobian(rig, ul, ur, pan)
        x0 = np.c_[ul, ur, pan]
        h = np.array([1e-5, 1e-5, 1e-7])
        fd = np.empty_like(J)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h[k]
            plus = triangulate(rig, *(x0 + e)[:, :2].T, pan=(x0 + e)[:, 2])[:, :2]
            minus = triangulate(rig, *(x0 - e)[:, :2].T, pan=(x0 - e)[:, 2])[:, :2]
            fd[:, :, k] = (plus - minus) / (2 * h[k])
        scale = np.abs(J).max(axis=(1, 2), keepdims=True)
        assert np.max(np.abs(J - fd) / scale) < 1e-6


@pytest.mark.parametrize("kw, name", [(dict(rig="rig"), "rig"), (dict(ul=np.nan), "ul"),
                                      (dict(ur=[150.0, np.inf]), "ur"), (dict(vr="x"), "vr"),
                                      (dict(pan=np.nan), "pan")])
def test_bad_inputs_raise_naming_the_argument(kw, name):
    args = dict(rig=StereoRig(290.0, 0.03, 159.5, 119.5, 0.0, 0.1), ul=170.0, ur=160.0, vr=100.0,
                pan=0.0)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        triangulate(**args)


@pytest.mark.parametrize("kw, name", [(dict(vr=np.ones(3)), "vr"), (dict(pan=np.zeros(3)), "pan"),
                                      (dict(ur=np.ones(3)), "ur")])
def test_shapes_that_do_not_broadcast_are_named(kw, name):
    # These used to fail inside numpy with "operands could not be broadcast", naming nothing.
    rig = StereoRig(290.0, 0.03, 159.5, 119.5, 0.0, 0.1)
    args = {**dict(ul=np.full(2, 170.0), ur=160.0, vr=100.0, pan=0.0), **kw}
    with pytest.raises(ValueError, match=rf"{name} \(3,\)"):
        triangulate(rig, **args)
    if name != "vr":
        args.pop("vr")
        with pytest.raises(ValueError, match=rf"{name} \(3,\)"):
            triangulation_jacobian(rig, **args)
