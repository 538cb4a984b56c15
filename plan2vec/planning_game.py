"""The imagined planning game on the data set's graph and its value-iteration targets (Algorithms 2, 3).

Everything here is numpy over node ids and is vectorised over games: a round plays `n_games` games in
lockstep for at most `horizon` hops on the padded neighbour table of the CSR graph, scoring neighbours
with V(x', g) = ‖z[x'] − z[g]‖ on cached node latents z (the trainer refreshes them from the target
copy of φ once per epoch, so no network call happens inside a game).

Conventions (one place):
- reached(x*, g)  ⇔  x* == g or g is a graph neighbour of x* (the full graph, see `GraphTables`).
- Choice: hard x* = argmin_{x'∈n(x)} V(x', g) (ε-greedy in the game); soft: x* ~ w = softmax(−V(x'_i, g)/T).
- Bellman target  y = cost(x, x*) + γ·G(x*, g)                          (hard)
                  y = Σ_i w_i·(cost(x, x'_i) + γ·G(x'_i, g))            (soft, all graph neighbours x'_i)
  goal term G(x', g) = V_target(x', g) = ‖z̄[x'] − z̄[g]‖ until x' reached g; then the exact cost of the
  hop left, cost(x', g) (0 when x' == g), with terminal='last_hop' (default), or 0 with terminal='zero'
  (Algorithm 2 as written; V then is flat within two hops of every goal, see `goal_term`).
  T → 0 gives the hard target exactly. Rewards: 'binary' costs 1 per hop (nothing once at the goal),
  'local_metric' the edge's f, 'gt' the simulator state distance of the hop (a control).
- Costs are normalised by the graph's mean edge cost, so V is in "mean hops" for every reward and one
  temperature, learning rate and loss scale fit all three rewards (a constant scale: plans are unchanged).
- Hindsight: a played path p_0..p_L (with the goal appended when the game reached it) also yields
  `hindsight` transitions per hop whose goal is a later node p_j (j > i). For those the hard x* is the
  greedy choice for the new goal (the soft weights are computed for it), so every stored transition is a
  proper greedy backup and T → 0 of the soft variant matches the hard one exactly; the original-goal
  transitions keep the step the (ε-greedy or Boltzmann) game actually took.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


@dataclass
class PlanningGameConfig:
    """The planning game (Algorithm 2 'hard' / Algorithm 3 'soft') and its value-iteration targets."""

    n_games: int = 64
    """games played in parallel per epoch (~2k played hops, ×(1 + hindsight) transitions)"""
    horizon: int = 50
    """H: hops per game at most (also the hop budget of graph planning success)"""
    epsilon: float = 0.05
    """hard variant: probability of a random neighbour instead of the greedy one"""
    temperature: float = 0.3
    """soft variant: Boltzmann temperature T in units of the mean hop cost (T → 0 recovers hard)"""
    hindsight: int = 4
    """relabelled transitions per played hop (goals = later nodes of the same played path)"""
    gamma: float | None = None
    """discount γ of the Bellman target; default (None): 1.0 for the 'gt' reward, 0.99 otherwise. With
    γ < 1 a back-and-forth over a hop of cost c has the fixed point V = c / (1 − γ): metric costs of
    near-duplicate frames (the mass pinned at a wall: 7 % of the C-maze's gt edge costs < 0.2 mean hops)
    then pull V far below the true cost-to-go there, and greedy paths sink into walls (gt on the C-maze:
    63 % with 0.99, see docs/PLAN2VEC_FIGURES.md); binary costs (1 per hop) never bind"""
    terminal: Literal["last_hop", "zero"] = "last_hop"
    """goal term once x* reached g: 'last_hop' = cost(x*, g) (exact), 'zero' = 0 (Algorithm 2 as written)"""
    max_degree: int = 128
    """the game moves along at most this many lowest-cost edges per node (the reached test uses all)"""


def default_gamma(reward: str) -> float:
    """γ when --game.gamma is not given (see PlanningGameConfig.gamma)."""
    return 1.0 if reward == "gt" else 0.99


# ---------------------------------------------------------------------------------------------
# graph tables
def edge_costs(adj, reward: str, node_states=None, state_distance=None, floor: float = 0.05):
    """Per-edge cost of a hop as a CSR with adj's sparsity, normalised to mean 1; returns (cost, scale).

    reward: 'binary' (1 per hop), 'local_metric' (the edge value f), 'gt' (state_distance of the hop's
    node states, a control). `scale` is the mean raw cost (the unit V is measured in). Costs are floored
    at `floor` (in mean-hop units) so no hop is free (f ≈ 0 for near-duplicate frames)."""
    adj = _clean(adj)
    rows = np.repeat(np.arange(adj.shape[0]), np.diff(adj.indptr))
    cols = adj.indices
    if reward == "binary":
        raw = np.ones(adj.nnz, dtype=np.float64)
    elif reward == "local_metric":
        raw = np.asarray(adj.data, dtype=np.float64)
    elif reward == "gt":
        if node_states is None or state_distance is None:
            raise ValueError("reward 'gt' needs node_states and state_distance")
        s = np.asarray(node_states)
        raw = np.asarray(state_distance(s[rows], s[cols]), dtype=np.float64)
    else:
        raise ValueError(f"reward must be 'binary', 'gt' or 'local_metric', got {reward!r}")
    if not np.all(np.isfinite(raw)) or np.any(raw < 0):
        raise ValueError(f"reward {reward!r}: edge costs must be finite and >= 0")
    scale = float(raw.mean()) if raw.size and raw.mean() > 0 else 1.0
    c = np.maximum(raw / scale, floor).astype(np.float32)
    return sp.csr_matrix((c, cols.copy(), adj.indptr.copy()), shape=adj.shape), scale


def _clean(adj) -> sp.csr_matrix:
    """CSR with sorted indices and no self-loops."""
    a = sp.csr_matrix(adj, copy=True)
    a = a.tocoo()
    keep = a.row != a.col
    a = sp.csr_matrix((a.data[keep], (a.row[keep], a.col[keep])), shape=a.shape)
    a.sort_indices()
    return a


class GraphTables:
    """Padded neighbour lists of a CSR graph for batched look-ups.

    nbr (N, K) int64 (padding: the node itself), valid (N, K) bool, cost (N, K) float32 edge costs
    (all ones when `cost` is None). With max_degree, a node keeps its max_degree lowest-cost edges in the
    table; `is_edge` / `lookup` always use the whole graph."""

    def __init__(self, adj, cost=None, max_degree: int | None = None):
        a = _clean(adj)
        self.n = n = a.shape[0]
        c = _clean(cost) if cost is not None else sp.csr_matrix((np.ones(a.nnz, np.float32), a.indices, a.indptr), shape=a.shape)
        if c.nnz != a.nnz or not np.array_equal(c.indices, a.indices):
            raise ValueError("cost must have the sparsity pattern of adj")
        self.cost_csr = sp.csr_matrix((c.data.astype(np.float32), a.indices, a.indptr), shape=a.shape)  # whole graph
        rows = np.repeat(np.arange(n), np.diff(a.indptr))
        self._keys = rows.astype(np.int64) * n + a.indices  # sorted: rows ascending, columns sorted within
        self._cost_data = c.data.astype(np.float32)
        order = np.lexsort((c.data, rows))  # by row, then cost ascending
        rank = np.arange(a.nnz) - a.indptr[rows[order]]
        if max_degree:
            keep = rank < max_degree
            order, rank = order[keep], rank[keep]
        deg = np.bincount(rows[order], minlength=n)
        self.max_degree = k = max(int(deg.max()) if n else 1, 1)
        self.nbr = np.repeat(np.arange(n, dtype=np.int64)[:, None], k, 1)
        self.valid = np.zeros((n, k), dtype=bool)
        self.cost = np.zeros((n, k), dtype=np.float32)
        r = rows[order]
        self.nbr[r, rank] = a.indices[order]
        self.valid[r, rank] = True
        self.cost[r, rank] = c.data[order]
        self.degree = deg
        self.labels = connected_components(a, directed=False)[1]

    def lookup(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        """(is_edge, cost) of node pairs a[i]–b[i] (cost 0 where there is no edge); broadcasts."""
        a, b = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
        key = a * self.n + b
        pos = np.searchsorted(self._keys, key).clip(max=max(len(self._keys) - 1, 0))
        hit = self._keys[pos] == key if len(self._keys) else np.zeros(key.shape, bool)
        return hit, np.where(hit, self._cost_data[pos] if len(self._keys) else 0.0, 0.0).astype(np.float32)

    def is_edge(self, a, b) -> np.ndarray:
        return self.lookup(a, b)[0]

    def reached(self, x, g) -> np.ndarray:
        """x == g or g is a graph neighbour of x."""
        return (np.asarray(x) == np.asarray(g)) | self.is_edge(x, g)


# ---------------------------------------------------------------------------------------------
# choices
def neighbour_values(tables: GraphTables, latents: np.ndarray, x: np.ndarray, g: np.ndarray):
    """V(x', g) for every table neighbour x' of x: (B, K) float32 (+inf on padding) and the (B, K) ids."""
    nb = tables.nbr[x]
    d = latents[nb] - latents[g][:, None, :]
    v = np.sqrt((d * d).sum(-1))
    return np.where(tables.valid[x], v, np.inf).astype(np.float32), nb


def boltzmann_weights(v: np.ndarray, temperature: float) -> np.ndarray:
    """softmax(−v / T) along the last axis, zero where v is +inf; T → 0 gives one-hot at the argmin."""
    t = max(float(temperature), 1e-30)
    logits = -v / t
    logits = logits - logits.max(-1, keepdims=True)
    w = np.exp(logits)
    w[~np.isfinite(v)] = 0.0
    return (w / w.sum(-1, keepdims=True)).astype(np.float32)


def choose(v: np.ndarray, variant: str, rng: np.random.Generator, epsilon: float = 0.0,
           temperature: float = 1.0) -> np.ndarray:
    """Column of the chosen neighbour per row of v (B, K), +inf = no neighbour.

    hard: argmin, replaced by a uniformly random valid column with probability ε; soft: a sample of the
    Boltzmann distribution softmax(−v/T) (Gumbel-max, so T → 0 gives the argmin)."""
    valid = np.isfinite(v)
    if variant == "hard":
        col = np.argmin(v, -1)
        if epsilon > 0:
            explore = rng.random(len(v)) < epsilon
            if explore.any():
                u = np.where(valid[explore], rng.random(valid[explore].shape), -1.0)
                col[explore] = np.argmax(u, -1)
        return col
    if variant == "soft":
        t = max(float(temperature), 1e-30)
        gumbel = -np.log(-np.log(rng.random(v.shape).clip(1e-12, 1 - 1e-12)))
        score = np.where(valid, -v / t + gumbel, -np.inf)
        return np.argmax(score, -1)
    raise ValueError(f"variant must be 'hard' or 'soft', got {variant!r}")


# ---------------------------------------------------------------------------------------------
# games
@dataclass
class GameResult:
    paths: np.ndarray  # (G, H + 2) node ids, -1 after the end; p_0 = start; the goal appended when reached
    hops: np.ndarray  # (G,) hops the game took (without the appended goal)
    path_len: np.ndarray  # (G,) hops of `paths` (hops + 1 where the goal was appended)
    reached: np.ndarray  # (G,) bool: reached the goal's neighbourhood within the horizon
    goals: np.ndarray  # (G,)


def play(tables: GraphTables, latents: np.ndarray, starts, goals, horizon: int, variant: str = "hard",
         rng: np.random.Generator | None = None, epsilon: float = 0.0, temperature: float = 1.0,
         avoid_revisits: bool = False) -> GameResult:
    """Play games from starts[i] to goals[i] in lockstep, each for at most `horizon` hops.

    avoid_revisits: never step onto a node the game has visited while an unvisited neighbour exists
    (breaks the two-node oscillations greedy planning falls into at a local minimum of V)."""
    rng = rng or np.random.default_rng(0)
    starts, goals = np.asarray(starts, dtype=np.int64), np.asarray(goals, dtype=np.int64)
    g_n = len(starts)
    paths = np.full((g_n, horizon + 2), -1, dtype=np.int64)
    paths[:, 0] = starts
    cur = starts.copy()
    hops = np.zeros(g_n, dtype=np.int64)
    reached = tables.reached(starts, goals)
    for h in range(horizon):
        act = np.flatnonzero(~reached)
        if act.size == 0:
            break
        v, nb = neighbour_values(tables, latents, cur[act], goals[act])
        if avoid_revisits and h > 0:
            seen = (nb[:, :, None] == paths[act, None, :h + 1]).any(-1)
            fresh = seen & ~(seen | ~np.isfinite(v)).all(-1, keepdims=True)  # all seen: allow revisits
            v = np.where(fresh, np.inf, v)
        col = choose(v, variant, rng, epsilon, temperature)
        nxt = nb[np.arange(act.size), col]
        paths[act, h + 1] = nxt
        cur[act] = nxt
        hops[act] += 1
        reached[act] = tables.reached(nxt, goals[act])
    path_len = hops.copy()
    add = reached & (cur != goals)  # step onto the goal itself: a real edge, informative for hindsight
    paths[add, hops[add] + 1] = goals[add]
    path_len[add] += 1
    return GameResult(paths, hops, path_len, reached, goals)


def sample_pairs(rng: np.random.Generator, n: int, candidates: np.ndarray, labels: np.ndarray):
    """n (start, goal) node pairs drawn uniformly from `candidates`, the goal from the start's connected
    component (labels: component of every node) and different from the start."""
    cand = np.asarray(candidates, dtype=np.int64)
    lab = labels[cand]
    order = np.argsort(lab, kind="stable")
    cand, lab = cand[order], lab[order]
    uniq, first, count = np.unique(lab, return_index=True, return_counts=True)
    ok = count[np.searchsorted(uniq, lab)] >= 2
    if not ok.any():
        raise ValueError("no connected component holds two candidate nodes: the graph has no edges to plan on")
    pool = np.flatnonzero(ok)
    s_pos = pool[rng.integers(len(pool), size=n)]
    k = np.searchsorted(uniq, lab[s_pos])
    lo, size = first[k], count[k]
    off = rng.integers(1, size)  # 1..size-1: never the start itself
    g_pos = lo + (s_pos - lo + off) % size
    return cand[s_pos], cand[g_pos]


# ---------------------------------------------------------------------------------------------
# transitions and the replay buffer
@dataclass
class Transitions:
    x: np.ndarray  # (M,) node
    xs: np.ndarray  # (M,) next node x* (taken or greedy)
    g: np.ndarray  # (M,) goal
    cost: np.ndarray  # (M,) float32 cost(x, x*)
    done: np.ndarray  # (M,) bool reached(x*, g)
    w: np.ndarray | None = None  # (M, K) float32 soft weights over tables.nbr[x]

    def __len__(self) -> int:
        return len(self.x)


def transitions_from_games(tables: GraphTables, latents: np.ndarray, result: GameResult, variant: str,
                           hindsight: int, rng: np.random.Generator, temperature: float = 1.0,
                           chunk: int = 16384) -> Transitions:
    """Original-goal transitions of every played hop plus `hindsight` relabelled ones per hop.

    temperature: the soft variant's T in cost units (the trainer passes cfg.temperature, costs being
    normalised to mean 1)."""
    paths, plen = result.paths, result.path_len
    gi, ii = np.nonzero(np.arange(paths.shape[1])[None, :] < plen[:, None])
    x, xs, g = paths[gi, ii], paths[gi, ii + 1], result.goals[gi]
    if hindsight > 0 and len(gi):
        gh, ih = np.repeat(gi, hindsight), np.repeat(ii, hindsight)
        span = plen[gh] - ih  # later positions i+1 .. plen
        jh = ih + 1 + (rng.random(len(gh)) * span).astype(np.int64).clip(max=span - 1)
        xh, goal_h = paths[gh, ih], paths[gh, jh]
        keep = xh != goal_h  # a path that loops back gives x == g: nothing to learn
        xh, goal_h = xh[keep], goal_h[keep]
    else:
        xh = goal_h = np.zeros(0, dtype=np.int64)
    n_orig = len(x)
    x_all, g_all = np.r_[x, xh], np.r_[g, goal_h]
    xs_all = np.r_[xs, np.zeros(len(xh), dtype=np.int64)]
    w_all = np.zeros((len(x_all), tables.max_degree), np.float32) if variant == "soft" else None
    for s in range(0, len(x_all), chunk):  # greedy choice / soft weights for the goals of the rows
        e = min(s + chunk, len(x_all))
        v, nb = neighbour_values(tables, latents, x_all[s:e], g_all[s:e])
        if w_all is not None:
            w_all[s:e] = boltzmann_weights(v, temperature)
        lo = max(s, n_orig)
        if lo < e:  # relabelled rows: x* = greedy for the new goal
            col = np.argmin(v[lo - s:], -1)
            xs_all[lo:e] = nb[lo - s:][np.arange(e - lo), col]
    _, cost = tables.lookup(x_all, xs_all)
    done = tables.reached(xs_all, g_all)
    return Transitions(x_all, xs_all, g_all, cost, done, w_all)


class ReplayBuffer:
    """Ring buffer of transitions (node ids, costs, done flags and, for 'soft', neighbour weights)."""

    def __init__(self, capacity: int, n_weights: int | None = None):
        self.capacity = int(capacity)
        self.x = np.zeros(capacity, np.int64)
        self.xs = np.zeros(capacity, np.int64)
        self.g = np.zeros(capacity, np.int64)
        self.cost = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, bool)
        self.w = np.zeros((capacity, n_weights), np.float32) if n_weights else None
        self.size = 0
        self._head = 0

    def __len__(self) -> int:
        return self.size

    def clear(self) -> None:
        self.size = 0
        self._head = 0

    def add(self, t: Transitions) -> None:
        m = len(t)
        if m > self.capacity:  # keep the newest
            sel = slice(m - self.capacity, m)
            t = Transitions(t.x[sel], t.xs[sel], t.g[sel], t.cost[sel], t.done[sel], None if t.w is None else t.w[sel])
            m = self.capacity
        idx = (self._head + np.arange(m)) % self.capacity
        self.x[idx], self.xs[idx], self.g[idx], self.cost[idx], self.done[idx] = t.x, t.xs, t.g, t.cost, t.done
        if self.w is not None:
            if t.w is None:
                raise ValueError("this buffer stores soft weights; the transitions have none")
            self.w[idx] = t.w
        self._head = (self._head + m) % self.capacity
        self.size = min(self.size + m, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> Transitions:
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        i = rng.integers(self.size, size=batch)
        return Transitions(self.x[i], self.xs[i], self.g[i], self.cost[i], self.done[i],
                           None if self.w is None else self.w[i])


def goal_term(tables: GraphTables, target_latents: np.ndarray, xs: np.ndarray, g: np.ndarray,
              terminal: str = "last_hop") -> np.ndarray:
    """The bootstrap term of the target for next node(s) xs and goal(s) g (broadcasting).

    V_target(xs, g) = ‖z[xs] − z[g]‖ while xs has not reached g; once it has: 0 with terminal='zero'
    (Algorithm 2 as written), or with terminal='last_hop' the exact cost of the one hop left,
    cost(xs, g) (0 when xs == g). With 'zero', V is flat within two hops of every goal (all those nodes
    get target cost(x, x*)) and one hop short of the cost-to-go elsewhere; 'last_hop' makes V the
    cost-to-go itself. Graph planning success was the same with both (open room, binary, 3000 updates:
    100 / 90.4 % plain for 'zero', 100 / 89.2 % for 'last_hop')."""
    xs, g = np.broadcast_arrays(np.asarray(xs), np.asarray(g))
    d = target_latents[xs] - target_latents[g]
    v = np.sqrt((d * d).sum(-1))
    edge, last = tables.lookup(xs, g)
    done = edge | (xs == g)
    if terminal == "zero":
        return np.where(done, 0.0, v)
    if terminal == "last_hop":
        return np.where(done, np.where(xs == g, 0.0, last), v)
    raise ValueError(f"terminal must be 'zero' or 'last_hop', got {terminal!r}")


def bellman_targets(t: Transitions, tables: GraphTables, target_latents: np.ndarray, gamma: float,
                    variant: str, terminal: str = "last_hop") -> np.ndarray:
    """The value-iteration regression targets y (B,) float32 (see the module docstring, `goal_term`)."""
    if variant == "hard":
        return (t.cost + gamma * goal_term(tables, target_latents, t.xs, t.g, terminal)).astype(np.float32)
    if variant == "soft":
        if t.w is None:
            raise ValueError("soft targets need the stored neighbour weights")
        nb = tables.nbr[t.x]
        per = tables.cost[t.x] + gamma * goal_term(tables, target_latents, nb, t.g[:, None], terminal)
        return (t.w * np.where(tables.valid[t.x], per, 0.0)).sum(-1).astype(np.float32)
    raise ValueError(f"variant must be 'hard' or 'soft', got {variant!r}")


# ---------------------------------------------------------------------------------------------
# the graph's hop range (what the value-iteration budget follows)
HOP_RANGE_SOURCES, HOP_RANGE_SEED, HOP_RANGE_QUANTILE = 32, 0, 0.99


def hop_range(adj, sources: int = HOP_RANGE_SOURCES, seed: int = HOP_RANGE_SEED,
              quantile: float = HOP_RANGE_QUANTILE) -> dict:
    """How many hops values must travel on this graph: breadth-first hop counts from `sources` nodes drawn
    with `seed` to every node they reach; returns dict(p99 = the `quantile` of those counts (the graph's
    hop diameter, robust to one far node), max, p50, sources, seed). The draw depends on the graph alone, so
    one graph always gets one budget. Cost: `sources` breadth-first searches (~0.1 s each at 100k nodes)."""
    from scipy.sparse.csgraph import shortest_path

    a = sp.csr_matrix(adj)
    n = a.shape[0]
    if n == 0:
        raise ValueError("hop_range: the graph has no nodes")
    if sources < 1:
        raise ValueError(f"hop_range: sources must be >= 1, got {sources}")
    src = np.random.default_rng(seed).choice(n, size=min(sources, n), replace=False)
    d = shortest_path(a, unweighted=True, directed=False, indices=src)
    d = d[np.isfinite(d) & (d > 0)]
    if d.size == 0:
        return {"p99": 0.0, "max": 0.0, "p50": 0.0, "sources": int(len(src)), "seed": seed, "quantile": quantile}
    return {"p99": float(np.quantile(d, quantile)), "max": float(d.max()), "p50": float(np.median(d)),
            "sources": int(len(src)), "seed": seed, "quantile": quantile}


# ---------------------------------------------------------------------------------------------
# graph planning success (the reusable score)
def graph_planning_success(adj, node_latents, starts, goals, horizon: int, tables: GraphTables | None = None,
                           avoid_revisits: bool = True) -> dict:
    """Greedy planning on the graph with V(x, g) = ‖z[x] − z[g]‖: from each start, step to the neighbour
    with the smallest V until the goal's neighbourhood (goal or a graph neighbour of it) is reached or
    `horizon` hops are used. With avoid_revisits (default, the headline number) it skips nodes it has
    visited while it has an unvisited neighbour; avoid_revisits=False is memoryless greedy (a two-node
    oscillation at a local minimum of V then costs hops until the horizon). adj may be None with tables.

    Returns dict(success: fraction reached, mean_steps: mean hops of the successful ones, n: pairs,
    steps: (n,) hops per pair (−1 when failed))."""
    tables = tables if tables is not None else GraphTables(adj)
    z = np.asarray(node_latents, dtype=np.float32)
    if z.shape[0] != tables.n:
        raise ValueError(f"node_latents has {z.shape[0]} rows, the graph {tables.n} nodes")
    res = play(tables, z, starts, goals, horizon, "hard", avoid_revisits=avoid_revisits)
    steps = np.where(res.reached, res.hops, -1)
    ok = res.reached
    return {"success": float(ok.mean()) if len(ok) else float("nan"),
            "mean_steps": float(res.hops[ok].mean()) if ok.any() else float("nan"),
            "n": int(len(ok)), "steps": steps}


SLACK = 2.0  # the closed loop's budget factor on the mazes: ceil(2 × geodesic / step) + 20 decisions


def graph_planning_success_slack(node_latents, starts, goals, optimal_hops, tables: GraphTables,
                                 slack: float = SLACK, avoid_revisits: bool = True) -> dict:
    """Graph planning success with a budget per pair that follows its length: pair i succeeds when the
    walk of `graph_planning_success` reaches the goal's neighbourhood within ceil(slack × optimal_hops[i])
    hops. A fixed horizon counts as failures the pairs longer than it (on the large maze the held-out pairs
    reach 66 hops, beyond the game's 50): this score is the same demand on a pair of any length.

    Returns dict(success, slack, max_budget)."""
    hops = np.asarray(optimal_hops, dtype=np.int64)
    budget = np.ceil(slack * np.maximum(hops, 1)).astype(np.int64)
    if len(budget) == 0:
        return {"success": float("nan"), "slack": float(slack), "max_budget": 0}
    r = graph_planning_success(None, node_latents, starts, goals, int(budget.max()), tables=tables,
                               avoid_revisits=avoid_revisits)
    ok = (r["steps"] >= 0) & (r["steps"] <= budget)
    return {"success": float(ok.mean()), "slack": float(slack), "max_budget": int(budget.max())}
