"""The leaderboard: tasks × methods × servos × seeds (+ ablation rows), built from result records.

    python eval/leaderboard.py                       # aggregate results/ into leaderboard/
    python eval/leaderboard.py --run                 # first run the grid (collect/train/evaluate what is missing)
    python eval/leaderboard.py --run --tasks pointmass-open --seeds 0 1 2 --no-ablations

Aggregation reads records, never file names: every record under `results/` carries its identity
(eval.closed_loop.identity: task, method = representation/planner, the representation's config hash,
planner settings, servo, episode set, protocol hash, seed). A row is one (task, method, servo, ablation
label, representation config hash, planner settings, protocol hash, episode set); its seeds are the
records' seeds, and results that differ in any of those never pool. Per row: success, SPL, steps on
success, final distance, improvement, planning time per decision and per episode, localisation time,
each with a 95% hierarchical bootstrap interval (seeds resampled, then episode indices jointly across
seeds: `eval.scoring.bootstrap_ci`). Every row names its seeds, data-set size(s), training wall time
and the code versions of training and evaluation.

Writes leaderboard/leaderboard.md (README tables), leaderboard.csv, leaderboard.json,
leaderboard/success.png (success with intervals), leaderboard/success_vs_time.png and
leaderboard/success_vs_frames.png (success against the data-set size, for the tasks measured at several).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages, not eval/'s files
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)

import csv
import functools
import io
import json
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from eval.aggregate import (COMPARE, COMPARE_WITH, PLANNERS_VS_DESCENT, ROW_METRICS, aggregate,  # noqa: F401
                            aggregate_row, comparisons, load_results, row_ablation, row_key, servo_pairs)
from eval.common import (ROOT, atomic_write_bytes, atomic_write_json, atomic_write_text, code_version, read_jsonl,
                         compact_records, to_json, write_jsonl_gz)
from eval import field, graph_runs, ogbench_tasks, summary
from eval.methods import GRID_METHODS
from eval.tables import (fmt_ci, fmt_plain, has_improvement, labels, method_sort_key, row_label,  # noqa: F401
                         servo_cell, task_sort_key)

RECORDS = ROOT / "leaderboard" / "records"  # the committed per-episode records the tables are built from

ESCAPE_OFF = "escape-off"  # the grid's tag of a default job evaluated again without the stuck escape
CLEANUP = "cleanup"  # ... and again after the graph clean-up

# ablations: (tag, extra plan2vec.train arguments); the tag must match closed_loop.run_name's
ABLATIONS: dict[str, tuple[str, ...]] = {
    "rgt": ("--reward", "gt"),
    "rlocal_metric": ("--reward", "local_metric"),
    "soft": ("--variant", "soft"),
    "d2": ("--latent-dim", "2"),
    "d8": ("--latent-dim", "8"),  # the earlier default
    "d16": ("--latent-dim", "16"),
}


@dataclass
class LeaderboardConfig:
    """Build (and optionally first run) the leaderboard tables and plots from result files."""

    results: Path = RECORDS
    """result records to build from: the committed leaderboard/records (default) or a results root
    written by eval/closed_loop.py (e.g. results/)"""
    commit_records: Path | None = None
    """copy the complete result files of this results root (e.g. results/) into leaderboard/records as
    compressed records, then build from them (a record made on a dirty tree is refused unless --allow-dirty)"""
    graph_runs: bool = False
    """add φ's graph-planning score of every committed plan2vec record's run folder that is on this machine
    (with the record's files) to leaderboard/records/graph_runs.json, then build (eval/graph_runs.py)"""
    html: Path | None = None
    """also write the static web page into this folder (index.html, assets/, gifs/; docs/WEBPAGE.md)"""
    run_results: Path = Path("results")
    """--run with the default --results: where the grid's evaluations write their result files (then copied
    into leaderboard/records); with --results R the grid writes into R and builds from it"""
    allow_dirty: bool = False
    """accept records made from a working tree with uncommitted changes (their code version ends in
    '-dirty', which every row built from them shows)"""
    out: Path = Path("leaderboard")
    """output folder for leaderboard.{md,csv,json} and the plots"""
    n_boot: int = 2000
    """bootstrap resamples per interval"""
    boot_seed: int = 0
    """seed of the bootstrap"""
    run: bool = False
    """run the grid first: for every task and seed, collect/train/evaluate whatever is missing"""
    tasks: tuple[str, ...] = ("pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms", "rope")
    """--run: tasks (a method that needs what a task lacks, e.g. gt-greedy on the rope, is skipped there)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """--run: training seeds (≥ 3 for the leaderboard)"""
    methods: tuple[str, ...] = GRID_METHODS
    """--run: methods (representation/planner or a reference planner; default: the main job's methods and the
    baselines crl, hilp and qrl, every method of the leaderboard's default rows)"""
    servos: tuple[str, ...] = ("learned", "oracle")
    """--run: servos"""
    frames: int | None = None
    """--run: frames per data set (one data set per task and seed: collection seed = training seed;
    default: each task's `grid_frames`, 20000 for the point mass and 5000 for the rope)"""
    episodes: int | None = None
    """--run: first n evaluation episodes only (default all)"""
    main: bool = True
    """--run: the default jobs (every task × seed, all methods and servos); --no-main with the ablations
    runs only the ablation jobs (their inverse models come from the default runs, trained when missing)"""
    escape_off: bool = True
    """--run: after each default job, evaluate its methods again with the stuck escape off (the plain
    protocol; the trained models are reused, nothing is trained again) on --escape-off-servos"""
    escape_off_servos: tuple[str, ...] = ("learned",)
    """--run: servos of the escape-off rows (those of --servos only)"""
    avoid_revisits: bool | None = None
    """--run: greedy planners avoid revisits in every job (eval/closed_loop.py --avoid-revisits); default: the
    closed loop's default. It changes only the greedy planners' records (their planner settings)"""
    revisit_release: float | None = None
    """--run: with avoid_revisits, the greedy planners' memory is set aside within this many edge lengths of
    the goal in every job (eval/closed_loop.py --revisit-release); default: the closed loop's default"""
    cleanup: bool = False
    """--run: after each default job, evaluate its methods again after the graph clean-up (eval/cleanup.py:
    each method practises on the clean-up episodes and the edges it got stuck on are removed; the trained
    models are reused) on --cleanup-servos; rows labelled `cleanup`"""
    cleanup_servos: tuple[str, ...] = ("learned",)
    """--run: servos of the clean-up rows (those of --servos only)"""
    cleanup_failures: int = 2
    """--run: the clean-up's failures per removed edge (`--cleanup-failures` of eval/closed_loop.py)"""
    ablations: bool = True
    """--run: also the ablation runs (reward gt/local_metric, soft value iteration, latent dim 2/8/16)"""
    ablation_tasks: tuple[str, ...] = ("pointmass-cmaze",)
    """--run: tasks of the ablation rows"""
    ablation_tags: tuple[str, ...] = tuple(ABLATIONS)
    """--run: which ablation rows (rgt, rlocal_metric: the reward; soft: soft value iteration; d2, d8, d16: the
    latent dim). Each trains φ anew into main-n<frames>-s<seed>-<tag>, on the local metric and graph of the
    default run of its (task, seed) when that run has them (only value iteration differs)"""
    ablation_methods: tuple[str, ...] = ("plan2vec/greedy", "plan2vec/interp")
    """--run: methods of the ablation rows"""
    ablation_servos: tuple[str, ...] = ("learned",)
    """--run: servos of the ablation rows"""
    train_args: str = ""
    """--run: extra arguments for every `python -m plan2vec.train`, one string"""
    progress: bool = True
    """progress bars"""
    backend: Literal["local", "ray"] = "local"
    """--run: 'local' runs the jobs here one after another; 'ray' runs them as Ray tasks on a cluster
    (needs the `ray` extra; docs/RAY.md): data sets first, then the (task, seed) jobs in parallel,
    each ablation job after the job that makes its inverse model"""
    address: str | None = None
    """--run --backend ray: address of a running cluster; default: join the local one or start one"""
    job_cpus: int = 1
    """--run --backend ray: CPUs per job (its torch threads, also for training what is missing)"""
    threads: int | None = None
    """--run --backend local: torch threads of every job and of the trainings it starts (default: the
    closed loop's own, 2 for training); 1 when other jobs share the machine, or they thrash"""
    eval_workers: int = 0
    """--run --backend local: processes that evaluate a job's (method, servo) pairs side by side
    (eval/closed_loop.py --eval-workers; 0: the CPU cores); recorded in run_timings.json"""
    root: Path = ROOT
    """--run: folder that holds data/ and runs/ (with --backend ray, it and --results must be on
    storage every node mounts)"""


# ---------------------------------------------------------------------------------------------
class NoRecords(SystemExit):
    """No result records were found: nothing to build (the existing tables are left untouched)."""


def _comparison_tables(comps: list[dict], level: str = "###") -> list[str]:
    lines = []
    for task in sorted({c["task"] for c in comps}, key=task_sort_key):  # mazes first
        lines += [f"{level} {task}", "", "| row | vs | success Δ | SPL Δ | verdict | seeds | frames |",
                  "|---|---|---|---|---|---|---|"]
        for c in comps:
            if c["task"] == task:
                f = lambda v: f"{v['mean']:+.0f} [{v['lo']:+.0f}, {v['hi']:+.0f}]"
                lines.append(f"| {c['a']} | {c['b']} | {f(c['success'])} | {f(c['spl'])} | {c['verdict']} | "
                             f"{','.join(map(str, c['seeds']))} | {c['data_frames']} |")
        lines.append("")
    return lines


def comparisons_markdown(comps: list[dict], meta: dict, descent: list[dict] | None = None) -> str:
    """comparisons.md: plan2vec/greedy against each baseline per task; then, where `descent` has rows (the
    rope's tiers), each planner against greedy descent of an image similarity."""
    lines = [f"<!-- generated by `python eval/leaderboard.py` from {meta['results']} -->", "",
             f"{COMPARE} minus each other method, learned servo, test episodes, in points: mean [95 % bootstrap "
             "CI of the paired difference: seeds resampled, then episode ids jointly]; paired on the seeds both "
             "rows have. 'ahead'/'behind': the success interval excludes 0; 'tie': the same outcome on every "
             "episode of every seed.", ""]
    lines += _comparison_tables(comps)
    if descent:
        lines += ["## The rope: planning against greedy descent of an image similarity", "",
                  "Does graph planning (plan2vec/greedy, dijkstra) or a temporal distance (hilp, qrl, crl) beat "
                  "moving toward the most similar-looking frame (vae/greedy, local-metric/greedy)? The row minus "
                  "the descent method, paired as above (docs/ROPE.md, \"The far-goal tier\").", ""]
        lines += _comparison_tables(descent)
    return "\n".join(lines)


def markdown(rows: list[dict], meta: dict) -> str:
    lines = [f"<!-- generated by `python eval/leaderboard.py` from {meta['results']} -->", ""]
    lines.append("Success and SPL in %, mean [95% bootstrap CI: seeds resampled, then episodes jointly across seeds]; "
                 "steps = mean decision steps of successful episodes; plan ms = median planning time per decision, "
                 "plan ms/ep = mean planning time per episode; train s = mean training wall time of the "
                 "representation per seed; code = evaluation commit(s). Servo 'learned (pairs k ≤ K)': an inverse "
                 "model trained on frame pairs up to K steps apart, other than the task's current default "
                 "(docs/EVAL.md, 'Inverse model'): such a row is due for a re-run with the current servo.")
    for task in sorted({r["task"] for r in rows}, key=task_sort_key):  # mazes first
        for ep_set in ("test", "dev"):
            for part, sel in (("", lambda r: r["ablation"] == "default"), (" — ablations", lambda r: r["ablation"] != "default")):
                rs = [r for r in rows if r["task"] == task and r["episode_set"] == ep_set and sel(r)]
                if not rs:
                    continue
                imp = has_improvement(task)
                lines += ["", f"### {task}{'' if ep_set == 'test' else ' (dev episodes)'}{part}", ""]
                head = ["method", "servo"] + (["ablation"] if part else []) + ["success %", "SPL %", "steps",
                        "final dist"] + (["improvement %"] if imp else []) + ["plan ms", "plan ms/ep", "train s",
                                                                             "seeds", "frames", "code"]
                lines.append("| " + " | ".join(head) + " |")
                lines.append("|" + "---|" * len(head))
                names = labels(rs)
                for i, r in enumerate(rs):
                    cells = [names[i], servo_cell(r)] + ([r["ablation"]] if part else []) + [
                        fmt_ci(r["success"], pct=True), fmt_ci(r["spl"], pct=True),
                        fmt_plain(r["steps_success"]["mean"], 1), fmt_plain(r["final_distance"]["mean"], 3)]
                    if imp:
                        cells.append(fmt_ci(r["improvement"], pct=True))
                    cells += [fmt_plain(r["plan_ms_median_per_decision"], 3),
                              fmt_plain(r["plan_ms_episode"]["mean"], 1), fmt_plain(r["train_seconds_mean"], 0),
                              ",".join(map(str, r["seeds"])), ",".join(map(str, r["data_frames"])),
                              ",".join(r["code_version"])]
                    lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


CSV_FIELDS = ["task", "method", "representation", "planner", "servo", "ablation", "episode_set",
              "representation_config_hash", "protocol_hash", "agent_key", "n_seeds", "seeds", "data_frames", "n_nodes",
              "code_version", "code_train", "episodes_version", "graph"] + \
             [f"{m}_{s}" for m in ROW_METRICS for s in ("mean", "lo", "hi")] + \
             ["plan_ms_median_per_decision", "train_seconds_mean"]


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        d = {k: (" ".join(map(str, r[k])) if isinstance(r.get(k), list) else r.get(k)) for k in CSV_FIELDS if k in r}
        for m in ROW_METRICS:
            for s in ("mean", "lo", "hi"):
                d[f"{m}_{s}"] = f"{r[m][s]:.6g}"
        d["plan_ms_median_per_decision"] = f"{r['plan_ms_median_per_decision']:.6g}"
        d["train_seconds_mean"] = f"{r['train_seconds_mean']:.6g}"
        w.writerow(d)
    return buf.getvalue()


def plot_methods(rows: list[dict]) -> list[str]:
    """The methods the success plot draws: every method of a default row, none dropped."""
    return sorted({r["method"] for r in rows if r["ablation"] == "default" and r["episode_set"] == "test"},
                  key=method_sort_key)


def plots(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    main = [r for r in rows if r["ablation"] == "default" and r["episode_set"] == "test"]
    if not main:
        return []
    written = []
    tasks = sorted({r["task"] for r in main}, key=task_sort_key)
    servos = sorted({r["servo"] for r in main})
    fig, axes = plt.subplots(len(servos), 1, figsize=(max(6, 1.6 * len(tasks) * 2), 2.8 * len(servos)), squeeze=False)
    methods = plot_methods(rows)
    palette = list(plt.cm.tab10.colors) + list(plt.cm.Dark2.colors) + list(plt.cm.Set1.colors)
    colours = {m: palette[i % len(palette)] for i, m in enumerate(methods)}
    for ax, servo in zip(axes[:, 0], servos):
        width = 0.8 / len(methods)
        for j, m in enumerate(methods):
            xs, ys, err = [], [], [[], []]
            for i, t in enumerate(tasks):
                r = next((r for r in main if r["task"] == t and r["method"] == m and r["servo"] == servo), None)
                if r is None:
                    continue
                s = r["success"]
                xs.append(i + (j - len(methods) / 2 + 0.5) * width)
                ys.append(100 * s["mean"])
                err[0].append(100 * (s["mean"] - s["lo"])); err[1].append(100 * (s["hi"] - s["mean"]))
            if xs:
                ax.bar(xs, ys, width, yerr=err, capsize=2, label=m, color=colours[m])
        ax.set_xticks(range(len(tasks)), tasks, fontsize=8)
        ax.set_ylabel("success %")
        ax.set_ylim(0, 105)
        ax.set_title(f"{servo} servo (95% bootstrap CI over seeds × episodes)", fontsize=9)
    h, l = axes[0, 0].get_legend_handles_labels()
    for ax in axes[1:, 0]:  # every method that appears under any servo, once, above the bars
        for hh, ll in zip(*ax.get_legend_handles_labels()):
            if ll not in l:
                h.append(hh); l.append(ll)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.legend(h, l, fontsize=8, ncol=len(l), loc="upper center", frameon=False)
    written.append(_save(fig, out / "success.png"))
    plt.close(fig)

    fig, axes = plt.subplots(1, len(tasks), figsize=(3.3 * len(tasks), 3.0), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        for r in (r for r in main if r["task"] == t):
            x = r["plan_ms_median_per_decision"]
            if not np.isfinite(x):
                continue
            s = r["success"]
            mk = "o" if r["servo"] == "learned" else "s"
            ax.errorbar([max(x, 1e-3)], [100 * s["mean"]], yerr=[[100 * (s["mean"] - s["lo"])], [100 * (s["hi"] - s["mean"])]],
                        fmt=mk, color=colours.get(r["method"], "k"), capsize=2, ms=5,
                        label=f"{r['method']} ({r['servo']})")
        ax.set_xscale("log")
        ax.set(xlabel="planning ms per decision (median)", ylabel="success %", title=t, ylim=(0, 105))
        ax.title.set_fontsize(9)
    h, l = axes[0, 0].get_legend_handles_labels()
    if h:
        axes[0, -1].legend(h, l, fontsize=6, loc="lower right")
    fig.tight_layout()
    written.append(_save(fig, out / "success_vs_time.png"))
    plt.close(fig)
    for path in (plot_success_vs_frames(main, out / "success_vs_frames.png", colours),
                 ogbench_tasks.plot(rows, out / "success_by_ogbench_task.png", _save)):
        if path is not None:
            written.append(path)
    return written


def frames_series(rows: list[dict], servo: str = "learned") -> dict[str, dict[str, list[tuple[int, dict]]]]:
    """Per task with default test rows at two or more data-set sizes: per method, (frames, success) in
    frames order, from the rows of one data-set size each (the rows that pool seeds of several sizes are
    left out)."""
    out: dict[str, dict[str, list[tuple[int, dict]]]] = {}
    for r in rows:
        if r["ablation"] != "default" or r["episode_set"] != "test" or r["servo"] != servo:
            continue
        if len(r["data_frames"]) != 1:
            continue
        out.setdefault(r["task"], {}).setdefault(r["method"], []).append((r["data_frames"][0], r["success"]))
    keep = {}
    for task, by in out.items():
        if len({f for pts in by.values() for f, _ in pts}) >= 2:
            keep[task] = {m: sorted(pts, key=lambda fs: fs[0]) for m, pts in by.items()}
    return keep


def plot_success_vs_frames(main: list[dict], path: Path, colours: dict) -> Path | None:
    """leaderboard/success_vs_frames.png: success (learned servo, test episodes, default rows, 95 %
    intervals) against the data-set size, one panel per task measured at two or more sizes."""
    import matplotlib.pyplot as plt

    series = frames_series(main)
    if not series:
        Path(path).unlink(missing_ok=True)  # no task at two sizes any more: no figure left from an earlier build
        return None
    tasks = sorted(series, key=task_sort_key)
    fig, axes = plt.subplots(1, len(tasks), figsize=(6.2 * len(tasks), 3.4), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        sizes = sorted({f for pts in series[t].values() for f, _ in pts})
        for m in sorted(series[t], key=method_sort_key):
            pts = series[t][m]
            xs = [f for f, _ in pts]
            ys = [100 * s["mean"] for _, s in pts]
            err = [[100 * (s["mean"] - s["lo"]) for _, s in pts], [100 * (s["hi"] - s["mean"]) for _, s in pts]]
            ax.errorbar(xs, ys, yerr=err, fmt="o-", ms=4, capsize=2, color=colours.get(m, "k"), label=m)
        ax.set_xscale("log")
        ax.set_xticks(sizes, [summary.frames_label(f) for f in sizes])
        ax.minorticks_off()
        ax.set(xlabel="frames in the data set", ylabel="success % (learned servo, test)", title=t, ylim=(-3, 103))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return atomic_write_bytes(path, buf.getvalue())


def _display_path(p: Path) -> str:
    """`p` relative to the repository when inside it (the tables must not depend on where it is cloned)."""
    try:
        return str(Path(p).resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def build(results: Path, out: Path, n_boot: int = 2000, boot_seed: int = 0) -> list[dict]:
    """Aggregate `results` and write the markdown, CSV, JSON and plots into `out`."""
    by_key = load_results(results)  # read once: the rows and both sets of comparisons pair the same records
    rows = aggregate(results, n_boot, boot_seed, by_key=by_key)
    if not rows:
        raise NoRecords(f"error: no result records under {results}; nothing was written (the tables in {out} are "
                        "left as they are)")
    meta = {"results": _display_path(results), "n_boot": n_boot, "boot_seed": boot_seed,
            "interval": "95% percentile bootstrap; seeds resampled, then episode indices jointly across seeds"}
    out = Path(out)
    atomic_write_text(out / "leaderboard.md", markdown(rows, meta))
    atomic_write_text(out / "leaderboard.csv", to_csv(rows))
    comps = comparisons(results, n_boot, boot_seed, by_key=by_key)
    descent = comparisons(results, n_boot, boot_seed, pairs=PLANNERS_VS_DESCENT, tier="rope", by_key=by_key)
    js = {"meta": meta, "rows": rows, "comparisons": comps}
    if descent:
        js["planners_vs_descent"] = descent
    committed = Path(results).resolve() == RECORDS.resolve()  # else a results root: its run folders are read too
    js["graph_runs"] = graph_runs.table_rows(by_key, rows, graph_runs.load(results), runs_on_disk=not committed)
    atomic_write_json(out / "leaderboard.json", js)
    atomic_write_text(out / "comparisons.md", comparisons_markdown(comps, meta, descent))
    atomic_write_text(out / "summary.md", summary.markdown(rows, comps, meta))
    atomic_write_text(out / "ogbench_tasks.md", ogbench_tasks.markdown(rows, meta))
    plots(rows, out)
    return rows


def readme_block(out: Path) -> str:
    """README.md's generated block from the leaderboard folder `out` (its leaderboard.json)."""
    js = json.loads((Path(out) / "leaderboard.json").read_text())
    return summary.readme_block(js["rows"], js["comparisons"])


def graph_runs_block(out: Path) -> str:
    """docs/PLAN2VEC_FIGURES.md's generated block (φ's graph-planning score beside the closed loop, default and
    ablation rows) from the leaderboard folder `out` (its leaderboard.json)."""
    js = json.loads((Path(out) / "leaderboard.json").read_text())
    return graph_runs.block(js.get("graph_runs") or [])


def field_block(out: Path) -> str:
    """docs/POINTMAZE.md's generated block (OGBench's published rates beside ours) from the leaderboard folder
    `out` (its leaderboard.json)."""
    js = json.loads((Path(out) / "leaderboard.json").read_text())
    return field.block(js["rows"], js["comparisons"], field.load_published())


# ---------------------------------------------------------------------------------------------
def _last_line(e: BaseException) -> str:
    """The last line of an exception's message (a Ray error carries the whole remote traceback)."""
    lines = str(e).strip().splitlines()
    return lines[-1] if lines else type(e).__name__


class GridFailed(SystemExit):
    """Some jobs of a --run failed (the others ran); carries the timings of those that finished."""

    def __init__(self, message: str, timings: dict):
        super().__init__(message)
        self.timings = timings


SHARED_STAGES = ("local_metric.pt", "local_metric.json", "graph.npz")  # what an ablation run takes from the default run


def _shares(tag: str, cl) -> Path | None:
    """The default run whose local metric and graph the job's run takes (an ablation job: its run differs
    only in value iteration, ABLATIONS), else None."""
    return Path(cl.inverse_model).parent if tag in ABLATIONS and cl.inverse_model is not None else None


def _stage_settings(config: dict) -> dict:
    """What the shared stages depend on in a plan2vec.train config (its JSON form): the local metric's and
    the graph's settings, the observations and the seed, without how they run (threads, device, progress)."""
    def strip(d):
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items()
                if k not in ("threads", "device", "progress")}
    return strip({k: config.get(k) for k in ("local_metric", "graph", "obs", "seed")})


def share_graph_run(main: Path, run: Path, config: dict) -> bool:
    """Give `run` the local metric and graph of the finished run `main` (hard links, else copies, each
    through a temporary name), so that its training skips those stages (plan2vec.train reuses a stage whose
    file is in the run). `config`: the run's plan2vec.train config (JSON form); it must ask for the same
    local metric and graph as main's config.json, from the same data set, so the files are what it would
    train itself. Nothing is done when `main` is unfinished or was trained otherwise, or `run` already has
    any of them; True when shared."""
    import os
    import shutil
    main, run = Path(main), Path(run)
    if (not (main / "summary.json").is_file() or not all((main / f).is_file() for f in SHARED_STAGES)
            or any((run / f).exists() for f in SHARED_STAGES) or (run / "checkpoint.pt").exists()):
        return False
    try:
        made = json.loads((main / "config.json").read_text())
    except (OSError, ValueError):
        return False
    if (_stage_settings(made.get("config") or {}) != _stage_settings(config)
            or Path(made.get("data", "")).resolve() != Path(config.get("data", "")).resolve()):
        print(f"[leaderboard] {run.name}: {main.name} was trained with other local-metric or graph settings "
              "or data; it trains its own", flush=True)
        return False
    run.mkdir(parents=True, exist_ok=True)
    for f in SHARED_STAGES:
        tmp = run / f".{f}.tmp-{os.getpid()}"
        try:
            os.link(main / f, tmp)
        except OSError:
            shutil.copy2(main / f, tmp)
        os.replace(tmp, run / f)
    print(f"[leaderboard] {run.name}: local metric and graph of {main.name}", flush=True)
    return True


def _run_job(cl, threads: int | None = None, after=None, share: Path | None = None, on_stage=None) -> dict:
    """prepare + evaluate one closed-loop job; returns its seconds per stage. As a Ray task: `threads`
    = its CPUs (torch threads, and those of a training it starts); `after` is the result of the job it
    waited for (Ray passes it once that job is done) and is not used. `share`: the default run whose local
    metric and graph the job's run takes (share_graph_run). `on_stage`: see eval.closed_loop.prepare."""
    import dataclasses

    from eval.closed_loop import prepare
    from eval.evaluation import evaluate

    t0 = time.time()
    if share is not None:
        from eval.closed_loop import default_data, train_config
        tc = train_config(cl, default_data(cl), Path(cl.run))
        share_graph_run(share, cl.run, json.loads(to_json(dataclasses.asdict(tc))))
    if threads is not None:
        import os

        import torch
        torch.set_num_threads(threads)
        os.environ["OMP_NUM_THREADS"] = str(threads)  # for the trainings it starts as subprocesses
        cl = dataclasses.replace(cl, threads=threads, eval_workers=cl.eval_workers or threads)  # the CPUs it holds
    try:
        data, run, inv, secs = prepare(cl, on_stage)
        done = evaluate(cl, data, run, inv)
        secs["evaluated"] = sum(not d.get("reused") for d in done)  # results evaluated now (not reused)
    except SystemExit as e:  # closed_loop's error exit would end a Ray worker: report it instead
        if threads is None:
            raise
        raise RuntimeError(str(e)) from None
    secs["total"] = round(time.time() - t0, 1)
    return secs


def _waits_for(jobs: list[tuple]) -> list[int | None]:
    """Per job of run_grid's list, the index of the job it must wait for under --backend ray: an
    ablation job shares the inverse model of main-n<frames>-s<seed>, made by the default job of its
    (task, seed), or by the first ablation job of that (task, seed) when the grid has no default job."""
    first, out = {}, []
    for k, (task, seed, *_) in enumerate(jobs):
        out.append(first.get((task, seed)))
        first.setdefault((task, seed), k)
    return out


def _run_grid_ray(cfg: LeaderboardConfig, jobs: list[tuple]) -> dict:
    import dataclasses

    from sim.optional import MissingExtraError, require
    try:
        ray = require("ray", "ray", "eval/leaderboard.py --backend ray")
    except MissingExtraError as e:
        raise SystemExit(f"error: {e}")
    import eval.leaderboard as lb  # by reference for the workers (this file may run as __main__)
    import sim
    from collect.core import CollectConfig, collect
    from eval import episodes as E

    started = not ray.is_initialized()
    if started:
        ray.init(address=cfg.address, log_to_driver=True)
    try:
        # phase 1: each (task, seed)'s data set (shared by its ablations), its shards as Ray tasks,
        # and the task's episode file, so that no two jobs make either
        from eval.closed_loop import data_seed
        for (task, data), cl in {(j[0], str(j[3].data)): j[3] for j in jobs}.items():
            meta = Path(cl.data) / "meta.json"
            if not meta.exists() or not json.loads(meta.read_text()).get("complete"):
                print(f"[leaderboard] collecting {cl.frames} frames of {sim.data_task(task)} into {cl.data} on Ray",
                      flush=True)
                collect(CollectConfig(task=sim.data_task(task), n=cl.frames, out=cl.data, seed=data_seed(cl), backend="ray"),
                        out=cl.data, progress=cfg.progress)
            E.load_or_create(task, progress=cfg.progress)
        # phases 2 and 3: every job a task; an ablation job starts once the job it waits for is done
        job = ray.remote(num_cpus=cfg.job_cpus, max_retries=2)(lb._run_job)
        refs = []
        for (task, seed, tag, cl), w in zip(jobs, _waits_for(jobs)):
            cl = dataclasses.replace(cl, results=Path(cl.results).resolve(), progress=False)
            refs.append(job.remote(cl, cfg.job_cpus, None if w is None else refs[w], _shares(tag, cl)))
        label = {r: f"{t}/seed{s}{'-' + g if g else ''}" for r, (t, s, g, _) in zip(refs, jobs)}
        timings, failed, pending = {}, [], list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                timings[label[done[0]]] = secs = ray.get(done[0])
                print(f"[leaderboard] {label[done[0]]}: {secs}", flush=True)
            except Exception as e:  # the others go on; a job that waited for this one fails too
                failed.append(f"{label[done[0]]}: {_last_line(e)}")
                print(f"[leaderboard] {label[done[0]]} FAILED: {e}", flush=True)
        if failed:
            raise GridFailed(f"error: {len(failed)} of {len(refs)} jobs failed:\n  " + "\n  ".join(failed),
                             {label[r]: timings[label[r]] for r in refs if label[r] in timings})
        return {label[r]: timings[label[r]] for r in refs}
    finally:
        if started:
            ray.shutdown()


def run_results(cfg: LeaderboardConfig) -> Path:
    """Where --run writes: --results when it names a results root, else --run-results (the committed
    records are only ever written by commit_records)."""
    return Path(cfg.run_results) if Path(cfg.results).resolve() == RECORDS.resolve() else Path(cfg.results)


def applies(method: str, task: str) -> bool:
    """Whether the grid runs `method` on `task`: gt-greedy reads the agent's position, which only a task
    with `position_dims` has (not the rope)."""
    import sim
    return not (method == "gt-greedy" and not sim.traits(task).position_dims)


def run_grid(cfg: LeaderboardConfig, progress=None) -> dict:
    """Run every (task, seed) of the grid through eval/closed_loop.py's Python API; returns timings.
    --backend ray runs the jobs as Ray tasks (`_run_grid_ray`); the result files are the same.
    `progress(timings, label, stages)` (local backend): called before each job and after each of its
    stages with the jobs finished so far (main: `save_partial`)."""
    jobs = grid_jobs(cfg)
    if cfg.backend == "ray":
        return _run_grid_ray(cfg, jobs)
    timings, failed = {}, []
    for task, seed, tag, cl in jobs:  # a failed job does not stop the others (as under Ray)
        label = f"{task}/seed{seed}{'-' + tag if tag else ''}"
        stage = {}
        if progress is not None:  # the finished jobs and this job's finished stages, after each stage
            stage = {"on_stage": functools.partial(progress, timings, label)}
            stage["on_stage"]({})
        try:
            secs = _run_job(cl, cfg.threads, share=_shares(tag, cl), **stage)
        except (SystemExit, Exception) as e:
            failed.append(f"{label}: {_last_line(e)}")
            print(f"[leaderboard] {label} FAILED: {e}", flush=True)
            continue
        timings[label] = secs
        print(f"[leaderboard] {task} seed {seed} {tag or 'default'}: {secs}", flush=True)
    if failed:
        raise GridFailed(f"error: {len(failed)} of {len(jobs)} jobs failed:\n  " + "\n  ".join(failed), timings)
    return timings


def grid_jobs(cfg: LeaderboardConfig) -> list[tuple]:
    """The grid's jobs in run order: (task, seed, tag, closed-loop config), tag '' for a default job, a
    pass (escape-off, clean-up) after it, the ablation jobs last."""
    import sim
    from eval.closed_loop import ClosedLoopConfig, task_frames

    root = Path(cfg.root).resolve()
    jobs = []  # (task, seed, ablation tag, closed-loop config)
    specs = []  # (task, seed, tag, methods, servos, extra train args, closed-loop overrides)
    for task in cfg.tasks if cfg.main else ():
        for seed in cfg.seeds:
            specs.append((task, seed, "", cfg.methods, cfg.servos, (), {}))
            # the passes after it use the same run and models, on the servos the grid runs
            off = tuple(v for v in cfg.escape_off_servos if v in cfg.servos)
            if cfg.escape_off and off:  # the plain protocol
                specs.append((task, seed, ESCAPE_OFF, cfg.methods, off, (), {"escape": False}))
            clean = tuple(v for v in cfg.cleanup_servos if v in cfg.servos)
            if cfg.cleanup and clean:  # each method on its cleaned graph
                specs.append((task, seed, CLEANUP, cfg.methods, clean, (),
                              {"cleanup": True, "cleanup_failures": cfg.cleanup_failures}))
    if cfg.ablations:
        unknown = [t for t in cfg.ablation_tags if t not in ABLATIONS]
        if unknown:
            raise SystemExit(f"error: --ablation-tags {' '.join(unknown)}: unknown (known: {', '.join(ABLATIONS)})")
        for task in cfg.ablation_tasks:
            for tag, args in ((t, ABLATIONS[t]) for t in cfg.ablation_tags):
                for seed in cfg.seeds:
                    specs.append((task, seed, tag, cfg.ablation_methods, cfg.ablation_servos, args, {}))
    skipped = set()
    for task, seed, tag, methods, servos, args, overrides in specs:
        frames = task_frames(task, cfg.frames)
        keep = tuple(m for m in methods if applies(m, task))
        for m in sorted(set(methods) - set(keep)):
            if (task, m) not in skipped:
                skipped.add((task, m))
                print(f"[leaderboard] {task}: {m} needs the agent's position, which this task has not; skipped")
        if not keep:
            continue
        own_run = tag and tag not in (ESCAPE_OFF, CLEANUP)  # an ablation trains its own run
        learn = sim.data_task(task)  # rope-far learns from the rope's data sets: it shares their runs
        runs = root / "runs" / learn / (f"main-n{frames}-s{seed}" + (f"-{tag}" if own_run else ""))
        cl = ClosedLoopConfig(task=task, frames=frames, seed=seed, run=runs, methods=keep,
                              data=root / "data" / f"{learn}-n{frames}-s{seed}", collect_missing=True,
                              servos=tuple(servos), references=("oracle--oracle",) if not tag else (),
                              episodes=cfg.episodes, results=run_results(cfg), gifs=0 if tag else 2,
                              **{k: getattr(cfg, k) for k in ("avoid_revisits", "revisit_release")
                                 if getattr(cfg, k) is not None},
                              **overrides,
                              train_args=" ".join([cfg.train_args, *args]).strip(),
                              # an ablation's run is its own; its servo is the default run's. A default job
                              # names none: the closed loop takes its run's own and trains it again when stale
                              inverse_model=(root / "runs" / learn / f"main-n{frames}-s{seed}" / "inverse_model.pt"
                                             if own_run else None),
                              eval_workers=cfg.eval_workers, progress=cfg.progress)
        jobs.append((task, seed, tag, cl))
    if not jobs:
        raise SystemExit("error: --run has no jobs (--no-main without ablations, or no tasks or seeds)")
    return jobs


PARTIAL_TIMINGS = "run_timings.partial.json"  # beside run_timings.json while a local --run is under way


def _timing_run(timings: dict, seconds: float, cfg: LeaderboardConfig) -> dict:
    import os

    from eval.evaluation import EVAL_COST_VERSION
    return {"total_s": round(seconds, 1), "jobs": timings, "config": asdict(cfg), "cpu_count": os.cpu_count(),
            "eval_cost_version": EVAL_COST_VERSION,
            "eval_processes": (cfg.eval_workers or os.cpu_count() or 1) if cfg.backend == "local" else cfg.job_cpus,
            "code_version": code_version(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}


def save_partial(cfg: LeaderboardConfig, t_run: float, timings: dict, label: str, stages: dict) -> None:
    """While a local --run goes on, after each stage: the jobs finished so far and the stages the current
    job `label` has finished, as an interrupted run in `cfg.out/run_timings.partial.json`. A grid killed
    midway (a session's end) so keeps them; the next --run folds them into run_timings.json
    (`fold_partial`). The current job's evaluation counts as none (`evaluated` 0): results it finished
    are reused by the next run, and their evaluation time is not kept."""
    cur = {**stages, "evaluated": 0, "total": round(sum(stages.values()), 1)}
    run = _timing_run({**timings, label: cur}, time.time() - t_run, cfg)
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(cfg.out) / PARTIAL_TIMINGS, {**run, "interrupted": label, "started": round(t_run, 3)})


def fold_partial(out: Path) -> bool:
    """Fold a `run_timings.partial.json` left by a killed --run into `out/run_timings.json` as one run
    marked `interrupted` (the job it was in); returns whether there was one. An unreadable one is an
    error naming it. A run whose start time (`started`) run_timings.json already holds is not added again:
    a kill between the append and the removal of the partial file folds it once."""
    part = Path(out) / PARTIAL_TIMINGS
    if not part.exists():
        return False
    try:
        run = json.loads(part.read_text())
        if not isinstance(run.get("jobs"), dict):
            raise ValueError("no 'jobs'")
    except (OSError, ValueError, AttributeError) as e:
        raise SystemExit(f"error: {part}: not a readable partial timing file ({e}); move it away to go on")
    _append_run(Path(out) / "run_timings.json", run)
    part.unlink()
    return True


def record_timings(path: Path, timings: dict, seconds: float, cfg: LeaderboardConfig) -> dict:
    """Add one `--run` to `path`: the grid is often run in parts (tasks, then ablations), so the file
    keeps every run (`runs`: its seconds, jobs, config, CPU count, code version), `jobs` = the latest
    timing of each job over all runs, and `total_s` = the sum of the runs' wall times. The run's partial
    file (save_partial) is removed once its timings are in."""
    out = _append_run(path, _timing_run(timings, seconds, cfg))
    (Path(path).parent / PARTIAL_TIMINGS).unlink(missing_ok=True)
    return out


def _append_run(path: Path, run: dict) -> dict:
    runs = []
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise SystemExit(f"error: {path}: not a readable timing file ({e}); move it away to start a new one")
        runs = old.get("runs") or [{k: old[k] for k in ("total_s", "jobs", "config", "cpu_count", "code_version")
                                    if k in old}]
    if not (run.get("interrupted") and run.get("started") is not None
            and any(r.get("interrupted") and r.get("started") == run["started"] for r in runs)):
        runs.append(run)  # an interrupted run already folded (a kill before its partial file went) is not added again
    jobs = {}
    for r in runs:
        jobs.update(r.get("jobs", {}))
    out = {"total_s": round(sum(r.get("total_s", 0.0) for r in runs), 1), "jobs": jobs,
           "config": run["config"], "runs": runs}
    atomic_write_json(path, out)
    return out


def _graph_hash(rec: dict) -> str | None:
    return ((rec.get("identity") or {}).get("graph") or {}).get("files_hash")


from eval.representations import _GRAPH_RUN_FILES  # noqa: E402

GRAPH_RUN_REPS = tuple(_GRAPH_RUN_FILES)  # representations a graph run trains (their config hash is the run's)


def _run_row_key(rec: dict) -> tuple:
    """A graph-run record's row and seed without the run's settings (config hash, protocol hash)."""
    k = row_key(rec)
    return (k[0], k[1], k[2], k[3], k[5], k[7], k[8], k[9], k[10], int(rec["seed"]))


def _earlier_run_key(rec: dict) -> tuple | None:
    """For a record of a graph run's representation (GRAPH_RUN_REPS), the `_run_row_key` that a re-run of its row
    and seed under today's defaults has (a φ row of the earlier default, 'd8…', loses its 'd8'); None for
    any other record."""
    from eval.jobs import earlier_phi_labels
    if rec.get("representation") not in GRAPH_RUN_REPS:
        return None
    labels = earlier_phi_labels(rec["method"], rec.get("planner"))
    label = row_ablation(rec)
    k = _run_row_key(rec)
    if labels and (label == labels[0] or label.startswith(labels[0] + "-")):
        k = k[:3] + (label[len(labels[0]) + 1:] or "default",) + k[4:]
    return k


def commit_records(src: Path, dst: Path = RECORDS, allow_dirty: bool = False) -> list[Path]:
    """Copy every result file under `src` (results/<task>/*.jsonl) into `dst` as <task>/<stem>.jsonl.gz
    (deterministic gzip); returns the files written. Records of a dirty tree need allow_dirty. A new
    result of a row and seed that `dst` already holds under another name (the seed evaluated again: a
    retrained graph or servo has another identity hash) replaces it: the older file is removed. So does a
    record of a graph run's representation (plan2vec, local-metric: their config hash is the run's) replace
    the same row and seed made on an earlier graph run, a φ row of the earlier default included
    (eval.jobs.EARLIER_PHI, the rows labelled 'd8'); one on the same graph stays (that graph's ablation row)."""
    written, held, held_phi = [], {}, {}
    for q in sorted(Path(dst).glob("*/*.jsonl.gz")):
        recs = read_jsonl(q)
        if recs and "identity" in recs[0]:
            held[row_key(recs[0]) + (int(recs[0]["seed"]),)] = q
            earlier = _earlier_run_key(recs[0])
            if earlier is not None:
                held_phi.setdefault(earlier, []).append((q, _graph_hash(recs[0])))
    new_keys: dict[tuple, Path] = {}
    committed = []
    for p in sorted(Path(src).glob("*/*.jsonl")):
        recs = read_jsonl(p)
        if not recs or "identity" not in recs[0]:
            continue
        dirty = sorted({str((r.get("code") or {}).get("eval") or r.get("code_version")) for r in recs
                        if str((r.get("code") or {}).get("eval") or r.get("code_version", "")).endswith("-dirty")})
        if dirty and not allow_dirty:
            raise SystemExit(f"error: {p}: made from a working tree with uncommitted changes ({', '.join(dirty)}); "
                             "re-run it from a clean commit, or pass --allow-dirty (its rows then say '-dirty')")
        key = row_key(recs[0]) + (int(recs[0]["seed"]),)
        if key in new_keys:
            raise SystemExit(f"error: {p} and {new_keys[key]} hold the same row and seed ({key[1]}, {key[2]}, "
                             f"seed {key[-1]}); remove the stale one")
        new_keys[key] = p
        target = Path(dst) / p.parent.name / (p.stem + ".jsonl.gz")
        old = held.get(key)
        if old is not None and old != target and old.exists():
            print(f"[leaderboard] {old} is replaced by {target.name} (the same row and seed, evaluated again)")
            old.unlink()
        for q, graph in held_phi.get(_run_row_key(recs[0]), []) if recs[0].get("representation") in GRAPH_RUN_REPS else []:
            if q.exists() and q != target and graph != _graph_hash(recs[0]):  # the same graph: an ablation row stays
                print(f"[leaderboard] {q} (the same row and seed on an earlier graph run) is replaced by "
                      f"{target.name}")
                q.unlink()
        written.append(write_jsonl_gz(target, compact_records(recs)))
        committed.append(recs)
    n = graph_runs.add(dst, committed)
    if n:
        print(f"[leaderboard] {n} graph runs' φ scores -> {Path(dst) / graph_runs.FILE}")
    return written


def main(argv=None) -> list[dict]:
    import tyro

    cfg = tyro.cli(LeaderboardConfig, args=argv)
    if cfg.commit_records is not None:
        files = commit_records(cfg.commit_records, RECORDS, cfg.allow_dirty)
        print(f"{len(files)} result files -> {RECORDS}")
        cfg.results = RECORDS
    if cfg.graph_runs:
        recs = [read_jsonl(q) for q in sorted(RECORDS.glob("*/*.jsonl.gz"))]
        print(f"{graph_runs.add(RECORDS, recs)} graph runs' φ scores added -> {RECORDS / graph_runs.FILE}")
        cfg.results = RECORDS
    if cfg.run:
        to_records = Path(cfg.results).resolve() == RECORDS.resolve()
        if to_records and not cfg.allow_dirty and code_version().endswith("-dirty"):
            raise SystemExit("error: the working tree has uncommitted changes; commit them so every record names "
                             "the code that made it, or pass --allow-dirty (the rows then say '-dirty')")
        if fold_partial(Path(cfg.out)):
            print(f"[leaderboard] {Path(cfg.out) / PARTIAL_TIMINGS}: the timings of an interrupted --run, folded "
                  f"into {Path(cfg.out) / 'run_timings.json'}", flush=True)
        t0 = time.time()
        keep = (lambda: commit_records(run_results(cfg), RECORDS, cfg.allow_dirty)) if to_records else (lambda: None)
        try:
            timings = run_grid(cfg, functools.partial(save_partial, cfg, t0))
        except GridFailed as e:  # keep what finished: its timings, records and tables; then fail
            record_timings(Path(cfg.out) / "run_timings.json", e.timings, time.time() - t0, cfg)
            keep()
            build(cfg.results, cfg.out, cfg.n_boot, cfg.boot_seed)
            raise
        record_timings(Path(cfg.out) / "run_timings.json", timings, time.time() - t0, cfg)
        keep()
    rows = build(cfg.results, cfg.out, cfg.n_boot, cfg.boot_seed)
    if Path(cfg.out).resolve() == (ROOT / "leaderboard").resolve() and (ROOT / "README.md").is_file():
        if summary.write_readme(ROOT / "README.md", readme_block(cfg.out)):  # the committed tables: README's block too
            print("README.md: its leaderboard summary block was rewritten")
        if field.DOC.is_file() and field.write_doc(field.DOC, field_block(cfg.out)):
            print("docs/POINTMAZE.md: its side-by-side block (OGBench's published rates and ours) was rewritten")
        if graph_runs.DOC.is_file() and summary.write_block(graph_runs.DOC, graph_runs_block(cfg.out),
                                                            graph_runs.START, graph_runs.END):
            print("docs/PLAN2VEC_FIGURES.md: its block of φ's graph-planning scores and the ablation rows was rewritten")
    if cfg.html is not None:
        from eval.webpage import build_site
        print(f"web page -> {build_site(cfg.results, cfg.out, cfg.html, rows=rows)}")
    print((Path(cfg.out) / "leaderboard.md").read_text())
    print(f"{len(rows)} rows -> {cfg.out}/leaderboard.{{md,csv,json}}, summary.md, comparisons.md, ogbench_tasks.md, "
          "success.png, success_vs_time.png, success_vs_frames.png, success_by_ogbench_task.png")
    return rows


if __name__ == "__main__":
    try:
        main()
    except NoRecords as e:
        raise SystemExit(str(e))
    except ValueError as e:  # a corrupt or duplicated result file: one line that names it
        raise SystemExit(f"error: {e}")
