"""Scoring per BENCHMARK.md: success, SPL, steps, final distance, normalised improvement, and the
95% bootstrap confidence intervals the leaderboard reports.

An episode stops at its first success (success "at any step") or when the budget is spent.
- success: env `info["success"]` (point mass: ‖position − goal‖ < 0.04; rope: mirror mean keypoint
  distance < env.success_threshold) at any decision step, including the start.
- SPL (Anderson et al. 2018): S · ℓ / max(ℓ, p), ℓ = the episode's optimal length, p = the path
  actually travelled. Point mass: ℓ = geodesic start→goal, p = Σ ‖Δ position‖ over decision steps
  (both in metres). Rope: ℓ = the goal's number of moves, p = decision steps taken.
- steps: decision steps taken (to the first success, or the budget).
- final distance: env state distance at the end; improvement: (d_start − d_end) / d_start.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def path_increment(task: str, prev_state: np.ndarray, state: np.ndarray) -> float:
    """Path length of one decision step: point mass — position displacement (m); others — 1 step."""
    if task.startswith("pointmass-"):
        return float(np.linalg.norm(np.asarray(state)[:2] - np.asarray(prev_state)[:2]))
    return 1.0


@dataclass
class EpisodeTracker:
    """Accumulates one closed-loop episode; `record()` gives its scores."""

    task: str
    optimal: float
    budget: int
    start_state: np.ndarray
    start_distance: float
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
        self._prev = np.asarray(self.start_state, dtype=np.float64).copy()
        self.final_distance = self.min_distance = float(self.start_distance)

    def start(self, info: dict) -> None:
        self.success = bool(info["success"])

    def step(self, info: dict) -> None:
        s = np.asarray(info["state"], dtype=np.float64)
        self.steps += 1
        self.path_length += path_increment(self.task, self._prev, s)
        self._prev = s.copy()
        self.final_distance = float(info["distance"])
        self.min_distance = min(self.min_distance, self.final_distance)
        self.success = self.success or bool(info["success"])
        self.invalid = self.invalid or bool(info.get("invalid", False))

    @property
    def done(self) -> bool:
        return self.success or self.steps >= self.budget or self.invalid

    def record(self) -> dict:
        p = self.path_length
        spl = float(self.success) * self.optimal / max(self.optimal, p) if self.optimal > 0 else float(self.success)
        d0 = self.start_distance
        times = lambda v: {"mean": float(np.mean(v)) * 1e3 if v else float("nan"),
                           "median": float(np.median(v)) * 1e3 if v else float("nan"),
                           "max": float(np.max(v)) * 1e3 if v else float("nan")}
        return {"success": bool(self.success), "spl": float(spl), "steps": int(self.steps),
                "path_length": float(p), "optimal": float(self.optimal), "budget": int(self.budget),
                "start_distance": float(d0), "final_distance": float(self.final_distance),
                "min_distance": float(self.min_distance),
                "improvement": float((d0 - self.final_distance) / d0) if d0 > 0 else 0.0,
                "invalid": bool(self.invalid), "decisions": len(self.plan_s),
                "plan_ms": times(self.plan_s), "localise_ms": times(self.localise_s),
                "servo_ms": times(self.servo_s),
                "plan_ms_all": [round(t * 1e3, 4) for t in self.plan_s]}


# ---- summaries ------------------------------------------------------------------------------
METRICS = ("success", "spl", "steps_success", "final_distance", "improvement", "plan_ms", "localise_ms")


def episode_metric(rec: dict, metric: str) -> float:
    """One per-episode number; NaN where the metric does not apply (steps of a failed episode)."""
    if metric == "success":
        return float(rec["success"])
    if metric == "steps_success":
        return float(rec["steps"]) if rec["success"] else float("nan")
    if metric in ("plan_ms", "localise_ms"):
        return float(rec[metric]["mean"])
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
def bootstrap_ci(groups, n_boot: int = 2000, alpha: float = 0.05, seed: int = 0,
                 hierarchical: bool = True) -> tuple[float, float, float]:
    """Mean and percentile bootstrap (1 − alpha) interval of per-episode values grouped by seed.

    groups: a list of 1-D arrays, one per training seed (NaNs are dropped: e.g. steps of failures).
    hierarchical=True resamples seeds with replacement, then episodes within each drawn seed, so the
    interval carries both training-seed and episode variance; the statistic of one resample is the mean
    of the pooled drawn episodes. hierarchical=False pools all episodes and resamples them.
    Returns (point estimate = pooled mean, low, high); NaNs when there is no value.
    """
    groups = [np.asarray(g, dtype=np.float64) for g in groups]
    groups = [g[np.isfinite(g)] for g in groups]
    groups = [g for g in groups if g.size]
    if not groups:
        return float("nan"), float("nan"), float("nan")
    pooled = np.concatenate(groups)
    point = float(pooled.mean())
    rng = np.random.default_rng(seed)
    if not hierarchical or len(groups) == 1:
        idx = rng.integers(0, pooled.size, size=(n_boot, pooled.size))
        stats = pooled[idx].mean(1)
    else:
        sums = np.zeros(n_boot)
        counts = np.zeros(n_boot)
        picks = rng.integers(0, len(groups), size=(n_boot, len(groups)))
        for j in range(len(groups)):  # draw j of every resample
            for k, g in enumerate(groups):
                rows = np.flatnonzero(picks[:, j] == k)
                if rows.size:
                    e = rng.integers(0, g.size, size=(rows.size, g.size))
                    sums[rows] += g[e].sum(1)
                    counts[rows] += g.size
        stats = sums / counts
    lo, hi = np.quantile(stats, [alpha / 2, 1 - alpha / 2])
    return point, float(lo), float(hi)
