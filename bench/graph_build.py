"""Graph build time, peak memory and the recall of the factored neighbour search.

For each data-set size (default 20k and 100k point-mass frames; the 100k set is collected when missing)
a fresh subprocess encodes every frame with a trained local metric, searches candidates over e with
faiss, re-scores them with h and assembles the graph (plan2vec.graph.build_graph, all frames as nodes).
Its wall time and peak resident memory (ru_maxrss of the child) are reported.

Recall: for a sample of query nodes, the exact answer is the k nodes with the smallest f = h(e(q), e(x))
over *all* nodes (all pairs under the full metric), kept when f < threshold; the factored answer is what
the graph builder does: the nearest nodes over e (the index; k of them for the distance head, k ×
oversample for other heads), re-scored by h, the k best kept when f < threshold. recall = |factored ∩ exact| / |exact|
(pooled over queries). recall@m does the same for the m best (the edges a 'nearest' graph keeps).

    python bench/graph_build.py --run RUN [--run RUN2 ...] [--sizes 20000 100000] [--index flat hnsw]

Prints a table and rewrites the graph-build block of docs/PLAN2VEC_FIGURES.md.
"""
from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "PLAN2VEC_FIGURES.md"
BEGIN, END = "<!-- bench/graph_build.py:begin -->", "<!-- bench/graph_build.py:end -->"


@dataclass
class Args:
    """Time graph building at several data-set sizes and measure the factored search's recall."""

    run: list[Path] = field(default_factory=lambda: [Path("runs/pointmass-open/bench")])
    """run folders holding local_metric.pt (one row per run, e.g. a 'distance' and an 'mlp' head)"""
    sizes: list[int] = field(default_factory=lambda: [20000, 100000])
    """data-set sizes in frames (point-mass-open; collected into --data-root when missing)"""
    index: list[str] = field(default_factory=lambda: ["flat"])
    """faiss index kinds to time ('flat' exact, 'hnsw', 'ivf')"""
    data_root: Path = Path("/tmp/data")
    """where the data sets live: <data-root>/pointmass-open-<size // 1000>k"""
    task: str = "pointmass-open"
    """task of the data sets"""
    queries: int = 200
    """query nodes for the recall measurement"""
    k: int = 64
    """candidates per node (GraphConfig.k)"""
    m: int = 16
    """neighbours kept per node for recall@m"""
    threads: int = 2
    """torch and faiss threads"""
    write_docs: bool = True
    """rewrite the graph-build block of docs/PLAN2VEC_FIGURES.md"""
    child: bool = False
    """(internal) run one measurement in this process and print its JSON"""
    child_data: Path | None = None
    """(internal) data set of the child measurement"""


def dataset_for(args: Args, size: int) -> Path:
    d = args.data_root / f"{args.task}-{size // 1000}k"
    if not (d / "meta.json").exists() or not json.loads((d / "meta.json").read_text()).get("complete"):
        from collect.core import CollectConfig, collect
        print(f"collecting {size} frames of {args.task} into {d} ...", flush=True)
        collect(CollectConfig(task=args.task, n=size, seed=0, workers=1), out=d, progress=False)
    return d


def recall(lm, emb: np.ndarray, idx_factored: np.ndarray, threshold: float, queries: np.ndarray, k: int,
           m: int) -> dict:
    """Factored (index over e, then h) vs exact (h over all nodes) neighbour sets of `queries`."""
    n = len(emb)
    hit_k = tot_k = hit_m = tot_m = 0
    for q in queries:
        f_all = lm.score(np.repeat(emb[q][None], n, 0), emb)
        f_all[q] = np.inf
        exact = np.argsort(f_all, kind="stable")[:k]
        exact_k = set(exact[f_all[exact] < threshold].tolist())
        exact_m = set(exact[:m][f_all[exact[:m]] < threshold].tolist())
        cand = idx_factored[q]
        cand = cand[(cand >= 0) & (cand != q)]
        cand = cand[np.argsort(f_all[cand], kind="stable")[:k]]  # the k best under h among the searched
        fc = f_all[cand]
        order = np.argsort(fc, kind="stable")
        fact_k = set(cand[fc < threshold].tolist())
        fact_m = set(cand[order[:m]][fc[order[:m]] < threshold].tolist())
        hit_k += len(exact_k & fact_k); tot_k += len(exact_k)
        hit_m += len(exact_m & fact_m); tot_m += len(exact_m)
    return {"recall": hit_k / max(tot_k, 1), "recall_at_m": hit_m / max(tot_m, 1), "exact_pairs": tot_k}


def child(args: Args, run: Path, index: str) -> dict:
    import torch
    from collect.dataset import open_dataset
    from plan2vec.graph import GraphConfig, NeighbourIndex, build_graph, n_search
    from plan2vec.local_metric import LocalMetric

    torch.set_num_threads(args.threads)
    ds = open_dataset(args.child_data)
    lm = LocalMetric.load(run / "local_metric.pt", "cpu")
    cfg = GraphConfig(split="all", k=args.k, max_neighbours=args.m, index=index, threads=args.threads)
    timings: dict = {}
    t0 = time.time()
    g = build_graph(ds, lm, cfg, timings=timings)
    total = time.time() - t0
    rss_build = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rng = np.random.default_rng(0)
    qs = rng.choice(g.n_nodes, size=min(args.queries, g.n_nodes), replace=False)
    ns = n_search(lm, cfg) + 1
    _, idx = NeighbourIndex(g.embeddings, kind=index, threads=args.threads).search(g.embeddings[qs], ns)
    idx_full = np.full((g.n_nodes, ns), -1, np.int64)
    idx_full[qs] = idx
    t1 = time.time()
    rec = recall(lm, g.embeddings, idx_full, g.params["threshold_used"], qs, args.k, args.m)
    return {"frames": len(ds), "nodes": g.n_nodes, "edges": g.n_edges, "head": lm.cfg.head, "obs": lm.obs_kind,
            "index": index, "searched": ns - 1, "total_s": total, **{k: round(v, 2) for k, v in timings.items()},
            "peak_rss_mb_build": rss_build / 1024, "recall_s": time.time() - t1, **rec}


def measure(args: Args, run: Path, data: Path, index: str) -> dict:
    cmd = [sys.executable, __file__, "--child", "--child-data", str(data), "--run", str(run), "--index", index,
           "--k", str(args.k), "--m", str(args.m), "--queries", str(args.queries), "--threads", str(args.threads)]
    t0 = time.time()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.time() - t0
    if p.returncode != 0:
        raise RuntimeError(f"child failed ({' '.join(cmd)}):\n{p.stderr[-3000:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["child_wall_s"] = wall
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # max over children so far
    return out


def table(rows: list[dict]) -> str:
    head = ("| frames | head | index | searched | build (s) | encode / search / re-score (s) | peak RSS (MB) | edges | "
            "recall (k) | recall@m |\n|---|---|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['frames']} | {r['head']} | {r['index']} | {r['searched']} | {r['total_s']:.1f} | {r['encode_s']:.1f} / {r['search_s']:.1f} / "
        f"{r['rescore_s']:.1f} | {r['peak_rss_mb_build']:.0f} | {r['edges']} | {r['recall']:.4f} | {r['recall_at_m']:.4f} |\n"
        for r in rows)
    return head + body


def write_docs(text: str) -> None:
    FIGURES.parent.mkdir(parents=True, exist_ok=True)
    doc = FIGURES.read_text() if FIGURES.exists() else "# Plan2Vec figures\n"
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in doc and END in doc:
        pre, rest = doc.split(BEGIN, 1)
        doc = pre + block + rest.split(END, 1)[1]
    else:
        doc = doc.rstrip("\n") + "\n\n### Graph build (bench/graph_build.py)\n\n" + block + "\n"
    tmp = FIGURES.with_name(f".{FIGURES.name}.tmp-{os.getpid()}")
    tmp.write_text(doc)
    os.replace(tmp, FIGURES)


def main(args: Args) -> None:
    if args.child:
        print(json.dumps(child(args, args.run[0], args.index[0])))
        return
    for run in args.run:
        if not (run / "local_metric.pt").exists():
            raise SystemExit(f"{run / 'local_metric.pt'}: missing; train one: python -m plan2vec.local_metric "
                             f"--data DIR --out {run}")
    rows = []
    for size in args.sizes:
        data = dataset_for(args, size)
        for run in args.run:
            for index in args.index:
                r = measure(args, run, data, index)
                rows.append(r)
                print(f"{r['frames']:>7} frames  head={r['head']:<8} index={index:<5} build {r['total_s']:6.1f} s "
                      f"(encode {r['encode_s']:.1f}, search {r['search_s']:.1f}, re-score {r['rescore_s']:.1f})  "
                      f"peak RSS {r['peak_rss_mb_build']:6.0f} MB  edges {r['edges']}  recall {r['recall']:.4f}  "
                      f"recall@{args.m} {r['recall_at_m']:.4f}", flush=True)
    cpu = platform.processor() or platform.machine()
    text = (f"`python bench/graph_build.py {' '.join(sys.argv[1:])}` — {os.cpu_count()} CPU cores ({cpu}), "
            f"{args.threads} threads, k = {args.k} candidates, m = {args.m}, {args.queries} recall queries, "
            f"all frames as nodes; {time.strftime('%Y-%m-%d')}.\n\n" + table(rows))
    print("\n" + text)
    if args.write_docs:
        write_docs(text)


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Args))
