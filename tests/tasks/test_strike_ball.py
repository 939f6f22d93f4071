"""Strike Ball: success is the ball's centre down in the hole; a ball that has dropped off the
platform anywhere else is a failure."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.common import TABLE_TOP_Z
from anyview.sim.tasks.strike_ball import BALL_R, BALL_RHO, FLOOR_T, HOLE_C, HOLE_HALF, PLAT_HALF, PLATFORM_TOP


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("strike_ball", image_size=32, images=False)
    yield e
    e.close()


def place_ball(env, xy, z):
    env.scene.set_free_body(env.task.ball.joints[0], np.array([*xy, z]))
    env.scene.forward()


def test_start_is_neither_success_nor_failure(env):
    for seed in range(5):
        env.reset(seed)
        p = env.task.ball_pos(env.scene)
        assert BALL_RHO[0] - 1e-6 <= np.linalg.norm(p[:2] - HOLE_C) <= BALL_RHO[1] + 1e-6
        assert not env.task.success(env.scene)
        assert not env.task.failure(env.scene)


def test_ball_rests_where_it_starts(env):
    obs, _ = env.reset(3)
    p0 = env.task.ball_pos(env.scene)
    hold = obs["state"].astype(np.float64)
    for _ in range(10):
        env.step(hold)
    p1 = env.task.ball_pos(env.scene)
    assert np.linalg.norm(p1 - p0) < 2e-3
    assert abs(p1[2] - (PLATFORM_TOP + BALL_R)) < 2e-3


def test_ball_in_hole_is_success(env):
    env.reset(0)
    place_ball(env, HOLE_C + [0.01, -0.012], TABLE_TOP_Z + FLOOR_T + BALL_R)
    assert env.task.success(env.scene)
    assert not env.task.failure(env.scene)


def test_ball_on_platform_or_over_hole_is_not_success(env):
    env.reset(0)
    place_ball(env, HOLE_C + [HOLE_HALF + BALL_R + 0.01, 0.0], PLATFORM_TOP + BALL_R)  # beside the hole
    assert not env.task.success(env.scene)
    place_ball(env, HOLE_C, PLATFORM_TOP + BALL_R)  # above the hole, not in it
    assert not env.task.success(env.scene)


def test_ball_off_the_platform_is_failure(env):
    env.reset(0)
    place_ball(env, HOLE_C + [0.0, PLAT_HALF + 0.05], TABLE_TOP_Z + BALL_R)
    assert env.task.failure(env.scene)
    assert not env.task.success(env.scene)
