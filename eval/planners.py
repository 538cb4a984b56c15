"""Planners: given the localised current node and the goal, pick the next waypoint node of a graph.

Every planner works on a `GraphView` (the run's local-metric graph; the oracle: the ground-truth state
graph) and shares one final-approach rule: when the current node is the goal node or one of its graph
neighbours, the waypoint is the goal itself (`GOAL`), which the servo then drives to (the goal image
for the learned servo, the goal state for the oracle servo).

| planner | needs | next waypoint |
|---|---|---|
| greedy | a representation | the neighbour with the smallest distance(z(n), z(goal image)) (per-step cost: the degree) |
| interp | a representation whose straight lines mean something | the point `step` along the straight line z(current node) → z(goal) in latent space, snapped to its nearest node (a latent index: exact up to 5k nodes, HNSW above) |
| dijkstra | – | the next hop of a shortest path on the same graph (scipy csgraph from the goal, once per episode and again only when the stuck escape bans nodes; edge cost = the local metric f, the graph's edge value; `weight="hops"`: 1 per hop) |
| oracle | ground truth | the next hop of a shortest path on the ground-truth state graph |
| random | – | a uniformly random neighbour |
| gt-greedy | ground truth (privileged yardstick) | greedy on the same graph with the nodes' recorded positions as latents and the goal's position |

A representation (plan2vec.representation) supplies the node latents z and the distance (L2 unless it has
its own). Waypoints are chained (see `Planner`) until at least `min_separation` from the current node;
`lookahead` > 1 chains at least that many choices (a farther servo target). Nodes in `Planner.banned`
(waypoints the closed loop's stuck escape saw the agent fail to move toward) are never chosen while an
allowed alternative exists.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra as _csgraph_dijkstra

from eval.common import single_query_threads
from eval.latents import l2_distance
from eval.models import GraphView

GOAL = -1
HNSW_ABOVE = 5_000  # nodes: exact flat search below, HNSW (per-query cost flat in N) above

from eval.methods import PLANNER_NAMES as PLANNERS  # noqa: E402  greedy, interp, dijkstra, oracle, random


class PlannerError(ValueError):
    """A planner cannot run with what the run folder provides (the message says what is missing)."""


class LatentIndex:
    """Nearest node to a latent point: faiss IndexFlatL2 up to HNSW_ABOVE nodes, IndexHNSWFlat (M 32,
    efSearch 64: approximate, per-query cost flat in N) above."""

    def __init__(self, latents: np.ndarray, hnsw_above: int = HNSW_ABOVE):
        import faiss

        self.latents = np.ascontiguousarray(latents, dtype=np.float32)
        d = self.latents.shape[1]
        if len(self.latents) > hnsw_above:
            single_query_threads()  # a one-thread build is deterministic
            self.index = faiss.IndexHNSWFlat(d, 32)
            self.index.hnsw.efConstruction = 64
            self.index.add(self.latents)
            self.index.hnsw.efSearch = 64
            self.kind = "hnsw"
        else:
            self.index = faiss.IndexFlatL2(d)
            self.index.add(self.latents)
            self.kind = "flat"

    def search(self, q: np.ndarray, k: int) -> np.ndarray:
        single_query_threads()
        _, i = self.index.search(np.ascontiguousarray(q, dtype=np.float32).reshape(1, -1), k)
        return i[0][i[0] >= 0]


class Planner:
    """Base: `begin(goal_node, goal_feature)` once per episode, then `next(current) -> node | GOAL`.

    Waypoints are chained: a planner keeps choosing from the last chosen node until the waypoint is at
    least `min_separation` away from the current node (`separation(c, nodes)`: local metric f between
    node embeddings, or state distance on the ground-truth graph), or `max_hops` hops, or the goal's
    neighbourhood. Dense data make many graph edges join near-duplicate frames; a servo asked to move
    1 mm cannot resolve the direction from 64 px images and the agent stalls."""

    name = "planner"
    episode_independent = True
    """an episode's decisions depend on that episode alone (what `begin` resets), not on earlier episodes:
    an escape-off episode whose escape never fired is then the escape-on one (ClosedLoopConfig.derive_escape_off)"""

    def __init__(self, graph: GraphView, lookahead: int = 1, separation=None, min_separation: float = 0.0,
                 max_hops: int = 8):
        self.graph = graph
        self.lookahead = max(1, int(lookahead))
        self.separation = separation
        self.min_separation = float(min_separation)
        self.max_hops = max(self.lookahead, int(max_hops))
        self.goal_node = None
        self.banned: set[int] = set()  # waypoints the agent got stuck on (eval.rollout.StuckEscape)
        self.chain: list[int] = []  # the nodes of the last decision's waypoint chain, current node first

    def begin(self, goal_node: int, goal_feature: np.ndarray | None = None) -> None:
        self.goal_node = int(goal_node)

    def allowed_mask(self, nodes: np.ndarray) -> np.ndarray | None:
        """True where a node is not banned; None when nothing is to be dropped (no bans, or every node
        banned: then all of them stay allowed)."""
        if not self.banned or len(nodes) == 0:
            return None
        keep = ~np.isin(nodes, np.fromiter(self.banned, dtype=np.int64))
        return keep if keep.any() and not keep.all() else None

    def allowed(self, nodes: np.ndarray) -> np.ndarray:
        """nodes without the banned ones (all of them when every one is banned)."""
        keep = self.allowed_mask(nodes)
        return nodes if keep is None else nodes[keep]

    def near_goal(self, node: int) -> bool:
        return node == self.goal_node or self.graph.is_neighbour(node, self.goal_node)

    def far_enough(self, current: int, node: int) -> bool:
        if self.separation is None or self.min_separation <= 0:
            return True
        return float(np.asarray(self.separation(current, np.array([node])))[0]) >= self.min_separation

    def next(self, current: int) -> int:
        current = int(current)
        self.chain = [current]
        if self.near_goal(current):
            self.chain.append(self.goal_node)
            return GOAL
        node, chain = current, {current}
        for h in range(self.max_hops):
            nxt = self._step(node)
            if nxt == GOAL:
                return GOAL if node == current else node
            if nxt in chain:  # a cycle of the heuristic: stop at the last new node
                break
            chain.add(nxt)
            self.chain.append(nxt)
            node = nxt
            if self.near_goal(node) or (h + 1 >= self.lookahead and self.far_enough(current, node)):
                break
        return node if node != current else GOAL

    def _step(self, node: int) -> int:
        raise NotImplementedError


class GreedyPlanner(Planner):
    """Step to the neighbour whose latent is nearest the goal's under the representation's distance."""

    def __init__(self, graph: GraphView, node_latents: np.ndarray, name: str = "greedy", lookahead: int = 1,
                 distance=None, lrta: bool = False, avoid_revisits: bool = False, revisit_memory: str = "chain",
                 revisit_release: float = 0.0, **sep):
        super().__init__(graph, lookahead, **sep)
        self.z = np.asarray(node_latents, dtype=np.float32)
        self.name = name
        self.distance = distance or l2_distance
        self.zg = None
        self.lrta = bool(lrta)
        self.raised: dict[int, float] = {}  # LRTA*: V of the nodes this episode has raised
        self.avoid_revisits = bool(avoid_revisits)
        self.visits: dict[int, int] = {}  # avoid_revisits: how often this episode stood on (or chained through) a node
        if revisit_memory not in ("chain", "stood", "entered"):
            raise PlannerError(f"revisit_memory must be 'chain', 'stood' or 'entered', got {revisit_memory!r}")
        self.revisit_memory = revisit_memory
        self.last_stood: int | None = None  # revisit_memory 'entered': the node of the last decision
        if not np.isfinite(revisit_release) or revisit_release < 0:
            raise PlannerError(f"revisit_release must be a finite number of edge lengths ≥ 0, got {revisit_release!r}")
        self.revisit_release = float(revisit_release) if self.avoid_revisits else 0.0
        self.released = False  # this decision: within revisit_release of the goal, memory set aside
        self.hop = median_edge_distance(graph, self.z, self.distance) if (self.lrta or self.revisit_release) else 0.0

    def begin(self, goal_node, goal_feature=None):
        super().begin(goal_node)
        self.zg = np.asarray(goal_feature if goal_feature is not None else self.z[goal_node], np.float32).reshape(-1)
        self.raised = {}
        self.visits = {}  # a new dict, not cleared: the lockstep's shallow copies must not share one
        self.last_stood = None

    def value(self, nodes: np.ndarray) -> np.ndarray:
        """V(node, goal): the representation's distance, or what LRTA* raised it to this episode (with LRTA*
        the latent L2 distance itself, not its square: a cost-to-go adds up along a path)."""
        v = np.asarray(self.distance(self.z[nodes], self.zg), dtype=np.float64)
        if self.lrta and self.distance is l2_distance:
            v = np.sqrt(v)
        if self.raised:
            v = np.maximum(v, [self.raised.get(int(n), -np.inf) for n in nodes])
        return v

    def next(self, current):
        if self.lrta and not self.near_goal(int(current)):  # learn at the node the agent stands on
            nb = self.allowed(self.graph.neighbours(int(current)))
            if len(nb):
                here = float(self.value(np.array([int(current)]))[0])
                self.raised[int(current)] = max(here, self.hop + float(self.value(nb).min()))
        if self.revisit_release:  # the representation's distance to the goal, in median edge lengths
            d = float(np.asarray(self.distance(self.z[[int(current)]], self.zg)).reshape(-1)[0])
            if self.distance is l2_distance:
                d = np.sqrt(max(d, 0.0))
            self.released = d <= self.revisit_release * self.hop
        out = super().next(current)
        if self.avoid_revisits:  # the current node, and with 'chain' the nodes chained through (the goal's entry too)
            marked = self.chain if self.revisit_memory == "chain" else [current]
            if self.revisit_memory == "entered" and int(current) == self.last_stood:
                marked = []  # still on the node of the last decision: not a new visit
            self.last_stood = int(current)
            for n in dict.fromkeys(int(n) for n in marked):
                self.visits[n] = self.visits.get(n, 0) + 1
        return out

    def _step(self, node):
        nb = self.allowed(self.graph.neighbours(node))
        if len(nb) == 0:
            return GOAL
        if self.avoid_revisits and not self.released:  # the least-visited neighbours (this decision's chain counts), then the smallest V
            chain = set(self.chain)
            count = np.array([self.visits.get(int(n), 0) + (int(n) in chain) for n in nb])
            nb = nb[count == count.min()]
        return int(nb[np.argmin(self.value(nb))])


def median_edge_distance(graph: GraphView, z: np.ndarray, distance, n: int = 2000, seed: int = 0) -> float:
    """The median latent distance `distance` between the two ends of a graph edge (n edges drawn with `seed`):
    LRTA*'s cost of one hop in the representation's own units."""
    a = graph.adj.tocoo()
    if a.nnz == 0:
        return 1.0
    pick = np.random.default_rng(seed).choice(a.nnz, size=min(n, a.nnz), replace=False)
    if distance is l2_distance:  # squared for the greedy order; LRTA* adds the distance itself
        d = np.linalg.norm(z[a.row[pick]].astype(np.float64) - z[a.col[pick]], axis=1)
    else:
        d = np.array([float(np.asarray(distance(z[a.row[i]][None], z[a.col[i]])).reshape(-1)[0]) for i in pick])
    d = d[np.isfinite(d)]
    return float(np.median(d)) if len(d) else 1.0


class InterpPlanner(Planner):
    """Straight line in latent space, snapped to data-set frames (the O(1) planner of the paper).

    step: latent distance per waypoint, in units of the median latent length of a graph edge."""

    name = "interp"

    def __init__(self, graph: GraphView, node_latents: np.ndarray, step: float = 1.0, k: int = 8,
                 index: LatentIndex | None = None, seed: int = 0, name: str = "interp", **sep):
        super().__init__(graph, 1, **sep)
        self.name = name
        self.z = np.asarray(node_latents, dtype=np.float32)
        self.index = index or LatentIndex(self.z)
        coo = graph.adj.tocoo()
        rng = np.random.default_rng(seed)
        sel = rng.choice(coo.nnz, size=min(coo.nnz, 20000), replace=False) if coo.nnz else np.zeros(0, int)
        edge = np.linalg.norm(self.z[coo.row[sel]] - self.z[coo.col[sel]], axis=1)
        self.edge_length = float(np.median(edge)) if len(edge) else 1.0
        self.step_length = float(step) * self.edge_length
        self.k = k
        self.zg = None

    def begin(self, goal_node, goal_feature=None):
        super().begin(goal_node)
        self.zg = np.asarray(goal_feature if goal_feature is not None else self.z[goal_node], np.float32).reshape(-1)

    def next(self, current):
        current = int(current)
        wp = self._next(current)
        self.chain = [current, self.goal_node if wp == GOAL else wp]  # one jump (an edge only if adjacent)
        return wp

    def _next(self, current):
        if self.near_goal(current):
            return GOAL
        zc = self.z[current]
        delta = self.zg - zc
        L = float(np.linalg.norm(delta))
        step = self.step_length
        best = None
        for _ in range(4):  # snapped waypoint too close to the current node: twice the step, up to 8x
            target = self.zg if L <= step else zc + delta * (step / L)
            cand = self.index.search(target, self.k)
            cand = self.allowed(cand[cand != current])
            if len(cand):
                best = int(cand[0]) if best is None else best
                if self.separation is None or self.min_separation <= 0:
                    return int(cand[0])
                far = np.asarray(self.separation(current, cand)) >= self.min_separation
                if far.any():
                    return int(cand[np.argmax(far)])
            if L <= step:
                break
            step *= 2
        return best if best is not None else GOAL


class ShortestPathPlanner(Planner):
    """Next hop of a shortest path to the goal node: one single-source Dijkstra from the goal per episode
    over the symmetric graph (d(n) = distance n → goal; next = argmin w(c, n) + d(n)), searched again
    only when the banned set changes, then without the banned nodes."""

    def __init__(self, graph: GraphView, name: str, weight: str = "metric", lookahead: int = 1, **sep):
        super().__init__(graph, lookahead, **sep)
        self.name = name
        W = graph.adj.copy().astype(np.float64)
        if weight == "hops":
            W.data[:] = 1.0
        elif weight == "metric":
            W.data = np.maximum(W.data, 1e-6)  # an explicit 0 would be an edge of cost 0; keep it positive
        elif weight != "value":
            raise PlannerError(f"dijkstra weight must be 'hops', 'metric' or 'value', got {weight!r}")
        self.W = W.tocsr()
        self.dist = None
        self._planned_bans: frozenset | None = None
        self.searches = 0

    def begin(self, goal_node, goal_feature=None):
        super().begin(goal_node)
        self.dist, self._planned_bans, self.searches = None, None, 0

    def plan(self) -> np.ndarray:
        """Distances of every node to the goal node (one full Dijkstra), banned nodes left out."""
        W = self.W
        if self.banned:
            # no edge into a banned node (it is neither hop nor way): those edges cost inf, which Dijkstra
            # never relaxes; one copy of the weights, the structure shared (no matrix rebuild at 1M nodes)
            ban = np.zeros(W.shape[0], dtype=bool)
            ban[[b for b in self.banned if b != self.goal_node]] = True
            data = np.where(ban[W.indices], np.inf, W.data)
            W = sp.csr_matrix((data, W.indices, W.indptr), shape=W.shape)
        self.searches += 1
        return _csgraph_dijkstra(W, directed=True, indices=self.goal_node)

    def next(self, current):
        bans = frozenset(self.banned)
        if self.dist is None or bans != self._planned_bans:
            self.dist, self._planned_bans = self.plan(), bans
        return super().next(current)

    def _step(self, node):
        a, b = self.W.indptr[node], self.W.indptr[node + 1]
        nb, w = self.W.indices[a:b], self.W.data[a:b]
        if len(nb) == 0:
            return GOAL
        tot = w + self.dist[nb]
        keep = self.allowed_mask(nb)
        if keep is not None:
            tot = np.where(keep, tot, np.inf)
        j = int(np.argmin(tot))
        if not np.isfinite(tot[j]):
            return GOAL  # the goal is in another component (or behind bans): head straight for it
        return int(nb[j])


class RandomPlanner(Planner):
    """A uniformly random graph neighbour each decision (the chance baseline)."""

    name = "random"
    episode_independent = False  # one generator for the whole job: an episode's draws depend on the earlier ones

    def __init__(self, graph: GraphView, seed: int = 0, **sep):
        super().__init__(graph, 1, **sep)
        self.rng = np.random.default_rng(seed)

    def _step(self, node):
        nb = self.allowed(self.graph.neighbours(node))
        return int(self.rng.choice(nb)) if len(nb) else GOAL


def learned_separation(models):
    """separation(c, nodes) = local metric f between the node embeddings of c and of nodes."""
    emb = models.graph.embeddings

    def sep(c, nodes):
        nodes = np.asarray(nodes)
        return models.local_score(np.repeat(emb[c][None], len(nodes), 0), emb[nodes])
    return sep


def state_separation(env, graph: GraphView):
    """separation(c, nodes) = env.state_distance between the nodes' recorded states (ground-truth graph)."""
    def sep(c, nodes):
        return np.atleast_1d(env.state_distance(graph.states[c][None], graph.states[np.asarray(nodes)]))
    return sep


def planner_class(name: str) -> type[Planner]:
    """The class `make_planner(name)` builds (for what a planner is before one is built)."""
    classes = {"greedy": GreedyPlanner, "gt-greedy": GreedyPlanner, "interp": InterpPlanner,
               "dijkstra": ShortestPathPlanner, "oracle": ShortestPathPlanner, "random": RandomPlanner}
    if name not in classes:
        raise PlannerError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")
    return classes[name]


def make_planner(name: str, models=None, oracle_graph: GraphView | None = None, lookahead: int = 1,
                 interp_step: float = 1.0, dijkstra_weight: str = "metric", seed: int = 0,
                 min_separation: float = 0.9, max_hops: int = 8, env=None, representation=None,
                 label: str | None = None, lrta: bool = False, avoid_revisits: bool = False,
                 revisit_memory: str = "chain", revisit_release: float = 0.0) -> Planner:
    """Build planner `name` (greedy, interp, dijkstra, oracle, random) on the run's graph (RunModels,
    `eval.models`) or the ground-truth graph. greedy and interp plan with `representation`
    (an `eval.models.LoadedRepresentation`: node latents and a distance).

    min_separation: waypoints are chained until this far from the current node, in units of a typical
    one-step move on the graph (the median local metric f, or the median state distance, over the graph's
    consecutive-frame edges)."""
    if name not in PLANNERS:
        raise PlannerError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")
    label = label or name
    gt = name == "oracle" or (name == "random" and models is None)
    if gt:
        if oracle_graph is None:
            raise PlannerError(f"the {name} planner needs the ground-truth state graph (or a run folder)")
        sep = {"separation": state_separation(env, oracle_graph) if env is not None else None,
               "min_separation": min_separation * getattr(oracle_graph, "step_scale", 0.0), "max_hops": max_hops}
        if name == "oracle":
            return ShortestPathPlanner(oracle_graph, label, weight="value", lookahead=lookahead, **sep)
        return RandomPlanner(oracle_graph, seed, **sep)
    if models is None:
        raise PlannerError(f"planner {name!r} needs a run folder with the local-metric graph (--run)")
    scale = models.step_scale if models.step_scale is not None else models.neighbour_threshold
    sep = {"separation": learned_separation(models), "min_separation": min_separation * scale, "max_hops": max_hops}
    if name == "random":
        return RandomPlanner(models.graph, seed, **sep)
    if name == "gt-greedy":
        if env is None or models.node_positions is None:
            raise PlannerError("gt-greedy needs the task and the graph nodes' recorded positions")
        p = GreedyPlanner(models.graph, models.node_positions, label, lookahead, lrta=lrta,
                          avoid_revisits=avoid_revisits, revisit_memory=revisit_memory,
                          revisit_release=revisit_release, **sep)
        p.goal_from_state = lambda goal_state: np.asarray(goal_state, np.float32)[: models.node_positions.shape[1]]
        return p
    if name == "dijkstra":
        return ShortestPathPlanner(models.graph, label, weight=dijkstra_weight, lookahead=lookahead, **sep)
    if representation is None:
        raise PlannerError(f"planner {name!r} needs a representation ('<representation>/{name}')")
    if representation.node_latents.shape[0] != models.graph.n_nodes:
        raise PlannerError(f"representation {representation.name!r}: {representation.node_latents.shape[0]} node "
                           f"latents for {models.graph.n_nodes} graph nodes")
    if name == "greedy":
        return GreedyPlanner(models.graph, representation.node_latents, label, lookahead,
                             distance=representation.planning_distance(), lrta=lrta,
                             avoid_revisits=avoid_revisits, revisit_memory=revisit_memory,
                             revisit_release=revisit_release, **sep)
    if not representation.straight_lines:
        raise PlannerError(f"representation {representation.name!r} says straight lines in its latent space mean "
                           "nothing (straight_lines = False): the interp planner does not apply")
    return InterpPlanner(models.graph, representation.node_latents, step=interp_step, seed=seed, name=label, **sep)
