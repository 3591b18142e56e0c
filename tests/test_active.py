"""Active pan selection: information-driven best_pan and the nearest-landmark tracker."""
import math

import numpy as np
import pytest

from localization import StereoRig, world_to_robot
from localization.constants import BORDER_MARGIN_PX
from localization.active import (best_pan, nearest_landmark_pan, pan_scores,
                                 posterior_covariance, visible_landmarks)

RIG = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.10, 320, 240, min_disparity=2.0)
SIGMA_U2 = 0.9
LIMITS = math.radians(120.0)
X0 = np.zeros(3)
P0 = np.diag([0.05, 0.05, 0.05]) ** 2


def at(range_m, bearing_deg, z=0.15):
    """World point at range ``range_m`` and bearing ``bearing_deg`` from the pose X0."""
    b = math.radians(bearing_deg)
    return [range_m * math.cos(b), range_m * math.sin(b), z]


def independent_posterior(x, P, pan, landmarks):
    """Information-form posterior with finite-difference Jacobians of rig.project_world,
    fusing the landmarks that project inside both images (by the border margin) with
    disparity > min."""
    info = np.linalg.inv(P)
    for lm in landmarks:
        uv = RIG.project_world(x, lm, pan)
        if not (RIG.in_image(uv, BORDER_MARGIN_PX) and uv[0] - uv[2] > RIG.min_disparity):
            continue
        H = np.zeros((2, 3))
        for i in range(3):
            d = np.zeros(3)
            d[i] = 1e-6
            H[:, i] = (RIG.project_world(x + d, lm, pan)[[0, 2]]
                       - RIG.project_world(x - d, lm, pan)[[0, 2]]) / 2e-6
        info = info + H.T @ H / SIGMA_U2
    return np.linalg.inv(info)


@pytest.mark.parametrize("criterion", ["trace", "det"])
@pytest.mark.parametrize("near_pair", [True, False])
def test_best_pan_points_at_the_more_informative_landmark_set(criterion, near_pair):
    # Left (+60 deg): two landmarks; right (-60 deg): one. Whichever set is near constrains
    # the position better than the far one (2.2 m, disparity ~4 px).
    r_pair, r_single = (0.6, 1.8) if near_pair else (2.2, 0.5)
    lms = np.array([at(r_pair, 50), at(r_pair, 70), at(r_single, -60)])
    cands = np.radians(np.arange(-120, 121, 10.0))
    pan = best_pan(X0, P0, RIG, lms, current_pan=0.0, pan_limits=LIMITS, candidates=cands,
                   sigma_u2=SIGMA_U2, criterion=criterion)
    score = np.trace if criterion == "trace" else np.linalg.det
    ref = [score(independent_posterior(X0, P0, c, lms)[:2, :2]) for c in cands]
    assert pan == pytest.approx(cands[int(np.argmin(ref))])
    seen = visible_landmarks(RIG, X0, lms, pan)
    if near_pair:
        assert seen[0] and seen[1] and not seen[2] and pan > 0
    else:
        assert seen[2] and pan < 0
    # The predicted posterior is the EKF's, so it matches the information form.
    np.testing.assert_allclose(posterior_covariance(X0, P0, RIG, lms, pan, sigma_u2=SIGMA_U2),
                               independent_posterior(X0, P0, pan, lms), rtol=1e-5)
    np.testing.assert_allclose(pan_scores(X0, P0, RIG, lms, cands, sigma_u2=SIGMA_U2,
                                          criterion=criterion), ref, rtol=1e-5)


def test_best_pan_keeps_the_head_still_when_nothing_helps_and_clips_candidates():
    lms = np.array([at(1.0, 180.0)])  # straight behind: unreachable within +-120 deg
    pan = best_pan(X0, P0, RIG, lms, current_pan=0.3, pan_limits=LIMITS)
    assert pan == pytest.approx(0.3)
    lms = np.array([at(0.8, 140.0)])  # behind-left: seen near the +120 deg limit only
    pan = best_pan(X0, P0, RIG, lms, current_pan=0.0, pan_limits=LIMITS,
                   candidates=np.radians([0.0, 60.0, 150.0]))
    assert pan == pytest.approx(LIMITS)  # the 150 deg candidate, clipped to the limit
    assert visible_landmarks(RIG, X0, lms, pan)[0]


def test_visibility_is_both_images_and_in_range():
    lms = np.array([at(1.0, 0.0), at(1.0, 40.0), at(RIG.max_range * 1.2, 0.0)])
    assert list(visible_landmarks(RIG, X0, lms, 0.0)) == [True, False, False]
    assert list(visible_landmarks(RIG, X0, lms, math.radians(40.0))) == [False, True, False]


def test_nearest_landmark_pan_centres_the_nearest_landmark():
    rng = np.random.default_rng(5)
    lms = np.array([[-1.15, 0.55, 0.15], [-1.15, -0.55, 0.15], [1.15, 0.55, 0.15],
                    [1.15, -0.55, 0.15]])
    n_centred = n_clipped = 0
    for _ in range(200):
        x = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8), rng.uniform(-3.1, 3.1)])
        pan = nearest_landmark_pan(x, RIG, lms, LIMITS)
        # Nearest by planar distance from the pan axis, computed here independently.
        axis = x[:2] + RIG.xc * np.array([math.cos(x[2]), math.sin(x[2])])
        i = int(np.argmin(np.linalg.norm(lms[:, :2] - axis, axis=1)))
        rel = world_to_robot(x, lms[i])
        bearing = math.atan2(rel[1], rel[0] - RIG.xc)
        if abs(bearing) <= LIMITS:
            ul, _, ur, _ = RIG.project_world(x, lms[i], pan)
            assert (ul + ur) / 2 == pytest.approx(RIG.ou, abs=1e-9)
            n_centred += 1
        else:
            assert pan == pytest.approx(math.copysign(LIMITS, bearing))
            n_clipped += 1
    assert n_centred > 100 and n_clipped > 10


def test_bad_input_raises_value_error():
    lms = np.array([at(1.0, 0.0)])
    with pytest.raises(ValueError, match="pan_limits"):
        best_pan(X0, P0, RIG, lms, 0.0, (1.0, -1.0))
    with pytest.raises(ValueError, match="landmarks_world"):
        nearest_landmark_pan(X0, RIG, np.zeros((2, 2)), LIMITS)
    with pytest.raises(ValueError, match="criterion"):
        best_pan(X0, P0, RIG, lms, 0.0, LIMITS, criterion="max")
    with pytest.raises(ValueError, match="candidates"):
        pan_scores(X0, P0, RIG, lms, [])
    with pytest.raises(ValueError, match="current_pan"):
        best_pan(X0, P0, RIG, lms, math.nan, LIMITS)
    # A NaN track used to score every pan NaN and fail in argmin; a (2,) pose with an IndexError.
    with pytest.raises(ValueError, match="finite"):
        best_pan(X0, np.full((3, 3), np.nan), RIG, lms, 0.0, LIMITS)
    with pytest.raises(ValueError, match="x must have shape"):
        best_pan(np.zeros(2), P0, RIG, lms, 0.0, LIMITS)


def test_batched_scores_equal_sequential_joseph_updates():
    """pan_scores (one information-form batch over the candidates) against the per-pan
    sequential Joseph updates of posterior_covariance, on random tracks over the field."""
    rng = np.random.default_rng(12)
    lms = np.array([at(1.2, 20), at(0.6, -35), at(2.5, 90), at(0.9, 170)])
    cands = np.linspace(-LIMITS, LIMITS, 61)
    seen_any = 0
    for _ in range(20):
        x = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi)]
        A = rng.normal(scale=0.05, size=(3, 3))
        P = A @ A.T + 1e-4 * np.eye(3)
        for criterion, f in (("trace", np.trace), ("det", np.linalg.det)):
            got = pan_scores(x, P, RIG, lms, cands, sigma_u2=SIGMA_U2, criterion=criterion)
            ref = np.array([f(posterior_covariance(x, P, RIG, lms, c, sigma_u2=SIGMA_U2)[:2, :2])
                            for c in cands])
            np.testing.assert_allclose(got, ref, rtol=1e-9)
            seen_any += int(np.any(got < f(P[:2, :2]) * (1 - 1e-9)))
    assert seen_any >= 20  # the candidates did see landmarks
