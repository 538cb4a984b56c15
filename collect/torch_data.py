"""torch Dataset of frame pairs for contrastive training (positives from temporal context only)."""
from __future__ import annotations

import numpy as np

try:
    from torch.utils.data import Dataset as _TorchDataset
except ImportError:  # pragma: no cover - torch is a core dependency
    _TorchDataset = object


class FramePairs(_TorchDataset):
    """Pairs (x_a, x_b, offset, same) from one split of a data set.

    Item i is a positive (same=1) with probability 1/2: x_b is 1..max_offset steps after x_a in the
    same episode; otherwise a negative (same=0): x_b is a frame of another episode (offset -1).
    Pairs are a pure function of (seed, i), so an epoch is reproducible and workers agree.
    Images stay uint8 (H, W, 3); convert on the device (plan2vec.nets.to_input).
    """

    def __init__(self, ds, split: str = "train", max_offset: int = 1, seed: int = 0, length: int | None = None):
        if max_offset < 1:
            raise ValueError(f"max_offset must be at least 1, got {max_offset}")
        self.ds, self.max_offset, self.seed = ds, max_offset, seed
        self.frames = ds.frames(split)
        self._ep = ds.episode_id[self.frames]
        self._step = ds.step_index[self.frames]
        self._len_of = dict(zip(ds.episodes[:, 0], ds.episodes[:, 2]))
        self._first = dict(zip(ds.episodes[:, 0], ds.episodes[:, 1]))
        self.length = length or len(self.frames)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int):
        rng = np.random.default_rng([self.seed, int(i)])
        k = int(rng.integers(len(self.frames)))
        a, ep, step = int(self.frames[k]), int(self._ep[k]), int(self._step[k])
        if rng.random() < 0.5 and self._len_of[ep] > 1:
            choices = [o for o in range(-self.max_offset, self.max_offset + 1)
                       if o != 0 and 0 <= step + o < self._len_of[ep]]
            o = int(rng.choice(choices))
            b, offset, same = self._first[ep] + step + o, abs(o), 1
        else:
            while True:
                j = int(rng.integers(len(self.frames)))
                if self._ep[j] != ep:
                    break
            b, offset, same = int(self.frames[j]), -1, 0
        return self.ds.images[a], self.ds.images[b], offset, same
