"""VAE baseline: a variational auto-encoder on the same frames; its latent distance is the `vae` planning
heuristic of eval/ (greedy on the graph with ‖z(n) − z(goal)‖, z = posterior means).

Images: conv encoder from nets (→ 2·z: mean and log-variance), a transposed-conv decoder to 64×64×3
(sigmoid) means, a Gaussian likelihood with a fixed σ summed over pixels + β·KL (KL weight warmed up).
The point mass is ~11 pixels of a 64×64 frame and everything else is static. With a Bernoulli
likelihood the VAE collapses to the empty arena (KL → 0, position R² ≈ 0.02); σ = 0.05 keeps the latent
in use. The deconv decoder draws the mass in the right place after ~4000 steps (the default; 1500 steps
left it undrawn, and the 'broadcast' decoder was ~15× slower per step); z then predicts the position
with linear R² ≈ 0.56 (open room, reported in vae.json) — a non-linear, partly entangled code, which is
what the VAE baseline of the paper is meant to show.
State vectors (--obs state): MLP encoder and decoder with a Gaussian (squared error) likelihood.

CLI: python -m plan2vec.vae --data DIR --out RUN [--latent-dim 16] [--steps N] [--seed S]
writes RUN/vae.pt, RUN/vae.json (config, val reconstruction error, an untrained VAE's, KL, how well z
predicts the state) and RUN/figures/vae_recon.png.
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

from plan2vec.nets import make_encoder, pick_device, to_input
from collect import atomic

FORMAT_VERSION = 1


@dataclass
class VAEConfig:
    """Train a VAE on a data set's training frames (the VAE planning baseline)."""

    obs: Literal["image", "state"] = "image"
    """observations: 'image' (64x64 RGB, conv nets) or 'state' (state vectors, MLPs)"""
    latent_dim: int = 16
    """dimension of the latent z"""
    beta: float = 1.0
    """weight of the KL term"""
    likelihood: Literal["gaussian", "bernoulli"] = "gaussian"
    """image decoder likelihood: 'gaussian' with fixed --sigma, or 'bernoulli' (binary cross-entropy)"""
    sigma: float = 0.05
    """standard deviation of the Gaussian image likelihood (pixel values in [0, 1])"""
    decoder: Literal["deconv", "broadcast"] = "deconv"
    """image decoder: 'deconv' (Linear → 4×4 map → 4 transposed convs) or 'broadcast' (z tiled on a 16×16
    grid with coordinate channels, then upsampled); see the module note on the small mass"""
    kl_warmup: float = 0.3
    """fraction of the steps over which the KL weight ramps from 0 to beta (against posterior collapse:
    the mass is a few pixels, and without a warm-up the VAE learns the empty arena and ignores it)"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """encoder CNN channel widths (the decoder mirrors them)"""
    hidden: int = 128
    """hidden width of the encoder's and decoder's MLP parts"""
    steps: int = 4000
    """optimiser steps (4000: the deconv decoder draws the mass; ~3–5 min on 2 CPU cores)"""
    batch: int = 64
    """frames per step"""
    lr: float = 1e-3
    """Adam learning rate"""
    seed: int = 0
    """seeds torch and numpy (and so the batches)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads"""
    val_frames: int = 2000
    """validation frames used for the reported errors"""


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


class BroadcastDecoder(nn.Module):
    """Spatial-broadcast decoder (Watters et al. 2019): z tiled over a coarse grid with (x, y) coordinate
    channels → two 3×3 convs → transposed convs up to the image. Renders a small object at a position
    far more easily than a deconv stack that starts from a 4×4 map."""

    def __init__(self, obs_shape, latent_dim: int, grid: int = 16, width: int = 64):
        super().__init__()
        h, w, c = obs_shape
        n_up = int(np.log2(h // grid))
        if grid * 2 ** n_up != h or h != w:
            raise ValueError(f"broadcast decoder needs square images of size grid·2^k, got {obs_shape}")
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


class VAE(nn.Module):
    """encode(obs) → (N, z) posterior means (numpy); decode(z) → observations (numpy)."""

    def __init__(self, obs_shape, cfg: VAEConfig, obs_mean=None, obs_std=None):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.is_image = len(self.obs_shape) == 3
        z = cfg.latent_dim
        if self.is_image:
            self.encoder = make_encoder(self.obs_shape, 2 * z, widths=tuple(cfg.widths), hidden=cfg.hidden)
            if cfg.decoder == "broadcast":
                self.decoder = BroadcastDecoder(self.obs_shape, z)
            elif cfg.decoder == "deconv":
                self.decoder = ConvDecoder(self.obs_shape, z, tuple(cfg.widths), cfg.hidden)
            else:
                raise ValueError(f"decoder must be 'broadcast' or 'deconv', got {cfg.decoder!r}")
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

    def loss(self, x: torch.Tensor, generator: torch.Generator | None = None,
             beta: float | None = None) -> tuple[torch.Tensor, dict]:
        """Negative ELBO per frame (nats) of a prepared batch (KL weighted by beta, default cfg.beta)."""
        mu, logvar = self.posterior(x)
        target = x
        eps = torch.randn(mu.shape, generator=generator, device=mu.device) if generator is not None else torch.randn_like(mu)
        z = mu + (0.5 * logvar).exp() * eps
        out = self.decoder(z)
        if self.is_image and self.cfg.likelihood == "bernoulli":
            rec = F.binary_cross_entropy_with_logits(out, target, reduction="none").flatten(1).sum(1)
        elif self.is_image:  # Gaussian up to its constant
            rec = (torch.sigmoid(out) - target).pow(2).flatten(1).sum(1) / (2 * self.cfg.sigma ** 2)
        else:
            rec = 0.5 * (out - x).pow(2).sum(1)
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
    def reconstruction_error(self, obs, batch_size: int = 512) -> float:
        """Mean squared error per pixel channel in [0, 1] units (images) or per state entry (states),
        reconstructing from the posterior mean."""
        was = self.training
        self.eval()
        tot, n = 0.0, 0
        for i in range(0, len(obs), batch_size):
            x = self.prepare(np.asarray(obs[i:i + batch_size]))
            o = self.decoder(self.posterior(x)[0])
            o = torch.sigmoid(o) if self.is_image else o * self.obs_std + self.obs_mean
            t = x if self.is_image else x * self.obs_std + self.obs_mean
            tot += float((o - t).pow(2).sum())
            n += t.numel()
        self.train(was)
        return tot / max(n, 1)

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
        m = cls(blob["obs_shape"], VAEConfig(**d))
        m.load_state_dict(blob["state_dict"])
        m.info = blob.get("info", {})
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()


def _observations(ds, obs: str):
    from plan2vec.local_metric import dataset_observations
    return dataset_observations(ds, obs)


def _linear_r2(z_train, y_train, z_test, y_test) -> float:
    """R² of a least-squares linear map z → y (how much of the state the latent carries, linearly)."""
    A = np.c_[z_train, np.ones(len(z_train))]
    w, *_ = np.linalg.lstsq(A, y_train, rcond=None)
    pred = np.c_[z_test, np.ones(len(z_test))] @ w
    ss_res = ((pred - y_test) ** 2).sum(0)
    ss_tot = ((y_test - y_test.mean(0)) ** 2).sum(0) + 1e-12
    return float(np.mean(1 - ss_res / ss_tot))


def train_vae(ds, cfg: VAEConfig, out_dir, progress: bool = True) -> VAE:
    """Train on the training split; writes out_dir/vae.pt, out_dir/vae.json, out_dir/figures/vae_recon.png."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    device = pick_device(cfg.device)
    obs = _observations(ds, cfg.obs)
    train_frames, val_frames = ds.frames("train"), ds.frames("val")
    rng = np.random.default_rng(cfg.seed)
    mean = std = None
    if cfg.obs == "state":
        s = np.asarray(obs)[train_frames]
        mean, std = s.mean(0), s.std(0) + 1e-6
    model = VAE(obs.shape[1:], cfg, mean, std).to(device)
    val_sel = np.sort(rng.choice(val_frames, size=min(cfg.val_frames, len(val_frames)), replace=False))
    val_obs = np.asarray(obs[val_sel])
    untrained = model.reconstruction_error(val_obs)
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
    err = model.reconstruction_error(val_obs)
    with torch.no_grad():
        _, parts = model.loss(model.prepare(val_obs[:512]), torch.Generator(device=device).manual_seed(cfg.seed + 1))
    tr_sel = np.sort(rng.choice(train_frames, size=min(4000, len(train_frames)), replace=False))
    z_tr, z_val = model.encode(obs[tr_sel]), model.encode(val_obs)
    r2 = _linear_r2(z_tr, ds.states[tr_sel][:, :2], z_val, ds.states[val_sel][:, :2])
    report = {"val_recon_mse": err, "untrained_val_recon_mse": untrained, "val_rec_nats": parts["rec"],
              "val_kl_nats": parts["kl"], "latent_state_r2_linear": r2,
              "latent_state_r2_definition": "R² of a linear map from z to the first two state entries (position), fit on train, scored on val",
              "recon_mse_definition": "mean squared error per pixel channel in [0, 1] from the posterior mean",
              "train_seconds": round(train_seconds, 1), "loss_history": history, "config": asdict(cfg),
              "data": str(ds.root)}
    model.info = {k: report[k] for k in ("val_recon_mse", "latent_state_r2_linear", "data")}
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
    no_progress: bool = False
    """hide the progress bar"""


def main(args: VAEArgs) -> dict:
    from collect.dataset import open_dataset

    ds = open_dataset(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = VAEConfig(**{k: v for k, v in asdict(args).items() if k in VAEConfig.__dataclass_fields__})
    atomic.write_json(args.out / "vae_config.json", {"config": asdict(cfg), "data": str(args.data), "data_meta": ds.meta})
    train_vae(ds, cfg, args.out, progress=not args.no_progress)
    report = json.loads((args.out / "vae.json").read_text())
    print(f"VAE val reconstruction MSE {report['val_recon_mse']:.5f} (untrained {report['untrained_val_recon_mse']:.4f}), "
          f"KL {report['val_kl_nats']:.1f} nats, position R² from z {report['latent_state_r2_linear']:.3f} "
          f"({report['train_seconds']} s) -> {args.out / 'vae.pt'}")
    return report


if __name__ == "__main__":
    import tyro

    main(tyro.cli(VAEArgs))
