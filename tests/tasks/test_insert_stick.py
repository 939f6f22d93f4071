"""Insert Stick: success is the stick lying in the notch, along the slot and let go of."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.common import TABLE_TOP_Z, yaw_quat
from anyview.sim.tasks.insert_stick import (
    FIXTURE_BODY,
    FIXTURE_JITTER,
    FIXTURE_XY,
    NOTCH_TOP,
    SLOT_HALF_W,
    SLOT_YAW,
    STICK_HALF,
)


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("insert_stick", image_size=32, images=False)
    yield e
    e.close()


def place_stick(env, offset, yaw=0.0, z=None):
    """Put the stick at ``offset`` (along, across) from the slot centre, turned by ``yaw``
    from the slot axis, resting on the slot floor unless ``z`` says otherwise."""
    t, s = env.task, env.scene
    c = t.slot_centre(s)
    ca, sa = np.cos(SLOT_YAW), np.sin(SLOT_YAW)
    xy = c[:2] + offset[0] * np.array([ca, sa]) + offset[1] * np.array([-sa, ca])
    z = c[2] + STICK_HALF[2] if z is None else z
    s.set_free_body(t.stick.joints[0], np.array([*xy, z]), yaw_quat(SLOT_YAW + yaw))
    s.forward()


def test_start_is_not_success(env):
    for seed in range(5):
        env.reset(seed)
        assert not env.task.success(env.scene)
        p = env.task.stick_pos(env.scene)
        assert abs(p[2] - (TABLE_TOP_Z + STICK_HALF[2])) < 2e-3  # lying on the table


def test_fixture_moves_a_little_between_episodes(env):
    xys = []
    for seed in range(6):
        env.reset(seed)
        xys.append(env.scene.body_pos(FIXTURE_BODY)[:2])
    xys = np.array(xys)
    assert np.all(np.abs(xys - FIXTURE_XY) <= FIXTURE_JITTER + 1e-6)
    assert np.ptp(xys, axis=0).min() > 1e-3


def test_stick_in_notch_is_success(env):
    env.reset(1)
    place_stick(env, (0.0, 0.0))
    assert env.task.success(env.scene)
    place_stick(env, (0.01, 0.004), yaw=np.pi + np.deg2rad(4))  # either way round, a little play
    assert env.task.success(env.scene)


def test_stick_beside_above_or_across_the_notch_is_not_success(env):
    env.reset(1)
    place_stick(env, (0.0, SLOT_HALF_W + 0.02), z=TABLE_TOP_Z + STICK_HALF[2])  # beside it on the table
    assert not env.task.success(env.scene)
    place_stick(env, (0.0, 0.0), z=NOTCH_TOP + STICK_HALF[2])  # resting on the rims
    assert not env.task.success(env.scene)
    place_stick(env, (0.0, 0.0), yaw=np.deg2rad(30))  # turned the wrong way
    assert not env.task.success(env.scene)


def test_expert_leaves_the_stick_in_the_notch(env):
    obs, _ = env.reset(4)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(env.expert.act(obs))
        done = term or trunc
    assert info["success"]
    assert env.task.stick_in_slot(env.scene)
