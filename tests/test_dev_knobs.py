"""bench/dev_knobs.py: the settings grid it evaluates and the table it rebuilds from dev records."""
from dataclasses import asdict
from pathlib import Path

import pytest

from eval.closed_loop import AGENT_FIELDS, ClosedLoopConfig
from eval.common import compact_records, write_jsonl_gz

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def knobs(load_bench):
    return load_bench("dev_knobs")


def _recs(method, seed, success, **agent):
    d = asdict(ClosedLoopConfig())
    ag = {k: d[k] for k in AGENT_FIELDS} | agent
    planner = {"dijkstra_weight": agent.pop("dijkstra_weight", "metric")} if method == "dijkstra" else {}
    ag.pop("dijkstra_weight", None)
    return [{"identity": {"planner": {"settings": planner}}, "method": method, "seed": seed, "episode": i,
             "episode_set": "dev", "agent": ag, "success": bool(s), "spl": 0.8 * s, "steps": 20,
             "final_distance": 0.03} for i, s in enumerate(success)]


def test_one_knob_at_a_time_and_the_defaults_once(knobs):
    jobs = knobs.jobs(knobs.KnobsConfig(methods=("plan2vec/greedy", "dijkstra")))
    greedy = [o for m, o in jobs if m == "plan2vec/greedy"]
    # dijkstra also tries hops; greedy also LRTA*, the memoryless walk and the revisit refinements (6 ways)
    assert len(greedy) == 21 and len(jobs) == 36
    assert {"avoid_revisits": True, "revisit_memory": "stood"} in greedy
    assert {"avoid_revisits": True, "revisit_release": 0.0} in greedy  # the default sets the memory aside at 2
    assert {"lrta": True} in greedy and not any("lrta" in o for m, o in jobs if m == "dijkstra")
    assert {"avoid_revisits": False} in greedy and not any("avoid_revisits" in o for m, o in jobs if m == "dijkstra")
    assert sum(1 for o in greedy if all(getattr(knobs.DEFAULTS, k) == v for k, v in o.items())) == 1
    assert not any("dijkstra_weight" in o or "interp_step" in o for o in greedy)
    assert {"cleanup": True, "cleanup_failures": 1} in greedy
    # a knob none of whose values is the default still evaluates the defaults once (the pairing's reference)
    only = knobs.jobs(knobs.KnobsConfig(methods=("gt-greedy", "dijkstra"), knobs=("revisit_release",)))
    assert only == [("gt-greedy", {})] + [("gt-greedy", {"avoid_revisits": True, "revisit_release": v})
                                          for v in (0.0, 1.0, 4.0)]
    sweep = knobs.jobs(knobs.KnobsConfig(methods=(), rep_sweep=("vae=--latent-dim 4",)))
    assert sweep == [("vae/greedy", {"rep_args": ("vae=--latent-dim 4",)})]
    with pytest.raises(SystemExit, match="unknown knob"):
        knobs.jobs(knobs.KnobsConfig(knobs=("nope",)))


def test_the_table_pairs_each_setting_with_the_default(knobs, tmp_path):
    files = {"a": _recs("dijkstra", 0, [1] * 10), "b": _recs("dijkstra", 0, [1, 0] * 5, escape=False),
             "c": _recs("dijkstra", 0, [1] * 10, dijkstra_weight="hops"),
             "d": _recs("dijkstra", 0, [1] * 10, cleanup=True, cleanup_failures=1, cleanup_episodes=None),
             "e": [r | {"ablation": "latent_dim=4"} for r in _recs("vae/greedy", 0, [1] * 10)]}
    for name, recs in files.items():
        write_jsonl_gz(tmp_path / "records" / "pointmass-cmaze" / f"{name}.jsonl.gz", compact_records(recs))
    md, rows = knobs.table("pointmass-cmaze", n_boot=200, out=tmp_path)
    by = {r["setting"]: r for r in rows}
    assert set(by) == {"default", "escape=False", "dijkstra_weight=hops", "cleanup_failures=1", "latent_dim=4"}
    assert by["escape=False"]["delta_success"]["mean"] == pytest.approx(-0.5)
    assert by["escape=False"]["delta_success"]["hi"] < 0 and "worse" in md
    assert by["dijkstra_weight=hops"]["delta_success"]["mean"] == 0 and "default" in md
    with pytest.raises(SystemExit, match="no dev records"):
        knobs.table("pointmass-ring", out=tmp_path)
    # --out: the tables go where the records are, and the checkout's leaderboard/dev is not touched
    committed = {p: p.stat().st_mtime_ns for p in (ROOT / "leaderboard" / "dev").rglob("*") if p.is_file()}
    knobs.main(["--task", "pointmass-cmaze", "--table-only", "--out", str(tmp_path), "--n-boot", "200"])
    assert (tmp_path / "pointmass-cmaze.md").read_text() == md
    assert {p: p.stat().st_mtime_ns for p in (ROOT / "leaderboard" / "dev").rglob("*") if p.is_file()} == committed


def test_the_committed_dev_tables_rebuild_from_their_records(knobs):
    import sim
    # the settings tables are named by their task (servo_follow.md is bench/servo_follow.py's, tested there)
    # leaderboard/dev/lrta: the LRTA* check on graph runs of its own (`--out leaderboard/dev/lrta`), and
    # leaderboard/dev/revisits the --avoid-revisits check (`--out leaderboard/dev/revisits`), and
    # leaderboard/dev/revisit_rules its refinements on runs retrained on another machine, and
    # leaderboard/dev/latent_dim φ's latent dim (graph runs that retrain φ alone, rows labelled latent_dim=32)
    dev = ROOT / "leaderboard" / "dev"
    tables = sorted(p for d in (dev, dev / "lrta", dev / "revisits", dev / "revisit_rules", dev / "latent_dim")
                    for p in d.glob("*.md")
                    if p.stem in sim.task_ids())
    assert tables, "no committed dev table"
    assert {"lrta", "revisits", "revisit_rules", "latent_dim"} <= {p.parent.name for p in tables}
    for md in tables:
        text, rows = knobs.table(md.stem, n_boot=2000, out=md.parent)
        assert text == md.read_text(), f"{md} differs from its rebuild: python bench/dev_knobs.py --task {md.stem} --table-only"
        # every row with a Δ is paired with its method's default row, or its row of the earlier default walk
        assert any(r["setting"] == "default" for r in rows) or all(r.get("reference") for r in rows)
        for r in rows:
            if r.get("delta_success"):
                ref = r.get("reference", "default")
                assert any(q["method"] == r["method"] and q["setting"] == ref for q in rows)


def test_a_greedy_method_without_a_default_row_pairs_with_its_earlier_walk(knobs, tmp_path):
    def greedy(success, settings, **agent):
        return [r | {"identity": {"planner": {"name": "greedy", "settings": settings}}}
                for r in _recs("plan2vec/greedy", 0, success, **agent)]
    where = tmp_path / "records" / "pointmass-cmaze"
    # records of the memoryless walk only (made before it stopped being the default)
    write_jsonl_gz(where / "a.jsonl.gz", compact_records(greedy([1, 0] * 5, {})))
    write_jsonl_gz(where / "b.jsonl.gz", compact_records(greedy([0] * 10, {}, escape=False)))
    md, rows = knobs.table("pointmass-cmaze", n_boot=200, out=tmp_path)
    by = {r["setting"]: r for r in rows}
    assert set(by) == {"avoid_revisits=False", "avoid_revisits=False, escape=False"}
    assert by["avoid_revisits=False, escape=False"]["delta_success"]["mean"] == pytest.approx(-0.5)
    assert by["avoid_revisits=False, escape=False"]["reference"] == "avoid_revisits=False"
    assert "paired with its row of the earlier default instead, `avoid_revisits=False`" in md
    # with a row of the current default walk, every other row pairs with it
    default = {"avoid_revisits": True, "revisit_release": ClosedLoopConfig().revisit_release}
    write_jsonl_gz(where / "c.jsonl.gz", compact_records(greedy([1] * 10, default)))
    write_jsonl_gz(where / "d.jsonl.gz", compact_records(greedy([1] * 10, {"avoid_revisits": True})))
    md, rows = knobs.table("pointmass-cmaze", n_boot=200, out=tmp_path)
    by = {r["setting"]: r for r in rows}
    assert set(by) == {"default", "avoid_revisits=False", "avoid_revisits=False, escape=False", "revisit_release=0.0"}
    assert by["avoid_revisits=False"]["delta_success"]["mean"] == pytest.approx(-0.5)
    assert by["avoid_revisits=False, escape=False"]["delta_success"]["mean"] == pytest.approx(-1.0)
    assert not any(r.get("reference") for r in rows) and "earlier default" not in md
