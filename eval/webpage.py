"""The leaderboard as a static web page: open index.html, no server, nothing from a CDN.

    python eval/leaderboard.py --html site/          # build the tables, then the page (eval/leaderboard.py's hook)
    python eval/webpage.py --results results --leaderboard leaderboard --out site/   # the page alone

Per task: the leaderboard's tables (the same cells as leaderboard.md, so the same numbers as
leaderboard.json), sortable by clicking a header (numbers sort on the mean, missing values last); the
success, success-vs-time and SPL plots; and an episode browser: pick a run (method × servo × seed) and
an episode to see its success, steps / budget, distances, waypoint changes, stuck detections, a
plain-language reason why it failed, and its rollout GIF where eval/closed_loop.py recorded one.

The site is `out/index.html`, `out/assets/` (style.css, app.js, data.js: the data as a script, since a
file:// page cannot fetch() local JSON in Chromium; the plot PNGs) and `out/gifs/<task>/` (copies of the
GIFs the records refer to, only those that exist). Every file is written atomically and the page holds
no timestamp: the same inputs give the same bytes. docs/WEBPAGE.md says more.
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages, not eval/'s files
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)

import html
import json
import math
from dataclasses import dataclass
from urllib.parse import quote

from collect import atomic
from eval.aggregate import load_results
from eval import summary
from eval.common import ROOT
from eval.tables import fmt_ci, fmt_plain, has_improvement, method_sort_key, row_label, task_sort_key

# per-episode fields the browser shows (columns of data.js; floats rounded to 4 decimals)
EPISODE_FIELDS = ("episode", "success", "spl", "steps", "budget", "decisions", "path_length", "optimal",
                  "start_distance", "final_distance", "min_distance", "improvement", "stuck_detections",
                  "waypoint_changes", "goal_waypoints", "invalid", "plan_ms_episode")


# ---------------------------------------------------------------------------------------------
def _finite(x) -> float | None:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _metric(row: dict, m: str) -> dict:
    v = row.get(m)
    return v if isinstance(v, dict) and "mean" in v else {"mean": float("nan"), "lo": float("nan"), "hi": float("nan")}


def why(rec: dict) -> str:
    """One plain-language line on how an episode ended (why it failed, where it did)."""
    steps, budget = rec.get("steps"), rec.get("budget")
    fd, md = _finite(rec.get("final_distance")), _finite(rec.get("min_distance"))
    stuck = int(rec.get("stuck_detections") or 0)
    if rec.get("success"):
        s = f"success: reached the goal in {steps} steps"
        p, o = _finite(rec.get("path_length")), _finite(rec.get("optimal"))
        if p is not None and o:
            s += f" (path {p:.3g}, optimal {o:.3g})"
        return s
    parts = []
    if rec.get("invalid"):
        parts.append(f"invalid (simulator blow-up) after {steps} steps")
    elif budget is not None and steps is not None and steps >= budget:
        parts.append(f"budget spent ({steps} of {budget} steps)" + (f", ended {fd:.2f} from the goal" if fd is not None else ""))
    else:
        parts.append(f"stopped after {steps} steps" + (f", {fd:.2f} from the goal" if fd is not None else ""))
    if md is not None and fd is not None and md < fd - 1e-9:
        parts.append(f"closest {md:.2f}")
    if stuck:
        parts.append(f"stuck: {stuck} stuck detection{'s' if stuck != 1 else ''}")
    if rec.get("goal_waypoints") == 0:
        parts.append("the planner never chose the goal as waypoint")
    return "; ".join(parts)


def _label(r: dict, rs: list[dict]) -> str:
    """The leaderboard's row label (eval.tables.row_label)."""
    return row_label(r, rs)


def row_key_of(row: dict) -> tuple:
    """The eval.leaderboard.row_key of the records an aggregated row was built from."""
    return (row["task"], row["method"], row["servo"], row.get("ablation", "default"),
            row.get("representation_config_hash"), json.dumps(row.get("planner_settings") or {}, sort_keys=True),
            row.get("protocol_hash"), row.get("episodes_fingerprint"), row.get("episode_set", "test"),
            (row.get("data_frames") or [None])[0], (row.get("servo_pairs_k_max") or [None])[0])


def result_files(results: Path) -> dict[str, Path]:
    """{result_key: its JSONL file} under `results` (GIFs are named after the file: <stem>--ep<k>.gif)."""
    out = {}
    for p in sorted(Path(results).glob("*/*.jsonl")):
        try:
            with open(p) as f:
                first = json.loads(f.readline() or "{}")
        except (OSError, ValueError):
            continue
        if first.get("result_key"):
            out.setdefault(first["result_key"], p)
    return out


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Column:
    id: str
    head: str
    numeric: bool


def _columns(ablations: bool, improvement: bool) -> list[Column]:
    cols = [Column("method", "method", False), Column("servo", "servo", False)]
    if ablations:
        cols.append(Column("ablation", "ablation", False))
    cols += [Column("success", "success %", True), Column("spl", "SPL %", True), Column("steps", "steps", True),
             Column("final_distance", "final dist", True)]
    if improvement:
        cols.append(Column("improvement", "improvement %", True))
    cols += [Column("plan_ms", "plan ms", True), Column("plan_ms_episode", "plan ms/ep", True),
             Column("train_s", "train s", True), Column("seeds", "seeds", True), Column("frames", "frames", False),
             Column("code", "code", False)]
    return cols


def row_cells(r: dict, label: str) -> dict[str, tuple[str, float | str | None]]:
    """{column id: (text, sort value)}: the text exactly as leaderboard.md writes it."""
    nan = float("nan")
    pm = _finite(r.get("plan_ms_median_per_decision"))
    ts = _finite(r.get("train_seconds_mean"))
    return {
        "method": (label, label), "servo": (r["servo"], r["servo"]), "ablation": (r.get("ablation", ""),) * 2,
        "success": (fmt_ci(_metric(r, "success"), pct=True), _finite(_metric(r, "success")["mean"])),
        "spl": (fmt_ci(_metric(r, "spl"), pct=True), _finite(_metric(r, "spl")["mean"])),
        "steps": (fmt_plain(_metric(r, "steps_success")["mean"], 1), _finite(_metric(r, "steps_success")["mean"])),
        "final_distance": (fmt_plain(_metric(r, "final_distance")["mean"], 3), _finite(_metric(r, "final_distance")["mean"])),
        "improvement": (fmt_ci(_metric(r, "improvement"), pct=True), _finite(_metric(r, "improvement")["mean"])),
        "plan_ms": (fmt_plain(pm if pm is not None else nan, 3), pm),
        "plan_ms_episode": (fmt_plain(_metric(r, "plan_ms_episode")["mean"], 1), _finite(_metric(r, "plan_ms_episode")["mean"])),
        "train_s": (fmt_plain(ts if ts is not None else nan, 0), ts),
        "seeds": (",".join(map(str, r.get("seeds", []))), len(r.get("seeds", []))),
        "frames": (",".join(map(str, r.get("data_frames", []))),) * 2,
        "code": (",".join(r.get("code_version", [])),) * 2,
    }


def _has_improvement(task: str) -> bool:
    try:
        return has_improvement(task)
    except Exception:  # a task this checkout does not know: show it
        return True


def _slug(task: str) -> str:
    return "task-" + "".join(c if c.isalnum() or c in "-_" else "_" for c in task)


def _attr(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(round(v, 10))
    return html.escape(str(v), quote=True)


# ---------------------------------------------------------------------------------------------
def _episodes(recs: list[dict], gif_of) -> dict:
    """One seed's episodes, column-wise (compact): {field: [value per episode]} + gif + why."""
    recs = sorted(recs, key=lambda r: r.get("episode", 0))
    cols: dict[str, list] = {}
    for f in EPISODE_FIELDS:
        vals = []
        for r in recs:
            v = r.get(f)
            if isinstance(v, bool) or v is None:
                vals.append(v)
            elif isinstance(v, int):
                vals.append(v)
            else:
                x = _finite(v)
                vals.append(None if x is None else round(x, 4))
        cols[f] = vals
    cols["gif"] = [gif_of(r) for r in recs]
    cols["why"] = [why(r) for r in recs]
    return cols


def _site_data(rows: list[dict], by_row_records: dict, gif_of, meta: dict) -> tuple[dict, list[list]]:
    """data.js's object, and per task the rows' indices grouped into tables [(title, ablations, [i])]."""
    tasks = sorted({r["task"] for r in rows}, key=task_sort_key)
    data_rows, groups = [], {}
    for task in tasks:
        tg = []
        for ep_set in ("test", "dev", *sorted({r.get("episode_set", "test") for r in rows} - {"test", "dev"})):
            for abl in (False, True):
                idx = [i for i, r in enumerate(rows) if r["task"] == task and r.get("episode_set", "test") == ep_set
                       and (r.get("ablation", "default") != "default") == abl]
                if idx:
                    title = " — ".join(([] if ep_set == "test" else [f"{ep_set} episodes"]) + (["ablations"] if abl else []))
                    tg.append((title, abl, idx))
        groups[task] = tg
    for i, r in enumerate(rows):
        rs = [q for q in rows if q["task"] == r["task"] and q.get("episode_set") == r.get("episode_set")]
        label = _label(r, rs)
        by_seed = by_row_records.get(row_key_of(r), {}) if by_row_records else {}
        seeds = []
        for s in sorted(by_seed):
            recs = by_seed[s]
            succ = [bool(x.get("success")) for x in recs]
            seeds.append({"seed": s, "success_fmt": f"{100 * sum(succ) / len(succ):.0f}" if succ else "–",
                          "n": len(recs), "episodes": _episodes(recs, gif_of)})
        data_rows.append({"i": i, "task": r["task"], "label": label, "servo": r["servo"],
                          "ablation": r.get("ablation", "default"), "episode_set": r.get("episode_set", "test"),
                          "success_fmt": fmt_ci(_metric(r, "success"), pct=True),
                          "spl_fmt": fmt_ci(_metric(r, "spl"), pct=True), "row_seeds": r.get("seeds", []),
                          "seeds": seeds})
    data = {"meta": meta, "tasks": [{"task": t, "id": _slug(t)} for t in tasks], "rows": data_rows,
            "episode_fields": list(EPISODE_FIELDS)}
    return data, groups


def _run_label(d: dict, seed: int) -> str:
    parts = [d["label"], d["servo"]]
    if d["ablation"] != "default":
        parts.append(d["ablation"])
    if d["episode_set"] != "test":
        parts.append(f"{d['episode_set']} episodes")
    return " · ".join(parts) + f" · seed {seed}"


def _summary_html(tiers: list) -> list[str]:
    """The summary's matrices (eval.summary.tiers), the same cell texts as leaderboard/summary.md: each
    cell links to its task's section; the yardsticks sit in a tbody of their own (sorting leaves them)."""
    e = html.escape
    out = ['<section id="summary"><h2>Summary</h2>',
           '<p class="meta-line">Success % on the test episodes with the learned servo (the end-to-end number) and '
           'the default settings, mean [95% interval]. <strong>Bold</strong>: the best row that learns from the '
           f'images, per column; {e(summary.STALE)}: its servo is due for a re-run' +
           (f'; {e(summary.EARLIER)}: {e(summary.EARLIER_LEGEND)}'
            if summary.any_earlier(tiers) else '') +
           (f'; {e(summary.PHI_EARLIER)}: {e(summary.PHI_EARLIER_LEGEND)}'
            if summary.any_phi_earlier(tiers) else '') + '. Click a header to sort, a cell to open its task.</p>']
    for t in tiers:
        out.append(f'<h3>{e(t.title)}</h3>')
        for kind, body, yard in (("success", t.rows, t.yardsticks), ("verdicts", t.verdicts, [])):
            if not body:
                continue
            if kind == "verdicts":
                out.append('<p class="meta-line">plan2vec/greedy − each baseline on the same episodes (success '
                           'points [95% interval], paired by seed and episode):</p>')
            out.append(f'<table class="board summary" data-group="{e(kind)}-{e(t.tier)}"><thead><tr>'
                       f'<th scope="col" data-col="method" data-type="text" aria-sort="none" tabindex="0">'
                       f'{"method" if kind == "success" else "vs"}</th>')
            for j, c in enumerate(t.columns):
                out.append(f'<th scope="col" data-col="c{j}" data-type="num" aria-sort="none" tabindex="0">'
                           f'{e(c.head)}</th>')
            out.append('</tr></thead>')
            for part, items in (("main", body), ("yardsticks", yard)):
                if not items:
                    continue
                out.append(f'<tbody class="{part}">')
                if part == "yardsticks":
                    out.append(f'<tr class="divider"><th colspan="{len(t.columns) + 1}">yardsticks</th></tr>')
                for k, (m, cells) in enumerate(items):
                    name = summary.YARDSTICK_NAMES.get(m, m) if part == "yardsticks" else m
                    tds = [f'<td data-col="method" data-v="{e(name)}">{e(name)}</td>']
                    for j, (c, col) in enumerate(zip(cells, t.columns)):
                        if c is None:
                            tds.append(f'<td data-col="c{j}" data-v="">–</td>')
                            continue
                        text = f'<a href="#{_slug(col.task)}">{e(c.text)}</a>'
                        tds.append(f'<td data-col="c{j}" data-v="{_attr(c.mean)}">'
                                   + (f'<strong>{text}</strong>' if c.bold else text) + '</td>')
                    out.append(f'<tr data-row="{k}">' + "".join(tds) + '</tr>')
                out.append('</tbody>')
            out.append('</table>')
    out.append('</section>')
    return out


def best_learned(tiers: list) -> dict[str, str]:
    """{task: the method of its first column's best (bold) row}: whose rollout the task's section shows."""
    best = {}
    for t in tiers:
        for j, c in enumerate(t.columns):
            if c.task in best:
                continue
            for m, cells in t.rows:
                if cells[j] is not None and cells[j].bold:
                    best[c.task] = m
                    break
    return best


def _showcase(d_rows: list[dict], task: str, method: str | None) -> tuple[str | None, str]:
    """(GIF path, caption) of the first recorded rollout of `method`'s default learned-servo test row."""
    if method is None:
        return None, "no learned row on this task yet"
    for d in d_rows:
        if (d["task"], d["label"], d["servo"], d["ablation"], d["episode_set"]) == (task, method, "learned",
                                                                                     "default", "test"):
            for s in d["seeds"]:
                E = s["episodes"]
                for ep, gif, ok in zip(E["episode"], E["gif"], E["success"]):
                    if gif:
                        return gif, (f"{method}, learned servo, seed {s['seed']}, episode {ep} "
                                     f"({'success' if ok else 'failed'}): current image | waypoint | goal")
    return None, (f"no rollout GIF of {method} in these records (committed records keep none; "
                  "`python eval/closed_loop.py` records the first --gifs episodes of each result)")


def _page(rows: list[dict], data: dict, groups: dict, meta: dict, tiers: list, layouts: dict,
          task_plots: dict) -> str:
    e = html.escape
    out = ['<!DOCTYPE html>', '<html lang="en">', '<head>', '<meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           '<title>Plan2Vec benchmark leaderboard</title>',
           '<link rel="stylesheet" href="assets/style.css">', '</head>', '<body>',
           '<header><h1>Plan2Vec benchmark leaderboard</h1>',
           f'<p class="meta">Built by <code>python eval/leaderboard.py --html</code> from <code>{e(str(meta.get("results", "")))}</code>. '
           'Success and SPL in %, mean [95% interval: ' + e(str(meta.get("interval", "bootstrap"))) + '; '
           f'{e(str(meta.get("n_boot", "")))} resamples]; steps = mean decision steps of successful episodes; '
           'plan ms = median planning time per decision; plan ms/ep = mean planning time per episode; '
           'train s = mean training wall time per seed. Click a column header to sort (again to reverse); '
           'click a row to open its episodes below.</p>',
           '<nav><a href="#summary">summary</a>' + "".join(
               f' <a href="#{t["id"]}">{e(t["task"])}</a>' for t in data["tasks"]) + '</nav></header>', '<main>']
    out += _summary_html(tiers)
    best = best_learned(tiers)
    for t in data["tasks"]:
        task, tid = t["task"], t["id"]
        imp = _has_improvement(task)
        out.append(f'<section class="task" id="{tid}" data-task="{e(task)}"><h2>{e(task)}</h2>')
        gif, caption = _showcase(data["rows"], task, best.get(task))
        out.append('<div class="task-head">')
        if task in layouts:
            out.append(f'<figure class="layout"><img src="{layouts[task]}" alt="{e(task)} layout">'
                       '<figcaption>what a method sees: the first frame of an episode</figcaption></figure>')
        out.append('<figure class="showcase">' + (f'<img class="best-gif" src="{gif}" alt="rollout GIF">' if gif else '')
                   + f'<figcaption>{e(caption)}</figcaption></figure>')
        if task in task_plots:
            out.append(f'<figure class="task-plot"><img src="{task_plots[task]}" alt="{e(task)}: success and SPL">'
                       '<figcaption>default rows on the test episodes, both servos, 95% intervals</figcaption></figure>')
        out.append('</div>')
        for title, abl, idx in groups[task]:
            cols = _columns(abl, imp)
            if title:
                out.append(f'<h3>{e(title)}</h3>')
            out.append(f'<table class="board" data-task="{e(task)}" data-group="{e(title or "main")}"><thead><tr>')
            for c in cols:
                out.append(f'<th scope="col" data-col="{c.id}" data-type="{"num" if c.numeric else "text"}" '
                           f'aria-sort="none" tabindex="0">{e(c.head)}</th>')
            out.append('</tr></thead><tbody>')
            for i in idx:
                cells = row_cells(rows[i], data["rows"][i]["label"])
                out.append(f'<tr data-row="{i}" title="open its episodes">' + "".join(
                    f'<td data-col="{c.id}" data-v="{_attr(cells[c.id][1])}">{e(cells[c.id][0])}</td>' for c in cols)
                    + '</tr>')
            out.append('</tbody></table>')
        # the episode browser: runs (row × seed) rendered here, episodes filled in by app.js
        runs = [(d, s["seed"]) for d in data["rows"] if d["task"] == task for s in d["seeds"]]
        out.append(f'<div class="browser" data-task="{e(task)}"><h3>Episodes</h3>')
        if runs:
            out.append('<div class="pickers"><label>run <select class="pick-run">' + "".join(
                f'<option value="{d["i"]}:{s}">{e(_run_label(d, s))}</option>' for d, s in runs) + '</select></label> '
                '<label>episode <select class="pick-episode"></select></label> '
                '<label><input type="checkbox" class="only-failed"> failures only</label></div>'
                '<div class="episode"><p class="run-summary"></p><p class="why"></p><div class="ep-body">'
                '<dl class="details"></dl><figure class="gif-box"><img class="ep-gif" alt="rollout GIF" hidden>'
                '<figcaption class="gif-caption"></figcaption></figure></div></div>')
        else:
            out.append('<p class="no-records">No episode records were found for this task.</p>')
        out.append('</div></section>')
    out += ['</main>', '<script src="assets/data.js"></script>', '<script src="assets/app.js"></script>',
            '</body>', '</html>']
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------
def task_plot(rows: list[dict], task: str, path: Path) -> Path | None:
    """One task's default test rows: success and SPL with intervals, one bar per (method, servo), methods
    top to bottom in the leaderboard's order; sized for the page's width."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    main = [r for r in rows if r["task"] == task and r.get("ablation", "default") == "default"
            and r.get("episode_set", "test") == "test"]
    if not main:
        return None
    several = len({tuple(r.get("data_frames") or ()) for r in main}) > 1
    name = lambda r: r["method"] + (f" ({summary.frames_label((r.get('data_frames') or [None])[0])})" if several else "")
    methods = sorted({name(r) for r in main}, key=lambda n: (method_sort_key(n.split(" ")[0]), n))
    servos = sorted({r["servo"] for r in main})
    colours = {"learned": "#2f6db5", "oracle": "#e08a2c"}
    h = 0.8 / len(servos)
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 0.9 + 0.32 * len(methods)), sharey=True)
    for ax, metric, title in zip(axes, ("success", "spl"), ("success %", "SPL %")):
        for k, sv in enumerate(servos):
            ys, xs, err = [], [], [[], []]
            for i, m in enumerate(methods):
                r = next((r for r in main if name(r) == m and r["servo"] == sv), None)
                v = _metric(r, metric) if r is not None else None
                if v is None or _finite(v["mean"]) is None:
                    continue
                ys.append(i + (k - (len(servos) - 1) / 2) * h)
                xs.append(100 * v["mean"])
                err[0].append(max(0.0, 100 * (v["mean"] - v["lo"])))
                err[1].append(max(0.0, 100 * (v["hi"] - v["mean"])))
            if xs:
                ax.barh(ys, xs, h, xerr=err, capsize=2, color=colours.get(sv, "#777"), label=f"{sv} servo")
        ax.set_xlim(0, 105)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(methods)), methods, fontsize=8)
    axes[0].invert_yaxis()
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(task, fontsize=10)
    fig.tight_layout()
    out = atomic.save_figure(fig, path, dpi=80)
    plt.close(fig)
    return out


def _write_if_changed(path: Path, data: bytes) -> None:
    if not (path.exists() and path.read_bytes() == data):
        atomic.write_bytes(path, data)


LAYOUTS = ROOT / "docs" / "img" / "tasks"  # sim/frames.py's rendered first frame of each task


def write_site(rows: list[dict], by_row_records: dict | None, out_dir: Path, gifs_from: Path | None = None,
               meta: dict | None = None, comps: list[dict] | None = None, layouts_from: Path | None = LAYOUTS) -> Path:
    """Write the site into `out_dir`; returns out_dir/index.html.

    rows: the leaderboard's aggregated rows (eval.leaderboard.build / leaderboard.json's "rows");
    by_row_records: eval.aggregate.load_results(results) ({row key: {seed: records}}), for the episode
    browser (None: tables only); gifs_from: the results root whose <task>/gifs/<file stem>--ep<k>.gif are
    copied into out_dir/gifs/ (GIFs in out_dir/gifs/ that no record refers to any more are removed);
    meta: leaderboard.json's "meta" (shown in the header); comps: its "comparisons" (the summary's verdicts);
    layouts_from: the folder of <task>.png layout frames (sim/frames.py), copied into assets/tasks/."""
    out_dir = Path(out_dir)
    meta = dict(meta or {})
    files = result_files(gifs_from) if gifs_from is not None else {}
    gifs: dict[str, Path] = {}  # site path -> source

    def gif_of(rec: dict) -> str | None:
        src = files.get(rec.get("result_key"))
        if src is None:
            return None
        g = src.parent / "gifs" / f"{src.stem}--ep{rec.get('episode')}.gif"
        if not g.is_file():
            return None
        rel = f"gifs/{src.parent.name}/{g.name}"
        gifs[rel] = g
        return quote(rel)

    data, groups = _site_data(rows, by_row_records or {}, gif_of, meta)
    assets = out_dir / "assets"
    layouts, task_plots = {}, {}
    for t in data["tasks"]:
        src = Path(layouts_from) / f"{t['task']}.png" if layouts_from is not None else None
        if src is not None and src.is_file():
            _write_if_changed(assets / "tasks" / src.name, src.read_bytes())
            layouts[t["task"]] = quote(f"assets/tasks/{src.name}")
        if task_plot(rows, t["task"], assets / "plots" / f"{t['task']}.png") is not None:
            task_plots[t["task"]] = quote(f"assets/plots/{t['task']}.png")
    for rel, src in sorted(gifs.items()):
        _write_if_changed(out_dir / rel, src.read_bytes())
    gif_dir = out_dir / "gifs"
    if gif_dir.is_dir():  # GIFs of an earlier build that no record refers to
        for p in sorted(gif_dir.glob("*/*.gif")):
            if p.relative_to(out_dir).as_posix() not in gifs:
                p.unlink()
    atomic.write_text(assets / "style.css", STYLE_CSS)
    atomic.write_text(assets / "app.js", APP_JS)
    js = json.dumps(data, sort_keys=True, ensure_ascii=True, separators=(",", ":"), allow_nan=False)
    atomic.write_text(assets / "data.js", "// generated by eval/webpage.py from the result records\n"
                      "window.LEADERBOARD = " + js.replace("</", "<\\/") + ";\n")
    tiers = summary.tiers(rows, comps or [])
    return atomic.write_text(out_dir / "index.html", _page(rows, data, groups, meta, tiers, layouts, task_plots))


def build_site(results: Path, out_lb: Path, html_out: Path, rows: list[dict] | None = None,
               meta: dict | None = None) -> Path:
    """The whole site from the results root and the leaderboard folder (eval/leaderboard.py --html):
    rows from out_lb/leaderboard.json unless given (build()'s return value), its meta and comparisons,
    records and GIFs from `results`. Returns html_out/index.html."""
    lb_json = Path(out_lb) / "leaderboard.json"
    js = json.loads(lb_json.read_text()) if lb_json.exists() else {}
    rows = js.get("rows", []) if rows is None else rows
    meta = js.get("meta", {}) if meta is None else meta
    if not rows:
        raise SystemExit(f"error: no leaderboard rows ({lb_json} missing or empty); build the leaderboard first")
    html_out = Path(html_out)
    try:
        html_out.mkdir(parents=True, exist_ok=True)
        probe = html_out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise SystemExit(f"error: cannot write the web page into {html_out}: {e.strerror or e}")
    records = load_results(results) if Path(results).is_dir() else {}
    return write_site(rows, records, html_out, gifs_from=results if Path(results).is_dir() else None,
                      meta=meta, comps=js.get("comparisons", []))


# ---------------------------------------------------------------------------------------------
# the page's own CSS and JS (plain, hand-written; no library, nothing fetched)
STYLE_CSS = """\
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0; color: #1d1d1f; background: #fafafa; }
header { background: #20232a; color: #f0f0f0; padding: 12px 20px; }
header h1 { margin: 0 0 4px; font-size: 20px; }
header .meta { margin: 0 0 6px; font-size: 12px; color: #c8c8c8; max-width: 110ch; }
header code { color: #ffe08a; }
nav a { color: #8ecbff; margin-right: 12px; text-decoration: none; }
main { padding: 8px 20px 40px; }
section { margin-top: 20px; }
h2 { border-bottom: 2px solid #ccc; padding-bottom: 2px; }
.task-head { display: flex; flex-wrap: wrap; gap: 12px; align-items: flex-start; margin-bottom: 10px; }
.task-head figure { margin: 0; background: #fff; border: 1px solid #ddd; padding: 6px; }
.task-head .layout img, .task-head .best-gif { width: 192px; height: auto; image-rendering: pixelated; }
.task-head .showcase figcaption { max-width: 32ch; }
.task-head .task-plot img { max-width: 720px; width: 100%; height: auto; }
.meta-line { font-size: 12px; color: #444; max-width: 120ch; }
table.summary td a { color: inherit; text-decoration: none; }
table.summary td a:hover { text-decoration: underline; }
table.summary tbody.yardsticks td { color: #555; }
table.summary tr.divider th { background: #f6f6f6; font-weight: normal; font-style: italic; text-align: left; cursor: default; }
figcaption { font-size: 12px; color: #555; }
table.board { border-collapse: collapse; background: #fff; font-size: 13px; margin-bottom: 10px; }
table.board th, table.board td { border: 1px solid #ddd; padding: 3px 7px; text-align: right; white-space: nowrap; }
table.board th[data-type="text"], table.board td[data-col="method"], table.board td[data-col="servo"],
table.board td[data-col="ablation"], table.board td[data-col="code"] { text-align: left; }
table.board th { background: #eef1f5; cursor: pointer; user-select: none; }
table.board th:hover { background: #dde4ee; }
table.board th[aria-sort="ascending"]::after { content: " \\25B2"; font-size: 10px; }
table.board th[aria-sort="descending"]::after { content: " \\25BC"; font-size: 10px; }
table.board tbody tr { cursor: pointer; }
table.board tbody tr:hover { background: #f3f8ff; }
table.board tbody tr.picked { background: #fff6d6; }
.browser { background: #fff; border: 1px solid #ddd; padding: 8px 12px; max-width: 1100px; }
.browser h3 { margin-top: 4px; }
.pickers label { margin-right: 14px; }
.pickers select { max-width: 520px; }
.ep-body { display: flex; flex-wrap: wrap; gap: 8px 28px; align-items: flex-start; }
.details { display: grid; grid-template-columns: max-content auto; gap: 2px 14px; margin: 8px 0; }
.details dt { color: #555; }
.details dd { margin: 0; font-variant-numeric: tabular-nums; }
.why { font-weight: 600; }
.why.ok { color: #1a7f37; }
.why.fail { color: #b42318; }
.gif-box { margin: 6px 0 0; }
.gif-box img { image-rendering: pixelated; border: 1px solid #ccc; max-width: 100%; }
"""

APP_JS = r"""// eval/webpage.py: sortable tables and the episode browser (plain JS, no library)
(function () {
  "use strict";
  var D = window.LEADERBOARD || {rows: [], tasks: []};

  // ---- sorting: numbers on the mean (data-v), text as text; missing values last either way
  function cellValue(td, type) {
    var v = td.getAttribute("data-v");
    if (v === null || v === "") return null;
    return type === "num" ? parseFloat(v) : v;
  }
  function sortBy(th) {
    var table = th.closest("table"), tbody = table.tBodies[0];
    var col = Array.prototype.indexOf.call(th.parentNode.children, th);
    var type = th.getAttribute("data-type"), cur = th.getAttribute("aria-sort");
    var dir = cur === "none" ? (type === "num" ? "descending" : "ascending")
                             : (cur === "ascending" ? "descending" : "ascending");
    Array.prototype.forEach.call(table.querySelectorAll("th"), function (h) { h.setAttribute("aria-sort", "none"); });
    th.setAttribute("aria-sort", dir);
    var sign = dir === "ascending" ? 1 : -1;
    var items = Array.prototype.map.call(tbody.rows, function (tr) {
      return {tr: tr, v: cellValue(tr.cells[col], type), k: +tr.getAttribute("data-row")};
    });
    items.sort(function (a, b) {
      if (a.v === null || b.v === null) return a.v === b.v ? a.k - b.k : (a.v === null ? 1 : -1);
      var c = type === "num" ? a.v - b.v : (a.v < b.v ? -1 : (a.v > b.v ? 1 : 0));
      return c !== 0 ? sign * c : a.k - b.k;
    });
    items.forEach(function (x) { tbody.appendChild(x.tr); });
  }
  Array.prototype.forEach.call(document.querySelectorAll("table.board thead th"), function (th) {
    th.addEventListener("click", function () { sortBy(th); });
    th.addEventListener("keydown", function (ev) {
      if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); sortBy(th); }
    });
  });

  // ---- the episode browser
  function num(x, d) { return (x === null || x === undefined) ? "\u2013" : Number(x).toFixed(d); }
  function el(tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }
  function setup(box) {
    var runSel = box.querySelector(".pick-run");
    if (!runSel) return;
    var epSel = box.querySelector(".pick-episode"), only = box.querySelector(".only-failed");
    var summary = box.querySelector(".run-summary"), details = box.querySelector(".details");
    var whyEl = box.querySelector(".why"), img = box.querySelector(".ep-gif"), cap = box.querySelector(".gif-caption");
    function current() {
      var p = runSel.value.split(":"), row = D.rows[+p[0]], seed = +p[1];
      var s = row.seeds.filter(function (x) { return x.seed === seed; })[0];
      return {row: row, s: s};
    }
    function fillEpisodes() {
      var c = current(), E = c.s.episodes, keep = epSel.value;
      epSel.innerHTML = "";
      for (var j = 0; j < E.episode.length; j++) {
        if (only.checked && E.success[j]) continue;
        var o = el("option", null, "ep " + E.episode[j] + (E.success[j] ? " \u2713 success" : " \u2717 failed") +
                                   (E.gif[j] ? " \u00b7 GIF" : ""));
        o.value = String(E.episode[j]);
        epSel.appendChild(o);
      }
      if (!epSel.options.length) {
        var none = el("option", null, "no failed episodes");
        none.value = "";
        epSel.appendChild(none);
      }
      if (keep && epSel.querySelector('option[value="' + keep + '"]')) epSel.value = keep;
    }
    function show() {
      var c = current(), E = c.s.episodes, row = c.row;
      summary.innerHTML = "";
      summary.appendChild(el("span", "run-label", row.label + " \u00b7 " + row.servo + " servo \u00b7 seed " + c.s.seed));
      summary.appendChild(document.createTextNode(" \u2014 row success % "));
      summary.appendChild(el("span", "row-success", row.success_fmt));
      summary.appendChild(document.createTextNode(" (seeds " + row.row_seeds.join(",") + "), SPL % "));
      summary.appendChild(el("span", "row-spl", row.spl_fmt));
      summary.appendChild(document.createTextNode("; this seed: "));
      summary.appendChild(el("span", "seed-success", c.s.success_fmt));
      summary.appendChild(document.createTextNode(" % of " + c.s.n + " episodes"));
      details.innerHTML = "";
      var j = E.episode.indexOf(+epSel.value);
      if (epSel.value === "" || j < 0) {
        whyEl.textContent = ""; whyEl.className = "why";
        img.hidden = true; img.removeAttribute("src"); cap.textContent = "";
        return;
      }
      var rows = [
        ["episode", String(E.episode[j])],
        ["success", E.success[j] ? "yes" : "no"],
        ["SPL", num(E.spl[j], 3)],
        ["steps / budget", E.steps[j] + " / " + E.budget[j]],
        ["decisions", String(E.decisions[j] === null ? "\u2013" : E.decisions[j])],
        ["path length / optimal", num(E.path_length[j], 3) + " / " + num(E.optimal[j], 3)],
        ["start distance", num(E.start_distance[j], 3)],
        ["final distance", num(E.final_distance[j], 3)],
        ["closest distance", num(E.min_distance[j], 3)],
        ["improvement", E.improvement[j] === null ? "\u2013" : num(100 * E.improvement[j], 0) + " %"],
        ["stuck detections", String(E.stuck_detections[j] === null ? "\u2013" : E.stuck_detections[j])],
        ["waypoint changes", String(E.waypoint_changes[j] === null ? "\u2013" : E.waypoint_changes[j])],
        ["decisions with the goal as waypoint", String(E.goal_waypoints[j] === null ? "\u2013" : E.goal_waypoints[j])],
        ["invalid", E.invalid[j] ? "yes (simulator blow-up)" : "no"],
        ["planning ms (episode)", num(E.plan_ms_episode[j], 1)]
      ];
      rows.forEach(function (kv) {
        var dt = el("dt", null, kv[0]), dd = el("dd", null, kv[1]);
        dd.setAttribute("data-field", kv[0]);
        details.appendChild(dt); details.appendChild(dd);
      });
      whyEl.textContent = E.why[j];
      whyEl.className = "why " + (E.success[j] ? "ok" : "fail");
      if (E.gif[j]) {
        img.hidden = false;
        img.src = E.gif[j];
        cap.textContent = "rollout: current image | waypoint | goal, one frame per decision";
      } else {
        img.hidden = true;
        img.removeAttribute("src");
        cap.textContent = "no rollout GIF recorded for this episode";
      }
    }
    runSel.addEventListener("change", function () { fillEpisodes(); show(); });
    epSel.addEventListener("change", show);
    only.addEventListener("change", function () { fillEpisodes(); show(); });
    box.pick = function (rowIndex) {
      var o = runSel.querySelector('option[value^="' + rowIndex + ':"]');
      if (!o) return false;
      runSel.value = o.value;
      fillEpisodes(); show();
      return true;
    };
    fillEpisodes(); show();
  }
  Array.prototype.forEach.call(document.querySelectorAll(".browser"), setup);

  // a click on a table row opens that row's first seed in the task's browser
  Array.prototype.forEach.call(document.querySelectorAll("table.board:not(.summary) tbody tr"), function (tr) {
    tr.addEventListener("click", function () {
      var box = tr.closest("section").querySelector(".browser");
      Array.prototype.forEach.call(document.querySelectorAll("tr.picked"), function (t) { t.classList.remove("picked"); });
      tr.classList.add("picked");
      if (box && box.pick && box.pick(tr.getAttribute("data-row"))) box.scrollIntoView({block: "nearest"});
    });
  });
})();
"""


def main(argv=None) -> Path:
    import argparse
    ap = argparse.ArgumentParser(description="Write the leaderboard's static web page (docs/WEBPAGE.md).")
    ap.add_argument("--results", type=Path, default=Path("results"), help="results root (records and GIFs)")
    ap.add_argument("--leaderboard", type=Path, default=Path("leaderboard"),
                    help="leaderboard folder: leaderboard.json and the plots")
    ap.add_argument("--out", type=Path, required=True, help="output folder of the site")
    a = ap.parse_args(argv)
    index = build_site(a.results, a.leaderboard, a.out)
    print(f"web page -> {index}")
    return index


if __name__ == "__main__":
    main()
