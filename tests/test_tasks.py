"""Every registered task: its expert succeeds, doing nothing fails, and the default view space
keeps the gripper and all task objects in the picture."""

import framing  # benchmarks/framing.py (on the path through pyproject): the expert's key-point tracks and the in-frame check
import numpy as np
import pytest

from anyview import geometry as geo
from anyview.sim.env import FreeViewEnv, episode_camera
from anyview.sim.tasks import TASKS, make_task, task_names


@pytest.fixture(scope="module", params=task_names())
def env(request):
    e = FreeViewEnv(request.param, image_size=96, images=False)
    yield e
    e.close()


def run(env, seed, policy):
    """The last step's info, with "reached": each subgoal, held at any step."""
    obs, info = env.reset(seed)
    done, reached = False, {}
    while not done:
        obs, _, term, trunc, info = env.step(policy(obs))
        done = term or trunc
        for name, held in info["subgoals"].items():
            reached[name] = reached.get(name, False) or held
    return {**info, "reached": reached}


def test_expert_succeeds(env):
    for seed in (0, 1):
        info = run(env, seed, lambda obs: env.expert.act(obs))
        assert info["success"], f"{env.task.name}: expert failed on seed {seed} after {info['t']} steps"
        assert all(info["reached"].values()), (env.task.name, info["reached"])  # a success passes every milestone


def test_doing_nothing_fails(env):
    obs, _ = env.reset(7)
    hold = obs["state"].astype(np.float64)
    info = run(env, 7, lambda obs: hold)
    assert not info["success"]
    assert not any(info["reached"].values()), (env.task.name, info["reached"])  # and reaches none


def test_default_view_space_frames_the_task(env):
    seeds = range(1000, 1040)
    inside = []
    for seed in seeds:
        obs, _ = env.reset(seed)
        pts = np.array([kp.position for kp in env.task.key_points(env.scene).values()])
        uv, z = geo.project_base_points(pts, obs["extrinsics"], obs["intrinsics"])
        w, h = env.width, env.height
        inside.append(bool(np.all((z > 0) & (uv[:, 0] >= 1) & (uv[:, 0] <= w - 2) & (uv[:, 1] >= 1) & (uv[:, 1] <= h - 2))))
    assert np.mean(inside) >= 0.95, f"{env.task.name}: all key points in frame for only {np.mean(inside):.0%} of views"


def test_wide_view_space_frames_the_task_over_a_whole_expert_episode(env):
    # The key points do not depend on the camera, so one expert episode (seed 0) is projected
    # through 200 `wide` cameras (those seeds 1000-1199 draw), at every step, at the policy's 64 px
    # (benchmarks/framing.py pairs 40 episodes with their own 40 cameras: a coarser estimate).
    track, _ = framing.keypoint_track(env, 0)
    vs = env.task.spaces()["wide"]
    inside = [framing.in_frame(track, episode_camera(vs, seed, 64, 64))[0] for seed in range(1000, 1200)]
    assert np.mean(inside) >= 0.95, f"{env.task.name}: the expert in frame for only {np.mean(inside):.0%} of wide cameras"


def test_every_task_has_default_and_paper_view_spaces():
    for name in task_names():
        spaces = make_task(name).view_spaces()
        assert "default" in spaces and "paper" in spaces, name
        for vs in spaces.values():
            vs.validate(TASKS[name].workspace)
    for name in ("pick_cube", "classify_fruits"):
        if name in TASKS:
            assert {"y0.5", "y1", "y2"} <= set(make_task(name).view_spaces())


def test_same_seed_same_episode_after_another(env):
    def states(seed, steps):
        obs, _ = env.reset(seed)
        out = [obs["state"]]
        for _ in range(steps):
            obs, *_ = env.step(env.expert.act(obs))
            out.append(obs["state"])
        return np.array(out), obs["calib"]

    first, calib = states(3, 12)
    states(4, 6)
    again, calib2 = states(3, 12)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(calib, calib2)
