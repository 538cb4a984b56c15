"""The representation registry and the task traits: outside methods in one file, training without
ground-truth state, result identities that never reuse stale results, clear errors for bad input, and a
task registered under any id running the whole loop."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import run_python

import sim
from collect.core import CollectConfig, collect
from collect.dataset import open_dataset
from eval import episodes as E
from eval.closed_loop import ClosedLoopConfig, evaluate, prepare
from eval.jobs import identity, protocol, short_hash
from eval.methods import Method, MethodError, parse_method
from plan2vec.representation import RepresentationError, TrainingView, resolve

ROOT = Path(__file__).resolve().parents[1]
CLI = ROOT / "eval" / "closed_loop.py"
TINY_TRAIN = "--local-metric.steps 60 --vi.updates 40 --no-figures"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 1500-frame pointmass-open data set and a graph run trained with tiny budgets (in-process)."""
    root = tmp_path_factory.mktemp("reg")
    cfg = ClosedLoopConfig(task="pointmass-open", data=root / "data", collect_missing=True, frames=1500,
                           run=root / "run", methods=("plan2vec/greedy",), servos=("oracle",), references=(),
                           train_args=TINY_TRAIN, progress=False, threads=1)
    data, run, _, _ = prepare(cfg)
    return root, data, run


def _cli(args, timeout=600):
    return run_python([CLI, *args], ok=None, timeout=timeout)


# ---- names ---------------------------------------------------------------------------------
def test_method_names_and_old_aliases():
    assert parse_method("plan2vec/greedy") == Method("plan2vec", "greedy")
    assert parse_method("plan2vec-interp") == Method("plan2vec", "interp")  # the old names still parse
    assert parse_method("vae") == Method("vae", "greedy") and parse_method("dijkstra") == Method(None, "dijkstra")
    for bad, what in (("greedy", "needs a representation"), ("vae/astar", "unknown planner"),
                      ("nope", "unknown method"), ("vae/dijkstra", "needs no representation")):
        with pytest.raises(MethodError, match=what):
            parse_method(bad)


def test_registry_resolves_builtins_and_files(tmp_path):
    assert resolve("plan2vec").graph_run and not resolve("vae").graph_run
    spec = resolve(f"{ROOT / 'examples' / 'pixel_pca.py'}:PixelPCA")
    assert spec.name == "pixel-pca" and spec.config().components == 8
    with pytest.raises(RepresentationError, match="unknown representation"):
        resolve("no-such-method")
    f = tmp_path / "m.py"
    f.write_text("class Half:\n    name = 'half'\n")
    with pytest.raises(RepresentationError, match="has no attribute 'Other'"):
        resolve(f"{f}:Other")
    with pytest.raises(RepresentationError, match="lacks Config, train, load"):
        resolve(f"{f}:Half")
    with pytest.raises(RepresentationError, match="no such file"):
        resolve(f"{tmp_path / 'missing.py'}:X")


def test_training_view_holds_no_state(tiny):
    _, data, _ = tiny
    ds = open_dataset(data)
    view = TrainingView(ds)
    assert len(view) == len(ds) and view.images[3].shape == (64, 64, 3)
    assert np.array_equal(view.frames("val"), ds.frames("val"))
    for name in ("states", "ds", "root"):
        with pytest.raises(AttributeError, match="images, actions, episode ids and step indices only"):
            getattr(view, name)
    assert not any(np.shares_memory(np.asarray(v), ds.states) for v in (view.actions, view.episode_id, view.step_index))
    assert "state_dim" not in view.meta and set(view.meta) >= {"task", "image_size", "n_frames"}


# ---- identity and protocol -----------------------------------------------------------------
def test_changing_the_success_radius_changes_the_identity():
    """A result is reused (and pooled) only under the same protocol: another success radius, budget or
    stuck-escape setting gives another protocol hash, so another file and another row."""
    env = sim.make("pointmass-open")
    es = E.load("pointmass-open")
    cfg = ClosedLoopConfig(task="pointmass-open")
    m = Method(None, "dijkstra")
    a = identity(cfg, m, "oracle", env, es, None, None, None, "d")
    env.success_threshold = 0.05
    b = identity(cfg, m, "oracle", env, es, None, None, None, "d")
    env.success_threshold = 0.04
    c = identity(ClosedLoopConfig(task="pointmass-open", stuck_window=4), m, "oracle", env, es, None, None, None, "d")
    d = identity(cfg, m, "learned", env, es, None, None, "sha-one", "d")
    e = identity(cfg, m, "learned", env, es, None, None, "sha-two", "d")  # a retrained inverse model
    assert len({short_hash(x) for x in (a, b, c, d, e)}) == 5
    assert a["protocol_hash"] != b["protocol_hash"] != c["protocol_hash"]
    assert protocol(cfg, env, es)["success_threshold"] == 0.04


# ---- an outside method, end to end through the CLI ------------------------------------------
def test_outside_method_in_one_file_trains_evaluates_and_appears_in_the_leaderboard(tiny, tmp_path):
    root, data, run = tiny
    outside = tmp_path / "mine" / "pixel_pca.py"  # outside every package of the repository
    outside.parent.mkdir()
    shutil.copy(ROOT / "examples" / "pixel_pca.py", outside)
    res = tmp_path / "res"
    r = _cli(["--task", "pointmass-open", "--data", str(data), "--run", str(run), "--representation",
              f"{outside}:PixelPCA", "--methods", "dijkstra", "--servos", "oracle", "--references", "--episodes", "3",
              "--gifs", "0", "--results", str(res), "--no-progress", "--threads", "1"])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "| pixel-pca/greedy | oracle |" in r.stdout and "| pixel-pca/interp | oracle |" in r.stdout
    folder = next((run / "reps").glob("pixel-pca-*-s0"))
    info = json.loads((folder / "representation.json").read_text())
    assert info["source"] == f"{outside}:PixelPCA" and info["config"]["components"] == 8
    recs = [json.loads(l) for p in (res / "pointmass-open").glob("pixel-pca-greedy--*.jsonl")
            for l in p.read_text().splitlines()]
    assert len(recs) == 3 and recs[0]["identity"]["representation"]["name"] == "pixel-pca"
    assert recs[0]["identity"]["representation"]["files_hash"] and recs[0]["train_seconds"] is not None
    from eval.leaderboard import build, plot_methods
    rows = build(res, tmp_path / "lb", n_boot=100)
    assert {"pixel-pca/greedy", "pixel-pca/interp", "dijkstra"} <= {r["method"] for r in rows}
    assert "pixel-pca/greedy" in plot_methods(rows)
    assert "| pixel-pca/greedy | oracle |" in (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "pixel-pca/interp" in (tmp_path / "lb" / "leaderboard.csv").read_text()


BAD_METHODS = '''
from dataclasses import dataclass
import numpy as np

@dataclass
class C:
    """nothing"""

class Rep:
    def __init__(self, kind): self.kind = kind
    def encode(self, images):
        n = len(images)
        return np.zeros((n + 1, 2), np.float32) if self.kind == "shape" else np.full((n, 2), np.nan, np.float32)

class WrongShape:
    name = "wrong-shape"
    Config = C
    @staticmethod
    def train(view, out, config, seed): (out / "x").write_text("x")
    @staticmethod
    def load(out, device="cpu"): return Rep("shape")

class NotFinite(WrongShape):
    name = "not-finite"
    @staticmethod
    def load(out, device="cpu"): return Rep("nan")
'''


@pytest.mark.parametrize("args,what", [
    (["--methods", "nope/greedy"], "unknown representation 'nope'"),
    (["--methods", "plan2vec/astar"], "unknown planner 'astar'"),
    (["--representation", "{bad}:Missing"], "has no attribute 'Missing'"),
    (["--representation", "{bad}:WrongShape"], "encode of 4 images returned shape (5, 2)"),
    (["--representation", "{bad}:NotFinite"], "non-finite values"),
])
def test_bad_methods_are_one_error_line_and_nothing_is_written(tiny, tmp_path, args, what):
    _, data, run = tiny
    bad = tmp_path / "bad.py"
    bad.write_text(BAD_METHODS)
    res = tmp_path / "res"
    before = sorted(p.name for p in (run / "reps").glob("*")) if (run / "reps").exists() else []
    methods = [] if "--methods" in args else ["--methods", "dijkstra"]  # only the outside method trains
    r = _cli(["--task", "pointmass-open", "--data", str(data), "--run", str(run), "--servos", "oracle", "--references",
              "--episodes", "1", "--results", str(res), "--no-progress"] + methods + [a.format(bad=bad) for a in args])
    assert r.returncode != 0
    err = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(err) == 1 and what in err[0], r.stderr[-1500:]
    assert "Traceback" not in r.stderr
    assert not res.exists()  # no result written
    after = sorted(p.name for p in (run / "reps").glob("*")) if (run / "reps").exists() else []
    assert after == before  # no representation folder kept


def test_data_and_run_paths_are_checked_before_anything_runs(tmp_path):
    missing = tmp_path / "not-a-data-set"
    r = _cli(["--data", str(missing), "--run", str(missing)])
    assert r.returncode != 0 and "error:" in r.stderr and not missing.exists()
    r = _cli(["--data", str(missing), "--run", str(tmp_path / "run")])
    assert r.returncode != 0 and "does not exist" in r.stderr and not missing.exists()
    r = _cli(["--data", str(missing), "--run", str(missing / "run"), "--collect-missing"])
    assert r.returncode != 0 and "inside --data" in r.stderr and not missing.exists()


def test_a_truncated_checkpoint_is_one_error_line(tiny, tmp_path):
    _, data, run = tiny
    cut = tmp_path / "run"
    shutil.copytree(run, cut, ignore=shutil.ignore_patterns("reps", "eval_cache"))
    blob = (cut / "local_metric.pt").read_bytes()
    (cut / "local_metric.pt").write_bytes(blob[: len(blob) // 3])
    r = _cli(["--task", "pointmass-open", "--data", str(data), "--run", str(cut), "--methods", "dijkstra", "--servos",
              "oracle", "--references", "--episodes", "1", "--results", str(tmp_path / "res"), "--no-progress"])
    assert r.returncode != 0 and "Traceback" not in r.stderr
    err = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(err) == 1 and "local_metric.pt" in err[0] and "train" in err[0], r.stderr[-1500:]


# ---- a task under any id ---------------------------------------------------------------------
def test_a_layout_registered_without_the_pointmass_prefix_runs_the_whole_loop(tmp_path):
    """Every family rule (collection policy, episodes, SPL path cost, oracle graph, servo architecture)
    comes from the task's traits, never from its id."""
    from sim.pointmass import PointMassEnv
    sim.register("corridor-test", lambda **kw: PointMassEnv("cmaze", **kw), "C-maze under another id",
                 traits=sim.NAVIGATION)
    try:
        es = E.generate("corridor-test", n=3)
        # one worker: processes started for collection would not know a task registered at run time
        collect(CollectConfig(task="corridor-test", n=1500, seed=0, workers=1), out=tmp_path / "data", progress=False)
        assert len(es.episodes) == 3 and all(e.optimal >= 0.15 for e in es.episodes)
        cfg = ClosedLoopConfig(task="corridor-test", data=tmp_path / "data", collect_missing=True, frames=1500,
                               run=tmp_path / "run", methods=("plan2vec/greedy", "dijkstra", "oracle"),
                               servos=("learned",), references=("oracle--oracle",), train_args=TINY_TRAIN,
                               results=tmp_path / "res", gifs=0, progress=False, threads=1)
        cfg.inverse.steps = 30
        data, run, inv, _ = prepare(cfg)
        assert open_dataset(data).task == "corridor-test"
        out = {(s["method"], s["servo"]): s for s in evaluate(cfg, data, run, inv, episode_set=es)}
        assert set(out) == {("plan2vec/greedy", "learned"), ("dijkstra", "learned"), ("oracle", "learned"),
                            ("oracle", "oracle")}
        oracle = out[("oracle", "oracle")]["records"]
        assert all(0 < r["spl_optimal"] < r["optimal"] for r in oracle)  # position path cost, success region
        assert np.mean([r["success"] for r in oracle]) >= 2 / 3
    finally:
        sim.unregister("corridor-test")


def test_graph_run_config_hash_leaves_out_seeds_and_run_settings():
    """Seeds of one setting are one row: the graph run's semantic config drops the seeds and the thread,
    device and progress settings at every level, and keeps what is learned."""
    from eval.representations import graph_run_semantic_config
    a = {"data": "d0", "out": "r0", "seed": 0, "threads": 1, "reward": "binary", "latent_dim": 8,
         "local_metric": {"seed": 0, "threads": 2, "device": "auto", "steps": 1500}, "graph": {"threads": 2, "k": 64}}
    b = {"data": "d1", "out": "r1", "seed": 1, "threads": 2, "reward": "binary", "latent_dim": 8,
         "local_metric": {"seed": 1, "threads": 2, "device": "cpu", "steps": 1500}, "graph": {"threads": 1, "k": 64}}
    assert graph_run_semantic_config(a) == graph_run_semantic_config(b)
    c = {**b, "graph": {"threads": 1, "k": 32}}
    assert graph_run_semantic_config(c) != graph_run_semantic_config(b)
    assert graph_run_semantic_config(a)["local_metric"] == {"steps": 1500}


def test_local_metrics_config_hash_leaves_out_phis_settings_and_plan2vecs_keeps_them(tmp_path):
    """local-metric (the graph run's encoder) is one row whatever φ's latent dim, reward or value iteration;
    its hash is the one it had when φ's d was 8, so rows made before and after d = 32 pool."""
    from types import SimpleNamespace

    from eval.representations import _graph_run_identity
    base = {"seed": 0, "reward": "binary", "variant": "hard", "latent_dim": 8, "local_metric": {"steps": 1500}}
    ids = {}
    for name in ("local-metric", "plan2vec"):
        for d in (8, 32):
            models = SimpleNamespace(config={"config": {**base, "latent_dim": d}})
            ids[name, d] = _graph_run_identity(name, tmp_path, models)["config_hash"]
    assert ids["local-metric", 8] == ids["local-metric", 32] == ids["plan2vec", 8] != ids["plan2vec", 32]
    other = SimpleNamespace(config={"config": {**base, "local_metric": {"steps": 500}}})
    assert _graph_run_identity("local-metric", tmp_path, other)["config_hash"] != ids["local-metric", 8]


def test_a_budget_the_rule_set_is_the_rule_in_the_config_hash(tmp_path):
    """Seeds of one setting whose graphs give the budget rule different hop ranges (12000 and 14000 updates)
    are one row; a budget given by hand is another setting; a run from before the rule keeps its hash."""
    from types import SimpleNamespace

    from eval.representations import _graph_run_identity
    base = {"seed": 0, "reward": "binary", "variant": "hard", "latent_dim": 32, "vi": {"updates": 14000, "lr": 1e-3}}

    def h(name, updates, given, budget=True):
        cfg = {**base, "vi": {**base["vi"], "updates": updates}}
        models = SimpleNamespace(config={"config": cfg, **({"budget": {"updates": updates, "given": given}}
                                                            if budget else {})})
        return _graph_run_identity(name, tmp_path, models)["config_hash"]
    for name in ("plan2vec", "local-metric"):
        assert h(name, 12000, None) == h(name, 14000, None)
        assert h(name, 14000, 14000) != h(name, 14000, None)
        assert h(name, 12000, None, budget=False) != h(name, 14000, None, budget=False)


def test_the_hash_aliases_reproduce_both_hashes_and_pool_the_seeds_of_a_setting():
    """Each alias's semantic config gives its old hash (the rule's number in it) and, with the budget the
    rule's, its new one; every committed rule-era graph run's budget is the rule's number (so reading its
    records' hashes through the aliases is right); the large maze's seed 2 (12000 updates) pools with
    seeds 0-1 (14000)."""
    import json
    from pathlib import Path

    from eval.representations import (HASH_ALIASES_FILE, alias_semantic_config, graph_run_semantic_config,
                                      row_config_hash, semantic_hash)
    from plan2vec.train import budget_updates
    saved = json.loads(HASH_ALIASES_FILE.read_text())
    entries = saved["aliases"]
    assert len(entries) >= 10
    for e in entries:
        sem = alias_semantic_config(saved["base"], e)
        assert semantic_hash(sem) == e["old"]
        assert semantic_hash(graph_run_semantic_config(sem, {"given": None})) == e["new"]
        assert sem["vi"]["updates"] == e["updates"]
    runs = json.loads((Path(__file__).parents[1] / "leaderboard/records/graph_runs.json").read_text())
    for key, r in runs.items():
        assert r["updates"] == budget_updates(r["n_nodes"], r["hop_range_p99"]), key
    src = "builtin (graph run: plan2vec.train)"
    seed2, seeds01 = ({"name": "plan2vec", "config_hash": h, "source": src} for h in ("9f2de090cc22", "3278b2500d48"))
    assert row_config_hash(seed2) == row_config_hash(seeds01) != "3278b2500d48"
    # only the built-in graph runs read the aliases: not another built-in, not an outside method of that name
    assert row_config_hash({"name": "vae", "config_hash": "9f2de090cc22", "source": "builtin"}) == "9f2de090cc22"
    assert row_config_hash({"name": "plan2vec", "config_hash": "9f2de090cc22",
                            "source": "examples/mine.py:Mine"}) == "9f2de090cc22"


def test_content_digest_reads_contents_falls_back_to_bytes_and_sees_a_replaced_file(tmp_path):
    import os

    import torch

    from plan2vec.representation import content_digest
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    torch.save({"w": torch.arange(6.0), "train_seconds": 1.5, "data": "/here"}, a)
    torch.save({"w": torch.arange(6.0), "train_seconds": 9.0, "data": "/elsewhere"}, b)
    assert content_digest(a) == content_digest(b)  # timing and path fields do not enter
    assert a.read_bytes() != b.read_bytes()
    # a truncated file does not load: hashed byte for byte, no exception
    cut = tmp_path / "cut.pt"
    cut.write_bytes(a.read_bytes()[:40])
    import hashlib
    assert content_digest(cut) == hashlib.sha256(cut.read_bytes()).hexdigest()
    # the per-process cache does not hide a file replaced by another training (atomic rename: new inode)
    before = content_digest(a)
    tmp = tmp_path / "a.tmp.pt"
    torch.save({"w": torch.arange(6.0) + 1, "train_seconds": 1.5}, tmp)
    os.replace(tmp, a)
    assert content_digest(a) != before


def test_the_default_data_set_size_is_the_tasks_own():
    from eval.closed_loop import default_data, default_run
    assert default_data(ClosedLoopConfig(task="rope")).name == "rope-n5000-s0"
    assert default_run(ClosedLoopConfig(task="pointmass-open", seed=2)).name == "main-n20000-s2"
    assert default_data(ClosedLoopConfig(task="rope", frames=800, seed=1)).name == "rope-n800-s1"
    with pytest.raises(ValueError, match="--frames 0"):
        default_data(ClosedLoopConfig(task="pointmass-open", frames=0))


def test_the_probe_bench_refuses_a_folder_that_is_no_trained_representation(tiny, tmp_path, load_bench):
    bench = load_bench("representations")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="empty: no representation.json"):
        bench.main(bench.Args(data=tiny[1], folders=[tmp_path / "empty"], out=tmp_path / "out"))


def test_an_unreadable_hash_alias_file_is_an_error_naming_it(tmp_path, monkeypatch):
    import eval.representations as R
    bad = tmp_path / "graph_run_hash_aliases.json"
    for text in ("{not json", '{"aliases": [{"old": "a"}]}'):
        bad.write_text(text)
        monkeypatch.setattr(R, "HASH_ALIASES_FILE", bad)
        R._hash_aliases.cache_clear()
        with pytest.raises(R.RepresentationError, match="graph_run_hash_aliases.json: unreadable"):
            R.row_config_hash({"name": "plan2vec", "config_hash": "9f2de090cc22", "source": "builtin (graph run)"})
    R._hash_aliases.cache_clear()
