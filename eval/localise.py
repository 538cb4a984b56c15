"""Localisation: which graph node the agent is at, from its current image alone.

The current observation is encoded with the run's local-metric encoder e(·); the k nearest node
embeddings (faiss, `RunModels.search`) are re-scored with the local metric f = h(e(x), e(node)) and the
node with the smallest f wins. The oracle localises by ground-truth state instead
(`eval.oracle_graph.StateLocaliser`).
"""
from __future__ import annotations

import numpy as np

from eval.models import RunModels


SEARCH_BATCH = 16  # queries per faiss call: below faiss's BLAS threshold (20) a flat search takes each query
# alone, so a batch finds what single queries find (above it distances are computed as one matrix product)


class LocalMetricLocaliser:
    uses_state = False

    def __init__(self, models: RunModels, k: int = 16):
        self.m = models
        self.k = int(k)
        self.last_score = float("nan")
        self.batched = False
        """`locate_many` encodes a batch with one call (set by the evaluation once `batch_invariant` holds
        for the encoder); False: one call per observation"""

    def _best(self, e: np.ndarray, idx: np.ndarray) -> int:
        """e (1, D), its faiss candidates idx (k,) → the candidate with the smallest local metric f."""
        cand = idx[idx >= 0]
        f = self.m.local_score(np.repeat(e, len(cand), 0), self.m.graph.embeddings[cand])
        j = int(np.argmin(f))
        self.last_score = float(f[j])
        return int(cand[j])

    def locate_input(self, x: np.ndarray) -> int:
        """x: one network input batch (1, ...) → node id."""
        e = np.asarray(self.m.local_encode(x), dtype=np.float32)
        _, idx = self.m.search(e, self.k)
        return self._best(e, idx[0])

    def locate(self, obs, info) -> int:
        return self.locate_input(self.m.observe(obs, info))

    def locate_many(self, obs: list, infos: list) -> list[int]:
        """The nodes of several observations (the lockstep's live episodes): one encoder call, faiss in
        batches of SEARCH_BATCH, the re-scoring per observation (as `locate` does it)."""
        if len(obs) == 1 or not self.batched:
            return [self.locate(o, i) for o, i in zip(obs, infos)]
        from plan2vec.nets import batch_of_ones
        x = np.concatenate([self.m.observe(o, i) for o, i in zip(obs, infos)])
        with batch_of_ones():
            e = np.asarray(self.m.local_encode(x), dtype=np.float32)
        out = []
        for s in range(0, len(e), SEARCH_BATCH):
            _, idx = self.m.search(e[s:s + SEARCH_BATCH], self.k)
            out += [self._best(e[s + r][None], row) for r, row in enumerate(idx)]
        return out

    def locate_goal(self, goal_obs, goal_state) -> int:
        return self.locate(goal_obs, {"state": goal_state})
