"""Figures of a trained run (RUN/figures/): value-function maps, planned steps and the learning curve.

State positions (ground truth) are used to *draw* only: the value maps evaluate φ on images rendered by
`env.render_state` at a grid of positions (or on the states themselves with --obs state), and paths are
planned on the graph with the node latents, then drawn at the nodes' recorded positions.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from plan2vec.planning_game import GraphTables, neighbour_values, play
from collect import atomic


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path, dpi: int = 90) -> None:
    atomic.save_figure(fig, path, dpi=dpi, close=False)


def _draw_walls(ax, env, arena: float) -> None:
    from matplotlib.patches import Rectangle
    ax.add_patch(Rectangle((-arena, -arena), 2 * arena, 2 * arena, fill=False, color="0.3", lw=1))
    for w in getattr(env, "walls", ()) or ():
        ax.add_patch(Rectangle((w.cx - w.hx, w.cy - w.hy), 2 * w.hx, 2 * w.hy, color="0.25", zorder=4))


def _arena(env) -> float:
    """Half the side of the task's free arena (m): the env's own where it has one (larger mazes)."""
    if getattr(env, "arena_half", None) is not None:
        return float(env.arena_half)
    from sim.pointmass import ARENA
    return float(ARENA)


def grid_observations(env, obs_kind: str, n: int = 33):
    """Positions of an n×n grid over the arena, the free-space mask and their observations (free cells)."""
    arena = _arena(env)
    c = np.linspace(-arena, arena, n)
    gx, gy = np.meshgrid(c, c, indexing="xy")  # row j = y_j, column i = x_i
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    free = np.asarray(env.free_space(xy), bool)
    states = np.c_[xy[free], np.zeros((free.sum(), 2))]
    if obs_kind == "image":
        obs = np.stack([env.render_state(s) for s in states])
    else:
        obs = states.astype(np.float32)
    return c, xy, free, obs


def goal_positions(env, k: int = 3) -> np.ndarray:
    """A k×k grid of goal positions in free space (nudged off walls)."""
    arena = _arena(env)
    c = np.linspace(-0.7 * arena, 0.7 * arena, k)
    out = []
    f = np.linspace(-0.95 * arena, 0.95 * arena, 96)  # fallback: the nearest free point of a fine grid
    fine = np.stack(np.meshgrid(f, f), -1).reshape(-1, 2)
    fine = fine[env.free_space(fine, margin=0.02)]
    for y in c[::-1]:
        for x in c:
            p = np.array([x, y])
            for dy in (0.0, 0.06, -0.06, 0.12, -0.12):
                if env.free_space(p + [0, dy]):
                    p = p + [0, dy]
                    break
            else:  # e.g. the ring's centre: deep inside a wall block
                p = fine[np.argmin(np.linalg.norm(fine - p, axis=1))]
            out.append(p)
    return np.array(out)


def value_map_figure(path, env, net, obs_kind: str, node_xy: np.ndarray, node_latents: np.ndarray,
                     tables: GraphTables, horizon: int, k: int = 3, n: int = 33, n_paths: int = 3, seed: int = 0):
    """k×k panels, one per goal: heat map of V(x, goal) over positions x (φ of rendered images), walls, and
    greedy graph paths from `n_paths` fixed start nodes to the goal's nearest node."""
    plt = _plt()
    arena = _arena(env)
    c, xy, free, obs = grid_observations(env, obs_kind, n)
    z_grid = net.embed(obs)
    goals = goal_positions(env, k)
    g_states = np.c_[goals, np.zeros((len(goals), 2))]
    g_obs = np.stack([env.render_state(s) for s in g_states]) if obs_kind == "image" else g_states.astype(np.float32)
    z_goal = net.embed(g_obs)
    rng = np.random.default_rng(seed)
    starts = rng.choice(len(node_xy), size=n_paths, replace=False)
    fig, axes = plt.subplots(k, k, figsize=(3.3 * k, 3.1 * k), squeeze=False)
    for gi, ax in enumerate(axes.ravel()):
        v = np.full(n * n, np.nan)
        v[free] = np.linalg.norm(z_grid - z_goal[gi], axis=1)
        im = ax.imshow(v.reshape(n, n), origin="lower", extent=(-arena, arena, -arena, arena), cmap="viridis",
                       interpolation="nearest")
        ax.contour(c, c, v.reshape(n, n), levels=8, colors="w", linewidths=0.4, alpha=0.6)
        goal_node = int(np.argmin(np.linalg.norm(node_xy - goals[gi], axis=1)))
        res = play(tables, node_latents, starts, np.full(n_paths, goal_node), horizon, "hard", avoid_revisits=True)
        for p, ok in zip(res.paths, res.reached):
            p = p[p >= 0]
            ax.plot(node_xy[p, 0], node_xy[p, 1], "-", color="w" if ok else "tab:red", lw=1.2, zorder=5)
            ax.plot(*node_xy[p[0]], "o", color="w", ms=4, zorder=6)
        ax.plot(*goals[gi], "*", color="tab:red", ms=14, markeredgecolor="k", zorder=7)
        _draw_walls(ax, env, arena)
        ax.set(xlim=(-arena - 0.01, arena + 0.01), ylim=(-arena - 0.01, arena + 0.01), aspect="equal")
        ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)
    fig.suptitle("V(x, goal) = ‖φ(x) − φ(goal)‖ over rendered positions; greedy graph paths (white; red: failed)",
                 fontsize=10)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def planned_steps_figure(path, env, node_xy: np.ndarray, node_latents: np.ndarray, tables: GraphTables,
                         horizon: int, seed: int = 1, n_panels: int = 4):
    """Greedy planning step by step: current node, its graph neighbours coloured by V(·, goal), the chosen
    step (argmin) and the goal, at several points along one planned path."""
    plt = _plt()
    arena = _arena(env)
    rng = np.random.default_rng(seed)
    for _ in range(50):  # a pair that is far apart, so the panels show progress
        s, g = rng.choice(len(node_xy), size=2, replace=False)
        if np.linalg.norm(node_xy[s] - node_xy[g]) > arena:
            break
    res = play(tables, node_latents, [s], [g], horizon, "hard", avoid_revisits=True)
    path_nodes = res.paths[0][res.paths[0] >= 0]
    at = np.unique(np.linspace(0, max(len(path_nodes) - 2, 0), n_panels).round().astype(int))
    fig, axes = plt.subplots(1, len(at), figsize=(3.6 * len(at), 3.6), squeeze=False)
    sub = rng.choice(len(node_xy), size=min(4000, len(node_xy)), replace=False)
    for ax, i in zip(axes[0], at):
        x = path_nodes[i]
        v, nb = neighbour_values(tables, node_latents, np.array([x]), np.array([g]))
        ok = np.isfinite(v[0])
        nb, v = nb[0][ok], v[0][ok]
        ax.scatter(node_xy[sub, 0], node_xy[sub, 1], s=1, color="0.85", zorder=0)
        ax.plot(node_xy[path_nodes[:i + 1], 0], node_xy[path_nodes[:i + 1], 1], "-", color="0.4", lw=1, zorder=1)
        sc = ax.scatter(node_xy[nb, 0], node_xy[nb, 1], c=v, cmap="viridis_r", s=18, edgecolor="k", lw=0.3, zorder=3)
        best = nb[np.argmin(v)]
        ax.plot(*node_xy[x], "o", color="tab:blue", ms=8, markeredgecolor="k", zorder=4, label="current")
        ax.plot(*node_xy[best], "s", color="tab:orange", ms=7, markeredgecolor="k", zorder=5, label="chosen step")
        ax.plot(*node_xy[g], "*", color="tab:red", ms=14, markeredgecolor="k", zorder=5, label="goal")
        _draw_walls(ax, env, arena)
        lo = node_xy[np.r_[nb, x]].min(0) - 0.03
        hi = node_xy[np.r_[nb, x]].max(0) + 0.03
        inset = ax.inset_axes([0.62, 0.62, 0.36, 0.36])
        inset.scatter(node_xy[sub, 0], node_xy[sub, 1], s=0.3, color="0.8")
        inset.plot(*node_xy[x], "o", color="tab:blue", ms=3)
        inset.plot(*node_xy[g], "*", color="tab:red", ms=6)
        inset.set(xlim=(-arena, arena), ylim=(-arena, arena), xticks=[], yticks=[], aspect="equal")
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", title=f"step {i}: {len(nb)} neighbours")
        ax.tick_params(labelsize=6)
        fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label="V(neighbour, goal)").ax.tick_params(labelsize=6)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle("planned steps (greedy on V over graph neighbours)", fontsize=10)
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def learning_curve_figure(path, log_csv):
    """Graph planning success, steps-to-goal and the Bellman loss over training (from log.csv)."""
    plt = _plt()
    with open(log_csv) as f:
        rows = list(csv.DictReader(f))

    def col(name):
        x = np.array([float(r["step"]) for r in rows if r.get(name) not in (None, "")])
        y = np.array([float(r[name]) for r in rows if r.get(name) not in (None, "")])
        return x, y

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    for name, label in (("eval_success", "greedy, no revisits"), ("eval_success_plain", "plain greedy"),
                        ("game_reached", "training games (ε-greedy / Boltzmann)")):
        x, y = col(name)
        if len(x):
            ax[0].plot(x, y, ".-" if name != "game_reached" else "-", label=label, alpha=1 if name != "game_reached" else 0.5)
    ax[0].set(xlabel="gradient step", ylabel="success", title="graph planning success (held-out pairs)", ylim=(0, 1.02))
    ax[0].legend(fontsize=7)
    x, y = col("eval_mean_steps")
    if len(x):
        ax[1].plot(x, y, ".-")
    ax[1].set(xlabel="gradient step", ylabel="hops", title="steps to goal (successful pairs)")
    x, y = col("loss")
    if len(x):
        ax[2].semilogy(x, y)
    ax[2].set(xlabel="gradient step", ylabel="Bellman residual", title="loss")
    fig.tight_layout()
    _save(fig, Path(path))
    plt.close(fig)


def write_figures(run_dir, ds, graph, net, node_latents, tables: GraphTables, horizon: int = 50) -> list[Path]:
    """All figures of a run into run_dir/figures/; value maps and planned steps need a task that can
    render arbitrary 2-D positions (the point mass), the learning curve only log.csv."""
    import sim

    fig_dir = Path(run_dir) / "figures"
    out = []
    if (Path(run_dir) / "log.csv").exists():
        learning_curve_figure(fig_dir / "learning_curve.png", Path(run_dir) / "log.csv")
        out.append(fig_dir / "learning_curve.png")
    env = sim.make(ds.task)
    try:
        if not hasattr(env, "free_space"):
            raise NotImplementedError(f"{ds.task}: value maps need a 2-D position task with free_space/render_state")
        node_xy = np.asarray(ds.states[graph.frames][:, :2], dtype=np.float64)
        value_map_figure(fig_dir / "value_maps.png", env, net, net.obs_kind, node_xy, node_latents, tables, horizon)
        planned_steps_figure(fig_dir / "planned_steps.png", env, node_xy, node_latents, tables, horizon)
        out += [fig_dir / "value_maps.png", fig_dir / "planned_steps.png"]
    finally:
        env.close()
    return out
