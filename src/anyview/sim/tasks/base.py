"""What a task is: a scene to build, a way to randomise it, view spaces, success, an expert."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from anyview import geometry as geo
from anyview.sim.camera import Box, ViewSpace, fixed_view, wide_view
from anyview.sim.scene import Scene


@dataclass(frozen=True)
class KeyPoint:
    """A point the camera must see, with the bodies whose geoms are "that object" in an image."""

    position: np.ndarray  # (3,) base frame
    bodies: tuple[str, ...]


class Expert(abc.ABC):
    """A scripted policy with privileged access to the scene (it reads object poses)."""

    @abc.abstractmethod
    def act(self, obs: dict) -> np.ndarray:
        """The next 9-D absolute action (SPEC §3)."""


class Task(abc.ABC):
    """One free-view manipulation task. Subclasses set the class attributes and methods."""

    name: ClassVar[str]
    description: ClassVar[str]
    max_steps: ClassVar[int] = 100  # control steps at 10 Hz
    table_size: ClassVar[tuple[float, float, float]] = (0.8, 0.8, 0.05)
    table_height: ClassVar[float] = 0.8  # world z of the table top
    table_friction: ClassVar[tuple[float, float, float]] = (1.0, 5e-3, 1e-4)
    workspace: ClassVar[Box]  # base frame: where the gripper and the task objects move
    # Where the calibration routine (anyview.sim.calibration_routine) shows the arm; None: the
    # workspace. A task whose fixtures fill the workspace's centre names a clear part of it.
    routine_box: ClassVar[Box | None] = None
    # Where the expert's gripper and the task objects go over whole episodes, for the tasks whose
    # `wide` cameras would otherwise lose them (benchmarks/framing.py: under 95% of cameras keep
    # them in frame): `wide` draws only cameras that see it whole. None: every `wide` draw is kept
    # (the tasks that frame well without it; their published `wide` results used those cameras).
    wide_must_see: ClassVar[Box | None] = None
    # Check ``failure`` after every physics substep (2 ms), not only every control step
    # (100 ms): a brief touch of a wall must not slip through.
    failure_every_substep: ClassVar[bool] = False
    # Central fraction of every placement range used by the multi-view "stable objects"
    # protocol (paper Table 12); tasks whose placements must keep a minimum separation
    # (rejection sampling) need a wider one.
    stable_spread: ClassVar[float] = 0.3

    @abc.abstractmethod
    def view_spaces(self) -> dict[str, ViewSpace]:
        """Named view spaces; must include ``default``."""

    def spaces(self) -> dict[str, ViewSpace]:
        """Every view space of the task: its own, the one-camera ``fixed`` one and ``wide``
        (all around its workspace: :func:`~anyview.sim.camera.wide_view`)."""
        own = self.view_spaces()
        return {**own, "fixed": fixed_view(own["default"]), "wide": wide_view(self.workspace, self.wide_must_see)}

    @abc.abstractmethod
    def build(self, arena) -> list:
        """Create the task's robosuite objects (and add fixtures to ``arena``)."""

    @abc.abstractmethod
    def reset(self, scene: Scene, rng: np.random.Generator) -> None:
        """Randomise the free objects (positions, colours) for a new episode."""

    @abc.abstractmethod
    def success(self, scene: Scene) -> bool: ...

    def failure(self, scene: Scene) -> bool:
        """An unrecoverable mistake that ends the episode (e.g. touching a wall)."""
        return False

    def subgoals(self, scene: Scene) -> dict[str, bool]:
        """The milestones of a long task that hold now, by name (none by default). The
        evaluation records which ones an episode reached at any step, so a task every policy
        fails still says how far each got (e.g. two of three fruits sorted)."""
        return {}

    @abc.abstractmethod
    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        """Centres of the task objects, for framing checks and calibration tests."""

    def object_state(self, scene: Scene) -> np.ndarray:
        """The task objects' poses straight from the simulator: the privileged, sim-only
        observation of ``policy.privileged`` (rung 0 of the diagnostic ladder; never the default).

        For every key point but ``gripper``, in :meth:`key_points` order: its base-frame position
        (3), then the base-frame orientation of its first body as a quaternion wxyz with w >= 0
        (4). float32 [7 * (number of key points - 1)]; the length is fixed per task.
        """
        parts = []
        for name, kp in self.key_points(scene).items():
            if name == "gripper":
                continue
            q = geo.mat_to_quat(scene.body_pose(kp.bodies[0])[:3, :3])
            if q[0] < 0:
                q = -q
            parts.append(np.concatenate([np.asarray(kp.position, np.float64).reshape(3), q]))
        return np.concatenate(parts).astype(np.float32) if parts else np.zeros(0, np.float32)

    @abc.abstractmethod
    def expert(self, scene: Scene, rng: np.random.Generator) -> Expert:
        """A scripted expert for the episode that was just reset."""
