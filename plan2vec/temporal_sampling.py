"""Temporal sampling from a TrainingView, shared by the temporal-distance baselines (crl, hilp, qrl).

Everything here reads images, episode ids and step indices only (a `TrainingView`), never state:
- `EpisodeIndex`: for every frame, the last frame of its episode (episodes are contiguous runs of global
  frame indices, docs/ARCHITECTURE.md), so a future frame t + k is clipped to the episode.
- `GoalSampler`: anchors x_t from a split, their successors x_{t+1}, future goals x_{t+k} with
  k ~ Geometric(1 − γ) (k ≥ 1, clipped to the episode's last frame, as OGBench and HILP do), and random
  goals from the whole split — all from one seeded numpy Generator (same seed → same batches).
- `ImageEncoderNet`: the CNN of `plan2vec.nets.make_encoder` behind an optional average-pool (cheaper on
  a CPU); `encode_numpy` runs a net over uint8 images in batches.
- `temporal_auc`: a method's own, unprivileged diagnostic — ROC-AUC with which its distance ranks
  temporally close pairs (same episode, 1..k_close steps) below far pairs (same episode ≥ far_gap steps
  apart, or different episodes).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from plan2vec.nets import make_encoder, to_input


class EpisodeIndex:
    """episode_id (N,), step_index (N,) → per-frame `last` (N,): global index of the episode's last frame."""

    def __init__(self, episode_id: np.ndarray, step_index: np.ndarray):
        ep = np.asarray(episode_id, np.int64)
        step = np.asarray(step_index, np.int64)
        n = len(ep)
        first = np.arange(n) - step
        # contiguity: a frame's episode starts `step` frames before it and carries the same id there
        if n and (first.min() < 0 or not np.array_equal(ep[first], ep)):
            raise ValueError("episodes must be contiguous runs of frames with step_index counting from 0")
        ends = np.r_[np.flatnonzero(np.diff(ep) != 0), n - 1] if n else np.zeros(0, np.int64)
        starts = np.r_[0, ends[:-1] + 1] if n else np.zeros(0, np.int64)
        last = np.repeat(ends, ends - starts + 1)
        self.episode_id, self.step_index, self.last = ep, step, last

    def has_next(self, frames: np.ndarray) -> np.ndarray:
        """(M,) bool: frame t has a successor t + 1 in its episode."""
        return np.asarray(frames) < self.last[np.asarray(frames)]


class GoalSampler:
    """Seeded batches of (anchor, successor, future goal, random goal) global frame indices of one split.

    view: a TrainingView; split: 'train' or 'val'; gamma: the geometric future's discount (mean offset
    1 / (1 − γ) steps before clipping); need_next: anchors must have a successor (value learning)."""

    def __init__(self, view, split: str, gamma: float, seed: int, need_next: bool = True):
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        self.index = EpisodeIndex(view.episode_id, view.step_index)
        self.frames = np.asarray(view.frames(split), np.int64)
        anchors = self.frames[self.index.has_next(self.frames)] if need_next else self.frames
        if len(anchors) == 0:
            raise ValueError(f"split {split!r} has no frame with a successor (episodes of one frame?)")
        self.anchors, self.gamma = anchors, float(gamma)
        self.rng = np.random.default_rng(seed)

    def future(self, t: np.ndarray) -> np.ndarray:
        """x_{t+k}, k ~ Geometric(1 − γ) ≥ 1, clipped to the episode's last frame (t itself when it is last)."""
        k = self.rng.geometric(1.0 - self.gamma, size=len(t)) if self.gamma > 0 else np.ones(len(t), np.int64)
        return np.minimum(t + k, self.index.last[t])

    def batch(self, size: int) -> dict[str, np.ndarray]:
        t = self.rng.choice(self.anchors, size=size)
        return {"obs": t, "next": np.minimum(t + 1, self.index.last[t]), "future": self.future(t),
                "random": self.rng.choice(self.frames, size=size)}


def temporal_pairs(view, split: str, n: int, seed: int, k_close: int = 2, far_gap: int = 20):
    """(a, b, close) of n pairs from a split: half close (same episode, 1..k_close steps), half far
    (a quarter same episode ≥ far_gap steps apart where the episode is long enough, the rest another
    episode). Indices are global frames; close is bool."""
    rng = np.random.default_rng(seed)
    idx = EpisodeIndex(view.episode_id, view.step_index)
    frames = np.asarray(view.frames(split), np.int64)
    n_close, n_far = n // 2, n - n // 2
    a = rng.choice(frames, size=n_close)
    b = np.minimum(a + rng.integers(1, k_close + 1, size=n_close), idx.last[a])
    ok = b != a
    a, b = a[ok], b[ok]
    fa = rng.choice(frames, size=4 * n_far)
    late = fa + far_gap
    same = np.flatnonzero(late <= idx.last[fa])[: n_far // 2]
    fb_same = rng.integers(late[same], idx.last[fa[same]] + 1)
    n_other = n_far - len(same)
    oa = rng.choice(frames, size=2 * n_other + 8)
    ob = rng.choice(frames, size=2 * n_other + 8)
    diff = np.flatnonzero(idx.episode_id[oa] != idx.episode_id[ob])[:n_other]
    far_a = np.r_[fa[same], oa[diff]]
    far_b = np.r_[fb_same, ob[diff]]
    aa, bb = np.r_[a, far_a], np.r_[b, far_b]
    close = np.r_[np.ones(len(a), bool), np.zeros(len(far_a), bool)]
    return aa, bb, close


def temporal_auc(distance_fn, view, split: str = "val", n: int = 2000, seed: int = 0) -> float:
    """ROC-AUC of `distance_fn(a_frames, b_frames) -> (M,)` separating close pairs (small distance) from
    far ones (temporal_pairs); 0.5 = chance, 1 = every close pair below every far pair."""
    from sklearn.metrics import roc_auc_score

    a, b, close = temporal_pairs(view, split, n, seed)
    d = np.asarray(distance_fn(a, b), np.float64)
    return float(roc_auc_score(close, -d))


class ImageEncoderNet(nn.Module):
    """uint8 (B, H, W, 3) on the device → (B, out_dim): average-pool by `downsample`, then the CNN of
    nets.make_encoder (kernel 4, stride 2 layers, BatchNorm + ReLU, MLP head)."""

    def __init__(self, obs_shape, out_dim: int, widths: tuple[int, ...], hidden: int, downsample: int = 1):
        super().__init__()
        h, w, c = (int(s) for s in obs_shape)
        k = int(downsample)
        if k < 1 or h % k or w % k or min(h, w) // k < 2 ** len(widths):
            raise ValueError(f"downsample {k} must divide the image size {h}x{w} and leave ≥ 2^{len(widths)} px")
        self.k, self.out_dim = k, int(out_dim)
        self.net = make_encoder((h // k, w // k, c), out_dim, widths=tuple(widths), hidden=hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: float (B, 3, H, W) in [0, 1] (nets.to_input)."""
        if self.k > 1:
            x = F.avg_pool2d(x, self.k)
        return self.net(x)


@torch.no_grad()
def encode_numpy(net: nn.Module, images, device: torch.device, batch_size: int = 512) -> np.ndarray:
    """Run `net` (eval mode) over uint8 images (N, H, W, 3) → (N, d) float32 numpy."""
    was = net.training
    net.eval()
    outs = []
    for i in range(0, len(images), batch_size):
        outs.append(net(to_input(np.asarray(images[i:i + batch_size]), device)).float().cpu().numpy())
    net.train(was)
    d = getattr(net, "out_dim", None)
    return np.concatenate(outs) if outs else np.zeros((0, d or 0), np.float32)
