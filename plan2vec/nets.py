"""Networks shared by the local metric, the global embedding φ, the VAE and the inverse model.

Inputs stay uint8 until they reach the device: `to_input` moves a uint8 (B, H, W, 3) batch and only
then converts it to float (B, 3, H, W) in [0, 1]. Low-dimensional observations (B, D) pass as float.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import torch
from torch import nn


def seed_torch(seed: int) -> None:
    """Seed torch for a training run and switch on its deterministic algorithms: with more than one CPU
    thread some backward passes (gathers with repeated indices: their gradients are accumulated in
    parallel) otherwise add in a varying order, so the same seed and thread count gave weights that
    differed after a few dozen steps (measured on the local metric at 2 threads; 1 thread was exact).
    The results still depend on the thread count and the CPU's instruction set (recorded)."""
    import os
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # what CUDA's deterministic matmuls need
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(seed)


def pick_device(pref: str = "auto") -> torch.device:
    """'auto' → CUDA when present, else CPU; 'cpu' or 'cuda' force one (error if CUDA is absent)."""
    if pref == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if pref == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda was asked for, but torch sees no CUDA device")
    if pref not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {pref!r}")
    return torch.device(pref)


def to_input(x, device: torch.device) -> torch.Tensor:
    """uint8 images (B, H, W, C) → float (B, C, H, W) in [0, 1] on `device`; float vectors as float32.
    Inside `batch_of_ones` images come out contiguous (C, H, W) per row (see there)."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.to(device, non_blocking=True)
    if t.dtype == torch.uint8:
        t = t.permute(0, 3, 1, 2).float().div_(255.0)
        return t.contiguous() if _BATCH_OF_ONES else t
    return t.float()


def is_image_shape(obs_shape) -> bool:
    return len(obs_shape) == 3


class ConvEncoder(nn.Module):
    """4 conv layers (kernel 4, stride 2, BatchNorm + ReLU) → MLP → out_dim (the public code's trunk)."""

    def __init__(self, obs_shape, out_dim: int, widths=(32, 64, 64, 32), hidden: int = 128):
        super().__init__()
        h, w, c = obs_shape
        layers, cin = [], c
        for cout in widths:
            layers += [nn.Conv2d(cin, cout, 4, 2, 1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
            cin = cout
        self.conv = nn.Sequential(*layers)
        n = cin * (h // 2 ** len(widths)) * (w // 2 ** len(widths))
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(n, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim))
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x))


class MLPEncoder(nn.Module):
    """MLP for low-dimensional observations (the public code used 3 × 50 for states)."""

    def __init__(self, in_dim: int, out_dim: int, hidden=(128, 128, 128)):
        super().__init__()
        layers, cin = [], in_dim
        for hdim in hidden:
            layers += [nn.Linear(cin, hdim), nn.ReLU(inplace=True)]
            cin = hdim
        layers.append(nn.Linear(cin, out_dim))
        self.net = nn.Sequential(*layers)
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def make_encoder(obs_shape, out_dim: int, **kw) -> nn.Module:
    """CNN for image observations (H, W, C), MLP for vectors (D,)."""
    obs_shape = tuple(obs_shape)
    if is_image_shape(obs_shape):
        return ConvEncoder(obs_shape, out_dim, **kw)
    if len(obs_shape) == 1:
        return MLPEncoder(obs_shape[0], out_dim, **kw)
    raise ValueError(f"observations must be images (H, W, C) or vectors (D,), got shape {obs_shape}")


# ---------------------------------------------------------------------------------------------
# batches that compute what batches of one compute (the closed loop's lockstep, eval/rollout.py)
_ROWWISE: dict = {}  # (id(layer), batch size) → (layer, "bmm" | "rows"): how batch_of_ones computes it
_BATCH_OF_ONES = False


@contextmanager
def batch_of_ones():
    """Inside: a batch through the networks gives each row bitwise what that row gives alone, as the
    closed loop sends it (`obs[None]`: a batch of one). Two things differ otherwise (~1e-6):
    - the layout: a batch of images (B, H, W, 3) becomes a channels-last tensor, whose convolutions take
      other kernels than those a lone image takes (its batch stride is 0, and it runs as contiguous
      (C, H, W)); inside, `to_input` makes a batch contiguous (C, H, W) per row, as a lone image runs;
    - nn.Linear: a (B, K) matrix product takes other kernels than a product of one row (which torch runs as
      a matrix-vector product); inside, each row is its own product: one torch.bmm of B (1, K) products
      where that gives what the batch of one gives (decided per layer and batch size on the first batch:
      kernels round by shape, not by value), else one call per row (each row a fresh tensor).
    Convolutions, BatchNorm in eval mode and elementwise layers then give each row what it gives alone.
    For inference only (the closed loop's lockstep); `batch_invariant` checks a network under it."""
    global _BATCH_OF_ONES
    orig = nn.Linear.forward

    def rows(self, x):
        return torch.cat([orig(self, x[i:i + 1].clone()) for i in range(x.shape[0])])

    def bmm(self, x):
        y = torch.bmm(x[:, None, :], self.weight.t().expand(x.shape[0], -1, -1)).squeeze(1)
        return y + self.bias if self.bias is not None else y

    def forward(self, x):
        if x.dim() != 2 or x.shape[0] < 2:
            return orig(self, x)
        key = (id(self), int(x.shape[0]))
        if key not in _ROWWISE:
            ref = rows(self, x)
            _ROWWISE[key] = (self, "bmm" if torch.equal(bmm(self, x), ref) else "rows")
            return ref
        return bmm(self, x) if _ROWWISE[key][1] == "bmm" else rows(self, x)
    nn.Linear.forward = forward
    _BATCH_OF_ONES = True
    try:
        yield
    finally:
        nn.Linear.forward = orig
        _BATCH_OF_ONES = False


def batch_invariant(fn, inputs, max_batch: int) -> bool:
    """Whether fn(*batch) under `batch_of_ones` gives row i bitwise what fn gives row i alone, sent as the
    closed loop sends one observation (a fresh array with a new leading axis, `obs[None]`), for every batch
    size 2..max_batch (fn: arrays (B, ...) → array (B, ...); inputs: arrays of at least max_batch rows).
    A kernel rounds by the shapes and layouts it is given, not by the values, so rows of real inputs at
    each size the caller will use decide it."""
    n = int(max_batch)
    if n < 2:
        return True
    if any(len(x) < n for x in inputs):
        raise ValueError(f"batch_invariant: {n} rows needed, got {[len(x) for x in inputs]}")
    single = [np.asarray(fn(*[np.array(x[i])[None] for x in inputs]))[0] for i in range(n)]
    with batch_of_ones():
        for b in range(2, n + 1):
            out = np.asarray(fn(*[x[:b] for x in inputs]))
            if out.shape[0] != b or not all(np.array_equal(out[i], single[i]) for i in range(b)):
                return False
    return True
