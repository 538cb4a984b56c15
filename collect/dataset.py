"""The data-set format (the contract between collect/ and plan2vec/, eval/) and its reader.

Layout (docs/DATASET.md has the full description):
    DIR/meta.json                     what was collected, how, with which versions and seed
    DIR/shards/shard_00000/*.npy      images (F,H,W,3) uint8, states (F,S) f32, actions (F,A) f32,
                                      episodes (E,4) int64 = [episode index, first frame, length, seed]
    DIR/shards/shard_00000/shard.json shapes, dtypes, byte sizes and crc32 of each array file
A shard directory is written under a temporary name and renamed into place, so a shard either
exists whole or not at all.
"""
from __future__ import annotations

import json
import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from collect import atomic

FORMAT_VERSION = 1
ARRAYS = ("images", "states", "actions", "episodes")
VAL_EVERY = 10  # episode i is validation when i % VAL_EVERY == VAL_EVERY - 1


class DatasetError(RuntimeError):
    """A data set or one of its files is missing, truncated or corrupt; the message names the file."""


def is_val_episode(index) -> np.ndarray:
    return np.asarray(index) % VAL_EVERY == VAL_EVERY - 1


def shard_name(i: int) -> str:
    return f"shard_{i:05d}"


def _crc32(path: Path, chunk: int = 1 << 24) -> int:
    c = 0
    with open(path, "rb") as f:
        while b := f.read(chunk):
            c = zlib.crc32(b, c)
    return c


def atomic_write_text(path: Path, text: str) -> None:
    atomic.write_text(path, text)


def write_shard(root: Path, index: int, arrays: dict[str, np.ndarray], extra: dict | None = None) -> Path:
    """Write one shard atomically: a temporary directory, fsync'd files, then one rename."""
    shards = Path(root) / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    final = shards / shard_name(index)
    tmp = shards / f".{shard_name(index)}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    entry = {}
    for name in ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        p = tmp / f"{name}.npy"
        with open(p, "wb") as f:
            np.save(f, a)
            f.flush()
            os.fsync(f.fileno())
        entry[name] = {"shape": list(a.shape), "dtype": str(a.dtype), "bytes": p.stat().st_size, "crc32": _crc32(p)}
    (tmp / "shard.json").write_text(json.dumps({"format": FORMAT_VERSION, "index": index, "arrays": entry, **(extra or {})}))
    if final.exists():  # only reachable with --overwrite semantics handled by the caller
        shutil.rmtree(final)
    os.rename(tmp, final)
    return final


def clean_temporaries(root: Path) -> None:
    """Remove half-written shards a killed run left behind (they never count as data)."""
    shards = Path(root) / "shards"
    if shards.exists():
        for p in shards.glob(".shard_*.tmp-*"):
            shutil.rmtree(p, ignore_errors=True)


def read_meta(root: Path) -> dict:
    p = Path(root) / "meta.json"
    if not p.exists():
        raise DatasetError(f"{p}: no meta.json — {root} is not a data set (collect one with collect/<task>.py)")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{p}: corrupt meta.json ({e})") from None


def _load_shard(path: Path, image_shape: tuple[int, ...] | None, mmap: bool) -> dict[str, np.ndarray]:
    sj = path / "shard.json"
    if not sj.exists():
        raise DatasetError(f"{sj}: missing shard description (shard {path.name} is incomplete)")
    try:
        desc = json.loads(sj.read_text())["arrays"]
    except (json.JSONDecodeError, KeyError) as e:
        raise DatasetError(f"{sj}: corrupt shard description ({e})") from None
    out = {}
    for name in ARRAYS:
        p = path / f"{name}.npy"
        d = desc.get(name)
        if d is None:
            raise DatasetError(f"{sj}: no entry for {name}.npy")
        if not p.exists():
            raise DatasetError(f"{p}: missing array file")
        size = p.stat().st_size
        if size != d["bytes"]:
            raise DatasetError(f"{p}: truncated or altered: {size} bytes on disk, {d['bytes']} recorded")
        try:
            a = np.load(p, mmap_mode="r" if mmap else None, allow_pickle=False)
        except Exception as e:  # bad header, wrong size for the header, ...
            raise DatasetError(f"{p}: corrupt array file ({e})") from None
        if list(a.shape) != d["shape"] or str(a.dtype) != d["dtype"]:
            raise DatasetError(f"{p}: header says {a.shape} {a.dtype}, shard.json says {d['shape']} {d['dtype']}")
        out[name] = a
    f = out["images"].shape[0]
    for name in ("states", "actions"):
        if out[name].shape[0] != f:
            raise DatasetError(f"{path}: {name}.npy has {out[name].shape[0]} rows, images.npy {f}")
    if image_shape is not None and tuple(out["images"].shape[1:]) != tuple(image_shape):
        raise DatasetError(f"{path / 'images.npy'}: frames are {out['images'].shape[1:]}, meta.json says {image_shape}")
    return out


def verify_shard(path: Path) -> None:
    """Check every array file's crc32 against shard.json (reads all bytes)."""
    desc = json.loads((path / "shard.json").read_text())["arrays"]
    for name in ARRAYS:
        p = path / f"{name}.npy"
        if _crc32(p) != desc[name]["crc32"]:
            raise DatasetError(f"{p}: corrupt: crc32 differs from the one recorded in shard.json")


def shard_info(path: Path) -> dict | None:
    """shard.json of a complete, readable shard, or None when the shard is missing or broken."""
    try:
        _load_shard(path, None, mmap=True)
        return json.loads((path / "shard.json").read_text())
    except (DatasetError, OSError, json.JSONDecodeError):
        return None


RELEASE_BYTES = 1 << 30  # memory-mapped bytes mapped between two releases of the mapped pages
FAULT_AROUND = 64 << 10  # a page fault on a file mapping maps up to 64 KiB around it (Linux fault-around)


class _Concat:
    """Read-only view that indexes a list of per-shard arrays as one array along axis 0.

    Memory-mapped parts: after every RELEASE_BYTES read, the pages mapped so far are released
    (madvise DONTNEED: they stay in the page cache, a later read maps them again), so a sweep over a
    data set larger than memory — encoding every frame of 1M — keeps the process's resident set small
    instead of holding every page it has touched."""

    def __init__(self, parts: list[np.ndarray], offsets: np.ndarray):
        self._parts, self._off = parts, offsets
        self.shape = (int(offsets[-1]),) + parts[0].shape[1:]
        self.dtype = parts[0].dtype
        self._read = 0

    def release(self) -> None:
        """Drop the mapped pages of every memory-mapped part from this process's resident set."""
        import mmap
        for p in self._parts:
            m = getattr(p, "_mmap", None)
            if m is not None and hasattr(m, "madvise"):
                m.madvise(mmap.MADV_DONTNEED)
        self._read = 0

    def _count(self, nbytes: int) -> None:
        self._read += nbytes
        if self._read >= RELEASE_BYTES:
            self.release()

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, idx):
        if isinstance(idx, (int, np.integer)):
            i = int(idx) + (self.shape[0] if idx < 0 else 0)
            if not 0 <= i < self.shape[0]:
                raise IndexError(idx)
            s = int(np.searchsorted(self._off, i, side="right") - 1)
            out = np.array(self._parts[s][i - self._off[s]])
            self._count(max(out.nbytes, FAULT_AROUND))
            return out
        if isinstance(idx, slice):
            idx = np.arange(*idx.indices(self.shape[0]))
        idx = np.asarray(idx)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        flat = idx.reshape(-1)
        if flat.size and (flat.min() < -self.shape[0] or flat.max() >= self.shape[0]):
            raise IndexError(f"index out of range for {self.shape[0]} frames")
        flat = np.where(flat < 0, flat + self.shape[0], flat)
        out = np.empty((flat.size,) + self.shape[1:], dtype=self.dtype)
        s = np.searchsorted(self._off, flat, side="right") - 1
        order = np.argsort(flat, kind="stable")  # sorted reads are kinder to a memory-mapped disk
        for k in np.unique(s):
            sel = order[s[order] == k]
            out[sel] = self._parts[k][flat[sel] - self._off[k]]
        # scattered frames map more than they read (fault-around); a slice maps what it reads
        self._count(out.nbytes if flat.size < 2 or (np.diff(flat) == 1).all()
                    else max(out.nbytes, flat.size * FAULT_AROUND))
        return out.reshape(idx.shape + self.shape[1:])

    def __array__(self, dtype=None, copy=None):
        a = np.concatenate([np.asarray(p) for p in self._parts])
        return a.astype(dtype) if dtype is not None else a


@dataclass
class Dataset:
    """A collected data set. Frames are addressed by a global index 0..len-1 (episode-major)."""

    root: Path
    meta: dict
    images: _Concat  # (N, H, W, 3) uint8, memory-mapped
    states: np.ndarray  # (N, S) float32 (in RAM: small)
    actions: np.ndarray  # (N, A) float32; NaN at the last frame of each episode
    episodes: np.ndarray  # (E, 5) int64: episode index, global first frame, length, seed, is_val
    shard_paths: list[Path]

    def __len__(self) -> int:
        return self.images.shape[0]

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def episode_id(self) -> np.ndarray:
        """(N,) episode index of every frame."""
        if not hasattr(self, "_episode_id"):
            self._episode_id = np.repeat(self.episodes[:, 0], self.episodes[:, 2])
        return self._episode_id

    @property
    def step_index(self) -> np.ndarray:
        """(N,) position of every frame within its episode."""
        if not hasattr(self, "_step_index"):
            self._step_index = np.arange(len(self)) - np.repeat(self.episodes[:, 1], self.episodes[:, 2])
        return self._step_index

    def episode_of(self, frame: int) -> int:
        return int(self.episode_id[frame])

    def episode_frames(self, episode_row: int) -> np.ndarray:
        _, first, length, _, _ = self.episodes[episode_row]
        return np.arange(first, first + length)

    def frames(self, split: str = "all") -> np.ndarray:
        """Global frame indices of the 'train', 'val' or 'all' split (split by episode)."""
        if split == "all":
            return np.arange(len(self))
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
        val = np.repeat(self.episodes[:, 4].astype(bool), self.episodes[:, 2])
        return np.flatnonzero(val if split == "val" else ~val)

    def verify(self) -> None:
        """Full check: every array file's crc32 (reads the whole data set)."""
        for p in self.shard_paths:
            verify_shard(p)


def open_dataset(root, verify: bool = False) -> Dataset:
    """Open the data set in `root`. Cheap checks always (files present, sizes, headers, shapes);
    `verify=True` also checks every byte against the recorded crc32. Raises DatasetError naming the file."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"{root}: no such data-set folder")
    meta = read_meta(root)
    n_shards = meta.get("n_shards")
    if n_shards is None:
        raise DatasetError(f"{root / 'meta.json'}: no n_shards (written by an older or foreign collector)")
    image_shape = (meta["image_size"], meta["image_size"], 3)
    parts, paths = [], []
    for i in range(n_shards):
        p = root / "shards" / shard_name(i)
        if not p.exists():
            raise DatasetError(f"{p}: missing shard {i} of {n_shards} (collection unfinished? re-run the same command to resume)")
        parts.append(_load_shard(p, image_shape, mmap=True))
        paths.append(p)
        if verify:
            verify_shard(p)
    counts = np.array([len(x["images"]) for x in parts])
    offsets = np.r_[0, np.cumsum(counts)]
    eps = []
    for k, x in enumerate(parts):
        e = np.asarray(x["episodes"]).copy()
        e[:, 1] += offsets[k]
        eps.append(e)
    episodes = np.concatenate(eps)
    episodes = np.c_[episodes, is_val_episode(episodes[:, 0]).astype(np.int64)]
    return Dataset(
        root=root, meta=meta,
        images=_Concat([x["images"] for x in parts], offsets),
        states=np.concatenate([np.asarray(x["states"]) for x in parts]),
        actions=np.concatenate([np.asarray(x["actions"]) for x in parts]),
        episodes=episodes, shard_paths=paths,
    )
