"""Representations: anything that maps images to latents — the axis a method plugs into.

A *representation method* is a class (or any object) with

    name: str                                   registry name, e.g. "vae"
    Config: type                                a dataclass; its field docstrings are its --help
    train(view, out, config, seed) -> None      learn from a TrainingView, write files into the folder `out`
    load(out, device) -> Representation         read them back

and optionally `description: str`. A loaded `Representation` has `encode(images uint8 (N, H, W, 3)) ->
(N, d) float32` and `distance(z (N, d), goal (d,)) -> (N,)` (L2 unless the method supplies its own,
e.g. an asymmetric one). Built-ins are named in `BUILTINS` (one line each, `module:attr` strings imported
on demand, as gymnasium registers environments); an outside method is `path/to/file.py:Name` or
`package.module:Name` and needs no registry line at all.

What `train` receives is a `TrainingView` of the data set: images, actions, episode ids, step indices and
the train/val split. Ground-truth state is not in it (the benchmark's rule: a learned method reads images,
actions, episode ids and step indices only).

`plan2vec` and `local-metric` are *graph-run* representations: they are trained by `plan2vec.train`
together with the local metric and the graph that every method is evaluated on (docs/METHODS.md), so
their folder is the graph run itself.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import json
import pickle
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

# name -> "module:attr" of the method object (a new built-in is one file plus one line here)
BUILTINS: dict[str, str] = {
    "plan2vec": "plan2vec.reps:Plan2Vec",
    "local-metric": "plan2vec.reps:LocalMetricEncoder",
    "vae": "plan2vec.reps:VAEMethod",
    "crl": "plan2vec.crl:CRL",
    "hilp": "plan2vec.hilp:HILP",
    "qrl": "plan2vec.qrl:QRL",
}

INFO_FILE = "representation.json"  # written beside a trained representation's files


class RepresentationError(ValueError):
    """A representation cannot be found, built, trained or used (the message names it and the problem)."""


# ---------------------------------------------------------------------------------------------
class Representation:
    """A loaded representation. Subclasses implement `encode`; `distance` defaults to L2.

    latent_dim: d. `straight_lines`: whether a straight line in latent space between two latents passes
    near the latents of the states in between (the interp planner's assumption; L2 methods say True)."""

    latent_dim: int = 0
    straight_lines: bool = True

    def encode(self, images: np.ndarray) -> np.ndarray:
        """images (N, H, W, 3) uint8 → (N, d) float32."""
        raise NotImplementedError

    def distance(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Estimated cost-to-go from each row of z (N, d) to goal (d,): (N,), small = close."""
        return np.sqrt(((np.asarray(z, np.float32) - np.asarray(goal, np.float32).reshape(1, -1)) ** 2).sum(1))


class CheckedRepresentation(Representation):
    """Wraps a method's Representation: checks every encode's shape, dtype and finiteness and every
    distance's shape, raising RepresentationError that names the method."""

    def __init__(self, inner, name: str):
        self.inner, self.name = inner, name
        self.straight_lines = bool(getattr(inner, "straight_lines", True))
        self.latent_dim = int(getattr(inner, "latent_dim", 0) or 0)

    def encode(self, images: np.ndarray) -> np.ndarray:
        images = np.asarray(images)
        z = self.inner.encode(images)
        if not isinstance(z, np.ndarray):
            try:
                z = np.asarray(z.detach().cpu()) if hasattr(z, "detach") else np.asarray(z)
            except Exception as e:  # noqa: BLE001 - whatever it is, it is not an array
                raise RepresentationError(f"representation {self.name!r}: encode returned {type(z).__name__}, "
                                          "not an array") from e
        if z.ndim != 2 or z.shape[0] != len(images):
            raise RepresentationError(f"representation {self.name!r}: encode of {len(images)} images returned "
                                      f"shape {z.shape}; expected ({len(images)}, d)")
        if self.latent_dim and z.shape[1] != self.latent_dim:
            raise RepresentationError(f"representation {self.name!r}: encode returned {z.shape[1]} dims, its "
                                      f"latent_dim says {self.latent_dim}")
        if not np.isfinite(z).all():
            raise RepresentationError(f"representation {self.name!r}: encode returned non-finite values "
                                      f"({int((~np.isfinite(z)).sum())} of {z.size})")
        self.latent_dim = self.latent_dim or int(z.shape[1])
        return z.astype(np.float32, copy=False)

    def distance(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        d = np.asarray(self.inner.distance(z, goal) if hasattr(self.inner, "distance")
                       else Representation.distance(self, z, goal), dtype=np.float64).reshape(-1)
        if d.shape != (len(z),):
            raise RepresentationError(f"representation {self.name!r}: distance of {len(z)} latents to a goal "
                                      f"returned shape {d.shape}; expected ({len(z)},)")
        return d


# ---------------------------------------------------------------------------------------------
class TrainingView:
    """The part of a data set a representation may learn from: images, actions, episode ids, step
    indices and the split — never ground-truth state.

    images: (N, H, W, 3) uint8, indexable with an int or an int array (memory-mapped; slice what you need)
    actions: (N, A) float32, NaN at each episode's last frame; episode_id, step_index: (N,) int64
    frames(split): global frame indices of 'train', 'val' or 'all'; meta: task, image_size, action_dim,
    episode_length, n_frames, seed of the data set."""

    __slots__ = ("images", "actions", "episode_id", "step_index", "meta", "_split")
    _META_KEYS = ("task", "image_size", "action_dim", "episode_length", "seed", "collector_version")

    def __init__(self, ds):
        self.images = ds.images
        self.actions = np.asarray(ds.actions)
        self.episode_id = np.asarray(ds.episode_id)
        self.step_index = np.asarray(ds.step_index)
        self.meta = {k: ds.meta.get(k) for k in self._META_KEYS} | {"n_frames": len(ds)}
        self._split = {s: ds.frames(s) for s in ("train", "val")}

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def frames(self, split: str = "train") -> np.ndarray:
        if split == "all":
            return np.arange(len(self))
        if split not in self._split:
            raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
        return self._split[split]

    def __getattr__(self, name):
        if name in ("states", "state", "ds", "dataset", "root"):
            raise AttributeError(f"TrainingView has no {name!r}: a representation learns from images, actions, "
                                 "episode ids and step indices only (docs/METHODS.md)")
        raise AttributeError(name)


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RepresentationSpec:
    """A resolved representation method."""

    name: str
    config: type
    train: Callable[..., Any]
    load: Callable[..., Any]
    source: str
    """'builtin:module:attr', or the file/module reference it was loaded from"""
    description: str = ""
    graph_run: bool = False
    """trained by plan2vec.train into the graph run itself (plan2vec's φ, the local-metric encoder)"""

    def default_config(self):
        return self.config()


def _load_object(ref: str):
    """`path/to/file.py:Name` or `package.module:Name` → the object (RepresentationError otherwise)."""
    target, sep, attr = ref.rpartition(":")
    if not sep or not target or not attr:
        raise RepresentationError(f"representation {ref!r}: expected a registered name ({', '.join(BUILTINS)}), "
                                  "'path/to/file.py:Name' or 'package.module:Name'")
    if target.endswith(".py") or "/" in target or "\\" in target:
        path = Path(target).expanduser()
        if not path.is_file():
            raise RepresentationError(f"representation {ref!r}: no such file {path}")
        mod_name = "p2v_outside_" + hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        spec = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module  # dataclasses and pickling look the module up by name
        try:
            spec.loader.exec_module(module)
        except Exception as e:  # noqa: BLE001 - the user's file failed to import: say which and why
            sys.modules.pop(mod_name, None)
            raise RepresentationError(f"representation {ref!r}: importing {path} failed: {type(e).__name__}: {e}") from e
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as e:
            raise RepresentationError(f"representation {ref!r}: cannot import module {target!r} ({e})") from e
    if not hasattr(module, attr):
        raise RepresentationError(f"representation {ref!r}: {target} has no attribute {attr!r}")
    return getattr(module, attr)


def spec_of(obj, source: str) -> RepresentationSpec:
    """Check that `obj` has what a representation method needs and wrap it."""
    missing = [a for a in ("name", "Config", "train", "load") if not hasattr(obj, a)]
    if missing:
        raise RepresentationError(f"representation {source!r}: {getattr(obj, '__name__', obj)!r} lacks "
                                  f"{', '.join(missing)} (see docs/METHODS.md)")
    if not (isinstance(obj.Config, type) and dataclasses.is_dataclass(obj.Config)):
        raise RepresentationError(f"representation {source!r}: Config must be a dataclass")
    name = str(obj.name)
    if not name or "/" in name or any(c.isspace() for c in name):
        raise RepresentationError(f"representation {source!r}: name {name!r} must be non-empty, without '/' "
                                  "or spaces")
    return RepresentationSpec(name=name, config=obj.Config, train=obj.train, load=obj.load, source=source,
                              description=str(getattr(obj, "description", "") or (obj.__doc__ or "").strip()
                                              .split("\n")[0]),
                              graph_run=bool(getattr(obj, "graph_run", False)))


_CACHE: dict[str, RepresentationSpec] = {}


def resolve(ref: str) -> RepresentationSpec:
    """A registered name, `file.py:Name` or `module:Name` → its RepresentationSpec."""
    if ref in _CACHE:
        return _CACHE[ref]
    if ref in BUILTINS:
        spec = spec_of(_load_object(BUILTINS[ref]), "builtin:" + BUILTINS[ref])
        if spec.name != ref:
            raise RepresentationError(f"built-in {ref!r} ({BUILTINS[ref]}) calls itself {spec.name!r}")
    elif ":" in ref:
        spec = spec_of(_load_object(ref), ref)
        if spec.name in BUILTINS:
            raise RepresentationError(f"representation {ref!r} is named {spec.name!r}, a built-in's name: "
                                      "choose another name")
    else:
        raise RepresentationError(f"unknown representation {ref!r}; registered: {', '.join(BUILTINS)} "
                                  "(or give 'path/to/file.py:Name')")
    _CACHE[ref] = spec
    return spec


def registered() -> list[str]:
    return list(BUILTINS)


# ---------------------------------------------------------------------------------------------
def config_dict(config):
    """A config (or any nest of dataclasses, dicts, lists, paths, numpy values) as plain JSON values."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {k: config_dict(v) for k, v in dataclasses.asdict(config).items()}
    if isinstance(config, dict):
        return {str(k): config_dict(v) for k, v in config.items()}
    if isinstance(config, (list, tuple)):
        return [config_dict(v) for v in config]
    if isinstance(config, Path):
        return str(config)
    if isinstance(config, np.ndarray):
        return config.tolist()
    if isinstance(config, np.generic):
        return config.item()
    return config


# config fields that say how to run, not what to learn: left out of the config hash (recorded beside it)
RUN_FIELDS = ("device", "threads", "progress")


def config_hash(spec: RepresentationSpec, config) -> str:
    """Short hash of a method's name and config (a different setting is a different result); the
    fields of RUN_FIELDS (device, threads, progress bars) are left out."""
    cfg = {k: v for k, v in config_dict(config).items() if k not in RUN_FIELDS}
    blob = json.dumps({"name": spec.name, "config": cfg}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


# Fields of a trained file that say where and how long, not what was learned: left out of its content digest
# (a key of TIMING_KEYS whatever its value; a key of PATH_KEYS when its value is a string, i.e. a path)
TIMING_KEYS = ("train_seconds", "seconds", "timings")
PATH_KEYS = ("data", "folder", "out", "root")


def _volatile(key, value) -> bool:
    return key in TIMING_KEYS or (key in PATH_KEYS and isinstance(value, str))


def _digest_into(h, obj) -> None:
    """Feed a canonical form of `obj` (nested dicts, lists, tensors, arrays, scalars) to the hash `h`."""
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            if not _volatile(k, obj[k]):
                h.update(str(k).encode() + b"\0")
                _digest_into(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for v in obj:
            _digest_into(h, v)
        h.update(b"]")
    elif isinstance(obj, np.ndarray):
        if obj.dtype.kind in "US" and obj.size == 1:  # a JSON string stored in an .npz (e.g. graph params)
            try:
                _digest_into(h, json.loads(str(obj.reshape(()))))
                return
            except ValueError:
                pass
        a = np.ascontiguousarray(obj)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes() if a.dtype.kind != "O" else repr(a.tolist()).encode())
    elif type(obj).__module__.startswith("torch") and hasattr(obj, "detach"):
        t = obj.detach().cpu().contiguous()
        h.update(f"{t.dtype}{tuple(t.shape)}".encode())
        import torch
        h.update(t.flatten().view(torch.uint8).numpy().tobytes())
    else:
        h.update(json.dumps(obj, default=str).encode())


# errors of a file that does not load as its suffix says (truncated, corrupt, another format): hashed raw
_LOAD_ERRORS = (ValueError, RuntimeError, EOFError, OSError, KeyError, zipfile.BadZipFile, pickle.UnpicklingError)
_DIGESTS: dict[tuple, str] = {}  # (path, inode, size, mtime_ns) -> digest: a run's files are read once per process


def _raw_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _loaded_digest(path: Path) -> str:
    h = hashlib.sha256()
    if path.suffix == ".pt":
        import torch
        _digest_into(h, torch.load(path, map_location="cpu", weights_only=False))
    elif path.suffix == ".json":
        _digest_into(h, json.loads(path.read_text()))
    else:  # .npz
        import numpy as np
        with np.load(path, allow_pickle=False) as z:
            _digest_into(h, {k: z[k] for k in z.files})
    return h.hexdigest()


def content_digest(path: Path) -> str:
    """sha256 of what a trained file holds, not of its bytes: a .pt, .json or .npz file is read and hashed
    in a canonical form without its timing and path fields (TIMING_KEYS, PATH_KEYS), so the same training
    of the same data gives the same digest wherever the data lies and however long it took. Other files
    (and files that do not load) are hashed byte for byte. Cached per process while the file is unchanged
    (same inode, size and modification time)."""
    path = Path(path)
    st = path.stat()
    key = (str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _DIGESTS:
        return _DIGESTS[key]
    digest = None
    if path.suffix in (".pt", ".json", ".npz"):
        try:
            digest = _loaded_digest(path)
        except _LOAD_ERRORS:
            digest = None  # not loadable as its kind says: its bytes
    if digest is None:
        digest = _raw_digest(path)
    _DIGESTS[key] = digest
    return digest


def files_hash(folder: Path, skip: tuple[str, ...] = (INFO_FILE,)) -> str:
    """Content hash of every file under `folder` (names and `content_digest`s), skipping `skip`, eval_cache/
    and figures/."""
    h = hashlib.sha256()
    folder = Path(folder)
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if not p.is_file() or rel in skip or rel.startswith(("eval_cache/", "reps/", "figures/", "tensorboard/")):
            continue
        h.update(rel.encode() + b"\0" + content_digest(p).encode())
    return h.hexdigest()[:16]


def parse_config(spec: RepresentationSpec, args: str = ""):
    """The method's Config from a CLI-style string (e.g. "--latent-dim 4"), parsed by tyro on its dataclass."""
    if not args.strip():
        return spec.config()
    import shlex

    import tyro
    try:
        return tyro.cli(spec.config, args=shlex.split(args))
    except SystemExit as e:
        raise RepresentationError(f"representation {spec.name!r}: bad config arguments {args!r}") from e


def method_cli(method, args_cls, report: str) -> None:
    """`python -m plan2vec.<method>`: parse `args_cls` (the method's Config plus data, out, seed), train the
    method on a TrainingView of the data set, print the start of out/<report>."""
    import tyro

    from collect.dataset import DatasetError, open_dataset
    args = tyro.cli(args_cls)
    try:
        ds = open_dataset(args.data)
    except DatasetError as e:  # bad input: one line that names it
        raise SystemExit(f"error: {e}")
    cfg = method.Config(**{k: v for k, v in dataclasses.asdict(args).items()
                           if k in method.Config.__dataclass_fields__})
    Path(args.out).mkdir(parents=True, exist_ok=True)
    method.train(TrainingView(ds), Path(args.out), cfg, args.seed)
    print((Path(args.out) / report).read_text()[:400])
