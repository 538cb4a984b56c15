"""The learned servo's inverse model: (current image, target image) → action, from the data set only.

Training pairs are (x_t, x_{t+k}) of one episode with k uniform in 1..k_max (default 2), and the target is
- `sum` (point mass default): clip(a_t + … + a_{t+k−1}) to the action bounds. The point mass is
  strongly damped (time constant 0.06 s < the 0.2 s decision step), so in free space the displacement is
  linear in the summed actions and the clipped sum is the one-step command that covers a k-step
  displacement. Walls break that: pushing into a wall moves nothing along its normal and its friction
  slows the motion along it, and a random walk that reaches a wall spends steps pushing into it. Over
  k up to 4 those pushes enter the summed target of many pairs that end along a wall, and the model
  learns to press into walls when asked to slide along them: the agent crawls or stalls at corners
  (oracle planner + learned servo on the dev episodes: whole OGBench tasks of pointmaze-medium and
  -large lost with k_max = 4, every episode solved with 1 or 2). With k = 1 only, the model never sees
  a target beyond one step, and the learned graph's waypoints (chained to 0.9 of a one-step move, some
  farther) are then followed worse (pointmaze-large dev: plan2vec/greedy and dijkstra lose 16 points
  against k_max = 2). Dev figures: `leaderboard/dev/servo_follow.md` (docs/EVAL.md, "Inverse model");
  the mean action (`mean`) mixes k into the magnitude (an agent that moves at ~half speed);
- `first` (rope default): the action a_t itself — for the rope, the one pick-and-place that turns x_t
  into x_{t+1}.
The network sees both frames and their difference, [x, x', x' − x] (9 channels, average-pooled to
32 px), through the shared CNN trunk (`plan2vec.nets.ConvEncoder`), and a tanh head scaled to the task's action bounds; loss =
MSE in units of the half action range. Only the training split is used for training; the report gives
the validation MSE and the MSE of the best constant (the mean action) for comparison.

CLI: python -m eval.inverse_model --data DIR --out RUN  → RUN/inverse_model.pt + RUN/inverse_model.json
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from plan2vec.nets import ConvEncoder, MLPEncoder, pick_device, seed_torch, to_input
from collect import atomic

FORMAT_VERSION = 1
DEFAULT_K_MAX = 2  # pairs one or two frames apart (see the module doc: why not more, why not fewer)


@dataclass
class InverseModelConfig:
    """Train the learned servo's inverse model on a data set's (frame, later frame) → action pairs."""

    k_max: int | None = None
    """pairs are k = 1..k_max steps apart (default 2 for every task but the rope's pick-and-place model,
    which reads one move per pair: 1; with k up to 4 the point mass's summed target carries the pushes that
    walls absorbed and the servo presses into walls, with 1 it follows far waypoints worse; module doc)"""
    target: Literal["auto", "sum", "mean", "first"] = "auto"
    """regression target: the clipped sum or the mean of the k actions, or the first action (auto: sum
    for the point mass, first for the rope)"""
    obs: Literal["image", "state"] = "image"
    """observations: images (the end-to-end servo) or ground-truth states (a diagnostic)"""
    arch: Literal["auto", "regress", "heatmap"] = "auto"
    """'regress': a CNN with an MLP head regresses the action; 'heatmap': pick and place as heatmaps of
    a fully convolutional net (eval/pick_place_model.py; pick-and-place tasks, images); auto: heatmap
    for the rope, regress otherwise"""
    steps: int | None = None
    """optimiser steps (default 1000 regress — 600 already gave 100% with the oracle planner on
    pointmass-open — and 1500 heatmap; a task's traits may set its own, `inverse_steps`: 4000 on the
    giant maze)"""
    batch: int | None = None
    """pairs per step (default 128 regress, 32 heatmap: a U-Net at 32 px costs ~10x a step of the CNN)"""
    lr: float = 1e-3
    """Adam learning rate (one-cycle schedule)"""
    downsample: int = 2
    """images: average-pool by this factor first (2: 64 → 32 px, ~6x cheaper on CPU; the blob's
    sub-pixel position survives in the pooled intensities)"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """CNN channel widths (4 conv layers, kernel 4, stride 2)"""
    hidden: int = 128
    """hidden width of the CNN's MLP head"""
    val_pairs: int = 2000
    """validation pairs for the reported MSE"""
    seed: int = 0
    """seeds torch and the pair sampler"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads"""


def _pick_place(task: str) -> bool:
    """The task's learned servo predicts one pick-and-place per decision (its traits say 'heatmap')."""
    import sim
    return sim.traits(task).inverse_model == "heatmap"


def default_k_max(task: str) -> int:
    """The task's default pair range: 1 for a pick-and-place model (one move per pair), else DEFAULT_K_MAX."""
    return 1 if _pick_place(task) else DEFAULT_K_MAX


def resolve(cfg: InverseModelConfig, task: str) -> tuple[int, str]:
    rope = _pick_place(task)
    k = cfg.k_max if cfg.k_max is not None else default_k_max(task)
    target = cfg.target if cfg.target != "auto" else ("first" if rope else "sum")
    if k < 1:
        raise ValueError(f"k_max must be at least 1, got {k}")
    return int(k), target


def _task_steps(task: str) -> int | None:
    """The task's own default of optimiser steps (sim traits `inverse_steps`; None: the architecture's)."""
    import sim
    return sim.traits(task).inverse_steps


def resolve_arch(cfg: InverseModelConfig, task: str) -> tuple[str, int, int]:
    """(architecture, steps, batch) with the defaults filled in; errors for combinations that make no sense."""
    rope = _pick_place(task)
    arch = cfg.arch if cfg.arch != "auto" else ("heatmap" if rope and cfg.obs == "image" else "regress")
    if arch == "heatmap":
        k, target = resolve(cfg, task)
        if not rope or cfg.obs != "image" or target != "first" or k != 1:
            raise ValueError(f"arch 'heatmap' predicts one pick-and-place from two images: it needs the rope, "
                             f"obs 'image', target 'first' and k_max 1 (got task {task!r}, obs {cfg.obs!r}, "
                             f"target {target!r}, k_max {k})")
    steps = cfg.steps if cfg.steps is not None else (_task_steps(task) or (1500 if arch == "heatmap" else 1000))
    batch = cfg.batch if cfg.batch is not None else (32 if arch == "heatmap" else 128)
    return arch, int(steps), int(batch)


def read_report(path) -> dict | None:
    """The training report beside an inverse model file (`inverse_model.json`), or None when it is missing
    or unreadable."""
    import json
    try:
        r = json.loads(Path(path).with_suffix(".json").read_text())
    except (OSError, ValueError):
        return None
    return r if isinstance(r, dict) else None


def stale_reason(path, cfg: InverseModelConfig, task: str) -> str | None:
    """Why the inverse model at `path` is not what `cfg` trains today (its pair range, target,
    architecture or optimiser steps differ, read from the report beside it), or None when it is (or has no
    report)."""
    r = read_report(path)
    if r is None:
        return None
    k, target = resolve(cfg, task)
    arch, steps, _ = resolve_arch(cfg, task)
    have = {"k_max": r.get("k_max"), "target": r.get("target"), "arch": r.get("arch", arch),
            "steps": r.get("steps", steps)}
    want = {"k_max": k, "target": target, "arch": arch, "steps": steps}
    diff = [f"{key} {have[key]} (now {want[key]})" for key in want if have[key] != want[key]]
    return ", ".join(diff) or None


class InverseModel(nn.Module):
    """(B, H, W, 3) uint8 current + target images (or (B, S) states) → (B, A) actions within bounds."""

    def __init__(self, obs_shape, action_low, action_high, widths=(16, 32, 32, 32), hidden: int = 128,
                 obs_mean=None, obs_std=None, downsample: int = 1):
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self._widths, self._hidden, self.downsample = [int(w) for w in widths], int(hidden), int(downsample)
        low, high = np.asarray(action_low, np.float32), np.asarray(action_high, np.float32)
        self.register_buffer("a_mid", torch.as_tensor((low + high) / 2))
        self.register_buffer("a_half", torch.as_tensor((high - low) / 2))
        a = len(low)
        if len(self.obs_shape) == 3:
            h, w, c = self.obs_shape
            k = self.downsample
            if k < 1 or h % k or w % k:
                raise ValueError(f"downsample {k} must divide the image size {h}x{w}")
            self.net = ConvEncoder((h // k, w // k, 3 * c), a, widths=tuple(widths), hidden=hidden)
            n = 1
        else:
            self.net = MLPEncoder(3 * self.obs_shape[0], a)
            n = self.obs_shape[0]
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean if obs_mean is not None else np.zeros(n), dtype=torch.float32))
        self.register_buffer("obs_std", torch.as_tensor(obs_std if obs_std is not None else np.ones(n), dtype=torch.float32))
        self.info: dict = {}

    @property
    def device(self):
        return self.a_mid.device

    def _prep(self, x) -> torch.Tensor:
        t = to_input(x, self.device)
        if t.ndim == 4:
            return F.avg_pool2d(t, self.downsample) if self.downsample > 1 else t
        return (t - self.obs_mean) / self.obs_std

    def forward_normalised(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Prepared inputs → actions in [-1, 1] units of the half range."""
        return torch.tanh(self.net(torch.cat([a, b, b - a], 1)))

    def loss(self, current, target, actions: np.ndarray, rng=None) -> torch.Tensor:
        """MSE in units of the half action range."""
        y = torch.as_tensor(np.asarray(actions, np.float32), device=self.device)
        pred = self.forward_normalised(self._prep(current), self._prep(target))
        return (pred - (y - self.a_mid) / self.a_half).pow(2).mean()

    @torch.no_grad()
    def predict(self, current, target) -> np.ndarray:
        """current, target: (B, ...) observations → (B, A) float64 actions within the action bounds."""
        self.eval()
        y = self.forward_normalised(self._prep(current), self._prep(target))
        return (y * self.a_half + self.a_mid).double().cpu().numpy()

    def save(self, path, extra: dict | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = {"format": FORMAT_VERSION, "obs_shape": list(self.obs_shape),
                "action_low": (self.a_mid - self.a_half).cpu().numpy().tolist(),
                "action_high": (self.a_mid + self.a_half).cpu().numpy().tolist(),
                "widths": self._widths, "hidden": self._hidden, "downsample": self.downsample,
                "state_dict": {k: v.cpu() for k, v in self.state_dict().items()}, "info": self.info,
                **(extra or {})}
        atomic.torch_save(blob, path)

    @classmethod
    def load(cls, path, device=None):
        """An inverse model file of either architecture (InverseModel or PickPlaceModel)."""
        try:
            blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        except Exception as e:
            raise ValueError(f"{path}: not a readable inverse model file ({type(e).__name__}: {e})") from None
        if blob.get("arch") == "heatmap":
            from eval.pick_place_model import PickPlaceModel
            return PickPlaceModel.from_blob(blob, device)
        m = cls(blob["obs_shape"], blob["action_low"], blob["action_high"], widths=tuple(blob["widths"]),
                hidden=blob["hidden"], downsample=blob.get("downsample", 1))
        m.load_state_dict(blob["state_dict"])
        m.info = blob.get("info", {})
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()


def _make(obs_shape, low, high, cfg: InverseModelConfig, mean=None, std=None, arch: str = "regress"):
    if arch == "heatmap":
        from eval.pick_place_model import PickPlaceModel
        from sim.rope import VIEW_HALF
        return PickPlaceModel(obs_shape, low, high, VIEW_HALF, res=obs_shape[0] // cfg.downsample)
    return InverseModel(obs_shape, low, high, cfg.widths, cfg.hidden, mean, std, cfg.downsample)


def pick_place_errors(ds, frames: np.ndarray, pred: np.ndarray, true: np.ndarray) -> dict:
    """Pick-and-place diagnostics in metres: median pick and place errors, and the fraction of
    predicted picks within the grasp radius of the rope's centre line in the frame they act on."""
    from sim.rope import RopeParams, polyline_distance
    kp = np.asarray(ds.states)[frames].reshape(len(frames), -1, 2)
    dist = np.array([polyline_distance(p, line) for p, line in zip(pred[:, :2], kp)])
    return {"val_pick_error_median_m": float(np.median(np.linalg.norm(pred[:, :2] - true[:, :2], axis=1))),
            "val_place_error_median_m": float(np.median(np.linalg.norm(pred[:, 2:] - true[:, 2:], axis=1))),
            "val_pick_on_rope": float(np.mean(dist <= RopeParams().grasp_radius))}


class PairSampler:
    """(t, t + k) pairs inside episodes restricted to `frames`' episodes, with their targets."""

    def __init__(self, ds, split: str, k_max: int, target: str, seed: int, low=None, high=None):
        eps = ds.episodes[ds.episodes[:, 4] == (1 if split == "val" else 0)]
        eps = eps[eps[:, 2] > 1]
        if not len(eps):
            raise ValueError(f"{ds.root}: no {split} episodes with at least 2 frames")
        self.first, self.length = eps[:, 1], eps[:, 2]
        self.actions = np.asarray(ds.actions, dtype=np.float64)
        self.k_max, self.target = k_max, target
        self.low = np.nanmin(self.actions, 0) if low is None else np.asarray(low)
        self.high = np.nanmax(self.actions, 0) if high is None else np.asarray(high)
        self.rng = np.random.default_rng(seed)
        # cumulative actions for O(1) mean-over-window targets (NaN at episode ends never enters a window)
        a = np.nan_to_num(self.actions)
        self.cum = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(a, 0)])

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = self.rng.integers(len(self.first), size=n)
        L = self.length[e]
        k = np.minimum(self.rng.integers(1, self.k_max + 1, size=n), L - 1)
        t = (self.rng.random(n) * (L - k)).astype(np.int64)
        i = self.first[e] + t
        j = i + k
        if self.target == "sum":
            y = np.clip(self.cum[j] - self.cum[i], self.low, self.high)
        elif self.target == "mean":
            y = (self.cum[j] - self.cum[i]) / k[:, None]
        else:
            y = self.actions[i]
        return i, j, y


def _obs_array(ds, obs: str):
    return ds.images if obs == "image" else ds.states


def validation_pairs(ds, k_max: int, target: str, seed: int, n: int, low, high):
    """The validation pairs a training report scores: `n` pairs of ds's validation split drawn with `seed`
    (the training's seed + 1); (i, j, y)."""
    return PairSampler(ds, "val", k_max, target, seed, low, high).sample(n)


def predict_pairs(model, X, i: np.ndarray, j: np.ndarray, chunk: int = 256) -> np.ndarray:
    """model.predict over the pairs (X[i], X[j]) in chunks of `chunk` pairs: (len(i), A)."""
    return np.concatenate([model.predict(np.asarray(X[i[s:s + chunk]]), np.asarray(X[j[s:s + chunk]]))
                           for s in range(0, len(i), chunk)])


def train_inverse_model(ds, cfg: InverseModelConfig, out_path, progress: bool = True) -> InverseModel:
    """Train on ds's training split; writes out_path (.pt) and its .json report; returns the model."""
    from tqdm import tqdm

    out_path = Path(out_path)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    seed_torch(cfg.seed)
    import sim
    env = sim.make(ds.task)
    low, high = np.asarray(env.action_low), np.asarray(env.action_high)
    env.close()
    k_max, target = resolve(cfg, ds.task)
    arch, steps, batch = resolve_arch(cfg, ds.task)
    device = pick_device(cfg.device)
    X = _obs_array(ds, cfg.obs)
    mean = std = None
    if cfg.obs == "state":
        s = np.asarray(ds.states)[ds.frames("train")]
        mean, std = s.mean(0), s.std(0) + 1e-6
    model = _make(X.shape[1:], low, high, cfg, mean, std, arch).to(device)
    half, mid = (high - low) / 2, (high + low) / 2
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(1, steps), pct_start=0.1)
    train = PairSampler(ds, "train", k_max, target, cfg.seed, low, high)
    aug_rng = np.random.default_rng(cfg.seed + 2)
    t0 = time.time()
    bar = tqdm(range(steps), desc=f"inverse model ({arch})", disable=not progress, dynamic_ncols=True)
    model.train()
    losses = []
    for _ in bar:
        i, j, y = train.sample(batch)
        loss = model.loss(np.asarray(X[i]), np.asarray(X[j]), y, aug_rng)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if len(losses) % 50 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
    model.eval()
    i, j, y = validation_pairs(ds, k_max, target, cfg.seed + 1, cfg.val_pairs, low, high)
    pred = predict_pairs(model, X, i, j)
    yn, pn = (y - mid) / half, (pred - mid) / half
    ytrain = train.sample(5000)[2]
    const = (ytrain.mean(0) - mid) / half
    cos = (pn * yn).sum(1) / np.maximum(np.linalg.norm(pn, axis=1) * np.linalg.norm(yn, axis=1), 1e-9)
    report = {"format": FORMAT_VERSION, "task": ds.task, "data": str(ds.root), "n_frames": len(ds),
              "config": asdict(cfg), "arch": arch, "steps": steps, "batch": batch, "k_max": k_max, "target": target,
              "val_mse": float(((pn - yn) ** 2).mean()), "val_mse_constant": float(((const - yn) ** 2).mean()),
              "val_cosine_median": float(np.median(cos)), "train_loss_last": float(np.mean(losses[-100:])),
              "train_seconds": round(time.time() - t0, 1)}
    if _pick_place(ds.task) and target == "first" and cfg.obs == "image":  # every heatmap model too
        report.update(pick_place_errors(ds, i, pred, y))
    model.info = report
    model.save(out_path, extra={"config": asdict(cfg), "k_max": k_max, "target": target, "obs": cfg.obs,
                                "arch": arch})
    from eval.common import atomic_write_json
    atomic_write_json(out_path.with_suffix(".json"), report)
    return model


@dataclass(kw_only=True)
class InverseModelArgs(InverseModelConfig):
    """Train the inverse model of the learned servo; writes OUT/inverse_model.pt and OUT/inverse_model.json."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """run folder (the model goes to OUT/inverse_model.pt)"""
    no_progress: bool = False
    """hide the progress bar"""


def main(argv=None) -> dict:
    import tyro

    from collect.dataset import open_dataset

    args = tyro.cli(InverseModelArgs, args=argv)
    ds = open_dataset(args.data)
    cfg = InverseModelConfig(**{k: v for k, v in asdict(args).items() if k in InverseModelConfig.__dataclass_fields__})
    model = train_inverse_model(ds, cfg, Path(args.out) / "inverse_model.pt", progress=not args.no_progress)
    r = model.info
    print(f"inverse model: val MSE {r['val_mse']:.4f} (constant {r['val_mse_constant']:.4f}), median cosine "
          f"{r['val_cosine_median']:.3f}, {r['train_seconds']} s -> {Path(args.out) / 'inverse_model.pt'}")
    return r


if __name__ == "__main__":
    from collect.dataset import DatasetError
    try:
        main()
    except (ValueError, FileNotFoundError, DatasetError) as e:  # bad input: one line that names it
        raise SystemExit(f"error: {e}")
