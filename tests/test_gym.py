"""anyview.gym_envs: every task as a gymnasium env (`anyview/<Task>-v0`) that passes gymnasium's
env checker, gives FreeViewEnv's seeded episodes bit for bit, and refuses bad input by name."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from anyview.errors import BadConfigError, UnknownNameError
from anyview.gym_envs import OBS_TYPES, TASK_MAX_STEPS, AnyviewEnv, env_id
from anyview.sim.env import FreeViewEnv
from anyview.sim.tasks import TASKS, task_names

SIZE = 32
# The checker's advice for learning envs: a normalised action Box and finite observation bounds.
# anyview's actions are absolute poses (their Box is the workspace) and its vectors unbounded.
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning"),
    pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value:UserWarning"),
]


def make(task="pick_cube", **kw):
    return gymnasium.make(env_id(task), **{"image_size": SIZE, **kw})


@pytest.fixture(scope="module")
def gym_env():
    e = make(obs_type="rgbd_calib")
    yield e
    e.close()


@pytest.fixture(scope="module")
def free_env():
    e = FreeViewEnv("pick_cube", image_size=SIZE)
    yield e
    e.close()


def test_every_task_is_registered_with_its_step_limit():
    # The table exists so that `import anyview` need not import the tasks (MuJoCo); it must
    # agree with the tasks themselves.
    assert TASK_MAX_STEPS == {name: TASKS[name].max_steps for name in task_names()}
    for task, steps in TASK_MAX_STEPS.items():
        for eid in (env_id(task), env_id(task, camel=False)):
            assert gymnasium.spec(eid).max_episode_steps == steps, eid
    assert env_id("pick_cube_clutter") == "anyview/PickCubeClutter-v0"


def test_make_works_right_after_import_anyview_which_loads_no_simulator():
    code = (
        "import sys, anyview, gymnasium\n"
        "heavy = [m for m in ('torch', 'mujoco', 'robosuite') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        f"env = gymnasium.make('anyview/PickCube-v0', image_size={SIZE})\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs['pixels'].shape == ({0}, {0}, 3) and env.spec.max_episode_steps == 70\n".format(SIZE)
        + "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


# The checker runs the tasks' simulators for a few resets and steps each (~1-2 s a task).
@pytest.mark.parametrize("task", task_names())
def test_env_checker_passes(task):
    env = make(task)
    try:
        check_env(env.unwrapped, skip_render_check=False)
    finally:
        env.close()


def test_env_checker_passes_with_calibration_obs(gym_env):
    check_env(gym_env.unwrapped)


def test_spaces_and_observation_layout(gym_env):
    obs, info = gym_env.reset(seed=3)
    assert set(obs) == {"pixels", "agent_pos", "depth", "intrinsics", "calib"}
    assert obs["pixels"].shape == (SIZE, SIZE, 3) and obs["pixels"].dtype == np.uint8
    assert obs["depth"].shape == (SIZE, SIZE) and obs["depth"].dtype == np.uint16  # millimetres
    assert obs["agent_pos"].shape == (9,) and obs["agent_pos"].dtype == np.float32
    assert obs["intrinsics"].shape == (4,) and obs["calib"].shape == (7,)
    assert gym_env.action_space.shape == (9,) and gym_env.action_space.dtype == np.float32
    assert gym_env.action_space.contains(obs["agent_pos"])  # the start pose is a valid action
    assert info["is_success"] is False and info["seed"] == 3
    assert np.array_equal(gym_env.render(), obs["pixels"])
    assert gym_env.metadata["render_fps"] == gym_env.unwrapped.env.fps
    light = make()
    assert set(light.reset(seed=3)[0]) == {"pixels", "agent_pos"}
    light.close()


def test_seeded_reset_and_steps_are_freeviewenv_bit_for_bit(gym_env, free_env):
    obs, _ = gym_env.reset(seed=7)
    ref, _ = free_env.reset(7)
    keys = {"pixels": "rgb", "agent_pos": "state", "depth": "depth", "intrinsics": "intrinsics", "calib": "calib"}
    for k, rk in keys.items():
        assert np.array_equal(obs[k], ref[rk]), k
    for _ in range(2):
        a = free_env.expert.act(ref)
        obs, reward, _, trunc, info = gym_env.step(a.astype(np.float32))
        ref, ref_reward, *_ = free_env.step(a.astype(np.float32))
        for k, rk in keys.items():
            assert np.array_equal(obs[k], ref[rk]), k
        assert reward == ref_reward and "is_success" in info and not trunc


def test_same_seed_same_episode_other_seed_other_episode(gym_env):
    a = np.array([0.5, 0.0, 0.05, 0, 1, 0, 0, 0.04, -0.04], np.float32)
    runs = []
    for seed in (11, 11, 12):
        obs, _ = gym_env.reset(seed=seed)
        runs.append([obs, gym_env.step(a)[0]])
    for o1, o2 in zip(runs[0], runs[1]):
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)
    assert not np.array_equal(runs[0][0]["pixels"], runs[2][0]["pixels"])
    # Without a seed the next episode comes from the generator the last seed set.
    gym_env.reset(seed=5)
    first = gym_env.reset()[1]["seed"]
    gym_env.reset(seed=5)
    assert gym_env.reset()[1]["seed"] == first


def test_expert_succeeds_and_terminates_then_time_limit_truncates():
    env = make("pick_cube", max_episode_steps=3)
    inner = env.unwrapped.env
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, _, term, trunc, info = env.step(inner.expert.act({"state": obs["agent_pos"]}))
    assert trunc and not term and info["is_success"] is False  # the TimeLimit, not FreeViewEnv
    env.close()

    env = make("pick_cube")
    inner = env.unwrapped.env
    obs, _ = env.reset(seed=0)
    for _ in range(env.spec.max_episode_steps):  # the scripted expert reads the state alone
        obs, reward, term, trunc, info = env.step(inner.expert.act({"state": obs["agent_pos"]}))
        if term or trunc:
            break
    assert term and not trunc and info["is_success"] is True and reward == 1.0
    env.close()


@pytest.mark.parametrize(
    "kwargs, error, named",
    [
        ({"view_space": "sideways"}, UnknownNameError, "'sideways'"),
        ({"obs_type": "rgb_only"}, UnknownNameError, "'rgb_only'"),
        ({"image_size": 4}, BadConfigError, "4x4"),
    ],
)
def test_bad_settings_are_refused_by_name(kwargs, error, named):
    with pytest.raises(error, match=named):
        make(**kwargs)


def test_unknown_task_or_render_mode_is_refused_by_name():
    with pytest.raises(UnknownNameError, match="'pick_cone'"):
        AnyviewEnv(task="pick_cone")
    # gymnasium.make itself turns "human" into rgb_array + its HumanRendering wrapper.
    with pytest.raises(UnknownNameError, match="'ansi'"):
        AnyviewEnv(task="pick_cube", render_mode="ansi")
    with pytest.raises(gymnasium.error.NameNotFound, match="PickCone"):
        gymnasium.make("anyview/PickCone-v0")
    assert set(OBS_TYPES) == {"pixels_agent_pos", "rgbd_calib"}


def test_bad_actions_are_refused_by_value(gym_env):
    obs, _ = gym_env.reset(seed=0)
    good = obs["agent_pos"]
    with pytest.raises(BadConfigError, match=r"\(3,\)"):
        gym_env.step(good[:3])
    with pytest.raises(BadConfigError, match="nan"):
        gym_env.step(np.where(np.arange(9) == 0, np.nan, good))
    with pytest.raises(BadConfigError, match="quaternion"):
        gym_env.step(np.where((np.arange(9) >= 3) & (np.arange(9) < 7), 0.0, good))
    with pytest.raises(BadConfigError, match="options"):
        gym_env.reset(seed=0, options={"spread": 0.3})
