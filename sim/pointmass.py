"""Point-mass navigation tasks on dm-control's point_mass: an open room and three mazes.

The suite model is edited with ElementTree: contacts enabled, ground/target/border made
non-colliding, the target removed from the images, walls added as boxes, stronger damping so one
decision step moves the mass a bounded distance.

Dynamics of one decision step (ACTION_REPEAT physics steps of TIMESTEP s each):
force = GEAR * action (N), mass 0.3 kg, joint damping DAMPING N·s/m → terminal speed
GEAR/DAMPING = 0.125 m/s and a time constant of 0.3/DAMPING = 0.06 s, so one 0.2 s decision step
moves the mass at most 0.025 m (measured max ≈ 0.024), well under the 0.04 success radius.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering (Mesa) unless the user chose
os.environ.setdefault("LP_NUM_THREADS", "0")  # Mesa rasterises in the calling thread (see sim/__init__.py)

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from sim.base import Env
from sim.registry import NAVIGATION, register

ARENA = 0.29  # slide-joint range of the suite: the mass centre stays in [-ARENA, ARENA]^2
RADIUS = 0.02  # collision/visual radius of the mass (suite: 0.01, 2 px at 64x64; 0.02 reads as 4 px)
TIMESTEP = 0.01  # physics step (s); contacts with 0.01-thick walls need < 0.02
ACTION_REPEAT = 20  # physics steps per decision step (0.2 s)
GEAR = 0.625  # motor gear: max force (N) at |action| = 1
DAMPING = 5.0  # joint damping (N·s/m)
WALL_HALF = 0.01  # half thickness of maze walls (m)
SUCCESS_RADIUS = 0.04  # protocol: success = ‖position − goal‖ < 0.04
CAMERA_HEIGHT = 0.82  # top-down camera height (m): the image spans ±0.34 m
GRID = 0.005  # cell size (m) of the occupancy grid behind geodesic distances


@dataclass(frozen=True)
class Box:
    """Axis-aligned wall: centre (cx, cy), half sizes (hx, hy), in metres."""
    cx: float
    cy: float
    hx: float
    hy: float


def _segments(lo: float, hi: float, doors: tuple[float, ...], half: float) -> list[tuple[float, float]]:
    """Pieces of the interval [lo, hi] left after cutting doorways of half width `half` at `doors`."""
    cuts = [lo] + [v for d in doors for v in (d - half, d + half)] + [hi]
    return [(cuts[i], cuts[i + 1]) for i in range(0, len(cuts), 2)]


def _fourrooms() -> tuple[Box, ...]:
    # A cross of walls through the centre, one doorway 0.1 wide in the middle of each of its arms.
    boxes = []
    for a, b in _segments(-0.3, 0.3, (-0.15, 0.15), 0.05):
        boxes.append(Box((a + b) / 2, 0.0, (b - a) / 2, WALL_HALF))  # along y = 0
        boxes.append(Box(0.0, (a + b) / 2, WALL_HALF, (b - a) / 2))  # along x = 0
    return tuple(boxes)


LAYOUTS: dict[str, tuple[Box, ...]] = {
    "open": (),
    # one wall from the left edge through the centre, ending at x = 0.1: go round its right end
    "cmaze": (Box((-0.3 + 0.1) / 2, 0.0, 0.2, WALL_HALF),),
    # central block: paths go round it
    "ring": (Box(0.0, 0.0, 0.12, 0.12),),
    "fourrooms": _fourrooms(),
}


def _model_xml(walls: tuple[Box, ...]) -> tuple[str, dict]:
    from dm_control.suite import point_mass

    xml, assets = point_mass.get_model_and_assets()
    root = ET.fromstring(xml)
    opt = root.find("option")
    opt.set("timestep", str(TIMESTEP))
    opt.find("flag").set("contact", "enable")
    root.find("default/joint").set("damping", str(DAMPING))
    root.find("default/motor").set("gear", str(GEAR))
    world = root.find("worldbody")
    for g in world.findall("geom"):
        name = g.get("name")
        if name == "target":
            world.remove(g)  # the goal is given as an image; the target sphere must not be drawn
        else:  # ground and border planes: drawn, never collide (joint limits keep the mass inside)
            g.set("contype", "0")
            g.set("conaffinity", "0")
    mass = world.find("body/geom")
    mass.set("size", str(RADIUS))
    for i, w in enumerate(walls):
        ET.SubElement(world, "geom", name=f"maze_wall_{i}", type="box", material="decoration",
                      pos=f"{w.cx} {w.cy} 0.03", size=f"{w.hx} {w.hy} 0.03",
                      contype="1", conaffinity="1")
    for cam in world.findall("camera"):
        if cam.get("name") == "fixed":  # a little higher so a mass in a corner is wholly in view
            cam.set("pos", f"0 0 {CAMERA_HEIGHT}")
    return ET.tostring(root, encoding="unicode"), assets


def grid_graph(free: np.ndarray, step: float):
    """(node index per cell, -1 where occupied; the 8-connected graph of the free cells, edge = the
    distance between cell centres) of an occupancy grid `free` (nx, ny) with cell size `step` (m)."""
    nx, ny = free.shape
    idx = -np.ones(free.shape, dtype=np.int64)
    idx[free] = np.arange(free.sum())
    rows, cols, w = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):  # each pair once
        a = idx[:nx - di, max(0, -dj):ny - max(0, dj)]
        b = idx[di:, max(0, dj):ny + min(0, dj)]
        m = (a >= 0) & (b >= 0)
        rows.append(a[m]); cols.append(b[m]); w.append(np.full(m.sum(), step * np.hypot(di, dj)))
    r, cc, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    return idx, coo_matrix((np.r_[ww, ww], (np.r_[r, cc], np.r_[cc, r])), shape=(free.sum(),) * 2).tocsr()


class PointMassEnv(Env):
    """2-D point mass seen from above. State [x, y, vx, vy]; action in [-1, 1]^2 (force direction)."""

    action_dim = 2
    state_dim = 4
    success_threshold = SUCCESS_RADIUS
    episode_length = 50

    def __init__(self, layout: str = "open", image_size: int = 64):
        if layout not in LAYOUTS:
            raise ValueError(f"unknown point-mass layout {layout!r}; known: {sorted(LAYOUTS)}")
        self.layout = layout
        self.task_id = f"pointmass-{layout}"
        self.walls = LAYOUTS[layout]
        self.image_size = int(image_size)
        self.action_low = -np.ones(2)
        self.action_high = np.ones(2)
        xml, assets = _model_xml(self.walls)
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        self.model.vis.quality.offsamples = 0  # no multisampling: faster and crisp at 64 px
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)  # for render_state, so the episode is untouched
        self._renderer = None
        self._scene_option = mujoco.MjvOption()
        self._cam = self.model.camera("fixed").id
        self._rng = np.random.default_rng()
        self._goal = np.zeros(4)
        self._free_grid = None
        self._geo_cache: dict[tuple[int, int], np.ndarray] = {}

    # ---- geometry -------------------------------------------------------------------------
    def free_space(self, xy, margin: float = 1e-3) -> np.ndarray:
        """True where a mass centred at xy keeps `margin` (m) from every wall and lies in the arena;
        broadcasts. A negative margin tolerates the ~0.1 mm penetration of MuJoCo's soft contacts."""
        xy = np.asarray(xy, dtype=np.float64)
        x, y = xy[..., 0], xy[..., 1]
        ok = (np.abs(x) <= ARENA) & (np.abs(y) <= ARENA)
        for w in self.walls:
            dx = np.maximum(np.abs(x - w.cx) - w.hx, 0.0)
            dy = np.maximum(np.abs(y - w.cy) - w.hy, 0.0)
            ok &= np.hypot(dx, dy) > RADIUS + margin
        return ok

    def sample_free_position(self, rng: np.random.Generator) -> np.ndarray:
        while True:
            xy = rng.uniform(-ARENA, ARENA, size=2)
            if self.free_space(xy):
                return xy

    def _grid(self):
        if self._free_grid is None:
            n = int(round(2 * ARENA / GRID)) + 1
            c = np.linspace(-ARENA, ARENA, n)
            gx, gy = np.meshgrid(c, c, indexing="ij")
            free = self.free_space(np.stack([gx, gy], -1))
            idx, graph = grid_graph(free, GRID)
            self._free_grid = (c, free, idx, graph)
        return self._free_grid

    def _cell(self, xy) -> int:
        c, free, idx, _ = self._grid()
        i = np.clip(np.rint((np.asarray(xy[:2]) + ARENA) / GRID).astype(int), 0, len(c) - 1)
        if idx[i[0], i[1]] >= 0:
            return int(idx[i[0], i[1]])
        # a point on the boundary of free space: use the nearest free cell
        fi = np.argwhere(free)
        k = np.argmin(((fi - i) ** 2).sum(1))
        return int(idx[fi[k][0], fi[k][1]])

    def geodesic(self, a, b) -> float:
        """Shortest path length (m) between positions a and b round the walls (grid, 8-connected)."""
        c, free, idx, graph = self._grid()
        ia, ib = self._cell(a), self._cell(b)
        if ia not in self._geo_cache:
            if len(self._geo_cache) > 256:
                self._geo_cache.clear()
            self._geo_cache[ia] = dijkstra(graph, indices=ia)
        return float(self._geo_cache[ia][ib])

    # ---- episode --------------------------------------------------------------------------
    def _set(self, data, state) -> None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape not in ((2,), (4,)):
            raise ValueError(f"{self.task_id}: a state is [x, y] or [x, y, vx, vy], got shape {state.shape}")
        if not np.all(np.isfinite(state)) or np.any(np.abs(state[:2]) > ARENA + 1e-9):
            raise ValueError(f"{self.task_id}: position {state[:2]} is outside the arena ±{ARENA}")
        if not self.free_space(state[:2]):
            raise ValueError(f"{self.task_id}: position {state[:2]} is inside a wall")
        mujoco.mj_resetData(self.model, data)
        data.qpos[:] = state[:2]
        data.qvel[:] = state[2:4] if state.size == 4 else 0.0
        mujoco.mj_forward(self.model, data)

    def state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        unknown = set(options) - {"start", "goal_state"}
        if unknown:
            raise ValueError(f"{self.task_id}: unknown reset options {sorted(unknown)}; known: start, goal_state")
        if "start" in options:
            self._set(self.data, options["start"]["state"])
        else:
            self._set(self.data, self.sample_free_position(self._rng))
        if "goal_state" in options:
            g = np.asarray(options["goal_state"], dtype=np.float64).reshape(-1)
            self._goal = np.r_[g[:2], np.zeros(2)]
        else:
            self._goal = np.r_[self.sample_free_position(self._rng), np.zeros(2)]
        s = self.state()
        return self._render(self.data), self.make_info(s, self._goal)

    def step(self, action):
        a = self.check_action(action)
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=ACTION_REPEAT)
        s = self.state()
        info = self.make_info(s, self._goal)
        return self._render(self.data), -info["distance"], False, False, info

    def reset_spec(self) -> dict:
        return {"state": [float(v) for v in self.state()]}

    def state_distance(self, a, b):
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        d = np.linalg.norm(a[..., :2] - b[..., :2], axis=-1)
        return d if d.ndim else float(d)

    def oracle_action(self, target_state) -> np.ndarray:
        """PD controller on position toward target (saturated); reaches a point 0.025 away in one step."""
        s = self.state()
        err = np.asarray(target_state, dtype=np.float64)[:2] - s[:2]
        a = 40.0 * err - 2.0 * s[2:4]
        return np.clip(a, -1.0, 1.0)

    # ---- rendering ------------------------------------------------------------------------
    def _render(self, data) -> np.ndarray:
        if self._renderer is None:  # one renderer per env, reused: ~2x faster than new contexts
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._renderer.update_scene(data, camera=self._cam, scene_option=self._scene_option)
        return self._renderer.render()  # a new array each call

    def render_state(self, state) -> np.ndarray:
        self._set(self._scratch, state)
        return self._render(self._scratch)

    def world_to_pixel(self, xy) -> np.ndarray:
        """Pixel (col, row) of table point xy in the 64x64 image (for figures)."""
        half = CAMERA_HEIGHT * np.tan(np.deg2rad(self.model.cam_fovy[self._cam] / 2))
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] / half + 1) / 2 * self.image_size
        row = (1 - xy[..., 1] / half) / 2 * self.image_size
        return np.stack([col, row], -1)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


for _layout, _desc in (("open", "open square arena"), ("cmaze", "C-maze: one wall from the left edge through the centre"),
                       ("ring", "central block: paths go round it"), ("fourrooms", "four rooms joined by narrow doorways")):
    register(f"pointmass-{_layout}", (lambda l: (lambda **kw: PointMassEnv(l, **kw)))(_layout), _desc,
             tags=("pointmass", "dm_control"), traits=NAVIGATION, tier="rooms")
