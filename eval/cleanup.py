"""Graph clean-up: drop the edges the agent repeatedly fails to traverse (sparse graphical memory, SGM:
Emmons et al. 2020, "Sparse Graphical Memory for Robust Planning").

A learned local metric joins a few frames on either side of a thin wall (the C-maze run with 3 such
edges among ~300k); every graph planner then sends the agent into the wall, and the same episodes fail
for greedy and dijkstra alike. SGM's remedy needs no ground truth: the agent practises, and an edge it
gets stuck on is removed. Here, before a method's evaluation (`--cleanup`):

1. the method plays the task's `cleanup` episodes (the evaluation generator with its own seed: never the
   test or dev episodes) on the run's graph, with the stuck escape (`StuckEscape`) on;
2. at each stuck detection, every graph edge of the waypoint chains chosen in the stuck window is
   implicated (the chain from the localised node to the waypoint: which hop failed is not observable
   from images, so each of them is);
3. an edge implicated in at least `cleanup_failures` episodes is removed (both directions), and the
   method is evaluated on the cleaned graph, with its own clean-up (its own agent's experience).

Localisation is unchanged (the nodes stay); planners that do not walk edges (interp) see only the
changed final-approach rule. The record of each result carries what the pass did (`cleanup`), with the
wall-crossing edges before and after, counted from ground-truth positions for the report only.
"""
from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import scipy.sparse as sp

from eval.models import GraphView


def without_edges(graph: GraphView, edges) -> GraphView:
    """A copy of `graph` without the undirected edges (i, j) listed (both directions); nodes unchanged."""
    edges = np.asarray(sorted(edges), dtype=np.int64).reshape(-1, 2)
    adj = graph.adj.tocsr(copy=True)
    if len(edges):
        drop = sp.csr_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                             shape=adj.shape, dtype=bool)
        coo = adj.tocoo()
        keep = ~np.asarray(drop[coo.row, coo.col]).ravel()
        adj = sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=adj.shape)
    return dataclasses.replace(graph, adj=adj)


def wall_crossings(env, graph: GraphView, ds) -> int | None:
    """Edges of `graph` whose straight segment between the nodes' recorded positions passes through a wall
    (ground truth, for the report only); None for a task without walls."""
    walls = getattr(env, "walls", None)
    if not walls:
        return None
    from plan2vec.graph import crosses_wall
    up = sp.triu(graph.adj, k=1).tocoo()
    pos = np.asarray(ds.states[np.sort(graph.frames)], dtype=np.float64)  # one sorted read of the node states
    order = np.argsort(np.argsort(graph.frames))
    pa, pb = pos[order[up.row], :2], pos[order[up.col], :2]
    return int(crosses_wall(pa, pb, walls).sum())


def clean_up(env, ds, models, planner, localiser, servo, representation, cfg, step_change: float,
             label: str = "") -> tuple:
    """Play the clean-up episodes with `planner`; returns (models on the cleaned graph, what was done)."""
    from tqdm import tqdm

    from eval import episodes as E
    from eval.rollout import StuckEscape, rollout_episode

    es = E.load_or_create(cfg.task, kind="cleanup", progress=cfg.progress)
    eps = es.episodes[: cfg.cleanup_episodes] if cfg.cleanup_episodes else es.episodes
    escape = StuckEscape(planner, step_change, cfg.stuck_window, cfg.stuck_change)
    counts: Counter = Counter()
    success = []
    bar = tqdm(eps, desc=f"{cfg.task} {label} clean-up", disable=not cfg.progress, dynamic_ncols=True)
    for ep in bar:
        r = rollout_episode(env, ds, ep, planner, localiser, servo, models=models, representation=representation,
                            escape=escape)
        counts.update(escape.failed_edges)
        success.append(bool(r["success"]))
        bar.set_postfix(implicated=len(counts))
    drop = sorted(e for e, c in counts.items() if c >= cfg.cleanup_failures)
    cleaned = without_edges(models.graph, drop)
    info = {"episodes": len(eps), "episodes_fingerprint": es.fingerprint(), "failures": int(cfg.cleanup_failures),
            "success": float(np.mean(success)) if success else float("nan"),
            "edges_implicated": len(counts), "edges_removed": len(drop),
            "edges_before": int(models.graph.adj.nnz // 2), "edges_after": int(cleaned.adj.nnz // 2),
            "wall_crossing_before": wall_crossings(env, models.graph, ds),
            "wall_crossing_after": wall_crossings(env, cleaned, ds)}
    return dataclasses.replace(models, graph=cleaned), info
