"""``StereoSoccer-v0``'s vector env for rendered robots: N single envs stepped in groups.

``gym.make_vec("sim:StereoSoccer-v0", num_envs=N)`` with a rendered config (the default)
lands here through :class:`sim.vector.StereoSoccerVectorEnv`. Each robot is a
:class:`sim.env.StereoSoccerEnv` of the same config, so its observations and infos are
exactly those of the single env: env ``i`` of ``reset(seed=s)`` is the single env reset
with seed ``s + i`` (gymnasium's ``SyncVectorEnv`` convention) and stepped with the same
actions, autoresets included (``NEXT_STEP``: the step after an env ended resets it,
ignoring its action, with reward 0 and ``terminated = truncated = False``).

Throughput. A rendered step is one MuJoCo render per camera on the software rasterizer
(llvmpipe), the camera chain, the detector and the estimators; on a CPU-only machine the
step is CPU-bound and one process already uses about 1.3 cores (llvmpipe rasterizes in
threads). The envs are therefore split into ``workers`` groups, each a fresh interpreter
(never forked: see :mod:`sim._gl`; no re-import of the user's main module) that steps its
envs one after the other with one rasterizer thread (``LP_NUM_THREADS=1``) and one scene per
env; the main process only sends actions and batches the results (the images come through
memory-mapped files in ``/dev/shm``, not the pipe). With ``workers=0``
everything runs in this process (no speed-up, the same numbers). ``docs/performance.md``
has the measured ceiling on 2 cores and the plan for a GPU.

Every wait on a worker has a timeout (``timeout_s``): a worker that dies or stops
answering raises RuntimeError instead of hanging.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import traceback

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from ._gl import LP_THREADS
from .env import EnvConfig, StereoSoccerEnv

__all__ = ["RenderedStereoSoccerVectorEnv"]


class _Group:
    """Envs stepped one after the other, with gymnasium's ``NEXT_STEP`` autoreset.

    ``shared``: ``{key: (path, dtype, shape, start, stop)}``, observation arrays (the images)
    that go through memory-mapped files instead of the pipe: env ``i``'s ``obs[key]`` is
    written into row ``start + i`` of the file's ``shape`` array and returned as None."""

    def __init__(self, n: int, config: EnvConfig, task, shared=None):
        self.envs = [StereoSoccerEnv(config=config, task=task) for _ in range(n)]
        self.ended = np.zeros(n, bool)
        self.shared = {k: np.memmap(path, np.dtype(dt), "r+", shape=tuple(shape))[a:b]
                       for k, (path, dt, shape, a, b) in (shared or {}).items()}

    def _out(self, i, obs):
        if not self.shared:
            return obs
        for k, rows in self.shared.items():
            rows[i] = obs[k]
        return {k: (None if k in self.shared else v) for k, v in obs.items()}

    def reset(self, seeds, options):
        out = [env.reset(seed=s, options=options) for env, s in zip(self.envs, seeds)]
        self.ended[:] = False
        return [(self._out(i, obs), info) for i, (obs, info) in enumerate(out)]

    def step(self, actions):
        out = []
        for i, (env, a) in enumerate(zip(self.envs, actions)):
            if self.ended[i]:
                obs, info = env.reset()
                out.append((self._out(i, obs), 0.0, False, False, info))
            else:
                obs, r, term, trunc, info = env.step(a)
                out.append((self._out(i, obs), float(r), bool(term), bool(trunc), info))
            self.ended[i] = out[-1][2] or out[-1][3]
        return out

    def close(self):
        for env in self.envs:
            env.close()
        self.shared = {}


def _serve(conn):
    """A worker's loop: first ``(n, config, task)``, then commands ``(name, args)`` in,
    ``("ok", result)`` or ``("error", text)`` out, until "close" or the parent goes away."""
    group = None
    try:
        n, config, task, shared = conn.recv()
        group = _Group(n, config, task, shared)
        conn.send(("ok", None))
        while True:
            cmd, args = conn.recv()
            if cmd == "close":
                conn.send(("ok", None))
                break
            try:
                conn.send(("ok", getattr(group, cmd)(*args)))
            except Exception as err:  # the parent re-raises it with this text
                conn.send(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass
    except Exception as err:  # could not even build the envs
        try:
            conn.send(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
        except (BrokenPipeError, OSError):
            pass
    finally:
        if group is not None:
            group.close()
        conn.close()


def _child_main(read_fd: int, write_fd: int) -> None:
    """Entry point of a worker process (``python -c``): serve on the two pipe ends."""
    from multiprocessing.connection import Connection
    _serve(_Duplex(Connection(read_fd, writable=False), Connection(write_fd, readable=False)))


class _Duplex:
    """Two one-way connections as one (``send``, ``recv``, ``poll``, ``close``)."""

    def __init__(self, rx, tx):
        self.rx, self.tx = rx, tx

    def send(self, obj):
        self.tx.send(obj)

    def recv(self):
        return self.rx.recv()

    def poll(self, timeout):
        return self.rx.poll(timeout)

    def close(self):
        self.rx.close()
        self.tx.close()


class _Worker:
    """A worker process holding a :class:`_Group` of ``n`` envs. Started as a fresh
    interpreter (``python -c``), not by ``multiprocessing``: nothing is forked (a live GL
    context must not be) and the user's main module is not imported again, so a script
    needs no ``if __name__ == "__main__"`` guard."""

    def __init__(self, n, config, task, timeout_s, shared=None):
        from multiprocessing.connection import Connection
        self.timeout_s = timeout_s
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        env = dict(os.environ)
        env.setdefault(LP_THREADS, "1")  # N workers on N cores: one raster thread each
        code = (f"from sim.vector_rendered import _child_main; "
                f"_child_main({to_child_r}, {from_child_w})")
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", code], env=env,
                                         pass_fds=(to_child_r, from_child_w),
                                         stdin=subprocess.DEVNULL)
        finally:
            os.close(to_child_r)
            os.close(from_child_w)
        self.conn = _Duplex(Connection(from_child_r, writable=False),
                            Connection(to_child_w, readable=False))
        self.conn.send((n, config, task, shared))
        self._result("start")

    def send(self, cmd, *args):
        self.conn.send((cmd, args))

    def _result(self, cmd):
        if not self.conn.poll(self.timeout_s):
            alive = self.proc.poll() is None
            self.kill()
            raise RuntimeError(f"rendered vector env worker {'did not answer' if alive else 'died'}"
                               f" within {self.timeout_s:g} s ({cmd})")
        try:
            status, value = self.conn.recv()
        except EOFError:
            self.kill()
            raise RuntimeError(f"rendered vector env worker died ({cmd})") from None
        if status == "error":
            raise RuntimeError(f"rendered vector env worker failed ({cmd}): {value}")
        return value

    def close(self):
        try:
            if self.proc.poll() is None:
                self.send("close")
                self._result("close")
        except (RuntimeError, BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self.kill()

    def kill(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.conn.close()


class RenderedStereoSoccerVectorEnv(VectorEnv):
    """``num_envs`` :class:`sim.env.StereoSoccerEnv` robots of one config, in ``workers``
    groups (see the module docstring).

    Arguments: ``num_envs``; ``config``, ``task`` and every keyword of the single env;
    ``workers``: processes to spread the envs over (default: ``min(num_envs, cores)``,
    ``0`` = this process); ``timeout_s``: the longest wait for a worker's answer;
    ``autoreset_mode``: ``NEXT_STEP`` only. ``render_mode`` must be None.

    Spaces: the single env's and their ``batch_space``. ``info``: gymnasium's vector
    infos (each key an array over envs with its ``"_<key>"`` mask), from the single envs'
    infos.
    """

    metadata = {"render_modes": [], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, *,
                 config: EnvConfig | None = None, task=None, workers: int | None = None,
                 timeout_s: float = 300.0,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **overrides):
        if not (isinstance(num_envs, (int, np.integer)) and not isinstance(num_envs, bool)
                and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("the rendered vector env has no render_mode (frames: use "
                             "gym.make_vec(..., vectorization_mode='sync') with "
                             f"render_mode='rgb_array'), got {render_mode!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError("the rendered vector env autoresets on the next step only "
                             f"(autoreset_mode='next_step'), got {autoreset_mode!r}")
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ValueError(f"timeout_s must be a positive number, got {timeout_s!r}")
        config = EnvConfig() if config is None else config
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        config = config.updated(**overrides)  # ValueError for unknown keywords
        n = int(num_envs)
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
        workers = min(n, cores) if workers is None else workers
        if not (isinstance(workers, (int, np.integer)) and not isinstance(workers, bool)
                and 0 <= workers <= n):
            raise ValueError(f"workers must be an integer in 0..num_envs ({n}), got "
                             f"{workers!r}")
        template = StereoSoccerEnv(config=config, task=task)  # validation and spaces
        self.config, self.task = config, template.task
        self.landmark_names = template.landmark_names
        self.single_observation_space = template.observation_space
        self.single_action_space = template.action_space
        template.close()
        self.num_envs = n
        self.render_mode = None
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "render_fps": config.control_hz,
                         "autoreset_mode": mode}
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._obs = create_empty_array(self.single_observation_space, n)
        # Contiguous slices of envs, one per group.
        sizes = [n // max(workers, 1) + (i < n % max(workers, 1)) for i in range(max(workers, 1))]
        self._slices, start = [], 0
        for s in sizes:
            self._slices.append(slice(start, start + s))
            start += s
        self._groups, self._shared = [], {}
        try:
            if workers == 0:
                self._groups.append(_Group(n, config, self.task))
            else:
                self._shared = _shared_arrays(self.single_observation_space, n)
                for sl in self._slices:
                    spec = {k: (path, a.dtype.str, a.shape, sl.start, sl.stop)
                            for k, (path, a) in self._shared.items()}
                    self._groups.append(_Worker(sl.stop - sl.start, config, self.task,
                                                float(timeout_s), spec))
        except BaseException:
            self.close_extras()
            raise

    # --- gymnasium API ------------------------------------------------------------------
    def _map(self, cmd, per_group_args):
        """Run ``cmd`` on every group (workers in parallel); results in env order."""
        results, error = [], None
        for g, args in zip(self._groups, per_group_args):
            if isinstance(g, _Worker):
                g.send(cmd, *args)
        for g, args in zip(self._groups, per_group_args):
            try:  # every worker's answer is read, so that none is left in its pipe
                results.extend(g._result(cmd) if isinstance(g, _Worker)
                               else getattr(g, cmd)(*args))
            except Exception as err:
                error = error or err
        if error is not None:
            raise error
        return results

    def reset(self, *, seed=None, options=None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int, None or {self.num_envs} seeds, got "
                                 f"{seed!r}")
        out = self._map("reset", [(seeds[s], options) for s in self._slices])
        infos = {}
        for i, (_, info) in enumerate(out):
            infos = self._add_info(infos, info, i)
        self._obs = concatenate(self.single_observation_space,
                                [self._full(i, o) for i, (o, _) in enumerate(out)], self._obs)
        return _copy(self._obs), infos

    def step(self, actions):
        acts = list(iterate(self.action_space, actions))
        if len(acts) != self.num_envs:
            raise ValueError(f"actions must hold {self.num_envs} actions, got {len(acts)}")
        out = self._map("step", [(acts[s],) for s in self._slices])
        infos = {}
        for i, res in enumerate(out):
            infos = self._add_info(infos, res[4], i)
        self._obs = concatenate(self.single_observation_space,
                                [self._full(i, r[0]) for i, r in enumerate(out)], self._obs)
        rewards = np.array([r[1] for r in out], np.float64)
        terms = np.array([r[2] for r in out], bool)
        truncs = np.array([r[3] for r in out], bool)
        return _copy(self._obs), rewards, terms, truncs, infos

    def _full(self, i, obs):
        """Env ``i``'s observation with its shared arrays filled in (views of the files)."""
        if not self._shared:
            return obs
        return {k: (self._shared[k][1][i] if k in self._shared else v) for k, v in obs.items()}

    def close_extras(self, **kwargs):
        groups, self._groups = getattr(self, "_groups", []), []
        for g in groups:
            g.close()
        shared, self._shared = getattr(self, "_shared", {}), {}
        for path, _ in shared.values():
            try:
                os.unlink(path)
            except OSError:
                pass


def _shared_arrays(space, n) -> dict:
    """``{key: (path, memmap (n, *shape))}`` for the observation's large arrays (images): a
    file each, in ``/dev/shm`` where there is one (memory, not disk)."""
    out = {}
    if not isinstance(space, spaces.Dict):
        return out
    folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
    try:
        for key, sub_space in space.spaces.items():
            if not isinstance(sub_space, spaces.Box):
                continue
            shape, dtype = (n, *sub_space.shape), np.dtype(sub_space.dtype)
            if int(np.prod(sub_space.shape)) * dtype.itemsize < 1 << 14:
                continue  # small: the pipe is as cheap
            fd, path = tempfile.mkstemp(prefix="stereo-soccer-obs-", dir=folder)
            os.close(fd)
            out[key] = (path, np.memmap(path, dtype, "w+", shape=shape))
    except BaseException:
        for path, _ in out.values():
            os.unlink(path)
        raise
    return out


def _copy(obs):
    return {k: v.copy() for k, v in obs.items()} if isinstance(obs, dict) else obs.copy()
