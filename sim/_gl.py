"""Choose an OpenGL backend for MuJoCo's off-screen renderer before mujoco is imported.

MuJoCo reads ``MUJOCO_GL`` once, when its rendering module is first imported. A
value the user set is respected; otherwise we pick a headless backend that can
work here (EGL, then OSMesa), falling back to GLFW only when a display exists.

It also keeps that GL usable across ``os.fork`` (see :class:`ForkGuard`).
"""
from __future__ import annotations

import ctypes.util
import gc
import multiprocessing
import os
import platform
import sys
import weakref

_HEADLESS = (("egl", "EGL"), ("osmesa", "OSMesa"))


def candidate_backends() -> list[str]:
    """Backends worth trying on this machine, best first."""
    if platform.system() != "Linux":
        return ["glfw"]
    found = [name for name, lib in _HEADLESS if ctypes.util.find_library(lib)]
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        found.append("glfw")
    return found


def configure_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) if the user has not; return it."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    cands = candidate_backends()
    if not cands:
        return None
    chosen = cands[0]
    os.environ["MUJOCO_GL"] = chosen
    if chosen in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    return chosen


def gl_help(error: BaseException) -> str:
    """A message that says which backend was tried and how to choose another."""
    tried = os.environ.get("MUJOCO_GL", "<unset: glfw>")
    return (f"MuJoCo could not create an OpenGL context (MUJOCO_GL={tried}): {error}. "
            f"Backends found on this machine: {candidate_backends() or 'none'}. "
            "Set MUJOCO_GL=egl (GPU or Mesa EGL), MUJOCO_GL=osmesa (software; install "
            "libosmesa6) or MUJOCO_GL=glfw (needs a display) before importing sim or mujoco.")


# --- fork safety -----------------------------------------------------------------------
# Mesa's llvmpipe renders in threads it starts when the EGL display is initialised; a
# forked child has none of them, so its first glReadPixels waits forever (gymnasium's
# async vector env forks by default on Linux). Terminating the display joins those
# threads, and MuJoCo's EGL GLContext initialises a new display when it finds none. So
# before a fork we free the contexts of every registered owner (a SoccerScene makes its
# renderers again on next use), check with the garbage collector that no other MuJoCo
# GLContext is open (a user's mujoco.Renderer would break if its display went away), and
# terminate the display; parent and child then each start afresh (cost: the parent's next
# render re-creates its context, ~0.1 s on llvmpipe). Where that is impossible (another
# context is open, or a backend with no display to release: OSMesa, GLFW) the child
# remembers why, and making a context there raises at once instead of hanging.

#: Environment variable of llvmpipe's raster-thread count, read when a display starts.
LP_THREADS = "LP_NUM_THREADS"


class ForkGuard:
    """What this process knows about its GL state across ``os.fork``.

    One instance per process (``_GUARD``): fork hooks are process-wide, so this is the
    module's one piece of mutable state. Owners are held weakly, so registering never
    keeps a scene alive.
    """

    def __init__(self):
        self._owners = weakref.WeakSet()  # objects whose close() frees their GL, made again lazily
        self._used = False  # an owner made a GL context in this process
        self._pending: str | None = None  # reason computed by the before-fork hook
        #: In a forked child: why its GL cannot be used (None: it can).
        self.inherited: str | None = None

    def register(self, owner) -> None:
        self._owners.add(owner)

    def before_context(self) -> None:
        """Call right before an owner creates a GL context (see :func:`before_gl_context`)."""
        if self.inherited is not None:
            raise RuntimeError(fork_help(self.inherited))
        # N render workers on N cores scale only if each rasterises in its own thread.
        if LP_THREADS not in os.environ and multiprocessing.parent_process() is not None:
            os.environ[LP_THREADS] = "1"
        self._used = True

    def release(self) -> str | None:
        """Free the GL state a fork would inherit; return why it could not (None: done)."""
        if self.inherited is not None:
            return self.inherited  # still the parent's broken driver state
        mj = sys.modules.get("mujoco")
        cls = getattr(mj, "GLContext", None)
        if cls is None:  # mujoco (or its GL) not loaded: nothing to inherit
            return None
        egl = sys.modules.get("mujoco.egl")
        is_egl = egl is not None and cls is getattr(egl, "GLContext", None)
        if not is_egl and self._used:
            return (f"MUJOCO_GL={os.environ.get('MUJOCO_GL', 'glfw')} keeps its driver "
                    "state across a fork (only EGL's display can be released)")
        if is_egl and not hasattr(egl, "EGL_DISPLAY"):  # MuJoCo's internals changed
            return "mujoco.egl no longer exposes EGL_DISPLAY, so it cannot be released"
        if is_egl and egl.EGL_DISPLAY is None:
            return None  # no display, so no context and no raster threads
        for owner in list(self._owners):
            owner.close()
        # A context whose state we cannot read counts as open (never break a user's renderer).
        live = sum(1 for o in gc.get_objects()
                   if isinstance(o, cls) and getattr(o, "_context", True))
        if live:
            return (f"{live} OpenGL context(s) not made by sim (e.g. a mujoco.Renderer) "
                    "were open when the process forked")
        if not is_egl:
            return None
        ext = egl.EGL
        ext.eglTerminate(egl.EGL_DISPLAY)
        ext.eglReleaseThread()
        egl.EGL_DISPLAY = None  # MuJoCo's next GLContext initialises a new display
        return None

    def _before_fork(self) -> None:
        try:
            self._pending = self.release()
        except Exception as err:  # a fork hook must never make os.fork fail
            self._pending = f"releasing the GL state before the fork failed ({err!r})"

    def _after_in_parent(self) -> None:
        self._pending = None

    def _after_in_child(self) -> None:
        self.inherited, self._pending = self._pending, None


def fork_help(reason: str) -> str:
    """The error a forked child gets instead of a hang when it would render."""
    return ("This process was forked from one that had used OpenGL, and its GL state could "
            f"not be released before the fork: {reason}. Rendering here would hang (the "
            "driver's threads do not survive a fork). Start workers without fork: "
            'gym.make_vec(..., vectorization_mode="async", vector_kwargs={"context": '
            '"spawn"}) or multiprocessing.get_context("spawn"); or close() your own '
            'renderers before forking; or create the vector env before rendering in the '
            'parent; or use sensor="synthetic", obs_mode="features" (no rendering).')


_GUARD = ForkGuard()
os.register_at_fork(before=_GUARD._before_fork, after_in_parent=_GUARD._after_in_parent,
                    after_in_child=_GUARD._after_in_child)


def register_gl_owner(owner) -> None:
    """Let ``owner.close()`` free its GL contexts before a fork (held weakly).

    ``close()`` must leave the owner able to make its contexts again on next use.
    """
    _GUARD.register(owner)


def before_gl_context() -> None:
    """Call right before creating a GL context.

    Raises RuntimeError (saying what to do) in a forked child whose inherited GL state
    would hang; in a multiprocessing worker sets ``LP_NUM_THREADS=1`` unless the user set
    it, so that N rendering workers on N cores scale.
    """
    _GUARD.before_context()
