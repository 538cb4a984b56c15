"""The learned pick-and-place servo's retry after a missed pick (`ClosedLoopConfig.servo_retries`): a frame
that repeats bit for bit means the pick missed the rope; the next decision takes the pick map's next
candidate (eval/pick_place_model.py `pick_candidate`) instead of the same missed pick again."""
from types import SimpleNamespace

import numpy as np

from eval.pick_place_model import CANDIDATE_GAP, pick_candidate
from eval.planners import GOAL
from eval.rollout import retry_attempt, rollout_lockstep
from eval.servos import LearnedServo


def test_candidates_follow_the_map_and_clear_every_pick_tried():
    res = 8
    p = np.zeros(res * res)
    for (r, c), v in {(2, 5): 0.30, (2, 4): 0.25, (3, 5): 0.15, (4, 5): 0.12, (6, 1): 0.10, (4, 3): 0.08}.items():
        p[r * res + c] = v
    first = np.array([2.6, 5.2])  # the plain decode: inside the top cells
    c1 = pick_candidate(p, first, 1, res)
    c2 = pick_candidate(p, first, 2, res)
    c3 = pick_candidate(p, first, 3, res)
    # (2,4), (3,5) lie within one cell of the decode; (4,5) is the most likely cell clear of it
    np.testing.assert_array_equal(c1, [4.5, 5.5])
    np.testing.assert_array_equal(c2, [6.5, 1.5])  # (4,3) is 2 cells from (4,5) but less likely than (6,1)
    np.testing.assert_array_equal(c3, [4.5, 3.5])
    tried = [first, c1, c2, c3]
    assert min(np.hypot(*(a - b)) for i, a in enumerate(tried) for b in tried[:i]) > CANDIDATE_GAP
    # past the map's candidates the walk goes on over zero-probability cells in index order, still clear
    c9 = pick_candidate(p, first, 9, res)
    assert min(np.hypot(*(c9 - t)) for t in tried) > CANDIDATE_GAP


def test_retry_attempts_cycle_and_stay_off_without_retries():
    assert [retry_attempt(r, 3) for r in range(9)] == [0, 1, 2, 3, 0, 1, 2, 3, 0]
    assert [retry_attempt(r, 0) for r in range(4)] == [0, 0, 0, 0]


class _MissFirst:
    """A stub pick-and-place model: the plain pick lands at `miss`, off the rope; a candidate picks the
    reddest pixel of the current image (on the rope) and places it at the centre."""

    has_candidates = True

    def __init__(self, miss):
        self.miss, self.calls = np.asarray(miss, np.float64), []

    def predict(self, current, target, attempts=None):
        from sim.rope import pixel_to_table
        attempts = [0] * len(current) if attempts is None else list(attempts)
        self.calls.append(attempts)
        out = []
        for img, k in zip(current, attempts):
            if k == 0:
                pick = self.miss
            else:
                red = img[..., 0].astype(int) - img[..., 1].astype(int)
                r, c = np.unravel_index(int(red.argmax()), red.shape)
                pick = pixel_to_table([r + 0.5, c + 0.5], img.shape[0])
            out.append(np.concatenate([pick, [0.0, 0.0]]))
        return np.array(out)


class _GoalPlanner:
    """Always the final approach (the goal itself is the waypoint)."""
    chain, banned, searches, graph = [], set(), 0, None

    def begin(self, goal_node, goal_feature=None):
        pass

    def next(self, current):
        return GOAL


class _Localiser:
    def locate_goal(self, img, state):
        return 0

    def locate(self, obs, info):
        return 0


def _episode(retries):
    import sim
    env = sim.make("rope")
    _, info = env.reset(seed=3)
    start, start_state = env.reset_spec(), np.asarray(info["state"], np.float64)
    goal_state = start_state + np.tile([0.06, 0.0], len(start_state) // 2)
    kp = start_state.reshape(-1, 2)
    corners = np.array([[sx, sy] for sx in (-0.24, 0.24) for sy in (-0.24, 0.24)])
    clear = [np.linalg.norm(kp - c, axis=1).min() for c in corners]
    miss = corners[int(np.argmax(clear))]
    assert max(clear) > 0.1  # the stub's plain pick is far off this rope (the grasp radius is 0.02 m)
    ep = SimpleNamespace(start=start, goal_state=goal_state, optimal=1.0, budget=4)
    model = _MissFirst(miss)
    servo = LearnedServo(model, "image", retries)
    rec = rollout_lockstep([(env, _GoalPlanner(), None)], None, [(ep, np.zeros((64, 64, 3), np.uint8), None)],
                           _Localiser(), servo)[0]
    return rec, model


def test_a_missed_pick_is_retried_with_the_next_candidate():
    """Without retries the same inputs give the same missed pick every decision: the rope never moves.
    With them, the decision after the repeated frame picks on the rope and moves it."""
    off, m_off = _episode(0)
    assert off["repeated_frames"] == 4 and m_off.calls == [[0]] * 4
    assert abs(off["final_distance"] - off["start_distance"]) < 1e-12
    on, m_on = _episode(3)
    assert m_on.calls[:2] == [[0], [1]]  # the miss, then candidate 1
    assert on["repeated_frames"] < 4 and abs(on["final_distance"] - on["start_distance"]) > 1e-3


def test_retries_enter_the_protocol_only_when_on_and_only_where_the_servo_has_candidates():
    from eval.config import ClosedLoopConfig
    from eval.jobs import agent_key, agent_settings, settings_label
    assert "servo_retries" not in agent_settings(ClosedLoopConfig(task="rope-far"))  # off: earlier hashes hold
    on = agent_settings(ClosedLoopConfig(task="rope-far", servo_retries=3))
    assert on["servo_retries"] == 3 and settings_label("default", on) == "servo_retries=3"
    assert agent_key(ClosedLoopConfig(task="rope-far", servo_retries=3)) != agent_key(ClosedLoopConfig(task="rope-far"))
    nav = ClosedLoopConfig(task="pointmaze-medium", servo_retries=3)  # its regressing servo has no candidates
    assert "servo_retries" not in agent_settings(nav)


def test_bad_retry_settings_are_named_before_anything_runs():
    import pytest

    from eval.closed_loop import check_inputs
    from eval.config import ClosedLoopConfig
    with pytest.raises(SystemExit, match=r"--servo-retries -1: expected 0 \(off\) or more"):
        check_inputs(ClosedLoopConfig(task="rope-far", servo_retries=-1))
    with pytest.raises(SystemExit, match="heatmap servo only .* not to pointmaze-medium"):
        check_inputs(ClosedLoopConfig(task="pointmaze-medium", servo_retries=2))
