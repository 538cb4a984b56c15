"""Planning time per decision against graph size, for plan2vec-greedy, plan2vec-interp and dijkstra.

    python bench/planning_time.py                          # 1k, 10k, 100k nodes; writes leaderboard/planning_time.*
    python bench/planning_time.py --sizes 1000 10000 --decisions 100

The planners are the closed loop's own classes (eval/planners.py), timed side by side on the same
graphs and the same (current, goal) pairs, interleaved so a change in machine load hits all three.
Graphs are synthetic stand-ins for a data-set graph of N frames: N positions uniform in the open
arena, each joined to its `k` nearest neighbours (symmetrised), node latents = an isometric embedding
of the positions into `latent_dim` dimensions (a perfect φ; only the cost matters here). One decision:
- plan2vec-greedy: ‖φ(n) − φ(g)‖ over the current node's neighbours (cost: the degree);
- plan2vec-interp: one point on the latent line snapped to its nearest node (faiss flat up to 5k
  nodes, HNSW above: eval.planners.LatentIndex);
- dijkstra: a full single-source shortest-path search (scipy.sparse.csgraph) + the next hop, i.e. one
  re-plan, which the closed loop does every decision.
Localisation (faiss search of one 32-d local-metric embedding among N + re-scoring) is timed too,
reported separately: it is shared by all three planners.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import os
import platform
import time
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class PlanningTimeConfig:
    """Time one planning decision of each planner on graphs of growing size."""

    sizes: tuple[int, ...] = (1000, 10000, 100000)
    """graph sizes N (nodes)"""
    k: int = 10
    """nearest neighbours per node (the graph is symmetrised, so degrees are ≥ k)"""
    latent_dim: int = 8
    """dimension of φ (plan2vec.train's default)"""
    embed_dim: int = 32
    """dimension of the local-metric embedding (localisation)"""
    decisions: int = 200
    """timed decisions per planner and size (dijkstra: min(decisions, dijkstra_decisions))"""
    dijkstra_decisions: int = 30
    """timed dijkstra decisions per size (each is a full graph search)"""
    repeats: int = 5
    """greedy/interp: time each decision this many times and keep the median (sub-µs timer noise)"""
    seed: int = 0
    """graph and query seed"""
    out: Path = Path("leaderboard")
    """writes planning_time.json, planning_time.md and planning_time.png here"""


def synthetic_graph(n: int, k: int, latent_dim: int, embed_dim: int, seed: int):
    import faiss
    import scipy.sparse as sp

    from eval.models import GraphView

    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.29, 0.29, size=(n, 2)).astype(np.float32)
    index = faiss.IndexFlatL2(2)
    index.add(xy)
    faiss.omp_set_num_threads(os.cpu_count() or 1)
    _, nb = index.search(xy, k + 1)
    rows = np.repeat(np.arange(n), k)
    cols = nb[:, 1:].reshape(-1)
    w = np.linalg.norm(xy[rows] - xy[cols], axis=1) + 1e-6
    adj = sp.coo_matrix((np.r_[w, w], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n)).tocsr()
    q, _ = np.linalg.qr(rng.normal(size=(latent_dim, 2)))  # (d, 2), orthonormal columns: an isometry 2 → d
    z = (xy / 0.02) @ q.T
    qe, _ = np.linalg.qr(rng.normal(size=(embed_dim, 2)))
    emb = ((xy / 0.02) @ qe.T).astype(np.float32)
    return GraphView(adj=adj, frames=np.arange(n), embeddings=emb), z.astype(np.float32), xy


def _time(fn, repeats: int) -> float:
    best = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best.append(time.perf_counter() - t)
    return float(np.median(best))


def bench_size(cfg: PlanningTimeConfig, n: int) -> dict:
    import faiss

    from eval.common import single_query_threads
    from eval.planners import GreedyPlanner, InterpPlanner, LatentIndex, ShortestPathPlanner

    t0 = time.time()
    graph, z, xy = synthetic_graph(n, cfg.k, cfg.latent_dim, cfg.embed_dim, cfg.seed)
    build_s = time.time() - t0
    single_query_threads()
    planners = {"plan2vec-greedy": GreedyPlanner(graph, z, "plan2vec-greedy"),
                "plan2vec-interp": InterpPlanner(graph, z, index=LatentIndex(z)),
                "dijkstra": ShortestPathPlanner(graph, "dijkstra")}
    loc_index = faiss.IndexFlatL2(cfg.embed_dim)
    loc_index.add(graph.embeddings)
    rng = np.random.default_rng(cfg.seed + n)
    pairs = rng.integers(0, n, size=(cfg.decisions, 2))
    times = {m: [] for m in planners}
    times["localisation"] = []
    for i, (c, g) in enumerate(pairs):
        c, g = int(c), int(g)
        for name, p in planners.items():
            if name == "dijkstra" and i >= min(cfg.decisions, cfg.dijkstra_decisions):
                continue
            zg = z[g]
            p.begin(g, zg)
            reps = 1 if name == "dijkstra" else cfg.repeats
            times[name].append(_time(lambda: p.next(c), reps))
        q = graph.embeddings[c][None] + 0.01

        def localise():
            single_query_threads()
            _, idx = loc_index.search(q, 16)
            np.linalg.norm(graph.embeddings[idx[0]] - q, axis=1).argmin()
        times["localisation"].append(_time(localise, cfg.repeats))
    out = {"n_nodes": n, "n_edges": int(graph.adj.nnz // 2), "mean_degree": float(graph.adj.nnz / n),
           "latent_index": planners["plan2vec-interp"].index.kind, "graph_build_s": round(build_s, 2)}
    for name, t in times.items():
        t = np.asarray(t) * 1e3
        out[name] = {"median_ms": float(np.median(t)), "mean_ms": float(t.mean()),
                     "p90_ms": float(np.quantile(t, 0.9)), "decisions": int(len(t))}
    return out


def main(argv=None) -> dict:
    import tyro

    from eval.common import atomic_write_json, atomic_write_text, code_version

    cfg = tyro.cli(PlanningTimeConfig, args=argv)
    rows = []
    for n in cfg.sizes:
        r = bench_size(cfg, n)
        rows.append(r)
        print(f"N={n:>7}: " + "  ".join(f"{m} {r[m]['median_ms']:.4f} ms" for m in
                                       ("plan2vec-greedy", "plan2vec-interp", "dijkstra", "localisation")), flush=True)
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    res = {"config": asdict(cfg), "rows": rows, "code_version": code_version(), "cpu_count": os.cpu_count(),
           "platform": platform.platform(), "processor": platform.processor(), "load_average_end": load,
           "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    big = rows[-1]
    res["speedup_vs_dijkstra_at_largest"] = {m: big["dijkstra"]["median_ms"] / max(big[m]["median_ms"], 1e-9)
                                             for m in ("plan2vec-greedy", "plan2vec-interp")}
    out = Path(cfg.out)
    atomic_write_json(out / "planning_time.json", res)
    lines = [f"<!-- generated by `python bench/planning_time.py` ({res['written']}, {os.cpu_count()} CPU cores, "
             f"load {load}, code {res['code_version']}) -->", "",
             "Median planning time per decision (ms); localisation (shared by all planners) separately.", "",
             "| nodes | mean degree | plan2vec-greedy | plan2vec-interp | dijkstra | localisation | dijkstra / greedy | dijkstra / interp |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        g, i, d = r["plan2vec-greedy"]["median_ms"], r["plan2vec-interp"]["median_ms"], r["dijkstra"]["median_ms"]
        lines.append(f"| {r['n_nodes']:,} | {r['mean_degree']:.1f} | {g:.4f} | {i:.4f} ({r['latent_index']}) | {d:.2f} | "
                     f"{r['localisation']['median_ms']:.4f} | {d / g:.0f}× | {d / i:.0f}× |")
    atomic_write_text(out / "planning_time.md", "\n".join(lines) + "\n")
    _plot(rows, out / "planning_time.png")
    print("\n".join(lines[4:]))
    return res


def _plot(rows, path: Path) -> None:
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.common import atomic_write_bytes

    n = [r["n_nodes"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for m, mk in (("plan2vec-greedy", "o-"), ("plan2vec-interp", "s-"), ("dijkstra", "^-"), ("localisation", "x:")):
        med = [r[m]["median_ms"] for r in rows]
        p90 = [r[m]["p90_ms"] for r in rows]
        ax.plot(n, med, mk, label=m)
        ax.fill_between(n, med, p90, alpha=0.15)
    ax.axhline(1.0, color="gray", lw=0.8, ls="--")
    ax.set(xscale="log", yscale="log", xlabel="graph nodes N", ylabel="ms per decision (median, to p90)",
           title="planning time per decision")
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


if __name__ == "__main__":
    main()
