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
    retries = 0  # its picks are keypoints: it never misses the rope

    def act(self, env, obs, info, wp: Waypoint, attempt: int = 0) -> np.ndarray:
        return np.asarray(env.oracle_action(wp.state), dtype=np.float64)

    def act_many(self, envs, obs, infos, wps, attempts=None) -> list[np.ndarray]:
        return [self.act(e, o, i, w) for e, o, i, w in zip(envs, obs, infos, wps)]


class LearnedServo:
    name = "learned"

    def __init__(self, model, obs_kind: str = "image", retries: int = 0):
        self.model = model
        self.obs_kind = obs_kind
        self.retries = int(retries) if getattr(model, "has_candidates", False) else 0
        """after a frame that repeated (a missed pick), the attempt-th candidate action, up to this many
        (`ClosedLoopConfig.servo_retries`; 0 for a model without candidates)"""
        self.batched = False
        """`act_many` predicts a batch with one call (set by the evaluation once `batch_invariant` holds for
        the model); False: one call per episode"""

    def _inputs(self, obs, info, wp: Waypoint) -> tuple[np.ndarray, np.ndarray]:
        if self.obs_kind == "image":
            return obs[None], wp.image[None]
        return np.asarray(info["state"], np.float32)[None], np.asarray(wp.state, np.float32)[None]

    def _predict(self, current, target, attempts) -> np.ndarray:
        if self.retries and any(attempts):
            return self.model.predict(current, target, attempts=attempts)
        return self.model.predict(current, target)

    def act(self, env, obs, info, wp: Waypoint, attempt: int = 0) -> np.ndarray:
        return self._predict(*self._inputs(obs, info, wp), [attempt])[0]

    def act_many(self, envs, obs, infos, wps, attempts=None) -> list[np.ndarray]:
        """The actions of several episodes (the lockstep's live ones): one model call when batched.
        attempts: per episode, the candidate to take (0: the plain prediction; `retries`)."""
        attempts = [0] * len(obs) if attempts is None else list(attempts)
        if len(obs) == 1 or not self.batched:
            return [self.act(e, o, i, w, k) for e, o, i, w, k in zip(envs, obs, infos, wps, attempts)]
        from plan2vec.nets import batch_of_ones
        pairs = [self._inputs(o, i, w) for o, i, w in zip(obs, infos, wps)]
        with batch_of_ones():
            a = self._predict(np.concatenate([c for c, _ in pairs]), np.concatenate([t for _, t in pairs]), attempts)
        return list(a)


def make_servo(name: str, inverse_model_path: Path | None = None, device: str = "auto", retries: int = 0,
               tta: bool = False):
    """tta: the heatmap model averages its maps over the symmetries of the square (`servo_tta`); other
    models have no such option and refuse it"""
    if name == "oracle":
        return OracleServo()
    if name == "learned":
        if inverse_model_path is None or not Path(inverse_model_path).exists():
            raise FileNotFoundError(f"{inverse_model_path}: no inverse model for the learned servo "
                                    "(train it with `python -m eval.inverse_model --data DIR --out RUN`)")
        from eval.inverse_model import InverseModel
        m = InverseModel.load(inverse_model_path, device)
        obs_kind = "image" if len(m.obs_shape) == 3 else "state"
        if tta:
            if not hasattr(m, "tta"):
                raise ValueError(f"{inverse_model_path}: test-time augmentation (servo_tta) needs the heatmap "
                                 "pick-and-place model")
            m.tta = True
        return LearnedServo(m, obs_kind, retries)
    raise ValueError(f"unknown servo {name!r}; known: {', '.join(SERVOS)}")
