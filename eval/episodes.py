"""Fixed, versioned evaluation episodes: `eval/episodes/<task>-v<k>.json`.

Every task has two sets drawn by the same generator: **test** (`<task>-v<k>.json`, reported by the
leaderboard, never used to choose a setting) and **dev** (`<task>-dev-v<k>.json`, for every choice of
setting). A set is drawn from a fixed evaluation seed (EVAL_SEED_BASE + a stable hash of the task id, and
of "<task>/dev" for dev), never from a collection seed, so no episode is a training frame. Episode i uses only
SeedSequence([eval_seed, i]): regenerating one episode needs no others, and the same code on another
machine draws the same episodes. The file stores, per episode, the start reset spec, the goal state,
a reset spec that reproduces the goal (for tasks that cannot render an arbitrary state), the optimal
path length and the decision budget, plus the sha256 of the goal image bytes, so a renderer that
draws differently is detected (a warning: the episodes are still the same states).

Protocol (docs/EVAL.md):
- point mass: 100 episodes; start and goal uniform in free space (velocity 0); geodesic (round the
  walls) ≥ 0.15 m; optimal = that geodesic; budget 100 decision steps.
- rope: 50 episodes (a PyBullet episode costs ~1 s to reset); start = the task's seeded random rope
  (`reset(seed)`); goal = the start after m ~ U{2..6} random pick-and-place moves that touch the
  rope (`sim.rope.random_pick_place`), so a solution of m moves exists; goals closer than
  2 × success_threshold to the start are redrawn; optimal = m moves; budget = 3 m decisions.
- rope far (`rope-far`, generator `pick-place-far`): 50 episodes; start as for the rope; goal = the first
  state from move 10 to 20 of a seeded random walk (random_pick_place) at least 0.18 m from the start (walks
  without one are redrawn), kept when the ground-truth oracle (`env.oracle_action`, one pick-and-place per
  decision) reaches it within 20 decisions; optimal = min(oracle moves, walk moves); budget =
  max(3 × oracle moves, 18) decisions (docs/ROPE.md, "The far-goal tier").

CLI:  python -m eval.episodes --task pointmass-open            # write (or check) the file
      python -m eval.episodes --task pointmass-open --verify   # regenerate and compare
"""
from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eval.common import ROOT, atomic_write_json

EPISODES_DIR = ROOT / "eval" / "episodes"
EPISODES_VERSION = 1  # bump when the generation protocol changes (old files stay valid for old results)
EVAL_SEED_BASE = 20261213  # far from the small seeds collections use
GENERATOR = "eval.episodes/1"

POINTMASS_N, POINTMASS_MIN_GEODESIC, POINTMASS_BUDGET = 100, 0.15, 100
ROPE_N, ROPE_MOVES, ROPE_BUDGET_FACTOR, ROPE_MIN_START_FACTOR = 50, (2, 6), 3, 2.0
# The rope's far tier (task rope-far, generator pick-place-far; docs/ROPE.md "The far-goal tier"): the goal is
# the first state from move 10 to 20 of a seeded random walk that is >= ROPE_FAR_MIN_START from the start
# (0.18 m: the near dev set's 90th percentile of start distance, 0.17998 m), kept when the ground-truth oracle
# reaches it within ROPE_FAR_ORACLE_CAP decisions; budget = max(3 x oracle moves, the near tier's largest, 18).
ROPE_FAR_N, ROPE_FAR_MOVES, ROPE_FAR_ATTEMPTS = 50, (10, 20), 50
ROPE_FAR_MIN_START = 0.18  # m
ROPE_FAR_ORACLE_CAP = 20  # oracle decisions a kept goal must be reached in (2x the most a dev sample needed)
ROPE_FAR_BUDGET_FACTOR, ROPE_FAR_MIN_BUDGET = 3, ROPE_BUDGET_FACTOR * ROPE_MOVES[1]


class EpisodeError(RuntimeError):
    """An episode file is missing, malformed, or differs from what the generator draws."""


KINDS = ("test", "dev", "cleanup")  # cleanup: the practice episodes of the graph clean-up (eval/cleanup.py)


def eval_seed(task: str, kind: str = "test") -> int:
    """The fixed evaluation seed of a task's set: EVAL_SEED_BASE + a stable (sha256) hash of the id
    (of "<id>/dev" for the dev set)."""
    if kind not in KINDS:
        raise EpisodeError(f"episode set must be one of {KINDS}, got {kind!r}")
    key = task if kind == "test" else f"{task}/{kind}"
    h = int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) % 1_000_000
    return EVAL_SEED_BASE + h


def image_sha256(img: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(img, dtype=np.uint8).tobytes()).hexdigest()


@dataclass
class Episode:
    """One evaluation episode (all fields JSON-serialisable)."""

    id: int
    start: dict
    """reset spec of the start (`env.reset(options={"start": start})`)"""
    goal_state: list[float]
    """ground-truth goal state (success is measured against it)"""
    goal_spec: dict
    """reset spec whose state is the goal (renders the goal image where render_state is not available)"""
    optimal: float
    """optimal path length: point mass — geodesic (m); rope — number of pick-and-place moves"""
    budget: int
    """decision steps allowed"""
    goal_image_sha256: str
    start_distance: float
    """env.state_distance(start state, goal state)"""
    extra: dict = field(default_factory=dict)


@dataclass
class EpisodeSet:
    task: str
    version: int
    seed: int
    episodes: list[Episode]
    protocol: dict
    generator: str = GENERATOR
    kind: str = "test"
    """'test' (reported) or 'dev' (for choosing settings)"""

    def to_dict(self) -> dict:
        from dataclasses import asdict
        d = {"task": self.task, "version": self.version, "seed": self.seed, "generator": self.generator,
             "protocol": self.protocol, "n": len(self.episodes), "episodes": [asdict(e) for e in self.episodes]}
        if self.kind != "test":  # test files keep the layout they were committed with
            d = {"kind": self.kind, **d}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeSet":
        return cls(task=d["task"], version=int(d["version"]), seed=int(d["seed"]), protocol=d["protocol"],
                   generator=d.get("generator", GENERATOR), episodes=[Episode(**e) for e in d["episodes"]],
                   kind=d.get("kind", "test"))

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON of the episodes (identical sets ⇔ identical fingerprints)."""
        return hashlib.sha256(json.dumps(self.to_dict()["episodes"], sort_keys=True).encode()).hexdigest()[:16]


def episodes_path(task: str, version: int = EPISODES_VERSION, directory: Path | None = None,
                  kind: str = "test") -> Path:
    mid = "" if kind == "test" else f"-{kind}"
    return Path(directory or EPISODES_DIR) / f"{task}{mid}-v{version}.json"


def _generator(task: str) -> str:
    """The episode generator the task's traits name (sim.traits(task).episodes)."""
    import sim
    name = sim.traits(task).episodes
    if name not in GENERATORS:
        raise EpisodeError(f"task {task!r}: its traits name episode generator {name!r}; known: "
                           f"{', '.join(GENERATORS)} (add one in eval/episodes.py)")
    return name


def goal_image(env, ep: Episode) -> np.ndarray:
    """The goal image: `render_state(goal)` where the task can draw a state, else a reset to goal_spec
    (this disturbs the episode: call it before resetting to the start)."""
    try:
        return env.render_state(np.asarray(ep.goal_state))
    except NotImplementedError:
        obs, _ = env.reset(options={"start": ep.goal_spec})
        return obs


def _pointmass_episode(env, seed: int, i: int) -> Episode:
    rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
    while True:
        s = env.sample_free_position(rng)
        g = env.sample_free_position(rng)
        geo = env.geodesic(s, g)
        if np.isfinite(geo) and geo >= POINTMASS_MIN_GEODESIC:
            break
    start = {"state": [float(s[0]), float(s[1]), 0.0, 0.0]}
    goal = [float(g[0]), float(g[1]), 0.0, 0.0]
    img = env.render_state(np.asarray(goal))
    return Episode(id=i, start=start, goal_state=goal, goal_spec={"state": goal}, optimal=float(geo),
                   budget=POINTMASS_BUDGET, goal_image_sha256=image_sha256(img),
                   start_distance=float(env.state_distance(np.asarray(start["state"]), np.asarray(goal))))


def _random_moves(env, info: dict, rng: np.random.Generator, m: int):
    """m seeded random pick-and-places that move the rope (`sim.rope.random_pick_place`, at most 10 m
    tries); returns (obs, info) after them, or None on a blow-up or too many picks that missed."""
    from sim.rope import random_pick_place

    moves, tries, obs = 0, 0, None
    while moves < m and tries < 10 * m:
        tries += 1
        obs, _, terminated, _, info = env.step(random_pick_place(info["state"].reshape(-1, 2), rng))
        if terminated or info.get("invalid", False):
            return None
        moves += bool(info.get("moved", True))
    return (obs, info) if moves >= m else None


def _rope_episode(env, seed: int, i: int) -> Episode:
    for attempt in range(50):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i, attempt]))
        reset_seed = int(rng.integers(2 ** 31))
        _, info = env.reset(seed=reset_seed)
        start, s0 = env.reset_spec(), info["state"].copy()
        m = int(rng.integers(ROPE_MOVES[0], ROPE_MOVES[1] + 1))
        done = _random_moves(env, info, rng, m)
        if done is None:
            continue
        obs, info = done
        goal = info["state"].copy()
        d0 = float(env.state_distance(s0, goal))
        if d0 < ROPE_MIN_START_FACTOR * env.success_threshold:
            continue
        return Episode(id=i, start=start, goal_state=[float(v) for v in goal], goal_spec=env.reset_spec(),
                       optimal=float(m), budget=ROPE_BUDGET_FACTOR * m, goal_image_sha256=image_sha256(obs),
                       start_distance=d0, extra={"goal_moves": m, "attempt": attempt})
    raise EpisodeError(f"rope episode {i}: no valid goal in 50 attempts")


def goal_rollout(env, start: dict, goal_state, cap: int, act=None) -> dict:
    """Roll a policy from a start reset spec toward a goal state until success or `cap` decisions.

    act(info) -> action, where info is the env's last info (its "state" and "goal_state"); default the
    ground-truth oracle, `env.oracle_action(goal)`: one pick-and-place per decision. Returns
    {"steps": decisions to success (0: the start succeeds), or None when it did not succeed within `cap`
    or the rope blew up; "distances": the distance to the goal after the reset and after each decision;
    "lengths": each action's |place - pick| (m); "invalid": whether the rope blew up}."""
    goal = np.asarray(goal_state, dtype=np.float64)
    act = act or (lambda info: env.oracle_action(goal))
    _, info = env.reset(options={"start": start, "goal_state": goal})
    out = {"steps": 0 if info["success"] else None, "distances": [float(info["distance"])], "lengths": [],
           "invalid": False}
    for t in range(cap if not info["success"] else 0):
        a = np.asarray(act(info), dtype=np.float64)
        _, _, terminated, _, info = env.step(a)
        out["lengths"].append(float(np.linalg.norm(a[2:4] - a[:2])))
        if terminated or info.get("invalid", False):
            out["invalid"] = True
            break
        out["distances"].append(float(info["distance"]))
        if info["success"]:
            out["steps"] = t + 1
            break
    return out


def rope_far_budget(oracle_moves: int) -> int:
    """The far tier's decision budget for a goal the oracle reaches in `oracle_moves` decisions:
    max(ROPE_FAR_BUDGET_FACTOR x oracle moves, ROPE_FAR_MIN_BUDGET)."""
    if isinstance(oracle_moves, bool) or not isinstance(oracle_moves, (int, np.integer)) or oracle_moves < 1:
        raise EpisodeError(f"rope far budget: oracle moves must be an integer >= 1, got {oracle_moves!r}")
    return max(ROPE_FAR_BUDGET_FACTOR * int(oracle_moves), ROPE_FAR_MIN_BUDGET)


def _rope_far_candidate(env, seed: int, i: int, attempt: int):
    """Attempt `attempt` of far episode i: a seeded random walk from the start (`reset(seed)`) of at most
    ROPE_FAR_MOVES[1] moves; the goal is its first state from move ROPE_FAR_MOVES[0] on that is at least
    ROPE_FAR_MIN_START from the start. Returns (start spec, start state, goal obs, goal info, moves k),
    "near" when no state of the walk is far enough, or "invalid" on a blow-up."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, i, attempt]))
    _, info = env.reset(seed=int(rng.integers(2 ** 31)))
    start, s0 = env.reset_spec(), info["state"].copy()
    for k in range(1, ROPE_FAR_MOVES[1] + 1):
        done = _random_moves(env, info, rng, 1)
        if done is None:
            return "invalid"
        obs, info = done
        if k >= ROPE_FAR_MOVES[0] and env.state_distance(s0, info["state"]) >= ROPE_FAR_MIN_START:
            return start, s0, obs, info, k
    return "near"


def _rope_far_episode(env, seed: int, i: int) -> Episode:
    """Far episode i: the first attempt whose walk reaches a far goal (`_rope_far_candidate`) that the
    oracle then reaches within ROPE_FAR_ORACLE_CAP decisions; optimal = min(the oracle's decisions, the walk's
    moves k: both reach the goal), budget = rope_far_budget(the oracle's decisions). `extra["rejected"]` counts
    the attempts redrawn before it, by reason."""
    rejected = {"invalid": 0, "near": 0, "oracle": 0}
    for attempt in range(ROPE_FAR_ATTEMPTS):
        cand = _rope_far_candidate(env, seed, i, attempt)
        if isinstance(cand, str):
            rejected[cand] += 1
            continue
        start, s0, obs, info, k = cand
        goal, goal_spec = info["state"].copy(), env.reset_spec()
        moves = goal_rollout(env, start, goal, ROPE_FAR_ORACLE_CAP)["steps"]
        if not moves:  # None: not reached (or a blow-up); 0 cannot happen (the goal is far from the start)
            rejected["oracle"] += 1
            continue
        return Episode(id=i, start=start, goal_state=[float(v) for v in goal], goal_spec=goal_spec,
                       optimal=float(min(moves, k)), budget=rope_far_budget(moves), goal_image_sha256=image_sha256(obs),
                       start_distance=float(env.state_distance(s0, goal)),
                       extra={"goal_moves": k, "oracle_moves": moves, "attempt": attempt, "rejected": rejected})
    raise EpisodeError(f"rope far episode {i}: no goal both far (>= {ROPE_FAR_MIN_START} m) and reached by the "
                       f"oracle within {ROPE_FAR_ORACLE_CAP} decisions in {ROPE_FAR_ATTEMPTS} attempts ({rejected})")


def protocol(task: str) -> dict:
    if _generator(task) == "ogbench-tasks":
        return {"n": 5 * OGBENCH_JITTERS, "tasks": "OGBench's five evaluation tasks of the maze (start cell, goal cell), "
                f"{OGBENCH_JITTERS} jittered episodes each (episode i: task i // {OGBENCH_JITTERS} + 1)",
                "jitter": "start and goal uniform ±unit/4 per axis (env.sample_task_episode)",
                "budget": "env.step_budget(geodesic) = ceil(2 × geodesic / 0.025 m) + 20 decision steps",
                "success": "||position - goal|| < 0.04 at any step", "optimal": "geodesic (m)"}
    if _generator(task) == "free-space":
        return {"n": POINTMASS_N, "min_geodesic": POINTMASS_MIN_GEODESIC, "budget": POINTMASS_BUDGET,
                "success": "||position - goal|| < 0.04 at any step", "optimal": "geodesic (m)",
                "start": "uniform in free space, velocity 0", "goal": "uniform in free space"}
    if _generator(task) == "pick-place-far":
        return {"n": ROPE_FAR_N, "generator": "pick-place-far", "walk_moves": list(ROPE_FAR_MOVES),
                "min_start_distance": ROPE_FAR_MIN_START, "oracle_cap": ROPE_FAR_ORACLE_CAP,
                "start": "env.reset(seed) (seeded random rope)",
                "goal": f"the first state from move {ROPE_FAR_MOVES[0]} to {ROPE_FAR_MOVES[1]} of a seeded random "
                        f"pick-and-place walk (sim.rope.random_pick_place) at least {ROPE_FAR_MIN_START} m from the "
                        f"start, kept when env.oracle_action reaches it within {ROPE_FAR_ORACLE_CAP} decisions",
                "budget": f"max({ROPE_FAR_BUDGET_FACTOR} x oracle moves, {ROPE_FAR_MIN_BUDGET})",
                "success": "mirror mean keypoint distance < env.success_threshold",
                "optimal": "min(oracle moves, walk moves)"}
    return {"n": ROPE_N, "goal_moves": list(ROPE_MOVES), "budget": f"{ROPE_BUDGET_FACTOR} x goal moves",
            "min_start_distance": f"{ROPE_MIN_START_FACTOR} x success_threshold",
            "success": "mirror mean keypoint distance < env.success_threshold", "optimal": "goal moves",
            "start": "env.reset(seed) (seeded random rope)", "goal": "start + m random pick-and-place moves"}


OGBENCH_JITTERS = 20  # jittered episodes per OGBench evaluation task (5 tasks → 100 episodes)


def _ogbench_episode(env, seed: int, i: int) -> Episode:
    """Episode i of a maze's set: OGBench task i // OGBENCH_JITTERS (of its five fixed start/goal cells),
    start and goal jittered as OGBench does (env.sample_task_episode); budget env.step_budget(geodesic)."""
    task_index, jitter = divmod(i, OGBENCH_JITTERS)
    for attempt in range(100):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i, attempt]))
        s, g = env.sample_task_episode(rng, task_index)
        geo = env.geodesic(s, g)
        if np.isfinite(geo) and geo > 0:
            break
    else:
        raise EpisodeError(f"{env.task_id} episode {i}: no connected jittered start/goal in 100 attempts")
    start = {"state": [float(s[0]), float(s[1]), 0.0, 0.0]}
    goal = [float(g[0]), float(g[1]), 0.0, 0.0]
    img = env.render_state(np.asarray(goal))
    return Episode(id=i, start=start, goal_state=goal, goal_spec={"state": goal}, optimal=float(geo),
                   budget=int(env.step_budget(geo)), goal_image_sha256=image_sha256(img),
                   start_distance=float(env.state_distance(np.asarray(start["state"]), np.asarray(goal))),
                   extra={"ogbench_task": task_index + 1, "jitter": jitter,
                          "ogbench_version": getattr(getattr(env, "maze", None), "version", None)})


MAZE_PRACTICE = {"n": POINTMASS_N, "tasks": "none: start and goal uniform in the maze's free space (the clean-up's "
                 f"practice episodes), geodesic >= {POINTMASS_MIN_GEODESIC} m", "jitter": None}


def _maze_practice_episode(env, seed: int, i: int) -> Episode:
    """A maze's clean-up practice episode: start and goal uniform in free space (as in the rooms), so that
    the clean-up never practises OGBench's evaluation routes; budget env.step_budget(geodesic)."""
    ep = _pointmass_episode(env, seed, i)
    ep.budget = int(env.step_budget(ep.optimal))
    return ep


# episode generator name (a task trait) -> (make(env, seed, i) -> Episode, default number of episodes)
GENERATORS = {"free-space": (_pointmass_episode, POINTMASS_N), "pick-place-moves": (_rope_episode, ROPE_N),
              "pick-place-far": (_rope_far_episode, ROPE_FAR_N),
              "ogbench-tasks": (_ogbench_episode, 5 * OGBENCH_JITTERS)}


def generate(task: str, n: int | None = None, env=None, progress: bool = False, kind: str = "test") -> EpisodeSet:
    """Draw the `kind` evaluation episodes of `task` (deterministic: same code → same set)."""
    import sim

    make, n_default = GENERATORS[_generator(task)]
    proto = protocol(task)
    if kind == "cleanup" and _generator(task) == "ogbench-tasks":
        # practice for the graph clean-up: anywhere in the maze, not OGBench's five evaluation routes
        make, n_default, proto = _maze_practice_episode, POINTMASS_N, {**proto, **MAZE_PRACTICE}
    own = env is None
    env = env or sim.make(task)
    seed = eval_seed(task, kind)
    n = n or n_default
    it = range(n)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"episodes {task}", dynamic_ncols=True)
    try:
        eps = [make(env, seed, i) for i in it]
    finally:
        if own:
            env.close()
    return EpisodeSet(task=task, version=EPISODES_VERSION, seed=seed, episodes=eps, protocol=proto, kind=kind)


def save(es: EpisodeSet, path: Path | None = None) -> Path:
    return atomic_write_json(path or episodes_path(es.task, es.version, kind=es.kind), es.to_dict(), indent=1)


def load(task: str, version: int = EPISODES_VERSION, path: Path | None = None, kind: str = "test") -> EpisodeSet:
    p = Path(path) if path else episodes_path(task, version, kind=kind)
    if not p.exists():
        raise EpisodeError(f"{p}: no evaluation episodes for {task!r} v{version} "
                           f"(write them with `python -m eval.episodes --task {task}`)")
    try:
        es = EpisodeSet.from_dict(json.loads(p.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise EpisodeError(f"{p}: malformed episode file ({e})") from None
    if es.task != task or es.version != version or es.kind != kind:
        raise EpisodeError(f"{p}: holds {es.task!r} {es.kind} v{es.version}, expected {task!r} {kind} v{version}")
    return es


def load_or_create(task: str, version: int = EPISODES_VERSION, progress: bool = True, kind: str = "test") -> EpisodeSet:
    """The committed episode file; generated and written once if it does not exist yet."""
    try:
        return load(task, version, kind=kind)
    except EpisodeError:
        if version != EPISODES_VERSION or episodes_path(task, version, kind=kind).exists():
            raise  # a malformed committed file is an error, never silently replaced
        es = generate(task, progress=progress, kind=kind)
        save(es)
        return es


def _close(a, b, tol=1e-9) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= tol * max(1.0, abs(float(a)))
    return a == b


def verify(es: EpisodeSet, n: int | None = None, images: bool = True, env=None) -> list[str]:
    """Regenerate the first n episodes (all by default) and compare; returns a list of differences
    (empty = identical). Goal-image hash differences are reported separately with 'image:'."""
    fresh = generate(es.task, n=n or len(es.episodes), env=env, kind=es.kind)
    problems = []
    for a, b in zip(es.episodes, fresh.episodes):
        for f in ("start", "goal_state", "goal_spec", "optimal", "budget", "start_distance"):
            if not _close(getattr(a, f), getattr(b, f)):
                problems.append(f"episode {a.id}: {f} differs")
        if images and a.goal_image_sha256 != b.goal_image_sha256:
            problems.append(f"image: episode {a.id}: goal image hash differs (renderer change?)")
    return problems


def check_goal_image(ep: Episode, img: np.ndarray, task: str) -> bool:
    ok = image_sha256(img) == ep.goal_image_sha256
    if not ok:
        warnings.warn(f"{task} episode {ep.id}: the goal image differs from the recorded one (renderer or "
                      f"simulator version change?); results may not compare with other machines", stacklevel=2)
    return ok


def main(argv=None) -> None:
    from dataclasses import dataclass as _dc

    import tyro

    @_dc
    class EpisodesConfig:
        """Write or verify the fixed evaluation episodes of a task."""

        task: str = "pointmass-open"
        """task id"""
        verify: bool = False
        """regenerate and compare with the stored file instead of writing"""
        n_verify: int | None = None
        """verify only the first n episodes (default: all)"""
        overwrite: bool = False
        """rewrite an existing file (only when the protocol version was bumped)"""
        kind: str = "test"
        """'test' (reported) or 'dev' (for choosing settings)"""

    cfg = tyro.cli(EpisodesConfig, args=argv)
    p = episodes_path(cfg.task, kind=cfg.kind)
    if cfg.verify:
        es = load(cfg.task, kind=cfg.kind)
        problems = verify(es, n=cfg.n_verify)
        for line in problems:
            print(line)
        print(f"{p}: {'identical' if not problems else f'{len(problems)} differences'} "
              f"(fingerprint {es.fingerprint()})")
        raise SystemExit(1 if any(not x.startswith("image:") for x in problems) else 0)
    if p.exists() and not cfg.overwrite:
        es = load(cfg.task, kind=cfg.kind)
        print(f"{p} exists ({len(es.episodes)} episodes, fingerprint {es.fingerprint()}); --verify checks it")
        return
    es = generate(cfg.task, progress=True, kind=cfg.kind)
    save(es, p)
    print(f"wrote {p}: {len(es.episodes)} episodes, fingerprint {es.fingerprint()}")


if __name__ == "__main__":
    main()
