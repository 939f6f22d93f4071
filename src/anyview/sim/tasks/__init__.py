"""The task registry: ``anyview tasks`` lists it, every ``--task`` is looked up here."""

from __future__ import annotations

from anyview.errors import UnknownNameError
from anyview.sim.tasks.base import Expert, KeyPoint, Task

TASKS: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    if cls.name in TASKS:
        raise ValueError(f"task {cls.name!r} registered twice")
    TASKS[cls.name] = cls
    return cls


def task_names() -> list[str]:
    return sorted(TASKS)


def make_task(name: str) -> Task:
    if name not in TASKS:
        raise UnknownNameError("task", name, TASKS)
    return TASKS[name]()


# Importing a task module registers it.
from anyview.sim.tasks import lift_cube, pick_cube  # noqa: E402,F401

__all__ = ["TASKS", "Expert", "KeyPoint", "Task", "make_task", "register", "task_names"]
