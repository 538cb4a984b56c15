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


def _variant_results(root, successes, mins, repeated, key="k1", frames=5000):
    d = root / "rope-far"
    d.mkdir(parents=True, exist_ok=True)
    recs = [{"result_key": key, "episode_set": "dev", "data_frames": frames, "seed": 0, "episode": i,
             "success": s, "min_distance": m, "repeated_frames": r, "agent": {"servo_retries": 3},
             "inverse_model": str(root / "inv.pt"), "inverse_model_sha": "abc", "code_version": "x"}
            for i, (s, m, r) in enumerate(zip(successes, mins, repeated))]
    (d / f"oracle--learned--{key}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    (root / "inv.json").write_text(json.dumps({"steps": 4500, "val_pick_error_median_m": 0.0155,
                                               "val_place_error_median_m": 0.0141}))


def test_a_servo_variant_row_counts_successes_near_misses_and_missed_picks(bench, tmp_path):
    _variant_results(tmp_path / "a", [True, False, True, False], [0.01, 0.03, 0.02, 0.05], [0, 2, 1, 0])
    v = bench.servo_variant("retries", tmp_path / "a", 5000)
    assert v["success"] == 0.5 and v["failures_min_distance_m"] == [0.03, 0.04, 0.05]
    assert v["episodes_with_a_repeated_frame"] == 2 and v["servo_retries"] == 3
    assert v["inverse_model"] == {"steps": 4500, "pick_error_m": 0.0155, "place_error_m": 0.0141}
    md = bench.table({"rows": [_row(5000, 0.5)], "servo_variants": [v]})
    assert "| retries | 5000, 0 | 50% (4) | 0.030 / 0.040 / 0.050 | 2 | 3 | 4500 | 1.6 cm / 1.4 cm |" in md
    with pytest.raises(SystemExit, match="no rope-far dev result of oracle with the learned servo at 10000"):
        bench.servo_variant("x", tmp_path / "a", 10000)
    (tmp_path / "b" / "rope-far").mkdir(parents=True)
    (tmp_path / "b" / "rope-far" / "oracle--learned--x.jsonl").write_text("{not json\n")
    with pytest.raises(SystemExit, match=r"oracle--learned--x\.jsonl: not a readable result file"):
        bench.servo_variant("x", tmp_path / "b", 5000)
    _variant_results(tmp_path / "a", [True], [0.01], [0], key="k2")
    with pytest.raises(SystemExit, match="2 oracle/learned dev results"):
        bench.servo_variant("x", tmp_path / "a", 5000)
