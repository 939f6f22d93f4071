"""Gymnasium environments for every anyview task, as LeRobot's ``lerobot-eval`` runs them.

    import gymnasium, anyview                      # `import anyview` registers the ids
    env = gymnasium.make("anyview/PickCube-v0", view_space="default", image_size=96,
                         obs_type="pixels_agent_pos")      # or "rgbd_calib"
    obs, info = env.reset(seed=100000)             # the episode of FreeViewEnv.reset(100000)

Each id ``anyview/<TaskInCamelCase>-v0`` (also ``anyview/<task_name>-v0``) wraps
:class:`anyview.sim.env.FreeViewEnv`: the same seeded episodes bit for bit, the same absolute
9-D base-frame actions (SPEC §3), a ``TimeLimit`` at the task's step limit.

This module imports only gymnasium and numpy at the top, so that ``import anyview`` can register
the ids without loading robosuite, MuJoCo or torch; the simulator is imported when an env is made.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from anyview.errors import BadConfigError, UnknownNameError

if TYPE_CHECKING:
    from anyview.sim.env import FreeViewEnv

NAMESPACE = "anyview"
VERSION = 0
OBS_TYPES = ("pixels_agent_pos", "rgbd_calib")
RENDER_MODES = ("rgb_array",)

# The step limit of each task (Task.max_steps). Registering an id needs it (gymnasium puts the
# TimeLimit in the spec, where LeRobot reads it), but reading it from the task classes would
# import robosuite and MuJoCo on `import anyview`; tests/test_gym.py checks this table against
# anyview.sim.tasks.TASKS, so a new or changed task fails there until it is listed here.
TASK_MAX_STEPS: dict[str, int] = {
    "arrange_bottle": 100,
    "classify_fruits": 180,
    "insert_stick": 100,
    "lift_cube": 60,
    "pick_cube": 70,
    "pick_cube_clutter": 70,
    "plan_path": 120,
    "pull_drawer": 80,
    "push_stick": 100,
    "strike_ball": 60,
}


def env_id(task: str, camel: bool = True) -> str:
    """``pick_cube`` -> ``anyview/PickCube-v0`` (``anyview/pick_cube-v0`` with ``camel=False``)."""
    name = "".join(part.capitalize() for part in task.split("_")) if camel else task
    return f"{NAMESPACE}/{name}-v{VERSION}"


def register_envs() -> None:
    """Register both ids of every task with gymnasium (idempotent; imports no simulator)."""
    for task, max_steps in TASK_MAX_STEPS.items():
        for camel in (True, False):
            eid = env_id(task, camel)
            if eid not in gymnasium.registry:  # a second call (reload) would warn "Overriding"
                gymnasium.register(
                    id=eid,
                    entry_point="anyview.gym_envs:AnyviewEnv",
                    max_episode_steps=max_steps,
                    kwargs={"task": task},
                )


class AnyviewEnv(gymnasium.Env):
    """One anyview task as a ``gymnasium.Env``; see the module docstring.

    Observations (``obs_type``):

    - ``pixels_agent_pos`` (LeRobot's convention): ``pixels`` uint8 [H, W, 3], the free-view RGB;
      ``agent_pos`` float32 [9], the state ``[x y z qw qx qy qz g_left g_right]`` (SPEC §3).
    - ``rgbd_calib``: those, plus ``depth`` uint16 [H, W] (millimetres of z-depth, 0 = invalid,
      exactly FreeViewEnv's), ``intrinsics`` float32 [4] (``fx fy cx cy`` px) and ``calib``
      float32 [7] (T_cam_from_base as ``t, q_wxyz``), for calibration-aware policies.

    Actions are FreeViewEnv's and are not clipped to ``action_space``: its bounds say where the
    task works (the workspace box, any quaternion, the fingers' control range), so that samples
    from it are meaningful actions; the controller itself takes any finite target.
    """

    # render_fps: SPEC §3's 10 Hz control rate (FreeViewEnv.fps; not imported, it needs MuJoCo).
    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        task: str,
        view_space: str = "default",
        image_size: int | tuple[int, int] = 96,
        obs_type: str = "pixels_agent_pos",
        render_mode: str | None = "rgb_array",
    ):
        # Check the cheap arguments before building the simulator (seconds); FreeViewEnv checks
        # the task, the view space and the image size, each with an error naming the value.
        if obs_type not in OBS_TYPES:
            raise UnknownNameError("observation type", obs_type, OBS_TYPES)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise UnknownNameError("render mode", str(render_mode), RENDER_MODES)
        from anyview.sim.env import FreeViewEnv  # the heavy import (robosuite, MuJoCo), deferred

        self.obs_type, self.render_mode = obs_type, render_mode
        self.env: FreeViewEnv = FreeViewEnv(task, image_size=image_size, view_space=view_space)
        self._rgb: np.ndarray | None = None  # the last frame, for render()
        self._closed = False

        h, w = self.env.height, self.env.width
        ws, fingers = self.env.task.workspace, self.env.scene.finger_range  # fingers: [2, (lo, hi)]
        self.action_space = spaces.Box(
            low=np.array([*ws.lo, -1, -1, -1, -1, *fingers[:, 0]], dtype=np.float32),
            high=np.array([*ws.hi, 1, 1, 1, 1, *fingers[:, 1]], dtype=np.float32),
            dtype=np.float32,
        )
        # Unbounded vectors: the arm can leave the workspace a little, and the quaternion's
        # sign follows FreeViewEnv.state; a finite bound would only make `contains` fail.
        obs: dict[str, spaces.Space] = {
            "pixels": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "agent_pos": spaces.Box(-np.inf, np.inf, (9,), np.float32),
        }
        if obs_type == "rgbd_calib":
            obs["depth"] = spaces.Box(0, np.iinfo(np.uint16).max, (h, w), np.uint16)
            obs["intrinsics"] = spaces.Box(-np.inf, np.inf, (4,), np.float32)
            obs["calib"] = spaces.Box(-np.inf, np.inf, (7,), np.float32)
        self.observation_space = spaces.Dict(obs)

    def _obs(self, o: dict) -> dict[str, np.ndarray]:
        self._rgb = o["rgb"]
        out = {"pixels": o["rgb"], "agent_pos": o["state"]}
        if self.obs_type == "rgbd_calib":
            out.update(depth=o["depth"], intrinsics=o["intrinsics"], calib=o["calib"])
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options:
            raise BadConfigError(f"reset takes no options, got {sorted(options)}")
        super().reset(seed=seed)
        # A given seed is FreeViewEnv's episode seed itself (so `reset(seed=s)` is its episode
        # `s`); without one, the next episode seed comes from the env's generator, which
        # gymnasium seeded from the last seed given (or from entropy).
        episode = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        o, info = self.env.reset(episode)
        return self._obs(o), {**info, "is_success": False}

    def step(self, action: np.ndarray):
        if self.env.camera is None:
            raise BadConfigError("step() before reset(): call reset() first")
        a = np.asarray(action)
        # FreeViewEnv refuses a wrong shape or a NaN/inf itself; a zero quaternion would only
        # fail deep inside the conversion to robosuite's axis-angle.
        if a.shape == (9,) and np.all(np.isfinite(a)) and not np.any(a[3:7]):
            raise BadConfigError(f"action's quaternion a[3:7] is zero: {a}")
        o, reward, terminated, _, info = self.env.step(a)
        # terminated: success, or a task failure (e.g. touching a wall). FreeViewEnv's own
        # truncation at the step limit is left to gymnasium's TimeLimit (max_episode_steps).
        return self._obs(o), reward, terminated, False, {**info, "is_success": info["success"]}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._rgb is None:
            raise BadConfigError("render() before reset(): call reset() first")
        return self._rgb

    def close(self) -> None:
        if not self._closed:  # gymnasium's wrappers and check_env may each close it
            self._closed = True
            self.env.close()
