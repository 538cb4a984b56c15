"""Data-set exchange: our data-set folder (docs/DATASET.md) to and from a Minari data set or an
OGBench-style .npz file (docs/DATASET.md, "Exchange"; CLI: collect/export.py).

npz (OGBench's keys, one row per frame, episode-major):
    observations (N, H, W, 3) uint8, actions (N, A) float32 (NaN at each episode's last frame: no next
    frame; OGBench's loader drops that row), terminals (N,) float32 (1 at each episode's last frame),
    states (N, S) float32, and `plan2vec`: a 0-d string array holding the JSON of what only this
    format needs back (meta.json, shard layout, episode indices and seeds). Only `observations` is
    required on import: no `terminals` = one episode, no `actions`/`states` = none (A or S = 0).
Minari (one Minari episode per episode, HDF5 storage, images stored raw, not JPEG):
    observations (L, H, W, 3), actions (L-1, A), rewards NaN (the data have no goal, so no reward),
    terminations False, truncations True at the last step, infos["state"] (L, S), episode seed = the
    env seed of the episode; the `plan2vec` JSON in the data set's metadata.
Ours -> either -> ours reproduces every array file and shard.json byte for byte and every meta.json
field; the import adds one record to meta["imported"]. A foreign data set gets the facts its source
holds; the rest is null (task: "unknown") and listed in meta["unknown"].
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Iterable, Iterator, Literal

import numpy as np
import tyro

from collect import atomic
from collect.dataset import FORMAT_VERSION, open_dataset, write_shard

EXCHANGE_VERSION = "1"
PLAN2VEC_KEY = "plan2vec"  # npz key and Minari metadata key of the JSON only we need back
UNKNOWN_TASK = "unknown"
UNKNOWN_SEED = -1  # episodes.npy seed column where the source has no seed
SPLIT = "episode i is validation when i % 10 == 9"
DEFAULT_SHARD_FRAMES = 1000  # foreign data of no known task: about this many frames a shard


class ExchangeError(ValueError):
    """A source that cannot be converted, or a destination that is taken; the message names the file."""


@dataclass
class ExchangeConfig:
    """Export a data set to a Minari data set or an OGBench-style .npz (--to), or import one (--from)."""

    data: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="DIR")]
    """our data-set folder: the source with --to, the destination with --from"""
    to: Literal["minari", "npz"] | None = None
    """export DIR to this format"""
    from_: Annotated[Literal["minari", "npz"] | None, tyro.conf.arg(name="from")] = None
    """import this format into DIR (a new folder, or --overwrite)"""
    file: Path | None = None
    """npz file (--to: default DIR.npz beside DIR; --from npz: required)"""
    dataset_id: str | None = None
    """Minari data-set id, e.g. plan2vec/pointmass-open/n20000-s0-v0 (--to: default
    plan2vec/<task>/<DIR name>-v0; --from minari: required; a Minari data-set folder also works)"""
    minari_root: Path | None = None
    """local Minari root (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets); nothing is downloaded"""
    task: str | None = None
    """--from: the task the data belong to where the source does not say (default: the source's, else 'unknown')"""
    obs_key: str | None = None
    """--from minari: key of the image in dict observations"""
    shard_frames: int | None = None
    """--from a foreign source: about this many frames a shard (default: the task's, else 1000)"""
    compress: bool = True
    """--to npz: deflate the members (np.savez_compressed style)"""
    overwrite: bool = False
    """replace an existing destination (npz file, Minari data set, or data-set folder)"""


# ---------------------------------------------------------------------------------------------
# what our format holds beyond the arrays
def _shard_json(path: Path) -> dict:
    return json.loads((path / "shard.json").read_text())


def layout(ds) -> dict:
    """The plan2vec block: meta.json, per shard its episode count and shard.json extras, and every
    episode's global index and env seed."""
    shards = []
    for p in ds.shard_paths:
        sj = _shard_json(p)
        extra = {k: v for k, v in sj.items() if k not in ("format", "index", "arrays")}
        shards.append({"episodes": int(sj["arrays"]["episodes"]["shape"][0]), "extra": extra})
    return {"exchange_version": EXCHANGE_VERSION, "meta": ds.meta, "shards": shards,
            "episode_index": [int(v) for v in ds.episodes[:, 0]], "episode_seed": [int(v) for v in ds.episodes[:, 3]]}


def _shard_frames(ds) -> list[tuple[int, int]]:
    """(first, end) global frame range of each shard."""
    counts = [_shard_json(p)["arrays"]["images"]["shape"][0] for p in ds.shard_paths]
    off = np.r_[0, np.cumsum(counts)]
    return [(int(off[i]), int(off[i + 1])) for i in range(len(counts))]


def _open_source(root: Path):
    ds = open_dataset(root, verify=True)  # never pass on corrupt bytes
    if not ds.meta.get("complete", False):
        raise ExchangeError(f"{root / 'meta.json'}: the data set is not complete (collection unfinished?)")
    last = ds.episodes[:, 1] + ds.episodes[:, 2] - 1
    if ds.actions.shape[1] and not np.all(np.isnan(ds.actions[last])):
        raise ExchangeError(f"{root}: an episode's last action is not NaN (docs/DATASET.md); it would be lost")
    return ds


def _versions() -> dict:
    from collect.core import _versions as collect_versions
    out = collect_versions()
    from importlib import metadata
    for pkg in ("gymnasium", "minari", "h5py"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[pkg] = metadata.version(pkg)
    return out


def _import_record(fmt: str, source: str) -> dict:
    return {"from": fmt, "source": source, "exchange_version": EXCHANGE_VERSION,
            "at": time.strftime("%Y-%m-%dT%H:%M:%S"), "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
            "versions": _versions()}


# ---------------------------------------------------------------------------------------------
# writing our folder from episodes of any source
@dataclass
class Episode:
    images: np.ndarray  # (L, H, W, 3) uint8
    states: np.ndarray  # (L, S) float32, S may be 0
    actions: np.ndarray  # (L, A) float32, NaN at the last frame, A may be 0
    index: int
    seed: int


def _check_episode(ep: Episode, where: str, shape: tuple | None) -> tuple:
    im = ep.images
    if im.dtype != np.uint8 or im.ndim != 4 or im.shape[3] != 3 or im.shape[1] != im.shape[2]:
        raise ExchangeError(f"{where}: images must be (L, S, S, 3) uint8 (square RGB), got {im.shape} {im.dtype}")
    if shape is not None and im.shape[1:] != shape[0]:
        raise ExchangeError(f"{where}: frames are {im.shape[1:]}, earlier episodes' {shape[0]}")
    dims = (ep.states.shape[1], ep.actions.shape[1])
    if shape is not None and dims != shape[1:]:
        raise ExchangeError(f"{where}: state/action dims {dims}, earlier episodes' {shape[1:]}")
    if len(ep.states) != len(im) or len(ep.actions) != len(im):
        raise ExchangeError(f"{where}: {len(im)} frames but {len(ep.states)} states and {len(ep.actions)} actions")
    if len(im) == 0:
        raise ExchangeError(f"{where}: an episode without frames")
    return (im.shape[1:],) + dims


def _task_dims(task: str) -> tuple[int, int, str]:
    import sim
    env = sim.make(task)
    try:
        return env.state_dim, env.action_dim, sim.task_info(task).description
    finally:
        env.close()


@contextlib.contextmanager
def _fresh_folder(out: Path, overwrite: bool) -> Iterator[Path]:
    """A temporary sibling of `out` to write into; renamed to `out` on success, removed on an error."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ExchangeError(f"{out} exists and is not empty; choose another folder or pass --overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        os.rename(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def write_folder(out: Path, episodes: Iterable[Episode], block: dict | None, record: dict, *,
                 task: str | None = None, shard_frames: int | None = None, source_facts: dict | None = None,
                 overwrite: bool = False) -> Path:
    """Write `episodes` as our data-set folder `out`. With `block` (the plan2vec JSON) the shard layout
    and meta.json are the original's; without it (a foreign source) the layout is made here and the
    meta holds what is known (`source_facts`), null for the rest, listed in meta["unknown"]."""
    import sim

    if block is not None:
        old = block["meta"].get("task")
        if task is not None and task != old:
            raise ExchangeError(f"--task {task!r}, but the source is a data set of {old!r}")
        per_shard = [s["episodes"] for s in block["shards"]]
        extras = [s["extra"] for s in block["shards"]]
        index, seeds = block["episode_index"], block["episode_seed"]
    else:
        if task is not None and task != UNKNOWN_TASK:
            sim.task_info(task)  # raises UnknownTaskError listing the known ids
        per_shard = extras = index = seeds = None
    with _fresh_folder(out, overwrite) as tmp:
        shard, buf, shape, n_frames, lengths, no_seed = 0, [], None, 0, [], 0
        target = None

        def flush():
            nonlocal shard, buf
            if not buf:
                return
            first = np.cumsum([0] + [len(e.images) for e in buf])[:-1]
            arrays = {"images": np.concatenate([e.images for e in buf]),
                      "states": np.concatenate([e.states for e in buf]).astype(np.float32, copy=False),
                      "actions": np.concatenate([e.actions for e in buf]).astype(np.float32, copy=False),
                      "episodes": np.array([[e.index, f, len(e.images), e.seed] for e, f in zip(buf, first)],
                                           dtype=np.int64)}
            write_shard(tmp, shard, arrays, extra=extras[shard] if extras is not None else None)
            shard, buf = shard + 1, []

        for k, ep in enumerate(episodes):
            shape = _check_episode(ep, f"{record['source']}: episode {k}", shape)
            if index is not None:
                if k >= len(index):
                    raise ExchangeError(f"{record['source']}: more episodes than its plan2vec block lists "
                                        f"({len(index)})")
                ep.index, ep.seed = index[k], seeds[k]
            no_seed += ep.seed == UNKNOWN_SEED
            buf.append(ep)
            n_frames += len(ep.images)
            lengths.append(len(ep.images))
            if per_shard is not None:
                if shard >= len(per_shard):
                    raise ExchangeError(f"{record['source']}: more episodes than its shard layout holds")
                if len(buf) == per_shard[shard]:
                    flush()
            else:
                if target is None:  # the first episode sets the layout, as collect's fixed episode length does
                    known = task is not None and task != UNKNOWN_TASK
                    frames = shard_frames or (sim.traits(task).shard_frames if known else DEFAULT_SHARD_FRAMES)
                    if frames <= 0:
                        raise ExchangeError(f"--shard-frames must be positive, got {frames}")
                    target = max(1, frames // len(ep.images))
                if len(buf) == target:
                    flush()
        flush()
        if shape is None:
            raise ExchangeError(f"{record['source']}: holds no episode")
        if per_shard is not None:
            if shard != len(per_shard) or len(lengths) != len(index):
                raise ExchangeError(f"{record['source']}: {len(lengths)} episodes in {shard} shards, its plan2vec "
                                    f"block lists {len(index)} in {len(per_shard)}")
            meta = dict(block["meta"])
        else:
            meta = _foreign_meta(task, shape, lengths, n_frames, shard, target, no_seed, source_facts or {})
        meta["imported"] = list(meta.get("imported", [])) + [record]
        atomic.write_text(tmp / "meta.json", json.dumps(meta, indent=2))
        _figures(tmp, meta)
    return Path(out)


def _foreign_meta(task, shape, lengths, n_frames, n_shards, per_shard, no_seed, facts) -> dict:
    (h, w, _), state_dim, action_dim = shape
    task = task or UNKNOWN_TASK
    known = task != UNKNOWN_TASK
    if known:
        sd, ad, description = _task_dims(task)
        if (state_dim and state_dim != sd) or (action_dim and action_dim != ad):
            raise ExchangeError(f"--task {task}: its states are ({sd},) and actions ({ad},), the data's "
                                f"({state_dim},) and ({action_dim},)")
    same = len(set(lengths)) == 1
    meta = {
        "format": FORMAT_VERSION, "collector_version": None, "task": task,
        "task_description": description if known else None, "image_size": int(h), "camera": None,
        "seed": None, "episode_length": lengths[0] if same else None, "n_frames_requested": None,
        "n_episodes": len(lengths), "n_frames": int(n_frames), "episodes_per_shard": int(per_shard),
        "n_shards": int(n_shards), "state_dim": int(state_dim), "action_dim": int(action_dim), "split": SPLIT,
        "policy": None, "versions": None, "command": None, "config": None, "complete": True,
        "invalid_episodes": None, "started": None, "finished": None,
    }
    if not same:
        meta["episode_lengths"] = [int(min(lengths)), int(max(lengths))]
    meta.update(facts)
    unknown = [k for k, v in meta.items() if v is None and not (k == "episode_length" and not same)]
    if not known:
        unknown.insert(0, "task")
    if state_dim == 0:
        unknown.append("states")
    if action_dim == 0:
        unknown.append("actions")
    if no_seed:
        unknown.append("episode_seeds")  # UNKNOWN_SEED in episodes.npy
    meta["unknown"] = unknown
    return meta


def _figures(root: Path, meta: dict) -> None:
    import sim
    from collect.figures import coverage_png, preview_gif

    ds = open_dataset(root)
    preview_gif(ds, root / "preview.gif")
    if meta["task"] in sim.task_ids() and meta["state_dim"] > 0:  # coverage needs the task's states
        coverage_png(ds, root / "coverage.png")


# ---------------------------------------------------------------------------------------------
# npz
def _npz_member(zf: zipfile.ZipFile, name: str, shape: tuple, dtype, parts: Iterable[np.ndarray]) -> None:
    """Stream one .npy member: the header for the whole array, then the parts' bytes in order."""
    dtype = np.dtype(dtype)
    with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(shape)})
        for p in parts:
            f.write(np.ascontiguousarray(p, dtype=dtype).tobytes())


def export_npz(root: Path, file: Path | None = None, compress: bool = True, overwrite: bool = False) -> Path:
    """Write the data set in `root` as one OGBench-style .npz (module docstring); returns its path."""
    root = Path(root)
    ds = _open_source(root)
    file = Path(file) if file is not None else root.with_name(root.name + ".npz")
    if file.suffix != ".npz":
        raise ExchangeError(f"{file}: the npz file name must end in .npz")
    if file.exists() and not overwrite:
        raise ExchangeError(f"{file} exists; choose another --file or pass --overwrite")
    n = len(ds)
    ranges = _shard_frames(ds)
    terminals = np.zeros(n, np.float32)
    terminals[ds.episodes[:, 1] + ds.episodes[:, 2] - 1] = 1.0
    block = json.dumps(layout(ds))
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic.atomic_path(file) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as zf:
            _npz_member(zf, "observations", ds.images.shape, np.uint8, (ds.images[a:b] for a, b in ranges))
            _npz_member(zf, "actions", ds.actions.shape, np.float32, [ds.actions])
            _npz_member(zf, "terminals", terminals.shape, np.float32, [terminals])
            _npz_member(zf, "states", ds.states.shape, np.float32, [ds.states])
            _npz_member(zf, PLAN2VEC_KEY, (), np.array(block).dtype, [np.array(block)])
    return file


def _npz_episodes(z, file: Path) -> tuple[list[Episode], dict | None, dict]:
    names = set(z.files)
    if "observations" not in names:
        raise ExchangeError(f"{file}: no 'observations' array (keys: {', '.join(sorted(names)) or 'none'})")
    obs = z["observations"]
    n = len(obs)
    if obs.ndim != 4 or obs.dtype != np.uint8:
        raise ExchangeError(f"{file}: 'observations' must be (N, S, S, 3) uint8 images, got {obs.shape} {obs.dtype}")
    facts = {}

    def rows(key, fallback_dim=0):
        if key not in names:
            return np.zeros((n, fallback_dim), np.float32)
        a = np.asarray(z[key])
        a = a.reshape(len(a), -1) if a.ndim != 2 else a
        if len(a) != n:
            raise ExchangeError(f"{file}: '{key}' has {len(a)} rows, 'observations' {n}")
        return a.astype(np.float32, copy=False)

    if "terminals" in names:
        term = np.asarray(z["terminals"]).reshape(-1)
        if len(term) != n:
            raise ExchangeError(f"{file}: 'terminals' has {len(term)} rows, 'observations' {n}")
        if n and not term[-1]:
            raise ExchangeError(f"{file}: the last frame is not terminal (terminals[-1] = 0): the last episode is cut")
        ends = np.flatnonzero(term) + 1
    else:
        ends = np.array([n])
        facts["episodes_from"] = "one episode: the file has no 'terminals'"
    states = rows("states")
    if "states" not in names and "qpos" in names:  # OGBench's state arrays
        states = np.concatenate([rows("qpos")] + ([rows("qvel")] if "qvel" in names else []), axis=1)
        facts["states_from"] = "qpos" + (" + qvel" if "qvel" in names else "")
    actions = rows("actions")
    block = None
    if PLAN2VEC_KEY in names:
        try:
            block = json.loads(str(z[PLAN2VEC_KEY]))
        except json.JSONDecodeError as e:
            raise ExchangeError(f"{file}: corrupt '{PLAN2VEC_KEY}' block ({e})") from None
    eps, start = [], 0
    for i, end in enumerate(ends):
        a = actions[start:end].copy()
        if block is None and a.shape[1]:
            a[-1] = np.nan  # no next frame: the contract's NaN (OGBench stores an unused action there)
        eps.append(Episode(obs[start:end], states[start:end], a, i, UNKNOWN_SEED))
        start = end
    return eps, block, facts


def import_npz(file: Path, out: Path, task: str | None = None, shard_frames: int | None = None,
               overwrite: bool = False) -> Path:
    """Turn an .npz (ours or OGBench-style) into our data-set folder `out`."""
    file = Path(file)
    if not file.exists():
        raise ExchangeError(f"{file}: no such npz file")
    try:
        z = np.load(file, allow_pickle=False)
    except Exception as e:  # not a zip, truncated, ...
        raise ExchangeError(f"{file}: not a readable npz file ({e})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ExchangeError(f"{file}: holds one array, not an npz archive of named arrays")
    with z:
        try:
            eps, block, facts = _npz_episodes(z, file)
        except (ValueError, OSError, zipfile.BadZipFile) as e:
            if isinstance(e, ExchangeError):
                raise
            raise ExchangeError(f"{file}: corrupt npz member ({e})") from None
    return write_folder(out, eps, block, _import_record("npz", str(file.resolve())), task=task,
                        shard_frames=shard_frames, source_facts=facts, overwrite=overwrite)


# ---------------------------------------------------------------------------------------------
# Minari
def _minari():
    from sim.optional import MissingExtraError
    try:
        import minari
    except ImportError as e:
        raise MissingExtraError(f"Minari exchange needs the package 'minari' ({e}): pip install minari") from None
    import importlib.util
    if importlib.util.find_spec("h5py") is None:  # Minari's HDF5 storage: an extra of minari, not a dependency
        raise MissingExtraError("Minari exchange needs h5py, Minari's HDF5 storage, which is not installed: "
                                "pip install 'minari[hdf5]'")
    return minari


def _root(minari_root: Path | None) -> Path:
    if minari_root is not None:
        return Path(minari_root)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


@contextlib.contextmanager
def _minari_root_env(root: Path):
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def default_dataset_id(root: Path, task: str) -> str:
    import re
    name = re.sub(r"[^\w-]+", "-", Path(root).resolve().name).strip("-") or "data"
    return f"plan2vec/{task}/{name}-v0"


def _spaces(ds):
    """(observation space, action space, gymnasium env or None): the task's env where the task is
    registered (so Minari records its spec and `recover_environment()` works)."""
    import gymnasium
    from gymnasium import spaces

    import sim
    from sim.gym_env import gym_id
    s = ds.meta["image_size"]
    obs_space = spaces.Box(0, 255, (s, s, 3), np.uint8)
    a = ds.actions.shape[1]
    if ds.task in sim.task_ids():
        env = gymnasium.make(gym_id(ds.task), image_size=s)
        return obs_space, env.action_space, env
    inf = np.full(a, np.inf, np.float32)
    return obs_space, spaces.Box(-inf, inf, (a,), np.float32), None


def _buffers(ds, rows: range):
    from minari.data_collector import EpisodeBuffer
    for r in rows:
        _, first, length, seed, _ = (int(v) for v in ds.episodes[r])
        steps = length - 1
        states = ds.states[first:first + length]
        yield EpisodeBuffer(
            id=r, seed=None if seed == UNKNOWN_SEED else seed,
            observations=np.asarray(ds.images[first:first + length]),
            actions=np.asarray(ds.actions[first:first + steps]),
            rewards=np.full(steps, np.nan), terminations=np.zeros(steps, bool),
            truncations=np.arange(steps) == steps - 1,
            infos={"state": states} if states.shape[1] else None)


def export_minari(root: Path, dataset_id: str | None = None, minari_root: Path | None = None,
                  overwrite: bool = False) -> str:
    """Write the data set in `root` as the Minari data set `dataset_id` in the local Minari root
    (module docstring); returns the id. Written in a hidden temporary root, then moved into place."""
    import inspect
    import warnings

    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    root = Path(root)
    ds = _open_source(root)
    dataset_id = dataset_id or default_dataset_id(root, ds.task)
    try:
        parse_dataset_id(dataset_id)
    except ValueError as e:
        raise ExchangeError(f"--dataset-id: {e}") from None
    mroot = _root(minari_root)
    final = mroot / dataset_id
    if final.exists() and not overwrite:
        raise ExchangeError(f"{final}: the Minari data set {dataset_id} exists; choose another --dataset-id or "
                            "pass --overwrite")
    obs_space, act_space, env = _spaces(ds)
    mroot.mkdir(parents=True, exist_ok=True)
    tmp_root = mroot / f".plan2vec-export-{os.getpid()}"  # hidden: Minari lists no dot folders
    if tmp_root.exists():
        shutil.rmtree(tmp_root)
    kwargs = {}
    if "jpeg_encoding" in inspect.signature(minari.create_dataset_from_buffers).parameters:
        kwargs["jpeg_encoding"] = False  # lossless: the round trip must be byte-identical
    block = layout(ds)
    per_shard = [s["episodes"] for s in block["shards"]]
    bounds = np.r_[0, np.cumsum(per_shard)]
    try:
        with _minari_root_env(tmp_root), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari's reminders about unset author/permalink
            mds = None
            for k in range(len(per_shard)):  # a shard at a time: never the whole data set in memory
                buf = list(_buffers(ds, range(int(bounds[k]), int(bounds[k + 1]))))
                if mds is None:
                    mds = minari.create_dataset_from_buffers(
                        dataset_id, buf, env=env, observation_space=obs_space, action_space=act_space,
                        algorithm_name=str(ds.meta.get("policy") or "unknown"),
                        description=f"plan2vec-bench data set of {ds.task}: {ds.meta.get('task_description')}",
                        data_format="hdf5", **kwargs)
                else:
                    mds.update_dataset_from_buffer(buf)
            mds.storage.update_metadata({PLAN2VEC_KEY: json.dumps(block)})
        if final.exists():
            shutil.rmtree(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp_root / dataset_id, final)
        # namespace descriptions Minari wrote beside the data set, where the real root has none yet
        for p in tmp_root.rglob("namespace_metadata.json"):
            dest = mroot / p.relative_to(tmp_root)
            if not dest.exists():
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(p, dest)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
        if env is not None:
            env.close()
    return dataset_id


def _minari_path(dataset_id: str, minari_root: Path | None) -> Path:
    p = Path(dataset_id)
    for cand in ([p / "data", p] if p.is_dir() else []) + [_root(minari_root) / dataset_id / "data"]:
        if (cand / "metadata.json").exists():
            return cand
    raise ExchangeError(f"{_root(minari_root) / dataset_id}: no Minari data set {dataset_id!r} in the local root "
                        "(nothing is downloaded: fetch it first with `minari download`, or pass --minari-root)")


def import_minari(dataset_id: str, out: Path, minari_root: Path | None = None, task: str | None = None,
                  obs_key: str | None = None, shard_frames: int | None = None, overwrite: bool = False) -> Path:
    """Turn a local Minari data set (ours or any with image observations) into our folder `out`."""
    minari = _minari()
    import sim
    from sim.gym_env import task_of

    path = _minari_path(dataset_id, minari_root)
    try:
        mds = minari.MinariDataset(path)
    except ImportError as e:
        raise ExchangeError(f"{path}: its storage backend is not installed ({e}); pip install 'minari[arrow]' "
                            "for arrow data sets") from None
    meta = mds.storage.metadata
    block = json.loads(meta[PLAN2VEC_KEY]) if PLAN2VEC_KEY in meta else None
    facts = {}
    if block is None and task is None and mds.env_spec is not None:
        t = task_of(mds.env_spec.id)
        task = t if t in sim.task_ids() else None
        facts["minari_env_id"] = mds.env_spec.id
    ids = list(mds.episode_indices)
    ep_meta = list(mds.storage.get_episode_metadata(ids))
    if block is None:
        facts.update({"minari_dataset_id": mds.id, "minari_version": mds.minari_version})

    def episodes() -> Iterator[Episode]:
        for k, (e, m) in enumerate(zip(mds.iterate_episodes(ids), ep_meta)):
            where = f"{path}: episode {e.id}"
            obs = e.observations
            if isinstance(obs, dict):
                if obs_key is None or obs_key not in obs:
                    raise ExchangeError(f"{where}: observations are a dict ({', '.join(obs)}); pick the image "
                                        "with --obs-key")
                obs = obs[obs_key]
            obs = np.asarray(obs)
            if not isinstance(e.actions, np.ndarray):
                raise ExchangeError(f"{where}: actions are {type(e.actions).__name__}; only array actions convert")
            length = len(obs)
            act = np.full((length, int(np.prod(e.actions.shape[1:]))), np.nan, np.float32)
            act[:length - 1] = e.actions.reshape(len(e.actions), -1)[:length - 1]
            infos = e.infos or {}
            st = infos.get("state")
            st = (np.asarray(st, np.float32).reshape(length, -1) if st is not None and len(st) == length
                  else np.zeros((length, 0), np.float32))
            seed = m.get("seed")
            yield Episode(obs, st, act, k, UNKNOWN_SEED if seed is None else int(seed))

    record = _import_record("minari", f"{path.parent.resolve()} ({mds.id})")
    return write_folder(out, episodes(), block, record, task=task, shard_frames=shard_frames, source_facts=facts,
                        overwrite=overwrite)


# ---------------------------------------------------------------------------------------------
def run(cfg: ExchangeConfig) -> str:
    """Do what `cfg` asks; returns a one-line report."""
    if (cfg.to is None) == (cfg.from_ is None):
        raise ExchangeError("give exactly one of --to minari|npz (export DIR) or --from minari|npz (import into DIR)")
    fmt = cfg.to or cfg.from_
    wrong = {"--file": cfg.file is not None and fmt != "npz",
             "--dataset-id": cfg.dataset_id is not None and fmt != "minari",
             "--minari-root": cfg.minari_root is not None and fmt != "minari",
             "--obs-key": cfg.obs_key is not None and cfg.from_ != "minari",
             "--task": cfg.task is not None and cfg.from_ is None,
             "--shard-frames": cfg.shard_frames is not None and cfg.from_ is None}
    if any(wrong.values()):
        raise ExchangeError(f"{', '.join(k for k, v in wrong.items() if v)}: not used with "
                            f"{'--to' if cfg.to else '--from'} {fmt}")
    if cfg.to == "npz":
        f = export_npz(cfg.data, cfg.file, cfg.compress, cfg.overwrite)
        return f"exported {cfg.data} to {f} ({f.stat().st_size / 1e6:.1f} MB)"
    if cfg.to == "minari":
        i = export_minari(cfg.data, cfg.dataset_id, cfg.minari_root, cfg.overwrite)
        return f"exported {cfg.data} to the Minari data set {i} in {_root(cfg.minari_root)}"
    if cfg.from_ == "npz":
        if cfg.file is None:
            raise ExchangeError("--from npz needs --file FILE.npz")
        out = import_npz(cfg.file, cfg.data, cfg.task, cfg.shard_frames, cfg.overwrite)
    else:
        if cfg.dataset_id is None:
            raise ExchangeError("--from minari needs --dataset-id ID (or a Minari data-set folder)")
        out = import_minari(cfg.dataset_id, cfg.data, cfg.minari_root, cfg.task, cfg.obs_key, cfg.shard_frames,
                            cfg.overwrite)
    meta = json.loads((out / "meta.json").read_text())
    unknown = meta.get("unknown")
    return (f"imported {meta['n_frames']} frames, {meta['n_episodes']} episodes of {meta['task']} into {out}"
            + (f"; unknown: {', '.join(unknown)}" if unknown else ""))
