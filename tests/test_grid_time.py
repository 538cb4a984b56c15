"""bench/grid_time.py: the grid's wall time per stage, kept from eval/leaderboard.py --run, projected per task."""
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gt(load_bench):
    return load_bench("grid_time")


def _timings(path: Path, jobs: dict, methods=("plan2vec/greedy", "dijkstra"), **run) -> Path:
    path.write_text(json.dumps({"total_s": 1.0, "jobs": jobs, "runs": [
        {"total_s": 1.0, "jobs": jobs, "cpu_count": 2, "code_version": "abc1234", "finished": "2026-12-17T08:00:00",
         **run, "config": {"threads": 2, "methods": list(methods), "servos": ["learned"], "frames": None,
                    "results": "/some/machine/path"}}]}))
    return path


def test_evaluate_is_what_the_stages_leave_and_the_projection_is_seeds_times_medians(gt, tmp_path):
    src = _timings(tmp_path / "run_timings.json", {
        "pointmass-open/seed0": {"collect": 60.0, "train": 300.0, "rep:hilp": 600.0, "total": 1200.0},
        "pointmass-open/seed1": {"collect": 120.0, "train": 500.0, "total": 900.0},  # hilp existed: not run
        "pointmass-open/seed0-escape-off": {"total": 120.0},
        "pointmass-open/seed1-escape-off": {"total": 180.0},
        "pointmass-open/seed1-cleanup": {"total": 999.0}})  # opt-in: listed, not projected
    out = tmp_path / "timings"
    kept = gt.keep(src, out, "t")
    assert "/some/machine/path" not in kept.read_text()
    jobs = gt.load(out)
    by = {(j["seed"], j["tag"]): j for j in jobs}
    assert by[(0, "default")]["stages"]["evaluate"] == pytest.approx(240.0)
    assert by[(1, "default")]["stages"]["evaluate"] == pytest.approx(280.0)
    # a second run of the same job (other methods) adds its seconds to the job's
    _timings(tmp_path / "more.json", {"pointmass-open/seed1": {"rep:hilp": 500.0, "total": 560.0}},
             methods=("hilp/greedy",))
    gt.keep(tmp_path / "more.json", out, "u")
    jobs = gt.load(out)
    by = {(j["seed"], j["tag"]): j for j in jobs}
    assert by[(1, "default")]["stages"] == {"collect": 120.0, "train": 500.0, "rep:hilp": 500.0, "evaluate": 340.0}
    assert by[(1, "default")]["runs"] == 2
    per, total = gt.project(jobs, ("pointmass-open", "rope"), seeds=3)
    # medians: collect 90, train 400, rep:hilp 550; evaluations per method: seed 0 240 / 2 = 120, seed 1
    # 340 / 3 (its 3 methods) → median 350 / 3; escape-off pass (60, 90) → 75; times the 3 methods evaluated
    assert per["pointmass-open"]["per_seed"] == pytest.approx(90 + 400 + 550 + 3 * (120 + 340 / 3) / 2 + 3 * 75)
    assert total == pytest.approx(3 * 1615)
    assert "rope" not in per
    # a task whose jobs did not run a stage borrows it from the other tasks, and says so
    _timings(tmp_path / "ring.json", {"pointmass-ring/seed0": {"rep:hilp": 700.0, "total": 1000.0}})
    gt.keep(tmp_path / "ring.json", out, "v")
    per, _ = gt.project(gt.load(out), ("pointmass-open", "pointmass-ring"), seeds=3)
    assert per["pointmass-ring"]["borrowed"] == ["collect", "pass:escape-off", "train"]
    assert per["pointmass-ring"]["per_seed"] == pytest.approx(90 + 400 + 700 + 3 * 150 + 3 * 75)
    (out / "v.json").unlink()
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("pointmass-open", "rope")))
    assert "| rope | 0 | – | not measured |" in text and "not measured: rope" in text


def test_evaluations_are_projected_from_the_jobs_with_the_most_evaluation_processes(gt, tmp_path):
    out = tmp_path / "timings"
    _timings(tmp_path / "one.json", {"pointmass-open/seed0": {"train": 300.0, "total": 700.0},  # evaluate 400
                                     "pointmass-open/seed0-escape-off": {"total": 200.0}})  # written before the field
    gt.keep(tmp_path / "one.json", out, "one")
    _timings(tmp_path / "two.json", {"pointmass-open/seed1": {"train": 500.0, "total": 700.0},  # evaluate 200
                                     "pointmass-open/seed1-escape-off": {"total": 100.0}}, eval_processes=2)
    gt.keep(tmp_path / "two.json", out, "two")
    jobs = gt.load(out)
    assert sorted((j["seed"], j["eval_processes"]) for j in jobs if j["tag"] == "default") == [(0, 1), (1, 2)]
    per, _ = gt.project(jobs, ("pointmass-open",), seeds=1)
    # train: the median of both (400); evaluations and the pass only from the 2-process jobs (2 methods each)
    assert per["pointmass-open"]["stages"] == {"train": 400.0, "evaluate": 200.0, "pass:escape-off": 100.0}
    assert per["pointmass-open"]["eval_processes"] == 2
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("pointmass-open",)))
    assert "| pointmass-open seed 1 default | 2 | 2 | 2 | 2 |" in text and "with 2 process(es)" in text


def test_a_file_that_is_not_a_grid_timing_is_an_error_naming_it(gt, tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(SystemExit, match="broken.json"):
        gt.keep(bad, tmp_path / "out")
    odd = _timings(tmp_path / "odd.json", {"pointmass-open": {"total": 1.0}})
    with pytest.raises(SystemExit, match=r"odd\.json.*not a grid job label"):
        gt.keep(odd, tmp_path / "out")
    # a kept file edited by hand: a version that is not a number, a job without its total
    kept = tmp_path / "kept"
    kept.mkdir()
    gt.keep(_timings(tmp_path / "ok.json", {"pointmass-open/seed0": {"total": 60.0}}), kept, "ok")
    assert gt.load(kept)[0]["eval_cost_version"] == 1
    (kept / "hand.json").write_text(json.dumps({"runs": [{"jobs": {"pointmass-open/seed1": {"total": 5.0}},
                                                           "eval_cost_version": "two"}]}))
    with pytest.raises(SystemExit, match=r"hand\.json: eval_cost_version is 'two', not an integer"):
        gt.load(kept)
    (kept / "hand.json").write_text(json.dumps({"runs": [{"jobs": {"pointmass-open/seed1": {"train": 5.0}}}]}))
    with pytest.raises(SystemExit, match=r"hand\.json: job 'pointmass-open/seed1': .*no 'total'"):
        gt.load(kept)
    # --add checks a job as the table does: one without its total is refused before it is kept
    with pytest.raises(SystemExit, match=r"nototal\.json: job 'pointmass-open/seed0': .*no 'total'"):
        gt.keep(_timings(tmp_path / "nototal.json", {"pointmass-open/seed0": {"train": 1.0}}), tmp_path / "out")
    with pytest.raises(SystemExit, match=r"list\.json: a run without 'jobs'"):
        (tmp_path / "list.json").write_text("[1, 2]")
        gt.keep(tmp_path / "list.json", tmp_path / "out")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.json"))
    with pytest.raises(SystemExit, match=r"odd2\.json: eval_processes is 'x'"):
        gt.keep(_timings(tmp_path / "odd2.json", {"pointmass-open/seed0": {"total": 1.0}}, eval_processes="x"),
                tmp_path / "out")


def test_the_committed_grid_time_table_rebuilds_from_the_kept_timings(gt):
    out = ROOT / "leaderboard" / "timings"
    if not list(out.glob("*.json")):
        pytest.skip("no kept timings committed")
    assert gt.table(gt.GridTimeConfig()) == (out / "grid_time.md").read_text()


def test_a_stage_is_borrowed_from_the_tasks_family_and_only_applying_methods_are_projected(gt, tmp_path):
    out = tmp_path / "timings"
    methods = ["plan2vec/greedy", "gt-greedy"]
    # the open room evaluated in one process (written before eval_processes): its evaluation is borrowed
    _timings(tmp_path / "open.json", {"pointmass-open/seed0": {"train": 300.0, "total": 700.0}})
    gt.keep(tmp_path / "open.json", out, "open")
    _timings(tmp_path / "ring.json", {"pointmass-ring/seed0": {"train": 300.0, "total": 500.0}},  # evaluate 200
             eval_processes=2)
    gt.keep(tmp_path / "ring.json", out, "ring")
    _timings(tmp_path / "rope.json", {"rope/seed0": {"train": 300.0, "total": 4300.0}},  # evaluate 4000
             eval_processes=2)
    gt.keep(tmp_path / "rope.json", out, "rope")
    for name in ("open", "ring", "rope"):  # these jobs evaluated plan2vec/greedy and gt-greedy
        p = out / f"{name}.json"
        d = json.loads(p.read_text())
        for r in d["runs"]:
            r["methods"] = methods
        p.write_text(json.dumps(d))
    per, _ = gt.project(gt.load(out), ("pointmass-open", "pointmass-ring", "rope"), seeds=1)
    # the open room borrows the ring's 100 s per method (not the rope's 2000), for both methods
    assert per["pointmass-open"]["borrowed"] == ["evaluate"]
    assert per["pointmass-open"]["stages"]["evaluate"] == pytest.approx(2 * 100.0)
    # the rope has no agent position: gt-greedy is not projected there
    assert per["rope"]["methods"] == ["plan2vec/greedy"]
    assert per["rope"]["stages"]["evaluate"] == pytest.approx(2000.0)


def test_a_job_run_again_replaces_its_earlier_timing_instead_of_adding_to_it(gt, tmp_path):
    out = tmp_path / "timings"
    _timings(tmp_path / "a.json", {"pointmass-ring/seed1": {"train": 300.0, "total": 900.0},
                                   "pointmass-ring/seed1-escape-off": {"total": 200.0}}, finished="2026-12-16T08:00:00")
    gt.keep(tmp_path / "a.json", out, "a")
    _timings(tmp_path / "b.json", {"pointmass-ring/seed1": {"train": 280.0, "total": 700.0},
                                   "pointmass-ring/seed1-escape-off": {"total": 150.0}}, finished="2026-12-17T08:00:00")
    gt.keep(tmp_path / "b.json", out, "b")
    by = {j["tag"]: j for j in gt.load(out)}
    assert by["default"]["stages"] == {"train": 280.0, "evaluate": 420.0} and by["default"]["runs"] == 1
    assert by["escape-off"]["total"] == pytest.approx(150.0)


def test_a_job_run_whole_after_an_evaluation_only_pass_of_its_methods_replaces_the_pass(gt, tmp_path):
    """An evaluation-only pass (no stage: models that existed), then the job run whole with training and
    the same methods: the job's timing is the whole run's, not the two summed."""
    out = tmp_path / "timings"
    _timings(tmp_path / "a.json", {"pointmass-ring/seed1": {"total": 400.0}}, finished="2026-12-16T08:00:00")
    gt.keep(tmp_path / "a.json", out, "a")
    _timings(tmp_path / "b.json", {"pointmass-ring/seed1": {"train": 280.0, "total": 700.0}},
             finished="2026-12-17T08:00:00")
    gt.keep(tmp_path / "b.json", out, "b")
    (j,) = gt.load(out)
    assert j["stages"] == {"train": 280.0, "evaluate": 420.0} and j["runs"] == 1 and j["total"] == pytest.approx(700.0)
    # a part with other methods and a stage of its own (a baseline trained later) is still added
    _timings(tmp_path / "c.json", {"pointmass-ring/seed1": {"rep:vae": 100.0, "total": 160.0}},
             finished="2026-12-18T08:00:00", methods=["vae/greedy"])
    gt.keep(tmp_path / "c.json", out, "c")
    (j,) = gt.load(out)
    assert j["runs"] == 2 and j["total"] == pytest.approx(860.0) and j["stages"]["rep:vae"] == 100.0


def test_a_resumed_job_that_reused_every_result_does_not_replace_the_measured_one(gt, tmp_path):
    out = tmp_path / "timings"
    _timings(tmp_path / "a.json", {"pointmass-ring/seed1": {"train": 300.0, "evaluated": 22, "total": 900.0},
                                   "pointmass-ring/seed1-escape-off": {"evaluated": 11, "total": 200.0}},
             finished="2026-12-16T08:00:00")
    gt.keep(tmp_path / "a.json", out, "a")
    # the grid resumed: seed 1 trained nothing and reused all its results; seed 2 ran
    _timings(tmp_path / "b.json", {"pointmass-ring/seed1": {"evaluated": 0, "total": 20.0},
                                   "pointmass-ring/seed1-escape-off": {"evaluated": 0, "total": 15.0},
                                   "pointmass-ring/seed2": {"train": 310.0, "evaluated": 22, "total": 950.0}},
             finished="2026-12-17T08:00:00")
    kept = json.loads(gt.keep(tmp_path / "b.json", out, "b").read_text())
    assert list(kept["runs"][0]["jobs"]) == ["pointmass-ring/seed2"]
    by = {(j["seed"], j["tag"]): j for j in gt.load(out)}
    assert by[(1, "default")]["stages"] == {"train": 300.0, "evaluate": 600.0}  # `evaluated` is no stage
    assert by[(1, "escape-off")]["total"] == pytest.approx(200.0)
    assert by[(2, "default")]["total"] == pytest.approx(950.0)
    _timings(tmp_path / "c.json", {"pointmass-ring/seed1": {"evaluated": 0, "total": 20.0}})
    with pytest.raises(SystemExit, match=r"c.json: every job reused its results"):
        gt.keep(tmp_path / "c.json", out, "c")


def test_evaluations_of_a_newer_evaluation_cost_version_supersede_the_older_ones_of_the_task(gt, tmp_path):
    out = tmp_path / "timings"
    # the rope evaluated before the cheaper evaluation code (version 1, written before the field) ...
    _timings(tmp_path / "old.json", {"rope/seed1": {"train": 300.0, "total": 2300.0},  # evaluate 2000
                                     "rope/seed1-escape-off": {"total": 800.0}}, eval_processes=2)
    gt.keep(tmp_path / "old.json", out, "old")
    # ... and a seed evaluated with it, on models that existed (no training stage)
    _timings(tmp_path / "new.json", {"rope/seed2": {"total": 1600.0}, "rope/seed2-escape-off": {"total": 100.0}},
             eval_processes=2, eval_cost_version=2, finished="2026-12-18T08:00:00")
    gt.keep(tmp_path / "new.json", out, "new")
    # a point-mass task with only version-1 jobs keeps its own evaluations
    _timings(tmp_path / "pm.json", {"pointmass-ring/seed0": {"train": 300.0, "total": 500.0}}, eval_processes=2)
    gt.keep(tmp_path / "pm.json", out, "pm")
    jobs = gt.load(out)
    assert {(j["task"], j["seed"], j["tag"]): j["eval_cost_version"] for j in jobs}[("rope", 2, "default")] == 2
    per, _ = gt.project(jobs, ("rope", "pointmass-ring"), seeds=1)
    # 2 methods: evaluations 1600 / 2 = 800 per method (not the median with 1000), the pass 50 per method
    assert per["rope"]["stages"] == {"train": 300.0, "evaluate": 1600.0, "pass:escape-off": 100.0}
    assert per["pointmass-ring"]["stages"]["evaluate"] == pytest.approx(200.0)
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("rope", "pointmass-ring")))
    assert "| rope seed 2 default | 2 | 2 | 2 | 2 | 2 |" in text and "| rope seed 1 default | 2 | 2 | 2 | 2 | 1 |" in text


def test_jobs_of_two_data_set_sizes_are_two_jobs_named_by_size_and_only_the_default_size_is_projected(gt, tmp_path):
    out = tmp_path / "timings"
    for name, frames, train, finished in (("a", 100000, 300.0, "2026-12-16"), ("b", 1000000, 420.0, "2026-12-17")):
        src = _timings(tmp_path / f"{name}.json", {"pointmaze-medium/seed0": {"train": train, "total": 2 * train}},
                       finished=f"{finished}T08:00:00")
        d = json.loads(src.read_text())
        d["runs"][0]["config"]["frames"] = frames
        src.write_text(json.dumps(d))
        gt.keep(src, out, name)
    # the room at its default size (a run without frames ran the task's grid_frames)
    _timings(tmp_path / "c.json", {"pointmass-open/seed0": {"train": 100.0, "total": 200.0}})
    gt.keep(tmp_path / "c.json", out, "c")
    jobs = gt.load(out)
    by = {(j["task"], j["frames"]): j for j in jobs}
    # the 1M run is not "the 100k job run again": both stand, each with its own stages
    assert by[("pointmaze-medium", 100000)]["stages"]["train"] == 300.0
    assert by[("pointmaze-medium", 1000000)]["stages"]["train"] == 420.0
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("pointmass-open", "pointmaze-medium")))
    assert "| pointmaze-medium 100k seed 0 default |" in text and "| pointmaze-medium 1M seed 0 default |" in text
    assert "| pointmass-open seed 0 default |" in text
    # the projection is of the default grid: the maze's jobs are at other sizes than its grid_frames
    per, _ = gt.project(jobs, ("pointmass-open", "pointmaze-medium"), seeds=3)
    assert "pointmaze-medium" not in per and per["pointmass-open"]["stages"]["train"] == 100.0


def test_an_ablation_job_counts_the_ablation_methods_it_evaluated_and_is_not_projected(gt, tmp_path):
    """A run of ablation jobs names the grid's methods and its ablation methods; an ablation job evaluated
    the latter. Its stages stay out of the task's projection (which is the default grid's)."""
    out = tmp_path / "timings"
    _timings(tmp_path / "a.json", {"pointmass-cmaze/seed0": {"train": 200.0, "total": 500.0},
                                   "pointmass-cmaze/seed0-soft": {"train": 130.0, "total": 145.0}},
             methods=("plan2vec/greedy", "dijkstra", "random"))
    d = json.loads((tmp_path / "a.json").read_text())
    d["runs"][0]["config"]["ablation_methods"] = ["plan2vec/greedy", "plan2vec/interp"]
    (tmp_path / "a.json").write_text(json.dumps(d))
    gt.keep(tmp_path / "a.json", out, "a")
    by = {j["tag"]: j for j in gt.load(out)}
    assert by["soft"]["methods"] == ["plan2vec/greedy", "plan2vec/interp"]
    assert by["default"]["methods"] == ["plan2vec/greedy", "dijkstra", "random"]
    per, _ = gt.project(gt.load(out), ("pointmass-cmaze",), seeds=3)
    assert per["pointmass-cmaze"]["stages"]["train"] == 200.0  # the default job's, not the ablation's


def test_a_part_run_again_replaces_only_what_it_ran_and_the_headline_tier_is_held_to_its_budget(gt, tmp_path):
    """The baselines of a (maze, seed), then its graph run's methods run again (φ changed): the job keeps the
    baseline's stage and evaluation and takes the re-run's training and evaluations; the headline table
    projects a seed at 100k and names the stage that puts it over budget."""
    out = tmp_path / "timings"
    grid = ("plan2vec/greedy", "dijkstra", "hilp/greedy")

    def add(name, jobs, methods, finished):
        src = _timings(tmp_path / f"{name}.json", jobs, methods=methods, finished=finished)
        d = json.loads(src.read_text())
        d["runs"][0]["config"]["frames"] = 100000
        src.write_text(json.dumps(d))
        gt.keep(src, out, name)

    add("a", {"pointmaze-medium/seed0": {"train": 600.0, "rep:hilp": 3000.0, "total": 4800.0},  # evaluate 1200
              "pointmaze-medium/seed0-escape-off": {"total": 300.0}}, grid, "2026-12-21T08:00:00")
    add("b", {"pointmaze-medium/seed0": {"train": 300.0, "total": 420.0},  # evaluate 120 for 2 methods
              "pointmaze-medium/seed0-escape-off": {"total": 60.0}}, grid[:2], "2026-12-24T08:00:00")
    by = {j["tag"]: j for j in gt.load(out)}
    j = by["default"]
    assert j["stages"] == {"train": 300.0, "rep:hilp": 3000.0, "evaluate": 400.0 + 120.0}
    assert j["runs"] == 2 and j["total"] == pytest.approx(3820.0) and sorted(j["methods"]) == sorted(grid)
    assert by["escape-off"]["total"] == pytest.approx(100.0 + 60.0)
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("pointmass-open",)))
    # one seed: 300 + 3000 + 520 + 160 s = 66.3 min against 60
    row = next(line for line in text.splitlines() if line.startswith("| pointmaze-medium | "))
    assert "| 66.3 | 60 | **over by 6.3 min** | rep:hilp 50.0 min (75 %)" in row
    assert "| pointmaze-giant | 0 | – | not measured | 120 |" in text
    add("c", {"pointmaze-medium/seed0": {"rep:hilp": 1200.0, "total": 1200.0}}, grid[2:], "2026-12-25T08:00:00")
    text = gt.table(gt.GridTimeConfig(out=out, tasks=("pointmass-open",)))
    row = next(line for line in text.splitlines() if line.startswith("| pointmaze-medium | "))
    # hilp trained again (1200 s) and its evaluation is now 0 s: 300 + 1200 + 120 + 160 s = 29.7 min
    assert "| 29.7 | 60 | within |" in row


def test_a_servo_trained_again_replaces_only_the_share_of_the_evaluation_it_redid(gt, tmp_path):
    """The giant maze's case: the whole job, then its servo trained again and only the learned-servo results
    evaluated again (the oracle servo's reused): the job keeps half of the earlier evaluation."""
    out = tmp_path / "timings"
    two = ("plan2vec/greedy", "dijkstra")
    _timings(tmp_path / "a.json", {"pointmaze-giant/seed0": {"train": 600.0, "inverse_model": 40.0, "evaluated": 4,
                                                            "total": 1040.0}}, methods=two, finished="2026-12-24T05:00:00")
    d = json.loads((tmp_path / "a.json").read_text())
    d["runs"][0]["config"]["servos"] = ["learned", "oracle"]
    (tmp_path / "a.json").write_text(json.dumps(d))
    gt.keep(tmp_path / "a.json", out, "a")
    _timings(tmp_path / "b.json", {"pointmaze-giant/seed0": {"inverse_model": 200.0, "evaluated": 2, "total": 300.0}},
             methods=two, finished="2026-12-24T06:00:00")
    d = json.loads((tmp_path / "b.json").read_text())
    d["runs"][0]["config"]["servos"] = ["learned", "oracle"]
    (tmp_path / "b.json").write_text(json.dumps(d))
    gt.keep(tmp_path / "b.json", out, "b")
    (j,) = gt.load(out)
    # evaluations: 400 s for 4 results, then 100 s for 2 of them: 2 × (200 × 0.5 + 50)
    assert j["stages"] == {"train": 600.0, "inverse_model": 200.0, "evaluate": 300.0}
    assert j["total"] == pytest.approx(1100.0) and j["runs"] == 2


def test_a_grid_killed_midway_keeps_the_stages_it_finished_and_the_resumed_run_adds_the_rest(gt, tmp_path,
                                                                                               monkeypatch):
    """A local --run writes its finished jobs and the current job's finished stages after each stage
    (run_timings.partial.json); killed there, the next --run folds them into run_timings.json as an
    interrupted run, and the kept job is the stages of both parts, the evaluation the resumed part's."""
    import eval.leaderboard as lb
    out = tmp_path / "lb"
    cfg = lb.LeaderboardConfig(tasks=("pointmass-ring",), seeds=(1, 2), out=out, methods=("plan2vec/greedy",),
                               servos=("learned",), escape_off=False, ablations=False,
                               root=tmp_path, results=tmp_path / "results")
    calls = []

    def fake_job(cl, threads=None, after=None, share=None, on_stage=None):
        calls.append(cl.seed)
        if cl.seed == 1:
            return {"collect": 5.0, "train": 300.0, "evaluated": 1, "total": 500.0}
        on_stage({"collect": 6.0})
        on_stage({"collect": 6.0, "train": 310.0})
        raise KeyboardInterrupt  # killed in its next stage
    monkeypatch.setattr(lb, "_run_job", fake_job)
    import functools
    import time
    with pytest.raises(KeyboardInterrupt):
        lb.run_grid(cfg, functools.partial(lb.save_partial, cfg, time.time()))
    assert calls == [1, 2] and not (out / "run_timings.json").exists()
    part = json.loads((out / lb.PARTIAL_TIMINGS).read_text())
    assert part["interrupted"] == "pointmass-ring/seed2"
    assert part["jobs"]["pointmass-ring/seed1"]["total"] == 500.0
    assert part["jobs"]["pointmass-ring/seed2"] == {"collect": 6.0, "train": 310.0, "evaluated": 0, "total": 316.0}
    saved = (out / lb.PARTIAL_TIMINGS).read_text()
    assert lb.fold_partial(out) and not (out / lb.PARTIAL_TIMINGS).exists() and not lb.fold_partial(out)
    (out / lb.PARTIAL_TIMINGS).write_text(saved)  # as if killed between the append and the removal
    assert lb.fold_partial(out) and not (out / lb.PARTIAL_TIMINGS).exists()
    assert len(json.loads((out / "run_timings.json").read_text())["runs"]) == 1  # folded once
    # the resumed run: seed 1 reused everything, seed 2 trained a baseline and evaluated
    lb.record_timings(out / "run_timings.json", {"pointmass-ring/seed1": {"evaluated": 0, "total": 3.0},
                                                 "pointmass-ring/seed2": {"rep:crl": 100.0, "evaluated": 1,
                                                                          "total": 700.0}}, 710.0, cfg)
    runs = json.loads((out / "run_timings.json").read_text())["runs"]
    assert [r.get("interrupted") for r in runs] == ["pointmass-ring/seed2", None]
    kept = json.loads(gt.keep(out / "run_timings.json", tmp_path / "timings", "k").read_text())
    assert kept["runs"][0]["interrupted"] == "pointmass-ring/seed2"
    by = {j["seed"]: j for j in gt.load(tmp_path / "timings")}
    assert by[2]["stages"] == {"collect": 6.0, "train": 310.0, "rep:crl": 100.0, "evaluate": 600.0}
    assert by[1]["stages"] == {"collect": 5.0, "train": 300.0, "evaluate": 195.0}
    (out / lb.PARTIAL_TIMINGS).write_text("{broken")
    with pytest.raises(SystemExit, match=r"run_timings.partial.json: not a readable partial timing file"):
        lb.fold_partial(out)
