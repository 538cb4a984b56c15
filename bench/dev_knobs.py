"""Every evaluation knob re-checked on the dev episodes: one setting changed at a time from the defaults.

    python bench/dev_knobs.py --task pointmass-cmaze --seeds 0 1 2          # evaluates what is missing
    python bench/dev_knobs.py --task pointmass-cmaze --table-only           # the table from the records

The closed loop's settings (stuck escape, its window and threshold, the waypoints' minimum separation,
localisation candidates, dijkstra's edge cost, interp's step, the graph clean-up) were chosen by rule or
by small measurements; this bench is the record that each default holds on the **dev** episodes, never
the test ones. For every seed it needs the grid's trained run (`<root>/runs/<task>/main-n<frames>-s<seed>`,
its data set and inverse model: `python eval/leaderboard.py --run` makes them) and evaluates each method
with each value of each knob (learned servo, the end-to-end number), the other settings at their
defaults. Results go to `<root>/results-dev/` (reused when complete), their compact records to
`leaderboard/dev/records/<task>/` (or `--out`), and the table — success and SPL per setting, and the paired
difference from the default over the same (seed, episode) cells with the hierarchical bootstrap — to
`leaderboard/dev/<task>.md` and `.json`, rebuilt from those records alone.
"""
from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from collect.atomic import write_text as atomic_write_text  # noqa: E402
from eval.closed_loop import AGENT_FIELDS, ClosedLoopConfig  # noqa: E402
from eval.jobs import (EARLIER_PHI, PLANNER_OPTIONAL, VARIANT_DEFAULTS, earlier_default_label,  # noqa: E402
                       setting_diffs, variant_diffs)
from eval.common import compact_records, read_jsonl, write_jsonl_gz  # noqa: E402
from eval.scoring import bootstrap_ci, episode_metric  # noqa: E402

OUT = ROOT / "leaderboard" / "dev"
# knob: (values tried, the methods it applies to; None = every method)
KNOBS: dict[str, tuple[tuple, tuple[str, ...] | None]] = {
    "escape": ((True, False), None),
    "stuck_window": ((2, 3, 5), None),
    "stuck_change": ((0.1, 0.25, 0.5), None),
    "min_separation": ((0.0, 0.5, 0.9, 1.5), None),
    "localise_k": ((4, 16, 64), None),
    "dijkstra_weight": (("metric", "hops"), ("dijkstra",)),
    "interp_step": ((0.5, 1.0, 2.0), ("plan2vec/interp",)),
    "cleanup_failures": ((0, 1, 2, 3), None),  # 0: no clean-up
    "lrta": ((False, True), ("plan2vec/greedy", "local-metric/greedy", "gt-greedy")),
    "avoid_revisits": ((False, True), ("plan2vec/greedy", "local-metric/greedy", "gt-greedy", "vae/greedy",
                                       "crl/greedy", "hilp/greedy", "qrl/greedy")),
    # avoid_revisits counting only the nodes the agent stood on (settings() turns avoid_revisits on with it)
    "revisit_memory": (("stood", "entered"), ("plan2vec/greedy", "local-metric/greedy", "gt-greedy", "vae/greedy",
                                    "crl/greedy", "hilp/greedy", "qrl/greedy")),
    # the memory set aside near the goal (settings() turns avoid_revisits on with it; the chain memory);
    # the default is 2 edge lengths, 0 never sets it aside
    "revisit_release": ((0.0, 1.0, 4.0), ("plan2vec/greedy", "local-metric/greedy", "gt-greedy", "vae/greedy",
                                 "crl/greedy", "hilp/greedy", "qrl/greedy")),
}
METHODS = ("plan2vec/greedy", "dijkstra")
DEFAULTS = ClosedLoopConfig()


@dataclass
class KnobsConfig:
    """Re-check the closed loop's settings on the dev episodes."""

    task: str = "pointmass-cmaze"
    """task of the grid's runs"""
    seeds: tuple[int, ...] = (0,)
    """training seeds whose runs are evaluated"""
    methods: tuple[str, ...] = METHODS
    """methods evaluated under each setting"""
    knobs: tuple[str, ...] = tuple(KNOBS)
    """knobs to vary (one at a time)"""
    rep_sweep: tuple[str, ...] = ()
    """representation configs to try as NAME/greedy, each 'NAME=ARGS' as the closed loop's --rep-args
    (e.g. 'vae=--latent-dim 4' 'vae=--beta 0.5'); missing ones are trained into the seed's run"""
    frames: int | None = None
    """data-set size of the runs (default: the task's `grid_frames`, as the grid's)"""
    root: Path = ROOT
    """folder holding the grid's data/ and runs/"""
    run_template: str = "runs/{task}/main-n{frames}-s{seed}"
    """run folder under root ({task}, {frames}, {seed}); bench/scale.py's runs: runs/{task}/scale-n{frames}-s{seed}"""
    data_template: str = "data/{task}-n{frames}-s{seed}"
    """data set under root"""
    results: Path | None = None
    """where the evaluations write (default <root>/results-dev)"""
    out: Path = OUT
    """folder of the committed dev records (`records/<task>/`) and tables (`<task>.md`, `.json`): this
    checkout's leaderboard/dev by default; run from a grid worktree, point it at the checkout you commit
    from, so the worktree's tracked files stay clean"""
    table_only: bool = False
    """only rebuild the table from leaderboard/dev/records/<task>/"""
    n_boot: int = 2000
    """bootstrap resamples per interval"""
    progress: bool = True
    """progress bars"""


def settings(method: str, knob: str, value) -> dict:
    """ClosedLoopConfig overrides for one knob value (cleanup_failures 0 = the clean-up off)."""
    if knob == "cleanup_failures":
        return {"cleanup": bool(value), "cleanup_failures": int(value) if value else DEFAULTS.cleanup_failures}
    if knob == "revisit_memory":  # a refinement of avoid_revisits: on with it
        return {"avoid_revisits": True, "revisit_memory": value}
    if knob == "revisit_release":
        return {"avoid_revisits": True, "revisit_release": value}
    return {knob: value}


def jobs(cfg: KnobsConfig) -> list[tuple[str, dict]]:
    """(method, overrides) for every method and knob value that applies, the defaults once per method."""
    out, seen = [], set()
    for method in cfg.methods:
        planner = method.rpartition("/")[2] or method
        first = len(out)
        for knob in cfg.knobs:
            if knob not in KNOBS:
                raise SystemExit(f"error: unknown knob {knob!r}; known: {', '.join(KNOBS)}")
            values, applies = KNOBS[knob]
            if applies is not None and method not in applies and planner not in applies:
                continue
            for v in values:
                o = settings(method, knob, v)
                key = (method, json.dumps({k: x for k, x in o.items() if getattr(DEFAULTS, k) != x}, sort_keys=True))
                if key not in seen:
                    seen.add(key)
                    out.append((method, o))
        if len(out) > first and (method, "{}") not in seen:  # the defaults, where no knob value is one
            seen.add((method, "{}"))
            out.insert(first, (method, {}))
    for item in cfg.rep_sweep:
        name, sep, _ = item.partition("=")
        if not sep:
            raise SystemExit(f"error: --rep-sweep {item!r}: expected NAME=ARGS")
        out.append((f"{name.strip()}/greedy", {"rep_args": (item,)}))
    return out


def evaluate_all(cfg: KnobsConfig) -> Path:
    from eval.closed_loop import evaluate, prepare, task_frames
    results = Path(cfg.results or Path(cfg.root) / "results-dev")
    todo = jobs(cfg)
    for seed in cfg.seeds:
        fields = {"task": cfg.task, "frames": task_frames(cfg.task, cfg.frames), "seed": seed}
        run = Path(cfg.root) / cfg.run_template.format(**fields)
        data = Path(cfg.root) / cfg.data_template.format(**fields)
        inv = run / "inverse_model.pt"
        missing = [p for p in (run / "graph.npz", run / "node_latents.npy", inv, data / "meta.json") if not p.exists()]
        if missing:
            raise SystemExit(f"error: seed {seed}: {', '.join(map(str, missing))} missing; train the grid's run first "
                             f"(python eval/leaderboard.py --run --tasks {cfg.task} --seeds {seed})")
        for k, (method, o) in enumerate(todo):
            cl = replace(ClosedLoopConfig(task=cfg.task, seed=seed, data=data, run=run, inverse_model=inv,
                                          methods=(method,), servos=("learned",), references=(), episode_set="dev",
                                          results=results, gifs=0, prepare=False, progress=cfg.progress), **o)
            print(f"[dev knobs] {cfg.task} seed {seed} {method} {o or 'defaults'} ({k + 1}/{len(todo)})", flush=True)
            if o.get("rep_args"):
                prepare(replace(cl, prepare=True, threads=2))  # trains the representation when missing
            evaluate(cl, data, run, inv)
    return results


def setting_label(rec: dict) -> str:
    """'default', or the settings of a record that differ from the defaults ('cleanup_failures=1', ...)."""
    agent = rec.get("agent") or {}
    diff = {k: agent[k] for k in AGENT_FIELDS if k in agent and agent[k] != getattr(DEFAULTS, k)}
    if agent.get("cleanup"):
        diff["cleanup_failures"] = agent.get("cleanup_failures")
    ident_planner = (rec.get("identity") or {}).get("planner") or {}
    # records made before the revisit settings were the planner's carry them in their agent settings
    older = {k: agent[k] for k in PLANNER_OPTIONAL.get(ident_planner.get("name"), ()) if k in agent}
    diff.update(setting_diffs({}, older | dict(ident_planner.get("settings") or {}), ident_planner.get("name")))
    # a representation's non-default config fields and the agent's (the ablation label's 'field=value'
    # parts), but not the planner's optional settings: the label says how they differed from the defaults
    # of its time, read from the planner above instead
    optional = {k for ks in PLANNER_OPTIONAL.values() for k in ks}
    diff.update({k: v for k, v in (part.split("=", 1) for part in str(rec.get("ablation", "")).split("-") if "=" in part)
                 if k not in optional})
    # a graph run trained otherwise (latent_dim=32, reward=gt, ...), against the graph-run defaults the
    # committed dev tables were measured under (DEV_VARIANT_DEFAULTS)
    diff.update(variant_diffs(rec.get("variant"), DEV_VARIANT_DEFAULTS))
    return ", ".join(f"{k}={v}" for k, v in sorted(diff.items())) or "default"


# Every committed dev table was measured while φ's d = 8 was the default (eval.jobs.EARLIER_PHI): its rows
# stay labelled against those defaults (the latent-dim check reads `latent_dim=32`, the choice it made). A
# dev check run under today's defaults (d = 32) labels its rows against VARIANT_DEFAULTS instead: set
# this to it then, in the commit that adds such a table.
DEV_VARIANT_DEFAULTS = {**VARIANT_DEFAULTS, **EARLIER_PHI}


def reference(method: str, labels) -> str | None:
    """The setting a method's rows are paired with: 'default', or where the method has no default row (its
    records predate the current default of the greedy walk) its row of the earlier default
    (eval.jobs.earlier_default_label), else None."""
    if "default" in labels:
        return "default"
    earlier = earlier_default_label(method.rpartition("/")[2] or method)
    return earlier if earlier in labels else None


def copy_records(results: Path, task: str, out: Path = OUT) -> None:
    for p in sorted((Path(results) / task).glob("*.jsonl")):
        recs = read_jsonl(p)
        if recs and recs[0].get("episode_set") == "dev":
            write_jsonl_gz(Path(out) / "records" / task / (p.stem + ".jsonl.gz"), compact_records(recs))


def table(task: str, n_boot: int = 2000, out: Path = OUT) -> tuple[str, list[dict]]:
    groups: dict[tuple[str, str], dict[int, dict[int, dict]]] = {}
    files = sorted((Path(out) / "records" / task).glob("*.jsonl.gz"))
    if not files:
        raise SystemExit(f"error: no dev records under {Path(out) / 'records' / task}; run without --table-only first")
    for p in files:
        recs = read_jsonl(p)
        r0 = recs[0]
        groups.setdefault((r0["method"], setting_label(r0)), {})[int(r0["seed"])] = {r["episode"]: r for r in recs}
    rows = []
    refs = {m: reference(m, {lab for m2, lab in groups if m2 == m}) for m, _ in groups}
    for (method, label), by_seed in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] != refs[kv[0][0]],
                                                                          kv[0][1])):
        base = groups.get((method, refs[method]), {})
        seeds = sorted(by_seed)
        row = {"method": method, "setting": label, "seeds": seeds,
               "episodes": sorted({len(v) for v in by_seed.values()})}
        for m in ("success", "spl"):
            g = [{e: episode_metric(r, m) for e, r in by_seed[s].items()} for s in seeds]
            mean, lo, hi = bootstrap_ci(g, n_boot=n_boot)
            row[m] = {"mean": mean, "lo": lo, "hi": hi}
        shared = [s for s in seeds if s in base]
        if label != refs[method] and shared:
            d = [{e: episode_metric(r, "success") - episode_metric(base[s][e], "success")
                  for e, r in by_seed[s].items() if e in base[s]} for s in shared]
            mean, lo, hi = bootstrap_ci(d, n_boot=n_boot)
            row["delta_success"] = {"mean": mean, "lo": lo, "hi": hi, "seeds": shared}
        cl = [r.get("cleanup") for s in seeds for r in list(by_seed[s].values())[:1] if r.get("cleanup")]
        if cl:
            row["cleanup"] = {k: float(np.mean([c[k] for c in cl if c.get(k) is not None]))
                              for k in ("edges_removed", "wall_crossing_before", "wall_crossing_after")
                              if any(c.get(k) is not None for c in cl)}
        if refs[method] not in (None, "default"):
            row["reference"] = refs[method]
        rows.append(row)

    def pct(v):
        return f"{100 * v['mean']:.0f} [{100 * v['lo']:.0f}, {100 * v['hi']:.0f}]"

    def delta(v):
        if v is None:
            return "–"
        word = "better" if v["lo"] > 0 else "worse" if v["hi"] < 0 else "tie"
        return f"{100 * v['mean']:+.0f} [{100 * v['lo']:+.0f}, {100 * v['hi']:+.0f}] {word}"

    where = Path(out).resolve()
    rel = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    flag = "" if where == OUT.resolve() else f" --out {rel}"
    lines = [f"<!-- generated by `python bench/dev_knobs.py --task {task} --table-only{flag}` from "
             f"{rel}/records/{task} -->", "",
             f"### {task}: closed-loop settings on the dev episodes (learned servo)", "",
             "One setting changed at a time from the defaults; success and SPL in %, mean [95 % hierarchical "
             "bootstrap interval]; Δ = paired difference from the default over the same (seed, episode) cells" + (
                 "; a method without a default row (its records predate the current default of the greedy walk) "
                 "is paired with its row of the earlier default instead, " +
                 ", ".join(sorted({f"`{r['reference']}`" for r in rows if r.get("reference")})) if
                 any(r.get("reference") for r in rows) else "") + ".", "",
             "| method | setting | success % | SPL % | Δ success vs default | seeds | clean-up: edges removed, wall-crossing before → after |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        c = r.get("cleanup")
        cs = (f"{c.get('edges_removed', 0):.0f}, {c.get('wall_crossing_before', float('nan')):.1f} → "
              f"{c.get('wall_crossing_after', float('nan')):.1f}") if c else ""
        lines.append(f"| {r['method']} | {r['setting']} | {pct(r['success'])} | {pct(r['spl'])} | "
                     f"{delta(r.get('delta_success'))} | {','.join(map(str, r['seeds']))} | {cs} |")
    return "\n".join(lines) + "\n", rows


def main(argv=None) -> list[dict]:
    import tyro

    cfg = tyro.cli(KnobsConfig, args=argv)
    import sim
    try:
        sim.task_info(cfg.task)
    except sim.UnknownTaskError as e:
        raise SystemExit(f"error: {e}")
    if not cfg.table_only:
        copy_records(evaluate_all(cfg), cfg.task, cfg.out)
    md, rows = table(cfg.task, cfg.n_boot, cfg.out)
    atomic_write_text(Path(cfg.out) / f"{cfg.task}.md", md)
    atomic_write_text(Path(cfg.out) / f"{cfg.task}.json", json.dumps({"config": asdict(cfg) | {"root": None, "results": None, "out": None},
                                                            "rows": rows}, indent=1, default=str) + "\n")
    print(md)
    return rows


if __name__ == "__main__":
    main()
