"""Tasks: simulators, rendering, ground-truth state and the task registry.

`sim.make(task_id)` builds any registered task; `sim.task_ids()` lists them.
"""
from sim.registry import UnknownTaskError, make, register, task_ids, task_info

__all__ = ["UnknownTaskError", "make", "register", "task_ids", "task_info"]
