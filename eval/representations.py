"""Training and loading the representations the closed loop evaluates (plan2vec.representation).

A graph run `RUN` (python -m plan2vec.train) holds the local metric and the graph every method plans on,
and φ; every other representation trains into

    RUN/reps/<name>-<config hash>-s<seed>/      the method's files + representation.json

atomically (into a temporary folder, renamed when `train` returns), from a TrainingView of the run's data
set (no ground-truth state). `representation.json` records the method, its source, full config and hash,
the seed, the data set, the code version and the training wall time; its other files' content hash goes
into every result record, so a retrained representation never reuses old results.
"""
from __future__ import annotations

import copy
import functools
import hashlib
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from plan2vec.representation import (INFO_FILE, CheckedRepresentation, RepresentationError, config_dict, config_hash,
                                     content_digest, files_hash, parse_config, resolve)

# outside methods given by reference (file.py:Name) in this process: name -> reference
_OUTSIDE: dict[str, str] = {}
# graph-run config keys that do not change what is learned
_GRAPH_RUN_NON_SEMANTIC = ("data", "out", "resume", "device", "threads", "figures", "progress")
# and at every level of the config: the seeds (a seed is the identity's own field, so the seeds of one
# setting are one row) and how to run (threads, device)
_GRAPH_RUN_NESTED_NON_SEMANTIC = ("seed", "device", "threads", "progress")


def graph_run_semantic_config(cfg: dict, budget: dict | None = None) -> dict:
    """The part of a graph run's config.json `config` that says what is learned: paths, resume, figures
    and progress left out at the top, seeds and run settings at every level. `budget` (config.json's
    `budget`): where the value-iteration budget rule set `vi.updates` (its `given` is None), the updates
    enter as given (None: the rule), not as the number the rule gave on this run's graph. The rule is the
    setting and its number an output: seeds of one setting measure different hop ranges (the large maze's
    seed 2: 12000 updates, seeds 0-1: 14000), and they are one row."""
    def strip(d):
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items() if k not in _GRAPH_RUN_NESTED_NON_SEMANTIC}
    sem = strip({k: v for k, v in cfg.items() if k not in _GRAPH_RUN_NON_SEMANTIC})
    if budget and "given" in budget and isinstance(sem.get("vi"), dict):
        sem["vi"] = {**sem["vi"], "updates": budget["given"]}
    return sem


def semantic_hash(sem: dict) -> str:
    """The config hash of a graph run's semantic config (graph_run_semantic_config)."""
    return hashlib.sha256(json.dumps(sem, sort_keys=True, default=str).encode()).hexdigest()[:12]


# records written before a rule-set budget entered the hash as the rule carry the hash with the number the
# rule gave; each is mapped to today's hash of its setting (the file holds, per old hash, the semantic
# config that reproduces it, as one shared base and the entry's differences: tests/test_registry.py checks
# both hashes)
HASH_ALIASES_FILE = Path(__file__).with_name("graph_run_hash_aliases.json")


def alias_semantic_config(base: dict, entry: dict) -> dict:
    """An alias entry's semantic config: `base` with each dotted path of the entry's `differs` set."""
    sem = copy.deepcopy(base)
    for path, value in entry.get("differs", {}).items():
        *parents, leaf = path.split(".")
        node = sem
        for k in parents:
            node = node[k]
        node[leaf] = value
    return sem


@functools.lru_cache(maxsize=1)
def _hash_aliases() -> dict[str, str]:
    try:
        entries = json.loads(HASH_ALIASES_FILE.read_text())["aliases"]
        return {e["old"]: e["new"] for e in entries}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RepresentationError(f"{HASH_ALIASES_FILE}: unreadable ({type(e).__name__}: {e})") from e


def row_config_hash(rep: dict | None) -> str | None:
    """The config hash a result record's representation identity pools under: a graph run's hash taken
    before the budget rule entered it as the rule reads as today's hash of the same setting."""
    rep = rep or {}
    h = rep.get("config_hash")
    if h is None or rep.get("name") not in _GRAPH_RUN_FILES or not str(rep.get("source", "")).startswith("builtin"):
        return h  # not one of the built-in graph runs (an outside method may not take their names' aliases)
    return _hash_aliases().get(h, h)


_GRAPH_RUN_FILES = {"plan2vec": ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy"),
                    "local-metric": ("local_metric.pt", "graph.npz")}


def add_outside(ref: str) -> str:
    """Resolve an outside method reference (file.py:Name or module:Name); returns its name."""
    spec = resolve(ref)
    if spec.name in _OUTSIDE and _OUTSIDE[spec.name] != ref:
        raise RepresentationError(f"two representations are named {spec.name!r}: {_OUTSIDE[spec.name]} and {ref}")
    _OUTSIDE[spec.name] = ref
    return spec.name


def spec_for(name: str):
    return resolve(_OUTSIDE.get(name, name))


def rep_folder(run_dir: Path, name: str, config, seed: int) -> Path:
    spec = spec_for(name)
    if spec.graph_run:
        return Path(run_dir)
    return Path(run_dir) / "reps" / f"{spec.name}-{config_hash(spec, config)}-s{seed}"


def config_of(name: str, args: str = ""):
    return parse_config(spec_for(name), args)


def config_diff(spec, config) -> dict:
    """The config fields that differ from the method's defaults (what a row label shows)."""
    try:
        default = config_dict(spec.config())
    except TypeError:  # a Config with required fields has no defaults to compare with
        return config_dict(config)
    got = config_dict(config)
    skip = {"device", "threads", "progress", "seed"}
    return {k: v for k, v in got.items() if k not in skip and default.get(k) != v}


def _data_fingerprint(ds) -> str:
    m = ds.meta
    blob = json.dumps({k: m.get(k) for k in ("task", "seed", "n_frames", "image_size", "episode_length",
                                             "collector_version")} | {"frames": len(ds)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def ensure_trained(name: str, ds, run_dir: Path, config, seed: int, prepare: bool = True) -> tuple[Path, float | None]:
    """The folder of representation `name` for this run, trained first when missing (and `prepare`).
    Returns (folder, training seconds or None when it was already there)."""
    from collect.provenance import code_version, machine_info
    from plan2vec.representation import TrainingView

    spec = spec_for(name)
    folder = rep_folder(run_dir, name, config, seed)
    if spec.graph_run:
        return folder, None
    if (folder / INFO_FILE).exists():
        return folder, None
    if not prepare:
        raise SystemExit(f"error: {folder}: representation {name!r} is not trained (drop --no-prepare)")
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)  # a training that was killed: start it again
    tmp.mkdir(parents=True)
    import torch
    t0 = time.time()
    print(f"[closed loop] training representation {name!r} ({spec.source}) into {folder}", flush=True)
    try:
        spec.train(TrainingView(ds), tmp, config, int(seed))
    except RepresentationError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except Exception as e:  # noqa: BLE001 - a method's own failure: name it, keep nothing half-written
        shutil.rmtree(tmp, ignore_errors=True)
        raise RepresentationError(f"representation {name!r}: train failed: {type(e).__name__}: {e}") from e
    seconds = round(time.time() - t0, 1)
    _check_trained(spec, tmp, ds)
    info = {"name": spec.name, "source": spec.source, "config": config_dict(config),
            "config_hash": config_hash(spec, config), "seed": int(seed), "data": str(ds.root),
            "data_fingerprint": _data_fingerprint(ds), "code_version": code_version(), "train_seconds": seconds,
            "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "machine": machine_info(),
            "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    (tmp / INFO_FILE).write_text(json.dumps(info, indent=2) + "\n")
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(tmp, folder)
    return folder, seconds


def _check_trained(spec, folder: Path, ds, n: int = 4) -> None:
    """Load what `train` wrote and encode a few training frames: a wrong shape or non-finite latents
    are found here, before anything is kept (the temporary folder is removed)."""
    try:
        rep = CheckedRepresentation(spec.load(folder, "cpu"), spec.name)
        frames = ds.frames("train")[:n]
        z = rep.encode(np.asarray(ds.images[frames]))
        d = rep.distance(z, z[0])
        if not np.isfinite(d).all():
            raise RepresentationError(f"representation {spec.name!r}: distance returned non-finite values")
    except RepresentationError:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    except Exception as e:  # noqa: BLE001
        shutil.rmtree(folder, ignore_errors=True)
        raise RepresentationError(f"representation {spec.name!r}: load or encode after training failed: "
                                  f"{type(e).__name__}: {e}") from e


def graph_run_files_hash(name: str, run_dir: Path) -> str:
    """The content hash of a graph run's files behind representation `name` ('plan2vec': the local
    metric, the graph, φ and its node latents; 'local-metric': the first two): the `files_hash` of its
    result records' identity."""
    h = hashlib.sha256()
    for f in _GRAPH_RUN_FILES[name]:
        p = Path(run_dir) / f
        if p.exists():
            h.update(f.encode() + b"\0" + bytes.fromhex(content_digest(p)))
    return h.hexdigest()[:16]


# φ's settings as they stood when local-metric's config hash was first taken: the hash of local-metric (the
# graph run's encoder, which φ's value iteration does not touch) is taken with them, whatever φ's are
_PHI_NEUTRAL = {"reward": "binary", "variant": "hard", "latent_dim": 8}


def _graph_run_identity(name: str, run_dir: Path, models) -> dict:
    cfg = (models.config or {}).get("config", {})
    sem = graph_run_semantic_config(cfg if name == "plan2vec" else {**cfg, **_PHI_NEUTRAL},
                                    (models.config or {}).get("budget"))
    summary = {}
    if (Path(run_dir) / "summary.json").exists():
        try:
            summary = json.loads((Path(run_dir) / "summary.json").read_text())
        except ValueError:
            summary = {}
    secs = summary.get("seconds", {})
    train_s = sum(v for k, v in secs.items() if k in ("local_metric", "graph", "value_iteration", "final_embed")) \
        if name == "plan2vec" else sum(v for k, v in secs.items() if k in ("local_metric", "graph"))
    return {"name": name, "source": "builtin (graph run: plan2vec.train)",
            "config_hash": semantic_hash(sem),
            "config_diff": {}, "files_hash": graph_run_files_hash(name, run_dir), "folder": str(run_dir),
            "seed": cfg.get("seed"), "code_version": (models.config or {}).get("code_version"),
            "train_seconds": round(float(train_s), 1) if secs else None,
            "torch_threads": (summary.get("machine") or {}).get("torch_threads"),
            "machine": (models.config or {}).get("machine")}


def load_representation(name: str, models, ds, device: str = "auto", config=None):
    """LoadedRepresentation of `name` over the graph nodes of `models` (RunModels)."""
    from eval.latents import LoadedRepresentation, cached_node_latents

    spec = spec_for(name)
    run_dir = Path(models.run_dir)
    if spec.graph_run:
        folder, identity = run_dir, _graph_run_identity(name, run_dir, models)
    else:
        config = config if config is not None else spec.config()
        seed = int((models.variant or {}).get("seed") or 0)
        folder = rep_folder(run_dir, name, config, seed)
        if not (folder / INFO_FILE).exists():
            raise FileNotFoundError(f"{folder}: representation {name!r} is not trained (the closed loop trains it "
                                    "unless --no-prepare)")
        try:
            info = json.loads((folder / INFO_FILE).read_text())
        except ValueError as e:
            raise RepresentationError(f"{folder / INFO_FILE}: unreadable ({e}); delete {folder} to train it again") from e
        identity = {"name": spec.name, "source": spec.source, "config_hash": info["config_hash"],
                    "config_diff": config_diff(spec, config), "files_hash": files_hash(folder),
                    "folder": str(folder), "seed": info.get("seed"), "code_version": info.get("code_version"),
                    "train_seconds": info.get("train_seconds"), "torch_threads": info.get("torch_threads"),
                    "machine": info.get("machine")}
    try:
        inner = spec.load(folder, device)
    except (RepresentationError, FileNotFoundError):
        raise
    except Exception as e:  # noqa: BLE001
        raise RepresentationError(f"representation {name!r}: load({folder}) failed: {type(e).__name__}: {e}") from e
    rep = CheckedRepresentation(inner, spec.name)
    frames = models.graph.frames
    z = inner.node_latents(frames) if hasattr(inner, "node_latents") else None
    if z is None:
        z = cached_node_latents(folder, f"{spec.name}-{identity['files_hash']}", rep.encode, ds, frames,
                                models.obs_kind, 0)
    else:
        z = np.asarray(z, dtype=np.float32)
    if z.ndim != 2 or z.shape[0] != len(frames) or not np.isfinite(z).all():
        raise RepresentationError(f"representation {name!r}: node latents of shape {z.shape} (finite: "
                                  f"{bool(np.isfinite(z).all())}) for {len(frames)} graph nodes")
    has_own = hasattr(inner, "distance") and type(inner).distance is not _default_distance()
    return LoadedRepresentation(name=spec.name, node_latents=z, encode=rep.encode,
                                distance=rep.distance if has_own else None,
                                straight_lines=rep.straight_lines, identity=identity)


def _default_distance():
    from plan2vec.representation import Representation
    return Representation.distance


def identity_for_record(rep) -> dict:
    """The part of a LoadedRepresentation's identity that goes into a result's key."""
    return {k: rep.identity.get(k) for k in ("name", "source", "config_hash", "files_hash")}
