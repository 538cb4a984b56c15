"""The rope's inverse model: (current image, target image) → the pick-and-place between them, as two
heatmaps over the image.

Why not regress the four numbers: a pick counts only within 2 cm of the rope (`RopeParams.grasp_radius`,
2.5 px at 64 px), and a CNN whose MLP head regresses absolute table coordinates from 4.5k pairs lands
its picks 5 cm from the true pick (median) and off the rope in 40 % of validation pairs. Where to pick
and where to place are *places in the image* (where rope vanished between the frames, where it
appeared), so this model is fully convolutional: a small U-Net on [x, x', x' − x] (average-pooled to
`res` px) outputs one logit map for the pick and one for the place; the loss is the cross-entropy
against a Gaussian (σ = `sigma` cells) centred at the true point; the prediction is the
probability-weighted mean of the cells in a 5 × 5 window around the most likely cell (sub-cell
precision, robust to a second mode elsewhere). Training augments with the 8 symmetries of the square
(rotations by 90° and reflections, applied to both images and both points): the camera is orthographic
and centred, the table plain, so they map a valid pair to a valid pair (only the light direction
breaks the symmetry, slightly). Measured on rope-n5000-s0 (docs/EVAL.md): pick error 2.0 cm median,
place 1.8 cm, 100 % of picks on the rope, against 5.2 / 4.4 cm and 59 % for the regressing CNN.

Table ↔ pixel mapping: `sim.rope.table_to_pixel` / `pixel_to_table` with the `view_half` stored in
the model file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from collect import atomic
from plan2vec.nets import pick_device, to_input
from sim.rope import pixel_to_table, table_to_pixel

ARCH = "heatmap"
WINDOW = 2  # decode: cells on each side of the most likely cell that enter the weighted mean


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.GroupNorm(8, cout), nn.ReLU(inplace=True))


class _UNet(nn.Module):
    """9 channels at res px → 2 logit maps at res px; 3 downsamplings (res/8 px of context per cell at
    the bottom, i.e. the whole image at res = 32) and skip connections back up."""

    def __init__(self, cin: int = 9, width: int = 32, cout: int = 2):
        super().__init__()
        w, w2 = width, 2 * width
        self.e1 = nn.Sequential(_block(cin, w), _block(w, w))
        self.e2 = nn.Sequential(_block(w, w2, 2), _block(w2, w2))
        self.e3 = nn.Sequential(_block(w2, w2, 2), _block(w2, w2))
        self.e4 = nn.Sequential(_block(w2, w2, 2), _block(w2, w2))
        self.d3, self.d2, self.d1 = _block(2 * w2, w2), _block(2 * w2, w2), _block(w2 + w, w)
        self.out = nn.Conv2d(w, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h1 = self.e1(x)
        h2 = self.e2(h1)
        h3 = self.e3(h2)
        u = self.e4(h3)
        u = self.d3(torch.cat([F.interpolate(u, size=h3.shape[-2:]), h3], 1))
        u = self.d2(torch.cat([F.interpolate(u, size=h2.shape[-2:]), h2], 1))
        u = self.d1(torch.cat([F.interpolate(u, size=h1.shape[-2:]), h1], 1))
        return self.out(u)


CANDIDATE_GAP = 1.0
"""cells (1.6 cm at 32 px over the 0.5 m view; the grasp radius is 2 cm) by which a candidate pick's cell
centre must clear every pick tried before it"""


def pick_candidate(p: np.ndarray, first: np.ndarray, k: int, res: int) -> np.ndarray:
    """The k-th candidate pick (k >= 1) of a pick map: its cells in order of probability, each taken when its
    centre is more than CANDIDATE_GAP cells from the plain decode `first` and from every candidate taken
    before it. p: (res·res,) probabilities; first: (row, col). Returns (row, col); the last candidate
    found when the map has fewer than k."""
    tried = [np.asarray(first, np.float64)]
    for idx in np.argsort(-p, kind="stable"):
        c = np.array([idx // res + 0.5, idx % res + 0.5])
        if min(float(np.hypot(*(c - t))) for t in tried) > CANDIDATE_GAP:
            tried.append(c)
            if len(tried) == k + 1:
                break
    return tried[-1]


def d4_images(x: torch.Tensor, k: int, flip: bool) -> torch.Tensor:
    """One of the 8 symmetries of the square on images (B, C, R, R): a left-right flip if `flip`, then k
    counter-clockwise quarter turns (`torch.rot90(·, 1, (-2, -1))`); `d4_maps_back` undoes it."""
    if flip:
        x = x.flip(-1)
    return torch.rot90(x, k % 4, (-2, -1)) if k % 4 else x


def d4_transform(a: torch.Tensor, b: torch.Tensor, rc: np.ndarray, k: int, flip: bool, res: int):
    """`d4_images` on both images (B, C, R, R) and the same symmetry on points rc (B, P, 2) =
    continuous (row, col) at resolution `res`: c → res − c if `flip`, then k times (r, c) → (res − c, r)."""
    rc = np.array(rc, dtype=np.float64, copy=True)
    if flip:
        rc[..., 1] = res - rc[..., 1]
    for _ in range(k % 4):
        rc = np.stack([res - rc[..., 1], rc[..., 0]], -1)
    return d4_images(a, k, flip), d4_images(b, k, flip), rc


def d4_maps_back(maps: torch.Tensor, k: int, flip: bool) -> torch.Tensor:
    """The inverse of `d4_images(·, k, flip)` on maps (B, P, R, R): the maps a transformed pair
    gives, in the frame of the untransformed pair (k clockwise quarter turns, then the flip)."""
    if k % 4:
        maps = torch.rot90(maps, -(k % 4), (-2, -1))
    return maps.flip(-1) if flip else maps


class PickPlaceModel(nn.Module):
    """(B, H, W, 3) uint8 current + target images → (B, 4) pick-and-place actions [pick_x, pick_y,
    place_x, place_y] in table coordinates, clipped to the action bounds."""

    arch = ARCH

    def __init__(self, obs_shape, action_low, action_high, view_half: float, res: int = 32, width: int = 32,
                 sigma: float = 0.75, augment: bool = True):
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        h, w, c = self.obs_shape
        if len(action_low) != 4:
            raise ValueError(f"the heatmap inverse model needs a 4-d pick-and-place action, got {len(action_low)}-d")
        if h != w or h % res:
            raise ValueError(f"heatmap resolution {res} must divide the square image size {h}x{w}")
        self.res, self.width, self.sigma, self.augment = int(res), int(width), float(sigma), bool(augment)
        self.view_half = float(view_half)
        self.action_low = np.asarray(action_low, np.float64)  # float64: clipping must not overshoot
        self.action_high = np.asarray(action_high, np.float64)
        self.register_buffer("a_low", torch.as_tensor(self.action_low, dtype=torch.float32))  # marks the device
        self.net = _UNet(3 * c, self.width, 2)
        g = torch.arange(self.res, dtype=torch.float32) + 0.5
        self.register_buffer("grid_r", g.view(1, 1, -1, 1).expand(1, 1, self.res, self.res).contiguous())
        self.register_buffer("grid_c", g.view(1, 1, 1, -1).expand(1, 1, self.res, self.res).contiguous())
        self.info: dict = {}
        self.tta = False
        """`predict` averages the pick and the place maps over the 8 symmetries of the square (test-time
        augmentation: each symmetry of the pair through the net, its maps turned back, the probabilities
        averaged), so that its prediction is equivariant: a turned pair gives the turned action. Set by the
        servo (`ClosedLoopConfig.servo_tta`), not saved with the model"""

    @property
    def device(self):
        return self.a_low.device

    # table (metres) ↔ continuous (row, col) at self.res, with the view stored in the model
    def to_cells(self, xy: np.ndarray) -> np.ndarray:
        return table_to_pixel(xy, self.res, self.view_half)

    def to_table(self, rc: np.ndarray) -> np.ndarray:
        return pixel_to_table(rc, self.res, self.view_half)

    def _prep(self, x) -> torch.Tensor:
        t = to_input(x, self.device)
        k = self.obs_shape[0] // self.res
        return F.avg_pool2d(t, k) if k > 1 else t

    def logits(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Prepared images → (B, 2, res, res) logits of the pick and the place."""
        return self.net(torch.cat([a, b, b - a], 1))

    def tta_logits(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Prepared images → (B, 2, res, res) log of the pick and place probabilities averaged over the 8
        symmetries of the square (`tta`): logits that `decode` and the pick candidates read as they read
        the plain ones."""
        logp = []
        for t in range(8):
            k, flip = t % 4, t >= 4
            lg = d4_maps_back(self.logits(d4_images(a, k, flip), d4_images(b, k, flip)), k, flip)
            logp.append(torch.log_softmax(lg.flatten(2), -1))
        B, P = a.shape[0], 2
        return (torch.logsumexp(torch.stack(logp), 0) - np.log(8.0)).view(B, P, self.res, self.res)

    def loss(self, current, target, actions: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        """Cross-entropy of both maps against Gaussians at the true points (one random symmetry of the
        square per sample when `augment`)."""
        a, b = self._prep(current), self._prep(target)
        rc = self.to_cells(np.asarray(actions, np.float64).reshape(-1, 2, 2))
        if self.augment:
            g = rng.integers(8, size=len(rc))
            parts = [d4_transform(a[g == t], b[g == t], rc[g == t], t % 4, t >= 4, self.res)
                     for t in range(8) if (g == t).any()]
            a, b = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
            rc = np.concatenate([p[2] for p in parts])
        r = torch.as_tensor(rc, dtype=torch.float32, device=self.device)
        d2 = (self.grid_r - r[..., 0, None, None]) ** 2 + (self.grid_c - r[..., 1, None, None]) ** 2
        tgt = torch.softmax(-d2.flatten(2) / (2 * self.sigma ** 2), -1)
        logp = torch.log_softmax(self.logits(a, b).flatten(2), -1)
        return -(tgt * logp).sum(-1).mean()

    def decode(self, logits: torch.Tensor) -> np.ndarray:
        """(B, P, res, res) logits → (B, P, 2) continuous (row, col): the probability-weighted mean over
        the (2·WINDOW + 1)² cells around the most likely cell."""
        B, P = logits.shape[:2]
        p = torch.softmax(logits.flatten(2), -1).view(B, P, self.res, self.res)
        top = p.flatten(2).argmax(-1)
        r0, c0 = (top // self.res).float() + 0.5, (top % self.res).float() + 0.5
        near = ((self.grid_r - r0[..., None, None]).abs() <= WINDOW + 0.01) & \
               ((self.grid_c - c0[..., None, None]).abs() <= WINDOW + 0.01)
        w = p * near
        w = w / w.sum((-1, -2), keepdim=True)
        return torch.stack([(w * self.grid_r).sum((-1, -2)), (w * self.grid_c).sum((-1, -2))], -1).cpu().numpy()

    has_candidates = True
    """`predict(..., attempts=)` gives other picks on request (the closed loop's retry after a missed pick)"""

    @torch.no_grad()
    def predict(self, current, target, attempts=None) -> np.ndarray:
        """current, target: (B, H, W, 3) uint8 → (B, 4) float64 actions within the action bounds.
        attempts: per row, 0 for the plain decode, k > 0 for the pick map's k-th candidate
        (`pick_candidate`: after a missed pick); the place is the plain decode's either way. With `tta`
        the maps are averaged over the symmetries of the square first."""
        self.eval()
        a, b = self._prep(current), self._prep(target)
        lg = self.tta_logits(a, b) if self.tta else self.logits(a, b)
        rc = self.decode(lg)
        if attempts is not None and np.any(np.asarray(attempts) > 0):
            p = torch.softmax(lg[:, 0].flatten(1), -1).cpu().numpy()
            for i, k in enumerate(attempts):
                if k > 0:
                    rc[i, 0] = pick_candidate(p[i], rc[i, 0], int(k), self.res)
        act = self.to_table(rc.astype(np.float64)).reshape(len(rc), 4)
        return np.clip(act, self.action_low, self.action_high)

    def save(self, path, extra: dict | None = None) -> None:
        blob = {"arch": ARCH, "format": 1, "obs_shape": list(self.obs_shape),
                "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist(),
                "view_half": self.view_half, "res": self.res, "width": self.width, "sigma": self.sigma,
                "augment": self.augment, "state_dict": {k: v.cpu() for k, v in self.state_dict().items()},
                "info": self.info, **(extra or {})}
        atomic.torch_save(blob, Path(path))

    @classmethod
    def from_blob(cls, blob: dict, device=None) -> "PickPlaceModel":
        m = cls(blob["obs_shape"], blob["action_low"], blob["action_high"], blob["view_half"], res=blob["res"],
                width=blob["width"], sigma=blob["sigma"], augment=blob["augment"])
        m.load_state_dict(blob["state_dict"])
        m.info = blob.get("info", {})
        dev = device if isinstance(device, torch.device) else pick_device(device or "auto")
        return m.to(dev).eval()
