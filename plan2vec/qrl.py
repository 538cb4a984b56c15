"""Quasimetric representation: QRL (Wang, Torralba, Isola, Zhang, "Optimal Goal-Reaching Reinforcement
Learning via Quasimetric Learning", ICML 2023) with an interval quasimetric embedding (IQE: Wang & Isola,
2022), learned from passive image sequences without a graph.

d(s, g) = IQE(f(s), f(g)) is a quasimetric by construction (d(s, s) = 0, triangle inequality, not
symmetric). QRL maximises the distance between random pairs while keeping every observed transition at
most one step long:  max E_{s, g random}[ψ(d(s, g))]  s.t.  E_{(s, s')}[relu(d(s, s') − 1)²] ≤ ε², by
dual ascent on a Lagrange multiplier λ. The only quasimetric that satisfies the local constraint and is
as large as possible everywhere is the shortest-path step count, so d ≈ the optimal number of steps
(stitched across episodes), not the random policy's. ψ is OGBench's shaping −100·softplus(5 − d/100)
(increasing; it stops pushing only at hundreds of steps).

IQE: the latent f(x) (num_components·component_dim) is split into components; component k's distance is
the length of the union of the intervals [f_i(s), max(f_i(s), f_i(g))] over its coordinates i, and the
components are combined by maxmean: a·max_k + (1 − a)·mean_k with a learned a ∈ (0, 1).

Representation: encode(x) = f(x); distance(z, goal) = IQE(z, goal) (steps; asymmetric, from each z to
the goal); straight lines in f-space are not geodesics of the quasimetric, so `straight_lines = False`.

Files: qrl.pt (weights + config), qrl.json (config, train seconds, loss history, final λ, val temporal
AUC of the trained and the untrained network, val mean distance by temporal offset).
CLI: python -m plan2vec.qrl --data DIR --out RUN [--steps N] [--seed S]
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from plan2vec.nets import to_input
from plan2vec.representation import Representation
from plan2vec.temporal_sampling import EpisodeIndex, GoalSampler, ImageEncoderNet, encode_numpy, temporal_auc
from plan2vec.temporal_trainer import TemporalNet, TemporalTrainer

FORMAT_VERSION = 1


@dataclass
class QRLConfig:
    """QRL: a quasimetric IQE(f(s), f(g)) pushed apart on random pairs, ≤ 1 per observed transition."""

    num_components: int = 8
    """IQE components (encode returns num_components·component_dim dims)"""
    component_dim: int = 8
    """coordinates per IQE component (the IQE paper suggests ≥ 8)"""
    epsilon: float = 0.05
    """constraint tolerance: mean relu(d(s, s') − 1)² ≤ epsilon (OGBench's QRL: 0.05)"""
    lambda_lr: float = 0.01
    """Adam learning rate of log λ (dual ascent). OGBench uses the network's 3e-4 over 1M steps; in a
    2000-step CPU budget that leaves the constraint violated (d of one step ≈ 5 after 300 steps), 0.01
    enforces it within a few hundred steps"""
    steps: int = 2000
    """optimiser steps (3 CNN passes of the batch, forward and backward, per step)"""
    batch: int = 256
    """transitions (and random goals) per step"""
    lr: float = 3e-4
    """Adam learning rate of the encoder"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """CNN channel widths of f (kernel 4, stride 2 each)"""
    hidden: int = 256
    """hidden width of the CNN's MLP head"""
    downsample: int = 2
    """average-pool images by this factor before the CNN (2: 64 → 32 px, ~4x cheaper)"""
    val_pairs: int = 2000
    """validation pairs of the temporal-AUC diagnostic (computed before and after training)"""
    device: str = "auto"
    """'auto' (CUDA when present), 'cpu' or 'cuda'"""
    threads: int = 0
    """torch CPU threads (0: leave torch's setting)"""
    progress: bool = True
    """show a progress bar"""


def interval_union_length(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Length of ∪_i [x_i, max(x_i, y_i)] over the last axis (IQE's component distance): (..., m) → (...)."""
    x, y = torch.broadcast_tensors(x, y)
    end = torch.maximum(x, y)
    start, order = x.sort(dim=-1)
    end = end.gather(-1, order)
    covered = torch.cat([start[..., :1], torch.cummax(end[..., :-1], dim=-1).values], dim=-1)
    return (end - torch.maximum(start, covered)).clamp_min(0).sum(-1)


class IQE(nn.Module):
    """d(x, y) from latents (..., K·m): per-component interval-union lengths, combined by maxmean."""

    def __init__(self, num_components: int, component_dim: int):
        super().__init__()
        self.k, self.m = int(num_components), int(component_dim)
        self.raw_alpha = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        xs, ys = x.unflatten(-1, (self.k, self.m)), y.unflatten(-1, (self.k, self.m))
        comps = interval_union_length(xs, ys)  # (..., K)
        a = torch.sigmoid(self.raw_alpha)
        return a * comps.max(-1).values + (1 - a) * comps.mean(-1)


class QRLNet(TemporalNet):
    """f: images → (B, K·m) latents, and the IQE head with its learned maxmean weight."""

    Config = QRLConfig
    format_version = FORMAT_VERSION

    def __init__(self, obs_shape, cfg: QRLConfig):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.out_dim = cfg.num_components * cfg.component_dim
        self.f = ImageEncoderNet(self.obs_shape, self.out_dim, cfg.widths, cfg.hidden, cfg.downsample)
        self.iqe = IQE(cfg.num_components, cfg.component_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.f(x)


class QRLRep(Representation):
    """encode → f(x); distance → IQE(f(x), f(goal)) (from each row to the goal)."""

    straight_lines = False

    def __init__(self, out, device="auto"):
        from plan2vec.checkpoints import load_checked
        self.net = load_checked(QRLNet.load, Path(out) / "qrl.pt", device)
        self.device = next(self.net.parameters()).device
        self.latent_dim = self.net.out_dim

    def encode(self, images: np.ndarray) -> np.ndarray:
        return encode_numpy(self.net, images, self.device)

    @torch.no_grad()
    def distance(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        z = torch.as_tensor(np.asarray(z, np.float32), device=self.device)
        g = torch.as_tensor(np.asarray(goal, np.float32).reshape(1, -1), device=self.device)
        return self.net.iqe(z, g).cpu().numpy()


def _distances(net: QRLNet, view, device, a, b) -> np.ndarray:
    za = torch.as_tensor(encode_numpy(net, view.images[a], device), device=device)
    zb = torch.as_tensor(encode_numpy(net, view.images[b], device), device=device)
    with torch.no_grad():
        return net.iqe(za, zb).cpu().numpy()


def _offset_curve(net: QRLNet, view, device, seed: int, offsets=(1, 2, 5, 10, 20, 40)) -> dict:
    """Mean d(x_t, x_{t+k}) over val frames per offset k (≈ k where the data's path is the shortest)."""
    idx = EpisodeIndex(view.episode_id, view.step_index)
    frames = view.frames("val")
    rng = np.random.default_rng(seed)
    out = {}
    for k in offsets:
        a = frames[frames + k <= idx.last[frames]]
        if len(a):
            a = rng.choice(a, size=min(300, len(a)), replace=False)
            out[str(k)] = round(float(_distances(net, view, device, a, a + k).mean()), 3)
    return out


class QRLTrainer(TemporalTrainer):
    """Push random pairs apart, ≤ 1 per observed step, by dual ascent on λ (the skeleton:
    plan2vec/temporal_trainer.py)."""

    name, net_cls, auc_of = "qrl", QRLNet, "d(a, b)"
    history_columns = ("step", "push", "violation", "lambda", "mean d(random pair)")

    def val_auc(self) -> float:
        net, view, device = self.net, self.view, self.device
        return temporal_auc(lambda a, b: _distances(net, view, device, a, b), view, "val", n=self.cfg.val_pairs,
                            seed=self.seed)

    def setup(self) -> None:
        self.sampler = GoalSampler(self.view, "train", 0.0, self.seed, need_next=True)
        self.log_lam = torch.zeros((), device=self.device, requires_grad=True)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=self.cfg.lr)
        self.opt_lam = torch.optim.Adam([self.log_lam], lr=self.cfg.lambda_lr)

    def step(self):
        cfg, net, B = self.cfg, self.net, self.cfg.batch
        b = self.sampler.batch(B)
        z = net(to_input(self.view.images[np.r_[b["obs"], b["next"], b["random"]]], self.device))
        z_s, z_n, z_g = z.split(B)
        d_neg = net.iqe(z_s, z_g)
        d_pos = net.iqe(z_s, z_n)
        push = (100.0 * F.softplus(5.0 - d_neg / 100.0)).mean()
        violation = F.relu(d_pos - 1.0).pow(2).mean()
        lam = self.log_lam.exp()
        # encoder: push + λ·violation; λ: dual ascent on (violation − ε) (λ grows while it is violated)
        loss = push + lam.detach() * violation + lam * (cfg.epsilon - violation.detach())
        self.opt.zero_grad(set_to_none=True)
        self.opt_lam.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.opt_lam.step()
        return push, violation, lam, d_neg

    def log(self, stats):
        push, violation, lam, d_neg = stats
        return ([round(float(push.detach()), 3), round(float(violation.detach()), 4), round(float(lam.detach()), 3),
                 round(float(d_neg.detach().mean()), 2)],
                {"d_neg": f"{float(d_neg.detach().mean()):.1f}", "viol": f"{float(violation.detach()):.3f}",
                 "lam": f"{float(lam.detach()):.2f}"})

    def metrics(self, untrained_auc: float) -> dict:
        return {"val_temporal_auc": self.val_auc(), "untrained_val_temporal_auc": untrained_auc,
                "val_distance_by_offset": _offset_curve(self.net, self.view, self.device, self.seed),
                "lambda": float(self.log_lam.detach().exp())}


def train_qrl(view, cfg: QRLConfig, out, seed: int = 0) -> QRLNet:
    """Train on the view's training transitions; writes out/qrl.pt and out/qrl.json. Reads no state."""
    return QRLTrainer(view, cfg, out, seed).run()


class QRL:
    """Quasimetric RL: an IQE quasimetric pushed apart, ≤ 1 per observed step (Wang et al., 2023)."""

    name = "qrl"
    Config = QRLConfig

    @staticmethod
    def train(view, out, config: QRLConfig, seed: int) -> None:
        train_qrl(view, config, out, seed)

    @staticmethod
    def load(out, device="auto") -> QRLRep:
        return QRLRep(out, device)


@dataclass(kw_only=True)
class QRLArgs(QRLConfig):
    """Train the QRL representation on a data set; writes OUT/qrl.pt and OUT/qrl.json."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """folder to write into"""
    seed: int = 0
    """seeds torch, numpy and the sampler"""


if __name__ == "__main__":
    from plan2vec.representation import method_cli
    method_cli(QRL, QRLArgs, "qrl.json")
