"""An outside representation in one file: PCA of downsampled pixels.

    python eval/closed_loop.py --representation examples/pixel_pca.py:PixelPCA

trains it on the data set's training frames, evaluates pixel-pca/greedy and pixel-pca/interp on the
benchmark's graph, servos and episodes, and writes rows like a built-in's. Nothing else in the
repository names this file (docs/METHODS.md).
"""
from dataclasses import dataclass

import numpy as np


@dataclass
class PixelPCAConfig:
    """PCA of block-averaged grey images."""

    components: int = 8
    """latent dimension d"""
    block: int = 4
    """average each block×block square of pixels (64×64 images → 16×16)"""
    frames: int = 5000
    """training frames used to fit the components"""


class PixelPCARep:
    """encode: block-averaged grey pixels, centred, projected on the top principal components."""

    def __init__(self, mean, components, block):
        self.mean, self.components, self.block = mean, components, int(block)
        self.latent_dim = len(components)

    def _pixels(self, images):
        x = np.asarray(images, np.float32).mean(-1) / 255.0  # (N, H, W) grey
        n, h, w = x.shape
        b = self.block
        return x.reshape(n, h // b, b, w // b, b).mean((2, 4)).reshape(n, -1)

    def encode(self, images):
        return ((self._pixels(images) - self.mean) @ self.components.T).astype(np.float32)


class PixelPCA:
    name = "pixel-pca"
    Config = PixelPCAConfig

    @staticmethod
    def train(view, out, config, seed):
        """Fit on a random subset of the view's training frames; writes out/pca.npz."""
        rng = np.random.default_rng(seed)
        train = view.frames("train")
        pick = np.sort(rng.choice(train, size=min(config.frames, len(train)), replace=False))
        x = PixelPCARep(0.0, np.zeros((1, 1)), config.block)._pixels(view.images[pick])
        mean = x.mean(0)
        _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
        np.savez(out / "pca.npz", mean=mean, components=vt[: config.components], block=config.block)

    @staticmethod
    def load(out, device="cpu"):
        f = np.load(out / "pca.npz")
        return PixelPCARep(f["mean"], f["components"], int(f["block"]))
