"""Markerless self-calibration (issue 34): the robot's posed meshes registered to depth frames.

One rendered pick_cube episode (64 px) serves every test: the fit from nothing recovers its camera
within the issue's targets, a perturbed start comes back, a frame without the robot and a store
without joint positions are refused in one line."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from anyview import geometry as geo
from anyview.data.generate import record_episode
from anyview.data.store import StoreWriter, open_store
from anyview.markerless import Frame, MarkerlessError, RobotMesh, fit, select_frames
from anyview.sim.camera import Camera
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS

TASK = "pick_cube"
BOX = TASKS[TASK].workspace
POINTS = np.vstack([BOX.corners(), BOX.center])
SEED = 7


@pytest.fixture(scope="module")
def sim():
    env = FreeViewEnv(TASK, image_size=64)
    ep = record_episode(env, SEED)
    robot = RobotMesh.from_scene(env.scene)  # the model the renderer drew, our own MjData
    yield env, ep, robot
    env.close()


def frames_of(ep, k: int = 4) -> list[Frame]:
    return [Frame(ep["depth"][i], ep["joints"][i], i) for i in select_frames(len(ep["depth"]), k)]


def errors(est: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return 1000 * geo.task_space_error(est, truth, POINTS), geo.rotation_angle_deg(est, truth)


def test_joint_positions_pose_the_robot_as_the_simulator_does(sim):
    env, ep, robot = sim
    obs, _ = env.reset(SEED)
    np.testing.assert_array_equal(obs["joints"], env.scene.joint_positions().astype(np.float32))
    assert obs["joints"].shape == (9,) and ep["joints"].shape == (len(ep["state"]), 9)
    np.testing.assert_allclose(ep["joints"][:, 7:], ep["state"][:, 7:], atol=1e-7)  # fingers = the state's
    # Forward kinematics from the joints alone puts the hand's samples where the simulation has the hand.
    pts, normals = robot.pose(obs["joints"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    hand = robot.geoms.tolist().index(env.scene.model.geom("gripper0_right_hand_visual").id)
    sel = robot.owner == hand
    g = env.scene.data.geom("gripper0_right_hand_visual")
    world = geo.transform_points(geo.make_pose(g.xmat.reshape(3, 3), g.xpos), robot.local_points[sel])
    np.testing.assert_allclose(pts[sel], geo.transform_points(env.scene.base_from_world, world), atol=1e-5)


def test_the_fit_recovers_the_camera_from_nothing(sim):
    _, ep, robot = sim
    truth = ep["extrinsics"].astype(np.float64)
    r = fit(frames_of(ep), ep["intrinsics"], robot)
    mm, deg = errors(r.extrinsics, truth)
    assert mm <= 5.0 and deg <= 0.5, (mm, deg)
    assert r.start == "coarse search" and r.frames == 4 and len(r.calib) == 7 and r.calib[3] >= 0
    assert 0 < r.residual_mm < 3 and r.inlier_fraction > 0.6 and min(r.per_frame_points) >= 30
    assert r.cpu_s < 10


def test_a_perturbed_start_converges_back(sim):
    _, ep, robot = sim
    truth = ep["extrinsics"].astype(np.float64)
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    start = geo.se3_exp(np.concatenate([axis * np.radians(3.0), [0.03, -0.02, 0.02]])) @ truth
    assert errors(start, truth)[0] > 20
    r = fit(frames_of(ep, 3), ep["intrinsics"], robot, start=start)
    mm, deg = errors(r.extrinsics, truth)
    assert r.start == "given" and mm <= 5.0 and deg <= 0.5, (mm, deg)


def test_a_frame_without_the_robot_is_refused(sim):
    _, ep, robot = sim
    frames = frames_of(ep, 3)
    blind = Frame(np.zeros_like(frames[1].depth), frames[1].joints, frames[1].index)  # no depth reading at all
    with pytest.raises(MarkerlessError, match=rf"^frame {blind.index}: the robot is not in view \(only 0 depth points") as e:
        fit([frames[0], blind, frames[2]], ep["intrinsics"], robot, start=ep["extrinsics"])
    assert "\n" not in str(e.value)



def test_a_camera_looking_away_from_the_robot_is_refused(sim):
    env, _, robot = sim
    # In front of the robot, looking further away from it (at the far end of the table and beyond).
    cam = Camera(position=np.array([1.2, 0.0, 0.45]), target=np.array([2.4, 0.0, 0.0]), fovy=45.0, width=64, height=64)
    obs, _ = env.reset(SEED, camera=cam)
    frame = Frame(obs["depth"], obs["joints"], 0)
    with pytest.raises(MarkerlessError, match="^frame 0: the robot is not in view"):
        fit([frame], obs["intrinsics"], robot, start=cam.extrinsics)
    with pytest.raises(MarkerlessError):  # and the coarse search finds no pose that shows it either
        fit([frame], obs["intrinsics"], robot)


def _store(path, ep, joints: bool):
    attrs = {"task": TASK, "fps": 10, "image_size": [64, 64], "view_space": "default"}
    w = StoreWriter.create(path, attrs, joints_dim=9 if joints else None)
    w.append({k: v for k, v in ep.items() if k in ("rgb", "depth", "state", "action", "calib", "extrinsics", "intrinsics",
                                                  "seed", "success") or (joints and k == "joints")})  # fmt: skip
    return path


def test_the_command_writes_calibrations_and_a_picture(sim, tmp_path, capsys):
    from anyview.cli import main

    _, ep, _ = sim
    store = _store(tmp_path / "s.zarr", ep, joints=True)
    assert open_store(store)["data/joints"].shape == (len(ep["state"]), 9)
    out = tmp_path / "cal" / "out.json"
    assert main(["calibrate", "--markerless", "--dataset", str(store), "--out", str(out), "--frames", "3"]) == 0
    res = json.loads(out.read_text())
    row = res["episodes"][0]
    assert set(row) >= {"episode", "calib", "residual_mm", "frames", "wall_s", "inlier_fraction"}
    assert row["episode"] == 0 and row["frames"] == 3 and len(row["calib"]) == 7
    mm, deg = errors(geo.calib_to_pose(row["calib"]), ep["extrinsics"])
    assert mm <= 5.0 and deg <= 0.5
    assert out.with_suffix(".png").stat().st_size > 1000
    assert "calibrated 1 episodes" in capsys.readouterr().out


def test_a_store_without_joint_positions_is_named_in_one_line(sim, tmp_path, capsys):
    import zarr

    from anyview.cli import main

    _, ep, _ = sim
    store = _store(tmp_path / "old.zarr", ep, joints=False)
    zarr.open_group(str(store), mode="r+").attrs["schema_version"] = 1  # as stores were before data/joints
    assert open_store(store)["data/state"].shape[0] == len(ep["state"])  # it still opens for everything else
    out = tmp_path / "out.json"
    assert main(["calibrate", "--markerless", "--dataset", str(store), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no data/joints" in err[0] and "schema version 1" in err[0], err
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_without_the_registration_library_one_line_says_how_to_get_it(monkeypatch, sim):
    _, ep, robot = sim
    monkeypatch.setitem(sys.modules, "small_gicp", None)  # import small_gicp now raises ImportError
    with pytest.raises(MarkerlessError, match="needs the registration library small_gicp: pip install small_gicp"):
        fit(frames_of(ep, 2), ep["intrinsics"], robot)


def test_eval_calib_self_without_the_registration_library_stops_before_writing(monkeypatch, tmp_path):
    from anyview.evaluation import EvalConfig, evaluate

    monkeypatch.setitem(sys.modules, "small_gicp", None)
    with pytest.raises(MarkerlessError, match="pip install small_gicp"):
        evaluate(EvalConfig(checkpoint="expert", task=TASK, episodes=1, workers=1, calib="self"), tmp_path / "ev")
    assert not (tmp_path / "ev").exists()


def test_eval_calib_self_tells_the_policy_the_markerless_estimate(tmp_path):
    from anyview.evaluation import EvalConfig, evaluate

    cfg = EvalConfig(checkpoint="expert", task=TASK, episodes=1, workers=1, calib="self", self_frames=3)
    info = evaluate(cfg, tmp_path / "ev", progress=False)
    assert info["calib_source"] == "self" and info["self_frames"] == 3
    row = info["per_episode"][0]
    assert row["calib_self"]["frames"] == 3 and len(row["calib_self"]["calib"]) == 7
    last = row["calib_estimate_error"]["last"]
    # The first frames of an episode, before the arm has moved much, pin the camera less well.
    assert last["frames"] >= 2 and last["centre_mm"] < 20 and last["rot_deg"] < 1.5, last
    assert row["success"]  # the expert ignores the calibration: the loop itself still works


def test_the_calibration_routine_pins_the_camera_and_leaves_the_episode_as_it_was(sim):
    from anyview.sim.calibration_routine import routine_frames

    env, ep, robot = sim
    obs, _ = env.reset(SEED)
    data = env.scene.data
    before = [data.qpos.copy(), data.qvel.copy(), data.act.copy(), data.qacc_warmstart.copy(), data.time]
    shown = routine_frames(env, 5)
    after = [data.qpos, data.qvel, data.act, data.qacc_warmstart, data.time]
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)  # the episode's own state was never written
    assert len(shown) == 5
    tools = np.array([f.tool for f in shown])
    assert np.all(np.linalg.norm(tools[:, None] - tools[None], axis=-1)[np.triu_indices(5, 1)] > 0.05)
    for f in shown:  # the arm moved, the fingers did not; each frame sees something else
        assert f.depth.shape == (64, 64) and not np.array_equal(f.depth, obs["depth"])
        assert np.abs(f.joints[:7] - obs["joints"][:7]).max() > 0.1
        np.testing.assert_allclose(f.joints[7:], obs["joints"][7:], atol=1e-6)
    r = fit([Frame(f.depth, f.joints, i) for i, f in enumerate(shown)], obs["intrinsics"], robot)
    mm, deg = errors(r.extrinsics, obs["extrinsics"].astype(np.float64))
    assert mm <= 5.0 and deg <= 0.5, (mm, deg)
    # The episode after the routine is the episode without it, bit for bit.
    step = np.asarray(ep["action"][0], np.float64)
    with_routine = env.step(step)[0]
    env.reset(SEED)
    without = env.step(step)[0]
    for k in ("state", "joints", "depth", "rgb"):
        np.testing.assert_array_equal(with_routine[k], without[k])


def test_the_routine_stays_inside_each_workspace_and_in_front_of_the_drawer():
    from anyview.sim.calibration_routine import MAX_POSES, routine_box, routine_targets
    from anyview.sim.tasks import TASKS, task_names
    from anyview.sim.tasks.common import TABLE_TOP_Z
    from anyview.sim.tasks.pull_drawer import FRONT_X, HANDLE_OFF, PullDrawer

    def tools(name):
        return np.array([p for p, _ in routine_targets(routine_box(TASKS[name]), MAX_POSES, TABLE_TOP_Z)])

    for name in task_names():
        ws = TASKS[name].workspace
        pos = tools(name)[:, :2]
        assert np.all(pos >= np.asarray(ws.lo)[:2]) and np.all(pos <= np.asarray(ws.hi)[:2]), (name, pos)
    # pull_drawer's poses stand in front of its handle, wherever its placement puts the cabinet
    # (and 3 cm for the hand's width), where the cabinet hides none of the arm from the side cameras.
    front = FRONT_X + min(PullDrawer.place_x) - HANDLE_OFF - 0.03
    assert tools("pull_drawer")[:, 0].max() < front, tools("pull_drawer")


def test_eval_calib_self_from_a_routine_tells_the_policy_that_fit(tmp_path):
    from anyview.evaluation import EvalConfig, evaluate

    cfg = EvalConfig(checkpoint="expert", task=TASK, episodes=1, workers=1, calib="self", self_routine=5)
    info = evaluate(cfg, tmp_path / "ev", progress=False)
    assert info["calib_source"] == "self" and info["self_routine"] == 5
    row = info["per_episode"][0]
    assert row["calib_self"]["from_routine"] and row["calib_self"]["routine_poses"] == 5
    first = row["calib_estimate_error"]["first"]
    assert first["routine"] and first["frames"] == 0 and first["centre_mm"] < 10 and first["rot_deg"] < 0.5, first
    assert row["calib_estimate_error"]["last"] == first  # the episode's own frames were not refitted
    assert row["success"]


def test_eval_calib_self_refuses_what_would_replace_the_estimate(tmp_path):
    from anyview.errors import BadConfigError
    from anyview.evaluation import EvalConfig, evaluate

    for kw in ({"calib_noise": 0.05}, {"self_frames": 0}, {"self_routine": 6}):
        with pytest.raises(BadConfigError, match="--calib self|--self-frames|--self-routine"):
            evaluate(EvalConfig(checkpoint="expert", task=TASK, episodes=1, workers=1, calib="self", **kw), tmp_path / "ev")
    with pytest.raises(BadConfigError, match="--self-routine belongs to --calib self"):
        evaluate(EvalConfig(checkpoint="expert", task=TASK, episodes=1, workers=1, self_routine=3), tmp_path / "ev")
    assert not (tmp_path / "ev").exists()
