"""Every registered task as a `gymnasium.Env`, registered as `plan2vec/<task>-v1`.

    import gymnasium, sim                          # `import sim` registers the ids
    env = gymnasium.make("plan2vec/pointmass-cmaze-v1")
    obs, info = env.reset(seed=0, options={"render_goal": True})
    goal_image = info["goal_rendered"]             # (64, 64, 3) uint8, as OGBench exposes it

Observation: the task's image, Box(0, 255, (H, W, 3), uint8); action: Box(action_low, action_high,
(action_dim,), float32); reward = −distance to the goal; `terminated` only where the task says so (the
rope's blow-up); no time limit unless `gymnasium.make(..., max_episode_steps=N)` asks for one.
`info` is the task's: "state", "goal_state", "distance", "success" (docs/ARCHITECTURE.md).

Reset options (all optional): the task's own "start" (a reset spec) and "goal_state", plus
- "goal_spec": a reset spec whose frame is the goal (the goal state is taken from it unless
  "goal_state" is given); the way to give a goal image to a task that cannot draw a state (rope);
- "render_goal": True adds the goal image to the reset info as "goal_rendered" and "goal" (two copies
  of the same pixels: OGBench's rendered goal and goal observation, one and the same here).
Seeding: `reset(seed=s)` resets the task with seed s (the same episode as `sim.make(task).reset(seed=s)`);
`reset()` draws the task seed from the env's `np_random`, so a seeded env stays deterministic.
`env.unwrapped.task` is the `sim` task (privileged: oracle controller, geodesics, reset specs).
"""
from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sim.registry import make, task_ids  # not `import sim`: sim/__init__.py imports this module

GYM_VERSION = 1  # the -v<k> of every id; bump when a change makes old episodes replay differently
NAMESPACE = "plan2vec"
_OWN_OPTIONS = ("render_goal", "goal_spec")  # handled here, never passed to the task


def gym_id(task_id: str) -> str:
    """The gymnasium id of a task: 'pointmass-open' -> 'plan2vec/pointmass-open-v1'."""
    return f"{NAMESPACE}/{task_id}-v{GYM_VERSION}"


def task_of(env_id: str) -> str | None:
    """The task id inside one of our gymnasium ids, or None for any other id."""
    prefix, suffix = f"{NAMESPACE}/", f"-v{GYM_VERSION}"
    if env_id.startswith(prefix) and env_id.endswith(suffix):
        return env_id[len(prefix):-len(suffix)]
    return None


class Plan2VecEnv(gymnasium.Env):
    """A registered `sim` task behind the Gymnasium API (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # videos: one frame a decision step

    def __init__(self, task: str, render_mode: str | None = "rgb_array", render_goal: bool = False,
                 **task_kwargs: Any):
        """task: a `sim.task_ids()` id; render_goal: the default of the "render_goal" reset option;
        task_kwargs go to `sim.make` (e.g. image_size)."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"{task}: render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.task = make(task, **task_kwargs)
        self.task_id = task
        self.render_mode = render_mode
        self.render_goal = bool(render_goal)
        s = int(self.task.image_size)
        self.observation_space = spaces.Box(0, 255, (s, s, 3), np.uint8)
        self.action_space = spaces.Box(np.asarray(self.task.action_low, np.float32),
                                       np.asarray(self.task.action_high, np.float32),
                                       (int(self.task.action_dim),), np.float32)
        self._last_obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        render_goal = bool(options.pop("render_goal", self.render_goal))
        goal_spec = options.pop("goal_spec", None)
        task_seed = int(seed) if seed is not None else int(self.np_random.integers(2 ** 31))
        goal_image = None
        if goal_spec is not None:  # first: on the rope this reset rebuilds the world
            goal_image, goal_info = self.task.reset(seed=task_seed, options={"start": goal_spec})
            options.setdefault("goal_state", goal_info["state"])
        obs, info = self.task.reset(seed=task_seed, options=options)
        if render_goal:
            if goal_image is None:
                goal_image = self._draw(info["goal_state"])
            info["goal_rendered"] = np.array(goal_image, dtype=np.uint8)
            info["goal"] = info["goal_rendered"].copy()
        self._last_obs = obs
        return obs, info

    def _draw(self, goal_state) -> np.ndarray:
        try:
            return self.task.render_state(np.asarray(goal_state))
        except NotImplementedError:
            raise ValueError(f"{self.task_id} cannot draw an arbitrary goal state: pass "
                             "options['goal_spec'] (a reset spec of the goal, e.g. an evaluation episode's "
                             "goal_spec) to get the goal image") from None

    def step(self, action):
        if self._last_obs is None:
            raise RuntimeError(f"{self.task_id}: call reset() before step()")
        obs, reward, terminated, truncated, info = self.task.step(np.asarray(action, dtype=np.float64))
        self._last_obs = obs
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode is None or self._last_obs is None:
            return None
        return np.array(self._last_obs, copy=True)

    def close(self):
        if self.task is not None:
            self.task.close()
        super().close()


def register_gymnasium_envs() -> list[str]:
    """Register `plan2vec/<task>-v1` for every task of `sim.task_ids()` not registered yet (call again
    after registering a task of your own); returns the gymnasium ids of all tasks."""
    ids = []
    for task in task_ids():
        env_id = gym_id(task)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="sim.gym_env:Plan2VecEnv", kwargs={"task": task},
                               nondeterministic=False)
        ids.append(env_id)
    return ids


register_gymnasium_envs()
