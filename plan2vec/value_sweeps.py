"""Value iteration proper: Bellman targets of every graph node for a batch of goals (min-plus sweeps).

The planning game (plan2vec/planning_game.py) forms targets only along sampled games, so on a large graph
most (node, goal) pairs never get one and values cross the graph's diameter one hop per target refresh.
Here one step of value iteration is applied to the whole graph at once for G goals:

    y_{k+1}(x, g) = min_{x' ∈ n(x)} [ cost(x, x') + γ · y_k(x', g) ],   y_k(g, g) = 0,

a sparse min-plus product of the edge-cost matrix with the (N, G) value table. Starting from the node-latent
cache, y_0(x, g) = ‖z̄[x] − z̄[g]‖ (φ_target), K sweeps give the K-step look-ahead targets (bootstrapped
beyond K hops). With `sweeps=0` the sweeps run to their fixed point: y is then the exact cost-to-go on the
graph (γ = 1), computed by Dijkstra from each goal (the same fixed point, far cheaper than Bellman–Ford
sweeps; the graph is symmetric, so the distance from g is the distance to g). `tests/test_planning.py`
checks that the sweeps converge to it.

Costs are the planning game's normalised edge costs (planning_game.edge_costs: mean 1, "mean hops").
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra


def min_plus_sweep(cost: sp.csr_matrix, y: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """One Bellman backup for every node: out[x] = min_{x'} cost[x, x'] + γ·y[x'] over x's edges.

    cost: (N, N) CSR with sorted indices, no self-loops; y: (N,) or (N, G) float. A node without edges
    gets +inf. Returns an array of y's shape (float32)."""
    y = np.asarray(y, dtype=np.float32)
    flat = y.ndim == 1
    y2 = y[:, None] if flat else y
    n = cost.shape[0]
    out = np.full(y2.shape, np.inf, dtype=np.float32)
    deg = np.diff(cost.indptr)
    rows = np.flatnonzero(deg > 0)
    if len(rows):
        cand = cost.data.astype(np.float32)[:, None] + np.float32(gamma) * y2[cost.indices]
        # reduceat over the non-empty rows only (an empty segment would return the next row's value)
        out[rows] = np.minimum.reduceat(cand, cost.indptr[rows], axis=0)
    assert out.shape[0] == n
    return out[:, 0] if flat else out


def goal_values(cost: sp.csr_matrix, goals: np.ndarray, sweeps: int = 0, init: np.ndarray | None = None,
                gamma: float = 1.0) -> np.ndarray:
    """Value-iteration targets y(x, g) for every node x and each goal: (G, N) float32 (+inf: unreachable).

    sweeps=0: the fixed point — the exact cost-to-go d (Dijkstra from each goal), discounted: (1 − γ^d)/(1 − γ).
    sweeps=K>0: K min-plus sweeps from `init` (G, N) (the cached V̄(x, g)); the goal's own value is 0."""
    goals = np.asarray(goals, dtype=np.int64)
    if sweeps == 0:
        d = dijkstra(cost, directed=True, indices=goals)
        return discounted(d, gamma).astype(np.float32)
    if sweeps < 0:
        raise ValueError(f"sweeps must be >= 0, got {sweeps}")
    if init is None or init.shape != (len(goals), cost.shape[0]):
        raise ValueError(f"K-step sweeps need init values of shape {(len(goals), cost.shape[0])}")
    cols = np.arange(len(goals))
    y = np.ascontiguousarray(np.asarray(init, dtype=np.float32).T)  # (N, G): one gather per edge for all goals
    y[goals, cols] = 0.0
    for _ in range(sweeps):
        y = min_plus_sweep(cost, y, gamma)
        y[goals, cols] = 0.0
    return np.ascontiguousarray(y.T)


def discounted(d, gamma: float):
    """The discounted cost-to-go of a path of cost d with γ per unit of cost: Σ_{k<d} γ^k = (1 − γ^d)/(1 − γ)
    (d itself for γ = 1; exact for binary costs, where d is the hop count). It compresses far distances
    (d = 60 hops → 45 at γ = 0.99), as the planning game's own discounted targets do."""
    d = np.asarray(d, dtype=np.float64)
    if gamma >= 1.0:
        return d
    return np.where(np.isfinite(d), (1.0 - np.power(gamma, d)) / (1.0 - gamma), np.inf)


def latent_values(latents, goals: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """V̄(x, g) = ‖z[x] − z[g]‖ for every node and each goal: (G, N) float32 (the sweeps' y_0)."""
    z = np.asarray(latents, dtype=np.float32)
    zg = z[np.asarray(goals, dtype=np.int64)]
    out = np.empty((len(zg), len(z)), dtype=np.float32)
    for s in range(0, len(z), chunk):
        d = z[s:s + chunk, None, :] - zg[None]
        out[:, s:s + chunk] = np.sqrt((d * d).sum(-1)).T
    return out


class GoalBank:
    """The last `capacity` goals' target rows (a replay buffer over goals): goals (M,), values (M, N)."""

    def __init__(self, capacity: int, n_nodes: int, allowed: np.ndarray | None = None):
        self.capacity, self.n = int(capacity), int(n_nodes)
        self.allowed = np.arange(self.n) if allowed is None else np.asarray(allowed, dtype=np.int64)
        self.goals = np.zeros(self.capacity, np.int64)
        self.values = np.zeros((self.capacity, self.n), np.float32)
        self.size = 0
        self._head = 0

    def __len__(self) -> int:
        return self.size

    def add(self, goals: np.ndarray, values: np.ndarray) -> None:
        for g, v in zip(np.asarray(goals), np.asarray(values)):
            self.goals[self._head], self.values[self._head] = g, v
            self._head = (self._head + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator):
        """Up to `batch` (x, g, y) triples: a stored goal g and a node x of `allowed` (the nodes games may start
        at), both uniform; pairs in different components (y = inf) are dropped. Returns (x, g, y)."""
        if self.size == 0:
            raise ValueError("the goal bank is empty")
        j = rng.integers(self.size, size=batch)
        x = self.allowed[rng.integers(len(self.allowed), size=batch)]
        y = self.values[j, x]
        ok = np.isfinite(y)
        return x[ok], self.goals[j[ok]], y[ok]
