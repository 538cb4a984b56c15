"""The closed loop's lockstep (eval/rollout.py `rollout_lockstep`, --eval-batch): several episodes of a
job stepped side by side, with one batched encoder, faiss and servo call per decision, write the records
one episode at a time writes (times apart), because the batched calls give each row bitwise what a
batch of one gives (`plan2vec.nets.batch_of_ones`, checked by `batch_invariant`)."""
import json

import numpy as np
import pytest
import torch
from conftest import run_python

from plan2vec.nets import ConvEncoder, MLPEncoder, batch_invariant, batch_of_ones, to_input


def _images(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, 32, 32, 3), dtype=np.uint8)


@pytest.mark.parametrize("kind", ["conv", "mlp"])
def test_a_batch_under_batch_of_ones_gives_each_row_what_it_gives_alone(kind):
    torch.manual_seed(0)
    net = (ConvEncoder((32, 32, 3), 8) if kind == "conv" else MLPEncoder(5, 8)).eval()
    x = _images(12) if kind == "conv" else np.random.default_rng(1).normal(size=(12, 5)).astype(np.float32)

    @torch.no_grad()
    def fn(a):
        return net(to_input(a, torch.device("cpu"))).numpy()
    assert batch_invariant(fn, [x], 12)
    alone = np.concatenate([fn(np.array(r)[None]) for r in x])
    with batch_of_ones():
        np.testing.assert_array_equal(fn(x), alone)
        np.testing.assert_array_equal(fn(x[:5]), alone[:5])
    assert torch.nn.Linear.forward.__qualname__ == "Linear.forward"  # restored on the way out
    with batch_of_ones():
        pass
    assert not __import__("plan2vec.nets", fromlist=["_BATCH_OF_ONES"])._BATCH_OF_ONES


def test_batch_invariant_catches_a_function_whose_rows_depend_on_the_batch():
    x = np.random.default_rng(0).normal(size=(6, 3))
    assert not batch_invariant(lambda a: a - a.mean(0), [x], 6)
    assert batch_invariant(lambda a: 2 * a, [x], 6) and batch_invariant(lambda a: a, [x], 1)
    with pytest.raises(ValueError, match="6 rows needed"):
        batch_invariant(lambda a: a, [x[:3]], 6)


def _records(res):
    out = {}
    for p in sorted((res / "pointmass-open").glob("*.jsonl")):
        recs = [json.loads(l) for l in p.read_text().splitlines()]
        out[p.name] = [{k: v for k, v in r.items() if not (k.endswith("_ms") or "_ms_" in k or k.startswith("plan_ms"))}
                       for r in recs]
    return out


def test_lockstep_writes_the_records_of_one_episode_at_a_time(tmp_path):
    """A tiny trained run, learned servo: --eval-batch 8 (batched encoder, faiss and inverse model) and
    --eval-batch 1 write the same records for greedy, shortest-path, random (one at a time: it keeps its
    generator across episodes) and the oracle (ground-truth localisation), with the stuck escape on."""
    common = ["eval/closed_loop.py", "--task", "pointmass-open", "--data", str(tmp_path / "data"), "--collect-missing",
              "--frames", "1000", "--run", str(tmp_path / "run"),
              "--train-args=--local-metric.steps 60 --vi.updates 40 --no-figures", "--inverse.steps", "30",
              "--methods", "plan2vec/greedy", "dijkstra", "random", "oracle", "--servos", "learned", "--references",
              "--episodes", "12", "--gifs", "1", "--no-progress", "--eval-workers", "1"]
    got, summaries = {}, {}
    for b in (8, 1):
        res = tmp_path / f"b{b}"
        run_python([*common, "--results", str(res), "--eval-batch", str(b)], timeout=900)
        got[b] = _records(res)
        summaries[b] = {json.loads(p.read_text())["method"]: json.loads(p.read_text())["lockstep"]
                        for p in (res / "pointmass-open").glob("*.summary.json")}
    assert set(got[1]) == set(got[8]) and len(got[1]) == 4
    for name in got[1]:
        assert got[1][name] == got[8][name], name
        assert len(got[8][name]) == 12
    assert summaries[8]["plan2vec/greedy"] == {"batch": 8, "batched_localise": True, "batched_servo": True}
    assert summaries[8]["random"]["batch"] == 1 and summaries[8]["oracle"]["batched_localise"] is False
    assert all(s["batch"] == 1 for s in summaries[1].values())
    assert list((tmp_path / "b8" / "pointmass-open" / "gifs").glob("plan2vec-greedy--learned--*--ep0.gif"))


def test_the_eval_speed_table_rebuilds_from_its_json_and_its_records_did_not_differ(load_bench):
    """leaderboard/timings/eval_speed.md is generated from eval_speed.json alone, and every measured
    change left every record as it was."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "leaderboard" / "timings"
    bench = load_bench("eval_speed", "eval_speed_bench")
    entries = bench.load(root / "eval_speed.json")
    assert entries and bench.table(entries) == (root / "eval_speed.md").read_text()
    for e in entries:
        assert e["records"]["records"] > 0 and e["records"]["differing"] == 0 and not e["records"]["missing"], e


def test_a_batch_below_one_is_an_error_before_anything_runs(tmp_path):
    import dataclasses

    from eval.closed_loop import ClosedLoopConfig, check_inputs
    from eval.evaluation import evaluate
    cfg = ClosedLoopConfig(task="pointmass-open", eval_batch=0, data=tmp_path / "none", run=tmp_path / "run")
    with pytest.raises(SystemExit, match="--eval-batch 0: expected at least 1"):
        check_inputs(cfg)
    with pytest.raises(ValueError, match="--eval-batch -2"):
        evaluate(dataclasses.replace(cfg, eval_batch=-2), tmp_path / "none", None, None)
    assert not (tmp_path / "none").exists() and not (tmp_path / "run").exists()
