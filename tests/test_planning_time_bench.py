"""Smoke run of bench/planning_time.py on tiny graphs: the output has every planner's per-decision,
per-episode and latency fields, and dijkstra searched once per episode and once more per ban.
Timings themselves are not asserted (the machine is shared: any bound would flake)."""
from __future__ import annotations

import json

import pytest

STATS = {"median_ms", "mean_ms", "p90_ms", "n"}


@pytest.fixture(scope="module")
def result(tmp_path_factory, load_bench):
    pytest.importorskip("faiss")
    out = tmp_path_factory.mktemp("planning_time")
    res = load_bench("planning_time", "planning_time_bench").main(["--sizes", "500", "2000", "--episodes", "4", "--decisions", "10", "--ban-replans", "2",
                         "--no-progress", "--out", str(out)])
    return res, out


def test_outputs_written(result):
    res, out = result
    for f in ("planning_time.json", "planning_time.md", "planning_time.png"):
        assert (out / f).stat().st_size > 0
    assert json.loads((out / "planning_time.json").read_text())["rows"][0]["n_nodes"] == 500
    md = (out / "planning_time.md").read_text()
    assert "| 2,000 | dijkstra |" in md and "per episode (T = 10)" in md
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporaries


def test_every_planner_has_every_field(result):
    res, _ = result
    assert res["cpu_count"] and [r["n_nodes"] for r in res["rows"]] == [500, 2000]
    for r in res["rows"]:
        assert r["load_average_start"] is None or len(r["load_average_start"]) == 3
        assert set(r["localisation"]) == {"flat", "hnsw"}
        assert STATS <= set(r["localisation"]["flat"]) and r["localisation"]["flat"]["agrees_with_flat"] == 1.0
        assert 0 <= r["localisation"]["hnsw"]["agrees_with_flat"] <= 1
        for name in ("plan2vec-greedy", "plan2vec-interp", "dijkstra"):
            p = r["planners"][name]
            for key in ("per_decision", "first_decision", "later_decisions", "per_episode", "begin"):
                assert STATS <= set(p[key]), (name, key)
                assert p[key]["median_ms"] >= 0
            assert p["per_decision"]["n"] == 4 * 10 and p["first_decision"]["n"] == 4
            assert p["later_decisions"]["n"] == 4 * 9 and p["per_episode"]["n"] == 4
            for kind in ("flat", "hnsw"):
                assert STATS <= set(p["planning_in_loop"][kind]["per_decision"])
                lat = p["latency"][kind]
                assert STATS <= set(lat["per_decision"]) and STATS <= set(lat["per_episode"])
                assert 0 < lat["localisation_share"] < 1
            # latency = localisation + planning of the same decision: never below planning alone
            loop = p["planning_in_loop"]["flat"]["per_episode"]["mean_ms"]
            assert p["latency"]["flat"]["per_episode"]["mean_ms"] >= loop


def test_dijkstra_searches_once_per_episode_and_again_per_ban(result):
    res, _ = result
    for r in res["rows"]:
        assert r["dijkstra_searches_per_episode"]["all"] == [1] * 4 * 3  # 4 episodes × 3 passes (alone, flat, hnsw)
        assert set(r["dijkstra_replan_after_ban"]["searches"]) <= {1}
