"""MuJoCo soccer-field scene, stereo rendering and the ``StereoSoccer-v0`` gymnasium env."""
from ._gl import configure_gl_backend

configure_gl_backend()  # must run before mujoco's rendering module is imported

import gymnasium as _gym  # noqa: E402

from .config import LandmarkSpec, SceneConfig, default_landmarks  # noqa: E402
from .lighting import Lighting, LightingRandomization  # noqa: E402

if "StereoSoccer-v0" not in _gym.registry:
    # Episode length is gymnasium's TimeLimit (gym.make(..., max_episode_steps=N) overrides).
    _gym.register(id="StereoSoccer-v0", entry_point="sim.env:make_env",
                  vector_entry_point="sim.vector:StereoSoccerVectorEnv",
                  max_episode_steps=200)


def __getattr__(name):
    # Lazy so that `import sim` stays cheap and GL-free until a scene is made.
    if name in ("SoccerScene", "Landmark"):
        from . import scene
        return getattr(scene, name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


__all__ = ["SceneConfig", "LandmarkSpec", "default_landmarks", "SoccerScene", "Landmark",
           "Lighting", "LightingRandomization"]
