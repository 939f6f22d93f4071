"""anyview: robot manipulation from any camera viewpoint."""

from __future__ import annotations

import os

__version__ = "0.1.0"

# MuJoCo picks its OpenGL backend at import time. With no display, EGL (Mesa's llvmpipe on a
# CPU machine) renders headless; a user's explicit MUJOCO_GL always wins.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
if os.environ.get("MUJOCO_GL") in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def _register_gym_envs() -> None:
    # `gymnasium.make("anyview/PickCube-v0")` works right after `import anyview`. The ids are
    # entry-point strings, so this imports gymnasium and numpy only, no robosuite, MuJoCo or torch;
    # without gymnasium (a trimmed install) anyview works as before, with no gym envs.
    try:
        import gymnasium  # noqa: F401
    except ModuleNotFoundError:
        return
    from anyview.gym_envs import register_envs

    register_envs()


_register_gym_envs()
