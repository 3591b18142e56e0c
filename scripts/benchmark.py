#!/usr/bin/env python
"""Benchmark every stage against its limit, as ratios measured in one run.

Everything runs in one process (the vector env spawns its workers), with warm-up
and the median of repeats. Ratios (env step vs bare render, batch vs loop) are what
to compare across machines: absolute rates on a shared machine are noisy.

    python scripts/benchmark.py --quick --json bench.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time

import numpy as np

import sim  # noqa: F401  (chooses the GL backend before mujoco is imported)
import gymnasium as gym
import mujoco

from localization import single_landmark_pose
from localization.vision import detect_landmarks
from sim.scene import SoccerScene

GOALS = {"env_over_render": (">=", 0.8), "batch_estimates_per_s": (">=", 1e6),
         "batch_over_loop": (">=", 100.0), "best_pan_ms": ("<=", 1.0)}


def rate(fn, n, repeats):
    """Median calls per second of ``fn`` over ``repeats`` timed blocks of ``n`` calls."""
    fn()  # warm-up
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        rates.append(n / (time.perf_counter() - t))
    return statistics.median(rates)


def interleaved(fns, n, repeats):
    """Rates of several functions timed in alternating blocks, so that machine load hits
    them alike; returns (median rate per function, median per-block rate ratios to the first)."""
    for fn in fns:
        fn()
    rates = [[] for _ in fns]
    for _ in range(repeats):
        for r, fn in zip(rates, fns):
            t = time.perf_counter()
            for _ in range(n):
                fn()
            r.append(n / (time.perf_counter() - t))
    ratios = [statistics.median(b / a for a, b in zip(rates[0], r)) for r in rates]
    return [statistics.median(r) for r in rates], ratios


def poses_seeing_landmarks(scene, rng, n):
    """Random poses on the field with the head turned toward a random landmark."""
    cfg = scene.config
    pos = cfg.landmark_positions()
    out = []
    for _ in range(n):
        x = rng.uniform(-0.8, 0.8) * cfg.field_length / 2
        y = rng.uniform(-0.8, 0.8) * cfg.field_width / 2
        lm = pos[rng.integers(len(pos))]
        th = np.arctan2(lm[1] - y, lm[0] - x) + rng.uniform(-0.3, 0.3)
        out.append((np.array([x, y, th]), 0.0))
    return out


def bench_render(scene, n, repeats, seed=0):
    """A rendered env step against a bare mujoco.Renderer drawing the same two cameras at
    the same robot states (recorded from the env), and SoccerScene.render_stereo there too,
    timed in alternating blocks; then detect_landmarks on those pairs."""
    env = gym.make("sim:StereoSoccer-v0", sensor="rendered", max_episode_steps=n + 1)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(n, 3)).astype(np.float32)
    env.reset(seed=seed)
    states = [(info["pose"], info["pan"]) for info in (env.step(a)[4] for a in acts)]

    m = scene.model
    d = mujoco.MjData(m)
    r = mujoco.Renderer(m, height=scene.rig.height, width=scene.rig.width)
    cams = [m.camera(name).id for name in ("cam_left", "cam_right")]
    qpos = [m.jnt_qposadr[m.joint(j).id] for j in ("robot_x", "robot_y", "robot_yaw", "head_pan")]

    def bare():
        for pose, pan in states:
            d.qpos[qpos] = (*pose, pan)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for c in cams:
                r.update_scene(d, camera=c)
                r.render()

    def ours():
        for pose, pan in states:
            scene.render_stereo(pose, pan)

    def episode():
        env.reset(seed=seed)  # a few % of a block: one reset per n steps
        for a in acts:
            env.step(a)

    (bare_r, ours_r, env_r), (_, _, env_ratio) = interleaved([bare, ours, episode], 1, repeats)
    env.close()
    r.close()
    out = {"bare_render_pair_per_s": bare_r * n, "render_pair_per_s": ours_r * n,
           "env_step_per_s": env_r * n, "env_over_render": env_ratio}
    pairs = [scene.render_stereo(p, a) for p, a in states[:32]]
    pal = scene.palette
    it = iter(range(10**12))

    def detect():
        left, right = pairs[next(it) % len(pairs)]
        detect_landmarks(left, right, pal)

    out["detect_pair_ms"] = 1e3 / rate(detect, 4 * n, repeats)
    out["landmarks_per_pair"] = float(np.mean([len(detect_landmarks(lp, rp, pal))
                                               for lp, rp in pairs]))
    return out


def bench_env(sensor, n, repeats, seed=0):
    # The synthetic sensor is the fast RL path: features, nothing rendered.
    obs_mode = "stereo" if sensor == "rendered" else "features"
    env = gym.make("sim:StereoSoccer-v0", sensor=sensor, obs_mode=obs_mode)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, size=(256, 3)).astype(np.float32)
    it = iter(range(10**12))

    def step():
        _, _, term, trunc, _ = env.step(acts[next(it) % len(acts)])
        if term or trunc:
            env.reset()

    r = rate(step, n, repeats)
    env.close()
    return r


def bench_batch(scene, n_batch, n_loop, repeats, rng):
    rig = scene.rig
    lm = scene.config.landmark_positions()[0]
    poses = np.column_stack([rng.uniform(-0.5, 0.5, n_batch), rng.uniform(-0.5, 0.5, n_batch),
                             rng.uniform(-np.pi, np.pi, n_batch)])
    pan = np.arctan2(lm[1] - poses[:, 1], lm[0] - poses[:, 0]) - poses[:, 2]
    pan = (pan + np.pi) % (2 * np.pi) - np.pi
    pan = np.clip(pan, -2.0, 2.0)
    uv = rig.project_world(poses, lm, pan)
    ul, ur, th = uv[:, 0], uv[:, 2], poses[:, 2]
    kw = dict(sigma_u2=0.9, sigma_theta2=np.radians(3.5) ** 2)

    def batch():
        single_landmark_pose(rig, ul, ur, th, lm[:2], pan=pan, **kw)

    batch_rate = rate(batch, 1, repeats) * n_batch
    idx = iter(range(10**12))

    def scalar():
        i = next(idx) % n_loop
        single_landmark_pose(rig, float(ul[i]), float(ur[i]), float(th[i]), lm[:2],
                             pan=float(pan[i]), **kw)

    loop_rate = rate(scalar, n_loop, repeats)
    return {"batch_estimates_per_s": batch_rate, "loop_estimates_per_s": loop_rate,
            "batch_over_loop": batch_rate / loop_rate}


def bench_best_pan(scene, n, repeats, rng):
    """``localization.best_pan`` with its default 61 candidates over the pan limits, on random
    tracks (pose, covariance) on the field: milliseconds per call."""
    from localization import best_pan

    rig, lms = scene.rig, scene.config.landmark_positions()
    limit = np.radians(scene.config.pan_limit_deg)
    tracks = []
    for _ in range(32):
        A = rng.normal(scale=0.05, size=(3, 3))
        tracks.append((np.array([*rng.uniform(-0.8, 0.8, 2), rng.uniform(-np.pi, np.pi)]),
                       A @ A.T + 1e-4 * np.eye(3)))
    it = iter(range(10**12))

    def call():
        x, P = tracks[next(it) % len(tracks)]
        best_pan(x, P, rig, lms, 0.0, limit)

    return 1e3 / rate(call, n, repeats)


def bench_vector(n, repeats, seed=0):
    """An async vector env of 2 against 1 env (rendered), timed in alternating blocks."""
    single = gym.make("sim:StereoSoccer-v0", sensor="rendered")
    # "spawn": this process already holds a GL context, which forked workers must not inherit.
    envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async",
                        vector_kwargs={"context": "spawn"}, sensor="rendered")
    single.reset(seed=seed)
    envs.reset(seed=seed)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(n, 2, 3)).astype(np.float32)

    def one():
        for a in acts:  # resets like the vector env's autoreset
            if any(single.step(a[0])[2:4]):
                single.reset()

    def two():
        for a in acts:
            envs.step(a)

    (r1, r2), (_, speedup) = interleaved([one, two], 1, repeats)
    envs.close()
    single.close()
    return {"vector_env_steps_per_s": 2 * n * r2, "vector_env_speedup": 2 * speedup}


def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_rss(steps, seed=0):
    env = gym.make("sim:StereoSoccer-v0", sensor="rendered")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(200):  # warm-up: allocator pools and GL buffers settle
        env.step(rng.uniform(-1, 1, 3).astype(np.float32))
    before = rss_mb()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if term or trunc:
            env.reset()
    after = rss_mb()
    env.close()
    return after - before


def bench_reproduce():
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__), "reproduce_paper.py"),
                        "--out", out], check=True, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats, skip the reproduction (< 1 min)")
    ap.add_argument("--json", metavar="FILE", help="write the results to FILE as JSON")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    q = args.quick
    n, reps = (100, 5) if q else (300, 9)
    rng = np.random.default_rng(args.seed)
    res = {}
    stages = ["render, env, detect", "env (synthetic)", "batch estimation", "best_pan",
              "vector env", "memory"] + ([] if q else ["reproduction"])
    from tqdm import tqdm
    bar = tqdm(stages, desc="benchmark", file=sys.stderr)
    with SoccerScene() as scene:
        for stage in bar:
            bar.set_postfix_str(stage)
            if stage == "render, env, detect":
                res.update(bench_render(scene, n, reps, args.seed))
            elif stage == "env (synthetic)":
                res["env_step_synthetic_per_s"] = bench_env("synthetic", 4 * n, reps)
            elif stage == "batch estimation":
                res.update(bench_batch(scene, 10**5 if q else 10**6, 200 if q else 1000, reps, rng))
            elif stage == "best_pan":
                res["best_pan_ms"] = bench_best_pan(scene, 4 * n, reps, rng)
            elif stage == "vector env":
                res.update(bench_vector(n, reps, args.seed))
            elif stage == "memory":
                res["rss_growth_mb"] = bench_rss(1000 if q else 5000, args.seed)
                res["rss_steps"] = 1000 if q else 5000
            elif stage == "reproduction":
                res["reproduce_s"] = bench_reproduce()
    res["machine"] = (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
                      f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, mujoco {mujoco.__version__}")
    width = max(map(len, res))
    for k, v in res.items():
        goal = GOALS.get(k)
        mark = ""
        if goal:
            mark = "  goal " + " ".join(map(str, (goal[0], f"{goal[1]:g}")))
            ok = v >= goal[1] if goal[0] == ">=" else v <= goal[1]
            mark += "  OK" if ok else "  MISSED"
        val = f"{v:,.3f}" if isinstance(v, float) else str(v)
        print(f"{k:<{width}}  {val:>16}{mark}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
