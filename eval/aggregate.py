"""Aggregation: result records → leaderboard rows and paired comparisons.

Reads records, never file names: every record carries its identity (eval.closed_loop.identity). A row is
one eval.aggregate.row_key; its seeds are the records' seeds, and results that differ in any part of the
key never pool. Intervals: the 95 % hierarchical bootstrap of eval.scoring.bootstrap_ci.
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from eval import ogbench_tasks
from eval.common import read_jsonl
from eval.scoring import bootstrap_ci, episode_metric
from eval.tables import method_sort_key, tier_of

ROW_METRICS = ("success", "spl", "steps_success", "final_distance", "improvement", "plan_ms", "plan_ms_episode",
               "localise_ms")

def row_ablation(rec: dict) -> str:
    """The record's ablation label with its non-default closed-loop settings (`--min-separation 1.5`,
    `--dijkstra-weight hops`, ...) appended: one default row per (task, data-set size, method, servo), and a
    setting variant is an ablation row named by its setting (records written before the label carried the
    settings get them here). Its graph-run parts are made anew from the record's `variant` under today's
    defaults (eval.jobs.relabel_variant; only φ's methods carry φ's settings)."""
    from eval.jobs import PHI_REPRESENTATION, relabel_variant, setting_diffs
    label = rec.get("ablation", "default")
    if "variant" in rec:  # its graph-run parts under today's defaults (a d = 8 record of φ is 'd8' since d = 32)
        label = relabel_variant(label, rec["variant"], rec.get("representation") == PHI_REPRESENTATION)
    ident_planner = (rec.get("identity") or {}).get("planner") or {}
    planner = ident_planner.get("settings") or {}
    have = label.split("-")
    diffs = setting_diffs(rec.get("agent") or {}, planner, ident_planner.get("name") or rec.get("planner"))
    missing = [f"{k}={v}" for k, v in sorted(diffs.items())
               if f"{k}={v}" not in have]
    if not missing:
        return label
    return "-".join(([] if label == "default" else [label]) + missing)


def row_key(rec: dict) -> tuple:
    """What makes two results one row (differing only in seed): read from the record's identity, the
    data-set size (a method at 100k and at 1M frames is two rows) and, for the learned servo, the range of
    its inverse model's training pairs (a row made with an earlier servo is not pooled with a re-run). A
    graph run's config hash is read through eval.representations.row_config_hash (a budget the rule set is
    the rule, whatever number it gave)."""
    from eval.representations import row_config_hash
    ident = rec.get("identity") or {}
    rep = ident.get("representation") or {}
    return (rec["task"], rec["method"], rec["servo"], row_ablation(rec), row_config_hash(rep),
            json.dumps((ident.get("planner") or {}).get("settings", {}), sort_keys=True),
            rec.get("protocol_hash"), rec.get("episodes_fingerprint"), rec.get("episode_set", "test"),
            rec.get("data_frames"), servo_pairs(rec))


def load_results(results: Path) -> dict[tuple, dict[int, list[dict]]]:
    """{row key: {seed: records}} from every result JSONL under `results` (its records' identities; file
    names are not read). Files without an identity (older versions) are skipped with a warning."""
    rows: dict[tuple, dict[int, list[dict]]] = defaultdict(dict)
    where: dict[tuple, Path] = {}
    files = sorted(list(Path(results).glob("*/*.jsonl")) + list(Path(results).glob("*/*.jsonl.gz")))
    for p in files:
        recs = read_jsonl(p)
        if not recs:
            continue
        r0 = recs[0]
        if "identity" not in r0 or "result_key" not in r0:
            print(f"[leaderboard] warning: {p} has no result identity (written by an older version); skipped")
            continue
        if any(r.get("result_key") != r0["result_key"] for r in recs):
            raise ValueError(f"{p}: records of different results in one file")
        key = row_key(r0)
        seed = int(r0["seed"])
        if seed in rows[key]:
            raise ValueError(f"{p}: seed {seed} of row {key[:4]} also in {where[key + (seed,)]}")
        rows[key][seed] = recs
        where[key + (seed,)] = p
    return rows


def _planner(by_seed: dict[int, list[dict]]) -> str | None:
    return next(iter(by_seed.values()))[0].get("planner")


def servo_pairs(rec: dict) -> int | None:
    """k_max of the training pairs of a learned-servo record's inverse model. Records written before the
    field carry the default of their time: 4 for the point mass, 1 for the rope's pick-and-place model."""
    if rec.get("servo") != "learned":
        return None
    if rec.get("servo_pairs_k_max") is not None:
        return int(rec["servo_pairs_k_max"])
    import sim
    return 1 if sim.traits(rec["task"]).inverse_model == "heatmap" else 4


def _sorted_set(values) -> list:
    return sorted({v for v in values if v is not None}, key=str)


def aggregate_row(key: tuple, by_seed: dict[int, list[dict]], n_boot: int = 2000, boot_seed: int = 0) -> dict:
    task, method, servo, ablation, cfg_hash, planner_settings, proto, ep_fp, ep_set, _frames, _pairs = key
    seeds = sorted(by_seed)
    allrecs = [r for s in seeds for r in by_seed[s]]
    r0 = allrecs[0]
    row = {"task": task, "method": method, "representation": r0.get("representation"),
           "planner": r0.get("planner"), "servo": servo, "ablation": ablation,
           "representation_config_hash": cfg_hash, "planner_settings": json.loads(planner_settings),
           "protocol_hash": proto, "protocol": r0.get("protocol"), "episode_set": ep_set,
           "episodes_fingerprint": ep_fp, "agent_key": r0.get("agent_key"), "agent": r0.get("agent"),
           "seeds": seeds, "n_seeds": len(seeds), "episodes_per_seed": sorted({len(by_seed[s]) for s in seeds}),
           "data_frames": _sorted_set(r.get("data_frames") for r in allrecs),
           "graph": _sorted_set(r.get("graph") for r in allrecs),
           "n_nodes": _sorted_set(r.get("n_nodes") for r in allrecs),
           "code_version": _sorted_set((r.get("code") or {}).get("eval") or r.get("code_version") for r in allrecs),
           "code_train": _sorted_set((r.get("code") or {}).get("train") for r in allrecs),
           "seeds_of_parts": {str(s): by_seed[s][0].get("seeds") for s in seeds},
           "threads": {str(s): by_seed[s][0].get("threads") for s in seeds},
           "train_seconds": {str(s): by_seed[s][0].get("train_seconds") for s in seeds},
           "episodes_version": _sorted_set(r.get("episodes_version") for r in allrecs),
           "variant": r0.get("variant", {}),
           "servo_pairs_k_max": _sorted_set(servo_pairs(r) for r in allrecs)}
    for m in ROW_METRICS:
        groups = [{r["episode"]: episode_metric(r, m) for r in by_seed[s]} for s in seeds]
        mean, lo, hi = bootstrap_ci(groups, n_boot=n_boot, seed=boot_seed)
        row[m] = {"mean": mean, "lo": lo, "hi": hi}
        row[m]["per_seed"] = [float(np.nanmean(list(g.values()))) if np.isfinite(list(g.values())).any()
                              else float("nan") for g in groups]
    # median over (seed, episode) of each episode's median decision time (committed records keep the
    # per-episode summary, not every decision's time)
    med = np.array([(r.get("plan_ms") or {}).get("median", np.nan) for r in allrecs], dtype=np.float64)
    med = med[np.isfinite(med)]
    row["plan_ms_median_per_decision"] = float(np.median(med)) if med.size else float("nan")
    ts = [v for v in row["train_seconds"].values() if v is not None]
    row["train_seconds_mean"] = float(np.mean(ts)) if ts else float("nan")
    if ogbench_tasks.applies(task):
        row[ogbench_tasks.FIELD] = ogbench_tasks.success_by_task(by_seed, n_boot, boot_seed)
    return row


def aggregate(results: Path, n_boot: int = 2000, boot_seed: int = 0, by_key: dict | None = None) -> list[dict]:
    """One row per key of load_results(results) (or of `by_key`, the records already loaded)."""
    rows = [aggregate_row(k, v, n_boot, boot_seed) for k, v in (by_key or load_results(results)).items()]
    rows.sort(key=lambda r: (r["task"], r["episode_set"] != "test", r["ablation"] != "default", r["ablation"],
                             r["servo"], method_sort_key(r["method"]), min(r["data_frames"] or [0]),
                             r["protocol_hash"] or ""))
    return rows


# ---------------------------------------------------------------------------------------------
# paired comparisons: does plan2vec's planning game beat each other representation on the same episodes?
COMPARE = "plan2vec/greedy"
COMPARE_WITH = ("hilp/greedy", "crl/greedy", "qrl/greedy", "vae/greedy", "local-metric/greedy", "dijkstra")


# does planning (on a graph, or with a temporal distance) beat greedy descent of an image similarity? Asked on
# the rope's tiers, where the far goals were made for it (docs/ROPE.md, "The far-goal tier")
PLANNERS_VS_DESCENT = tuple((a, b) for a in ("plan2vec/greedy", "dijkstra", "hilp/greedy", "qrl/greedy", "crl/greedy")
                            for b in ("vae/greedy", "local-metric/greedy"))


def comparisons(results: Path, n_boot: int = 2000, boot_seed: int = 0, a_method: str = COMPARE,
                others: tuple[str, ...] = COMPARE_WITH, servo: str = "learned",
                pairs: tuple[tuple[str, str], ...] | None = None, tier: str | None = None,
                by_key: dict | None = None) -> list[dict]:
    """Per task: `a_method` − each of `others` in success and SPL (points), paired by seed and episode;
    with `pairs`, a − b for each (a, b) of them instead; with `tier`, only that tier's tasks; `by_key`: the
    records already loaded (load_results(results)).

    Only rows of one protocol, episode set (test), servo and default settings are paired, on the seeds
    both have; per (seed, episode) the difference of the two outcomes, then the same hierarchical
    bootstrap as the rows (seeds, then episode ids jointly). 'ahead'/'behind' when the interval excludes 0."""
    from eval.jobs import EARLIER_PHI, earlier_default_label, earlier_phi_labels
    by_key = by_key or load_results(results)
    want = tuple(pairs) if pairs is not None else tuple((a_method, b) for b in others)
    # a method with several rows (other representation configs) is compared row by row, never pooled; a
    # greedy planner's rows of its earlier default walk (eval.jobs.earlier_default_label) pair only with
    # rows of that walk ("earlier"), the current default's with the current ones; a planner without that
    # setting is the same under both
    # rows of φ's earlier default (eval.jobs.EARLIER_PHI, 'd8') stand in for a φ method without a default row
    # in a group, tagged and flagged "phi": "earlier"
    groups: dict[tuple, dict[str, list[tuple[str, dict[int, list[dict]]]]]] = defaultdict(lambda: defaultdict(list))
    stand_in: dict[tuple, dict[str, list[tuple[str, dict[int, list[dict]]]]]] = defaultdict(lambda: defaultdict(list))
    for key, by_seed in sorted(by_key.items(), key=lambda kv: str(kv[0])):
        task, method, sv, abl, cfg_hash, _, proto, fp, ep_set, frames, pairs = key
        if tier is not None and tier_of(task) != tier:
            continue
        if sv != servo or ep_set != "test":
            continue
        earlier = earlier_default_label(_planner(by_seed))
        phi = earlier_phi_labels(method, _planner(by_seed))
        into = groups
        if abl == "default":
            rules = ("current",) if earlier else ("current", "earlier")
        elif earlier is not None and abl == earlier:
            rules = ("earlier",)
        elif phi and abl == phi[0]:
            rules, into = ("current",) if earlier else ("current", "earlier"), stand_in
        elif len(phi) > 1 and abl == phi[1]:
            rules, into = ("earlier",), stand_in
        else:
            continue
        for rule in rules:  # only rows of one servo version pair
            into[(task, proto, fp, frames, pairs, rule)][method].append((str(cfg_hash), by_seed))
    phi_earlier = set()  # (group, method) where φ's earlier default stands in
    for g, methods in stand_in.items():
        for method, got in methods.items():
            if method not in groups.get(g, {}):
                groups[g][method] = got
                phi_earlier.add((g, method))
    versions = defaultdict(set)  # (task, frames): the servo versions of its rows
    for task, _, _, frames, k, _ in groups:
        versions[(task, frames)].add(k)
    out = []
    todo = [(g, a, ca, A, b, cb, B) for g, methods in sorted(groups.items(), key=lambda kv: str(kv[0]))
            for a in dict.fromkeys(a for a, _ in want) for ca, A in methods.get(a, [])
            for b in (b for a2, b in want if a2 == a) for cb, B in methods.get(b, [])
            if g[-1] == "current" or earlier_default_label(_planner(A)) or earlier_default_label(_planner(B))]
    for (task, proto, fp, frames, k, rule), a_method, ca, A, b, cb, B in todo:
        several_a = len(groups[(task, proto, fp, frames, k, rule)][a_method]) > 1
        several_b = len(groups[(task, proto, fp, frames, k, rule)][b]) > 1
        seeds = sorted(set(A) & set(B))
        if not seeds:
            continue
        tag = f" (servo pairs k ≤ {k})" if len(versions[(task, frames)]) > 1 and k is not None else ""
        # the earlier walk's tag goes on the greedy side (on a where both are: the summary finds b by name)
        walk = " (memoryless walk)" if rule == "earlier" else ""
        a_walk = walk if earlier_default_label(_planner(A)) else ""
        g = (task, proto, fp, frames, k, rule)
        phi_tag = f" (φ d = {EARLIER_PHI['latent_dim']})"
        a_phi = phi_tag if (g, a_method) in phi_earlier else ""
        b_phi = phi_tag if (g, b) in phi_earlier else ""
        row = {"task": task, "a": a_method + (f" (config {ca[:8]})" if several_a else "") + tag + a_phi + a_walk,
               "b": b + (f" (config {cb[:8]})" if several_b else "") + b_phi + ("" if a_walk else walk),
               "servo": servo, "seeds": seeds,
               "protocol_hash": proto, "data_frames": frames}
        if tag:  # only where a task holds rows of two servo versions (the others' JSON stays as it was)
            row["servo_pairs_k_max"] = k
        if walk:  # only for the earlier walk's pairs (the current ones' JSON stays as it was)
            row["revisits"] = "earlier"
        if a_phi or b_phi:  # only where φ's earlier default stands in
            row["phi"] = "earlier"
        for m in ("success", "spl"):
            diffs = []
            for sd in seeds:
                ea = {r["episode"]: episode_metric(r, m) for r in A[sd]}
                eb = {r["episode"]: episode_metric(r, m) for r in B[sd]}
                diffs.append({e: 100 * (ea[e] - eb[e]) for e in ea if e in eb})
            mean, lo, hi = bootstrap_ci(diffs, n_boot=n_boot, seed=boot_seed)
            row[m] = {"mean": mean, "lo": lo, "hi": hi}
            if m == "success":
                diffs_success = diffs
        lo, hi = row["success"]["lo"], row["success"]["hi"]
        same = all(v == 0 for d in diffs_success for v in d.values())
        row["verdict"] = "ahead" if lo > 0 else ("behind" if hi < 0 else ("tie" if same else "not resolved"))
        out.append(row)
    return out
