"""Arrange Bottle: success is the moved bottle standing, released, in the free slot, with the
other bottles still standing in theirs; a toppled bottle is a failure."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.arrange_bottle import REST_Z, SLOT_Y
from anyview.sim.tasks.common import yaw_quat


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("arrange_bottle", image_size=32, images=False)
    yield e
    e.close()


def place_mover(env, pos, quat=(1, 0, 0, 0)):
    t, s = env.task, env.scene
    s.set_free_body(t.mover.joints[0], np.asarray(pos, float), np.asarray(quat, float))
    s.forward()


def test_start_is_neither_success_nor_failure(env):
    env.reset(0)
    assert not env.task.success(env.scene)
    assert not env.task.failure(env.scene)


def test_free_slot_is_random_and_empty(env):
    frees = set()
    for seed in range(12):
        env.reset(seed)
        t = env.task
        frees.add(t.free)
        free = t.slot_pos(t.free)
        for b in t.row:
            assert np.linalg.norm(env.scene.body_pos(b.root_body)[:2] - free[:2]) > 0.1
    assert frees == set(range(len(SLOT_Y)))


def test_bottle_in_free_slot_is_success(env):
    env.reset(1)
    t = env.task
    place_mover(env, t.slot_pos(t.free) + [0.015, -0.01, 0.0], yaw_quat(0.7))
    assert t.success(env.scene)


def test_bottle_off_the_slot_or_in_the_air_is_not_success(env):
    env.reset(1)
    t = env.task
    place_mover(env, t.slot_pos(t.free) + [0.04, 0.0, 0.0])
    assert not t.success(env.scene)
    place_mover(env, t.slot_pos(t.free) + [0.0, 0.0, 0.05])
    assert not t.success(env.scene)


def test_tilted_bottle_is_not_success(env):
    env.reset(2)
    t = env.task
    tilt = np.array([np.cos(0.15), np.sin(0.15), 0.0, 0.0])  # 17 deg about x
    place_mover(env, t.slot_pos(t.free), tilt)
    assert not t.success(env.scene)


def test_knocked_row_bottle_spoils_success(env):
    env.reset(3)
    t, s = env.task, env.scene
    place_mover(env, t.slot_pos(t.free))
    assert t.success(s)
    b, k = t.row[0], t.row_slots[0]
    s.set_free_body(b.joints[0], t.slot_pos(k) + [0.05, 0.0, 0.0])
    s.forward()
    assert not t.success(s)


def test_toppled_bottle_is_failure(env):
    env.reset(4)
    t = env.task
    lying = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])  # on its side
    place_mover(env, [0.45, 0.0, REST_Z - 0.028], lying)
    assert t.failure(env.scene)
    assert not t.success(env.scene)


def test_held_bottle_is_not_success(env):
    # Run the expert until the bottle has been set down but before the fingers open.
    env.reset(0)
    t = env.task
    obs = env.observe()
    plan = env.expert.plan
    opened = np.nonzero(plan[:, 7] > 0.03)[0]
    release = opened[opened > np.argmax(plan[:, 7] < 0.01)][0]
    for _ in range(release):
        obs, *_ = env.step(env.expert.act(obs))
    s = env.scene
    assert t._standing_at(s, t.mover.root_body, t.free)
    assert not t.success(s)
