"""Every registered task as a gymnasium.Env: gymnasium's own check_env, the same episodes as sim, goal images."""
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.gym_env import Plan2VecEnv, gym_id, register_gymnasium_envs, task_of

ROOT = Path(__file__).resolve().parents[1]
TASKS = sim.task_ids()


def test_every_task_is_registered():
    ids = set(register_gymnasium_envs())
    assert ids == {f"plan2vec/{t}-v1" for t in TASKS} and ids <= set(gymnasium.registry)
    assert task_of("plan2vec/pointmass-open-v1") == "pointmass-open" and task_of("CartPole-v1") is None


@pytest.mark.parametrize("task", TASKS)
def test_check_env(task):
    env = gymnasium.make(gym_id(task))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    gym_warnings = [str(w.message) for w in caught if "WARN" in str(w.message)]
    assert gym_warnings == []  # not even a warning from gymnasium's checker
    u = env.unwrapped
    s = u.task.image_size
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (s, s, 3), np.uint8)
    np.testing.assert_array_equal(env.action_space.low, u.task.action_low.astype(np.float32))
    np.testing.assert_array_equal(env.action_space.high, u.task.action_high.astype(np.float32))
    obs, info = env.reset(seed=0)
    assert set(info) >= {"state", "goal_state", "distance", "success"} and "goal_rendered" not in info
    np.testing.assert_array_equal(env.render(), obs)
    env.close()


def test_same_episode_as_the_sim_task():
    env = gymnasium.make("plan2vec/pointmass-cmaze-v1")
    task = sim.make("pointmass-cmaze")
    o1, i1 = env.reset(seed=5)
    o2, i2 = task.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        o1, r1, term, trunc, i1 = env.step(a)
        o2, r2, _, _, i2 = task.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == pytest.approx(-i1["distance"]) and r1 == r2 and not term and not trunc
    # an unseeded reset after a seeded one is deterministic (the task seed comes from np_random)
    env.reset(seed=9)
    a = env.reset()[0]
    env.reset(seed=9)
    np.testing.assert_array_equal(env.reset()[0], a)
    env.close()
    task.close()


def test_goal_image_where_the_task_draws_states():
    env = gymnasium.make("plan2vec/pointmass-fourrooms-v1")
    obs, info = env.reset(seed=1, options={"render_goal": True})
    g = info["goal_rendered"]
    assert g.shape == (64, 64, 3) and g.dtype == np.uint8
    np.testing.assert_array_equal(g, env.unwrapped.task.render_state(info["goal_state"]))
    np.testing.assert_array_equal(info["goal"], g)
    assert info["goal"] is not g and np.abs(g.astype(int) - obs).sum() > 0  # the mass is elsewhere
    goal = np.array([0.2, 0.2, 0.0, 0.0])
    _, info = env.reset(seed=1, options={"goal_state": goal, "render_goal": True})
    np.testing.assert_array_equal(info["goal_state"], goal)
    np.testing.assert_array_equal(info["goal_rendered"], env.unwrapped.task.render_state(goal))
    # the constructor flag turns it on for every reset (vector envs pass no options)
    env2 = gymnasium.make("plan2vec/pointmass-fourrooms-v1", render_goal=True)
    assert "goal_rendered" in env2.reset(seed=1)[1]
    env.close()
    env2.close()


def test_goal_image_of_the_rope_comes_from_a_goal_spec():
    task = sim.make("rope")
    goal_obs, goal_info = task.reset(seed=11)
    goal_spec = task.reset_spec()
    task.close()
    env = gymnasium.make("plan2vec/rope-v1")
    obs, info = env.reset(seed=3, options={"goal_spec": goal_spec, "render_goal": True})
    np.testing.assert_array_equal(info["goal_rendered"], goal_obs)
    np.testing.assert_allclose(info["goal_state"], goal_info["state"])
    assert info["distance"] > 0 and np.abs(obs.astype(int) - goal_obs).sum() > 0
    with pytest.raises(ValueError, match="goal_spec"):
        env.reset(seed=3, options={"render_goal": True})  # the rope cannot draw its default goal state
    env.close()


def test_make_kwargs_image_size_and_time_limit():
    env = gymnasium.make("plan2vec/pointmass-open-v1", image_size=32, max_episode_steps=3)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (32, 32, 3) and env.observation_space.shape == (32, 32, 3)
    truncated = [env.step(env.action_space.sample())[3] for _ in range(3)]
    assert truncated == [False, False, True]
    with pytest.raises(ValueError, match="render_mode"):
        Plan2VecEnv("pointmass-open", render_mode="human")
    env.close()


def test_a_task_registered_later_is_added():
    from sim.pointmass import PointMassEnv
    sim.register("pointmass-gymtest", lambda **kw: PointMassEnv("ring", **kw), "temporary", traits=sim.NAVIGATION)
    try:
        assert "plan2vec/pointmass-gymtest-v1" in register_gymnasium_envs()
        env = gymnasium.make("plan2vec/pointmass-gymtest-v1")
        assert env.reset(seed=0)[0].shape == (64, 64, 3) and env.unwrapped.task.task_id == "pointmass-gymtest"
        env.close()
    finally:
        sim.unregister("pointmass-gymtest")
        gymnasium.registry.pop("plan2vec/pointmass-gymtest-v1", None)


@pytest.mark.parametrize("code", [
    "import gymnasium, sim; env = gymnasium.make('plan2vec/pointmass-ring-v1')",
    "import gymnasium; env = gymnasium.make('sim:plan2vec/pointmass-ring-v1')",  # gymnasium imports sim itself
])
def test_make_in_a_fresh_interpreter(code):
    r = subprocess.run([sys.executable, "-c", code + "; print(env.reset(seed=0)[0].shape)"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "(64, 64, 3)"
