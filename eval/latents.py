"""A representation as the planners see it: what the planners, the run loader (`eval.models`) and the
representation loader (`eval.representations`) share. It imports none of them, so that none of them has
to import another that imports it back.

`LoadedRepresentation`: node latents of the graph's nodes, `encode` of observations, its distance (L2,
`l2_distance`, unless the representation has its own) and its identity; `cached_node_latents`: a function
over the node observations, cached in the run folder.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np


def l2_distance(z: np.ndarray, goal: np.ndarray) -> np.ndarray:
    return ((z - goal) ** 2).sum(1)  # squared: the same order, no square root per decision


@dataclass
class LoadedRepresentation:
    """A representation ready for the planners: node latents (N, d) of the graph's nodes, `encode` of
    observations, its distance, and the identity that goes into every result record."""

    name: str
    node_latents: np.ndarray
    encode: Callable[[np.ndarray], np.ndarray]
    """obs (B, ...) → (B, d)"""
    distance: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    """z (N, d), goal (d,) → (N,); None: L2"""
    straight_lines: bool = True
    identity: dict = field(default_factory=dict)
    """name, source, config_hash, config_diff, files_hash, folder, seed, code version and seconds of training"""

    def planning_distance(self):
        return self.distance or l2_distance


def _fingerprint(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _node_obs(ds, frames, obs_kind):
    return ds.images[frames] if obs_kind == "image" else ds.states[frames]


def cached_node_latents(run_dir: Path, name: str, fn, ds, frames, obs_kind, stamp) -> np.ndarray:
    """fn over the node observations, cached in RUN/eval_cache/ (keyed by the nodes and a model stamp)."""
    from eval.common import atomic_write_bytes

    key = _fingerprint(np.asarray(frames), np.asarray([stamp], dtype=np.int64))
    p = Path(run_dir) / "eval_cache" / f"{name}_node_latents-{key}.npy"
    if p.exists():
        return np.load(p)
    out, B = [], 2048
    for i in range(0, len(frames), B):
        out.append(fn(_node_obs(ds, frames[i:i + B], obs_kind)))
    z = np.concatenate(out).astype(np.float32)
    import io
    buf = io.BytesIO()
    np.save(buf, z)
    atomic_write_bytes(p, buf.getvalue())
    return z
