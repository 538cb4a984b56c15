"""Hilbert representation: φ whose distance ‖φ(s) − φ(g)‖ approximates the temporal distance (HILP: Park,
Kreiman, Levine, "Foundation Policies with Hilbert Representations", ICML 2024), learned from passive
image sequences without a graph.

Goal-conditioned value V(s, g) = −‖φ(s) − φ(g)‖, reward −1 per step until g (V(g, g) = 0 by
construction), learned by IQL-style expectile regression on the data's own transitions (s, s'):
target q = −1 + γ·V̄(s', g) with V̄ a Polyak-averaged target copy of φ, loss |τ − 1(q − V̄(s, g) < 0)|·
(q − V(s, g))² with τ > 0.5, so V tracks an upper expectile of the returns — the shortest temporal
distance the data support, not the random policy's. Goals: with probability 1 − p_random a frame of the
same episode t + k, k ~ Geometric(1 − γ_goal), else a random training frame (value learning then
stitches episodes through bootstrapping). As in HILP's code: an ensemble of φ's, each regressed to its
own target with the advantage taken from the targets' mean and the next-state value from their minimum.

Representation: encode(x) = [φ_1(x), …, φ_E(x)] / √E, so the default L2 distance is the RMS of the
members' distances ‖φ_e(s) − φ_e(g)‖ (≈ −V: steps, discounted); the latent is a Hilbert space, so
straight lines are meaningful (`straight_lines = True`).

Files in the run folder: hilp.pt (weights + config), hilp.json (config, train seconds, loss history, val
temporal AUC of the trained and the untrained φ, val mean distance by temporal offset).
CLI: python -m plan2vec.hilp --data DIR --out RUN [--steps N] [--seed S]
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from plan2vec.nets import to_input
from plan2vec.representation import Representation
from plan2vec.temporal_sampling import GoalSampler, ImageEncoderNet, encode_numpy, temporal_auc
from plan2vec.temporal_trainer import TemporalNet, TemporalTrainer

FORMAT_VERSION = 1


@dataclass
class HILPConfig:
    """HILP's Hilbert representation φ learned by expectile value regression with V = −‖φ(s) − φ(g)‖."""

    latent_dim: int = 16
    """dimension of each φ_e (encode returns ensemble·latent_dim)"""
    gamma: float = 0.99
    """discount of the value's Bellman target (HILP: 0.99)"""
    expectile: float = 0.95
    """IQL expectile τ (HILP: 0.95; 0.5 would be the data policy's expected return)"""
    target_tau: float = 0.05
    """Polyak rate of the target network (HILP: 0.005 over ~10⁶ steps; in this 2000-step CPU budget 0.005
    leaves the values unpropagated — mean V −4.8 and position probe R² 0.85 after 1000 steps, against −9.8
    and 0.995 with 0.05)"""
    p_random_goal: float = 0.375
    """probability that a goal is a random training frame instead of the same episode's future (HILP: 0.375)"""
    goal_gamma: float = 0.95
    """discount of the geometric future offset of same-episode goals (HILP: 0.99 on 1000-step episodes;
    here episodes are 50 frames, and 0.99 would put most goals on an episode's last frame)"""
    ensemble: int = 2
    """φ networks (HILP: 2)"""
    steps: int = 2000
    """optimiser steps (≈ 3 forward and 2 backward CNN passes of the batch per member and step)"""
    batch: int = 256
    """transitions per step"""
    lr: float = 3e-4
    """Adam learning rate"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """CNN channel widths of each φ (kernel 4, stride 2 each)"""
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


class HILPNet(TemporalNet):
    """E networks φ_e; `members(x)` (E, B, d); `forward(x)` = [φ_1, …, φ_E] / √E (B, E·d)."""

    Config = HILPConfig
    format_version = FORMAT_VERSION

    def __init__(self, obs_shape, cfg: HILPConfig):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        if cfg.ensemble < 1:
            raise ValueError(f"ensemble must be ≥ 1, got {cfg.ensemble}")
        self.phis = nn.ModuleList([ImageEncoderNet(self.obs_shape, cfg.latent_dim, cfg.widths, cfg.hidden,
                                                   cfg.downsample) for _ in range(cfg.ensemble)])
        self.out_dim = cfg.ensemble * cfg.latent_dim

    def members(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([phi(x) for phi in self.phis])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = self.members(x)
        return m.permute(1, 0, 2).reshape(len(x), -1) / float(np.sqrt(len(self.phis)))


def hilbert_value(phi_s: torch.Tensor, phi_g: torch.Tensor) -> torch.Tensor:
    """V = −‖φ(s) − φ(g)‖ over the last axis (gradient-safe at 0, as HILP's code)."""
    return -torch.sqrt(((phi_s - phi_g) ** 2).sum(-1).clamp_min(1e-6))


def expectile_loss(adv: torch.Tensor, diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """|τ − 1(adv < 0)|·diff² (IQL's asymmetric square, weighted by the sign of the advantage)."""
    weight = torch.where(adv >= 0, expectile, 1.0 - expectile)
    return weight * diff ** 2


class HILPRep(Representation):
    """encode → [φ_1, …, φ_E] / √E; distance = L2 (the RMS of the members' Hilbert distances)."""

    straight_lines = True

    def __init__(self, out, device="auto"):
        from plan2vec.checkpoints import load_checked
        self.net = load_checked(HILPNet.load, Path(out) / "hilp.pt", device)
        self.device = next(self.net.parameters()).device
        self.latent_dim = self.net.out_dim

    def encode(self, images: np.ndarray) -> np.ndarray:
        return encode_numpy(self.net, images, self.device)


def _val_report(net: HILPNet, view, device, seed: int) -> dict:
    def dist(a, b):
        za, zb = encode_numpy(net, view.images[a], device), encode_numpy(net, view.images[b], device)
        return np.sqrt(((za - zb) ** 2).sum(1))
    return {"val_temporal_auc": temporal_auc(dist, view, "val", n=net.cfg.val_pairs, seed=seed)}


def _offset_curve(net: HILPNet, view, device, seed: int, offsets=(1, 2, 5, 10, 20, 40)) -> dict:
    """Mean distance of val frames to the frame `k` steps later in the same episode, per k (it should rise)."""
    from plan2vec.temporal_sampling import EpisodeIndex

    idx = EpisodeIndex(view.episode_id, view.step_index)
    frames = view.frames("val")
    rng = np.random.default_rng(seed)
    out = {}
    for k in offsets:
        a = frames[frames + k <= idx.last[frames]]
        if len(a) == 0:
            continue
        a = rng.choice(a, size=min(300, len(a)), replace=False)
        za, zb = encode_numpy(net, view.images[a], device), encode_numpy(net, view.images[a + k], device)
        out[str(k)] = round(float(np.sqrt(((za - zb) ** 2).sum(1)).mean()), 3)
    return out


class HILPTrainer(TemporalTrainer):
    """Expectile regression of V = −‖φ(s) − φ(g)‖ towards a Polyak target (the skeleton:
    plan2vec/temporal_trainer.py)."""

    name, net_cls, auc_of = "hilp", HILPNet, "‖z(a) − z(b)‖"

    def val_auc(self) -> float:
        return _val_report(self.net, self.view, self.device, self.seed)["val_temporal_auc"]

    def setup(self) -> None:
        cfg, seed = self.cfg, self.seed
        self.target = copy.deepcopy(self.net).requires_grad_(False)
        self.target.train()  # BatchNorm on batch statistics, like the online net
        self.sampler = GoalSampler(self.view, "train", cfg.goal_gamma, seed, need_next=True)
        self.goal_rng = np.random.default_rng([seed, 1])
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)

    def step(self):
        cfg, net, target, device, B = self.cfg, self.net, self.target, self.device, self.cfg.batch
        b = self.sampler.batch(B)
        goals = np.where(self.goal_rng.random(B) < cfg.p_random_goal, b["random"], b["future"])
        reward = torch.as_tensor((goals == b["obs"]).astype(np.float32) - 1.0, device=device)  # −1 a step, 0 at the goal
        mask = torch.as_tensor((goals != b["obs"]).astype(np.float32), device=device)
        x = to_input(self.view.images[np.r_[b["obs"], b["next"], goals]], device)
        with torch.no_grad():
            t_s, t_n, t_g = target.members(x).split(B, dim=1)  # (E, B, d) each
            next_v = hilbert_value(t_n, t_g)  # (E, B)
            q_each = reward + cfg.gamma * mask * next_v
            q_min = reward + cfg.gamma * mask * next_v.min(0).values
            adv = q_min - hilbert_value(t_s, t_g).mean(0)
        on = net.members(torch.cat([x[:B], x[2 * B:]]))  # s and g in one pass
        v = hilbert_value(on[:, :B], on[:, B:])
        loss = expectile_loss(adv[None], q_each - v, cfg.expectile).mean(1).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():
            for p, tp in zip(net.parameters(), target.parameters()):
                tp.lerp_(p, cfg.target_tau)
        return loss, v

    def log(self, stats):
        loss, v = stats
        return ([round(float(loss.detach()), 4), round(float(v.detach().mean()), 3)],
                {"loss": f"{float(loss.detach()):.3f}", "v": f"{float(v.detach().mean()):.2f}"})

    def metrics(self, untrained_auc: float) -> dict:
        return {**_val_report(self.net, self.view, self.device, self.seed), "untrained_val_temporal_auc": untrained_auc,
                "val_distance_by_offset": _offset_curve(self.net, self.view, self.device, self.seed)}


def train_hilp(view, cfg: HILPConfig, out, seed: int = 0) -> HILPNet:
    """Train on the view's training transitions; writes out/hilp.pt and out/hilp.json. Reads no state."""
    return HILPTrainer(view, cfg, out, seed).run()


class HILP:
    """Hilbert representation: ‖φ(s) − φ(g)‖ ≈ temporal distance by expectile value learning (Park et al., 2024)."""

    name = "hilp"
    Config = HILPConfig

    @staticmethod
    def train(view, out, config: HILPConfig, seed: int) -> None:
        train_hilp(view, config, out, seed)

    @staticmethod
    def load(out, device="auto") -> HILPRep:
        return HILPRep(out, device)


@dataclass(kw_only=True)
class HILPArgs(HILPConfig):
    """Train the HILP representation on a data set; writes OUT/hilp.pt and OUT/hilp.json."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """folder to write into"""
    seed: int = 0
    """seeds torch, numpy and the goal sampler"""


if __name__ == "__main__":
    from plan2vec.representation import method_cli
    method_cli(HILP, HILPArgs, "hilp.json")
