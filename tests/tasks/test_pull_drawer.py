"""Pull Drawer: success is the drawer slide open by at least 10 cm."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.pull_drawer import OPEN_OK, SLIDE, TRAVEL


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("pull_drawer", image_size=32, images=False)
    yield e
    e.close()


def set_opening(env, q):
    s = env.scene
    s.data.qpos[s.model.joint(SLIDE).qposadr[0]] = q
    s.forward()


def test_closed_drawer_is_not_success(env):
    env.reset(0)
    assert env.task.opening(env.scene) == 0.0
    assert not env.task.success(env.scene)


def test_open_drawer_is_success(env):
    env.reset(0)
    set_opening(env, OPEN_OK + 0.01)
    assert env.task.success(env.scene)
    set_opening(env, OPEN_OK - 0.02)
    assert not env.task.success(env.scene)


def test_opening_moves_the_handle_towards_the_robot(env):
    env.reset(3)
    h0 = env.task.handle_pos(env.scene)
    set_opening(env, 0.12)
    h1 = env.task.handle_pos(env.scene)
    np.testing.assert_allclose(h1 - h0, [-0.12, 0.0, 0.0], atol=1e-6)


def test_reset_closes_the_drawer_and_moves_the_cabinet(env):
    env.reset(0)
    set_opening(env, TRAVEL)
    env.reset(1)
    assert env.task.opening(env.scene) == 0.0
    a = env.task.handle_pos(env.scene)
    env.reset(2)
    b = env.task.handle_pos(env.scene)
    assert np.linalg.norm(a[:2] - b[:2]) > 1e-3
    assert abs(a[2] - b[2]) < 1e-9  # the cabinet stays on the table


def test_drawer_does_not_slide_by_itself(env):
    env.reset(5)
    hold = env.observe()["state"].astype(np.float64)
    for _ in range(20):
        env.step(hold)
    assert env.task.opening(env.scene) < 0.005
