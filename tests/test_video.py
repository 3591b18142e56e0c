"""Headless video: written, read back, deterministic, streamed (memory flat in steps)."""
import subprocess
import sys
import tracemalloc

import gymnasium as gym
import imageio.v2 as iio
import numpy as np
import pytest

import sim  # noqa: F401
from sim.policies import POLICIES, PanTracker, make_policy
from sim.video import even_frame, record


def read_frames(path):
    with iio.get_reader(path) as r:
        return [f for f in r]


@pytest.fixture
def env():
    e = gym.make("sim:StereoSoccer-v0", render_mode="rgb_array", sensor="synthetic",
                 obs_mode="features", max_episode_steps=500)
    yield e
    e.close()


def test_mp4_frames_size_and_motion(env, tmp_path):
    path = record(env, make_policy("linear"), 20, tmp_path / "a.mp4", seed=3)
    frames = read_frames(path)
    assert len(frames) == 21  # the reset frame plus one per step
    h, w = env.render().shape[:2]
    assert frames[0].shape == (h + h % 2, w + w % 2, 3)
    assert h % 2 == 0 and w % 2 == 0
    diffs = [np.abs(a.astype(int) - b).mean() for a, b in zip(frames, frames[1:])]
    assert min(diffs) > 0.05  # the robot moves every step: no two frames alike


def test_same_seed_same_frames(env, tmp_path):
    a = read_frames(record(env, make_policy("random", seed=1), 10, tmp_path / "a.mp4", seed=5))
    b = read_frames(record(env, make_policy("random", seed=1), 10, tmp_path / "b.mp4", seed=5))
    c = read_frames(record(env, make_policy("random", seed=2), 10, tmp_path / "c.mp4", seed=6))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_gif(env, tmp_path):
    frames = read_frames(record(env, make_policy("rotation"), 5, tmp_path / "a.gif", fps=5))
    assert len(frames) == 6


def test_streaming_memory_does_not_grow_with_steps(env, tmp_path):
    frame_mb = env.reset(seed=0) and env.render().nbytes / 2**20
    peaks = []
    for steps in (50, 300):
        tracemalloc.start()
        record(env, make_policy("track"), steps, tmp_path / f"m{steps}.mp4", seed=0)
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
    # Holding the frames would cost 300 x frame_mb (~200 MB); streaming keeps the peak flat.
    assert peaks[1] < peaks[0] + 5 * frame_mb, peaks
    assert peaks[1] < 40 * frame_mb, peaks


def test_bad_arguments(env, tmp_path):
    with pytest.raises(ValueError, match="steps"):
        record(env, make_policy("random"), 0, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match="mp4"):
        record(env, make_policy("random"), 2, tmp_path / "x.avi2")
    plain = gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features")
    with pytest.raises(ValueError, match="rgb_array"):
        record(plain, make_policy("random"), 2, tmp_path / "x.mp4")
    plain.close()
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("nope")


def test_even_frame_pads():
    f = np.zeros((5, 7, 3), np.uint8)
    assert even_frame(f).shape == (6, 8, 3)


def test_pan_tracker_centres_the_nearest_landmark():
    env = gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features",
                   max_episode_steps=100)
    _, info = env.reset(seed=0, options={"pose": [0.5, 0.2, 0.0], "pan": -2.0})
    tracker = PanTracker()
    tracker.reset(env)
    rig = env.unwrapped.rig
    for _ in range(60):
        _, _, _, _, info = env.step(np.array([0, 0, tracker(info)], np.float32))
    assert np.isfinite(info["estimate_mean"]).all()
    # The nearest landmark (true geometry) is near the image centre.
    lms = env.unwrapped.config.scene.landmark_positions()
    uv = rig.project_world(info["pose"], lms, info["pan"])
    d = np.hypot(lms[:, 0] - info["pose"][0], lms[:, 1] - info["pose"][1])
    u = (uv[np.argmin(d), 0] + uv[np.argmin(d), 2]) / 2
    assert abs(u - rig.ou) < 25
    env.close()


def test_script_help_and_run(tmp_path):
    out = subprocess.run([sys.executable, "scripts/make_video.py", "--help"], capture_output=True,
                         text=True, check=True).stdout
    assert "--policy" in out and all(p in out for p in POLICIES)
    r = subprocess.run([sys.executable, "scripts/make_video.py", "--out", str(tmp_path / "v.mp4"),
                        "--steps", "5", "--policy", "rect"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert len(read_frames(tmp_path / "v.mp4")) == 6


def _track_rmse(policy_name, seed, steps=300):
    env = gym.make("sim:StereoSoccer-v0", tracking=True, sensor="synthetic", obs_mode="features",
                   max_episode_steps=steps + 1)
    policy = make_policy(policy_name, seed=seed)
    obs, info = env.reset(seed=seed)
    policy.reset(env)
    err = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(policy(obs, info))
        err.append(info["track_position_error"])
    env.close()
    return float(np.sqrt(np.nanmean(np.square(err))))


def test_active_pan_beats_nearest_landmark_pan_for_the_track():
    # Same drive (same seed), only the head differs: best_pan on the EKF track vs nearest.
    active = [_track_rmse("active", s) for s in (0, 1)]
    nearest = [_track_rmse("track", s) for s in (0, 1)]
    assert np.mean(active) < np.mean(nearest), (active, nearest)


def test_active_policy_needs_tracking(env):
    with pytest.raises(ValueError, match="tracking=True"):
        make_policy("active").reset(env)


def test_frame_shows_the_track(tmp_path):
    from sim.overlay import TRACK_COLOR
    env = gym.make("sim:StereoSoccer-v0", render_mode="rgb_array", tracking=True,
                   sensor="synthetic", obs_mode="features")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(3, np.float32))
    frame = env.render()
    env.close()
    assert np.all(frame == np.array(TRACK_COLOR, np.uint8), axis=-1).sum() > 5
