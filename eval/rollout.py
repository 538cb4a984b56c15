"""Closed-loop episodes and the stuck escape they run with: `rollout_episode` (localise, plan, servo, re-plan
until the episode ends; docs/EVAL.md), `rollout_lockstep` (several episodes side by side, one batched
localisation and servo call per decision) and `StuckEscape` (ClosedLoopConfig.escape). Shared by the evaluation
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
# episodes: one at a time, or several in lockstep
class _Episode:
    """One episode in flight: what `rollout_episode` keeps between decisions. `start` resets the env and
    localises the goal (batches of one, as ever); each decision is `escape_update`, localisation (the caller,
    for every live episode at once), `plan`, the servo (the caller again) and `advance`."""

    def __init__(self, env, ds, ep, planner, localiser, models=None, representation=None, recorder=None,
                 goal_img=None, escape: StuckEscape | None = None):
        import time as _t

        from eval.episodes import goal_image
        self.env, self.ds, self.ep, self.planner, self.recorder, self.escape = env, ds, ep, planner, recorder, escape
        self.goal_img = goal_image(env, ep) if goal_img is None else goal_img
        self.goal_state = np.asarray(ep.goal_state, dtype=np.float64)
        self.obs, self.info = env.reset(options={"start": ep.start, "goal_state": ep.goal_state})
        info = self.info
        self.tr = EpisodeTracker(task=env.task_id, optimal=ep.optimal, budget=ep.budget, start_state=info["state"],
                                 start_distance=info["distance"], path_increment=env_path_increment(env),
                                 spl_optimal=spl_optimal(env.task_id, ep.optimal, env.success_threshold))
        self.tr.start(info)
        # the goal: localised once, its planner feature computed once (both timed into the first decision)
        t0 = _t.perf_counter()
        self.goal_node = localiser.locate_goal(self.goal_img, self.goal_state)
        t1 = _t.perf_counter()
        gx = None
        if representation is not None:
            gx = representation.encode(models.observe(self.goal_img, {"state": self.goal_state}))[0]
        elif getattr(planner, "goal_from_state", None) is not None:  # the privileged yardstick
            gx = planner.goal_from_state(self.goal_state)
        planner.begin(self.goal_node, gx)
        t2 = _t.perf_counter()
        self.extra_loc, self.extra_plan = t1 - t0, t2 - t1
        self.n_goal_wp, self.prev_wp, self.changes = 0, None, 0
        self.repeats, self.repeated = 0, 0  # frames in a row that repeated the one before; all such frames
        self.done = False
        self.wp = None
        if escape is not None:
            escape.reset()

    def escape_update(self) -> None:
        if self.escape is not None:
            self.escape.update(self.obs)

    def plan(self, cur: int) -> float:
        """The waypoint from the localised node `cur`; returns the seconds it took."""
        import time as _t
        a1 = _t.perf_counter()
        node = self.planner.next(cur)
        a2 = _t.perf_counter()
        if self.escape is not None:
            self.escape.targeted(node, self.planner.chain)
        if node == GOAL:
            self.wp = Waypoint(GOAL, -1, self.goal_img, self.goal_state, True)
            self.n_goal_wp += 1
        else:
            f = int(self.planner.graph.frames[node])
            self.wp = Waypoint(node, f, np.array(self.ds.images[f]), np.asarray(self.ds.states[f], dtype=np.float64),
                               False)
        self.changes += int(node != self.prev_wp)
        self.prev_wp = node
        return a2 - a1

    def advance(self, action, localise_s: float, plan_s: float, servo_s: float) -> None:
        """Record the decision's times, then step the env with `action`; sets `done`."""
        tr, wp = self.tr, self.wp
        tr.localise_s.append(localise_s + self.extra_loc)
        tr.plan_s.append(plan_s + self.extra_plan)
        tr.servo_s.append(servo_s)
        self.extra_loc = self.extra_plan = 0.0
        if self.recorder is not None:
            self.recorder.add(self.obs, self.info["state"], wp.image, wp.state,
                              text=f"t={tr.steps} d={self.info['distance']:.3f}" + (" GOAL" if wp.is_goal else "")
                              + (f" banned {len(self.planner.banned)}" if self.planner.banned else ""))
        before = self.obs
        self.obs, _, terminated, _, self.info = self.env.step(action)
        same = np.array_equal(self.obs, before)  # bit for bit: the action moved nothing (a missed pick)
        self.repeats = self.repeats + 1 if same else 0
        self.repeated += int(same)
        tr.step(self.info)
        self.done = bool(terminated or tr.done)

    def record(self) -> dict:
        tr, escape = self.tr, self.escape
        if self.recorder is not None:
            self.recorder.add(self.obs, self.info["state"], None, None,
                              text=f"t={tr.steps} {'success' if tr.success else 'failure'}")
        rec = tr.record()
        rec.update({"goal_node": int(self.goal_node), "goal_waypoints": self.n_goal_wp,
                    "waypoint_changes": self.changes, "repeated_frames": self.repeated,
                    "stuck_detections": escape.detections if escape is not None else 0,
                    "stuck_edges": len(escape.failed_edges) if escape is not None else 0,
                    "searches": int(getattr(self.planner, "searches", 0))})
        return rec


def rollout_lockstep(slots, ds, queue, localiser, servo, models=None, representation=None, on_done=None) -> list[dict]:
    """Episodes stepped side by side: each decision localises every live episode with one
    `localiser.locate_many` call and moves them with one `servo.act_many` call (docs/EVAL.md, "Lockstep").

    slots: [(env, planner, escape | None)], one per episode in flight (their planners and escapes are the
    episode's own: `begin` and `reset` clear them per episode); queue: [(ep, goal_img | None, recorder | None)],
    started in order as slots free up; on_done(i, record) is called as queue entry i ends. Returns the
    records in queue order. The localiser and servo must give each episode what a batch of one would
    (`eval.lockstep.batch_invariant` checks the networks): the records are then those of `rollout_episode`
    one after another, times apart (a batched call's time is shared out evenly)."""
    import time as _t

    if not slots:
        raise ValueError("rollout_lockstep: no slots")
    records: list[dict | None] = [None] * len(queue)
    free, live, nxt = list(range(len(slots)))[::-1], {}, 0  # live: slot → (queue index, _Episode)
    while nxt < len(queue) or live:
        while free and nxt < len(queue):
            s = free.pop()
            env, planner, escape = slots[s]
            ep, gimg, rec = queue[nxt]
            e = _Episode(env, ds, ep, planner, localiser, models, representation, rec, gimg, escape)
            if e.tr.done:  # over before its first decision
                records[nxt] = e.record()
                free.append(s)
                if on_done is not None:
                    on_done(nxt, records[nxt])
            else:
                live[s] = (nxt, e)
            nxt += 1
        if not live:
            continue
        order = sorted(live)
        eps = [live[s][1] for s in order]
        for e in eps:
            e.escape_update()
        a0 = _t.perf_counter()
        nodes = _locate_many(localiser, [e.obs for e in eps], [e.info for e in eps])
        loc = (_t.perf_counter() - a0) / len(eps)
        plan = [e.plan(c) for e, c in zip(eps, nodes)]
        a2 = _t.perf_counter()
        actions = _act_many(servo, [e.env for e in eps], [e.obs for e in eps], [e.info for e in eps],
                            [e.wp for e in eps], [retry_attempt(e.repeats, getattr(servo, "retries", 0)) for e in eps])
        srv = (_t.perf_counter() - a2) / len(eps)
        for s, e, p, a in zip(order, eps, plan, actions):
            e.advance(a, loc, p, srv)
            if e.done:
                i = live.pop(s)[0]
                records[i] = e.record()
                free.append(s)
                if on_done is not None:
                    on_done(i, records[i])
        free.sort(reverse=True)  # the lowest free slot next: a run is the same whatever order slots end in
    return records


def _locate_many(localiser, obs, infos) -> list[int]:
    many = getattr(localiser, "locate_many", None)
    return many(obs, infos) if many is not None else [localiser.locate(o, i) for o, i in zip(obs, infos)]


def retry_attempt(repeats: int, retries: int) -> int:
    """The servo's candidate after `repeats` frames in a row that repeated the one before (missed picks):
    1, 2, ..., retries, then the plain action (0) again, and around; 0 without retries."""
    return repeats % (retries + 1) if retries > 0 else 0


def _act_many(servo, envs, obs, infos, wps, attempts) -> list:
    many = getattr(servo, "act_many", None)
    if not any(attempts):  # a servo from outside need not know about retries
        return many(envs, obs, infos, wps) if many is not None else [servo.act(*a) for a in zip(envs, obs, infos, wps)]
    return many(envs, obs, infos, wps, attempts) if many is not None else [
        servo.act(*a, k) for *a, k in zip(envs, obs, infos, wps, attempts)]


def rollout_episode(env, ds, ep, planner, localiser, servo, models=None, representation=None, recorder=None,
                    goal_img=None, escape: StuckEscape | None = None) -> dict:
    """One closed-loop episode; returns its record (scores, times, waypoint count, stuck detections).

    models: RunModels whose observation kind turns images into network inputs (None for the oracle);
    representation: the LoadedRepresentation whose latent of the goal image the planner compares with."""
    return rollout_lockstep([(env, planner, escape)], ds, [(ep, goal_img, recorder)], localiser, servo,
                            models, representation)[0]


def env_path_increment(env):
    """SPL path length of one decision step, as the task's traits define it."""
    from eval.scoring import path_increment_for
    return path_increment_for(env.task_id)
