"""Shared fixtures: one rendered scene and its rig for the whole session (a scene holds a GL
context; making one per test file costs start-up time and GL memory for nothing)."""
import pytest

from sim.config import SceneConfig


@pytest.fixture(scope="session")
def scene():
    """The default :class:`sim.scene.SoccerScene` (closed at the end of the session)."""
    from sim.scene import SoccerScene

    with SoccerScene() as s:
        yield s


@pytest.fixture(scope="session")
def rig():
    """The default scene's :class:`localization.StereoRig` (no GL needed)."""
    return SceneConfig().make_rig()
