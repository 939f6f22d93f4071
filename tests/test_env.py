"""FreeViewEnv: observations in SPEC §3 conventions, a camera that is where it says it is,
absolute OSC actions, and episodes fixed bit for bit by their seed."""

import mujoco
import numpy as np
import pytest

from anyview import geometry as geo
from anyview.errors import BadConfigError, UnknownNameError
from anyview.sim.camera import Box, ViewSpace
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.lift_cube import TABLE_TOP_Z


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("lift_cube", image_size=96)
    yield e
    e.close()


@pytest.fixture(scope="module")
def paper_env():
    e = FreeViewEnv("lift_cube", image_size=96, view_space="paper")
    yield e
    e.close()


def hold_action(obs, fingers=None):
    a = obs["state"].astype(np.float64).copy()
    if fingers is not None:
        a[7:9] = fingers
    return a


def test_observation_layout(env):
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (96, 96, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (96, 96) and obs["depth"].dtype == np.uint16
    assert obs["state"].shape == (9,) and obs["state"].dtype == np.float32
    assert obs["intrinsics"].shape == (4,) and obs["extrinsics"].shape == (4, 4) and obs["calib"].shape == (7,)
    assert np.linalg.norm(obs["state"][3:7]) == pytest.approx(1.0, abs=1e-5)
    assert obs["calib"][3] >= 0
    np.testing.assert_allclose(geo.calib_to_pose(obs["calib"]), obs["extrinsics"], atol=1e-5)
    # the camera stands where its view space says, in the robot base frame
    cam_pos = geo.pose_inv(obs["extrinsics"].astype(np.float64))[:3, 3]
    assert env.view_space.boxes[0].contains(cam_pos + 1e-6) or env.view_space.boxes[0].contains(cam_pos - 1e-6)
    # the state's tool point is the gripper's grip site, its fingers the finger joints
    np.testing.assert_allclose(obs["state"][:3], env.scene.eef_pose()[:3, 3], atol=1e-6)
    np.testing.assert_allclose(obs["state"][7:], env.scene.finger_qpos(), atol=1e-6)
    # the joint positions: the arm's 7 angles, then the same two finger joints (SPEC §4 data/joints)
    assert obs["joints"].shape == (9,) and obs["joints"].dtype == np.float32
    np.testing.assert_allclose(obs["joints"][7:], obs["state"][7:], atol=1e-7)
    assert (obs["depth"] > 0).mean() > 0.9  # the floor and walls are there; few empty pixels


def close_gripper(env, obs, steps=6):
    for _ in range(steps):
        obs, *_ = env.step(hold_action(obs, fingers=[0.0, 0.0]))
    return obs


def ray_z_depth(e, ext, intr, u, v):
    """Geom and z-depth that MuJoCo's ray caster finds through pixel (u, v): an independent
    check of the renderer, the intrinsics and the extrinsics together."""
    base_from_cam = geo.pose_inv(ext)
    d_cam = geo.backproject(np.array([u, v], float), 1.0, intr)
    d_cam = d_cam / np.linalg.norm(d_cam)
    w = e.scene.world_from_base @ base_from_cam
    geomid = np.array([-1], dtype=np.int32)
    groups = np.array([0, 1, 1, 0, 0, 0], dtype=np.uint8)
    dist = mujoco.mj_ray(e.scene.model, e.scene.data, w[:3, 3], w[:3, :3] @ d_cam, groups, 1, -1, geomid)
    return int(geomid[0]), dist * d_cam[2]


@pytest.mark.parametrize("which", ["default", "paper"])
def test_projected_points_land_on_their_objects(env, paper_env, which):
    """Object centres and the tool point, projected with the recorded calibration, fall on
    that object's pixels in MuJoCo's segmentation, and the recorded depth there agrees with
    the depth MuJoCo's ray caster finds through that pixel."""
    e = env if which == "default" else paper_env
    landed = total = 0
    for seed in range(6):
        obs, _ = e.reset(seed=100 + seed)
        obs = close_gripper(e, obs)  # closed fingers meet at the tool point
        seg = e.segmentation()
        intr = obs["intrinsics"].astype(np.float64)
        ext = obs["extrinsics"].astype(np.float64)
        depth_m = geo.depth_from_mm(obs["depth"])
        for name, kp in e.task.key_points(e.scene).items():
            geoms = set().union(*(e.scene.geom_ids_of_body(b) for b in kp.bodies))
            uv, z = geo.project_base_points(kp.position, ext, intr)
            u, v = np.rint(uv).astype(int)
            assert 0 <= u < 96 and 0 <= v < 96, f"{name} projects outside the image for seed {100 + seed}"
            total += 1
            hit, ray_z = ray_z_depth(e, ext, intr, u, v)
            assert seg[v, u] == hit, f"{name}: segmentation shows geom {seg[v, u]}, the ray hits {hit}"
            assert abs(depth_m[v, u] - ray_z) < 0.02, f"{name}: depth {depth_m[v, u]:.3f} vs ray {ray_z:.3f}"
            if hit in geoms:
                landed += 1
                assert abs(depth_m[v, u] - z) < 0.04, f"{name}: surface {depth_m[v, u]:.3f} far from centre {z:.3f}"
            else:  # only an occluder in front may hide it, never a miss behind it
                assert depth_m[v, u] < z - 0.01, f"{name} missed its pixels (seed {100 + seed})"
        # the cube's pixels are centred on its projected centre
        cube = e.task.key_points(e.scene)["cube"]
        mask = np.isin(seg, list(e.scene.geom_ids_of_body(cube.bodies[0])))
        vs, us = np.nonzero(mask)
        if mask.sum() >= 4:
            uv, _ = geo.project_base_points(cube.position, ext, intr)
            np.testing.assert_allclose([us.mean(), vs.mean()], uv, atol=1.5)
    assert landed >= 0.8 * total


def test_rgb_depth_match_mujoco_renderer(env):
    """Our single-pass renderer against mujoco.Renderer (its own flip and depth formula)."""
    obs, _ = env.reset(seed=5)
    r = mujoco.Renderer(env.scene.model, 96, 96)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [0, 1, 1, 0, 0, 0]
    opt.sitegroup[:] = 0
    r.update_scene(env.scene.data, camera=env.scene.camera_id, scene_option=opt)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    rgb = r.render()
    assert np.mean(rgb.astype(int) == obs["rgb"].astype(int)) > 0.99
    r.enable_depth_rendering()
    r.update_scene(env.scene.data, camera=env.scene.camera_id, scene_option=opt)
    depth = r.render()
    r.close()
    ok = obs["depth"] > 0
    np.testing.assert_allclose(obs["depth"][ok] / 1000.0, depth[ok], atol=6e-4)
    # the top row of the image is above the table: further away than the bottom row
    assert np.median(depth[0]) > np.median(depth[-1])


def test_renderers_sharing_the_threads_gl_context_draw_the_same_pixels(env):
    """Renderers share one EGL context per thread (a new context costs llvmpipe ~0.5 s): the same
    colour, depth and segmentation as a renderer with a context of its own, drawn interleaved with
    a renderer of another task and another size on the shared context."""
    from anyview.sim.render import RenderSettings, RgbdRenderer

    env.reset(seed=4)
    other = FreeViewEnv("insert_stick", image_size=40, images=False)
    other.reset(seed=1)
    own = RgbdRenderer(env.scene.model, 96, 96, share_context=False)
    shared = [RgbdRenderer(env.scene.model, 96, 96), RgbdRenderer(other.scene.model, 40, 40, RenderSettings(msaa_samples=4))]
    assert shared[0]._gl is shared[1]._gl and own._gl is not shared[0]._gl
    cam = env.scene.camera_id
    try:
        want = (*own.render(env.scene.data, cam), own.render_segmentation(env.scene.data, cam))
        for _ in range(2):
            shared[1].render(other.scene.data, other.scene.camera_id)
            got = (*shared[0].render(env.scene.data, cam), shared[0].render_segmentation(env.scene.data, cam))
            for a, b in zip(want, got):
                np.testing.assert_array_equal(a, b)
        shared[1].close()  # a user gone: the context stays, for the others and the next one
        np.testing.assert_array_equal(shared[0].render(env.scene.data, cam)[0], want[0])
        shared[1] = RgbdRenderer(other.scene.model, 40, 40)
        assert shared[1]._gl is shared[0]._gl
    finally:
        for r in (own, *shared):
            r.close()
        other.close()


def test_table_top_back_projects_to_its_height(env):
    obs, _ = env.reset(seed=11)
    seg = env.segmentation()
    top = env.scene.model.geom("table_visual").id
    pts, valid = geo.depth_to_points(geo.depth_from_mm(obs["depth"]), obs["intrinsics"], obs["extrinsics"])
    on_top = (seg.reshape(-1) == top) & valid
    assert on_top.sum() > 500
    np.testing.assert_allclose(np.median(pts[on_top, 2]), TABLE_TOP_Z, atol=0.003)
    assert np.percentile(np.abs(pts[on_top, 2] - TABLE_TOP_Z), 95) < 0.01


def test_absolute_osc_action_convention(env):
    obs, _ = env.reset(seed=2)
    start = obs["state"].astype(np.float64)
    for _ in range(10):  # commanding the current pose holds it
        obs, *_ = env.step(start)
    assert np.linalg.norm(obs["state"][:3] - start[:3]) < 0.01
    goal = start.copy()
    goal[:3] += [0.06, -0.05, -0.04]
    for _ in range(20):
        obs, *_ = env.step(goal)
    assert np.linalg.norm(obs["state"][:3] - goal[:3]) < 0.015
    # orientation kept: angle between quaternions below ~3 deg
    assert abs(np.dot(obs["state"][3:7], goal[3:7])) > np.cos(np.deg2rad(3) / 2)
    # fingers follow their targets
    for _ in range(8):
        obs, *_ = env.step(np.concatenate([goal[:7], [0.01, -0.01]]))
    np.testing.assert_allclose(obs["state"][7:], [0.01, -0.01], atol=0.003)


def run_episode(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    frames = [obs]
    for _ in range(steps):
        obs, *_ = env.step(env.expert.act(obs))
        frames.append(obs)
    return frames


def assert_same(a, b):
    for fa, fb in zip(a, b, strict=True):
        for k in fa:
            assert np.array_equal(fa[k], fb[k]), k


def test_same_seed_same_episode_bit_for_bit(env):
    first = run_episode(env, 3, 8)
    run_episode(env, 4, 5)  # another episode in between leaves nothing behind
    assert_same(first, run_episode(env, 3, 8))
    fresh = FreeViewEnv("lift_cube", image_size=96)
    try:
        assert_same(first, run_episode(fresh, 3, 8))
    finally:
        fresh.close()
    other = run_episode(env, 5, 0)[0]
    assert not np.array_equal(other["calib"], first[0]["calib"])


def test_view_space_changes_camera_not_objects(env, paper_env):
    a, _ = env.reset(seed=9)
    cube_a = env.task.key_points(env.scene)["cube"].position
    b, _ = paper_env.reset(seed=9)
    cube_b = paper_env.task.key_points(paper_env.scene)["cube"].position
    np.testing.assert_allclose(cube_a, cube_b, atol=1e-9)
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.allclose(a["calib"], b["calib"])


def test_expert_lifts_the_cube(env):
    for seed in (0, 1, 2):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(env.expert.act(obs))
            done = terminated or truncated
        assert info["success"], f"expert failed on seed {seed}"


def test_do_nothing_fails(env):
    obs, _ = env.reset(seed=0)
    hold = hold_action(obs)
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(hold)
        assert not terminated
    assert not info["success"] and info["t"] == env.max_steps


def test_bad_actions_are_rejected(env):
    env.reset(seed=0)
    with pytest.raises(BadConfigError, match="shape"):
        env.step(np.zeros(7))
    bad = np.zeros(9)
    bad[2] = np.nan
    with pytest.raises(BadConfigError, match="NaN"):
        env.step(bad)


def test_unknown_names():
    with pytest.raises(UnknownNameError, match="lift_cube"):
        FreeViewEnv("no_such_task")
    with pytest.raises(UnknownNameError, match="default, fixed, paper"):
        FreeViewEnv("lift_cube", view_space="nowhere")


def test_view_space_that_cannot_see_the_workspace_is_rejected():
    from anyview.sim.tasks.lift_cube import LiftCube

    ws = LiftCube.workspace
    away = ViewSpace("away", (Box((1.2, -0.5, 0.4), (1.6, 0.5, 0.8)),), target=(3.0, 3.0, 0.0))
    with pytest.raises(BadConfigError, match="behind the camera"):
        away.validate(ws)
    sideways = ViewSpace("sideways", (Box((1.2, -0.5, 0.4), (1.6, 0.5, 0.8)),), target=(0.5, 1.5, 0.0))
    with pytest.raises(BadConfigError, match="outside the image"):
        sideways.validate(ws)
    inside = ViewSpace("inside", (Box((0.4, -0.1, 0.0), (0.6, 0.1, 0.2)),), target=(0.5, 0.0, 0.0))
    with pytest.raises(BadConfigError, match="inside the task workspace"):
        inside.validate(ws)
    with pytest.raises(BadConfigError):
        FreeViewEnv("lift_cube", view_space=away)
    ok = LiftCube().view_spaces()
    for vs in ok.values():
        vs.validate(ws)


def test_a_renderer_made_in_another_thread_gets_that_threads_context(env):
    """An EGL context is current in one thread at a time: a renderer made in another thread
    draws on a context of that thread, and the same pixels."""
    import threading

    from anyview.sim.render import RgbdRenderer

    env.reset(seed=2)
    cam = env.scene.camera_id
    here = RgbdRenderer(env.scene.model, 96, 96)
    got = {}

    def draw():
        r = RgbdRenderer(env.scene.model, 96, 96)
        got["gl"], got["rgb"] = r._gl, r.render(env.scene.data, cam)[0]
        r.close()

    try:
        t = threading.Thread(target=draw)
        t.start()
        t.join()
        assert got["gl"] is not here._gl
        np.testing.assert_array_equal(got["rgb"], here.render(env.scene.data, cam)[0])
    finally:
        here.close()
