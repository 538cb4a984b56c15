"""The closed loop's evaluation, before and after a change that makes it cheaper: the same jobs, side by side.

    python bench/eval_speed.py --task pointmaze-large --data DATA --run RUN --baseline f98ff70 --label lockstep
    python bench/eval_speed.py ... --reuse-baseline     # the new side again, the baseline's earlier measurement
    python bench/eval_speed.py --table-only

For one (task, seed) it runs what the grid runs for that seed's evaluation — the default pass (every
`--methods` with both servos, and the oracle/oracle reference) and the escape-off pass (learned servo) —
once with the code at `--baseline` (a git worktree of that commit, its own `eval/closed_loop.py` on its
own imports) and once with this tree, one after the other, alone on the cores. Before each side the run
folder's evaluation caches that the change introduced (the ground-truth graph, the image step change) are
removed, so that each side pays for what it builds. Both sides evaluate the same episodes into results
folders of their own; every record is then compared field by field, times apart (`differing` must be 0:
the change may only make the evaluation cheaper). The measurements go to
`leaderboard/timings/eval_speed.json` (one entry per task and label, replaced when measured again) and the
table to `leaderboard/timings/eval_speed.md`, rebuilt from the json alone.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from collect.atomic import write_text as atomic_write_text  # noqa: E402

OUT = ROOT / "leaderboard" / "timings"
METHODS = ("plan2vec/greedy", "plan2vec/interp", "local-metric/greedy", "dijkstra", "gt-greedy", "oracle", "random")
CACHES = ("ground_truth_graph-*.npz", "image_step_change-*.json")
TIME_KEYS = ("localise_s", "plan_s", "servo_s")


def _timeless(r: dict) -> dict:
    return {k: v for k, v in r.items() if not (k.endswith("_ms") or "_ms_" in k or k.startswith("plan_ms")
                                               or k in TIME_KEYS or k in ("code", "code_version"))}


def compare(a: Path, b: Path) -> dict:
    """Records of two results folders compared field by field, times and code version apart."""
    files = sorted(p.relative_to(a) for p in a.rglob("*.jsonl"))
    out = {"files": len(files), "records": 0, "differing": 0, "missing": [], "fields": {}}
    for rel in files:
        if not (b / rel).exists():
            out["missing"].append(str(rel))
            continue
        ra = [json.loads(l) for l in (a / rel).read_text().splitlines()]
        rb = [json.loads(l) for l in (b / rel).read_text().splitlines()]
        out["records"] += len(ra)
        if len(ra) != len(rb):
            out["differing"] += abs(len(ra) - len(rb))
        for x, y in zip(ra, rb):
            x, y = _timeless(x), _timeless(y)
            if x != y:
                out["differing"] += 1
                for k in set(x) | set(y):
                    if x.get(k) != y.get(k):
                        out["fields"][k] = out["fields"].get(k, 0) + 1
    return out


def _decisions(results: Path) -> int:
    n = 0
    for p in results.rglob("*.jsonl"):
        n += sum(int(json.loads(l).get("decisions") or 0) for l in p.read_text().splitlines())
    return n


def run_side(tree: Path, args, results: Path) -> dict:
    """Both passes with the code in `tree`; wall and CPU seconds per pass."""
    for pat in CACHES:
        for p in (Path(args.run) / "eval_cache").glob(pat):
            p.unlink()
    if results.exists():
        shutil.rmtree(results)
    common = [sys.executable, "eval/closed_loop.py", "--task", args.task, "--data", str(args.data), "--run",
              str(args.run), "--seed", str(args.seed), "--methods", *args.methods, "--episode-set", args.episode_set,
              "--results", str(results), "--gifs", "0", "--no-prepare", "--no-progress"]
    if args.episodes:
        common += ["--episodes", str(args.episodes)]
    passes = {"default": ["--servos", "learned", "oracle"],
              "escape-off": ["--servos", "learned", "--references", "--no-escape"]}
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = {}
    for name, extra in passes.items():
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(common + extra, cwd=tree, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if p.returncode != 0:
            raise SystemExit(f"error: {tree} {name} pass failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
        out[name] = {"wall_s": round(wall, 1),
                     "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1)}
        print(f"[eval speed] {tree.name or tree}: {name} pass {wall:.0f} s", flush=True)
    out["total_wall_s"] = round(sum(v["wall_s"] for v in out.values()), 1)
    out["decisions"] = _decisions(results)
    return out


def _rev(tree: Path, rev: str = "HEAD") -> str:
    return subprocess.run(["git", "rev-parse", "--short", rev], cwd=tree, capture_output=True, text=True,
                          check=True).stdout.strip()


def measure(args) -> dict:
    from collect.provenance import code_version, machine_info
    base_tree = Path(args.work) / f"baseline-{args.baseline}"
    if not base_tree.exists():
        p = subprocess.run(["git", "worktree", "add", "--detach", str(base_tree), args.baseline], cwd=ROOT,
                           capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(f"error: --baseline {args.baseline}: no worktree of it ({p.stderr.strip()})")
    res = Path(args.work) / "results"
    same_jobs = [e for e in load(args.out / "eval_speed.json")
                 if (e["task"], e["label"], e["baseline"]["commit"], e["episodes"], e["methods"], e["episode_set"])
                 == (args.task, args.label, _rev(base_tree), args.episodes, list(args.methods), args.episode_set)]
    if args.reuse_baseline and same_jobs and (res / "baseline").exists():  # the baseline code has not changed
        base = {k: v for k, v in same_jobs[0]["baseline"].items() if k != "commit"}
        print(f"[eval speed] baseline {_rev(base_tree)}: reusing its measurement of {same_jobs[0]['measured']}")
    else:
        base = run_side(base_tree, args, res / "baseline")
    sides = {"baseline": base, "new": run_side(ROOT, args, res / "new")}
    same = compare(res / "baseline", res / "new")
    return {"task": args.task, "label": args.label, "seed": args.seed, "episode_set": args.episode_set,
            "episodes": args.episodes, "methods": list(args.methods), "data": str(args.data), "run": str(args.run),
            "baseline": {"commit": _rev(base_tree), **sides["baseline"]}, "new": {"code": code_version(), **sides["new"]},
            "ratio": round(sides["baseline"]["total_wall_s"] / sides["new"]["total_wall_s"], 2), "records": same,
            "cpus": os.cpu_count(), "machine": machine_info(), "measured": time.strftime("%Y-%m-%d %H:%M")}


def load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise SystemExit(f"error: {path}: not readable JSON ({e}); restore it from git") from None


def table(entries: list[dict]) -> str:
    lines = ["<!-- generated by `python bench/eval_speed.py --table-only` from leaderboard/timings/eval_speed.json -->",
             "", "# Evaluation cost before and after", "",
             "Per (task, seed): the default pass (every method listed, both servos, and oracle/oracle) plus the "
             "escape-off pass (learned servo), wall seconds on the machine named, one side after the other alone "
             "on its cores; `records`: compared field by field, times and code version apart.", "",
             "| task | change | episodes | methods | baseline | default pass (s) | escape-off pass (s) | total (s) "
             "| CPU (s) | new | default pass (s) | escape-off pass (s) | total (s) | CPU (s) | speed-up (wall) "
             "| speed-up (CPU) | records | differing | CPUs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    def cpu(side):
        return side["default"]["cpu_s"] + side["escape-off"]["cpu_s"]
    for e in sorted(entries, key=lambda e: (e["task"], e["label"])):
        b, n, r = e["baseline"], e["new"], e["records"]
        eps = f"{e['episodes'] or 'all'} {e['episode_set']}"
        lines.append(f"| {e['task']} | {e['label']} | {eps} | {len(e['methods'])} | {b['commit']} | "
                     f"{b['default']['wall_s']:.0f} | {b['escape-off']['wall_s']:.0f} | {b['total_wall_s']:.0f} | "
                     f"{cpu(b):.0f} | {n['code']} | {n['default']['wall_s']:.0f} | {n['escape-off']['wall_s']:.0f} | "
                     f"{n['total_wall_s']:.0f} | {cpu(n):.0f} | **{e['ratio']:.2f}×** | {cpu(b) / cpu(n):.2f}× | "
                     f"{r['records']} | {r['differing']} | {e['cpus']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="pointmaze-large")
    ap.add_argument("--data", type=Path)
    ap.add_argument("--run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--episodes", type=int, default=None, help="first n episodes only (default: all)")
    ap.add_argument("--episode-set", default="test", choices=("test", "dev"))
    ap.add_argument("--baseline", default="f98ff70", help="commit of the code before the change")
    ap.add_argument("--label", default="lockstep", help="the change, as the table names it")
    ap.add_argument("--work", type=Path, default=Path("/tmp/eval_speed"), help="worktree and results folder")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--reuse-baseline", action="store_true",
                    help="keep the baseline side of the entry measured earlier on the same jobs (and its results "
                         "folder under --work), measure the new side again")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args(argv)
    path = args.out / "eval_speed.json"
    entries = load(path)
    if not args.table_only:
        if args.data is None or args.run is None:
            ap.error("--data and --run are needed to measure (or --table-only)")
        e = measure(args)
        entries = [x for x in entries if (x["task"], x["label"]) != (e["task"], e["label"])] + [e]
        atomic_write_text(path, json.dumps(entries, indent=1) + "\n")
        print(f"[eval speed] {e['task']}: {e['ratio']}× ({e['baseline']['total_wall_s']} s → "
              f"{e['new']['total_wall_s']} s), {e['records']['differing']} of {e['records']['records']} records "
              f"differ", flush=True)
    atomic_write_text(args.out / "eval_speed.md", table(entries))
    print(f"wrote {args.out / 'eval_speed.md'}")


if __name__ == "__main__":
    main()
