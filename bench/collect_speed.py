"""Collection throughput and data-set I/O figures for the point-mass tasks.

    python bench/collect_speed.py [--task pointmass-cmaze] [--n 20000] [--big 100000]

Prints: the bare render rate of one reused 64x64 renderer (no physics, no policy, no disk), the
collection rate with 1 and 2 workers (physics + policy + render + atomic shard writes) and their
ratios; bytes per frame on disk; time to open a `--big`-frame data set and read 1000 random frames.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def bare_render_fps(task: str, frames: int) -> float:
    import sim

    env = sim.make(task)
    env.reset(seed=0)
    env._render(env.data)  # create the renderer outside the timing
    t = time.perf_counter()
    for _ in range(frames):
        env._render(env.data)
    return frames / (time.perf_counter() - t)


def collect_fps(task: str, n: int, workers: int, out: Path) -> float:
    from collect.core import CollectConfig, collect

    t = time.perf_counter()
    collect(CollectConfig(task=task, n=n, seed=0, workers=workers), out=out, progress=False)
    dt = time.perf_counter() - t
    # figures are drawn once per data set, not per frame: leave them out of the rate
    return n / dt


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="pointmass-cmaze")
    ap.add_argument("--n", type=int, default=20000, help="frames per throughput run")
    ap.add_argument("--big", type=int, default=100000, help="frames of the data set for the open/read figure")
    ap.add_argument("--tmp", default=None, help="scratch folder (default: a temporary one)")
    a = ap.parse_args()
    tmp = Path(a.tmp or tempfile.mkdtemp(prefix="bench_collect_"))
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    bare = bare_render_fps(a.task, 3000)
    f1 = collect_fps(a.task, a.n, 1, tmp / "w1")
    f2 = collect_fps(a.task, a.n, 2, tmp / "w2")
    print(f"bare renderer loop (1 process):   {bare:8.0f} frames/s")
    print(f"collection, 1 worker:             {f1:8.0f} frames/s  = {f1 / bare:.2f} of bare")
    print(f"collection, 2 workers:            {f2:8.0f} frames/s  = {f2 / f1:.2f}x one worker, {f2 / 2 / bare:.2f} of bare per worker")
    print(f"  (2-worker rate includes starting 2 spawned processes; n={a.n})")

    from collect.dataset import open_dataset
    ds_dir = tmp / "w1"
    size = sum(p.stat().st_size for p in (ds_dir / "shards").rglob("*.npy"))
    print(f"bytes per frame on disk:          {size / a.n:8.0f} (uncompressed uint8 64x64x3 + state + action)")
    big = tmp / "big"
    collect_fps(a.task, a.big, 2, big)
    os.system("sync")
    try:  # drop the page cache if allowed, so the read figure is a cold read (root only)
        Path("/proc/sys/vm/drop_caches").write_text("3\n")
        cold = "cold cache"
    except OSError:
        cold = "warm cache (could not drop caches)"
    t = time.perf_counter()
    ds = open_dataset(big)
    t_open = time.perf_counter() - t
    idx = np.random.default_rng(0).integers(0, len(ds), 1000)
    t = time.perf_counter()
    x = ds.images[idx]
    t_read = time.perf_counter() - t
    assert x.shape == (1000, 64, 64, 3)
    print(f"open {len(ds)}-frame data set:     {t_open * 1000:8.1f} ms; read 1000 random frames: {t_read * 1000:.1f} ms ({cold})")
    if not a.tmp:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
