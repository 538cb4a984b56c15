"""One closed-loop episode and the stuck escape it runs with: `rollout_episode` (localise, plan, servo, re-plan
until the episode ends; docs/EVAL.md) and `StuckEscape` (ClosedLoopConfig.escape). Shared by the evaluation
(eval/evaluation.py) and the graph clean-up (eval/cleanup.py), which both import it."""
from __future__ import annotations

import numpy as np

from eval.planners import GOAL
from eval.scoring import EpisodeTracker, spl_optimal
from eval.servos import Waypoint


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
# one episode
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
