"""Contrastive temporal representation: contrastive RL's critic (Eysenbach, Zhang, Salakhutdinov, Levine,
"Contrastive Learning as Goal-Conditioned Reinforcement Learning", NeurIPS 2022), learned from passive
image sequences.

Two encoders φ (state) and ψ (goal), CNNs of `plan2vec.nets.make_encoder`, L2-normalised; the critic is
f(x, g) = φ̂(x)·ψ̂(g) / T. A batch pairs each anchor x_t with a future frame x_{t+k} of its own episode,
k ~ Geometric(1 − γ) (k ≥ 1, clipped to the episode), and the other rows' goals are its negatives.
Loss: symmetric InfoNCE — cross-entropy over goals for each anchor (the CRL/InfoNCE term) plus over
anchors for each goal. Why the second term: a row-wise softmax leaves f(x, ·) free up to a per-anchor
constant c(x), and the greedy planner compares f(x', g) across neighbours x' for one goal g, exactly the
comparison c(x) would spoil; the column-wise softmax pins f(·, g) across anchors.

Representation: `encode(x) = [φ̂(x), ψ̂(x)]` (2·latent_dim; ψ̂ is the goal-side half), and
`distance(z, goal) = (1 − φ̂(x)·ψ̂(g)) / T` = −critic shifted to be ≥ 0 (0 only where φ̂ and ψ̂ align).
This is the critic, not a metric: it is asymmetric and a straight line in [φ̂, ψ̂] means nothing, so
`straight_lines = False` (the interp planner should not use it).

Files in the run folder: crl.pt (weights + config), crl.json (config, train seconds, loss history, val
InfoNCE accuracy, val temporal AUC of the trained and the untrained critic).
CLI: python -m plan2vec.crl --data DIR --out RUN [--steps N] [--seed S]
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from plan2vec.nets import to_input
from plan2vec.representation import Representation
from plan2vec.temporal_sampling import GoalSampler, ImageEncoderNet, encode_numpy, temporal_auc
from plan2vec.temporal_trainer import TemporalNet, TemporalTrainer

FORMAT_VERSION = 1


@dataclass
class CRLConfig:
    """Contrastive RL critic φ(x)·ψ(g) trained with symmetric InfoNCE on (frame, future frame) pairs."""

    latent_dim: int = 16
    """dimension of φ and ψ (encode returns both: 2·latent_dim)"""
    gamma: float = 0.9
    """discount of the geometric future offset k ~ Geometric(1 − γ) (mean 1/(1 − γ) = 10 steps of a
    50-step episode)"""
    temperature: float = 0.1
    """T of the critic φ̂·ψ̂ / T (normalised vectors)"""
    steps: int = 3000
    """optimiser steps"""
    batch: int = 256
    """(anchor, future) pairs per step; each anchor's negatives are the other 255 goals"""
    lr: float = 3e-4
    """Adam learning rate"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """CNN channel widths of φ and ψ (kernel 4, stride 2 each)"""
    hidden: int = 256
    """hidden width of the CNN's MLP head"""
    downsample: int = 2
    """average-pool images by this factor before the CNN (2: 64 → 32 px, ~4x cheaper; the agent stays ≥ 1 px)"""
    val_pairs: int = 2000
    """validation pairs of the temporal-AUC diagnostic (computed before and after training)"""
    device: str = "auto"
    """'auto' (CUDA when present), 'cpu' or 'cuda'"""
    threads: int = 0
    """torch CPU threads (0: leave torch's setting)"""
    progress: bool = True
    """show a progress bar"""


class CRLNet(TemporalNet):
    """φ and ψ; `forward(x)` = [φ̂(x), ψ̂(x)] (B, 2·latent_dim), rows L2-normalised per half."""

    Config = CRLConfig
    format_version = FORMAT_VERSION

    def __init__(self, obs_shape, cfg: CRLConfig):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        make = lambda: ImageEncoderNet(self.obs_shape, cfg.latent_dim, cfg.widths, cfg.hidden, cfg.downsample)
        self.phi, self.psi = make(), make()
        self.out_dim = 2 * cfg.latent_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([F.normalize(self.phi(x), dim=-1), F.normalize(self.psi(x), dim=-1)], -1)


def critic_distance(z: np.ndarray, goal: np.ndarray, latent_dim: int, temperature: float) -> np.ndarray:
    """(1 − φ̂(x)·ψ̂(g)) / T from z = [φ̂, ψ̂] rows (N, 2d) and goal = [φ̂(g), ψ̂(g)] (2d,) → (N,) ≥ 0."""
    z = np.asarray(z, np.float32)
    psi_g = np.asarray(goal, np.float32).reshape(-1)[latent_dim:]
    return (1.0 - z[:, :latent_dim] @ psi_g) / temperature


class CRLRep(Representation):
    """encode → [φ̂, ψ̂]; distance → shifted negative critic (see the module docstring)."""

    straight_lines = False

    def __init__(self, out, device="auto"):
        from plan2vec.checkpoints import load_checked
        self.net = load_checked(CRLNet.load, Path(out) / "crl.pt", device)
        self.device = next(self.net.parameters()).device
        self.latent_dim = self.net.out_dim

    def encode(self, images: np.ndarray) -> np.ndarray:
        return encode_numpy(self.net, images, self.device)

    def distance(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return critic_distance(z, goal, self.net.cfg.latent_dim, self.net.cfg.temperature)


def infonce_loss(phi: torch.Tensor, psi: torch.Tensor, temperature: float) -> tuple[torch.Tensor, float]:
    """Symmetric InfoNCE of normalised φ (B, d) against ψ (B, d), positives on the diagonal; also the
    fraction of anchors whose own goal has the largest logit."""
    logits = phi @ psi.T / temperature
    labels = torch.arange(len(phi), device=phi.device)
    loss = 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))
    return loss, float((logits.argmax(1) == labels).float().mean())


def _val_auc(net: CRLNet, view, device, seed: int) -> float:
    d = net.cfg.latent_dim

    def dist(a, b):
        za, zb = encode_numpy(net, view.images[a], device), encode_numpy(net, view.images[b], device)
        return (1.0 - (za[:, :d] * zb[:, d:]).sum(1)) / net.cfg.temperature
    return temporal_auc(dist, view, "val", n=net.cfg.val_pairs, seed=seed)


class CRLTrainer(TemporalTrainer):
    """Symmetric InfoNCE of φ(anchor) against ψ(future) (the skeleton: plan2vec/temporal_trainer.py)."""

    name, net_cls, auc_of = "crl", CRLNet, "distance"

    def val_auc(self) -> float:
        return _val_auc(self.net, self.view, self.device, self.seed)

    def setup(self) -> None:
        cfg, seed = self.cfg, self.seed
        self.sampler = GoalSampler(self.view, "train", cfg.gamma, seed, need_next=True)  # anchors with a future
        self.val_sampler = GoalSampler(self.view, "val", cfg.gamma, seed + 1, need_next=True)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)

    def step(self):
        net, images, device = self.net, self.view.images, self.device
        b = self.sampler.batch(self.cfg.batch)
        phi = F.normalize(net.phi(to_input(images[b["obs"]], device)), dim=-1)
        psi = F.normalize(net.psi(to_input(images[b["future"]], device)), dim=-1)
        loss, acc = infonce_loss(phi, psi, self.cfg.temperature)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return loss, acc

    def log(self, stats):
        loss, acc = stats
        return ([round(float(loss.detach()), 4), round(acc, 4)],
                {"loss": f"{float(loss.detach()):.3f}", "acc": f"{acc:.2f}"})

    def metrics(self, untrained_auc: float) -> dict:
        net, images, device, d = self.net, self.view.images, self.device, self.cfg.latent_dim
        with torch.no_grad():
            vb = self.val_sampler.batch(self.cfg.batch)
            z_a = net(to_input(images[vb["obs"]], device))
            z_g = net(to_input(images[vb["future"]], device))
            val_loss, val_acc = infonce_loss(z_a[:, :d], z_g[:, d:], self.cfg.temperature)
        return {"val_infonce": float(val_loss), "val_top1": val_acc, "val_temporal_auc": self.val_auc(),
                "untrained_val_temporal_auc": untrained_auc}


def train_crl(view, cfg: CRLConfig, out, seed: int = 0) -> CRLNet:
    """Train on the view's training frames; writes out/crl.pt and out/crl.json. Reads no state."""
    return CRLTrainer(view, cfg, out, seed).run()


class CRL:
    """Contrastive RL critic φ(x)·ψ(g) from (frame, future frame) pairs (Eysenbach et al., 2022)."""

    name = "crl"
    Config = CRLConfig

    @staticmethod
    def train(view, out, config: CRLConfig, seed: int) -> None:
        train_crl(view, config, out, seed)

    @staticmethod
    def load(out, device="auto") -> CRLRep:
        return CRLRep(out, device)


@dataclass(kw_only=True)
class CRLArgs(CRLConfig):
    """Train the contrastive (CRL) representation on a data set; writes OUT/crl.pt and OUT/crl.json."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """folder to write into"""
    seed: int = 0
    """seeds torch, numpy and the pair sampler"""


if __name__ == "__main__":
    from plan2vec.representation import method_cli
    method_cli(CRL, CRLArgs, "crl.json")
