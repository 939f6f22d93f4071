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


def _load_all() -> None:
    # Every module in this package except the shared ones defines and registers tasks.
    import importlib
    import pkgutil

    for m in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if m.name not in ("base", "common"):
            importlib.import_module(f"{__name__}.{m.name}")


_load_all()

__all__ = ["TASKS", "Expert", "KeyPoint", "Task", "make_task", "register", "task_names"]
