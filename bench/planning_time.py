"""Planning time against graph size — per decision, per episode and whole decision latency — for
plan2vec-greedy, plan2vec-interp and dijkstra, side by side in one run.

    python bench/planning_time.py                               # 1k, 10k, 20k, 100k, 1M nodes; writes leaderboard/planning_time.*
    python bench/planning_time.py --sizes 1000 10000 --episodes 10
    python bench/planning_time.py --no-localise-hnsw            # skip the what-if HNSW localisation index

What is compared. The planners are the closed loop's own classes (eval/planners.py), built as the
closed loop builds them, on the same synthetic graphs and the same (start, goal) episodes, interleaved
decision by decision (the planner order rotates per episode) so a change in machine load hits all three:
- plan2vec-greedy (`GreedyPlanner`): ‖φ(n) − φ(g)‖ over the current node's neighbours (cost: the degree);
- plan2vec-interp (`InterpPlanner`): one point on the latent line snapped to its nearest node
  (`LatentIndex`: faiss flat up to 5k nodes, HNSW above);
- dijkstra (`ShortestPathPlanner`, edge cost = the graph's edge value): one scipy csgraph Dijkstra from
  the goal at the episode's first decision (after `begin(goal)`), then a lookup per decision (next hop =
  argmin w(c, n) + d(n)); it searches again only when `banned` changes (timed separately: "re-plan
  after a ban").
An episode = `begin(goal)` + T = `decisions` (30: the point-mass step budget scale; the leaderboard's
successful point-mass episodes take 17–23 steps) calls of `next(current)`, each planner walking its own
waypoints (current = the node it returned; once it returns GOAL the agent is at the goal's
neighbourhood and `next` keeps answering GOAL, as in the closed loop). No waypoint chaining by
separation (min_separation 0: the chaining calls the local metric network, whose cost does not depend
on N).

Each episode is replayed in passes (the walks are deterministic, so every pass makes the same
decisions; passes interleave episode by episode): planning alone, then the closed loop's decision —
localise, then `next()` — once per localisation index. Reported per size and planner:
(a) per decision (planning alone): median / mean / p90 ms of one `next()`; also the en-route decisions
    (those that returned a waypoint, not GOAL), the first decision alone (dijkstra: the search) and the
    later ones (dijkstra: lookups); and the same `next()` timed in the loop, straight after a localisation;
(b) per episode: begin + the T decisions' planning, ms;
(c) whole decision latency = localisation + planning of the same decision, the way the closed loop
    times it (the first decision also carries the goal's localisation and `begin`). Localisation = the
    closed loop's: `plan2vec.graph.NeighbourIndex` over the N node embeddings (embed_dim-d) with its
    default kind — exact flat L2, which the closed loop (eval.models.load_run) always uses; it does not
    switch to an approximate index at large N — searched for the `localise_k` = 16 nearest, one faiss
    thread (eval.common.single_query_threads), then the 16 candidates re-scored (here by L2, standing
    in for the local metric f, whose network cost does not depend on N) and the best kept. What-if
    (`localise_hnsw`): the same with NeighbourIndex(kind="hnsw") (M 32, efSearch 128), its build time and
    its agreement with the exact search reported.
A flat search streams all N embeddings (128 MB at 1M) through the caches, so the `next()` after it runs
on cold caches: in the loop, planning per decision grows with N although alone it is flat.
Not timed: the encoders' forward passes and the servo (independent of N).

Graphs: N positions uniform in the open arena, each joined to its `k` nearest neighbours
(scipy.spatial.cKDTree; symmetrised by the maximum, edge value = Euclidean length), node latents = an
isometric embedding of the positions into `latent_dim` dimensions (a perfect φ), node embeddings one into
`embed_dim` dimensions (only the cost matters here). Load averages are recorded at the start and end of
each size.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gc
import os
import platform
import time
from dataclasses import asdict, dataclass

import numpy as np

PLANNERS = ("plan2vec-greedy", "plan2vec-interp", "dijkstra")


@dataclass
class PlanningTimeConfig:
    """Time planning per decision, per episode and the whole decision latency on graphs of growing size."""

    sizes: tuple[int, ...] = (1000, 10000, 20000, 100000, 1000000)
    """graph sizes N (nodes; 20k: the closed loop's point-mass graphs are 18–20k nodes)"""
    k: int = 10
    """nearest neighbours per node (the graph is symmetrised, so degrees are ≥ k)"""
    latent_dim: int = 32
    """dimension of φ (plan2vec.train's default)"""
    embed_dim: int = 32
    """dimension of the local-metric embedding (localisation)"""
    episodes: int = 20
    """episodes per size (each: one (start, goal) pair, the same for every planner)"""
    decisions: int = 30
    """T: decisions per episode (a point-mass episode's scale)"""
    localise_k: int = 16
    """localisation candidates re-scored (the closed loop's localise_k)"""
    localise_hnsw: bool = True
    """also time localisation with NeighbourIndex(kind='hnsw') (what-if: the closed loop uses flat)"""
    ban_replans: int = 5
    """dijkstra: re-plans after a ban timed per size (one banned node each)"""
    seed: int = 0
    """graph and episode seed"""
    out: Path = Path("leaderboard")
    """writes planning_time.json, planning_time.md and planning_time.png here"""
    progress: bool = True
    """tqdm progress bars"""


def _load() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def synthetic_graph(n: int, k: int, latent_dim: int, embed_dim: int, seed: int):
    """(GraphView, node latents (n, latent_dim), node positions (n, 2)): the k-NN graph of n uniform
    positions (cKDTree, one worker), symmetrised by the maximum (an edge found from both ends once)."""
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    from eval.models import GraphView

    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.29, 0.29, size=(n, 2))
    d, nb = cKDTree(xy).query(xy, k + 1, workers=1)
    rows = np.repeat(np.arange(n, dtype=np.int32), k)
    cols = nb[:, 1:].reshape(-1).astype(np.int32)
    w = (d[:, 1:].reshape(-1) + 1e-6).astype(np.float32)
    del d, nb
    adj = sp.csr_matrix((w, (rows, cols)), shape=(n, n))
    del rows, cols, w
    adj = adj.maximum(adj.T).tocsr()
    q, _ = np.linalg.qr(rng.normal(size=(latent_dim, 2)))  # (d, 2), orthonormal columns: an isometry 2 → d
    z = ((xy / 0.02) @ q.T).astype(np.float32)
    qe, _ = np.linalg.qr(rng.normal(size=(embed_dim, 2)))
    emb = ((xy / 0.02) @ qe.T).astype(np.float32)
    return GraphView(adj=adj, frames=np.arange(n), embeddings=emb), z, xy.astype(np.float32)


def _stats(ms) -> dict:
    ms = np.asarray(ms, dtype=np.float64).reshape(-1)
    if ms.size == 0:
        return {"median_ms": None, "mean_ms": None, "p90_ms": None, "n": 0}
    return {"median_ms": float(np.median(ms)), "mean_ms": float(ms.mean()), "p90_ms": float(np.quantile(ms, 0.9)),
            "n": int(ms.size)}


class Localiser:
    """The closed loop's localisation on a NeighbourIndex: k nearest node embeddings, one faiss thread,
    re-scored (L2 here, f in the closed loop), the best kept."""

    def __init__(self, emb: np.ndarray, kind: str, k: int):
        from plan2vec.graph import NeighbourIndex

        from eval.common import single_query_threads
        single_query_threads()  # a one-thread build: frugal on a shared machine, and deterministic
        t = time.perf_counter()
        self.index = NeighbourIndex(emb, kind=kind)
        self.build_s = time.perf_counter() - t
        self.emb, self.k, self.kind = emb, int(k), kind

    def locate(self, q: np.ndarray) -> int:
        from eval.common import single_query_threads
        single_query_threads()
        _, idx = self.index.search(q, self.k)
        cand = idx[0][idx[0] >= 0]
        f = np.linalg.norm(self.emb[cand] - q, axis=1)
        return int(cand[int(np.argmin(f))])


def bench_size(cfg: PlanningTimeConfig, n: int) -> dict:
    from tqdm import tqdm

    from eval.planners import GOAL, GreedyPlanner, InterpPlanner, LatentIndex, ShortestPathPlanner

    load_start = _load()
    wall0 = time.perf_counter()
    builds = {}
    phases = tqdm(total=4 + cfg.localise_hnsw, desc=f"N={n:,} setup", disable=not cfg.progress, dynamic_ncols=True,
                  leave=False)

    def phase(name, fn):
        phases.set_postfix_str(name)
        t = time.perf_counter()
        r = fn()
        builds[name] = round(time.perf_counter() - t, 3)
        phases.update()
        return r

    graph, z, _ = phase("graph_s", lambda: synthetic_graph(n, cfg.k, cfg.latent_dim, cfg.embed_dim, cfg.seed))
    lat_index = phase("latent_index_s", lambda: LatentIndex(z))
    planners = phase("planners_s", lambda: {
        "plan2vec-greedy": GreedyPlanner(graph, z, "plan2vec-greedy"),
        "plan2vec-interp": InterpPlanner(graph, z, index=lat_index, name="plan2vec-interp"),
        "dijkstra": ShortestPathPlanner(graph, "dijkstra")})
    locs = {"flat": phase("localise_flat_s", lambda: Localiser(graph.embeddings, "flat", cfg.localise_k))}
    if cfg.localise_hnsw:
        locs["hnsw"] = phase("localise_hnsw_s", lambda: Localiser(graph.embeddings, "hnsw", cfg.localise_k))
    phases.close()

    E, T, P = cfg.episodes, cfg.decisions, len(PLANNERS)
    rng = np.random.default_rng(cfg.seed + n)
    starts = rng.integers(0, n, size=E)
    goals = (starts + rng.integers(1, n, size=E)) % n  # ≠ start
    noise = 0.01 * rng.standard_normal(size=(E, T + 1, P, graph.embeddings.shape[1])).astype(np.float32)
    # passes over the same episodes (the walks are deterministic, so each pass makes the same decisions):
    # planning alone, then the closed loop's decision — localise (flat; what-if hnsw) straight before next()
    passes = ("alone",) + tuple(locs)
    plan = {m: np.zeros((P, E, T)) for m in passes}  # ms of next()
    begin = {m: np.zeros((P, E)) for m in passes}  # ms of begin()
    loc = {m: np.zeros((P, E, T + 1)) for m in locs}  # ms of localisation; [..., 0]: the goal's
    is_goal = np.zeros((P, E, T), bool)
    searches, replan_ms, replan_searches = [], [], []
    pc = time.perf_counter
    di = PLANNERS.index("dijkstra")
    for e in tqdm(range(E), desc=f"N={n:,} episodes", disable=not cfg.progress, dynamic_ncols=True, leave=False):
        s, g = int(starts[e]), int(goals[e])
        order = [(e + j) % P for j in range(P)]  # rotate who goes first
        for m in passes:
            lc = locs.get(m)
            cur = {j: s for j in range(P)}
            for j in order:  # the goal: localised once, then begin(), as rollout_episode does
                p = planners[PLANNERS[j]]
                if lc is not None:
                    t0 = pc()
                    lc.locate(graph.embeddings[g][None] + noise[e, 0, j])
                    loc[m][j, e, 0] = (pc() - t0) * 1e3
                t0 = pc()
                p.begin(g, z[g])
                begin[m][j, e] = (pc() - t0) * 1e3
            for t in range(T):
                for j in order:
                    p = planners[PLANNERS[j]]
                    c = cur[j]
                    if lc is not None:
                        t0 = pc()
                        lc.locate(graph.embeddings[c][None] + noise[e, t + 1, j])
                        loc[m][j, e, t + 1] = (pc() - t0) * 1e3
                    t0 = pc()
                    node = p.next(c)
                    plan[m][j, e, t] = (pc() - t0) * 1e3
                    if m == "alone":
                        is_goal[j, e, t] = node == GOAL
                    if node != GOAL:
                        cur[j] = node
            d = planners["dijkstra"]
            searches.append(d.searches)
            if m == "alone" and e < cfg.ban_replans:  # the stuck escape bans a waypoint: dijkstra searches again
                d.banned = {int(cur[di])} if cur[di] != g else set()
                if d.banned:
                    before = d.searches
                    t0 = pc()
                    d.next(s)
                    replan_ms.append((pc() - t0) * 1e3)
                    replan_searches.append(d.searches - before)
                d.banned = set()
    load_end = _load()
    # localisation accuracy of the what-if index: agreement of its best node with the exact (flat) one
    agree = {}
    for kind, lc in locs.items():
        qs = graph.embeddings[rng.integers(0, n, size=200)] + 0.01 * rng.standard_normal(
            size=(200, graph.embeddings.shape[1])).astype(np.float32)
        agree[kind] = float(np.mean([lc.locate(q[None]) == locs["flat"].locate(q[None]) for q in qs]))

    out = {"n_nodes": n, "n_edges": int(graph.adj.nnz // 2), "mean_degree": float(graph.adj.nnz / n),
           "latent_index": lat_index.kind, "build_s": builds, "load_average_start": load_start,
           "load_average_end": load_end, "wall_s": round(time.perf_counter() - wall0, 2),
           "localisation": {kind: {**_stats(loc[kind]), "index": lc.kind, "build_s": round(lc.build_s, 3),
                                   "agrees_with_flat": agree[kind]} for kind, lc in locs.items()},
           "dijkstra_searches_per_episode": {"mean": float(np.mean(searches)), "min": int(min(searches)),
                                             "max": int(max(searches)), "all": [int(x) for x in searches]},
           "dijkstra_replan_after_ban": _stats(replan_ms) | {"searches": replan_searches},
           "planners": {}}
    for j, name in enumerate(PLANNERS):
        a = plan["alone"][j]
        r = {"per_decision": _stats(a), "en_route_decisions": _stats(a[~is_goal[j]]),
             "first_decision": _stats(a[:, 0]), "later_decisions": _stats(a[:, 1:]),
             "begin": _stats(begin["alone"][j]), "per_episode": _stats(begin["alone"][j] + a.sum(1)),
             "goal_fraction": float(is_goal[j].mean()), "planning_in_loop": {}, "latency": {}}
        for kind in locs:
            pl = plan[kind][j]
            r["planning_in_loop"][kind] = {"per_decision": _stats(pl), "per_episode": _stats(begin[kind][j] + pl.sum(1))}
            lat = loc[kind][j, :, 1:] + pl
            lat[:, 0] += loc[kind][j, :, 0] + begin[kind][j]  # the first decision carries the goal's localisation + begin
            r["latency"][kind] = {"per_decision": _stats(lat), "per_episode": _stats(lat.sum(1)),
                                  "localisation_share": float(loc[kind][j].sum() / lat.sum())}
        out["planners"][name] = r
    del planners, locs, lat_index, graph, z
    gc.collect()
    return out


def _f(x, nd=3) -> str:
    if x is None:
        return "–"
    if x >= 100:
        return f"{x:,.0f}"
    if x >= 10:
        return f"{x:.1f}"
    return f"{x:.{nd}f}" if x >= 0.1 else f"{x:.4f}"


def markdown(res: dict) -> str:
    cfg, rows = res["config"], res["rows"]
    T = cfg["decisions"]
    kinds = list(rows[0]["localisation"]) if rows else ["flat"]
    hn = "hnsw" in kinds
    head = (f"<!-- generated by `python bench/planning_time.py{res['args']}` ({res['written']}, "
            f"{res['cpu_count']} CPU cores, code {res['code_version']}, {res['wall_s']:.0f} s) -->")
    lines = [head, "",
             f"Planning time of the closed loop's planners (eval/planners.py) on synthetic {cfg['k']}-NN graphs: the "
             f"same {cfg['episodes']} episodes of T = {T} decisions per size (start, goal uniform), each planner "
             "walking its own waypoints, interleaved. dijkstra searches once per episode (at its first decision) and "
             "again only when a ban changes; its later decisions are lookups. ms: median (p90).", "",
             "- *planning alone*: `next()` with nothing else between decisions; en route = the decisions that "
             "returned a waypoint, GOAL % = those that found the agent already next to the goal (a cheap answer);",
             "- *in the loop*: the closed loop's decision — localise (NeighbourIndex, "
             f"{cfg['localise_k']} candidates re-scored) straight before `next()`; the flat (exact) search the "
             "closed loop uses streams all N embeddings through the cache, so the planning after it runs cold"
             + ("; hnsw = the what-if approximate index" if hn else "") + ";",
             "- *latency* = localisation + planning of the same decision (the first also carries the goal's "
             "localisation and `begin`).", "",
             "| nodes | planner | planning alone / decision | en route | GOAL % | first decision | later decisions | "
             f"per episode (T = {T}) | in the loop, flat: planning / decision | latency / decision, flat"
             + (" | latency / decision, hnsw" if hn else "") + " | latency / episode, flat"
             + (" | latency / episode, hnsw" if hn else "") + " |",
             "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if hn else "")]

    def mp(s):
        return f"{_f(s['median_ms'])} ({_f(s['p90_ms'])})"
    for r in rows:
        for name in PLANNERS:
            p = r["planners"][name]
            cells = [f"{r['n_nodes']:,}", name + (f" ({r['latent_index']})" if name == "plan2vec-interp" else ""),
                     mp(p["per_decision"]), mp(p["en_route_decisions"]), f"{100 * p['goal_fraction']:.0f}",
                     mp(p["first_decision"]), mp(p["later_decisions"]), mp(p["per_episode"]),
                     mp(p["planning_in_loop"]["flat"]["per_decision"]), mp(p["latency"]["flat"]["per_decision"])]
            if hn:
                cells.append(mp(p["latency"]["hnsw"]["per_decision"]))
            cells.append(mp(p["latency"]["flat"]["per_episode"]))
            if hn:
                cells.append(mp(p["latency"]["hnsw"]["per_episode"]))
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Localisation, index builds (one thread), dijkstra re-plan after a ban, machine load "
              "(1, 5, 15 min averages):", "",
              "| nodes | mean degree | localisation flat | "
              + ("localisation hnsw | hnsw = flat % | hnsw build s | " if hn else "")
              + "interp index | its build s | graph build s | dijkstra searches / episode | "
              "re-plan after a ban | load start → end |",
              "|---|---|---|" + ("---|---|---|" if hn else "") + "---|---|---|---|---|---|"]
    for r in rows:
        L = r["localisation"]
        cells = [f"{r['n_nodes']:,}", f"{r['mean_degree']:.1f}", mp(L["flat"])]
        if hn:
            cells += [mp(L["hnsw"]), f"{100 * L['hnsw']['agrees_with_flat']:.1f}", f"{L['hnsw']['build_s']:.1f}"]
        sp = r["dijkstra_searches_per_episode"]
        cells += [r["latent_index"], f"{r['build_s']['latent_index_s']:.1f}", f"{r['build_s']['graph_s']:.1f}",
                  f"{sp['mean']:.2f} ({sp['min']}–{sp['max']})", mp(r["dijkstra_replan_after_ban"]),
                  f"{r['load_average_start']} → {r['load_average_end']}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(rows, path: Path, T: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from collect.atomic import save_figure

    n = [r["n_nodes"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    styles = {"plan2vec-greedy": "o-", "plan2vec-interp": "s-", "dijkstra": "^-"}

    def band(ax, stats, mk, label, **kw):
        med = [s["median_ms"] for s in stats]
        ax.plot(n, med, mk, label=label, **kw)
        ax.fill_between(n, med, [s["p90_ms"] for s in stats], alpha=0.15)
    ax = axes[0]
    for m, mk in styles.items():
        band(ax, [r["planners"][m]["per_decision"] for r in rows], mk, m)
    band(ax, [r["planners"]["dijkstra"]["first_decision"] for r in rows], "^--", "dijkstra first (search)")
    band(ax, [r["planners"]["dijkstra"]["later_decisions"] for r in rows], "^:", "dijkstra later (lookup)")
    band(ax, [r["planners"]["plan2vec-greedy"]["en_route_decisions"] for r in rows], "o:", "greedy en route")
    band(ax, [r["planners"]["plan2vec-greedy"]["planning_in_loop"]["flat"]["per_decision"] for r in rows], "o--",
         "greedy in the loop (after flat loc.)")
    ax.set(title="planning per decision", ylabel="ms (median, to p90)")
    ax = axes[1]
    for m, mk in styles.items():
        band(ax, [r["planners"][m]["per_episode"] for r in rows], mk, m)
    ax.set(title=f"planning per episode (T = {T})", ylabel="ms (median, to p90)")
    ax = axes[2]
    for m, mk in styles.items():
        band(ax, [r["planners"][m]["latency"]["flat"]["per_decision"] for r in rows], mk, m + " (flat loc.)")
    if "hnsw" in rows[0]["localisation"]:
        band(ax, [r["planners"]["plan2vec-greedy"]["latency"]["hnsw"]["per_decision"] for r in rows], "o--",
             "plan2vec-greedy (hnsw loc.)")
    for kind, mk in (("flat", "x:"), ("hnsw", "+:")):
        if kind in rows[0]["localisation"]:
            band(ax, [r["localisation"][kind] for r in rows], mk, f"localisation {kind}", color="gray")
    ax.set(title="whole decision latency", ylabel="ms (median, to p90)")
    for ax in axes:
        ax.axhline(1.0, color="gray", lw=0.6, ls="--")
        ax.set(xscale="log", yscale="log", xlabel="graph nodes N")
        ax.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def main(argv=None) -> dict:
    import tyro

    from eval.common import atomic_write_json, atomic_write_text, code_version

    args = list(sys.argv[1:] if argv is None else argv)
    cfg = tyro.cli(PlanningTimeConfig, args=args)
    t_all = time.perf_counter()
    load = _load()
    rows = []
    for n in cfg.sizes:
        r = bench_size(cfg, n)
        rows.append(r)
        p = r["planners"]
        print(f"N={n:>9,}: planning per decision greedy {_f(p['plan2vec-greedy']['per_decision']['median_ms'])} ms, "
              f"interp {_f(p['plan2vec-interp']['per_decision']['median_ms'])}, dijkstra first "
              f"{_f(p['dijkstra']['first_decision']['median_ms'])} / later {_f(p['dijkstra']['later_decisions']['median_ms'])}; "
              f"greedy in the loop {_f(p['plan2vec-greedy']['planning_in_loop']['flat']['per_decision']['median_ms'])}; "
              f"localisation flat {_f(r['localisation']['flat']['median_ms'])} ms; load {r['load_average_start']} → "
              f"{r['load_average_end']} ({r['wall_s']:.0f} s)", flush=True)
    res = {"config": asdict(cfg), "args": "".join(f" {a}" for a in args), "rows": rows, "code_version": code_version(),
           "cpu_count": os.cpu_count(), "platform": platform.platform(), "processor": platform.processor(),
           "load_average_start": load, "load_average_end": _load(), "wall_s": round(time.perf_counter() - t_all, 1),
           "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    big = rows[-1]["planners"] if rows else None
    if big:
        res["at_largest"] = {
            "n_nodes": rows[-1]["n_nodes"],
            "per_episode_dijkstra_over": {m: big["dijkstra"]["per_episode"]["median_ms"]
                                          / max(big[m]["per_episode"]["median_ms"], 1e-9) for m in PLANNERS[:2]},
            "first_decision_dijkstra_over": {m: big["dijkstra"]["first_decision"]["median_ms"]
                                             / max(big[m]["first_decision"]["median_ms"], 1e-9) for m in PLANNERS[:2]}}
    out = Path(cfg.out)
    atomic_write_json(out / "planning_time.json", res)
    md = markdown(res)
    atomic_write_text(out / "planning_time.md", md)
    if rows:
        _plot(rows, out / "planning_time.png", cfg.decisions)
    print(md)
    return res


if __name__ == "__main__":
    main()
