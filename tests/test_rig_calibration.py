"""OpenCV's calibration of the rendered stereo camera against the rig the scene renders with.

One robot_qvga session of 16 views (module fixture) serves most tests; the tolerances are
those of 16 views (seeds 0-5 measured: focal <= 0.24 %, principal point <= 0.47 px, k1 <=
0.016, baseline <= 0.13 %, stereo RMS <= 0.15 px), not the 40-view figures of
docs/calibration.md.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from localization import StereoRig
from sim import rig_calibration as rc
from sim.cli import calibrate as cli

VIEWS = 16
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session():
    return rc.render_session("robot_qvga", views=VIEWS, seed=0)


@pytest.fixture(scope="module")
def calib(session):
    return rc.calibrate_session(session)


# --------------------------------------------------------------------------- the target
def test_asset_is_the_generated_board():
    assert rc.board_path().read_text() == rc.chessboard_mjcf(rc.Chessboard())
    board = rc.load_board()
    assert board.inner_corners == (9, 6) and board.square_m == 0.02
    pts = board.object_points()
    assert pts.shape == (54, 3)
    np.testing.assert_allclose(pts[1] - pts[0], [0.02, 0, 0])
    np.testing.assert_allclose(pts[9] - pts[0], [0, 0.02, 0])


def test_default_scene_has_no_board():
    import mujoco

    from sim.scene import SoccerScene, build_spec
    from sim.config import SceneConfig
    model = build_spec(SceneConfig()).compile()
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, rc.BOARD_BODY) < 0
    assert SoccerScene._edit_spec is not rc._TargetScene._edit_spec


# --------------------------------------------------------------------------- sessions
def test_session_shape_and_truth(session):
    assert len(session.pairs) == VIEWS
    for left, right in session.pairs:
        assert left.shape == right.shape == (240, 320, 3)
        assert left.dtype == right.dtype == np.uint8
    assert session.board.inner_corners == (9, 6)
    assert session.poses.shape == (VIEWS, 4, 4)
    R = session.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    # Tilted up to 45 deg, near and far, the whole board inside both images.
    tilt = np.degrees(np.arccos(-R[:, 2, 2]))
    assert tilt.max() <= 45.0 + 1e-9 and tilt.max() > 30.0
    depth = session.poses[:, 2, 3]
    assert depth.min() < 0.3 and depth.max() > 0.38
    uv = session.true_corners
    assert uv.shape == (VIEWS, 2, 54, 2)
    assert np.all(uv >= 0) and np.all(uv[..., 0] <= 319) and np.all(uv[..., 1] <= 239)
    # Right eye: the same rows (parallel cameras), shifted left by the disparity.
    assert np.all(uv[:, 0, :, 0] > uv[:, 1, :, 0])
    # Board centres spread over the image: every third of it in u and in v.
    centre = uv[:, 0].mean(axis=1)
    for axis, size in ((0, 320), (1, 240)):
        assert len(set(np.minimum((centre[:, axis] / (size / 3)).astype(int), 2))) == 3


def test_same_seed_same_images():
    a = rc.render_session("robot_qvga", views=2, seed=3)
    b = rc.render_session("robot_qvga", views=2, seed=3)
    c = rc.render_session("robot_qvga", views=1, seed=4)
    for (la, ra), (lb, rb) in zip(a.pairs, b.pairs):
        assert np.array_equal(la, lb) and np.array_equal(ra, rb)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses[:1], c.poses)
    # A hand-held board moves during the exposure: the same poses, other images.
    h = rc.render_session("webcam_jpeg", views=1, seed=3, hand_speed_mps=0.2)
    still = rc.render_session("webcam_jpeg", views=1, seed=3)
    np.testing.assert_array_equal(h.poses, a.poses[:1])
    assert not np.array_equal(h.pairs[0][1], still.pairs[0][1])


@pytest.mark.parametrize("kwargs, match", [
    (dict(views=0), "views"), (dict(seed=-1), "seed"), (dict(focal_scale=3.0), "focal"),
    (dict(principal_shift_px=(1.0,)), "principal")])
def test_render_session_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rc.render_session("robot_qvga", **{"views": 1, **kwargs})


# --------------------------------------------------------------------------- calibration
def test_corners_found_where_the_camera_images_them(session, calib):
    assert calib.views_used == tuple(range(VIEWS))
    err = rc.corner_errors(calib, session)
    assert np.median(err) < 0.15 and err.max() < 1.0


def test_calibration_recovers_the_true_rig(session, calib):
    rig = session.rig
    for eye in (calib.left, calib.right):
        K = eye.camera_matrix
        np.testing.assert_allclose([K[0, 0], K[1, 1]], rig.f, rtol=0.005)
        np.testing.assert_allclose([K[0, 2], K[1, 2]], [rig.ou, rig.ov], atol=0.8)
        assert abs(eye.dist_coeffs[0] - rig.dist_coeffs[0]) < 0.025
    assert calib.baseline_m == pytest.approx(rig.baseline, rel=0.005)
    # OpenCV's x_r = R x_l + T: the right camera sits b to the left camera's right.
    np.testing.assert_allclose(calib.T, [-rig.baseline, 0, 0], atol=0.002)
    np.testing.assert_allclose(calib.R, np.eye(3), atol=0.005)
    assert calib.stereo_rms_px <= 0.25
    assert calib.per_view_stereo_rms_px.shape == (VIEWS, 2)


def test_planted_defects_are_seen(session, calib):
    """The renderer's principal point moved by +0.5 px in u, or its focal length 1 % longer,
    while session.rig keeps the nominal values: the calibration moves by as much (paired
    with the defect-free session of the same seed, which has the same poses)."""
    def eyes(c):
        return np.array([e.camera_matrix[[0, 1, 0, 1], [0, 1, 2, 2]] for e in (c.left, c.right)])

    base = eyes(calib)
    shifted = rc.render_session("robot_qvga", views=VIEWS, seed=0, principal_shift_px=(0.5, 0))
    np.testing.assert_array_equal(shifted.poses, session.poses)
    moved = rc.calibrate_session(shifted)
    d = (eyes(moved) - base).mean(axis=0)  # (fx, fy, cx, cy)
    assert 0.2 < d[2] < 1.1, d
    assert abs(d[3]) < 0.4, d
    # The truth follows the defect: the corners found sit where it images them.
    assert rc.corner_errors(moved, shifted).mean() < 0.2
    longer = rc.render_session("robot_qvga", views=VIEWS, seed=0, focal_scale=1.01)
    ratio = eyes(rc.calibrate_session(longer))[:, :2] / base[:, :2]
    assert np.all((ratio > 1.005) & (ratio < 1.016)), ratio


def test_too_few_views_says_how_many(session):
    blank = np.zeros((240, 320, 3), np.uint8)
    pairs = list(session.pairs[:3]) + [(blank, blank)] * 4 + [(session.pairs[3][0], blank)]
    with pytest.raises(ValueError, match=r"found in both images of 3 of 8 pairs; .*at least 6"):
        rc.calibrate_pairs(pairs, session.board)


def test_calibrate_pairs_bad_input(session):
    with pytest.raises(ValueError, match="no image pairs"):
        rc.calibrate_pairs([], session.board)
    small = np.zeros((120, 160, 3), np.uint8)
    with pytest.raises(ValueError, match="one size"):
        rc.calibrate_pairs([session.pairs[0], (small, small)], session.board)


# --------------------------------------------------------------------------- rig.json
def test_rig_json_schema_and_round_trip(session, calib, tmp_path):
    data = rc.write_outputs(calib, tmp_path / "out")
    assert (tmp_path / "out" / "calibration.png").stat().st_size > 10_000
    on_disk = json.loads((tmp_path / "out" / "rig.json").read_text())
    assert on_disk == json.loads(json.dumps(data))
    for eye in ("left", "right"):
        assert set(on_disk[eye]) == {"camera_matrix", "dist_coeffs", "rms_px"}
        assert np.shape(on_disk[eye]["camera_matrix"]) == (3, 3)
        assert len(on_disk[eye]["dist_coeffs"]) == 5
    for key in ("baseline_m", "R", "T", "stereo_rms_px", "views_used", "width", "height"):
        assert key in on_disk
    assert on_disk["views_used"] == VIEWS
    assert (on_disk["width"], on_disk["height"]) == (320, 240)
    true = session.rig
    rig = StereoRig.load(tmp_path / "out" / "rig.json", xc=true.xc, cam_height=true.cam_height)
    assert rig.f == pytest.approx(true.f, rel=0.005)
    assert rig.baseline == pytest.approx(calib.baseline_m)
    assert (rig.width, rig.height, rig.xc, rig.cam_height) == (320, 240, true.xc,
                                                                true.cam_height)
    assert rig.dist_coeffs[0] == pytest.approx(np.mean([calib.left.dist_coeffs[0],
                                                        calib.right.dist_coeffs[0]]))
    # A rig.json that cannot be written leaves neither file (nor a temporary one) behind.
    blocked = tmp_path / "blocked"
    (blocked / "rig.json").mkdir(parents=True)
    with pytest.raises(OSError):
        rc.write_outputs(calib, blocked)
    assert [p.name for p in blocked.iterdir()] == ["rig.json"]
    # save/load is exact, and carries the mounting.
    rig.save(tmp_path / "again.json")
    assert StereoRig.load(tmp_path / "again.json") == rig


def test_load_errors(tmp_path):
    rig = StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1)
    missing = tmp_path / "nope" / "rig.json"
    with pytest.raises(ValueError, match=str(missing).replace("\\", "\\\\")):
        StereoRig.load(missing)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json.*not valid JSON"):
        StereoRig.load(bad)
    data = rig.to_calibration()
    for path, field in ((("left", "camera_matrix"), "camera_matrix"), (("baseline_m",), None),
                        (("xc",), None), (("width",), None)):
        d = json.loads(json.dumps(data))
        parent = d
        for key in path[:-1]:
            parent = parent[key]
        del parent[path[-1]]
        p = tmp_path / "missing.json"
        p.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=f"missing field '{path[-1]}'"):
            StereoRig.load(p)
    d = json.loads(json.dumps(data))
    d["right"]["dist_coeffs"] = [0.1, 0.2]
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="right.dist_coeffs"):
        StereoRig.load(p)
    rig.save(p)
    with pytest.raises(ValueError, match="calibrated for 320x240 images, but the camera's "
                                         "are 640x480"):
        StereoRig.load(p, width=640, height=480)


# --------------------------------------------------------------------------- folders, CLI
def test_folder_of_pairs_and_command(session, tmp_path):
    folder = tmp_path / "pairs"
    rc.save_pairs(session.pairs[:6], folder)
    assert sorted(p.name for p in folder.iterdir())[:2] == ["left_000.png", "left_001.png"]
    loaded = rc.load_pairs(folder)
    assert all(np.array_equal(a, b) for pa, pb in zip(loaded, session.pairs) for a, b in
               zip(pa, pb))
    out = tmp_path / "out"
    assert cli.main(["--images", str(folder), "--out", str(out), "--quiet"]) == 0
    data = json.loads((out / "rig.json").read_text())
    assert data["views_used"] == 6 and (out / "calibration.png").is_file()
    # A left image without its right, a missing folder: an error and nothing written.
    (folder / "right_005.png").unlink()
    bad_out = tmp_path / "bad_out"
    assert cli.main(["--images", str(folder), "--out", str(bad_out), "--quiet"]) == 2
    assert cli.main(["--images", str(tmp_path / "none"), "--out", str(bad_out)]) == 2
    assert not bad_out.exists()
    with pytest.raises(ValueError, match=r"without their pair.*\[5\]"):
        rc.pair_files(folder)


def test_command_renders_and_calibrates(tmp_path):
    out = tmp_path / "out"
    assert cli.main(["--camera", "robot_qvga", "--views", "6", "--seed", "1", "--out", str(out),
                     "--save-images", "--quiet"]) == 0
    data = json.loads((out / "rig.json").read_text())
    assert data["source"] == {"camera": "robot_qvga", "views": 6, "seed": 1,
                              "hand_speed_mps": 0.0}
    assert set(data["errors_vs_true_rig"]) == {"focal_rel", "principal_px", "k1",
                                               "baseline_rel", "stereo_rms_px"}
    assert len(rc.pair_files(out / "images")) == 6
    assert cli.main(["--camera", "nope", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert not (tmp_path / "x").exists()


def test_script_help():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate_camera.py"),
                          "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for option in ("--camera", "--views", "--seed", "--out", "--images"):
        assert option in out.stdout


# --------------------------------------------------------------------------- the robot
@pytest.fixture(scope="module")
def rig_json(calib, tmp_path_factory):
    return calib.save(tmp_path_factory.mktemp("calib") / "rig.json")


def test_env_localizes_with_the_estimated_rig(session, rig_json):
    import gymnasium as gym

    from sim.env import EnvConfig
    env = gym.make("sim:StereoSoccer-v0", calibration=str(rig_json), sensor="synthetic",
                   obs_mode="features")
    try:
        inner = env.unwrapped
        est = StereoRig.load(rig_json, xc=session.rig.xc, cam_height=session.rig.cam_height,
                             min_disparity=session.rig.min_disparity)
        assert inner.rig == est and inner.rig != session.rig
        assert inner.true_rig == session.rig
        assert inner.sensor.rig == session.rig  # the camera that observes stays the true one
        assert inner.pipeline.rig == est
        _, info = env.reset(seed=0)
        assert info["estimate_method"] in ("single", "two", "none")
    finally:
        env.close()
    rendered = gym.make("sim:StereoSoccer-v0", calibration=rig_json)
    try:
        assert rendered.unwrapped.sensor.rig == est
        rendered.reset(seed=0, options={"pose": [0.0, 0.0, 0.0], "pan": 0.0})
        assert rendered.unwrapped.sensor._detect is not None
    finally:
        rendered.close()
    assert EnvConfig().calibration is None


def test_env_calibration_errors(tmp_path):
    from sim.env import EnvConfig
    missing = tmp_path / "rig.json"
    with pytest.raises(ValueError, match="does not exist"):
        EnvConfig(calibration=missing)
    StereoRig.from_fovy(45.0, 0.03, 0.03, 0.1, width=640, height=480).save(missing)
    with pytest.raises(ValueError, match="640x480 images, but the camera's are 320x240"):
        EnvConfig(calibration=missing)
    with pytest.raises(ValueError, match="calibration must be None or the path"):
        EnvConfig(calibration=3)


def test_experiment_estimates_with_the_estimated_rig(session, rig_json):
    from sim.experiment import ExperimentConfig, run_experiment, validate
    from sim.experiment.report import report_markdown

    kw = dict(modes=("synthetic",), trials_scale=0.1, n_steps=6, seed_study=0, active=False)
    cfg = ExperimentConfig(calibration=rig_json, **kw)
    assert cfg.calibration == str(rig_json)
    assert cfg.estimator_rig() == session.rig.with_calibration(rig_json)
    assert ExperimentConfig(**kw).estimator_rig() == session.rig
    est, _ = run_experiment(cfg, progress=False, propagation=False)
    true, _ = run_experiment(ExperimentConfig(**kw), progress=False, propagation=False)
    assert est["config"]["calibration"] == str(rig_json)
    validate(json.loads(json.dumps(est)))
    a, b = (s["runs"]["synthetic/single"]["all"] for s in (est, true))
    assert a["steps"] == b["steps"] and a["rmse"] != b["rmse"]  # same views, other estimates
    assert f"rig calibrated in `{rig_json}`" in report_markdown(est, {})
    est["true_rig_runs"] = true["runs"]  # what reproduce --calibration adds
    validate(json.loads(json.dumps(est)))
    page = report_markdown(est, {})
    assert "## Estimated rig beside the true rig" in page
    for label in ("true", "estimated"):
        assert f"| synthetic/single | {label} | 24 / 24 |" in page
    with pytest.raises(ValueError, match="does not exist"):
        ExperimentConfig(calibration=str(rig_json) + ".missing", **kw)


def test_committed_40_view_calibrations_meet_the_targets():
    """docs/calibration/*/rig.json (the runs docs/calibration.md reports) load for the scene's
    camera and meet the 40-view targets against the true rig."""
    from sim.config import SceneConfig
    true = SceneConfig().make_rig()
    for cam in ("robot_qvga", "webcam_jpeg"):
        path = ROOT / "docs" / "calibration" / cam / "rig.json"
        data = json.loads(path.read_text())
        assert data["source"] == {"camera": cam, "views": 40, "seed": 0, "hand_speed_mps": 0.0}
        e = data["errors_vs_true_rig"]
        assert e["focal_rel"] <= 0.003 and e["principal_px"] <= 0.5 and e["k1"] <= 0.01
        assert e["baseline_rel"] <= 0.01 and e["stereo_rms_px"] <= 0.25
        rig = true.with_calibration(path)
        assert rig.f == pytest.approx(true.f, rel=0.003)
        assert rig.baseline == pytest.approx(true.baseline, rel=0.01)
