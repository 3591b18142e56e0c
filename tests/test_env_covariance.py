"""The env's two-landmark ``estimate_cov``: joint 3-D NEES over a seeded rollout, Gauss-Hermite
(default) against the paper's first-order covariance (``propagation="first_order"``)."""
import math

import gymnasium as gym
import numpy as np
import pytest

import sim  # noqa: F401  (registers the env)
from localization import chi2_gate, mahalanobis2, pose_residual
from sim.experiment.pointing import pan_for_two


def _two_landmark_nees(propagation, steps=1200, seed=0):
    """A slow random walk with the head at the mid-bearing of the nearest landmark pair that
    fits the field of view (steered from the true pose); a heading variance of 1 rad^2 makes
    the single-landmark fixes useless, so the env reports the two-landmark fix whenever a
    pair is seen. Returns the full-pose NEES of those steps' ``estimate_cov``.

    Seeds 0-4 gave 0.94, 0.94, 0.86, 0.93, 0.94 with Gauss-Hermite: what it misses comes from
    near-degenerate pairs (the robot close to the line through both landmarks, where the
    range circles barely meet and many of the rule's nodes have no intersection)."""
    env = gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features",
                   synthetic_noise="paper", sigma_theta2=1.0, propagation=propagation, max_episode_steps=200)
    u = env.unwrapped
    lm = u.config.scene.landmark_positions()[:, :2]
    limit = math.radians(u.config.scene.pan_limit_deg)
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    vw, q = np.zeros(2), []
    for _ in range(steps):
        vw = 0.9 * vw + 0.1 * rng.uniform(-1, 1, 2)
        pan = pan_for_two(u.rig, info["pose"][None], lm, limit, math.radians(5))[0][0]
        dpan = (pan - info["pan"]) / (u.config.max_pan_rate * u.config.dt)
        _, _, term, trunc, info = env.step(np.array([*vw, np.clip(dpan, -1, 1)], np.float32))
        if info["estimate_method"] == "two":
            q.append(mahalanobis2(pose_residual(info["estimate_mean"], info["pose"]),
                                  info["estimate_cov"]))
        if term or trunc:
            _, info = env.reset()
    env.close()
    return np.array(q)


@pytest.fixture(scope="module")
def nees_by_propagation():
    return {p: _two_landmark_nees(p) for p in ("gauss_hermite", "first_order")}


def test_two_landmark_estimate_cov_holds_its_gate(nees_by_propagation):
    gate = chi2_gate(3)
    cover = {p: float(np.mean(q <= gate)) for p, q in nees_by_propagation.items()}
    counts = {p: len(q) for p, q in nees_by_propagation.items()}
    print(f"two-landmark fixes {counts}; 3-D 95 % gate coverage {cover}")
    assert counts["gauss_hermite"] >= 300
    assert 0.93 <= cover["gauss_hermite"] <= 0.97
    assert cover["first_order"] < 0.5  # the paper's near-singular 3x3


def test_env_propagation_option():
    with pytest.raises(ValueError, match="propagation"):
        gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features",
                 propagation="taylor")
