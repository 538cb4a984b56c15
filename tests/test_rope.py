"""Rope-specific behaviour (the contract itself is covered by tests/test_tasks.py)."""
import json
from dataclasses import replace

import numpy as np
import pytest

import sim
from collect.rope_policy import RopeRandomPolicy
from sim.rope import (PICK_BOUND, PLACE_BOUND, RopeEnv, mirror_distance, pixel_to_table, polyline_distance,
                      table_to_pixel)


@pytest.fixture(scope="module")
def straight():
    """A straight rope (no random moves at reset): cheap to reset."""
    env = RopeEnv(init_moves=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def env():
    e = sim.make("rope")
    yield e
    e.close()


def test_registered_with_contract_attributes():
    e = sim.make("rope")
    assert isinstance(e, RopeEnv) and e.task_id == "rope" and "rope" in sim.task_ids()
    assert e.state_dim == 2 * e.n_keypoints and 8 <= e.n_keypoints <= 16
    assert e.action_dim == 4
    np.testing.assert_array_equal(e.action_high, [PICK_BOUND, PICK_BOUND, PLACE_BOUND, PLACE_BOUND])
    np.testing.assert_array_equal(e.action_low, -e.action_high)
    assert e.params.time_step <= 1 / 480
    with pytest.raises(NotImplementedError):
        e.render_state(np.zeros(e.state_dim))
    e.close()


def test_pick_on_rope_moves_it_and_pick_beside_does_not(straight):
    obs0, info = straight.reset(seed=0)
    kp = info["state"].reshape(-1, 2)
    mid = kp[len(kp) // 2]
    tangent = kp[-1] - kp[0]
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    # beside the rope: 4 cm from its centre line (twice the grasp radius), placed far away
    beside = mid + 0.04 * normal
    assert polyline_distance(beside, kp) > 0.035
    obs1, _, term, _, info1 = straight.step(np.r_[beside, beside + 0.1 * normal])
    assert not term and not info1["moved"]
    np.testing.assert_array_equal(info1["state"], info["state"])
    np.testing.assert_array_equal(obs1, obs0)
    # on the rope: the middle keypoint ends near the place point, the ends move less
    place = mid + 0.08 * normal
    obs2, _, term, _, info2 = straight.step(np.r_[mid, place])
    kp2 = info2["state"].reshape(-1, 2)
    assert not term and info2["moved"]
    assert np.linalg.norm(kp2[len(kp) // 2] - place) < 0.015
    assert straight.state_distance(info2["state"], info["state"]) > 0.02
    assert np.abs(obs2.astype(int) - obs0.astype(int)).sum() > 0
    # and it stays a rope: length within 3 % of the rest length
    length = np.linalg.norm(np.diff(straight._ring_centres(straight._nodes()), axis=0), axis=1).sum()
    assert abs(length - straight.params.length) < 0.03 * straight.params.length


def test_keypoints_lie_on_the_drawn_rope(straight):
    obs, info = straight.reset(seed=4)
    rope = obs[:, :, 0].astype(int) - obs[:, :, 1] > 60  # red rope on a beige table
    assert 60 < rope.sum() < 300  # ~32 x 3 px
    rows, cols = np.nonzero(rope)
    n = straight.image_size
    kp = info["state"].reshape(-1, 2)
    for r, c in table_to_pixel(kp, n) - 0.5:  # pixel centres sit at index + 0.5
        assert np.hypot(cols - c, rows - r).min() < 1.5
    np.testing.assert_allclose(pixel_to_table(table_to_pixel(kp, n), n), kp, atol=1e-12)


def test_replay_reset_is_exact(env):
    obs, info = env.reset(seed=11)
    pol = RopeRandomPolicy(env, np.random.default_rng(3))
    for _ in range(3):
        obs, _, term, _, info = env.step(pol.act(obs, info))
        assert not term and info["moved"]
    spec = json.loads(json.dumps(env.reset_spec()))  # survives JSON
    assert spec["seed"] == 11 and len(spec["actions"]) == 3
    env.reset(seed=5)  # something else in between
    obs_r, info_r = env.reset(options={"start": spec})
    np.testing.assert_array_equal(info_r["state"], info["state"])
    np.testing.assert_array_equal(obs_r, obs)
    other = RopeEnv()  # a fresh world in a fresh client gives the same keypoints
    _, info_o = other.reset(options={"start": spec})
    other.close()
    np.testing.assert_array_equal(info_o["state"], info["state"])
    assert env.reset_spec() == spec  # the replayed actions are the spec's actions again


def test_distance_is_mirror_symmetric_and_grows_with_displacement():
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.1, 0.1, (5, 22))
    rev = a.reshape(5, -1, 2)[:, ::-1].reshape(5, -1)
    np.testing.assert_allclose(mirror_distance(a, rev), 0.0, atol=1e-15)
    np.testing.assert_allclose(mirror_distance(a, a), 0.0, atol=1e-15)
    shift = np.tile([0.6, 0.8], 11)  # unit vector per keypoint
    d = [float(mirror_distance(a[0], a[0] + s * shift)) for s in (0.005, 0.01, 0.02, 0.04)]
    np.testing.assert_allclose(d, [0.005, 0.01, 0.02, 0.04], rtol=1e-9)  # a translation by s costs s
    assert np.all(np.diff(d) > 0)
    assert mirror_distance(a, rev[::-1]).shape == (5,)  # broadcasts over leading axes
    assert mirror_distance(a[:, None], a[None]).shape == (5, 5)
    env = RopeEnv.__new__(RopeEnv)  # the env method is the same function
    np.testing.assert_array_equal(env.state_distance(a, rev), mirror_distance(a, rev))


def test_blow_up_detector_fires_on_a_forced_explosion():
    env = RopeEnv(init_moves=0, spring_stiffness=1e5)  # 1000x too stiff for 480 Hz
    obs, info = env.reset(seed=0)  # a rope at rest does not explode...
    kp = info["state"].reshape(-1, 2)
    obs2, reward, term, trunc, info2 = env.step(np.r_[kp[3], kp[3] + [0.05, 0.08]])  # ...one that moves does
    assert term and not trunc and info2["invalid"] and "blow_up" in info2
    assert env.stats["blow_ups"] == 1
    assert np.all(np.isfinite(info2["state"])) and np.isfinite(reward)
    np.testing.assert_array_equal(obs2, obs)  # the last valid frame, never a garbage render
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.r_[kp[3], kp[3]])
    obs, info = env.reset(seed=0)  # a reset makes the env usable again
    assert not info["invalid"]
    env.close()


class _ExplodesFirstEpisode(RopeEnv):
    """Builds its first episode with a 1000x too stiff rope, so that episode's first action blows up."""

    def __init__(self, **kw):
        super().__init__(init_moves=0, **kw)
        self._good, self._resets = self.params, 0

    def reset(self, seed=None, options=None):
        self.params = replace(self._good, spring_stiffness=1e5) if self._resets == 0 else self._good
        self._resets += 1
        return super().reset(seed=seed, options=options)


def test_exploded_episode_is_not_written(tmp_path, monkeypatch):
    core = pytest.importorskip("collect.core")
    from collect.dataset import open_dataset

    bomb = _ExplodesFirstEpisode()
    monkeypatch.setitem(core._ENV_CACHE, ("rope", 64), bomb)  # the collector's per-process env
    # one worker: the monkeypatched blow-up lives in this process only
    cfg = core.CollectConfig(task="rope", n=6, episode_length=3, shard_frames=3, seed=0, workers=1)
    out = core.collect(cfg, out=tmp_path / "ds", progress=False)
    ds = open_dataset(out, verify=True)
    assert ds.meta["invalid_episodes"] == 1 and bomb.stats["blow_ups"] == 1
    assert len(ds) == 6 and len(ds.episodes) == 2
    # episode 0 holds its second attempt only; the exploded first attempt left no frame behind
    seeds = ds.episodes[:, 3]  # (episode index, first frame, length, seed, is_val)
    assert int(seeds[0]) == core.episode_seeds(0, 0, 1)[0]
    assert int(seeds[1]) == core.episode_seeds(0, 1, 0)[0]
    assert np.all(np.isfinite(np.asarray(ds.states)))


def test_oracle_action_reaches_a_reachable_goal(env):
    obs, info = env.reset(seed=21)
    start_spec = env.reset_spec()
    pol = RopeRandomPolicy(env, np.random.default_rng(8))
    for _ in range(2):
        obs, _, _, _, info = env.step(pol.act(obs, info))
    goal = info["state"]
    _, info = env.reset(options={"start": start_spec, "goal_state": goal})
    d0 = info["distance"]
    assert d0 > env.success_threshold
    for _ in range(6):  # budget 3x the number of moves that made the goal
        _, reward, _, _, info = env.step(env.oracle_action(goal))
        assert reward == -info["distance"]
        if info["success"]:
            break
    assert info["distance"] < 0.5 * d0


def test_default_goal_is_seeded_and_goal_option_is_used(straight):
    _, a = straight.reset(seed=2)
    _, b = straight.reset(seed=2)
    _, c = straight.reset(seed=3)
    np.testing.assert_array_equal(a["goal_state"], b["goal_state"])
    assert mirror_distance(a["goal_state"], c["goal_state"]) > 1e-3
    assert a["goal_state"].shape == (straight.state_dim,) and not a["success"]
    _, d = straight.reset(seed=2, options={"goal_state": a["state"]})
    assert d["distance"] == 0.0 and d["success"]
