"""Closed-loop evaluation: fixed episodes, scoring, planners, servos, and the CLI end to end.

Numbers that must hold: the oracle planner with the oracle servo reaches ≥ 95% on pointmass-open
(scoring, episodes and servo are sound), random is far below, the episode set is identical when
regenerated, and planners over a "latent = state" fake run (a test fixture, never product code) reach
their goals.
"""
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import run_python

import sim
from collect.core import CollectConfig, collect
from collect.dataset import open_dataset
from eval import episodes as E
from eval.closed_loop import ClosedLoopConfig, evaluate
from eval.latents import LoadedRepresentation
from eval.models import GraphView, RunModels, faiss_search
from eval.oracle_graph import ground_truth_graph
from eval.planners import GOAL, GreedyPlanner, InterpPlanner, PlannerError, RandomPlanner, ShortestPathPlanner
from eval.scoring import EpisodeTracker, bootstrap_ci

ROOT = Path(__file__).resolve().parents[1]
CLI = ROOT / "eval" / "closed_loop.py"


@pytest.fixture(scope="session")
def open_ds(tmp_path_factory):
    out = collect(CollectConfig(task="pointmass-open", n=5000, seed=3), out=tmp_path_factory.mktemp("ev") / "open",
                  progress=False)
    return open_dataset(out)


# ---- episodes ------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ["pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms"])
def test_episode_files_follow_the_protocol(task):
    es = E.load(task)
    env = sim.make(task)
    assert es.seed == E.eval_seed(task) and es.seed >= E.EVAL_SEED_BASE  # never a collection seed (small ints)
    assert len(es.episodes) == 100 and [e.id for e in es.episodes] == list(range(100))
    for e in es.episodes:
        s, g = np.asarray(e.start["state"]), np.asarray(e.goal_state)
        assert env.free_space(s[:2]) and env.free_space(g[:2])
        assert e.optimal >= 0.15 and abs(e.optimal - env.geodesic(s, g)) < 1e-9
        assert e.budget == 100
    # starts and goals spread over the arena, not a corner
    xy = np.array([e.start["state"][:2] for e in es.episodes])
    assert xy.std(0).min() > 0.1


@pytest.mark.parametrize("task", [t for t in sim.task_ids() if sim.traits(t).family == "navigation"])
def test_dev_and_test_sets_are_disjoint_and_regenerate(task):
    """Every choice of setting is made on dev; the test set (reported) has its own seed and episodes."""
    test, dev = E.load(task), E.load(task, kind="dev")
    assert test.kind == "test" and dev.kind == "dev" and test.seed != dev.seed
    assert len(dev.episodes) == len(test.episodes) >= 100
    starts = {tuple(e.start["state"]) for e in test.episodes}
    assert not starts & {tuple(e.start["state"]) for e in dev.episodes}
    assert E.verify(dev, n=3) == [] and E.verify(test, n=3) == []
    # the graph clean-up's practice episodes: a third seed, disjoint from both; in the mazes anywhere in
    # free space, never OGBench's evaluation routes
    practice = E.load(task, kind="cleanup")
    assert practice.seed not in (test.seed, dev.seed) and len(practice.episodes) >= 100
    assert not starts & {tuple(e.start["state"]) for e in practice.episodes}
    assert all("ogbench_task" not in (e.extra or {}) for e in practice.episodes)
    assert E.verify(practice, n=3) == []


def test_episodes_regenerate_identically_and_images_match():
    es = E.load("pointmass-cmaze")
    assert E.verify(es, n=8) == []  # same states, specs, lengths and goal-image hashes
    a, b = E.generate("pointmass-cmaze", n=8), E.generate("pointmass-cmaze", n=8)
    assert a.fingerprint() == b.fingerprint()
    assert a.episodes == es.episodes[:8]


def test_episode_load_errors_name_the_file(tmp_path):
    with pytest.raises(E.EpisodeError, match="no evaluation episodes"):
        E.load("pointmass-open", path=tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(E.EpisodeError, match="bad.json"):
        E.load("pointmass-open", path=bad)


# ---- scoring -------------------------------------------------------------------------------
def test_tracker_spl_steps_and_improvement():
    tr = EpisodeTracker(task="pointmass-open", optimal=0.2, budget=10, start_state=np.zeros(4), start_distance=0.3)
    tr.start({"success": False})
    for x in (0.1, 0.2, 0.25):  # a path of 0.1 + 0.1 + 0.05 = 0.25 m
        tr.step({"state": np.array([x, 0, 0, 0]), "distance": 0.3 - x, "success": 0.3 - x < 0.04})
    assert not tr.done
    tr.step({"state": np.array([0.28, 0, 0, 0]), "distance": 0.02, "success": True})
    r = tr.record()
    assert r["success"] and tr.done and r["steps"] == 4
    assert r["path_length"] == pytest.approx(0.28)
    # SPL's optimal length is that of reaching the 0.04 success disc: 0.2 − 0.04
    assert r["spl_optimal"] == pytest.approx(0.16) and r["spl"] == pytest.approx(0.16 / 0.28)
    assert r["improvement"] == pytest.approx((0.3 - 0.02) / 0.3)
    # a failure has SPL 0, and a path shorter than optimal caps SPL at 1
    f = EpisodeTracker(task="rope", optimal=3, budget=2, start_state=np.zeros(4), start_distance=0.1)
    f.start({"success": False})
    for _ in range(2):
        f.step({"state": np.zeros(4), "distance": 0.08, "success": False})
    assert f.done and f.record()["spl"] == 0 and f.record()["path_length"] == 2
    assert f.record()["improvement"] == pytest.approx(0.2)


def _naive_hierarchical(groups, n_boot, seed):
    """Seeds drawn with replacement, then one draw of episode ids shared by every drawn seed."""
    rng = np.random.default_rng(seed)
    stats = []
    for _ in range(n_boot):
        picks = rng.integers(0, len(groups), len(groups))
        e = rng.integers(0, len(groups[0]), len(groups[0]))
        stats.append(np.concatenate([groups[k][e] for k in picks]).mean())
    return np.quantile(stats, [0.025, 0.975])


def test_bootstrap_matches_direct_computation():
    rng = np.random.default_rng(1)
    groups = [rng.random(60) < p for p in (0.5, 0.6, 0.8)]
    mean, lo, hi = bootstrap_ci(groups, n_boot=4000, seed=0)
    assert mean == pytest.approx(np.concatenate(groups).mean())
    dlo, dhi = _naive_hierarchical(groups, 4000, 123)
    assert abs(lo - dlo) < 0.025 and abs(hi - dhi) < 0.025
    # three identical seeds carry no more information than one: the interval does not shrink
    one = bootstrap_ci([groups[0]], n_boot=4000, seed=0)
    three = bootstrap_ci([groups[0]] * 3, n_boot=4000, seed=0)
    assert three[2] - three[1] == pytest.approx(one[2] - one[1], abs=0.01)
    # episodes are matched by id across seeds: {id: value} dicts in any order give the same interval
    as_dicts = [dict(reversed(list(enumerate(g.astype(float))))) for g in groups]
    assert bootstrap_ci(as_dicts, n_boot=4000, seed=0) == pytest.approx((mean, lo, hi))
    # pooled (non-hierarchical) bootstrap of a proportion ≈ the normal interval p ± 1.96 sqrt(p(1-p)/n)
    x = rng.random(400) < 0.7
    m, lo, hi = bootstrap_ci([x], n_boot=4000, seed=0, hierarchical=False)
    half = 1.96 * np.sqrt(m * (1 - m) / len(x))
    assert abs((hi - lo) / 2 - half) < 0.01
    assert bootstrap_ci([[np.nan]])[0] != bootstrap_ci([[np.nan]])[0]  # NaN when nothing is finite


# ---- planners on a fixture graph -----------------------------------------------------------
def _grid_graph(n=15):
    """n×n 4-connected grid; node latent = its (x, y) (a perfect global metric for this graph)."""
    import scipy.sparse as sp
    idx = np.arange(n * n).reshape(n, n)
    a = np.r_[idx[:, :-1].ravel(), idx[:-1, :].ravel()]
    b = np.r_[idx[:, 1:].ravel(), idx[1:, :].ravel()]
    adj = sp.coo_matrix((np.ones(2 * len(a)), (np.r_[a, b], np.r_[b, a])), shape=(n * n,) * 2).tocsr()
    xy = np.stack(np.unravel_index(np.arange(n * n), (n, n)), 1).astype(np.float32)
    return GraphView(adj=adj, frames=np.arange(n * n)), xy


def _walk(planner, start, goal, limit=100):
    planner.begin(goal)
    node, path = start, [start]
    for _ in range(limit):
        nxt = planner.next(node)
        if nxt == GOAL:
            return path + [goal]
        node = nxt
        path.append(node)
    return path


@pytest.mark.parametrize("make,hops", [
    (lambda g, z: GreedyPlanner(g, z, "plan2vec-greedy"), (28, 28)),
    (lambda g, z: ShortestPathPlanner(g, "dijkstra"), (28, 28)),
    (lambda g, z: InterpPlanner(g, z, step=1.0), (14, 16)),  # snaps along the diagonal: not graph hops
])
def test_planners_follow_shortest_paths_on_a_grid(make, hops):
    g, z = _grid_graph()
    path = _walk(make(g, z), 0, 15 * 15 - 1)
    assert path[-1] == 15 * 15 - 1
    n = len(dict.fromkeys(path)) - 1  # distinct waypoints after the start
    assert hops[0] <= n <= hops[1], path  # Manhattan distance 28: every greedy/Dijkstra step makes progress


def test_dijkstra_goes_round_a_wall_where_greedy_euclid_gets_stuck():
    import scipy.sparse as sp
    g, z = _grid_graph(9)
    A = g.adj.tolil()
    wall = [np.ravel_multi_index((4, c), (9, 9)) for c in range(0, 8)]  # row 4 blocked except column 8
    for w in wall:
        for nb in list(A.rows[w]):
            A[w, nb] = 0
            A[nb, w] = 0
    adj = sp.csr_matrix(A)
    adj.eliminate_zeros()
    g = GraphView(adj=adj, frames=g.frames)
    start, goal = np.ravel_multi_index((2, 0), (9, 9)), np.ravel_multi_index((6, 0), (9, 9))
    path = _walk(ShortestPathPlanner(g, "dijkstra"), start, goal)
    assert path[-1] == goal and len(path) - 1 == 2 + 8 + 8 + 2  # round the end of the wall
    greedy = _walk(GreedyPlanner(g, z, "plan2vec-greedy"), start, goal, limit=40)
    assert greedy[-1] != goal  # Euclidean latents are not a cost-to-go in a maze
    # learning V as it goes (LRTA*), the same greedy walk fills the dead end and leaves it round the wall
    lrta = GreedyPlanner(g, z, "plan2vec-greedy", lrta=True)
    assert lrta.hop == pytest.approx(1.0)  # the grid's latent edge length
    walked = _walk(lrta, start, goal, limit=200)
    assert walked[-1] == goal, walked
    assert len(walked) - 1 <= 150, len(walked)  # measured 114 (dijkstra: 20): it fills the whole basin above the wall first
    assert lrta.raised  # it learned on the way ...
    lrta.begin(goal)
    assert lrta.raised == {}  # ... for this episode only
    # least-visited first (φ's graph-planning rule while an unvisited neighbour exists), it explores the
    # basin, backs out of its dead ends instead of oscillating, and leaves round the wall
    norevisit = GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True)
    walked = _walk(norevisit, start, goal, limit=200)
    assert walked[-1] == goal, walked
    assert len(walked) - 1 <= 100, len(walked)  # measured 64 (LRTA*: 114, dijkstra: 20)
    norevisit.begin(goal)
    assert norevisit.visits == {}  # memory of one episode only


def test_avoiding_revisits_prefers_the_least_visited_neighbour():
    g, z = _grid_graph(5)
    p = GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True)
    p.begin(24)  # the far corner: from node 0 both neighbours (1 and 5) bring V down alike
    p.visits = {1: 3, 5: 1}
    assert p.next(0) == 5  # fewer visits wins ...
    p.visits = {1: 2, 5: 2, 0: 1}
    assert p.next(0) in (1, 5)  # ... and among equals the smaller V (a dead end backs out, not stops)
    assert p.visits[0] == 2  # the node it stood on counts
    copy_ = __import__("copy").copy(p)  # the lockstep's shallow copies: begin gives each its own memory
    copy_.begin(24)
    copy_.next(12)
    assert copy_.visits.get(12) == 1 and 12 not in p.visits
    # 'chain' marks every node a decision chained through; 'stood' only the node the agent stood on, so a
    # waypoint the servo never reached is as fresh at the next decision as before
    for memory, marked in (("chain", {0, 5, 10}), ("stood", {0})):
        q = GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True, revisit_memory=memory, min_separation=1.5,
                          separation=lambda c, nodes: np.abs(np.asarray(nodes) // 5 - c // 5) + np.abs(np.asarray(nodes) % 5 - c % 5))
        q.begin(20)  # straight down the first column: 0 → 5 → 10 is one decision's chain (2 hops ≥ 1.5)
        q.next(0)
        assert set(q.visits) == marked, (memory, q.visits)
    # 'entered': a decision that finds the agent on the node of the last one (the servo did not move it) adds nothing
    q = GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True, revisit_memory="entered")
    q.begin(24)
    for node in (0, 0, 0, 1, 0):
        q.next(node)
    assert q.visits == {0: 2, 1: 1}
    # revisit_release: within 2 edge lengths of the goal (in the latents) the memory is set aside
    for release, expect in ((0.0, 17), (2.0, 23)):
        q = GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True, revisit_memory="stood", revisit_release=release)
        q.begin(24)
        q.visits = {23: 5}  # next to the goal, visited often: the memory sends the walk to 17, the release to 23
        assert q.next(22) == expect, release
    with pytest.raises(PlannerError, match="revisit_release"):
        GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True, revisit_release=-1.0)
    with pytest.raises(PlannerError, match="revisit_memory"):
        GreedyPlanner(g, z, "plan2vec-greedy", avoid_revisits=True, revisit_memory="both")


def test_dijkstra_routes_round_banned_nodes_and_searches_only_when_bans_change():
    g, _ = _grid_graph(5)
    p = ShortestPathPlanner(g, "dijkstra", weight="hops")
    p.begin(4)  # (0, 4): straight along the first row from node 0
    assert p.next(0) == 1 and p.searches == 1
    assert p.next(0) == 1 and p.searches == 1  # same bans: the episode's one search is reused
    p.banned = {1}
    assert p.next(0) == 5 and p.searches == 2  # round the banned node, after one more search
    assert np.isinf(p.dist[1]) and p.dist[0] == 6  # down, along row 1, back up: 1 + 4 + 1 hops
    assert g.adj[0, 1] == 1  # the graph itself is untouched


def test_min_separation_chains_past_near_duplicates():
    g, z = _grid_graph()
    sep = lambda c, nodes: np.linalg.norm(z[np.asarray(nodes)] - z[c], axis=1)
    p = ShortestPathPlanner(g, "dijkstra", separation=sep, min_separation=2.5)
    p.begin(14)
    assert p.next(0) == 3  # three hops chained to be ≥ 2.5 away
    r = RandomPlanner(g, seed=0)
    r.begin(224)
    assert all(g.is_neighbour(5, r.next(5)) for _ in range(20))


def _trap_walk(escape_on, limit=60):
    """The closed loop's call order on a grid 'world' whose servo cannot enter trap nodes (a corner the
    graph's edges cut: the agent pushes into the wall and its image stops changing)."""
    from eval.rollout import StuckEscape
    g, z = _grid_graph(9)
    traps = {int(np.ravel_multi_index(rc, (9, 9))) for rc in ((4, 4), (3, 5))}  # on the greedy path and its detour
    start, goal = int(np.ravel_multi_index((4, 0), (9, 9))), int(np.ravel_multi_index((4, 8), (9, 9)))
    p = GreedyPlanner(g, z, "plan2vec-greedy")
    esc = StuckEscape(p, step_change=1.0, window=3, change=0.25) if escape_on else None
    if esc:
        esc.reset()
    p.begin(goal)
    node = start
    for t in range(limit):
        obs = np.zeros((9, 9), np.float32)
        obs[np.unravel_index(node, (9, 9))] = 255.0  # the agent's image
        if esc:
            esc.update(obs)
        wp = p.next(node)
        if esc:
            esc.targeted(wp)
        if wp == GOAL:
            return True, t, esc
        if wp not in traps:
            node = wp
    return False, limit, esc


def test_stuck_escape_bans_the_waypoints_the_agent_cannot_reach():
    ok, _, _ = _trap_walk(escape_on=False)
    assert not ok  # greedy keeps choosing the trap in front of it: pinned until the budget ends
    ok, steps, esc = _trap_walk(escape_on=True)
    assert ok and steps < 30, steps  # 8 hops + two detours + two stuck windows of 3
    assert esc.detections == 2 and esc.planner.banned == {40, 32}  # exactly the two traps
    # GOAL is never banned; every node banned → the planner falls back to all of them
    from eval.rollout import StuckEscape
    g, z = _grid_graph(3)
    p = GreedyPlanner(g, z, "plan2vec-greedy")
    e = StuckEscape(p, step_change=1.0)
    img = np.zeros((3, 3), np.float32)
    for n in (1, GOAL, 3):
        e.update(img)
        e.targeted(n)
    e.update(img)
    assert p.banned == {1, 3} and e.detections == 1
    p.banned = set(range(9))
    p.begin(8)
    assert p.next(0) in (1, 3)
    e.reset()
    assert p.banned == set() and e.detections == 0
    with pytest.raises(ValueError, match="window"):
        StuckEscape(p, 1.0, window=0)


# ---- closed loop with the oracle ----------------------------------------------------------
def _run_cli(args, timeout=900):
    return run_python([CLI, *args], timeout=timeout)


def test_oracle_reaches_95_percent_and_random_is_far_below(open_ds, tmp_path):
    res = tmp_path / "results"
    out = _run_cli(["--task", "pointmass-open", "--methods", "oracle", "random", "--servos", "oracle", "--references",
                    "--no-prepare", "--data", str(open_ds.root), "--results", str(res), "--gifs", "1", "--no-progress"])
    files = {m: next((res / "pointmass-open").glob(f"{m}--oracle--*.jsonl")) for m in ("oracle", "random")}
    recs = {m: [json.loads(l) for l in p.read_text().splitlines()] for m, p in files.items()}
    assert len(recs["oracle"]) == 100
    so = np.mean([r["success"] for r in recs["oracle"]])
    sr = np.mean([r["success"] for r in recs["random"]])
    assert so >= 0.95, so
    assert sr <= 0.3 and so - sr >= 0.6, (so, sr)
    o = recs["oracle"]
    assert all(r["graph"] == "ground-truth" and r["servo"] == "oracle" for r in o)
    assert np.mean([r["spl"] for r in o]) > 0.8
    assert all(r["steps"] <= 100 and (r["final_distance"] < 0.04) == r["success"] for r in o)
    assert all(r["goal_image_match"] for r in o)
    assert all(len(r["plan_ms_all"]) == r["steps"] for r in o)
    summary = json.loads((files["oracle"].parent / (files["oracle"].stem + ".summary.json")).read_text())
    assert summary["success"] == pytest.approx(so) and summary["config"]["methods"] == ["oracle", "random"]
    assert (res / "pointmass-open" / "gifs" / f"{files['oracle'].stem}--ep0.gif").stat().st_size > 1000
    assert "| oracle | oracle |" in out.stdout
    # a second call reuses the complete result files
    again = _run_cli(["--task", "pointmass-open", "--methods", "oracle", "--servos", "oracle", "--references",
                      "--no-prepare", "--data", str(open_ds.root), "--results", str(res), "--gifs", "0",
                      "--no-progress"])
    assert "reusing it" in again.stdout


def _without_times(recs):
    return [{k: v for k, v in r.items() if not (k.endswith("_ms") or "_ms_" in k or k.startswith("plan_ms"))}
            for r in recs]


def test_evaluation_processes_write_the_same_records_as_one(open_ds, tmp_path):
    """--eval-workers 2 splits the jobs over two processes; every record but its timings is the same."""
    got = {}
    for w in (1, 2):
        res = tmp_path / f"w{w}"
        out = _run_cli(["--task", "pointmass-open", "--methods", "oracle", "random", "--servos", "oracle",
                        "--references", "--no-prepare", "--data", str(open_ds.root), "--results", str(res),
                        "--gifs", "0", "--episodes", "12", "--no-progress", "--eval-workers", str(w)])
        assert ("with 2 processes" in out.stdout) == (w == 2), out.stdout[-2000:]
        assert "reusing it" not in out.stdout  # what its processes just wrote is not reported as reused
        files = sorted((res / "pointmass-open").glob("*.jsonl"))
        got[w] = {p.name: _without_times([json.loads(l) for l in p.read_text().splitlines()]) for p in files}
        assert "| oracle | oracle |" in out.stdout and "| random | oracle |" in out.stdout
    assert set(got[1]) == set(got[2]) and len(got[1]) == 2
    for name in got[1]:
        assert got[1][name] == got[2][name], name
        assert len(got[2][name]) == 12
    # one file removed: the processes redo it alone; only the file that was complete before is "reused"
    res = tmp_path / "w2"
    (gone,) = (res / "pointmass-open").glob("random--*.jsonl")
    gone.unlink()
    out = _run_cli(["--task", "pointmass-open", "--methods", "oracle", "random", "--servos", "oracle", "--references",
                    "--no-prepare", "--data", str(open_ds.root), "--results", str(res), "--gifs", "0",
                    "--episodes", "12", "--no-progress", "--eval-workers", "2"])
    reused = [l for l in out.stdout.splitlines() if "reusing it" in l]
    assert len(reused) == 1 and "/oracle--" in reused[0], reused
    assert [json.loads(l) for l in gone.read_text().splitlines()] and \
        _without_times([json.loads(l) for l in gone.read_text().splitlines()]) == got[2][gone.name]


def test_eval_workers_auto_is_one_for_short_or_large_evaluations():
    from eval.evaluation import eval_workers
    cfg = ClosedLoopConfig()
    assert eval_workers(cfg, n_jobs=3, n_episodes=10, frames=20000) == 1  # 30 episodes: not worth a spawn
    assert eval_workers(cfg, n_jobs=3, n_episodes=100, frames=20000) == 1  # 300: the loading would eat the gain
    assert eval_workers(cfg, n_jobs=1, n_episodes=100, frames=20000) == 1  # one job
    assert eval_workers(cfg, n_jobs=20, n_episodes=100, frames=20000) == min(os.cpu_count() or 1, 20)
    assert eval_workers(cfg, n_jobs=20, n_episodes=100, frames=1_000_000) == 1  # each process holds the models
    assert eval_workers(ClosedLoopConfig(eval_workers=3), n_jobs=2, n_episodes=5, frames=10) == 2
    with pytest.raises(ValueError, match="--eval-workers -1"):
        eval_workers(ClosedLoopConfig(eval_workers=-1), n_jobs=2, n_episodes=100, frames=10)


# ---- a "latent = state" fake run (test fixture only) --------------------------------------
def _centroid_positions(env, images):
    """Position of the (orange) mass from its pixels: the fixture's stand-in for learned encoders."""
    imgs = np.asarray(images).astype(np.int32)
    mask = (imgs[..., 0] > 150) & (imgs[..., 0] > imgs[..., 2] + 60)
    rows, cols = np.mgrid[0:imgs.shape[1], 0:imgs.shape[2]]
    n = np.maximum(mask.sum((1, 2)), 1)
    col = (mask * (cols + 0.5)).sum((1, 2)) / n
    row = (mask * (rows + 0.5)).sum((1, 2)) / n
    p0, p1 = env.world_to_pixel(np.zeros(2)), env.world_to_pixel(np.array([0.1, 0.1]))
    sx, sy = (p1 - p0) / 0.1
    return np.stack([(col - p0[0]) / sx, (row - p0[1]) / sy], 1).astype(np.float32)


def fake_run(env, ds, scale=0.02):
    """RunModels whose encoders read the position off the image: embedding = φ = VAE z = position / scale."""
    frames = ds.frames("train")
    gt = ground_truth_graph(env, ds, frames)
    emb = np.asarray(ds.states[frames][:, :2] / scale, dtype=np.float32)
    coo = gt.adj.tocoo()
    import scipy.sparse as sp
    f = np.linalg.norm(emb[coo.row] - emb[coo.col], axis=1) + 1e-6
    graph = GraphView(adj=sp.csr_matrix((f, (coo.row, coo.col)), shape=gt.adj.shape), frames=frames, embeddings=emb)
    enc = lambda obs: _centroid_positions(env, obs) / scale
    reps = {n: LoadedRepresentation(n, emb, enc, identity={"name": n, "source": "test", "config_hash": "fake",
                                                           "files_hash": "fake"}) for n in ("plan2vec", "vae")}
    return RunModels(graph=graph, local_encode=enc, local_score=lambda a, b: np.linalg.norm(a - b, axis=1),
                     neighbour_threshold=1.5, search=faiss_search(emb), reps=reps,
                     variant={"reward": "binary", "seed": 0}, step_scale=gt.step_scale / scale)


def test_centroid_fixture_reads_positions(open_ds):
    env = sim.make("pointmass-open")
    idx = np.arange(0, len(open_ds), 97)
    err = np.linalg.norm(_centroid_positions(env, open_ds.images[idx]) - open_ds.states[idx][:, :2], axis=1)
    assert np.median(err) < 0.008  # under a pixel (0.0106 m), far under the 0.04 success radius


def test_learned_planners_with_fake_run_and_oracle_servo(open_ds, tmp_path):
    env = sim.make("pointmass-open")
    models = fake_run(env, open_ds)
    cfg = ClosedLoopConfig(methods=("plan2vec/greedy", "plan2vec/interp", "dijkstra", "vae/greedy"), servos=("oracle",),
                           task="pointmass-open", references=(), episodes=25, results=tmp_path, gifs=0, progress=False,
                           name="fake")
    out = {s["method"]: s for s in evaluate(cfg, open_ds.root, None, None, models=models)}
    for m in ("plan2vec/greedy", "plan2vec/interp", "dijkstra", "vae/greedy"):
        assert out[m]["success"] >= 0.9, (m, out[m]["success"])
        assert out[m]["records"][0]["graph"] == "local-metric"
        assert np.mean([r["stuck_detections"] for r in out[m]["records"]]) < 1  # the open room: rarely stuck
    # dijkstra searches once per episode (again only when bans change): at most 1 + detections searches
    for r in out["dijkstra"]["records"]:
        assert 1 <= r["searches"] <= 1 + r["stuck_detections"]
    # the files are named by the hash of each result's identity; the record says what it is
    files = sorted((tmp_path / "pointmass-open").glob("dijkstra--oracle--*.jsonl"))
    assert len(files) == 1
    rec = json.loads(files[0].read_text().splitlines()[0])
    assert rec["identity"]["method"] == "dijkstra" and rec["identity"]["servo"]["name"] == "oracle"
    assert files[0].stem.endswith(rec["result_key"])


# ---- rope (PyBullet) -----------------------------------------------------------------------
def _rope_available():
    try:
        sim.make("rope").close()
        return True
    except Exception:
        return False


@pytest.mark.skipif(not _rope_available(), reason="the rope task (PyBullet) is not available")
def test_rope_episodes_and_closed_loop_through_the_task_api(tmp_path, monkeypatch):
    env = sim.make("rope")
    es = E.generate("rope", n=2, env=env)
    assert E.generate("rope", n=1, env=env).episodes[0] == es.episodes[0]  # deterministic
    for e in es.episodes:
        m = e.extra["goal_moves"]
        assert 2 <= m <= 6 and e.budget == 3 * m and e.optimal == m
        assert e.start_distance >= 2 * env.success_threshold
        assert E.image_sha256(E.goal_image(env, e)) == e.goal_image_sha256  # the goal spec replays exactly
    ds = open_dataset(collect(CollectConfig(task="rope", n=25, seed=5), out=tmp_path / "rope", progress=False))
    cfg = ClosedLoopConfig(task="rope", methods=("oracle", "random"), servos=("oracle",), references=(),
                           results=tmp_path / "res", gifs=1, progress=False)
    drawn = []
    def counted(env, ep, _draw=E.goal_image):
        drawn.append(ep.id)
        return _draw(env, ep)
    monkeypatch.setattr(E, "goal_image", counted)
    out = {s["method"]: s for s in evaluate(cfg, ds.root, None, None, episode_set=es)}
    assert sorted(drawn) == [0, 1]  # each goal drawn once for both jobs
    # the second job, with the first job's goal images, has the records of that job run alone
    alone = evaluate(dataclasses.replace(cfg, methods=("random",), results=tmp_path / "alone"), ds.root, None, None,
                     episode_set=es)[0]
    assert _without_times(alone["records"]) == _without_times(out["random"]["records"])
    for s in out.values():
        for r in s["records"]:
            assert r["steps"] <= r["budget"]
            assert r["success"] == (r["final_distance"] < env.success_threshold) or r["invalid"]
            assert np.isfinite(r["improvement"]) and r["path_length"] == r["steps"]
    # the oracle controller toward the waypoints' states brings the rope closer to its goal
    assert np.mean([r["improvement"] for r in out["oracle"]["records"]]) > 0.2
    # its two episodes ran side by side (a rope world each, reset by rebuilding and replaying): one at a
    # time gives the same records
    assert out["oracle"]["lockstep"]["batch"] == 2 and out["random"]["lockstep"]["batch"] == 1
    seq = evaluate(dataclasses.replace(cfg, methods=("oracle",), eval_batch=1, gifs=0, results=tmp_path / "seq"),
                   ds.root, None, None, episode_set=es)[0]
    assert seq["lockstep"]["batch"] == 1 and _without_times(seq["records"]) == _without_times(out["oracle"]["records"])
    assert list((tmp_path / "res" / "rope" / "gifs").glob("oracle--oracle--*--ep0.gif"))


# ---- end to end through the CLI -------------------------------------------------------------
def test_end_to_end_cli_on_a_tiny_data_set(tmp_path):
    """Collect, train (tiny budgets), train the inverse model, evaluate every method: the files and
    fields the leaderboard needs exist, every record names its servo, timings are recorded."""
    res = tmp_path / "results"
    out = _run_cli(["--task", "pointmass-open", "--data", str(tmp_path / "data"), "--collect-missing", "--frames",
                    "1500", "--run", str(tmp_path / "run"),
                    "--train-args=--local-metric.steps 60 --vi.updates 50 --no-figures", "--rep-args", "vae=--steps 20",
                    "--inverse.steps", "40", "--episodes", "2", "--gifs", "1", "--results", str(res), "--no-progress",
                    "--eval-workers", "2"],  # the trained models load in each evaluation process
                   timeout=1200)
    assert "with 2 processes" in out.stdout
    for f in ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy", "inverse_model.pt"):
        assert (tmp_path / "run" / f).exists(), f
    vae_dirs = list((tmp_path / "run" / "reps").glob("vae-*-s0"))
    assert len(vae_dirs) == 1 and (vae_dirs[0] / "vae.pt").exists() and (vae_dirs[0] / "representation.json").exists()
    task = res / "pointmass-open"
    by_method = {}
    for p in task.glob("*.jsonl"):
        recs = [json.loads(l) for l in p.read_text().splitlines()]
        by_method[(recs[0]["method"], recs[0]["servo"])] = recs
    for m in ("plan2vec/greedy", "plan2vec/interp", "dijkstra", "vae/greedy", "oracle", "random"):
        recs = by_method[(m, "learned")]
        assert len(recs) == 2 and all(r["servo"] == "learned" and r["method"] == m for r in recs)
        assert all(len(r["plan_ms_all"]) == r["decisions"] == r["steps"] for r in recs)
        assert all(r["data_frames"] == 1500 and r["code"]["eval"] for r in recs)
        assert recs[0]["graph"] == ("ground-truth" if m == "oracle" else "local-metric")
        assert recs[0]["seeds"]["data"] == 0 and recs[0]["seeds"]["local_metric"] == 0
        assert recs[0]["machine"]["eval"]["cpu"] and recs[0]["machine"]["eval"]["numpy"]  # numerics depend on them
        if m != "oracle":
            assert recs[0]["machine"]["train"]["cpu"] == recs[0]["machine"]["eval"]["cpu"]
    assert ("oracle", "oracle") in by_method
    assert by_method[("vae/greedy", "learned")][0]["train_seconds"] > 0
    assert list((task / "gifs").glob("plan2vec-greedy--learned--*--ep0.gif"))
    timing = json.loads((task / "closed_loop--seed0.timing.json").read_text())
    assert {"collect", "train", "rep:vae", "inverse_model", "evaluate"} <= set(timing["seconds"])
    assert "| plan2vec/greedy | learned |" in out.stdout


def test_the_ground_truth_graph_is_the_same_from_the_k_d_tree(open_ds, monkeypatch):
    """Large data sets build the oracle graph with a k-d tree instead of a flat O(N²) search: the same
    edges but for near-ties of the 17th candidate (faiss ranks in float32: 40 of 84 670 entries here)
    and the same nearest nodes for a query."""
    import eval.oracle_graph as og
    env = sim.make("pointmass-open")
    frames = open_ds.frames("train")
    flat = ground_truth_graph(env, open_ds, frames)
    monkeypatch.setattr(og, "KDTREE_FROM", 0)
    tree = ground_truth_graph(env, open_ds, frames)
    assert tree.state_index.tree is not None and flat.state_index.tree is None
    assert (flat.adj != tree.adj).nnz <= 1e-3 * flat.adj.nnz and flat.adj.nnz > 10 * len(frames)
    q = open_ds.states[frames[:50]] + 0.003
    np.testing.assert_array_equal(flat.state_index.search(q, 3)[1], tree.state_index.search(q, 3)[1])


def test_the_cached_ground_truth_graph_is_the_built_one_and_a_corrupt_cache_is_rebuilt(open_ds, tmp_path, capsys):
    env = sim.make("pointmass-open")
    frames = open_ds.frames("train")[::2]
    built = ground_truth_graph(env, open_ds, frames)
    first = ground_truth_graph(env, open_ds, frames, cache_dir=tmp_path)
    (cached,) = tmp_path.glob("ground_truth_graph-*.npz")
    again = ground_truth_graph(env, open_ds, frames, cache_dir=tmp_path)
    for g in (first, again):
        assert (g.adj != built.adj).nnz == 0 and np.array_equal(g.adj.data, built.adj.data)
        assert np.array_equal(g.adj.indices, built.adj.indices) and np.array_equal(g.frames, built.frames)
        assert g.radius == built.radius and g.step_scale == built.step_scale
        q = open_ds.states[frames[:20]] + 0.004
        np.testing.assert_array_equal(g.state_index.search(q, 3)[1], built.state_index.search(q, 3)[1])
    other = ground_truth_graph(env, open_ds, frames[:-1], cache_dir=tmp_path)  # another node set: its own file
    assert other.n_nodes == len(frames) - 1 and len(list(tmp_path.glob("ground_truth_graph-*.npz"))) == 2
    cached.write_bytes(b"not an npz")
    rebuilt = ground_truth_graph(env, open_ds, frames, cache_dir=tmp_path)
    assert f"{cached}: unreadable" in capsys.readouterr().out
    assert (rebuilt.adj != built.adj).nnz == 0 and np.load(cached)["indptr"].shape == (len(frames) + 1,)


# ---- graph clean-up (eval/cleanup.py) -------------------------------------------------------
def test_without_edges_drops_both_directions_and_nothing_else():
    from eval.cleanup import without_edges
    g, _ = _grid_graph(5)
    c = without_edges(g, [(0, 1), (7, 12)])
    assert c.n_nodes == g.n_nodes and c.adj.nnz == g.adj.nnz - 4
    assert not c.is_neighbour(0, 1) and not c.is_neighbour(1, 0) and not c.is_neighbour(12, 7)
    assert (c.adj != c.adj.T).nnz == 0 and c.is_neighbour(0, 5) and g.is_neighbour(0, 1)  # the input untouched
    assert without_edges(g, []).adj.nnz == g.adj.nnz


def test_stuck_escape_names_the_edges_of_the_stuck_chains():
    from eval.rollout import StuckEscape
    g, z = _grid_graph(5)
    p = ShortestPathPlanner(g, "dijkstra", weight="hops")
    e = StuckEscape(p, step_change=1.0, window=2)
    p.begin(4)
    img = np.zeros((3, 3), np.float32)
    for _ in range(2):
        e.update(img)
        e.targeted(p.next(0), p.chain)
    assert p.chain == [0, 1] and e.failed_edges == set()
    e.update(img)  # no change over the window: stuck on the chain 0 → 1
    assert e.detections == 1 and e.failed_edges == {(0, 1)} and p.banned == {1}
    e.reset()
    assert e.failed_edges == set()


@pytest.fixture(scope="module")
def cmaze_ds(tmp_path_factory):
    out = collect(CollectConfig(task="pointmass-cmaze", n=5000, seed=3), out=tmp_path_factory.mktemp("cm") / "cmaze",
                  progress=False)
    return open_dataset(out)


def _with_false_edges(models, ds, env, radius=0.06, n=None, seed=0):
    """The fake run's graph plus `n` (default all) pairs of nodes closer than `radius` whose segment passes
    through a wall, joined with their (short) latent distance: a local metric fooled by thin walls."""
    import dataclasses

    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    from plan2vec.graph import crosses_wall
    pos = np.asarray(ds.states[models.graph.frames][:, :2], dtype=np.float64)
    pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
    pairs = pairs[crosses_wall(pos[pairs[:, 0]], pos[pairs[:, 1]], env.walls)]
    if n is not None and n < len(pairs):
        pairs = pairs[np.sort(np.random.default_rng(seed).choice(len(pairs), n, replace=False))]
    emb = models.graph.embeddings
    f = np.linalg.norm(emb[pairs[:, 0]] - emb[pairs[:, 1]], axis=1) + 1e-6
    extra = sp.csr_matrix((np.r_[f, f], (np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]])),
                          shape=models.graph.adj.shape)
    graph = dataclasses.replace(models.graph, adj=(models.graph.adj + extra).tocsr())
    return dataclasses.replace(models, graph=graph), len(pairs)


def test_cleanup_removes_the_wall_crossing_edges_the_agent_gets_stuck_on(cmaze_ds, tmp_path):
    """A graph with false edges through the C-maze's walls: dijkstra (oracle servo) sends the agent into
    the wall; after practising on the clean-up episodes, the edges it got stuck on are gone and more test
    episodes succeed. The records say what the clean-up did, and its rows have their own protocol."""
    env = sim.make("pointmass-cmaze")
    models, n_false = _with_false_edges(fake_run(env, cmaze_ds), cmaze_ds, env, n=40)
    assert n_false == 40
    common = dict(task="pointmass-cmaze", methods=("dijkstra",), servos=("oracle",), references=(), episodes=30,
                  results=tmp_path, gifs=0, progress=False, name="fake")
    plain = evaluate(ClosedLoopConfig(**common), cmaze_ds.root, None, None, models=models)[0]
    clean = evaluate(ClosedLoopConfig(**common, cleanup=True, cleanup_episodes=60, cleanup_failures=1),
                     cmaze_ds.root, None, None, models=models)[0]
    info = clean["records"][0]["cleanup"]
    assert info["wall_crossing_before"] == n_false and info["episodes"] == 60
    assert info["wall_crossing_after"] <= 0.1 * n_false < info["edges_removed"]  # measured: 40 → 1 (129 removed)
    assert clean["success"] >= plain["success"] + 0.1, (plain["success"], clean["success"], info)  # 0.80 → 1.00
    # its row is named by the clean-up and the settings of it that differ from the defaults
    assert clean["protocol_hash"] != plain["protocol_hash"]
    assert clean["ablation"] == "cleanup-cleanup_episodes=60-cleanup_failures=1"
    assert clean["records"][0]["protocol"]["cleanup_failures"] == 1 and "cleanup" not in plain["protocol"]


def test_cleanup_settings_out_of_range_are_one_error_line(tmp_path):
    from eval.closed_loop import check_inputs
    for bad in ({"cleanup_failures": 0}, {"cleanup_episodes": 0}):
        with pytest.raises(SystemExit, match="--cleanup-failures must be >= 1"):
            check_inputs(ClosedLoopConfig(cleanup=True, results=tmp_path, **bad))


def test_escape_off_copies_only_the_episodes_whose_escape_never_fired(cmaze_ds, tmp_path):
    """The escape-off pass takes an episode from the complete escape-on result when no stuck window was
    detected there: its records equal those of simulating every episode (timings and provenance aside);
    episodes where the escape fired, and the random planner's (one generator across episodes), are
    simulated."""
    env = sim.make("pointmass-cmaze")
    models, _ = _with_false_edges(fake_run(env, cmaze_ds), cmaze_ds, env, n=40)
    common = dict(task="pointmass-cmaze", methods=("dijkstra", "random"), servos=("oracle",), references=(),
                  episodes=30, gifs=0, progress=False, name="fake")
    on = evaluate(ClosedLoopConfig(**common, results=tmp_path / "a"), cmaze_ds.root, None, None, models=models)
    derived = evaluate(ClosedLoopConfig(**common, results=tmp_path / "a", escape=False), cmaze_ds.root, None, None,
                       models=models)
    simulated = evaluate(ClosedLoopConfig(**common, results=tmp_path / "b", escape=False, derive_escape_off=False),
                         cmaze_ds.root, None, None, models=models)
    by = lambda sums: {s["method"]: s for s in sums}  # noqa: E731
    on, derived, simulated = by(on), by(derived), by(simulated)
    quiet = {r["episode"] for r in on["dijkstra"]["records"] if r["stuck_detections"] == 0}
    assert 5 <= len(quiet) <= 25, len(quiet)  # both kinds of episode occur (measured: 19 of 30 detect none)
    d = derived["dijkstra"]
    assert d["derived"] == {"from": on["dijkstra"]["result_key"], "episodes": len(quiet)}
    assert {r["episode"] for r in d["records"] if "derived_from" in r} == quiet
    assert "derived" not in simulated["dijkstra"] and "derived" not in on["dijkstra"]
    assert derived["random"]["derived"]["episodes"] == 0  # never copied
    drop = ("derived_from", "code", "code_version", "machine")
    for m in ("dijkstra", "random"):
        a = _without_times([{k: v for k, v in r.items() if k not in drop} for r in derived[m]["records"]])
        b = _without_times([{k: v for k, v in r.items() if k not in drop} for r in simulated[m]["records"]])
        assert a == b, m
        assert derived[m]["success"] == simulated[m]["success"] and derived[m]["result_key"] == simulated[m]["result_key"]
    # the escape changed the episodes it fired in: escape off is not escape on relabelled
    off = {r["episode"]: r for r in simulated["dijkstra"]["records"]}
    assert any(off[r["episode"]]["steps"] != r["steps"] for r in on["dijkstra"]["records"] if r["stuck_detections"])


def test_lrta_is_in_the_protocol_and_the_label_only_when_on():
    from eval.config import ClosedLoopConfig
    from eval.jobs import agent_key, agent_settings, settings_label
    off, on = ClosedLoopConfig(), ClosedLoopConfig(lrta=True)
    assert "lrta" not in agent_settings(off)  # the results made before the option keep their protocol hash
    assert agent_settings(on)["lrta"] is True and agent_key(on) != agent_key(off)
    assert settings_label("default", agent_settings(on)) == "lrta=True"  # an ablation row, not a second default



def test_avoid_revisits_is_a_greedy_planner_setting_recorded_only_when_on():
    import eval.jobs as jobs
    from eval.config import ClosedLoopConfig
    default = ClosedLoopConfig()
    assert default.avoid_revisits and default.revisit_release == 2.0 and default.revisit_memory == "chain"
    off, chain = ClosedLoopConfig(avoid_revisits=False), ClosedLoopConfig(revisit_release=0.0)
    assert jobs.agent_settings(default) == jobs.agent_settings(off)  # not the protocol: dijkstra's rows keep their hash
    # the memoryless walk records nothing: the greedy results made before the option read as it (LEGACY)
    assert jobs.planner_settings(off, "greedy") == {} == jobs.planner_settings(ClosedLoopConfig(avoid_revisits=False,
                                                                                                revisit_memory="stood"), "greedy")
    assert jobs.planner_settings(default, "greedy") == {"avoid_revisits": True, "revisit_release": 2.0} \
        == jobs.planner_settings(default, "gt-greedy") == jobs.default_planner_settings("greedy")
    assert jobs.planner_settings(chain, "greedy") == {"avoid_revisits": True}
    assert jobs.planner_settings(default, "dijkstra") == {"dijkstra_weight": "metric"}
    # a refinement is recorded only while it is on and not its legacy value ('chain', 0)
    stood = ClosedLoopConfig(revisit_memory="stood")
    assert jobs.planner_settings(stood, "greedy") == {"avoid_revisits": True, "revisit_memory": "stood",
                                                      "revisit_release": 2.0}
    # labels: the default walk is 'default'; the memoryless one (a record without the field, made before
    # it was the default, or with --no-avoid-revisits) is the ablation row 'avoid_revisits=False', its
    # release unsaid (it needs the memory on)
    assert jobs.setting_diffs({}, jobs.planner_settings(default, "greedy"), "greedy") == {}
    assert jobs.setting_diffs({}, {}, "greedy") == {"avoid_revisits": False}
    assert jobs.setting_diffs({}, {"avoid_revisits": True}, "greedy") == {"revisit_release": 0.0}
    assert jobs.setting_diffs({}, {"avoid_revisits": True, "revisit_memory": "stood"}, "greedy") == {
        "revisit_memory": "stood", "revisit_release": 0.0}
    assert jobs.settings_label("default", jobs.agent_settings(off), {}, "greedy") == "avoid_revisits=False"
    assert jobs.earlier_default_label("gt-greedy") == "avoid_revisits=False"
    assert jobs.setting_diffs({}, {"dijkstra_weight": "metric"}, "dijkstra") == {}  # other planners unaffected



def test_a_bad_revisit_release_is_an_error_before_anything_runs(tmp_path):
    from eval.closed_loop import check_inputs
    for bad in (-1.0, float("nan"), float("inf")):
        cfg = ClosedLoopConfig(task="pointmass-open", revisit_release=bad, data=tmp_path / "none", run=tmp_path / "run")
        with pytest.raises(SystemExit, match=f"--revisit-release {bad}: expected a finite number"):
            check_inputs(cfg)
    assert not (tmp_path / "none").exists() and not (tmp_path / "run").exists()


def test_a_capped_graph_names_its_node_set_in_the_privileged_planners_identity():
    from types import SimpleNamespace as NS
    from eval.jobs import identity
    from eval.models import _capped_nodes
    g = NS(frames=np.arange(0, 200, 2), params={"split_frames": 150})
    assert _capped_nodes(g) is not None and _capped_nodes(NS(frames=g.frames, params={})) is None
    assert _capped_nodes(NS(frames=np.arange(150), params={"split_frames": 150})) is None  # the whole split
    env = NS(success_threshold=0.05)
    es = NS(fingerprint=lambda: "fp", version=1, episodes=[NS(budget=10)], kind="test")
    cfg = ClosedLoopConfig(task="pointmass-open")

    def ident(planner, nodes):
        models = NS(graph_hash="g", capped_nodes=nodes)
        return identity(cfg, NS(name=planner, planner=planner), "oracle", env, es, models, None, None, "d")
    assert ident("oracle", None)["graph"] == {"kind": "ground-truth", "files_hash": None}  # keys as before
    assert ident("oracle", "abc")["graph"]["nodes"] == "abc"  # the node set the ground-truth graph is built on
    assert "nodes" not in ident("dijkstra", "abc")["graph"]  # the run's graph hash names it already


def test_planner_class_names_what_make_planner_builds():
    """The job order reads whether a planner's episodes are independent from its class, not its name."""
    from eval.planners import PLANNERS, Planner, PlannerError, RandomPlanner, ShortestPathPlanner, planner_class
    assert all(issubclass(planner_class(n), Planner) for n in PLANNERS)
    assert planner_class("random") is RandomPlanner and not planner_class("random").episode_independent
    assert planner_class("oracle") is ShortestPathPlanner and planner_class("dijkstra").episode_independent
    with pytest.raises(PlannerError, match="unknown planner 'astar'"):
        planner_class("astar")
