"""The gymnasium env LeRobot's ``make_env`` builds for ``--env.type=anyview``.

``lerobot_env_anyview/<task>`` (one id per anyview task) makes anyview's own
:class:`anyview.gym_envs.AnyviewEnv` (the same seeded episodes, bit for bit: ``reset(seed=s)`` is
``FreeViewEnv.reset(s)``'s episode), puts the task's step limit on it (gymnasium's ``TimeLimit``,
whose ``_max_episode_steps`` LeRobot's rollout reads) and, outermost, :class:`AnyviewLeRobotEnv`,
which

- nests the frame as ``pixels: {"free_view": rgb}``, so that LeRobot's ``preprocess_observation``
  names it ``observation.images.free_view``, the key of an anyview export (a bare ``pixels``
  array would become ``observation.image``); ``agent_pos`` becomes ``observation.state``;
- carries ``task`` (the anyview task name) and ``task_description`` (the task string an export
  writes into meta/tasks.parquet), which LeRobot's ``add_envs_task`` hands language-conditioned
  policies; it looks for them on the outermost wrapper, so the id is registered without
  gymnasium's OrderEnforcing wrapper and with the time limit inside.

``info["is_success"]`` comes from AnyviewEnv with every step (LeRobot reads it from
``final_info``); episodes terminate on success or on a task failure and are truncated at the limit.
"""

from __future__ import annotations

from typing import Any

import gymnasium
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from lerobot_env_anyview._anyview import CAMERA, TASK_MAX_STEPS, task_description

PACKAGE = "lerobot_env_anyview"


def gym_id(task: str) -> str:
    """``pick_cube`` -> ``lerobot_env_anyview/pick_cube`` (LeRobot's ``{package_name}/{task}``)."""
    return f"{PACKAGE}/{task}"


class AnyviewLeRobotEnv(gymnasium.ObservationWrapper):
    """anyview's ``pixels`` / ``agent_pos`` observation in the layout LeRobot maps to an export's keys."""

    def __init__(self, env: gymnasium.Env, task: str, task_description: str):
        super().__init__(env)
        inner = env.observation_space
        self.observation_space = spaces.Dict(
            {"pixels": spaces.Dict({CAMERA: inner["pixels"]}), "agent_pos": inner["agent_pos"]}
        )
        self.task = task
        self.task_description = task_description

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return {"pixels": {CAMERA: observation["pixels"]}, "agent_pos": observation["agent_pos"]}


def make_anyview_env(
    task: str,
    view_space: str = "default",
    image_size: int = 64,
    episode_length: int | None = None,
    render_mode: str | None = "rgb_array",
) -> AnyviewLeRobotEnv:
    """The entry point of ``lerobot_env_anyview/<task>``: AnyviewEnv, its time limit, LeRobot's layout.

    An unknown task or view space, or a bad image size, raises anyview's error naming the value.
    """
    from anyview.gym_envs import AnyviewEnv  # builds robosuite / MuJoCo (seconds)

    limit = TASK_MAX_STEPS.get(task) if episode_length is None else int(episode_length)
    env = AnyviewEnv(task, view_space=view_space, image_size=image_size, obs_type="pixels_agent_pos",
                     render_mode=render_mode)  # fmt: skip
    return AnyviewLeRobotEnv(TimeLimit(env, max_episode_steps=limit), task, task_description(task))


def register_envs() -> None:
    """Register ``lerobot_env_anyview/<task>`` for every anyview task (idempotent; loads no simulator)."""
    for task in TASK_MAX_STEPS:
        if gym_id(task) not in gymnasium.registry:
            gymnasium.register(
                id=gym_id(task),
                entry_point=f"{PACKAGE}.env:make_anyview_env",
                kwargs={"task": task},
                # The time limit sits inside AnyviewLeRobotEnv (make_anyview_env), and no
                # OrderEnforcing goes around it: LeRobot reads task / task_description from the
                # outermost wrapper. max_episode_steps stays None here for the same reason.
                order_enforce=False,
                disable_env_checker=True,
            )
