"""The learned servo's training pairs (eval/inverse_model.py) and the evidence for them
(bench/servo_follow.py, leaderboard/dev/servo_follow/): pairs 1 or 2 frames apart by default, a run's model
trained under another default is named and trained again, and the committed dev figures say why."""
import json
from pathlib import Path

import pytest

from eval.inverse_model import DEFAULT_K_MAX, InverseModelConfig, resolve, stale_reason

ROOT = Path(__file__).resolve().parents[1]
FOLLOW = ROOT / "leaderboard" / "dev" / "servo_follow"


@pytest.mark.parametrize("task,k,target", [("pointmaze-medium", 2, "sum"), ("pointmass-open", 2, "sum"),
                                           ("rope", 1, "first")])
def test_the_default_pairs_are_one_or_two_frames_apart(task, k, target):
    """Navigation: k ≤ 2 (k ≤ 4 pressed into walls, k = 1 followed far waypoints worse); the rope's
    pick-and-place model reads one move per pair."""
    assert DEFAULT_K_MAX == 2
    assert resolve(InverseModelConfig(), task) == (k, target)
    assert resolve(InverseModelConfig(k_max=4), task) == (4, target)  # still an option
    with pytest.raises(ValueError, match="k_max must be at least 1"):
        resolve(InverseModelConfig(k_max=0), task)


def _report(path: Path, **kw) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps({"k_max": 1, "target": "sum", "arch": "regress", **kw}))
    return path


def test_a_model_trained_under_another_default_is_named(tmp_path):
    cfg = InverseModelConfig()
    old = _report(tmp_path / "old" / "inverse_model.pt", k_max=4)
    assert stale_reason(old, cfg, "pointmaze-medium") == "k_max 4 (now 2)"
    assert stale_reason(old, InverseModelConfig(k_max=4), "pointmaze-medium") is None  # asked for explicitly
    assert stale_reason(_report(tmp_path / "new" / "inverse_model.pt", k_max=2), cfg, "pointmaze-medium") is None
    assert stale_reason(_report(tmp_path / "one" / "inverse_model.pt"), cfg, "pointmaze-medium") == "k_max 1 (now 2)"
    assert stale_reason(_report(tmp_path / "rope" / "inverse_model.pt", target="first", arch="heatmap"), cfg, "rope") is None
    mean = _report(tmp_path / "mean" / "inverse_model.pt", k_max=4, target="mean")
    assert stale_reason(mean, cfg, "pointmass-open") == "k_max 4 (now 2), target mean (now sum)"
    assert stale_reason(tmp_path / "none" / "inverse_model.pt", cfg, "pointmass-open") is None  # no report: trusted


def test_the_giant_maze_trains_its_servo_longer_and_a_shorter_trained_model_is_named_stale(tmp_path):
    """Its traits set 4000 steps (1000 left its 128 px inverse model at a median cosine of 0.76 and the
    oracle planner with it at 0 %); the other mazes keep the architecture's 1000, the rope its 1500."""
    from eval.inverse_model import resolve_arch
    cfg = InverseModelConfig()
    assert resolve_arch(cfg, "pointmaze-giant")[1] == 4000
    assert [resolve_arch(cfg, t)[1] for t in ("pointmaze-medium", "pointmaze-large", "pointmass-cmaze", "rope")] == \
        [1000, 1000, 1000, 1500]
    assert resolve_arch(InverseModelConfig(steps=500), "pointmaze-giant")[1] == 500  # asked for explicitly
    short = _report(tmp_path / "giant" / "inverse_model.pt", k_max=2, steps=1000)
    assert stale_reason(short, cfg, "pointmaze-giant") == "steps 1000 (now 4000)"
    assert stale_reason(short, cfg, "pointmaze-large") is None
    assert stale_reason(_report(tmp_path / "old" / "inverse_model.pt", k_max=2), cfg, "pointmaze-giant") is None  # no steps: trusted


@pytest.fixture(scope="module")
def open_ds(tmp_path_factory):
    from collect.core import CollectConfig, collect
    from collect.dataset import open_dataset
    return open_dataset(collect(CollectConfig(task="pointmass-open", n=1000, seed=5, workers=1),
                                out=tmp_path_factory.mktemp("servo") / "open", progress=False))


def test_the_default_pairs_label_a_frame_pair_with_the_summed_actions_between(open_ds):
    """k ≤ 2 and the 'sum' target: the label of (x_t, x_t+k) is clip(a_t + … + a_t+k−1), the command
    that covers the pair's displacement in one step."""
    import numpy as np

    from eval.inverse_model import PairSampler
    k, target = resolve(InverseModelConfig(), open_ds.task)
    s = PairSampler(open_ds, "train", k, target, seed=0, low=-np.ones(2), high=np.ones(2))
    i, j, y = s.sample(2000)
    assert set(np.unique(j - i)) == {1, 2}
    a = np.asarray(open_ds.actions, np.float64)
    want = np.clip(np.stack([a[i:j].sum(0) for i, j in zip(i, j)]), -1, 1)
    np.testing.assert_allclose(y, want, atol=1e-6)


def test_the_servo_follow_table_rebuilds_from_its_records(load_bench):
    bench = load_bench("servo_follow", "servo_follow_bench")
    assert bench.table() == (ROOT / "leaderboard" / "dev" / "servo_follow.md").read_text()


def _follow(task: str, k: int) -> dict:
    (path,) = FOLLOW.glob(f"{task}-n*-s0-k{k}.json")
    return json.loads(path.read_text())


@pytest.mark.parametrize("task", ["pointmaze-medium", "pointmaze-large"])
def test_the_default_pairs_let_the_servo_follow_the_oracle_plan_through_a_maze(task):
    """The committed dev evidence behind the default: with pairs up to 4 steps apart the servo pressed
    into walls (whole OGBench tasks failed); with pairs up to 2 apart it follows the plan."""
    new, old = _follow(task, DEFAULT_K_MAX), _follow(task, 4)
    assert new["episodes"] == old["episodes"] == 100 and new["episode_set"] == "dev"
    assert new["success"] >= 0.95 and new["success"] - old["success"] >= 0.2
    assert min(new["success_by_group"].values()) >= 0.9 > min(old["success_by_group"].values())
    assert new["moved_per_decision_m"] > 1.3 * old["moved_per_decision_m"]  # old: pinned at walls


@pytest.mark.parametrize("task", ["pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms"])
def test_the_default_pairs_cost_the_rooms_nothing(task):
    new, old = _follow(task, DEFAULT_K_MAX), _follow(task, 4)
    assert new["success"] >= old["success"] - 0.02 and new["success"] >= 0.97


def test_the_leaderboard_names_a_row_made_with_the_old_servo():
    """A learned-servo row says when its inverse model was trained on pairs other than consecutive frames
    (records before the field: the point mass's old default k ≤ 4, the rope's 1)."""
    from eval.leaderboard import servo_cell, servo_pairs
    old = {"task": "pointmass-cmaze", "servo": "learned"}
    new = {**old, "servo_pairs_k_max": 2}
    assert (servo_pairs(old), servo_pairs(new)) == (4, 2)
    assert servo_pairs({"task": "rope", "servo": "learned"}) == 1
    assert servo_pairs({"task": "pointmass-cmaze", "servo": "oracle"}) is None
    maze = {"task": "pointmaze-medium", "servo": "learned"}
    assert servo_cell({**maze, "servo_pairs_k_max": [4]}) == "learned (pairs k ≤ 4)"
    assert servo_cell({**maze, "servo_pairs_k_max": [1]}) == "learned (pairs k ≤ 1)"
    assert servo_cell({**maze, "servo_pairs_k_max": [2]}) == "learned"
    assert servo_cell({"task": "rope", "servo": "learned", "servo_pairs_k_max": [1]}) == "learned"
    assert servo_cell({**maze, "servo": "oracle", "servo_pairs_k_max": []}) == "oracle"


def test_the_servo_bench_names_a_wrong_task_and_the_records_tolerate_a_missing_report(load_bench, tmp_path):
    from eval.jobs import inverse_pair_range
    bench = load_bench("servo_follow", "servo_follow_bench")
    with pytest.raises(SystemExit, match="unknown task nope"):
        bench.main(["--task", "nope"])
    with pytest.raises(SystemExit, match="name at least one task"):
        bench.main([])
    assert inverse_pair_range(tmp_path / "none.pt") is None
    (tmp_path / "bad.json").write_text("{not json")
    assert inverse_pair_range(tmp_path / "bad.pt") is None
    assert inverse_pair_range(_report(tmp_path / "ok" / "inverse_model.pt", k_max=2)) == 2


def test_a_grid_default_job_lets_the_closed_loop_check_its_servo_and_an_ablation_shares_the_default_runs(tmp_path):
    """The grid names no inverse model for a default job or its passes (the closed loop then takes the run's
    own and trains it again when its report is stale); an ablation job, whose run is its own, names the
    default run's."""
    from eval.leaderboard import LeaderboardConfig, grid_jobs
    cfg = LeaderboardConfig(tasks=("pointmaze-giant",), seeds=(0,), frames=100000, root=tmp_path,
                            ablation_tasks=("pointmaze-giant",), ablation_tags=("soft",), progress=False)
    by = {tag: cl for _, _, tag, cl in grid_jobs(cfg)}
    assert set(by) == {"", "escape-off", "soft"}
    assert by[""].inverse_model is None and by["escape-off"].inverse_model is None
    assert by["soft"].inverse_model == tmp_path.resolve() / "runs" / "pointmaze-giant" / "main-n100000-s0" / "inverse_model.pt"
    assert by["soft"].run.name == "main-n100000-s0-soft"
