"""bench/rope_far_data.py: the far rope tier's data-size table rebuilds from its json, the rule picks the
smallest size whose dev oracle + learned servo reaches the target, and bad inputs are named."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def bench():
    spec = importlib.util.spec_from_file_location("rope_far_data", ROOT / "bench" / "rope_far_data.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(frames, oracle):
    cov = {k: {"episodes": 50, "median_m": 0.02, "within_success": 0.8} for k in ("rope-far/dev", "rope-far/test", "rope/dev")}
    return {"frames": frames, "seed": 0, "coverage": cov, "closed_loop": {"oracle/learned": {"success": oracle}}}


def test_the_rule_takes_the_smallest_size_that_meets_the_target(bench):
    assert bench.chosen([_row(5000, 0.84), _row(10000, 0.9), _row(20000, 0.96)]) == 10000
    assert bench.chosen([_row(5000, 0.84)]) is None
    md = bench.table({"rows": [_row(10000, 0.9), _row(5000, 0.84)]})
    assert md.index("| 5000, 0 |") < md.index("| 10000, 0 |") and "**10000 frames**" in md


def test_the_committed_table_rebuilds_from_its_json(bench):
    if not bench.JSON.exists():
        pytest.skip("no measurement committed")
    assert bench.table(bench.read_kept()) == bench.TABLE.read_text()


def test_bad_inputs_name_the_problem(bench, tmp_path, monkeypatch):
    bad = tmp_path / "rope_far_data.json"
    bad.write_text(json.dumps({"rows": 3}))
    monkeypatch.setattr(bench, "JSON", bad)
    with pytest.raises(SystemExit, match="is not a rope_far_data measurement file"):
        bench.read_kept()
    with pytest.raises(SystemExit, match="not a readable data set"):
        bench.coverage(tmp_path / "nothing")
    (tmp_path / "r" / "rope-far").mkdir(parents=True)
    (tmp_path / "r" / "rope-far" / "x.summary.json").write_text("{")
    with pytest.raises(SystemExit, match=r"x\.summary\.json: not a readable summary"):
        bench.closed_loop(tmp_path / "r", 5000, 0)
