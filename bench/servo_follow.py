"""Does the learned servo follow a plan it did not make? The oracle planner with the learned servo, on the
dev episodes, for inverse models trained with different pair ranges (k_max).

    python bench/servo_follow.py --task pointmaze-medium --frames 100000 --k-max 4 1
    python bench/servo_follow.py --table-only

The oracle planner plans on the ground-truth state graph over the data set's training frames (the node set
of a graph run) and localises by state, so every failure is the servo's: the closed loop is
`eval.closed_loop.rollout_episode` with the default agent settings (separation rule, stuck escape). The
data set is `data/<task>-n<frames>-s<seed>` (collected when missing, as the main job does); each inverse
model is trained when missing into `runs/<task>/servo-n<frames>-s<seed>-k<k>/` with the default
`InverseModelConfig` and that k_max. Per (task, frames, k): success on the dev episodes (per OGBench task
for the mazes), stuck detections and the mean distance moved per decision (an agent pinned at a wall moves
little). Kept in `leaderboard/dev/servo_follow/*.json`; the table
`leaderboard/dev/servo_follow.md` is rebuilt from every kept file.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "leaderboard" / "dev" / "servo_follow"
TABLE = ROOT / "leaderboard" / "dev" / "servo_follow.md"


def data_folder(task: str, frames: int, seed: int) -> Path:
    d = ROOT / "data" / f"{task}-n{frames}-s{seed}"
    if not (d / "meta.json").exists() or not list((d / "shards").glob("shard_*/shard.json")):
        from collect.core import CollectConfig, collect
        collect(CollectConfig(task=task, n=frames, out=d, seed=seed))
    return d


def inverse_model(task: str, ds, frames: int, seed: int, k: int) -> Path:
    from eval.inverse_model import InverseModelConfig, train_inverse_model
    path = ROOT / "runs" / task / f"servo-n{frames}-s{seed}-k{k}" / "inverse_model.pt"
    if not path.exists():
        train_inverse_model(ds, InverseModelConfig(k_max=k, seed=seed), path)
    return path


def follow(task: str, frames: int, seed: int, k: int, episodes: int | None = None) -> dict:
    import sim
    from collect.dataset import open_dataset
    from eval.closed_loop import StuckEscape, file_sha, image_step_change, rollout_episode
    from eval.episodes import load_or_create
    from eval.oracle_graph import StateLocaliser, ground_truth_graph
    from eval.planners import make_planner
    from eval.servos import make_servo
    from tqdm import tqdm

    ds = open_dataset(data_folder(task, frames, seed))
    inv = inverse_model(task, ds, frames, seed, k)
    env = sim.make(task)
    es = load_or_create(task, kind="dev", progress=False)
    eps = es.episodes[:episodes] if episodes else es.episodes
    og = ground_truth_graph(env, ds, np.asarray(ds.frames("train")))
    planner = make_planner("oracle", oracle_graph=og, env=env)
    localiser = StateLocaliser(og)
    servo = make_servo("learned", inv, "cpu")
    escape = StuckEscape(planner, image_step_change(ds), 3, 0.25)
    t0 = time.time()
    recs = []
    for ep in tqdm(eps, desc=f"{task} k_max {k}", dynamic_ncols=True):
        r = rollout_episode(env, ds, ep, planner, localiser, servo, escape=escape)
        recs.append({"episode": ep.id, "group": (ep.extra or {}).get("ogbench_task"), "success": bool(r["success"]),
                     "steps": int(r["steps"]), "budget": int(ep.budget), "path_length": float(r["path_length"]),
                     "stuck_detections": int(r["stuck_detections"])})
    env.close()
    from eval.inverse_model import read_report
    report = read_report(inv) or {}
    succ = [r["success"] for r in recs]
    groups = sorted({r["group"] for r in recs if r["group"] is not None})
    rec = {"task": task, "frames": frames, "seed": seed, "k_max": k, "episodes": len(recs), "episode_set": "dev",
           "episodes_fingerprint": es.fingerprint(), "inverse_model_sha": file_sha(inv),
           "inverse_val_mse": report.get("val_mse"), "inverse_train_s": report.get("train_seconds"),
           "success": float(np.mean(succ)),
           "success_by_group": {str(g): float(np.mean([r["success"] for r in recs if r["group"] == g])) for g in groups},
           "steps_mean": float(np.mean([r["steps"] for r in recs])),
           "moved_per_decision_m": float(sum(r["path_length"] for r in recs) / max(1, sum(r["steps"] for r in recs))),
           "stuck_detections_mean": float(np.mean([r["stuck_detections"] for r in recs])),
           "seconds": round(time.time() - t0, 1), "records": recs}
    from collect import atomic
    OUT.mkdir(parents=True, exist_ok=True)
    atomic.write_json(OUT / f"{task}-n{frames}-s{seed}-k{k}.json", rec)
    return rec


def table() -> str:
    recs = [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
    recs.sort(key=lambda r: (r["task"], r["frames"], r["seed"], -r["k_max"]))
    lines = ["# The learned servo following the oracle planner (dev episodes)", "",
             "Generated by `python bench/servo_follow.py` (do not edit). The oracle planner (ground-truth state "
             "graph, localisation by state) with the learned servo, default agent settings, on the task's dev "
             "episodes: every failure is the servo's. 'moved' is the path length per decision (the oracle servo "
             "moves about 0.027 m); by group = success per OGBench evaluation task (mazes); the validation MSE "
             "compares only rows of one k_max (the targets differ).", "",
             "| task | frames | seed | k_max | success | by group | steps (mean) | moved per decision (m) | "
             "stuck detections (mean) | inverse val MSE | model |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        by = " / ".join(f"{v:.2f}" for v in r["success_by_group"].values()) or "–"
        lines.append(f"| {r['task']} | {r['frames']} | {r['seed']} | {r['k_max']} | {r['success']:.2f} | {by} | "
                     f"{r['steps_mean']:.1f} | {r['moved_per_decision_m']:.4f} | {r['stuck_detections_mean']:.2f} | "
                     f"{r['inverse_val_mse']:.3f} | {r['inverse_model_sha']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", nargs="*", default=[])
    ap.add_argument("--frames", type=int, default=None, help="data-set frames (default: the task's grid_frames)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k-max", type=int, nargs="+", default=[1])
    ap.add_argument("--episodes", type=int, default=None, help="the first n dev episodes only (default: all)")
    ap.add_argument("--table-only", action="store_true")
    a = ap.parse_args(argv)
    if not a.table_only:
        import sim
        unknown = [t for t in a.task if t not in sim.task_ids()]
        if unknown:
            raise SystemExit(f"error: unknown task {', '.join(unknown)}; known: {', '.join(sim.task_ids())}")
        if not a.task:
            raise SystemExit("error: --task: name at least one task (or --table-only)")
        for task in a.task:
            frames = a.frames or sim.traits(task).grid_frames
            for k in a.k_max:
                r = follow(task, frames, a.seed, k, a.episodes)
                print(f"{task} n{frames} s{a.seed} k_max {k}: success {r['success']:.2f} {r['success_by_group']}, "
                      f"moved {r['moved_per_decision_m']:.4f} m/decision, {r['seconds']:.0f} s", flush=True)
    from collect import atomic
    atomic.write_text(TABLE, table())
    print(f"wrote {TABLE}")


if __name__ == "__main__":
    main()
