"""Method names: a leaderboard row's method is a representation and a planner, or a reference planner.

    plan2vec/greedy    representation 'plan2vec' (φ), greedy planner on the graph
    vae/interp         representation 'vae', straight-line interpolation in its latent space
    dijkstra           reference planner on the same graph (no representation)
    oracle, random     reference planners on the ground-truth state graph / the graph
    gt-greedy          greedy on the same graph with ground-truth positions as latents (a privileged
                       yardstick: the Euclidean heuristic a perfect metric-free encoder would give)

Representations are those of plan2vec.representation (built-ins or `file.py:Name`); planners are
eval.planners'. The names of earlier versions map to these (`ALIASES`, docs/METHODS.md).
"""
from __future__ import annotations

from dataclasses import dataclass

REPRESENTATION_PLANNERS = ("greedy", "interp")
REFERENCE_PLANNERS = ("dijkstra", "oracle", "random", "gt-greedy")
PRIVILEGED = ("oracle", "gt-greedy")  # read ground-truth state at test time: yardsticks, never methods
PLANNER_NAMES = REPRESENTATION_PLANNERS + REFERENCE_PLANNERS
ALIASES = {"plan2vec-greedy": "plan2vec/greedy", "plan2vec-interp": "plan2vec/interp", "vae": "vae/greedy"}
DEFAULT_METHODS = ("plan2vec/greedy", "plan2vec/interp", "local-metric/greedy", "dijkstra", "vae/greedy", "gt-greedy",
                   "oracle", "random")
# the leaderboard grid's methods (`eval/leaderboard.py --run`): the main job's defaults and the temporal-distance
# baselines (docs/BASELINES.md), so that one `--run` reproduces every default row the leaderboard holds
GRID_METHODS = DEFAULT_METHODS + ("crl/greedy", "hilp/greedy", "qrl/greedy")
# reference planners first among the fixed ones; representations in the order the user gives them
REFERENCE_ORDER = ("dijkstra", "gt-greedy", "oracle", "random")


class MethodError(ValueError):
    """A method name that is not `<representation>/<planner>` or a reference planner."""


@dataclass(frozen=True)
class Method:
    representation: str | None
    planner: str

    @property
    def name(self) -> str:
        return f"{self.representation}/{self.planner}" if self.representation else self.planner

    @property
    def uses_run_graph(self) -> bool:
        """Needs the run's local-metric graph (random uses it when there is a run, else the ground-truth one)."""
        return self.planner not in ("oracle", "random")


def parse_method(text: str) -> Method:
    """'rep/planner', a reference planner, or an old alias → Method (MethodError naming the problem)."""
    s = ALIASES.get(text, text)
    rep, sep, planner = s.rpartition("/")
    if not sep:
        if s in REFERENCE_PLANNERS:
            return Method(None, s)
        if s in REPRESENTATION_PLANNERS:
            raise MethodError(f"method {text!r}: planner {s!r} needs a representation: write '<representation>/{s}' "
                              "(e.g. plan2vec/greedy)")
        raise MethodError(f"unknown method {text!r}: write '<representation>/<planner>' with planner in "
                          f"{', '.join(REPRESENTATION_PLANNERS)}, or one of {', '.join(REFERENCE_PLANNERS)}")
    if planner not in REPRESENTATION_PLANNERS:
        hint = f" ({planner} needs no representation: write just '{planner}')" if planner in REFERENCE_PLANNERS else ""
        raise MethodError(f"method {text!r}: unknown planner {planner!r}; representation planners: "
                          f"{', '.join(REPRESENTATION_PLANNERS)}{hint}")
    if not rep:
        raise MethodError(f"method {text!r}: no representation before '/'")
    return Method(rep, planner)
