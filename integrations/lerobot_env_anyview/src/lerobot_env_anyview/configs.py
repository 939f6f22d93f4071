"""``--env.type=anyview``: the EnvConfig LeRobot's ``lerobot-eval`` / ``lerobot-train`` parse.

    --env.task=pick_cube          an anyview task (`anyview tasks`); required
    --env.view_space=default      the task's view space: default, fixed, paper (and y0.5 / y1 / y2)
    --env.image_size=64           square frames in pixels; use the size the policy was trained on
    --env.episode_length=N        step limit (default: the task's own, e.g. 70 for pick_cube)
    --env.fps=10                  anyview's control rate; the only value the simulator runs at

Every value is checked when the config is made, before LeRobot loads a policy or builds an env:
an unknown task or view space, a bad image size, step limit or fps raises
:class:`AnyviewEnvConfigError`, one line that names the value (and lists the valid names). It is
an anyview error and a draccus ``ParsingError``, not a ``ValueError``: draccus replaces a
ValueError from a config's ``__post_init__`` by "Couldn't instantiate class AnyviewEnvConfig",
so this way the last line ``lerobot-eval`` prints is the message itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NoReturn

from draccus.utils import ParsingError
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_env_anyview._anyview import (
    ACTION_KEY,
    CAMERA,
    FPS,
    IMAGE_KEY,
    STATE_DIM,
    STATE_KEY,
    TASK_MAX_STEPS,
    AnyviewError,
    UnknownNameError,
)
from lerobot_env_anyview.env import PACKAGE

# The env's observation keys (as LeRobot's features / features_map name them: a nested key is
# "outer/inner") and the LeRobot keys they become: those of an `anyview export --format lerobot`.
PIXELS = f"pixels/{CAMERA}"
AGENT_POS = "agent_pos"
FEATURES_MAP = {ACTION_KEY: ACTION_KEY, AGENT_POS: STATE_KEY, PIXELS: IMAGE_KEY}


class AnyviewEnvConfigError(AnyviewError, ParsingError):
    """A bad ``--env.*`` value for ``--env.type=anyview``; the message names it."""


def refuse(msg: str | Exception) -> NoReturn:
    raise AnyviewEnvConfigError(str(msg)) from None


def view_spaces(task: str) -> list[str]:
    """The task's view spaces (imports robosuite's task classes, ~1 s; builds no simulator)."""
    from anyview.sim.tasks import make_task

    return sorted(make_task(task).spaces())


@EnvConfig.register_subclass("anyview")
@dataclass
class AnyviewEnvConfig(EnvConfig):
    task: str | None = None
    view_space: str = "default"
    image_size: int = 64  # `anyview generate`'s default, so a default export and the eval agree
    fps: int = FPS
    episode_length: int | None = None  # None: the task's max steps (Task.max_steps)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(FEATURES_MAP))

    def __post_init__(self) -> None:
        tasks = sorted(TASK_MAX_STEPS)
        if self.task is None:
            refuse(f"--env.task is required for --env.type=anyview; valid tasks: {', '.join(tasks)}")
        if self.task not in TASK_MAX_STEPS:
            refuse(UnknownNameError("task", self.task, tasks, "(--env.task)"))
        spaces = view_spaces(self.task)
        if self.view_space not in spaces:
            refuse(UnknownNameError("view space", self.view_space, spaces, f"(--env.view_space) for task {self.task}"))
        if not 8 <= self.image_size <= 2048:
            refuse(f"--env.image_size must be 8-2048 px, got {self.image_size}")
        if self.fps != FPS:
            refuse(f"--env.fps is {self.fps}: anyview's tasks run at {FPS} Hz only")
        if self.episode_length is None:
            self.episode_length = TASK_MAX_STEPS[self.task]
        elif self.episode_length < 1:
            refuse(f"--env.episode_length must be at least 1, got {self.episode_length}")
        h = w = self.image_size
        self.features = {
            ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(STATE_DIM,)),
            AGENT_POS: PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            PIXELS: PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3)),
        }
        self.features_map = dict(FEATURES_MAP)

    @property
    def package_name(self) -> str:
        return PACKAGE  # what make_env imports when the gym id is not registered yet

    @property
    def gym_kwargs(self) -> dict:
        # make_env: gym.make(f"{package_name}/{task}", disable_env_checker=..., **gym_kwargs).
        # The step limit goes to the entry point, not gym.make's max_episode_steps, which would
        # put a TimeLimit outside the wrapper whose task / task_description LeRobot reads.
        return {"view_space": self.view_space, "image_size": self.image_size, "episode_length": self.episode_length}
