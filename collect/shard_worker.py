"""The shard worker: generate one shard's episodes and write it atomically (`collect_shard`).

Both backends run this very function, `collect.core` in this process or its spawned worker processes
and `collect.ray_backend` as Ray tasks, so the data do not depend on the backend. Episode i of a data
set is generated from SeedSequence([seed, i]) alone (`episode_seeds`); this module imports neither
backend.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from collect.dataset import write_shard
from collect.policies import settings_for

MAX_ATTEMPTS = 20  # an episode that blows up is redrawn (new attempt seed) at most this often


def episode_seeds(seed: int, episode: int, attempt: int = 0) -> tuple[int, int]:
    """(env seed, policy seed) of an episode attempt, from the master seed only."""
    ss = np.random.SeedSequence([seed, episode, attempt])
    a, b = ss.generate_state(2)
    return int(a), int(b)


_ENV_CACHE: dict = {}


def _env(task: str, image_size: int):
    key = (task, image_size)
    if key not in _ENV_CACHE:  # one simulator + renderer per process, reused across shards
        import sim
        _ENV_CACHE[key] = sim.make(task, image_size=image_size)
    return _ENV_CACHE[key]


def rollout(env, policy_factory, seed: int, episode: int, length: int):
    """One valid episode: (images, states, actions, env seed, invalid attempts)."""
    for attempt in range(MAX_ATTEMPTS):
        env_seed, pol_seed = episode_seeds(seed, episode, attempt)
        obs, info = env.reset(seed=env_seed)
        policy = policy_factory(env, np.random.default_rng(pol_seed))
        policy.reset(obs, info)
        imgs, states, acts = [obs], [info["state"]], []
        ok = True
        for _ in range(length - 1):
            a = np.asarray(policy.act(obs, info), dtype=np.float64)
            obs, _, terminated, _, info = env.step(a)
            if terminated or info.get("invalid", False):
                ok = False
                break
            acts.append(a)
            imgs.append(obs)
            states.append(info["state"])
        if ok:
            acts.append(np.full(env.action_dim, np.nan))
            return np.stack(imgs).astype(np.uint8, copy=False), np.stack(states), np.stack(acts), env_seed, attempt
    raise RuntimeError(f"{env.task_id}: episode {episode} blew up {MAX_ATTEMPTS} times in a row")


def collect_shard(root: str, task: str, image_size: int, seed: int, shard: int, episodes: list[int],
                  length: int) -> tuple[int, int, int]:
    """Generate and atomically write one shard; returns (shard, frames, invalid episodes)."""
    env = _env(task, image_size)
    policy_factory = settings_for(task).policy
    imgs, states, acts, table, invalid, first = [], [], [], [], 0, 0
    for ep in episodes:
        im, st, ac, env_seed, bad = rollout(env, policy_factory, seed, ep, length)
        imgs.append(im); states.append(st); acts.append(ac)
        table.append([ep, first, len(im), env_seed])
        first += len(im)
        invalid += bad
    arrays = {"images": np.concatenate(imgs), "states": np.concatenate(states, dtype=np.float32),
              "actions": np.concatenate(acts, dtype=np.float32), "episodes": np.asarray(table, dtype=np.int64)}
    write_shard(Path(root), shard, arrays, extra={"invalid_episodes": invalid})
    return shard, first, invalid
