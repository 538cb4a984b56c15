"""The skeleton the temporal baselines share (plan2vec/crl.py, hilp.py, qrl.py): their networks' file
format (`TemporalNet`) and one training run (`TemporalTrainer`).

A baseline keeps its model, loss and diagnostics in its own file: a `TemporalNet` subclass (its
`Config` and `format_version`) and a `TemporalTrainer` subclass (its `name`, `net_cls`, `auc_of` and
the hooks below). `run()` calls them in one fixed order, which is also the order of the random draws,
so a seed gives the same weights:

1. make the out folder; torch threads (`cfg.threads`); seed torch and numpy with the seed;
2. the network `net_cls(image shape, cfg)` on the device (`cfg.device`); `val_auc()` of the untrained
   network;
3. `setup()`: samplers, optimisers and whatever else the steps need;
4. `cfg.steps` times `step()` (one optimiser step; returns what `log` reads), with a loss-history row
   `[step, *log(stats)[0]]` and the progress bar's figures `log(stats)[1]` every `HISTORY_EVERY` steps
   and at the last;
5. the network in eval mode; the report `<name>.json`: train seconds, `metrics(untrained AUC)`, then
   what every baseline records (the AUC's definition, device, threads, seed, config, data meta, loss
   history and, where given, `history_columns`); the weights `<name>.pt` with the train seconds, the
   val temporal AUC and the seed.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from collect import atomic
from plan2vec.nets import pick_device, seed_torch

HISTORY_EVERY = 50  # steps between loss-history rows
AUC_DEFINITION = ("ROC-AUC of {} separating val pairs 1-2 steps apart from pairs ≥ 20 steps apart or in different "
                  "episodes")  # the report's "temporal_auc_definition", with the trainer's `auc_of`


class TemporalNet(nn.Module):
    """A baseline's network: built as `cls(obs_shape, cfg)` with `self.cfg` and `self.obs_shape` set;
    saved as {format, config, obs_shape, state_dict (CPU), info}."""

    Config: type  # the baseline's config dataclass (rebuilt from the saved config by `load`)
    format_version: int  # the file's "format"

    def save(self, path, info: dict) -> None:
        atomic.torch_save({"format": self.format_version, "config": asdict(self.cfg), "obs_shape": list(self.obs_shape),
                           "state_dict": {k: v.cpu() for k, v in self.state_dict().items()}, "info": info}, path)

    @classmethod
    def load(cls, path, device="auto"):
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        d = dict(blob["config"])
        d["widths"] = tuple(d["widths"])
        net = cls(blob["obs_shape"], cls.Config(**d))
        net.load_state_dict(blob["state_dict"])
        return net.to(device if isinstance(device, torch.device) else pick_device(device)).eval()


class TemporalTrainer:
    """One training run of a temporal baseline on a TrainingView (see the module docstring). The hooks
    read `self.view`, `self.cfg`, `self.seed`, `self.device` and `self.net`."""

    name: str  # the files <name>.pt and <name>.json, and the progress bar's label
    net_cls: type[TemporalNet]  # built as net_cls(image shape (H, W, 3), cfg)
    auc_of: str  # what the val temporal AUC ranks (AUC_DEFINITION)
    history_columns: tuple[str, ...] | None = None  # the report's "loss_history_columns", where given

    def __init__(self, view, cfg, out, seed: int):
        self.view, self.cfg, self.out, self.seed = view, cfg, Path(out), seed

    def val_auc(self) -> float:
        """The validation temporal AUC of `self.net` as it is now."""
        raise NotImplementedError

    def setup(self) -> None:
        """Samplers and optimisers, after the untrained AUC and before the first step."""

    def step(self):
        """One optimiser step; returns what `log` reads."""
        raise NotImplementedError

    def log(self, stats) -> tuple[list, dict]:
        """(loss-history row without the step, progress-bar figures) from `step`'s result."""
        raise NotImplementedError

    def metrics(self, untrained_auc: float) -> dict:
        """The report's entries after the train seconds (the network is in eval mode); they include
        "val_temporal_auc" and "untrained_val_temporal_auc"."""
        raise NotImplementedError

    def run(self) -> TemporalNet:
        """Train; writes out/<name>.pt and out/<name>.json and returns the network."""
        from tqdm import tqdm

        cfg, seed = self.cfg, self.seed
        self.out.mkdir(parents=True, exist_ok=True)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        seed_torch(seed)
        np.random.seed(seed)
        self.device = pick_device(cfg.device)
        self.net = self.net_cls(tuple(self.view.images.shape[1:]), cfg).to(self.device)
        untrained_auc = self.val_auc()
        self.setup()
        history, t0 = [], time.time()
        self.net.train()
        bar = tqdm(range(cfg.steps), desc=self.name, disable=not cfg.progress, dynamic_ncols=True)
        for step in bar:
            stats = self.step()
            if step % HISTORY_EVERY == 0 or step == cfg.steps - 1:
                row, figures = self.log(stats)
                history.append([step, *row])
                bar.set_postfix(**figures)
        train_seconds = time.time() - t0
        self.net.eval()
        report = {"train_seconds": round(train_seconds, 1), **self.metrics(untrained_auc),
                  "temporal_auc_definition": AUC_DEFINITION.format(self.auc_of), "device": str(self.device),
                  "threads": torch.get_num_threads(), "seed": seed, "config": asdict(cfg),
                  "data_meta": dict(self.view.meta), "loss_history": history}
        if self.history_columns is not None:
            report["loss_history_columns"] = list(self.history_columns)
        info = {k: report[k] for k in ("train_seconds", "val_temporal_auc", "seed")}
        self.net.save(self.out / f"{self.name}.pt", info)
        atomic.write_json(self.out / f"{self.name}.json", report)
        return self.net
