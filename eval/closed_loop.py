"""Closed-loop evaluation: reach goal images with a planner over the data set's graph and a servo.

    python eval/closed_loop.py                     # the main job: small end-to-end benchmark on pointmass-open
    python eval/closed_loop.py --task pointmass-cmaze --data DIR --run RUN --seed 1
    python eval/closed_loop.py --methods oracle random --servos oracle --no-prepare --data DIR

Each decision step (docs/EVAL.md): localise the current image on the run's graph (local-metric encoder →
faiss → re-scored by f; the oracle localises by state), pick the next waypoint with the planner
(`eval.planners`), move toward it for one step with the servo (`eval.servos`), re-plan. Localisation,
planning and servo time are recorded per decision. Episodes are the fixed set of `eval/episodes/`.

Output, per method and servo:
    results/<task>/<method>--<servo>--<name>.jsonl          one record per episode
    results/<task>/<method>--<servo>--<name>.summary.json   means + the config of this evaluation
    results/<task>/gifs/<method>--<servo>--<name>--ep<k>.gif  the first `gifs` rollouts
With no arguments the missing pieces are made first: the data set (collect.core.collect), the run
(python -m plan2vec.train, python -m plan2vec.vae), the inverse model (eval.inverse_model); then the
table is printed.
"""
from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages, not eval/'s files
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from collect.provenance import machine_info
from eval.common import ROOT, atomic_write_json, code_version, read_jsonl, single_query_threads, write_jsonl
from eval.inverse_model import InverseModelConfig
from eval.methods import DEFAULT_METHODS, Method, MethodError, parse_method
from eval.planners import GOAL, make_planner
from eval.scoring import SCORING_VERSION, EpisodeTracker, bootstrap_ci, spl_optimal, summarise
from eval.servos import SERVOS, Waypoint, make_servo


@dataclass
class ClosedLoopConfig:
    """Closed-loop evaluation of methods (representation/planner, or a reference planner) × servos on a
    task's fixed evaluation episodes. With no arguments: the main job (pointmass-open; collects and
    trains what is missing)."""

    task: str = "pointmass-open"
    """task id"""
    data: Path | None = None
    """data-set folder (default: data/<task>-n<frames>-s<data-seed>, collected when missing); a --data that
    holds no data set is an error unless --collect-missing"""
    collect_missing: bool = False
    """collect into --data when it holds no complete data set (the default data folder always is)"""
    frames: int | None = None
    """frames of the default data set (default: the task's `grid_frames`: 20000, the rope 5000)"""
    data_seed: int | None = None
    """collection seed of the default data set (default: --seed, so each training seed has its own data)"""
    run: Path | None = None
    """graph run folder (default: runs/<task>/main-n<frames>-s<seed>, trained when missing): the local
    metric and the graph every method plans on, and plan2vec's φ"""
    seed: int = 0
    """training seed: the graph run (local metric, graph, planning game), every representation, the inverse
    model and the random planner"""
    name: str | None = None
    """label of this evaluation in result records (default: seed<seed>); result files are named by a
    hash of the record's identity, never by this"""
    methods: tuple[str, ...] = DEFAULT_METHODS
    """methods: '<representation>/<planner>' (planners greedy, interp) or a reference planner (dijkstra,
    oracle, random); representations: plan2vec, local-metric, vae, … or one given by --representation"""
    representation: tuple[str, ...] = ()
    """outside representations, 'path/to/file.py:Name' or 'package.module:Name'; each adds
    <name>/greedy and <name>/interp to --methods unless --methods names it already"""
    rep_args: tuple[str, ...] = ()
    """config of a representation, 'NAME=ARGS' (e.g. 'vae=--steps 500 --latent-dim 4'), parsed by tyro
    on the method's Config dataclass"""
    servos: tuple[Literal["learned", "oracle"], ...] = ("learned",)
    """servos to evaluate every method with"""
    references: tuple[str, ...] = ("oracle--oracle",)
    """extra method--servo pairs (the oracle/oracle reference checks scoring and episodes)"""
    episodes: int | None = None
    """evaluate only the first n episodes of the fixed set (default: all)"""
    episode_set: Literal["test", "dev"] = "test"
    """which fixed episode set: 'test' (reported) or 'dev' (for choosing settings)"""
    results: Path = Path("results")
    """results root: results/<task>/<method>--<servo>--<identity hash>.jsonl"""
    gifs: int = 3
    """GIFs of the first this many episodes per method and servo (0: none)"""
    gif_scale: int = 3
    """GIF upscaling factor"""
    prepare: bool = True
    """collect / train whatever is missing (data set, graph run, representations, inverse model)"""
    train_args: str = ""
    """graph-run settings, parsed onto plan2vec.train's TrainConfig (e.g. "--vi.updates 1000 --reward gt")"""
    inverse_model: Path | None = None
    """inverse model of the learned servo (default: RUN/inverse_model.pt, trained when missing)"""
    inverse: InverseModelConfig = field(default_factory=InverseModelConfig)
    """training settings of the inverse model (when it is missing)"""
    lookahead: int = 1
    """graph planners: chain at least this many hops per decision and aim the servo at the last"""
    min_separation: float = 0.9
    """chain hops until the waypoint is this far from the current node, in units of a typical one-step
    move (the median local metric f — ground truth: state distance — over consecutive-frame edges)"""
    max_hops: int = 8
    """most hops chained per decision"""
    escape: bool = True
    """stuck escape: when the image has not changed over `stuck_window` decisions, the waypoints chosen in
    that window are banned for the rest of the episode and the planner picks another way (a servo pinned at
    a wall corner — or a greedy planner on a ridge of V — otherwise repeats the same futile waypoints until
    the budget ends). Uses only images; applies to every method and servo alike"""
    stuck_window: int = 3
    """decisions over which an unchanged image means stuck"""
    stuck_change: float = 0.25
    """stuck: mean |Δ pixel| over the window below this fraction of the data set's median one-step change"""
    derive_escape_off: bool = True
    """escape off: an episode whose complete escape-on result (same method, servo, graph, episodes and
    settings) never detected a stuck window is taken from that result instead of simulated again — the
    escape acts only on a detection, so the rollout is the same (planners that keep state across episodes,
    `random`, are always simulated; so are episodes that record a GIF). The copied records name the result
    they came from (`derived_from`) and keep its timings and code version; False simulates every episode"""
    cleanup: bool = False
    """graph clean-up (sparse graphical memory's remedy for false edges): before its evaluation, each method
    plays the task's `cleanup` episodes (same generator, its own seed; never test or dev) on the run's graph
    with the stuck escape, and every graph edge on a waypoint chain it was stuck on in at least
    `cleanup_failures` of them is removed; it is then evaluated on that cleaned graph. Uses only images;
    every planner on the run's graph alike (the oracle's ground-truth graph is left as it is); rows say
    `cleanup`"""
    cleanup_failures: int = 2
    """clean-up: an edge goes when the agent was stuck on it in this many clean-up episodes"""
    cleanup_episodes: int | None = None
    """clean-up: the first n clean-up episodes only (default all)"""
    interp_step: float = 1.0
    """interp planner: waypoint spacing along the latent line, in median latent edge lengths"""
    dijkstra_weight: Literal["hops", "metric"] = "metric"
    """dijkstra edge cost: the local metric f of the edge (the graph's edge values), or 1 per hop"""
    localise_k: int = 16
    """localisation: faiss candidates re-scored by the local metric"""
    overwrite: bool = False
    """re-evaluate even when a complete result file exists (otherwise it is reused)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads for training what is missing (recorded: numerics depend on it)"""
    eval_threads: int = 1
    """torch CPU threads while evaluating (one image per call: more threads only spin)"""
    eval_workers: int = 0
    """processes that evaluate the (method, servo) jobs side by side, each taking the next job not yet
    taken (the result files are the same as with one; 0: the available CPU cores, but one for a short
    evaluation — fewer than 400 episodes in all — or a data set over 200k frames, where each process's
    memory counts)"""
    progress: bool = True
    """progress bars"""


# ---------------------------------------------------------------------------------------------
# methods, paths and preparation
def data_seed(cfg: ClosedLoopConfig) -> int:
    return cfg.seed if cfg.data_seed is None else cfg.data_seed


def task_frames(task: str, frames: int | None) -> int:
    """`frames`, or the task's default data-set size (`sim.traits(task).grid_frames`)."""
    if frames is not None:
        if frames <= 0:
            raise ValueError(f"--frames {frames}: expected a positive number of frames")
        return int(frames)
    import sim
    return sim.traits(task).grid_frames


def frames_of(cfg) -> int:
    return task_frames(cfg.task, cfg.frames)


def default_data(cfg: ClosedLoopConfig) -> Path:
    return Path(cfg.data) if cfg.data else ROOT / "data" / f"{cfg.task}-n{frames_of(cfg)}-s{data_seed(cfg)}"


def default_run(cfg: ClosedLoopConfig) -> Path:
    return Path(cfg.run) if cfg.run else ROOT / "runs" / cfg.task / f"main-n{frames_of(cfg)}-s{cfg.seed}"


def outside_names(cfg: ClosedLoopConfig) -> list[str]:
    from eval.representations import add_outside
    return [add_outside(ref) for ref in cfg.representation]


def jobs(cfg: ClosedLoopConfig) -> list[tuple[Method, str]]:
    """(method, servo) pairs of cfg; MethodError / SystemExit for names that do not parse."""
    names = list(cfg.methods)
    for rep in outside_names(cfg):
        if not any(n.startswith(rep + "/") for n in names):
            names += [f"{rep}/greedy", f"{rep}/interp"]
    methods = [parse_method(n) for n in names]
    out = [(m, s) for m in methods for s in cfg.servos]
    for r in cfg.references:
        m, _, s = r.partition("--")
        if s not in SERVOS:
            raise MethodError(f"reference {r!r} is not <method>--<servo> with servo in {', '.join(SERVOS)}")
        pm = parse_method(m)
        if (pm, s) not in out:
            out.append((pm, s))
    for s in cfg.servos:
        if s not in SERVOS:
            raise MethodError(f"unknown servo {s!r}; known: {', '.join(SERVOS)}")
    seen = set()
    return [j for j in out if not (j in seen or seen.add(j))]


def representations_of(cfg: ClosedLoopConfig) -> list[str]:
    """Representation names the jobs need, in order."""
    out = []
    for m, _ in jobs(cfg):
        if m.representation and m.representation not in out:
            out.append(m.representation)
    return out


def rep_configs(cfg: ClosedLoopConfig) -> dict:
    """name → Config object of every representation of the jobs (defaults unless --rep-args)."""
    from eval.representations import config_of, spec_for
    given = {}
    for item in cfg.rep_args:
        name, sep, args = item.partition("=")
        if not sep:
            raise MethodError(f"--rep-args {item!r}: expected NAME=ARGS")
        given[name.strip()] = args
    names = representations_of(cfg)
    for name in given:
        if name not in names:
            raise MethodError(f"--rep-args names {name!r}, which no method uses (methods use: {', '.join(names)})")
    out = {}
    for name in names:
        spec = spec_for(name)
        if spec.graph_run:
            if name in given:
                raise MethodError(f"--rep-args {name}: {name} is trained with the graph run; use --train-args")
            continue
        rc = config_of(name, given.get(name, ""))
        for f, v in (("threads", cfg.threads), ("device", cfg.device), ("progress", cfg.progress)):
            if hasattr(rc, f) and f"--{f}" not in given.get(name, ""):
                setattr(rc, f, v)  # how to run follows the closed loop unless --rep-args sets it
        out[name] = rc
    return out


def needs_run(cfg: ClosedLoopConfig) -> bool:
    return any(m.uses_run_graph for m, _ in jobs(cfg))


def needs_inverse(cfg: ClosedLoopConfig) -> bool:
    return any(s == "learned" for _, s in jobs(cfg))


def check_inputs(cfg: ClosedLoopConfig) -> None:
    """Bad names and paths are errors before anything is collected, trained or written."""
    check_escape(cfg.stuck_window, cfg.stuck_change)
    eval_workers(cfg, 1, 0, 0)  # a negative --eval-workers is an error before any training, not after
    if cfg.cleanup_failures < 1 or (cfg.cleanup_episodes is not None and cfg.cleanup_episodes < 1):
        raise SystemExit(f"error: --cleanup-failures must be >= 1 and --cleanup-episodes >= 1 (got "
                         f"{cfg.cleanup_failures}, {cfg.cleanup_episodes})")
    import sim
    sim.task_info(cfg.task)
    rep_configs(cfg)  # resolves every representation and its config
    data, run = default_data(cfg).resolve(), default_run(cfg).resolve()
    if run == data or data in run.parents:
        raise SystemExit(f"error: --run {run} is inside --data {data}: a data set and a run must be separate folders")
    if cfg.data is not None and not _complete_data(data) and not cfg.collect_missing:
        what = "does not exist" if not data.exists() else "holds no complete data set (no meta.json marked complete)"
        raise SystemExit(f"error: --data {data} {what}; collect one (python collect/pointmass.py --task {cfg.task} "
                         f"--out {data}) or pass --collect-missing to collect there")


def _complete_data(data: Path) -> bool:
    meta = Path(data) / "meta.json"
    try:
        return meta.exists() and bool(json.loads(meta.read_text()).get("complete"))
    except ValueError:
        return False


def train_config(cfg: ClosedLoopConfig, data: Path, run: Path):
    """plan2vec.train's TrainConfig of the graph run: --train-args parsed onto it (tyro), then the paths,
    the seed (the local metric's too) and the threads of this closed loop."""
    import shlex

    import tyro

    from plan2vec.train import TrainConfig
    args = shlex.split(cfg.train_args)
    try:
        tc = tyro.cli(TrainConfig, args=["--data", str(data), "--out", str(run)] + args)
    except SystemExit as e:
        raise SystemExit(f"error: --train-args {cfg.train_args!r} do not parse onto plan2vec.train's config") from e
    tc.seed = cfg.seed
    tc.local_metric.seed = cfg.seed if "--local-metric.seed" not in args else tc.local_metric.seed
    tc.device, tc.threads, tc.progress = cfg.device, cfg.threads, cfg.progress
    tc.resume = (Path(run) / "checkpoint.pt").exists()
    return tc


def prepare(cfg: ClosedLoopConfig) -> tuple[Path, Path | None, Path | None, dict]:
    """Make whatever is missing; returns (data, run or None, inverse model or None, seconds per stage)."""
    check_inputs(cfg)
    seconds = {}
    data = default_data(cfg)
    if not _complete_data(data):
        if not cfg.prepare:
            raise SystemExit(f"error: {data}: no complete data set (collect one, or drop --no-prepare)")
        from collect.core import CollectConfig, collect
        t = time.time()
        print(f"[main job] collecting {frames_of(cfg)} frames of {cfg.task} into {data} (seed {data_seed(cfg)})", flush=True)
        collect(CollectConfig(task=cfg.task, n=frames_of(cfg), out=data, seed=data_seed(cfg), workers=min(2, os.cpu_count() or 1)),
                out=data, progress=cfg.progress)
        seconds["collect"] = round(time.time() - t, 1)
    run = default_run(cfg) if (needs_run(cfg) or cfg.run or (needs_inverse(cfg) and not cfg.inverse_model)) else None
    if needs_run(cfg) and not (run / "node_latents.npy").exists():
        if not cfg.prepare:
            raise SystemExit(f"error: {run}: no trained run (train it, or drop --no-prepare)")
        from plan2vec.train import train
        t = time.time()
        print(f"[main job] training the graph run (local metric, graph, plan2vec) into {run}", flush=True)
        train(train_config(cfg, data, run))
        seconds["train"] = round(time.time() - t, 1)
    reps = rep_configs(cfg)
    if reps:
        from collect.dataset import open_dataset
        from eval.representations import ensure_trained
        ds = open_dataset(data)
        import torch
        torch.set_num_threads(cfg.threads)
        for name, rc in reps.items():
            _, secs = ensure_trained(name, ds, run, rc, cfg.seed, cfg.prepare)
            if secs is not None:
                seconds[f"rep:{name}"] = secs
    inv = None
    if needs_inverse(cfg):
        inv = Path(cfg.inverse_model) if cfg.inverse_model else run / "inverse_model.pt"
        stale = None
        if inv.exists() and not cfg.inverse_model and cfg.prepare:  # the run's own model, trained by an older default
            from eval.inverse_model import stale_reason
            stale = stale_reason(inv, cfg.inverse, cfg.task)
            if stale:
                print(f"[main job] {inv} was trained with {stale}: training it again", flush=True)
        if not inv.exists() or stale:
            if not cfg.prepare:
                raise SystemExit(f"error: {inv}: no inverse model (python -m eval.inverse_model --data DIR --out RUN)")
            from collect.dataset import open_dataset
            from eval.inverse_model import train_inverse_model
            t = time.time()
            print(f"[main job] training the inverse model into {inv}", flush=True)
            icfg = InverseModelConfig(**{**asdict(cfg.inverse), "seed": cfg.seed, "device": cfg.device,
                                         "threads": cfg.threads})
            train_inverse_model(open_dataset(data), icfg, inv, progress=cfg.progress)
            seconds["inverse_model"] = round(time.time() - t, 1)
    return data, run, inv, seconds


# ---------------------------------------------------------------------------------------------
# the stuck escape
def image_step_change(ds, n: int = 4000, seed: int = 0) -> float:
    """Median mean |Δ pixel| between consecutive frames of the data set's episodes (a typical one-step
    image change; the stuck threshold's unit)."""
    ep = ds.episode_id
    idx = np.flatnonzero(ep[:-1] == ep[1:])
    if len(idx) == 0:
        raise ValueError(f"{getattr(ds, 'root', 'data set')}: no consecutive frames to calibrate the stuck escape")
    idx = np.sort(np.random.default_rng(seed).choice(idx, size=min(n, len(idx)), replace=False))
    a = np.asarray(ds.images[idx], dtype=np.float32)
    b = np.asarray(ds.images[idx + 1], dtype=np.float32)
    return float(np.median(np.abs(b - a).reshape(len(idx), -1).mean(1)))


def check_escape(window: int, change: float) -> None:
    if window < 1 or change < 0:
        raise ValueError(f"stuck escape: --stuck-window must be >= 1 and --stuck-change >= 0 (got {window}, {change})")


class StuckEscape:
    """Bans the waypoints of a window in which the observation did not change (ClosedLoopConfig.escape).

    Per decision: `update(obs)` before planning, `targeted(node, chain)` after; `detections` counts the
    stuck windows, `planner.banned` holds the banned nodes, `failed_edges` the graph edges (i < j) of the
    waypoint chains of the stuck windows (what the graph clean-up counts; all reset per episode)."""

    def __init__(self, planner, step_change: float, window: int = 3, change: float = 0.25):
        check_escape(window, change)
        self.planner, self.window = planner, int(window)
        self.threshold = float(change) * float(step_change)
        self.reset()

    def reset(self) -> None:
        self.history, self.targets, self.chains, self.detections = [], [], [], 0
        self.failed_edges: set[tuple[int, int]] = set()
        self.planner.banned = set()

    def update(self, obs: np.ndarray) -> None:
        obs = np.asarray(obs, dtype=np.float32)
        self.history.append(obs)
        if len(self.history) > self.window + 1:
            self.history.pop(0)
        if len(self.history) == self.window + 1 and np.abs(obs - self.history[0]).mean() < self.threshold:
            self.detections += 1
            self.planner.banned.update(n for n in self.targets if n >= 0)
            graph = self.planner.graph
            for ch in self.chains:
                self.failed_edges.update((min(u, v), max(u, v)) for u, v in zip(ch[:-1], ch[1:])
                                         if u >= 0 and v >= 0 and u != v and graph.is_neighbour(u, v))
            self.history, self.targets, self.chains = [obs], [], []  # judge the next waypoints over a fresh window

    def targeted(self, node: int, chain=None) -> None:
        """The waypoint node chosen this decision (GOAL, < 0, is never banned) and its chain of nodes from
        the current one (`Planner.chain`)."""
        self.targets.append(int(node))
        self.chains.append([int(n) for n in (chain or ())])
        if len(self.targets) > self.window:
            self.targets.pop(0)
            self.chains.pop(0)


# ---------------------------------------------------------------------------------------------
# one method × servo over the episodes
def rollout_episode(env, ds, ep, planner, localiser, servo, models=None, representation=None, recorder=None,
                    goal_img=None, escape: StuckEscape | None = None) -> dict:
    """One closed-loop episode; returns its record (scores, times, waypoint count, stuck detections).

    models: RunModels whose observation kind turns images into network inputs (None for the oracle);
    representation: the LoadedRepresentation whose latent of the goal image the planner compares with."""
    import time as _t

    from eval.episodes import goal_image
    goal_img = goal_image(env, ep) if goal_img is None else goal_img
    goal_state = np.asarray(ep.goal_state, dtype=np.float64)
    obs, info = env.reset(options={"start": ep.start, "goal_state": ep.goal_state})
    tr = EpisodeTracker(task=env.task_id, optimal=ep.optimal, budget=ep.budget, start_state=info["state"],
                        start_distance=info["distance"], path_increment=env_path_increment(env),
                        spl_optimal=spl_optimal(env.task_id, ep.optimal, env.success_threshold))
    tr.start(info)
    # the goal: localised once, its planner feature computed once (both timed into the first decision)
    t0 = _t.perf_counter()
    goal_node = localiser.locate_goal(goal_img, goal_state)
    t1 = _t.perf_counter()
    gx = None
    if representation is not None:
        gx = representation.encode(models.observe(goal_img, {"state": goal_state}))[0]
    elif getattr(planner, "goal_from_state", None) is not None:  # the privileged yardstick
        gx = planner.goal_from_state(goal_state)
    planner.begin(goal_node, gx)
    t2 = _t.perf_counter()
    extra_loc, extra_plan = t1 - t0, t2 - t1
    graph = planner.graph
    n_goal_wp, prev_wp = 0, None
    changes = 0
    if escape is not None:
        escape.reset()
    while not tr.done:
        if escape is not None:
            escape.update(obs)
        a0 = _t.perf_counter()
        cur = localiser.locate(obs, info)
        a1 = _t.perf_counter()
        node = planner.next(cur)
        a2 = _t.perf_counter()
        if escape is not None:
            escape.targeted(node, planner.chain)
        if node == GOAL:
            wp = Waypoint(GOAL, -1, goal_img, goal_state, True)
            n_goal_wp += 1
        else:
            f = int(graph.frames[node])
            wp = Waypoint(node, f, np.array(ds.images[f]), np.asarray(ds.states[f], dtype=np.float64), False)
        changes += int(node != prev_wp)
        prev_wp = node
        action = servo.act(env, obs, info, wp)
        a3 = _t.perf_counter()
        tr.localise_s.append(a1 - a0 + extra_loc)
        tr.plan_s.append(a2 - a1 + extra_plan)
        tr.servo_s.append(a3 - a2)
        extra_loc = extra_plan = 0.0
        if recorder is not None:
            recorder.add(obs, info["state"], wp.image, wp.state,
                         text=f"t={tr.steps} d={info['distance']:.3f}" + (" GOAL" if wp.is_goal else "")
                         + (f" banned {len(planner.banned)}" if planner.banned else ""))
        obs, _, terminated, _, info = env.step(action)
        tr.step(info)
        if terminated:
            break
    if recorder is not None:
        recorder.add(obs, info["state"], None, None, text=f"t={tr.steps} {'success' if tr.success else 'failure'}")
    rec = tr.record()
    rec.update({"goal_node": int(goal_node), "goal_waypoints": n_goal_wp, "waypoint_changes": changes,
                "stuck_detections": escape.detections if escape is not None else 0,
                "stuck_edges": len(escape.failed_edges) if escape is not None else 0,
                "searches": int(getattr(planner, "searches", 0))})
    return rec


def env_path_increment(env):
    """SPL path length of one decision step, as the task's traits define it."""
    from eval.scoring import path_increment_for
    return path_increment_for(env.task_id)


# ---------------------------------------------------------------------------------------------
# result identity: what a result is, as a record (files are named by its hash)
AGENT_FIELDS = ("lookahead", "min_separation", "max_hops", "localise_k", "escape", "stuck_window", "stuck_change")
CLEANUP_FIELDS = ("cleanup", "cleanup_failures", "cleanup_episodes")  # in the protocol only when on


def agent_settings(cfg: ClosedLoopConfig) -> dict:
    """The agent settings a score depends on (the clean-up's only when it is on, so that the results
    without it keep their protocol hash)."""
    return {k: getattr(cfg, k) for k in AGENT_FIELDS + (CLEANUP_FIELDS if cfg.cleanup else ())}
PLANNER_FIELDS = {"interp": ("interp_step",), "dijkstra": ("dijkstra_weight",)}


def protocol(cfg: ClosedLoopConfig, env, es) -> dict:
    """Everything besides the method that changes a score: success threshold, step budgets (the episode
    set), scoring version, path cost, stuck-escape and waypoint settings, localisation."""
    import sim
    return {"task": cfg.task, "success_threshold": float(env.success_threshold), "scoring": SCORING_VERSION,
            "path_cost": sim.traits(cfg.task).path_cost, "episodes_fingerprint": es.fingerprint(),
            "budgets": sorted({int(e.budget) for e in es.episodes}),
            **agent_settings(cfg)}


def short_hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def agent_key(cfg: ClosedLoopConfig) -> str:
    """Short hash of the agent settings (kept in records for the tables; the protocol hash covers them)."""
    return short_hash(agent_settings(cfg))[:12]


def inverse_pair_range(path: Path) -> int | None:
    """k_max of the inverse model's training pairs, from the report beside it (None without one)."""
    from eval.inverse_model import read_report
    k = (read_report(path) or {}).get("k_max")
    return int(k) if isinstance(k, int) else None


def file_sha(path: Path) -> str:
    """Short content hash of a file (names the inverse model a learned-servo result was made with): its
    `content_digest`, without the training's wall time and data path it also records."""
    from plan2vec.representation import content_digest
    return content_digest(Path(path))[:12]


def identity(cfg: ClosedLoopConfig, method: Method, servo: str, env, es, models, representation,
             inverse_sha: str | None, data_fp: str | None) -> dict:
    """The identity of one result: task, method (representation + config hash + run files hash, planner +
    settings), servo (+ model hash), the graph, the data set, the episode set, the protocol hash and the
    seed. `result_key` (its hash) names the file; code commits are recorded beside it, not hashed (a
    commit that changes only docs must not re-run a grid; a change of protocol changes the hash)."""
    from eval.representations import identity_for_record
    proto = protocol(cfg, env, es)
    uses_gt = method.planner == "oracle" or models is None
    return {
        "task": cfg.task, "method": method.name,
        "representation": identity_for_record(representation) if representation is not None else None,
        "planner": {"name": method.planner, "settings": {k: getattr(cfg, k) for k in PLANNER_FIELDS.get(method.planner, ())}},
        "servo": {"name": servo, "model_sha": inverse_sha if servo == "learned" else None},
        "graph": {"kind": "ground-truth" if uses_gt else "local-metric",
                  "files_hash": None if uses_gt else getattr(models, "graph_hash", None)},
        "data_fingerprint": data_fp, "episodes": {"set": es_kind(es), "version": es.version,
                                                  "fingerprint": es.fingerprint()},
        "protocol_hash": short_hash(proto), "seed": cfg.seed,
    }


def es_kind(es) -> str:
    return getattr(es, "kind", "test")


def result_stem(ident: dict) -> str:
    slug = ident["method"].replace("/", "-")
    return f"{slug}--{ident['servo']['name']}--{short_hash(ident)}"


def evaluate_job(env, ds, es, method: Method, servo_name: str, cfg: ClosedLoopConfig, models=None,
                 oracle_graph=None, inverse_path: Path | None = None, out_dir: Path | None = None,
                 base: dict | None = None, step_change: float | None = None,
                 bar_position: int = 0, derive: tuple[str, list[dict]] | None = None,
                 goal_images: dict | None = None) -> tuple[list[dict], dict]:
    """Evaluate one method × servo on the episode set `es`; writes the JSONL + summary under out_dir.

    base: the identity and provenance fields every record carries; step_change: the data set's
    `image_step_change` (computed here when None); bar_position: the progress bar's row (one per
    evaluation process; a bar on a row other than 0 is cleared when done); derive: (result key, records) of
    the escape-on result whose undetected episodes this escape-off job copies (`derive_escape_off`);
    goal_images: episode id → goal image, filled and reused across the jobs of one episode set (the rope
    draws a goal by rebuilding the world and replaying its moves: drawn once, a seed's rope evaluations
    took 14.3 min instead of 28.9)."""
    from tqdm import tqdm

    from eval.episodes import check_goal_image, goal_image
    from eval.localise import LocalMetricLocaliser
    from eval.oracle_graph import StateLocaliser
    from eval.rollout_gif import RolloutRecorder

    episodes = es.episodes[: cfg.episodes] if cfg.episodes else es.episodes
    uses_gt = method.planner == "oracle" or models is None
    representation = models.reps[method.representation] if method.representation else None
    def build(models):
        return make_planner(method.planner, models=None if method.planner == "oracle" else models,
                            oracle_graph=oracle_graph, lookahead=cfg.lookahead, interp_step=cfg.interp_step,
                            dijkstra_weight=cfg.dijkstra_weight, seed=cfg.seed, min_separation=cfg.min_separation,
                            max_hops=cfg.max_hops, env=env, representation=representation, label=method.name)
    planner = build(models)
    localiser = StateLocaliser(oracle_graph) if uses_gt else LocalMetricLocaliser(models, cfg.localise_k)
    servo = make_servo(servo_name, inverse_path, cfg.device)
    base = dict(base or {})
    if cfg.cleanup and not uses_gt:  # practise on the clean-up episodes, drop the edges it got stuck on
        from eval.cleanup import clean_up
        step_change = image_step_change(ds) if step_change is None else step_change
        models, base["cleanup"] = clean_up(env, ds, models, planner, localiser, servo, representation, cfg,
                                           step_change, label=f"{method.name}/{servo_name}")
        planner = build(models)
        print(f"[closed loop] {method.name}/{servo_name} clean-up: {base['cleanup']}", flush=True)
    escape = None
    if cfg.escape:
        step_change = image_step_change(ds) if step_change is None else step_change
        escape = StuckEscape(planner, step_change, cfg.stuck_window, cfg.stuck_change)
    out_dir = Path(out_dir) if out_dir else Path(cfg.results) / es.task
    stem = result_stem(base["identity"]) if "identity" in base else f"{method.name.replace('/', '-')}--{servo_name}"
    base.update({"n_nodes": int(planner.graph.n_nodes), "graph": "ground-truth" if uses_gt else "local-metric"})
    records, n_derived = [], 0
    copyable = derivable_episodes(derive[1], planner) if derive is not None and escape is None else {}
    bar = tqdm(episodes, desc=f"{es.task} {method.name}/{servo_name}", disable=not cfg.progress, dynamic_ncols=True,
               position=bar_position, leave=bar_position == 0)
    for k, ep in enumerate(bar):
        src = copyable.get(ep.id) if k >= cfg.gifs else None
        if src is not None:  # the escape-on rollout never detected a stuck window: the same rollout
            records.append(derived_record(base, src, derive[0]))
            n_derived += 1
            continue
        gimg = goal_images.get(ep.id) if goal_images is not None else None
        if gimg is None:
            gimg = goal_image(env, ep)
            if goal_images is not None:
                goal_images[ep.id] = gimg
        match = check_goal_image(ep, gimg, es.task)
        rec_gif = RolloutRecorder(env, gimg, ep.goal_state, cfg.gif_scale, f"{method.name}/{servo_name} ep{ep.id}") \
            if k < cfg.gifs else None
        r = rollout_episode(env, ds, ep, planner, localiser, servo, models=models, representation=representation,
                            recorder=rec_gif, goal_img=gimg, escape=escape)
        if rec_gif is not None:
            rec_gif.save(out_dir / "gifs" / f"{stem}--ep{ep.id}.gif")
        records.append({**base, "episode": ep.id, "goal_image_match": match, **r})
        bar.set_postfix(success=f"{np.mean([x['success'] for x in records]):.2f}")
    summary = {**base, **summarise(records), "config": asdict(cfg), "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    if derive is not None:
        summary["derived"] = {"from": derive[0], "episodes": n_derived}
        print(f"[closed loop] {method.name}/{servo_name}: {n_derived} of {len(records)} episodes taken from the "
              f"escape-on result {derive[0]} (no stuck window detected there)", flush=True)
    write_jsonl(out_dir / f"{stem}.jsonl", records)
    atomic_write_json(out_dir / f"{stem}.summary.json", summary)
    return records, summary


def derivable_episodes(on_records: list[dict], planner) -> dict[int, dict]:
    """The escape-on records, by episode id, that an escape-off job may copy: those that detected no stuck
    window (the escape then never touched the planner: no ban, no new search), for a planner whose rollout
    depends on its episode alone (`Planner.episode_independent`; not `random`, whose generator runs on
    across episodes)."""
    if not planner.episode_independent:
        return {}
    return {int(r["episode"]): r for r in on_records if r.get("stuck_detections") == 0}


def derived_record(base: dict, src: dict, src_key: str) -> dict:
    """An escape-off record copied from the escape-on record `src`: this job's identity and provenance,
    the source's rollout fields, timings, code version and machine, and `derived_from` its result key."""
    rec = {**base, **{f: v for f, v in src.items() if f not in base}}
    for f in ("code", "code_version", "machine"):
        if f in src:
            rec[f] = src[f]
    rec["derived_from"] = src_key
    return rec


def _complete(path: Path, es, n: int, key: str) -> list[dict] | None:
    """The records of an existing result file when they are whole and carry the same result key."""
    if not path.exists():
        return None
    try:
        recs = read_jsonl(path)
    except (OSError, ValueError):  # unreadable or corrupt: evaluated again, written anew
        return None
    if len(recs) != n or any(r.get("result_key") != key for r in recs):
        return None
    if any(r.get("episodes_fingerprint") != es.fingerprint() for r in recs):
        return None
    return recs


def setting_diffs(agent: dict, planner_settings: dict | None = None) -> dict:
    """The closed-loop settings of a result that differ from the defaults (ClosedLoopConfig), besides the
    escape and the clean-up switch, which have their own labels ('escape-off', 'cleanup'): a setting
    variant of a method is an ablation row, never a second default row."""
    defaults = ClosedLoopConfig()
    diff = {k: v for k, v in (agent or {}).items()
            if k not in ("escape", "cleanup") and hasattr(defaults, k) and v != getattr(defaults, k)}
    diff.update({k: v for k, v in (planner_settings or {}).items() if hasattr(defaults, k) and v != getattr(defaults, k)})
    return diff


def settings_label(label: str, agent: dict, planner_settings: dict | None = None) -> str:
    """`label` (a variant label, 'default' for none) with the differing settings appended ('k=v')."""
    diff = setting_diffs(agent, planner_settings)
    if not diff:
        return label
    parts = [] if label == "default" else [label]
    return "-".join(parts + [f"{k}={v}" for k, v in sorted(diff.items())])


def variant_label(models, representation, escape: bool = True, cleanup: bool = False) -> str:
    """The row's ablation label: graph-run settings that differ from the defaults (reward, value iteration,
    latent dim, observations), then the representation's non-default config fields."""
    parts = []
    v = getattr(models, "variant", None) or {}
    if v.get("reward") not in (None, "binary"):
        parts.append(f"r{v['reward']}")
    if v.get("value_iteration") not in (None, "hard"):
        parts.append(str(v["value_iteration"]))
    if v.get("latent_dim") not in (None, 8):
        parts.append(f"d{v['latent_dim']}")
    if v.get("obs") not in (None, "image"):
        parts.append(f"obs{v['obs']}")
    if representation is not None:
        parts += [f"{k}={v}" for k, v in sorted((representation.identity.get("config_diff") or {}).items())]
    if not escape:
        parts.append("escape-off")  # the plain protocol
    if cleanup:
        parts.append("cleanup")  # evaluated on the graph after its clean-up (eval/cleanup.py)
    return "-".join(parts) or "default"


EVAL_COST_VERSION = 2  # bumped by a change that makes an evaluation cheaper or costlier without changing its
# records, so that bench/grid_time.py projects evaluations from the current cost (recorded in run_timings.json):
# 2 = escape-off episodes copied from their escape-on twin where the escape never fired, goal images drawn
# once per evaluation instead of once per job
PARALLEL_MIN_EPISODES = 400  # auto --eval-workers: below this many episodes in all, one process (each process
# loads the run itself, ~8 s of CPU measured, against ~0.25 s an episode)
PARALLEL_MAX_FRAMES = 200_000  # auto --eval-workers: above this many frames, one process (each holds its own models)


def eval_workers(cfg: ClosedLoopConfig, n_jobs: int, n_episodes: int, frames: int) -> int:
    """How many processes evaluate: --eval-workers, or for 0 the CPU cores (at most one per job), one for a
    short evaluation or a large data set."""
    if cfg.eval_workers < 0:
        raise ValueError(f"--eval-workers {cfg.eval_workers}: expected 0 (auto) or a number of processes")
    if cfg.eval_workers:
        return max(1, min(cfg.eval_workers, n_jobs))
    if n_jobs * n_episodes < PARALLEL_MIN_EPISODES or frames > PARALLEL_MAX_FRAMES:
        return 1
    return max(1, min(os.cpu_count() or 1, n_jobs))


def _eval_worker(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
                 taken, position: int) -> None:
    """One evaluation process: runs the jobs it takes first (`taken`: a shared flag per job)."""
    def take(k: int) -> bool:
        with taken.get_lock():
            if taken[k]:
                return False
            taken[k] = 1
            return True
    evaluate(cfg, data, run, inverse_path, _take=take, _bar_position=position)


def _evaluate_in_parallel(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
                          n_jobs: int, workers: int) -> set[int]:
    """Evaluate every job with `workers` spawned processes (each loads the data set and models itself);
    the caller then reads the complete result files. Returns the indices of the jobs those processes
    evaluated (the others were complete before). A failed process is an error naming it."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")  # no fork: torch, faiss and the renderer's GL context do not survive one
    taken = ctx.Array("b", n_jobs)
    procs = [ctx.Process(target=_eval_worker, args=(cfg, data, run, inverse_path, taken, w),
                         name=f"closed-loop evaluation {w + 1}/{workers}") for w in range(workers)]
    print(f"[closed loop] evaluating {n_jobs} jobs with {workers} processes", flush=True)
    for pr in procs:
        pr.start()
    try:
        for pr in procs:
            pr.join()
    finally:
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
    failed = [f"{pr.name} (exit {pr.exitcode})" for pr in procs if pr.exitcode != 0]
    if failed:
        raise SystemExit(f"error: {', '.join(failed)} failed (its message is above); complete result files are "
                         f"kept and the next run resumes from them")
    return {k for k in range(n_jobs) if taken[k]}


def evaluate(cfg: ClosedLoopConfig, data: Path, run: Path | None, inverse_path: Path | None,
             models=None, episode_set=None, _take=None, _bar_position: int = 0) -> list[dict]:
    """Every job of cfg on the fixed episodes (`episode_set` overrides the task's committed set, for
    tests); returns the summaries (reusing complete result files). With several --eval-workers (and no
    `models` or `episode_set` given) the jobs are first run by that many processes.
    `_take(k)`: in such a process, whether it takes job k (False: another one does); `_bar_position`:
    that process's progress-bar row."""
    import torch

    import sim
    from collect.dataset import open_dataset
    from eval import episodes as E
    from eval.models import load_run
    from eval.oracle_graph import ground_truth_graph
    from eval.representations import _data_fingerprint

    check_escape(cfg.stuck_window, cfg.stuck_change)
    torch.set_num_threads(cfg.eval_threads)
    single_query_threads()
    ds = open_dataset(data)
    if ds.task != cfg.task:
        raise SystemExit(f"error: {data} holds {ds.task!r}, not {cfg.task!r}")
    all_jobs = jobs(cfg)
    es = episode_set if episode_set is not None else E.load_or_create(cfg.task, kind=cfg.episode_set,
                                                                      progress=cfg.progress)
    n = min(cfg.episodes or len(es.episodes), len(es.episodes))
    fresh: set[int] = set()  # jobs this call's evaluation processes evaluated (their files are not "reused")
    if _take is None and models is None and episode_set is None:
        workers = eval_workers(cfg, len(all_jobs), n, len(ds))
        if workers > 1:
            fresh = _evaluate_in_parallel(cfg, data, run, inverse_path, len(all_jobs), workers)
            cfg = dataclasses.replace(cfg, overwrite=False)  # what they wrote is read back, not redone
    env = sim.make(cfg.task)
    reps = representations_of(cfg)
    if models is None and run is not None and (run / "graph.npz").exists():
        models = load_run(run, ds, cfg.device, reps=reps, rep_configs=rep_configs(cfg))
    if models is None and needs_run(cfg):
        raise SystemExit(f"error: methods {[m.name for m, _ in all_jobs if m.uses_run_graph]} need a run folder "
                         f"with graph.npz ({run})")
    missing = [r for r in reps if models is not None and r not in models.reps]
    if missing:
        raise SystemExit(f"error: representations {missing} are not loaded in the run")
    oracle_graph = None
    if any(m.planner == "oracle" for m, _ in all_jobs) or models is None:
        oracle_graph = ground_truth_graph(env, ds, models.graph.frames if models is not None else None)
    inverse_sha = file_sha(inverse_path) if inverse_path else None
    inverse_pairs = inverse_pair_range(inverse_path) if inverse_path else None
    data_fp = _data_fingerprint(ds)
    train_code = (getattr(models, "config", None) or {}).get("code_version") if models is not None else None
    summaries, step_change = [], None
    goal_images: dict[int, np.ndarray] = {}  # of `es`, drawn once for all its jobs
    out_dir = Path(cfg.results) / cfg.task
    job_cfg = cfg
    for k, (method, servo) in enumerate(all_jobs):
        cfg = job_cfg
        if cfg.cleanup and (method.planner == "oracle" or models is None):
            cfg = dataclasses.replace(cfg, cleanup=False)  # the ground-truth graph has nothing to clean
        rep = models.reps[method.representation] if method.representation else None
        ident = identity(cfg, method, servo, env, es, models, rep, inverse_sha, data_fp)
        key = short_hash(ident)
        base = {"identity": ident, "result_key": key, "task": cfg.task, "method": method.name,
                "representation": method.representation, "planner": method.planner, "servo": servo,
                "name": cfg.name or f"seed{cfg.seed}", "seed": cfg.seed, "ablation": settings_label(variant_label(models, rep, cfg.escape, cfg.cleanup), agent_settings(cfg),
                                            ident["planner"]["settings"]),
                "episodes_version": es.version, "episodes_fingerprint": es.fingerprint(), "episode_set": es_kind(es),
                "protocol": protocol(cfg, env, es), "protocol_hash": ident["protocol_hash"],
                "agent_key": agent_key(cfg), "agent": agent_settings(cfg),
                "code": {"train": (rep.identity.get("code_version") if rep is not None else None) or train_code,
                         "eval": code_version()},
                "code_version": code_version(),
                "seeds": {"data": ds.meta.get("seed"), "train": cfg.seed,
                          "local_metric": ((models.config or {}).get("seeds") or {}).get("local_metric")
                          if models is not None else None,
                          "representation": rep.identity.get("seed") if rep is not None else None},
                "threads": {"train": (rep.identity.get("torch_threads") if rep is not None else None)
                            or ((models.config or {}).get("torch_threads") if models is not None else None),
                            "eval": cfg.eval_threads},
                # the CPU and kernels of training and of this evaluation (numerics depend on them; not hashed)
                "machine": {"train": (rep.identity.get("machine") if rep is not None else None)
                            or ((models.config or {}).get("machine") if models is not None else None),
                            "eval": machine_info()},
                "train_seconds": rep.identity.get("train_seconds") if rep is not None else None,
                "data": str(data), "data_frames": len(ds), "run": str(run) if run else None,
                "variant": getattr(models, "variant", {}) if models is not None else {},
                "inverse_model": str(inverse_path) if inverse_path and servo == "learned" else None,
                "inverse_model_sha": inverse_sha if servo == "learned" else None,
                "servo_pairs_k_max": inverse_pairs if servo == "learned" else None}
        stem = result_stem(ident)
        recs = None if cfg.overwrite else _complete(out_dir / f"{stem}.jsonl", es, n, key)
        if recs is not None:
            if _take is None:
                if k not in fresh:
                    print(f"[closed loop] {out_dir / stem}.jsonl is complete; reusing it (--overwrite re-runs)")
                summaries.append({**recs[0], **summarise(recs), "records": recs})
            continue
        if _take is not None and not _take(k):
            continue  # another evaluation process has it
        if cfg.escape and step_change is None:
            step_change = image_step_change(ds)  # once for every job of this data set
        derive = None
        if not cfg.escape and not cfg.cleanup and cfg.derive_escape_off:
            on_ident = identity(dataclasses.replace(cfg, escape=True), method, servo, env, es, models, rep,
                                inverse_sha, data_fp)
            on_key = short_hash(on_ident)
            on_recs = _complete(out_dir / f"{result_stem(on_ident)}.jsonl", es, n, on_key)
            derive = (on_key, on_recs) if on_recs is not None else None
        recs, summary = evaluate_job(env, ds, es, method, servo, cfg, models, oracle_graph,
                                     inverse_path if servo == "learned" else None, out_dir, base, step_change,
                                     bar_position=_bar_position, derive=derive, goal_images=goal_images)
        summaries.append({**summary, "records": recs})
    env.close()
    return summaries


def table(summaries: list[dict]) -> str:
    """Markdown table with 95% bootstrap intervals over the episodes of these results."""
    from eval.scoring import episode_metric

    head = "| method | servo | success (95% CI) | SPL | steps (success) | final dist | plan ms/decision | localise ms |"
    rows = [head, "|" + "---|" * 8]
    for s in summaries:
        recs = s["records"]
        su = bootstrap_ci([[episode_metric(r, "success") for r in recs]])
        spl = bootstrap_ci([[episode_metric(r, "spl") for r in recs]])
        st = bootstrap_ci([[episode_metric(r, "steps_success") for r in recs]])
        fd = np.mean([r["final_distance"] for r in recs])
        allp = np.array([t for r in recs for t in r["plan_ms_all"]])
        loc = np.mean([r["localise_ms"]["mean"] for r in recs])
        rows.append(f"| {s['method']} | {s['servo']} | {su[0]:.2f} [{su[1]:.2f}, {su[2]:.2f}] | {spl[0]:.2f} | "
                    f"{st[0]:.1f} | {fd:.3f} | {np.median(allp):.3f} | {loc:.2f} |")
    return "\n".join(rows)


def main(argv=None) -> list[dict]:
    import tyro

    cfg = tyro.cli(ClosedLoopConfig, args=argv)
    check_inputs(cfg)  # before collecting or training anything
    t0 = time.time()
    import torch
    torch.set_num_threads(cfg.threads)
    data, run, inv, seconds = prepare(cfg)
    t_eval = time.time()
    summaries = evaluate(cfg, data, run, inv)
    seconds["evaluate"] = round(time.time() - t_eval, 1)
    seconds["total"] = round(time.time() - t0, 1)
    print()
    print(f"{cfg.task}: {len(summaries[0]['records']) if summaries else 0} fixed {cfg.episode_set} episodes, "
          f"data {data}, run {run}, code {code_version()}")
    print(table(summaries))
    print(f"\nwall time: {seconds} (s) on {os.cpu_count()} CPU cores")
    atomic_write_json(Path(cfg.results) / cfg.task / f"closed_loop--seed{cfg.seed}.timing.json",
                      {"seconds": seconds, "config": asdict(cfg), "cpu_count": os.cpu_count(),
                       "code_version": code_version()})
    return summaries


if __name__ == "__main__":
    from collect.dataset import DatasetError
    from eval.methods import MethodError as _ME  # noqa: F401  (a ValueError)
    try:
        main()
    except (ValueError, FileNotFoundError, DatasetError) as e:  # bad input: one line that names it
        raise SystemExit(f"error: {e}")
