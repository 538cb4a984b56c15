"""Success per OGBench evaluation task, on the mazes (the headline tier).

A maze's test set is OGBench's five evaluation tasks (fixed start and goal cells), each jittered as OGBench
does (`eval.episodes._ogbench_episode`: episode i is task i // OGBENCH_JITTERS + 1, kept in the episode's
`extra.ogbench_task`). One success figure per maze hides where a method stops reaching goals: on the giant
maze φ's greedy walk reaches the goals of some tasks and almost none of another, where a search on the same
graph still reaches half. Per leaderboard row of a maze, each task's success gets the row's interval
(eval.scoring.bootstrap_ci: seeds resampled, then the task's episodes jointly).

Written by eval/leaderboard.py: the rows' `success_by_ogbench_task` field (leaderboard.json), the table
leaderboard/ogbench_tasks.md and the figure leaderboard/success_by_ogbench_task.png, for the summary's
rows (eval.summary.column_rows: the test, learned-servo, default rows). OGBench reports its success rates
per task the same way (its tasks 1-5 of each maze).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from eval.scoring import bootstrap_ci
from eval.tables import method_sort_key, task_sort_key, tier_of

TIER = "mazes"
FIELD = "success_by_ogbench_task"


def applies(task: str) -> bool:
    """The mazes' rows get success per OGBench task (their episodes carry `extra.ogbench_task`)."""
    return tier_of(task) == TIER


@lru_cache(maxsize=None)
def _episode_tasks(task: str, version: int, kind: str, fingerprint: str) -> dict[int, tuple[int, float]] | None:
    """{episode id: (OGBench task, optimal path length)} of the committed episode set the records played;
    None where that set is not in eval/episodes/ with the records' fingerprint or has no OGBench tasks."""
    from eval.episodes import episodes_path, load
    if not episodes_path(task, version, kind=kind).exists():
        return None
    es = load(task, version, kind=kind)  # a malformed committed set is an error that names its file
    if es.fingerprint() != fingerprint:
        return None
    out = {}
    for e in es.episodes:
        k = (e.extra or {}).get("ogbench_task")
        if k is None:
            return None
        out[int(e.id)] = (int(k), float(e.optimal))
    return out


def success_by_task(by_seed: dict[int, list[dict]], n_boot: int = 2000, boot_seed: int = 0) -> dict | None:
    """Success per OGBench task of one row's records: {"tasks": [{"task", "episodes" (played, per seed),
    "optimal_mean" (m), "success": {"mean", "lo", "hi"}}]} in task order; None where the episode set is
    not known (see _episode_tasks)."""
    r0 = next(iter(by_seed.values()))[0]
    if r0.get("episodes_version") is None or not r0.get("episodes_fingerprint"):
        return None
    tasks = _episode_tasks(r0["task"], int(r0["episodes_version"]), r0.get("episode_set", "test"),
                           r0["episodes_fingerprint"])
    if tasks is None:
        return None
    played = {int(r["episode"]) for recs in by_seed.values() for r in recs}
    if not played <= set(tasks):
        return None  # episode ids the set does not hold: not the set the fingerprint names
    out = []
    for k in sorted({tasks[i][0] for i in played}):  # a row run on the first n episodes only: their tasks
        members = {i for i in played if tasks[i][0] == k}
        groups = [{int(r["episode"]): float(r["success"]) for r in by_seed[s] if int(r["episode"]) in members}
                  for s in sorted(by_seed)]
        mean, lo, hi = bootstrap_ci(groups, n_boot=n_boot, seed=boot_seed)
        out.append({"task": k, "episodes": len(members),
                    "optimal_mean": round(float(np.mean([tasks[i][1] for i in members])), 3),
                    "success": {"mean": mean, "lo": lo, "hi": hi}})
    return {"tasks": out}


def _columns(rows: list[dict]) -> dict[tuple, dict[str, dict]]:
    from eval.summary import column_rows
    cols = {k: {m: r for m, r in v.items() if r.get(FIELD)} for k, v in column_rows(rows).items() if applies(k[0])}
    return {k: v for k, v in cols.items() if v}


def _sorted_columns(cols: dict) -> list[tuple]:
    return sorted(cols, key=lambda k: (task_sort_key(k[0]), k[1] or 0))


def _pct(s: dict) -> str:
    return f"{100 * s['mean']:.0f} [{100 * s['lo']:.0f}, {100 * s['hi']:.0f}]"


def _tasks_of(by_method: dict[str, dict]) -> dict[int, dict]:
    """{OGBench task: its entry in the first row that played it} over a column's rows, in task order."""
    out: dict[int, dict] = {}
    for m in sorted(by_method, key=method_sort_key):
        for t in by_method[m][FIELD]["tasks"]:
            out.setdefault(t["task"], t)
    return dict(sorted(out.items()))


def _cell(row: dict, task: int) -> dict | None:
    return next((t["success"] for t in row[FIELD]["tasks"] if t["task"] == task), None)


def markdown(rows: list[dict], meta: dict) -> str:
    """leaderboard/ogbench_tasks.md: per maze column of the summary, success % per OGBench task."""
    from eval.summary import frames_label
    lines = ["<!-- generated by `python eval/leaderboard.py` from leaderboard/records; do not edit -->", "",
             "# Success per OGBench evaluation task (mazes)", "",
             "Success % on the test episodes with the learned servo and the default settings (the summary's rows), "
             "per OGBench evaluation task: each maze's test set is OGBench's five start/goal cell pairs, each "
             "jittered as OGBench does (docs/POINTMAZE.md). Mean [95 % bootstrap interval: seeds resampled, then "
             "the task's episodes jointly]. A column head gives the task, its episodes per seed and their mean "
             f"shortest-path length. Figure: [success_by_ogbench_task.png](success_by_ogbench_task.png). Built by "
             f"`eval/ogbench_tasks.py`; bootstrap {meta.get('n_boot')} replicates, seed {meta.get('boot_seed')}.", ""]
    cols = _columns(rows)
    if not cols:
        return "\n".join(lines + ["No maze row yet.", ""])
    for key in _sorted_columns(cols):
        by_method = cols[key]
        tasks = _tasks_of(by_method)
        heads = [f"task {k} ({t['episodes']}, {t['optimal_mean']:.2f} m)" for k, t in tasks.items()]
        seeds = sorted({s for r in by_method.values() for s in r["seeds"]})
        lines += [f"## {key[0]} · {frames_label(key[1])}", "", f"Seeds {','.join(map(str, seeds))}.", "",
                  "| method | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
        for m in sorted(by_method, key=method_sort_key):
            cells = [_cell(by_method[m], k) for k in tasks]
            lines.append(f"| {m} | " + " | ".join("–" if c is None else _pct(c) for c in cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path, save) -> Path | None:
    """leaderboard/success_by_ogbench_task.png: per maze column a method × task map of success %, each cell
    annotated. None (and no file left from an earlier build) without a maze row."""
    import matplotlib.pyplot as plt

    cols = _columns(rows)
    if not cols:
        Path(path).unlink(missing_ok=True)
        return None
    from eval.summary import frames_label
    keys = _sorted_columns(cols)
    methods = sorted({m for k in keys for m in cols[k]}, key=method_sort_key)  # one row order for every panel
    fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys) + 1.2, 0.32 * len(methods) + 1.4), squeeze=False)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    for j, (ax, key) in enumerate(zip(axes[0], keys)):
        tasks = list(_tasks_of(cols[key]))
        cells = [[_cell(cols[key][m], k) if m in cols[key] else None for k in tasks] for m in methods]
        grid = np.array([[np.nan if c is None else 100 * c["mean"] for c in row] for row in cells])
        ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=100, aspect="auto")
        for (a, b), v in np.ndenumerate(grid):
            ax.text(b, a, "–" if not np.isfinite(v) else f"{v:.0f}", ha="center", va="center", fontsize=6,
                    color="k" if not np.isfinite(v) or v >= 60 else "w")
        ax.set_xticks(range(len(tasks)), [str(t) for t in tasks], fontsize=7)
        ax.set_yticks(range(len(methods)), methods if j == 0 else [""] * len(methods), fontsize=7)
        ax.set_xlabel("OGBench task", fontsize=7)
        ax.set_title(f"{key[0]} · {frames_label(key[1])}", fontsize=8)
    fig.suptitle("success % per OGBench task (learned servo, test)", fontsize=8)
    fig.tight_layout()
    out = save(fig, path)
    plt.close(fig)
    return out
