"""Random pick-and-place policy for the rope: every pick lands on the rope.

Privileged (reads the ground-truth keypoints in `info["state"]`), as data collection may be.
"""
from __future__ import annotations

import numpy as np

from sim.rope import random_pick_place


class RopeRandomPolicy:
    """Pick a uniformly chosen keypoint (plus Gaussian noise of `pick_noise` m, clipped at 2 sigma,
    well inside the env's grasp radius) and place it uniformly in the annulus 0.02..max_disp m
    around the pick, restricted to the place bounds (see `sim.rope.random_pick_place`)."""

    def __init__(self, env, rng: np.random.Generator, max_disp: float = 0.12, pick_noise: float = 0.003):
        self.env, self.rng = env, rng
        self.max_disp, self.pick_noise = float(max_disp), float(pick_noise)

    def reset(self, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        keypoints = np.asarray(info["state"], dtype=np.float64).reshape(-1, 2)
        return random_pick_place(keypoints, self.rng, max_disp=self.max_disp, pick_noise=self.pick_noise)
