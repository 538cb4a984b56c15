"""Sharded, resumable, deterministic collection of passive random-policy episodes.

Episode i of a data set is generated from SeedSequence([seed, i]) alone, and a shard holds a fixed
range of episodes, so the data do not depend on the number of workers or on interruptions:
re-running the same command after a kill skips the complete shards and writes the rest.
Backends: `local` (this process, or `--workers` spawned processes) and `ray` (`collect.ray_backend`:
Ray tasks on a cluster); both run the same `collect.shard_worker.collect_shard`, so both write the same
bytes.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from importlib import metadata
from multiprocessing import get_context
from pathlib import Path
from typing import Literal

import numpy as np

from collect.dataset import (FORMAT_VERSION, DatasetError, atomic_write_text, clean_temporaries, read_meta, shard_info,
                             shard_name, verify_shard)
from collect.errors import CollectError, GrowFromError
from collect.policies import settings_for
# re-exported: the shard worker used to live here (tests/test_rope.py patches core._ENV_CACHE, reads episode_seeds)
from collect.shard_worker import _ENV_CACHE, collect_shard, episode_seeds  # noqa: F401

COLLECTOR_VERSION = "1"


@dataclass
class CollectConfig:
    """Collect passive random-policy episodes of one task into a data-set folder."""

    task: str = "pointmass-open"
    """task id (see `python -c 'import sim; print(sim.task_ids())'`)"""
    n: int = 20000
    """number of frames to collect (rounded up to whole episodes)"""
    out: Path | None = None
    """output folder (default: data/<task>-n<n>-s<seed>)"""
    seed: int = 0
    """master seed: episode i uses SeedSequence([seed, i])"""
    workers: int | None = None
    """worker processes of the local backend (each runs its own simulator and renderer; default: the
    available cores); the ray backend runs one shard per free CPU of the cluster instead"""
    overwrite: bool = False
    """delete an existing data set in --out and start again"""
    episode_length: int | None = None
    """frames per episode (default: the task's)"""
    shard_frames: int | None = None
    """about this many frames per shard (default: the task's collection setting)"""
    image_size: int | None = None
    """image height and width in pixels (default: the task's own, e.g. 64; larger mazes draw more)"""
    backend: Literal["local", "ray"] = "local"
    """'local': this machine (--workers processes); 'ray': one Ray task per shard on a Ray cluster
    (needs the `ray` extra; --out must be on storage every node mounts; same data as 'local')"""
    address: str | None = None
    """--backend ray: address of a running cluster (e.g. 10.0.0.1:6379); default: join the local one
    (RAY_ADDRESS or the latest `ray start` on this machine) or start one"""
    grow_from: Path | None = None
    """a complete smaller data set of the same task, seed, image size, episode length, shard size and
    collector version: its shards are linked in (copied across file systems) instead of collected again.
    Episode i depends only on (seed, i), so shard k holds the same episodes and bytes in both; each is
    checked (its crc32s and its episode table) before it is used"""


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "mujoco", "dm-control", "pybullet", "torch", "plan2vec-bench"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def plan_shards(n_episodes: int, per_shard: int) -> list[list[int]]:
    return [list(range(s, min(s + per_shard, n_episodes))) for s in range(0, n_episodes, per_shard)]


# what must match to resume a data set; how it is collected (workers, backend, address) may change
_IDENTITY = ("task", "image_size", "seed", "episode_length", "n_episodes", "episodes_per_shard", "collector_version")


def prepare(cfg: CollectConfig, out: Path) -> dict:
    """Validate arguments and the output folder; return the meta.json contents for this run."""
    import sim
    info = sim.task_info(cfg.task)  # raises with the known ids
    if cfg.n <= 0:
        raise CollectError(f"--n must be a positive number of frames, got {cfg.n}")
    if cfg.workers is not None and cfg.workers <= 0:
        raise CollectError(f"--workers must be at least 1, got {cfg.workers}")
    if cfg.image_size is None:  # the task's own size, recorded in meta.json like a given one
        import dataclasses
        probe = sim.make(cfg.task)
        cfg = dataclasses.replace(cfg, image_size=int(probe.image_size))
        probe.close()
    if cfg.image_size < 16:
        raise CollectError(f"--image-size must be at least 16, got {cfg.image_size}")
    if cfg.backend not in ("local", "ray"):
        raise CollectError(f"--backend must be 'local' or 'ray', got {cfg.backend!r}")
    if cfg.address is not None and cfg.backend != "ray":
        raise CollectError("--address is for --backend ray")
    if cfg.backend == "ray":  # fail before touching --out
        from sim.optional import require
        require("ray", "ray", "collection with --backend ray")
    env_cls_len = cfg.episode_length
    if env_cls_len is None:
        env = sim.make(cfg.task, image_size=cfg.image_size)
        env_cls_len = env.episode_length
        dims = (env.state_dim, env.action_dim)
        env.close()
    else:
        env = sim.make(cfg.task, image_size=cfg.image_size)
        dims = (env.state_dim, env.action_dim)
        env.close()
    if env_cls_len < 2:
        raise CollectError(f"--episode-length must be at least 2 frames, got {env_cls_len}")
    n_episodes = -(-cfg.n // env_cls_len)
    shard_frames = cfg.shard_frames or settings_for(cfg.task).shard_frames
    if shard_frames <= 0:
        raise CollectError(f"--shard-frames must be positive, got {shard_frames}")
    per_shard = max(1, shard_frames // env_cls_len)
    meta = {
        "format": FORMAT_VERSION, "collector_version": COLLECTOR_VERSION, "task": cfg.task,
        "task_description": info.description, "image_size": cfg.image_size, "camera": "top-down, whole arena",
        "seed": cfg.seed, "episode_length": env_cls_len, "n_frames_requested": cfg.n,
        "n_episodes": n_episodes, "n_frames": n_episodes * env_cls_len, "episodes_per_shard": per_shard,
        "n_shards": len(plan_shards(n_episodes, per_shard)), "state_dim": dims[0], "action_dim": dims[1],
        "split": "episode i is validation when i % 10 == 9", "policy": settings_for(cfg.task).policy.__name__,
        "versions": _versions(), "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "complete": False,
    }
    if out.exists() and any(out.iterdir()):
        if cfg.overwrite:
            shutil.rmtree(out)
        elif not (out / "meta.json").exists():
            raise CollectError(f"{out} exists, is not empty and holds no data set; choose another --out or pass --overwrite")
        else:
            old = read_meta(out)
            diff = [f"{k}: {old.get(k)!r} there, {meta[k]!r} now" for k in _IDENTITY if old.get(k) != meta[k]]
            if diff:
                raise CollectError(f"{out} holds a different data set ({'; '.join(diff)}); refusing to mix them. "
                                   "Use another --out, or --overwrite to start again.")
            meta["started"] = old.get("started")
    return meta


GROW_IDENTITY = tuple(k for k in _IDENTITY if k != "n_episodes")  # what a smaller data set must share to lend shards


def grow_mismatch(src: Path, meta: dict) -> str | None:
    """Why the data set at `src` cannot lend its shards to the collection described by `meta` (None if it can)."""
    try:
        old = read_meta(src)
    except (OSError, ValueError, DatasetError) as e:
        return f"{src}: no readable data set ({e})"
    if not old.get("complete"):
        return f"{src}: its collection is not complete"
    diff = [f"{k}: {old.get(k)!r} there, {meta[k]!r} here" for k in GROW_IDENTITY if old.get(k) != meta[k]]
    return f"{src} is another collection ({'; '.join(diff)})" if diff else None


def _grow_from(src: Path, out: Path, meta: dict, shards: list[list[int]], todo: list[int],
               invalid: int) -> tuple[list[int], int]:
    """Link the shards of `src` that this collection still needs; returns (shards still to collect, invalid)."""
    why = grow_mismatch(src, meta)
    if why:
        raise GrowFromError(f"--grow-from: {why}")
    left, lent = [], 0
    for i in todo:
        have = src / "shards" / shard_name(i)
        info = shard_info(have)
        if info is None:
            left.append(i)
            continue
        try:
            verify_shard(have)
        except DatasetError as e:  # a damaged source shard: this one is simulated again (the same bytes)
            print(f"[collect] --grow-from: {e}; collecting shard {i} instead", flush=True)
            left.append(i)
            continue
        table = np.load(have / "episodes.npy")
        if [int(e) for e in table[:, 0]] != shards[i]:  # the smaller set's last shard may hold fewer episodes
            left.append(i)
            continue
        tmp = out / "shards" / f".{shard_name(i)}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        for f in have.iterdir():
            try:
                os.link(f, tmp / f.name)
            except OSError:  # another file system
                shutil.copy2(f, tmp / f.name)
        os.rename(tmp, out / "shards" / shard_name(i))
        invalid += info.get("invalid_episodes", 0)
        lent += 1
    print(f"[collect] {lent} of {len(todo)} shards linked from {src}; {len(left)} to collect", flush=True)
    return left, invalid


def _workers(cfg: CollectConfig) -> int:
    """--workers, or the cores this process may use."""
    if cfg.workers is not None:
        return int(cfg.workers)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def collect(cfg: CollectConfig, out: Path | None = None, progress: bool = True) -> Path:
    """Run (or resume) a collection; returns the data-set folder."""
    from tqdm import tqdm

    out = Path(out or cfg.out or f"data/{cfg.task}-n{cfg.n}-s{cfg.seed}")
    meta = prepare(cfg, out)
    out.mkdir(parents=True, exist_ok=True)
    meta.setdefault("started", None)
    meta["started"] = meta["started"] or time.strftime("%Y-%m-%dT%H:%M:%S")
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=2))
    clean_temporaries(out)
    shards = plan_shards(meta["n_episodes"], meta["episodes_per_shard"])
    todo, invalid = [], 0
    for i, eps in enumerate(shards):
        info = shard_info(out / "shards" / shard_name(i))
        if info is None:
            todo.append(i)
        else:
            invalid += info.get("invalid_episodes", 0)
    if cfg.grow_from is not None and todo:
        todo, invalid = _grow_from(Path(cfg.grow_from), out, meta, shards, todo, invalid)
    t0 = time.time()
    done_frames = (len(shards) - len(todo)) * meta["episodes_per_shard"] * meta["episode_length"]
    bar = tqdm(total=meta["n_frames"], initial=min(done_frames, meta["n_frames"]), unit="frame",
               desc=f"collect {cfg.task}", disable=not progress, dynamic_ncols=True)
    args = lambda i: (str(out), cfg.task, meta["image_size"], cfg.seed, i, shards[i], meta["episode_length"])
    if cfg.backend == "ray" and todo:
        from collect.ray_backend import run_shards
        for _, f, bad in run_shards([args(i) for i in todo], cfg.address):
            invalid += bad
            bar.update(f)
    elif _workers(cfg) == 1 or len(todo) <= 1:
        for i in todo:
            _, f, bad = collect_shard(*args(i))
            invalid += bad
            bar.update(f)
    else:
        # spawn, not fork: a forked GL/EGL or PyBullet context is not safe to reuse in a child
        with ProcessPoolExecutor(min(_workers(cfg), len(todo)), mp_context=get_context("spawn")) as pool:
            futs = [pool.submit(collect_shard, *args(i)) for i in todo]
            for fut in as_completed(futs):
                _, f, bad = fut.result()
                invalid += bad
                bar.update(f)
    bar.close()
    clean_temporaries(out)  # what a worker that died mid-shard left (its shard was written again)
    meta.update(complete=True, invalid_episodes=invalid, finished=time.strftime("%Y-%m-%dT%H:%M:%S"),
                last_run_seconds=round(time.time() - t0, 2))
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=2))
    from collect.figures import write_figures
    write_figures(out)
    return out


def main_for_task(task_id: str, default_out: str | None = None, argv=None) -> Path:
    """CLI entry of collect/<script>.py: `--task` defaults to `task_id` and must share its traits' family
    (collect/pointmass.py collects every navigation task: the point-mass rooms and the point mazes)."""
    import tyro

    import sim
    from sim.optional import MissingExtraError

    cfg = tyro.cli(CollectConfig, default=CollectConfig(task=task_id), args=argv)
    family = sim.traits(task_id).family
    try:
        if sim.traits(cfg.task).family != family:
            known = [t for t in sim.task_ids() if sim.traits(t).family == family]
            raise CollectError(f"this script collects {family} tasks ({', '.join(known)}), not {cfg.task!r}")
        path = collect(cfg, out=cfg.out or (Path(default_out) if default_out and cfg.task == task_id else None))
    except (CollectError, sim.UnknownTaskError, MissingExtraError) as e:
        raise SystemExit(f"error: {e}")
    print(f"data set: {path}")
    return path
