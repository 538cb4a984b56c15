"""The one registry of task ids, used by collect/, plan2vec/ and eval/.

A task module calls `register(...)` at import; `_MODULES` lists the modules to import so that
`make()` knows every task without the caller importing anything else.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

# Modules whose import registers tasks. A new task is one file plus one line here.
_MODULES = ("sim.pointmass", "sim.rope", "sim.rope_beads")


class UnknownTaskError(ValueError):
    """Raised for a task id that is not registered; the message lists the known ids."""


@dataclass(frozen=True)
class TaskInfo:
    task_id: str
    factory: Callable[..., Any]
    description: str
    tags: tuple[str, ...] = field(default_factory=tuple)


_REGISTRY: dict[str, TaskInfo] = {}
_loaded = False


def register(task_id: str, factory: Callable[..., Any], description: str, tags=()) -> None:
    if task_id in _REGISTRY and _REGISTRY[task_id].factory is not factory:
        raise ValueError(f"task id {task_id!r} is registered twice")
    _REGISTRY[task_id] = TaskInfo(task_id, factory, description, tuple(tags))


def _load_all() -> None:
    global _loaded
    if _loaded:
        return
    for name in _MODULES:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:  # a task module not written yet must not break the others
            if e.name != name:
                raise
    _loaded = True


def task_ids() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def task_info(task_id: str) -> TaskInfo:
    _load_all()
    if task_id not in _REGISTRY:
        raise UnknownTaskError(f"unknown task {task_id!r}; known tasks: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[task_id]


def make(task_id: str, **kwargs):
    """Build the task `task_id`; keyword arguments go to its factory (e.g. `image_size`)."""
    return task_info(task_id).factory(**kwargs)
