"""Localisation: which graph node the agent is at, from its current image alone.

The current observation is encoded with the run's local-metric encoder e(·); the k nearest node
embeddings (faiss, `RunModels.search`) are re-scored with the local metric f = h(e(x), e(node)) and the
node with the smallest f wins. The oracle localises by ground-truth state instead
(`eval.oracle_graph.StateLocaliser`).
"""
from __future__ import annotations

import numpy as np

from eval.models import RunModels


class LocalMetricLocaliser:
    uses_state = False

    def __init__(self, models: RunModels, k: int = 16):
        self.m = models
        self.k = int(k)
        self.last_score = float("nan")

    def locate_input(self, x: np.ndarray) -> int:
        """x: one network input batch (1, ...) → node id."""
        e = np.asarray(self.m.local_encode(x), dtype=np.float32)
        _, idx = self.m.search(e, self.k)
        cand = idx[0][idx[0] >= 0]
        f = self.m.local_score(np.repeat(e, len(cand), 0), self.m.graph.embeddings[cand])
        j = int(np.argmin(f))
        self.last_score = float(f[j])
        return int(cand[j])

    def locate(self, obs, info) -> int:
        return self.locate_input(self.m.observe(obs, info))

    def locate_goal(self, goal_obs, goal_state) -> int:
        return self.locate(goal_obs, {"state": goal_state})
