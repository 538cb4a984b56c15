"""Atomic file writes, shared by every layer: write under a temporary name in the same folder, then
os.replace, so a reader (or a run resumed after a kill) never sees half a file. A write that raises
leaves the old file as it was and no temporary behind."""
from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix, so savefig / np.save keep the format) to
    write; on success it replaces `path`, on an error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes(path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_json(path, obj: Any, indent: int | None = 2, default=None) -> Path:
    return write_text(path, json.dumps(obj, indent=indent, default=default) + "\n")


def torch_save(obj: Any, path) -> Path:
    """torch.save through an open file: given a path, torch names the archive's records after the file
    — here the temporary name with its process id — so the same tensors gave different bytes each time
    (and content hashes of checkpoints, such as a result's graph and servo hashes, changed with them)."""
    import torch
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        torch.save(obj, fh)
    return Path(path)


def save_figure(fig, path, dpi: int = 90, close: bool = True) -> Path:
    """Save a matplotlib figure atomically (and close it)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    if close:
        import matplotlib.pyplot as plt
        plt.close(fig)
    return Path(path)
