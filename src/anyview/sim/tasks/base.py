"""What a task is: a scene to build, a way to randomise it, view spaces, success, an expert."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from anyview.sim.camera import Box, ViewSpace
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

    @abc.abstractmethod
    def key_points(self, scene: Scene) -> dict[str, KeyPoint]:
        """Centres of the task objects, for framing checks and calibration tests."""

    @abc.abstractmethod
    def expert(self, scene: Scene, rng: np.random.Generator) -> Expert:
        """A scripted expert for the episode that was just reset."""
