"""Rope figures.

    python bench/rope_speed.py speed --actions 500 --workers 1 2
        pick-and-place actions per second per worker (each including its 64x64 render), for 1 and
        2 parallel workers, and blow-ups per 1000 actions. Each worker runs episodes of the random
        collection policy in its own process, as `collect/rope.py --workers W` does (resets are
        timed separately).
    python bench/rope_speed.py threshold --out docs/img
        the success-threshold evidence: pairs of rope configurations around candidate thresholds,
        rendered side by side (rope_threshold_pairs.png), and the oracle servo's success rate per
        candidate threshold on evaluation-like episodes (goal = start + 2..6 random moves, budget 3x).
"""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context

import numpy as np


@dataclass
class Speed:
    """Time the rope's pick-and-place actions and count blow-ups."""

    actions: int = 500
    """pick-and-place actions per worker"""
    workers: list[int] = field(default_factory=lambda: [1, 2])
    """worker counts to measure (each a separate run)"""
    seed: int = 0
    """base seed; worker w of a run uses seed + 1000 * w"""
    overrides: str = "{}"
    """JSON of RopeParams overrides, e.g. '{"time_step": 0.0041667}' to count blow-ups at 240 Hz"""
    json_out: str | None = None
    """also write the results here as JSON"""


def _worker(n_actions: int, seed: int, overrides: str = "{}") -> dict:
    import sim
    from collect.rope_policy import RopeRandomPolicy

    env = sim.make("rope", **json.loads(overrides))
    rng = np.random.default_rng(seed)
    t_act = t_reset = cpu_act = 0.0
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
            t, c = time.perf_counter(), time.process_time()
            obs, _, term, _, info = env.step(a)
            t_act += time.perf_counter() - t
            cpu_act += time.process_time() - c
            done += 1
            misses += not info["moved"]
            if term:
                blow += 1
                break
            out_of_view.append(np.abs(info["state"]).max() > 0.25)
    stats = dict(env.stats)
    env.close()
    return {"actions": done, "action_s": t_act, "action_cpu_s": cpu_act,
            "settles_capped_frac": stats["settles_capped"] / max(1, stats["settles"]),
            "resets": resets, "reset_s": t_reset, "blow_ups": blow,
            "reset_blow_ups": stats["reset_retries"], "misses": misses,
            "keypoint_out_of_view_frac": float(np.mean(out_of_view)) if out_of_view else 0.0,
            "sim_steps": stats["sim_steps"], "max_node_speed": stats["max_node_speed"],
            "max_segment_stretch": stats["max_segment_stretch"]}


def speed(args: Speed) -> dict:
    results = {}
    for w in args.workers:
        t0 = time.perf_counter()
        if w == 1:
            rs = [_worker(args.actions, args.seed, args.overrides)]
        else:
            with ProcessPoolExecutor(w, mp_context=get_context("spawn")) as pool:
                rs = list(pool.map(_worker, [args.actions] * w, [args.seed + 1000 * i for i in range(w)],
                                   [args.overrides] * w))
        wall = time.perf_counter() - t0
        n = sum(r["actions"] for r in rs)
        res = {
            "workers": w,
            "actions_per_s_per_worker": float(np.mean([r["actions"] / r["action_s"] for r in rs])),
            "actions_per_cpu_s": float(np.mean([r["actions"] / r["action_cpu_s"] for r in rs])),
            "reset_s": sum(r["reset_s"] for r in rs) / sum(r["resets"] for r in rs),
            "episode_frames_per_s_per_worker": float(np.mean(
                [(r["actions"] + r["resets"]) / (r["action_s"] + r["reset_s"]) for r in rs])),
            "blow_ups_per_1000_actions": 1000.0 * sum(r["blow_ups"] for r in rs) / n,
            "reset_blow_ups": sum(r["reset_blow_ups"] for r in rs),
            "misses": sum(r["misses"] for r in rs),
            "keypoint_out_of_view_frac": float(np.mean([r["keypoint_out_of_view_frac"] for r in rs])),
            "sim_steps_per_action": sum(r["sim_steps"] for r in rs) / n,
            "settles_capped_frac": float(np.mean([r["settles_capped_frac"] for r in rs])),
            "valid_max_node_speed": max(r["max_node_speed"] for r in rs),
            "valid_max_segment_stretch": max(r["max_segment_stretch"] for r in rs),
            "overrides": json.loads(args.overrides), "load_avg_1min_after": os.getloadavg()[0],
            "actions": n, "wall_s": wall,
        }
        results[w] = res
        print(json.dumps(res))
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(results, f, indent=2)
    return results


@dataclass
class Threshold:
    """Evidence for the rope's success threshold."""

    out: str = "docs/img"
    """folder for rope_threshold_pairs.png"""
    episodes: int = 10
    """random-policy episodes whose frames are paired"""
    oracle_episodes: int = 20
    """evaluation-like episodes for the oracle success rate"""
    candidates: list[float] = field(default_factory=lambda: [0.01, 0.015, 0.02, 0.025, 0.03, 0.04])
    """thresholds (m) to compare"""
    seed: int = 100
    """seed of the episodes (away from the collection seeds)"""


def _pairs_figure(env, args: Threshold) -> dict:
    """All frame pairs within episodes of small random moves (0.5-5 cm, so that many pairs fall
    near the candidate thresholds); for each distance bin one random pair, drawn side by side."""
    import imageio.v2 as imageio
    import cv2

    from sim.rope import random_pick_place

    imgs, states, eps = [], [], []
    for e in range(args.episodes):
        obs, info = env.reset(seed=args.seed + e)
        rng = np.random.default_rng(args.seed + e)
        for t in range(env.episode_length):
            imgs.append(obs); states.append(info["state"]); eps.append(e)
            if t < env.episode_length - 1:
                a = random_pick_place(info["state"].reshape(-1, 2), rng, max_disp=0.05, min_disp=0.005)
                obs, _, term, _, info = env.step(a)
                if term:
                    break
    states, eps = np.asarray(states), np.asarray(eps)
    i, j = np.triu_indices(len(states), 1)
    keep = eps[i] == eps[j]
    i, j = i[keep], j[keep]
    d = env.state_distance(states[i], states[j])
    bins = [0.005, 0.01, 0.015, 0.02, 0.023, 0.023, 0.027, 0.027, 0.032, 0.04, 0.06]  # centres (m)
    rng = np.random.default_rng(0)
    rows, chosen, used = [], [], set()
    for c in bins:
        near = [k for k in np.flatnonzero(np.abs(d - c) < 0.1 * c) if k not in used]
        if len(near) == 0:
            continue
        k = near[rng.integers(len(near))]
        used.add(k)
        a, b = imgs[i[k]], imgs[j[k]]
        overlay = np.minimum(a, b)  # both ropes on one table
        row = np.concatenate([a, np.full((64, 2, 3), 255, np.uint8), b, np.full((64, 2, 3), 255, np.uint8),
                              overlay], 1)
        row = np.kron(row, np.ones((2, 2, 1), np.uint8))
        label = np.full((row.shape[0], 150, 3), 255, np.uint8)
        verdict = "pass" if d[k] < env.success_threshold else "fail"
        cv2.putText(label, f"d={100 * d[k]:.1f} cm", (4, 55), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(label, verdict, (4, 85), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (0, 120, 0) if verdict == "pass" else (180, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, row], 1))
        rows.append(np.full((4, rows[-1].shape[1], 3), 255, np.uint8))
        chosen.append(float(d[k]))
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "rope_threshold_pairs.png")
    imageio.imwrite(path, np.concatenate(rows, 0))
    rates = _extremes_figure(env, args, imgs, states, i, j, d)
    _episode_strip(env, args)
    return {**rates, "pairs": int(len(d)), "shown_distances": chosen, "figure": path,
            "pair_distance_quantiles": {q: float(np.quantile(d, q)) for q in (0.01, 0.05, 0.25, 0.5)}}


def _matched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b's keypoints (..., K, 2) in the order (forward or reversed) that is closer to a."""
    fwd = np.linalg.norm(a - b, axis=-1).mean(-1)
    rev = np.linalg.norm(a - b[..., ::-1, :], axis=-1).mean(-1)
    return np.where((rev < fwd)[..., None, None], b[..., ::-1, :], b)


def _rigid_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean keypoint distance left after the best rotation + translation of b onto a (Kabsch)."""
    out = np.empty(len(a))
    for n, (p, q) in enumerate(zip(a, b)):
        p0, q0 = p - p.mean(0), q - q.mean(0)
        u, _, vt = np.linalg.svd(q0.T @ p0)
        r = u @ vt
        if np.linalg.det(r) < 0:
            u[:, -1] *= -1
            r = u @ vt
        out[n] = np.linalg.norm(q0 @ r - p0, axis=1).mean()
    return out


def _extremes_figure(env, args: Threshold, imgs, states, i, j, d) -> None:
    """For each candidate threshold t: the pair under t with the largest single-keypoint error (the
    most different-looking pair that passes) and the pair over t whose shapes agree best after a
    rigid move (the most alike-looking pair that fails)."""
    import imageio.v2 as imageio
    import cv2

    ka = states[i].reshape(len(i), -1, 2)
    kb = _matched(ka, states[j].reshape(len(j), -1, 2))
    worst_kp = np.linalg.norm(ka - kb, axis=-1).max(-1)
    rigid = _rigid_residual(ka, kb)
    # a person's call, made checkable: "same" when every keypoint lies within one rope diameter of
    # its counterpart (the two ropes overlap all along), "different" when one is more than two away
    width = 2 * env.params.radius
    same, diff = worst_kp < width, worst_kp > 2 * width
    rates = {str(t): {"same_that_fail": float(np.mean(d[same] >= t)),
                      "different_that_pass": float(np.mean(d[diff] < t))}
             for t in args.candidates}
    rows = []
    for t in (0.02, 0.025, 0.03):
        under = np.flatnonzero((d >= 0.75 * t) & (d < t))
        over = np.flatnonzero((d >= t) & (d < 1.25 * t))
        if len(under) == 0 or len(over) == 0:
            continue
        for k, text in ((under[np.argmax(worst_kp[under])], "passes"), (over[np.argmin(rigid[over])], "fails")):
            row = np.concatenate([imgs[i[k]], np.full((64, 2, 3), 255, np.uint8), imgs[j[k]],
                                  np.full((64, 2, 3), 255, np.uint8), np.minimum(imgs[i[k]], imgs[j[k]])], 1)
            row = np.kron(row, np.ones((2, 2, 1), np.uint8))
            label = np.full((row.shape[0], 230, 3), 255, np.uint8)
            lines = [f"t={100 * t:.1f} cm: {text}", f"d={100 * d[k]:.1f} cm",
                     f"max kp err {100 * worst_kp[k]:.1f} cm", f"after rigid fit {100 * rigid[k]:.1f} cm"]
            for n, line in enumerate(lines):
                cv2.putText(label, line, (4, 30 + 25 * n), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
            rows += [np.concatenate([label, row], 1), np.full((4, label.shape[1] + row.shape[1], 3), 255, np.uint8)]
    imageio.imwrite(os.path.join(args.out, "rope_threshold_extremes.png"), np.concatenate(rows, 0))
    return {"pairs_same": int(same.sum()), "pairs_different": int(diff.sum()), "error_rates": rates}


def _episode_strip(env, args: Threshold) -> None:
    """Every third frame of one collection-policy episode at 2x: what a method sees."""
    import imageio.v2 as imageio

    from collect.rope_policy import RopeRandomPolicy

    obs, info = env.reset(seed=args.seed)
    pol = RopeRandomPolicy(env, np.random.default_rng(args.seed))
    imgs = [obs]
    for _ in range(env.episode_length - 1):
        obs, _, _, _, info = env.step(pol.act(obs, info))
        imgs.append(obs)
    strip = np.concatenate([np.pad(im, ((2, 2), (2, 2), (0, 0)), constant_values=255) for im in imgs[::3]], 1)
    imageio.imwrite(os.path.join(args.out, "rope_episode.png"), np.kron(strip, np.ones((2, 2, 1), np.uint8)))


def _oracle_success(env, args: Threshold) -> dict:
    """Oracle servo on goals made by 2..6 random moves from the start, budget 3x the moves."""
    from collect.rope_policy import RopeRandomPolicy

    best, d0s = [], []
    for e in range(args.oracle_episodes):
        rng = np.random.default_rng(args.seed + 10_000 + e)
        obs, info = env.reset(seed=args.seed + 10_000 + e)
        start = env.reset_spec()
        n = int(rng.integers(2, 7))
        pol = RopeRandomPolicy(env, rng)
        for _ in range(n):
            obs, _, _, _, info = env.step(pol.act(obs, info))
        goal = info["state"]
        _, info = env.reset(options={"start": start, "goal_state": goal})
        d = [info["distance"]]
        for _ in range(3 * n):
            _, _, term, _, info = env.step(env.oracle_action(goal))
            d.append(info["distance"])
            if term:
                break
        best.append(min(d)); d0s.append(d[0])
    best, d0s = np.asarray(best), np.asarray(d0s)
    return {"episodes": len(best), "start_distance_median": float(np.median(d0s)),
            "best_distance_median": float(np.median(best)),
            "oracle_success_rate": {str(t): float(np.mean(best < t)) for t in args.candidates},
            "start_already_within": {str(t): float(np.mean(d0s < t)) for t in args.candidates}}


def threshold(args: Threshold) -> dict:
    import sim

    env = sim.make("rope")
    res = {"threshold": env.success_threshold, **_pairs_figure(env, args), **_oracle_success(env, args)}
    env.close()
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    import tyro

    cmd = tyro.extras.subcommand_cli_from_dict({"speed": Speed, "threshold": Threshold})
    speed(cmd) if isinstance(cmd, Speed) else threshold(cmd)
