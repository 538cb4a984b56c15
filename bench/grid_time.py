"""Where the leaderboard grid's wall time goes, and what the whole default grid costs on this machine.

    python bench/grid_time.py --add /tmp/lb/run_timings.json     # keep one `eval/leaderboard.py --run`'s timings
    python bench/grid_time.py                                   # the table from the kept timings

`eval/leaderboard.py --run` writes `<out>/run_timings.json`: per job (`<task>/seed<S>` for the default job,
`<task>/seed<S>-escape-off` / `-cleanup` for the passes after it) the seconds of each stage it ran —
`collect`, `train` (the graph run: local metric, graph, planning game), `rep:<name>` (each baseline that
had to be trained), `inverse_model` (the learned servo) — and `total`; the evaluation is what is left
(`total` minus the stages), and `evaluated`, the results it evaluated (not reused). `--add` keeps those jobs under `leaderboard/timings/<name>.json` (no machine
paths: the jobs, their methods and servos, threads, CPU count, code version); a stage a job did not run
(its output existed) is simply absent, and a job that trained and evaluated nothing (a grid resumed over
finished jobs) is not kept: its seconds measure no stage, and kept they would replace the job's measured run.

The table: one line per kept job (each stage and each method's evaluation from the newest kept run that ran it), then per task the median of each stage over the jobs that ran it and
the projected wall time of that task's default grid (`--seeds` seeds × every stage once, plus the
escape-off pass after each default job; the opt-in clean-up pass is listed, not projected), then the sum over the tasks measured. Tasks without a measured job are listed
as not measured: the projection never guesses them. Written to `leaderboard/timings/grid_time.md`
(rebuilt byte for byte by a test). Last, the headline tier against its budget: one (maze, seed) at
HEADLINE_FRAMES with every grid method, projected the same way, against BUDGET_MIN (issue 29's targets).
"""
from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from collect.atomic import write_text as atomic_write_text  # noqa: E402
from eval.leaderboard import ABLATIONS, ESCAPE_OFF, LeaderboardConfig, applies  # noqa: E402

OUT = ROOT / "leaderboard" / "timings"
# issue 29's budget of the headline tier: wall minutes per (maze, seed) at HEADLINE_FRAMES, every grid method
HEADLINE_FRAMES = 100_000
BUDGET_MIN = {"pointmaze-medium": 60, "pointmaze-large": 60, "pointmaze-giant": 120}
PASSES = (ESCAPE_OFF,)  # the passes the default grid runs after each default job (the clean-up is opt-in)
JOB = re.compile(r"^(?P<task>[^/]+)/seed(?P<seed>\d+)(?:-(?P<tag>.+))?$")


@dataclass
class GridTimeConfig:
    add: tuple[Path, ...] = ()
    """run_timings.json files of `eval/leaderboard.py --run` to keep under leaderboard/timings/ first"""
    name: str | None = None
    """file name (without .json) for a single --add (default: the code version and finish time of its last run)"""
    seeds: int = 3
    """seeds per task in the projected default grid"""
    tasks: tuple[str, ...] = LeaderboardConfig.tasks
    """tasks of the projected default grid (default: those of `eval/leaderboard.py --run`)"""
    out: Path = OUT
    """folder of the kept timings and of grid_time.md"""


NOT_STAGES = ("total", "evaluated")  # a job's fields that are not seconds of a stage


def did_nothing(secs: dict) -> bool:
    """A job that trained nothing and evaluated nothing (every result reused): its time measures no stage.
    `evaluated` (the results evaluated, not reused) is recorded since eval/leaderboard.py counts it; a job
    without it is kept as before."""
    return secs.get("evaluated") == 0 and not any(k not in NOT_STAGES for k in secs)


def parse_job(label: str) -> tuple[str, int, str]:
    m = JOB.match(label)
    if m is None:
        raise ValueError(f"not a grid job label: {label!r} (expected <task>/seed<S>[-<tag>])")
    return m["task"], int(m["seed"]), m["tag"] or "default"


def stages(secs: dict) -> dict[str, float]:
    """A job's seconds per stage, with `evaluate` = total minus the stages it ran."""
    if "total" not in secs:
        raise ValueError(f"a job's timing has no 'total': {secs}")
    out = {k: float(v) for k, v in secs.items() if k not in NOT_STAGES and v is not None}
    out["evaluate"] = round(float(secs["total"]) - sum(out.values()), 1)
    return out


def _int_field(path: Path, r: dict, key: str) -> int:
    """A run's integer field (absent: 1, the value of runs from before it was recorded); anything else
    that is not an integer is an error naming the file."""
    v = r.get(key)
    if v is None:
        return 1
    try:
        return int(v)
    except (TypeError, ValueError):
        raise SystemExit(f"error: {path}: {key} is {v!r}, not an integer") from None


def _check_run(path: Path, r, origin: str) -> list[tuple[tuple[str, int, str], dict[str, float], float]]:
    """One run of a timing file, checked as both `keep` and `load` need it: a dict with `jobs`, each job
    a grid label with a `total`, integer `eval_processes`/`eval_cost_version` (or none); returns per job
    ((task, seed, tag), its stages, its total). Anything else is an error naming the file; `origin` says
    what writes such files."""
    if not isinstance(r, dict) or not isinstance(r.get("jobs"), dict):
        raise SystemExit(f"error: {path}: a run without 'jobs' ({origin})")
    for key in ("eval_processes", "eval_cost_version"):
        _int_field(path, r, key)
    parsed = []
    for label, secs in r["jobs"].items():
        try:
            parsed.append((parse_job(label), stages(secs), float(secs["total"])))
        except (ValueError, TypeError, AttributeError) as e:
            raise SystemExit(f"error: {path}: job {label!r}: {e}") from None
    return parsed


def keep(path: Path, out: Path, name: str | None = None) -> Path:
    """Copy the jobs of one run_timings.json (every run it holds) to out/<name>.json, without paths."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"error: {path}: not a readable run_timings.json ({e})")
    runs = d.get("runs") or [d] if isinstance(d, dict) else [d]
    kept = []
    for r in runs:
        _check_run(path, r, "not written by eval/leaderboard.py --run")
        c = r.get("config") or {}
        jobs = {label: secs for label, secs in r["jobs"].items() if not did_nothing(secs)}
        if not jobs:
            continue
        kept.append({"jobs": jobs, "total_s": r.get("total_s"), "cpu_count": r.get("cpu_count"),
                     "code_version": r.get("code_version"), "finished": r.get("finished"),
                     "threads": c.get("threads"), "methods": c.get("methods"), "servos": c.get("servos"),
                     "ablation_methods": c.get("ablation_methods"),
                     "frames": c.get("frames"),
                     # evaluation processes; runs before eval/leaderboard.py recorded them evaluated in one
                     "eval_processes": _int_field(path, r, "eval_processes"),
                     # eval.closed_loop.EVAL_COST_VERSION; runs before it was recorded: 1
                     "eval_cost_version": _int_field(path, r, "eval_cost_version"),
                     # a run killed midway (eval/leaderboard.py save_partial): the job it was in
                     **({"interrupted": r["interrupted"]} if r.get("interrupted") else {})})
    if not kept:
        raise SystemExit(f"error: {path}: every job reused its results and trained nothing; no timing to keep")
    if name is None:
        last = kept[-1]
        name = f"{last.get('code_version') or 'unknown'}-{(last.get('finished') or 'unknown').replace(':', '')}"
    target = Path(out) / f"{name}.json"
    atomic_write_text(target, json.dumps({"runs": kept}, indent=1, sort_keys=True) + "\n")
    return target


def load(out: Path) -> list[dict]:
    """Every kept job (task, data-set size, seed, tag), made of the kept runs that ran a part of it (the grid is
    often run in parts: the graph run's methods, then the baselines; or run again after a change): each stage's
    seconds are those of the newest run (by its `finished` time) that ran the stage, and each method's
    evaluation is that of the newest run that evaluated it (a run's evaluation shared evenly by the methods it
    evaluated; a default job that evaluated only part of its (method, servo) results, the rest reused, replaces
    that share of each method's earlier evaluation). So a job run again replaces what it ran again, a part
    with other stages or methods adds them,
    and a stage or method the later run did not run keeps its earlier seconds. `total` is the sum: what the
    job costs, every part once. Also the methods evaluated, threads, CPUs, processes and cost version of the
    runs that still count. A run without its data-set size ran the task's `grid_frames`."""
    import sim
    runs = []
    for p in sorted(Path(out).glob("*.json")):
        try:
            d = json.loads(p.read_text())
        except ValueError as e:
            raise SystemExit(f"error: {p}: not valid JSON ({e})")
        for r in d.get("runs", []) if isinstance(d, dict) else ():
            runs.append((p, r, _check_run(p, r, "not kept by bench/grid_time.py --add")))
    ordered = sorted(runs, key=lambda pr: str(pr[1].get("finished") or ""))  # oldest first: the newest wins
    parts: dict[tuple, dict] = {}  # job key -> {"stages": {stage: (run, s)}, "evals": {method: (run, s)}}
    for i, (p, r, parsed) in enumerate(ordered):
        for ((task, seed, tag), secs, total), raw in zip(parsed, r["jobs"].values()):
            frames = r.get("frames") or sim.traits(task).grid_frames  # runs of another size are other jobs
            j = parts.setdefault((task, frames, seed, tag), {"stages": {}, "evals": {}})
            # an ablation job evaluates the run's ablation methods (a run kept before they were: its methods)
            methods = (r.get("ablation_methods") if tag in ABLATIONS else None) or r.get("methods") or [""]
            for k, v in secs.items():
                if k != "evaluate":
                    j["stages"][k] = (i, v)
            # a default job that evaluated only some of its (method, servo) results (the others were reused: a
            # servo trained again, its rows run again) redoes that share of each method's earlier evaluation
            pairs = len(methods) * len(r.get("servos") or ()) if tag == "default" else 0
            done = raw.get("evaluated") if isinstance(raw, dict) else None
            share = min(1.0, done / pairs) if pairs and isinstance(done, int) else 1.0
            for m in methods:
                earlier = j["evals"].get(m, (None, 0.0))[1]
                j["evals"][m] = (i, earlier * (1 - share) + secs["evaluate"] / len(methods))
    out_jobs = []
    for (task, frames, seed, tag) in sorted(parts):
        j = parts[(task, frames, seed, tag)]
        used = sorted({i for i, _ in j["stages"].values()} | {i for i, _ in j["evals"].values()})
        stages = {k: round(v, 1) for k, (_, v) in j["stages"].items()}
        stages["evaluate"] = round(sum(v for _, v in j["evals"].values()), 1)
        rs = [(ordered[i][0], ordered[i][1]) for i in used]
        out_jobs.append({
            "task": task, "frames": frames, "seed": seed, "tag": tag, "stages": stages,
            "total": sum(v for _, v in j["stages"].values()) + sum(v for _, v in j["evals"].values()),
            "methods": [m for m in j["evals"] if m], "runs": len(used),
            "threads": "/".join(sorted({str(r.get("threads")) for _, r in rs})),
            "cpu_count": "/".join(sorted({str(r.get("cpu_count")) for _, r in rs})),
            "eval_processes": max(_int_field(p, r, "eval_processes") for p, r in rs),
            "eval_cost_version": max(_int_field(p, r, "eval_cost_version") for p, r in rs)})
    return out_jobs


def at_default_size(j: dict) -> bool:
    """Whether a kept job ran its task's default data-set size (`grid_frames`; a job without a size did)."""
    import sim
    return j.get("frames") in (None, sim.traits(j["task"]).grid_frames)


def job_label(j: dict) -> str:
    """`<task> seed <S> <tag>`, with the data-set size after the task where it is not the task's `grid_frames`."""
    from eval.summary import frames_label
    size = "" if at_default_size(j) else f" {frames_label(j['frames'])}"
    return f"{j['task']}{size} seed {j['seed']} {j['tag']}"


def fmt(s: float | None) -> str:
    if s is None:
        return "–"
    return f"{s / 60:.1f}"


def project(jobs: list[dict], tasks, seeds: int, frames: int | None = None) -> tuple[dict[str, dict], float | None]:
    """Per task: the median seconds of each stage (over its jobs that ran it; each pass of PASSES as one
    stage; evaluations as seconds per method evaluated, times the number of methods any kept job
    evaluated) and the projected default-grid wall time = seeds × their sum. Evaluations come only from
    the jobs that evaluated with the most processes any kept job used (the grid's default: the CPU cores),
    and of those only from the jobs of the newest evaluation cost version among the jobs they are taken
    from (eval.closed_loop.EVAL_COST_VERSION: a later evaluation code that is cheaper supersedes the
    earlier timings; a task whose jobs all predate it keeps its own).
    A stage that some task's jobs ran but this task's did not (e.g. its graph run was trained in an
    earlier, unkept run) is taken from the median over the other tasks of its family (sim.traits: a rope
    episode costs about 16 point-mass ones), else over every task, and named in `borrowed`. A task is
    projected for the methods that apply to it (`eval.leaderboard.applies`: no gt-greedy on the rope). Only
    jobs at their task's default data-set size (`grid_frames`) are projected or borrowed from; with `frames`,
    only the jobs of that size (the headline tier's budget: HEADLINE_FRAMES).
    Returns (per task, total over the measured tasks, or None when none is measured)."""
    import sim
    jobs = [j for j in jobs if (at_default_size(j) if frames is None else j.get("frames") == frames)]
    methods = sorted({m for j in jobs for m in j["methods"]})
    procs = max((j["eval_processes"] for j in jobs), default=1)

    def parts_of(js):  # evaluations per method evaluated (jobs evaluate different numbers of methods)
        parts: dict[str, list[float]] = {}
        ver = max((j["eval_cost_version"] for j in js if j["eval_processes"] == procs), default=1)
        for j in js:
            n = max(len(j["methods"]), 1)
            evals = j["eval_processes"] == procs and j["eval_cost_version"] == ver
            if j["tag"] == "default":
                for k, v in j["stages"].items():
                    if k != "evaluate":
                        parts.setdefault(k, []).append(v)
                    elif evals:
                        parts.setdefault(k, []).append(v / n)
            elif j["tag"] in PASSES and evals:
                parts.setdefault(f"pass:{j['tag']}", []).append(j["total"] / n)
        return parts

    def seconds(k, v, n):  # a stage's projected seconds: the evaluations for the task's n methods
        return v * n if k == "evaluate" or k.startswith("pass:") else v

    everywhere = parts_of(jobs)
    per = {}
    for task in tasks:
        mine = [j for j in jobs if j["task"] == task]
        if not mine:
            continue
        parts = parts_of(mine)
        kin = parts_of([j for j in jobs if sim.traits(j["task"]).family == sim.traits(task).family])
        borrowed = sorted(set(everywhere) - set(parts))
        own = [m for m in methods if applies(m, task)]
        med = {k: seconds(k, float(np.median(parts.get(k) or kin.get(k) or everywhere[k])), len(own))
               for k in sorted(set(parts) | set(borrowed))}
        per[task] = {"stages": med, "per_seed": sum(med.values()), "grid": seeds * sum(med.values()),
                     "jobs": len(mine), "borrowed": borrowed, "methods": own, "eval_processes": procs}
    total = sum(p["grid"] for p in per.values()) if per else None
    return per, total


def table(cfg: GridTimeConfig) -> str:
    jobs = load(cfg.out)
    if not jobs:
        raise SystemExit(f"error: no kept timings under {cfg.out}; add one with --add <out>/run_timings.json")
    cols = sorted({k for j in jobs for k in j["stages"]} - {"evaluate"}, key=lambda k: (k != "collect", k != "train", k))
    cols.append("evaluate")
    lines = ["# Where the grid's wall time goes", "",
             "Built by `python bench/grid_time.py` from the timings of `eval/leaderboard.py --run` kept in "
             "`leaderboard/timings/` (minutes; a stage a job did not run — its output existed — is `–`; "
             "`evaluate` = the job's wall time minus its stages: every method on the test episodes, both servos).", "",
             "| job | methods | threads | CPUs | eval procs | eval cost v | " + " | ".join(cols) + " | total |",
             "|---|---|---|---|---|---|" + "---|" * len(cols) + "---|"]
    for j in jobs:
        cells = [fmt(j["stages"].get(c)) for c in cols]
        lines.append(f"| {job_label(j)} | {len(j['methods'])} | {j['threads']} | {j['cpu_count']} | {j['eval_processes']} | {j['eval_cost_version']} | "
                     + " | ".join(cells) + f" | {fmt(j['total'])} |")
    per, total = project(jobs, cfg.tasks, cfg.seeds)
    lines += ["", f"## The default grid, projected ({cfg.seeds} seeds per task)", "",
              "Per task: the median of each stage over the kept jobs that ran it (at the task's default data-set "
              "size; a job of another size names it after the task above), summed per seed, times "
              f"{cfg.seeds}; the evaluations and passes as the median seconds per method evaluated, times the "
              f"methods the kept jobs evaluated that apply to the task "
              f"({', '.join(sorted({m for q in per.values() for m in q['methods']}))}; gt-greedy needs the agent's position), "
              f"from the jobs that evaluated with {next(iter(per.values()))['eval_processes'] if per else 1} process(es) "
              "and, of those, the task's newest evaluation cost version (`eval cost v`: a later, cheaper evaluation code "
              "supersedes the earlier timings). "
              "A stage a task's kept jobs did not run is borrowed from the other tasks of its family, else from every task. "
              "Run one job at a time (`--threads 2` on a 2-core machine); jobs run side by side "
              "share the cores and are not faster in total.", "",
              "| task | kept jobs | methods | per seed (min) | grid (h) | largest stages |", "|---|---|---|---|---|---|"]
    for task in cfg.tasks:
        if task not in per:
            lines.append(f"| {task} | 0 | – | not measured | not measured | |")
            continue
        p = per[task]
        big = largest(p)
        if p["borrowed"]:
            big += f"; from other tasks: {', '.join(p['borrowed'])}"
        lines.append(f"| {task} | {p['jobs']} | {len(p['methods'])} | {p['per_seed'] / 60:.1f} | {p['grid'] / 3600:.2f} | {big} |")
    missing = [t for t in cfg.tasks if t not in per]
    lines += ["", f"Measured tasks together: **{total / 3600:.2f} h**" + (
        f"; not measured: {', '.join(missing)}." if missing else ".") if total is not None else "No task measured."]
    return "\n".join(lines + budget_lines(jobs)) + "\n"


def largest(p: dict, n: int = 4) -> str:
    """A projected task's n largest stages: 'stage minutes (share of a seed)', largest first."""
    top = sorted(p["stages"].items(), key=lambda kv: -kv[1])[:n]
    return ", ".join(f"{k} {v / 60:.1f} min ({100 * v / p['per_seed']:.0f} %)" for k, v in top)


def budget_lines(jobs: list[dict]) -> list[str]:
    """The headline tier against its budget (BUDGET_MIN): one (maze, seed) at HEADLINE_FRAMES with every grid
    method, projected as the default grid is (`project(..., frames=HEADLINE_FRAMES)`), within or over."""
    from eval.summary import frames_label
    per, _ = project(jobs, tuple(BUDGET_MIN), 1, frames=HEADLINE_FRAMES)
    size = frames_label(HEADLINE_FRAMES)
    lines = ["", f"## The headline tier against its budget (the mazes at {size} frames, one seed)", "",
             f"Per maze: one (maze, seed) of the grid at {size} frames, projected as above from the kept jobs of that "
             "size only: every stage once, the evaluations of every grid method that applies (both servos) and the "
             "escape-off pass. A job kept in parts (the baselines, then the graph run's methods run again after a change "
             "of φ) takes each stage and each method's evaluation from the newest part that ran it. The budget is issue 29's (60 min for medium and large, 120 for giant); over "
             "it, the largest stage is the one to make cheaper.", "",
             "| maze | kept jobs | methods | per seed (min) | budget (min) | verdict | largest stages |",
             "|---|---|---|---|---|---|---|"]
    for task, budget in BUDGET_MIN.items():
        if task not in per:
            lines.append(f"| {task} | 0 | – | not measured | {budget} | – | |")
            continue
        p = per[task]
        m = p["per_seed"] / 60
        verdict = "within" if m <= budget else f"**over by {m - budget:.1f} min**"
        big = largest(p) + (f"; from other mazes: {', '.join(p['borrowed'])}" if p["borrowed"] else "")
        lines.append(f"| {task} | {p['jobs']} | {len(p['methods'])} | {m:.1f} | {budget} | {verdict} | {big} |")
    return lines


def main(argv=None) -> str:
    import tyro

    cfg = tyro.cli(GridTimeConfig, args=argv)
    if cfg.name is not None and len(cfg.add) != 1:
        raise SystemExit("error: --name names a single --add")
    for p in cfg.add:
        print(f"[grid_time] kept {p} as {keep(p, cfg.out, cfg.name)}")
    text = table(cfg)
    atomic_write_text(Path(cfg.out) / "grid_time.md", text)
    print(text)
    return text


if __name__ == "__main__":
    main()
