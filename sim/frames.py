"""One rendered frame of every task: what a method sees (README's task strip, the web page's layouts).

    python -m sim.frames --out docs/img      # docs/img/tasks/<task>.png and docs/img/tasks.png (the strip)

Each frame is the task's observation after `reset(seed=0)`, scaled up by whole pixels (nearest neighbour)
to about 192 px, so the agent and walls stay crisp. Tasks in tier order (mazes, rooms, rope). The same
checkout and machine give the same bytes; the files are committed, so nothing renders at page-build time.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

DISPLAY_PX = 192


def frame(task: str, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8: the task's first observation for `seed`, scaled to about DISPLAY_PX."""
    from sim.registry import make
    env = make(task)
    try:
        obs, _ = env.reset(seed=seed)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    k = max(1, round(DISPLAY_PX / obs.shape[0]))
    return np.repeat(np.repeat(np.asarray(obs, dtype=np.uint8), k, axis=0), k, axis=1)


def _write_bytes(path: Path, data: bytes) -> Path:
    """Write atomically (a temporary name, then a rename): sim/ sits below collect/ and keeps its own."""
    import os
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def ordered_tasks() -> list[str]:
    from sim.registry import task_ids, task_order
    return sorted(task_ids(), key=lambda t: (task_order(t), t))


def write(out: Path, tasks: list[str] | None = None) -> list[Path]:
    """Write out/tasks/<task>.png for each task and the strip out/tasks.png; returns the paths."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from sim.registry import task_info

    tasks = tasks or ordered_tasks()
    out = Path(out)
    written, frames = [], []
    for t in tasks:
        img = frame(t)
        frames.append(img)
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG", optimize=True)
        written.append(_write_bytes(out / "tasks" / f"{t}.png", buf.getvalue()))
    fig, axes = plt.subplots(1, len(tasks), figsize=(1.6 * len(tasks), 2.0), squeeze=False)
    for ax, t, img in zip(axes[0], tasks, frames):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(f"{t}\n({task_info(t).tier})", fontsize=7)
        ax.axis("off")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    written.append(_write_bytes(out / "tasks.png", buf.getvalue()))
    plt.close(fig)
    return written


def main(argv=None) -> list[Path]:
    ap = argparse.ArgumentParser(description="Render one frame of every task (docs/img/tasks/, docs/img/tasks.png).")
    ap.add_argument("--out", type=Path, default=Path("docs/img"), help="folder for tasks/<task>.png and tasks.png")
    ap.add_argument("--tasks", nargs="*", default=None, help="task ids (default: every registered task)")
    a = ap.parse_args(argv)
    from sim.registry import UnknownTaskError, task_info
    try:
        for t in a.tasks or ():
            task_info(t)  # before anything is rendered or written
        paths = write(a.out, a.tasks)
    except (UnknownTaskError, OSError) as e:
        raise SystemExit(f"error: {e}")
    for p in paths:
        print(p)
    return paths


if __name__ == "__main__":
    main()
