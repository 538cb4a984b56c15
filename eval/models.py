"""What the closed loop needs from a graph run and its representations, behind one small interface.

`RunModels` bundles the graph run's local metric and graph (shared by every method) and the loaded
representations (`LoadedRepresentation`, eval/latents.py: node latents + distance + identity) as numpy-in/numpy-out
callables, so planners never touch torch and tests can build a fake run ("latent = state") without
networks. `load_run(run_dir, ds, reps)` builds it from the run-folder contract (docs/ARCHITECTURE.md):
local_metric.pt, graph.npz; φ (global_metric.pt, node_latents.npy) and the local-metric encoder are the
graph run's own representations; every other representation lives in RUN/reps/<name>-<config hash>-s<seed>/.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

from eval.latents import LoadedRepresentation  # noqa: F401  (re-exported: RunModels.reps holds them)

LOCALISE_HNSW_ABOVE = 200_000  # graph nodes above which localisation uses an HNSW index


@dataclass
class GraphView:
    """The data-set graph as the planners see it.

    adj: (N, N) CSR, symmetric, edge value = local metric f (or ground-truth distance for the oracle);
    frames: (N,) global data-set frame index of each node; embeddings: (N, D) local-metric encoder
    outputs (the localisation index runs over them), None for the ground-truth graph."""

    adj: sp.csr_matrix
    frames: np.ndarray
    embeddings: np.ndarray | None = None

    def __post_init__(self):
        self.adj = sp.csr_matrix(self.adj)
        self.adj.sort_indices()
        self.frames = np.asarray(self.frames, dtype=np.int64)

    @property
    def n_nodes(self) -> int:
        return self.adj.shape[0]

    def neighbours(self, i: int) -> np.ndarray:
        return self.adj.indices[self.adj.indptr[i]:self.adj.indptr[i + 1]]

    def edge_values(self, i: int) -> np.ndarray:
        return self.adj.data[self.adj.indptr[i]:self.adj.indptr[i + 1]]

    def is_neighbour(self, i: int, j: int) -> bool:
        nb = self.neighbours(i)
        k = np.searchsorted(nb, j)
        return bool(k < len(nb) and nb[k] == j)


@dataclass
class RunModels:
    """Learned pieces of one run. Observations are what the run's networks take: (B, 64, 64, 3) uint8
    images (the default) or (B, S) float states for a state-observation run (`obs_kind`)."""

    graph: GraphView
    local_encode: Callable[[np.ndarray], np.ndarray]
    """obs (B, ...) → (B, D) local-metric embeddings"""
    local_score: Callable[[np.ndarray, np.ndarray], np.ndarray]
    """row-paired embeddings (M, D), (M, D) → (M,) f (small = close)"""
    neighbour_threshold: float
    search: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]
    """queries (M, D), k → (dist (M, k), node idx (M, k)) over graph.embeddings"""
    reps: dict = field(default_factory=dict)
    """representation name → LoadedRepresentation (node latents, encode, distance, identity)"""
    obs_kind: str = "image"
    run_dir: Path | None = None
    config: dict = field(default_factory=dict)
    variant: dict = field(default_factory=dict)
    """what distinguishes this run for the ablation rows: reward, value iteration, latent_dim, seed"""
    step_scale: float | None = None
    """f of a typical one-step move: the median f over the graph's temporal (consecutive-frame) edges
    (None: neighbour_threshold)"""

    node_positions: np.ndarray | None = None
    """(N, p) recorded positions of the graph nodes (ground truth: only the gt-greedy yardstick reads it)"""
    graph_hash: str | None = None
    """content hash of local_metric.pt + graph.npz (the graph every method plans on)"""
    capped_nodes: str | None = None
    """hash of the node frames when the graph holds only some of its split (`--graph.max-nodes`), else None:
    the ground-truth graph of the privileged planners is built on the same node set, so their results
    depend on it (an uncapped node set is the data's split, which the data fingerprint already names)"""

    def observe(self, obs: np.ndarray, info: dict) -> np.ndarray:
        """The network input of one env observation (a batch of 1)."""
        x = obs if self.obs_kind == "image" else np.asarray(info["state"], dtype=np.float32)
        return np.asarray(x)[None]


def faiss_search(vectors: np.ndarray):
    """Exact L2 search over `vectors` (faiss IndexFlatL2); returns search(q, k) -> (dist, idx)."""
    import faiss

    v = np.ascontiguousarray(vectors, dtype=np.float32)
    index = faiss.IndexFlatL2(v.shape[1])
    index.add(v)

    def search(q, k):
        from eval.common import single_query_threads
        single_query_threads()
        k = min(int(k), len(v))
        d, i = index.search(np.ascontiguousarray(q, dtype=np.float32).reshape(-1, v.shape[1]), k)
        return np.sqrt(np.maximum(d, 0)), i
    return search


def run_variant(config: dict) -> dict:
    """Ablation coordinates of a run from its config.json (missing keys → None)."""
    def find(d, *names):
        if not isinstance(d, dict):
            return None
        for n in names:
            if n in d and not isinstance(d[n], dict):
                return d[n]
        for v in d.values():
            r = find(v, *names)
            if r is not None:
                return r
        return None
    return {"reward": find(config, "reward"), "value_iteration": find(config, "variant"),
            "latent_dim": find(config, "latent_dim"), "seed": find(config, "seed"),
            "obs": find(config, "obs")}


def load_run(run_dir, ds, device: str = "auto", reps=(), rep_configs: dict | None = None,
             progress: bool = True) -> RunModels:
    """RunModels from a graph run folder written by `python -m plan2vec.train` (files per the contract),
    with the representations named in `reps` loaded (their folders must exist: see
    `eval.representations.ensure_trained`).

    ds: the run's data set (collect.dataset.Dataset): node images for the node latents come from it.
    rep_configs: name → config object of the representations that are not graph-run ones."""
    from plan2vec.checkpoints import load_checked
    from plan2vec.graph import Graph, NeighbourIndex
    from plan2vec.local_metric import LocalMetric

    from eval.representations import load_representation

    run_dir = Path(run_dir)
    for f in ("local_metric.pt", "graph.npz"):
        if not (run_dir / f).exists():
            raise FileNotFoundError(f"{run_dir / f}: missing (train the run with `python -m plan2vec.train "
                                    f"--data DIR --out {run_dir}`)")
    how = f"delete it and train the run again (python -m plan2vec.train --data DIR --out {run_dir} --resume)"
    lm = load_checked(LocalMetric.load, run_dir / "local_metric.pt", device, retrain=how)
    g = load_checked(Graph.load, run_dir / "graph.npz", retrain=how)
    temporal = np.asarray(getattr(g, "temporal", np.zeros(0, bool)), dtype=bool)
    step_scale = float(np.median(g.adj.data[temporal])) if temporal.size == g.adj.nnz and temporal.any() else None
    graph = GraphView(adj=g.adj, frames=np.asarray(g.frames), embeddings=np.asarray(g.embeddings, dtype=np.float32))
    # exact up to LOCALISE_HNSW_ABOVE nodes; HNSW above, where an exact search per decision grows with N
    # (bench/planning_time.py: 22.6 ms at 1M nodes flat, 0.06 ms HNSW, the same node on 200 of 200 queries)
    index = NeighbourIndex(graph.embeddings, kind="hnsw" if graph.n_nodes > LOCALISE_HNSW_ABOVE else "flat",
                           threads=1)

    def search(q, k):  # one query at a time: one faiss thread (see eval.common.single_query_threads)
        from eval.common import single_query_threads
        single_query_threads()
        return index.search(q, k)
    config = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else {}
    obs_kind = getattr(lm, "obs_kind", "image")
    m = RunModels(graph=graph, local_encode=lm.encode, local_score=lm.score,
                  neighbour_threshold=float(lm.neighbour_threshold), search=search,
                  obs_kind=obs_kind, run_dir=run_dir, config=config, variant=run_variant(config),
                  step_scale=step_scale, graph_hash=_graph_hash(run_dir), capped_nodes=_capped_nodes(g))
    for name in reps:
        m.reps[name] = load_representation(name, m, ds, device, (rep_configs or {}).get(name))
    import sim
    if ds.task in sim.task_ids() and sim.traits(ds.task).position_dims:
        m.node_positions = np.asarray(ds.states[graph.frames][:, :sim.traits(ds.task).position_dims], np.float32)
    return m


def _capped_nodes(g) -> str | None:
    """Short hash of a capped graph's node frames (None when the graph holds its whole split)."""
    split = (getattr(g, "params", None) or {}).get("split_frames")
    if split is None or int(split) <= len(g.frames):
        return None
    return hashlib.sha256(np.ascontiguousarray(np.asarray(g.frames, np.int64)).tobytes()).hexdigest()[:16]


def _graph_hash(run_dir: Path) -> str:
    """Hash of the local metric and the graph as learned (their `content_digest`s: both files also record
    the data set's path, which does not enter)."""
    from plan2vec.representation import content_digest
    h = hashlib.sha256()
    for f in ("local_metric.pt", "graph.npz"):
        h.update(bytes.fromhex(content_digest(Path(run_dir) / f)))
    return h.hexdigest()[:16]
