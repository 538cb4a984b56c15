"""Small helpers shared by the eval scripts: atomic writes, JSON(L), code version, config dumps."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from collect import atomic

ROOT = Path(__file__).resolve().parents[1]


from plan2vec.representation import config_dict as _jsonable  # noqa: E402  one conversion for configs and records


def to_json(x: Any, **kw) -> str:
    return json.dumps(_jsonable(x), **kw)


def atomic_write_text(path, text: str) -> Path:
    """Write `text` to `path` through a temporary name and os.replace (readers never see half a file)."""
    return atomic.write_text(path, text)


def atomic_write_json(path, obj: Any, indent: int | None = 2) -> Path:
    return atomic_write_text(path, to_json(obj, indent=indent) + "\n")


def atomic_write_bytes(path, data: bytes) -> Path:
    return atomic.write_bytes(path, data)


def write_jsonl(path, records: Iterable[dict]) -> Path:
    return atomic_write_text(path, "".join(to_json(r) + "\n" for r in records))


COMMON = "_common"  # first line of a compact record file: the fields every record shares


def _round_floats(x: Any, digits: int):
    if isinstance(x, float):
        return float(f"{x:.{digits}g}") if x == x and abs(x) != float("inf") else x
    if isinstance(x, dict):
        return {k: _round_floats(v, digits) for k, v in x.items()}
    if isinstance(x, list):
        return [_round_floats(v, digits) for v in x]
    return x


# timings are noise below a few per cent: 3 significant digits for the per-episode timing summaries
TIMING_DIGITS = {"plan_ms": 3, "localise_ms": 3, "servo_ms": 3, "plan_ms_episode": 3}
# not committed: the run config (in the run folder), every decision's time and the servo's time (no table reads it)
DROPPED = ("config", "plan_ms_all", "servo_ms")
TIMING_KEPT = ("mean", "median")  # of a per-decision timing summary, what the tables read (not its max)


def compact_records(records: list[dict], digits: int = 6) -> list[dict]:
    """The committed form of one result file: DROPPED fields left out, floats rounded (`digits` significant digits; timings per
    TIMING_DIGITS, their summaries cut to TIMING_KEPT) and the fields every record shares written once, on a first `{"_common": {...}}` line.
    `read_jsonl` expands it back; about 3x smaller than the plain records gzipped."""
    def keep(k, v):
        if k in TIMING_DIGITS and isinstance(v, dict):
            v = {a: b for a, b in v.items() if a in TIMING_KEPT}
        return _round_floats(v, TIMING_DIGITS.get(k, digits))
    recs = [{k: keep(k, v) for k, v in r.items() if k not in DROPPED} for r in records]
    if len(recs) < 2:
        return recs
    common = {k: v for k, v in recs[0].items() if all(k in r and r[k] == v for r in recs[1:])}
    return [{COMMON: common}] + [{k: v for k, v in r.items() if k not in common} for r in recs]


def write_jsonl_gz(path, records: Iterable[dict]) -> Path:
    """Compressed records with a fixed gzip header (mtime 0): the same records give the same bytes."""
    import gzip
    import io
    buf = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0, compresslevel=9) as g:
        g.write("".join(to_json(r) + "\n" for r in records).encode())
    return atomic_write_bytes(path, buf.getvalue())


def read_jsonl(path) -> list[dict]:
    """The records of a JSONL file (`.jsonl.gz`: gzip-compressed; a compact file's `_common` line is merged
    into every record); a line that is not JSON raises ValueError naming the file and line."""
    import gzip
    out = []
    common = None
    opener = (lambda p: gzip.open(p, "rt")) if str(path).endswith(".gz") else open
    try:
        with opener(path) as f:
            for k, line in enumerate(f, 1):
                line = line.strip()
                if line:
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError as e:
                        raise ValueError(f"{path}: line {k} is not JSON ({e.msg}); the file is corrupt") from e
                    if k == 1 and isinstance(rec, dict) and set(rec) == {COMMON}:
                        common = rec[COMMON]
                        continue
                    out.append({**common, **rec} if common is not None else rec)
    except (EOFError, gzip.BadGzipFile) as e:
        raise ValueError(f"{path}: not a complete gzip file ({e}); the file is corrupt") from e
    return out


from collect.provenance import code_version  # noqa: E402,F401  (re-exported: eval scripts import it from here)


def single_query_threads() -> None:
    """One OpenMP thread for faiss: the closed loop sends one query at a time, and faiss's threads
    spin-wait for each other (a single 20k-node search took 30 ms with 2 threads on a busy 2-core
    machine, 0.09 ms with 1). Called before every search: torch shares the OpenMP runtime and resets
    its thread count when it runs a parallel op."""
    global _faiss
    if _faiss is None:
        try:
            import faiss
            _faiss = faiss
        except ImportError:
            return
    _faiss.omp_set_num_threads(1)


_faiss = None
