"""Tasks: simulators, rendering, ground-truth state and the task registry.

`sim.make(task_id)` builds any registered task; `sim.task_ids()` lists them.
"""
import os

# headless rendering (Mesa EGL) unless the user chose; must precede the first `import mujoco`
os.environ.setdefault("MUJOCO_GL", "egl")

from sim.registry import UnknownTaskError, make, register, task_ids, task_info

__all__ = ["UnknownTaskError", "make", "register", "task_ids", "task_info"]
