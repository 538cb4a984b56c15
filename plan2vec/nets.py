"""Networks shared by the local metric, the global embedding φ, the VAE and the inverse model.

Inputs stay uint8 until they reach the device: `to_input` moves a uint8 (B, H, W, 3) batch and only
then converts it to float (B, 3, H, W) in [0, 1]. Low-dimensional observations (B, D) pass as float.
"""
from __future__ import annotations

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
    """uint8 images (B, H, W, C) → float (B, C, H, W) in [0, 1] on `device`; float vectors as float32."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.to(device, non_blocking=True)
    if t.dtype == torch.uint8:
        return t.permute(0, 3, 1, 2).float().div_(255.0)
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
