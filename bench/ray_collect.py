"""Collection throughput: the local backend vs the Ray backend, same data-set size, same machine.

    python bench/ray_collect.py [--task pointmass-open] [--n 20000] [--workers 2]

Prints a markdown table: frames/s of `collect` with the local backend (`--workers` spawned processes)
and with the Ray backend on a fresh local Ray instance of `--workers` CPUs (one shard per task),
their ratio, and the scheduling overhead: the round trip of an empty Ray task (one at a time, and
per task when many are in flight) and the Ray run's extra wall time per shard over the local run's.
Rates are over the shard phase (meta.json's last_run_seconds: no argument checks, no figures);
Ray's start-up is reported apart. Both data sets are checked to be byte-identical.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run(task: str, n: int, out: Path, **kw) -> tuple[float, float, dict]:
    from collect.core import CollectConfig, collect

    t = time.perf_counter()
    collect(CollectConfig(task=task, n=n, seed=0, **kw), out=out, progress=False)
    wall = time.perf_counter() - t
    meta = json.loads((out / "meta.json").read_text())
    return meta["last_run_seconds"], wall, meta


def same_bytes(a: Path, b: Path) -> bool:
    fa = sorted(p.relative_to(a) for p in (a / "shards").rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in (b / "shards").rglob("*") if p.is_file())
    return fa == fb and all((a / p).read_bytes() == (b / p).read_bytes() for p in fa)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="pointmass-open")
    ap.add_argument("--n", type=int, default=20000, help="frames per data set")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes = Ray CPUs")
    ap.add_argument("--tmp", default=None, help="scratch folder (default: a temporary one)")
    a = ap.parse_args()
    tmp = Path(a.tmp or tempfile.mkdtemp(prefix="bench_ray_"))
    load0 = os.getloadavg()[0]

    local_s, local_wall, meta = run(a.task, a.n, tmp / "local", workers=a.workers)

    import ray
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a one-machine instance on 127.0.0.1 only
    os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))  # a fresh instance's token, not written to ~/.ray
    t = time.perf_counter()
    ray.init(address="local", num_cpus=a.workers, include_dashboard=False, log_to_driver=False)
    ray_init = time.perf_counter() - t
    ray_s, ray_wall, _ = run(a.task, a.n, tmp / "ray", backend="ray")  # reuses the connected instance

    @ray.remote(num_cpus=1)
    def noop():
        return None

    ray.get([noop.remote() for _ in range(4 * a.workers)])  # warm
    t = time.perf_counter()
    for _ in range(200):
        ray.get(noop.remote())
    rt_serial = (time.perf_counter() - t) / 200
    t = time.perf_counter()
    ray.get([noop.remote() for _ in range(2000)])
    rt_batch = (time.perf_counter() - t) / 2000
    ray.shutdown()
    load1 = os.getloadavg()[0]

    identical = same_bytes(tmp / "local", tmp / "ray")
    shards, frames = meta["n_shards"], meta["n_frames"]
    extra = (ray_s - local_s) / shards * a.workers  # extra worker-seconds per shard
    cmd = "python bench/ray_collect.py " + " ".join(sys.argv[1:])
    print(f"`{cmd.strip()}` — {a.task}, {frames} frames in {shards} shards of {meta['episodes_per_shard']} "
          f"episodes, {a.workers} workers; {os.cpu_count()} cores, load average {load0:.2f} before, {load1:.2f} after\n")
    print("| backend | shard phase s | frames/s | ratio to local | collect() wall s |")
    print("|---|---|---|---|---|")
    print(f"| local, {a.workers} processes | {local_s:.2f} | {frames / local_s:.0f} | 1.00 | {local_wall:.2f} |")
    print(f"| ray, {a.workers} CPUs (local instance) | {ray_s:.2f} | {frames / ray_s:.0f} | {local_s / ray_s:.2f} | {ray_wall:.2f} |")
    print()
    print("| scheduling overhead | value |")
    print("|---|---|")
    print(f"| Ray start-up (`ray.init`, not in the rates) | {ray_init:.2f} s |")
    print(f"| empty task round trip, one at a time | {rt_serial * 1e3:.2f} ms |")
    print(f"| empty task, 2000 in flight (per task) | {rt_batch * 1e3:.3f} ms |")
    print(f"| ray − local shard phase, per shard and worker | {extra * 1e3:+.0f} ms "
          f"(a shard takes ~{local_s / shards * a.workers * 1e3:.0f} ms) |")
    print(f"\ndata sets byte-identical: {'yes' if identical else 'NO'}")
    if not a.tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    if not identical:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
