"""LeRobot env plug-in for anyview: ``--env.type=anyview`` in ``lerobot-eval`` / ``lerobot-train``.

    lerobot-eval --env.discover_packages_path=lerobot_env_anyview --env.type=anyview \\
        --env.task=pick_cube --env.image_size=64 --policy.path=RUN --eval.n_episodes=50 --seed=200000

Importing this package (LeRobot's ``--env.discover_packages_path`` does, before it parses the
command line) registers :class:`AnyviewEnvConfig` as the env type ``anyview`` and the gymnasium
ids ``lerobot_env_anyview/<task>`` that LeRobot's ``make_env`` builds. The observations carry the
names ``anyview export --format lerobot`` gives its features (``observation.images.free_view``,
``observation.state``, ``action``), so a policy ``lerobot-train`` trained on an export runs here
unchanged. Neither import loads robosuite or MuJoCo; making an env does.
"""

from __future__ import annotations

from lerobot_env_anyview.configs import AnyviewEnvConfig, AnyviewEnvConfigError
from lerobot_env_anyview.env import PACKAGE, AnyviewLeRobotEnv, make_anyview_env, register_envs

__version__ = "0.1.0"

register_envs()

__all__ = [
    "PACKAGE",
    "AnyviewEnvConfig",
    "AnyviewEnvConfigError",
    "AnyviewLeRobotEnv",
    "make_anyview_env",
    "register_envs",
]
