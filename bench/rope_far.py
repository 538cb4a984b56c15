"""The rope's far-goal tier (`rope-far`): how far its goals are, and who reaches them within the budget.

    python bench/rope_far.py                 # the dev set (default)
    python bench/rope_far.py --set test      # the test set, for the record
    python bench/rope_far.py --table-only    # rebuild leaderboard/dev/rope_far.md from rope_far.json
    python bench/rope_far.py --figure        # docs/img/rope_far_pairs.png (start/goal pairs of both tiers)

Per set (dev or test), from the episode files alone (no simulation): the start distance (mirror mean
keypoint distance from start to goal) of the near tier (`rope`) and of the far tier (`rope-far`), and the
far set's budgets, oracle moves and redrawn attempts. Then, on every far episode, within its budget (an
episode ends at its first success), one process, one episode at a time:
- `oracle`: the ground-truth oracle, `env.oracle_action(goal)`, one pick-and-place per decision;
- `oracle, moves <= 0.12 m`: the same oracle with each move's place point pulled to within the data's
  longest move (`sim.rope.random_pick_place`'s `max_disp`) of its pick: what an agent that moves as the
  data set moves could do;
- `random`: a uniform random pick-and-place on the rope (`sim.rope.random_pick_place`), episode i's
  generator `SeedSequence([--seed, i])`.
Success intervals are 95 % Wilson intervals over the episodes. The figures go to
`leaderboard/dev/rope_far.json` (one entry per set, replaced when that set is measured again) and the table
`leaderboard/dev/rope_far.md` is rebuilt from the json alone.
"""
from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from collect.atomic import write_bytes as atomic_write_bytes  # noqa: E402
from collect.atomic import write_text as atomic_write_text  # noqa: E402

OUT = ROOT / "leaderboard" / "dev"
JSON, TABLE = OUT / "rope_far.json", OUT / "rope_far.md"
FIGURE = ROOT / "docs" / "img" / "rope_far_pairs.png"
NEAR, FAR = "rope", "rope-far"
POLICIES = ("oracle", "oracle-short", "random")
LABELS = {"oracle": "oracle (env.oracle_action)", "oracle-short": "oracle, moves <= {m} m", "random": "random pick-and-place"}
PERCENTILES = (0, 10, 50, 90, 100)


class RopeFarError(SystemExit):
    """A bad argument or a kept file this bench cannot read (one error line)."""


def data_max_move() -> float:
    """The data set's longest move: the collection policy's `random_pick_place` max_disp (m)."""
    from sim.rope import random_pick_place
    return float(inspect.signature(random_pick_place).parameters["max_disp"].default)


def wilson(k: int, n: int) -> list[float]:
    """95 % Wilson score interval of a success rate k / n (scipy's `binomtest(...).proportion_ci`)."""
    from scipy.stats import binomtest
    if n <= 0:
        raise ValueError(f"wilson: n must be positive, got {n}")
    ci = binomtest(int(k), int(n)).proportion_ci(0.95, method="wilson")
    return [round(float(ci.low), 4), round(float(ci.high), 4)]


def _pct(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {f"p{q}": round(float(np.percentile(x, q)), 4) for q in PERCENTILES} | {"mean": round(float(x.mean()), 4)}


def _acts(env, rng, max_move: float):
    """The two policies besides the oracle, as `eval.episodes.goal_rollout` act functions."""
    from sim.rope import random_pick_place

    def short(info):
        a = env.oracle_action(info["goal_state"])
        d = a[2:] - a[:2]
        n = float(np.linalg.norm(d))
        return a if n <= max_move else np.concatenate([a[:2], a[:2] + d * (max_move / n)])

    return {"oracle": None, "oracle-short": short,
            "random": lambda info: random_pick_place(info["state"].reshape(-1, 2), rng)}


def measure(kind: str, episodes: int | None, seed: int, progress: bool = True) -> dict:
    import sim
    from tqdm import tqdm

    from collect.provenance import code_version
    from eval.episodes import episodes_path, goal_rollout, load

    near, far = load(NEAR, kind=kind), load(FAR, kind=kind)
    n = len(far.episodes) if episodes is None else min(episodes, len(far.episodes))
    max_move = data_max_move()
    env = sim.make(FAR)
    rows, t0, cpu0 = [], time.time(), time.process_time()
    bar = tqdm(total=n * len(POLICIES), desc=f"rope-far {kind}", unit="rollout", disable=not progress,
               dynamic_ncols=True)
    try:
        for ep in far.episodes[:n]:
            rng = np.random.default_rng(np.random.SeedSequence([seed, ep.id]))
            row = {"id": ep.id, "start_distance": ep.start_distance, "budget": ep.budget, "optimal": ep.optimal,
                   "walk_moves": ep.extra.get("goal_moves"), "oracle_moves_file": ep.extra.get("oracle_moves")}
            for name, act in _acts(env, rng, max_move).items():
                r = goal_rollout(env, ep.start, ep.goal_state, ep.budget, act=act)
                row[name] = {"steps": r["steps"], "final": round(r["distances"][-1], 5),
                             "min": round(min(r["distances"]), 5), "invalid": r["invalid"],
                             "long_moves": int(sum(x > max_move + 1e-9 for x in r["lengths"])),
                             "moves": len(r["lengths"])}
                bar.update(1)
            rows.append(row)
    finally:
        bar.close()
        env.close()
    summary = {}
    for name in POLICIES:
        steps = [r[name]["steps"] for r in rows]
        ok = [s for s in steps if s is not None]
        moves = sum(r[name]["moves"] for r in rows)
        summary[name] = {"success": round(len(ok) / n, 4), "reached": len(ok), "ci95": wilson(len(ok), n),
                         "steps_median": float(np.median(ok)) if ok else None,
                         "steps_max": int(max(ok)) if ok else None,
                         "invalid": int(sum(r[name]["invalid"] for r in rows)),
                         "long_move_share": round(sum(r[name]["long_moves"] for r in rows) / max(moves, 1), 4)}
    rej = {k: int(sum(e.extra.get("rejected", {}).get(k, 0) for e in far.episodes)) for k in ("near", "oracle", "invalid")}
    return {"set": kind, "n": n, "random_seed": seed, "max_move": max_move, "code_version": code_version(),
            "command": "python bench/rope_far.py" + ("" if kind == "dev" else f" --set {kind}")
                       + ("" if episodes is None else f" --episodes {episodes}") + ("" if seed == 0 else f" --seed {seed}"),
            "files": {t: str(episodes_path(t, kind=kind).relative_to(ROOT)) for t in (NEAR, FAR)},
            "fingerprints": {NEAR: near.fingerprint(), FAR: far.fingerprint()},
            "eval_seeds": {NEAR: near.seed, FAR: far.seed},
            "start_distance": {NEAR: _pct([e.start_distance for e in near.episodes]),
                               FAR: _pct([e.start_distance for e in far.episodes])},
            "near_share_below_far_min": round(float(np.mean([e.start_distance < min(f.start_distance for f in far.episodes)
                                                             for e in near.episodes])), 4),
            "budget": _pct([e.budget for e in far.episodes]), "optimal": _pct([e.optimal for e in far.episodes]),
            "walk_moves": _pct([e.extra["goal_moves"] for e in far.episodes]),
            "rejected": rej, "attempts": len(far.episodes) + sum(rej.values()),
            "policies": summary, "episodes": rows,
            "wall_s": round(time.time() - t0, 1), "cpu_s": round(time.process_time() - cpu0, 1)}


def read_kept() -> dict:
    if not JSON.exists():
        return {"sets": {}}
    try:
        kept = json.loads(JSON.read_text())
        if not isinstance(kept.get("sets"), dict):
            raise ValueError("no 'sets' object")
        return kept
    except ValueError as e:
        raise RopeFarError(f"error: {JSON} is not a rope_far measurement file ({e}); remove it or restore it from git")


def _fmt_pct(d: dict) -> str:
    return f"{d['p0']:.3f} / {d['p10']:.3f} / {d['p50']:.3f} / {d['p90']:.3f} / {d['p100']:.3f}"


def table(kept: dict) -> str:
    sets = [k for k in ("dev", "test") if k in kept["sets"]] + sorted(set(kept["sets"]) - {"dev", "test"})
    if not sets:
        raise RopeFarError(f"error: {JSON} holds no measured set; run `python bench/rope_far.py` first")
    S = [kept["sets"][k] for k in sets]
    m = S[0]["max_move"]
    lines = ["<!-- generated by `python bench/rope_far.py` (dev; `--set test` adds the test column; "
             "`--table-only` rebuilds it from rope_far.json): do not edit -->",
             "# The rope's far-goal tier (`rope-far`): distances, budgets, and who reaches the goals",
             "",
             "Generated by `python bench/rope_far.py [--set test]` (do not edit; design in "
             "[docs/ROPE.md](../../docs/ROPE.md#the-far-goal-tier-rope-far)). Start distance = mirror mean keypoint "
             "distance from start to goal (m), as min / p10 / median / p90 / max. Each policy runs once per far "
             "episode within its budget (one pick-and-place per decision, an episode ends at its first success); "
             f"success with its 95 % Wilson interval. `oracle, moves <= {m} m` is the oracle with each move cut "
             "to the data set's longest move; 'long moves' is the share of a policy's moves longer than that.",
             "",
             "| | " + " | ".join(sets) + " |", "|---|" + "---|" * len(sets)]

    def row(name, f):
        lines.append(f"| {name} | " + " | ".join(f(s) for s in S) + " |")

    row("episodes measured (far)", lambda s: str(s["n"]))
    row("start distance, near tier (`rope`)", lambda s: _fmt_pct(s["start_distance"][NEAR]))
    row("start distance, far tier (`rope-far`)", lambda s: _fmt_pct(s["start_distance"][FAR]))
    row("near goals closer than the nearest far goal", lambda s: f"{s['near_share_below_far_min']:.0%}")
    row("walk moves k of the far goals (min / median / max)",
        lambda s: f"{s['walk_moves']['p0']:.0f} / {s['walk_moves']['p50']:.0f} / {s['walk_moves']['p100']:.0f}")
    row("optimal = min(oracle moves, k) (min / median / max)",
        lambda s: f"{s['optimal']['p0']:.0f} / {s['optimal']['p50']:.0f} / {s['optimal']['p100']:.0f}")
    row("budget (min / median / max)",
        lambda s: f"{s['budget']['p0']:.0f} / {s['budget']['p50']:.0f} / {s['budget']['p100']:.0f}")
    row("attempts drawn (redrawn: not far / oracle failed / blow-up)",
        lambda s: f"{s['attempts']} ({s['rejected']['near']} / {s['rejected']['oracle']} / {s['rejected']['invalid']})")
    for p in POLICIES:
        label = LABELS[p].format(m=m)
        row(f"{label}: success", lambda s, p=p: f"**{s['policies'][p]['success']:.0%}** "
            f"({s['policies'][p]['reached']}/{s['n']}; {s['policies'][p]['ci95'][0]:.0%}–{s['policies'][p]['ci95'][1]:.0%})")
        row(f"{label}: decisions to success (median / max)", lambda s, p=p: "–" if s["policies"][p]["steps_median"] is None
            else f"{s['policies'][p]['steps_median']:g} / {s['policies'][p]['steps_max']}")
        if p != "random":
            row(f"{label}: long moves", lambda s, p=p: f"{s['policies'][p]['long_move_share']:.0%}")
    row("random policy seed", lambda s: str(s["random_seed"]))
    row("episode files (fingerprint)", lambda s: "<br>".join(f"`{s['files'][t]}` ({s['fingerprints'][t]})" for t in (NEAR, FAR)))
    row("command", lambda s: f"`{s['command']}`")
    row("code version", lambda s: f"`{s['code_version']}`")
    row("CPU time (s)", lambda s: f"{s['cpu_s']:.0f}")
    return "\n".join(lines) + "\n"


def figure(pairs: int = 4, out: Path = FIGURE) -> Path:
    """Start/goal pairs of the far (top) and near (bottom) dev sets: the start image with the goal's centre
    line drawn over it (blue), then the goal image."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import sim
    from eval.episodes import goal_image, load
    from sim.rope import table_to_pixel

    env = sim.make(FAR)
    fig, axes = plt.subplots(2, 2 * pairs, figsize=(1.25 * 2 * pairs, 2.9), squeeze=False)
    try:
        for r, task in enumerate((FAR, NEAR)):
            for j, ep in enumerate(load(task, kind="dev").episodes[:pairs]):
                goal = goal_image(env, ep)
                start, _ = env.reset(options={"start": ep.start})
                line = table_to_pixel(np.asarray(ep.goal_state).reshape(-1, 2), start.shape[0])
                a, b = axes[r, 2 * j], axes[r, 2 * j + 1]
                a.imshow(start, interpolation="nearest")
                a.plot(line[:, 1] - 0.5, line[:, 0] - 0.5, color="#1f5fd0", lw=1.2)
                a.set_xlim(-0.5, start.shape[1] - 0.5), a.set_ylim(start.shape[0] - 0.5, -0.5)  # a goal may leave the view
                b.imshow(goal, interpolation="nearest")
                a.set_title(f"{task} #{ep.id} start", fontsize=6.5)
                b.set_title(f"goal: {ep.start_distance:.2f} m, {ep.optimal:.0f} mv, b {ep.budget}", fontsize=6.5)
                for ax in (a, b):
                    ax.set_xticks([]), ax.set_yticks([])
    finally:
        env.close()
    fig.tight_layout(pad=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", dest="kind", default="dev", choices=("dev", "test"), help="episode set (default dev)")
    ap.add_argument("--episodes", type=int, default=None, help="measure only the first N far episodes")
    ap.add_argument("--seed", type=int, default=0, help="the random policy's seed (episode i: SeedSequence([seed, i]))")
    ap.add_argument("--table-only", action="store_true", help="rebuild the table from rope_far.json")
    ap.add_argument("--figure", action="store_true", help="write docs/img/rope_far_pairs.png and stop")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.episodes is not None and a.episodes < 1:
        raise RopeFarError(f"error: --episodes {a.episodes}: expected at least 1")
    if a.seed < 0:
        raise RopeFarError(f"error: --seed {a.seed}: expected a non-negative seed")
    if a.figure:
        print(f"wrote {figure()}")
        return
    kept = read_kept()
    if not a.table_only:
        from eval.episodes import EpisodeError
        try:
            res = measure(a.kind, a.episodes, a.seed, progress=not a.no_progress)
        except EpisodeError as e:
            raise RopeFarError(f"error: {e}") from None
        kept["sets"][a.kind] = res
        atomic_write_text(JSON, json.dumps(kept, indent=1) + "\n")
    text = table(kept)
    atomic_write_text(TABLE, text)
    print(text)
    print(f"wrote {TABLE}" + ("" if a.table_only else f" and {JSON}"))


if __name__ == "__main__":
    main()
