"""Tasks: simulators, rendering, ground-truth state and the task registry.

`sim.make(task_id)` builds any registered task; `sim.task_ids()` lists them.
"""
import os

# headless rendering (Mesa EGL) unless the user chose; must precede the first `import mujoco`
os.environ.setdefault("MUJOCO_GL", "egl")
# Mesa's software rasteriser draws in the calling thread unless the user chose: the images are the same
# bytes, and a 96 px frame costs less than handing it to rasteriser threads (~14 % of the CPU of 1500
# point-maze steps, farm-bench, 5 runs; a process per core already keeps the cores busy)
os.environ.setdefault("LP_NUM_THREADS", "0")

from sim.registry import (MANIPULATION, NAVIGATION, TIER_ORDER, TaskTraits, UnknownTaskError, data_task, make, register,
                          task_ids, task_info, traits, unregister)

__all__ = ["MANIPULATION", "NAVIGATION", "TIER_ORDER", "TaskTraits", "UnknownTaskError", "data_task", "make", "register",
           "task_ids", "task_info", "traits", "unregister"]

try:  # gymnasium ids plan2vec/<task>-v1 for every task (sim/gym_env.py); sim itself works without gymnasium
    from sim import gym_env as _gym_env  # noqa: E402,F401
except ModuleNotFoundError as _e:
    if _e.name != "gymnasium":
        raise
