"""Scoring per BENCHMARK.md: success, SPL, steps, final distance, normalised improvement, and the
95% bootstrap confidence intervals the leaderboard reports.

An episode stops at its first success (success "at any step") or when the budget is spent.
- success: env `info["success"]` (point mass: ‖position − goal‖ < 0.04; rope: mirror mean keypoint
  distance < env.success_threshold) at any decision step, including the start.
- SPL (Anderson et al. 2018): S · ℓ / max(ℓ, p), ℓ = the optimal length of reaching the success region,
  p = the path actually travelled. Tasks whose path cost is 'position' (point mass): ℓ = geodesic
  start→goal minus the success radius (the region is reached that much earlier), floored at a quarter
  radius; p = Σ ‖Δ position‖ over decision steps (both in metres). Tasks whose path cost is 'step' (rope):
  ℓ = the goal's number of moves, p = decision steps taken. The path cost is the task's trait
  (`sim.traits(task).path_cost`).
- steps: decision steps taken (to the first success, or the budget).
- final distance: env state distance at the end; improvement: (d_start − d_end) / d_start.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np


SCORING_VERSION = 2  # 2: SPL's optimal length is that of reaching the success region (1: the goal centre)
SPL_FLOOR = 0.25  # of the success radius: the shortest optimal length SPL divides by


def path_increment_for(task: str):
    """The task's path length of one decision step, (prev_state, state) -> float: 'position' — the
    displacement of state[:position_dims]; 'step' — 1 per decision."""
    import sim
    t = sim.traits(task)
    if t.path_cost == "position":
        d = int(t.position_dims)
        return lambda prev, cur: float(np.linalg.norm(np.asarray(cur)[:d] - np.asarray(prev)[:d]))
    if t.path_cost == "step":
        return lambda prev, cur: 1.0
    raise ValueError(f"task {task!r}: unknown path cost {t.path_cost!r} (its traits say how SPL counts a step)")


def spl_optimal(task: str, optimal: float, success_threshold: float) -> float:
    """Optimal length of reaching the success region (see the module docstring)."""
    import sim
    if sim.traits(task).path_cost == "position":
        return max(float(optimal) - float(success_threshold), SPL_FLOOR * float(success_threshold))
    return float(optimal)


@dataclass
class EpisodeTracker:
    """Accumulates one closed-loop episode; `record()` gives its scores."""

    task: str
    optimal: float
    budget: int
    start_state: np.ndarray
    start_distance: float
    path_increment: object = None
    """(prev_state, state) -> path length of a decision step (default: the task's, path_increment_for)"""
    spl_optimal: float | None = None
    """optimal length SPL compares with (default: spl_optimal of the task at its success threshold)"""
    success: bool = False
    steps: int = 0
    path_length: float = 0.0
    final_distance: float = float("nan")
    min_distance: float = float("nan")
    invalid: bool = False
    plan_s: list = field(default_factory=list)
    localise_s: list = field(default_factory=list)
    servo_s: list = field(default_factory=list)

    def __post_init__(self):
        if self.path_increment is None:
            self.path_increment = path_increment_for(self.task)
        if self.spl_optimal is None:
            env_cls_threshold = _success_threshold(self.task)
            self.spl_optimal = spl_optimal(self.task, self.optimal, env_cls_threshold)
        self._prev = np.asarray(self.start_state, dtype=np.float64).copy()
        self.final_distance = self.min_distance = float(self.start_distance)

    def start(self, info: dict) -> None:
        self.success = bool(info["success"])

    def step(self, info: dict) -> None:
        s = np.asarray(info["state"], dtype=np.float64)
        self.steps += 1
        self.path_length += self.path_increment(self._prev, s)
        self._prev = s.copy()
        self.final_distance = float(info["distance"])
        self.min_distance = min(self.min_distance, self.final_distance)
        self.success = self.success or bool(info["success"])
        self.invalid = self.invalid or bool(info.get("invalid", False))

    @property
    def done(self) -> bool:
        return self.success or self.steps >= self.budget or self.invalid

    def record(self) -> dict:
        p, ell = self.path_length, self.spl_optimal
        spl = float(self.success) * ell / max(ell, p) if ell > 0 else float(self.success)
        d0 = self.start_distance
        times = lambda v: {"mean": float(np.mean(v)) * 1e3 if v else float("nan"),
                           "median": float(np.median(v)) * 1e3 if v else float("nan"),
                           "max": float(np.max(v)) * 1e3 if v else float("nan")}
        return {"success": bool(self.success), "spl": float(spl), "steps": int(self.steps),
                "path_length": float(p), "optimal": float(self.optimal), "spl_optimal": float(ell),
                "budget": int(self.budget), "plan_ms_episode": float(np.sum(self.plan_s)) * 1e3,
                "start_distance": float(d0), "final_distance": float(self.final_distance),
                "min_distance": float(self.min_distance),
                "improvement": float((d0 - self.final_distance) / d0) if d0 > 0 else 0.0,
                "invalid": bool(self.invalid), "decisions": len(self.plan_s),
                "plan_ms": times(self.plan_s), "localise_ms": times(self.localise_s),
                "servo_ms": times(self.servo_s),
                "plan_ms_all": [round(t * 1e3, 4) for t in self.plan_s]}


_THRESHOLDS: dict[str, float] = {}


def _success_threshold(task: str) -> float:
    """The task's success threshold (built once per task id and remembered)."""
    if task not in _THRESHOLDS:
        import sim
        env = sim.make(task)
        _THRESHOLDS[task] = float(env.success_threshold)
        env.close()
    return _THRESHOLDS[task]


# ---- summaries ------------------------------------------------------------------------------
METRICS = ("success", "spl", "steps_success", "final_distance", "improvement", "plan_ms", "plan_ms_episode",
           "localise_ms")


def episode_metric(rec: dict, metric: str) -> float:
    """One per-episode number; NaN where the metric does not apply (steps of a failed episode)."""
    if metric == "success":
        return float(rec["success"])
    if metric == "steps_success":
        return float(rec["steps"]) if rec["success"] else float("nan")
    if metric in ("plan_ms", "localise_ms"):
        return float(rec[metric]["mean"])
    if metric == "plan_ms_episode" and metric not in rec:
        return float(np.sum(rec.get("plan_ms_all", [])))
    return float(rec[metric])


def summarise(records: list[dict]) -> dict:
    """Plain means over episodes (no intervals): the per-run summary written beside the JSONL."""
    out = {"episodes": len(records)}
    for m in METRICS:
        v = np.array([episode_metric(r, m) for r in records], dtype=np.float64)
        v = v[np.isfinite(v)]
        out[m] = float(v.mean()) if v.size else float("nan")
    allp = np.array([t for r in records for t in r.get("plan_ms_all", [])])
    out["plan_ms_per_decision_median"] = float(np.median(allp)) if allp.size else float("nan")
    out["plan_ms_per_decision_mean"] = float(allp.mean()) if allp.size else float("nan")
    return out


# ---- bootstrap ------------------------------------------------------------------------------
def _counts(draws: np.ndarray, k: int) -> np.ndarray:
    """(replicates, k) float counts of each value 0..k-1 in each row of `draws`: one bincount over the rows
    offset by k each (the same integers a bincount per row gives)."""
    b = draws.shape[0]
    flat = (draws + k * np.arange(b)[:, None]).ravel()
    return np.bincount(flat, minlength=b * k).reshape(b, k).astype(np.float64)


@functools.lru_cache(maxsize=32)
def _replicate_counts(S: int, E: int, n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The hierarchical bootstrap's draws, (n_boot, S) seed counts and (n_boot, E) episode counts, from a
    generator seeded with `seed`: the same for every metric and row of that shape, so drawn once (read-only)."""
    rng = np.random.default_rng(seed)
    cs = _counts(rng.integers(0, S, size=(n_boot, S)), S) if S > 1 else np.ones((n_boot, 1))
    we = _counts(rng.integers(0, E, size=(n_boot, E)), E)
    cs.flags.writeable = we.flags.writeable = False
    return cs, we


def bootstrap_ci(groups, n_boot: int = 2000, alpha: float = 0.05, seed: int = 0,
                 hierarchical: bool = True) -> tuple[float, float, float]:
    """Mean and percentile bootstrap (1 − alpha) interval of per-episode values grouped by seed.

    groups: one entry per seed, each a {episode id: value} dict or a 1-D array (index = episode id).
    Every seed plays the same episodes, so hierarchical=True resamples seeds with replacement and then
    episode ids *jointly*: one draw of episode ids per replicate, shared by all drawn seeds (resampling
    episodes independently within each seed would treat the same episode in three seeds as three
    independent episodes and shrink the interval by about √seeds). NaNs (e.g. steps of failures) are
    left out of a replicate's mean. The statistic of a replicate is the mean over the drawn (seed, episode)
    cells. hierarchical=False pools every value and resamples them independently.
    Returns (point estimate = mean over every finite cell, low, high); NaNs when there is no value.
    """
    dicts = [g if isinstance(g, dict) else dict(enumerate(np.asarray(g, dtype=np.float64).tolist())) for g in groups]
    dicts = [d for d in dicts if any(np.isfinite(v) for v in d.values())]
    if not dicts:
        return float("nan"), float("nan"), float("nan")
    ids = sorted(set().union(*[d.keys() for d in dicts]))
    V = np.array([[d.get(i, np.nan) for i in ids] for d in dicts], dtype=np.float64)  # (seeds, episodes)
    M = np.isfinite(V)
    V0 = np.where(M, V, 0.0)
    point = float(V0.sum() / M.sum())
    S, E = V.shape
    if not hierarchical:
        pooled = V[M]
        idx = np.random.default_rng(seed).integers(0, pooled.size, size=(n_boot, pooled.size))
        stats = pooled[idx].mean(1)
    else:
        # counts of each seed and each episode id in every replicate; stat = Σ c_s w_e v_se / Σ c_s w_e m_se
        cs, we = _replicate_counts(S, E, n_boot, seed)
        num = np.einsum("bs,se,be->b", cs, V0, we)
        den = np.einsum("bs,se,be->b", cs, M.astype(np.float64), we)
        ok = den > 0
        stats = num[ok] / den[ok]
        if not stats.size:
            return point, float("nan"), float("nan")
    lo, hi = np.quantile(stats, [alpha / 2, 1 - alpha / 2])
    return point, float(lo), float(hi)
