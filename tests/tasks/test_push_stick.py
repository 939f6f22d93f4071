"""Push Stick: success once the stick's centre is past the exit, failure on any wall touch."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.common import TABLE_TOP_Z
from anyview.sim.tasks.push_stick import EXIT_MARGIN, GAP_HALF, PASSAGE_HALF_LEN, STICK_HALF

REST_Z = TABLE_TOP_Z + STICK_HALF[2]


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("push_stick", image_size=32, images=False)
    yield e
    e.close()


def place_stick(env, x, y):
    env.scene.set_free_body(env.task.stick.joints[0], np.array([x, y, REST_Z]))
    env.scene.forward()


def test_start_is_neither_success_nor_failure(env):
    env.reset(0)
    assert not env.task.success(env.scene)
    assert not env.task.failure(env.scene)


def test_stick_past_the_exit_succeeds(env):
    env.reset(1)
    t = env.task
    place_stick(env, t.passage_x + PASSAGE_HALF_LEN + EXIT_MARGIN + 0.01, t.passage_y)
    assert t.success(env.scene)
    assert not t.failure(env.scene)


def test_stick_inside_the_passage_is_not_yet_success(env):
    env.reset(2)
    t = env.task
    place_stick(env, t.passage_x, t.passage_y)
    assert not t.success(env.scene)
    assert not t.failure(env.scene)


@pytest.mark.parametrize("side", [-1, 1])
def test_stick_touching_a_wall_fails(env, side):
    env.reset(3)
    t = env.task
    # 2 mm into a wall: the contact exists after forward()
    place_stick(env, t.passage_x + PASSAGE_HALF_LEN, t.passage_y + side * (GAP_HALF - STICK_HALF[1] + 0.002))
    assert t.failure(env.scene)
    assert not t.success(env.scene)


def test_walls_follow_the_randomised_passage(env):
    env.reset(4)
    t = env.task
    kp = t.key_points(env.scene)
    ys = sorted(kp[k].position[1] for k in ("wall_left", "wall_right"))
    assert np.isclose(np.mean(ys), t.passage_y, atol=1e-6)
    assert np.isclose(kp["wall_left"].position[0], t.passage_x, atol=1e-6)
