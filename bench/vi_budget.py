"""Value iteration's settings and budget on one graph: graph planning success against updates and seconds.

    python bench/vi_budget.py --base runs/pointmaze-medium/base-n100000-s0 --name games-d32 -- --latent-dim 32
    python bench/vi_budget.py --table-only

`--base` is a graph run (local_metric.pt + graph.npz, e.g. `plan2vec.train ... --vi.updates 0`). Each variant
copies those two files into `<base>/../<name>/` and runs `python -m plan2vec.train` there with the arguments
after `--` (so every variant of a base shares one local metric and one graph), then keeps its figures in
`leaderboard/scale/vi_budget/<task>-n<nodes>-<name>.json`: the command, the nodes, the updates, value
iteration's seconds, the final graph planning success (held-out pairs, horizon 50; with and without
revisits) and the learning curve from log.csv. The table `leaderboard/scale/vi_budget.md` is rebuilt from
every kept file.

    python bench/vi_budget.py --keep RUN... --dev-eval --inverse-model SERVO.pt

`--dev-eval` also runs the closed loop that the graph score stands in for: plan2vec/greedy and dijkstra
with the learned servo on the task's dev episodes (`eval/closed_loop.py --episode-set dev`, results under
`--dev-results`, reused when already there), and keeps their success in the row (`--dev-results DIR` alone
reads results made before). Seconds are only comparable between rows that ran alone on the cores (the `load` column:
the 1-minute load average at the run's start and end).
"""
from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "leaderboard" / "scale" / "vi_budget"
TABLE = ROOT / "leaderboard" / "scale" / "vi_budget.md"


def run_variant(base: Path, name: str, args: list[str], seed: int = 0, threads: int = 2) -> dict:
    base = Path(base)
    from eval.leaderboard import SHARED_STAGES
    for f in (*SHARED_STAGES, "config.json"):
        if not (base / f).exists():
            raise SystemExit(f"error: {base / f} is missing: --base must be a graph run with its local metric and graph")
    run = base.parent / name
    if (run / "summary.json").exists():
        print(f"{run}: complete, reusing it")
    else:
        run.mkdir(parents=True, exist_ok=True)
        for f in SHARED_STAGES:
            if not (run / f).exists():
                shutil.copy2(base / f, run / f)
        data = json.loads((base / "config.json").read_text())["data"]
        cmd = [sys.executable, "-m", "plan2vec.train", "--data", data, "--out", str(run), "--seed", str(seed),
               "--threads", str(threads), "--no-figures", "--no-progress", *args]
        if (run / "checkpoint.pt").exists():
            cmd.append("--resume")
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    return record(run, name, args)


def record(run: Path, name: str, args: list[str], dev: dict | None = None) -> dict:
    s = json.loads((run / "summary.json").read_text())
    cfg = json.loads((run / "config.json").read_text())["config"]
    curve = []
    with open(run / "log.csv") as f:
        for r in csv.DictReader(f):
            if r.get("eval_success"):
                curve.append([int(r["step"]), float(r["wall_s"]), float(r["eval_success"]), float(r["eval_success_plain"])])
    gps = s["graph_planning_success"]
    horizons = horizon_success(run)
    rec = {"task": s["task"], "nodes": s["n_nodes"], "name": name, "args": args, "seed": s["seed"],
           "updates": s["steps"], "latent_dim": s["latent_dim"], "targets": cfg["vi"].get("targets", "games"),
           "budget": s.get("budget"), "value_iteration_s": s["seconds"]["value_iteration"],
           "success": gps["success"], "success_plain": gps["success_plain"], "optimal_hops_mean": gps["optimal_hops_mean"],
           "load": [s["machine"].get("load_average_start"), s["machine"].get("load_average_end")],
           "code_version": json.loads((run / "config.json").read_text()).get("code_version"),
           "horizons": horizons, "curve": curve}
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{s['task']}-n{s['n_nodes']}-{name}.json"
    if path.exists():  # a re-recorded run keeps the arguments and note written for it before
        old = json.loads(path.read_text())
        rec["args"] = old.get("args", rec["args"])
        if "note" in old:
            rec["note"] = old["note"]
        if dev is None and "dev_closed_loop" in old:
            dev = old["dev_closed_loop"]
    if dev:
        rec["dev_closed_loop"] = dev
    from collect import atomic
    atomic.write_json(path, rec)
    return rec


DEV_METHODS = ("plan2vec/greedy", "dijkstra")


def dev_closed_loop(run: Path, results: Path, inverse_model: Path | None = None, evaluate: bool = False) -> dict | None:
    """Dev-episode success of DEV_METHODS (learned servo) on this run: evaluated first when `evaluate`, then
    read from the result summaries under `results` whose `run` is this folder (symlinks resolved)."""
    cfg = json.loads((run / "config.json").read_text())
    task = cfg["data_meta"]["task"]
    if evaluate:
        cmd = [sys.executable, str(ROOT / "eval" / "closed_loop.py"), "--task", task, "--data", cfg["data"],
               "--run", str(run.absolute()), "--episode-set", "dev", "--methods", *DEV_METHODS, "--servos", "learned",
               "--references", "--gifs", "0", "--results", str(Path(results).absolute()), "--no-prepare"]
        if inverse_model is not None:  # paths absolute: the evaluation runs from the project root
            cmd += ["--inverse-model", str(Path(inverse_model).absolute())]
        print(" ".join(cmd), flush=True)
        if subprocess.run(cmd, cwd=ROOT).returncode:
            raise SystemExit(f"error: the dev evaluation of {run} failed (its message is above); the row was not "
                             "re-recorded")
    out = {}
    for f in sorted((Path(results) / task).glob("*--learned--*.summary.json")):
        try:
            s = json.loads(f.read_text())
        except ValueError as e:
            raise SystemExit(f"error: {f} is not valid JSON ({e}): delete it and evaluate again") from e
        if s.get("episode_set") != "dev" or s.get("method") not in DEV_METHODS:
            continue
        if Path(s.get("run", "")).resolve() != run.resolve():
            continue
        out[s["method"]] = {"success": s["success"], "episodes": s["episodes"], "servo": "learned",
                            "inverse_model_sha": s.get("inverse_model_sha"), "code_version": s.get("code_version")}
    if not out:
        print(f"warning: no dev results of {run} under {results}: its row keeps no closed-loop column "
              "(--dev-eval evaluates them)", file=sys.stderr)
    return out or None


HORIZONS = (50, 100, 200)


def horizon_success(run: Path) -> dict:
    """Graph planning success of the run's φ (node_latents.npy) and of the ground-truth positions as latents
    on the same held-out pairs at several hop horizons (the run's own score uses 50): on a denser graph a
    greedy walk needs more hops for the same pairs, which a fixed horizon counts as failure."""
    import numpy as np

    from collect.dataset import open_dataset
    from plan2vec.evaluate import EVAL_SEED, heldout_pairs, validation_nodes
    from plan2vec.graph import Graph
    from plan2vec.local_metric import LocalMetric
    from plan2vec.planning_game import GraphTables, graph_planning_success

    cfg = json.loads((run / "config.json").read_text())
    ds = open_dataset(cfg["data"])
    graph = Graph.load(run / "graph.npz")
    lm = LocalMetric.load(run / "local_metric.pt", "cpu")
    val, _ = validation_nodes(graph.frames, ds.frames("val"), graph.embeddings, lm, lambda f: np.asarray(ds.images[f]))
    s, g, hops = heldout_pairs(graph.adj, val, cfg["config"]["vi"]["eval_pairs"], EVAL_SEED, cfg["config"]["vi"]["eval_min_hops"])
    tables = GraphTables(graph.adj)
    z = np.load(run / "node_latents.npy")
    xy = np.asarray(ds.states[graph.frames][:, :2], np.float32)
    out = {"optimal_hops_p50_p90_max": [float(v) for v in np.percentile(hops, [50, 90, 100])]}
    for h in HORIZONS:
        out[str(h)] = {"phi": graph_planning_success(None, z, s, g, h, tables=tables)["success"],
                       "positions": graph_planning_success(None, xy, s, g, h, tables=tables)["success"]}
    return out


def table() -> str:
    recs = [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
    recs.sort(key=lambda r: (r["task"], r["nodes"], r["name"]))
    lines = ["# Value iteration: settings and budget (generated by `python bench/vi_budget.py`)", "",
             "Graph planning success of φ on 500 held-out pairs (greedy on V, horizon 50 hops; 'plain' = memoryless "
             "greedy), seed 0, 2 threads. Every row of a (task, nodes) shares one local metric and graph. "
             "Seconds compare only between rows whose load average stayed near 2 (alone on the 2 cores).", "",
             "The horizon columns replay the final φ (and the ground-truth positions as latents, 'xy') on the same "
             "pairs with 50 / 100 / 200 hops ('–': recorded before the replay existed; "
             "`--keep RUN` re-records a row whose run folder is still there).", "",
             "| task | nodes | variant | arguments | targets | d | updates | value iteration s | success | plain | "
             "success at ¼ / ½ / ¾ of the updates | φ at 50 / 100 / 200 hops | xy at 50 / 100 / 200 hops | "
             "optimal hops p50 / p90 / max | closed loop, dev: plan2vec/greedy (dijkstra) | load (start → end) | code |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        c = r["curve"]
        at = []
        for q in (0.25, 0.5, 0.75):
            pts = [p for p in c if p[0] <= q * r["updates"]]
            at.append(f"{pts[-1][2]:.2f}" if pts else "–")
        load = [(v[0] if isinstance(v, list) else v) for v in (r.get("load") or [None, None])]
        lines.append(f"| {r['task']} | {r['nodes']} | {r['name']} | `{' '.join(r['args']) or '(defaults)'}` | {r['targets']} | "
                     f"{r['latent_dim']} | {r['updates']} | {r['value_iteration_s']:.0f} | {r['success']:.3f} | "
                     f"{r['success_plain']:.3f} | {' / '.join(at)} | {_hz(r, 'phi')} | {_hz(r, 'positions')} | "
                     f"{_hops(r)} | {_dev(r)} | "
                     f"{load[0]} → {load[1]} | {r.get('code_version')} |")
    return "\n".join(lines) + "\n"


def _hz(r: dict, key: str) -> str:
    """The row's success at each horizon ('–' for a row recorded before the horizon replay)."""
    if "horizons" not in r:
        return "–"
    return " / ".join(f"{r['horizons'][str(h)][key]:.2f}" for h in HORIZONS)


def _dev(r: dict) -> str:
    """plan2vec/greedy's dev-episode success in % with dijkstra's on the same graph in brackets ('–': not run)."""
    d = r.get("dev_closed_loop") or {}
    if "plan2vec/greedy" not in d:
        return "–"
    p = f"{100 * d['plan2vec/greedy']['success']:.0f} %"
    return p + (f" ({100 * d['dijkstra']['success']:.0f} %)" if "dijkstra" in d else "")


def _hops(r: dict) -> str:
    if "horizons" not in r:
        return "–"
    return " / ".join(f"{v:.0f}" for v in r["horizons"]["optimal_hops_p50_p90_max"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", type=Path, help="graph run whose local metric and graph every variant shares")
    ap.add_argument("--name", help="variant name (its run folder: <base>/../<name>)")
    ap.add_argument("--table-only", action="store_true", help="rebuild the table from the kept files")
    ap.add_argument("--keep", type=Path, nargs="*", default=[], help="record these finished variant folders (name = folder name)")
    ap.add_argument("--dev-eval", action="store_true", help="also evaluate plan2vec/greedy and dijkstra on the dev "
                    "episodes (learned servo) and keep their success in the row")
    ap.add_argument("--dev-results", type=Path, default=None, help="results root of those dev evaluations "
                    "(default: <run>/dev_results); given alone, reads them without evaluating")
    ap.add_argument("--inverse-model", type=Path, default=None, help="inverse model of the learned servo "
                    "(default: RUN/inverse_model.pt)")
    ap.add_argument("args", nargs="*", help="plan2vec.train arguments of the variant (after --)")
    a = ap.parse_args(argv)
    for run in a.keep:
        cfg = json.loads((run / "config.json").read_text())
        cmd = cfg.get("command", "").split()
        skip = {"--data", "--out", "--seed", "--threads"}
        args, i = [], 1
        while i < len(cmd):
            if cmd[i] in skip:
                i += 2
                continue
            if cmd[i] not in ("--no-figures", "--no-progress", "--resume"):
                args.append(cmd[i])
            i += 1
        dev = None
        if a.dev_eval or a.dev_results:
            dev = dev_closed_loop(run, a.dev_results or run / "dev_results", a.inverse_model, a.dev_eval)
        print(record(run, run.name, args, dev)["success"])
    if not a.table_only and not a.keep:
        if not a.base or not a.name:
            raise SystemExit("error: give --base and --name (or --table-only)")
        r = run_variant(a.base, a.name, a.args)
        if a.dev_eval or a.dev_results:
            run = Path(a.base).parent / a.name
            r = record(run, a.name, a.args, dev_closed_loop(run, a.dev_results or run / "dev_results",
                                                            a.inverse_model, a.dev_eval))
        print(f"{r['name']}: success {r['success']:.3f} (plain {r['success_plain']:.3f}), {r['updates']} updates, "
              f"{r['value_iteration_s']:.0f} s")
    from collect import atomic
    atomic.write_text(TABLE, table())
    print(f"wrote {TABLE}")


if __name__ == "__main__":
    main()
