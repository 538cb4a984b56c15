"""The ground-truth state graph of a data set (oracle planner only) and localisation on it by state.

Nodes are data-set frames (the run graph's nodes when a run is given, so both planners share a node
set). Edges join frames whose ground-truth `env.state_distance` is below a radius: 1.25 × the 90th
percentile of one-step distances in the data (point mass ≈ 0.028 m), plus every consecutive pair.
Point-mass edges whose straight segment touches a wall are dropped. Edge cost = distance + a hop
cost (¼ radius) so shortest paths prefer few long hops (each hop is one servo target).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from eval.common import single_query_threads
from eval.models import GraphView

K_CANDIDATES = 16
RADIUS_FACTOR, RADIUS_QUANTILE, HOP_COST = 1.25, 0.9, 0.25


def _traits(env):
    import sim
    return sim.traits(env.task_id)


def _is_pointmass(env) -> bool:
    """A navigation task with walls in free space (edges through walls are dropped)."""
    return _traits(env).family == "navigation" and hasattr(env, "free_space") and hasattr(env, "walls")


def _key(env, states: np.ndarray) -> np.ndarray:
    """Vectors whose L2 neighbours are candidate neighbours under env.state_distance."""
    d = _traits(env).position_dims
    if d:
        return np.ascontiguousarray(states[:, :d], dtype=np.float32)
    return np.ascontiguousarray(states, dtype=np.float32)


def _mirror(env, key: np.ndarray) -> np.ndarray | None:
    """The rope's state has no head or tail: also index each state with its keypoints reversed."""
    if _traits(env).mirror_symmetric:
        n = key.shape[1] // 2
        return np.ascontiguousarray(key.reshape(len(key), n, 2)[:, ::-1].reshape(len(key), -1))
    return None


def _segment_free(env, a: np.ndarray, b: np.ndarray, n: int = 8) -> np.ndarray:
    """Whether the straight segments a→b (point mass) keep the mass clear of every wall.

    A recorded mass sliding along a wall touches it (contact at exactly its radius), so the clearance
    asked for is the radius less 3 mm, not env.free_space's radius plus 1 mm."""
    from sim.pointmass import RADIUS

    t = np.linspace(0, 1, n)[None, :, None]
    pts = a[:, None, :2] * (1 - t) + b[:, None, :2] * t
    ok = np.ones(len(a), dtype=bool)
    for w in env.walls:
        dx = np.maximum(np.abs(pts[..., 0] - w.cx) - w.hx, 0.0)
        dy = np.maximum(np.abs(pts[..., 1] - w.cy) - w.hy, 0.0)
        ok &= (np.hypot(dx, dy) > RADIUS - 3e-3).all(1)
    return ok


PAIR_CHUNK = 500_000  # candidate pairs per distance and segment test
KDTREE_FROM = 200_000  # keys: from here up a k-d tree (an exact flat search of every node is O(N²))


class StateIndex:
    """Nearest node by ground-truth state (exact env.state_distance among L2 candidates on the key).

    Candidates come from an exact faiss flat index, or from KDTREE_FROM keys up from a scipy k-d tree
    (also exact: the ground-truth graph of 900k point-maze nodes queries every node, which the flat index
    does in O(N²) — minutes — and the tree in seconds)."""

    def __init__(self, env, states: np.ndarray):
        self.env, self.states = env, np.asarray(states, dtype=np.float64)
        key = _key(env, self.states)
        mir = _mirror(env, key)
        self.n = len(key)
        allk = key if mir is None else np.concatenate([key, mir])
        self.ntotal = len(allk)
        if self.ntotal >= KDTREE_FROM:
            from scipy.spatial import cKDTree
            self.tree, self.index = cKDTree(allk), None
        else:
            import faiss
            self.tree, self.index = None, faiss.IndexFlatL2(allk.shape[1])
            self.index.add(allk)
        self._key_of = lambda s: _key(env, np.atleast_2d(s))

    def candidates(self, states: np.ndarray, k: int) -> np.ndarray:
        """(M, k') candidate nodes by L2 on the key (both orientations for the rope; -1 = none)."""
        kk = min(self.ntotal, k * (2 if self.ntotal > self.n else 1))
        q = self._key_of(np.asarray(states, dtype=np.float64))
        if self.tree is not None:
            _, idx = self.tree.query(q, k=kk, workers=1)
            idx = np.asarray(idx, dtype=np.int64).reshape(len(q), kk)
            return np.where(idx < self.ntotal, idx % self.n, -1)
        if len(states) == 1:
            single_query_threads()
        _, idx = self.index.search(q, kk)
        return np.where(idx >= 0, idx % self.n, -1)

    def search(self, states: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(M, S) states → (dist (M, k), node (M, k)) sorted by env.state_distance."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        idx = self.candidates(states, max(k, 4))
        out_d, out_i = [], []
        for r in range(len(states)):
            cand = np.unique(idx[r][idx[r] >= 0])
            d = np.asarray(self.env.state_distance(states[r][None], self.states[cand])).reshape(-1)
            o = np.argsort(d)[:k]
            out_d.append(d[o]); out_i.append(cand[o])
        return np.asarray(out_d), np.asarray(out_i)


GT_GRAPH_VERSION = 1  # bump with any change to what ground_truth_graph builds: it names the cached graphs


def ground_truth_graph(env, ds, frames: np.ndarray | None = None, cache_dir=None) -> GraphView:
    """GraphView over `frames` (default: every frame) with ground-truth edges (see module doc).
    Extra attributes: radius, states (N, S), state_index (StateIndex), step_scale (median one-step
    state distance).

    cache_dir: where the graph is kept once built (a run's eval_cache/), named by the task, the data set,
    the node frames and the builder's settings: every evaluation process of a run loads it instead of
    building it again (40 s for the 90k nodes of a 100k-frame maze)."""
    frames = np.arange(len(ds)) if frames is None else np.asarray(frames, dtype=np.int64)
    if cache_dir is None:
        return _build(env, ds, frames)
    import hashlib
    import io
    import json
    from pathlib import Path

    from eval.common import atomic_write_bytes
    from eval.representations import _data_fingerprint
    blob = json.dumps({"task": env.task_id, "data": _data_fingerprint(ds), "version": GT_GRAPH_VERSION,
                       "settings": [K_CANDIDATES, RADIUS_FACTOR, RADIUS_QUANTILE, HOP_COST, PAIR_CHUNK]})
    h = hashlib.sha256(blob.encode())
    h.update(np.ascontiguousarray(frames).tobytes())
    p = Path(cache_dir) / f"ground_truth_graph-{h.hexdigest()[:16]}.npz"
    if p.exists():
        try:
            with np.load(p) as z:
                adj = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=(len(frames), len(frames)))
                radius, step_scale = float(z["radius"]), float(z["step_scale"])
            states = np.asarray(ds.states[frames], dtype=np.float64)
            g = GraphView(adj=adj, frames=frames)
            g.radius, g.states, g.state_index, g.step_scale = radius, states, StateIndex(env, states), step_scale
            return g
        except (OSError, ValueError, KeyError) as e:
            print(f"[closed loop] {p}: unreadable ({e}); building the ground-truth graph again", flush=True)
    g = _build(env, ds, frames)
    buf = io.BytesIO()
    np.savez(buf, data=g.adj.data, indices=g.adj.indices, indptr=g.adj.indptr, radius=g.radius,
             step_scale=g.step_scale)
    atomic_write_bytes(p, buf.getvalue())
    return g


def _build(env, ds, frames: np.ndarray) -> GraphView:
    states = np.asarray(ds.states[frames], dtype=np.float64)
    n = len(frames)
    # consecutive pairs among the nodes: global frame f and f + 1 of one episode
    where = -np.ones(len(ds), dtype=np.int64)
    where[frames] = np.arange(n)
    nxt = frames + 1
    ok = nxt < len(ds)
    ok[ok] &= ds.episode_id[nxt[ok]] == ds.episode_id[frames[ok]]
    ta = np.flatnonzero(ok)
    tb = where[nxt[ok]]
    ta, tb = ta[tb >= 0], tb[tb >= 0]
    d_temporal = np.asarray(env.state_distance(states[ta], states[tb])).reshape(-1)
    radius = RADIUS_FACTOR * float(np.quantile(d_temporal, RADIUS_QUANTILE)) if len(ta) else 0.03
    index = StateIndex(env, states)
    rows, cols = [ta], [tb]
    for s in range(0, n, 4096):
        nb = index.candidates(states[s:s + 4096], K_CANDIDATES + 1)
        rows.append(np.repeat(np.arange(s, s + len(nb)), nb.shape[1])); cols.append(nb.reshape(-1))
    r, c = np.concatenate(rows), np.concatenate(cols)
    keep = (r != c) & (c >= 0)
    a, b = np.minimum(r[keep], c[keep]), np.maximum(r[keep], c[keep])
    pair = np.unique(a * n + b)
    a, b = pair // n, pair % n
    temporal = np.isin(pair, np.minimum(ta, tb) * n + np.maximum(ta, tb))
    # in chunks of pairs: the segment test holds (pairs, 8 points) arrays per wall (GBs at 8M pairs)
    d = np.empty(len(a), dtype=np.float64)
    keep = np.empty(len(a), dtype=bool)
    for s in range(0, len(a), PAIR_CHUNK):
        sa, sb = states[a[s:s + PAIR_CHUNK]], states[b[s:s + PAIR_CHUNK]]
        d[s:s + PAIR_CHUNK] = np.asarray(env.state_distance(sa, sb), dtype=np.float64).reshape(-1)
        k = (d[s:s + PAIR_CHUNK] < radius) | temporal[s:s + PAIR_CHUNK]
        if _is_pointmass(env):
            k &= _segment_free(env, sa, sb)
        keep[s:s + PAIR_CHUNK] = k
    a, b, d = a[keep], b[keep], d[keep]
    w = d + HOP_COST * radius
    adj = sp.coo_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    g = GraphView(adj=adj, frames=frames)
    g.radius, g.states, g.state_index = radius, states, index
    g.step_scale = float(np.median(d_temporal)) if len(d_temporal) else radius / 2  # a typical one-step move
    return g


class StateLocaliser:
    """Localises by ground-truth state (the oracle's privilege): the nearest node under state_distance."""

    uses_state = True

    def __init__(self, graph: GraphView):
        self.graph = graph

    def locate(self, obs, info) -> int:
        _, idx = self.graph.state_index.search(np.asarray(info["state"])[None], 1)
        return int(idx[0, 0])

    def locate_many(self, obs: list, infos: list) -> list[int]:
        return [self.locate(o, i) for o, i in zip(obs, infos)]

    def locate_goal(self, goal_obs, goal_state) -> int:
        return self.locate(None, {"state": np.asarray(goal_state)})
