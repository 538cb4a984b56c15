"""Privileged diagnostics of a representation, run by the benchmark (never by a method): how linearly a
latent carries the agent's position, and how well its distance ranks states by their distance to a goal.

`position_probe(rep, ds)`: encode n_train training frames and n_val validation frames of the data set,
fit a least-squares linear map (with bias) from latents to the agent's position
ds.states[:, :position_dims] (sim.traits(task).position_dims) on the training frames, and score R² on
the validation frames (per position dimension, and their mean). 1 = position is a linear function of the
latent; 0 = no better than the mean position.

`goal_rank_correlation(rep, ds)`: for validation goal frames, the Spearman correlation between
rep.distance(z(x), z(goal)) and the Euclidean distance of the agent's positions over validation frames x,
averaged over goals — what the greedy planner relies on (ranking candidates for one goal). Euclidean
position distance is the true cost-to-go in the open room only; round walls it is a lower bound.
"""
from __future__ import annotations

import numpy as np


class ProbeError(ValueError):
    """The probe cannot run on this task or representation (the message says why)."""


def linear_r2(z_train: np.ndarray, y_train: np.ndarray, z_val: np.ndarray, y_val: np.ndarray,
              ridge: float = 1e-6) -> np.ndarray:
    """R² per target column of a linear map z → y (with bias) fit on train, scored on val: (Y,)."""
    z_train, z_val = np.asarray(z_train, np.float64), np.asarray(z_val, np.float64)
    mu, sd = z_train.mean(0), z_train.std(0) + 1e-8  # standardised so the tiny ridge is scale-free
    a = np.c_[(z_train - mu) / sd, np.ones(len(z_train))]
    reg = ridge * len(a) * np.eye(a.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(a.T @ a + reg, a.T @ np.asarray(y_train, np.float64))
    pred = np.c_[(z_val - mu) / sd, np.ones(len(z_val))] @ w
    ss_res = ((pred - y_val) ** 2).sum(0)
    ss_tot = ((y_val - y_val.mean(0)) ** 2).sum(0) + 1e-12
    return 1.0 - ss_res / ss_tot


def position_probe(rep, ds, n_train: int = 4000, n_val: int = 2000, seed: int = 0) -> dict:
    """Linear-probe R² of the agent's position from rep.encode(images): fit on (up to) n_train training
    frames, scored on (up to) n_val validation frames, both drawn without replacement with `seed`.

    rep: a loaded Representation (anything with encode(uint8 (N, H, W, 3)) -> (N, d)); ds: a
    collect.dataset.Dataset (the probe reads its ground-truth states: privileged)."""
    import sim

    dims = int(sim.traits(ds.task).position_dims)
    if dims <= 0:
        raise ProbeError(f"task {ds.task!r} has no agent position (traits.position_dims = 0): no position probe")
    rng = np.random.default_rng(seed)
    tr, va = ds.frames("train"), ds.frames("val")
    if len(va) < 2 or len(tr) < 2:
        raise ProbeError(f"the probe needs training and validation frames; got {len(tr)} and {len(va)}")
    tr = np.sort(rng.choice(tr, size=min(n_train, len(tr)), replace=False))
    va = np.sort(rng.choice(va, size=min(n_val, len(va)), replace=False))
    z_tr, z_va = np.asarray(rep.encode(ds.images[tr])), np.asarray(rep.encode(ds.images[va]))
    y_tr, y_va = ds.states[tr, :dims], ds.states[va, :dims]
    r2 = linear_r2(z_tr, y_tr, z_va, y_va)
    return {"r2": float(r2.mean()), "r2_per_dim": [float(v) for v in r2], "n_train": int(len(tr)),
            "n_val": int(len(va)), "latent_dim": int(z_tr.shape[1]), "position_dims": dims, "seed": seed,
            "definition": "R² on validation frames of a least-squares linear map (with bias) from the latent to "
                          "state[:position_dims], fit on training frames"}


def goal_rank_correlation(rep, ds, n_goals: int = 20, n_starts: int = 200, seed: int = 0) -> dict:
    """Mean over n_goals validation goal frames of the Spearman correlation between rep.distance(z, z_goal)
    and ‖position − goal position‖ over n_starts validation frames (the same starts for every goal)."""
    import sim
    from scipy.stats import spearmanr

    dims = int(sim.traits(ds.task).position_dims)
    if dims <= 0:
        raise ProbeError(f"task {ds.task!r} has no agent position (traits.position_dims = 0): no rank correlation")
    rng = np.random.default_rng([seed, 11])
    va = ds.frames("val")
    goals = np.sort(rng.choice(va, size=min(n_goals, len(va)), replace=False))
    starts = np.sort(rng.choice(va, size=min(n_starts, len(va)), replace=False))
    z_s, z_g = np.asarray(rep.encode(ds.images[starts])), np.asarray(rep.encode(ds.images[goals]))
    distance = getattr(rep, "distance", None)
    rhos = []
    for j, g in enumerate(goals):
        d = (np.asarray(distance(z_s, z_g[j])) if distance is not None
             else np.sqrt(((z_s - z_g[j]) ** 2).sum(1)))
        true = np.linalg.norm(ds.states[starts, :dims] - ds.states[g, :dims], axis=1)
        rhos.append(spearmanr(d, true).statistic)
    return {"rho": float(np.nanmean(rhos)), "rho_min": float(np.nanmin(rhos)), "n_goals": int(len(goals)),
            "n_starts": int(len(starts)), "seed": seed,
            "definition": "mean over validation goals of the Spearman correlation between rep.distance to the goal "
                          "and the Euclidean distance of agent positions, over validation frames"}
