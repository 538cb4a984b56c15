"""Local metric, graph and VAE on a small open-room data set: numbers that must hold, not just "it ran"."""
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from collect.core import CollectConfig, collect
from collect.dataset import open_dataset
from plan2vec.graph import (Graph, GraphConfig, NeighbourIndex, assemble, build_graph, cap_nodes, graph_report,
                            n_search, rescore)
from plan2vec.local_metric import (FAR, NEIGHBOUR, SAME, LocalMetric, LocalMetricConfig, pair_labels,
                                   train_local_metric)
from plan2vec.vae import VAE, VAEConfig, train_vae

ROOT = Path(__file__).resolve().parents[1]
SMALL = LocalMetricConfig(steps=250, batch=32, val_pairs=1500, seed=0)


@pytest.fixture(scope="session")
def small_ds(tmp_path_factory):
    out = collect(CollectConfig(task="pointmass-open", n=3000, seed=0), out=tmp_path_factory.mktemp("lmg") / "ds",
                  progress=False)
    return open_dataset(out)


@pytest.fixture(scope="session")
def image_metric(small_ds, tmp_path_factory):
    run = tmp_path_factory.mktemp("run_image")
    return train_local_metric(small_ds, SMALL, run, progress=False), run


@pytest.fixture(scope="session")
def image_graph(small_ds, image_metric):
    return build_graph(small_ds, image_metric[0], GraphConfig())


def test_pair_labels_convention():
    ep = np.array([0, 0, 0, 0, 1])
    t = np.array([0, 1, 5, 30, 0])
    lab, mask = pair_labels(ep[0], t[0], ep, t, k_pos=1, far_gap=20)
    assert lab.tolist() == [SAME, NEIGHBOUR, FAR, FAR, FAR]
    assert mask.tolist() == [True, True, False, True, True]  # 5 steps apart: neither neighbour nor far


def test_local_metric_val_auc_beats_0_9(image_metric):
    lm, run = image_metric
    report = json.loads((run / "local_metric.json").read_text())
    assert report["val_auc"] > 0.9, report["val_auc"]
    assert report["f_positive_mean"] < report["f_negative_mean"]
    assert np.isfinite(lm.neighbour_threshold) and lm.neighbour_threshold > 0
    assert (run / "figures" / "local_metric.png").stat().st_size > 1000


def test_local_metric_save_load_round_trip(image_metric, small_ds):
    lm, run = image_metric
    again = LocalMetric.load(run / "local_metric.pt", "cpu")
    obs = small_ds.images[np.arange(64)]
    a, b = lm.encode(obs), again.encode(obs)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    assert a.shape == (64, SMALL.embed_dim) and a.dtype == np.float32
    assert again.neighbour_threshold == lm.neighbour_threshold
    f = again.score(a[:-1], a[1:])
    assert f.shape == (63,) and f.dtype == np.float32 and (f >= 0).all()


def test_same_seed_same_embeddings(small_ds, tmp_path):
    cfg = replace(SMALL, steps=12, batch=16, val_pairs=200, seed=3)
    obs = small_ds.images[np.arange(0, 3000, 37)]
    a = train_local_metric(small_ds, cfg, tmp_path / "a", progress=False).encode(obs)
    b = train_local_metric(small_ds, cfg, tmp_path / "b", progress=False).encode(obs)
    c = train_local_metric(small_ds, replace(cfg, seed=4), tmp_path / "c", progress=False).encode(obs)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_open_room_graph_connected_and_precise(image_graph, small_ds, tmp_path):
    g = image_graph
    r = graph_report(g, small_ds, figure_path=tmp_path / "graph.png")
    assert r["largest_component_share"] >= 0.99, r
    # share of edges no longer than the 0.99 quantile of one-step moves (~0.08 m). Chance (uniform
    # pairs in the open room) is pi*0.08^2/0.58^2 ~ 6%; measured 0.60–0.65 on this small data set.
    assert r["edge_precision"] >= 0.45, r
    assert r["metric_cross_trajectory_share"] > 0.5, r  # the metric connects different trajectories
    assert r["degree"]["isolated"] == 0
    assert (tmp_path / "graph.png").stat().st_size > 1000
    # nodes are the training frames, adjacency symmetric, edge values the local metric
    np.testing.assert_array_equal(g.frames, small_ds.frames("train"))
    assert abs(g.adj - g.adj.T).max() < 1e-5
    assert (g.adj.data > 0).all()


def test_graph_save_load_round_trip(image_graph, tmp_path):
    g = image_graph
    g.save(tmp_path / "graph.npz")
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed away
    h = Graph.load(tmp_path / "graph.npz")
    assert (g.adj != h.adj).nnz == 0
    np.testing.assert_array_equal(g.frames, h.frames)
    np.testing.assert_array_equal(g.embeddings, h.embeddings)
    np.testing.assert_array_equal(g.temporal, h.temporal)
    np.testing.assert_array_equal(g.episode, h.episode)
    assert h.params == json.loads(json.dumps(g.params))
    i = int(np.argmax(g.degrees()))
    np.testing.assert_array_equal(g.neighbours(i), h.neighbours(i))
    assert h.node_of_frame(g.frames[[5, 7]]).tolist() == [5, 7]


def test_node_cap_keeps_whole_episodes_evenly_spaced():
    episode = np.repeat(np.arange(20), 50)  # 20 episodes of 50 frames
    frames = np.arange(1000)
    kept = cap_nodes(frames, episode, 240)  # room for 4 episodes of 50
    assert len(kept) == 200
    eps = np.unique(episode[kept])
    assert eps.tolist() == [0, 5, 10, 15]  # spread over the data set, not its first episodes
    assert all((episode[kept] == e).sum() == 50 for e in eps)  # whole episodes: their temporal edges stay
    np.testing.assert_array_equal(cap_nodes(frames, episode, 1000), frames)  # at or under the cap: unchanged
    np.testing.assert_array_equal(cap_nodes(frames, episode, None), frames)
    # unequal episodes: never over the cap
    ep2 = np.repeat(np.arange(6), [10, 90, 10, 90, 10, 90])
    assert len(cap_nodes(np.arange(300), ep2, 120)) <= 120
    with pytest.raises(ValueError, match="smaller than one episode"):
        cap_nodes(frames, episode, 30)
    with pytest.raises(ValueError, match="max_nodes must be >= 0"):
        cap_nodes(frames, episode, -1)


def test_capped_graph_is_built_on_the_kept_episodes(small_ds, image_metric):
    train = small_ds.frames("train")
    g = build_graph(small_ds, image_metric[0], GraphConfig(max_nodes=len(train) // 2))
    assert 0.35 * len(train) <= len(g.frames) <= len(train) // 2, (len(g.frames), len(train))
    np.testing.assert_array_equal(g.frames, cap_nodes(train, small_ds.episode_id[train], len(train) // 2))
    assert g.params["split_frames"] == len(train) and g.params["n_nodes"] == len(g.frames)
    assert g.temporal.sum() >= len(g.frames)  # consecutive kept frames keep their temporal edges


def test_temporal_edges_and_assembly():
    # two directed copies of one pair with different values → one symmetric edge, the smaller value
    adj, temporal = assemble(3, np.array([0, 1, 2]), np.array([1, 0, 2]), np.array([0.5, 0.3, 0.1]),
                             np.array([True, False, False]))
    assert adj.nnz == 2 and adj[0, 1] == pytest.approx(0.3) and adj[1, 0] == pytest.approx(0.3)
    assert temporal.tolist() == [True, True]  # OR of the duplicates; the self-loop is dropped


def _recall(lm, emb, kind, k=16, queries=100):
    """Factored search as the graph builder does it (nearest in e, re-scored by h, k best under f kept
    below the threshold) against the exact k best under f over all nodes."""
    rng = np.random.default_rng(0)
    qs = rng.choice(len(emb), size=queries, replace=False)
    _, idx = NeighbourIndex(emb, kind=kind).search(emb[qs], n_search(lm, GraphConfig(k=k)) + 1)
    hit = tot = 0
    for q, cand in zip(qs, idx):
        f_all = lm.score(np.repeat(emb[q][None], len(emb), 0), emb)
        f_all[q] = np.inf
        exact = np.argsort(f_all, kind="stable")[:k]
        exact = set(exact[f_all[exact] < lm.neighbour_threshold].tolist())
        cand = cand[(cand >= 0) & (cand != q)]
        cand = cand[np.argsort(f_all[cand], kind="stable")[:k]]
        fact = set(cand[f_all[cand] < lm.neighbour_threshold].tolist())
        hit += len(exact & fact)
        tot += len(exact)
    assert tot > 0
    return hit / tot


def test_factored_search_recall(image_graph, image_metric):
    lm = image_metric[0]
    emb = image_graph.embeddings
    assert _recall(lm, emb, "flat") >= 0.99  # distance head: NN over e is the exact answer
    assert _recall(lm, emb, "hnsw") >= 0.95  # approximate index


def test_factored_search_recall_mlp_head(small_ds, tmp_path):
    cfg = replace(SMALL, obs="state", head="mlp", steps=300, batch=64, val_pairs=1000)
    lm = train_local_metric(small_ds, cfg, tmp_path, progress=False)
    emb = lm.encode(small_ds.states[small_ds.frames("train")])
    assert json.loads((tmp_path / "local_metric.json").read_text())["val_auc"] > 0.9
    assert _recall(lm, emb, "flat") >= 0.95  # with the graph builder's oversampled search


def test_rescore_matches_score(image_graph, image_metric):
    lm = image_metric[0]
    emb = image_graph.embeddings[:50]
    idx = np.tile(np.arange(5), (50, 1))
    idx[0, 0] = -1
    f = rescore(lm, emb, idx)
    assert np.isinf(f[0, 0])
    np.testing.assert_allclose(f[3], lm.score(np.repeat(emb[3:4], 5, 0), emb[:5]), rtol=1e-5)


def test_neighbour_index_shapes():
    x = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
    d, i = NeighbourIndex(x).search(x[:3], 12)
    assert d.shape == (3, 12) and i.shape == (3, 12)
    assert (i[:, 0] == np.arange(3)).all() and np.allclose(d[:, 0], 0, atol=1e-3)
    assert (i[:, 10:] == -1).all() and np.isinf(d[:, 10:]).all()


def test_vae_reconstruction_beats_untrained(small_ds, tmp_path):
    cfg = VAEConfig(steps=300, batch=32, latent_dim=8, val_frames=300)
    vae = train_vae(small_ds, cfg, tmp_path, progress=False)
    report = json.loads((tmp_path / "vae.json").read_text())
    assert report["val_recon_mse"] < 0.1 * report["untrained_val_recon_mse"], report
    assert report["val_recon_mse"] < 0.01
    again = VAE.load(tmp_path / "vae.pt", "cpu")
    z = again.encode(small_ds.images[np.arange(20)])
    assert z.shape == (20, 8) and z.dtype == np.float32
    np.testing.assert_allclose(z, vae.encode(small_ds.images[np.arange(20)]), atol=1e-5)
    assert (tmp_path / "figures" / "vae_recon.png").stat().st_size > 1000


def test_cli_local_metric_then_graph(small_ds, tmp_path):
    run = tmp_path / "run"
    base = [sys.executable, "-m"]
    subprocess.run(base + ["plan2vec.local_metric", "--data", str(small_ds.root), "--out", str(run), "--obs", "state",
                           "--steps", "60", "--batch", "32", "--val-pairs", "300", "--no-progress"],
                   check=True, cwd=ROOT, capture_output=True)
    cfg = json.loads((run / "local_metric_config.json").read_text())
    assert cfg["config"]["obs"] == "state" and cfg["config"]["steps"] == 60
    p = subprocess.run(base + ["plan2vec.graph", "--run", str(run), "--data", str(small_ds.root)],
                       check=True, cwd=ROOT, capture_output=True, text=True)
    assert "components" in p.stdout
    g = Graph.load(run / "graph.npz")
    rep = json.loads((run / "graph.json").read_text())
    assert rep["report"]["n_nodes"] == g.n_nodes == len(small_ds.frames("train"))
    assert rep["config"]["k"] == GraphConfig().k
    bad = subprocess.run(base + ["plan2vec.graph", "--run", str(tmp_path / "nothing"), "--data", str(small_ds.root)],
                         cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode != 0 and "local_metric.pt" in bad.stderr


def test_too_few_validation_episodes_is_a_clear_error(tmp_path):
    ds = open_dataset(collect(CollectConfig(task="pointmass-open", n=500, seed=1), out=tmp_path / "d", progress=False))
    with pytest.raises(ValueError, match="validation episode"):
        train_local_metric(ds, LocalMetricConfig(steps=2), tmp_path / "run", progress=False)
