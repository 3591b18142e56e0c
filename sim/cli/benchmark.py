"""Benchmark every stage against its limit, as ratios measured in one run.

Everything runs in one process (the vector env spawns its workers), with warm-up
and the median of repeats. Ratios (env step vs bare render, batch vs loop) are what
to compare across machines: absolute rates on a shared machine are noisy.

    stereo-soccer benchmark --quick --json bench.json
"""
from __future__ import annotations

import argparse
import json
import math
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
from sim import exposure as xp
from sim.scene import CAMERAS, PAN_JOINT, POSE_JOINTS, SoccerScene, build_spec, render_layout

GOALS = {"env_over_render": (">=", 0.75), "render_stereo_over_bare": ("<=", 1.3),
         "camera_process_pair_cpu_ms": ("<=", 1.0), "rendered_vector_over_single": (">=", 2.0),
         "batch_estimates_per_s": (">=", 1e6), "batch_over_loop": (">=", 100.0),
         "native_vector_steps_per_s": (">=", 2e5), "native_vector_over_single": (">=", 40.0),
         "vector_env_speedup": (">=", 1.6), "sweep_speedup": (">=", 1.6),
         "best_pan_ms": ("<=", 1.0), "robocup_over_plain_render": ("<=", 1.5),
         "detect_pair_ms": ("<=", 1.0)}

#: What each key measures (printed beside it).
MEANING = {
    "bare_render_pair_per_s": "bare mujoco.Renderer, both cameras at the camera's render size",
    "render_pair_per_s": "SoccerScene.render_stereo, default camera (render + stages 1-5)",
    "env_step_per_s": "rendered env steps (default camera; detect, estimate)",
    "env_over_render": "rendered env steps/s / bare renderer pairs/s (same blocks)",
    "render_stereo_over_bare": "time of render_stereo / bare render of the same pair",
    "camera_process_pair_ms": "stages 3-5 (CameraModel.process_planes) per pair, wall",
    "camera_process_pair_cpu_ms": "stages 3-5 per pair, CPU time",
    "camera_process_u8_pair_ms": "public CameraModel.process (uint8 in) per pair, wall",
    "camera_process_u8_pair_cpu_ms": "public CameraModel.process per pair, CPU time",
    "detect_pair_ms": "detect_landmarks(rig=) per default-camera pair, wall",
    "detect_pair_cpu_ms": "detect_landmarks per pair, CPU time",
    "landmarks_per_pair": "landmarks detected per benchmark pair",
    "plain_render_pair_cpu_ms": "render_stereo CPU per pair, plain world",
    "robocup_render_pair_cpu_ms": "render_stereo CPU per pair, robocup world",
    "robocup_over_plain_render": "robocup / plain render CPU",
    "env_step_synthetic_per_s": "synthetic-sensor env steps/s (features)",
    "native_vector_steps_per_s": "native vector env (1024 synthetic robots), robot steps/s",
    "native_vector_single_steps_per_s": "the single synthetic env in the same blocks",
    "native_vector_over_single": "native vector robot steps/s / single env steps/s",
    "batch_estimates_per_s": "single_landmark_pose, one batched call",
    "loop_estimates_per_s": "single_landmark_pose, scalar calls",
    "batch_over_loop": "batched / looped estimates per second",
    "best_pan_ms": "localization.best_pan, 61 candidates",
    "rendered_vector_steps_per_s": "rendered vector env (8 envs, worker processes), robot "
                                   "steps/s",
    "rendered_vector_single_steps_per_s": "the single rendered env in the same blocks",
    "rendered_vector_over_single": "rendered vector robot steps/s / single env steps/s",
    "rendered_vector_ceiling": "cores x single env wall / its CPU time: the most N "
                               "processes give without shared work (idle machine only)",
    "single_env_cpu_per_wall": "CPU time / wall time of one rendered env process",
    "vector_env_steps_per_s": "gymnasium async vector env of 2 rendered envs, steps/s",
    "vector_env_speedup": "async 2-env steps/s / single env steps/s",
    "rss_growth_mb": "resident memory growth over rss_steps env steps",
    "reproduce_s": "stereo-soccer reproduce (default), wall seconds",
    "sweep_speedup": "4-cell Ray sweep on 2 CPUs vs serial",
}

#: Stages of the profile breakdown: (label, how its time is found in a cProfile, names as
#: in _stage_ms). "tot": the callables' own time; "cum": their time with callees.
BREAKDOWN = (
    ("render (scene update, draw, vertex work)", "tot",
     ("<mjv_updateScene>", "<mjr_render>", "render.py:render_each", "render.py:_draw")),
    ("read-back (waits for the rasterizer)", "tot", ("<mjr_readPixels>",)),
    ("resample (stage 1: 2x area mean, linear)", "cum",
     ("area_planes", "area_downsample_linear", "to_linear")),
    ("motion blur (stage 2)", "cum", ("blur_and_shear",)),
    ("PSF", "tot", ("<sepFilter2D>",)),
    ("distortion + Bayer sampling (remap)", "tot", ("<remap>",)),
    ("noise + quantise + transfer curve", "cum", ("_noise_encode",)),
    ("encode (demosaic, YUV 4:2:2, JPEG)", "tot", ("<cvtColor>", "<imencode>", "<imdecode>")),
    ("detect", "cum", ("detect_landmarks",)),
    ("estimate (global fix)", "cum", ("global_fix",)),
    ("filter (EKF)", "cum", ("ekf.py:step",)),
)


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


def _bare_renderer(scene):
    """A bare mujoco.Renderer of what ``scene.render_stereo`` draws for one camera: the
    supersampled size with the distortion margin, the frustum widened by the margin (a
    model copy whose cameras' fovy covers it). Returns ``(model, renderer)``."""
    rig, cfg = scene.rig, scene.config
    k, m = render_layout(cfg, rig)
    h, w = k * (rig.height + 2 * m), k * (rig.width + 2 * m)
    spec = build_spec(cfg, buffer_size=(h, w))
    for name in ("cam_left", "cam_right"):
        spec.camera(name).fovy = math.degrees(2 * math.atan((rig.height / 2 + m) / rig.f))
    model = spec.compile()
    return model, mujoco.Renderer(model, height=h, width=w)


def bench_camera(scene, states, repeats):
    """Stages 3-5 (``CameraModel.process_planes``, what the scene runs, its input copied
    first, and the public uint8 ``process``) on pairs of default-camera exposures: ms per
    pair, wall and CPU."""
    model, r = _bare_renderer(scene)
    d = mujoco.MjData(model)
    cam, rig = scene.config.camera, scene.rig
    k, m = render_layout(scene.config, rig)
    qpos = [model.jnt_qposadr[model.joint(j).id] for j in POSE_JOINTS + (PAN_JOINT,)]
    pairs = []
    for pose, pan in states[:8]:
        d.qpos[qpos] = (*pose, pan)
        mujoco.mj_kinematics(model, d)
        mujoco.mj_camlight(model, d)
        pair = []
        for c in CAMERAS:
            r.update_scene(d, camera=c)
            pair.append(xp.area_downsample_linear(r.render(), cam.gamma, k) if k > 1
                        else xp.to_linear(r.render(), cam.gamma))
        pairs.append(pair)
    r.close()
    K, rng, work = rig.camera_matrix, np.random.default_rng(0), xp.Workspace()
    planes = [[np.ascontiguousarray(a.transpose(2, 0, 1)) for a in p] for p in pairs]
    scratch = np.empty_like(planes[0][0])
    out = {}
    for key, fn, inputs in (
            ("camera_process_pair", cam.process_planes, planes),
            ("camera_process_u8_pair", cam.process,
             [[xp.to_display(a, cam.gamma) for a in p] for p in pairs])):
        it = iter(range(10**12))

        def run():
            for img in inputs[next(it) % len(inputs)]:
                if img.dtype == np.float32:  # process_planes overwrites its input
                    img = np.copyto(scratch, img) or scratch
                fn(img, rng, camera_matrix=K, margin=m, work=work)

        wall, cpu = rate_both(run, 50, repeats)
        out[key + "_ms"], out[key + "_cpu_ms"] = 1e3 / wall, 1e3 / cpu
    return out


def rate_both(fn, n, repeats):
    """Median calls per second of ``fn`` over ``repeats`` blocks of ``n``: ``(wall, CPU)``
    (CPU time: what other load on the machine inflates least)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(n):
            fn()
        wall.append(n / (time.perf_counter() - t))
        cpu.append(n / max(time.process_time() - c, 1e-9))
    return statistics.median(wall), statistics.median(cpu)


def bench_render(scene, n, repeats, seed=0):
    """A rendered env step against a bare mujoco.Renderer drawing the same two cameras at
    the same robot states (recorded from the env) at the same settings as the scene's
    camera (supersampled size and distortion margin: what render_stereo draws), and
    SoccerScene.render_stereo there too, timed in alternating blocks; then stages 3-5 of
    the camera and detect_landmarks (with rig=scene.rig) on default-camera pairs."""
    env = gym.make("sim:StereoSoccer-v0", sensor="rendered", max_episode_steps=n + 1)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(n, 3)).astype(np.float32)
    env.reset(seed=seed)
    states = [(info["pose"], info["pan"]) for info in (env.step(a)[4] for a in acts)]

    m, r = _bare_renderer(scene)
    d = mujoco.MjData(m)
    qpos = [m.jnt_qposadr[m.joint(j).id] for j in POSE_JOINTS + (PAN_JOINT,)]

    def bare():
        for pose, pan in states:
            d.qpos[qpos] = (*pose, pan)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for c in CAMERAS:
                r.update_scene(d, camera=c)
                r.render()

    def ours():
        for pose, pan in states:
            scene.render_stereo(pose, pan)

    def episode():
        env.reset(seed=seed)  # a few % of a block: one reset per n steps
        for a in acts:
            env.step(a)

    (bare_r, ours_r, env_r), (_, ours_ratio, env_ratio) = interleaved([bare, ours, episode], 1,
                                                                      repeats)
    env.close()
    r.close()
    out = {"bare_render_pair_per_s": bare_r * n, "render_pair_per_s": ours_r * n,
           "env_step_per_s": env_r * n, "env_over_render": env_ratio,
           "render_stereo_over_bare": 1.0 / ours_ratio}
    out.update(bench_camera(scene, states, repeats))
    pairs = [scene.render_stereo(p, a) for p, a in states[:32]]
    pal, rig = scene.palette, scene.rig
    it = iter(range(10**12))

    def detect():
        left, right = pairs[next(it) % len(pairs)]
        detect_landmarks(left, right, pal, rig=rig)

    wall, cpu = rate_both(detect, 4 * n, repeats)
    out["detect_pair_ms"], out["detect_pair_cpu_ms"] = 1e3 / wall, 1e3 / cpu
    out["landmarks_per_pair"] = float(np.mean([len(detect_landmarks(lp, rp, pal, rig=rig))
                                               for lp, rp in pairs]))
    return out


def bench_world(scene, n, repeats, seed=0):
    """A pair in the robocup world (default camera, home actors) against the plain world's
    ``scene`` at the same poses (landmarks in view), in alternating blocks; the ratio is
    the median of the blocks' CPU-time ratios (CPU time: least inflated by other load)."""
    states = poses_seeing_landmarks(scene, np.random.default_rng(seed), 16)
    with SoccerScene(scene.config.replace(world="robocup")) as robocup:
        fns = [lambda s=s: [s.render_stereo(p, a) for p, a in states] for s in (scene, robocup)]
        for fn in fns:
            fn()
        cpu = [[], []]
        for _ in range(max(repeats, n // len(states))):
            for times, fn in zip(cpu, fns):
                c = time.process_time()
                fn()
                times.append((time.process_time() - c) / len(states))
    ratios = [b / a for a, b in zip(*cpu)]
    return {"plain_render_pair_cpu_ms": 1e3 * statistics.median(cpu[0]),
            "robocup_render_pair_cpu_ms": 1e3 * statistics.median(cpu[1]),
            "robocup_over_plain_render": statistics.median(ratios)}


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


def bench_native_vector(n, repeats, num_envs=1024, seed=0):
    """The native vector env (``sim.vector``, synthetic features) of ``num_envs`` robots
    against the single synthetic features env, timed in alternating blocks (``n`` single
    steps, ``n // 20`` batched steps): robot steps per second and their ratio."""
    kw = dict(sensor="synthetic", obs_mode="features")
    single = gym.make("sim:StereoSoccer-v0", **kw)
    envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=num_envs,
                        vectorization_mode="vector_entry_point", **kw)
    single.reset(seed=seed)
    envs.reset(seed=seed)
    m = max(n // 20, 5)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(m, num_envs, 3)).astype(np.float32)

    def one():
        for k in range(n):  # resets like the vector env's autoreset
            if any(single.step(acts[k % m, k % num_envs])[2:4]):
                single.reset()

    def batch():
        for a in acts:
            envs.step(a)

    (r1, rn), (_, ratio) = interleaved([one, batch], 1, repeats)
    envs.close()
    single.close()
    return {"native_vector_steps_per_s": rn * m * num_envs,
            "native_vector_single_steps_per_s": r1 * n,
            "native_vector_over_single": ratio * m * num_envs / n}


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


def _stage_ms(stats, how, names, calls):
    """Milliseconds per call of the profile entries named ``names`` (see BREAKDOWN):
    ``"<f>"`` a C function (a builtin or extension), ``"file.py:f"`` a Python function
    of that file, ``"f"`` any Python function so named."""
    total = 0.0
    for (path, _, func), (_, _, tt, ct, _) in stats.items():
        for name in names:
            if name.startswith("<"):
                hit = func == name or func.endswith(f".{name[1:]}")
            elif ":" in name:
                file, fn = name.split(":")
                hit = func == fn and path.endswith(file)
            else:
                hit = func == name
            if hit:
                total += tt if how == "tot" else ct
                break
    return 1e3 * total / calls


def profile_breakdown(scene, n, seed=0):
    """Where one rendered env step and one ``render_stereo`` spend their time: cProfile of
    ``n`` env steps (default camera) and of ``n`` render_stereo calls at their states with
    their motion, in ms per call by stage (:data:`BREAKDOWN`; "other" is the rest: Python
    glue, sensors, task; cProfile's own overhead inflates Python-heavy stages)."""
    import cProfile
    import pstats

    env = gym.make("sim:StereoSoccer-v0", sensor="rendered", max_episode_steps=10 * n)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(n, 3)).astype(np.float32)
    env.reset(seed=seed)
    for a in acts[:10]:
        env.step(a)
    env.reset(seed=seed)
    prof = cProfile.Profile()
    states = []
    prof.enable()
    for a in acts:
        info = env.step(a)[4]
        states.append((info["pose"], info["pan"]))
    prof.disable()
    cmd = env.unwrapped.robot.scale_action
    motions = [np.array([*cmd(a)[:1], 0.0, *cmd(a)[1:]]) for a in acts]
    env.close()
    out = {}
    for key, p in (("env_step", prof), ("render_stereo", None)):
        if p is None:
            p = cProfile.Profile()
            for (pose, pan), mo in zip(states[:5], motions):
                scene.render_stereo(pose, pan, motion=mo)  # warm-up
            p.enable()
            for (pose, pan), mo in zip(states, motions):
                scene.render_stereo(pose, pan, motion=mo)
            p.disable()
        stats = pstats.Stats(p).stats
        total = 1e3 * sum(v[2] for v in stats.values()) / n
        rows = {label: _stage_ms(stats, how, names, n) for label, how, names in BREAKDOWN}
        rows["other (Python glue, sensors, task)"] = total - sum(rows.values())
        rows["total"] = total
        out[key] = rows
    return out


def bench_rendered_vector(n, repeats, num_envs=8, seed=0):
    """The rendered vector env (``gym.make_vec(..., vectorization_mode="vector_entry_point",
    sensor="rendered")``: worker processes of single envs) of ``num_envs`` robots against
    one rendered env in this process, in alternating blocks (``n`` single steps, ``n //
    num_envs`` batched steps); and the ceiling without shared work: cores x the single
    env's wall time / its CPU time (its rasterizer threads included)."""
    single = gym.make("sim:StereoSoccer-v0", sensor="rendered")
    envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=num_envs,
                        vectorization_mode="vector_entry_point", sensor="rendered")
    single.reset(seed=seed)
    envs.reset(seed=seed)
    m = max(n // num_envs, 4)
    acts = np.random.default_rng(seed).uniform(-1, 1, size=(m, num_envs, 3)).astype(np.float32)
    cpu_wall = []

    def one():
        t, c = time.perf_counter(), time.process_time()
        for k in range(n):
            if any(single.step(acts[k % m, k % num_envs])[2:4]):
                single.reset()
        cpu_wall.append((time.process_time() - c) / (time.perf_counter() - t))

    def batch():
        for a in acts:
            envs.step(a)

    (r1, rn), (_, ratio) = interleaved([one, batch], 1, repeats)
    envs.close()
    single.close()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cpu = statistics.median(cpu_wall)
    return {"rendered_vector_steps_per_s": rn * m * num_envs,
            "rendered_vector_single_steps_per_s": r1 * n,
            "rendered_vector_over_single": ratio * m * num_envs / n,
            "single_env_cpu_per_wall": cpu, "rendered_vector_ceiling": cores / cpu}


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
        subprocess.run([sys.executable, "-m", "sim", "reproduce", "--out", out], check=True,
                       stderr=subprocess.DEVNULL)
        return time.perf_counter() - t


def bench_sweep(trials_scale=1.0, seed=0):
    """A sweep of 4 cells (four baselines, each the paper's synthetic run with propagation,
    as ``stereo-soccer reproduce --modes synthetic`` does it) on a fresh local Ray instance with
    2 CPUs, its start-up included, against the same 4 jobs one after the other in this
    process. Needs Ray (the ``sweep`` extra); without it the speedup is None."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return {"sweep_speedup": None,
                "sweep_note": 'ray not installed (pip install -e ".[sweep]")'}
    import tempfile

    from sim.experiment import ExperimentConfig
    from sim.sweep import make_jobs, run_job, run_sweep

    grid = {"baseline": [0.03, 0.045, 0.06, 0.09]}
    base = ExperimentConfig(trials_scale=trials_scale, modes=("synthetic",))
    t = time.perf_counter()
    for job in make_jobs(grid, [seed], base, propagation=True):
        run_job(job.config, propagation=True)
    serial = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        run_sweep(grid, out, seeds=[seed], base=base, propagation=True, num_cpus=2,
                  progress=False, figures=False)
        swept = time.perf_counter() - t
    return {"sweep_serial_s": serial, "sweep_ray_s": swept, "sweep_speedup": serial / swept}


def main(argv=None, prog=None):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="fewer repeats, skip the reproduction and the sweep (< 1 min)")
    ap.add_argument("--json", metavar="FILE", help="write the results to FILE as JSON")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    q = args.quick
    n, reps = (100, 5) if q else (300, 9)
    rng = np.random.default_rng(args.seed)
    res = {}
    stages = ["render, env, detect", "profile", "robocup world", "env (synthetic)",
              "native vector env", "batch estimation", "best_pan", "rendered vector env",
              "vector env", "memory"] + (
                  [] if q else ["reproduction", "sweep"])
    from tqdm import tqdm
    bar = tqdm(stages, desc="benchmark", file=sys.stderr)
    with SoccerScene() as scene:
        for stage in bar:
            bar.set_postfix_str(stage)
            if stage == "render, env, detect":
                res.update(bench_render(scene, n, reps, args.seed))
            elif stage == "profile":
                breakdown = profile_breakdown(scene, n, args.seed)
            elif stage == "rendered vector env":
                res.update(bench_rendered_vector(n, reps, seed=args.seed))
            elif stage == "robocup world":
                res.update(bench_world(scene, n // 10, reps, args.seed))
            elif stage == "env (synthetic)":
                res["env_step_synthetic_per_s"] = bench_env("synthetic", 4 * n, reps)
            elif stage == "native vector env":
                res.update(bench_native_vector(4 * n, reps, seed=args.seed))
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
            elif stage == "sweep":
                res.update(bench_sweep(seed=args.seed))
    res["machine"] = (f"{platform.machine()}, {os.cpu_count()} cores, "
                      f"Python {platform.python_version()}, "
                      f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, mujoco {mujoco.__version__}"
                      + (", load average %.1f at the end" % os.getloadavg()[0]
                         if hasattr(os, "getloadavg") else ""))
    width = max(map(len, res))
    for k, v in res.items():
        goal = GOALS.get(k)
        mark = ""
        if goal and v is not None:
            mark = "  goal " + " ".join(map(str, (goal[0], f"{goal[1]:g}")))
            ok = v >= goal[1] if goal[0] == ">=" else v <= goal[1]
            mark += "  OK" if ok else "  MISSED"
        val = f"{v:,.3f}" if isinstance(v, float) else str(v)
        print(f"{k:<{width}}  {val:>16}{mark:<18}  {MEANING.get(k, '')}".rstrip())
    print("\nprofile breakdown, ms per call (cProfile of one rendered env step and one "
          "render_stereo, default camera, with motion):")
    labels = list(breakdown["env_step"])
    lw = max(map(len, labels))
    print(f"  {'stage':<{lw}}  {'env step':>9}  {'render_stereo':>13}")
    for label in labels:
        print(f"  {label:<{lw}}  {breakdown['env_step'][label]:>9.3f}  "
              f"{breakdown['render_stereo'][label]:>13.3f}")
    res["breakdown_ms"] = breakdown
    res["command"] = " ".join(["stereo-soccer benchmark"] + list(
        sys.argv[1:] if argv is None else argv))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
