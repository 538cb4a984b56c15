"""Train Plan2Vec end to end: local metric → graph → global metric φ by the planning game.

    python -m plan2vec.train --data DIR --out RUN --reward binary|gt|local_metric --variant hard|soft \
        --latent-dim 32 --seed 0 [--obs image|state] [--resume]

Stages (each skipped when its file is already in RUN): RUN/local_metric.pt (plan2vec.local_metric),
RUN/graph.npz (plan2vec.graph), then value iteration for φ, which writes RUN/global_metric.pt,
RUN/checkpoint.pt (optimizer, target network, step count, RNG states; `--resume` continues from it),
RUN/node_latents.npy (φ of every graph node), RUN/log.csv, RUN/summary.json and RUN/figures/.

Value iteration, one epoch: (1) refresh the node-latent cache z = φ_target(all nodes) — the games and
the Bellman targets read z, so no network call happens per game step; (2) play `game.n_games` games in
lockstep and store their transitions (+ hindsight); (3) `updates_per_epoch` gradient steps on the
Bellman residual, soft-updating φ_target after each; the buffer is cleared every `clear_every` epochs
(on-policy value iteration). See plan2vec/planning_game.py for the game and target conventions.

φ (plan2vec/global_metric.py) is by default an MLP head on the frozen local-metric encoder e(x); the
node features are graph.embeddings (checked against the local metric), so value iteration never runs a
CNN (`--net.trunk cnn` trains φ from pixels instead: far slower on CPUs). The learning curve and
summary.json score graph planning success on held-out pairs (plan2vec/evaluate.py).
"""
from __future__ import annotations

import os
from collect import atomic

# Threads that sleep instead of spinning at OpenMP barriers: on a shared 2-core machine spinning makes
# small torch ops 10-100x slower (measured: MLP embedding of 20k states 0.05 s passive, 5 s spinning).
# Only takes effect when torch is first imported after this line (the CLI).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import copy
import csv
import dataclasses
import json
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch.nn import functional as F

from plan2vec.global_metric import GlobalMetric, GlobalMetricConfig
from plan2vec.graph import GraphConfig
from plan2vec.local_metric import LocalMetricConfig
from plan2vec.nets import pick_device, seed_torch
from plan2vec.value_sweeps import GoalBank, goal_values, latent_values
from plan2vec.planning_game import (SLACK, GraphTables, PlanningGameConfig, ReplayBuffer, bellman_targets,
                                    default_gamma, edge_costs, graph_planning_success, graph_planning_success_slack,
                                    hop_range, play, sample_pairs, transitions_from_games)

CHECKPOINT_VERSION = 1
LOG_FIELDS = ["step", "epoch", "wall_s", "loss", "v_mean", "target_mean", "game_reached", "game_hops",
              "buffer", "eval_success", "eval_success_plain", "eval_mean_steps"]

@dataclass
class ValueIterationConfig:
    """Optimisation of φ on the Bellman residual of the planning game."""

    updates: int | None = None
    """total gradient steps (`--resume` continues the count up to this); default (None): the budget rule
    `budget_updates(nodes, hop range)` = 8000 × max(1, round(√(nodes / 90 000))) × max(1, hop range / 36), in
    whole 2000s: 8000 for every graph up to 200k nodes that spans at most the medium maze's 36 hops (the rooms,
    the medium maze; binary and local-metric costs converge in ~2000 on the rooms, metric (gt) costs need
    ~7000, the 90k-node medium maze levels off between 4000 and 8000), 14 000 for the large maze's 61-hop
    graph (8000 left φ's greedy walk far behind dijkstra there), 24 000 at 900k nodes
    (leaderboard/scale/vi_budget.md; docs/PLAN2VEC_FIGURES.md, "Value iteration at scale"). The graph has at
    most 100k nodes by default (--graph.max-nodes). config.json and summary.json record the rule, the hop
    range and the budget it gave"""
    updates_per_epoch: int = 10
    """gradient steps per epoch; the node-latent cache is refreshed and new games played every epoch
    (values propagate about one hop per refresh, so short epochs converge in fewer gradient steps)"""
    batch: int = 256
    """transitions per gradient step (2 × batch observations go through φ)"""
    lr: float = 1e-3
    """Adam learning rate"""
    tau: float = 0.05
    """soft update of the target network after every gradient step: θ̄ ← (1−τ)θ̄ + τθ"""
    clear_every: int = 2
    """clear the replay buffer every this many epochs (on-policy value iteration)"""
    buffer: int = 50_000
    """replay capacity in transitions (oldest overwritten)"""
    loss: Literal["mse", "huber", "relative"] = "mse"
    """residual loss: 'mse' = ‖V − y‖², 'huber' = smooth-L1 (β = 1 hop), 'relative' = ((V − y) / max(y, 1))²
    (every pair weighs the same whatever its distance: greedy planning needs the near values' order)"""
    eval_every: int = 20
    """epochs between graph-planning-success evaluations on the held-out pairs (the learning curve)"""
    eval_pairs: int = 500
    """held-out start/goal pairs (fixed seed plan2vec.evaluate.EVAL_SEED)"""
    eval_min_hops: int = 5
    """held-out pairs are at least this many graph hops apart"""
    checkpoint_every: int = 50
    """epochs between checkpoints (and one at the end)"""
    targets: Literal["games", "sweeps", "both"] = "games"
    """how the Bellman targets are formed: 'games' along the planning game's played paths (+ hindsight;
    Algorithms 2/3); 'sweeps' value iteration proper: every node's target for `sweep_goals` goals per epoch
    by min-plus sweeps over the whole graph (plan2vec/value_sweeps.py; hard variant)"""
    sweep_goals: int = 16
    """targets='sweeps': goals per epoch whose value rows over every node are computed"""
    sweeps: int = 0
    """targets='sweeps': min-plus sweeps per epoch from the node-latent cache (K-step look-ahead, bootstrapped
    beyond K hops with γ); 0 = sweep to the fixed point: the exact discounted cost-to-go, no bootstrap"""
    goal_bank: int = 128
    """targets='sweeps': the newest goals kept for sampling (memory: goal_bank × nodes × 4 bytes)"""


@dataclass
class TrainConfig:
    """Plan2Vec: local metric, graph and the global metric φ learned by value iteration on planned paths."""

    data: Path
    """data-set folder (written by collect/)"""
    out: Path
    """run folder (runs/<task>/<name>/); every stage whose file is already there is skipped"""
    reward: Literal["binary", "gt", "local_metric"] = "binary"
    """hop cost: 'binary' 1 per hop (0 at the goal), 'local_metric' the edge's f, 'gt' simulator state distance (a control)"""
    variant: Literal["hard", "soft"] = "hard"
    """'hard' Algorithm 2 (ε-greedy argmin); 'soft' Algorithm 3 (Boltzmann, temperature game.temperature)"""
    latent_dim: int = 32
    """d, the dimension of φ (32, chosen on the dev episodes: docs/PLAN2VEC_FIGURES.md, "Latent dimension";
    8 before)"""
    seed: int = 0
    """seeds torch, numpy and the games (the local metric has its own seed, --local-metric.seed)"""
    obs: Literal["image", "state"] = "image"
    """observations of every stage (also sets --local-metric.obs): 64x64 images (CNN) or ground-truth states (MLP)"""
    resume: bool = False
    """continue φ from RUN/checkpoint.pt (step count, optimizer, target network, RNG states)"""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'"""
    threads: int = 2
    """torch (and faiss) CPU threads of every stage of the graph run — local metric, graph, value iteration:
    it overrides --local-metric.threads and --graph.threads, so a run has one thread count (numerics depend
    on it; it is recorded in config.json and every result record)"""
    figures: bool = True
    """write RUN/figures/ (value maps, planned steps, learning curve)"""
    progress: bool = True
    """show progress bars"""
    local_metric: LocalMetricConfig = field(default_factory=LocalMetricConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    net: GlobalMetricConfig = field(default_factory=GlobalMetricConfig)
    game: PlanningGameConfig = field(default_factory=PlanningGameConfig)
    vi: ValueIterationConfig = field(default_factory=ValueIterationConfig)


# ---------------------------------------------------------------------------------------------
def _atomic_json(path: Path, obj) -> None:
    atomic.write_json(path, obj, default=_json_default)


def _json_default(o):
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o)}")


def _atomic_npy(path: Path, a: np.ndarray) -> None:
    with atomic.atomic_path(path) as tmp:
        np.save(tmp, a)


def _atomic_torch(path: Path, obj) -> None:
    atomic.torch_save(obj, path)


BUDGET_BASE_UPDATES, BUDGET_BASE_NODES = 8000, 90_000
BUDGET_BASE_HOPS = 36  # hop range (p99, plan2vec.planning_game.hop_range) of the 90k-node medium maze's graph
BUDGET_QUANTUM = 2000
BUDGET_RULE = "8000 × max(1, round(√(nodes / 90000))) × max(1, hop range / 36), in whole 2000s"


def budget_updates(n_nodes: int, hops: float | None = None) -> int:
    """The value-iteration budget rule: 8000 × max(1, round(√(n_nodes / 90 000))) × max(1, hops / 36)
    gradient steps, rounded to whole multiples of 2000.

    - 8000 is where graph planning success of the 90k-node medium maze has levelled off (about the same at
      4000, 6000 and 8000 updates: leaderboard/scale/vi_budget.md, from bench/vi_budget.py).
    - The square root follows the node count: with the same games per update, the (start, goal) pairs per
      node shrink as 1/N, while the hop range barely grows with density (mean held-out hops 20 at 90k, 22 at
      900k nodes), so the budget grows slower than N.
    - `hops` is the graph's hop range (`plan2vec.planning_game.hop_range`, p99 of breadth-first hops): values
      travel about one hop per node-latent refresh, so a graph whose far pairs are farther apart than the
      medium maze's (36 hops) needs proportionally more updates. The large maze's graph spans 61 hops; there
      8000 updates left φ's greedy walk at half the dijkstra success on the dev episodes
      (docs/PLAN2VEC_FIGURES.md, "The budget follows the hop range"). Every room (25-35 hops) and the
      medium maze keep 8000. `hops=None` (not measured) counts as the base."""
    base = BUDGET_BASE_UPDATES * max(1, round(float(np.sqrt(n_nodes / BUDGET_BASE_NODES))))
    factor = max(1.0, float(hops) / BUDGET_BASE_HOPS) if hops is not None else 1.0
    return int(BUDGET_QUANTUM * max(1, round(base * factor / BUDGET_QUANTUM)))


LAZY_CACHE_FROM = 200_000  # nodes: from here up the target latents are computed for the nodes an epoch reads


class LazyLatents:
    """φ_target of graph nodes, computed the first time an epoch reads them (rows of an (N, d) array).

    An epoch's games and Bellman targets read the neighbourhoods of a few thousand nodes — about a sixth
    of a 1M-node graph — so refreshing all N rows every epoch dominated value iteration there (85 % of
    its time, 5 steps/s at 1M nodes). `reset()` starts an epoch; indexing computes what is missing in one
    batch; np.asarray (the periodic evaluation) completes every row."""

    def __init__(self, fn, n: int, d: int):
        self.fn, self.shape, self.dtype = fn, (n, d), np.dtype(np.float32)
        self.z = np.empty((n, d), dtype=np.float32)
        self.have = np.zeros(n, dtype=bool)
        self.computed = 0  # rows computed since construction (a figure for the bench)

    def __len__(self) -> int:
        return self.shape[0]

    def reset(self) -> None:
        self.have[:] = False

    def _fill(self, ids: np.ndarray) -> None:
        miss = np.unique(ids[~self.have[ids]])
        if miss.size:
            self.z[miss] = self.fn(miss)
            self.have[miss] = True
            self.computed += int(miss.size)

    def __getitem__(self, idx):
        idx = np.asarray(idx)
        self._fill(idx.reshape(-1).astype(np.int64))
        return self.z[idx]

    def __array__(self, dtype=None, copy=None):
        self._fill(np.arange(self.shape[0]))
        return self.z if dtype is None else self.z.astype(dtype)


def _load_average() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None


# ---------------------------------------------------------------------------------------------
class ValueIteration:
    """φ, its target copy, the replay buffer and the game loop over one graph (Algorithms 2 and 3).

    node_obs: (N, ...) observations of the graph nodes (uint8 images or float states). trunk: the
    LocalMetric for GlobalMetricConfig.trunk == 'local_metric' (node_features: its embeddings of the
    nodes, e.g. graph.embeddings, to skip re-encoding). tables: GraphTables with the reward's normalised
    edge costs. train_nodes: the nodes games start and end at. eval_pairs: (starts, goals) or None."""

    def __init__(self, node_obs, tables: GraphTables, variant: str, latent_dim: int,
                 net_cfg: GlobalMetricConfig, game: PlanningGameConfig, vi: ValueIterationConfig, seed: int,
                 train_nodes: np.ndarray | None = None, eval_pairs=None, eval_tables: GraphTables | None = None,
                 device: str | torch.device = "auto", trunk=None, node_features: np.ndarray | None = None):
        if variant not in ("hard", "soft"):
            raise ValueError(f"variant must be 'hard' or 'soft', got {variant!r}")
        if game.gamma is None:
            raise ValueError("PlanningGameConfig.gamma is None: resolve it first (planning_game.default_gamma(reward))")
        self.tables, self.variant = tables, variant
        if vi.updates is None:  # the budget rule for this graph
            vi = dataclasses.replace(vi, updates=budget_updates(tables.n, hop_range(tables.cost_csr)["p99"]))
        self.game, self.vi = game, vi
        self.device = device if isinstance(device, torch.device) else pick_device(device)
        seed_torch(seed)
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 4242]))
        self.train_nodes = np.arange(tables.n) if train_nodes is None else np.asarray(train_nodes)
        if len(node_obs) != tables.n:
            raise ValueError(f"{len(node_obs)} node observations for a graph of {tables.n} nodes")
        mean = std = None
        if net_cfg.trunk == "local_metric":
            if trunk is None:
                raise ValueError("GlobalMetricConfig.trunk 'local_metric' needs the local metric (trunk=)")
            trunk = copy.deepcopy(trunk).to(self.device).eval()
            feats = node_features if node_features is not None else trunk.encode(node_obs)
            feats = np.asarray(feats, dtype=np.float32)
            mean, std = feats[self.train_nodes].mean(0), feats[self.train_nodes].std(0) + 1e-6
            self.node_inputs = (feats - mean) / std  # φ's head input for every node, computed once
        elif node_obs.ndim == 2:
            mean, std = node_obs[self.train_nodes].mean(0), node_obs[self.train_nodes].std(0) + 1e-6
            self.node_inputs = node_obs
        else:
            self.node_inputs = node_obs
        self.net = GlobalMetric(node_obs.shape[1:], latent_dim, net_cfg, mean, std, trunk).to(self.device)
        self.target = copy.deepcopy(self.net)
        self.target.requires_grad_(False)
        self.opt = torch.optim.Adam(self.net.head_parameters(), lr=vi.lr)
        self.buffer = ReplayBuffer(vi.buffer, tables.max_degree if variant == "soft" else None)
        self.bank = None
        if vi.targets in ("sweeps", "both"):
            if variant != "hard":
                raise ValueError("--vi.targets sweeps forms hard (min) targets; the soft variant plays games")
            self.bank = GoalBank(vi.goal_bank, tables.n, self.train_nodes)
        self.eval_pairs = eval_pairs
        self.eval_tables = eval_tables or tables
        self.step = 0
        self.epoch = 0
        self.wall = 0.0  # seconds spent in value iteration (summed over resumed sessions)
        self.cache: np.ndarray | None = None

    def node_latents(self, target: bool = False) -> np.ndarray:
        """φ (or φ_target) of every node, (N, d) float32."""
        return (self.target if target else self.net).embed_precomputed(self.node_inputs)

    # -- pieces ------------------------------------------------------------------------------
    def refresh_cache(self):
        """z = φ_target of every node (the games and the Bellman targets read this); from LAZY_CACHE_FROM
        nodes up, a LazyLatents that computes the rows this epoch reads."""
        n = len(self.node_inputs)
        if n < LAZY_CACHE_FROM:
            self.cache = self.node_latents(target=True)
        else:
            if not isinstance(self.cache, LazyLatents):
                self.cache = LazyLatents(lambda ids: self.target.embed_precomputed(self.node_inputs[ids]),
                                         n, self.net.latent_dim)
            self.cache.reset()
        return self.cache

    def play_round(self) -> dict:
        g = self.game
        s, goal = sample_pairs(self.rng, g.n_games, self.train_nodes, self.tables.labels)
        res = play(self.tables, self.cache, s, goal, g.horizon, self.variant, self.rng, g.epsilon, g.temperature)
        tr = transitions_from_games(self.tables, self.cache, res, self.variant, g.hindsight, self.rng, g.temperature)
        self.buffer.add(tr)
        return {"game_reached": float(res.reached.mean()), "game_hops": float(res.hops.mean()), "added": len(tr)}

    def update(self) -> dict:
        """One gradient step. targets 'games': a batch of game transitions (Bellman targets on the cache);
        'sweeps': a batch of (node, goal) pairs of the goal bank; 'both': half of each."""
        n_sweep = {"games": 0, "sweeps": self.vi.batch, "both": self.vi.batch // 2}[self.vi.targets]
        xs, gs, ys = [], [], []
        if n_sweep < self.vi.batch:
            b = self.buffer.sample(self.vi.batch - n_sweep, self.rng)
            xs.append(b.x), gs.append(b.g)
            ys.append(bellman_targets(b, self.tables, self.cache, self.game.gamma, self.variant, self.game.terminal))
        if n_sweep:
            x, g, y = self.bank.sample(n_sweep, self.rng)
            xs.append(x), gs.append(g), ys.append(y)
        x, g = np.concatenate(xs), np.concatenate(gs)
        y = torch.as_tensor(np.concatenate(ys).astype(np.float32), device=self.device)
        self.net.train()
        z = self.net(self.net.from_precomputed(self.node_inputs[np.concatenate([x, g])]))
        v = GlobalMetric.value(z[: len(x)], z[len(x):])
        return self._step(v, y)

    def sweep_round(self) -> dict:
        """Value iteration proper: the target rows of `sweep_goals` new goals over every node (bank)."""
        goals = self.rng.choice(self.train_nodes, size=min(self.vi.sweep_goals, len(self.train_nodes)), replace=False)
        init = None
        if self.vi.sweeps:
            self.cache = self.node_latents(target=True)
            init = latent_values(self.cache, goals)
        y = goal_values(self.tables.cost_csr, goals, self.vi.sweeps, init, self.game.gamma)
        self.bank.add(goals, y)
        fin = np.isfinite(y)
        return {"sweep_reachable": float(fin.mean()), "sweep_value_mean": float(y[fin].mean()) if fin.any() else float("nan")}

    def _step(self, v, y) -> dict:
        if self.vi.loss == "mse":
            loss = F.mse_loss(v, y)
        elif self.vi.loss == "huber":
            loss = F.smooth_l1_loss(v, y, beta=1.0)
        else:
            loss = (((v - y) / y.clamp(min=1.0)) ** 2).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():  # soft update of the target network; BatchNorm statistics are copied
            for pt, p in zip(self.target.head_parameters(), self.net.head_parameters()):
                pt.lerp_(p, self.vi.tau)
            for (name, bt), b_ in zip(self.target.named_buffers(), self.net.buffers()):
                if not name.startswith("trunk."):
                    bt.copy_(b_)
        self.step += 1
        return {"loss": float(loss.detach()), "v_mean": float(v.detach().mean()), "target_mean": float(y.mean())}

    def evaluate(self, latents: np.ndarray | None = None, horizon: int | None = None) -> dict:
        if self.eval_pairs is None:
            return {}
        z = self.cache if latents is None else latents
        s, g = self.eval_pairs[:2]
        h = horizon or self.game.horizon
        r = graph_planning_success(None, z, s, g, h, tables=self.eval_tables, avoid_revisits=True)
        plain = graph_planning_success(None, z, s, g, h, tables=self.eval_tables, avoid_revisits=False)
        return {"eval_success": r["success"], "eval_mean_steps": r["mean_steps"],
                "eval_success_plain": plain["success"], "eval_mean_steps_plain": plain["mean_steps"]}

    def run_epoch(self) -> dict:
        """One epoch: refresh the cache, (maybe) clear the buffer, play, evaluate, update."""
        t0 = time.time()
        if self.epoch % max(self.vi.clear_every, 1) == 0:
            self.buffer.clear()
        row = {"epoch": self.epoch}
        games = self.vi.targets in ("games", "both")
        if self.bank is not None:
            row.update(self.sweep_round())
        if games:
            self.refresh_cache()
            row.update(self.play_round())
        if self.vi.eval_every and self.epoch % self.vi.eval_every == 0:
            row.update(self.evaluate(None if games else self.node_latents(target=True)))
        stats = []
        for _ in range(min(self.vi.updates_per_epoch, self.vi.updates - self.step)):
            stats.append(self.update())
        for k in ("loss", "v_mean", "target_mean"):
            row[k] = float(np.mean([s[k] for s in stats])) if stats else float("nan")
        row["buffer"] = len(self.buffer)
        row["n_updates"] = len(stats)
        self.epoch += 1
        self.wall += time.time() - t0
        row["step"], row["wall_s"] = self.step, round(self.wall, 2)
        return row

    # -- checkpoint ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"version": CHECKPOINT_VERSION, "global_metric": self.net.blob(), "target": self.target.blob(),
                "optimizer": self.opt.state_dict(), "step": self.step, "epoch": self.epoch, "wall": self.wall,
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}

    def load_state_dict(self, ckpt: dict) -> None:
        if ckpt.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {ckpt.get('version')} is not {CHECKPOINT_VERSION}")
        self.net.load_state_dict(GlobalMetric.from_blob(ckpt["global_metric"]).state_dict())
        self.target.load_state_dict(GlobalMetric.from_blob(ckpt["target"]).state_dict())
        self.opt.load_state_dict(ckpt["optimizer"])
        self.step, self.epoch, self.wall = int(ckpt["step"]), int(ckpt["epoch"]), float(ckpt["wall"])
        self.rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])


# ---------------------------------------------------------------------------------------------
def _reward_tables(graph, ds, reward: str, max_degree: int):
    node_states = distance = None
    if reward == "gt":
        node_states = ds.states[graph.frames]
        distance = _state_distance(ds)
    cost, scale = edge_costs(graph.adj, reward, node_states, distance)
    return GraphTables(graph.adj, cost, max_degree), scale


def _state_distance(ds):
    import sim
    env = sim.make(ds.task)
    fn = env.state_distance
    return fn


def _observations(ds, obs: str, frames: np.ndarray) -> np.ndarray:
    if obs == "image":
        return np.asarray(ds.images[np.asarray(frames)])
    if obs == "state":
        return np.asarray(ds.states[np.asarray(frames)], dtype=np.float32)
    raise ValueError(f"obs must be 'image' or 'state', got {obs!r}")


class NodeObservations:
    """obs[frames[i]] of a data set as a lazily read, sliceable (N, ...) array (memory-mapped images)."""

    def __init__(self, ds, obs: str, frames: np.ndarray):
        self._src = ds.images if obs == "image" else ds.states
        self.frames = np.asarray(frames)
        self.shape = (len(self.frames),) + tuple(self._src.shape[1:])
        self.ndim = len(self.shape)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, idx):
        return np.asarray(self._src[self.frames[idx]])


def _trunk_features(lm, graph, node_obs, log, check: int = 64) -> np.ndarray:
    """The local-metric embeddings of the nodes: graph.embeddings when they are this local metric's
    (checked on a sample of nodes), else re-encoded."""
    emb = getattr(graph, "embeddings", None)
    if emb is not None and emb.shape == (len(node_obs), lm.cfg.embed_dim):
        idx = np.linspace(0, len(node_obs) - 1, min(check, len(node_obs))).astype(np.int64)
        fresh = lm.encode(node_obs[idx])
        if np.allclose(fresh, emb[idx], rtol=1e-3, atol=1e-3 * (1 + float(np.abs(emb).mean()))):
            return np.asarray(emb, dtype=np.float32)
        log("graph.npz embeddings differ from the local metric's: re-encoding the nodes")
    return lm.encode(node_obs)


def _stage_local_metric(cfg: TrainConfig, ds, log):
    from plan2vec.local_metric import LocalMetric, train_local_metric
    path = cfg.out / "local_metric.pt"
    if path.exists():
        log(f"local metric: {path} exists, reusing it")
        return LocalMetric.load(path, cfg.device), 0.0
    t0 = time.time()
    lm = train_local_metric(ds, cfg.local_metric, cfg.out, progress=cfg.progress)
    return lm, time.time() - t0


def _stage_graph(cfg: TrainConfig, ds, lm, log):
    from plan2vec.graph import Graph, build_graph
    path = cfg.out / "graph.npz"
    if path.exists():
        log(f"graph: {path} exists, reusing it")
        return Graph.load(path), 0.0
    t0 = time.time()
    graph = build_graph(ds, lm, cfg.graph, progress=cfg.progress)
    graph.save(path)
    return graph, time.time() - t0


def _graph_report(graph, ds) -> dict:
    try:
        from plan2vec.graph import graph_report
        return graph_report(graph, ds)
    except ImportError:  # pragma: no cover
        return {}


def _read_log(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _write_log(path: Path, rows: list[dict], old: list[dict]) -> None:
    """log.csv, rewritten atomically: the rows of earlier sessions (`old`, when resuming) + this one's."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in old + rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in LOG_FIELDS})
    os.replace(tmp, path)


class _TensorBoard:
    """TensorBoard scalars only when the tensorboard package is installed (never a dependency)."""

    def __init__(self, logdir: Path):
        self.w = None
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.w = SummaryWriter(str(logdir))
        except Exception:
            pass

    def add(self, row: dict) -> None:
        if self.w is not None:
            for k, v in row.items():
                if k not in ("step", "epoch") and isinstance(v, (int, float)) and np.isfinite(v):
                    self.w.add_scalar(k, v, row["step"])

    def close(self) -> None:
        if self.w is not None:
            self.w.close()


# the files of value iteration's stage (φ): what a run of other φ settings sets aside before φ is trained anew
PHI_FILES = ("global_metric.pt", "checkpoint.pt", "node_latents.npy", "log.csv", "summary.json", "figures",
             "tensorboard")
PHI_SETTINGS = ("reward", "variant", "latent_dim")  # TrainConfig fields only φ's stage reads


def phi_stale_reason(out: Path, cfg: TrainConfig) -> str | None:
    """Why the φ in run folder `out` is not the one `cfg` trains ('latent_dim 8, not 32'), or None when it
    is (or there is none). A run whose observations differ is another run altogether: an error names it."""
    p = Path(out) / "config.json"
    if not (Path(out) / "node_latents.npy").exists() or not p.exists():
        return None
    try:
        old = json.loads(p.read_text())["config"]
    except (ValueError, KeyError) as e:
        raise SystemExit(f"error: {p}: not a run's config.json ({e})") from e
    if old.get("obs", "image") != cfg.obs:
        raise SystemExit(f"error: {out} was trained on obs={old.get('obs')!r}, not {cfg.obs!r}: choose another --out")
    diff = [f"{k} {old.get(k)}, not {getattr(cfg, k)}" for k in PHI_SETTINGS if old.get(k) != getattr(cfg, k)]
    return "; ".join(diff) or None


def set_phi_aside(out: Path) -> Path:
    """Move φ's stage files of run `out` (and a copy of its config.json) into out/earlier/<settings>/ (a
    fresh name if taken), so φ trains anew on the run's local metric and graph; returns that folder."""
    import shutil
    out = Path(out)
    old = json.loads((out / "config.json").read_text())["config"]
    name = "-".join(f"{k}={old.get(k)}" for k in PHI_SETTINGS)
    dest, k = out / "earlier" / name, 1
    while dest.exists() or dest.with_name(dest.name + ".tmp").exists():  # a .tmp: a move cut off, kept as it is
        k += 1
        dest = out / "earlier" / f"{name}-{k}"
    tmp = dest.with_name(dest.name + ".tmp")
    tmp.mkdir(parents=True)
    shutil.copy2(out / "config.json", tmp / "config.json")
    for f in PHI_FILES:
        if (out / f).exists():
            os.replace(out / f, tmp / f)  # one file system: renames, nothing copied or lost
    os.replace(tmp, dest)
    return dest


def train(cfg: TrainConfig) -> dict:
    """Run (or resume) the whole pipeline into cfg.out; returns the summary dict."""
    from tqdm import tqdm

    from collect.dataset import open_dataset
    from collect.provenance import code_version, machine_info
    from plan2vec.evaluate import EVAL_SEED, heldout_pairs, validation_nodes

    t_start = time.time()
    load_start = _load_average()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
        cfg.local_metric.threads = cfg.graph.threads = cfg.threads  # one thread count for the whole run
    if hasattr(cfg.local_metric, "obs"):
        cfg.local_metric.obs = cfg.obs
    if cfg.game.gamma is None:  # resolved before config.json is written, so the run records the value used
        cfg.game.gamma = default_gamma(cfg.reward)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    if ckpt_path.exists() and not cfg.resume:
        raise SystemExit(f"error: {ckpt_path} exists; pass --resume to continue it or choose another --out")
    if cfg.resume and not ckpt_path.exists():
        raise SystemExit(f"error: --resume but {ckpt_path} does not exist")
    if cfg.graph.max_nodes is not None and cfg.graph.max_nodes < 0:  # checked before hours of training
        raise SystemExit(f"error: --graph.max-nodes must be >= 0 (0: no cap), got {cfg.graph.max_nodes}")
    log = (lambda m: tqdm.write(m)) if cfg.progress else (lambda m: None)
    ds = open_dataset(cfg.data)
    _atomic_json(out / "config.json", {"config": asdict(cfg), "data": str(cfg.data), "data_meta": ds.meta,
                                      "seeds": {"train": cfg.seed, "local_metric": getattr(cfg.local_metric, "seed", None),
                                                "eval": EVAL_SEED},
                                      "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
                                      "code_version": code_version(), "torch_threads": torch.get_num_threads(),
                                      "machine": machine_info()})
    lm, t_lm = _stage_local_metric(cfg, ds, log)
    graph, t_graph = _stage_graph(cfg, ds, lm, log)
    frames = np.asarray(graph.frames)

    # held-out pairs from validation episodes; games start and end at the other nodes
    val_nodes, how = validation_nodes(frames, ds.frames("val"), getattr(graph, "embeddings", None), lm,
                                      lambda f: _observations(ds, cfg.obs, f))
    tables, cost_scale = _reward_tables(graph, ds, cfg.reward, cfg.game.max_degree)
    capped = int(np.diff(graph.adj.indptr).max()) > tables.max_degree
    eval_tables = GraphTables(graph.adj) if capped else tables  # success is scored on the whole graph
    es, eg, ehops = heldout_pairs(graph.adj, val_nodes, cfg.vi.eval_pairs, EVAL_SEED, cfg.vi.eval_min_hops)
    train_nodes = np.setdiff1d(np.arange(len(frames)), val_nodes)  # held-out nodes are never starts or goals
    if cfg.net.trunk == "local_metric":
        node_obs = NodeObservations(ds, cfg.obs, frames)  # read only where the trunk features must be recomputed
        feats = _trunk_features(lm, graph, node_obs, log)
    else:
        node_obs, feats = _observations(ds, cfg.obs, frames), None  # in RAM: every update reads a batch

    hops = hop_range(graph.adj)
    budget = {"rule": BUDGET_RULE, "nodes": int(len(frames)), "hop_range": hops,
              "updates": budget_updates(len(frames), hops["p99"]), "given": cfg.vi.updates}
    if cfg.vi.updates is None:  # the rule; config.json records the value used
        cfg.vi.updates = budget["updates"]
        _atomic_json(out / "config.json", {**json.loads((out / "config.json").read_text()), "config": asdict(cfg),
                                          "budget": budget})
    vi = ValueIteration(node_obs, tables, cfg.variant, cfg.latent_dim, cfg.net, cfg.game, cfg.vi, cfg.seed,
                        train_nodes, (es, eg), eval_tables, cfg.device, trunk=lm, node_features=feats)
    if cfg.resume:
        vi.load_state_dict(torch.load(ckpt_path, map_location="cpu", weights_only=False))
        log(f"resumed at step {vi.step} (epoch {vi.epoch})")
    tb = _TensorBoard(out / "tensorboard")
    rows: list[dict] = []
    old_rows = _read_log(out / "log.csv") if cfg.resume else []
    bar = tqdm(total=cfg.vi.updates, initial=min(vi.step, cfg.vi.updates), desc=f"value iteration ({cfg.reward}, {cfg.variant})",
               disable=not cfg.progress, dynamic_ncols=True, unit="step")

    def save_checkpoint():
        _atomic_torch(ckpt_path, vi.state_dict())
        vi.net.save(out / "global_metric.pt")
        _write_log(out / "log.csv", rows, old_rows)

    while vi.step < cfg.vi.updates:
        before = vi.step
        row = vi.run_epoch()
        rows.append(row)
        tb.add(row)
        bar.update(vi.step - before)
        post = {"loss": f"{row['loss']:.3g}"}
        if "game_reached" in row:
            post["reached"] = f"{row['game_reached']:.2f}"
        if "eval_success" in row:
            post["eval"] = f"{row['eval_success']:.3f}"
        bar.set_postfix(post)
        if vi.epoch % max(cfg.vi.checkpoint_every, 1) == 0:
            save_checkpoint()
    bar.close()

    # final: φ of every node (the online network), the score, files of the contract
    t_final = time.time()
    node_latents = vi.node_latents()
    _atomic_npy(out / "node_latents.npy", node_latents)
    def score(latents) -> dict:
        out = {}
        for key, avoid in (("", True), ("_plain", False)):
            r = graph_planning_success(None, latents, es, eg, cfg.game.horizon, tables=eval_tables, avoid_revisits=avoid)
            ok = r["steps"] >= 0
            out[f"success{key}"] = r["success"]
            out[f"mean_steps{key}"] = r["mean_steps"]
            out[f"steps_over_optimal{key}"] = float((r["steps"][ok] / np.maximum(ehops[ok], 1)).mean()) if ok.any() else None
        out["success_slack"] = graph_planning_success_slack(latents, es, eg, ehops, eval_tables)["success"]
        return out

    final = score(node_latents)
    final_row = {"step": vi.step, "epoch": vi.epoch, "wall_s": round(vi.wall, 2), "eval_success": final["success"],
                 "eval_success_plain": final["success_plain"], "eval_mean_steps": final["mean_steps"]}
    rows.append(final_row)
    save_checkpoint()
    tb.add(final_row)
    tb.close()
    import sim
    try:
        pos_dims = sim.traits(ds.task).position_dims
    except sim.UnknownTaskError:  # an imported data set of a task this project does not simulate
        pos_dims = 0
    state_xy = ds.states[frames][:, :pos_dims] if pos_dims else ds.states[frames]

    summary = {
        "task": ds.task, "data": str(cfg.data), "n_frames": len(ds), "n_nodes": int(len(frames)),
        "reward": cfg.reward, "variant": cfg.variant, "obs": cfg.obs, "latent_dim": cfg.latent_dim, "seed": cfg.seed,
        "graph_planning_success": {
            **final, "n_pairs": int(len(es)), "horizon": cfg.game.horizon, "optimal_hops_mean": float(ehops.mean()),
            "pairs_from": how, "min_hops": cfg.vi.eval_min_hops, "eval_seed": EVAL_SEED,
            "definition": "greedy on V over graph neighbours from held-out start nodes; success = the goal or a "
                          "graph neighbour of it reached within `horizon` hops; 'success' skips visited nodes "
                          "while an unvisited neighbour exists, 'success_plain' is memoryless greedy; "
                          "'success_slack': as 'success', each pair within ceil(slack × its optimal hops)",
            "slack": SLACK,
            "latents": "node_latents.npy (online φ)"},
        "reference_state_latents": {**score(np.asarray(state_xy, np.float32)),
                                    "what": "the same greedy planner with ground-truth positions as latents "
                                            "(Euclidean heuristic): a yardstick for the graph, not a method"},
        "budget": budget, "steps": vi.step, "epochs": vi.epoch, "final_loss": rows[-2]["loss"] if len(rows) > 1 else None,
        "cost_scale": cost_scale, "cost_unit": {"binary": "hops", "gt": "state distance", "local_metric": "f"}[cfg.reward],
        "graph_report": _graph_report(graph, ds),
        "seconds": {"local_metric": round(t_lm, 1), "graph": round(t_graph, 1),
                    "value_iteration": round(vi.wall, 1), "final_embed": round(time.time() - t_final, 1)},
        "machine": {**machine_info(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "device": str(vi.device), "load_average_start": load_start, "load_average_end": _load_average(),
                    "platform": platform.platform()},
    }
    if cfg.figures:
        t_fig = time.time()
        try:
            from plan2vec.figures import write_figures
            write_figures(out, ds, graph, vi.net, node_latents, eval_tables, horizon=cfg.game.horizon)
        except NotImplementedError as e:  # a task that cannot render arbitrary states
            log(f"figures skipped: {e}")
        except Exception as e:  # a by-product: never lose a finished run's summary to a plotting error
            import traceback
            traceback.print_exc()
            log(f"figures FAILED ({type(e).__name__}: {e}); the run itself is complete")
            summary["figures_error"] = f"{type(e).__name__}: {e}"
        summary["seconds"]["figures"] = round(time.time() - t_fig, 1)
    summary["seconds"]["total_this_session"] = round(time.time() - t_start, 1)
    _atomic_json(out / "summary.json", summary)
    log(f"graph planning success {final['success']:.3f} (plain greedy {final['success_plain']:.3f}; "
        f"mean {final['mean_steps']:.1f} hops) -> {out}")
    return summary


def main(argv=None) -> dict:
    import tyro
    cfg = tyro.cli(TrainConfig, args=argv)
    return train(cfg)


if __name__ == "__main__":
    main()
