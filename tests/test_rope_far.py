"""The rope's far-goal tier (`rope-far`, generator `pick-place-far`): its task, its episode files and its
generator. A far episode costs seconds to draw, so only one is regenerated here (the cheaper of 0 and 1)."""
import json

import numpy as np
import pytest

import sim
from eval import episodes as E
from sim.rope import RopeEnv

FIELDS = ("start", "goal_state", "goal_spec", "optimal", "budget", "start_distance", "goal_image_sha256", "extra")


@pytest.fixture(scope="module")
def far_sets():
    return {k: E.load("rope-far", kind=k) for k in ("test", "dev")}


def test_rope_far_is_the_rope_env_with_far_episodes():
    env = sim.make("rope-far")
    try:
        assert isinstance(env, RopeEnv) and env.task_id == "rope-far"
    finally:
        env.close()
    far, near = sim.traits("rope-far"), sim.traits("rope")
    assert far.episodes == "pick-place-far" and near.episodes == "pick-place-moves"
    assert far.data_task == "rope" and near.data_task == ""
    same = ("family", "collect_policy", "shard_frames", "path_cost", "inverse_model", "grid_frames", "mirror_symmetric")
    assert [getattr(far, f) for f in same] == [getattr(near, f) for f in same]
    assert sim.task_info("rope-far").tier == "rope"
    from sim.registry import task_order
    assert task_order("rope")[0] == task_order("rope-far")[0] and task_order("rope") < task_order("rope-far")  # its tier, after rope


def test_file_names_kinds_and_seeds_resolve(far_sets):
    assert E.episodes_path("rope-far").name == "rope-far-v1.json"
    assert E.episodes_path("rope-far", kind="dev").name == "rope-far-dev-v1.json"
    for kind, es in far_sets.items():
        assert (es.task, es.kind, es.version, len(es.episodes)) == ("rope-far", kind, 1, E.ROPE_FAR_N)
        assert es.seed == E.eval_seed("rope-far", kind)
        assert es.protocol == E.protocol("rope-far") and es.protocol["generator"] == "pick-place-far"
        assert [e.id for e in es.episodes] == list(range(E.ROPE_FAR_N))
    seeds = {E.eval_seed(t, k) for t in ("rope", "rope-far") for k in ("test", "dev")}
    assert len(seeds) == 4  # no far episode shares a seed with a near one
    assert "cleanup" in E.KINDS and not E.episodes_path("rope-far", kind="cleanup").exists()
    with pytest.raises(E.EpisodeError, match="no evaluation episodes for 'rope-far'"):
        E.load("rope-far", kind="cleanup")
    with pytest.raises(E.EpisodeError, match="holds 'rope-far' dev v1, expected 'rope' dev v1"):
        E.load("rope", path=E.episodes_path("rope-far", kind="dev"), kind="dev")


def test_far_goals_meet_the_threshold_and_the_budget_rule(far_sets):
    for es in far_sets.values():
        d = np.array([e.start_distance for e in es.episodes])
        assert d.min() >= E.ROPE_FAR_MIN_START == 0.18
        for e in es.episodes:
            k, o = e.extra["goal_moves"], e.extra["oracle_moves"]
            assert E.ROPE_FAR_MOVES[0] <= k <= E.ROPE_FAR_MOVES[1] and 1 <= o <= E.ROPE_FAR_ORACLE_CAP
            assert e.optimal == min(o, k) and e.budget == max(3 * o, 18) == E.rope_far_budget(o)
            assert e.start["actions"] == [] and len(e.goal_spec["actions"]) >= k  # the walk, replayed
            assert (e.goal_spec["seed"], e.goal_spec["attempt"]) == (e.start["seed"], e.start["attempt"])
    # the threshold is the near dev set's 90th percentile of start distance (0.17998 m), rounded to a cm
    near_dev = [e.start_distance for e in E.load("rope", kind="dev").episodes]
    assert round(float(np.percentile(near_dev, 90)), 2) == E.ROPE_FAR_MIN_START
    assert np.mean(np.asarray(near_dev) >= E.ROPE_FAR_MIN_START) == pytest.approx(0.10, abs=0.001)


def test_regenerating_one_far_episode_gives_the_files(far_sets):
    es = far_sets["dev"]
    i = min((0, 1), key=lambda j: es.episodes[j].extra["attempt"])  # the cheaper one to redraw
    env = sim.make("rope-far")
    try:
        fresh = E._rope_far_episode(env, es.seed, i)
        for f in FIELDS:
            assert E._close(getattr(fresh, f), getattr(es.episodes[i], f)), f
        # the start is a reset, the goal the start plus the walk: their distance is the one on file
        _, info = env.reset(options={"start": es.episodes[i].start})
        assert env.state_distance(info["state"], np.asarray(fresh.goal_state)) == pytest.approx(fresh.start_distance)
    finally:
        env.close()


@pytest.fixture(scope="module")
def bench():
    from importlib import util
    spec = util.spec_from_file_location("rope_far_bench", E.ROOT / "bench" / "rope_far.py")
    mod = util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_committed_table_rebuilds_from_its_json(bench, far_sets):
    kept = bench.read_kept()
    assert bench.table(kept) == bench.TABLE.read_text(), "python bench/rope_far.py --table-only"
    for kind, res in kept["sets"].items():  # measured on the committed episode files
        assert res["fingerprints"]["rope-far"] == far_sets[kind].fingerprint() and res["n"] == E.ROPE_FAR_N
        assert res["policies"]["oracle"]["reached"] == E.ROPE_FAR_N  # every kept goal: the oracle within its budget


def test_bad_inputs_name_the_problem(tmp_path, bench, monkeypatch):
    for bad in (0, -3, 2.5, True):
        with pytest.raises(E.EpisodeError, match="oracle moves must be an integer >= 1"):
            E.rope_far_budget(bad)
    assert (E.rope_far_budget(1), E.rope_far_budget(6), E.rope_far_budget(7)) == (18, 18, 21)
    with pytest.raises(SystemExit, match="--episodes 0: expected at least 1"):
        bench.main(["--episodes", "0"])
    bad = tmp_path / "rope_far.json"
    bad.write_text(json.dumps({"rows": []}))
    monkeypatch.setattr(bench, "JSON", bad)
    with pytest.raises(SystemExit, match="is not a rope_far measurement file"):
        bench.read_kept()
    assert bench.wilson(0, 50) == [0.0, pytest.approx(3.8416 / 53.8416, abs=1e-4)]  # z^2 / (n + z^2)
    assert bench.wilson(25, 50) == [pytest.approx(0.3664, abs=1e-4), pytest.approx(0.6336, abs=1e-4)]


def test_collected_shards_do_not_depend_on_the_task_id(tmp_path):
    """rope-far learns from the rope's data: a collection's arrays are the same bytes for both ids (only
    meta.json names the task), which is why its traits say data_task = 'rope'."""
    from collect.core import CollectConfig, collect

    out = {t: collect(CollectConfig(task=t, n=4, episode_length=2, seed=3, workers=1, out=tmp_path / t),
                      progress=False) for t in ("rope", "rope-far")}
    a, b = (sorted((p.relative_to(out[t]), p.read_bytes()) for p in (out[t] / "shards").rglob("*.npy")) for t in out)
    assert len(a) == len(b) >= 4 and a == b
    metas = {t: json.loads((out[t] / "meta.json").read_text()) for t in out}
    assert (metas["rope"]["task"], metas["rope-far"]["task"]) == ("rope", "rope-far")


def test_rope_far_learns_from_the_ropes_data_sets_and_runs(tmp_path):
    """data_task: the closed loop's and the grid's default data set, graph run and servo are the rope's, and
    the closed loop accepts a rope data set for rope-far but still refuses another task's, naming both ids."""
    from collect.core import CollectConfig, collect
    from eval.closed_loop import ClosedLoopConfig, default_data, default_run
    from eval.evaluation import evaluate

    assert sim.data_task("rope-far") == "rope" and sim.data_task("rope") == "rope"
    assert sim.data_task("pointmaze-large") == "pointmaze-large"
    cfg = ClosedLoopConfig(task="rope-far", seed=2)
    assert default_data(cfg).name == "rope-n5000-s2" and default_run(cfg).parts[-2:] == ("rope", "main-n5000-s2")
    data = tmp_path / "open"
    collect(CollectConfig(task="pointmass-open", n=100, workers=1), out=data, progress=False)
    with pytest.raises(SystemExit, match="holds 'pointmass-open', not 'rope-far' or 'rope'"):
        evaluate(ClosedLoopConfig(task="rope-far", progress=False), data, None, None)


def test_rope_far_collects_the_ropes_data_set(tmp_path, monkeypatch):
    """A rope-far job with no data set collects the rope's (meta.json says 'rope'), so that the rope tier's
    jobs find it complete and share its runs instead of collecting the same frames again."""
    import collect.core
    from eval.closed_loop import ClosedLoopConfig, prepare

    seen = []

    def fake_collect(cc, out=None, progress=True):
        seen.append(cc.task)
        raise RuntimeError("stop after the collection's config")

    monkeypatch.setattr(collect.core, "collect", fake_collect)
    cfg = ClosedLoopConfig(task="rope-far", frames=25, data=tmp_path / "d", collect_missing=True,
                           methods=("random",), servos=("oracle",), progress=False)
    with pytest.raises(RuntimeError, match="stop after"):
        prepare(cfg)
    assert seen == ["rope"]
