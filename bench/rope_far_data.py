"""How large a rope data set the far tier needs: goal coverage and the oracle planner's dev success per size.

    python bench/rope_far_data.py --data data/rope-n5000-s0 data/rope-n10000-s0 --dev-results results_dev
    python bench/rope_far_data.py --table-only          # rebuild leaderboard/dev/rope_far_data.md from the json

Per data set (its frames and collection seed), with no simulation:
- coverage: for each goal of the far tier's dev and test sets (and the near tier's dev set, for scale), the
  distance (`state_distance`, the mirror mean keypoint distance) from the goal to the nearest data frame; the
  median and the share within the success threshold (0.025 m). A goal with no frame that near can only be
  reached by a servo that steps beyond the data: the oracle planner's waypoints are data frames.
- the closed loop on the far tier's **dev** episodes, read from `--dev-results` (result files of
  `eval/closed_loop.py --task rope-far --episode-set dev --frames N`): success of `oracle` (the ground-truth
  planner on the run graph's nodes) with the learned servo and `dijkstra` (the learned graph) with the
  learned servo, where they were run on that data set.

The data-set size of the far tier is chosen here, on dev: the smallest measured size at which the oracle planner
with the learned servo reaches at least TARGET of the dev goals (docs/ROPE.md, "The far-goal tier").
Written to `leaderboard/dev/rope_far_data.json` (one entry per data set, replaced when measured again) and the
table `leaderboard/dev/rope_far_data.md`, rebuilt from the json alone.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from collect.atomic import write_text as atomic_write_text  # noqa: E402

OUT = ROOT / "leaderboard" / "dev"
JSON, TABLE = OUT / "rope_far_data.json", OUT / "rope_far_data.md"
SETS = (("rope-far", "dev"), ("rope-far", "test"), ("rope", "dev"))
TARGET = 0.85  # the bar for the oracle planner + learned servo on the far tier
CLOSED_LOOP = (("oracle", "learned"), ("oracle", "oracle"), ("dijkstra", "learned"))


class RopeFarDataError(SystemExit):
    """A bad argument or a file this bench cannot read (one error line)."""


def coverage(data: Path) -> dict:
    """Nearest-frame distances of every goal of SETS to the data set at `data`."""
    import sim
    from collect.dataset import open_dataset
    from eval import episodes as E

    try:
        ds = open_dataset(data)
    except Exception as e:  # noqa: BLE001 - any unreadable data set is one error line naming it
        raise RopeFarDataError(f"error: {data}: not a readable data set ({e})")
    task_of = ds.meta.get("task")
    if task_of not in sim.task_ids() or sim.data_task(task_of) != "rope":
        raise RopeFarDataError(f"error: {data}: a {task_of!r} data set, not the rope's")
    env = sim.make("rope-far")
    states = np.asarray(ds.states, np.float64)
    out = {}
    for task, kind in SETS:
        es = E.load(task, kind=kind)
        d = np.array([float(np.min(env.state_distance(states, np.asarray(ep.goal_state)[None])))
                      for ep in es.episodes])
        out[f"{task}/{kind}"] = {"episodes": len(d), "median_m": round(float(np.median(d)), 4),
                                 "within_success": round(float(np.mean(d < env.success_threshold)), 4)}
    env.close()
    return {"frames": len(ds), "seed": ds.meta.get("seed"), "success_threshold": float(env.success_threshold),
            "coverage": out}


def closed_loop(results: Path, frames: int, seed: int) -> dict:
    """Dev success of the CLOSED_LOOP (method, servo) pairs on `frames` frames and training seed `seed`."""
    got = {}
    for p in sorted((Path(results) / "rope-far").glob("*.summary.json")):
        try:
            s = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise RopeFarDataError(f"error: {p}: not a readable summary ({e})")
        if (s.get("episode_set") != "dev" or s.get("data_frames") != frames or s.get("seed") != seed
                or s.get("ablation") != "default"):
            continue
        key = f"{s.get('method')}/{s.get('servo')}"
        if (s.get("method"), s.get("servo")) in CLOSED_LOOP:
            n = int(s.get("episodes") or 0)
            got[key] = {"success": round(float(s["success"]), 4), "episodes": n,
                        "code": s.get("code_version")}
    return got


def servo_variant(label: str, results: Path, frames: int) -> dict:
    """The oracle planner + learned servo on the far dev episodes in one results root (any settings): its
    success, how near its failures came (min distance to the goal over the episode), the episodes in which a
    frame repeated (a missed pick), the servo's settings and its inverse model's validation errors."""
    files = sorted((Path(results) / "rope-far").glob("oracle--learned--*.jsonl"))
    recs = []
    for p in files:
        try:
            recs += [r for r in (json.loads(l) for l in p.read_text().splitlines() if l.strip())
                     if r.get("episode_set") == "dev" and r.get("data_frames") == frames]
        except (OSError, ValueError) as e:
            raise RopeFarDataError(f"error: {p}: not a readable result file ({e})")
    if not recs:
        raise RopeFarDataError(f"error: {results}: no rope-far dev result of oracle with the learned servo at {frames} frames")
    keys = {r["result_key"] for r in recs}
    if len(keys) > 1:
        raise RopeFarDataError(f"error: {results}: {len(keys)} oracle/learned dev results; give a folder with one")
    r0 = recs[0]
    inv = {}
    rep = Path(str(r0.get("inverse_model") or "")).with_suffix(".json")
    if rep.is_file():
        d = json.loads(rep.read_text())
        inv = {"steps": d.get("steps"), "pick_error_m": d.get("val_pick_error_median_m"),
               "place_error_m": d.get("val_place_error_median_m")}
    fail = [r["min_distance"] for r in recs if not r["success"]]
    return {"label": label, "frames": r0.get("data_frames"), "seed": r0.get("seed"), "episodes": len(recs),
            "success": round(float(np.mean([r["success"] for r in recs])), 4),
            "failures_min_distance_m": ([round(float(v), 4) for v in (min(fail), np.median(fail), max(fail))]
                                        if fail else None),
            "episodes_with_a_repeated_frame": (sum(1 for r in recs if r.get("repeated_frames"))
                                               if "repeated_frames" in r0 else None),
            "servo_retries": int((r0.get("agent") or {}).get("servo_retries", 0)),
            "servo_tta": bool((r0.get("agent") or {}).get("servo_tta", False)),
            "inverse_model_sha": r0.get("inverse_model_sha"), "inverse_model": inv, "code": r0.get("code_version")}


def read_kept() -> dict:
    if not JSON.exists():
        return {"rows": []}
    try:
        kept = json.loads(JSON.read_text())
    except ValueError as e:
        raise RopeFarDataError(f"error: {JSON}: not JSON ({e})")
    if not isinstance(kept, dict) or not isinstance(kept.get("rows"), list):
        raise RopeFarDataError(f"error: {JSON} is not a rope_far_data measurement file (no 'rows' list)")
    return kept


def chosen(rows: list[dict]) -> int | None:
    """The smallest measured size whose dev oracle + learned servo success is at least TARGET."""
    ok = [r["frames"] for r in rows if (r.get("closed_loop", {}).get("oracle/learned") or {}).get("success", 0) >= TARGET]
    return min(ok) if ok else None


def table(kept: dict) -> str:
    rows = sorted(kept["rows"], key=lambda r: (r["frames"], r["seed"]))
    pct = lambda v: "–" if v is None else f"{100 * v:.0f}%"
    head = ["<!-- generated by `python bench/rope_far_data.py` (`--table-only` rebuilds it from rope_far_data.json): "
            "do not edit -->",
            "# The far rope tier's data-set size: goal coverage and the oracle planner on dev", "",
            "Generated by `python bench/rope_far_data.py` (design in [docs/ROPE.md](../../docs/ROPE.md#the-far-goal-tier-rope-far)). "
            "Coverage: per goal, the distance to the nearest frame of the data set (mirror mean keypoint distance); "
            "the share of goals with a frame within the success threshold (0.025 m), and the median distance. "
            "Closed loop: success on the far tier's 50 dev episodes (`eval/closed_loop.py --task rope-far "
            "--episode-set dev --frames N`); `oracle` plans on the ground truth over the run graph's nodes, "
            "`dijkstra` on the learned graph. The rule: the smallest size whose oracle + learned servo "
            f"reaches ≥ {TARGET:.0%} of the dev goals.", "",
            "| data set (frames, seed) | far dev: frame within 0.025 m | far dev: median nearest (m) | far test: frame within | near dev: frame within | oracle + learned servo (dev) | oracle + oracle servo (dev) | dijkstra + learned servo (dev) |",
            "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, cl = r["coverage"], r.get("closed_loop", {})
        s = lambda k: pct((cl.get(k) or {}).get("success"))
        head.append(f"| {r['frames']}, {r['seed']} | {pct(c['rope-far/dev']['within_success'])} | "
                    f"{c['rope-far/dev']['median_m']:.4f} | {pct(c['rope-far/test']['within_success'])} | "
                    f"{pct(c['rope/dev']['within_success'])} | {s('oracle/learned')} | {s('oracle/oracle')} | "
                    f"{s('dijkstra/learned')} |")
    pick = chosen(rows)
    head += ["", f"Chosen by the rule: **{pick} frames**." if pick else "No measured size meets the rule yet.", ""]
    sv = kept.get("servo_variants") or []
    if sv:
        cm = lambda v: "–" if v is None else f"{100 * v:.1f} cm"
        head += ["## The learned servo near the goal (oracle planner, far dev episodes)", "",
                 "The oracle planner's failures with the learned servo end near the goal, not lost on the way: "
                 "the servo's last few centimetres. Each row is one evaluation of the oracle planner with a "
                 "learned servo variant on the same data set and dev episodes (`--dev-results` is not read here: "
                 "`--servo-variant LABEL RESULTS`). Failures' closest approach: the smallest distance to the "
                 "goal an episode reached (min / median / max over the failed episodes); the success radius "
                 "is 0.025 m. Repeated frame: an episode in which an action left the image bit for bit as it "
                 "was (a pick that missed the rope). Pick / place error: the inverse model's validation "
                 "medians (`RUN/inverse_model.json`).", "",
                 "| servo variant | data (frames, seed) | success (dev) | failures' closest approach (m) | "
                 "episodes with a repeated frame | retries | inverse model steps | pick / place error |",
                 "|---|---|---|---|---|---|---|---|"]
        for v in sv:
            f = v.get("failures_min_distance_m")
            inv = v.get("inverse_model") or {}
            rep = v.get("episodes_with_a_repeated_frame")
            head.append(f"| {v['label']} | {v['frames']}, {v['seed']} | {pct(v['success'])} ({v['episodes']}) | "
                        f"{'–' if not f else ' / '.join(f'{x:.3f}' for x in f)} | {'–' if rep is None else rep} | "
                        f"{v['servo_retries']}{' (+ tta)' if v.get('servo_tta') else ''} | {inv.get('steps', '–')} | "
                        f"{cm(inv.get('pick_error_m'))} / {cm(inv.get('place_error_m'))} |")
        head.append("")
    return "\n".join(head)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, nargs="*", default=[], help="rope data sets to measure")
    ap.add_argument("--dev-results", type=Path, default=None, help="results root of the dev closed-loop runs")
    ap.add_argument("--servo-variant", nargs=2, action="append", default=[], metavar=("LABEL", "RESULTS"),
                    help="a results root with one oracle/learned rope-far dev result: a row of the servo table "
                         "(replaces the row of the same label)")
    ap.add_argument("--variant-frames", type=int, default=5000, help="--servo-variant: the data-set size to read")
    ap.add_argument("--table-only", action="store_true", help="rebuild the table from rope_far_data.json")
    a = ap.parse_args(argv)
    kept = read_kept()
    if a.servo_variant and not a.table_only:
        got = [servo_variant(label, Path(d), a.variant_frames) for label, d in a.servo_variant]
        labels = {g["label"] for g in got}
        kept["servo_variants"] = [v for v in kept.get("servo_variants", []) if v["label"] not in labels] + got
        for g in got:
            print(f"[rope_far_data] servo variant {g['label']}: {json.dumps(g)}", flush=True)
    if not a.table_only and (a.data or not a.servo_variant):
        if not a.data:
            raise RopeFarDataError("error: give --data DIR [DIR ...] (rope data sets), --servo-variant, or --table-only")
        for d in a.data:
            row = coverage(d)
            row["data"] = d.name
            if a.dev_results is not None:
                row["closed_loop"] = closed_loop(a.dev_results, row["frames"], row["seed"])
            kept["rows"] = [r for r in kept["rows"] if (r["frames"], r["seed"]) != (row["frames"], row["seed"])] + [row]
            print(f"[rope_far_data] {d}: {json.dumps(row)}", flush=True)
        kept["rows"].sort(key=lambda r: (r["frames"], r["seed"]))
    if not a.table_only:
        atomic_write_text(JSON, json.dumps(kept, indent=1) + "\n")
    atomic_write_text(TABLE, table(kept))
    print(TABLE.read_text())


if __name__ == "__main__":
    main()
