"""The Plan2Vec graph over data-set frames, built with the local metric f(x, x') = h(e(x), e(x')).

Nodes: the frames of one split of the data set (default: the training split, so validation frames stay
held out; `Graph.frames` maps node id → global frame index). Edges, symmetric, value = f:
- temporal: consecutive frames of an episode (both in the node set), valued by f as well;
- local metric: for every node, its `k` nearest candidates in embedding space (faiss search over e),
  re-scored by h, kept when f < threshold (default: the local metric's `neighbour_threshold`); at most
  `max_neighbours` per node, chosen spread over the kept candidates' ranks so hops are not all tiny.
After symmetrising, a pair's value is the smaller of its two f (h is symmetric, so they agree up to
rounding); values are floored at EDGE_FLOOR so near-duplicate frames stay edges in a sparse matrix.

Node cap: above `max_nodes` training frames (default 100k), the nodes are whole episodes evenly spaced
over the data set, up to the cap (`cap_nodes`); a 1M-frame data set gives a graph of 100k nodes.

Note: with fixed k, the reach of the candidate search (the k-th nearest node) shrinks as the data grow
denser; raise --k with the data-set size to keep hop lengths (see graph_report's edge lengths).

CLI: python -m plan2vec.graph --run RUN --data DIR   (reads RUN/local_metric.pt; writes RUN/graph.npz,
RUN/graph.json (config + report), RUN/figures/graph.png)
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy import sparse
from collect import atomic

EDGE_FLOOR = 1e-6
NODE_CAP = 100_000  # GraphConfig.max_nodes' default: a 100k-frame data set (90k training frames) is not capped
FORMAT_VERSION = 1


# ---------------------------------------------------------------------------------------------
# nearest-neighbour index
class NeighbourIndex:
    """faiss index over (N, D) vectors. kind: 'flat' exact L2 (default), 'hnsw' or 'ivf' approximate.

    `search(queries, k) -> (dist (M, k) float32 Euclidean, idx (M, k) int64)`, nearest first; where
    fewer than k vectors exist (or an approximate index finds fewer), idx is -1 and dist inf."""

    def __init__(self, vectors, kind: Literal["flat", "hnsw", "ivf"] = "flat", hnsw_m: int = 32,
                 ef_search: int = 128, nlist: int | None = None, nprobe: int = 16, threads: int | None = None,
                 seed: int = 0):
        import faiss

        if threads:
            faiss.omp_set_num_threads(int(threads))
        x = np.ascontiguousarray(np.asarray(vectors, dtype=np.float32))
        if x.ndim != 2:
            raise ValueError(f"NeighbourIndex needs (N, D) vectors, got shape {x.shape}")
        self.n, self.dim = x.shape
        self.kind = kind
        if kind == "flat":
            index = faiss.IndexFlatL2(self.dim)
        elif kind == "hnsw":
            index = faiss.IndexHNSWFlat(self.dim, hnsw_m)
            index.hnsw.efConstruction = max(40, 2 * hnsw_m)
            index.hnsw.efSearch = ef_search
        elif kind == "ivf":
            nlist = nlist or max(1, int(4 * np.sqrt(max(self.n, 1))))
            nlist = min(nlist, max(1, self.n // 39))  # faiss wants ≥ 39 training points per list
            quant = faiss.IndexFlatL2(self.dim)
            index = faiss.IndexIVFFlat(quant, self.dim, nlist)
            rng = np.random.default_rng(seed)
            sample = x[rng.choice(self.n, size=min(self.n, 256 * nlist), replace=False)]
            index.train(sample)
            index.nprobe = min(nprobe, nlist)
            self._quant = quant  # keep the quantiser alive as long as the index
        else:
            raise ValueError(f"index kind must be 'flat', 'hnsw' or 'ivf', got {kind!r}")
        if self.n:
            index.add(x)
        self.index = index

    def __len__(self) -> int:
        return self.n

    def search(self, queries, k: int) -> tuple[np.ndarray, np.ndarray]:
        q = np.ascontiguousarray(np.asarray(queries, dtype=np.float32))
        if q.ndim == 1:
            q = q[None]
        if q.shape[1] != self.dim:
            raise ValueError(f"queries have dimension {q.shape[1]}, the index {self.dim}")
        k = int(k)
        if k <= 0:
            return np.zeros((len(q), 0), np.float32), np.zeros((len(q), 0), np.int64)
        kk = min(k, self.n)
        if kk == 0:
            return np.full((len(q), k), np.inf, np.float32), np.full((len(q), k), -1, np.int64)
        d2, idx = self.index.search(q, kk)
        dist = np.sqrt(np.maximum(d2, 0)).astype(np.float32)
        idx = idx.astype(np.int64)
        dist[idx < 0] = np.inf
        if kk < k:
            dist = np.pad(dist, ((0, 0), (0, k - kk)), constant_values=np.inf)
            idx = np.pad(idx, ((0, 0), (0, k - kk)), constant_values=-1)
        return dist, idx


# ---------------------------------------------------------------------------------------------
# the graph
@dataclass
class GraphConfig:
    """Build the Plan2Vec graph: temporal edges + local-metric edges between data-set frames."""

    split: Literal["train", "val", "all"] = "train"
    """which frames become nodes"""
    max_nodes: int | None = NODE_CAP
    """at most this many nodes (None or 0: every frame of the split). Above it, whole episodes of the
    split, evenly spaced over the data set (`cap_nodes`): the graph keeps the data's resolution and its
    temporal edges, and value iteration a graph of the size its budget was chosen on (at 900k nodes φ's
    graph planning success fell to 0.35 with three times the updates, leaderboard/scale/vi_budget.md). The
    local metric and the servo still learn from every frame"""
    k: int = 64
    """candidates per node: the k best under f among the nearest nodes in the embedding e"""
    oversample: float = 2.0
    """heads other than 'distance': search k × oversample nearest in e, re-score, keep the k best under f
    (the 'distance' head orders exactly like the search, so it searches k)"""
    max_neighbours: int = 16
    """local-metric edges kept per node (before symmetrising), among candidates with f < threshold"""
    select: Literal["spread", "nearest"] = "spread"
    """which kept candidates: 'spread' = evenly over their f ranks (longer hops), 'nearest' = the smallest f"""
    threshold: float | None = None
    """keep candidates with f below this (default: the local metric's neighbour_threshold)"""
    temporal: bool = True
    """add edges between consecutive frames of an episode"""
    index: Literal["flat", "hnsw", "ivf"] = "flat"
    """faiss index: 'flat' exact, 'hnsw'/'ivf' approximate (for large data sets)"""
    batch_size: int = 512
    """frames per encoder batch"""
    threads: int = 2
    """torch and faiss CPU threads"""
    precision_quantile: float = 0.99
    """report: local radius = this quantile of the ground-truth length of one-step temporal pairs"""


class _Rows:
    """obs[frames[i]] as a sliceable array without copying the whole selection."""

    def __init__(self, obs, frames):
        self.obs, self.frames = obs, np.asarray(frames)

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, s):
        return np.asarray(self.obs[self.frames[s]])


class Graph:
    """adj: (N, N) symmetric CSR float32 (edge value = local metric f); frames (N,) global frame index of
    each node; embeddings (N, D) local-metric encoder outputs; temporal (nnz,) bool aligned with
    adj.data (True for edges between consecutive frames); episode (N,) and step (N,) of each node."""

    def __init__(self, adj, frames, embeddings, temporal, episode=None, step=None, params=None):
        self.adj = sparse.csr_matrix(adj)
        self.frames = np.asarray(frames, dtype=np.int64)
        self.embeddings = np.asarray(embeddings, dtype=np.float32)
        self.temporal = np.asarray(temporal, dtype=bool)
        self.episode = None if episode is None else np.asarray(episode, dtype=np.int64)
        self.step = None if step is None else np.asarray(step, dtype=np.int64)
        self.params = dict(params or {})
        n = len(self.frames)
        if self.adj.shape != (n, n) or len(self.embeddings) != n or len(self.temporal) != self.adj.nnz:
            raise ValueError(f"inconsistent graph: adj {self.adj.shape} nnz {self.adj.nnz}, {n} frames, "
                             f"{len(self.embeddings)} embeddings, {len(self.temporal)} temporal flags")
        self._index = None
        self._node_of = None

    @property
    def n_nodes(self) -> int:
        return len(self.frames)

    @property
    def n_edges(self) -> int:
        """Undirected edges (each stored twice in adj)."""
        return self.adj.nnz // 2

    def neighbours(self, i: int) -> np.ndarray:
        a = self.adj
        return a.indices[a.indptr[i]:a.indptr[i + 1]]

    def neighbour_values(self, i: int) -> np.ndarray:
        a = self.adj
        return a.data[a.indptr[i]:a.indptr[i + 1]]

    def degrees(self) -> np.ndarray:
        return np.diff(self.adj.indptr)

    def node_of_frame(self, frames) -> np.ndarray:
        """Node id of global frame indices (-1 where a frame is not a node)."""
        if self._node_of is None:
            self._node_of = np.argsort(self.frames, kind="stable")
        f = np.asarray(frames)
        sf = self.frames[self._node_of]
        pos = np.clip(np.searchsorted(sf, f), 0, max(len(sf) - 1, 0))
        hit = sf[pos] == f if len(sf) else np.zeros(f.shape, bool)
        return np.where(hit, self._node_of[pos], -1)

    def index(self, kind: str = "flat") -> NeighbourIndex:
        """A (cached) NeighbourIndex over the node embeddings, for localising new observations."""
        if self._index is None or self._index.kind != kind:
            self._index = NeighbourIndex(self.embeddings, kind=kind)
        return self._index

    def save(self, path) -> None:
        """Atomic .npz: a temporary file in the same folder, then os.replace."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        a = self.adj
        arrays = dict(format=np.int64(FORMAT_VERSION), data=a.data.astype(np.float32), indices=a.indices.astype(np.int32 if self.n_nodes < 2**31 else np.int64),
                      indptr=a.indptr.astype(np.int64), shape=np.asarray(a.shape, np.int64), frames=self.frames,
                      embeddings=self.embeddings, temporal=self.temporal,
                      params=np.asarray(json.dumps(self.params)))
        if self.episode is not None:
            arrays["episode"] = self.episode
        if self.step is not None:
            arrays["step"] = self.step
        with atomic.atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path) -> "Graph":
        with np.load(Path(path), allow_pickle=False) as z:
            shape = tuple(int(s) for s in z["shape"])
            adj = sparse.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=shape)
            return cls(adj, z["frames"], z["embeddings"], z["temporal"],
                       z["episode"] if "episode" in z else None, z["step"] if "step" in z else None,
                       json.loads(str(z["params"])))


def _spread_pick(order_len: int, m: int) -> np.ndarray:
    return np.unique(np.round(np.linspace(0, order_len - 1, m)).astype(np.int64))


def select_candidates(f: np.ndarray, idx: np.ndarray, threshold: float, max_neighbours: int,
                      select: str = "spread") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep, per query row, candidates with f < threshold (idx ≥ 0), at most max_neighbours of them.

    f, idx: (M, k). Returns (rows, cols, values) of the kept pairs (row = query position)."""
    f = np.where(idx >= 0, f, np.inf)
    order = np.argsort(f, axis=1, kind="stable")
    fs = np.take_along_axis(f, order, 1)
    js = np.take_along_axis(idx, order, 1)
    n_ok = (fs < threshold).sum(1)
    rows, cols, vals = [], [], []
    m = max_neighbours
    for c in np.unique(n_ok):  # rows with the same count share one rank pattern (vectorised per count)
        if c == 0:
            continue
        r = np.flatnonzero(n_ok == c)
        if c <= m or select == "nearest":
            ranks = np.arange(min(c, m))
        elif select == "spread":
            ranks = _spread_pick(int(c), m)
        else:
            raise ValueError(f"select must be 'spread' or 'nearest', got {select!r}")
        rows.append(np.repeat(r, len(ranks)))
        cols.append(js[r][:, ranks].ravel())
        vals.append(fs[r][:, ranks].ravel())
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals).astype(np.float32)


def n_search(local_metric, cfg: GraphConfig) -> int:
    """How many nearest nodes in e to re-score per node (see GraphConfig.oversample)."""
    head = getattr(getattr(local_metric, "cfg", None), "head", "distance")
    return cfg.k if head == "distance" else int(np.ceil(cfg.k * cfg.oversample))


def best_by_f(f: np.ndarray, idx: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k candidates of smallest f per row (nearest first): (M, K) → (M, min(k, K))."""
    if f.shape[1] <= k:
        return f, idx
    order = np.argsort(np.where(idx >= 0, f, np.inf), axis=1, kind="stable")[:, :k]
    return np.take_along_axis(f, order, 1), np.take_along_axis(idx, order, 1)


def temporal_pairs(frames: np.ndarray, episode: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node pairs (i, j) that are consecutive frames of one episode (nodes sorted by frame)."""
    order = np.argsort(frames, kind="stable")
    a, b = order[:-1], order[1:]
    ok = (episode[a] == episode[b]) & (step[b] - step[a] == 1)
    return a[ok], b[ok]


def cap_nodes(frames: np.ndarray, episode: np.ndarray, max_nodes: int | None) -> np.ndarray:
    """The frames of whole episodes, evenly spaced over the episodes (in frame order), at most `max_nodes`
    frames in all; `frames` unchanged when they are that few already (or `max_nodes` is None or 0)."""
    frames, episode = np.asarray(frames, np.int64), np.asarray(episode)
    if max_nodes is not None and max_nodes < 0:
        raise ValueError(f"max_nodes must be >= 0 (0 or None: no cap), got {max_nodes}")
    if not max_nodes or len(frames) <= max_nodes:
        return frames
    order = np.argsort(frames, kind="stable")
    frames, episode = frames[order], episode[order]
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    lengths = np.diff(np.r_[starts, len(frames)])
    n_keep = max(1, int(max_nodes // lengths.mean()))
    pick = np.unique(np.floor(np.arange(n_keep) * (len(starts) / n_keep)).astype(np.int64))
    pick = pick[np.cumsum(lengths[pick]) <= max_nodes]  # unequal episodes: drop the last ones over the cap
    if len(pick) == 0:
        raise ValueError(f"max_nodes={max_nodes} is smaller than one episode ({int(lengths.min())} frames)")
    keep = np.zeros(len(frames), bool)
    for i in pick:
        keep[starts[i]:starts[i] + lengths[i]] = True
    return frames[keep]


def assemble(n: int, rows, cols, vals, temporal_flags) -> tuple[sparse.csr_matrix, np.ndarray]:
    """Symmetric CSR from directed pairs: duplicates keep the smallest value, temporal flags are OR-ed,
    self-loops dropped. Returns (adj, temporal aligned with adj.data)."""
    r = np.concatenate([rows, cols]).astype(np.int64)
    c = np.concatenate([cols, rows]).astype(np.int64)
    v = np.concatenate([vals, vals]).astype(np.float32)
    t = np.concatenate([temporal_flags, temporal_flags]).astype(bool)
    keep = r != c
    r, c, v, t = r[keep], c[keep], v[keep], t[keep]
    key = r * n + c
    order = np.lexsort((v, key))
    key, v, t = key[order], v[order], t[order]
    first = np.r_[True, key[1:] != key[:-1]] if len(key) else np.zeros(0, bool)
    starts = np.flatnonzero(first)
    ukey = key[first]
    uv = np.maximum(v[first], EDGE_FLOOR)
    ut = np.logical_or.reduceat(t, starts) if len(starts) else np.zeros(0, bool)
    ur, uc = ukey // n, ukey % n
    indptr = np.r_[0, np.cumsum(np.bincount(ur, minlength=n))].astype(np.int64)
    adj = sparse.csr_matrix((uv, uc.astype(np.int32), indptr), shape=(n, n))
    return adj, ut


def rescore(local_metric, emb: np.ndarray, idx: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """f between every row i and its candidates idx[i] (M, k) → (M, k) float32 (inf where idx < 0)."""
    out = np.full(idx.shape, np.inf, dtype=np.float32)
    k = idx.shape[1]
    for s in range(0, len(idx), chunk):
        j = idx[s:s + chunk]
        ok = j >= 0
        ea = np.repeat(emb[s:s + len(j)], k, axis=0)[ok.ravel()]
        eb = emb[j[ok]]
        blk = np.full(j.shape, np.inf, dtype=np.float32)
        blk[ok] = local_metric.score(ea, eb)
        out[s:s + len(j)] = blk
    return out


def build_graph_from_embeddings(emb: np.ndarray, frames: np.ndarray, episode: np.ndarray, step: np.ndarray,
                                local_metric, cfg: GraphConfig, timings: dict | None = None) -> Graph:
    """The graph from node embeddings (N, D) and per-node frame / episode / step arrays."""
    timings = timings if timings is not None else {}
    n = len(emb)
    threshold = float(cfg.threshold if cfg.threshold is not None else local_metric.neighbour_threshold)
    if not np.isfinite(threshold):
        raise ValueError("the local metric has no neighbour_threshold (not calibrated); pass --threshold")
    t0 = time.time()
    index = NeighbourIndex(emb, kind=cfg.index, threads=cfg.threads)
    _, idx = index.search(emb, n_search(local_metric, cfg) + 1)
    idx = np.where(idx == np.arange(n)[:, None], -1, idx)  # drop self matches
    timings["search_s"] = time.time() - t0
    t0 = time.time()
    f = rescore(local_metric, emb, idx)
    f, idx = best_by_f(f, idx, cfg.k)
    rows, cols, vals = select_candidates(f, idx, threshold, cfg.max_neighbours, cfg.select)
    timings["rescore_s"] = time.time() - t0
    t0 = time.time()
    flags = np.zeros(len(rows), bool)
    if cfg.temporal:
        ta, tb = temporal_pairs(frames, episode, step)
        tv = local_metric.score(emb[ta], emb[tb]) if len(ta) else np.zeros(0, np.float32)
        rows, cols = np.r_[rows, ta], np.r_[cols, tb]
        vals, flags = np.r_[vals, tv], np.r_[flags, np.ones(len(ta), bool)]
    adj, temporal = assemble(n, rows, cols, vals, flags)
    timings["assemble_s"] = time.time() - t0
    params = {**asdict(cfg), "threshold_used": threshold, "n_nodes": n, "edge_floor": EDGE_FLOOR,
              "local_metric_info": getattr(local_metric, "info", {}), "format": FORMAT_VERSION}
    return Graph(adj, frames, emb, temporal, episode, step, params)


def build_graph(ds, local_metric, cfg: GraphConfig | None = None, progress: bool = False,
                timings: dict | None = None) -> Graph:
    """Encode the nodes' frames with the local metric's encoder and build the graph (see module doc)."""
    import torch
    from plan2vec.local_metric import dataset_observations

    cfg = cfg or GraphConfig()
    timings = timings if timings is not None else {}
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    split_frames = ds.frames(cfg.split)
    frames = cap_nodes(split_frames, ds.episode_id[split_frames], cfg.max_nodes)
    obs = dataset_observations(ds, local_metric.obs_kind)
    t0 = time.time()
    emb = local_metric.encode(_Rows(obs, frames), batch_size=cfg.batch_size, progress=progress, desc="graph: encode nodes")
    timings["encode_s"] = time.time() - t0
    g = build_graph_from_embeddings(emb, frames, ds.episode_id[frames], ds.step_index[frames], local_metric,
                                    cfg, timings)
    g.params["data"] = str(ds.root)
    g.params["obs"] = local_metric.obs_kind
    g.params["split_frames"] = int(len(split_frames))  # the split's frames; n_nodes of them are nodes
    return g


# ---------------------------------------------------------------------------------------------
# report and figure
def _state_distance_fn(task: str):
    try:
        import sim
        env = sim.make(task)
        return env.state_distance, getattr(env, "walls", None)
    except Exception:
        return (lambda a, b: np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)), None


def crosses_wall(pa: np.ndarray, pb: np.ndarray, walls, samples: int = 9) -> np.ndarray:
    """(E,) True where the straight segment between positions pa and pb passes through a wall box."""
    out = np.zeros(len(pa), bool)
    if not walls:
        return out
    for s in np.linspace(0, 1, samples):
        p = pa + s * (pb - pa)
        for w in walls:
            out |= (np.abs(p[:, 0] - w.cx) <= w.hx) & (np.abs(p[:, 1] - w.cy) <= w.hy)
    return out


def graph_report(graph: Graph, ds, precision_quantile: float | None = None, figure_path=None) -> dict:
    """Counts, degrees, components, edge precision and cross-trajectory share (uses ground-truth states,
    for the report only). Local radius = `precision_quantile` quantile of the ground-truth length of the
    one-step temporal pairs among the nodes; an edge is precise when its ground-truth length ≤ radius."""
    from scipy.sparse.csgraph import connected_components

    q = precision_quantile if precision_quantile is not None else graph.params.get("precision_quantile", 0.99)
    dist_fn, walls = _state_distance_fn(ds.task)
    states = ds.states[graph.frames]
    episode = graph.episode if graph.episode is not None else ds.episode_id[graph.frames]
    step = graph.step if graph.step is not None else ds.step_index[graph.frames]
    upper = sparse.triu(sparse.csr_matrix((np.arange(1, graph.adj.nnz + 1), graph.adj.indices, graph.adj.indptr),
                                          shape=graph.adj.shape), k=1).tocoo()
    a, b, pos = upper.row, upper.col, upper.data - 1
    temporal = graph.temporal[pos]
    length = np.asarray(dist_fn(states[a], states[b]), dtype=np.float64)
    ta, tb = temporal_pairs(graph.frames, episode, step)
    one_step = np.asarray(dist_fn(states[ta], states[tb]), dtype=np.float64) if len(ta) else length
    radius = float(np.quantile(one_step, q)) if len(one_step) else float("nan")
    deg = graph.degrees()
    n_comp, labels = connected_components(graph.adj, directed=False)
    sizes = np.bincount(labels)
    metric = ~temporal
    cross = episode[a] != episode[b]

    def share(x):
        return float(np.mean(x)) if len(x) else float("nan")

    def quant(x):
        return {str(p): float(np.quantile(x, p)) for p in (0.1, 0.5, 0.9, 0.99)} if len(x) else {}

    report = {
        "n_nodes": int(graph.n_nodes), "n_edges": int(len(a)),
        "n_temporal_edges": int(temporal.sum()), "n_metric_edges": int(metric.sum()),
        "degree": {"mean": float(deg.mean()), "median": float(np.median(deg)), "min": int(deg.min()),
                   "max": int(deg.max()), "p5": float(np.quantile(deg, 0.05)), "p95": float(np.quantile(deg, 0.95)),
                   "isolated": int((deg == 0).sum())},
        "components": int(n_comp), "largest_component_share": float(sizes.max() / graph.n_nodes),
        "local_radius": radius,
        "local_radius_definition": f"quantile {q} of the ground-truth length of one-step temporal pairs",
        "edge_precision": share(length <= radius), "metric_edge_precision": share(length[metric] <= radius),
        "metric_edge_precision_2x_radius": share(length[metric] <= 2 * radius),
        "cross_trajectory_share": share(cross), "metric_cross_trajectory_share": share(cross[metric]),
        "edge_length": quant(length), "metric_edge_length": quant(length[metric]),
        "temporal_edge_length": quant(length[temporal]),
        "f_metric_edges": quant(graph.adj.data[~graph.temporal]), "f_temporal_edges": quant(graph.adj.data[graph.temporal]),
    }
    if walls is not None:
        cw = crosses_wall(states[a, :2].astype(np.float64), states[b, :2].astype(np.float64), walls)
        report["wall_crossing_edges"] = int(cw.sum())
        report["wall_crossing_share"] = share(cw)
    if figure_path is not None:
        plot_graph(graph, ds, figure_path, length=length, temporal=temporal, radius=radius, walls=walls)
    return report


def plot_graph(graph: Graph, ds, path, length=None, temporal=None, radius=None, walls=None, n_queries: int = 6,
               seed: int = 0, zoom: float = 0.05, dpi: int = 80) -> None:
    """Neighbour clusters in state space: an overview with the query nodes, the edge-length histogram,
    and one zoomed panel per query (its graph neighbours coloured by trajectory, each neighbour's own
    trajectory drawn through it, walls grey). Positions are states[:, :2] (point mass)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    states = ds.states[graph.frames][:, :2]
    episode = graph.episode if graph.episode is not None else ds.episode_id[graph.frames]
    step = graph.step if graph.step is not None else ds.step_index[graph.frames]
    rng = np.random.default_rng(seed)
    deg = graph.degrees()
    cand = np.flatnonzero(deg > 2)
    queries = rng.choice(cand if len(cand) else np.arange(graph.n_nodes), size=min(n_queries, graph.n_nodes), replace=False)
    cmap = plt.get_cmap("tab10")
    fig, axes = plt.subplots(2, 4, figsize=(14, 7))
    ax = axes.ravel()

    def draw_walls(a):
        for w in walls or ():
            a.add_patch(Rectangle((w.cx - w.hx, w.cy - w.hy), 2 * w.hx, 2 * w.hy, color="0.45", zorder=1))

    lim = max(0.3, float(np.abs(states).max()) + 0.01)
    sub = rng.choice(graph.n_nodes, size=min(graph.n_nodes, 4000), replace=False)
    ax[0].scatter(states[sub, 0], states[sub, 1], s=1, color="0.8")
    ax[0].add_patch(Rectangle((-0.29, -0.29), 0.58, 0.58, fill=False, color="0.45"))  # the arena's slide range
    draw_walls(ax[0])
    for qi, q in enumerate(queries):
        ax[0].scatter(*states[q], marker="*", s=120, color=cmap(qi % 10), edgecolor="k", zorder=3)
        ax[0].text(states[q, 0] + 0.012, states[q, 1] + 0.012, str(qi + 1), fontsize=9)
    ax[0].set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal", title=f"{graph.n_nodes} nodes, query nodes")
    if length is not None:
        bins = np.linspace(0, np.quantile(length, 0.999) * 1.05 + 1e-9, 50)
        ax[4].hist(length[~temporal], bins=bins, alpha=0.6, label="local-metric edges")
        ax[4].hist(length[temporal], bins=bins, alpha=0.6, label="temporal edges")
        if radius is not None:
            ax[4].axvline(radius, color="tab:red", ls="--", label=f"local radius {radius:.3f}")
        ax[4].set(xlabel="ground-truth edge length (m)", ylabel="edges", title="edge lengths")
        ax[4].legend(fontsize=8)
    panels = [1, 2, 3, 5, 6, 7]
    for qi, q in enumerate(queries[:len(panels)]):
        a = ax[panels[qi]]
        nb = graph.neighbours(q)
        x0, y0 = states[q]
        near = (np.abs(states[:, 0] - x0) < zoom) & (np.abs(states[:, 1] - y0) < zoom)
        a.scatter(states[near, 0], states[near, 1], s=3, color="0.85", zorder=0)
        eps = list(dict.fromkeys([int(episode[q])] + [int(episode[j]) for j in nb]))
        colour = {e: cmap(i % 10) for i, e in enumerate(eps)}
        for j in np.r_[q, nb]:  # each node's own trajectory, ±2 steps around it
            tr = np.flatnonzero((episode == episode[j]) & (np.abs(step - step[j]) <= 2))
            a.plot(states[tr, 0], states[tr, 1], color=colour[int(episode[j])], lw=0.8, alpha=0.7, zorder=1)
        for j in nb:
            a.plot([x0, states[j, 0]], [y0, states[j, 1]], color="k", lw=0.4, alpha=0.5, zorder=2)
            a.scatter(*states[j], s=22, color=colour[int(episode[j])], edgecolor="k", linewidth=0.4, zorder=3)
        a.scatter(x0, y0, marker="*", s=160, color=colour[int(episode[q])], edgecolor="k", zorder=4)
        draw_walls(a)
        n_other = len({int(episode[j]) for j in nb} - {int(episode[q])})
        a.set(xlim=(x0 - zoom, x0 + zoom), ylim=(y0 - zoom, y0 + zoom), aspect="equal",
              title=f"query {qi + 1}: {len(nb)} nbrs, {n_other} other traj.")
        a.tick_params(labelsize=7)
    fig.suptitle(f"{ds.task}: graph neighbours (colour = trajectory)")
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=dpi)


# ---------------------------------------------------------------------------------------------
# CLI
@dataclass(kw_only=True)
class GraphArgs(GraphConfig):
    """Build RUN/graph.npz from RUN/local_metric.pt over a data set, with its report RUN/graph.json."""

    run: Path
    """run folder holding local_metric.pt"""
    data: Path
    """data-set folder (written by collect/)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    no_report: bool = False
    """skip the report and figure"""


def main(args: GraphArgs) -> dict:
    import torch
    from collect.dataset import open_dataset
    from plan2vec.local_metric import LocalMetric

    lm_path = args.run / "local_metric.pt"
    if not lm_path.exists():
        raise SystemExit(f"{lm_path}: no local metric; train one with python -m plan2vec.local_metric "
                         f"--data {args.data} --out {args.run}")
    torch.set_num_threads(args.threads)
    cfg = GraphConfig(**{k: v for k, v in asdict(args).items() if k in GraphConfig.__dataclass_fields__})
    ds = open_dataset(args.data)
    lm = LocalMetric.load(lm_path, args.device)
    timings: dict = {}
    t0 = time.time()
    g = build_graph(ds, lm, cfg, timings=timings)
    timings["total_s"] = time.time() - t0
    g.save(args.run / "graph.npz")
    out = {"config": asdict(cfg), "data": str(args.data), "timings": {k: round(v, 2) for k, v in timings.items()}}
    if not args.no_report:
        out["report"] = graph_report(g, ds, cfg.precision_quantile, figure_path=args.run / "figures" / "graph.png")
    atomic.write_json(args.run / "graph.json", out)
    r = out.get("report", {})
    print(f"graph: {g.n_nodes} nodes, {g.n_edges} edges in {timings['total_s']:.1f} s -> {args.run / 'graph.npz'}")
    if r:
        print(f"  components {r['components']} (largest {r['largest_component_share']:.4f}), degree mean "
              f"{r['degree']['mean']:.1f}, edge precision {r['edge_precision']:.3f} (radius {r['local_radius']:.4f}), "
              f"metric edges across trajectories {r['metric_cross_trajectory_share']:.3f}"
              + (f", wall-crossing {r['wall_crossing_edges']}" if "wall_crossing_edges" in r else ""))
    return out


if __name__ == "__main__":
    import tyro

    main(tyro.cli(GraphArgs))
