"""Success rates of the leaderboard's default rows, and the issue's targets checked against them.

    python bench/success_rates.py                       # reads results/ (written by eval/leaderboard.py --run)
    python bench/success_rates.py --results /tmp/res --servo oracle

Reads the per-episode result files (the same aggregation as eval/leaderboard.py: mean and 95 %
hierarchical bootstrap interval over seeds × episodes) and prints, per task, the success of every
method with the chosen servo, then each target with its measured value and whether it is met:
- pointmass-open ≥ 97 % (plan2vec/greedy), each maze ≥ 90 %;
- plan2vec/greedy not behind the strongest learned baseline (the best of BASELINES on that task: the
  VAE and the graph-free temporal-distance representations) on every task with both rows;
- plan2vec/greedy within 5 points of dijkstra on the same graph;
- rope ≥ 60 % (an aim), with its normalised improvement.
Rows with fewer than 3 seeds are flagged. Nothing is run here: run the grid with the leaderboard.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from eval.leaderboard import aggregate, method_sort_key  # noqa: E402

MAZES = ("pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms")
BASELINES = ("vae/greedy", "crl/greedy", "hilp/greedy", "qrl/greedy")  # learned representations, same planner


@dataclass
class SuccessConfig:
    """Print the default rows' success rates and check the targets."""

    results: Path = Path("results")
    """results root written by eval/closed_loop.py (or eval/leaderboard.py --run)"""
    servo: str = "learned"
    """servo of the rows checked (the targets are for the learned servo)"""
    n_boot: int = 2000
    """bootstrap resamples per interval"""
    min_seeds: int = 3
    """rows with fewer training seeds are flagged"""


def targets(rows: dict[tuple[str, str], dict]) -> list[tuple[str, float | None, bool | None]]:
    """(target, measured value in points, met) for every target whose rows exist."""
    def s(task, method):
        r = rows.get((task, method))
        return None if r is None else 100 * r["success"]["mean"]

    out = []
    for task, need in [("pointmass-open", 97)] + [(m, 90) for m in MAZES] + [("rope", 60)]:
        v = s(task, "plan2vec/greedy")
        out.append((f"{task}: plan2vec/greedy ≥ {need} %", v, None if v is None else v >= need))
    for task in sorted({t for t, _ in rows}):
        have = [(s(task, m), m) for m in BASELINES if s(task, m) is not None]
        a = s(task, "plan2vec/greedy")
        if a is None or not have:
            continue
        b, best = max(have)
        out.append((f"{task}: plan2vec/greedy − strongest baseline ({best}) ≥ 0 points", a - b, a - b >= 0))
    for task in ("pointmass-open",) + MAZES + ("rope",):
        a, b = s(task, "plan2vec/greedy"), s(task, "dijkstra")
        d = None if a is None or b is None else a - b
        out.append((f"{task}: plan2vec/greedy − dijkstra ≥ −5 points", d, None if d is None else d >= -5))
    return out


def _manipulation(task: str) -> bool:
    import sim
    return task in sim.task_ids() and sim.traits(task).family == "manipulation"


def main(argv=None) -> int:
    import tyro

    cfg = tyro.cli(SuccessConfig, args=argv)
    if not Path(cfg.results).is_dir():
        raise SystemExit(f"error: {cfg.results}: no results folder (run eval/leaderboard.py --run first)")
    try:
        rows_all = aggregate(cfg.results, cfg.n_boot)
    except ValueError as e:  # a corrupt or duplicated result file
        raise SystemExit(f"error: {e}")
    allrows = [r for r in rows_all if r["ablation"] == "default" and r["servo"] == cfg.servo]
    if not allrows:
        raise SystemExit(f"error: {cfg.results}: no default-row results with the {cfg.servo} servo")
    rows = {(r["task"], r["method"]): r for r in allrows if r["episode_set"] == "test"}
    print(f"success %, {cfg.servo} servo, mean [95 % CI] (seeds) — {cfg.results}")
    for task in sorted({t for t, _ in rows}):
        cells = []
        for m in sorted({m for t, m in rows if t == task}, key=method_sort_key):
            r = rows.get((task, m))
            if r is None:
                continue
            su = r["success"]
            flag = "" if r["n_seeds"] >= cfg.min_seeds else " !"
            extra = f", impr {100 * r['improvement']['mean']:.0f}" if _manipulation(task) else ""
            cells.append(f"{m} {100 * su['mean']:.0f} [{100 * su['lo']:.0f}, {100 * su['hi']:.0f}]"
                         f" ({r['n_seeds']}{flag}{extra})")
        print(f"  {task}: " + "; ".join(cells))
    print("targets:")
    for name, v, ok in targets(rows):
        state = "no rows" if ok is None else ("met" if ok else "NOT MET")
        print(f"  {name}: {'–' if v is None else f'{v:.1f}'} → {state}")
    print(f"(! = fewer than {cfg.min_seeds} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
