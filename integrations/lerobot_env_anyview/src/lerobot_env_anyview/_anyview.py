"""The anyview names this plug-in shares with ``anyview export --format lerobot``, imported once,
with one clear line when anyview is not installed in this (the LeRobot) environment."""

from __future__ import annotations

try:
    from anyview.data import lerobot_format as _lf
    from anyview.errors import AnyviewError, UnknownNameError
    from anyview.gym_envs import TASK_MAX_STEPS
except ModuleNotFoundError as e:  # pragma: no cover - the message is the point
    if e.name is None or not e.name.startswith("anyview"):
        raise
    raise ModuleNotFoundError(
        "lerobot_env_anyview needs the anyview package in this environment: in the anyview repository run "
        "`make lerobot-env`, or `pip install --no-deps -e <anyview repo>` plus the simulator's dependencies "
        "(mujoco==3.3.7, robosuite==1.5.2 installed --no-deps, fast-simplification, numba, scipy)",
        name="anyview",
    ) from e

# The feature names of an anyview export (anyview.data.lerobot_format): the episode's free-view
# camera, the 9-D state and the 9-D absolute action, named alike in the dataset and at eval.
CAMERA = _lf.CAMERA  # "free_view"
IMAGE_KEY = _lf.image_key(CAMERA)  # "observation.images.free_view"
STATE_KEY = _lf.STATE  # "observation.state"
ACTION_KEY = _lf.ACTION  # "action"
STATE_DIM = len(_lf.STATE_NAMES)  # 9: x y z q_w q_x q_y q_z g_left g_right (SPEC §3)
task_description = _lf.task_description  # the string an export writes into meta/tasks.parquet
FPS = 10  # SPEC §3's control rate (anyview.sim.scene.CONTROL_FREQ; importing it would load MuJoCo)

__all__ = ["ACTION_KEY", "CAMERA", "FPS", "IMAGE_KEY", "STATE_DIM", "STATE_KEY", "TASK_MAX_STEPS", "AnyviewError",
           "UnknownNameError", "task_description"]  # fmt: skip
