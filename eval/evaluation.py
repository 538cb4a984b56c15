"""Evaluating the jobs of a config (eval/jobs.py): one method × servo over the fixed episodes (`evaluate_job`,
which writes its result file), and every job of a config (`evaluate`: complete result files are reused;
with several --eval-workers the jobs are first shared out to that many processes)."""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from collect.provenance import machine_info
from eval.common import atomic_write_json, code_version, single_query_threads, write_jsonl
from eval.config import ClosedLoopConfig
from eval.jobs import (agent_key, agent_settings, complete_result, derivable_episodes, derived_record, es_kind, file_sha,
                       identity, inverse_pair_range, jobs, needs_run, protocol, rep_configs, representations_of,
                       PHI_REPRESENTATION, result_stem, settings_label, short_hash, variant_label)
from eval.methods import Method
from eval.planners import make_planner
from eval.rollout import StuckEscape, check_escape, image_step_change, rollout_lockstep
from eval.scoring import summarise
from eval.servos import make_servo


# ---------------------------------------------------------------------------------------------
# one method × servo over the episodes
def evaluate_job(env, ds, es, method: Method, servo_name: str, cfg: ClosedLoopConfig, models=None,
                 oracle_graph=None, inverse_path: Path | None = None, out_dir: Path | None = None,
                 base: dict | None = None, step_change: float | None = None,
                 bar_position: int = 0, derive: tuple[str, list[dict]] | None = None,
                 goal_images: dict | None = None, envs: list | None = None) -> tuple[list[dict], dict]:
    """Evaluate one method × servo on the episode set `es`; writes the JSONL + summary under out_dir.

    base: the identity and provenance fields every record carries; step_change: the data set's
    `image_step_change` (computed here when None); bar_position: the progress bar's row (one per
    evaluation process; a bar on a row other than 0 is cleared when done); derive: (result key, records) of
    the escape-on result whose undetected episodes this escape-off job copies (`derive_escape_off`);
    goal_images: episode id → goal image, filled and reused across the jobs of one episode set (the rope
    draws a goal by rebuilding the world and replaying its moves: drawn once, a seed's rope evaluations
    took 14.3 min instead of 28.9); envs: the lockstep's environments of the task, kept across the jobs of an
    evaluation (grown to --eval-batch as needed; `env` is the first)."""
    from tqdm import tqdm

    from eval.episodes import check_goal_image, goal_image
    from eval.localise import LocalMetricLocaliser
    from eval.oracle_graph import StateLocaliser
    from eval.rollout_gif import RolloutRecorder

    episodes = es.episodes[: cfg.episodes] if cfg.episodes else es.episodes
    uses_gt = method.planner == "oracle" or models is None
    representation = models.reps[method.representation] if method.representation else None
    def build(models):
        return make_planner(method.planner, models=None if method.planner == "oracle" else models,
                            oracle_graph=oracle_graph, lookahead=cfg.lookahead, interp_step=cfg.interp_step,
                            dijkstra_weight=cfg.dijkstra_weight, seed=cfg.seed, min_separation=cfg.min_separation,
                            max_hops=cfg.max_hops, env=env, representation=representation, label=method.name,
                            lrta=cfg.lrta, avoid_revisits=cfg.avoid_revisits,
                            revisit_memory=cfg.revisit_memory, revisit_release=cfg.revisit_release)
    planner = build(models)
    localiser = StateLocaliser(oracle_graph) if uses_gt else LocalMetricLocaliser(models, cfg.localise_k)
    servo = make_servo(servo_name, inverse_path, cfg.device, cfg.servo_retries, cfg.servo_tta)
    base = dict(base or {})
    if cfg.cleanup and not uses_gt:  # practise on the clean-up episodes, drop the edges it got stuck on
        from eval.cleanup import clean_up
        step_change = image_step_change(ds) if step_change is None else step_change
        models, base["cleanup"] = clean_up(env, ds, models, planner, localiser, servo, representation, cfg,
                                           step_change, label=f"{method.name}/{servo_name}")
        planner = build(models)
        print(f"[closed loop] {method.name}/{servo_name} clean-up: {base['cleanup']}", flush=True)
    escape = None
    if cfg.escape:
        step_change = image_step_change(ds) if step_change is None else step_change
        escape = StuckEscape(planner, step_change, cfg.stuck_window, cfg.stuck_change)
    out_dir = Path(out_dir) if out_dir else Path(cfg.results) / es.task
    stem = result_stem(base["identity"]) if "identity" in base else f"{method.name.replace('/', '-')}--{servo_name}"
    base.update({"n_nodes": int(planner.graph.n_nodes), "graph": "ground-truth" if uses_gt else "local-metric"})
    n_derived = 0
    records: list[dict | None] = [None] * len(episodes)
    copyable = derivable_episodes(derive[1], planner) if derive is not None and escape is None else {}
    bar = tqdm(total=len(episodes), desc=f"{es.task} {method.name}/{servo_name}", disable=not cfg.progress,
               dynamic_ncols=True, position=bar_position, leave=bar_position == 0)
    queue, meta = [], []  # the episodes to simulate: (ep, goal image, GIF recorder), (position, ep, match)
    for k, ep in enumerate(episodes):
        src = copyable.get(ep.id) if k >= cfg.gifs else None
        if src is not None:  # the escape-on rollout never detected a stuck window: the same rollout
            records[k] = derived_record(base, src, derive[0])
            n_derived += 1
            bar.update(1)
            continue
        gimg = goal_images.get(ep.id) if goal_images is not None else None
        if gimg is None:
            gimg = goal_image(env, ep)
            if goal_images is not None:
                goal_images[ep.id] = gimg
        match = check_goal_image(ep, gimg, es.task)
        rec_gif = RolloutRecorder(env, gimg, ep.goal_state, cfg.gif_scale, f"{method.name}/{servo_name} ep{ep.id}") \
            if k < cfg.gifs else None
        queue.append((ep, gimg, rec_gif))
        meta.append((k, ep, match))

    def done(i: int, r: dict) -> None:
        k, ep, match = meta[i]
        rec_gif = queue[i][2]
        if rec_gif is not None:
            rec_gif.save(out_dir / "gifs" / f"{stem}--ep{ep.id}.gif")
        records[k] = {**base, "episode": ep.id, "goal_image_match": match, **r}
        bar.update(1)
        bar.set_postfix(success=f"{np.mean([x['success'] for x in records if x is not None]):.2f}")
    lockstep = {"batch": 1, "batched_localise": False, "batched_servo": False}
    if queue:
        slots = lockstep_slots(env, envs, planner, escape, step_change, cfg,
                               len(queue) if planner.episode_independent else 1)
        batching(models, servo, localiser, ds, len(slots))
        lockstep = {"batch": len(slots), "batched_localise": bool(getattr(localiser, "batched", False)),
                    "batched_servo": bool(getattr(servo, "batched", False))}
        rollout_lockstep(slots, ds, queue, localiser, servo, models=models, representation=representation,
                         on_done=done)
    bar.close()
    summary = {**base, **summarise(records), "config": asdict(cfg), "lockstep": lockstep,
               "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    if derive is not None:
        summary["derived"] = {"from": derive[0], "episodes": n_derived}
        print(f"[closed loop] {method.name}/{servo_name}: {n_derived} of {len(records)} episodes taken from the "
              f"escape-on result {derive[0]} (no stuck window detected there)", flush=True)
    write_jsonl(out_dir / f"{stem}.jsonl", records)
    atomic_write_json(out_dir / f"{stem}.summary.json", summary)
    return records, summary


def lockstep_slots(env, envs: list | None, planner, escape, step_change, cfg: ClosedLoopConfig, n: int) -> list:
    """The lockstep's (env, planner, escape) per episode in flight: min(--eval-batch, n) of them. The first
    is `env`, `planner` and `escape` themselves; the others have environments of their own (from `envs`,
    grown as needed) and shallow copies of the planner (the graph, latents and indices shared; `begin`
    and the escape's `reset` give each copy its own episode state) with an escape of their own."""
    import copy

    import sim
    b = max(1, min(int(cfg.eval_batch), int(n)))
    envs = envs if envs is not None else [env]
    if not envs or envs[0] is not env:
        raise ValueError("lockstep_slots: envs must start with the job's env")
    while len(envs) < b:
        envs.append(sim.make(env.task_id))
    slots = [(env, planner, escape)]
    for j in range(1, b):
        p = copy.copy(planner)
        slots.append((envs[j], p, StuckEscape(p, step_change, cfg.stuck_window, cfg.stuck_change)
                      if escape is not None else None))
    return slots


def batching(models, servo, localiser, ds, batch: int) -> None:
    """Switch on the batched localisation and servo calls where the networks give every row of a batch of
    up to `batch` what a batch of one gives (`plan2vec.nets.batch_invariant`, on the graph's node frames;
    checked once per model and batch size in a process). Where it does not hold, the calls stay one per
    episode and the records are still those of one episode at a time."""
    from eval.localise import LocalMetricLocaliser
    from eval.servos import LearnedServo
    from plan2vec.nets import batch_invariant
    if batch < 2 or models is None:
        return
    frames = np.sort(np.asarray(models.graph.frames[:batch], dtype=np.int64))
    if len(frames) < batch:
        return
    obs = np.asarray(ds.images[frames]) if models.obs_kind == "image" else np.asarray(ds.states[frames], np.float32)
    if isinstance(localiser, LocalMetricLocaliser):
        def search_invariant() -> bool:  # faiss: SEARCH_BATCH queries find what each finds alone
            from eval.localise import SEARCH_BATCH
            e = np.asarray(models.local_encode(obs), dtype=np.float32)[:SEARCH_BATCH]
            d, i = models.search(e, localiser.k)
            return all(np.array_equal(d[r], d1[0]) and np.array_equal(i[r], i1[0])
                       for r in range(len(e)) for d1, i1 in [models.search(np.array(e[r])[None], localiser.k)])
        localiser.batched = _checked(("encode", id(models.local_encode), batch), models.local_encode,
                                     lambda: batch_invariant(models.local_encode, [obs], batch)
                                     and search_invariant())
    if isinstance(servo, LearnedServo):
        cur = obs if servo.obs_kind == models.obs_kind else (
            np.asarray(ds.images[frames]) if servo.obs_kind == "image" else np.asarray(ds.states[frames], np.float32))
        tgt = cur[::-1].copy()
        servo.batched = _checked(("servo", id(servo.model), batch), servo.model,
                                 lambda: batch_invariant(servo.model.predict, [cur, tgt], batch))


def cached_step_change(ds, models) -> float:
    """`image_step_change(ds)`, kept in the run's eval_cache/ (named by the data set) so that each
    evaluation process of a run reads it instead of reading 8000 frames again."""
    if models is None or models.run_dir is None:
        return image_step_change(ds)
    from eval.representations import _data_fingerprint
    p = Path(models.run_dir) / "eval_cache" / f"image_step_change-{_data_fingerprint(ds)}.json"
    try:
        return float(json.loads(p.read_text())["image_step_change"])
    except (OSError, ValueError, KeyError, TypeError):
        v = image_step_change(ds)
        atomic_write_json(p, {"image_step_change": v, "data": str(getattr(ds, "root", ""))})
        return v


def _goal_image_cache(models, es) -> Path | None:
    if models is None or getattr(models, "run_dir", None) is None:
        return None
    return Path(models.run_dir) / "eval_cache" / f"goal_images-{es.task}-{es_kind(es)}-{es.fingerprint()}.npz"


def cached_goal_images(models, es) -> dict[int, np.ndarray]:
    """The goal images of episode set `es` kept in the run's eval_cache/ (episode id → image), only those whose
    sha256 is the episode's `goal_image_sha256`; {} without a run or a readable cache. The rope draws a goal by
    rebuilding the world and replaying its 10–20 moves (about 5 s a far goal): kept, each evaluation process
    and pass of a run reads them instead of drawing them again."""
    from eval.episodes import image_sha256
    p = _goal_image_cache(models, es)
    if p is None or not p.exists():
        return {}
    want = {ep.id: ep.goal_image_sha256 for ep in es.episodes}
    try:
        with np.load(p) as z:
            got = {int(k[3:]): z[k] for k in z.files if k.startswith("ep_")}
    except (OSError, ValueError, KeyError):
        print(f"[closed loop] {p}: not a readable goal-image cache; drawing the goals again", flush=True)
        return {}
    return {i: img for i, img in got.items() if i in want and image_sha256(img) == want[i]}


def keep_goal_images(models, es, images: dict[int, np.ndarray], had: int) -> None:
    """Write `images` into the run's goal-image cache when they are more than the `had` it held (atomically:
    evaluation processes of one run may write at once, each a complete file)."""
    import io

    from eval.common import atomic_write_bytes
    from eval.episodes import image_sha256
    p = _goal_image_cache(models, es)
    want = {ep.id: ep.goal_image_sha256 for ep in es.episodes}
    keep = {i: img for i, img in images.items() if want.get(i) == image_sha256(img)}
    if p is None or len(keep) <= had:
        return
    buf = io.BytesIO()
    np.savez(buf, **{f"ep_{i}": keep[i] for i in sorted(keep)})
    atomic_write_bytes(p, buf.getvalue())


_BATCH_CHECKS: dict = {}


def _checked(key, obj, check) -> bool:
    """check() once per (what, id(obj), batch) in a process (obj is kept, so that its id is not reused)."""
    if key not in _BATCH_CHECKS:
        _BATCH_CHECKS[key] = (obj, bool(check()))
        if not _BATCH_CHECKS[key][1]:
            print(f"[closed loop] {key[0]}: a batch of {key[2]} does not give each row what a batch of one gives "
                  "on this machine; one call per episode", flush=True)
    return _BATCH_CHECKS[key][1]


# ---------------------------------------------------------------------------------------------
# every job of a config
EVAL_COST_VERSION = 4  # bumped by a change that makes an evaluation cheaper or costlier without changing its
# records, so that bench/grid_time.py projects evaluations from the current cost (recorded in run_timings.json):
# 2 = escape-off episodes copied from their escape-on twin where the escape never fired, goal images drawn
# once per evaluation instead of once per job; 3 = episodes in lockstep (--eval-batch), the ground-truth graph
# and the image step change kept in the run's eval_cache/ (built once per run, not once per process); 4 = the goal
# images kept in the run's eval_cache/ too (the rope redraws a goal by replaying its moves: once per run, not per pass)
PARALLEL_MIN_EPISODES = 400  # auto --eval-workers: below this many episodes in all, one process (each process
# loads the run itself, ~8 s of CPU measured, against ~0.25 s an episode)
PARALLEL_MAX_FRAMES = 200_000  # auto --eval-workers: above this many frames, one process (each holds its own models)


def eval_workers(cfg: ClosedLoopConfig, n_jobs: int, n_episodes: int, frames: int) -> int:
    """How many processes evaluate: --eval-workers, or for 0 the CPU cores (at most one per job), one for a
    short evaluation or a large data set."""
    if cfg.eval_workers < 0:
        raise ValueError(f"--eval-workers {cfg.eval_workers}: expected 0 (auto) or a number of processes")
    if cfg.eval_workers:
        return max(1, min(cfg.eval_workers, n_jobs))
    if n_jobs * n_episodes < PARALLEL_MIN_EPISODES or frames > PARALLEL_MAX_FRAMES:
        return 1
    return max(1, min(os.cpu_count() or 1, n_jobs))


def _eval_worker(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
                 taken, position: int) -> None:
    """One evaluation process: runs the jobs it takes first (`taken`: a shared flag per job)."""
    def take(k: int) -> bool:
        with taken.get_lock():
            if taken[k]:
                return False
            taken[k] = 1
            return True
    evaluate(cfg, data, run, inverse_path, _take=take, _bar_position=position)


def _evaluate_in_parallel(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
                          n_jobs: int, workers: int) -> set[int]:
    """Evaluate every job with `workers` spawned processes (each loads the data set and models itself);
    the caller then reads the complete result files. Returns the indices of the jobs those processes
    evaluated (the others were complete before). A failed process is an error naming it."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")  # no fork: torch, faiss and the renderer's GL context do not survive one
    taken = ctx.Array("b", n_jobs)
    procs = [ctx.Process(target=_eval_worker, args=(cfg, data, run, inverse_path, taken, w),
                         name=f"closed-loop evaluation {w + 1}/{workers}") for w in range(workers)]
    print(f"[closed loop] evaluating {n_jobs} jobs with {workers} processes", flush=True)
    for pr in procs:
        pr.start()
    try:
        for pr in procs:
            pr.join()
    finally:
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
    failed = [f"{pr.name} (exit {pr.exitcode})" for pr in procs if pr.exitcode != 0]
    if failed:
        raise SystemExit(f"error: {', '.join(failed)} failed (its message is above); complete result files are "
                         f"kept and the next run resumes from them")
    return {k for k in range(n_jobs) if taken[k]}


def evaluate(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
             models=None, episode_set=None, _take=None, _bar_position: int = 0) -> list[dict]:
    """Every job of cfg on the fixed episodes (`episode_set` overrides the task's committed set, for
    tests); returns the summaries (reusing complete result files). With several --eval-workers (and no
    `models` or `episode_set` given) the jobs are first run by that many processes.
    `_take(k)`: in such a process, whether it takes job k (False: another one does); `_bar_position`:
    that process's progress-bar row."""
    import torch

    import sim
    from collect.dataset import open_dataset
    from eval import episodes as E
    from eval.models import load_run
    from eval.oracle_graph import ground_truth_graph
    from eval.representations import _data_fingerprint

    check_escape(cfg.stuck_window, cfg.stuck_change)
    if cfg.eval_batch < 1:
        raise ValueError(f"--eval-batch {cfg.eval_batch}: expected at least 1 (1: one episode at a time)")
    torch.set_num_threads(cfg.eval_threads)
    single_query_threads()
    ds = open_dataset(data)
    accepted = dict.fromkeys((cfg.task, sim.data_task(cfg.task)))  # its own data sets, or its data task's
    if ds.task not in accepted:
        raise SystemExit(f"error: {data} holds {ds.task!r}, not {' or '.join(map(repr, accepted))}")
    all_jobs = jobs(cfg)
    es = episode_set if episode_set is not None else E.load_or_create(cfg.task, kind=cfg.episode_set,
                                                                      progress=cfg.progress)
    n = min(cfg.episodes or len(es.episodes), len(es.episodes))
    fresh: set[int] = set()  # jobs this call's evaluation processes evaluated (their files are not "reused")
    if _take is None and models is None and episode_set is None:
        workers = eval_workers(cfg, len(all_jobs), n, len(ds))
        if workers > 1:
            fresh = _evaluate_in_parallel(cfg, data, run, inverse_path, len(all_jobs), workers)
            cfg = dataclasses.replace(cfg, overwrite=False)  # what they wrote is read back, not redone
    env = sim.make(cfg.task)
    envs = [env]  # the lockstep's environments (evaluate_job adds what --eval-batch needs), kept across jobs
    reps = representations_of(cfg)
    if models is None and run is not None and (run / "graph.npz").exists():
        models = load_run(run, ds, cfg.device, reps=reps, rep_configs=rep_configs(cfg))
    if models is None and needs_run(cfg):
        raise SystemExit(f"error: methods {[m.name for m, _ in all_jobs if m.uses_run_graph]} need a run folder "
                         f"with graph.npz ({run})")
    missing = [r for r in reps if models is not None and r not in models.reps]
    if missing:
        raise SystemExit(f"error: representations {missing} are not loaded in the run")
    oracle_graph = None
    if any(m.planner == "oracle" for m, _ in all_jobs) or models is None:
        oracle_graph = ground_truth_graph(env, ds, models.graph.frames if models is not None else None,
                                          cache_dir=models.run_dir / "eval_cache"
                                          if models is not None and models.run_dir is not None else None)
    inverse_sha = file_sha(inverse_path) if inverse_path else None
    inverse_pairs = inverse_pair_range(inverse_path) if inverse_path else None
    data_fp = _data_fingerprint(ds)
    train_code = (getattr(models, "config", None) or {}).get("code_version") if models is not None else None
    summaries, step_change = [], None
    goal_images = cached_goal_images(models, es)  # of `es`, drawn once for all its jobs (and kept in the run)
    had_goal_images = len(goal_images)
    out_dir = Path(cfg.results) / cfg.task
    job_cfg = cfg
    order = list(range(len(all_jobs)))
    if _take is not None:  # an evaluation process takes the jobs that run one episode at a time first (random):
        # the longest, they would otherwise be the tail that one process runs while the others wait
        from eval.planners import planner_class
        order.sort(key=lambda k: planner_class(all_jobs[k][0].planner).episode_independent)
    for k in order:
        method, servo = all_jobs[k]
        cfg = job_cfg
        if cfg.cleanup and (method.planner == "oracle" or models is None):
            cfg = dataclasses.replace(cfg, cleanup=False)  # the ground-truth graph has nothing to clean
        rep = models.reps[method.representation] if method.representation else None
        ident = identity(cfg, method, servo, env, es, models, rep, inverse_sha, data_fp)
        key = short_hash(ident)
        base = {"identity": ident, "result_key": key, "task": cfg.task, "method": method.name,
                "representation": method.representation, "planner": method.planner, "servo": servo,
                "name": cfg.name or f"seed{cfg.seed}", "seed": cfg.seed,
                "ablation": settings_label(variant_label(models, rep, cfg.escape, cfg.cleanup,
                                                         uses_phi=method.representation == PHI_REPRESENTATION),
                                           agent_settings(cfg), ident["planner"]["settings"], method.planner),
                "episodes_version": es.version, "episodes_fingerprint": es.fingerprint(), "episode_set": es_kind(es),
                "protocol": protocol(cfg, env, es), "protocol_hash": ident["protocol_hash"],
                "agent_key": agent_key(cfg), "agent": agent_settings(cfg),
                "code": {"train": (rep.identity.get("code_version") if rep is not None else None) or train_code,
                         "eval": code_version()},
                "code_version": code_version(),
                "seeds": {"data": ds.meta.get("seed"), "train": cfg.seed,
                          "local_metric": ((models.config or {}).get("seeds") or {}).get("local_metric")
                          if models is not None else None,
                          "representation": rep.identity.get("seed") if rep is not None else None},
                "threads": {"train": (rep.identity.get("torch_threads") if rep is not None else None)
                            or ((models.config or {}).get("torch_threads") if models is not None else None),
                            "eval": cfg.eval_threads},
                # the CPU and kernels of training and of this evaluation (numerics depend on them; not hashed)
                "machine": {"train": (rep.identity.get("machine") if rep is not None else None)
                            or ((models.config or {}).get("machine") if models is not None else None),
                            "eval": machine_info()},
                "train_seconds": rep.identity.get("train_seconds") if rep is not None else None,
                "data": str(data), "data_frames": len(ds), "run": str(run) if run else None,
                "variant": getattr(models, "variant", {}) if models is not None else {},
                "inverse_model": str(inverse_path) if inverse_path and servo == "learned" else None,
                "inverse_model_sha": inverse_sha if servo == "learned" else None,
                "servo_pairs_k_max": inverse_pairs if servo == "learned" else None}
        stem = result_stem(ident)
        recs = None if cfg.overwrite else complete_result(out_dir / f"{stem}.jsonl", es, n, key)
        if recs is not None:
            if _take is None:
                if k not in fresh:
                    print(f"[closed loop] {out_dir / stem}.jsonl is complete; reusing it (--overwrite re-runs)")
                # `reused`: its file existed before this call (a grid's timing then measures no evaluation)
                summaries.append({**recs[0], **summarise(recs), "records": recs, "reused": k not in fresh})
            continue
        if _take is not None and not _take(k):
            continue  # another evaluation process has it
        if cfg.escape and step_change is None:
            step_change = cached_step_change(ds, models)  # once for every job of this data set
        derive = None
        if not cfg.escape and not cfg.cleanup and cfg.derive_escape_off:
            on_ident = identity(dataclasses.replace(cfg, escape=True), method, servo, env, es, models, rep,
                                inverse_sha, data_fp)
            on_key = short_hash(on_ident)
            on_recs = complete_result(out_dir / f"{result_stem(on_ident)}.jsonl", es, n, on_key)
            derive = (on_key, on_recs) if on_recs is not None else None
        recs, summary = evaluate_job(env, ds, es, method, servo, cfg, models, oracle_graph,
                                     inverse_path if servo == "learned" else None, out_dir, base, step_change,
                                     bar_position=_bar_position, derive=derive, goal_images=goal_images,
                                     envs=envs)
        summaries.append({**summary, "records": recs})
        keep_goal_images(models, es, goal_images, had_goal_images)
        had_goal_images = max(had_goal_images, len(goal_images))
    for e in envs:
        e.close()
    return summaries
