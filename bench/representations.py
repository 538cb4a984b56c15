"""Train representations on one data set and print their training wall time and privileged diagnostics.

For every name in --reps (a registered name, `file.py:Name` or `module:Name`), the method is resolved with
plan2vec.representation.resolve, trained from a TrainingView of the data set (no ground-truth state) into
OUT/<name>/seed<s>/, loaded, and probed by the benchmark: eval.probe.position_probe (linear-probe R² of
the agent's position from encode, fit on training frames, scored on validation frames) and
eval.probe.goal_rank_correlation (Spearman ρ between the representation's distance to a goal and the
agents' Euclidean distance, mean over validation goals). The untrained
baseline of the same probe is not run here (tests/test_baselines.py compares trained with untrained).

    python bench/representations.py --data /tmp/p2v-data/open --reps vae crl hilp --out /tmp/p2v-reps \
        [--seed 0] [--threads 1] [--args "vae=--steps 500" "crl=--batch 128"] [--reuse]

    python bench/representations.py --data DATA --folders RUN/reps/vae-*-s1 --out /tmp/p2v-probe

`--folders` probes representations trained already (the closed loop's RUN/reps/<name>-<config hash>-s<seed>,
e.g. a dev sweep's configs) instead of training --reps: their train seconds and config come from each
folder's representation.json.

Prints one row per representation (train seconds, probe R², the method's own numbers, its figure) and
writes OUT/bench.json with every row, the machine's load average before/after, threads and device.
Graph-run representations (plan2vec, local-metric) are trained by plan2vec.train, not here.
"""
from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro


@dataclass
class Args:
    """Train representations on a data set; print train wall time and the position-probe R²."""

    data: Path
    """data-set folder (written by collect/)"""
    reps: list[str] = field(default_factory=lambda: ["vae", "crl", "hilp"])
    """representation names (registered, file.py:Name or module:Name)"""
    out: Path = Path("/tmp/p2v-reps")
    """runs go to OUT/<name>/seed<seed>/"""
    seed: int = 0
    """training seed (also the probe's frame sample)"""
    threads: int = 1
    """torch CPU threads for training and encoding"""
    args: list[str] = field(default_factory=list)
    """per-method config arguments, 'name=--field value ...' (parsed by tyro on the method's Config)"""
    reuse: bool = False
    """skip training where OUT/<name>/seed<seed>/bench_train.json already exists"""
    n_train: int = 4000
    """probe: training frames"""
    n_val: int = 2000
    """probe: validation frames"""
    folders: list[Path] = field(default_factory=list)
    """probe these trained folders (with a representation.json, as the closed loop writes them) instead of
    training --reps"""
    figure: Path | None = None
    """also draw each representation's distance to three goals over the validation frames, placed at
    their ground-truth positions (privileged; one row per representation) into this PNG"""


def _method_numbers(folder: Path) -> dict:
    """The method's own (unprivileged) report numbers, where it wrote one of the known files."""
    for f, keys in (("vae.json", ("val_recon_mse", "untrained_val_recon_mse", "val_kl_nats", "fg_recon_mse",
                                 "background_fg_recon_mse")),
                    ("crl.json", ("val_top1", "val_temporal_auc", "untrained_val_temporal_auc")),
                    ("hilp.json", ("val_temporal_auc", "untrained_val_temporal_auc")),
                    ("qrl.json", ("val_temporal_auc", "untrained_val_temporal_auc"))):
        if (folder / f).exists():
            r = json.loads((folder / f).read_text())
            return {k: r[k] for k in keys if k in r}
    return {}


def main(a: Args) -> list[dict]:
    import torch

    from collect import atomic
    from collect.dataset import open_dataset
    from eval.probe import goal_rank_correlation, position_probe
    from plan2vec.representation import TrainingView, config_dict, parse_config, resolve

    torch.set_num_threads(a.threads)
    extra = {}
    for s in a.args:
        name, sep, rest = s.partition("=")
        if not sep:
            raise SystemExit(f"error: --args {s!r}: expected 'name=--field value ...'")
        extra[name] = rest
    ds = open_dataset(a.data)
    view = TrainingView(ds)
    rows, load_before = [], os.getloadavg()
    todo = []  # (spec, folder, config dict or None, train seconds or None)
    for folder in a.folders:
        info_path = Path(folder) / "representation.json"
        if not info_path.exists():
            raise SystemExit(f"error: {folder}: no representation.json (not a trained representation folder)")
        info = json.loads(info_path.read_text())
        ref = info["name"] if str(info.get("source", "")).startswith("builtin:") else info["source"]
        todo.append((resolve(ref), Path(folder), info.get("config"), info.get("train_seconds")))
    for ref in ([] if a.folders else a.reps):
        todo.append((resolve(ref), None, None, None))
    for spec, given, given_config, given_seconds in todo:
        ref = spec.name
        if spec.graph_run:
            print(f"{ref}: a graph-run representation (python -m plan2vec.train), skipped")
            continue
        if given is not None:
            folder, seconds, config = given, given_seconds, None
        else:
            config = parse_config(spec, extra.get(ref, ""))
            if hasattr(config, "threads"):
                config.threads = a.threads
            folder = a.out / spec.name / f"seed{a.seed}"
        marker = folder / "bench_train.json"
        if given is not None:
            pass  # trained already: probed as it is
        elif a.reuse and marker.exists():
            seconds = json.loads(marker.read_text())["train_seconds"]
        else:
            folder.mkdir(parents=True, exist_ok=True)
            load0, t0 = os.getloadavg()[0], time.time()
            spec.train(view, folder, config, a.seed)
            seconds = round(time.time() - t0, 1)
            atomic.write_json(marker, {"train_seconds": seconds, "config": config_dict(config), "seed": a.seed,
                                       "threads": a.threads, "load_before": load0, "load_after": os.getloadavg()[0],
                                       "data": str(a.data)})
        rep = spec.load(folder, "auto")
        t0 = time.time()
        probe = position_probe(rep, ds, a.n_train, a.n_val, a.seed)
        rank = goal_rank_correlation(rep, ds, seed=a.seed)
        figures = sorted(str(p) for p in (folder / "figures").glob("*.png")) if (folder / "figures").exists() else []
        row = {"name": spec.name, "task": ds.task, "seed": a.seed, "train_seconds": seconds,
               "probe_r2": round(probe["r2"], 4), "probe_r2_per_dim": [round(v, 4) for v in probe["r2_per_dim"]],
               "goal_rank_rho": round(rank["rho"], 4),
               "latent_dim": probe["latent_dim"], "probe_seconds": round(time.time() - t0, 1),
               "method": _method_numbers(folder), "figures": figures, "folder": str(folder),
               "config": given_config if config is None else config_dict(config)}
        rows.append(row)
        print(f"{(folder.name if given is not None else spec.name):>10}  train {seconds:7.1f} s  probe R² {probe['r2']:.3f} "
              f"({', '.join(f'{v:.3f}' for v in probe['r2_per_dim'])})  goal-rank ρ {rank['rho']:.3f}  d={probe['latent_dim']}  "
              f"{json.dumps(row['method'])}  {' '.join(figures)}")
    if a.figure is not None and rows:
        distance_maps(ds, [(r["name"], r["folder"]) for r in rows], a.figure, a.seed)
        print(f"distance maps -> {a.figure}")
    atomic.write_json(a.out / "bench.json", {
        "data": str(a.data), "task": ds.task, "n_frames": len(ds), "seed": a.seed, "threads": a.threads,
        "device": "cuda" if torch.cuda.is_available() else "cpu", "cpu_count": os.cpu_count(),
        "machine": platform.platform(), "load_before": load_before, "load_after": os.getloadavg(), "rows": rows})
    return rows


def distance_maps(ds, reps: list[tuple[str, str]], path: Path, seed: int = 0, n_goals: int = 3) -> None:
    """One row per representation: validation frames at their true positions, coloured by the
    representation's distance to a goal frame (star), for n_goals goals (columns)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import sim
    from collect import atomic
    from plan2vec.representation import CheckedRepresentation, resolve

    dims = sim.traits(ds.task).position_dims
    rng = np.random.default_rng([seed, 5])
    va = ds.frames("val")
    pts = np.sort(rng.choice(va, size=min(1000, len(va)), replace=False))
    pos = ds.states[pts, :dims]
    goals = pts[np.argsort(np.linalg.norm(pos - np.array([[-0.2, 0.2], [0.0, 0.0], [0.2, -0.15]])[:, None], axis=2),
                           axis=1)[:, 0]][:n_goals]
    fig, ax = plt.subplots(len(reps), n_goals, figsize=(2.3 * n_goals, 2.2 * len(reps)), squeeze=False)
    for i, (name, folder) in enumerate(reps):
        rep = CheckedRepresentation(resolve(name).load(folder, "auto"), name)
        z, zg = rep.encode(ds.images[pts]), rep.encode(ds.images[goals])
        for j in range(n_goals):
            d = rep.distance(z, zg[j])
            a = ax[i, j]
            a.scatter(pos[:, 0], pos[:, 1], c=d, s=4, cmap="viridis")
            a.scatter(*ds.states[goals[j], :2], marker="*", s=320, c="red", edgecolors="black", linewidths=0.8)
            a.set_xticks([]), a.set_yticks([]), a.set_aspect("equal")
            if j == 0:
                a.set_ylabel(name)
    fig.suptitle(f"{ds.task}: distance to the goal (★), val frames at their true positions", fontsize=9)
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=60)


if __name__ == "__main__":
    main(tyro.cli(Args))
