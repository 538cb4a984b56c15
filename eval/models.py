"""What the closed loop needs from a plan2vec run folder, behind one small interface.

`RunModels` bundles the learned pieces of a run (local metric + its graph, φ and its node latents, the
VAE) as numpy-in/numpy-out callables, so planners never touch torch and tests can build a fake run
("latent = state") without networks. `load_run(run_dir, ds)` builds it from the run-folder contract
(docs/ARCHITECTURE.md): local_metric.pt, graph.npz, global_metric.pt, node_latents.npy, vae.pt.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp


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
    node_latents: np.ndarray | None = None
    """(N, d) φ of every node (plan2vec planners)"""
    global_embed: Callable[[np.ndarray], np.ndarray] | None = None
    """obs (B, ...) → (B, d) φ"""
    vae_encode: Callable[[np.ndarray], np.ndarray] | None = None
    """obs (B, ...) → (B, z) VAE posterior means"""
    vae_node_latents: np.ndarray | None = None
    """(N, z) VAE means of every node (computed on first use when None)"""
    obs_kind: str = "image"
    run_dir: Path | None = None
    config: dict = field(default_factory=dict)
    variant: dict = field(default_factory=dict)
    """what distinguishes this run for the ablation rows: reward, value iteration, latent_dim, seed"""
    step_scale: float | None = None
    """f of a typical one-step move: the median f over the graph's temporal (consecutive-frame) edges
    (None: neighbour_threshold)"""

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


def _fingerprint(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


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


def load_run(run_dir, ds, device: str = "auto", need_vae: bool = True, progress: bool = True) -> RunModels:
    """RunModels from a run folder written by `python -m plan2vec.train` (files per the contract).

    ds: the run's data set (collect.dataset.Dataset): node images for the VAE latents come from it.
    Missing optional parts (φ, VAE) leave their fields None; their planners then refuse with a message."""
    from plan2vec.graph import Graph, NeighbourIndex
    from plan2vec.local_metric import LocalMetric

    run_dir = Path(run_dir)
    for f in ("local_metric.pt", "graph.npz"):
        if not (run_dir / f).exists():
            raise FileNotFoundError(f"{run_dir / f}: missing (train the run with `python -m plan2vec.train "
                                    f"--data DIR --out {run_dir}`)")
    lm = LocalMetric.load(run_dir / "local_metric.pt", device)
    g = Graph.load(run_dir / "graph.npz")
    temporal = np.asarray(getattr(g, "temporal", np.zeros(0, bool)), dtype=bool)
    step_scale = float(np.median(g.adj.data[temporal])) if temporal.size == g.adj.nnz and temporal.any() else None
    graph = GraphView(adj=g.adj, frames=np.asarray(g.frames), embeddings=np.asarray(g.embeddings, dtype=np.float32))
    index = NeighbourIndex(graph.embeddings)

    def search(q, k):  # one query at a time: one faiss thread (see eval.common.single_query_threads)
        from eval.common import single_query_threads
        single_query_threads()
        return index.search(q, k)
    config = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else {}
    obs_kind = getattr(lm, "obs_kind", "image")
    m = RunModels(graph=graph, local_encode=lm.encode, local_score=lm.score,
                  neighbour_threshold=float(lm.neighbour_threshold), search=search,
                  obs_kind=obs_kind, run_dir=run_dir, config=config, variant=run_variant(config),
                  step_scale=step_scale)
    if (run_dir / "global_metric.pt").exists():
        from plan2vec.global_metric import GlobalMetric
        gm = GlobalMetric.load(run_dir / "global_metric.pt", device)
        m.global_embed = gm.embed
        if (run_dir / "node_latents.npy").exists():
            m.node_latents = np.load(run_dir / "node_latents.npy").astype(np.float32)
        else:
            m.node_latents = gm.embed(_node_obs(ds, graph.frames, obs_kind))
        if m.node_latents.shape[0] != graph.n_nodes:
            raise ValueError(f"{run_dir / 'node_latents.npy'}: {m.node_latents.shape[0]} rows for "
                             f"{graph.n_nodes} graph nodes")
    if need_vae and (run_dir / "vae.pt").exists():
        from plan2vec.vae import VAE
        vae = VAE.load(run_dir / "vae.pt", device)
        m.vae_encode = vae.encode
        m.vae_node_latents = cached_node_latents(run_dir, "vae", vae.encode, ds, graph.frames, obs_kind,
                                                 (run_dir / "vae.pt").stat().st_mtime_ns)
    return m


def _node_obs(ds, frames, obs_kind):
    return ds.images[frames] if obs_kind == "image" else ds.states[frames]


def cached_node_latents(run_dir: Path, name: str, fn, ds, frames, obs_kind, stamp) -> np.ndarray:
    """fn over the node observations, cached in RUN/eval_cache/ (keyed by the nodes and a model stamp)."""
    from eval.common import atomic_write_bytes

    key = _fingerprint(np.asarray(frames), np.asarray([stamp], dtype=np.int64))
    p = Path(run_dir) / "eval_cache" / f"{name}_node_latents-{key}.npy"
    if p.exists():
        return np.load(p)
    out, B = [], 2048
    for i in range(0, len(frames), B):
        out.append(fn(_node_obs(ds, frames[i:i + B], obs_kind)))
    z = np.concatenate(out).astype(np.float32)
    import io
    buf = io.BytesIO()
    np.save(buf, z)
    atomic_write_bytes(p, buf.getvalue())
    return z
