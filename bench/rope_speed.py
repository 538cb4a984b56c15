"""Rope figures: pick-and-place actions per second per worker (each including its 64x64 render),
for 1 and 2 parallel workers, and blow-ups per 1000 actions.

    python bench/rope_speed.py --actions 500 --workers 1 2

Each worker runs episodes of the random collection policy (reset excluded from the action rate,
reported separately) in its own process, as `collect/rope.py --workers W` does.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context

import numpy as np


@dataclass
class Args:
    """Time the rope's pick-and-place actions and count blow-ups."""

    actions: int = 500
    """pick-and-place actions per worker"""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    """worker counts to measure (each a separate run)"""
    seed: int = 0
    """base seed; worker w of a run uses seed + 1000 * w"""
    json_out: str | None = None
    """also write the results here as JSON"""


def _worker(n_actions: int, seed: int) -> dict:
    import sim
    from collect.rope_policy import RopeRandomPolicy

    env = sim.make("rope")
    rng = np.random.default_rng(seed)
    t_act = t_reset = 0.0
    done = resets = blow = misses = 0
    out_of_view = []
    ep = 0
    while done < n_actions:
        t = time.perf_counter()
        obs, info = env.reset(seed=seed + ep)
        t_reset += time.perf_counter() - t
        resets += 1
        ep += 1
        pol = RopeRandomPolicy(env, rng)
        for _ in range(env.episode_length - 1):
            if done >= n_actions:
                break
            a = pol.act(obs, info)
            t = time.perf_counter()
            obs, _, term, _, info = env.step(a)
            t_act += time.perf_counter() - t
            done += 1
            misses += not info["moved"]
            if term:
                blow += 1
                break
            out_of_view.append(np.abs(info["state"]).max() > 0.25)
    stats = dict(env.stats)
    env.close()
    return {"actions": done, "action_s": t_act, "resets": resets, "reset_s": t_reset, "blow_ups": blow,
            "reset_blow_ups": stats["reset_retries"], "misses": misses,
            "keypoint_out_of_view_frac": float(np.mean(out_of_view)) if out_of_view else 0.0,
            "sim_steps": stats["sim_steps"]}


def main(args: Args) -> dict:
    results = {}
    for w in args.workers:
        t0 = time.perf_counter()
        if w == 1:
            rs = [_worker(args.actions, args.seed)]
        else:
            with ProcessPoolExecutor(w, mp_context=get_context("spawn")) as pool:
                rs = list(pool.map(_worker, [args.actions] * w, [args.seed + 1000 * i for i in range(w)]))
        wall = time.perf_counter() - t0
        n = sum(r["actions"] for r in rs)
        res = {
            "workers": w,
            "actions_per_s_per_worker": float(np.mean([r["actions"] / r["action_s"] for r in rs])),
            "reset_s": sum(r["reset_s"] for r in rs) / sum(r["resets"] for r in rs),
            "episode_frames_per_s_per_worker": float(np.mean(
                [(r["actions"] + r["resets"]) / (r["action_s"] + r["reset_s"]) for r in rs])),
            "blow_ups_per_1000_actions": 1000.0 * sum(r["blow_ups"] for r in rs) / n,
            "reset_blow_ups": sum(r["reset_blow_ups"] for r in rs),
            "misses": sum(r["misses"] for r in rs),
            "keypoint_out_of_view_frac": float(np.mean([r["keypoint_out_of_view_frac"] for r in rs])),
            "sim_steps_per_action": sum(r["sim_steps"] for r in rs) / n,
            "actions": n, "wall_s": wall,
        }
        results[w] = res
        print(json.dumps(res))
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(results, f, indent=2)
    return results


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Args))
