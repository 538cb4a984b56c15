"""The built-in representations of plan2vec/: φ (the planning game's global metric), the local-metric
encoder e(x) alone (no value iteration: what the planning game adds), and the VAE baseline.

φ and e(x) are graph-run representations (`graph_run = True`): `plan2vec.train` trains them with the
graph every method is evaluated on, so their folder is the graph run and their config is its config.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plan2vec.representation import Representation, RepresentationError


@dataclass
class GraphRunConfig:
    """φ and e(x) have no settings of their own: they are the graph run's (plan2vec.train's TrainConfig)."""


class _GraphRunMethod:
    Config = GraphRunConfig
    graph_run = True

    @staticmethod
    def train(view, out, config, seed) -> None:
        raise RepresentationError("plan2vec's φ and e(x) are trained by `python -m plan2vec.train` with the graph "
                                  "run (the closed loop does that when the run is missing)")


class Plan2VecPhi(Representation):
    """φ of a graph run; V(x, g) = ‖φ(x) − φ(g)‖. node_latents.npy holds φ of every graph node."""

    def __init__(self, run: Path, device: str = "auto"):
        from plan2vec.global_metric import GlobalMetric

        from plan2vec.checkpoints import load_checked
        self.run = Path(run)
        self.net = load_checked(GlobalMetric.load, self.run / "global_metric.pt", device)
        self.latent_dim = int(self.net.latent_dim)

    def encode(self, images: np.ndarray) -> np.ndarray:
        return self.net.embed(images)

    def node_latents(self, frames: np.ndarray) -> np.ndarray | None:
        """φ of the graph nodes as value iteration left them, when `frames` are the graph's nodes."""
        p, g = self.run / "node_latents.npy", self.run / "graph.npz"
        if not (p.exists() and g.exists()):
            return None
        nodes = np.load(g)["frames"]
        if len(nodes) != len(frames) or not np.array_equal(nodes, frames):
            return None
        return np.load(p).astype(np.float32)


class Plan2Vec(_GraphRunMethod):
    """Plan2Vec's φ, learned by the planning game with value iteration on the graph (Yang et al., 2020)."""

    name = "plan2vec"

    @staticmethod
    def load(out, device="auto") -> Plan2VecPhi:
        return Plan2VecPhi(out, device)


class LocalMetricRep(Representation):
    """e(x) of the local metric; distance = the local metric f = h(e(x), e(g)) (small = close)."""

    def __init__(self, run: Path, device: str = "auto"):
        from plan2vec.checkpoints import load_checked
        from plan2vec.local_metric import LocalMetric

        self.lm = load_checked(LocalMetric.load, Path(run) / "local_metric.pt", device)
        self.latent_dim = int(self.lm.cfg.embed_dim)
        self.run = Path(run)

    def encode(self, images: np.ndarray) -> np.ndarray:
        return self.lm.encode(images)

    def node_latents(self, frames) -> np.ndarray | None:
        """e(x) of the graph's nodes is stored in RUN/graph.npz (the graph was built from it): no second
        pass over the images (2 min at 900k nodes)."""
        path = self.run / "graph.npz"
        if not path.exists():
            return None
        with np.load(path, allow_pickle=False) as z:
            if "embeddings" not in z.files or "frames" not in z.files or not np.array_equal(z["frames"], frames):
                return None
            return np.asarray(z["embeddings"], dtype=np.float32)

    def distance(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        z = np.asarray(z, np.float32)
        return self.lm.score(z, np.repeat(np.asarray(goal, np.float32).reshape(1, -1), len(z), 0))


class LocalMetricEncoder(_GraphRunMethod):
    """The local-metric encoder e(x) alone, without value iteration (the ablation of the planning game)."""

    name = "local-metric"

    @staticmethod
    def load(out, device="auto") -> LocalMetricRep:
        return LocalMetricRep(out, device)


class VAERep(Representation):
    """VAE posterior means; distance = L2."""

    def __init__(self, out: Path, device: str = "auto"):
        from plan2vec.checkpoints import load_checked
        from plan2vec.vae import VAE

        self.vae = load_checked(VAE.load, Path(out) / "vae.pt", device)
        self.latent_dim = int(self.vae.cfg.latent_dim)

    def encode(self, images: np.ndarray) -> np.ndarray:
        return self.vae.encode(images)


class VAEMethod:
    """Variational auto-encoder on the frames; plan with the distance of posterior means."""

    name = "vae"
    from plan2vec.vae import VAEConfig as Config  # noqa: E402 - the method's typed config

    @staticmethod
    def train(view, out, config, seed) -> None:
        import dataclasses

        from plan2vec.vae import train_vae
        if config.obs != "image":
            raise RepresentationError("the vae representation learns from images (obs 'image'); a state VAE reads "
                                      "ground truth, which no method may")
        train_vae(view, dataclasses.replace(config, seed=seed), out, progress=bool(getattr(config, "progress", True)))

    @staticmethod
    def load(out, device="auto") -> VAERep:
        return VAERep(out, device)
