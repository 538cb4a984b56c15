"""The leaderboard's answer in one place: per tier, a task × method matrix of success, and the paired verdicts.

`python eval/leaderboard.py` writes it as leaderboard/summary.md and into README.md's marked block
(between `<!-- leaderboard-summary:start -->` and `<!-- leaderboard-summary:end -->`); eval/webpage.py
shows the same matrices first. Every cell comes from the aggregated rows (eval.aggregate), so the three
agree by construction; a test rebuilds summary.md and the README block from the committed records.

What a matrix holds: the test episodes, the learned servo (the end-to-end number) and the default settings;
one column per (task, data-set size) in tier order (mazes, rooms, rope); the rows that learn from images
above the line, the yardsticks (oracle planner on the ground-truth graph, greedy on ground-truth positions,
a random walk) below it. Bold: the best row above the line in its column (every row whose rounded mean
equals the best; dijkstra counts: it searches the learned graph).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eval.tables import YARDSTICKS, fmt_ci, method_sort_key, servo_cell, task_sort_key, tier_of

START = "<!-- leaderboard-summary:start -->"
END = "<!-- leaderboard-summary:end -->"
TIER_TITLES = {"mazes": "Mazes (the headline tier)", "rooms": "Rooms (the entry tier)", "rope": "Rope"}
YARDSTICK_NAMES = {"oracle": "oracle (planner on the true state graph)",
                   "gt-greedy": "gt-greedy (privileged: true positions)", "random": "random walk"}
STALE = "†"  # a learned-servo row whose inverse model was trained on pairs other than the task's default
EARLIER = "‡"  # a greedy row of the earlier default walk (memoryless), shown where the current one has not run
EARLIER_LEGEND = "the greedy walk of the earlier default (memoryless), due for a re-run"  # README and page
PHI_EARLIER = "§"  # a φ row of its earlier default (d = 8), shown where the current default's has not run
PHI_EARLIER_LEGEND = "φ of the earlier default d = 8, due for a re-run"


def marks_legend(earlier: bool, phi_earlier: bool = False) -> str:
    """The legend of the marks in README's and POINTMAZE's blocks: `STALE`'s, then `EARLIER`'s and
    `PHI_EARLIER`'s where shown."""
    return (f"{STALE}: its servo is due for a re-run" + (f"; {EARLIER}: {EARLIER_LEGEND}" if earlier else "")
            + (f"; {PHI_EARLIER}: {PHI_EARLIER_LEGEND}" if phi_earlier else ""))


@dataclass
class Cell:
    text: str
    mean: float | None
    bold: bool = False
    stale: bool = False
    earlier: bool = False
    """the row is the greedy planner's earlier default walk (`EARLIER`), the current one has not run here"""
    phi_earlier: bool = False
    """the row is φ of its earlier default (`PHI_EARLIER`: d = 8), the current one has not run here"""


@dataclass
class Column:
    task: str
    frames: int | None
    seeds: list[int]
    """the seeds of the column's rows where they all agree, else the most common"""

    @property
    def head(self) -> str:
        return f"{self.task} · {frames_label(self.frames)}"


@dataclass
class Tier:
    tier: str
    columns: list[Column]
    rows: list[tuple[str, list[Cell | None]]] = field(default_factory=list)
    yardsticks: list[tuple[str, list[Cell | None]]] = field(default_factory=list)
    verdicts: list[tuple[str, list[Cell | None]]] = field(default_factory=list)
    """(baseline, per column: plan2vec/greedy − baseline in success points, with its verdict)"""

    @property
    def title(self) -> str:
        return TIER_TITLES.get(self.tier, self.tier or "Other tasks")


def frames_label(n: int | None) -> str:
    if not n:
        return "?"
    for unit, div in (("M", 1_000_000), ("k", 1000)):
        if n % div == 0 and n >= div:
            return f"{n // div}{unit}"
    return str(n)


def _default_learned(rows: list[dict]) -> list[dict]:
    """The test, learned-servo, default rows; where a method has none in a (task, data-set size), its row of
    an earlier default instead: a greedy planner's earlier walk (the ablation
    `eval.jobs.earlier_default_label`, flagged `_earlier`), φ's earlier settings (`eval.jobs.EARLIER_PHI`,
    'd8', flagged `_phi_earlier`), or both; the fewest earlier settings first. A re-run under the current
    defaults is due there."""
    from eval.jobs import earlier_default_label, earlier_phi_labels

    def col(r):
        return r["task"], (r.get("data_frames") or [None])[0], r["method"]
    test = [r for r in rows if r.get("episode_set", "test") == "test" and r["servo"] == "learned"]
    main = [r for r in test if r.get("ablation", "default") == "default"]
    have = {col(r) for r in main}
    stand_in: dict[tuple, list[tuple[int, dict]]] = {}
    for r in test:
        if col(r) in have:
            continue
        walk = earlier_default_label(r.get("planner"))
        phi = earlier_phi_labels(r["method"], r.get("planner"))
        ab = r.get("ablation")
        flags = ({"_earlier": True} if ab == walk else {"_phi_earlier": True} if phi and ab == phi[0]
                 else {"_earlier": True, "_phi_earlier": True} if len(phi) > 1 and ab == phi[1] else None)
        if flags is not None:
            stand_in.setdefault(col(r), []).append((len(flags), r | flags))
    earlier = [r for c in stand_in.values() for n, r in c if n == min(m for m, _ in c)]
    return main + earlier


def _pick(rs: list[dict]) -> dict:
    """One default row per column, method and servo version: the current servo's where it has run, then
    the one with the most seeds."""
    return max(rs, key=lambda q: (servo_cell(q) == "learned", len(q["seeds"])))


def column_rows(rows: list[dict]) -> dict[tuple, dict[str, dict]]:
    """{(task, data-set size): {method: the row the summary shows}} (the test, learned-servo default rows,
    earlier defaults standing in where marked: _default_learned)."""
    out: dict[tuple, dict[str, list[dict]]] = {}
    for r in _default_learned(rows):
        out.setdefault((r["task"], (r.get("data_frames") or [None])[0]), {}).setdefault(r["method"], []).append(r)
    return {k: {m: _pick(rs) for m, rs in v.items()} for k, v in out.items()}


def tiers(rows: list[dict], comps: list[dict]) -> list[Tier]:
    """The summary's matrices from the leaderboard's aggregated rows and its paired comparisons."""
    main = _default_learned(rows)
    cols_of: dict[tuple, list[dict]] = {}
    for r in main:
        cols_of.setdefault((r["task"], (r.get("data_frames") or [None])[0]), []).append(r)
    keys = sorted(cols_of, key=lambda k: (task_sort_key(k[0]), k[1] or 0))
    out: list[Tier] = []
    for key in keys:
        tier = tier_of(key[0])
        if not out or out[-1].tier != tier:
            out.append(Tier(tier, []))
        seeds = [tuple(r["seeds"]) for r in cols_of[key]]
        out[-1].columns.append(Column(key[0], key[1], list(max(set(seeds), key=seeds.count))))
    for t in out:
        ckeys = [(c.task, c.frames) for c in t.columns]
        methods = sorted({r["method"] for k in ckeys for r in cols_of[k]}, key=method_sort_key)
        grid: dict[str, list[Cell | None]] = {}
        for m in methods:
            cells = []
            for c in t.columns:
                rs = [r for r in cols_of[(c.task, c.frames)] if r["method"] == m]
                if not rs:
                    cells.append(None)
                    continue
                r = _pick(rs)
                mean = r["success"]["mean"]
                text = fmt_ci(r["success"], pct=True)
                if list(r["seeds"]) != c.seeds:
                    text += f" (seed{'s' if len(r['seeds']) > 1 else ''} {','.join(map(str, r['seeds']))})"
                stale = servo_cell(r) != "learned"
                earlier, phi_earlier = bool(r.get("_earlier")), bool(r.get("_phi_earlier"))
                cells.append(Cell(text + (STALE if stale else "") + (PHI_EARLIER if phi_earlier else "")
                                  + (EARLIER if earlier else ""), float(mean) if np.isfinite(mean) else None,
                                  stale=stale, earlier=earlier, phi_earlier=phi_earlier))
            grid[m] = cells
        learned = [m for m in methods if m not in YARDSTICKS]
        for j in range(len(t.columns)):
            vals = [round(100 * grid[m][j].mean) for m in learned if grid[m][j] is not None and grid[m][j].mean is not None]
            for m in learned:
                cell = grid[m][j]
                if vals and cell is not None and cell.mean is not None and round(100 * cell.mean) == max(vals):
                    cell.bold = True
        t.rows = [(m, grid[m]) for m in learned]
        t.yardsticks = [(m, grid[m]) for m in ("oracle", "gt-greedy", "random") if m in grid]
        baselines = sorted({c["b"] for c in comps if (c["task"], c["data_frames"]) in ckeys}, key=method_sort_key)
        for b in baselines:
            cells = []
            for c in t.columns:
                cands = [x for x in comps if x["b"] == b and x["task"] == c.task and x["data_frames"] == c.frames]
                if not cands:
                    cells.append(None)
                    continue
                p2v = dict(t.rows).get("plan2vec/greedy")
                col_stale = bool(p2v and p2v[ckeys.index((c.task, c.frames))]
                                 and p2v[ckeys.index((c.task, c.frames))].stale)

                def stale(x, task=c.task, col_stale=col_stale) -> bool:
                    from eval.inverse_model import default_k_max
                    k = x.get("servo_pairs_k_max")  # set only where a task holds two servo versions
                    return col_stale if k is None else k != default_k_max(task)
                # the current servo's and the current greedy walk's comparison where there is one
                v = min(cands, key=lambda x: (stale(x), x.get("revisits") == "earlier", x.get("phi") == "earlier"))
                s = v["success"]
                mark = STALE if stale(v) else ""
                later = EARLIER if v.get("revisits") == "earlier" else ""
                phi = PHI_EARLIER if v.get("phi") == "earlier" else ""
                cells.append(Cell(f"{s['mean']:+.0f} [{s['lo']:+.0f}, {s['hi']:+.0f}] {v['verdict']}{mark}{phi}{later}",
                                  float(s["mean"]), bold=v["verdict"] in ("ahead", "behind"), stale=bool(mark),
                                  earlier=bool(later), phi_earlier=bool(phi)))
            t.verdicts.append((b, cells))
    return out


def any_earlier(ts: list[Tier]) -> bool:
    """Whether a cell shows the greedy walk of the earlier default (the legend then explains `EARLIER`)."""
    return any(c is not None and c.earlier for t in ts for _, cells in t.rows + t.yardsticks + t.verdicts
               for c in cells)


def any_phi_earlier(ts: list[Tier]) -> bool:
    """Whether a cell shows φ of its earlier default (the legend then explains `PHI_EARLIER`)."""
    return any(c is not None and c.phi_earlier for t in ts for _, cells in t.rows + t.yardsticks + t.verdicts
               for c in cells)


def _md_cell(c: Cell | None) -> str:
    if c is None:
        return "–"
    return f"**{c.text}**" if c.bold else c.text


def _md_table(first: str, t: Tier, body: list[tuple[str, list[Cell | None]]], yard: list) -> list[str]:
    lines = [f"| {first} | " + " | ".join(c.head for c in t.columns) + " |", "|---" * (len(t.columns) + 1) + "|"]
    lines += [f"| {m} | " + " | ".join(_md_cell(c) for c in cells) + " |" for m, cells in body]
    if yard:
        lines.append("| *yardsticks* |" + " |" * len(t.columns))
        lines += [f"| {YARDSTICK_NAMES.get(m, m)} | " + " | ".join(_md_cell(c) for c in cells) + " |" for m, cells in yard]
    return lines


def _seeds_line(t: Tier) -> str:
    parts = [f"{c.head}: {','.join(map(str, c.seeds))}" for c in t.columns]
    return "Seeds: " + "; ".join(parts) + "."


def markdown(rows: list[dict], comps: list[dict], meta: dict) -> str:
    """leaderboard/summary.md"""
    ts = tiers(rows, comps)
    out = [f"<!-- generated by `python eval/leaderboard.py` from {meta['results']}; do not edit -->", "",
           "# Summary", "",
           "Success % on the test episodes with the learned servo (the end-to-end number) and the default "
           "settings: mean [95 % bootstrap interval: seeds resampled, then episodes jointly]. **Bold**: the best "
           "row that learns from the images, per column (dijkstra searches the learned graph); the yardsticks are "
           f"set apart below. {STALE}: its servo was trained on frame pairs other than the task's current default "
           "(a re-run is due; docs/EVAL.md, 'Inverse model'). " + (
               f"{EARLIER}: a greedy planner's earlier default walk, memoryless (`avoid_revisits=False`), where the "
               "current one, which avoids revisits, has not run yet (a re-run is due; docs/EVAL.md, 'Settings'); "
               "its verdicts pair it with rows of the same walk. " if any_earlier(ts) else "") + (
               f"{PHI_EARLIER}: φ of its earlier default (d = 8, `eval.jobs.EARLIER_PHI`; the row `d8`) where the "
               "current default (d = 32) has not run yet (a re-run is due; docs/PLAN2VEC_FIGURES.md, 'Latent "
               "dimension'). " if any_phi_earlier(ts) else "") +
           "Every row, both servos and the ablations: "
           "[leaderboard.md](leaderboard.md); the paired differences in full: [comparisons.md](comparisons.md).", ""]
    for t in ts:
        out += [f"## {t.title}", "", *_md_table("method", t, t.rows, t.yardsticks), "", _seeds_line(t), ""]
        if t.verdicts:
            out += ["plan2vec/greedy − each baseline on the same episodes (success points [95 % interval], "
                    "paired by seed and episode; **ahead**/**behind**: the interval excludes 0):", "",
                    *_md_table("vs", t, t.verdicts, []), ""]
        if t.tier == "mazes" and any(r.get("success_by_ogbench_task") for r in rows
                                     if r["task"] in {c.task for c in t.columns}):
            out += ["Which of OGBench's five start/goal tasks each method reaches: "
                    "[ogbench_tasks.md](ogbench_tasks.md) (figure: "
                    "[success_by_ogbench_task.png](success_by_ogbench_task.png)).", ""]
    return "\n".join(out).rstrip() + "\n"


def _short_head(c: Column, first_of_tier: str | None) -> str:
    name = c.task.split("-", 1)[1] if c.task.startswith(("pointmaze-", "pointmass-")) else c.task
    if name == first_of_tier:
        return f"{name} {frames_label(c.frames)}"
    return (f"{first_of_tier}: " if first_of_tier else "") + f"{name} {frames_label(c.frames)}"


def readme_block(rows: list[dict], comps: list[dict]) -> str:
    """README.md's block: one matrix of every tier's means (intervals, seeds and the paired verdicts are in
    leaderboard/summary.md)."""
    ts = tiers(rows, comps)
    cols = [(t, j) for t in ts for j in range(len(t.columns))]
    heads = [_short_head(t.columns[j], t.tier if j == 0 else None) for t, j in cols]

    def short(c: Cell | None) -> str:
        if c is None or c.mean is None:
            return "–"
        s = (f"{100 * c.mean:.0f}" + (STALE if c.stale else "") + (PHI_EARLIER if c.phi_earlier else "")
             + (EARLIER if c.earlier else ""))
        return f"**{s}**" if c.bold else s

    def line(name: str, part: str) -> str:
        cells = []
        for t, j in cols:
            got = dict(getattr(t, part)).get(name)
            cells.append(short(got[j]) if got else "–")
        return f"| {name} | " + " | ".join(cells) + " |"

    learned = sorted({m for t in ts for m, _ in t.rows}, key=method_sort_key)
    yard = [m for m in ("oracle", "gt-greedy", "random") if any(m in dict(t.yardsticks) for t in ts)]
    out = [START, "<!-- generated by `python eval/leaderboard.py` from leaderboard/records; do not edit -->", "",
           "| success % | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    out += [line(m, "rows") for m in learned]
    out.append("| *yardsticks* |" + " |" * len(heads))
    out += [line(m, "yardsticks") for m in yard]
    out += ["", "Test episodes, learned servo, default settings, mean over seeds; **bold**: the best row that learns "
            f"from the images, per column; {marks_legend(any_earlier(ts), any_phi_earlier(ts))}. Intervals, seeds and the paired "
            "verdicts: [leaderboard/summary.md](leaderboard/summary.md).", END]
    return "\n".join(out)


def replace_block(text: str, block: str, where: str = "README.md", start: str = START, end: str = END) -> str:
    """`text` with the block between the marker lines `start` and `end` replaced by `block` (which carries
    the markers)."""
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise ValueError(f"{where}: needs exactly one '{start}' line followed by one '{end}' line")
    return text[:text.index(start)] + block + text[text.index(end) + len(end):]


def block_of(text: str, start: str, end: str, where: str) -> str:
    """The block of `text` between the marker lines, markers included."""
    replace_block(text, "", where, start, end)  # the same checks
    return text[text.index(start):text.index(end) + len(end)]


def readme_block_of(text: str, where: str = "README.md") -> str:
    """README's marked block of `text`, markers included."""
    return block_of(text, START, END, where)


def write_block(path: Path, block: str, start: str, end: str) -> bool:
    """Rewrite the file's block between the marker lines (atomically); True when it changed."""
    from eval.common import atomic_write_text
    path = Path(path)
    text = path.read_text()
    new = replace_block(text, block, str(path), start, end)
    if new == text:
        return False
    atomic_write_text(path, new)
    return True


def write_readme(readme: Path, block: str) -> bool:
    """Rewrite README's marked block (atomically); True when it changed."""
    return write_block(readme, block, START, END)
