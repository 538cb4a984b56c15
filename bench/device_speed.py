"""Training steps per second and graph build time on CPU vs CUDA, one script, same data and budgets.

For each device (cpu, and cuda when torch sees one) it runs the real trainer on the same data set into a
fresh run folder, `python -m plan2vec.train --device DEV` with short budgets, and reads the stage
timings the trainer records in RUN/summary.json:
  local-metric steps/s (Algorithm 1), graph build seconds (encode + faiss search + re-score), and
  value-iteration updates/s (planning game + Bellman regression of φ).
The data stay uint8 until they reach the device (plan2vec.nets.to_input), on either device.

    python bench/device_speed.py [--data DIR] [--frames 20000] [--lm-steps 300] [--vi-updates 500]
                                 [--devices cpu cuda]

Without --data it collects pointmass-open (seed 0) into data/pointmass-open-n<frames>-s0 (the main job's
data set) when missing. Prints a markdown table and the command line.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_one(data: Path, device: str, lm_steps: int, vi_updates: int, threads: int, out: Path) -> dict:
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "plan2vec.train", "--data", str(data), "--out", str(out), "--device", device,
           "--threads", str(threads), "--local-metric.steps", str(lm_steps), "--vi.updates", str(vi_updates),
           "--no-figures", "--no-progress"]
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-3000:]}")
    s = json.loads((out / "summary.json").read_text())
    sec = s["seconds"]
    return {"device": device, "lm_steps_per_s": lm_steps / sec["local_metric"], "graph_s": sec["graph"],
            "vi_updates_per_s": vi_updates / sec["value_iteration"], "wall_s": wall,
            "nodes": s["n_nodes"], "success": s["graph_planning_success"].get("success")
            if isinstance(s.get("graph_planning_success"), dict) else None}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--lm-steps", type=int, default=300)
    ap.add_argument("--vi-updates", type=int, default=500)
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--devices", nargs="+", default=None, help="default: cpu, plus cuda when present")
    a = ap.parse_args()
    import torch

    devices = a.devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    data = a.data
    if data is None:
        data = ROOT / "data" / f"pointmass-open-n{a.frames}-s0"
        if not (data / "meta.json").exists() or not json.loads((data / "meta.json").read_text()).get("complete"):
            from collect.core import CollectConfig, collect
            collect(CollectConfig(task="pointmass-open", n=a.frames, seed=0, workers=2), out=data, progress=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_device_"))
    load0 = os.getloadavg()[0]
    rows = [run_one(data, d, a.lm_steps, a.vi_updates, a.threads, tmp / d) for d in devices]
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    print(f"`python bench/device_speed.py {' '.join(sys.argv[1:])}` — data {data} ({rows[0]['nodes']} graph nodes), "
          f"{a.lm_steps} local-metric steps, {a.vi_updates} value-iteration updates; CPU: {os.cpu_count()} cores "
          f"({platform.machine()}), torch threads {a.threads}; GPU: {gpu}; load average {load0:.2f} → "
          f"{os.getloadavg()[0]:.2f}; {time.strftime('%Y-%m-%d')}\n")
    print("| device | local metric steps/s | graph build s | value-iteration updates/s | trainer wall s |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['device']} | {r['lm_steps_per_s']:.1f} | {r['graph_s']:.1f} | {r['vi_updates_per_s']:.1f} | {r['wall_s']:.0f} |")
    if len(rows) > 1:
        c, g = rows[0], rows[1]
        print(f"\nspeed-up {g['device']} / {c['device']}: local metric {g['lm_steps_per_s'] / c['lm_steps_per_s']:.1f}×, "
              f"graph {c['graph_s'] / max(g['graph_s'], 1e-9):.1f}×, value iteration "
              f"{g['vi_updates_per_s'] / c['vi_updates_per_s']:.1f}×")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
