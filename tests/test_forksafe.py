"""Async vector envs and forked workers after the parent has rendered (sim._gl.ForkGuard).

Each case runs in a fresh interpreter with a timeout: a regression here is a hang, and
the parent's GL state (has it rendered? with whose contexts?) is what is under test.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Renders in the parent first: the state in which a forked worker used to hang forever.
_PRELUDE = """
import json, os, time
import numpy as np
import gymnasium as gym
import sim

def same_as_single(obs, seeds, **kw):
    # Truth for a worker's images: a single env in this process with the same seed.
    single = gym.make("sim:StereoSoccer-v0", **kw)
    ok = all(np.array_equal(obs["left"][i], single.reset(seed=s)[0]["left"])
             for i, s in enumerate(seeds))
    single.close()
    return ok

parent = gym.make("sim:StereoSoccer-v0")
first, _ = parent.reset(seed=5)
"""


def _run(body: str, timeout: float = 60.0):
    """Run ``_PRELUDE + body`` in a fresh interpreter; return (last stdout line as JSON, s)."""
    code = _PRELUDE + textwrap.dedent(body)
    t = time.perf_counter()
    # Own session: on a timeout, kill the hung workers too, not just their parent.
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        raise
    elapsed = time.perf_counter() - t
    assert p.returncode == 0, stderr
    return json.loads(stdout.strip().splitlines()[-1]), elapsed


def test_default_async_after_parent_rendered_works_and_parent_keeps_rendering():
    # The fix at the root: the parent's display is released before the fork, so forked
    # workers render (the same pixels as a single env) and the parent renders again.
    out, elapsed = _run("""
        t = time.perf_counter()
        envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async")
        obs, _ = envs.reset(seed=0)
        envs.action_space.seed(0)
        envs.step(envs.action_space.sample())
        dt = time.perf_counter() - t
        again, _ = parent.reset(seed=5)
        print(json.dumps({"dt": dt, "workers_ok": same_as_single(obs, [0, 1]),
                          "parent_ok": bool(np.array_equal(first["left"], again["left"])),
                          "nonblank": float(obs["left"].std())}))
        envs.close()
    """)
    assert out["dt"] < 10.0, out
    assert out["workers_ok"] and out["parent_ok"], out
    assert out["nonblank"] > 5.0  # a real picture, not a cleared buffer
    assert elapsed < 30.0


def test_fork_with_a_foreign_gl_context_fails_fast_with_advice():
    # A context sim does not own (the user's mujoco.Renderer) keeps the display alive: the
    # workers cannot render, so they must say what to do within 10 s, not hang; and the
    # parent's renderer must not have been broken by the attempt.
    out, _ = _run("""
        import mujoco
        scene = sim.SoccerScene()
        data = mujoco.MjData(scene.model)
        mujoco.mj_forward(scene.model, data)
        r = mujoco.Renderer(scene.model, 24, 32)
        r.update_scene(data)
        before = r.render().copy()
        t = time.perf_counter()
        envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async")
        try:
            envs.reset(seed=0)
            msg = None
        except RuntimeError as err:
            msg = str(err)
        dt = time.perf_counter() - t
        envs.close()
        print(json.dumps({"dt": dt, "msg": msg,
                          "foreign_ok": bool(np.array_equal(before, r.render()))}))
    """)
    assert out["msg"] is not None, "the workers rendered with an inherited display"
    assert out["dt"] < 10.0, out
    assert 'vector_kwargs={"context": "spawn"}' in out["msg"]
    assert "mujoco.Renderer" in out["msg"] and 'sensor="synthetic"' in out["msg"]
    assert out["foreign_ok"]


def test_spawn_context_after_parent_rendered_works():
    out, _ = _run("""
        envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async",
                            vector_kwargs={"context": "spawn"})
        obs, _ = envs.reset(seed=3)
        envs.action_space.seed(0)
        envs.step(envs.action_space.sample())
        print(json.dumps({"workers_ok": same_as_single(obs, [3, 4])}))
        envs.close()
    """)
    assert out["workers_ok"]


def test_synthetic_features_async_after_parent_rendered_works():
    out, _ = _run("""
        kw = dict(sensor="synthetic", obs_mode="features")
        envs = gym.make_vec("sim:StereoSoccer-v0", num_envs=2, vectorization_mode="async", **kw)
        obs, _ = envs.reset(seed=0)
        single = gym.make("sim:StereoSoccer-v0", **kw)
        ok = all(np.array_equal(obs["features"][i], single.reset(seed=i)[0]["features"],
                                equal_nan=True) for i in range(2))
        envs.close()
        print(json.dumps({"ok": bool(ok)}))
    """)
    assert out["ok"]


@pytest.mark.parametrize("user_value", [None, "2"])
def test_render_workers_use_one_raster_thread_unless_the_user_chose(user_value):
    # llvmpipe names its raster threads "llvmpipe-<i>"; a forked multiprocessing worker
    # of the rendering parent renders with one unless LP_NUM_THREADS was set. The parent's
    # threads end at the fork (its display is released) and it renders again afterwards.
    set_env = "" if user_value is None else f"os.environ['LP_NUM_THREADS'] = '{user_value}'"
    out, _ = _run(f"""
        import multiprocessing as mp

        def raster_threads():
            return sum(open(f"/proc/self/task/{{t}}/comm").read().startswith("llvmpipe")
                       for t in os.listdir("/proc/self/task"))

        def work(q):
            s = sim.SoccerScene()
            s.render_stereo([0, 0, 0])
            q.put((raster_threads(), os.environ.get("LP_NUM_THREADS")))

        before = raster_threads()
        {set_env}
        q = mp.get_context("fork").Queue()
        p = mp.get_context("fork").Process(target=work, args=(q,))
        p.start()
        child = q.get(timeout=20)
        p.join(20)
        after = raster_threads()
        again, _ = parent.reset(seed=5)
        print(json.dumps({{"parent": [before, after], "child": child,
                          "parent_ok": bool(np.array_equal(first["left"], again["left"]))}}))
    """)
    want = 1 if user_value is None else int(user_value)
    assert out["child"] == [want, str(want)], out
    assert out["parent"][0] >= 1 and out["parent"][1] == 0, out
    assert out["parent_ok"]


def test_guard_without_egl_taints_children_of_a_process_that_rendered(monkeypatch):
    # OSMesa/GLFW have no display to release (no such backend on the CI machine, so the
    # decision is checked on a stand-in mujoco module): a child of a process that made a
    # context, or that holds one, must refuse to render instead of hanging.
    import types

    from sim._gl import ForkGuard

    class FakeContext:
        def __init__(self):
            self._context = object()

    monkeypatch.setitem(sys.modules, "mujoco", types.SimpleNamespace(GLContext=FakeContext))
    monkeypatch.delitem(sys.modules, "mujoco.egl", raising=False)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    clean = ForkGuard()
    assert clean.release() is None  # GL never used: forking is harmless
    held = FakeContext()
    assert "not made by sim" in clean.release()
    del held
    used = ForkGuard()
    used.before_context()  # an owner made a context here
    used._before_fork()
    used._after_in_child()
    with pytest.raises(RuntimeError, match=r"MUJOCO_GL=osmesa.*\"context\": \"spawn\""):
        used.before_context()
    used._before_fork()  # and the grandchildren inherit the same state
    used._after_in_child()
    assert "MUJOCO_GL=osmesa" in used.inherited
