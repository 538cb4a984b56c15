"""The closed loop's configuration, `ClosedLoopConfig` (the CLI of eval/closed_loop.py; each field's docstring
is its --help). A module of its own so that what reads a config — the job list and the result identity
(eval/jobs.py), the evaluation (eval/evaluation.py), the graph clean-up — never imports the CLI."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from eval.inverse_model import InverseModelConfig
from eval.methods import DEFAULT_METHODS


@dataclass
class ClosedLoopConfig:
    """Closed-loop evaluation of methods (representation/planner, or a reference planner) × servos on a
    task's fixed evaluation episodes. With no arguments: the main job (pointmass-cmaze; collects and
    trains what is missing)."""

    task: str = "pointmass-cmaze"
    """task id; the main job's is the C-maze, whose wall a plan has to go round"""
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
    lrta: bool = False
    """greedy planners learn V as they go (LRTA*, Korf 1990): each decision raises V(current) to one hop
    (the median latent length of a graph edge) plus the smallest V among its neighbours, for the rest of
    the episode. A memoryless greedy walk oscillates in a local minimum of V until the budget ends; this
    one fills the minimum and walks out (on a finite graph it reaches a reachable goal). In the protocol
    (and a row's label) only when on"""
    avoid_revisits: bool = True
    """greedy planners step to the neighbour this episode has stood on or chained through least often, and
    among those to the one with the smallest V. While a node has an unvisited neighbour that is the rule of
    φ's graph-planning score (`plan2vec.planning_game.graph_planning_success`, whose headline number avoids
    revisits); in a dead end it backs out along the least-visited nodes instead of oscillating. A memoryless
    greedy walk (--no-avoid-revisits) returns into a local minimum of V at every decision; this one leaves
    it. Chosen with --revisit-release 2 on the dev episodes of the mazes, the C-maze and the rope's tiers
    (docs/EVAL.md, "Settings"). A greedy result's planner settings carry it only when on (a record without
    it is the memoryless walk: the earlier default, an ablation row)"""
    revisit_memory: Literal["chain", "stood", "entered"] = "chain"
    """with avoid_revisits, what counts as a visit: 'chain' — the node the agent stood on and every node
    its decision chained through (planned, whether or not the servo got there); 'stood' — only the node
    the agent was localised on at each decision, so a waypoint the servo missed stays as fresh as before;
    'entered' — as 'stood', but a node counts once per entry: decisions that find the agent still on the
    node it stood on at the last one (the servo did not move it off) add nothing. In a greedy result's
    planner settings only when avoid_revisits is on and this is not 'chain'"""
    revisit_release: float = 2.0
    """with avoid_revisits, the memory is set aside at a decision whose current node is within this many
    median graph-edge lengths of the goal in the representation's own distance (plain greedy on V there:
    near the goal the minimum of V is the goal, and an imprecise servo needs repeated tries at it); 0:
    never. In a greedy result's planner settings only when avoid_revisits is on and this is not 0"""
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
    servo_retries: int = 0
    """learned pick-and-place servo (the rope's heatmap model): a frame that repeats bit for bit after an
    action means the pick missed the rope (nothing moved); with retries the next decision picks at the pick
    map's next candidate (its most likely cell more than a cell, 1.6 cm, from every pick tried since the
    frame last changed: `eval.pick_place_model.pick_candidate`), the 1st, 2nd, ... up to this many, then
    the plain decode again; without them the same inputs give the same missed pick until the budget ends.
    Off by default: on the far rope tier's dev episodes it changed no outcome (docs/ROPE.md). In the
    protocol (and a row's label) only when on, and only on tasks whose servo has candidates
    (`sim.traits(task).inverse_model == 'heatmap'`)"""
    servo_tta: bool = False
    """learned pick-and-place servo (the rope's heatmap model): average its pick and place maps over the 8
    symmetries of the square before decoding (test-time augmentation, `eval.pick_place_model.PickPlaceModel.tta`;
    the model trains with those symmetries as augmentation). A dev knob against the far rope tier's misses
    just outside the success radius (docs/ROPE.md, "The learned servo near the goal"); off by default, in the
    protocol (and a row's label) only when on, and only on tasks whose servo has candidates"""
    overwrite: bool = False
    """re-evaluate even when a complete result file exists (otherwise it is reused)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch CPU threads for training what is missing (recorded: numerics depend on it)"""
    eval_threads: int = 1
    """torch CPU threads while evaluating (one image per call: more threads only spin)"""
    eval_batch: int = 16
    """episodes of a job stepped side by side (lockstep: one batched encoder, faiss and servo call per
    decision for all of them; 1: one episode after another). The records are the same either way, times
    apart: the batched calls are used only where they give each episode bitwise what a batch of one gives
    (checked on the data set's frames at the start of each evaluation; otherwise one call per episode), and
    planners that keep state across episodes (`random`) run one episode at a time"""
    eval_workers: int = 0
    """processes that evaluate the (method, servo) jobs side by side, each taking the next job not yet
    taken (the result files are the same as with one; 0: the available CPU cores, but one for a short
    evaluation — fewer than 400 episodes in all — or a data set over 200k frames, where each process's
    memory counts)"""
    progress: bool = True
    """progress bars"""
