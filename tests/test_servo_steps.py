"""bench/servo_steps.py: the learned servo's inverse-model variants compared on dev episodes only."""
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ss(load_bench):
    return load_bench("servo_steps")


def _variant(tmp_path: Path, name: str, steps: int, success: dict, episode_set: str = "dev") -> str:
    im = tmp_path / f"im-{name}"
    im.mkdir()
    (im / "inverse_model.json").write_text(json.dumps({
        "steps": steps, "batch": 128, "k_max": 2, "val_mse": 0.1, "val_mse_constant": 0.48,
        "val_cosine_median": 0.98, "train_seconds": 200.0, "config": {"widths": [16, 32, 32, 32], "downsample": 2}}))
    res = tmp_path / f"res-{name}" / "pointmaze-giant"
    res.mkdir(parents=True)
    for m, s in success.items():
        (res / f"{m.replace('/', '-')}--learned--x.summary.json").write_text(json.dumps({
            "method": m, "servo": "learned", "episode_set": episode_set, "success": s, "episodes": 100, "seed": 0,
            "data_frames": 100000}))
    return f"{name} steps={im}:{res.parent}"


def test_variants_are_tabled_from_dev_results_and_merged_by_label(ss, tmp_path):
    out = tmp_path / "dev"
    out.mkdir()
    a = _variant(tmp_path, "a", 1000, {"oracle": 0.0, "dijkstra": 0.0})
    b = _variant(tmp_path, "b", 4000, {"oracle": 1.0, "dijkstra": 0.78, "plan2vec/greedy": 0.44})
    text = ss.main(["--variant", a, b, "--out", str(out)])
    assert "| pointmaze-giant | a steps | 1000 | 16 32 32 32 | 2 | 0.100 (0.480) | 0.980 | 200 | 0 % (100, seed 0) | 0 % (100, seed 0) | – |" in text
    assert "| 4000 |" in text and "78 % (100, seed 0) | 44 % (100, seed 0) |" in text
    # a variant measured again replaces its entry; --table-only rebuilds the same table
    ss.main(["--variant", b, "--out", str(out)])
    assert len(json.loads((out / "servo_steps.json").read_text())["entries"]) == 2
    assert ss.main(["--table-only", "--out", str(out)]) == (out / "servo_steps.md").read_text()


def test_a_test_episode_result_or_a_missing_report_is_refused_naming_it(ss, tmp_path):
    t = _variant(tmp_path, "t", 4000, {"oracle": 1.0}, episode_set="test")
    with pytest.raises(SystemExit, match=r"oracle--learned--x\.summary\.json: a 'test' result"):
        ss.main(["--variant", t, "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"nowhere/inverse_model\.json: not a readable"):
        ss.main(["--variant", f"x={tmp_path / 'nowhere'}:{tmp_path}", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="expected LABEL=IM_DIR:RESULTS"):
        ss.main(["--variant", "no-equals-sign", "--out", str(tmp_path)])


def test_the_committed_table_rebuilds_from_its_json(ss):
    if not (ROOT / "leaderboard" / "dev" / "servo_steps.json").exists():
        pytest.skip("no committed servo_steps.json")
    assert ss.table(ss.load(ROOT / "leaderboard" / "dev")) == (ROOT / "leaderboard" / "dev" / "servo_steps.md").read_text()
