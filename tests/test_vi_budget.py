"""bench/vi_budget.py: the committed table rebuilds from its kept rows, and a row's dev closed loop is read
from the result summaries of its own run only (a corrupt summary is an error naming it)."""
import json

import pytest


def test_the_table_rebuilds_from_the_kept_rows(load_bench):
    vb = load_bench("vi_budget")
    assert vb.table() == vb.TABLE.read_text()
    assert "| 54 % (100 %) |" in vb.table()  # the large maze's 8k row: plan2vec/greedy (dijkstra) on dev


def test_dev_closed_loop_reads_its_own_runs_dev_results(load_bench, tmp_path):
    vb = load_bench("vi_budget")
    run, other = tmp_path / "runs" / "a", tmp_path / "runs" / "b"
    for r in (run, other):
        r.mkdir(parents=True)
        (r / "config.json").write_text(json.dumps({"data_meta": {"task": "pointmaze-large"}, "data": "x"}))
    (tmp_path / "link").symlink_to(run)
    res = tmp_path / "res" / "pointmaze-large"
    res.mkdir(parents=True)

    def summary(name, method, on, success, episode_set="dev"):
        (res / f"{name}--learned--0.summary.json").write_text(json.dumps(
            {"episode_set": episode_set, "method": method, "run": str(on), "success": success, "episodes": 100}))

    summary("p", "plan2vec/greedy", tmp_path / "link", 0.67)  # through a symlink: the same run
    summary("d", "dijkstra", run, 1.0)
    summary("o", "plan2vec/greedy", other, 0.1)  # another run
    summary("t", "dijkstra", run, 0.5, episode_set="test")  # test episodes never enter a dev column
    got = vb.dev_closed_loop(run, tmp_path / "res")
    assert {k: v["success"] for k, v in got.items()} == {"plan2vec/greedy": 0.67, "dijkstra": 1.0}
    assert vb._dev({"dev_closed_loop": got}) == "67 % (100 %)" and vb._dev({}) == "–"
    assert vb.dev_closed_loop(tmp_path / "runs" / "b", tmp_path / "nothing") is None
    (res / "bad--learned--1.summary.json").write_text("{not json")
    with pytest.raises(SystemExit, match="bad--learned--1.summary.json is not valid JSON"):
        vb.dev_closed_loop(run, tmp_path / "res")
