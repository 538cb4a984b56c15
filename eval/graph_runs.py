"""φ's own graph-planning score beside the closed loop, for the default and the ablation rows of Plan2Vec.

A graph run's folder (python -m plan2vec.train) is not committed; its `summary.json` holds φ's graph-planning
score (greedy on V over the graph, from 500 held-out start/goal pairs: docs/PLAN2VEC_FIGURES.md). So that the
ablation table rebuilds from committed files alone, the score of every graph run behind the committed
plan2vec records is kept in `leaderboard/records/graph_runs.json`, one entry per φ, keyed by the
`files_hash` of the records' representation (the hash of the run's local metric, graph, φ and node latents,
eval.representations.graph_run_files_hash: a retrained run is another entry):

    python eval/leaderboard.py --commit-records results/   adds the runs of the records it commits
    python eval/leaderboard.py --graph-runs                adds those of every committed record whose run
                                                           folder is on this machine

An entry is added only when the folder's files still hash to the record's `files_hash`. The table
(`table_rows`, `block`): per task and data-set size, the default row of plan2vec/greedy and each of its
ablation rows (reward, value iteration, latent dim) with φ's score per seed and the
closed-loop success (test episodes, learned servo of the current version), in leaderboard.json
(`graph_runs`) and as a generated block in docs/PLAN2VEC_FIGURES.md.
"""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

FILE = "graph_runs.json"
START = "<!-- graph-runs:start -->"
END = "<!-- graph-runs:end -->"
ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "PLAN2VEC_FIGURES.md"
METHOD = "plan2vec/greedy"  # the row whose closed loop stands beside φ's score
ORDER = ("default", "rgt", "rlocal_metric", "soft", "d2", "d16")  # the table's row order (others after, by name)


class GraphRunsError(ValueError):
    """A graph_runs.json that cannot be read; the message names the file and the problem."""


def entry_from_run(run_dir: Path) -> dict | None:
    """The committed fields of a finished graph run's summary.json (None when it has none)."""
    p = Path(run_dir) / "summary.json"
    if not p.is_file():
        return None
    try:
        s = json.loads(p.read_text())
    except ValueError as e:
        raise GraphRunsError(f"{p}: not JSON ({e})") from None
    g = s.get("graph_planning_success") or {}
    ref = s.get("reference_state_latents") or {}
    if "success" not in g:
        return None
    keep = ("success", "success_plain", "success_slack")
    return {"run": Path(run_dir).name, "task": s.get("task"), "data_frames": s.get("n_frames"),
            "n_nodes": s.get("n_nodes"), "seed": s.get("seed"), "reward": s.get("reward"),
            "variant": s.get("variant"), "latent_dim": s.get("latent_dim"),
            "phi": {**{k: g.get(k) for k in keep}, "horizon": g.get("horizon"), "slack": g.get("slack"),
                    "n_pairs": g.get("n_pairs")},
            "state_latents": {k: ref.get(k) for k in keep},
            "updates": s.get("steps"), "hop_range_p99": ((s.get("budget") or {}).get("hop_range") or {}).get("p99"),
            "value_iteration_s": (s.get("seconds") or {}).get("value_iteration")}


def load(root: Path) -> dict:
    """{files_hash: entry} of `root`/graph_runs.json ({} when there is none)."""
    p = Path(root) / FILE
    if not p.exists():
        return {}
    try:
        js = json.loads(p.read_text())
    except ValueError as e:
        raise GraphRunsError(f"{p}: not JSON ({e}); restore it with git or rebuild it with "
                             "`python eval/leaderboard.py --graph-runs`") from None
    if not isinstance(js, dict) or not all(isinstance(v, dict) and "phi" in v for v in js.values()):
        raise GraphRunsError(f"{p}: expected {{files_hash: {{..., 'phi': {{...}}}}}}")
    return js


def _plan2vec_hash(rec: dict) -> str | None:
    rep = (rec.get("identity") or {}).get("representation") or {}
    return rep.get("files_hash") if rep.get("name") == "plan2vec" else None


def entries_of(records: list[list[dict]]) -> dict:
    """{files_hash: entry} for the plan2vec results among `records` (one list per result file) whose run
    folder is on this machine with the same files."""
    from eval.representations import graph_run_files_hash
    out, seen = {}, set()
    for recs in records:
        if not recs:
            continue
        fh, run = _plan2vec_hash(recs[0]), recs[0].get("run")
        if not fh or not run or (fh, run) in seen:
            continue
        seen.add((fh, run))
        if Path(run).is_dir() and graph_run_files_hash("plan2vec", Path(run)) == fh:
            e = entry_from_run(Path(run))
            if e is not None:
                out[fh] = e
    return out


def add(root: Path, records: list[list[dict]]) -> int:
    """Add the entries of `records` to `root`/graph_runs.json (atomically); returns how many were new."""
    from eval.common import atomic_write_json
    old = load(root)
    new = {k: v for k, v in entries_of(records).items() if k not in old}
    if new:
        atomic_write_json(Path(root) / FILE, dict(sorted({**old, **new}.items())))
    return len(new)


def _label(rec: dict) -> str:
    from eval.jobs import variant_label
    return variant_label(SimpleNamespace(variant=rec.get("variant") or {}), None)


def table_rows(by_key: dict, rows: list[dict], graph_runs: dict, runs_on_disk: bool = False) -> list[dict]:
    """The table's rows: per (task, data-set size), the default row of plan2vec/greedy (test episodes, learned
    servo of the task's current version) and every ablation row of a graph-run setting, each with φ's
    score per seed (None where graph_runs.json has no entry; `runs_on_disk`: then read the run folder, for
    a results root that is not committed) and the closed-loop success interval of the leaderboard row."""
    from eval.aggregate import row_ablation, servo_pairs
    from eval.inverse_model import default_k_max
    from eval.tables import task_sort_key
    found: dict[tuple, dict] = {}
    for key, by_seed in by_key.items():
        r0 = next(iter(by_seed.values()))[0]
        if (r0["method"] != METHOD or r0["servo"] != "learned" or r0.get("episode_set", "test") != "test"
                or servo_pairs(r0) != default_k_max(r0["task"])):
            continue
        label = row_ablation(r0)
        if label != _label(r0):  # a closed-loop setting or pass (escape-off, clean-up), not a graph-run variant
            continue
        cell = (r0["task"], r0.get("data_frames"), label)
        if cell in found and len(found[cell]["by_seed"]) >= len(by_seed):
            continue
        found[cell] = {"by_seed": by_seed, "key": key}
    out = []
    for (t, f, lab), v in sorted(found.items(),
                                 key=lambda cv: (task_sort_key(cv[0][0]), cv[0][1] or 0,
                                                 ORDER.index(cv[0][2]) if cv[0][2] in ORDER else len(ORDER),
                                                 cv[0][2])):
        seeds = sorted(v["by_seed"])
        phi = []
        for s in seeds:
            r0 = v["by_seed"][s][0]
            e = graph_runs.get(_plan2vec_hash(r0) or "")
            if e is None and runs_on_disk:
                e = entries_of([v["by_seed"][s]]).get(_plan2vec_hash(r0))
            phi.append(e)
        row = next((r for r in rows if r["task"] == t and r["method"] == METHOD and r["servo"] == "learned"
                    and r.get("episode_set", "test") == "test" and r["ablation"] == lab
                    and (r.get("data_frames") or [None])[0] == f and r.get("seeds") == seeds
                    and r.get("servo_pairs_k_max") == [default_k_max(t)]), None)
        r0 = v["by_seed"][seeds[0]][0]
        var = r0.get("variant") or {}
        out.append({"task": t, "data_frames": f, "ablation": lab, "seeds": seeds,
                    "reward": var.get("reward"), "value_iteration": var.get("value_iteration"),
                    "latent_dim": var.get("latent_dim"),
                    "phi": [None if e is None else e["phi"]["success"] for e in phi],
                    "phi_slack": [None if e is None else e["phi"]["success_slack"] for e in phi],
                    "phi_plain": [None if e is None else e["phi"]["success_plain"] for e in phi],
                    "state_latents": [None if e is None else e["state_latents"]["success"] for e in phi],
                    "success": None if row is None else {k: row["success"][k] for k in ("mean", "lo", "hi")}})
    return out


def _scores(xs: list) -> str:
    return " / ".join("–" if x is None else f"{x:.2f}" for x in xs)


def block(table: list[dict]) -> str:
    """docs/PLAN2VEC_FIGURES.md's generated block (markers included)."""
    from eval.jobs import VARIANT_DEFAULTS
    from eval.summary import frames_label
    out = [START, "<!-- generated by `python eval/leaderboard.py` from leaderboard/records and "
           f"leaderboard/records/{FILE}; do not edit -->", ""]
    if not table:
        return "\n".join(out + ["No rows of plan2vec/greedy are committed yet.", END])
    out += ["φ's graph-planning success per seed (500 held-out pairs, greedy on V avoiding revisits, 50 hops; "
            "'2× hops': each pair within twice its optimal hops; '–': the run's score is not in "
            f"leaderboard/records/{FILE}) beside the closed loop of plan2vec/greedy (success % on the test "
            "episodes, learned servo: mean [95 % bootstrap interval] over the seeds). The default row is the "
            f"binary reward (1 per hop) with hard value iteration and d = {VARIANT_DEFAULTS['latent_dim']}.", "",
            "| task | frames | row | reward | value iteration | d | seeds | φ, 50 hops | φ, 2× hops | "
            "φ, memoryless | GT positions, 50 hops | closed loop |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        s = r["success"]
        loop = "–" if s is None else f"{100 * s['mean']:.0f} [{100 * s['lo']:.0f}, {100 * s['hi']:.0f}]"
        out.append(f"| {r['task']} | {frames_label(r['data_frames'])} | {r['ablation']} | {r['reward']} | "
                   f"{r['value_iteration']} | {r['latent_dim']} | {','.join(map(str, r['seeds']))} | "
                   f"{_scores(r['phi'])} | {_scores(r['phi_slack'])} | {_scores(r['phi_plain'])} | "
                   f"{_scores(r['state_latents'])} | {loop} |")
    out.append(END)
    return "\n".join(out)

