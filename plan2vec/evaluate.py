"""Graph planning success of a run: held-out start/goal node pairs, greedy planning on the graph with V.

Held-out pairs (fixed seed): start and goal are nodes of *validation* episodes (episode i % 10 == 9),
which the planning game never uses as starts or goals. When the graph has no validation nodes, the
validation frames are localised into it (nearest node in the local metric's embedding). Pairs are at
least `min_hops` apart on the graph (shortest path in hops) and connected.

CLI: python -m plan2vec.evaluate --run RUN [--horizon 50]  (reads RUN/graph.npz, RUN/node_latents.npy)
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import shortest_path

from plan2vec.planning_game import SLACK, GraphTables, graph_planning_success, graph_planning_success_slack

EVAL_SEED = 12345  # fixed: every run of every method is scored on the same pairs of a graph


def heldout_pairs(adj, candidates, n: int = 500, seed: int = EVAL_SEED, min_hops: int = 5, chunk: int = 64,
                  max_cells: int = 16_000_000, large_goals: int = 8):
    """n (start, goal) pairs from `candidates` (node ids), connected and ≥ min_hops apart on the graph.

    The hop counts come from breadth-first searches from `chunk` starts at a time; each start keeps the
    first valid of 8 goal candidates. On a large graph (chunk × N > `max_cells`) one call searches fewer
    starts, so its (chunk, N) distance matrix stays within max_cells (128 MB: 64 starts over 1M nodes held
    6.4 GB), and each start keeps up to `large_goals` valid goals of 8 × large_goals candidates (500 single-
    goal searches over 1M nodes took 4 min). adj is the symmetric graph, searched as directed (no
    symmetrised copy). Returns (starts (n,), goals (n,), hops (n,) hop counts). Deterministic in seed."""
    large = adj.shape[0] * chunk > max_cells
    per_start = large_goals if large else 1
    chunk = max(1, max_cells // adj.shape[0]) if large else chunk
    rng = np.random.default_rng(seed)
    cand = np.unique(np.asarray(candidates, dtype=np.int64))
    if len(cand) < 2:
        raise ValueError(f"need at least 2 candidate nodes for held-out pairs, got {len(cand)}")
    starts, goals, hops = [], [], []
    tries = 0
    while sum(len(s) for s in starts) < n and tries < 50:
        tries += 1
        s = rng.choice(cand, size=chunk)
        d = shortest_path(adj, unweighted=True, directed=True, indices=s)  # (chunk, N) hops
        g = rng.choice(cand, size=(chunk, 8 * per_start))  # goal candidates per start; the first valid kept
        h = np.take_along_axis(d, g, 1)
        ok = np.isfinite(h) & (h >= min_hops)
        for _ in range(per_start):
            first = np.argmax(ok, 1)
            has = ok[np.arange(chunk), first]
            starts.append(s[has]); goals.append(g[np.arange(chunk), first][has])
            hops.append(h[np.arange(chunk), first][has])
            ok[np.arange(chunk), first] = False
    starts, goals, hops = (np.concatenate(a)[:n] for a in (starts, goals, hops))
    if len(starts) < n:
        raise ValueError(f"found only {len(starts)} held-out pairs ≥ {min_hops} hops apart: is the graph connected?")
    return starts.astype(np.int64), goals.astype(np.int64), hops.astype(np.int64)


MAX_LOCALISED = 5000  # validation frames localised into a graph without validation nodes (evenly spaced)


def validation_nodes(graph_frames, val_frames, embeddings=None, local_metric=None, val_obs=None) -> tuple[np.ndarray, str]:
    """Node ids of validation frames in the graph, or (when the graph holds none) the nearest nodes in the
    local metric's embedding of at most MAX_LOCALISED validation frames, evenly spaced (held-out pairs
    need a few hundred; localising all 100k validation frames of a 1M data set cost minutes and 1.2 GB).
    val_obs: a function of the frame indices that returns their observations.
    Returns (nodes, how) with how ∈ {'validation nodes', 'localised'}."""
    pos = {int(f): i for i, f in enumerate(np.asarray(graph_frames))}
    nodes = np.array([pos[int(f)] for f in val_frames if int(f) in pos], dtype=np.int64)
    if len(nodes) >= 2:
        return nodes, "validation nodes"
    if embeddings is None or local_metric is None or val_obs is None:
        raise ValueError("the graph holds no validation frames; localising them needs the local metric")
    from plan2vec.graph import NeighbourIndex
    val_frames = np.asarray(val_frames)
    if len(val_frames) > MAX_LOCALISED:
        val_frames = val_frames[np.linspace(0, len(val_frames) - 1, MAX_LOCALISED).astype(np.int64)]
    q = local_metric.encode(val_obs(val_frames))
    _, idx = NeighbourIndex(np.asarray(embeddings, dtype=np.float32)).search(q, 1)
    return np.unique(idx[:, 0]).astype(np.int64), "localised"


@dataclass
class EvaluateArgs:
    """Graph planning success of a trained run folder (greedy steps with V on the graph)."""

    run: Path
    """run folder with graph.npz and node_latents.npy"""
    data: Path | None = None
    """data set (default: the one in RUN/config.json)"""
    horizon: int = 50
    """hop budget per pair"""
    pairs: int = 500
    """held-out pairs"""
    min_hops: int = 5
    """pairs at least this many hops apart"""


def evaluate_run(run, data=None, horizon: int = 50, pairs: int = 500, min_hops: int = 5) -> dict:
    """Graph planning success of RUN/node_latents.npy on RUN/graph.npz (both planners, see the module doc)."""
    from collect.dataset import open_dataset
    from plan2vec.graph import Graph
    from plan2vec.local_metric import LocalMetric, dataset_observations

    run = Path(run)
    cfg = json.loads((run / "config.json").read_text())
    ds = open_dataset(data or cfg["data"])
    graph = Graph.load(run / "graph.npz")
    z = np.load(run / "node_latents.npy")
    lm = LocalMetric.load(run / "local_metric.pt", "cpu")
    val = ds.frames("val")
    nodes, how = validation_nodes(graph.frames, val, graph.embeddings, lm,
                                  lambda f: np.asarray(dataset_observations(ds, lm.obs_kind)[f]))
    tables = GraphTables(graph.adj)
    s, g, hops = heldout_pairs(graph.adj, nodes, pairs, EVAL_SEED, min_hops)
    out = {"pairs_from": how, "n_pairs": int(len(s)), "horizon": horizon, "optimal_hops_mean": float(hops.mean())}
    for key, avoid in (("", True), ("_plain", False)):
        r = graph_planning_success(graph.adj, z, s, g, horizon, tables=tables, avoid_revisits=avoid)
        ok = r["steps"] >= 0
        out[f"success{key}"] = r["success"]
        out[f"mean_steps{key}"] = r["mean_steps"]
        out[f"steps_over_optimal{key}"] = float((r["steps"][ok] / np.maximum(hops[ok], 1)).mean()) if ok.any() else None
    out["success_slack"] = graph_planning_success_slack(z, s, g, hops, tables)["success"]
    out["slack"] = SLACK
    return out


if __name__ == "__main__":
    import tyro

    a = tyro.cli(EvaluateArgs)
    r = evaluate_run(a.run, a.data, a.horizon, a.pairs, a.min_hops)
    print(json.dumps(r, indent=2))
