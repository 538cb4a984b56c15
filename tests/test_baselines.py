"""Baseline representations (crl, hilp, qrl, vae) and the benchmark's position probe, on a tiny open-room data
set: each trained method beats its untrained network by a margin, reads no state, and repeats itself."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from collect.core import CollectConfig, collect
from collect.dataset import open_dataset
from eval.probe import ProbeError, goal_rank_correlation, linear_r2, position_probe
from plan2vec.representation import CheckedRepresentation, TrainingView, files_hash, resolve
from plan2vec.temporal_sampling import EpisodeIndex, GoalSampler, temporal_pairs

TINY = {  # a few seconds each on one busy core
    "crl": "--steps 150 --batch 64 --val-pairs 600 --threads 0 --no-progress",
    "hilp": "--steps 150 --batch 64 --val-pairs 600 --threads 0 --no-progress",
    "qrl": "--steps 150 --batch 64 --val-pairs 600 --threads 0 --no-progress",
    "vae": "--steps 250 --batch 32 --latent-dim 8 --val-frames 200 --median-frames 500 --threads 0 --no-progress",
}


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class _NoState:
    """Stands in for a data set's states: any use fails the test."""

    def __getattr__(self, name):
        raise AssertionError(f"a representation read ground-truth state ({name})")

    def __getitem__(self, item):
        raise AssertionError("a representation read ground-truth state")

    def __array__(self, *a, **k):
        raise AssertionError("a representation read ground-truth state")

    def __len__(self):
        raise AssertionError("a representation read ground-truth state")


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory):
    out = collect(CollectConfig(task="pointmass-open", n=2000, seed=1), out=tmp_path_factory.mktemp("bl") / "ds",
                  progress=False)
    return open_dataset(out)


@pytest.fixture(scope="module")
def view(tiny_ds):
    """A view of a data set whose states raise: training that reads them fails."""
    return TrainingView(dataclasses.replace(tiny_ds, states=_NoState()))


def _config(name):
    from plan2vec.representation import parse_config
    return parse_config(resolve(name), TINY[name])


@pytest.fixture(scope="module")
def trained(view, tmp_path_factory):
    """name -> (folder, loaded CheckedRepresentation, untrained CheckedRepresentation)."""
    out = {}
    for name in TINY:
        spec, cfg = resolve(name), _config(name)
        folder = tmp_path_factory.mktemp(name)
        spec.train(view, folder, cfg, 0)
        untrained_folder = tmp_path_factory.mktemp(name + "_untrained")
        spec.train(view, untrained_folder, dataclasses.replace(cfg, steps=0), 0)
        out[name] = (folder, CheckedRepresentation(spec.load(folder, "cpu"), name),
                     CheckedRepresentation(spec.load(untrained_folder, "cpu"), name))
    return out


def _distance_auc(rep, ds, view, seed=3):
    """ROC-AUC with which rep.distance ranks val pairs 1–2 steps apart below far ones (eval's comparison:
    distance of each latent to one goal latent)."""
    from sklearn.metrics import roc_auc_score

    a, b, close = temporal_pairs(view, "val", 600, seed)
    za, zb = rep.encode(ds.images[a]), rep.encode(ds.images[b])
    d = np.array([rep.distance(za[i:i + 1], zb[i])[0] for i in range(len(a))])
    return roc_auc_score(close, -d)


def test_training_view_hides_state(tiny_ds):
    v = TrainingView(tiny_ds)
    for attr in ("states", "state", "ds", "root"):
        with pytest.raises(AttributeError, match="images, actions, episode ids"):
            getattr(v, attr)
    assert v.images.shape == (2000, 64, 64, 3) and len(v.frames("train")) + len(v.frames("val")) == 2000


def test_registered_and_configs_documented():
    for name in TINY:
        spec = resolve(name)
        assert spec.name == name and not spec.graph_run
        for f in dataclasses.fields(spec.config):
            assert f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING, f.name


def test_goal_sampler_stays_in_episode(view):
    s = GoalSampler(view, "train", 0.9, seed=0)
    b = s.batch(4000)
    ep, step = view.episode_id, view.step_index
    assert (ep[b["future"]] == ep[b["obs"]]).all() and (b["future"] > b["obs"]).all()
    assert (b["next"] == b["obs"] + 1).all() and (ep[b["next"]] == ep[b["obs"]]).all()
    assert np.isin(b["random"], view.frames("train")).all() and np.isin(b["obs"], view.frames("train")).all()
    k = b["future"] - b["obs"]
    assert 6 < k.mean() < 10  # Geometric(0.1) has mean 10, less after clipping to 50-frame episodes
    again = GoalSampler(view, "train", 0.9, seed=0).batch(4000)
    assert all(np.array_equal(b[key], again[key]) for key in b)
    last = EpisodeIndex(ep, step).last
    assert (step[last] == 49).all()


@pytest.mark.parametrize("name", ["crl", "hilp", "qrl"])
def test_temporal_distance_beats_untrained(trained, tiny_ds, view, name):
    folder, rep, untrained = trained[name]
    report = json.loads((folder / f"{name}.json").read_text())
    assert report["val_temporal_auc"] > report["untrained_val_temporal_auc"] + 0.1, report
    auc, auc0 = _distance_auc(rep, tiny_ds, view), _distance_auc(untrained, tiny_ds, view)
    assert auc > 0.85 and auc > auc0 + 0.1, (auc, auc0)
    z = rep.encode(tiny_ds.images[np.arange(10)])
    d = rep.distance(z, z[0])
    assert z.dtype == np.float32 and (d >= -1e-6).all()
    if name != "crl":  # (quasi)metrics: zero to itself (the CRL critic is not: φ̂(x)·ψ̂(x) < 1 in general)
        assert d[0] < 1e-3 and d[0] <= d[1:].min()


def test_crl_is_not_a_straight_line_metric(trained, tiny_ds):
    _, rep, _ = trained["crl"]
    assert rep.straight_lines is False and trained["qrl"][1].straight_lines is False
    assert trained["hilp"][1].straight_lines is True
    z = rep.encode(tiny_ds.images[np.arange(4)])
    assert z.shape == (4, 32)  # [φ̂, ψ̂]
    assert np.allclose(np.linalg.norm(z[:, :16], axis=1), 1, atol=1e-4)


@pytest.mark.parametrize("name", ["vae", "crl", "hilp", "qrl"])
def test_position_probe_beats_untrained(trained, tiny_ds, name):
    _, rep, untrained = trained[name]
    r2 = position_probe(rep, tiny_ds, n_train=1800, n_val=200)["r2"]
    r2_0 = position_probe(untrained, tiny_ds, n_train=1800, n_val=200)["r2"]
    margin = {"vae": 0.2, "crl": 0.4, "hilp": 0.3, "qrl": 0.3}[name]  # measured: 0.33, 0.77, 0.66, 0.70
    assert r2 > r2_0 + margin, (name, r2, r2_0)


def test_vae_draws_the_agent(trained, tiny_ds):
    folder, rep, _ = trained["vae"]
    report = json.loads((folder / "vae.json").read_text())
    # on the agent's pixels it beats the empty arena (what a VAE that never draws the agent scores)
    assert report["fg_recon_mse"] < 0.9 * report["background_fg_recon_mse"], report
    assert report["train_seconds"] > 0 and (folder / "figures" / "vae_recon.png").stat().st_size > 1000
    from plan2vec.vae import VAE
    bg = VAE.load(folder / "vae.pt", "cpu").background.numpy()
    # the background is the empty arena: no frame's agent in it (agent pixels differ from it)
    frames = np.asarray(tiny_ds.images[:50]).transpose(0, 3, 1, 2) / 255.0
    assert ((np.abs(frames - bg[None]).max(1) > 0.1).sum((1, 2)) >= 4).all()


def test_same_seed_same_numbers(view, tmp_path):
    for name in ("crl", "hilp", "qrl"):
        spec = resolve(name)
        cfg = dataclasses.replace(_config(name), steps=3, batch=16, val_pairs=50)
        zs = []
        for k in range(2):
            spec.train(view, tmp_path / f"{name}{k}", cfg, 5)
            zs.append(spec.load(tmp_path / f"{name}{k}", "cpu").encode(view.images[np.arange(8)]))
        np.testing.assert_array_equal(zs[0], zs[1], err_msg=name)
        # and the files hash a result record carries (the reports also hold the wall time: left out)
        assert files_hash(tmp_path / f"{name}0") == files_hash(tmp_path / f"{name}1"), name


def test_probe_scores_position_not_noise(tiny_ds):
    class Centroid:  # the agent's pixel centroid: position up to a near-linear map
        def encode(self, images):
            im = np.asarray(images, np.float32)
            fg = np.abs(im - np.median(np.asarray(tiny_ds.images[:200]), 0)).max(-1) > 25
            ys, xs = np.mgrid[:im.shape[1], :im.shape[2]]
            n = fg.sum((1, 2)) + 1e-6
            return np.c_[(fg * xs).sum((1, 2)) / n, (fg * ys).sum((1, 2)) / n].astype(np.float32)

    class Noise:
        def encode(self, images):
            return np.random.default_rng(len(images)).normal(size=(len(images), 8)).astype(np.float32)

    good = position_probe(Centroid(), tiny_ds, n_train=1000, n_val=200)
    bad = position_probe(Noise(), tiny_ds, n_train=1000, n_val=200)
    assert good["r2"] > 0.95 and len(good["r2_per_dim"]) == 2 and good["n_val"] == 200
    assert bad["r2"] < 0.1
    assert goal_rank_correlation(Centroid(), tiny_ds, n_goals=5, n_starts=100)["rho"] > 0.95
    assert abs(goal_rank_correlation(Noise(), tiny_ds, n_goals=5, n_starts=100)["rho"]) < 0.2
    with pytest.raises(ProbeError, match="no agent position"):
        position_probe(Noise(), type("Rope", (), {"task": "rope"})())
    x = np.random.default_rng(0).normal(size=(100, 3))
    assert np.allclose(linear_r2(x, x[:, :2] * 3 + 1, x, x[:, :2] * 3 + 1), 1.0)


@pytest.mark.parametrize("size, grid", [(64, 16), (96, 24), (128, 16)])
def test_the_broadcast_decoder_renders_every_maze_image_size(size, grid):
    """The point mazes draw 64, 96 and 128 px images (medium, large, giant): the VAE's decoder builds and
    returns images of that size for each (96 px was refused, so the large maze had no vae row)."""
    import torch

    from plan2vec.vae import BroadcastDecoder, broadcast_grid
    assert broadcast_grid(size) == grid
    dec = BroadcastDecoder((size, size, 3), 4)
    assert dec(torch.zeros(2, 4)).shape == (2, 3, size, size)
    with pytest.raises(ValueError, match="square images"):
        BroadcastDecoder((size, size + 32, 3), 4)
    with pytest.raises(ValueError, match="even size"):
        broadcast_grid(63)
