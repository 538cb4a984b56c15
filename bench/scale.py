"""The whole pipeline at the field's data scale: wall time and peak memory of every stage.

    python bench/scale.py --task pointmaze-medium --frames 1000000           # collect, train, servo, evaluate
    python bench/scale.py --task pointmaze-medium --frames 20000 100000 1000000 --table-only

Each stage runs as its own process, as a user would type it (the commands are in the JSON):
- collect:  `python collect/pointmass.py --task T --n N --workers W --out DATA --seed S`
- train:    `python -m plan2vec.train --data DATA --out RUN --seed S --threads W --graph.index I`
            (local metric → graph → planning game + value iteration; its sub-stage seconds come from
            RUN/summary.json; I = `hnsw` from `--hnsw-from` nodes up, else the exact `flat` index; the
            graph holds at most plan2vec.graph.NODE_CAP nodes, so a 1M-frame run uses `flat`)
- inverse:  `python -m eval.inverse_model --data DATA --out RUN` (the learned servo)
- evaluate: `python eval/closed_loop.py --task T --data DATA --run RUN --methods ... --servos learned oracle`
            on the task's test episodes (per decision: planning and localisation time from the records)

Per stage: wall seconds; over the whole process tree (the stage's process and every descendant, sampled
from /proc every `--sample-s`: the collection's workers run side by side) the peak anonymous RSS — the
memory the stage allocates, where a full in-memory copy of the images would show — and the peak total
RSS, which adds the file-backed pages of the memory-mapped data set read so far (the kernel reclaims
them under pressure); and the kernel's ru_maxrss of the largest single process. Writes `leaderboard/scale/<task>-n<N>-s<S>.json`
after each stage (resumable: a stage whose output and measurement exist is not run again) and the table
`leaderboard/scale/<task>.md` over every size measured so far.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "leaderboard" / "scale"
STAGES = ("collect", "train", "inverse", "evaluate")
METHODS = ("plan2vec/greedy", "plan2vec/interp", "local-metric/greedy", "dijkstra", "gt-greedy", "oracle", "random")
PAGE = os.sysconf("SC_PAGE_SIZE")


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        kids.setdefault(ppid, []).append(int(d))
    return kids


def shown(cmd: list[str]) -> str:
    """The command as a user types it in the repository root: `python`, paths relative to the root."""
    root = str(ROOT) + os.sep
    return " ".join("python" if c == sys.executable else c.replace(root, "") for c in cmd)


def tree_rss(pid: int) -> tuple[int, int]:
    """(anonymous, file-backed) resident bytes summed over `pid` and all its descendants (RssAnon and
    RssFile of /proc/PID/status; a process that ended meanwhile adds 0). File-backed pages are the
    memory-mapped data set as far as it has been read: the kernel drops them when memory is short."""
    kids, todo, anon, file = _children(), [pid], 0, 0
    while todo:
        p = todo.pop()
        todo.extend(kids.get(p, []))
        try:
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("RssAnon:"):
                        anon += int(line.split()[1]) * 1024
                    elif line.startswith("RssFile:") or line.startswith("RssShmem:"):
                        file += int(line.split()[1]) * 1024
        except (OSError, IndexError, ValueError):
            pass
    return anon, file


def measure(cmd: list[str], log: Path, sample_s: float = 0.2, env: dict | None = None) -> dict:
    """Run `cmd` (stdout+stderr to `log`); wall seconds, exit code and peak memory (GB): ru_maxrss of the
    largest process (anonymous + file-backed), and over the process tree the peak anonymous RSS and the
    peak total RSS (anonymous + file-backed pages of the memory-mapped data set)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    peak = {"anon": 0, "total": 0}
    load_before = os.getloadavg()[0]
    with open(log, "wb") as f:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, env=env)
        done = threading.Event()

        def sample():
            while not done.is_set():
                anon, file = tree_rss(proc.pid)
                peak["anon"], peak["total"] = max(peak["anon"], anon), max(peak["total"], anon + file)
                done.wait(sample_s)

        th = threading.Thread(target=sample, daemon=True)
        th.start()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        done.set()
        th.join()
        proc.returncode = os.waitstatus_to_exitcode(status)
    return {"command": shown(cmd), "seconds": round(wall, 1), "rc": proc.returncode,
            "peak_rss_gb_largest_process": round(usage.ru_maxrss * 1024 / 1e9, 3),
            "peak_anon_gb_tree": round(peak["anon"] / 1e9, 3), "peak_rss_gb_tree": round(peak["total"] / 1e9, 3),
            "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)], "log": str(log.relative_to(ROOT))}


def _done(stage: str, data: Path, run: Path, results: Path, task: str, have_files=()) -> bool:
    if stage == "collect":
        return (data / "meta.json").exists()
    if stage == "train":
        return (run / "summary.json").exists()
    if stage == "inverse":
        return (run / "inverse_model.pt").exists()
    return bool(have_files) and all((ROOT / p).exists() for p in have_files)


def evaluation_figures(results: Path, task: str, run: Path) -> dict:
    """Per (method, servo) of this run: success, SPL, and per-decision planning/localisation time; and the
    result files they were read from."""
    import numpy as np

    from eval.common import read_jsonl
    from eval.scoring import summarise
    out, files = {}, []
    for p in sorted((results / task).glob("*.jsonl")):
        recs = read_jsonl(p)
        if not recs or Path(recs[0].get("run", "")).resolve() != run.resolve():
            continue
        files.append(str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p))
        r0, s = recs[0], summarise(recs)  # the closed loop's own per-result summary
        finite = {k: (v if np.isfinite(v) else None) for k, v in s.items() if k.startswith("plan_ms_per_decision")}
        out[f"{r0['method']}--{r0['servo']}"] = {
            "episodes": s["episodes"], "success": s["success"], "spl": s["spl"], **finite,
            "plan_ms_per_episode_mean": float(np.mean([r["plan_ms_episode"] for r in recs])),
            "localise_ms_mean": float(np.mean([r["localise_ms"]["mean"] for r in recs])),
            "n_nodes": r0.get("n_nodes")}
    return out, files


def _train_figures(m: dict, run: Path) -> None:
    """The training's own figures from RUN/summary.json: sub-stage seconds, graph size and quality."""
    if not (run / "summary.json").exists():
        return
    s = json.loads((run / "summary.json").read_text())
    m["sub_seconds"] = s.get("seconds", {})
    rep = s.get("graph_report") or {}
    m["graph"] = {k: rep.get(k) for k in ("n_nodes", "n_edges", "edge_precision", "wall_crossing_edges", "components")}
    m["graph_planning_success"] = (s.get("graph_planning_success") or {}).get("success")


def run_size(args, frames: int) -> dict:
    task, seed, w = args.task, args.seed, args.workers
    data = ROOT / "data" / f"{task}-n{frames}-s{seed}"
    run = ROOT / "runs" / task / f"scale-n{frames}-s{seed}"
    results = ROOT / args.results
    path = OUT / f"{task}-n{frames}-s{seed}.json"
    rec = _read(path) if path.exists() else {}
    rec.update({"task": task, "frames": frames, "seed": seed, "workers": w, "cpus": os.cpu_count(),
                "data": str(data.relative_to(ROOT)), "run": str(run.relative_to(ROOT))})
    rec.setdefault("stages", {})
    from plan2vec.graph import NODE_CAP
    index = "hnsw" if min(frames, NODE_CAP) >= args.hnsw_from else "flat"  # the graph has at most NODE_CAP nodes
    py = sys.executable
    cmds = {
        "collect": [py, "collect/pointmass.py", "--task", task, "--n", str(frames), "--workers", str(w),
                    "--out", str(data), "--seed", str(seed)],
        "train": [py, "-m", "plan2vec.train", "--data", str(data), "--out", str(run), "--seed", str(seed),
                  "--threads", str(w),
                  "--graph.index", index, *args.train_args.split()],
        "inverse": [py, "-m", "eval.inverse_model", "--data", str(data), "--out", str(run), "--threads", str(w)],
        "evaluate": [py, "eval/closed_loop.py", "--task", task, "--data", str(data), "--run", str(run),
                     "--seed", str(seed), "--methods", *args.methods, "--servos", "learned", "oracle",
                     "--results", str(results), "--gifs", "0", "--threads", str(w), "--eval-workers", "1",
                     "--inverse-model", str(run / "inverse_model.pt")],
    }
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for stage in args.stages:
        have = rec["stages"].get(stage, {})
        if have.get("rc") == 0 and _done(stage, data, run, results, task, have.get("result_files", ())):
            print(f"[scale] {task} n={frames} {stage}: done before ({have['seconds']} s)", flush=True)
            if stage == "train":
                _train_figures(have, run)
            continue
        print(f"[scale] {task} n={frames} {stage}: {' '.join(cmds[stage][1:])}", flush=True)
        m = measure(cmds[stage], OUT / "logs" / f"{task}-n{frames}-s{seed}-{stage}.log", args.sample_s, env)
        from collect.provenance import code_version
        m["code_version"] = code_version()
        if stage == "train":
            _train_figures(m, run)
        if stage == "evaluate" and m["rc"] == 0:
            m["methods"], m["result_files"] = evaluation_figures(results, task, run)
        rec["stages"][stage] = m
        _write(path, rec)
        print(f"[scale] {task} n={frames} {stage}: {m['seconds']} s, rc {m['rc']}, peak anonymous "
              f"{m['peak_anon_gb_tree']} GB, peak RSS {m['peak_rss_gb_tree']} GB (process tree; "
              f"{m['peak_rss_gb_largest_process']} GB largest process)", flush=True)
        if m["rc"] != 0:
            raise SystemExit(f"error: stage {stage} failed (rc {m['rc']}); see {m['log']}")
    _write(path, rec)
    return rec


def _write(path: Path, rec: dict) -> None:
    """Atomically (collect.atomic: temporary name, then rename): a kill never leaves half a file."""
    from collect.atomic import write_text
    write_text(path, json.dumps(rec, indent=2) + "\n")


def _read(path: Path) -> dict:
    """One size's measurements; a corrupt file is an error that names it (delete it to measure again)."""
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise SystemExit(f"error: {path}: not valid JSON ({e}); delete it to measure that size again") from None


def table(task: str) -> str:
    recs = sorted((_read(p) for p in OUT.glob(f"{task}-n*-s*.json")),
                  key=lambda r: (r["frames"], r["seed"]))
    lines = [f"<!-- generated by `python bench/scale.py --task {task} --table-only` from leaderboard/scale/*.json -->",
             "", f"### {task}", "",
             "| frames | stage | wall s | peak anonymous GB | peak RSS GB (+ mapped data) | largest process GB | load (start, end) | detail |",
             "|---|---|---|---|---|---|---|---|"]
    for r in recs:
        for stage in STAGES:
            m = r["stages"].get(stage)
            if not m:
                continue
            detail = ""
            if stage == "train" and m.get("sub_seconds"):
                detail = ", ".join(f"{k} {v:.0f} s" for k, v in m["sub_seconds"].items()
                                   if isinstance(v, (int, float)) and k != "total_this_session")
                g = m.get("graph") or {}
                if g.get("n_nodes"):
                    detail += (f"; {g['n_nodes']} nodes, {g['n_edges']} edges, precision {g['edge_precision']:.3f}, "
                               f"{g['wall_crossing_edges']} wall-crossing")
                if m.get("graph_planning_success") is not None:
                    detail += f"; graph planning success {m['graph_planning_success']:.2f}"
            if stage == "evaluate" and m.get("methods"):
                detail = "; ".join(f"{k}: {v['success'] * 100:.0f} %, plan {v['plan_ms_per_decision_median']:.3g} ms"
                                   for k, v in m["methods"].items() if v.get("plan_ms_per_decision_median") is not None)
            load = ", ".join(f"{x:.1f}" for x in m.get("load_1min", [])) or "–"
            lines.append(f"| {r['frames']} | {stage} | {m['seconds']:.0f} | {m['peak_anon_gb_tree']:.2f} | "
                         f"{m['peak_rss_gb_tree']:.2f} | {m['peak_rss_gb_largest_process']:.2f} | {load} | {detail} |")
        total = sum(m["seconds"] for k, m in r["stages"].items() if k != "collect")
        if r["stages"]:
            lines.append(f"| {r['frames']} | **after collection** | **{total:.0f}** | | | | | "
                         f"{' + '.join(k for k in r['stages'] if k != 'collect')} |")
    return "\n".join(lines) + "\n"


def plot(task: str, servo: str = "learned") -> Path | None:
    """Success (%) against data-set size per method, from every evaluate stage measured for `task`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    recs = [_read(p) for p in OUT.glob(f"{task}-n*-s*.json")]
    pts: dict[str, list[tuple[int, float]]] = {}
    for r in recs:
        for key, v in ((r["stages"].get("evaluate") or {}).get("methods") or {}).items():
            method, _, sv = key.rpartition("--")
            if sv == servo:
                pts.setdefault(method, []).append((r["frames"], 100 * v["success"]))
    if not pts:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in sorted(pts):
        xs, ys = zip(*sorted(pts[method]))
        ax.plot(xs, ys, "o-", label=method)
    ax.set(xscale="log", xlabel="frames in the data set", ylabel=f"success % ({servo} servo, test episodes)",
           title=f"{task}: success against data size (seed 0)", ylim=(-3, 103))
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = OUT / f"{task}-success_vs_frames.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="pointmaze-medium")
    ap.add_argument("--frames", type=int, nargs="+", default=[1_000_000])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="collection workers and torch threads of every stage")
    ap.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--hnsw-from", type=int, default=200_000,
                    help="graph index: hnsw from this many nodes up (the graph's nodes are capped at plan2vec.graph.NODE_CAP)")
    ap.add_argument("--train-args", default="", help="extra arguments of `python -m plan2vec.train`, one string")
    ap.add_argument("--results", default="results", help="results root of the evaluation stage")
    ap.add_argument("--sample-s", type=float, default=0.2, help="seconds between samples of the tree's RSS")
    ap.add_argument("--table-only", action="store_true", help="only rebuild the table from the JSON files")
    args = ap.parse_args(argv)
    import sim
    try:
        sim.task_info(args.task)
    except sim.UnknownTaskError as e:
        raise SystemExit(f"error: {e}")
    if min(args.frames) <= 0 or args.workers <= 0:
        raise SystemExit("error: --frames and --workers must be positive")
    if not args.table_only:
        for n in args.frames:
            run_size(args, n)
    md = table(args.task)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.task}.md").write_text(md)
    print(md)
    fig = plot(args.task)
    if fig:
        print(f"figure: {fig.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
