"""The one registry of task ids, used by collect/, plan2vec/ and eval/.

A task module calls `register(...)` at import; `_MODULES` lists the modules to import so that
`make()` knows every task without the caller importing anything else.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

# Modules whose import registers tasks. A new task is one file plus one line here.
_MODULES = ("sim.pointmass", "sim.rope", "sim.rope_beads", "sim.pointmaze")


class UnknownTaskError(ValueError):
    """Raised for a task id that is not registered; the message lists the known ids."""


@dataclass(frozen=True)
class TaskTraits:
    """What the rest of the pipeline asks of a task family (collect/, plan2vec/ and eval/ read these;
    nothing outside sim/ branches on a task id)."""

    family: str
    """'navigation' (an agent at a position in free space: point mass) or 'manipulation' (rope)"""
    collect_policy: str
    """passive random policy of collect/policies.py: 'sticky-uniform' or 'rope-pick-place'"""
    shard_frames: int
    """frames per data-set shard (small where a frame is slow to make, so resume is fine-grained)"""
    episodes: str
    """evaluation-episode generator of eval/episodes.py: 'free-space' (start and goal uniform in free
    space, geodesic apart), 'ogbench-tasks' (OGBench's five tasks of a maze), 'pick-place-moves' (goal =
    start after 2-6 random moves) or 'pick-place-far' (goal = start after 10-20 random moves, far from it
    and reached by the oracle)"""
    path_cost: str
    """SPL path length per decision step: 'position' (‖Δ position‖, metres) or 'step' (1 per decision)"""
    inverse_model: str
    """default architecture of the learned servo: 'regress' (CNN → action) or 'heatmap' (pick/place maps)"""
    inverse_steps: int | None = None
    """optimiser steps of the learned servo's inverse model where the architecture's default (1000 regress,
    1500 heatmap: eval/inverse_model.py) is too few for the task's images; chosen on its dev episodes (None:
    the default)"""
    position_dims: int = 0
    """state[:position_dims] is the agent's position (navigation); 0 where there is no single position"""
    mirror_symmetric: bool = False
    """the state is a keypoint chain without head or tail (its reverse is the same state)"""
    grid_frames: int = 20000
    """frames of the task's default data set (the main job's and the leaderboard grid's)"""
    data_task: str = ""
    """the task whose data sets this one learns from ('' = its own id). A task that differs from another
    only in its evaluation episodes (rope-far from rope: the same env, collection policy and seeds) names
    it: a collection's shards do not depend on the task id, but its meta.json ("task", in the data set's
    resume identity) and default folder `data/<task>-n<frames>-s<seed>` do. Read through `data_task()`: the
    closed loop's and the grid's default data set, graph run and inverse model are those of the named task,
    and the closed loop accepts its data sets (docs/ROPE.md, "The far-goal tier")"""


NAVIGATION = TaskTraits(family="navigation", collect_policy="sticky-uniform", shard_frames=1000,
                        episodes="free-space", path_cost="position", inverse_model="regress", position_dims=2)
MANIPULATION = TaskTraits(family="manipulation", collect_policy="rope-pick-place", shard_frames=100,
                          episodes="pick-place-moves", path_cost="step", inverse_model="heatmap",
                          mirror_symmetric=True, grid_frames=5000)  # a rope frame costs ~0.3 s to make


# The benchmark's tiers in the order tables show them (../BENCHMARK.md, "Tiers"): the mazes are the headline
TIER_ORDER = ("mazes", "rooms", "rope")


@dataclass(frozen=True)
class TaskInfo:
    task_id: str
    factory: Callable[..., Any]
    description: str
    tags: tuple[str, ...] = field(default_factory=tuple)
    traits: TaskTraits = NAVIGATION
    tier: str = ""
    """the tier the task belongs to (one of TIER_ORDER; '' for a task outside the benchmark's tiers)"""


_REGISTRY: dict[str, TaskInfo] = {}
_loaded = False


def register(task_id: str, factory: Callable[..., Any], description: str, tags=(),
             traits: TaskTraits | None = None, tier: str = "") -> None:
    """Register `factory(**kwargs) -> Env` under `task_id`; `traits` say how the pipeline treats it, `tier`
    where the tables show it (one of TIER_ORDER, or '' for a task of your own)."""
    if task_id in _REGISTRY and _REGISTRY[task_id].factory is not factory:
        raise ValueError(f"task id {task_id!r} is registered twice")
    if traits is None:
        raise ValueError(f"task {task_id!r}: register it with traits (sim.registry.NAVIGATION, MANIPULATION "
                         "or a TaskTraits of its own)")
    if tier and tier not in TIER_ORDER:
        raise ValueError(f"task {task_id!r}: unknown tier {tier!r}; known tiers: {', '.join(TIER_ORDER)}")
    _REGISTRY[task_id] = TaskInfo(task_id, factory, description, tuple(tags), traits, tier)


def unregister(task_id: str) -> None:
    """Remove a task (tests that register a temporary one)."""
    _REGISTRY.pop(task_id, None)


def traits(task_id: str) -> TaskTraits:
    """The traits of a registered task (raises UnknownTaskError for an unknown id)."""
    return task_info(task_id).traits


def data_task(task_id: str) -> str:
    """The task whose data sets (and so graph runs and learned models) `task_id` learns from: its
    `data_task` trait, or the task itself."""
    return traits(task_id).data_task or task_id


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


def task_order(task_id: str) -> tuple[int, int]:
    """Where tables show a task: by tier (TIER_ORDER; tasks without one after them), then in the order the
    task modules register them (the rooms open → four rooms, the mazes medium → giant); unknown ids last."""
    _load_all()
    if task_id not in _REGISTRY:
        return (len(TIER_ORDER) + 1, 0)
    tier = _REGISTRY[task_id].tier
    return (TIER_ORDER.index(tier) if tier in TIER_ORDER else len(TIER_ORDER), list(_REGISTRY).index(task_id))


def task_info(task_id: str) -> TaskInfo:
    _load_all()
    if task_id not in _REGISTRY:
        raise UnknownTaskError(f"unknown task {task_id!r}; known tasks: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[task_id]


def make(task_id: str, **kwargs):
    """Build the task `task_id`; keyword arguments go to its factory (e.g. `image_size`). The env's
    `task_id` is the registered id (one factory may serve several ids)."""
    env = task_info(task_id).factory(**kwargs)
    env.task_id = task_id
    return env
