"""anyview.sim.control: robosuite's OSC and gripper torques without its bookkeeping, the same bits.

Each task's expert episode (and one pushed off the expert's path by noise, so the arm sees states
no demonstration has) is run twice in lockstep, once through FastControl and once through
robosuite's own controller stack, and the whole physics state must agree bit for bit after every
control step. The first substep after a reset is the subtle one: robosuite runs it on the state its
new controller read at its own reset (see FastControl._bind), and so must the fast path.
"""

import numpy as np
import pytest

from anyview.sim.control import FastControl
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import task_names

FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "sensordata")


def _episode(env: FreeViewEnv, seed: int, steps: int | None) -> list[bytes]:
    """Every control step's whole physics state (and observation, info), as bytes."""
    obs, _ = env.reset(seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps or env.max_steps):
        a = env.expert.act(obs)
        if seed % 2:  # off the expert's path: other torques, other contacts
            a = a + np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.02, 4), rng.normal(0, 0.004, 2)]
        obs, _, done, _, info = env.step(a)
        out.append(b"".join(getattr(env.scene.data, f).tobytes() for f in FIELDS) + obs["state"].tobytes() + repr(info).encode())
        if done:
            break
    return out


def _same_bits(task: str, seeds, steps: int | None = None) -> int:
    env = FreeViewEnv(task, image_size=16, images=False)
    control = env._control
    assert control is not None, "anyview's own configuration must take the fast path"
    fast = [_episode(env, s, steps) for s in seeds]  # seeds in a row: each reset builds new controllers
    env._control = None  # robosuite's _pre_action, as before
    slow = [_episode(env, s, steps) for s in seeds]
    env._control = control
    for seed, f, s in zip(seeds, fast, slow, strict=True):
        assert len(f) == len(s), f"{task} seed {seed}: the episodes end at different steps"
        for t, (x, y) in enumerate(zip(f, s, strict=True)):
            assert x == y, f"{task} seed {seed}: the physics state differs after step {t}"
    return sum(map(len, fast))


# Three tasks in `make test`: a grasp and lift, fingers that never move, a turned insertion.
@pytest.mark.parametrize("task", ["pick_cube", "push_stick", "insert_stick"])
def test_fast_control_is_robosuites_controller_bit_for_bit(task):
    assert _same_bits(task, seeds=(1,), steps=25) >= 20  # pick_cube succeeds at step 23


@pytest.mark.slow
@pytest.mark.parametrize("task", task_names())
def test_every_task_whole_episodes_and_the_resets_between_them(task):
    assert _same_bits(task, seeds=(0, 1, 0)) > 30


def test_other_configurations_keep_robosuites_path():
    env = FreeViewEnv("pick_cube", image_size=16, images=False)
    arm = env._rs.robots[0].composite_controller.part_controllers["right"]
    assert FastControl.supports(env._rs)
    arm.input_type = "delta"  # a configuration FastControl does not compute
    try:
        assert not FastControl.supports(env._rs)
    finally:
        arm.input_type = "absolute"
