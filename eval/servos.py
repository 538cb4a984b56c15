"""Servos: the low-level controller that moves the agent toward the planned waypoint for one step.

- `oracle`: `env.oracle_action(waypoint state)` — a privileged controller on the simulator state toward
  the waypoint frame's recorded state (the goal state for the final approach). It isolates planning.
- `learned`: the inverse model (`eval.inverse_model`) on (current image, waypoint image) — the waypoint
  frame's data-set image, or the goal image for the final approach. This is the end-to-end number.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

SERVOS = ("learned", "oracle")


@dataclass
class Waypoint:
    """Where the servo should go: a graph node (its data-set frame) or the goal (node == GOAL)."""

    node: int
    frame: int
    image: np.ndarray
    state: np.ndarray
    is_goal: bool


class OracleServo:
    name = "oracle"

    def act(self, env, obs, info, wp: Waypoint) -> np.ndarray:
        return np.asarray(env.oracle_action(wp.state), dtype=np.float64)


class LearnedServo:
    name = "learned"

    def __init__(self, model, obs_kind: str = "image"):
        self.model = model
        self.obs_kind = obs_kind

    def act(self, env, obs, info, wp: Waypoint) -> np.ndarray:
        if self.obs_kind == "image":
            cur, tgt = obs[None], wp.image[None]
        else:
            cur = np.asarray(info["state"], np.float32)[None]
            tgt = np.asarray(wp.state, np.float32)[None]
        return self.model.predict(cur, tgt)[0]


def make_servo(name: str, inverse_model_path: Path | None = None, device: str = "auto"):
    if name == "oracle":
        return OracleServo()
    if name == "learned":
        if inverse_model_path is None or not Path(inverse_model_path).exists():
            raise FileNotFoundError(f"{inverse_model_path}: no inverse model for the learned servo "
                                    "(train it with `python -m eval.inverse_model --data DIR --out RUN`)")
        from eval.inverse_model import InverseModel
        m = InverseModel.load(inverse_model_path, device)
        obs_kind = "image" if len(m.obs_shape) == 3 else "state"
        return LearnedServo(m, obs_kind)
    raise ValueError(f"unknown servo {name!r}; known: {', '.join(SERVOS)}")
