"""Conformance of the OGBench point mazes (sim/pointmaze.py): layout from the package, images, walls,
free space, geodesics, the jittered evaluation tasks and a geodesic follower within the step budget."""
import dataclasses
import math
import os

import numpy as np
import pytest

import sim
from sim.pointmaze import CELL, MAZES, RADIUS, PointMazeEnv, ogbench_maze
from sim.registry import NAVIGATION

TASKS = [f"pointmaze-{m}" for m in MAZES]
SHAPES = {"medium": (8, 8), "large": (9, 12), "giant": (12, 16)}  # OGBench's maps (rows, cols), walls included


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = sim.make(request.param)
    yield e
    e.close()


def _inside_wall_box(env, xy, tol):
    """Whether a mass centred at xy overlaps some wall by more than `tol` (m)."""
    c = env._wall_arr
    dx = np.maximum(np.abs(xy[0] - c[:, 0]) - c[:, 2], 0.0)
    dy = np.maximum(np.abs(xy[1] - c[:, 1]) - c[:, 3], 0.0)
    return bool((np.hypot(dx, dy) < RADIUS - tol).any())


def test_registered_as_navigation_tasks():
    for t in TASKS:
        assert t in sim.task_ids()
        tr = sim.traits(t)
        assert tr.family == "navigation" and tr.position_dims == 2 and tr.episodes == "ogbench-tasks"
        # else as the point mass, but for the giant maze's longer-trained servo (leaderboard/dev/servo_steps.md)
        assert dataclasses.replace(tr, episodes=NAVIGATION.episodes, inverse_steps=None) == NAVIGATION
        assert tr.inverse_steps == (4000 if t == "pointmaze-giant" else None)
        assert sim.make(t).task_id == t


def test_layout_and_tasks_come_from_ogbench(env):
    from ogbench.locomaze.maze import make_maze_env

    m = env.maze.maze_type
    og = make_maze_env("point", "maze", maze_type=m, ob_type="states")
    np.testing.assert_array_equal(env.maze.maze_map, og.maze_map)
    assert env.maze.maze_map.shape == SHAPES[m]
    assert env.maze.tasks == tuple((tuple(t["init_ij"]), tuple(t["goal_ij"])) for t in og.task_infos)
    assert len(env.evaluation_tasks()) == 5
    # cell (i, j) -> OGBench's ij_to_xy, scaled by CELL / maze_unit and centred
    h, w = SHAPES[m]
    for ij in ((1, 1), (h - 2, w - 2), (2, 3)):
        x, y = og.ij_to_xy(ij)
        x0, y0 = og.ij_to_xy(((h - 1) / 2, (w - 1) / 2))
        np.testing.assert_allclose(env.cell_centres[ij], [(x - x0) * CELL / og._maze_unit,
                                                          (y - y0) * CELL / og._maze_unit])
    og.close()
    os.remove(og.fullpath)  # OGBench leaves its maze XML in a temp file
    # the merged wall boxes cover exactly the wall cells
    for i in range(h):
        for j in range(w):
            in_box = any(abs(env.cell_centres[i, j, 0] - b.cx) < b.hx and abs(env.cell_centres[i, j, 1] - b.cy) < b.hy
                         for b in env.walls)
            assert in_box == bool(env.maze.maze_map[i, j]), (i, j)
            assert bool(env.free_space(env.cell_centres[i, j])) == (not env.maze.maze_map[i, j])


def test_unknown_maze_and_small_image_are_refused():
    with pytest.raises(ValueError, match="unknown point maze"):
        PointMazeEnv("huge")
    with pytest.raises(ValueError, match="unknown OGBench maze"):
        ogbench_maze("teleport")  # OGBench has it, but its teleporters are not built here
    assert ogbench_maze("medium") is ogbench_maze("medium")  # read from the package once per process
    with pytest.raises(ValueError, match="px wide"):
        sim.make("pointmaze-large", image_size=64)
    assert sim.make("pointmaze-medium", image_size=96).image_size == 96


def test_obs_shape_dtype_and_agent_size(env):
    obs, info = env.reset(seed=0)
    assert obs.shape == (env.image_size, env.image_size, 3) and obs.dtype == np.uint8
    assert env.image_size == MAZES[env.maze.maze_type]
    assert info["state"].shape == (4,) and info["goal_state"].shape == (4,)
    assert obs.std() > 1.0
    assert env.agent_pixels >= 3.0
    # the agent is drawn where world_to_pixel says, at least 3 px wide
    p, q = env.evaluation_tasks()[0]
    diff = np.abs(env.render_state(p).astype(int) - env.render_state(q).astype(int)).sum(-1) > 30
    col, row = env.world_to_pixel(p)
    blob = np.argwhere(diff[max(0, int(row) - 6):int(row) + 7, max(0, int(col) - 6):int(col) + 7])
    assert len(blob) >= 6
    assert blob[:, 1].max() - blob[:, 1].min() + 1 >= 3 and blob[:, 0].max() - blob[:, 0].min() + 1 >= 3
    centre = blob.mean(0) + [max(0, int(row) - 6), max(0, int(col) - 6)] + 0.5
    assert np.abs(centre - [row, col]).max() < 1.5


def test_same_seed_same_trajectory_and_reset_spec(env):
    def roll(seed):
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        frames, states = [obs], [info["state"]]
        for _ in range(8):
            obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
            assert not term and not trunc
            frames.append(obs)
            states.append(info["state"])
        return np.stack(frames), np.stack(states)

    f1, s1 = roll(3)
    f2, s2 = roll(3)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(s1, s2)
    spec = env.reset_spec()
    obs, info = env.reset(options={"start": spec})
    np.testing.assert_array_equal(info["state"], s2[-1])
    # as sim/pointmass.py: a frame after step shows the mass one physics sub-step back (~1 mm)
    assert np.abs(obs.astype(int) - f2[-1].astype(int)).mean() < 1.0


def test_walls_hold(env):
    """Push into every wall side from just beside it, and into corners: the mass never enters a wall
    (beyond MuJoCo's ~1 mm soft-contact penetration) and never crosses it."""
    rng = np.random.default_rng(0)
    for w in env.walls:
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            other = 1 - axis
            start = np.array([w.cx, w.cy])
            start[axis] += sign * ((w.hx, w.hy)[axis] + RADIUS + 0.01)
            start[other] += rng.uniform(-1, 1) * (w.hx, w.hy)[other]
            if not env.free_space(start):
                continue
            env.reset(options={"start": {"state": list(start)}})
            push = np.zeros(2)
            push[axis] = -sign
            push[other] = rng.choice([-1.0, 1.0])  # slide along the wall into its corners
            c, h = (w.cx, w.cy), (w.hx, w.hy)
            for _ in range(12):
                _, _, _, _, info = env.step(push)
                pos = info["state"][:2]
                assert env.free_space(pos, margin=-2e-3), f"{env.task_id}: mass inside a wall at {pos}"
                assert not _inside_wall_box(env, pos, 2e-3)
                if abs(pos[other] - c[other]) < h[other]:  # still beside this face: held in front of it
                    assert sign * (pos[axis] - c[axis]) > h[axis] + RADIUS - 2e-3, f"{env.task_id}: crossed to {pos}"


def test_free_space_sampling(env):
    rng = np.random.default_rng(1)
    pts = np.array([env.sample_free_position(rng) for _ in range(300)])
    assert env.free_space(pts).all()
    assert not any(_inside_wall_box(env, p, 0.0) for p in pts)
    x0, x1, y0, y1 = env.extent
    assert (pts[:, 0] >= x0).all() and (pts[:, 0] <= x1).all() and (pts[:, 1] >= y0).all() and (pts[:, 1] <= y1).all()
    assert env.arena_half >= max(x1, y1)  # figures that span ±arena_half show the whole maze
    # free cells are all visited: the sampler covers the whole maze
    cells = {tuple(np.argmin(np.abs(env.cell_centres[..., k] - p[k]), axis=1 - k)[0] for k in (1, 0)) for p in pts}
    assert len(cells) >= 0.8 * (env.maze.maze_map == 0).sum()
    with pytest.raises(ValueError):
        env.free_space([0.0, 0.0, 0.0])


def test_geodesic_between_task_cells(env):
    cells = [p for task in env.evaluation_tasks() for p in task]
    for a in cells:
        for b in cells:
            g = env.geodesic(a, b)
            assert np.isfinite(g)
            assert g >= np.linalg.norm(a - b) - 1e-9
    # the walls matter: some task's path winds far round them
    assert max(env.geodesic(s, g) / np.linalg.norm(s - g) for s, g in env.evaluation_tasks()) > 1.5
    s, g = env.evaluation_tasks()[0]
    assert env.geodesic(s, g) == pytest.approx(env.geodesic(g, s), abs=1e-9)
    path = env.geodesic_path(s, g)
    assert env.free_space(path).all()
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() == pytest.approx(env.geodesic(s, g), rel=1e-6)


def test_task_episodes_reproducible_and_free(env):
    j = env.maze.jitter * env.scale
    assert j == pytest.approx(CELL / 4)
    for k, (s0, g0) in enumerate(env.evaluation_tasks()):
        a = [env.sample_task_episode(np.random.default_rng([7, k, r]), k) for r in range(10)]
        b = [env.sample_task_episode(np.random.default_rng([7, k, r]), k) for r in range(10)]
        for (s, g), (s2, g2) in zip(a, b):
            np.testing.assert_array_equal(s, s2)
            np.testing.assert_array_equal(g, g2)
            assert env.free_space(s) and env.free_space(g)
            assert np.abs(s - s0).max() <= j and np.abs(g - g0).max() <= j
        assert len({tuple(s) for s, _ in a}) == 10  # jittered, not the bare centres
    for bad in (-1, 5, 1.5, True):
        with pytest.raises(ValueError, match="task_index"):
            env.sample_task_episode(np.random.default_rng(0), bad)


def test_step_budget_rule(env):
    assert env.step_budget(0.0) == 20
    assert env.step_budget(1.0) == math.ceil(2.0 * 1.0 / 0.025) + 20
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="geodesic"):
            env.step_budget(bad)


def test_follower_reaches_every_task_within_budget(env):
    """The task is well posed: a privileged follower of the geodesic reaches each of the five tasks'
    (jittered) goals well within the step budget, from rest, without rubbing into walls."""
    rng = np.random.default_rng(11)
    for k in range(5):
        s, g = env.sample_task_episode(rng, k)
        budget = env.step_budget(env.geodesic(s, g))
        _, info = env.reset(options={"start": {"state": [*s, 0.0, 0.0]}, "goal_state": [*g, 0.0, 0.0]})
        for t in range(budget):
            _, _, _, _, info = env.step(env.follow_action(g))
            assert env.free_space(info["state"][:2], margin=-2e-3)
            if info["success"]:
                break
        assert info["success"], f"{env.task_id} task {k + 1}: goal not reached in {budget} steps"
        assert t + 1 < 0.6 * budget


def test_reset_spec_restores_a_state_pressed_on_a_wall(env):
    """A state reached by pushing into a wall (soft contact: ~1 mm inside) restores exactly."""
    i, j = env.maze.tasks[0][0]  # a free cell; OGBench's outer ring is wall, so some neighbour is wall
    di, dj = next(d for d in ((-1, 0), (1, 0), (0, -1), (0, 1)) if env.maze.maze_map[i + d[0], j + d[1]])
    start, push = env.cell_centres[i, j], [float(dj), float(di)]  # row i runs along +y, column j along +x
    env.reset(options={"start": {"state": list(start)}})
    for _ in range(5):
        _, _, _, _, info = env.step(push)
    assert not env.free_space(info["state"][:2])  # pressed into the wall's soft contact
    _, info2 = env.reset(options={"start": env.reset_spec()})
    np.testing.assert_array_equal(info2["state"], info["state"])
    inner_wall = tuple(np.argwhere(env.maze.maze_map[1:-1, 1:-1])[0] + 1)
    with pytest.raises(ValueError, match="inside a wall"):
        env.reset(options={"start": {"state": list(env.cell_centres[inner_wall])}})
    with pytest.raises(ValueError, match="outside the maze|inside a wall"):
        env.reset(options={"start": {"state": list(env.cell_centres[i + di, j + dj])}})


def test_the_navigation_script_collects_a_point_maze(tmp_path):
    """`python collect/pointmass.py --task pointmaze-medium` (the issue's command) collects the maze; the rope
    is another family and is refused with the script's tasks named."""
    from collect.core import main_for_task
    from collect.dataset import open_dataset
    path = main_for_task("pointmass-open", argv=["--task", "pointmaze-medium", "--n", "200", "--workers", "1",
                                                 "--out", str(tmp_path / "d")])
    ds = open_dataset(path)
    assert len(ds) >= 200 and ds.images.shape[1:] == (64, 64, 3) and ds.meta["task"] == "pointmaze-medium"
    with pytest.raises(SystemExit, match=r"collects navigation tasks \(.*pointmaze-medium.*\), not 'rope'"):
        main_for_task("pointmass-open", argv=["--task", "rope", "--n", "10", "--out", str(tmp_path / "r")])
