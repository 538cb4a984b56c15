"""The rope task: a PyBullet mass-spring soft-body rope on a plain table, moved by pick-and-place.

Every number here is explained in docs/ROPE.md. Coordinates are table coordinates in metres: the
table top is z = 0, x points right and y points up in the image.

State: K ordered centre-line keypoints `(x1, y1, ..., xK, yK)`, float64 `(2K,)`. The rope has no
head or tail, so `state_distance` is the mean keypoint distance minimised over the keypoint order
and its reverse. Action: `[pick_x, pick_y, place_x, place_y]`.

PyBullet's `saveState` does not cover soft-body nodes, so a reset spec is the build seed plus the
actions applied since: `reset(options={"start": spec})` rebuilds the world and replays them.
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import trimesh

from sim._bullet import direct_client, pybullet  # imported on first use, without PyBullet's console noise
from sim.base import Env
from sim.registry import MANIPULATION, register

SPEC_VERSION = 1  # bump when a change to physics or reset makes old specs replay differently


@dataclass(frozen=True)
class RopeParams:
    """Physics, geometry and motion parameters (reasons in docs/ROPE.md)."""

    length: float = 0.25
    """rope length (m)"""
    radius: float = 0.014
    """drawn radius (m): about 3.5 px thick at 64x64; also the contact radius (sim_radius + margin)"""
    sim_radius: float = 0.004
    """radius of the simulated tube (m): thin, because a tube truss's bending stiffness grows with r^2"""
    rings: int = 21
    """cross-section rings along the simulated tube (nodes = rings * sections)"""
    sections: int = 4
    """simulated nodes per ring"""
    render_sections: int = 8
    """vertices per ring of the drawn tube (render mesh only: no physics cost)"""
    mass: float = 0.05
    """total rope mass (kg)"""
    spring_stiffness: float = 100.0
    """mass-spring elastic stiffness (N/m per spring)"""
    spring_damping: float = 0.1
    """mass-spring damping stiffness"""
    bending_stiffness: float = 1.0
    """stiffness of the bending springs (links two edges apart)"""
    friction: float = 0.8
    """soft-body friction coefficient (multiplied by the table's lateral friction 1.0)"""
    collision_margin: float | None = None
    """soft-body collision margin (m); None -> radius - sim_radius, so the drawn tube rests on the table"""
    time_step: float = 1.0 / 480.0
    """physics step (s); at 240 Hz a 3x stiffer rope already explodes (docs/ROPE.md)"""
    sdf_voxel: float = 0.05
    """sparse-SDF voxel size for soft/rigid contact (m); exact for the flat table top"""
    lift_height: float = 0.04
    """gripper height above the grasped ring during the move (m)"""
    lift_time: float = 0.08
    """seconds to lift and to lower"""
    move_speed: float = 0.5
    """average gripper speed of the horizontal move (m/s); the smoothstep profile peaks at 1.5x"""
    min_move_time: float = 0.1
    """shortest horizontal move (s)"""
    settle_min: float = 0.05
    """settle at least this long after release (s)"""
    settle_max: float = 0.6
    """settle cap after release (s)"""
    still_speed: float = 0.02
    """the rope is still once every node moves slower than this (m/s)"""
    check_every: int = 12
    """physics steps between blow-up / stillness checks"""
    grasp_radius: float = 0.02
    """a pick farther than this from the centre line misses (m)"""
    max_node_speed: float = 5.0
    """a node faster than this is a blow-up (m/s); the gripper moves at < 1 m/s"""
    workspace: float = 0.45
    """a node with |x| or |y| beyond this, or z outside [-0.05, 0.5], is a blow-up (m)"""
    max_segment_stretch: float = 3.0
    """adjacent rings farther apart than this times their rest spacing is a blow-up"""


VIEW_HALF = 0.25      # the camera sees x, y in [-0.25, 0.25] m
PICK_BOUND = 0.25     # pick x, y in [-0.25, 0.25] m: anywhere in view
PLACE_BOUND = 0.15    # place x, y in [-0.15, 0.15] m: keeps the dragged rope in view
TABLE_HALF = 0.5      # the table top spans [-0.5, 0.5] m: the rope never falls off
TABLE_RGBA = (0.86, 0.83, 0.76, 1.0)
ROPE_RGBA = (0.75, 0.12, 0.10, 1.0)


def table_to_pixel(xy, size: int, view_half: float = VIEW_HALF) -> np.ndarray:
    """Table coordinates (..., 2) in metres → continuous image coordinates (..., 2) = (row, col) of a
    size × size top-down image (pixel i spans [i, i + 1)). The camera is orthographic, looks straight
    down at the origin with +y up in the image, and sees x, y in [-VIEW_HALF, VIEW_HALF]."""
    xy = np.asarray(xy, dtype=np.float64)
    s = size / (2 * view_half)
    return np.stack([(view_half - xy[..., 1]) * s, (xy[..., 0] + view_half) * s], -1)


def pixel_to_table(rc, size: int, view_half: float = VIEW_HALF) -> np.ndarray:
    """Inverse of `table_to_pixel`."""
    rc = np.asarray(rc, dtype=np.float64)
    s = (2 * view_half) / size
    return np.stack([rc[..., 1] * s - view_half, view_half - rc[..., 0] * s], -1)


class RopeBlowUp(RuntimeError):
    """Raised inside the simulation loop when the soft body leaves the physical regime."""


def tube_mesh(length: float, radius: float, rings: int, sections: int, diaphragms: bool = False) -> trimesh.Trimesh:
    """Closed tube along x centred at the origin; vertex `i * sections + j` is node j of ring i.

    diaphragms: add a fan of triangles across every ring. Their edges become springs that keep the
    cross-section from shearing flat (the simulated mesh only; they are never drawn)."""
    xs = np.linspace(-length / 2, length / 2, rings)
    ang = np.arange(sections) * 2 * np.pi / sections + np.pi / sections  # a flat face down
    ring = np.stack([np.zeros(sections), radius * np.cos(ang), radius * np.sin(ang)], 1)
    verts = (ring[None] + np.stack([xs, np.zeros(rings), np.zeros(rings)], 1)[:, None]).reshape(-1, 3)
    faces = []
    for i in range(rings - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    last = (rings - 1) * sections
    for j in range(1, sections - 1):  # end caps (fan), outward normals
        faces += [[0, j + 1, j], [last, last + j, last + j + 1]]
    if diaphragms:
        for i in range(1, rings - 1):
            o = i * sections
            faces += [[o, o + j + 1, o + j] for j in range(1, sections - 1)]
    return trimesh.Trimesh(verts, np.asarray(faces), process=False)


def _ortho_projection(half: float, near: float, far: float) -> list[float]:
    """OpenGL orthographic matrix (column-major) seeing [-half, half]^2."""
    m = np.array([[1 / half, 0, 0, 0], [0, 1 / half, 0, 0],
                  [0, 0, -2 / (far - near), -(far + near) / (far - near)], [0, 0, 0, 1]])
    return m.T.reshape(-1).tolist()


def mirror_distance(a, b) -> np.ndarray:
    """Mean keypoint distance, minimised over b's order and its reverse. (..., 2K) x (..., 2K) -> (...)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ka = a.reshape(a.shape[:-1] + (a.shape[-1] // 2, 2))  # explicit K: an empty batch reshapes too
    kb = b.reshape(b.shape[:-1] + (b.shape[-1] // 2, 2))
    fwd = np.linalg.norm(ka - kb, axis=-1).mean(-1)
    rev = np.linalg.norm(ka - kb[..., ::-1, :], axis=-1).mean(-1)
    return np.minimum(fwd, rev)


def random_pick_place(keypoints: np.ndarray, rng: np.random.Generator, max_disp: float = 0.12,
                      min_disp: float = 0.02, pick_noise: float = 0.003) -> np.ndarray:
    """A pick on the rope and a random place near it.

    The pick is a uniformly chosen keypoint plus Gaussian noise (sigma `pick_noise`, clipped at
    2 sigma, well inside the grasp radius). The place is uniform over the part of the annulus
    min_disp <= |place - pick| <= max_disp that lies inside the place bounds (rejection sampling;
    near an edge the placements point inward, so the rope does not drift out of view).

    keypoints: (K, 2) table coordinates. Returns the action (4,) float64.
    """
    k = rng.integers(len(keypoints))
    pick = keypoints[k] + np.clip(rng.normal(0.0, pick_noise, 2), -2 * pick_noise, 2 * pick_noise)
    pick = np.clip(pick, -PICK_BOUND, PICK_BOUND)
    for _ in range(100):
        ang = rng.uniform(0, 2 * np.pi)
        length = np.sqrt(rng.uniform(min_disp ** 2, max_disp ** 2))  # uniform over the annulus area
        place = pick + length * np.array([np.cos(ang), np.sin(ang)])
        if np.all(np.abs(place) <= PLACE_BOUND):
            break
    else:  # pick far outside the place box: move toward the centre instead
        place = pick * (PLACE_BOUND / np.abs(pick).max())
    return np.concatenate([pick, np.clip(place, -PLACE_BOUND, PLACE_BOUND)])


class RopeEnv(Env):
    """Soft-body rope on a table; 64x64 top-down RGB observations; pick-and-place actions.

    Args:
        image_size: square image side (px).
        n_keypoints: K, centre-line keypoints in the state (state_dim = 2K).
        episode_length: frames per collected episode (frame 0 is the reset image).
        init_moves: seeded random pick-and-place moves applied to the straight rope at reset.
        goal_moves: 0 -> the default goal is a straight rope at a seeded pose (free); >0 -> the
            start rope after this many extra seeded moves (costs a rebuild per reset).
        **params: overrides of `RopeParams` fields (e.g. time_step=1/60 to force a blow-up).
    """

    task_id = "rope"
    action_dim = 4
    success_threshold = 0.025  # m, mirror mean keypoint distance; evidence in docs/ROPE.md

    def __init__(self, image_size: int = 64, n_keypoints: int = 11, episode_length: int = 25,
                 init_moves: int = 3, goal_moves: int = 0, **params):
        self.params = dataclasses.replace(RopeParams(), **params)
        self.image_size = int(image_size)
        self.n_keypoints = int(n_keypoints)
        self.state_dim = 2 * self.n_keypoints
        self.episode_length = int(episode_length)
        self.init_moves = int(init_moves)
        self.goal_moves = int(goal_moves)
        self.action_high = np.array([PICK_BOUND, PICK_BOUND, PLACE_BOUND, PLACE_BOUND])
        self.action_low = -self.action_high
        pr = self.params
        # keypoint i sits at fractional ring index s_i (linear interpolation between ring centres)
        s = np.linspace(0, pr.rings - 1, self.n_keypoints)
        self._kp_lo = np.floor(s).astype(int).clip(0, pr.rings - 2)
        self._kp_w = (s - self._kp_lo)[:, None]
        self._rest_spacing = pr.length / (pr.rings - 1)
        self._tmp = tempfile.TemporaryDirectory(prefix="rope_mesh_")
        self._mesh_path = os.path.join(self._tmp.name, "rope_sim.obj")
        self._render_path = os.path.join(self._tmp.name, "rope_render.obj")
        mesh = tube_mesh(pr.length, pr.sim_radius, pr.rings, pr.sections, diaphragms=True)
        mesh.export(self._mesh_path)
        tube_mesh(pr.length, pr.radius, pr.rings, pr.render_sections).export(self._render_path)
        self._margin = pr.radius - pr.sim_radius if pr.collision_margin is None else pr.collision_margin
        self._rest_z = -float(mesh.vertices[:, 2].min()) + self._margin  # bottom face on the table
        self._client = direct_client()  # BulletClient(connection_mode=pybullet.DIRECT)
        self._view = self._client.computeViewMatrix([0, 0, 1.0], [0, 0, 0], [0, 1, 0])
        self._proj = _ortho_projection(VIEW_HALF, 0.1, 2.0)
        self._seed = 0
        self._attempt = 0
        self._actions: list[list[float]] = []
        self._goal = np.zeros(self.state_dim)
        self._invalid = False
        self._last_obs = None
        self._last_state = None
        self.stats = {"actions": 0, "sim_steps": 0, "blow_ups": 0, "misses": 0, "reset_retries": 0,
                      "settles": 0, "settles_capped": 0, "max_node_speed": 0.0, "max_segment_stretch": 0.0}

    # ------------------------------------------------------------------ world
    def _build(self) -> None:
        """Fresh world: table + straight rope at the seeded pose (never reused: see module doc)."""
        c, pr, p = self._client, self.params, pybullet()
        c.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD)
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(pr.time_step)
        c.setPhysicsEngineParameter(sparseSdfVoxelSize=pr.sdf_voxel, deterministicOverlappingPairs=1)
        half = [TABLE_HALF, TABLE_HALF, 0.02]
        self._table = c.createMultiBody(
            0, c.createCollisionShape(p.GEOM_BOX, halfExtents=half),
            c.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA), basePosition=[0, 0, -0.02])
        c.changeDynamics(self._table, -1, lateralFriction=1.0)
        x, y, yaw = self._pose
        self._rope = c.loadSoftBody(
            self._render_path, simFileName=self._mesh_path, basePosition=[x, y, self._rest_z + 1e-4],
            baseOrientation=c.getQuaternionFromEuler([0, 0, yaw]), scale=1.0, mass=pr.mass,
            collisionMargin=self._margin, useMassSpring=1, useBendingSprings=1,
            useNeoHookean=0, springElasticStiffness=pr.spring_stiffness, springDampingStiffness=pr.spring_damping,
            springDampingAllDirections=1, springBendingStiffness=pr.bending_stiffness, frictionCoeff=pr.friction,
            useFaceContact=0, useSelfCollision=0)
        c.changeVisualShape(self._rope, -1, rgbaColor=ROPE_RGBA, flags=0)
        grip_col = c.createCollisionShape(p.GEOM_SPHERE, radius=0.002)
        # a dynamic body whose pose and velocity are set every step: its anchors see the true velocity
        self._gripper = c.createMultiBody(0.5, grip_col, -1, basePosition=[0, 0, -0.5], useMaximalCoordinates=True)
        c.setCollisionFilterGroupMask(self._gripper, -1, 0, 0)
        self._park_gripper()
        self._prev_nodes = self._nodes()
        self._settle()

    def _park_gripper(self) -> None:
        self._client.resetBasePositionAndOrientation(self._gripper, [0, 0, -0.5], [0, 0, 0, 1])
        self._client.resetBaseVelocity(self._gripper, [0, 0, 0], [0, 0, 0])

    def _nodes(self) -> np.ndarray:
        """(rings * sections, 3) node positions."""
        _, v = self._client.getMeshData(self._rope, -1, flags=pybullet().MESH_DATA_SIMULATION_MESH)
        return np.asarray(v, dtype=np.float64)

    def _ring_centres(self, nodes: np.ndarray) -> np.ndarray:
        pr = self.params
        return nodes.reshape(pr.rings, pr.sections, 3).mean(1)

    def _keypoints(self, nodes: np.ndarray | None = None) -> np.ndarray:
        """(K, 2) keypoints in table coordinates."""
        rc = self._ring_centres(self._nodes() if nodes is None else nodes)[:, :2]
        return rc[self._kp_lo] * (1 - self._kp_w) + rc[self._kp_lo + 1] * self._kp_w

    def _check(self, nodes: np.ndarray, dt: float) -> None:
        """Raise RopeBlowUp for NaN, nodes outside the workspace, too fast, or torn apart."""
        pr = self.params
        if not np.all(np.isfinite(nodes)):
            raise RopeBlowUp("non-finite node position")
        if np.abs(nodes[:, :2]).max() > pr.workspace or nodes[:, 2].min() < -0.05 or nodes[:, 2].max() > 0.5:
            raise RopeBlowUp("node left the workspace")
        speed = np.linalg.norm(nodes - self._prev_nodes, axis=1).max() / dt
        seg = np.linalg.norm(np.diff(self._ring_centres(nodes), axis=0), axis=1).max()
        if speed > pr.max_node_speed:
            raise RopeBlowUp(f"node speed {speed:.1f} m/s")
        if seg > pr.max_segment_stretch * self._rest_spacing:
            raise RopeBlowUp(f"rope torn: segment {seg:.3f} m")
        # the largest values seen in valid motion, to show the detector's margin (docs/ROPE.md)
        self.stats["max_node_speed"] = max(self.stats["max_node_speed"], float(speed))
        self.stats["max_segment_stretch"] = max(self.stats["max_segment_stretch"], float(seg / self._rest_spacing))

    def _steps(self, n: int, gripper_path=None, settle: bool = False) -> None:
        """Run n physics steps, checking every `check_every`; gripper_path(k) -> (pos, vel) for step k.
        With settle=True stop early once every node is slower than `still_speed`."""
        c, pr = self._client, self.params
        since = 0
        for k in range(n):
            if gripper_path is not None:
                pos, vel = gripper_path(k + 1)
                c.resetBasePositionAndOrientation(self._gripper, pos.tolist(), [0, 0, 0, 1])
                c.resetBaseVelocity(self._gripper, vel.tolist(), [0, 0, 0])
            c.stepSimulation()
            since += 1
            self.stats["sim_steps"] += 1
            if since == pr.check_every or k == n - 1:
                nodes = self._nodes()
                self._check(nodes, since * pr.time_step)
                speed = np.linalg.norm(nodes - self._prev_nodes, axis=1).max() / (since * pr.time_step)
                self._prev_nodes = nodes
                since = 0
                if settle and speed < pr.still_speed and (k + 1) * pr.time_step >= pr.settle_min:
                    return
        if settle:
            self.stats["settles_capped"] += 1

    def _settle(self) -> None:
        pr = self.params
        self.stats["settles"] += 1
        self._steps(int(round(pr.settle_max / pr.time_step)), settle=True)

    def _segment(self, start: np.ndarray, end: np.ndarray, duration: float):
        """Smoothstep path start -> end over `duration`: zero velocity at both ends."""
        n = max(1, int(round(duration / self.params.time_step)))
        T = n * self.params.time_step
        d = end - start

        def path(k):
            s = k / n
            return start + d * (s * s * (3 - 2 * s)), d * (6 * s * (1 - s)) / T
        return n, path

    def _pick_place(self, action: np.ndarray) -> bool:
        """Execute one pick-and-place; returns whether the pick touched the rope."""
        pr, c = self.params, self._client
        nodes = self._nodes()
        rc = self._ring_centres(nodes)
        pick, place = action[:2], action[2:]
        if polyline_distance(pick, rc[:, :2]) > pr.grasp_radius:
            self.stats["misses"] += 1
            return False
        ring = int(np.argmin(np.linalg.norm(rc[:, :2] - pick, axis=1)))
        grasp = rc[ring].copy()
        up = grasp + [0, 0, pr.lift_height]
        over = np.array([place[0], place[1], up[2]])
        down = np.array([place[0], place[1], grasp[2]])
        c.resetBasePositionAndOrientation(self._gripper, grasp.tolist(), [0, 0, 0, 1])
        c.resetBaseVelocity(self._gripper, [0, 0, 0], [0, 0, 0])
        anchors = [c.createSoftBodyAnchor(self._rope, ring * pr.sections + j, self._gripper, -1)
                   for j in range(pr.sections)]
        try:
            dist = float(np.linalg.norm(place - grasp[:2]))
            for a, b, t in ((grasp, up, pr.lift_time),
                            (up, over, max(pr.min_move_time, dist / pr.move_speed)),
                            (over, down, pr.lift_time)):
                self._steps(*self._segment(a, b, t))
        finally:
            for a in anchors:
                c.removeConstraint(a)
            self._park_gripper()
        self._settle()
        return True

    def _render(self) -> np.ndarray:
        p = pybullet()
        img = self._client.getCameraImage(self.image_size, self.image_size, self._view, self._proj,
                                          renderer=p.ER_TINY_RENDERER, shadow=0,
                                          lightDirection=[0.3, 0.3, 1.0], flags=p.ER_NO_SEGMENTATION_MASK)
        rgba = np.asarray(img[2], dtype=np.uint8).reshape(self.image_size, self.image_size, 4)
        return np.ascontiguousarray(rgba[:, :, :3])

    def _state(self) -> np.ndarray:
        return self._keypoints().reshape(-1).copy()

    # ------------------------------------------------------------------ episodes
    def _init_world(self, seed: int, attempt: int) -> np.ndarray:
        """Build the seeded randomised rope; returns its RNG, positioned for drawing the default goal."""
        rng = np.random.default_rng([seed, attempt])
        self._pose = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0, np.pi))
        self._build()
        for _ in range(self.init_moves):
            self._pick_place(random_pick_place(self._keypoints(), rng))
        return rng

    def _straight_goal(self, rng: np.random.Generator) -> np.ndarray:
        pr = self.params
        x, y, yaw = rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(0, np.pi)
        t = np.linspace(-pr.length / 2, pr.length / 2, self.n_keypoints)
        return np.stack([x + t * np.cos(yaw), y + t * np.sin(yaw)], 1).reshape(-1)

    def reset(self, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        spec = options.get("start")
        if spec is not None:
            if spec.get("version", SPEC_VERSION) != SPEC_VERSION:
                raise ValueError(f"rope reset spec version {spec.get('version')} != {SPEC_VERSION}")
            seed, attempt, actions = int(spec["seed"]), int(spec.get("attempt", 0)), spec.get("actions", [])
        else:
            if seed is None:
                seed = int(np.random.SeedSequence().generate_state(1)[0])
            seed, attempt, actions = int(seed), 0, []
        self._seed = seed
        goal_rng = None
        for attempt in range(attempt, attempt + 20):  # a reset that blows up retries deterministically
            try:
                goal_rng = self._init_world(seed, attempt)
                if spec is None and "goal_state" not in options and self.goal_moves > 0:
                    for _ in range(self.goal_moves):
                        self._pick_place(random_pick_place(self._keypoints(), goal_rng))
                    goal = self._state()
                    goal_rng = self._init_world(seed, attempt)  # rebuild: no soft-body restoreState
                    options["goal_state"] = goal
                for a in actions:
                    self._pick_place(np.asarray(a, dtype=np.float64))
                break
            except RopeBlowUp:
                if spec is not None:
                    raise
                self.stats["blow_ups"] += 1
                self.stats["reset_retries"] += 1
        else:
            raise RuntimeError(f"rope reset seed {seed}: every attempt blew up")
        self._attempt = attempt
        self._actions = [list(map(float, a)) for a in actions]
        if "goal_state" in options:
            self._goal = np.asarray(options["goal_state"], dtype=np.float64).reshape(self.state_dim).copy()
        else:
            self._goal = self._straight_goal(goal_rng)
        self._invalid = False
        self._last_state = self._state()
        self._last_obs = self._render()
        return self._last_obs.copy(), self.make_info(self._last_state, self._goal, invalid=False, moved=False)

    def step(self, action):
        if self._invalid:
            raise RuntimeError("rope: the episode blew up; call reset()")
        a = self.check_action(action)
        self.stats["actions"] += 1
        try:
            moved = self._pick_place(a)
        except RopeBlowUp as e:
            self._invalid = True
            self.stats["blow_ups"] += 1
            info = self.make_info(self._last_state, self._goal, invalid=True, moved=True, blow_up=str(e))
            return self._last_obs.copy(), -info["distance"], True, False, info
        self._actions.append(a.tolist())
        if moved:
            self._last_state = self._state()
            self._last_obs = self._render()
        info = self.make_info(self._last_state, self._goal, invalid=False, moved=moved)
        return self._last_obs.copy(), -info["distance"], False, False, info

    def reset_spec(self) -> dict:
        return {"version": SPEC_VERSION, "seed": self._seed, "attempt": self._attempt,
                "actions": [list(a) for a in self._actions]}

    def state_distance(self, a, b):
        return mirror_distance(a, b)

    def oracle_action(self, target_state) -> np.ndarray:
        """Pick the keypoint farthest from its target (after matching the rope's orientation to the
        target's) and place it at its target."""
        cur = self._last_state.reshape(-1, 2)
        tgt = np.asarray(target_state, dtype=np.float64).reshape(-1, 2)
        if np.linalg.norm(cur - tgt[::-1], axis=1).mean() < np.linalg.norm(cur - tgt, axis=1).mean():
            tgt = tgt[::-1]
        k = int(np.argmax(np.linalg.norm(cur - tgt, axis=1)))
        return np.clip(np.concatenate([cur[k], tgt[k]]), self.action_low, self.action_high)

    def close(self) -> None:
        if self._client is not None:
            try:
                self._client.disconnect()
            except Exception:  # already gone at interpreter exit
                pass
            self._client = None
        self._tmp.cleanup()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def polyline_distance(point: np.ndarray, line: np.ndarray) -> float:
    """Distance from a 2-D point to a polyline (N, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((point - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * ab - point, axis=1).min())


def make_rope(**kwargs) -> RopeEnv:
    return RopeEnv(**kwargs)


register("rope", make_rope, "PyBullet mass-spring soft-body rope on a table, pick-and-place, 64x64 top-down",
         tags=("pybullet", "soft-body", "rope", "pick-and-place"), traits=MANIPULATION, tier="rope")
# The far-goal tier: the same env, collection and data as `rope`; only the evaluation episodes differ
# (goals 10-20 random moves away, far from the start and reached by the oracle; docs/ROPE.md)
register("rope-far", make_rope, "the rope task with far goals (10-20 random pick-and-places away; same env and data "
         "as rope)", tags=("pybullet", "soft-body", "rope", "pick-and-place", "far-goals"),
         traits=dataclasses.replace(MANIPULATION, episodes="pick-place-far", data_task="rope"), tier="rope")
