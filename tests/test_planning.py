"""Planning game, value iteration and the trainer CLI: numbers that must hold, not just "it ran".

Most tests use a ground-truth graph over a small open-room data set (temporal edges + nearby positions)
and φ on states, so they check the value iteration itself in seconds; one CLI run goes through images.
"""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_python
import scipy.sparse as sp

from collect.core import CollectConfig, collect
from collect.dataset import open_dataset
from plan2vec.evaluate import heldout_pairs
from plan2vec.global_metric import GlobalMetric, GlobalMetricConfig
from plan2vec.planning_game import (GraphTables, PlanningGameConfig, ReplayBuffer, bellman_targets, default_gamma,
                                    edge_costs, graph_planning_success, graph_planning_success_slack, play,
                                    sample_pairs, transitions_from_games)
from plan2vec.train import ValueIteration, ValueIterationConfig

ROOT = Path(__file__).resolve().parents[1]
STATE_NET = GlobalMetricConfig(trunk="cnn", mlp_hidden=(128, 128))  # φ = MLP on states (trunk 'cnn' = from raw inputs)


class StateGraph:
    """A ground-truth graph for tests: consecutive frames + pairs within `radius` in position (≤ k each)."""

    def __init__(self, ds, radius: float = 0.03, k: int = 12):
        xy = ds.states[:, :2].astype(np.float64)
        n = len(xy)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        nn = np.argsort(d, 1)[:, :k]
        rows = np.repeat(np.arange(n), k)
        cols = nn.ravel()
        keep = d[rows, cols] < radius
        rows, cols = rows[keep], cols[keep]
        same = (ds.episode_id[1:] == ds.episode_id[:-1])
        t = np.flatnonzero(same)
        rows, cols = np.r_[rows, t], np.r_[cols, t + 1]
        vals = d[rows, cols] / radius + 0.05  # a stand-in for the local metric's f
        a = sp.coo_matrix((np.r_[vals, vals], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n)).tocsr()
        a.data = np.minimum(a.data, 2.0)  # duplicates were summed
        self.adj, self.frames = a, np.arange(n)


@pytest.fixture(scope="session")
def small_ds(tmp_path_factory):
    out = collect(CollectConfig(task="pointmass-open", n=3000, seed=0), out=tmp_path_factory.mktemp("plan") / "ds",
                  progress=False)
    return open_dataset(out)


@pytest.fixture(scope="session")
def state_graph(small_ds):
    return StateGraph(small_ds)


@pytest.fixture(scope="session")
def pairs(small_ds, state_graph):
    val = small_ds.frames("val")
    s, g, hops = heldout_pairs(state_graph.adj, val, n=200, min_hops=5)
    return s, g, hops, np.setdiff1d(np.arange(len(small_ds)), val)


def _vi(ds, graph, pairs, reward="binary", variant="hard", updates=600, seed=0, vi_targets="games", **game):
    import sim
    states = ds.states[graph.frames]
    cost, _ = edge_costs(graph.adj, reward, states, sim.make(ds.task).state_distance)
    tables = GraphTables(graph.adj, cost)
    s, g, _, train_nodes = pairs
    game.setdefault("gamma", default_gamma(reward))
    return ValueIteration(states, tables, variant, 8, STATE_NET, PlanningGameConfig(**game),
                          ValueIterationConfig(updates=updates, eval_every=0, targets=vi_targets), seed, train_nodes, (s, g), device="cpu")


def _train(vi):
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a small MLP: one thread is as fast, and never spins against other jobs
    try:
        rows = []
        while vi.step < vi.vi.updates:
            rows.append(vi.run_epoch())
        return rows
    finally:
        torch.set_num_threads(threads)


# ---------------------------------------------------------------------------------------------
def test_graph_planning_success_on_a_chain():
    n = 10  # chain 0-1-...-9: the goal's neighbourhood is reached |s - g| - 1 hops from the start
    a = sp.diags([np.ones(n - 1), np.ones(n - 1)], [1, -1], shape=(n, n)).tocsr()
    z = np.arange(n, dtype=np.float32)[:, None]
    r = graph_planning_success(a, z, [0, 9, 2], [9, 0, 7], horizon=20)
    assert r["success"] == 1.0 and r["steps"].tolist() == [8, 8, 4]
    # a value that points the wrong way from node 4 (a local minimum) fails plain greedy, not the no-revisit one
    bad = z.copy()
    bad[3] = 10.0
    plain = graph_planning_success(a, bad, [4], [0], horizon=20, avoid_revisits=False)
    assert plain["success"] == 0.0 and plain["steps"].tolist() == [-1]
    # no revisits: 4→5…9 (dead end: revisits allowed again) →8…4 →3→2→1, next to the goal after 13 hops
    r = graph_planning_success(a, bad, [4], [0], horizon=30, avoid_revisits=True)
    assert r["success"] == 1.0 and r["steps"].tolist() == [13]
    assert graph_planning_success(a, z, [0], [9], horizon=7)["success"] == 0.0  # horizon too short
    assert graph_planning_success(a, z, [0], [9], horizon=8)["mean_steps"] == 8.0
    # the slack score gives each pair ceil(slack × its optimal hops): the detour of 13 hops round the local
    # minimum (optimal 4) fails at slack 2 (8 hops) and passes at 4 (16); the straight pair 0→9 (8 of 9) passes
    tables = GraphTables(a)
    two = graph_planning_success_slack(bad, [4, 0], [0, 9], [4, 9], tables, slack=2.0)
    assert two == {"success": 0.5, "slack": 2.0, "max_budget": 18}
    assert graph_planning_success_slack(bad, [4, 0], [0, 9], [4, 9], tables, slack=4.0)["success"] == 1.0
    assert graph_planning_success_slack(z, [0], [9], [9], tables, slack=0.7)["success"] == 0.0  # 8 hops > ceil(6.3)


def test_tables_lookup_reached_and_costs(state_graph, small_ds):
    import sim
    cost, scale = edge_costs(state_graph.adj, "gt", small_ds.states, sim.make("pointmass-open").state_distance)
    t = GraphTables(state_graph.adj, cost)
    a = state_graph.adj
    i = 10
    nb = a.indices[a.indptr[i]:a.indptr[i + 1]]
    hit, c = t.lookup(np.full(len(nb), i), nb)
    raw = np.linalg.norm(small_ds.states[nb, :2] - small_ds.states[i, :2], axis=1)
    assert hit.all() and np.allclose(c * scale, np.maximum(raw, 0.05 * scale), rtol=1e-4)  # floored at 0.05 mean hops
    assert abs(cost.data.mean() - 1) < 0.05  # normalised to mean 1 (before the floor)
    far = np.argmax(np.linalg.norm(small_ds.states[:, :2] - small_ds.states[i, :2], axis=1))
    assert not t.is_edge([i], [far])[0] and t.reached([i], [i])[0] and t.reached([i], [nb[0]])[0]
    assert set(t.nbr[i][t.valid[i]].tolist()) == set(nb.tolist())


def test_hindsight_goals_are_later_path_nodes(state_graph, small_ds):
    t = GraphTables(state_graph.adj)
    rng = np.random.default_rng(0)
    z = small_ds.states[:, :2].astype(np.float32)
    s, g = sample_pairs(rng, 32, np.arange(t.n), t.labels)
    res = play(t, z, s, g, 40, "hard", rng, epsilon=0.1)
    tr = transitions_from_games(t, z, res, "hard", 4, rng)
    n_orig = int(res.path_len.sum())
    assert len(tr) > n_orig  # relabelled transitions were added
    assert np.all(tr.x != tr.g)
    assert np.array_equal(tr.done, t.reached(tr.xs, tr.g))
    assert t.is_edge(tr.x, tr.xs).all()  # every stored step is a graph edge
    later = {(int(p[i]), int(p[j])) for p, L in zip(res.paths, res.path_len) for i in range(L) for j in range(i + 1, L + 1)}
    assert all((int(x), int(goal)) in later for x, goal in zip(tr.x[n_orig:], tr.g[n_orig:]))
    buf = ReplayBuffer(100)
    buf.add(tr)
    assert len(buf) == 100  # ring buffer keeps the newest
    buf.clear()
    assert len(buf) == 0


def test_soft_variant_with_zero_temperature_matches_hard(state_graph, small_ds):
    t = GraphTables(state_graph.adj)
    z = np.random.default_rng(1).normal(size=(t.n, 8)).astype(np.float32)  # any latents will do
    zt = np.random.default_rng(2).normal(size=(t.n, 8)).astype(np.float32)
    s, g = sample_pairs(np.random.default_rng(3), 64, np.arange(t.n), t.labels)
    hard = play(t, z, s, g, 30, "hard", np.random.default_rng(4), epsilon=0.0)
    soft = play(t, z, s, g, 30, "soft", np.random.default_rng(4), temperature=1e-9)
    assert np.array_equal(hard.paths, soft.paths)  # same choices
    th = transitions_from_games(t, z, hard, "hard", 3, np.random.default_rng(5))
    ts = transitions_from_games(t, z, soft, "soft", 3, np.random.default_rng(5), temperature=1e-9)
    assert np.array_equal(th.x, ts.x) and np.array_equal(th.g, ts.g)
    yh = bellman_targets(th, t, zt, 0.99, "hard")
    ys = bellman_targets(ts, t, zt, 0.99, "soft")
    np.testing.assert_allclose(ys, yh, rtol=1e-5, atol=1e-5)  # same targets
    warm = transitions_from_games(t, z, soft, "soft", 3, np.random.default_rng(5), temperature=5.0)
    assert np.abs(bellman_targets(warm, t, zt, 0.99, "soft") - yh).mean() > 0.1  # a real temperature differs


def test_trained_phi_beats_untrained_by_a_wide_margin(small_ds, state_graph, pairs):
    vi = _vi(small_ds, state_graph, pairs, "binary", updates=800)
    before = vi.evaluate(vi.node_latents())
    rows = _train(vi)
    after = vi.evaluate(vi.node_latents())
    print("untrained", before, "trained", after)
    assert after["eval_success_plain"] >= before["eval_success_plain"] + 0.4, (before, after)
    assert after["eval_success"] >= 0.9 and after["eval_success"] >= before["eval_success"] + 0.3
    assert rows[-1]["v_mean"] > 3 * rows[0]["v_mean"]  # values grew from ~0 towards hop counts


@pytest.mark.parametrize("reward,variant", [("gt", "hard"), ("local_metric", "hard"), ("binary", "soft")])
def test_every_reward_and_the_soft_variant_train(small_ds, state_graph, pairs, reward, variant):
    vi = _vi(small_ds, state_graph, pairs, reward, variant, updates=500)
    before = vi.evaluate(vi.node_latents())["eval_success_plain"]
    rows = _train(vi)
    after = vi.evaluate(vi.node_latents())["eval_success_plain"]
    print(reward, variant, before, after, rows[0]["loss"], rows[-1]["loss"])
    assert after >= before + 0.35, (before, after)
    assert np.isfinite([r["loss"] for r in rows]).all()


def test_global_metric_save_load_round_trip(tmp_path, small_ds):
    net = GlobalMetric((4,), 6, STATE_NET, small_ds.states.mean(0), small_ds.states.std(0) + 1e-6)
    net.save(tmp_path / "gm.pt")
    again = GlobalMetric.load(tmp_path / "gm.pt", "cpu")
    x = small_ds.states[:50]
    np.testing.assert_allclose(again.embed(x), net.embed(x), atol=1e-6)
    assert again.embed(x).shape == (50, 6) and again.embed(x).dtype == np.float32
    with pytest.raises(ValueError, match="needs the LocalMetric"):
        GlobalMetric((64, 64, 3), 8, GlobalMetricConfig(trunk="local_metric"))


def _cli(args, timeout=600):
    return run_python(["-m", "plan2vec.train", *args, "--no-progress"], timeout=timeout, tail=4000)


TINY = ["--local-metric.steps", "60", "--local-metric.val-pairs", "500", "--vi.eval-pairs", "100",
        "--vi.eval-every", "2"]


def test_cli_image_run_writes_the_run_folder_contract(small_ds, tmp_path):
    run = tmp_path / "run"
    _cli(["--data", small_ds.root, "--out", run, "--reward", "local_metric", "--variant", "soft",
          "--latent-dim", "5", "--vi.updates", "30", "--threads", "1", "--local-metric.threads", "2", *TINY])
    for f in ("config.json", "local_metric.pt", "local_metric.json", "graph.npz", "global_metric.pt",
              "checkpoint.pt", "node_latents.npy", "log.csv", "summary.json", "figures/value_maps.png",
              "figures/planned_steps.png", "figures/learning_curve.png"):
        assert (run / f).exists() and (run / f).stat().st_size > 0, f
    from plan2vec.graph import Graph
    graph = Graph.load(run / "graph.npz")
    z = np.load(run / "node_latents.npy")
    assert z.shape == (graph.n_nodes, 5) and z.dtype == np.float32
    gm = GlobalMetric.load(run / "global_metric.pt", "cpu")  # φ of images on its own, as eval/ uses it
    idx = np.arange(0, graph.n_nodes, max(1, graph.n_nodes // 16))
    np.testing.assert_allclose(gm.embed(small_ds.images[graph.frames[idx]]), z[idx], rtol=1e-4, atol=1e-4)
    from plan2vec.reps import LocalMetricRep  # e(x) of the nodes comes from graph.npz: the encoder's own output
    lm_rep = LocalMetricRep(run, "cpu")
    np.testing.assert_array_equal(lm_rep.node_latents(graph.frames)[idx], lm_rep.encode(small_ds.images[graph.frames[idx]]))
    assert lm_rep.node_latents(graph.frames[:-1]) is None  # other nodes: encoded by the evaluation instead
    summary = json.loads((run / "summary.json").read_text())
    gps = summary["graph_planning_success"]
    assert 0 <= gps["success"] <= 1 and gps["n_pairs"] == 100 and summary["steps"] == 30
    assert gps["slack"] == 2.0 and 0 <= gps["success_slack"] <= 1
    # the budget rule is recorded beside the budget given (--vi.updates overrides it)
    assert summary["budget"]["given"] == 30 and summary["budget"]["updates"] == 8000
    assert summary["budget"]["nodes"] == graph.n_nodes and "√" in summary["budget"]["rule"]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["reward"] == "local_metric" and cfg["config"]["local_metric"]["obs"] == "image"
    assert cfg["data_meta"]["task"] == "pointmass-open"
    # one thread count for the whole run: --threads overrides the stages' own settings, and is recorded
    assert cfg["config"]["local_metric"]["threads"] == cfg["config"]["graph"]["threads"] == cfg["torch_threads"] == 1


def test_cli_resume_continues_the_step_count(small_ds, tmp_path):
    run = tmp_path / "run"
    base = ["--data", small_ds.root, "--out", run, "--obs", "state", "--reward", "gt", *TINY]
    _cli(base + ["--vi.updates", "40"])
    import torch
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 40
    r = subprocess.run([sys.executable, "-m", "plan2vec.train", *map(str, base), "--vi.updates", "80", "--no-progress"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "--resume" in (r.stdout + r.stderr)  # no silent overwrite
    _cli(base + ["--vi.updates", "80", "--resume"])
    ck = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ck["step"] == 80 and ck["epoch"] == 8
    with open(run / "log.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps[0] == 10 and steps[-1] == 80 and 40 in steps
    assert all(b >= a for a, b in zip(steps, steps[1:]))  # one continuous learning curve
    assert json.loads((run / "summary.json").read_text())["steps"] == 80


def test_a_phi_of_other_settings_is_set_aside_and_trained_anew_on_the_same_graph(small_ds, tmp_path):
    """A run folder whose φ was trained with another latent dim (an earlier default) is named stale; its φ
    files move to earlier/<settings>/ whole, and φ trains anew on the run's own local metric and graph."""
    from plan2vec.train import TrainConfig, phi_stale_reason, set_phi_aside
    run = tmp_path / "run"
    base = ["--data", small_ds.root, "--out", run, "--obs", "state", "--vi.updates", "20", *TINY]
    _cli(base + ["--latent-dim", "3"])
    lm, graph = (run / "local_metric.pt").read_bytes(), (run / "graph.npz").read_bytes()
    cfg = TrainConfig(data=small_ds.root, out=run, obs="state", latent_dim=4)
    assert phi_stale_reason(run, cfg) == "latent_dim 3, not 4"
    assert phi_stale_reason(run, TrainConfig(data=small_ds.root, out=run, obs="state", latent_dim=3)) is None
    with pytest.raises(SystemExit, match=r"trained on obs='state', not 'image'"):
        phi_stale_reason(run, TrainConfig(data=small_ds.root, out=run, latent_dim=3))
    dest = set_phi_aside(run)
    assert dest == run / "earlier" / "reward=binary-variant=hard-latent_dim=3"
    assert np.load(dest / "node_latents.npy").shape[1] == 3 and (dest / "global_metric.pt").exists()
    assert json.loads((dest / "config.json").read_text())["config"]["latent_dim"] == 3
    assert not (run / "node_latents.npy").exists() and not (run / "checkpoint.pt").exists()
    assert phi_stale_reason(run, cfg) is None  # nothing to be stale
    _cli(base + ["--latent-dim", "4"])  # no --resume needed: the checkpoint went with the rest
    assert np.load(run / "node_latents.npy").shape[1] == 4
    assert (run / "local_metric.pt").read_bytes() == lm and (run / "graph.npz").read_bytes() == graph
    assert set_phi_aside(run) == run / "earlier" / "reward=binary-variant=hard-latent_dim=4"


@pytest.mark.parametrize("task", ["pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms"])
def test_value_map_goals_lie_in_free_space(task):
    """The value-map figure renders its 3 × 3 goals as states: each must be a free position (the ring's
    centre is a wall block; a goal there once crashed training at its last step)."""
    import sim
    from plan2vec.figures import goal_positions
    env = sim.make(task)
    try:
        g = goal_positions(env, 3)
        assert g.shape == (9, 2) and env.free_space(g).all(), g
        assert len(np.unique(g.round(3), axis=0)) == 9
    finally:
        env.close()


def test_heldout_pairs_on_a_large_graph_bound_the_search_matrix(small_ds, state_graph):
    """Above max_cells the pairs come from fewer searches (several goals per start); every pair is still
    connected, ≥ min_hops apart, with its exact hop count."""
    from scipy.sparse.csgraph import shortest_path
    val = small_ds.frames("val")
    n = state_graph.adj.shape[0]
    s, g, hops = heldout_pairs(state_graph.adj, val, n=120, min_hops=5, max_cells=4 * n)
    assert len(s) == 120 and (hops >= 5).all()
    assert len(np.unique(s)) < 40  # several goals per start (about 120 / 8 starts)
    d = shortest_path(state_graph.adj, unweighted=True, directed=False, indices=np.unique(s))
    row = {int(a): i for i, a in enumerate(np.unique(s))}
    assert all(d[row[int(a)], b] == h for a, b, h in zip(s, g, hops))
    small = heldout_pairs(state_graph.adj, val, n=120, min_hops=5)  # the small-graph rule: one goal per start
    assert len(np.unique(small[0])) > 80


def test_lazy_target_latents_equal_the_full_refresh(small_ds, state_graph, pairs, monkeypatch):
    """Above LAZY_CACHE_FROM nodes an epoch computes only the target latents it reads: the rows equal
    the full refresh's, the games read a fraction of the nodes, and training runs on them."""
    import plan2vec.train as tr
    vi = _vi(small_ds, state_graph, pairs, updates=60)
    full = vi.refresh_cache().copy()
    monkeypatch.setattr(tr, "LAZY_CACHE_FROM", 0)
    lazy = vi.refresh_cache()
    assert isinstance(lazy, tr.LazyLatents)
    idx = np.array([[0, 5], [7, 5]])
    np.testing.assert_allclose(lazy[idx], full[idx], rtol=1e-5, atol=1e-6)
    vi.play_round()
    read = int(lazy.have.sum())
    assert 0 < read < len(full)  # a game round reads part of the graph
    np.testing.assert_allclose(np.asarray(lazy), full, rtol=1e-5, atol=1e-6)  # evaluation completes it
    for _ in range(3):
        row = vi.run_epoch()
    assert np.isfinite(row["loss"]) and vi.step == 30


# ---------------------------------------------------------------------------------------------
# value iteration proper (plan2vec/value_sweeps.py)
def test_min_plus_sweeps_reach_the_exact_cost_to_go(state_graph, small_ds):
    from plan2vec.value_sweeps import goal_values, latent_values, min_plus_sweep
    cost, _ = edge_costs(state_graph.adj, "local_metric")
    tables = GraphTables(state_graph.adj, cost)
    goals = np.array([0, 500, 1700])
    exact = goal_values(tables.cost_csr, goals)  # Dijkstra: the fixed point
    assert exact.shape == (3, tables.n) and np.all(exact[np.arange(3), goals] == 0)
    # Bellman-Ford sweeps from a bad initial guess (all zeros) converge to the same values
    y = np.zeros((tables.n, 3), np.float32)
    for _ in range(400):
        y = min_plus_sweep(tables.cost_csr, y)
        y[goals, np.arange(3)] = 0
    fin = np.isfinite(exact.T)
    assert np.allclose(y[fin], exact.T[fin], rtol=1e-4, atol=1e-4)
    # one sweep is one Bellman backup: y1(x) = min over edges of cost + y0(x'), checked on 50 nodes by hand
    z = np.random.default_rng(0).normal(size=(tables.n, 4)).astype(np.float32)
    init = latent_values(z, goals)
    y1 = goal_values(tables.cost_csr, goals, sweeps=1, init=init)
    c = tables.cost_csr
    for x in range(0, tables.n, tables.n // 50):
        nb, cc = c.indices[c.indptr[x]:c.indptr[x + 1]], c.data[c.indptr[x]:c.indptr[x + 1]]
        for j, g in enumerate(goals):
            want = 0.0 if x == g else (cc + np.where(nb == g, 0.0, init[j, nb])).min()
            assert y1[j, x] == pytest.approx(want, rel=1e-5)
    # binary costs: the discounted fixed point is Σ_{k<hops} γ^k, what discounted sweeps converge to
    hop, _ = edge_costs(state_graph.adj, "binary")
    hop_tables = GraphTables(state_graph.adj, hop)
    disc = goal_values(hop_tables.cost_csr, goals, gamma=0.9)
    y = np.zeros((tables.n, 3), np.float32)
    for _ in range(400):
        y = min_plus_sweep(hop_tables.cost_csr, y, 0.9)
        y[goals, np.arange(3)] = 0
    fin = np.isfinite(disc.T)
    assert np.allclose(y[fin], disc.T[fin], rtol=1e-4, atol=1e-4) and disc[fin.T].max() < 10


def test_sweep_targets_train_phi_about_as_well_as_games(small_ds, state_graph, pairs):
    """Value iteration proper (targets for every node of 16 goals per epoch) against the planning game's
    targets along played paths, both 300 updates: the sweeps' φ beats the untrained φ by a wide margin and
    comes within 10 points of the games' (on the mazes the games lead: docs/PLAN2VEC_FIGURES.md)."""
    games = _vi(small_ds, state_graph, pairs, "binary", updates=300)
    before = games.evaluate(games.node_latents())["eval_success_plain"]
    _train(games)
    sweeps = _vi(small_ds, state_graph, pairs, "binary", updates=300, vi_targets="sweeps", gamma=1.0)
    _train(sweeps)
    g = games.evaluate(games.node_latents())["eval_success_plain"]
    s = sweeps.evaluate(sweeps.node_latents())["eval_success_plain"]
    assert s >= before + 0.3 and s >= g - 0.1, (before, g, s)


def test_budget_rule_grows_with_the_graph_in_whole_multiples():
    from plan2vec.train import budget_updates
    sizes = [1_000, 18_000, 90_000, 200_000, 300_000, 900_000, 4_000_000]
    got = [budget_updates(n) for n in sizes]
    assert got[:4] == [8000] * 4  # the rooms (18k nodes) and the 100k mazes keep the 8000 measured there
    assert got[5] == 24_000 and got[6] == 56_000
    assert all(a <= b for a, b in zip(got, got[1:])) and all(g % 8000 == 0 for g in got)
    # the hop range: graphs no wider than the medium maze's (36 hops) keep the node rule, wider ones get more
    assert [budget_updates(90_000, h) for h in (25, 36, 37)] == [8000, 8000, 8000]
    assert budget_updates(90_000, 61) == 14_000 and budget_updates(90_000, 72) == 16_000  # the large maze: 61
    assert budget_updates(900_000, 72) == 48_000 and all(budget_updates(90_000, h) % 2000 == 0 for h in range(1, 200))


def test_hop_range_measures_how_far_values_must_travel():
    from plan2vec.planning_game import hop_range

    def path(n):
        i = np.arange(n - 1)
        return sp.coo_matrix((np.ones(n - 1), (i, i + 1)), shape=(n, n)).tocsr()

    p = hop_range(path(101), sources=101)
    assert p["max"] == 100 and 85 <= p["p99"] <= 95 and 25 <= p["p50"] <= 40  # pairs d apart: ∝ n − d
    ring = path(100).tolil()
    ring[99, 0] = 1
    r = hop_range(ring.tocsr(), sources=100)
    assert r["max"] == 50 and r["p99"] <= 50  # closing the loop halves the range
    assert hop_range(path(101)) == hop_range(path(101))  # seeded sources: one graph, one budget
    with pytest.raises(ValueError, match="no nodes"):
        hop_range(sp.csr_matrix((0, 0)))
    with pytest.raises(ValueError, match="sources"):
        hop_range(path(5), sources=0)
