"""classify_fruits: success needs every fruit in the box of its own colour, released."""

import numpy as np
import pytest

from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks.classify_fruits import BIN_X, BIN_YS, TABLE_TOP_Z


@pytest.fixture(scope="module")
def env():
    e = FreeViewEnv("classify_fruits", image_size=32, images=False)
    yield e
    e.close()


def place(env, assignment):
    """Put each fruit resting in the box named by ``assignment[fruit]``, fingers open."""
    env.reset(0)
    for fruit, box in assignment.items():
        obj = env.task.fruits[fruit]
        env.scene.set_free_body(obj.joints[0], np.array([BIN_X, BIN_YS[box], TABLE_TOP_Z + 0.03]))
    env.scene.forward()


def test_each_fruit_in_its_box_succeeds(env):
    place(env, {"apple": "apple", "lemon": "lemon", "plum": "plum"})
    assert env.task.success(env.scene)


def test_swapped_fruits_fail(env):
    place(env, {"apple": "plum", "lemon": "lemon", "plum": "apple"})
    assert not env.task.success(env.scene)
    assert env.task.in_its_box(env.scene, "lemon") and not env.task.in_its_box(env.scene, "apple")


def test_a_fruit_left_on_the_table_fails(env):
    place(env, {"apple": "apple", "lemon": "lemon"})
    assert not env.task.success(env.scene)


def test_a_fruit_held_above_its_box_is_not_in_it(env):
    place(env, {"apple": "apple", "lemon": "lemon", "plum": "plum"})
    obj = env.task.fruits["plum"]
    env.scene.set_free_body(obj.joints[0], np.array([BIN_X, BIN_YS["plum"], TABLE_TOP_Z + 0.15]))
    env.scene.forward()
    assert not env.task.in_its_box(env.scene, "plum") and not env.task.success(env.scene)


def test_placement_is_random_and_separated(env):
    spots = []
    for seed in range(20):
        env.reset(seed)
        p = {n: env.task.fruit_pos(env.scene, n)[:2] for n in env.task.fruits}
        for a in p:
            for b in p:
                if a < b:
                    assert np.linalg.norm(p[a] - p[b]) > 0.09
        spots.append(p["apple"])
    assert np.std(np.array(spots), axis=0).min() > 0.02

