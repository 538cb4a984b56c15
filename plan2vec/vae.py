"""VAE baseline: a variational auto-encoder on the same frames; its latent distance is the `vae`
representation of eval/ (greedy on the graph with ‖z(n) − z(goal)‖, z = posterior means).

Images: conv encoder from nets (→ 2·z: mean and log-variance), a decoder to 64×64×3 (sigmoid) means, a
Gaussian likelihood with a fixed σ summed over pixels + β·KL (KL weight warmed up).

Making it see the agent (a fair baseline). The point mass is ~12 pixels of a 64×64 frame and everything
else is static, so a plain VAE reconstructs the empty arena and its latent barely encodes position (the
previous default — deconv decoder, unweighted likelihood, 4000 steps — reaches linear position R² 0.51
on the open room (eval/probe.py) and draws the mass as a faint grey blob at best). Two data-only changes
fix that (R² 1.00 in 2000 steps; docs/BASELINES.md has the numbers):
- foreground weighting: `train_vae` computes the per-pixel median of training frames (the background;
  the agent is elsewhere in most frames) and weights each pixel's squared error by 1 + fg_weight where
  the frame differs from it by more than fg_threshold (dilated by one pixel), so the few agent pixels
  carry as much of the likelihood as the arena;
- a spatial-broadcast decoder (Watters et al. 2019): z tiled over a 16×16 grid with coordinate channels,
  3×3 convs, transposed convs to 64×64 — it renders a small object at a position that is a smooth, near-
  linear function of z, where a deconv stack from a 4×4 map has to learn position as a lookup.
The background is stored in vae.pt (buffer `background`) so the figure and a reader can see it; encode
never uses it. Training reads images only (a TrainingView: no ground-truth state); the position probe
is the benchmark's (eval/probe.py), never the method's.
State vectors (--obs state, a privileged control that reads ground truth: the CLI only, from a data-set
folder): MLP encoder and decoder with a Gaussian (squared error) likelihood.

CLI: python -m plan2vec.vae --data DIR --out RUN [--latent-dim 16] [--steps N] [--seed S]
writes RUN/vae.pt, RUN/vae.json (config, train seconds, val reconstruction error of all pixels and of the
foreground pixels, an untrained VAE's, KL) and RUN/figures/vae_recon.png.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from plan2vec.nets import make_encoder, pick_device, seed_torch, to_input
from collect import atomic

FORMAT_VERSION = 2  # 2: the `background` buffer and the foreground-weighted likelihood


@dataclass
class VAEConfig:
    """Train a VAE on a data set's training frames (the VAE planning baseline)."""

    obs: Literal["image", "state"] = "image"
    """observations: 'image' (64x64 RGB, conv nets) or 'state' (state vectors, MLPs; a privileged control)"""
    latent_dim: int = 16
    """dimension of the latent z"""
    beta: float = 1.0
    """weight of the KL term"""
    likelihood: Literal["gaussian", "bernoulli"] = "gaussian"
    """image decoder likelihood: 'gaussian' with fixed --sigma, or 'bernoulli' (binary cross-entropy)"""
    sigma: float = 0.05
    """standard deviation of the Gaussian image likelihood (pixel values in [0, 1])"""
    decoder: Literal["deconv", "broadcast"] = "broadcast"
    """image decoder: 'broadcast' (z tiled on a 16×16 grid with coordinate channels, 3×3 convs, then
    upsampled; renders a small object at a position) or 'deconv' (Linear → 4×4 map → 4 transposed convs)"""
    broadcast_width: int = 32
    """channels of the broadcast decoder's convs"""
    fg_weight: float = 50.0
    """extra likelihood weight of foreground pixels (those differing from the training frames' median image
    by more than --fg-threshold); 0 = the plain, unweighted VAE"""
    fg_threshold: float = 0.1
    """foreground: a pixel whose largest channel difference from the median image exceeds this ([0, 1] units)"""
    median_frames: int = 2000
    """training frames (a seeded random subset) whose per-pixel median is the background image"""
    kl_warmup: float = 0.3
    """fraction of the steps over which the KL weight ramps from 0 to beta (against posterior collapse:
    the mass is a few pixels, and without a warm-up the VAE learns the empty arena and ignores it)"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """encoder CNN channel widths (the deconv decoder mirrors them)"""
    hidden: int = 128
    """hidden width of the encoder's and decoder's MLP parts"""
    steps: int = 2000
    """optimiser steps (2000: position probe R² 1.00 on the open room, ~4 min on one shared core)"""
    batch: int = 64
    """frames per step"""
    lr: float = 1e-3
    """Adam learning rate"""
    seed: int = 0
    """seeds torch and numpy (and so the batches)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads (0: leave torch's setting)"""
    val_frames: int = 2000
    """validation frames used for the reported errors"""
    progress: bool = True
    """show a progress bar"""


class ConvDecoder(nn.Module):
    """z → Linear → (c, 4, 4) → 4 transposed convs (kernel 4, stride 2) → (3, 64, 64) logits."""

    def __init__(self, obs_shape, latent_dim: int, widths=(16, 32, 32, 32), hidden: int = 128):
        super().__init__()
        h, w, c = obs_shape
        n = len(widths)
        self.h0, self.w0 = h // 2 ** n, w // 2 ** n
        rev = list(widths)[::-1]
        self.c0 = rev[0]
        self.fc = nn.Sequential(nn.Linear(latent_dim, hidden), nn.ReLU(inplace=True),
                                nn.Linear(hidden, self.c0 * self.h0 * self.w0), nn.ReLU(inplace=True))
        layers = []
        chans = rev + [c]
        for i in range(n):
            layers.append(nn.ConvTranspose2d(chans[i], chans[i + 1] if i < n - 1 else c, 4, 2, 1))
            if i < n - 1:
                layers += [nn.BatchNorm2d(chans[i + 1]), nn.ReLU(inplace=True)]
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.fc(z).view(len(z), self.c0, self.h0, self.w0))


def broadcast_grid(size: int, min_grid: int = 16) -> int:
    """The broadcast decoder's grid for square images of `size` px: size / 2^k for the largest k ≥ 1 that
    leaves a whole number of at least `min_grid` (64 and 128 px: 16, as before; the large maze's 96 px: 24).
    An odd size has no such grid (an error)."""
    if size % 2 or size < 2:
        raise ValueError(f"broadcast decoder: an image of {size} px cannot be doubled up to (an even size is needed)")
    k = 1
    while size % 2 ** (k + 1) == 0 and size // 2 ** (k + 1) >= min_grid:
        k += 1
    return size // 2 ** k


class BroadcastDecoder(nn.Module):
    """Spatial-broadcast decoder (Watters et al. 2019): z tiled over a coarse grid with (x, y) coordinate
    channels → two 3×3 convs → transposed convs up to the image. Renders a small object at a position
    far more easily than a deconv stack that starts from a 4×4 map."""

    def __init__(self, obs_shape, latent_dim: int, grid: int | None = None, width: int = 64):
        super().__init__()
        h, w, c = obs_shape
        grid = broadcast_grid(h) if grid is None else int(grid)
        n_up = int(np.log2(h // grid)) if h >= grid else 0
        if grid * 2 ** n_up != h or h != w or n_up < 1:
            raise ValueError(f"broadcast decoder needs square images of size grid·2^k (k ≥ 1), got {obs_shape} "
                             f"with grid {grid}")
        self.grid = grid
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, grid), torch.linspace(-1, 1, grid), indexing="ij")
        self.register_buffer("coords", torch.stack([xs, ys])[None])
        layers = [nn.Conv2d(latent_dim + 2, width, 3, 1, 1), nn.ReLU(inplace=True),
                  nn.Conv2d(width, width, 3, 1, 1), nn.ReLU(inplace=True)]
        cin = width
        for i in range(n_up):
            cout = c if i == n_up - 1 else max(cin // 2, 16)
            layers.append(nn.ConvTranspose2d(cin, cout, 4, 2, 1))
            if i < n_up - 1:
                layers.append(nn.ReLU(inplace=True))
            cin = cout
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        b = len(z)
        tiled = z[:, :, None, None].expand(b, z.shape[1], self.grid, self.grid)
        return self.net(torch.cat([tiled, self.coords.expand(b, -1, -1, -1)], 1))


def foreground_mask(x: torch.Tensor, background: torch.Tensor, threshold: float) -> torch.Tensor:
    """(B, 3, H, W) frames in [0, 1] and the (3, H, W) background → (B, 1, H, W) float mask of pixels
    whose largest channel difference exceeds `threshold`, dilated by one pixel."""
    m = ((x - background[None]).abs().amax(1, keepdim=True) > threshold).float()
    return F.max_pool2d(m, 3, 1, 1)


class VAE(nn.Module):
    """encode(obs) → (N, z) posterior means (numpy); decode(z) → observations (numpy)."""

    def __init__(self, obs_shape, cfg: VAEConfig, obs_mean=None, obs_std=None, background=None):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.is_image = len(self.obs_shape) == 3
        z = cfg.latent_dim
        if self.is_image:
            self.encoder = make_encoder(self.obs_shape, 2 * z, widths=tuple(cfg.widths), hidden=cfg.hidden)
            if cfg.decoder == "broadcast":
                self.decoder = BroadcastDecoder(self.obs_shape, z, width=cfg.broadcast_width)
            elif cfg.decoder == "deconv":
                self.decoder = ConvDecoder(self.obs_shape, z, tuple(cfg.widths), cfg.hidden)
            else:
                raise ValueError(f"decoder must be 'broadcast' or 'deconv', got {cfg.decoder!r}")
            h, w, c = self.obs_shape
            bg = torch.zeros(c, h, w) if background is None else torch.as_tensor(background, dtype=torch.float32)
            self.register_buffer("background", bg)
        else:
            d = self.obs_shape[0]
            self.encoder = make_encoder(self.obs_shape, 2 * z)
            self.decoder = nn.Sequential(nn.Linear(z, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, d))
        n = 1 if self.is_image else self.obs_shape[0]
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean if obs_mean is not None else np.zeros(n), dtype=torch.float32))
        self.register_buffer("obs_std", torch.as_tensor(obs_std if obs_std is not None else np.ones(n), dtype=torch.float32))
        self.info: dict = {}

    @property
    def device(self) -> torch.device:
        return self.obs_mean.device

    @property
    def obs_kind(self) -> str:
        return "image" if self.is_image else "state"

    def prepare(self, obs) -> torch.Tensor:
        x = to_input(obs, self.device)
        return x if self.is_image else (x - self.obs_mean) / self.obs_std

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-12, 8)

    def pixel_weights(self, x: torch.Tensor) -> torch.Tensor | None:
        """(B, 1, H, W) likelihood weights 1 + fg_weight·foreground, or None (unweighted)."""
        if not self.is_image or self.cfg.fg_weight <= 0:
            return None
        return 1.0 + self.cfg.fg_weight * foreground_mask(x, self.background, self.cfg.fg_threshold)

    def loss(self, x: torch.Tensor, generator: torch.Generator | None = None,
             beta: float | None = None) -> tuple[torch.Tensor, dict]:
        """Negative (foreground-weighted) ELBO per frame (nats) of a prepared batch (KL weighted by beta,
        default cfg.beta)."""
        mu, logvar = self.posterior(x)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device) if generator is not None else torch.randn_like(mu)
        z = mu + (0.5 * logvar).exp() * eps
        out = self.decoder(z)
        w = self.pixel_weights(x)
        if self.is_image and self.cfg.likelihood == "bernoulli":
            per_pixel = F.binary_cross_entropy_with_logits(out, x, reduction="none")
        elif self.is_image:  # Gaussian up to its constant
            per_pixel = (torch.sigmoid(out) - x).pow(2) / (2 * self.cfg.sigma ** 2)
        else:
            per_pixel = 0.5 * (out - x).pow(2)
        rec = (per_pixel * w if w is not None else per_pixel).flatten(1).sum(1)
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(1)
        total = (rec + (self.cfg.beta if beta is None else beta) * kl).mean()
        return total, {"rec": float(rec.detach().mean()), "kl": float(kl.detach().mean())}

    # -- numpy API -------------------------------------------------------------------------
    @torch.no_grad()
    def encode(self, obs, batch_size: int = 512) -> np.ndarray:
        """(N, H, W, 3) uint8 images (or (N, S) states) → (N, z) float32 posterior means."""
        was = self.training
        self.eval()
        out = np.empty((len(obs), self.cfg.latent_dim), dtype=np.float32)
        for i in range(0, len(obs), batch_size):
            chunk = np.asarray(obs[i:i + batch_size])
            out[i:i + len(chunk)] = self.posterior(self.prepare(chunk))[0].cpu().numpy()
        self.train(was)
        return out

    @torch.no_grad()
    def decode(self, z, batch_size: int = 512) -> np.ndarray:
        """(N, z) → (N, H, W, 3) uint8 images (or (N, S) float32 states)."""
        was = self.training
        self.eval()
        z = np.asarray(z, dtype=np.float32)
        outs = []
        for i in range(0, len(z), batch_size):
            o = self.decoder(torch.from_numpy(z[i:i + batch_size]).to(self.device))
            if self.is_image:
                outs.append((torch.sigmoid(o).permute(0, 2, 3, 1) * 255).round().byte().cpu().numpy())
            else:
                outs.append((o * self.obs_std + self.obs_mean).cpu().numpy())
        self.train(was)
        return np.concatenate(outs) if outs else np.zeros((0,) + self.obs_shape)

    @torch.no_grad()
    def reconstruction_errors(self, obs, batch_size: int = 512) -> dict:
        """Mean squared error per pixel channel in [0, 1] units (images) or per state entry (states),
        reconstructing from the posterior mean: {'all': …} and, for images with a background, 'fg' over the
        foreground pixels (the agent) only and 'fg_background', the same for the background image as the
        reconstruction (what a VAE that never draws the agent scores there)."""
        was = self.training
        self.eval()
        tot, n, fg_tot, fg_n, bg_tot = 0.0, 0, 0.0, 0.0, 0.0
        has_bg = self.is_image and bool(self.background.abs().sum() > 0)
        for i in range(0, len(obs), batch_size):
            x = self.prepare(np.asarray(obs[i:i + batch_size]))
            o = self.decoder(self.posterior(x)[0])
            o = torch.sigmoid(o) if self.is_image else o * self.obs_std + self.obs_mean
            t = x if self.is_image else x * self.obs_std + self.obs_mean
            sq = (o - t).pow(2)
            tot += float(sq.sum())
            n += t.numel()
            if has_bg:
                m = ((t - self.background[None]).abs().amax(1, keepdim=True) > self.cfg.fg_threshold).float()
                fg_tot += float((sq * m).sum())
                fg_n += float(m.sum()) * t.shape[1]
                bg_tot += float(((self.background[None] - t).pow(2) * m).sum())
        self.train(was)
        out = {"all": tot / max(n, 1)}
        if has_bg:
            out["fg"] = fg_tot / max(fg_n, 1.0)
            out["fg_background"] = bg_tot / max(fg_n, 1.0)
        return out

    def reconstruction_error(self, obs, batch_size: int = 512) -> float:
        """Mean squared error per pixel channel (images, [0, 1] units) or per state entry, from the posterior mean."""
        return self.reconstruction_errors(obs, batch_size)["all"]

    def save(self, path) -> None:
        """Atomic: a temporary file in the same folder, then os.replace."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = {"format": FORMAT_VERSION, "config": asdict(self.cfg), "obs_shape": list(self.obs_shape),
                "state_dict": {k: v.cpu() for k, v in self.state_dict().items()}, "info": self.info}
        atomic.torch_save(blob, path)

    @classmethod
    def load(cls, path, device=None) -> "VAE":
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        d = dict(blob["config"])
        d["widths"] = tuple(d["widths"])
        if blob.get("format", 1) < 2:  # format 1: deconv by default, no background, unweighted
            d.setdefault("decoder", "deconv")
            d.setdefault("fg_weight", 0.0)
            d.setdefault("broadcast_width", 64)
        known = VAEConfig.__dataclass_fields__
        m = cls(blob["obs_shape"], VAEConfig(**{k: v for k, v in d.items() if k in known}))
        state = dict(blob["state_dict"])
        if m.is_image and "background" not in state:
            state["background"] = m.background
        m.load_state_dict(state)
        m.info = blob.get("info", {})
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()


def median_image(images, frames: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Per-pixel median of up to n of `frames` (a seeded subset) → (3, H, W) float32 in [0, 1]."""
    rng = np.random.default_rng([seed, 7])
    sel = np.sort(rng.choice(frames, size=min(n, len(frames)), replace=False))
    med = np.median(np.asarray(images[sel]), axis=0)  # (H, W, 3)
    return (med.transpose(2, 0, 1) / 255.0).astype(np.float32)


def _source(data, obs: str):
    """(observations, the object that gives frames(split) and meta): images from a TrainingView (a Dataset
    is wrapped in one, so training never sees its states); states only from a Dataset (privileged)."""
    from plan2vec.representation import TrainingView

    if obs == "state":
        if not hasattr(data, "root"):
            raise ValueError("a state VAE reads ground-truth state: give it a data set (collect.dataset.Dataset), "
                             "not a TrainingView")
        return np.asarray(data.states, np.float32), data
    if obs != "image":
        raise ValueError(f"obs must be 'image' or 'state', got {obs!r}")
    view = data if isinstance(data, TrainingView) else TrainingView(data)
    return view.images, view


def train_vae(data, cfg: VAEConfig, out_dir, progress: bool | None = None) -> VAE:
    """Train on the training split of `data` (a TrainingView; a Dataset is viewed through one for images);
    writes out_dir/vae.pt, out_dir/vae.json, out_dir/figures/vae_recon.png."""
    from tqdm import tqdm

    progress = cfg.progress if progress is None else progress
    out_dir = Path(out_dir)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    np.random.seed(cfg.seed)
    seed_torch(cfg.seed)
    device = pick_device(cfg.device)
    obs, src = _source(data, cfg.obs)
    train_frames, val_frames = src.frames("train"), src.frames("val")
    rng = np.random.default_rng(cfg.seed)
    mean = std = background = None
    if cfg.obs == "state":
        s = np.asarray(obs)[train_frames]
        mean, std = s.mean(0), s.std(0) + 1e-6
    else:
        background = median_image(obs, train_frames, cfg.median_frames, cfg.seed)
    model = VAE(obs.shape[1:], cfg, mean, std, background).to(device)
    val_sel = np.sort(rng.choice(val_frames, size=min(cfg.val_frames, len(val_frames)), replace=False))
    val_obs = np.asarray(obs[val_sel])
    untrained = model.reconstruction_errors(val_obs)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(cfg.steps, 1), pct_start=0.1)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    history, t0 = [], time.time()
    bar = tqdm(range(cfg.steps), desc="vae", disable=not progress, dynamic_ncols=True)
    model.train()
    for step in bar:
        idx = np.sort(rng.choice(train_frames, size=cfg.batch))
        warm = cfg.kl_warmup * cfg.steps
        beta = cfg.beta * min(1.0, (step + 1) / warm) if warm > 0 else cfg.beta
        loss, parts = model.loss(model.prepare(np.asarray(obs[idx])), gen, beta)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            history.append([step, float(loss.detach()), parts["rec"], parts["kl"]])
            bar.set_postfix(loss=f"{float(loss.detach()):.1f}", kl=f"{parts['kl']:.1f}")
    train_seconds = time.time() - t0
    model.eval()
    err = model.reconstruction_errors(val_obs)
    with torch.no_grad():
        _, parts = model.loss(model.prepare(val_obs[:512]), torch.Generator(device=device).manual_seed(cfg.seed + 1))
    report = {"val_recon_mse": err["all"], "untrained_val_recon_mse": untrained["all"],
              "fg_recon_mse": err.get("fg"), "untrained_fg_recon_mse": untrained.get("fg"),
              "background_fg_recon_mse": err.get("fg_background"),
              "val_rec_nats": parts["rec"], "val_kl_nats": parts["kl"],
              "recon_mse_definition": "mean squared error per pixel channel in [0, 1] from the posterior mean; fg: "
                                      "over the pixels that differ from the training frames' median image; "
                                      "background_fg: the median image itself as the reconstruction, on those pixels",
              "train_seconds": round(train_seconds, 1), "device": str(device), "threads": torch.get_num_threads(),
              "loss_history": history, "config": asdict(cfg), "data_meta": dict(src.meta)}
    model.info = {k: report[k] for k in ("val_recon_mse", "fg_recon_mse", "train_seconds")}
    model.save(out_dir / "vae.pt")
    if model.is_image:
        plot_reconstructions(model, val_obs[np.linspace(0, len(val_obs) - 1, 8).astype(int)],
                             out_dir / "figures" / "vae_recon.png")
    atomic.write_json(out_dir / "vae.json", report)
    return model


def plot_reconstructions(model: VAE, images: np.ndarray, path) -> None:
    """Top row: validation frames; bottom row: reconstructions from the posterior means."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = model.decode(model.encode(images))
    n = len(images)
    fig, ax = plt.subplots(2, n, figsize=(1.6 * n, 3.4))
    for i in range(n):
        for r, im in enumerate((images[i], rec[i])):
            ax[r, i].imshow(im, interpolation="nearest")
            ax[r, i].axis("off")
    ax[0, 0].set_title("val frames", fontsize=8, loc="left")
    ax[1, 0].set_title("reconstructions", fontsize=8, loc="left")
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=80)


@dataclass(kw_only=True)
class VAEArgs(VAEConfig):
    """Train the VAE baseline on a data set; writes OUT/vae.pt, OUT/vae.json, OUT/figures/vae_recon.png."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """run folder to write into"""
    # the progress bar: VAEConfig's own `progress` field (--progress / --no-progress); a second field of
    # the same flag name here made tyro fail on --help


def main(args: VAEArgs) -> dict:
    from collect.dataset import open_dataset

    ds = open_dataset(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = VAEConfig(**{k: v for k, v in asdict(args).items() if k in VAEConfig.__dataclass_fields__})
    atomic.write_json(args.out / "vae_config.json", {"config": asdict(cfg), "data": str(args.data), "data_meta": ds.meta})
    train_vae(ds, cfg, args.out)
    report = json.loads((args.out / "vae.json").read_text())
    fg = f", foreground {report['fg_recon_mse']:.4f}" if report.get("fg_recon_mse") is not None else ""
    print(f"VAE val reconstruction MSE {report['val_recon_mse']:.5f}{fg} (untrained {report['untrained_val_recon_mse']:.4f}), "
          f"KL {report['val_kl_nats']:.1f} nats ({report['train_seconds']} s) -> {args.out / 'vae.pt'}")
    return report


if __name__ == "__main__":
    import tyro

    main(tyro.cli(VAEArgs))
