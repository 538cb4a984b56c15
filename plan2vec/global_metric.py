"""The global metric of Plan2Vec: an embedding φ with V(x, g) = ‖φ(x) − φ(g)‖ (a cost-to-go).

Two trunks (`GlobalMetricConfig.trunk`):
- 'local_metric' (default): φ(x) = MLP(e(x)), an MLP head (`nets.make_encoder` on vectors) over the
  *frozen* per-frame encoder e of the run's local metric (a CNN for images, an MLP for states), whose
  weights are stored inside global_metric.pt so `embed(images)` needs nothing else. e already tells
  nearby frames apart (that is what the local metric is trained for); the planning game only has to
  learn the global geometry on top. Training then never runs a CNN: node features e(x) are computed once
  and value iteration is an MLP on 32-dim vectors — 1500 updates on 18k open-room nodes take ~45 s on 2
  shared cores and reach 99 % graph planning success, against 14 % after 15 min for a pixel CNN.
- 'cnn': φ = `nets.make_encoder` on pixels (images average-pooled by `downsample`, 64 → 32 px by
  default) or an MLP on states, trained end to end. Far slower on a CPU (a forward pass over all nodes
  at every cache refresh); for GPUs and for comparison.
State-vector inputs and trunk features are standardised with training statistics (buffers).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from plan2vec.nets import make_encoder, pick_device, to_input
from collect import atomic

FORMAT_VERSION = 2


@dataclass
class GlobalMetricConfig:
    """The network φ of the global metric V(x, g) = ‖φ(x) − φ(g)‖."""

    trunk: Literal["local_metric", "cnn"] = "local_metric"
    """'local_metric': MLP head on the frozen local-metric encoder e(x) (fast); 'cnn': φ from pixels end to end"""
    mlp_hidden: tuple[int, ...] = (256, 256, 256)
    """hidden layers of the MLP (the head over e(x); or the whole φ for trunk 'cnn' with --obs state)"""
    downsample: int = 2
    """trunk 'cnn', images: average-pool by this factor before the CNN (1 = full 64 px; 2 = 32 px, ~4x cheaper)"""
    widths: tuple[int, ...] = (32, 64, 64, 32)
    """trunk 'cnn': CNN channel widths (kernel 4, stride 2 each); 4 layers on 32 px leave a 2x2 map"""
    hidden: int = 128
    """trunk 'cnn': hidden width of the CNN's MLP head"""


class GlobalMetric(nn.Module):
    """φ: observations → (N, d) latents; V(x, g) = ‖φ(x) − φ(g)‖ (small = few steps apart).

    obs_shape: (H, W, C) images or (S,) states. trunk: the LocalMetric whose encoder e is the frozen trunk
    (required for cfg.trunk == 'local_metric'). feat_mean/feat_std: standardisation of the MLP input
    (trunk features, or state vectors for trunk 'cnn'), from training statistics."""

    def __init__(self, obs_shape, latent_dim: int = 8, cfg: GlobalMetricConfig | None = None, feat_mean=None,
                 feat_std=None, trunk: nn.Module | None = None):
        super().__init__()
        self.cfg = cfg = cfg or GlobalMetricConfig()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self._latent_dim = int(latent_dim)
        self.trunk = None
        if cfg.trunk == "local_metric":
            if trunk is None:
                raise ValueError("trunk 'local_metric' needs the LocalMetric whose encoder φ is built on")
            if tuple(trunk.obs_shape) != self.obs_shape:
                raise ValueError(f"the local metric reads {tuple(trunk.obs_shape)} observations, φ {self.obs_shape}")
            self.trunk = trunk
            self.trunk.requires_grad_(False)
            self.trunk.eval()
            n_in = int(trunk.cfg.embed_dim)
            self.encoder = make_encoder((n_in,), self._latent_dim, hidden=tuple(cfg.mlp_hidden))
        elif cfg.trunk == "cnn":
            if len(self.obs_shape) == 3:
                h, w, c = self.obs_shape
                k = int(cfg.downsample)
                if k < 1 or h % k or w % k:
                    raise ValueError(f"downsample {k} must divide the image size {h}x{w}")
                inner = (h // k, w // k, c)
                if min(inner[:2]) < 2 ** len(cfg.widths):
                    raise ValueError(f"{len(cfg.widths)} stride-2 conv layers need images of at least "
                                     f"{2 ** len(cfg.widths)} px after downsampling, got {inner[:2]}")
                self.encoder = make_encoder(inner, self._latent_dim, widths=tuple(cfg.widths), hidden=cfg.hidden)
                n_in = 1
            elif len(self.obs_shape) == 1:
                self.encoder = make_encoder(self.obs_shape, self._latent_dim, hidden=tuple(cfg.mlp_hidden))
                n_in = self.obs_shape[0]
            else:
                raise ValueError(f"observations must be images (H, W, C) or vectors (D,), got {self.obs_shape}")
        else:
            raise ValueError(f"trunk must be 'local_metric' or 'cnn', got {cfg.trunk!r}")
        self.register_buffer("feat_mean", torch.as_tensor(feat_mean if feat_mean is not None else np.zeros(n_in), dtype=torch.float32))
        self.register_buffer("feat_std", torch.as_tensor(feat_std if feat_std is not None else np.ones(n_in), dtype=torch.float32))

    @property
    def device(self) -> torch.device:
        return self.feat_mean.device

    @property
    def latent_dim(self) -> int:
        return self._latent_dim

    @property
    def obs_kind(self) -> str:
        return "image" if len(self.obs_shape) == 3 else "state"

    def train(self, mode: bool = True):
        super().train(mode)
        if self.trunk is not None:  # the frozen trunk's BatchNorm always uses its running statistics
            self.trunk.eval()
        return self

    # -- inputs --------------------------------------------------------------------------------
    def prepare(self, obs) -> torch.Tensor:
        """A numpy batch (B, H, W, 3) uint8 or (B, S) float → the input tensor of `forward`."""
        if self.trunk is not None:
            with torch.no_grad():
                e = self.trunk.embed(self.trunk.prepare(obs)).float().to(self.device)
            return (e - self.feat_mean) / self.feat_std
        x = to_input(obs, self.device)
        if x.ndim == 4:
            return F.avg_pool2d(x, self.cfg.downsample) if self.cfg.downsample > 1 else x
        return (x - self.feat_mean) / self.feat_std

    @torch.no_grad()
    def precompute(self, obs, batch_size: int = 512):
        """Inputs for `from_precomputed`, for a fixed node set: the standardised trunk features (N, D)
        float32 with a trunk (computed once; training then never runs the trunk), else obs unchanged."""
        if self.trunk is None:
            return obs
        out = np.empty((len(obs), self.feat_mean.numel()), dtype=np.float32)
        for i in range(0, len(obs), batch_size):
            chunk = np.asarray(obs[i:i + batch_size])
            out[i:i + len(chunk)] = self.prepare(chunk).cpu().numpy()
        return out

    def from_precomputed(self, rows) -> torch.Tensor:
        """Rows of `precompute`'s output → the input tensor of `forward`."""
        if self.trunk is None:
            return self.prepare(rows)
        return torch.as_tensor(np.asarray(rows), dtype=torch.float32, device=self.device)

    # -- torch side ------------------------------------------------------------------------
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Prepared input (see `prepare`) → (B, d) latents."""
        return self.encoder(x)

    @staticmethod
    def value(za: torch.Tensor, zb: torch.Tensor) -> torch.Tensor:
        """V = ‖za − zb‖ over the last axis; the 1e-12 keeps the gradient finite at za == zb."""
        return (za - zb).pow(2).sum(-1).add(1e-12).sqrt()

    def head_parameters(self):
        """The trainable parameters (everything but the frozen trunk)."""
        return [p for n, p in self.named_parameters() if not n.startswith("trunk.")]

    # -- numpy API (the contract) ----------------------------------------------------------
    @torch.no_grad()
    def embed(self, obs, batch_size: int = 512) -> np.ndarray:
        """(N, H, W, 3) uint8 images or (N, S) states (anything indexable by slices) → (N, d) float32."""
        return self.embed_precomputed(self.precompute(obs, batch_size) if self.trunk is not None else obs, batch_size)

    @torch.no_grad()
    def embed_precomputed(self, pre, batch_size: int = 4096) -> np.ndarray:
        """φ of `precompute` output (or of raw observations without a trunk) → (N, d) float32."""
        was = self.training
        self.eval()
        n = len(pre)
        bs = batch_size if self.trunk is not None else min(batch_size, 512)
        out = np.empty((n, self.latent_dim), dtype=np.float32)
        for i in range(0, n, bs):
            chunk = pre[i:i + bs]
            out[i:i + len(chunk)] = self(self.from_precomputed(chunk)).float().cpu().numpy()
        self.train(was)
        return out

    def save(self, path) -> None:
        """Atomic: a temporary file in the same folder, then os.replace."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.torch_save(self.blob(), path)

    def blob(self) -> dict:
        sd = {k: v.detach().cpu() for k, v in self.state_dict().items() if not k.startswith("trunk.")}
        trunk = None
        if self.trunk is not None:
            t = self.trunk
            trunk = {"config": asdict(t.cfg), "obs_shape": list(t.obs_shape),
                     "state_dict": {k: v.detach().cpu() for k, v in t.state_dict().items()},
                     "neighbour_threshold": float(getattr(t, "neighbour_threshold", float("nan")))}
        return {"format": FORMAT_VERSION, "config": asdict(self.cfg), "latent_dim": self._latent_dim,
                "obs_shape": list(self.obs_shape), "state_dict": sd, "trunk": trunk}

    @classmethod
    def from_blob(cls, blob: dict) -> "GlobalMetric":
        if blob.get("format") != FORMAT_VERSION:
            raise ValueError(f"global metric format {blob.get('format')} is not {FORMAT_VERSION}; retrain the run")
        d = dict(blob["config"])
        for k in ("widths", "mlp_hidden"):
            d[k] = tuple(d[k])
        trunk = None
        if blob.get("trunk") is not None:
            from plan2vec.local_metric import LocalMetric, LocalMetricConfig
            t = blob["trunk"]
            tc = dict(t["config"])
            tc["widths"] = tuple(tc["widths"])
            trunk = LocalMetric(t["obs_shape"], LocalMetricConfig(**tc))
            trunk.load_state_dict(t["state_dict"])
            trunk.neighbour_threshold = t.get("neighbour_threshold", float("nan"))
        sd = blob["state_dict"]
        m = cls(blob["obs_shape"], blob["latent_dim"], GlobalMetricConfig(**d), sd["feat_mean"].numpy(),
                sd["feat_std"].numpy(), trunk=trunk)
        res = m.load_state_dict(sd, strict=False)  # the trunk's weights came with it above
        bad = [k for k in res.missing_keys if not k.startswith("trunk.")] + list(res.unexpected_keys)
        if bad:
            raise ValueError(f"global metric weights do not fit its config: {bad[:5]}")
        return m

    @classmethod
    def load(cls, path, device=None) -> "GlobalMetric":
        """φ from a file written by `save` (or a trainer checkpoint.pt), in eval mode on `device`."""
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        if "global_metric" in blob:  # a checkpoint.pt
            blob = blob["global_metric"]
        m = cls.from_blob(blob)
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()
