import math

import numpy as np
import pytest

from localization import StereoRig, robot_to_world, world_to_robot


def test_from_fovy_matches_mujoco_convention():
    rig = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
    assert rig.f == pytest.approx(120 / math.tan(math.radians(22.5)))
    assert (rig.ou, rig.ov) == (159.5, 119.5)
    assert rig.fovy_deg == pytest.approx(45.0)


def test_projection_geometry_signs():
    rig = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
    # A point straight ahead of the head at 1 m, at camera height.
    ul, vl, ur, vr = rig.project([rig.xc + 1.0, 0.0, rig.cam_height])
    assert ul - ur == pytest.approx(rig.f * rig.baseline)  # disparity f b / X
    assert (ul + ur) / 2 == pytest.approx(rig.ou)
    assert vl == vr == pytest.approx(rig.ov)
    # Left of the robot (Y > 0) appears left in the image (smaller u); up is smaller v.
    ul2, vl2, _, _ = rig.project([rig.xc + 1.0, 0.1, rig.cam_height + 0.1])
    assert ul2 < ul and vl2 < vl
    # Panning the head left (phi > 0) moves a straight-ahead point to the right.
    ul3 = rig.project([rig.xc + 1.0, 0.0, rig.cam_height], pan=0.2)[0]
    assert ul3 > ul


def test_head_robot_round_trip():
    rng = np.random.default_rng(0)
    rig = StereoRig.from_fovy(50.0, 0.05, 0.02, 0.12)
    p = rng.normal(size=(100, 3))
    pan = rng.uniform(-2, 2, size=100)
    np.testing.assert_allclose(rig.head_to_robot(rig.robot_to_head(p, pan), pan), p, atol=1e-12)
    pose = rng.normal(size=(100, 3))
    np.testing.assert_allclose(robot_to_world(pose, world_to_robot(pose, p)), p, atol=1e-12)


@pytest.mark.parametrize("kw", [dict(f=-1.0), dict(baseline=0.0), dict(width=0), dict(ou=float("nan")),
                                dict(min_disparity=-1.0)])
def test_bad_rig_raises(kw):
    args = dict(f=290.0, baseline=0.03, ou=159.5, ov=119.5, xc=0.0, cam_height=0.1)
    args.update(kw)
    with pytest.raises(ValueError, match=next(iter(kw))):
        StereoRig(**args)


def test_frame_helpers_reject_other_trailing_sizes():
    # A (..., 4) array used to be read silently as planar points (its z and w dropped).
    pose = np.array([1.0, 2.0, 0.3])
    for fn, name in ((world_to_robot, "points_world"), (robot_to_world, "points_robot")):
        with pytest.raises(ValueError, match=name):
            fn(pose, np.ones((2, 4)))
        with pytest.raises(ValueError, match="pose"):
            fn(pose[:2], np.ones((2, 2)))
        assert fn(pose, np.ones((5, 2))).shape == (5, 2)
        assert fn(pose, np.ones(3)).shape == (3,)


def test_camera_matrix_and_distortion_coefficients():
    rig = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
    assert rig.dist_coeffs == (0.0,) * 5 and not rig.has_distortion
    np.testing.assert_array_equal(rig.camera_matrix,
                                  [[rig.f, 0, rig.ou], [0, rig.f, rig.ov], [0, 0, 1]])
    rig.camera_matrix[0, 0] = 1.0  # a new array each time: the rig cannot be changed
    assert rig.camera_matrix[0, 0] == rig.f
    d = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1, dist_coeffs=np.array([-0.1, 0.01, 0, 0, 0]))
    assert d.dist_coeffs == (-0.1, 0.01, 0.0, 0.0, 0.0) and d.has_distortion
    assert all(type(c) is float for c in d.dist_coeffs)
    assert hash(d) != hash(rig) and d != rig
    # The ideal projection does not depend on the lens; distort_pixels maps it.
    p = [rig.xc + 1.0, 0.3, rig.cam_height + 0.2]
    np.testing.assert_array_equal(d.project(p), rig.project(p))
    uv = d.project(p)[:2]
    r2 = np.sum(((uv - [d.ou, d.ov]) / d.f) ** 2)
    np.testing.assert_allclose(d.distort_pixels(uv) - [d.ou, d.ov],
                               (uv - [d.ou, d.ov]) * (1 - 0.1 * r2 + 0.01 * r2 * r2))
    with pytest.raises(ValueError, match="uv"):
        d.distort_pixels(np.zeros((3, 3)))


@pytest.mark.parametrize("dist", [(0.1, 0.0, 0.0, 0.0), (0.1, 0, 0, 0, float("nan")), "abcde",
                                  None, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)])
def test_bad_dist_coeffs_raise(dist):
    with pytest.raises(ValueError, match="dist_coeffs"):
        StereoRig(f=290.0, baseline=0.03, ou=159.5, ov=119.5, xc=0.0, cam_height=0.1,
                  dist_coeffs=dist)
