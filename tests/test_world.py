"""The worlds (plain, robocup), the moving actors, occlusion ground truth and the lighting.

Independent truths: a fingerprint of the plain model recorded before the world code existed
(tests/data/plain_model.json, from main at 4d6a5af) and a render of scene.xml compiled as it
is; the rig's projection of the actors' geometry; pixel counts of the unoccluded mask cut by
a projected edge; image statistics for the lighting.
"""
import json
import math
import pickle
from pathlib import Path

import sim  # first: it chooses the headless GL backend before mujoco is imported

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from localization import world_to_robot
from sim import SceneConfig, SoccerScene
from sim.actors import RandomWalkActors
from sim.lighting import Lighting, LightingRandomization, colour_rgb
from sim.render import StereoRenderer
from sim.scene import CAMERAS, assets_dir

DATA = Path(__file__).parent / "data"
ROBOCUP = SceneConfig(world="robocup", camera="ideal")
FAR = [[-0.9, -0.75, 0.0], [-0.6, -0.75, 0.0], [-0.3, -0.75, 0.0]]  # out of the way below


@pytest.fixture(scope="module")
def robocup():
    with SoccerScene(ROBOCUP) as s:
        yield s


def _r(a):
    return [round(float(v), 6) for v in np.ravel(a)]


def fingerprint(m):
    """Geoms, materials, lights, bodies and headlight of a compiled model, by name (the
    generator of tests/data/plain_model.json)."""
    nm = mujoco.mj_id2name
    G, M, L, B = (mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_MATERIAL,
                  mujoco.mjtObj.mjOBJ_LIGHT, mujoco.mjtObj.mjOBJ_BODY)
    geoms = {nm(m, G, i): {"type": int(m.geom_type[i]), "size": _r(m.geom_size[i]),
                           "pos": _r(m.geom_pos[i]), "quat": _r(m.geom_quat[i]),
                           "rgba": _r(m.geom_rgba[i]), "group": int(m.geom_group[i]),
                           "body": nm(m, B, m.geom_bodyid[i]),
                           "material": nm(m, M, m.geom_matid[i]) if m.geom_matid[i] >= 0
                           else None} for i in range(m.ngeom)}
    mats = {nm(m, M, i): {"rgba": _r(m.mat_rgba[i]), "emission": _r(m.mat_emission[i]),
                          "specular": _r(m.mat_specular[i]),
                          "shininess": _r(m.mat_shininess[i]),
                          "reflectance": _r(m.mat_reflectance[i])} for i in range(m.nmat)}
    lights = {nm(m, L, i): {"diffuse": _r(m.light_diffuse[i]), "ambient": _r(m.light_ambient[i]),
                            "specular": _r(m.light_specular[i]), "dir": _r(m.light_dir[i]),
                            "pos": _r(m.light_pos[i]), "castshadow": int(m.light_castshadow[i])}
              for i in range(m.nlight)}
    bodies = {nm(m, B, i): {"pos": _r(m.body_pos[i]), "mocap": int(m.body_mocapid[i])}
              for i in range(m.nbody)}
    h = m.vis.headlight
    return {"geoms": geoms, "materials": mats, "lights": lights, "bodies": bodies,
            "headlight": {"ambient": _r(h.ambient), "diffuse": _r(h.diffuse),
                          "specular": _r(h.specular), "active": int(h.active)},
            "counts": {"ntex": int(m.ntex), "nq": int(m.nq), "nmocap": int(m.nmocap),
                       "ncam": int(m.ncam)},
            "shadowsize": int(m.vis.quality.shadowsize)}


# --- plain stays today's -----------------------------------------------------
def test_plain_model_is_the_recorded_one(ideal_scene):
    expected = json.loads((DATA / "plain_model.json").read_text())
    assert fingerprint(ideal_scene.model) == expected
    # And set_lighting(Lighting()) writes back exactly these lights.
    ideal_scene.set_lighting(Lighting())
    assert fingerprint(ideal_scene.model)["lights"] == expected["lights"]


def test_plain_render_equals_scene_xml_compiled_as_it_is(ideal_scene):
    """No world code path: scene.xml compiled untouched renders the same pixels."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "scene.xml"))
    spec.visual.global_.offheight, spec.visual.global_.offwidth = 240, 640
    m = spec.compile()
    d = mujoco.MjData(m)
    r = StereoRenderer(m, 240, 320, CAMERAS)
    try:
        for pose, pan in [((0.4, 0.0, math.pi - 0.5), 0.5), ((-0.2, 0.3, 0.3), -0.4)]:
            d.qpos[:4] = (*pose, pan)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for raw, ours in zip(r.render(d), ideal_scene.render_stereo(pose, pan)):
                np.testing.assert_array_equal(raw, ours)
    finally:
        r.close()


# --- the robocup world ---------------------------------------------------------
def test_robocup_builds_named_and_differs_from_plain(robocup, ideal_scene):
    m = robocup.model
    for objtype, count in [(mujoco.mjtObj.mjOBJ_BODY, m.nbody), (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom),
                           (mujoco.mjtObj.mjOBJ_MATERIAL, m.nmat),
                           (mujoco.mjtObj.mjOBJ_TEXTURE, m.ntex)]:
        names = [mujoco.mj_id2name(m, objtype, i) for i in range(count)]
        assert all(names) and len(set(names)) == len(names)
    assert robocup.n_robots == 3 and robocup.robot_home.shape == (3, 3)
    assert m.nq == ideal_scene.model.nq  # actors are mocap bodies: the keyframe is scene.xml's
    assert m.vis.quality.shadowsize == 0 and not np.any(m.light_castshadow)
    # Everything the other robots have stays at or below 0.12 m.
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    bots = [i for i in range(m.ngeom) if m.geom(i).name.startswith("bot_")]
    tops = [d.geom_xpos[i][2] + (m.geom_size[i][2] if m.geom_type[i] == 6 else
                                 m.geom_size[i][1]) for i in bots]
    assert len(bots) == 12 and max(tops) <= 0.12 + 1e-9
    with SoccerScene(ROBOCUP.replace(n_robots=1)) as one:
        assert one.n_robots == 1 and one.model.nmocap == 2  # one robot and the ball
    pose, pan = (0.4, 0.0, math.pi - 0.5), 0.5
    left, _ = robocup.render_stereo(pose, pan)
    assert np.mean(np.any(left != ideal_scene.render_stereo(pose, pan)[0], axis=-1)) > 0.3
    # The goals are yellow (-x) and blue (+x): the pixel at each goal's back wall.
    for goal_x, pose, colour in ((-1.22, (-0.3, 0.0, math.pi), (0, 1)),
                                 (1.22, (0.3, 0.0, 0.0), (2,))):
        u, v = robocup.rig.project_world(np.array(pose), np.array([goal_x, 0.0, 0.05]))[:2]
        rgb = robocup.render_stereo(pose)[0][int(round(v)), int(round(u))].astype(int)
        others = [c for c in range(3) if c not in colour]
        assert min(rgb[list(colour)]) > max(rgb[others]) + 60, (goal_x, rgb)


def _pixel(img, uv):
    return img[int(round(uv[1])), int(round(uv[0]))].astype(int)


def test_actors_appear_where_the_rig_projects_them(robocup):
    pose, pan = np.array([0.0, 0.0, 0.0]), 0.0
    rig = robocup.rig
    # A red-team robot 0.5 m ahead: its team band (z 0.04-0.056) shows at the projection.
    robots = np.array([[0.5, 0.0, 0.0], *FAR[1:]])
    band = np.array([0.5 - 0.0355, 0.0, 0.048])
    uv = rig.project_world(pose, band, pan)
    left, right = robocup.render_stereo(pose, pan, robots=robots, ball=[-1.0, -0.8])
    for img, p in ((left, uv[:2]), (right, uv[2:])):
        r, g, b = _pixel(img, p)
        assert r > 2 * max(g, b) + 30, (r, g, b)
    # The ball 0.4 m ahead, 0.1 m to the left: orange (red > green > blue) at its centre.
    ball = np.array([0.4, 0.1])
    uv = rig.project_world(pose, np.array([*ball, 0.021]), pan)
    left, _ = robocup.render_stereo(pose, pan, robots=FAR, ball=ball)
    r, g, b = _pixel(left, uv[:2])
    assert r > g + 40 > b + 60, (r, g, b)
    ids = robocup.geom_ids(pose, pan, robots=FAR, ball=ball)[0]
    assert robocup.model.geom(int(ids[int(round(uv[1])), int(round(uv[0]))])).name == "ball"
    # Moved away, the same pixel is carpet again (green dominant).
    left, _ = robocup.render_stereo(pose, pan, robots=FAR, ball=[-1.0, -0.8])
    r, g, b = _pixel(left, uv[:2])
    assert g > r and g > b
    # None = the home poses of robocup.xml, exactly.
    np.testing.assert_array_equal(robocup.render_stereo(pose, pan)[0],
                                  robocup.render_stereo(pose, pan, robots=robocup.robot_home,
                                                        ball=robocup.ball_home)[0])


def test_visible_fraction_against_cut_masks(robocup):
    """No robot in the way: 1; a robot's head right in front of the cameras: 0; the head's
    side edge on the line of sight: the share of the free mask beyond the projected edge."""
    rig = robocup.rig
    blue = robocup.landmarks["blue"].position
    pose, pan = np.array([blue[0] - 1.0, blue[1], 0.0]), 0.0
    free = robocup.visible_fraction(pose, pan, robots=FAR)
    assert free["blue"] == (1.0, 1.0)
    assert all(math.isnan(f) for f in free["red"])  # behind the cameras
    cam_x = pose[0] + rig.xc
    blocked = [[cam_x + 0.12, blue[1], 0.0], *FAR[1:]]
    assert robocup.visible_fraction(pose, pan, robots=blocked)["blue"] == (0.0, 0.0)
    # The head (half-sizes 0.02 x 0.03 m) 0.12 m ahead with its -y face on one camera's
    # line of sight: it hides the landmark's +y half there, the image's left (u grows
    # towards -y). The truth: the free mask's share right of the head's projected edge.
    masks = robocup.landmark_masks(pose, pan, robots=FAR)["blue"]
    depth = rig.robot_to_head(world_to_robot(pose, blue), pan)[0]
    d = 0.12
    z_sight = rig.cam_height + (blue[2] - rig.cam_height) * d / depth
    for side, (mask, col, cam_y) in enumerate(zip(masks, (0, 2), (rig.baseline / 2,
                                                                    -rig.baseline / 2))):
        y_sight = blue[1] + cam_y * (1 - d / depth)
        bot = np.array([cam_x + d, y_sight + 0.03, 0.0])
        frac = robocup.visible_fraction(pose, pan, robots=[bot, *FAR[1:]])["blue"][side]
        corners = np.array([[bot[0] + dx, bot[1] - 0.03, z_sight] for dx in (-0.02, 0.02)])
        edge = rig.project_world(pose, corners, pan)[:, col].max()  # the silhouette edge
        us = np.nonzero(mask)[1]
        truth = np.count_nonzero(us > edge) / len(us)
        assert 0.3 < truth < 0.7
        assert frac == pytest.approx(truth, abs=0.06)


# --- lighting ----------------------------------------------------------------------
def test_colour_temperature_and_randomization():
    np.testing.assert_array_equal(colour_rgb(6500.0), np.ones(3))
    warm, cold = colour_rgb(3500.0), colour_rgb(10000.0)
    assert warm[0] > warm[1] > warm[2] and cold[2] > cold[0]
    for rgb in (warm, cold):
        assert float(np.dot([0.2126, 0.7152, 0.0722], rgb)) == pytest.approx(1.0)
    rnd = LightingRandomization()
    draws = [rnd.sample(np.random.default_rng(s)) for s in range(200)]
    assert draws[3] == rnd.sample(np.random.default_rng(3))
    values = np.array([[d.intensity, d.colour_temperature_k, d.azimuth_deg, d.elevation_deg]
                       for d in draws])
    lo, hi = values.min(0), values.max(0)
    assert 0.7 <= lo[0] < 0.75 and 1.25 < hi[0] <= 1.3
    assert 3500 <= lo[1] < 3700 and 6300 < hi[1] <= 6500
    assert 60 <= lo[3] < 62 and 88 < hi[3] <= 90 and hi[2] - lo[2] > 300
    np.testing.assert_allclose(np.linalg.norm(draws[0].key_direction()), 1.0)


def test_set_lighting_brighter_warmer_and_back(robocup):
    pose, pan = (0.4, 0.0, math.pi - 0.5), 0.5
    base = robocup.render_stereo(pose, pan)[0].astype(float)
    try:
        robocup.set_lighting(Lighting(intensity=1.3))
        bright = robocup.render_stereo(pose, pan)[0].astype(float)
        assert bright.mean() > base.mean() * 1.15
        robocup.set_lighting(Lighting(colour_temperature_k=3500.0))
        warm = robocup.render_stereo(pose, pan)[0].astype(float)
        ratio = lambda im: im[..., 0].mean() / im[..., 2].mean()  # noqa: E731
        assert ratio(warm) > ratio(base) * 1.2
        robocup.set_lighting(Lighting(azimuth_deg=90.0, elevation_deg=45.0))
        assert robocup.lighting.elevation_deg == 45.0
        assert np.mean(np.abs(robocup.render_stereo(pose, pan)[0] - base)) > 1.0
    finally:
        robocup.set_lighting(Lighting())
    np.testing.assert_array_equal(robocup.render_stereo(pose, pan)[0], base)
    # The config's lighting is what set_lighting gives; a pickled scene keeps its lighting.
    with SoccerScene(ROBOCUP.replace(lighting=Lighting(intensity=1.3))) as s:
        np.testing.assert_array_equal(s.render_stereo(pose, pan)[0], bright)
        s.set_lighting(Lighting(colour_temperature_k=3500.0))
        with pickle.loads(pickle.dumps(s)) as copy:
            assert copy.lighting == s.lighting
            np.testing.assert_array_equal(copy.render_stereo(pose, pan)[0], warm)


# --- errors ---------------------------------------------------------------------
def test_bad_world_actor_and_lighting_arguments(robocup, ideal_scene):
    for bad in [dict(world="moon"), dict(n_robots=2), dict(world="robocup", n_robots=5),
                dict(world="robocup", n_robots=1.5), dict(lighting="bright")]:
        with pytest.raises(ValueError):
            SceneConfig(**bad)
    for bad in [dict(intensity=-1), dict(colour_temperature_k=100.0),
                dict(elevation_deg=120.0), dict(azimuth_deg=math.nan)]:
        with pytest.raises(ValueError):
            Lighting(**bad)
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        robocup.render_stereo([0, 0, 0], robots=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        robocup.segment_stereo([0, 0, 0], robots=[[0, 0, math.nan]] * 3)
    with pytest.raises(ValueError, match="ball"):
        robocup.visible_fraction([0, 0, 0], ball=[0, 0, 0])
    with pytest.raises(ValueError, match="no ball"):
        ideal_scene.render_stereo([0, 0, 0], ball=[0, 0])
    with pytest.raises(ValueError):
        ideal_scene.landmark_masks([0, 0, 0], robots=[[0, 0, 0]])
    with pytest.raises(ValueError, match="Lighting"):
        robocup.set_lighting({"intensity": 2})
    with pytest.raises(ValueError):
        LightingRandomization(intensity=(1.3, 0.7))


# --- actors and the env ----------------------------------------------------------
def test_random_walk_stays_on_the_field_and_is_seeded():
    walk = RandomWalkActors(2.2, 1.8, 3, ball=True, margin=0.1)
    states = []
    for seed in (5, 5):
        rng = np.random.default_rng(seed)
        st = walk.reset(rng)
        path = [st]
        for _ in range(500):
            st = walk.step(st, 0.1, rng)
            path.append(st)
        states.append(path)
    xy = np.array([np.vstack([s.robots[:, :2], s.ball]) for s in states[0]])
    assert np.all(np.abs(xy[..., 0]) <= 1.0 + 1e-12) and np.all(np.abs(xy[..., 1]) <= 0.8 + 1e-12)
    assert np.ptp(xy[..., 0], axis=0).min() > 0.5  # each actor gets around
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=-1)
    assert steps[:, :3].max() <= 0.025 + 1e-9 and steps[:, 3].max() <= 0.04 + 1e-9
    np.testing.assert_array_equal(states[0][-1].robots, states[1][-1].robots)


def test_robocup_env_moves_actors_deterministically():
    def rollout():
        env = gym.make("sim:StereoSoccer-v0", world="robocup", camera="ideal",
                       lighting_randomization=LightingRandomization(), max_episode_steps=5)
        obs, info = env.reset(seed=3)
        out = [(obs["left"], info["robots"], info["ball"], info["lighting"])]
        for _ in range(2):
            obs, _, _, _, info = env.step(np.array([0.5, 0.2, 0.1], np.float32))
            out.append((obs["left"], info["robots"], info["ball"], info["lighting"]))
        env.close()
        return out
    a, b = rollout(), rollout()
    for (la, ra, ba, lta), (lb, rb, bb, ltb) in zip(a, b):
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ba, bb)
        assert lta == ltb
    assert a[0][1].shape == (3, 3) and not np.array_equal(a[0][1], a[1][1])
    assert a[0][3] != Lighting()
    # The plain env has no actors and draws nothing for them.
    env = gym.make("sim:StereoSoccer-v0", sensor="synthetic", obs_mode="features")
    _, info = env.reset(seed=3)
    assert "robots" not in info and "lighting" not in info
    env.close()
