"""Plan Path: success with the tool point low inside the goal disc, failure on any wall touch."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.expert import GRIPPER_CLOSED
from anyview.sim.tasks.common import BASE_IN_WORLD
from anyview.sim.tasks.plan_path import GAP_HALF, MIN_GAP_SHIFT, PATH_Z, SEGMENTS


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("plan_path", image_size=32, images=False)
    yield e
    e.close()


def move_wall(env, name, pos_base):
    env.scene.model.body_pos[env.scene.model.body(name).id] = np.add(pos_base, BASE_IN_WORLD)
    env.scene.forward()


def test_start_is_neither_success_nor_failure(env):
    env.reset(0)
    assert not env.task.success(env.scene)
    assert not env.task.failure(env.scene)


def test_gaps_never_line_up(env):
    for seed in range(20):
        env.reset(seed)
        g = env.task.gaps
        assert abs(g[0] - g[1]) >= MIN_GAP_SHIFT
        kp = env.task.key_points(env.scene)
        near, far = kp["wall_0near"].position, kp["wall_0far"].position
        assert np.isclose((near[0] + far[0]) / 2, g[0], atol=1e-6)
        assert far[0] - near[0] > 2 * GAP_HALF


def test_tool_point_low_in_the_goal_succeeds(env):
    obs, _ = env.reset(1)
    t = env.task
    for i, name in enumerate(SEGMENTS):  # out of the way, far off the table
        move_wall(env, name, (-2.0 - i, 2.0, 0.0))
    home = obs["state"][:3].astype(np.float64)
    t.goal = np.array([home[0], home[1], t.goal[2]])
    assert not t.success(env.scene)  # above the disc, but too high
    target = np.concatenate([[home[0], home[1], PATH_Z], obs["state"][3:7], GRIPPER_CLOSED])
    for _ in range(30):
        env.simulate(target)
    assert t.success(env.scene)
    t.goal = t.goal + [0.1, 0.0, 0.0]
    assert not t.success(env.scene)


def test_touching_a_wall_fails(env):
    env.reset(2)
    t = env.task
    p = env.scene.eef_pose()[:3, 3]
    move_wall(env, SEGMENTS[0], p)  # a wall through the fingers
    assert t.failure(env.scene)
    assert not t.success(env.scene)
