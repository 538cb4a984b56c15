"""What a closed-loop evaluation runs and what each of its results is: the (method, servo) jobs of a config
and the representations they need; a result's identity (its hash names the result file), protocol and row
label; and the reuse of results: a complete result file, or the escape-on records an escape-off job copies."""
from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

from eval.common import read_jsonl
from eval.config import ClosedLoopConfig
from eval.methods import Method, MethodError, parse_method
from eval.scoring import SCORING_VERSION
from eval.servos import SERVOS


# ---------------------------------------------------------------------------------------------
# the jobs of a config
def outside_names(cfg: ClosedLoopConfig) -> list[str]:
    from eval.representations import add_outside
    return [add_outside(ref) for ref in cfg.representation]


def jobs(cfg: ClosedLoopConfig) -> list[tuple[Method, str]]:
    """(method, servo) pairs of cfg; MethodError / SystemExit for names that do not parse."""
    names = list(cfg.methods)
    for rep in outside_names(cfg):
        if not any(n.startswith(rep + "/") for n in names):
            names += [f"{rep}/greedy", f"{rep}/interp"]
    methods = [parse_method(n) for n in names]
    out = [(m, s) for m in methods for s in cfg.servos]
    for r in cfg.references:
        m, _, s = r.partition("--")
        if s not in SERVOS:
            raise MethodError(f"reference {r!r} is not <method>--<servo> with servo in {', '.join(SERVOS)}")
        pm = parse_method(m)
        if (pm, s) not in out:
            out.append((pm, s))
    for s in cfg.servos:
        if s not in SERVOS:
            raise MethodError(f"unknown servo {s!r}; known: {', '.join(SERVOS)}")
    seen = set()
    return [j for j in out if not (j in seen or seen.add(j))]


def representations_of(cfg: ClosedLoopConfig) -> list[str]:
    """Representation names the jobs need, in order."""
    out = []
    for m, _ in jobs(cfg):
        if m.representation and m.representation not in out:
            out.append(m.representation)
    return out


def rep_configs(cfg: ClosedLoopConfig) -> dict:
    """name → Config object of every representation of the jobs (defaults unless --rep-args)."""
    from eval.representations import config_of, spec_for
    given = {}
    for item in cfg.rep_args:
        name, sep, args = item.partition("=")
        if not sep:
            raise MethodError(f"--rep-args {item!r}: expected NAME=ARGS")
        given[name.strip()] = args
    names = representations_of(cfg)
    for name in given:
        if name not in names:
            raise MethodError(f"--rep-args names {name!r}, which no method uses (methods use: {', '.join(names)})")
    out = {}
    for name in names:
        spec = spec_for(name)
        if spec.graph_run:
            if name in given:
                raise MethodError(f"--rep-args {name}: {name} is trained with the graph run; use --train-args")
            continue
        rc = config_of(name, given.get(name, ""))
        for f, v in (("threads", cfg.threads), ("device", cfg.device), ("progress", cfg.progress)):
            if hasattr(rc, f) and f"--{f}" not in given.get(name, ""):
                setattr(rc, f, v)  # how to run follows the closed loop unless --rep-args sets it
        out[name] = rc
    return out


def needs_run(cfg: ClosedLoopConfig) -> bool:
    return any(m.uses_run_graph for m, _ in jobs(cfg))


def needs_inverse(cfg: ClosedLoopConfig) -> bool:
    return any(s == "learned" for _, s in jobs(cfg))


# ---------------------------------------------------------------------------------------------
# result identity: what a result is, as a record (files are named by its hash)
AGENT_FIELDS = ("lookahead", "min_separation", "max_hops", "localise_k", "escape", "stuck_window", "stuck_change")
CLEANUP_FIELDS = ("cleanup", "cleanup_failures", "cleanup_episodes")  # in the protocol only when on
# lrta (greedy planners' learning as they go) is in the protocol only when on, too: earlier results keep their hash


def agent_settings(cfg: ClosedLoopConfig) -> dict:
    """The agent settings a score depends on (the clean-up's only when it is on, so that the results
    without it keep their protocol hash)."""
    out = {k: getattr(cfg, k) for k in AGENT_FIELDS + (CLEANUP_FIELDS if cfg.cleanup else ())}
    if cfg.lrta:
        out["lrta"] = True
    if cfg.servo_retries and servo_has_candidates(cfg.task):
        out["servo_retries"] = cfg.servo_retries
    if cfg.servo_tta and servo_has_candidates(cfg.task):
        out["servo_tta"] = True
    return out


def servo_has_candidates(task: str) -> bool:
    """The task's learned servo can retry a missed pick with another candidate (`servo_retries`): the
    pick-and-place heatmap model (the rope's tiers)."""
    import sim
    return sim.traits(task).inverse_model == "heatmap"
PLANNER_FIELDS = {"interp": ("interp_step",), "dijkstra": ("dijkstra_weight",)}
# settings of one planner that a result records only when they differ from LEGACY, the value every result
# made before the setting existed had: those results keep their hash, and a record without the field reads
# as LEGACY (an ablation row named by it once the default is another value)
_REVISITS = ("avoid_revisits", "revisit_memory", "revisit_release")
PLANNER_OPTIONAL = {"greedy": _REVISITS, "gt-greedy": _REVISITS}
LEGACY = {"avoid_revisits": False, "revisit_memory": "chain", "revisit_release": 0.0}
REQUIRES = {"revisit_memory": "avoid_revisits", "revisit_release": "avoid_revisits"}  # recorded only while it is on


def with_legacy(planner: str | None, settings: dict | None) -> dict:
    """A record's planner settings with the optional ones it lacks filled in as their LEGACY values."""
    return {k: LEGACY[k] for k in PLANNER_OPTIONAL.get(planner, ())} | dict(settings or {})


def planner_settings(cfg: ClosedLoopConfig, planner: str) -> dict:
    """The settings of `planner` a result depends on (its identity's planner settings)."""
    out = {k: getattr(cfg, k) for k in PLANNER_FIELDS.get(planner, ())}
    out.update({k: getattr(cfg, k) for k in PLANNER_OPTIONAL.get(planner, ())
                if getattr(cfg, k) != LEGACY[k] and getattr(cfg, REQUIRES.get(k, k))})
    return out


def default_planner_settings(planner: str) -> dict:
    """The planner settings a result of `planner` records under the closed loop's defaults."""
    return planner_settings(ClosedLoopConfig(), planner)


def protocol(cfg: ClosedLoopConfig, env, es) -> dict:
    """Everything besides the method that changes a score: success threshold, step budgets (the episode
    set), scoring version, path cost, stuck-escape and waypoint settings, localisation."""
    import sim
    return {"task": cfg.task, "success_threshold": float(env.success_threshold), "scoring": SCORING_VERSION,
            "path_cost": sim.traits(cfg.task).path_cost, "episodes_fingerprint": es.fingerprint(),
            "budgets": sorted({int(e.budget) for e in es.episodes}),
            **agent_settings(cfg)}


def short_hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def agent_key(cfg: ClosedLoopConfig) -> str:
    """Short hash of the agent settings (kept in records for the tables; the protocol hash covers them)."""
    return short_hash(agent_settings(cfg))[:12]


def inverse_pair_range(path: Path) -> int | None:
    """k_max of the inverse model's training pairs, from the report beside it (None without one)."""
    from eval.inverse_model import read_report
    k = (read_report(path) or {}).get("k_max")
    return int(k) if isinstance(k, int) else None


def file_sha(path: Path) -> str:
    """Short content hash of a file (names the inverse model a learned-servo result was made with): its
    `content_digest`, without the training's wall time and data path it also records."""
    from plan2vec.representation import content_digest
    return content_digest(Path(path))[:12]


def identity(cfg: ClosedLoopConfig, method: Method, servo: str, env, es, models, representation,
             inverse_sha: str | None, data_fp: str | None) -> dict:
    """The identity of one result: task, method (representation + config hash + run files hash, planner +
    settings), servo (+ model hash), the graph, the data set, the episode set, the protocol hash and the
    seed. `result_key` (its hash) names the file; code commits are recorded beside it, not hashed (a
    commit that changes only docs must not re-run a grid; a change of protocol changes the hash)."""
    from eval.representations import identity_for_record
    proto = protocol(cfg, env, es)
    uses_gt = method.planner == "oracle" or models is None
    return {
        "task": cfg.task, "method": method.name,
        "representation": identity_for_record(representation) if representation is not None else None,
        "planner": {"name": method.planner, "settings": planner_settings(cfg, method.planner)},
        "servo": {"name": servo, "model_sha": inverse_sha if servo == "learned" else None},
        "graph": {"kind": "ground-truth" if uses_gt else "local-metric",
                  "files_hash": None if uses_gt else getattr(models, "graph_hash", None),
                  # the ground-truth graph's node set, where the run's graph holds only some of its split
                  **({"nodes": models.capped_nodes} if uses_gt and getattr(models, "capped_nodes", None) else {})},
        "data_fingerprint": data_fp, "episodes": {"set": es_kind(es), "version": es.version,
                                                  "fingerprint": es.fingerprint()},
        "protocol_hash": short_hash(proto), "seed": cfg.seed,
    }


def es_kind(es) -> str:
    return getattr(es, "kind", "test")


def result_stem(ident: dict) -> str:
    slug = ident["method"].replace("/", "-")
    return f"{slug}--{ident['servo']['name']}--{short_hash(ident)}"


# ---------------------------------------------------------------------------------------------
# row labels: the settings of a result that differ from the defaults
def setting_diffs(agent: dict, planner_settings: dict | None = None, planner: str | None = None) -> dict:
    """The closed-loop settings of a result that differ from the defaults (ClosedLoopConfig), besides the
    escape and the clean-up switch, which have their own labels ('escape-off', 'cleanup'): a setting
    variant of a method is an ablation row, never a second default row. `planner` (its name) reads the
    optional planner settings a record lacks as their LEGACY values."""
    defaults = ClosedLoopConfig()
    diff = {k: v for k, v in (agent or {}).items()
            if k not in ("escape", "cleanup") and hasattr(defaults, k) and v != getattr(defaults, k)}
    settings = with_legacy(planner, planner_settings)
    # a setting that needs another one on says nothing while that one is off (a memoryless walk's release)
    diff.update({k: v for k, v in settings.items() if hasattr(defaults, k) and v != getattr(defaults, k)
                 and (k not in REQUIRES or settings.get(REQUIRES[k], True))})
    return diff


@functools.lru_cache(maxsize=None)  # asked once per row and pair; the defaults do not change in a process
def earlier_default_label(planner: str) -> str | None:
    """The ablation label a result of `planner` made before its optional settings' current defaults gets
    (it lacks them, so it reads as LEGACY: 'avoid_revisits=False' for the greedy planners' memoryless
    walk); None for a planner without optional settings or when LEGACY is still the default."""
    if planner not in PLANNER_OPTIONAL:
        return None
    label = settings_label("default", {}, {}, planner)
    return None if label == "default" else label


# φ's settings of the earlier default (d = 8 until the switch to 32): a φ row with them stands in the
# summary where the current default's row has not run yet, marked (eval.summary.PHI_EARLIER)
EARLIER_PHI = {"latent_dim": 8}


def earlier_phi_labels(method: str, planner: str | None) -> tuple[str, ...]:
    """The ablation labels of `method`'s rows made under φ's earlier default (EARLIER_PHI): 'd8', then for a
    greedy planner its earlier walk's 'd8-avoid_revisits=False'; () for a method without φ."""
    if method.partition("/")[0] != PHI_REPRESENTATION:
        return ()
    phi = relabel_variant("default", {**VARIANT_DEFAULTS, **EARLIER_PHI})
    walk = earlier_default_label(planner) if planner else None
    return (phi,) + ((f"{phi}-{walk}",) if walk else ())


def settings_label(label: str, agent: dict, planner_settings: dict | None = None, planner: str | None = None) -> str:
    """`label` (a variant label, 'default' for none) with the differing settings appended ('k=v')."""
    diff = setting_diffs(agent, planner_settings, planner)
    if not diff:
        return label
    parts = [] if label == "default" else [label]
    return "-".join(parts + [f"{k}={v}" for k, v in sorted(diff.items())])


# a graph run's defaults (plan2vec.train) of the settings a row's `variant` records
VARIANT_DEFAULTS = {"reward": "binary", "value_iteration": "hard", "latent_dim": 32, "obs": "image"}


def variant_diffs(variant: dict | None, defaults: dict | None = None) -> dict:
    """The graph-run settings of a record's `variant` that differ from `defaults` (VARIANT_DEFAULTS)."""
    v, defaults = variant or {}, defaults or VARIANT_DEFAULTS
    return {k: v[k] for k in defaults if v.get(k) not in (None, defaults[k])}


# the graph-run settings that only φ (plan2vec's value iteration) uses; `obs` shapes the local metric and
# the graph too, so every method of a run carries it
PHI_SETTINGS = ("reward", "value_iteration", "latent_dim")
PHI_REPRESENTATION = "plan2vec"  # the representation that is φ (its methods: plan2vec/greedy, /interp)
_VARIANT_PREFIX = (("reward", "r"), ("value_iteration", ""), ("latent_dim", "d"), ("obs", "obs"))


def variant_parts(variant: dict | None, uses_phi: bool = True) -> list[str]:
    """The label parts of a run's `variant` under the current VARIANT_DEFAULTS ('rgt', 'soft', 'd8',
    'obsstate'); with uses_phi=False only the settings every method of the run shares (`obs`)."""
    d = variant_diffs(variant)
    return [f"{prefix}{d[k]}" for k, prefix in _VARIANT_PREFIX
            if k in d and (uses_phi or k not in PHI_SETTINGS)]


def _variant_key(part: str) -> str | None:
    """The graph-run setting one '-'-separated part of a label names (any value of it), or None."""
    import re
    if part in ("rbinary", "rgt", "rlocal_metric"):
        return "reward"
    if part in ("hard", "soft"):
        return "value_iteration"
    if part in ("obsimage", "obsstate"):
        return "obs"
    return "latent_dim" if re.fullmatch(r"d[0-9]+", part) else None


def relabel_variant(label: str, variant: dict | None, uses_phi: bool = True) -> str:
    """`label` with its graph-run variant parts made anew from `variant` under the current defaults: a
    record labelled when another default held (φ's d = 8 before d = 32) gets the label a record of the same
    settings gets today (its other parts, in their order, kept; so is a part of a setting `variant` lacks)."""
    v = variant or {}
    rest = [p for p in ([] if label == "default" else label.split("-")) if _variant_key(p) not in v]
    return "-".join(variant_parts(v, uses_phi) + rest) or "default"


def variant_label(models, representation, escape: bool = True, cleanup: bool = False,
                  uses_phi: bool = True) -> str:
    """The row's ablation label: graph-run settings that differ from the defaults (reward, value iteration,
    latent dim, observations; only `obs` for a method that does not use φ, `uses_phi`), then the
    representation's non-default config fields."""
    parts = variant_parts(getattr(models, "variant", None), uses_phi)
    if representation is not None:
        parts += [f"{k}={v}" for k, v in sorted((representation.identity.get("config_diff") or {}).items())]
    if not escape:
        parts.append("escape-off")  # the plain protocol
    if cleanup:
        parts.append("cleanup")  # evaluated on the graph after its clean-up (eval/cleanup.py)
    return "-".join(parts) or "default"


# ---------------------------------------------------------------------------------------------
# reusing results
def derivable_episodes(on_records: list[dict], planner) -> dict[int, dict]:
    """The escape-on records, by episode id, that an escape-off job may copy: those that detected no stuck
    window (the escape then never touched the planner: no ban, no new search), for a planner whose rollout
    depends on its episode alone (`Planner.episode_independent`; not `random`, whose generator runs on
    across episodes)."""
    if not planner.episode_independent:
        return {}
    return {int(r["episode"]): r for r in on_records if r.get("stuck_detections") == 0}


def derived_record(base: dict, src: dict, src_key: str) -> dict:
    """An escape-off record copied from the escape-on record `src`: this job's identity and provenance,
    the source's rollout fields, timings, code version and machine, and `derived_from` its result key."""
    rec = {**base, **{f: v for f, v in src.items() if f not in base}}
    for f in ("code", "code_version", "machine"):
        if f in src:
            rec[f] = src[f]
    rec["derived_from"] = src_key
    return rec


def complete_result(path: Path, es, n: int, key: str) -> list[dict] | None:
    """The records of an existing result file when they are whole and carry the same result key."""
    if not path.exists():
        return None
    try:
        recs = read_jsonl(path)
    except (OSError, ValueError):  # unreadable or corrupt: evaluated again, written anew
        return None
    if len(recs) != n or any(r.get("result_key") != key for r in recs):
        return None
    if any(r.get("episodes_fingerprint") != es.fingerprint() for r in recs):
        return None
    return recs
