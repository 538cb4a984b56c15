"""Graph planning success of Plan2Vec per reward variant, hard vs soft, and the training wall time.

For every task × reward × variant, one run folder RUNS/<task>/bench-<reward>-<variant>-s<seed>, trained by a
fresh `python -m plan2vec.train` subprocess (wall time measured around it). The first run of a task
trains the local metric and builds the graph; the other runs of that task (also in later invocations)
start from copies of those two files, so their rows differ in value iteration only (their "total" time
excludes those stages; the first run's "total" is the whole pipeline). A run whose summary.json exists is read, not retrained,
unless --rerun. The load average of the machine is recorded before and after every run.

    python bench/train_plan2vec.py [--tasks pointmass-open pointmass-cmaze] [--rewards binary gt local_metric]
        [--variants hard soft] [--only pointmass-cmaze:binary:hard ...] [--train-args="--vi.updates 3000"]
        [--label NAME]

Prints a table and rewrites the "Planning" section of docs/PLAN2VEC_FIGURES.md (between its markers).
"""
from __future__ import annotations

import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "PLAN2VEC_FIGURES.md"
BEGIN, END = "<!-- bench/train_plan2vec.py:begin -->", "<!-- bench/train_plan2vec.py:end -->"


@dataclass
class Args:
    """Train Plan2Vec per task, reward and variant; tabulate graph planning success and wall time."""

    tasks: list[str] = field(default_factory=lambda: ["pointmass-open", "pointmass-cmaze"])
    """task ids; data sets are <data-root>/<task>-<size>"""
    rewards: list[str] = field(default_factory=lambda: ["binary", "gt", "local_metric"])
    """reward variants"""
    variants: list[str] = field(default_factory=lambda: ["hard", "soft"])
    """value-iteration variants"""
    only: list[str] = field(default_factory=list)
    """restrict to these task:reward:variant triples (default: the full cross product)"""
    data_root: Path = Path("/tmp/data")
    """folder of the data sets"""
    size: str = "20k"
    """data-set size tag: <data-root>/<task>-<size> (the default data-set size is 20k frames)"""
    runs: Path = ROOT / "runs" / "bench"
    """where the run folders go"""
    seed: int = 0
    """training seed"""
    obs: str = "image"
    """observations: 'image' (the benchmark default) or 'state'"""
    train_args: str = ""
    """extra arguments for every `python -m plan2vec.train`, one string (e.g. "--vi.updates 3000")"""
    label: str = ""
    """suffix of the run folders' names (e.g. '9k' for a --train-args --vi.updates 9000 series)"""
    rerun: bool = False
    """retrain runs whose summary.json exists"""
    write_docs: bool = True
    """rewrite the Planning section of docs/PLAN2VEC_FIGURES.md"""


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def run_name(a: Args, reward: str, variant: str) -> str:
    return f"bench-{reward}-{variant}-s{a.seed}" + (f"-{a.label}" if a.label else "")


def run_one(a: Args, task: str, reward: str, variant: str, first: Path | None) -> dict:
    run = a.runs / task / run_name(a, reward, variant)
    summary = run / "summary.json"
    if summary.exists() and not a.rerun:
        row = json.loads(summary.read_text())
        row["_bench"] = json.loads((run / "bench.json").read_text()) if (run / "bench.json").exists() else {}
        return row
    shared = first is not None and first.resolve() != run.resolve() and (first / "graph.npz").exists()
    if run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True)
    if shared:  # same local metric and graph as the task's first run
        from eval.leaderboard import SHARED_STAGES  # the local metric's and the graph's files
        for f in SHARED_STAGES:
            shutil.copy2(first / f, run / f)
    cmd = [sys.executable, "-m", "plan2vec.train", "--data", str(a.data_root / f"{task}-{a.size}"), "--out", str(run),
           "--reward", reward, "--variant", variant, "--seed", str(a.seed), "--obs", a.obs, "--no-progress",
           *shlex.split(a.train_args)]
    load0, t0 = _load(), time.time()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.time() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")
    bench = {"wall_s": round(wall, 1), "load_before": load0, "load_after": _load(), "shared_graph": shared,
             "command": " ".join(cmd[1:])}
    (run / "bench.json").write_text(json.dumps(bench, indent=2))
    row = json.loads(summary.read_text())
    row["_bench"] = bench
    return row


def collect_rows(runs: Path) -> list[dict]:
    """Summaries of every bench run folder under `runs`, ordered by task, reward, variant, name."""
    order = {"binary": 0, "local_metric": 1, "gt": 2, "hard": 0, "soft": 1}
    rows = []
    for p in sorted(runs.glob("*/bench-*/summary.json")):
        row = json.loads(p.read_text())
        b = p.parent / "bench.json"
        row["_bench"] = json.loads(b.read_text()) if b.exists() else {}
        row["_run"] = str(p.parent)
        rows.append(row)
    return sorted(rows, key=lambda r: (r["task"], order.get(r["reward"], 9), order.get(r["variant"], 9), r["_run"]))


def fmt_row(row: dict) -> str:
    g, ref, sec, b = row["graph_planning_success"], row["reference_state_latents"], row["seconds"], row["_bench"]
    pct = lambda v: f"{100 * v:.1f}" if v is not None else "–"
    stages = f"{sec['local_metric']:.0f} / {sec['graph']:.0f} / {sec['value_iteration']:.0f}"
    name = Path(row.get("_run", "")).name
    label = name.split(f"-s{row.get('seed', 0)}-", 1)[1] if f"-s{row.get('seed', 0)}-" in name else ""
    variant = row["variant"] + (f" ({label})" if label else "")
    return (f"| {row['task']} | {row['reward']} | {variant} | {row['steps']} | {pct(g['success'])} | {pct(g['success_plain'])} | "
            f"{g['mean_steps']:.1f} ({g['steps_over_optimal']:.2f}×) | {pct(ref['success'])} / {pct(ref['success_plain'])} | "
            f"{stages} | {b.get('wall_s', float('nan')):.0f} | {b.get('load_before', '–')} → {b.get('load_after', '–')} |")


HEADER = ("| task | reward | variant | updates | success % | plain greedy % | hops on success (÷ optimal) | "
          "GT-position latents % (no revisit / plain) | seconds: local metric / graph / value iteration | "
          "total s | load avg (1, 5, 15 min) before → after |\n|---|---|---|---|---|---|---|---|---|---|---|")


NOTES = [
    "Design choices behind these numbers (details in plan2vec/planning_game.py, global_metric.py, train.py):",
    "- **φ = MLP head on the frozen local-metric encoder** (`--net.trunk local_metric`, the default). On 2 CPU "
    "cores a pixel CNN is the cost: with `--net.trunk cnn` (32 px, widths 32-64-64-32) 1500 updates took "
    "15 min at load ~5 and reached 14 % plain / 47 % no-revisit success on the open room, while the head "
    "over e(x) ran 1500 updates in 45 s to 99 % (development runs; the table's 8000 updates take 4–8 min "
    "at load 5–7). global_metric.pt carries the trunk's "
    "weights, so `GlobalMetric.load(...).embed(images)` stands alone.",
    "- **Node-latent cache**: the games and the Bellman targets read z = φ_target(all nodes), refreshed every "
    "epoch (10 updates); values propagate about one hop per refresh, so short epochs converge in fewer updates.",
    "- **Goal term `--game.terminal last_hop`** (default, a deliberate deviation from Algorithm 2): once x* "
    "is next to g the bootstrap is the exact cost of the last hop, cost(x*, g), instead of 0 "
    "(`--game.terminal zero`, Algorithm 2 as written). It makes V the cost-to-go itself rather than one hop "
    "short of it and flat within two hops of every goal; graph planning success is the same either way "
    "(the two '3k' rows).",
    "- **Costs are normalised** by the graph's mean edge cost (V in 'mean hops' for every reward), so one "
    "temperature (T = 0.3 mean hops), learning rate and loss scale serve all three rewards.",
    "- **gt costs learn slowest over this trunk** (~7000 updates to 97 % on the open room, against ~1500 for "
    "binary): the local metric puts consecutive frames at f ≈ 1 whatever their physical length, so e(x) "
    "is shaped like hop counts, which binary and local-metric costs fit directly while metric costs need "
    "the head to learn a warp. With `--obs state` (φ on true states) gt reached 100 % in ~700 updates "
    "(development run). Hence the default budget of 8000 updates for every reward. On the C-maze gt "
    "plateaued at 81–85 % with γ = 0.99 (the gt rows; the 16k row too): a discount makes cheap hops "
    "between near-duplicate frames (the mass pinned at a wall) pull V down to c / (1 − γ); the default γ "
    "for gt is now 1.0, which reaches 100 % (see 'Discount and metric costs' below).",
    "- **No-revisit greedy** is the headline: on these graphs even the true positions as latents leave plain "
    "greedy at ~90 % (open room), because the graph neighbourhood of a goal is irregular at the scale of "
    "one hop; memoryless greedy then oscillates next to the goal.",
]


def section(rows: list[dict], a: Args) -> str:
    lines = [BEGIN, "## Planning", "",
             "Graph planning success of φ learned by the planning game (`python bench/train_plan2vec.py`). "
             "Greedy steps on the graph with V(x, g) = ‖φ(x) − φ(g)‖ from 500 held-out start/goal pairs "
             "(validation-episode frames localised into the graph with the local metric, fixed seed 12345, "
             "≥ 5 hops apart), horizon 50 hops; success = the goal or a graph neighbour of it reached. "
             "'success' skips nodes already visited while an unvisited neighbour exists; 'plain greedy' is "
             "memoryless (it oscillates between two nodes at a local minimum of V). 'GT-position latents' "
             "runs the same planner with the true (x, y) positions as latents: an Euclidean yardstick for the "
             "graph, not a method. Defaults: 20k frames (400 episodes × 50), --obs image, φ = MLP head on the "
             "frozen local-metric encoder (trunk 'local_metric'), latent dim 8, 8000 updates unless the "
             "'updates' column says otherwise, seed "
             f"{a.seed}. Runs of one task share its local metric and graph (trained by its first run: the "
             "first row's seconds are the whole pipeline).", "",
             f"Machine: {os.cpu_count()} CPU cores ({platform.processor() or platform.machine()}), torch threads 2, "
             "shared with other jobs while measured (load averages in the table; > 2 means the run got less "
             "than the whole machine, so times are upper bounds for an idle machine).", "", HEADER]
    lines += [fmt_row(r) for r in rows]
    lines += ["", *NOTES, "", "Run folders (figures/value_maps.png, planned_steps.png, learning_curve.png): "
              + ", ".join(f"`{Path(r.get('_run', '')).relative_to(ROOT) if str(r.get('_run', '')).startswith(str(ROOT)) else r.get('_run', '')}`"
                          for r in rows), END]
    return "\n".join(lines) + "\n"


def write_docs(text: str) -> None:
    FIGURES.parent.mkdir(parents=True, exist_ok=True)
    old = FIGURES.read_text() if FIGURES.exists() else "# Plan2Vec figures\n"
    if BEGIN in old and END in old:
        new = old[:old.index(BEGIN)] + text.rstrip("\n") + old[old.index(END) + len(END):]
    else:
        new = old.rstrip("\n") + "\n\n" + text
    tmp = FIGURES.with_name(f".{FIGURES.name}.tmp-{os.getpid()}")
    tmp.write_text(new)
    os.replace(tmp, FIGURES)


def existing_first(a: Args, task: str) -> Path | None:
    """A finished bench run of `task` (same seed) whose local metric and graph a new run can share."""
    pref = a.runs / task / f"bench-binary-hard-s{a.seed}"
    cands = [pref] + sorted((a.runs / task).glob(f"bench-*-s{a.seed}*"))
    for c in cands:
        if (c / "summary.json").exists() and (c / "graph.npz").exists() and (c / "local_metric.pt").exists():
            return c
    return None


def main(a: Args) -> list[dict]:
    rows = []
    for task in a.tasks:
        first = existing_first(a, task)
        for reward in a.rewards:
            for variant in a.variants:
                if a.only and f"{task}:{reward}:{variant}" not in a.only:
                    continue
                print(f"{task} {reward} {variant} (load {_load()}) ...", flush=True)
                row = run_one(a, task, reward, variant, first)
                row["_run"] = str(a.runs / task / run_name(a, reward, variant))
                first = first or Path(row["_run"])
                rows.append(row)
                print(fmt_row(row), flush=True)
    print(HEADER)
    for r in rows:
        print(fmt_row(r))
    if a.write_docs and rows:  # the section lists every bench run under --runs, not only this invocation's
        write_docs(section(collect_rows(a.runs), a))
        print(f"wrote the Planning section of {FIGURES}")
    return rows


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Args))
