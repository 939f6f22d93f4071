"""Import anyview before anything imports mujoco, so the headless GL backend is chosen."""

import anyview  # noqa: F401
