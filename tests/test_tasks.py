"""Conformance over every registered task: the task contract of docs/ARCHITECTURE.md."""
import numpy as np
import pytest

import sim
from collect.policies import settings_for

TASKS = sim.task_ids()
STEPS = {"rope": 3}  # the soft-body rope costs ~0.5 s a step


def _n(task):
    return STEPS.get(task.split("-")[0], 12)


def rollout(env, seed, n):
    obs, info = env.reset(seed=seed)
    pol = settings_for(env.task_id).policy(env, np.random.default_rng(seed))
    pol.reset(obs, info)
    frames, states = [obs], [info["state"]]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(pol.act(obs, info))
        assert not term and not trunc
        frames.append(obs)
        states.append(info["state"])
    return np.stack(frames), np.stack(states), info


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = sim.make(request.param)
    yield e
    e.close()


def test_registry_lists_all_tasks():
    for t in ("pointmass-open", "pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms"):
        assert t in TASKS


def test_unknown_task_lists_known_ids():
    with pytest.raises(sim.UnknownTaskError) as e:
        sim.make("pointmass-nope")
    assert "pointmass-open" in str(e.value) and "pointmass-nope" in str(e.value)


def test_shapes_dtypes_finite(env):
    frames, states, info = rollout(env, 0, _n(env.task_id))
    assert frames.shape[1:] == (env.image_size, env.image_size, 3) and frames.dtype == np.uint8
    assert states.shape[1:] == (env.state_dim,) and np.all(np.isfinite(states))
    assert info["goal_state"].shape == (env.state_dim,)
    assert np.isfinite(info["distance"]) and isinstance(info["success"], bool)
    assert frames.std() > 1.0  # not a blank image
    assert env.action_low.shape == env.action_high.shape == (env.action_dim,)


def test_same_seed_same_trajectory(env):
    f1, s1, _ = rollout(env, 7, _n(env.task_id))
    f2, s2, _ = rollout(env, 7, _n(env.task_id))
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(s1, s2)


def test_randomised_starts(env):
    starts = [env.reset(seed=s)[1]["state"] for s in range(4)]
    d = [env.state_distance(starts[i], starts[j]) for i in range(4) for j in range(i + 1, 4)]
    assert min(d) > 1e-3


def test_actions_move_the_agent(env):
    _, states, _ = rollout(env, 1, _n(env.task_id))
    moved = [env.state_distance(states[i], states[i + 1]) for i in range(len(states) - 1)]
    assert np.mean(np.asarray(moved) > 1e-4) > 0.5


def test_success_agrees_with_distance(env):
    obs, info = env.reset(seed=3)
    assert info["success"] == (info["distance"] < env.success_threshold)
    here = info["state"]
    _, info = env.reset(options={"start": env.reset_spec(), "goal_state": here})
    assert info["distance"] < 1e-6 and info["success"]


def test_reset_spec_restores_exactly(env):
    frames, states, _ = rollout(env, 5, 2)
    spec = env.reset_spec()
    obs, info = env.reset(options={"start": spec})
    np.testing.assert_allclose(info["state"], states[-1], atol=1e-6)
    assert np.abs(obs.astype(int) - frames[-1].astype(int)).mean() < 1.0


def test_bad_action_is_rejected(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(env.action_dim + 1))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(env.action_dim, np.nan))


# ---- point mass only ----------------------------------------------------------------------
POINTMASS = [t for t in TASKS if t.startswith("pointmass")]


@pytest.mark.parametrize("task", POINTMASS)
def test_render_state_leaves_episode_alone(task):
    env = sim.make(task)
    obs, info = env.reset(seed=0)
    other = env.render_state(env.sample_free_position(np.random.default_rng(1)))
    assert np.abs(other.astype(int) - obs.astype(int)).sum() > 0
    obs2, _, _, _, info2 = env.step([0.0, 0.0])
    assert np.linalg.norm(info2["state"][:2] - info["state"][:2]) < 1e-3


@pytest.mark.parametrize("task", POINTMASS)
def test_walls_are_never_crossed(task):
    """Push into every wall side from just beside it: the mass stops and never enters a wall."""
    env = sim.make(task)
    for w in env.walls:
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            start = np.array([w.cx, w.cy])
            start[axis] += sign * ((w.hx, w.hy)[axis] + 0.04)
            other = 1 - axis  # slide a little along the wall so corners are hit too
            if not env.free_space(start) or abs(start[axis]) > 0.29:
                continue
            env.reset(options={"start": {"state": list(start)}})
            push = np.zeros(2)
            push[axis] = -sign
            push[other] = 0.2
            for _ in range(25):
                _, _, _, _, info = env.step(push)
                pos = info["state"][:2]
                assert env.free_space(pos, margin=-1e-3), f"{task}: mass inside a wall at {pos}"
                assert sign * (pos[axis] - (w.cx, w.cy)[axis]) > 0, f"{task}: crossed a wall to {pos}"


def test_displacement_per_step_is_bounded():
    env = sim.make("pointmass-open")
    _, info = env.reset(options={"start": {"state": [-0.25, -0.25]}})
    prev = info["state"][:2]
    for _ in range(20):
        _, _, _, _, info = env.step([1.0, 1.0])
        step = np.linalg.norm(info["state"][:2] - prev)
        prev = info["state"][:2]
        assert step < 0.04
    assert step > 0.02  # and it does move


@pytest.mark.parametrize("task", ["pointmass-cmaze", "pointmass-ring", "pointmass-fourrooms"])
def test_geodesic_goes_round_walls(task):
    env = sim.make(task)
    pairs = {"pointmass-cmaze": ([-0.2, 0.1], [-0.2, -0.1]), "pointmass-ring": ([-0.2, 0.0], [0.2, 0.0]),
             "pointmass-fourrooms": ([-0.05, 0.05], [0.05, 0.05])}
    a, b = pairs[task]
    assert env.geodesic(a, b) > 1.2 * np.linalg.norm(np.subtract(a, b))
    assert sim.make("pointmass-open").geodesic(a, b) == pytest.approx(np.linalg.norm(np.subtract(a, b)), abs=0.01)
