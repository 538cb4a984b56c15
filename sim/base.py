"""The interface every task implements (see docs/ARCHITECTURE.md, "Task contract")."""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np


class Env(ABC):
    """Gymnasium-style task with images as observations and ground-truth state in `info`.

    Subclasses set: task_id, image_size, action_dim, action_low, action_high, state_dim,
    success_threshold, episode_length.
    """

    task_id: str
    image_size: int = 64
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    state_dim: int
    success_threshold: float
    episode_length: int

    @abstractmethod
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode. options: {"start": reset spec, "goal_state": array}."""

    @abstractmethod
    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply one decision step; returns (obs, reward, terminated, truncated, info)."""

    @abstractmethod
    def reset_spec(self) -> dict:
        """JSON-serialisable dict that `reset(options={"start": spec})` restores exactly."""

    @abstractmethod
    def state_distance(self, a, b) -> np.ndarray | float:
        """Task distance between ground-truth states; broadcasts over leading axes."""

    @abstractmethod
    def oracle_action(self, target_state) -> np.ndarray:
        """Privileged controller on the simulator state toward `target_state` (oracle servo only)."""

    def render_state(self, state) -> np.ndarray:
        """Image of an arbitrary state without disturbing the episode (where the task can)."""
        raise NotImplementedError(f"{self.task_id} cannot render an arbitrary state")

    def close(self) -> None:
        pass

    # helpers shared by tasks
    def check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.action_dim,):
            raise ValueError(f"{self.task_id}: action must have shape ({self.action_dim},), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{self.task_id}: action has non-finite values: {a}")
        return np.clip(a, self.action_low, self.action_high)

    def make_info(self, state: np.ndarray, goal_state: np.ndarray, **extra: Any) -> dict:
        d = float(self.state_distance(state, goal_state))
        info = {"state": state.copy(), "goal_state": goal_state.copy(), "distance": d,
                "success": bool(d < self.success_threshold)}
        info.update(extra)
        return info
