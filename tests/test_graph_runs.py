"""φ's graph-planning score beside the closed loop (eval/graph_runs.py), and the ablation jobs of the grid
taking the default run's local metric and graph (eval.leaderboard.share_graph_run)."""
import json
from pathlib import Path

import numpy as np
import pytest

from eval import graph_runs
from eval import leaderboard as lb
from eval.common import write_jsonl
from eval.representations import graph_run_files_hash
from test_leaderboard import _records


def _run_folder(path: Path, success: float, seed: int = 0) -> Path:
    """A finished graph run as plan2vec.train leaves it: the files behind the records' hash and a summary."""
    path.mkdir(parents=True)
    for f in ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy"):
        (path / f).write_bytes(f"{f} of {path.name}".encode())  # hashed byte for byte (they do not load)
    (path / "summary.json").write_text(json.dumps({
        "task": "pointmass-open", "n_frames": 20000, "n_nodes": 18000, "seed": seed, "reward": "binary",
        "variant": "hard", "latent_dim": 32, "steps": 8000, "budget": {"hop_range": {"p99": 30}},
        "seconds": {"value_iteration": 300.0},
        "graph_planning_success": {"success": success, "success_plain": success - 0.3, "success_slack": success + 0.01,
                                   "horizon": 50, "slack": 2.0, "n_pairs": 500},
        "reference_state_latents": {"success": 0.7, "success_plain": 0.6, "success_slack": 0.72}}))
    return path


def _p2v(tmp_path, name, seed, ablation, variant, files_hash, rng, n=40, p=0.8, run=None):
    recs = _records("pointmass-open", "plan2vec/greedy", "learned", seed, rng.random(n) < p, rng, ablation=ablation)
    recs[0]["identity"]["representation"]["files_hash"] = files_hash  # one identity object for the file's records
    for r in recs:
        r["variant"] = variant
        if run is not None:
            r["run"] = str(run)
    write_jsonl(tmp_path / "res" / "pointmass-open" / f"{name}.jsonl", recs)
    return recs


def test_the_table_sets_each_runs_phi_score_beside_its_closed_loop_row(tmp_path):
    rng = np.random.default_rng(3)
    hard = {"reward": "binary", "value_iteration": "hard", "latent_dim": 32}
    soft = {**hard, "value_iteration": "soft"}
    for seed in (0, 1):
        _p2v(tmp_path, f"d{seed}", seed, "default", hard, f"h{seed}", rng)
        _p2v(tmp_path, f"s{seed}", seed, "soft", soft, f"s{seed}", rng, p=0.4)
    # a pass of the default run's φ with a closed-loop setting is not a graph-run variant: not in the table
    _p2v(tmp_path, "off0", 0, "escape-off", hard, "h0", rng)
    scores = {"h0": 0.91, "h1": 0.87, "s0": 0.55}  # soft seed 1's run is not in the file
    (tmp_path / "res" / graph_runs.FILE).write_text(json.dumps(
        {k: {"phi": {"success": v, "success_plain": v - 0.3, "success_slack": v + 0.01},
             "state_latents": {"success": 0.7}} for k, v in scores.items()}))
    rows = lb.build(tmp_path / "res", tmp_path / "lb", n_boot=200)
    table = json.loads((tmp_path / "lb" / "leaderboard.json").read_text())["graph_runs"]
    assert [(t["ablation"], t["seeds"]) for t in table] == [("default", [0, 1]), ("soft", [0, 1])]
    assert table[0]["phi"] == [0.91, 0.87] and table[1]["phi"] == [0.55, None]
    assert table[1]["value_iteration"] == "soft" and table[0]["phi_slack"] == pytest.approx([0.92, 0.88])
    by = {r["ablation"]: r for r in rows if r["method"] == "plan2vec/greedy"}
    assert table[1]["success"]["mean"] == by["soft"]["success"]["mean"] < table[0]["success"]["mean"]
    text = lb.graph_runs_block(tmp_path / "lb")
    assert text.startswith(graph_runs.START) and text.endswith(graph_runs.END)
    line = next(x for x in text.splitlines() if "| soft |" in x)
    s = by["soft"]["success"]
    assert ("| pointmass-open | 20k | soft | binary | soft | 32 | 0,1 | 0.55 / – | 0.56 / – |" in line
            and line.endswith(f"| {100 * s['mean']:.0f} [{100 * s['lo']:.0f}, {100 * s['hi']:.0f}] |")), line


def test_only_runs_whose_files_are_those_of_the_records_are_added_and_a_corrupt_file_is_named(tmp_path):
    rng = np.random.default_rng(4)
    run = _run_folder(tmp_path / "runs" / "main-n20000-s0", 0.93)
    fh = graph_run_files_hash("plan2vec", run)
    hard = {"reward": "binary", "value_iteration": "hard", "latent_dim": 32}
    good = _p2v(tmp_path, "a", 0, "default", hard, fh, rng, run=run)
    stale = _p2v(tmp_path, "b", 1, "default", hard, "0123456789abcdef", rng, run=run)  # a run retrained since
    gone = _p2v(tmp_path, "c", 2, "default", hard, "fedcba9876543210", rng, run=tmp_path / "nowhere")
    root = tmp_path / "records"
    assert graph_runs.add(root, [good, stale, gone]) == 1
    js = json.loads((root / graph_runs.FILE).read_text())
    assert list(js) == [fh] and js[fh]["phi"]["success"] == 0.93 and js[fh]["run"] == "main-n20000-s0"
    assert "/" not in json.dumps(js[fh]["run"])  # no machine path is committed
    assert graph_runs.add(root, [good]) == 0  # already there: the file is left as it is
    (root / graph_runs.FILE).write_text('{"trunc')
    with pytest.raises(graph_runs.GraphRunsError, match=r"graph_runs.json: not JSON"):
        graph_runs.load(root)


def _main_run(path: Path, graph_k: int = 5) -> Path:
    path.mkdir(parents=True)
    for f in lb.SHARED_STAGES:
        (path / f).write_bytes(f"{f} trained".encode())
    (path / "summary.json").write_text("{}")
    (path / "config.json").write_text(json.dumps({"data": "/d/set", "config": {
        "data": "/d/set", "seed": 0, "obs": "image", "reward": "binary", "threads": 2,
        "local_metric": {"epochs": 3, "threads": 2, "seed": 0}, "graph": {"k": graph_k, "threads": 2}}}))
    return path


def _want(**over) -> dict:
    cfg = {"data": "/d/set", "seed": 0, "obs": "image", "reward": "gt", "threads": 1,
           "local_metric": {"epochs": 3, "threads": 1, "seed": 0}, "graph": {"k": 5, "threads": 1}}
    return {**cfg, **over}


def test_an_ablation_run_takes_the_default_runs_local_metric_and_graph_only_when_they_are_its_own(tmp_path):
    main = _main_run(tmp_path / "main-n20000-s0")
    run = tmp_path / "main-n20000-s0-rgt"
    # other graph settings, another seed or another data set: it trains its own, nothing is written
    for other in (_want(graph={"k": 6, "threads": 1}), _want(seed=1), _want(data="/d/other")):
        assert not lb.share_graph_run(main, run, other)
        assert not run.exists()
    assert lb.share_graph_run(main, run, _want())  # only the reward (and the threads) differ
    for f in lb.SHARED_STAGES:
        assert (run / f).read_bytes() == (main / f).read_bytes()
    assert sorted(p.name for p in run.iterdir()) == sorted(lb.SHARED_STAGES)  # no temporary file is left
    assert not lb.share_graph_run(main, run, _want())  # it has them now: nothing is replaced
    unfinished = _main_run(tmp_path / "main-n20000-s1")
    (unfinished / "summary.json").unlink()
    assert not lb.share_graph_run(unfinished, tmp_path / "main-n20000-s1-soft", _want())


def test_an_unknown_ablation_tag_is_an_error_that_lists_the_known_ones(tmp_path):
    cfg = lb.LeaderboardConfig(run=True, main=False, ablation_tags=("rgt", "rbogus"), root=tmp_path)
    with pytest.raises(SystemExit, match=r"--ablation-tags rbogus: unknown \(known: rgt, rlocal_metric, soft"):
        lb.run_grid(cfg)
    assert not any(tmp_path.iterdir())
