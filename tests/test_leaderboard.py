"""Leaderboard aggregation on fixture result files: intervals equal a direct computation, every row
names task, method, servo, seeds, data-set size and code version; md/csv/json/plots are written."""
import csv
import gzip
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval.common import write_jsonl
from eval.jobs import default_planner_settings
from eval import leaderboard as lb
from eval.leaderboard import NoRecords, build, load_results

ROOT = Path(__file__).resolve().parents[1]


def _records(task, method, servo, seed, success, rng, frames=20000, ablation="default", protocol_hash="p1",
             config_hash="c1"):
    """Records as eval/closed_loop.py writes them: the identity says what they are."""
    rep, _, planner = method.rpartition("/")
    ident = {"task": task, "method": method, "servo": {"name": servo, "model_sha": "m"},
             "representation": {"name": rep, "config_hash": config_hash, "files_hash": f"f{seed}"} if rep else None,
             "planner": {"name": planner, "settings": default_planner_settings(planner)}, "protocol_hash": protocol_hash, "seed": seed,
             "ablation": ablation}
    key = f"{abs(hash(json.dumps(ident, sort_keys=True))):x}"
    out = []
    for i, s in enumerate(success):
        plan = list(np.round(rng.uniform(0.01, 0.03, 5), 4))
        out.append({"identity": ident, "result_key": key, "task": task, "method": method,
                    "representation": rep or None, "planner": planner, "servo": servo, "seed": seed, "episode": i,
                    "ablation": ablation, "protocol_hash": protocol_hash, "episodes_fingerprint": "e1",
                    "episode_set": "test", "episodes_version": 1, "graph": "local-metric", "n_nodes": 18000,
                    "data_frames": frames, "code": {"train": "t0", "eval": "abc1234"}, "code_version": "abc1234",
                    "variant": {"reward": "binary"}, "train_seconds": 60.0 + seed,
                    "servo_pairs_k_max": 2 if servo == "learned" else None,
                    "success": bool(s), "spl": float(s) * 0.8, "steps": 20 if s else 100,
                    "final_distance": 0.03 if s else 0.2, "improvement": 0.9 if s else 0.1,
                    "plan_ms": {"mean": float(np.mean(plan))}, "localise_ms": {"mean": 0.3}, "plan_ms_all": plan})
    return out


@pytest.fixture()
def fixture_results(tmp_path):
    rng = np.random.default_rng(0)
    truth = {}
    k = 0
    for method, p in (("plan2vec/greedy", 0.9), ("dijkstra", 0.95), ("random", 0.1), ("outside-pca/greedy", 0.3)):
        per_seed = []
        for seed in (0, 1, 2):
            s = rng.random(40) < p
            per_seed.append(s)
            k += 1  # file names say nothing: the records do
            write_jsonl(tmp_path / "res" / "pointmass-open" / f"result{k}.jsonl",
                        _records("pointmass-open", method, "learned", seed, s, rng))
        truth[method] = per_seed
    # an ablation row: soft value iteration, two seeds
    for seed in (0, 1):
        s = rng.random(40) < 0.5
        write_jsonl(tmp_path / "res" / "pointmass-open" / f"soft{seed}.jsonl",
                    _records("pointmass-open", "plan2vec/greedy", "learned", seed, s, rng, ablation="soft"))
    return tmp_path, truth


def _direct_ci(groups, n_boot=4000, seed=7):
    """Hierarchical percentile bootstrap written out plainly: seeds, then one draw of episode ids shared
    by every drawn seed."""
    rng = np.random.default_rng(seed)
    stats = np.empty(n_boot)
    for b in range(n_boot):
        seeds = rng.integers(0, len(groups), len(groups))
        e = rng.integers(0, len(groups[0]), len(groups[0]))
        stats[b] = np.concatenate([groups[k][e] for k in seeds]).mean()
    return np.quantile(stats, [0.025, 0.975])


def test_intervals_match_direct_computation(fixture_results):
    root, truth = fixture_results
    rows = build(root / "res", root / "lb", n_boot=4000)
    by = {(r["method"], r["ablation"]): r for r in rows}
    for method, groups in truth.items():
        r = by[(method, "default")]
        g = [x.astype(float) for x in groups]
        assert r["success"]["mean"] == pytest.approx(np.concatenate(g).mean())
        lo, hi = _direct_ci(g)
        assert abs(r["success"]["lo"] - lo) < 0.02 and abs(r["success"]["hi"] - hi) < 0.02, (method, r["success"], lo, hi)
        assert r["success"]["per_seed"] == pytest.approx([x.mean() for x in g])
        # steps on success: failures excluded
        assert r["steps_success"]["mean"] == pytest.approx(20.0)
        assert r["seeds"] == [0, 1, 2] and r["data_frames"] == [20000] and r["code_version"] == ["abc1234"]
        assert r["code_train"] == ["t0"] and r["train_seconds_mean"] == pytest.approx(61.0)
    assert by[("plan2vec/greedy", "soft")]["seeds"] == [0, 1]


def test_files_name_every_row(fixture_results):
    root, _ = fixture_results
    build(root / "res", root / "lb", n_boot=500)
    md = (root / "lb" / "leaderboard.md").read_text()
    assert "### pointmass-open" in md and "### pointmass-open — ablations" in md
    line = next(l for l in md.splitlines() if l.startswith("| dijkstra | learned |"))
    assert "0,1,2" in line and "20000" in line and "abc1234" in line
    assert any(l.startswith("| outside-pca/greedy | learned |") for l in md.splitlines())  # an outside method's row
    rows = list(csv.DictReader(open(root / "lb" / "leaderboard.csv")))
    assert len(rows) == 5 and {r["ablation"] for r in rows} == {"default", "soft"}
    assert all(r["task"] and r["method"] and r["servo"] and r["seeds"] and r["code_version"] for r in rows)
    js = json.loads((root / "lb" / "leaderboard.json").read_text())
    assert len(js["rows"]) == 5 and "bootstrap" in js["meta"]["interval"]
    for png in ("success.png", "success_vs_time.png"):
        size = (root / "lb" / png).stat().st_size
        assert 2000 < size < 200_000


def test_build_is_byte_identical_and_plots_every_method(fixture_results):
    root, _ = fixture_results
    build(root / "res", root / "a", n_boot=300)
    build(root / "res", root / "b", n_boot=300)
    for f in ("leaderboard.md", "leaderboard.csv", "leaderboard.json"):
        assert (root / "a" / f).read_bytes() == (root / "b" / f).read_bytes(), f
    from eval.leaderboard import method_sort_key
    assert sorted(["random", "outside-pca/greedy", "dijkstra", "plan2vec/interp", "plan2vec/greedy", "vae/greedy"],
                  key=method_sort_key) == ["plan2vec/greedy", "plan2vec/interp", "vae/greedy", "outside-pca/greedy",
                                           "dijkstra", "random"]


def test_other_protocols_never_pool_and_duplicate_seeds_are_named(tmp_path):
    rng = np.random.default_rng(0)
    write_jsonl(tmp_path / "pointmass-open" / "a.jsonl", _records("pointmass-open", "vae/greedy", "learned", 0, [True] * 5, rng))
    write_jsonl(tmp_path / "pointmass-open" / "b.jsonl", _records("pointmass-open", "vae/greedy", "learned", 1, [False] * 5, rng,
                                                                  protocol_hash="p2"))  # another success radius
    rows = build(tmp_path, tmp_path / "lb", n_boot=100)
    assert len(rows) == 2 and sorted(r["seeds"] for r in rows) == [[0], [1]]
    assert "(protocol p1)" in (tmp_path / "lb" / "leaderboard.md").read_text()
    write_jsonl(tmp_path / "pointmass-open" / "copy.jsonl", _records("pointmass-open", "vae/greedy", "learned", 0, [True], rng))
    with pytest.raises(ValueError, match="also in"):
        load_results(tmp_path)


def test_data_sizes_are_rows_in_numeric_order(tmp_path):
    """A method at 100k and at 1M frames is two rows, the smaller first (as numbers: "1000000" < "100000"
    as strings), whatever order the files are read in."""
    rng = np.random.default_rng(0)
    for name, frames in (("a", 1_000_000), ("b", 100_000), ("c", 20_000)):
        write_jsonl(tmp_path / "pointmaze-medium" / f"{name}.jsonl",
                    _records("pointmaze-medium", "plan2vec/greedy", "learned", 0, [True] * 5, rng, frames=frames))
    rows = build(tmp_path, tmp_path / "lb", n_boot=100)
    assert [r["data_frames"] for r in rows] == [[20_000], [100_000], [1_000_000]]
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert md.index("(20000 frames)") < md.index("(100000 frames)") < md.index("(1000000 frames)")


def test_no_records_leaves_the_tables_untouched(tmp_path):
    out = tmp_path / "lb"
    out.mkdir()
    (out / "leaderboard.md").write_text("committed\n")
    (tmp_path / "res").mkdir()
    with pytest.raises(NoRecords, match="no result records"):
        build(tmp_path / "res", out)
    assert (out / "leaderboard.md").read_text() == "committed\n"
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "leaderboard.py"), "--results", str(tmp_path / "res"),
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "no result records" in r.stderr and (out / "leaderboard.md").read_text() == "committed\n"


def test_cli_builds_the_tables(fixture_results):
    root, _ = fixture_results
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "leaderboard.py"), "--results", str(root / "res"),
                        "--out", str(root / "cli"), "--n-boot", "300"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| plan2vec/greedy | learned |" in r.stdout
    assert (root / "cli" / "leaderboard.csv").exists()


def test_run_timings_accumulate_over_partial_runs(tmp_path):
    """The grid is run in parts (tasks, then ablations): each --run adds to run_timings.json instead of
    overwriting the earlier part; an unreadable file is an error that names it."""
    path = tmp_path / "run_timings.json"
    cfg = lb.LeaderboardConfig()
    lb.record_timings(path, {"a/seed0": {"total": 10.0}}, 12.0, cfg)
    lb.record_timings(path, {"b/seed0": {"total": 20.0}, "a/seed0": {"total": 11.0}}, 25.0, cfg)
    t = json.loads(path.read_text())
    assert t["total_s"] == 37.0 and len(t["runs"]) == 2
    assert t["jobs"] == {"a/seed0": {"total": 11.0}, "b/seed0": {"total": 20.0}}
    assert t["runs"][0]["jobs"] == {"a/seed0": {"total": 10.0}}
    path.write_text("{not json")
    with pytest.raises(SystemExit, match="run_timings.json"):
        lb.record_timings(path, {}, 1.0, cfg)


def test_local_grid_goes_on_past_a_failed_job(tmp_path, monkeypatch):
    """One failing (task, seed) job must not stop the rest of a multi-hour grid: the others run, then
    the run fails naming the job, with the finished jobs' timings kept."""
    ran = []

    def fake_job(cl, threads=None, after=None, share=None):
        ran.append((cl.task, cl.seed, cl.escape, cl.run.name, cl.servos))
        if cl.seed == 0:
            raise SystemExit("error: training plan2vec failed (exit 1)")
        return {"total": 1.0}

    monkeypatch.setattr(lb, "_run_job", fake_job)
    cfg = lb.LeaderboardConfig(run=True, tasks=("pointmass-open",), seeds=(0, 1), ablations=False, root=tmp_path)
    with pytest.raises(lb.GridFailed, match="pointmass-open/seed0: error: training plan2vec failed") as e:
        lb.run_grid(cfg)
    # each default job is followed by its escape-off pass on the same run, with the learned servo only
    assert ran == [("pointmass-open", 0, True, "main-n20000-s0", ("learned", "oracle")),
                   ("pointmass-open", 0, False, "main-n20000-s0", ("learned",)),
                   ("pointmass-open", 1, True, "main-n20000-s1", ("learned", "oracle")),
                   ("pointmass-open", 1, False, "main-n20000-s1", ("learned",))]
    assert e.value.timings == {"pointmass-open/seed1": {"total": 1.0}, "pointmass-open/seed1-escape-off": {"total": 1.0}}
    ran.clear()
    with pytest.raises(lb.GridFailed):
        lb.run_grid(lb.LeaderboardConfig(run=True, tasks=("pointmass-open",), seeds=(0,), ablations=False,
                                         escape_off=False, root=tmp_path))
    assert [r[2] for r in ran] == [True]
    ran.clear()  # a grid with the oracle servo only has no escape-off pass (its servo is not run)
    with pytest.raises(lb.GridFailed):
        lb.run_grid(lb.LeaderboardConfig(run=True, tasks=("pointmass-open",), seeds=(0,), ablations=False,
                                         servos=("oracle",), root=tmp_path))
    assert [r[2] for r in ran] == [True]
    # --cleanup adds a pass on the same run with the graph clean-up
    seen = []
    monkeypatch.setattr(lb, "_run_job", lambda cl, threads=None, after=None, share=None: seen.append(cl) or {})
    lb.run_grid(lb.LeaderboardConfig(run=True, tasks=("pointmass-cmaze",), seeds=(0,), ablations=False,
                                     escape_off=False, cleanup=True, cleanup_failures=3, root=tmp_path))
    assert [(c.cleanup, c.cleanup_failures, c.run.name, c.servos) for c in seen] == [
        (False, 2, "main-n20000-s0", ("learned", "oracle")), (True, 3, "main-n20000-s0", ("learned",))]
    from eval.closed_loop import ClosedLoopConfig
    default, release = ClosedLoopConfig().avoid_revisits, ClosedLoopConfig().revisit_release
    assert {(c.avoid_revisits, c.revisit_release) for c in seen} == {(default, release)}  # the closed loop's
    # --avoid-revisits and --revisit-release reach every pass of the job (the escape-off one too)
    seen.clear()
    lb.run_grid(lb.LeaderboardConfig(run=True, tasks=("pointmass-cmaze",), seeds=(0,), ablations=False,
                                     avoid_revisits=not default, revisit_release=release + 1.5, root=tmp_path))
    assert [(c.escape, c.avoid_revisits, c.revisit_release) for c in seen] == [
        (True, not default, release + 1.5), (False, not default, release + 1.5)]


def test_the_default_grid_runs_every_task_at_its_own_data_size(tmp_path, monkeypatch, capsys):
    """The default --run covers the five tasks; the rope's data sets are 5000 frames (the task's
    grid_frames) and gt-greedy, which reads the agent's position, is skipped there with a note."""
    seen = []
    monkeypatch.setattr(lb, "_run_job", lambda cl, threads=None, after=None, share=None: seen.append(cl) or {})
    lb.run_grid(lb.LeaderboardConfig(run=True, seeds=(0,), ablations=False, escape_off=False, root=tmp_path))
    assert [c.task for c in seen] == ["pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms", "rope"]
    by_task = {c.task: c for c in seen}
    assert by_task["rope"].frames == 5000 and by_task["rope"].data.name == "rope-n5000-s0"
    assert by_task["rope"].run.name == "main-n5000-s0"
    assert by_task["pointmass-ring"].frames == 20000 and by_task["pointmass-ring"].run.name == "main-n20000-s0"
    assert "gt-greedy" in by_task["pointmass-open"].methods and "gt-greedy" not in by_task["rope"].methods
    assert set(by_task["rope"].methods) == set(lb.LeaderboardConfig().methods) - {"gt-greedy"}
    # every method of the committed default rows is one the default --run runs (the baselines included)
    committed = {json.loads(gzip.open(f, "rt").readline())["_common"]["method"]
                 for f in (ROOT / "leaderboard" / "records").glob("pointmass-*/*.jsonl.gz")}
    assert {"crl/greedy", "hilp/greedy", "qrl/greedy"} <= committed <= set(by_task["pointmass-open"].methods), committed
    assert capsys.readouterr().out.count("rope: gt-greedy needs the agent's position") == 1
    seen.clear()  # --frames sets every task's size
    lb.run_grid(lb.LeaderboardConfig(run=True, tasks=("rope",), seeds=(1,), frames=300, ablations=False,
                                     escape_off=False, root=tmp_path))
    assert [(c.frames, c.data.name) for c in seen] == [(300, "rope-n300-s1")]


def test_no_main_runs_only_the_ablation_jobs(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(lb, "_run_job", lambda cl, threads=None, after=None, share=None:
                        ran.append((cl.seed, cl.train_args, cl.run.name, share)) or {})
    cfg = lb.LeaderboardConfig(run=True, main=False, seeds=(0,), root=tmp_path)
    timings = lb.run_grid(cfg)
    assert sorted(timings) == sorted(f"pointmass-cmaze/seed0-{t}" for t in lb.ABLATIONS)
    assert [a for _, a, _, _ in ran] == [" ".join(v) for v in lb.ABLATIONS.values()]
    # each trains its own run, on the local metric and graph of the default run of its (task, seed)
    main = tmp_path / "runs" / "pointmass-cmaze" / "main-n20000-s0"
    assert [(r, s) for _, _, r, s in ran] == [(f"main-n20000-s0-{t}", main) for t in lb.ABLATIONS]
    ran.clear()  # --ablation-tags: only those
    lb.run_grid(lb.LeaderboardConfig(run=True, main=False, seeds=(1,), ablation_tags=("soft", "rgt"), root=tmp_path))
    assert [r for _, _, r, _ in ran] == ["main-n20000-s1-soft", "main-n20000-s1-rgt"]


def test_run_with_no_jobs_is_an_error(tmp_path):
    cfg = lb.LeaderboardConfig(run=True, main=False, ablations=False, root=tmp_path)
    with pytest.raises(SystemExit, match="no jobs"):
        lb.run_grid(cfg)


def test_success_bench_checks_the_targets(load_bench):
    mod = load_bench("success_rates")
    row = lambda s: {"success": {"mean": s}}
    rows = {("pointmass-open", "plan2vec/greedy"): row(0.96), ("pointmass-open", "dijkstra"): row(1.0),
            ("pointmass-ring", "plan2vec/greedy"): row(0.91), ("pointmass-ring", "vae/greedy"): row(0.75),
            ("pointmass-ring", "hilp/greedy"): row(0.95), ("pointmass-ring", "crl/greedy"): row(0.2),
            ("pointmass-ring", "dijkstra"): row(0.93), ("pointmass-open", "vae/greedy"): row(0.9)}
    got = {name: ok for name, _, ok in mod.targets(rows)}
    assert got["pointmass-open: plan2vec/greedy ≥ 97 %"] is False
    assert got["pointmass-ring: plan2vec/greedy ≥ 90 %"] is True
    # the strongest baseline of each task is the yardstick (no VAE-only target)
    assert got["pointmass-ring: plan2vec/greedy − strongest baseline (hilp/greedy) ≥ 0 points"] is False  # −4
    assert got["pointmass-open: plan2vec/greedy − strongest baseline (vae/greedy) ≥ 0 points"] is True
    assert not any("vae/greedy ≥ 20" in name for name in got)
    assert got["pointmass-ring: plan2vec/greedy − dijkstra ≥ −5 points"] is True
    assert got["pointmass-open: plan2vec/greedy − dijkstra ≥ −5 points"] is True  # −4 points
    assert got["pointmass-cmaze: plan2vec/greedy ≥ 90 %"] is None  # no rows: not claimed either way


def test_a_corrupt_result_file_is_named(tmp_path):
    d = tmp_path / "pointmass-open"
    d.mkdir()
    write_jsonl(d / "random--learned--seed0.jsonl", _records("pointmass-open", "random", "learned", 0,
                                                             [1, 0], np.random.default_rng(0)))
    with open(d / "random--learned--seed0.jsonl", "a") as f:
        f.write('{"trunc\n')  # a write cut short
    with pytest.raises(ValueError, match=r"random--learned--seed0.jsonl: line 3 is not JSON"):
        load_results(tmp_path)


def test_the_committed_leaderboard_rebuilds_from_the_committed_records(tmp_path):
    """leaderboard/leaderboard.{md,csv,json} are exactly what the committed records give."""
    from eval.leaderboard import RECORDS
    files = list(RECORDS.glob("*/*.jsonl.gz"))
    assert files, f"no committed records under {RECORDS}"
    build(RECORDS, tmp_path, n_boot=2000, boot_seed=0)
    for f in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "comparisons.md", "summary.md"):
        assert (tmp_path / f).read_bytes() == (ROOT / "leaderboard" / f).read_bytes(), \
            f"leaderboard/{f} differs from a rebuild: run `python eval/leaderboard.py` and commit it"
    # README's generated block, byte for byte; the summary leads with the headline tier
    from eval import summary
    assert summary.readme_block_of((ROOT / "README.md").read_text()) == lb.readme_block(tmp_path), \
        "README.md's leaderboard summary block differs from a rebuild: run `python eval/leaderboard.py` and commit it"
    text = (tmp_path / "summary.md").read_text()
    assert text.index("## Mazes") < text.index("## Rooms") < text.index("## Rope")
    for f in ("leaderboard.md", "comparisons.md"):  # the tables lead with the headline tier too
        text = (tmp_path / f).read_text()
        assert text.index("### pointmaze-") < text.index("### pointmass-") < text.index("### rope"), f
    # docs/POINTMAZE.md's side-by-side block (OGBench's published rates and ours), byte for byte
    from eval import field
    assert field.block_of(field.DOC.read_text()) == lb.field_block(tmp_path), \
        "docs/POINTMAZE.md's side-by-side block differs from a rebuild: run `python eval/leaderboard.py` and commit it"
    # docs/PLAN2VEC_FIGURES.md's block of φ's graph-planning scores beside the closed loop, byte for byte
    from eval import graph_runs
    assert summary.block_of(graph_runs.DOC.read_text(), graph_runs.START, graph_runs.END, "docs/PLAN2VEC_FIGURES.md") \
        == lb.graph_runs_block(tmp_path), \
        "docs/PLAN2VEC_FIGURES.md's graph-runs block differs from a rebuild: run `python eval/leaderboard.py` and commit it"
    assert "| pointmaze-large | 100k |" in lb.graph_runs_block(tmp_path)  # φ's score of a committed run


def test_the_readme_block_is_replaced_between_its_markers_only(tmp_path):
    from eval import summary
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{summary.START}\nold numbers\n{summary.END}\nafter\n")
    assert summary.write_readme(readme, f"{summary.START}\nnew\n{summary.END}")
    assert readme.read_text() == f"intro\n{summary.START}\nnew\n{summary.END}\nafter\n"
    assert not summary.write_readme(readme, f"{summary.START}\nnew\n{summary.END}")  # unchanged: not rewritten
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match=r"README.md: needs exactly one '<!-- leaderboard-summary:start -->'"):
        summary.write_readme(readme, "x")


def test_the_side_by_side_block_puts_ogbenchs_published_rates_beside_the_maze_rows():
    from eval import field
    pub = field.load_published()
    assert pub["tasks"]["pointmaze-medium"]["success"]["QRL"] == [82, 5]  # the figures issue 29 quotes
    assert [pub["tasks"][t]["success"]["QRL"][0] for t in ("pointmaze-medium", "pointmaze-large",
                                                           "pointmaze-giant")] == [82, 86, 68]
    rows = [{"task": "pointmaze-large", "data_frames": [100000], "method": m, "servo": "learned",
             "episode_set": "test", "ablation": "default", "seeds": [0, 1, 2],
             "success": {"mean": v, "lo": v - 0.05, "hi": min(1.0, v + 0.05)}}
            for m, v in (("plan2vec/greedy", 0.9), ("dijkstra", 0.97), ("random", 0.0))]
    rows.append(rows[0] | {"task": "pointmass-open", "data_frames": [20000]})  # a room: not in the block
    b = field.block(rows, [], pub)
    assert b.startswith(field.START) and b.endswith(field.END)
    lines = b.splitlines()
    assert "| QRL | 82 ± 5 | 86 ± 9 | 68 ± 7 |" in lines
    assert "| method | large 100k |" in lines  # ours: only the mazes, each with its data-set size
    assert "| plan2vec/greedy | 90 [85, 95] |" in lines and "| dijkstra | 97 [92, 100] |" in lines
    assert "Not run yet: medium, giant." in b
    assert b.index("OGBench, as published") < b.index("This benchmark")


def test_a_bad_published_figures_file_is_named_with_its_field(tmp_path):
    from eval import field
    good = json.loads(field.PUBLISHED.read_text())
    f = tmp_path / "pub.json"
    f.write_text("{not json")
    with pytest.raises(field.PublishedError, match=r"pub.json: not JSON"):
        field.load_published(f)
    with pytest.raises(field.PublishedError, match=r"nope.json: no such file"):
        field.load_published(tmp_path / "nope.json")
    bad = json.loads(json.dumps(good))
    bad["tasks"]["pointmaze-large"]["success"]["HIQL"] = [158, 5]
    f.write_text(json.dumps(bad))
    with pytest.raises(field.PublishedError, match=r"tasks.pointmaze-large.success.HIQL must be \[mean %, sd\]"):
        field.load_published(f)
    del bad["provenance"]
    f.write_text(json.dumps(bad))
    with pytest.raises(field.PublishedError, match=r"missing the field 'provenance'"):
        field.load_published(f)


def test_commit_records_compresses_deterministically_and_refuses_dirty_code(tmp_path):
    from eval.leaderboard import commit_records
    rng = np.random.default_rng(0)
    src = tmp_path / "results"
    write_jsonl(src / "pointmass-open" / "a.jsonl", _records("pointmass-open", "dijkstra", "learned", 0, [True, False], rng))
    one = commit_records(src, tmp_path / "r1")
    two = commit_records(src, tmp_path / "r2")
    assert [p.read_bytes() for p in one] == [p.read_bytes() for p in two] and one[0].name == "a.jsonl.gz"
    assert load_results(tmp_path / "r1").keys() == load_results(src).keys()  # the same rows from either
    dirty = [{**r, "code": {"train": "t0", "eval": "abc1234-dirty"}}
             for r in _records("pointmass-open", "random", "learned", 0, [True], rng)]
    write_jsonl(src / "pointmass-open" / "b.jsonl", dirty)
    with pytest.raises(SystemExit, match="uncommitted changes"):
        commit_records(src, tmp_path / "r3")
    assert len(commit_records(src, tmp_path / "r3", allow_dirty=True)) == 2
    # the same row and seed evaluated again (another graph: another identity hash, another file name)
    # replaces the committed file; two such files in one results folder are an error naming both
    (src / "pointmass-open" / "b.jsonl").unlink()
    again = src.parent / "again"
    write_jsonl(again / "pointmass-open" / "a2.jsonl", _records("pointmass-open", "dijkstra", "learned", 0, [True, True], rng))
    commit_records(again, tmp_path / "r1")
    assert sorted(p.name for p in (tmp_path / "r1" / "pointmass-open").iterdir()) == ["a2.jsonl.gz"]
    write_jsonl(again / "pointmass-open" / "a3.jsonl", _records("pointmass-open", "dijkstra", "learned", 0, [False], rng))
    with pytest.raises(SystemExit, match="a3.jsonl and .*a2.jsonl hold the same row and seed"):
        commit_records(again, tmp_path / "r1")


def test_a_phi_record_of_todays_default_retires_the_earlier_defaults_on_another_graph_only(tmp_path):
    """φ at d = 32 replaces the same row and seed made at d = 8 (the row 'd8') on an earlier graph; a d8 row
    on the same graph as the new one is that graph's ablation and stays."""
    from eval.leaderboard import commit_records
    rng = np.random.default_rng(2)
    v8 = {"reward": "binary", "value_iteration": "hard", "latent_dim": 8, "obs": "image"}

    def p2v(seed, latent_dim, graph, config_hash, label="default"):
        recs = _records("pointmaze-medium", "plan2vec/greedy", "learned", seed, [True, False], rng,
                        config_hash=config_hash, ablation=label)
        ident = {**recs[0]["identity"], "graph": {"files_hash": graph}}
        return [{**r, "identity": ident, "variant": {**v8, "latent_dim": latent_dim}} for r in recs]
    dst = tmp_path / "records"
    write_jsonl(dst / "src0" / "pointmaze-medium" / "old0.jsonl", p2v(0, 8, "g_old", "c8"))
    write_jsonl(dst / "src0" / "pointmaze-medium" / "old1.jsonl", p2v(1, 8, "g_new", "c8"))
    write_jsonl(dst / "src0" / "pointmaze-medium" / "dij0.jsonl",
                _records("pointmaze-medium", "dijkstra", "learned", 0, [True], rng))
    commit_records(dst / "src0", dst)
    src = tmp_path / "results"
    for seed in (0, 1):
        write_jsonl(src / "pointmaze-medium" / f"new{seed}.jsonl", p2v(seed, 32, "g_new", "c32"))
    commit_records(src, dst)
    assert sorted(p.name for p in (dst / "pointmaze-medium").iterdir()) == [
        "dij0.jsonl.gz", "new0.jsonl.gz", "new1.jsonl.gz", "old1.jsonl.gz"]
    labels = {(r["ablation"], tuple(r["seeds"])) for r in lb.aggregate(dst, n_boot=50)
              if r["method"] == "plan2vec/greedy"}
    assert labels == {("default", (0, 1)), ("d8", (1,))}
    # local-metric/greedy (its config hash is the graph run's) re-run on a new graph replaces its row and seed
    lm = lambda graph, ch: [{**r, "identity": {**r["identity"], "graph": {"files_hash": graph}}}
                            for r in _records("pointmaze-medium", "local-metric/greedy", "learned", 0, [False], rng,
                                              config_hash=ch)]
    write_jsonl(dst / "src1" / "pointmaze-medium" / "lm-old.jsonl", lm("g_old", "c8"))
    commit_records(dst / "src1", dst)
    write_jsonl(src / "pointmaze-medium" / "lm-new.jsonl", lm("g_new", "c32"))
    commit_records(src, dst)
    assert sorted(p.name for p in (dst / "pointmaze-medium").iterdir() if p.name.startswith("lm")) == ["lm-new.jsonl.gz"]


def test_committed_records_are_compact_and_give_the_same_rows(tmp_path):
    """Committed files write shared fields once and leave out per-decision times; read back, every record
    has its fields (floats to 6 significant digits) and the rows' success/SPL are the results' own."""
    from eval.common import COMMON, read_jsonl
    from eval.leaderboard import aggregate, commit_records
    rng = np.random.default_rng(1)
    src = tmp_path / "results"
    recs = _records("pointmass-open", "dijkstra", "learned", 0, [True, False, True, True], rng)
    for r in recs:  # the per-decision timing summaries as the closed loop writes them
        r["plan_ms"] = {**r["plan_ms"], "median": 0.0123, "max": 0.0456}
        r["servo_ms"] = {"mean": 0.3, "median": 0.3, "max": 0.9}
    write_jsonl(src / "pointmass-open" / "a.jsonl", recs)
    (out,) = commit_records(src, tmp_path / "rec")
    import gzip
    lines = gzip.decompress(out.read_bytes()).decode().splitlines()
    assert list(json.loads(lines[0])) == [COMMON] and len(lines) == len(recs) + 1
    assert "identity" in json.loads(lines[0])[COMMON] and "identity" not in json.loads(lines[1])
    back = read_jsonl(out)
    assert [r["episode"] for r in back] == [r["episode"] for r in recs]
    assert all("plan_ms_all" not in r and r["identity"] == o["identity"] for r, o in zip(back, recs))
    # no table reads the servo's time or a timing's max: not committed; what the tables read is kept
    assert all("servo_ms" not in r and set(r["plan_ms"]) == {"mean", "median"} for r in back)
    assert all(abs(r["spl"] - o["spl"]) <= 1e-5 * max(1.0, abs(o["spl"])) for r, o in zip(back, recs))
    a, b = aggregate(src, n_boot=200), aggregate(tmp_path / "rec", n_boot=200)
    assert [r["success"]["mean"] for r in a] == [r["success"]["mean"] for r in b] == [0.75]
    assert abs(a[0]["spl"]["mean"] - b[0]["spl"]["mean"]) < 1e-5
    assert a[0]["plan_ms_median_per_decision"] == b[0]["plan_ms_median_per_decision"] == 0.0123


def test_a_truncated_compressed_record_is_named(tmp_path):
    from eval.common import write_jsonl_gz
    p = write_jsonl_gz(tmp_path / "pointmass-open" / "x.jsonl.gz",
                       _records("pointmass-open", "random", "learned", 0, [1, 0, 1], np.random.default_rng(0)))
    p.write_bytes(p.read_bytes()[:-20])
    with pytest.raises(ValueError, match=r"x.jsonl.gz: not a complete gzip file"):
        load_results(tmp_path)


def test_paired_comparison_of_plan2vec_with_each_baseline(tmp_path):
    """The difference is paired by (seed, episode): a method that fails exactly the episodes another
    solves differs by the share of those episodes, with an interval from the joint bootstrap."""
    from eval.leaderboard import comparisons
    rng = np.random.default_rng(0)
    ok_a = [True] * 30 + [False] * 10
    ok_b = [True] * 20 + [False] * 20
    for seed in (0, 1, 2):
        write_jsonl(tmp_path / "pointmass-open" / f"a{seed}.jsonl",
                    _records("pointmass-open", "plan2vec/greedy", "learned", seed, ok_a, rng))
        write_jsonl(tmp_path / "pointmass-open" / f"b{seed}.jsonl",
                    _records("pointmass-open", "hilp/greedy", "learned", seed, ok_b, rng))
        write_jsonl(tmp_path / "pointmass-open" / f"c{seed}.jsonl",
                    _records("pointmass-open", "dijkstra", "learned", seed, ok_a, rng))
    comps = {c["b"]: c for c in comparisons(tmp_path, n_boot=500)}
    h = comps["hilp/greedy"]
    assert h["seeds"] == [0, 1, 2] and abs(h["success"]["mean"] - 25.0) < 1e-9  # 10 of 40 episodes
    assert 0 < h["success"]["lo"] < 25 < h["success"]["hi"] and h["verdict"] == "ahead"
    assert comps["dijkstra"]["verdict"] == "tie" and comps["dijkstra"]["success"]["mean"] == 0


def test_planners_against_descent_pair_only_the_rope_tiers_rows(tmp_path):
    """The planners-vs-descent pairs (dijkstra − vae/greedy, …) are made for the rope's tiers only: the same
    records under a room's task id give no such pair, and under rope-far they give dijkstra's paired lead."""
    from eval.aggregate import PLANNERS_VS_DESCENT
    from eval.leaderboard import comparisons
    rng = np.random.default_rng(1)
    ok_a, ok_b = [True] * 30 + [False] * 10, [True] * 10 + [False] * 30
    for task in ("rope-far", "pointmass-open"):
        for seed in (0, 1, 2):
            write_jsonl(tmp_path / task / f"a{seed}.jsonl", _records(task, "dijkstra", "learned", seed, ok_a, rng))
            write_jsonl(tmp_path / task / f"b{seed}.jsonl", _records(task, "vae/greedy", "learned", seed, ok_b, rng))
    got = comparisons(tmp_path, n_boot=300, pairs=PLANNERS_VS_DESCENT, tier="rope")
    assert [(c["task"], c["a"], c["b"]) for c in got] == [("rope-far", "dijkstra", "vae/greedy")]
    assert abs(got[0]["success"]["mean"] - 50.0) < 1e-9 and got[0]["verdict"] == "ahead"
    assert comparisons(tmp_path, n_boot=300) == []  # no plan2vec/greedy row: nothing against the baselines


def test_a_setting_variant_is_an_ablation_row_never_a_second_default():
    """Records whose closed-loop settings differ from the defaults land in an ablation row named by the
    setting, whether the label was written with the record (new) or not (records before the rule)."""
    from eval.closed_loop import ClosedLoopConfig, agent_settings
    from eval.leaderboard import row_ablation, row_key
    agent = agent_settings(ClosedLoopConfig())
    ident = {"planner": {"settings": {"dijkstra_weight": "metric"}}}
    base = {"task": "pointmaze-large", "method": "dijkstra", "servo": "learned", "identity": ident, "agent": agent}
    assert row_ablation({**base, "ablation": "default"}) == "default"
    wide = {**base, "ablation": "default", "agent": {**agent, "min_separation": 1.5}}
    assert row_ablation(wide) == "min_separation=1.5"
    assert row_ablation({**wide, "ablation": "min_separation=1.5"}) == "min_separation=1.5"  # written by the closed loop
    hops = {**base, "ablation": "escape-off", "agent": {**agent, "escape": False},
            "identity": {"planner": {"settings": {"dijkstra_weight": "hops"}}}}
    assert row_ablation(hops) == "escape-off-dijkstra_weight=hops"
    assert row_key(wide) != row_key({**base, "ablation": "default"})


def test_the_committed_leaderboard_has_one_default_row_per_method_servo_and_size():
    import json as _json
    rows = _json.loads((ROOT / "leaderboard" / "leaderboard.json").read_text())
    rows = rows["rows"] if isinstance(rows, dict) else rows
    seen = {}
    for r in rows:
        if r["ablation"] != "default":
            continue
        # the servo: its name and, for the learned one, its version (the inverse model's pair range)
        k = (r["task"], r["episode_set"], tuple(r["data_frames"]), r["method"], r["servo"],
             tuple(r.get("servo_pairs_k_max") or ()))
        assert k not in seen, f"two default rows for {k}"
        seen[k] = r
    assert seen


def test_the_readme_is_short_and_quotes_no_measured_percentage_outside_its_generated_block():
    """Numbers live in generated files: README.md links them, and its one generated block holds the summary."""
    import re
    from eval import summary
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 120, "README.md is over 120 lines"
    outside = summary.replace_block(text, "")
    hits = re.findall(r"[^\n]*\d\s?%[^\n]*", outside)
    assert not hits, f"README.md quotes measured percentages outside its generated block: {hits}"


def test_a_re_run_with_the_current_servo_is_its_own_row_and_pairs_only_with_its_version(tmp_path):
    """Rows made with an earlier servo (inverse model on pairs k ≤ 4) and re-runs with the current one
    (k ≤ 2) are two rows; a paired verdict never mixes the two; the summary shows the current row and marks
    a verdict it can only take from the earlier version."""
    from eval import summary
    from eval.leaderboard import aggregate, comparisons
    rng = np.random.default_rng(0)
    old = lambda recs: [{**r, "servo_pairs_k_max": 4} for r in recs]
    for seed in (0, 1):
        d = tmp_path / "pointmass-cmaze"
        write_jsonl(d / f"p2v-old{seed}.jsonl", old(_records("pointmass-cmaze", "plan2vec/greedy", "learned", seed,
                                                                 [True] * 15 + [False] * 5, rng)))
        write_jsonl(d / f"hilp-old{seed}.jsonl", old(_records("pointmass-cmaze", "hilp/greedy", "learned", seed,
                                                                  [True] * 10 + [False] * 10, rng)))
        write_jsonl(d / f"p2v-new{seed}.jsonl", _records("pointmass-cmaze", "plan2vec/greedy", "learned", seed,
                                                         [True] * 20, rng))
        write_jsonl(d / f"lm-new{seed}.jsonl", _records("pointmass-cmaze", "local-metric/greedy", "learned", seed,
                                                        [False] * 20, rng))
    rows = aggregate(tmp_path, n_boot=200)
    p2v = sorted((r["servo_pairs_k_max"], r["success"]["mean"]) for r in rows if r["method"] == "plan2vec/greedy")
    assert p2v == [([2], 1.0), ([4], 0.75)]
    comps = comparisons(tmp_path, n_boot=200)
    got = {(c["a"], c["b"]): c["success"]["mean"] for c in comps}
    assert got == {("plan2vec/greedy (servo pairs k ≤ 4)", "hilp/greedy"): 25.0,  # old vs old
                   ("plan2vec/greedy (servo pairs k ≤ 2)", "local-metric/greedy"): 100.0}  # new vs new
    (tier,) = summary.tiers(rows, comps)
    cells = dict(tier.rows)
    assert cells["plan2vec/greedy"][0].text == "100 [100, 100]" and not cells["plan2vec/greedy"][0].stale
    assert cells["hilp/greedy"][0].stale and cells["hilp/greedy"][0].text.endswith(summary.STALE)
    verdicts = {b: c[0] for b, c in tier.verdicts}
    assert verdicts["hilp/greedy"].stale and verdicts["hilp/greedy"].text.startswith("+25 [")
    assert not verdicts["local-metric/greedy"].stale


def test_a_greedy_row_of_the_earlier_walk_is_an_ablation_the_summary_shows_marked_until_a_re_run(tmp_path):
    """After the greedy planners' default changed (memoryless → avoiding revisits), a record without the
    setting is the ablation row `avoid_revisits=False`; the summary shows it, marked, only where the current
    walk has not run, and a verdict pairs rows of one walk (dijkstra, without the setting, pairs with both)."""
    from eval import summary
    from eval.jobs import earlier_default_label
    from eval.leaderboard import aggregate, comparisons
    rng = np.random.default_rng(0)
    memoryless = lambda recs: [{**r, "identity": {**r["identity"], "planner": {"name": "greedy", "settings": {}}}}
                               for r in recs]
    d = tmp_path / "pointmass-cmaze"
    for seed in (0, 1):
        write_jsonl(d / f"p2v-old{seed}.jsonl", memoryless(_records("pointmass-cmaze", "plan2vec/greedy", "learned",
                                                                    seed, [True] * 15 + [False] * 5, rng)))
        write_jsonl(d / f"hilp-old{seed}.jsonl", memoryless(_records("pointmass-cmaze", "hilp/greedy", "learned", seed,
                                                                     [True] * 10 + [False] * 10, rng)))
        write_jsonl(d / f"dij{seed}.jsonl", _records("pointmass-cmaze", "dijkstra", "learned", seed, [True] * 20, rng))
    rows = aggregate(tmp_path, n_boot=200)
    assert {(r["method"], r["ablation"]) for r in rows} == {
        ("plan2vec/greedy", "avoid_revisits=False"), ("hilp/greedy", "avoid_revisits=False"), ("dijkstra", "default")}
    assert earlier_default_label("greedy") == "avoid_revisits=False" and earlier_default_label("dijkstra") is None
    comps = comparisons(tmp_path, n_boot=200)
    got = {(c["a"], c["b"]): (c["success"]["mean"], c.get("revisits")) for c in comps}
    assert got == {("plan2vec/greedy (memoryless walk)", "hilp/greedy"): (25.0, "earlier"),
                   ("plan2vec/greedy (memoryless walk)", "dijkstra"): (-25.0, "earlier")}
    (tier,) = summary.tiers(rows, comps)
    cells = dict(tier.rows)
    assert cells["plan2vec/greedy"][0].earlier and cells["plan2vec/greedy"][0].text.startswith("75 [") and cells["plan2vec/greedy"][0].text.endswith(summary.EARLIER)
    assert not cells["dijkstra"][0].earlier
    verdicts = {b: c[0] for b, c in tier.verdicts}
    assert verdicts["hilp/greedy"].earlier and verdicts["hilp/greedy"].text.startswith("+25 [")
    assert summary.EARLIER in summary.markdown(rows, comps, {"results": "r"})
    # a re-run of plan2vec/greedy under the current default: the summary shows it, unmarked; its verdicts pair
    # it with dijkstra only (hilp/greedy has no row of the current walk), and the earlier pairs stay beside
    for seed in (0, 1):
        write_jsonl(d / f"p2v-new{seed}.jsonl", _records("pointmass-cmaze", "plan2vec/greedy", "learned", seed,
                                                         [True] * 20, rng))
    rows = aggregate(tmp_path, n_boot=200)
    comps = comparisons(tmp_path, n_boot=200)
    got = {(c["a"], c["b"]): c["success"]["mean"] for c in comps}
    assert got[("plan2vec/greedy", "dijkstra")] == 0.0 and ("plan2vec/greedy", "hilp/greedy") not in got
    assert got[("plan2vec/greedy (memoryless walk)", "hilp/greedy")] == 25.0
    (tier,) = summary.tiers(rows, comps)
    cells = dict(tier.rows)
    assert cells["plan2vec/greedy"][0].text == "100 [100, 100]" and not cells["plan2vec/greedy"][0].earlier
    assert cells["hilp/greedy"][0].earlier
    verdicts = {b: c[0] for b, c in tier.verdicts}
    assert not verdicts["dijkstra"].earlier and verdicts["hilp/greedy"].earlier


def test_committed_records_keep_their_labels_under_the_defaults_they_were_made_with():
    """Labels are made anew from each record's `variant` under today's defaults (eval.jobs.relabel_variant);
    under the defaults of their time (d = 8) every committed record keeps the label it was written with."""
    from unittest import mock
    from eval import jobs
    from eval.common import read_jsonl
    from eval.leaderboard import RECORDS
    n = 0
    for p in sorted(RECORDS.glob("*/*.jsonl.gz")):
        for r in read_jsonl(p)[:1]:  # one identity per file
            if "variant" in r:
                n += 1
                # no φ of d = 32 ran before d = 32 was the default, and none of d = 8 after
                with mock.patch.dict(jobs.VARIANT_DEFAULTS, latent_dim=32 if r["variant"].get("latent_dim") == 32 else 8):
                    assert jobs.relabel_variant(r["ablation"], r["variant"], r["representation"] == "plan2vec") \
                        == r["ablation"], p
    assert n > 100
    # under d = 32 the φ rows of d = 8 say so, the methods without φ do not
    v8 = {"reward": "binary", "value_iteration": "hard", "latent_dim": 8, "obs": "image"}
    assert jobs.relabel_variant("escape-off-avoid_revisits=False", v8) == "d8-escape-off-avoid_revisits=False"
    assert jobs.relabel_variant("soft", {**v8, "value_iteration": "soft"}) == "soft-d8"
    assert jobs.relabel_variant("d16", {**v8, "latent_dim": 16}) == "d16"
    assert jobs.relabel_variant("default", {**v8, "latent_dim": 32}) == "default"
    assert jobs.relabel_variant("default", v8, uses_phi=False) == "default"
    assert jobs.relabel_variant("obsstate", {**v8, "obs": "state"}, uses_phi=False) == "obsstate"
    assert jobs.earlier_phi_labels("plan2vec/greedy", "greedy") == ("d8", "d8-avoid_revisits=False")
    assert jobs.earlier_phi_labels("plan2vec/interp", "interp") == ("d8",)
    assert jobs.earlier_phi_labels("dijkstra", "dijkstra") == ()


def test_the_train_default_of_phis_dim_is_the_grids(tmp_path):
    from eval.jobs import VARIANT_DEFAULTS
    from plan2vec.train import TrainConfig
    t = TrainConfig(data=tmp_path, out=tmp_path)
    assert (VARIANT_DEFAULTS["latent_dim"], VARIANT_DEFAULTS["reward"], VARIANT_DEFAULTS["value_iteration"],
            VARIANT_DEFAULTS["obs"]) == (t.latent_dim, t.reward, t.variant, t.obs)


def test_a_phi_row_of_the_earlier_dim_stands_in_marked_until_the_current_default_runs(tmp_path):
    """φ's d = 8 rows (the default before d = 32) are the ablation row 'd8'; the summary shows one, marked §,
    where the method has no default row, and its verdicts pair it with the same graph's baselines."""
    from eval import summary
    from eval.leaderboard import aggregate, comparisons
    rng = np.random.default_rng(1)
    v8 = {"reward": "binary", "value_iteration": "hard", "latent_dim": 8, "obs": "image"}
    d = tmp_path / "pointmaze-medium"
    for seed in (0, 1):
        for name, method, ok in (("p2v", "plan2vec/greedy", [True] * 15 + [False] * 5),
                                 ("dij", "dijkstra", [True] * 20)):
            write_jsonl(d / f"{name}{seed}.jsonl",
                        [{**r, "variant": v8} for r in _records("pointmaze-medium", method, "learned", seed, ok, rng)])
    rows = aggregate(tmp_path, n_boot=200)
    assert {(r["method"], r["ablation"]) for r in rows} == {("plan2vec/greedy", "d8"), ("dijkstra", "default")}
    comps = comparisons(tmp_path, n_boot=200)
    got = {(c["a"], c["b"]): (c["success"]["mean"], c.get("phi")) for c in comps}
    assert got == {("plan2vec/greedy (φ d = 8)", "dijkstra"): (-25.0, "earlier")}
    (tier,) = summary.tiers(rows, comps)
    cell = dict(tier.rows)["plan2vec/greedy"][0]
    assert cell.phi_earlier and not cell.earlier and cell.text == "75 [" + cell.text[4:-1] + summary.PHI_EARLIER
    assert dict(tier.verdicts)["dijkstra"][0].phi_earlier
    assert summary.PHI_EARLIER_LEGEND in summary.readme_block(rows, comps)
    # the re-run at d = 32: the default row, unmarked; the d8 row stays as an ablation
    for seed in (0, 1):
        write_jsonl(d / f"p2v-new{seed}.jsonl",
                    [{**r, "variant": {**v8, "latent_dim": 32}}
                     for r in _records("pointmaze-medium", "plan2vec/greedy", "learned", seed, [True] * 20, rng,
                                       config_hash="c32")])
    rows = aggregate(tmp_path, n_boot=200)
    comps = comparisons(tmp_path, n_boot=200)
    assert {(c["a"], c["b"]): c["success"]["mean"] for c in comps} == {("plan2vec/greedy", "dijkstra"): 0.0}
    (tier,) = summary.tiers(rows, comps)
    cell = dict(tier.rows)["plan2vec/greedy"][0]
    assert cell.text == "100 [100, 100]" and not cell.phi_earlier
    assert summary.PHI_EARLIER_LEGEND not in summary.readme_block(rows, comps)
    assert ("plan2vec/greedy", "d8") in {(r["method"], r["ablation"]) for r in rows}


def test_success_against_frames_takes_each_tasks_default_learned_rows_of_one_size_and_needs_two_sizes(tmp_path):
    from eval import leaderboard as lb

    def row(task, method, frames, mean, servo="learned", ablation="default", episode_set="test"):
        return {"task": task, "method": method, "data_frames": frames, "servo": servo, "ablation": ablation,
                "episode_set": episode_set, "success": {"mean": mean, "lo": mean, "hi": mean}}

    rows = [row("pointmaze-medium", "plan2vec/greedy", [1000000], 1.0),
            row("pointmaze-medium", "plan2vec/greedy", [100000], 0.9),
            row("pointmaze-medium", "hilp/greedy", [100000], 0.5),  # one size only: still drawn, a point
            row("pointmaze-medium", "dijkstra", [100000], 0.2, servo="oracle"),  # not the learned servo
            row("pointmaze-medium", "dijkstra", [100000], 0.2, ablation="escape-off"),  # an ablation
            row("pointmaze-medium", "dijkstra", [20000], 0.2, episode_set="dev"),  # dev episodes
            row("pointmaze-medium", "random", [20000, 100000], 0.0),  # seeds of two sizes pooled
            row("pointmass-open", "plan2vec/greedy", [20000], 1.0)]  # one size: no panel
    series = lb.frames_series(rows)
    assert list(series) == ["pointmaze-medium"]
    stale = tmp_path / "success_vs_frames.png"
    stale.write_bytes(b"from an earlier build")
    assert lb.plot_success_vs_frames(rows[-1:], stale, {}) is None and not stale.exists()
    assert series["pointmaze-medium"]["plan2vec/greedy"] == [(100000, rows[1]["success"]), (1000000, rows[0]["success"])]
    assert set(series["pointmaze-medium"]) == {"plan2vec/greedy", "hilp/greedy"}


def test_maze_rows_get_success_per_ogbench_task_from_the_episode_set_they_played(tmp_path):
    from eval.episodes import load
    es = load("pointmaze-medium")
    task_of = {e.id: e.extra["ogbench_task"] for e in es.episodes}
    assert sorted(set(task_of.values())) == [1, 2, 3, 4, 5]
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        # plan2vec reaches the goals of OGBench tasks 1 and 2 only; dijkstra every goal but task 5's
        for method, ok in (("plan2vec/greedy", {1, 2}), ("dijkstra", {1, 2, 3, 4})):
            recs = _records("pointmaze-medium", method, "learned", seed,
                            [task_of[e.id] in ok for e in es.episodes], rng, frames=100000)
            for r in recs:
                r["episodes_fingerprint"], r["optimal"] = es.fingerprint(), es.episodes[r["episode"]].optimal
            write_jsonl(tmp_path / "res" / "pointmaze-medium" / f"{method.replace('/', '-')}{seed}.jsonl", recs)
    # a row run on the first 25 episodes only: OGBench tasks 1 and 2, the second with its 5 episodes
    recs = _records("pointmaze-medium", "random", "learned", 0, [False] * 25, rng, frames=100000)
    for r in recs:
        r["episodes_fingerprint"] = es.fingerprint()
    write_jsonl(tmp_path / "res" / "pointmaze-medium" / "random0.jsonl", recs)
    # a room's row, and a maze row of an episode set that is not committed, get none
    write_jsonl(tmp_path / "res" / "pointmass-open" / "a.jsonl",
                _records("pointmass-open", "dijkstra", "learned", 0, [True] * 10, rng))
    write_jsonl(tmp_path / "res" / "pointmaze-large" / "a.jsonl",
                _records("pointmaze-large", "dijkstra", "learned", 0, [True] * 10, rng, frames=100000))
    rows = build(tmp_path / "res", tmp_path / "out", n_boot=200)
    by = {(r["task"], r["method"]): r.get("success_by_ogbench_task") for r in rows}
    assert by[("pointmass-open", "dijkstra")] is None and ("pointmass-open", "dijkstra") in by
    assert by[("pointmaze-large", "dijkstra")] is None
    p2v = by[("pointmaze-medium", "plan2vec/greedy")]["tasks"]
    assert [t["task"] for t in p2v] == [1, 2, 3, 4, 5] and all(t["episodes"] == 20 for t in p2v)
    assert [t["success"]["mean"] for t in p2v] == [1.0, 1.0, 0.0, 0.0, 0.0]
    assert [t["success"]["mean"] for t in by[("pointmaze-medium", "dijkstra")]["tasks"]] == [1.0] * 4 + [0.0]
    assert [(t["task"], t["episodes"]) for t in by[("pointmaze-medium", "random")]["tasks"]] == [(1, 20), (2, 5)]
    md = (tmp_path / "out" / "ogbench_tasks.md").read_text()
    assert "## pointmaze-medium · 100k" in md and "| plan2vec/greedy | 100 [100, 100] | 100 [100, 100] | 0 [0, 0]" in md
    assert "| random | 0 [0, 0] | 0 [0, 0] | – | – | – |" in md
    assert "pointmaze-large" not in md and (tmp_path / "out" / "success_by_ogbench_task.png").stat().st_size > 1000
    assert "[ogbench_tasks.md](ogbench_tasks.md)" in (tmp_path / "out" / "summary.md").read_text()
