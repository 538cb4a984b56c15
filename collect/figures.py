"""Figures written beside a data set: a preview GIF of a few episodes and a coverage image."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def preview_gif(ds, path: Path, n_episodes: int = 6, scale: int = 2) -> None:
    import imageio.v2 as imageio

    rows = [ds.images[ds.episode_frames(e)] for e in range(min(n_episodes, len(ds.episodes)))]
    t = min(len(r) for r in rows)
    grid = np.concatenate([r[:t] for r in rows], axis=2)  # episodes side by side
    grid = grid.repeat(scale, axis=1).repeat(scale, axis=2)
    tmp = path.with_name(path.name + ".tmp.gif")
    imageio.mimsave(tmp, list(grid), duration=0.08, loop=0)
    tmp.replace(path)


def coverage_png(ds, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    import sim

    env = sim.make(ds.task, image_size=ds.meta["image_size"])
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    if sim.traits(ds.task).position_dims and hasattr(env, "walls"):
        xy = ds.states[:, :sim.traits(ds.task).position_dims]
        h = float(getattr(env, "arena_half", 0.3))  # half the arena's side (m)
        ax.hist2d(xy[:, 0], xy[:, 1], bins=58, range=[[-h, h], [-h, h]], cmap="viridis", cmin=1)
        for w in env.walls:
            ax.add_patch(Rectangle((w.cx - w.hx, w.cy - w.hy), 2 * w.hx, 2 * w.hy, color="crimson"))
        ax.set_xlim(-h, h); ax.set_ylim(-h, h)
        ax.set_title(f"{ds.task}: visits of {len(ds)} frames")
    else:  # rope: every keypoint of every frame
        k = ds.states.reshape(len(ds), -1, 2).reshape(-1, 2)
        ax.hist2d(k[:, 0], k[:, 1], bins=60, cmap="viridis", cmin=1)
        ax.set_title(f"{ds.task}: keypoints of {len(ds)} frames")
    ax.set_aspect("equal")
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=80, format="png", bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    env.close()


def write_figures(root: Path) -> None:
    from collect.dataset import open_dataset

    ds = open_dataset(root)
    preview_gif(ds, Path(root) / "preview.gif")
    coverage_png(ds, Path(root) / "coverage.png")
