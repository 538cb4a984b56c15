"""Closed-loop evaluation: reach goal images with a planner over the data set's graph and a servo.

    python eval/closed_loop.py                     # the main job: small end-to-end benchmark on pointmass-cmaze
    python eval/closed_loop.py --task pointmass-open --data DIR --run RUN --seed 1
    python eval/closed_loop.py --methods oracle random --servos oracle --no-prepare --data DIR

Each decision step (docs/EVAL.md): localise the current image on the run's graph (local-metric encoder →
faiss → re-scored by f; the oracle localises by state), pick the next waypoint with the planner
(`eval.planners`), move toward it for one step with the servo (`eval.servos`), re-plan. Localisation,
planning and servo time are recorded per decision. Episodes are the fixed set of `eval/episodes/`.

Output, per method and servo:
    results/<task>/<method>--<servo>--<name>.jsonl          one record per episode
    results/<task>/<method>--<servo>--<name>.summary.json   means + the config of this evaluation
    results/<task>/gifs/<method>--<servo>--<name>--ep<k>.gif  the first `gifs` rollouts
With no arguments the missing pieces are made first: the data set (collect.core.collect), the run
(python -m plan2vec.train, python -m plan2vec.vae), the inverse model (eval.inverse_model); then the
table is printed.

This file is the CLI: the default paths, the input checks, the preparation and the table. The rest of the
closed loop, which never imports this file: eval/config.py (ClosedLoopConfig), eval/jobs.py (the jobs of a
config, a result's identity and label, result reuse), eval/evaluation.py (evaluating the jobs, in parallel
processes too), eval/rollout.py (one episode, the stuck escape).
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages, not eval/'s files
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)

import json
import os
import time
from dataclasses import asdict, replace as dc_replace

import numpy as np

from eval.common import ROOT, atomic_write_json, code_version
from eval.config import ClosedLoopConfig
from eval.evaluation import eval_workers, evaluate
from eval.inverse_model import InverseModelConfig
from eval.jobs import needs_inverse, needs_run, rep_configs
from eval.rollout import check_escape
from eval.scoring import bootstrap_ci

# the closed loop's API lives in eval/config.py, eval/jobs.py, eval/evaluation.py and eval/rollout.py; these
# names of it are re-exported here, where the leaderboard, the web page and bench/ import them from
from eval.evaluation import EVAL_COST_VERSION  # noqa: E402,F401
from eval.jobs import (AGENT_FIELDS, agent_settings, file_sha, identity, inverse_pair_range,  # noqa: E402,F401
                       protocol, servo_has_candidates, setting_diffs, settings_label, short_hash)
from eval.rollout import StuckEscape, image_step_change, rollout_episode  # noqa: E402,F401


# ---------------------------------------------------------------------------------------------
# paths and preparation
def data_seed(cfg: ClosedLoopConfig) -> int:
    return cfg.seed if cfg.data_seed is None else cfg.data_seed


def task_frames(task: str, frames: int | None) -> int:
    """`frames`, or the task's default data-set size (`sim.traits(task).grid_frames`)."""
    if frames is not None:
        if frames <= 0:
            raise ValueError(f"--frames {frames}: expected a positive number of frames")
        return int(frames)
    import sim
    return sim.traits(task).grid_frames


def frames_of(cfg) -> int:
    return task_frames(cfg.task, cfg.frames)


def default_data(cfg: ClosedLoopConfig) -> Path:
    """--data, or data/<data task>-n<frames>-s<data seed> (the data task: sim.data_task, e.g. rope for rope-far)."""
    import sim
    return Path(cfg.data) if cfg.data else ROOT / "data" / f"{sim.data_task(cfg.task)}-n{frames_of(cfg)}-s{data_seed(cfg)}"


def default_run(cfg: ClosedLoopConfig) -> Path:
    """--run, or runs/<data task>/main-n<frames>-s<seed>: a task that learns from another's data shares its run."""
    import sim
    return Path(cfg.run) if cfg.run else ROOT / "runs" / sim.data_task(cfg.task) / f"main-n{frames_of(cfg)}-s{cfg.seed}"


def check_inputs(cfg: ClosedLoopConfig) -> None:
    """Bad names and paths are errors before anything is collected, trained or written."""
    check_escape(cfg.stuck_window, cfg.stuck_change)
    eval_workers(cfg, 1, 0, 0)  # a negative --eval-workers is an error before any training, not after
    if cfg.eval_batch < 1:
        raise SystemExit(f"error: --eval-batch {cfg.eval_batch}: expected at least 1 (1: one episode at a time)")
    if not np.isfinite(cfg.revisit_release) or cfg.revisit_release < 0:
        raise SystemExit(f"error: --revisit-release {cfg.revisit_release}: expected a finite number of median edge "
                         "lengths, at least 0 (0: the memory is never set aside)")
    if cfg.cleanup_failures < 1 or (cfg.cleanup_episodes is not None and cfg.cleanup_episodes < 1):
        raise SystemExit(f"error: --cleanup-failures must be >= 1 and --cleanup-episodes >= 1 (got "
                         f"{cfg.cleanup_failures}, {cfg.cleanup_episodes})")
    import sim
    sim.task_info(cfg.task)
    if cfg.servo_retries < 0:
        raise SystemExit(f"error: --servo-retries {cfg.servo_retries}: expected 0 (off) or more")
    if cfg.servo_retries and (not servo_has_candidates(cfg.task) or cfg.inverse.arch not in ("auto", "heatmap")):
        raise SystemExit(f"error: --servo-retries applies to the pick-and-place heatmap servo only (the rope's "
                         f"tiers), not to {cfg.task} with --inverse.arch {cfg.inverse.arch}")
    if cfg.servo_tta and (not servo_has_candidates(cfg.task) or cfg.inverse.arch not in ("auto", "heatmap")):
        raise SystemExit(f"error: --servo-tta applies to the pick-and-place heatmap servo only (the rope's "
                         f"tiers), not to {cfg.task} with --inverse.arch {cfg.inverse.arch}")
    rep_configs(cfg)  # resolves every representation and its config
    data, run = default_data(cfg).resolve(), default_run(cfg).resolve()
    if run == data or data in run.parents:
        raise SystemExit(f"error: --run {run} is inside --data {data}: a data set and a run must be separate folders")
    if cfg.data is not None and not _complete_data(data) and not cfg.collect_missing:
        what = "does not exist" if not data.exists() else "holds no complete data set (no meta.json marked complete)"
        raise SystemExit(f"error: --data {data} {what}; collect one (python collect/pointmass.py --task {cfg.task} "
                         f"--out {data}) or pass --collect-missing to collect there")


def _complete_data(data: Path) -> bool:
    meta = Path(data) / "meta.json"
    try:
        return meta.exists() and bool(json.loads(meta.read_text()).get("complete"))
    except ValueError:
        return False


def train_config(cfg: ClosedLoopConfig, data: Path, run: Path):
    """plan2vec.train's TrainConfig of the graph run: --train-args parsed onto it (tyro), then the paths,
    the seed (the local metric's too) and the threads of this closed loop."""
    import shlex

    import tyro

    from plan2vec.train import TrainConfig
    args = shlex.split(cfg.train_args)
    try:
        tc = tyro.cli(TrainConfig, args=["--data", str(data), "--out", str(run)] + args)
    except SystemExit as e:
        raise SystemExit(f"error: --train-args {cfg.train_args!r} do not parse onto plan2vec.train's config") from e
    tc.seed = cfg.seed
    tc.local_metric.seed = cfg.seed if "--local-metric.seed" not in args else tc.local_metric.seed
    tc.device, tc.threads, tc.progress = cfg.device, cfg.threads, cfg.progress
    tc.resume = (Path(run) / "checkpoint.pt").exists()
    return tc


def smaller_data_set(data: Path, frames: int) -> Path | None:
    """The largest complete data set beside `data` named like it (`<task>-n<m>-s<seed>`) with m < frames: a
    larger collection of the same seed starts from its shards (collect's --grow-from), or None."""
    import re
    m = re.fullmatch(r"(.+)-n(\d+)-s(\d+)", Path(data).name)
    if m is None or not Path(data).parent.is_dir():
        return None
    best = None
    for p in Path(data).parent.glob(f"{m.group(1)}-n*-s{m.group(3)}"):
        k = re.fullmatch(rf"{re.escape(m.group(1))}-n(\d+)-s{m.group(3)}", p.name)
        if k is None or int(k.group(1)) >= frames or not _complete_data(p):
            continue
        if best is None or int(k.group(1)) > best[0]:
            best = (int(k.group(1)), p)
    return best[1] if best else None


def prepare(cfg: ClosedLoopConfig, on_stage=None) -> tuple[Path, Path | None, Path | None, dict]:
    """Make whatever is missing; returns (data, run or None, inverse model or None, seconds per stage).
    `on_stage(seconds)`, when given, is called with the stages finished so far after each one (the grid
    keeps them, so that a job killed midway keeps the time of what it finished)."""
    check_inputs(cfg)
    seconds = {}

    def finished(stage: str, secs: float) -> None:
        seconds[stage] = secs
        if on_stage is not None:
            on_stage(dict(seconds))
    data = default_data(cfg)
    if not _complete_data(data):
        if not cfg.prepare:
            raise SystemExit(f"error: {data}: no complete data set (collect one, or drop --no-prepare)")
        import sim
        from collect.core import CollectConfig, collect
        from collect.errors import GrowFromError
        t = time.time()
        learn = sim.data_task(cfg.task)  # rope-far collects the rope's data set: the same meta.json, shared runs
        print(f"[main job] collecting {frames_of(cfg)} frames of {learn} into {data} (seed {data_seed(cfg)})", flush=True)
        cc = CollectConfig(task=learn, n=frames_of(cfg), out=data, seed=data_seed(cfg),
                           workers=min(2, os.cpu_count() or 1), grow_from=smaller_data_set(data, frames_of(cfg)))
        try:
            collect(cc, out=data, progress=cfg.progress)
        except GrowFromError as e:  # a folder named like a smaller set that is another collection
            print(f"[main job] {e}: collecting every shard", flush=True)
            collect(dc_replace(cc, grow_from=None), out=data, progress=cfg.progress)
        finished("collect", round(time.time() - t, 1))
    run = default_run(cfg) if (needs_run(cfg) or cfg.run or (needs_inverse(cfg) and not cfg.inverse_model)) else None
    if needs_run(cfg) and (run / "node_latents.npy").exists() and cfg.prepare:
        from plan2vec.train import phi_stale_reason, set_phi_aside
        reason = phi_stale_reason(run, train_config(cfg, data, run))  # φ trained under other settings
        if reason:
            dest = set_phi_aside(run)
            print(f"[main job] {run}: φ was trained with {reason}; set aside in {dest}, training φ again on the "
                  "run's local metric and graph", flush=True)
    if needs_run(cfg) and not (run / "node_latents.npy").exists():
        if not cfg.prepare:
            raise SystemExit(f"error: {run}: no trained run (train it, or drop --no-prepare)")
        from plan2vec.train import train
        t = time.time()
        print(f"[main job] training the graph run (local metric, graph, plan2vec) into {run}", flush=True)
        train(train_config(cfg, data, run))
        finished("train", round(time.time() - t, 1))
    reps = rep_configs(cfg)
    if reps:
        from collect.dataset import open_dataset
        from eval.representations import ensure_trained
        ds = open_dataset(data)
        import torch
        torch.set_num_threads(cfg.threads)
        for name, rc in reps.items():
            _, secs = ensure_trained(name, ds, run, rc, cfg.seed, cfg.prepare)
            if secs is not None:
                finished(f"rep:{name}", secs)
    inv = None
    if needs_inverse(cfg):
        inv = Path(cfg.inverse_model) if cfg.inverse_model else run / "inverse_model.pt"
        stale = None
        if inv.exists() and not cfg.inverse_model and cfg.prepare:  # the run's own model, trained by an older default
            from eval.inverse_model import stale_reason
            stale = stale_reason(inv, cfg.inverse, cfg.task)
            if stale:
                print(f"[main job] {inv} was trained with {stale}: training it again", flush=True)
        if not inv.exists() or stale:
            if not cfg.prepare:
                raise SystemExit(f"error: {inv}: no inverse model (python -m eval.inverse_model --data DIR --out RUN)")
            from collect.dataset import open_dataset
            from eval.inverse_model import train_inverse_model
            t = time.time()
            print(f"[main job] training the inverse model into {inv}", flush=True)
            icfg = InverseModelConfig(**{**asdict(cfg.inverse), "seed": cfg.seed, "device": cfg.device,
                                         "threads": cfg.threads})
            train_inverse_model(open_dataset(data), icfg, inv, progress=cfg.progress)
            finished("inverse_model", round(time.time() - t, 1))
    return data, run, inv, seconds


def table(summaries: list[dict]) -> str:
    """Markdown table with 95% bootstrap intervals over the episodes of these results."""
    from eval.scoring import episode_metric

    head = "| method | servo | success (95% CI) | SPL | steps (success) | final dist | plan ms/decision | localise ms |"
    rows = [head, "|" + "---|" * 8]
    for s in summaries:
        recs = s["records"]
        su = bootstrap_ci([[episode_metric(r, "success") for r in recs]])
        spl = bootstrap_ci([[episode_metric(r, "spl") for r in recs]])
        st = bootstrap_ci([[episode_metric(r, "steps_success") for r in recs]])
        fd = np.mean([r["final_distance"] for r in recs])
        allp = np.array([t for r in recs for t in r["plan_ms_all"]])
        loc = np.mean([r["localise_ms"]["mean"] for r in recs])
        rows.append(f"| {s['method']} | {s['servo']} | {su[0]:.2f} [{su[1]:.2f}, {su[2]:.2f}] | {spl[0]:.2f} | "
                    f"{st[0]:.1f} | {fd:.3f} | {np.median(allp):.3f} | {loc:.2f} |")
    return "\n".join(rows)


def main(argv=None) -> list[dict]:
    import tyro

    cfg = tyro.cli(ClosedLoopConfig, args=argv)
    check_inputs(cfg)  # before collecting or training anything
    t0 = time.time()
    import torch
    torch.set_num_threads(cfg.threads)
    data, run, inv, seconds = prepare(cfg)
    t_eval = time.time()
    summaries = evaluate(cfg, data, run, inv)
    seconds["evaluate"] = round(time.time() - t_eval, 1)
    seconds["total"] = round(time.time() - t0, 1)
    print()
    print(f"{cfg.task}: {len(summaries[0]['records']) if summaries else 0} fixed {cfg.episode_set} episodes, "
          f"data {data}, run {run}, code {code_version()}")
    print(table(summaries))
    print(f"\nwall time: {seconds} (s) on {os.cpu_count()} CPU cores")
    atomic_write_json(Path(cfg.results) / cfg.task / f"closed_loop--seed{cfg.seed}.timing.json",
                      {"seconds": seconds, "config": asdict(cfg), "cpu_count": os.cpu_count(),
                       "code_version": code_version()})
    return summaries


if __name__ == "__main__":
    from collect.dataset import DatasetError
    from eval.methods import MethodError as _ME  # noqa: F401  (a ValueError)
    try:
        main()
    except (ValueError, FileNotFoundError, DatasetError) as e:  # bad input: one line that names it
        raise SystemExit(f"error: {e}")
