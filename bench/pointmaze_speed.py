"""Figures of the OGBench point mazes (sim/pointmaze.py): speed, agent size, task lengths.

    python bench/pointmaze_speed.py [--frames 2000] [--jitters 20] [--workers 2] [--mazes medium large giant]

Prints, per maze at its default image size (and pointmass-cmaze at 64 px as the reference, same run):
- frames/s of step + render with one reused renderer (sticky random actions, as the collector's
  policy; no disk), in 1 process and summed over `--workers` processes running at once;
- the agent's width in pixels: measured (columns and rows of the mass's blob, over random sub-pixel
  positions) and nominal (0.04 m x pixels per metre);
- per evaluation task: the geodesic of the cell centres (m), the mean over `--jitters` jittered
  episodes of the geodesic (m), the optimal length in decision steps (geodesic / the follower's mean
  displacement per decision step in that maze), the follower's steps to success and the step budget.
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np


def step_render_fps(task: str, frames: int, seed: int = 0) -> float:
    """frames/s of env.step (physics + render) with sticky uniform actions, one env and renderer."""
    import sim

    env = sim.make(task)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    a = rng.uniform(-1, 1, 2)
    env.step(a)  # create the renderer outside the timing
    t = time.perf_counter()
    for i in range(frames):
        if i % 50 == 0:
            env.reset(seed=seed + i)
        if rng.random() < 0.1:
            a = rng.uniform(-1, 1, 2)
        env.step(a)
    dt = time.perf_counter() - t
    env.close()
    return frames / dt


def parallel_fps(task: str, frames: int, workers: int) -> float:
    """Summed frames/s of `workers` processes each running step_render_fps at once (spawned)."""
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as ex:
        list(ex.map(step_render_fps, [task] * workers, [50] * workers, range(workers)))  # warm the imports
        t = time.perf_counter()
        list(ex.map(step_render_fps, [task] * workers, [frames] * workers, range(workers)))
        return workers * frames / (time.perf_counter() - t)


def agent_width(env, n: int = 40, seed: int = 0) -> tuple[float, float, float]:
    """(min, mean, max) over n random positions of the agent's blob width in pixels (max of its
    column and row extents): pixels that change between the mass here and the mass far away."""
    rng = np.random.default_rng(seed)
    widths = []
    while len(widths) < n:
        p = env.sample_free_position(rng)
        q = env.sample_free_position(rng)
        if np.linalg.norm(p - q) < 0.2:
            continue
        a, b = env.render_state(p).astype(int), env.render_state(q).astype(int)
        diff = np.abs(a - b).sum(-1) > 30
        col, row = env.world_to_pixel(p)
        r0, r1 = int(row) - 6, int(row) + 7
        c0, c1 = int(col) - 6, int(col) + 7
        blob = diff[max(0, r0):r1, max(0, c0):c1]
        if not blob.any():
            continue
        rows, cols = np.nonzero(blob)
        widths.append(max(cols.max() - cols.min() + 1, rows.max() - rows.min() + 1))
    w = np.array(widths, dtype=float)
    return float(w.min()), float(w.mean()), float(w.max())


def task_lengths(env, jitters: int, seed: int = 0):
    """Per task: centre geodesic, mean jittered geodesic, mean follower steps, worst follower steps /
    budget, successes; and the follower's mean displacement per decision step over all episodes."""
    rng = np.random.default_rng(seed)
    rows, disp = [], []
    for k, (s0, g0) in enumerate(env.evaluation_tasks()):
        geos, steps, ratio, ok = [], [], [], 0
        for _ in range(jitters):
            s, g = env.sample_task_episode(rng, k)
            geo = env.geodesic(s, g)
            budget = env.step_budget(geo)
            _, info = env.reset(options={"start": {"state": [*s, 0.0, 0.0]}, "goal_state": [*g, 0.0, 0.0]})
            prev, used = info["state"][:2], budget
            for t in range(budget):
                _, _, _, _, info = env.step(env.follow_action(g))
                disp.append(np.linalg.norm(info["state"][:2] - prev))
                prev = info["state"][:2]
                if info["success"]:
                    ok, used = ok + 1, t + 1
                    steps.append(used)
                    break
            geos.append(geo)
            ratio.append(used / budget)
        rows.append(dict(task=k + 1, cells=env.maze.tasks[k], centre_geo=env.geodesic(s0, g0),
                         geo=float(np.mean(geos)), follower_steps=float(np.mean(steps)) if steps else float("nan"),
                         budget=float(np.mean([env.step_budget(x) for x in geos])), worst_ratio=max(ratio),
                         success=ok / jitters))
    return rows, float(np.mean(disp))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mazes", nargs="+", default=["medium", "large", "giant"])
    ap.add_argument("--frames", type=int, default=2000, help="frames per speed run and process")
    ap.add_argument("--workers", type=int, default=2, help="processes for the parallel speed figure (0: skip)")
    ap.add_argument("--jitters", type=int, default=20, help="jittered episodes per evaluation task")
    a = ap.parse_args()

    import sim

    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    print(f"\n{'task':18s} {'px':>4s} {'1 proc f/s':>10s} {f'{a.workers} procs f/s':>12s}  "
          "agent px min/mean/max (nominal)")
    for task in ["pointmass-cmaze"] + [f"pointmaze-{m}" for m in a.mazes]:
        env = sim.make(task)
        f1 = step_render_fps(task, a.frames)
        fw = parallel_fps(task, a.frames, a.workers) if a.workers > 0 else float("nan")
        wmin, wmean, wmax = agent_width(env)
        nominal = getattr(env, "agent_pixels", 0.04 * env.image_size / (2 * 0.34))
        print(f"{task:18s} {env.image_size:4d} {f1:10.0f} {fw:12.0f}  "
              f"{wmin:.0f} / {wmean:.2f} / {wmax:.0f} ({nominal:.2f})")
        env.close()

    for m in a.mazes:
        env = sim.make(f"pointmaze-{m}")
        t = time.perf_counter()
        rows, step_m = task_lengths(env, a.jitters)
        print(f"\npointmaze-{m}: follower mean displacement {step_m:.4f} m per decision step "
              f"({a.jitters} jittered episodes per task, {time.perf_counter() - t:.1f} s)")
        print(f"{'task':>4s} {'cells (start -> goal)':>22s} {'centre geo m':>12s} {'mean geo m':>10s} "
              f"{'optimal steps':>13s} {'follower steps':>14s} {'budget':>7s} {'worst used':>10s} {'success':>7s}")
        for r in rows:
            cells = f"{r['cells'][0]} -> {r['cells'][1]}"
            print(f"{r['task']:4d} {cells:>22s} {r['centre_geo']:12.3f} {r['geo']:10.3f} {r['geo'] / step_m:13.1f} "
                  f"{r['follower_steps']:14.1f} {r['budget']:7.1f} {r['worst_ratio']:10.2f} {r['success']:7.0%}")
        env.close()


if __name__ == "__main__":
    main()
