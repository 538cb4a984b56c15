"""Passive random data-collection policies, one per task family, and per-task collection settings.

A policy has `reset(obs, info)` and `act(obs, info) -> action`; it may read the ground-truth state in
`info` (collection is privileged; learning methods never see the policy).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


class PointMassRandomPolicy:
    """Random actions held for a random duration ("sticky" uniform noise).

    Each new action is uniform in [-1, 1]^2 and is held for 1–HOLD_MAX decision steps. Holding makes
    the walk travel (a per-step random walk would diffuse only ~sqrt(T) steps), so episodes that start
    uniformly in free space cross rooms, slide along walls and pass through doorways.
    """

    HOLD_MAX = 6

    def __init__(self, env, rng: np.random.Generator):
        self.env, self.rng = env, rng
        self._a, self._left = np.zeros(2), 0

    def reset(self, obs, info) -> None:
        self._left = 0

    def act(self, obs, info) -> np.ndarray:
        if self._left == 0:
            self._a = self.rng.uniform(-1.0, 1.0, size=2)
            self._left = int(self.rng.integers(1, self.HOLD_MAX + 1))
        self._left -= 1
        return self._a.copy()


def _rope_policy(env, rng):
    from collect.rope_policy import RopeRandomPolicy
    return RopeRandomPolicy(env, rng)


@dataclass(frozen=True)
class CollectionSettings:
    policy: Callable  # (env, rng) -> policy
    shard_frames: int  # frames per shard: small enough that progress and resume are fine-grained


# policy name (a task trait, sim.traits(task).collect_policy) -> (env, rng) -> policy
POLICIES: dict[str, Callable] = {"sticky-uniform": PointMassRandomPolicy, "rope-pick-place": _rope_policy}


def settings_for(task_id: str) -> CollectionSettings:
    """The task's collection policy and shard size, as its traits name them."""
    import sim
    t = sim.traits(task_id)
    if t.collect_policy not in POLICIES:
        raise ValueError(f"task {task_id!r}: its traits name collection policy {t.collect_policy!r}; known: "
                         f"{', '.join(POLICIES)} (add one in collect/policies.py)")
    return CollectionSettings(POLICIES[t.collect_policy], shard_frames=int(t.shard_frames))
