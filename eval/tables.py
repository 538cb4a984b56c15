"""Table formatting shared by the leaderboard's markdown, its summary and the web page: the order
methods are shown in, the order tasks are shown in (by tier), cell formats and row labels.

Nothing here reads records or writes files; eval/leaderboard.py, eval/summary.py and eval/webpage.py
import it (none of them imports another's private names).
"""
from __future__ import annotations

import json

import numpy as np

# display order: these representations first (the rest alphabetically after them), then reference planners
REP_ORDER = ("plan2vec", "local-metric", "vae", "crl", "hilp", "qrl")
PLANNER_ORDER = ("greedy", "interp")
REFERENCE_ORDER = ("dijkstra", "gt-greedy", "oracle", "random")


def method_sort_key(method: str) -> tuple:
    rep, _, planner = method.rpartition("/")
    if not rep:
        return (2, REFERENCE_ORDER.index(method) if method in REFERENCE_ORDER else 99, "", method)
    known = REP_ORDER.index(rep) if rep in REP_ORDER else len(REP_ORDER)
    return (0 if rep in REP_ORDER else 1, known, rep, PLANNER_ORDER.index(planner) if planner in PLANNER_ORDER else 9)


YARDSTICKS = ("gt-greedy", "oracle", "random")  # privileged or reference rows, set apart in the summary


def task_sort_key(task: str) -> tuple:
    """Tasks in tier order (mazes, rooms, rope: sim.registry.task_order), then by name."""
    from sim.registry import task_order
    return (*task_order(task), task)


def servo_cell(r: dict) -> str:
    """The servo column: 'learned' for the task's current default pairs, else the pair range it was
    trained on."""
    from eval.inverse_model import default_k_max
    ks = r.get("servo_pairs_k_max") or []
    if r["servo"] != "learned" or not ks or ks == [default_k_max(r["task"])]:
        return r["servo"]
    return f"learned (pairs k ≤ {max(ks)})"


def fmt_ci(v: dict, digits: int = 2, pct: bool = False) -> str:
    if not np.isfinite(v["mean"]):
        return "–"
    k = 100 if pct else 1
    d = 0 if pct else digits
    return f"{v['mean'] * k:.{d}f} [{v['lo'] * k:.{d}f}, {v['hi'] * k:.{d}f}]"


def fmt_plain(x: float, digits: int) -> str:
    return f"{x:.{digits}f}" if np.isfinite(x) else "–"


def has_improvement(task: str) -> bool:
    """Show the normalised improvement for manipulation tasks (their partial progress matters)."""
    import sim
    try:
        return sim.traits(task).family == "manipulation"
    except sim.UnknownTaskError:
        return True


def differing(rows: list[dict], field: str) -> list[str]:
    """The keys of the dict `field` whose values differ among `rows`."""
    vals = [q.get(field) or {} for q in rows]
    keys = sorted({k for v in vals for k in v})
    return [k for k in keys if len({json.dumps(v.get(k), sort_keys=True) for v in vals}) > 1]


def row_label(r: dict, rs: list[dict]) -> str:
    """A row's label among the rows `rs` of its table: the method, plus the data-set size where the method
    appears at several, the agent settings that differ where under several protocols (the protocol hash
    when no agent setting differs, e.g. another success radius), the planner settings that differ, and
    the representation config hash where with several configs."""
    same = [q for q in rs if (q["method"], q["servo"], q.get("ablation")) == (r["method"], r["servo"], r.get("ablation"))]
    label = r["method"]
    if len({tuple(q.get("data_frames") or ()) for q in same}) > 1:
        label += f" ({','.join(map(str, r.get('data_frames') or ()))} frames)"
    def settings(field: str, keys: list[str]) -> str:
        d = r.get(field) or {}
        return " (" + ", ".join(f"{k}={d.get(k)}" for k in keys) + ")"

    if len({q.get("protocol_hash") for q in same}) > 1:  # named by the agent settings that differ, if any
        diff = differing(same, "agent")
        label += settings("agent", diff) if diff else f" (protocol {str(r.get('protocol_hash'))[:8]})"
    if len({json.dumps(q.get("planner_settings") or {}, sort_keys=True) for q in same}) > 1:
        label += settings("planner_settings", differing(same, "planner_settings"))
    if len({q.get("representation_config_hash") for q in same}) > 1:
        label += f" (config {str(r.get('representation_config_hash'))[:8]})"
    return label


def labels(rs: list[dict]) -> dict[int, str]:
    return {i: row_label(r, rs) for i, r in enumerate(rs)}


def tier_of(task: str) -> str:
    """The tier a task belongs to (sim.task_info(task).tier), '' for an id the registry does not know."""
    import sim
    try:
        return sim.task_info(task).tier
    except sim.UnknownTaskError:
        return ""
