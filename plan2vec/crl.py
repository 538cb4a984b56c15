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

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from collect import atomic
from plan2vec.nets import pick_device, seed_torch, to_input
from plan2vec.representation import Representation
from plan2vec.temporal_sampling import GoalSampler, ImageEncoderNet, encode_numpy, temporal_auc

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


class CRLNet(nn.Module):
    """φ and ψ; `forward(x)` = [φ̂(x), ψ̂(x)] (B, 2·latent_dim), rows L2-normalised per half."""

    def __init__(self, obs_shape, cfg: CRLConfig):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        make = lambda: ImageEncoderNet(self.obs_shape, cfg.latent_dim, cfg.widths, cfg.hidden, cfg.downsample)
        self.phi, self.psi = make(), make()
        self.out_dim = 2 * cfg.latent_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([F.normalize(self.phi(x), dim=-1), F.normalize(self.psi(x), dim=-1)], -1)

    def save(self, path, info: dict) -> None:
        atomic.torch_save({"format": FORMAT_VERSION, "config": asdict(self.cfg), "obs_shape": list(self.obs_shape),
                           "state_dict": {k: v.cpu() for k, v in self.state_dict().items()}, "info": info}, path)

    @classmethod
    def load(cls, path, device="auto") -> "CRLNet":
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        d = dict(blob["config"])
        d["widths"] = tuple(d["widths"])
        net = cls(blob["obs_shape"], CRLConfig(**d))
        net.load_state_dict(blob["state_dict"])
        return net.to(device if isinstance(device, torch.device) else pick_device(device)).eval()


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


def train_crl(view, cfg: CRLConfig, out, seed: int = 0) -> CRLNet:
    """Train on the view's training frames; writes out/crl.pt and out/crl.json. Reads no state."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    seed_torch(seed)
    np.random.seed(seed)
    device = pick_device(cfg.device)
    obs_shape = tuple(view.images.shape[1:])
    net = CRLNet(obs_shape, cfg).to(device)
    untrained_auc = _val_auc(net, view, device, seed)
    sampler = GoalSampler(view, "train", cfg.gamma, seed, need_next=True)  # anchors with a future
    val_sampler = GoalSampler(view, "val", cfg.gamma, seed + 1, need_next=True)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    history, t0 = [], time.time()
    net.train()
    bar = tqdm(range(cfg.steps), desc="crl", disable=not cfg.progress, dynamic_ncols=True)
    for step in bar:
        b = sampler.batch(cfg.batch)
        phi = F.normalize(net.phi(to_input(view.images[b["obs"]], device)), dim=-1)
        psi = F.normalize(net.psi(to_input(view.images[b["future"]], device)), dim=-1)
        loss, acc = infonce_loss(phi, psi, cfg.temperature)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            history.append([step, round(float(loss.detach()), 4), round(acc, 4)])
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", acc=f"{acc:.2f}")
    train_seconds = time.time() - t0
    net.eval()
    with torch.no_grad():
        vb = val_sampler.batch(cfg.batch)
        z_a = net(to_input(view.images[vb["obs"]], device))
        z_g = net(to_input(view.images[vb["future"]], device))
        d = cfg.latent_dim
        val_loss, val_acc = infonce_loss(z_a[:, :d], z_g[:, d:], cfg.temperature)
    report = {"train_seconds": round(train_seconds, 1), "val_infonce": float(val_loss), "val_top1": val_acc,
              "val_temporal_auc": _val_auc(net, view, device, seed), "untrained_val_temporal_auc": untrained_auc,
              "temporal_auc_definition": "ROC-AUC of distance separating val pairs 1-2 steps apart from pairs "
                                         "≥ 20 steps apart or in different episodes",
              "device": str(device), "threads": torch.get_num_threads(), "seed": seed, "config": asdict(cfg),
              "data_meta": dict(view.meta), "loss_history": history}
    net.save(out / "crl.pt", {k: report[k] for k in ("train_seconds", "val_temporal_auc", "seed")})
    atomic.write_json(out / "crl.json", report)
    return net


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
