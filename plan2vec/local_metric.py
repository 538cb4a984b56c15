"""The local metric f(x, x') ≥ 0 of Plan2Vec (Algorithm 1), learned from temporal context only.

Factored as f(x, x') = h(e(x), e(x')): a per-frame encoder e (`nets.make_encoder`: CNN for images, MLP
for state vectors) and a cheap symmetric head h, so graph candidates come from a nearest-neighbour
search over e(·) and only those candidates are re-scored by h (see plan2vec/graph.py).

Label convention (the only place it is defined; the public code's 0 / 1 / 2 with smooth-L1):
    SAME      = 0  the same frame
    NEIGHBOUR = 1  same episode, 1 ≤ |Δt| ≤ k_pos steps apart
    FAR       = 2  another episode, or the same episode ≥ far_gap steps apart
    pairs of one episode with k_pos < |Δt| < far_gap carry no label (ignored).
SAME and NEIGHBOUR pairs regress f to the label; FAR pairs are a hinge: only f < FAR is penalised,
so far pairs may spread out instead of being squeezed onto one sphere. Training reads episode ids and
step indices only — never states (states are used for the validation figures alone).

`neighbour_threshold` is calibrated after training: the `threshold_quantile` quantile of f over
consecutive (Δt = 1) validation pairs, i.e. "as close as most one-step pairs".

CLI: python -m plan2vec.local_metric --data DIR --out RUN [--obs image|state] [--steps N] [--seed S]
writes RUN/local_metric.pt, RUN/local_metric.json (config, val ROC-AUC, threshold) and
RUN/figures/local_metric.png.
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

SAME, NEIGHBOUR, FAR = 0.0, 1.0, 2.0
FORMAT_VERSION = 1


@dataclass
class LocalMetricConfig:
    """Train the local metric f(x, x') = h(e(x), e(x')) from temporal context only (Algorithm 1)."""

    obs: Literal["image", "state"] = "image"
    """observations: 'image' (64x64 RGB frames, CNN) or 'state' (ground-truth state vectors, MLP)"""
    embed_dim: int = 32
    """dimension D of the per-frame embedding e(x) that the neighbour search runs over"""
    head: Literal["distance", "mlp"] = "distance"
    """h: 'distance' = learned scale × ‖ea − eb‖ (a true metric); 'mlp' = softplus(MLP(|ea−eb|, ea·eb, ‖ea−eb‖))"""
    widths: tuple[int, ...] = (16, 32, 32, 32)
    """CNN channel widths (4 conv layers, kernel 4, stride 2); narrower than nets' default for 2-core CPUs"""
    hidden: int = 128
    """hidden width of the encoder's MLP part"""
    k_pos: int = 1
    """positives: frames of one episode at most this many steps apart (label NEIGHBOUR = 1)"""
    far_gap: int = 20
    """frames of one episode at least this many steps apart count as negatives (label FAR = 2)"""
    steps: int = 1500
    """optimiser steps"""
    batch: int = 64
    """anchors per step (each has one positive; 2×batch frames are encoded and all their pairs scored)"""
    lr: float = 1e-3
    """Adam learning rate"""
    mlp_aux: float = 1.0
    """head 'mlp' only: weight of the same loss on the plain embedding distance, keeping e searchable"""
    threshold_quantile: float = 0.9
    """neighbour_threshold = this quantile of f over consecutive validation pairs"""
    val_pairs: int = 5000
    """positive and negative validation pairs each, for ROC-AUC and the figures"""
    seed: int = 0
    """seeds torch, numpy and the pair sampler"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads (the reference machine has 2 cores)"""


# ---------------------------------------------------------------------------------------------
# labels and sampling
def pair_labels(ep_a, t_a, ep_b, t_b, k_pos: int, far_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Labels of frame pairs from their episode ids and step indices (broadcasts).

    Returns (label float32, mask bool): label ∈ {SAME, NEIGHBOUR, FAR}; mask False where unlabelled."""
    same_ep = np.asarray(ep_a) == np.asarray(ep_b)
    dt = np.abs(np.asarray(t_a) - np.asarray(t_b))
    label = np.full(np.broadcast(same_ep, dt).shape, FAR, dtype=np.float32)
    label[same_ep & (dt == 0)] = SAME
    label[same_ep & (dt >= 1) & (dt <= k_pos)] = NEIGHBOUR
    mask = ~same_ep | (dt <= k_pos) | (dt >= far_gap)
    return label, mask


def metric_loss(f: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 regression to SAME/NEIGHBOUR labels, hinge at FAR for far pairs; the two parts averaged
    separately so the rare positives weigh as much as the many in-batch negatives."""
    far = label >= FAR
    loss_pos = F.smooth_l1_loss(f[~far], label[~far]) if (~far).any() else f.sum() * 0
    loss_neg = F.smooth_l1_loss(F.relu(FAR - f[far]), torch.zeros_like(f[far])) if far.any() else f.sum() * 0
    return loss_pos + loss_neg


class PairSampler:
    """Draws training frames: `batch // 2` episodes × 2 anchors each (so far same-episode pairs occur),
    and one positive per anchor 1..k_pos steps away in the same episode. Seeded; reads no states."""

    def __init__(self, episode_id: np.ndarray, step_index: np.ndarray, frames: np.ndarray, k_pos: int,
                 seed: int):
        self.frames = np.asarray(frames)
        self.ep = np.asarray(episode_id)
        self.t = np.asarray(step_index)
        self.k_pos = k_pos
        eps, inv = np.unique(self.ep[self.frames], return_inverse=True)
        order = np.argsort(inv, kind="stable")
        self.ep_frames = np.split(self.frames[order], np.cumsum(np.bincount(inv))[:-1])
        first = np.array([f.min() for f in self.ep_frames])
        length = np.array([len(f) for f in self.ep_frames])
        self.first, self.length = first, length
        self.rng = np.random.default_rng(seed)

    def sample(self, batch: int) -> np.ndarray:
        """(2·batch,) global frame indices: anchors then their positives (same order)."""
        n_ep = max(1, batch // 2)
        e = self.rng.integers(len(self.ep_frames), size=n_ep)
        e = np.resize(e, batch)
        L = self.length[e]
        t = (self.rng.random(batch) * L).astype(np.int64)
        d = self.rng.integers(1, self.k_pos + 1, size=batch) * self.rng.choice([-1, 1], size=batch)
        tp = t + d
        tp = np.where((tp < 0) | (tp >= L), t - d, tp)  # flip direction at the episode's ends
        tp = np.clip(tp, 0, L - 1)
        return np.concatenate([self.first[e] + t, self.first[e] + tp])


def dataset_observations(ds, obs: str):
    """The observation array of a data set: ds.images (uint8, memory-mapped) or ds.states (float32)."""
    if obs == "image":
        return ds.images
    if obs == "state":
        return ds.states
    raise ValueError(f"obs must be 'image' or 'state', got {obs!r}")


def _take(obs, idx: np.ndarray) -> np.ndarray:
    return np.asarray(obs[np.asarray(idx)])


# ---------------------------------------------------------------------------------------------
# the model
class LocalMetric(nn.Module):
    """f(x, x') = h(e(x), e(x')) ≥ 0; small = close. `neighbour_threshold`: f below it is "neighbour"."""

    def __init__(self, obs_shape, cfg: LocalMetricConfig, obs_mean=None, obs_std=None):
        super().__init__()
        self.cfg = cfg
        self.obs_shape = tuple(int(s) for s in obs_shape)
        kw = {"widths": tuple(cfg.widths), "hidden": cfg.hidden} if len(self.obs_shape) == 3 else {}
        self.encoder = make_encoder(self.obs_shape, cfg.embed_dim, **kw)
        self.log_scale = nn.Parameter(torch.zeros(()))
        if cfg.head == "mlp":
            d = cfg.embed_dim
            self.mlp = nn.Sequential(nn.Linear(2 * d + 1, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(),
                                     nn.Linear(64, 1))
        elif cfg.head != "distance":
            raise ValueError(f"head must be 'distance' or 'mlp', got {cfg.head!r}")
        # state vectors are standardised with training statistics; images go through to_input's /255
        n = self.obs_shape[0] if len(self.obs_shape) == 1 else 1
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean if obs_mean is not None else np.zeros(n), dtype=torch.float32))
        self.register_buffer("obs_std", torch.as_tensor(obs_std if obs_std is not None else np.ones(n), dtype=torch.float32))
        self.neighbour_threshold: float = float("nan")
        self.info: dict = {}

    @property
    def device(self) -> torch.device:
        return self.log_scale.device

    @property
    def obs_kind(self) -> str:
        return "image" if len(self.obs_shape) == 3 else "state"

    # -- torch side ------------------------------------------------------------------------
    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Prepared input (see `prepare`) → (B, D)."""
        return self.encoder(x)

    def prepare(self, obs) -> torch.Tensor:
        x = to_input(obs, self.device)
        if x.ndim == 2:
            x = (x - self.obs_mean) / self.obs_std
        return x

    def distance(self, ea: torch.Tensor, eb: torch.Tensor) -> torch.Tensor:
        """Scaled embedding distance (the quantity the neighbour search orders by)."""
        return self.log_scale.exp() * (ea - eb).pow(2).sum(-1).add(1e-12).sqrt()

    def head(self, ea: torch.Tensor, eb: torch.Tensor) -> torch.Tensor:
        """h: row-paired (..., D), (..., D) → (...) ≥ 0; symmetric in its arguments."""
        d = self.distance(ea, eb)
        if self.cfg.head == "distance":
            return d
        feats = torch.cat([(ea - eb).abs(), ea * eb, d[..., None]], -1)
        return F.softplus(self.mlp(feats).squeeze(-1))

    # -- numpy API (the contract) ------------------------------------------------------------
    @torch.no_grad()
    def encode(self, obs, batch_size: int = 512, progress: bool = False, desc: str = "encode") -> np.ndarray:
        """(N, H, W, 3) uint8 images or (N, S) states (any array-like indexable by slices) → (N, D) float32."""
        from tqdm import tqdm
        was = self.training
        self.eval()
        n = len(obs)
        out = np.empty((n, self.cfg.embed_dim), dtype=np.float32)
        for i in tqdm(range(0, n, batch_size), desc=desc, disable=not progress or n <= 20 * batch_size,
                      dynamic_ncols=True, unit_scale=batch_size, unit="frame"):
            chunk = np.asarray(obs[i:i + batch_size])
            out[i:i + len(chunk)] = self.embed(self.prepare(chunk)).float().cpu().numpy()
        self.train(was)
        return out

    @torch.no_grad()
    def score(self, ea, eb, batch_size: int = 65536) -> np.ndarray:
        """f of row-paired embeddings: (M, D), (M, D) → (M,) float32 (small = close)."""
        ea, eb = np.asarray(ea, dtype=np.float32), np.asarray(eb, dtype=np.float32)
        if ea.shape != eb.shape:
            raise ValueError(f"score needs row-paired embeddings of one shape, got {ea.shape} and {eb.shape}")
        out = np.empty(len(ea), dtype=np.float32)
        for i in range(0, len(ea), batch_size):
            a = torch.from_numpy(ea[i:i + batch_size]).to(self.device)
            b = torch.from_numpy(eb[i:i + batch_size]).to(self.device)
            out[i:i + len(a)] = self.head(a, b).cpu().numpy()
        return out

    @property
    def search_scale(self) -> float:
        """f_distance = search_scale × ‖ea − eb‖ (converts embedding distances to the distance head's f)."""
        return float(self.log_scale.detach().exp())

    def save(self, path) -> None:
        """Atomic: a temporary file in the same folder, then os.replace."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = {"format": FORMAT_VERSION, "config": asdict(self.cfg), "obs_shape": list(self.obs_shape),
                "state_dict": {k: v.cpu() for k, v in self.state_dict().items()},
                "neighbour_threshold": self.neighbour_threshold, "info": self.info}
        atomic.torch_save(blob, path)

    @classmethod
    def load(cls, path, device=None) -> "LocalMetric":
        blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        cfg_d = dict(blob["config"])
        cfg_d["widths"] = tuple(cfg_d["widths"])
        cfg = LocalMetricConfig(**cfg_d)
        m = cls(blob["obs_shape"], cfg)
        m.load_state_dict(blob["state_dict"])
        m.neighbour_threshold = float(blob["neighbour_threshold"])
        m.info = blob.get("info", {})
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()


# ---------------------------------------------------------------------------------------------
# training and validation
def _seed_all(seed: int) -> None:
    np.random.seed(seed)
    seed_torch(seed)


def train_local_metric(ds, cfg: LocalMetricConfig, out_dir, progress: bool = True) -> LocalMetric:
    """Train on ds's training split, calibrate the threshold and validate on its val split.

    Writes out_dir/local_metric.pt, out_dir/local_metric.json and out_dir/figures/local_metric.png."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    _seed_all(cfg.seed)
    device = pick_device(cfg.device)
    obs = dataset_observations(ds, cfg.obs)
    train_frames, val_frames = ds.frames("train"), ds.frames("val")
    n_val_eps = len(np.unique(ds.episode_id[val_frames]))
    if n_val_eps < 2:
        raise ValueError(f"{ds.root}: {n_val_eps} validation episode(s) (episode i is validation when "
                         "i % 10 == 9); validating 'other episode' negatives needs at least 2: collect at "
                         "least 20 episodes")
    mean = std = None
    if cfg.obs == "state":
        s = np.asarray(obs)[train_frames]
        mean, std = s.mean(0), s.std(0) + 1e-6
    model = LocalMetric(obs.shape[1:], cfg, mean, std).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(cfg.steps, 1), pct_start=0.1)
    sampler = PairSampler(ds.episode_id, ds.step_index, train_frames, cfg.k_pos, cfg.seed)
    ep, ts = ds.episode_id, ds.step_index
    history, t0 = [], time.time()
    bar = tqdm(range(cfg.steps), desc="local metric", disable=not progress, dynamic_ncols=True)
    model.train()
    for step in bar:
        idx = sampler.sample(cfg.batch)
        x = model.prepare(_take(obs, idx))
        e = model.embed(x)
        label, mask = pair_labels(ep[idx][:, None], ts[idx][:, None], ep[idx][None], ts[idx][None],
                                  cfg.k_pos, cfg.far_gap)
        iu = np.triu_indices(len(idx), k=0 if cfg.head == "mlp" else 1)  # SAME pairs matter for the MLP only
        keep = mask[iu]
        ia, ib = torch.as_tensor(iu[0][keep], device=device), torch.as_tensor(iu[1][keep], device=device)
        y = torch.as_tensor(label[iu][keep], device=device)
        loss = metric_loss(model.head(e[ia], e[ib]), y)
        if cfg.head == "mlp" and cfg.mlp_aux > 0:
            loss = loss + cfg.mlp_aux * metric_loss(model.distance(e[ia], e[ib]), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            history.append([step, float(loss.detach())])
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
    train_seconds = time.time() - t0
    model.eval()
    report = validate_local_metric(model, ds, cfg, out_dir / "figures" / "local_metric.png")
    report.update({"train_seconds": round(train_seconds, 1), "loss_history": history,
                   "config": asdict(cfg), "data": str(ds.root), "n_train_frames": int(len(train_frames)),
                   "label_convention": {"same": SAME, "neighbour": NEIGHBOUR, "far": FAR,
                                        "neighbour_means": f"same episode, 1 <= |dt| <= {cfg.k_pos}",
                                        "far_means": f"other episode or same episode |dt| >= {cfg.far_gap}"}})
    model.neighbour_threshold = report["neighbour_threshold"]
    model.info = {k: report[k] for k in ("val_auc", "neighbour_threshold", "data")}
    model.save(out_dir / "local_metric.pt")
    _write_json(out_dir / "local_metric.json", report)
    return model


def _write_json(path: Path, obj) -> None:
    atomic.write_json(path, obj)


def _ground_truth_distance(ds):
    """state_distance of the data set's task (validation only); Euclidean on states if unavailable."""
    try:
        import sim
        env = sim.make(ds.task)
        fn = env.state_distance
        return fn
    except Exception:  # a task whose simulator is not installed: fall back to the raw state vector
        return lambda a, b: np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)


def validation_pairs(ds, frames: np.ndarray, k_pos: int, n: int, seed: int):
    """Positive pairs (same episode, 1..k_pos apart) and negative pairs (other episodes) from `frames`.
    Returns (pos (n, 2), neg (n, 2)) global frame indices; deterministic in seed."""
    rng = np.random.default_rng(seed + 7919)
    sampler = PairSampler(ds.episode_id, ds.step_index, frames, k_pos, seed + 104729)
    pos = sampler.sample(n).reshape(2, n).T
    a, b = rng.choice(frames, size=(2, 3 * n))
    a, b = a[ds.episode_id[a] != ds.episode_id[b]][:n], b[ds.episode_id[a] != ds.episode_id[b]][:n]
    return pos, np.stack([a, b], 1)


def validate_local_metric(model: LocalMetric, ds, cfg: LocalMetricConfig, figure_path=None) -> dict:
    """Val ROC-AUC ("1..k_pos steps apart, same episode" vs "other episode"), the calibrated threshold,
    and f against the ground-truth state distance (short and full range), drawn to figure_path."""
    from sklearn.metrics import roc_auc_score, roc_curve

    obs = dataset_observations(ds, cfg.obs)
    val = ds.frames("val")
    pos, neg = validation_pairs(ds, val, cfg.k_pos, cfg.val_pairs, cfg.seed)
    uniq, inv = np.unique(np.concatenate([pos.ravel(), neg.ravel()]), return_inverse=True)
    emb = model.encode(_take(obs, uniq))
    inv = inv.reshape(-1, 2)
    f = model.score(emb[inv[:, 0]], emb[inv[:, 1]])
    f_pos, f_neg = f[:len(pos)], f[len(pos):]
    y = np.r_[np.ones(len(f_pos)), np.zeros(len(f_neg))]
    auc = float(roc_auc_score(y, -f))
    # threshold from consecutive validation pairs (Δt = 1)
    cons = PairSampler(ds.episode_id, ds.step_index, val, 1, cfg.seed + 31).sample(cfg.val_pairs).reshape(2, -1).T
    u2, i2 = np.unique(cons.ravel(), return_inverse=True)
    e2 = model.encode(_take(obs, u2))
    i2 = i2.reshape(-1, 2)
    f_cons = model.score(e2[i2[:, 0]], e2[i2[:, 1]])
    threshold = float(np.quantile(f_cons, cfg.threshold_quantile))

    # f against the ground-truth distance (validation only): full range = random val pairs,
    # short range = pairs of one episode up to 10 steps apart
    gt = _ground_truth_distance(ds)
    rng = np.random.default_rng(cfg.seed + 17)
    full = rng.choice(val, size=(cfg.val_pairs, 2))
    short = PairSampler(ds.episode_id, ds.step_index, val, 10, cfg.seed + 53).sample(cfg.val_pairs).reshape(2, -1).T
    pairs = np.concatenate([full, short])
    u3, i3 = np.unique(pairs.ravel(), return_inverse=True)
    e3 = model.encode(_take(obs, u3))
    i3 = i3.reshape(-1, 2)
    f3 = model.score(e3[i3[:, 0]], e3[i3[:, 1]])
    d3 = np.asarray(gt(ds.states[pairs[:, 0]], ds.states[pairs[:, 1]]), dtype=np.float64)
    d_pos = np.asarray(gt(ds.states[pos[:, 0]], ds.states[pos[:, 1]]))
    d_neg = np.asarray(gt(ds.states[neg[:, 0]], ds.states[neg[:, 1]]))
    d_cons = np.asarray(gt(ds.states[cons[:, 0]], ds.states[cons[:, 1]]))
    # a ground-truth view of the same question: truly close (≤ median one-step length) vs truly far
    # (> 4 × that) pairs among all the pairs drawn here
    r = float(np.median(d_cons))
    d_all, f_all = np.r_[d3, d_pos, d_neg], np.r_[f3, f_pos, f_neg]
    close, far = d_all <= r, d_all > 4 * r
    auc_gt = float(roc_auc_score(np.r_[np.ones(close.sum()), np.zeros(far.sum())], -np.r_[f_all[close], f_all[far]])) \
        if close.any() and far.any() else float("nan")
    spearman = _spearman(d3[: len(full)], f3[: len(full)])
    report = {
        "val_auc": auc, "val_auc_definition": f"same episode 1..{cfg.k_pos} steps apart vs other episode, score -f",
        "val_auc_ground_truth": auc_gt,
        "val_auc_ground_truth_definition": f"state distance <= {r:.4f} (median one-step) vs > {4 * r:.4f}",
        "neighbour_threshold": threshold,
        "threshold_definition": f"quantile {cfg.threshold_quantile} of f over consecutive val pairs",
        "f_positive_mean": float(f_pos.mean()), "f_negative_mean": float(f_neg.mean()),
        "f_consecutive_quantiles": {str(q): float(np.quantile(f_cons, q)) for q in (0.1, 0.5, 0.9, 0.99)},
        "spearman_full_range": spearman,
        "spearman_short_range": _spearman(d3[len(full):], f3[len(full):]),
        "ground_truth_of_f_below_threshold": {  # state distance of val pairs that f calls neighbours
            str(q): float(np.quantile(d_all[f_all < threshold], q)) if (f_all < threshold).any() else None
            for q in (0.5, 0.9, 0.99)},
        "n_val_pairs": int(cfg.val_pairs),
    }
    if figure_path is not None:
        _plot_validation(figure_path, d3, f3, len(full), d_pos, f_pos, d_neg, f_neg, y, f, threshold, auc,
                         roc_curve)
    return report


def _spearman(a, b) -> float:
    from scipy.stats import spearmanr
    return float(spearmanr(a, b).statistic) if len(a) > 2 else float("nan")


def _binned(d, f, bins):
    idx = np.digitize(d, bins) - 1
    mid, med, lo, hi = [], [], [], []
    for k in range(len(bins) - 1):
        s = f[idx == k]
        if len(s) >= 5:
            mid.append((bins[k] + bins[k + 1]) / 2)
            med.append(np.median(s)); lo.append(np.quantile(s, 0.1)); hi.append(np.quantile(s, 0.9))
    return np.array(mid), np.array(med), np.array(lo), np.array(hi)


def _plot_validation(path, d3, f3, n_full, d_pos, f_pos, d_neg, f_neg, y, f, threshold, auc, roc_curve):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    d_s = np.r_[d3[n_full:], d_pos, d3[:n_full]]
    f_s = np.r_[f3[n_full:], f_pos, f3[:n_full]]
    sel = d_s < 0.12
    ax[0].scatter(d_s[sel], f_s[sel], s=2, alpha=0.3, color="tab:blue")
    m, med, lo, hi = _binned(d_s[sel], f_s[sel], np.linspace(0, 0.12, 25))
    ax[0].plot(m, med, color="k"); ax[0].fill_between(m, lo, hi, color="k", alpha=0.15)
    ax[0].axhline(threshold, color="tab:red", ls="--", label=f"threshold {threshold:.2f}")
    ax[0].set(xlabel="ground-truth state distance (m)", ylabel="local metric f", title="short range")
    ax[0].legend(loc="lower right", fontsize=8)
    ax[1].scatter(d3[:n_full], f3[:n_full], s=2, alpha=0.3, color="tab:blue")
    m, med, lo, hi = _binned(d3[:n_full], f3[:n_full], np.linspace(0, d3[:n_full].max() + 1e-9, 30))
    ax[1].plot(m, med, color="k", label="median, 10-90%"); ax[1].fill_between(m, lo, hi, color="k", alpha=0.15)
    ax[1].axhline(threshold, color="tab:red", ls="--")
    ax[1].set(xlabel="ground-truth state distance (m)", title="full range (random val pairs)")
    ax[1].legend(loc="lower right", fontsize=8)
    fpr, tpr, _ = roc_curve(y, -f)
    ax[2].plot(fpr, tpr); ax[2].plot([0, 1], [0, 1], color="gray", ls=":")
    ax[2].set(xlabel="false positive rate", ylabel="true positive rate", title=f"val ROC, AUC {auc:.3f}")
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=90)


# ---------------------------------------------------------------------------------------------
# CLI
@dataclass(kw_only=True)
class LocalMetricArgs(LocalMetricConfig):
    """Train the local metric of Plan2Vec on a data set; writes OUT/local_metric.{pt,json}, OUT/figures/."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """run folder to write into"""
    no_progress: bool = False
    """hide the progress bar"""


def config_of(args: LocalMetricArgs) -> LocalMetricConfig:
    d = {k: v for k, v in asdict(args).items() if k in LocalMetricConfig.__dataclass_fields__}
    return LocalMetricConfig(**d)


def main(args: LocalMetricArgs) -> dict:
    from collect.dataset import open_dataset

    ds = open_dataset(args.data)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = config_of(args)
    _write_json(args.out / "local_metric_config.json",
                {"config": asdict(cfg), "data": str(args.data), "data_meta": ds.meta})
    train_local_metric(ds, cfg, args.out, progress=not args.no_progress)
    report = json.loads((args.out / "local_metric.json").read_text())
    print(f"val ROC-AUC {report['val_auc']:.4f}  threshold {report['neighbour_threshold']:.3f}  "
          f"({report['train_seconds']} s) -> {args.out / 'local_metric.pt'}")
    return report


if __name__ == "__main__":
    import tyro

    main(tyro.cli(LocalMetricArgs))
