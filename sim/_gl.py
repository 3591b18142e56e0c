"""Choose an OpenGL backend for MuJoCo's off-screen renderer before mujoco is imported.

MuJoCo reads ``MUJOCO_GL`` once, when its rendering module is first imported. A
value the user set is respected; otherwise we pick a headless backend that can
work here (EGL, then OSMesa), falling back to GLFW only when a display exists.
"""
from __future__ import annotations

import ctypes.util
import os
import platform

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
