"""OGBench's point-maze layouts (medium, large, giant) built in this project's dm-control point mass.

The layouts (cell maps, walls included) and the five evaluation tasks per maze (start cell, goal
cell) are read from the installed `ogbench` package at run time (a dependency, not a copy): one
OGBench `MazeEnv` per maze is built once in state mode, its `maze_map`, `task_infos`, `ij_to_xy`,
`_maze_unit` and `_noise` are read, and it is closed again. Everything else is this project's:
the dm-control point mass of sim/pointmass.py (same mass, radius, damping, gear, action repeat,
hence the same terminal speed: ≤ 0.025 m per decision step along an axis, ≤ 0.035 m diagonally),
its renderer and its image contract.

Scale: one OGBench maze unit (4.0 of its length units, one cell) is CELL = 0.1 m here. The mass's
diameter is then 0.4 of a corridor (OGBench's point: 1.4 / 4 = 0.35), the success radius 0.04 m is
0.4 cell (OGBench's goal tolerance: 1.0 / 4 = 0.25 cell), and a cell takes about 4 decision steps.
Coordinates: OGBench's cell (i, j) sits at its `ij_to_xy((i, j)) = (4 j - 4, 4 i - 4)`; here the
same point is scaled by CELL / 4 and shifted so the maze's centre is the origin:
x = (j - (W - 1) / 2) CELL, y = (i - (H - 1) / 2) CELL for an H x W map (row i along +y).

View: a top-down camera over the free interior plus half a cell of the outer wall ring on each side
(square, centred), so the agent, 0.04 m wide, is drawn ≥ 3 px: image_size 64 (medium), 96 (large),
128 (giant); a smaller image_size is refused. See docs/POINTMAZE.md for the measured figures.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering (Mesa) unless the user chose

import functools
import importlib.metadata
import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace

import mujoco
import numpy as np
from scipy.sparse.csgraph import dijkstra

from sim.pointmass import RADIUS, Box, PointMassEnv, _model_xml, grid_graph
from sim.registry import NAVIGATION, register

CELL = 0.1  # m per OGBench maze cell: mass diameter 0.4 corridor (OGBench 0.35), ~4 decision steps per cell
VIEW_MARGIN = 0.5  # cells of the outer wall ring in view beyond the free interior (shows the border walls)
MIN_AGENT_PX = 3.0  # protocol: the agent is at least 3 px wide in the image
GRID = 0.005  # cell size (m) of the occupancy grid behind geodesics (as sim/pointmass.py: 12 nodes across a corridor)
MAZES = {"medium": 64, "large": 96, "giant": 128}  # OGBench maze type -> default image size (agent ≥ 3 px)
STEP_M = 0.025  # m per decision step in the budget rule: the follower's measured mean (0.027-0.029), rounded down
BUDGET_FACTOR = 2.0  # budget = ceil(BUDGET_FACTOR x geodesic / STEP_M) + BUDGET_MARGIN: ~OGBench's giant ratio
BUDGET_MARGIN = 20  # decision steps for the start from rest, the final approach, a detour or two
CONTACT_TOL = 2e-3  # m of wall penetration a restored state may have (soft contacts: ≤ 1.2 mm measured)
LOOKAHEAD = 0.05  # m of path ahead of the mass that the geodesic follower steers to (half a cell)
CLEARANCE = 0.015  # m the follower's path keeps from the walls (beyond the radius): it does not rub on corners


@dataclass(frozen=True)
class OGBenchMaze:
    """What this project takes from OGBench for one maze type (read from the package, see `ogbench_maze`).

    cell_xy: (H, W, 2) OGBench xy (its length units) of every cell centre, from its `ij_to_xy`;
    tasks: the evaluation tasks ((init_i, init_j), (goal_i, goal_j)), OGBench's task ids 1..5 in order;
    unit: OGBench's maze unit (length of one cell, its units); jitter: half width of its uniform
    start/goal noise per axis, in its units (`_noise * _maze_unit / 4`)."""

    maze_type: str
    maze_map: np.ndarray
    cell_xy: np.ndarray
    tasks: tuple[tuple[tuple[int, int], tuple[int, int]], ...]
    unit: float
    jitter: float
    version: str


@functools.lru_cache(maxsize=None)
def ogbench_maze(maze_type: str) -> OGBenchMaze:
    """Layout and evaluation tasks of OGBench's point maze `maze_type` ('medium', 'large', 'giant'),
    read from an OGBench MazeEnv built in state mode (no download, no rendering; ~10 ms)."""
    if maze_type not in MAZES:
        raise ValueError(f"unknown OGBench maze {maze_type!r}; known: {sorted(MAZES)}")
    try:
        from ogbench.locomaze.maze import make_maze_env
    except ImportError as e:  # pragma: no cover - ogbench is a dependency in pyproject.toml
        raise ImportError("the pointmaze tasks read their layouts from OGBench: pip install ogbench") from e
    env = make_maze_env("point", "maze", maze_type=maze_type, ob_type="states")
    try:
        maze_map = np.array(env.maze_map, dtype=np.int8)
        h, w = maze_map.shape
        cell_xy = np.array([[env.ij_to_xy((i, j)) for j in range(w)] for i in range(h)], dtype=np.float64)
        tasks = tuple((tuple(int(v) for v in t["init_ij"]), tuple(int(v) for v in t["goal_ij"]))
                      for t in env.task_infos)
        unit, jitter = float(env._maze_unit), float(env._noise) * float(env._maze_unit) / 4
    finally:
        xml_path = getattr(env, "fullpath", None)
        env.close()
        # OGBench writes its maze XML to a fresh temp file each build and never deletes it
        if xml_path and os.path.dirname(os.path.abspath(xml_path)) == os.path.abspath(tempfile.gettempdir()):
            try:
                os.remove(xml_path)
            except OSError:
                pass
    if not (maze_map[0].all() and maze_map[-1].all() and maze_map[:, 0].all() and maze_map[:, -1].all()):
        raise ValueError(f"OGBench maze {maze_type!r}: expected a ring of wall cells round the map")
    maze_map.setflags(write=False)
    cell_xy.setflags(write=False)
    return OGBenchMaze(maze_type, maze_map, cell_xy, tasks, unit, jitter, importlib.metadata.version("ogbench"))


def _wall_rectangles(maze_map: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Wall cells as few axis-aligned rectangles (i0, i1, j0, j1), half-open cell ranges: runs of wall
    cells in each row, merged with identical runs of the rows above."""
    h, w = maze_map.shape
    growing: dict[tuple[int, int], int] = {}  # (j0, j1) run -> first row of the rectangle it is growing
    rects = []
    for i in range(h + 1):
        runs = set()
        j = 0
        while i < h and j < w:
            if maze_map[i, j]:
                j0 = j
                while j < w and maze_map[i, j]:
                    j += 1
                runs.add((j0, j))
            else:
                j += 1
        for r in [r for r in growing if r not in runs]:
            rects.append((growing.pop(r), i, r[0], r[1]))
        for r in runs:
            growing.setdefault(r, i)
    return sorted(rects)


class PointMazeEnv(PointMassEnv):
    """The point mass of sim/pointmass.py in one of OGBench's mazes. State [x, y, vx, vy] (m, m/s),
    action in [-1, 1]^2; image (image_size, image_size, 3) uint8, the whole maze in view.

    Besides the point-mass contract (free_space, geodesic, sample_free_position, walls, render_state):
    evaluation_tasks(), sample_task_episode(rng, task_index), step_budget(geodesic_m),
    geodesic_path(a, b) and follow_action(goal_xy) (the privileged geodesic follower)."""

    def __init__(self, maze: str = "medium", image_size: int | None = None):
        if maze not in MAZES:
            raise ValueError(f"unknown point maze {maze!r}; known: {sorted(MAZES)}")
        self.maze = ogbench_maze(maze)
        h, w = self.maze.maze_map.shape
        self.scale = CELL / self.maze.unit  # m per OGBench length unit
        centre = (self.maze.cell_xy[0, 0] + self.maze.cell_xy[-1, -1]) / 2
        self.cell_centres = (self.maze.cell_xy - centre) * self.scale  # (H, W, 2) m
        # the free interior (inside the ring of outer wall cells), m: the slide joints' range
        self.half_extent = np.array([(w - 2) * CELL / 2, (h - 2) * CELL / 2])
        self.view_half = float(self.half_extent.max() + VIEW_MARGIN * CELL)
        min_size = math.ceil(MIN_AGENT_PX * 2 * self.view_half / (2 * RADIUS))
        image_size = MAZES[maze] if image_size is None else int(image_size)
        if image_size < min_size:
            raise ValueError(f"pointmaze-{maze}: image_size {image_size} draws the agent "
                             f"{2 * RADIUS * image_size / (2 * self.view_half):.2f} px wide (< {MIN_AGENT_PX:g} px); "
                             f"use at least {min_size} (default {MAZES[maze]})")
        super().__init__("open", image_size=image_size)  # sets every attribute the inherited methods use
        self.layout = f"ogbench-{maze}"
        self.task_id = f"pointmaze-{maze}"
        self.walls = self._boxes()
        self._wall_arr = np.array([[b.cx, b.cy, b.hx, b.hy] for b in self.walls])
        fovy = float(self.model.cam_fovy[self._cam])  # the suite's fixed camera (45°), from the model just built
        self.camera_height = self.view_half / math.tan(math.radians(fovy / 2))
        xml, assets = self._maze_xml()
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        self.model.vis.quality.offsamples = 0  # no multisampling: faster and crisp
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)
        self._cam = self.model.camera("fixed").id
        self._free_grid = None
        self._geo_cache = {}
        self._pred_cache: dict[tuple[float, int], np.ndarray] = {}
        self.agent_pixels = 2 * RADIUS * self.image_size / (2 * self.view_half)  # nominal agent width (px)
        hx, hy = (float(v) for v in self.half_extent)
        self.extent = (-hx, hx, -hy, hy)  # (x min, x max, y min, y max) of the free interior (m), for figures
        self.arena_half = self.view_half  # half side (m) of the square in view, read by collect/figures.py

    # ---- model ----------------------------------------------------------------------------
    def _boxes(self) -> tuple[Box, ...]:
        """The wall cells of the OGBench map as Box walls (m), merged into rectangles."""
        boxes = []
        for i0, i1, j0, j1 in _wall_rectangles(self.maze.maze_map):
            lo = self.cell_centres[i0, j0] - CELL / 2
            hi = self.cell_centres[i1 - 1, j1 - 1] + CELL / 2
            boxes.append(Box(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2),
                             float((hi[0] - lo[0]) / 2), float((hi[1] - lo[1]) / 2)))
        return tuple(boxes)

    def _maze_xml(self) -> tuple[str, dict]:
        """sim/pointmass.py's model with these walls, re-sized: slide ranges = the free interior (a
        back-stop; the outer walls hold first), ground = the view, camera high enough to see it all."""
        xml, assets = _model_xml(self.walls)
        root = ET.fromstring(xml)
        world = root.find("worldbody")
        asset = root.find("asset")
        if asset is None:
            asset = ET.SubElement(root, "asset")
        # plain floor in the suite's dark check colour: its 0.5 m checks would tile a large maze's floor
        ET.SubElement(asset, "material", name="maze_floor", rgba=".1 .2 .3 1", specular="0", reflectance="0")
        for g in list(world.findall("geom")):
            if g.get("name", "").startswith("wall_"):  # the suite's ±0.3 border planes would cut through the maze
                world.remove(g)
            elif g.get("name") == "ground":
                g.set("size", f"{self.view_half} {self.view_half} 0.1")
                g.set("material", "maze_floor")
        for j in world.iter("joint"):
            k = {"root_x": 0, "root_y": 1}.get(j.get("name"))
            if k is not None:
                j.set("range", f"{-self.half_extent[k]} {self.half_extent[k]}")
        for cam in world.findall("camera"):
            if cam.get("name") == "fixed":
                cam.set("pos", f"0 0 {self.camera_height}")
        for light in world.findall("light"):  # the suite's spot at 1 m would leave a large maze's corners dark
            light.set("pos", f"0 0 {self.camera_height}")
            light.set("directional", "true")
        return ET.tostring(root, encoding="unicode"), assets

    # ---- geometry -------------------------------------------------------------------------
    def free_space(self, xy, margin: float = 1e-3) -> np.ndarray:
        """True where a mass centred at xy (m, (..., 2)) keeps `margin` (m) from every wall and lies in
        the maze's interior; broadcasts. A negative margin tolerates MuJoCo's soft-contact penetration
        (≤ 1.2 mm measured, pushing into corners)."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"{self.task_id}: free_space takes positions of shape (..., 2), got {xy.shape}")
        x, y = xy[..., 0, None], xy[..., 1, None]
        c = self._wall_arr
        dx = np.maximum(np.abs(x - c[:, 0]) - c[:, 2], 0.0)
        dy = np.maximum(np.abs(y - c[:, 1]) - c[:, 3], 0.0)
        ok = (np.hypot(dx, dy) > RADIUS + margin).all(-1)
        return ok & (np.abs(xy[..., 0]) <= self.half_extent[0]) & (np.abs(xy[..., 1]) <= self.half_extent[1])

    def sample_free_position(self, rng: np.random.Generator) -> np.ndarray:
        """A position (m) uniform over the free space (rejection from the interior rectangle)."""
        while True:
            xy = rng.uniform(-self.half_extent, self.half_extent)
            if self.free_space(xy):
                return xy

    def _grid(self, margin: float = 1e-3):
        """Occupancy grid of the points free at `margin` (m) and its 8-connected graph (cached per margin)."""
        if self._free_grid is None:
            self._free_grid = {}
        if margin not in self._free_grid:
            nx, ny = (int(round(2 * h / GRID)) + 1 for h in self.half_extent)
            cx = np.linspace(-self.half_extent[0], self.half_extent[0], nx)
            cy = np.linspace(-self.half_extent[1], self.half_extent[1], ny)
            gx, gy = np.meshgrid(cx, cy, indexing="ij")
            free = self.free_space(np.stack([gx, gy], -1), margin=margin)
            idx, graph = grid_graph(free, GRID)
            pts = np.stack([gx[free], gy[free]], -1)  # node id -> xy (m)
            self._free_grid[margin] = ((cx, cy), free, idx, graph, pts)
        return self._free_grid[margin]

    def _cell(self, xy, margin: float = 1e-3) -> int:
        (cx, cy), free, idx, _, _ = self._grid(margin)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1)[:2]
        i = int(np.clip(np.rint((xy[0] + self.half_extent[0]) / GRID), 0, len(cx) - 1))
        j = int(np.clip(np.rint((xy[1] + self.half_extent[1]) / GRID), 0, len(cy) - 1))
        if idx[i, j] >= 0:
            return int(idx[i, j])
        # a point on the boundary of free space: the nearest free grid node
        fi = np.argwhere(free)
        k = np.argmin(((fi - (i, j)) ** 2).sum(1))
        return int(idx[fi[k][0], fi[k][1]])

    def geodesic(self, a, b) -> float:
        """Shortest path length (m) between positions a and b round the walls (grid, 8-connected)."""
        _, _, _, graph, _ = self._grid()
        ia, ib = self._cell(a), self._cell(b)
        if ia not in self._geo_cache:
            if len(self._geo_cache) > 256:
                self._geo_cache.clear()
            self._geo_cache[ia] = dijkstra(graph, indices=ia)
        return float(self._geo_cache[ia][ib])

    def geodesic_path(self, a, b, clearance: float = 1e-3) -> np.ndarray:
        """The grid's shortest path from position a to position b among points `clearance` (m) clear of
        the walls: (K, 2) xy (m), a's grid node first, b's last (the nearest nodes where a or b are closer
        to a wall); raises ValueError where b cannot be reached from a."""
        return self._path(a, b, clearance)

    def _path(self, a, b, clearance: float, max_nodes: int | None = None) -> np.ndarray:
        """geodesic_path, stopped after `max_nodes` nodes (the follower needs only the next few)."""
        if not clearance >= 0:
            raise ValueError(f"{self.task_id}: clearance must be ≥ 0 m, got {clearance!r}")
        _, _, _, graph, pts = self._grid(clearance)
        ia, ib = self._cell(a, clearance), self._cell(b, clearance)
        key = (clearance, ib)
        if key not in self._pred_cache:  # predecessors toward b: every path to the same goal shares them
            if len(self._pred_cache) > 64:
                self._pred_cache.clear()
            _, self._pred_cache[key] = dijkstra(graph, indices=ib, return_predecessors=True)
        pred = self._pred_cache[key]
        path = [ia]
        while path[-1] != ib and (max_nodes is None or len(path) < max_nodes):
            nxt = pred[path[-1]]
            if nxt < 0:
                raise ValueError(f"{self.task_id}: no path from {np.asarray(a)[:2]} to {np.asarray(b)[:2]}")
            path.append(int(nxt))
        return pts[np.array(path)]

    def follow_action(self, goal_xy, lookahead: float = LOOKAHEAD, clearance: float = CLEARANCE) -> np.ndarray:
        """Privileged geodesic follower (sim-level checks and figures; not a planner of the benchmark):
        `oracle_action` toward the point about `lookahead` (m) along the shortest grid path, kept
        `clearance` (m) off the walls so it does not rub on corners, from the current position to
        goal_xy (m); toward the goal itself once the path's end is within reach. Returns the action."""
        s = self.state()
        goal_xy = np.asarray(goal_xy, dtype=np.float64).reshape(-1)[:2]
        k = max(1, int(round(lookahead / GRID)))
        path = self._path(s[:2], goal_xy, clearance, max_nodes=k + 1)
        target = path[k] if len(path) == k + 1 and np.linalg.norm(path[k] - goal_xy) > GRID / 2 else goal_xy
        return self.oracle_action(np.r_[target, 0.0, 0.0])

    # ---- evaluation tasks -----------------------------------------------------------------
    def evaluation_tasks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """OGBench's five evaluation tasks of this maze, in its order (task id = index + 1), as
        (start_xy, goal_xy) cell centres (m)."""
        return [(self.cell_centres[s].copy(), self.cell_centres[g].copy()) for s, g in self.maze.tasks]

    def sample_task_episode(self, rng: np.random.Generator, task_index: int) -> tuple[np.ndarray, np.ndarray]:
        """One jittered episode of evaluation task `task_index` (0-based): start and goal = the task's cell
        centres plus OGBench's noise, uniform in ±jitter per axis (its `add_noise`: ±maze_unit/4, here
        ±0.025 m), drawn start x, start y, goal x, goal y from `rng`. Returns (start_xy, goal_xy) in m,
        both in free space."""
        n = len(self.maze.tasks)
        if isinstance(task_index, bool) or not isinstance(task_index, (int, np.integer)) or not 0 <= task_index < n:
            raise ValueError(f"{self.task_id}: task_index must be an int in [0, {n}), got {task_index!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"{self.task_id}: rng must be a numpy Generator, got {type(rng).__name__}")
        start, goal = self.evaluation_tasks()[int(task_index)]
        j = self.maze.jitter * self.scale
        start = start + rng.uniform(-j, j, size=2)
        goal = goal + rng.uniform(-j, j, size=2)
        for name, p in (("start", start), ("goal", goal)):
            if not self.free_space(p):  # cannot happen with these scales; guards a change of CELL or RADIUS
                raise ValueError(f"{self.task_id}: jittered {name} {p} of task {task_index} is not in free space")
        return start, goal

    def step_budget(self, geodesic_m: float) -> int:
        """Decision steps allowed for an episode whose optimal path is `geodesic_m` (m):
        ceil(BUDGET_FACTOR x geodesic / STEP_M) + BUDGET_MARGIN = ceil(80 x geodesic) + 20."""
        g = float(geodesic_m)
        if not np.isfinite(g) or g < 0:
            raise ValueError(f"{self.task_id}: geodesic must be a finite length ≥ 0 m, got {geodesic_m!r}")
        return int(math.ceil(BUDGET_FACTOR * g / STEP_M - 1e-9)) + BUDGET_MARGIN  # 1e-9: 2 x 1.2 / 0.025 is 95.99..

    # ---- episode / rendering --------------------------------------------------------------
    def _set(self, data, state) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape not in ((2,), (4,)):
            raise ValueError(f"{self.task_id}: a state is [x, y] or [x, y, vx, vy], got shape {state.shape}")
        if not np.all(np.isfinite(state)) or np.any(np.abs(state[:2]) > self.half_extent + 1e-9):
            raise ValueError(f"{self.task_id}: position {state[:2]} is outside the maze ±{self.half_extent}")
        if not self.free_space(state[:2], margin=-CONTACT_TOL):  # a state the mass reached pressed on a wall restores
            raise ValueError(f"{self.task_id}: position {state[:2]} is inside a wall")
        mujoco.mj_resetData(self.model, data)
        data.qpos[:] = state[:2]
        data.qvel[:] = state[2:4] if state.size == 4 else 0.0
        mujoco.mj_forward(self.model, data)

    def world_to_pixel(self, xy) -> np.ndarray:
        """Pixel (col, row) of ground point xy (m) in the image (for figures)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] / self.view_half + 1) / 2 * self.image_size
        row = (1 - xy[..., 1] / self.view_half) / 2 * self.image_size
        return np.stack([col, row], -1)


# navigation like the point mass, but evaluated on OGBench's five tasks: eval/episodes.py's 'ogbench-tasks'
# generator (sample_task_episode, step_budget) instead of uniform free-space pairs with a flat 100-step budget
POINTMAZE = replace(NAVIGATION, episodes="ogbench-tasks")

_DESCRIPTIONS = {"medium": "OGBench pointmaze-medium layout (8x8 cells, walls included), 64 px",
                 "large": "OGBench pointmaze-large layout (12x9 cells, walls included), 96 px",
                 "giant": "OGBench pointmaze-giant layout (16x12 cells, walls included), 128 px"}

# the giant maze's learned servo trains 4000 steps: with the default 1000 its inverse model reached a median
# cosine of 0.76 to the true action on 128 px frames (medium and large: 0.98, 0.97) and the oracle planner
# with it solved no episode; chosen on the dev episodes (leaderboard/dev/servo_steps.md, docs/POINTMAZE.md)
_TRAITS = {"giant": replace(POINTMAZE, inverse_steps=4000)}

for _maze in MAZES:
    register(f"pointmaze-{_maze}", (lambda m: (lambda **kw: PointMazeEnv(m, **kw)))(_maze), _DESCRIPTIONS[_maze],
             tags=("pointmaze", "ogbench", "dm_control"), traits=_TRAITS.get(_maze, POINTMAZE), tier="mazes")
