"""Shared fixtures: one rendered scene and its rig for the whole session (a scene holds a GL
context; making one per test file costs start-up time and GL memory for nothing)."""
import pytest

from sim.config import SceneConfig


@pytest.fixture(scope="session")
def scene():
    """The default :class:`sim.scene.SoccerScene`: the realistic default camera (closed at the
    end of the session)."""
    from sim.scene import SoccerScene

    with SoccerScene() as s:
        yield s


@pytest.fixture(scope="session")
def ideal_scene():
    """The scene with the ideal pinhole camera (exact renders: MuJoCo's own pixels), for
    tests of exact geometry against MuJoCo and the rig."""
    from sim.scene import SoccerScene

    with SoccerScene(SceneConfig(camera="ideal")) as s:
        yield s


@pytest.fixture(scope="session")
def rig():
    """The default scene's :class:`localization.StereoRig` (no GL needed)."""
    return SceneConfig().make_rig()
