"""The Ray backends on a real Ray cluster on this machine (`ray start --head` on 127.0.0.1, 2 CPUs: the
head and its worker processes):
collection byte-identical to the local backend, a worker killed mid-shard retried with no partial
shard left, a leaderboard sweep whose result files equal a local run's, and the error without ray.

Loopback only: Ray maps 127.0.0.1 to the machine's interface address unless
RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, and with that set a second `ray start` node cannot join, so the
cluster is one head node (its raylet runs the worker processes) and no traffic leaves 127.0.0.1.
The cluster is started once per module; the fixture's teardown stops its processes by pid (found by
its temp dir and port), so no other Ray on the machine is touched."""
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

# Loopback only (see the module note). Ray reads this when it is imported, so it is set before any
# import of ray in this process; the CLI subprocesses get it through the cluster's environment.
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

from collect.core import CollectConfig, CollectError, collect, main_for_task
from collect.dataset import ARRAYS, open_dataset, shard_name
from sim.optional import MissingExtraError

ROOT = Path(__file__).resolve().parents[1]
FRAMES, SEED, SHARD_FRAMES = 1000, 5, 200  # pointmass-open: 50-frame episodes, 4 per shard, 5 shards
N_SHARDS = 5


def _cfg(**kw):
    return CollectConfig(**{**dict(task="pointmass-open", n=FRAMES, seed=SEED, shard_frames=SHARD_FRAMES), **kw})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_cli() -> str:
    exe = Path(sys.executable).with_name("ray")
    return str(exe) if exe.exists() else shutil.which("ray")


def _cluster_pids(temp_dir: Path, port: int) -> list[int]:
    """The processes of this module's cluster: those whose command line names its temp dir or its
    port (GCS, raylets, monitors, client server), and their descendants (agents, workers)."""
    parent, roots = {}, set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state, ppid = (d / "stat").read_text().rsplit(")", 1)[1].split()[:2]
        except (OSError, ValueError):
            continue
        if state == "Z":  # already dead, waiting to be reaped
            continue
        parent[int(d.name)] = int(ppid)
        if str(temp_dir) in cmd or f":{port} " in cmd + " ":
            roots.add(int(d.name))
    found, grew = set(roots), True
    while grew:
        kids = {p for p, pp in parent.items() if pp in found and p not in found}
        found |= kids
        grew = bool(kids)
    found.discard(os.getpid())
    return sorted(found)


def _stop(temp_dir: Path, port: int) -> None:
    """`ray stop --force` for this cluster only: SIGKILL its processes by pid (`ray stop` would stop
    every Ray on the machine, other users' included)."""
    deadline = time.time() + 15
    while (pids := _cluster_pids(temp_dir, port)) and time.time() < deadline:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.3)


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    tmp = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # short: Ray's socket paths have a length limit
    port = _free_port()
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32),  # recent Ray: token authentication by default
               RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")  # loopback only
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN",)}
    try:
        r = subprocess.run([_ray_cli(), "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                            "--include-dashboard=false", "--num-cpus", "2", "--temp-dir", str(tmp / "r"),
                            "--disable-usage-stats"], env=env, capture_output=True, text=True, timeout=180)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        for k in saved:  # for the drivers in this process
            os.environ[k] = env[k]
        ray.init(address=f"127.0.0.1:{port}")
        nodes = [n for n in ray.nodes() if n["Alive"]]
        assert [n["NodeManagerAddress"] for n in nodes] == ["127.0.0.1"], nodes
        assert ray.cluster_resources()["CPU"] == 2
        ray.shutdown()
        yield SimpleNamespace(address=f"127.0.0.1:{port}", env=env, tmp=tmp)
    finally:
        try:
            import ray as _ray
            _ray.shutdown()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            _stop(tmp, port)
            assert not _cluster_pids(tmp, port), "processes of the test cluster survived"
            shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def local_ds(tmp_path_factory):
    return collect(_cfg(), out=tmp_path_factory.mktemp("local") / "ds", progress=False)


def _assert_same_shards(a: Path, b: Path, n: int = N_SHARDS):
    for i in range(n):
        for f in [f"{x}.npy" for x in ARRAYS] + ["shard.json"]:
            pa, pb = a / "shards" / shard_name(i) / f, b / "shards" / shard_name(i) / f
            assert pa.read_bytes() == pb.read_bytes(), f"{shard_name(i)}/{f} differs"
    assert sorted(p.name for p in (b / "shards").iterdir()) == [shard_name(i) for i in range(n)]


# ---- collection -----------------------------------------------------------------------------
def test_ray_collection_equals_local_byte_for_byte(cluster, local_ds, tmp_path):
    out = tmp_path / "ray"
    r = subprocess.run([sys.executable, str(ROOT / "collect" / "pointmass.py"), "--task", "pointmass-open",
                        "--n", str(FRAMES), "--seed", str(SEED), "--shard-frames", str(SHARD_FRAMES), "--out", str(out),
                        "--backend", "ray", "--address", cluster.address], env=cluster.env, cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"{FRAMES}/{FRAMES}" in r.stderr  # the progress bar counted every shard's frames
    _assert_same_shards(local_ds, out)
    a, b = open_dataset(local_ds), open_dataset(out, verify=True)
    for k in ("states", "actions", "episodes"):
        assert getattr(a, k).tobytes() == getattr(b, k).tobytes(), k
    assert np.asarray(a.images).tobytes() == np.asarray(b.images).tobytes()
    meta = b.meta
    assert meta["complete"] and meta["n_shards"] == N_SHARDS and len(b) == FRAMES
    assert meta["config"]["backend"] == "ray" and meta["config"]["address"] == cluster.address
    assert a.meta["config"]["backend"] == "local"
    shard_invalid = sum(json.loads((p / "shard.json").read_text())["invalid_episodes"] for p in b.shard_paths)
    assert meta["invalid_episodes"] == a.meta["invalid_episodes"] == shard_invalid


def test_worker_killed_mid_shard_is_retried(cluster, local_ds, tmp_path, monkeypatch, capsys):
    """Resume a local data set with the ray backend (allowed: the backend is no part of the data set's
    identity) while the first attempt at shard 2 kills its worker mid-write (collect.ray_backend's test
    hook): Ray retries it, the data end byte-identical, and the dead attempt's temporary directory is gone."""
    out = tmp_path / "resumed"
    shutil.copytree(local_ds, out)
    for i in range(1, N_SHARDS):
        shutil.rmtree(out / "shards" / shard_name(i))
    marker = tmp_path / "crashed"
    monkeypatch.setenv("PLAN2VEC_TEST_CRASH_SHARD", f"2:{marker}")
    collect(_cfg(backend="ray", address=cluster.address), out=out, progress=True)
    died_in = Path(marker.read_text())  # the file the dead attempt had fsync'd when it died
    assert died_in.name == "images.npy" and died_in.parent.parent == (out / "shards").resolve()
    assert died_in.parent.name.startswith(".shard_00002.tmp-")
    assert not died_in.parent.exists()  # the leftover was removed (clean_temporaries at the end)
    assert not list((out / "shards").glob(".*"))
    _assert_same_shards(local_ds, out)
    ds = open_dataset(out, verify=True)
    assert ds.meta["complete"] and ds.meta["config"]["backend"] == "ray"
    assert ds.meta["invalid_episodes"] == open_dataset(local_ds).meta["invalid_episodes"]
    err = capsys.readouterr().err
    assert f"{SHARD_FRAMES}/{FRAMES}" in err and f"{FRAMES}/{FRAMES}" in err  # resumed at shard 1, finished


def test_shard_that_fails_for_good_is_a_clear_error_and_keeps_the_rest(cluster, tmp_path, monkeypatch):
    """Every attempt at shard 1 kills its worker: after the retries the collection stops with an error
    naming the shard (not a Ray traceback); the shards finished before stay on disk, and the same
    command without the fault resumes and completes the data set."""
    from collect.core import CollectError
    out = tmp_path / "ds"
    monkeypatch.setenv("PLAN2VEC_TEST_CRASH_SHARD", "1:always")
    with pytest.raises(CollectError, match=r"shard 1 failed on Ray after 3 retries.*run the same command again"):
        collect(_cfg(backend="ray", address=cluster.address), out=out, progress=False)
    assert not (out / "shards" / shard_name(1)).exists()
    monkeypatch.delenv("PLAN2VEC_TEST_CRASH_SHARD")
    collect(_cfg(backend="ray", address=cluster.address), out=out, progress=False)
    assert open_dataset(out, verify=True).meta["complete"]


# ---- leaderboard sweep ----------------------------------------------------------------------
SWEEP = ["--tasks", "pointmass-open", "--seeds", "0", "1", "--methods", "oracle", "random", "--servos", "oracle",
         "--frames", "600", "--episodes", "3", "--no-ablations", "--n-boot", "100", "--no-progress"]
VOLATILE = {"plan_ms", "localise_ms", "servo_ms", "plan_ms_all", "plan_ms_episode", "data", "run", "inverse_model",
            "threads"}  # timings, paths, thread counts (Ray jobs: 1 CPU)


def _results(root: Path) -> dict[str, list[dict]]:
    """{'<method>--<servo>--seed<s>': records} read from the records (file names are hashes)."""
    out = {}
    for p in sorted((root / "pointmass-open").glob("*.jsonl")):
        recs = [{k: v for k, v in json.loads(l).items() if k not in VOLATILE} for l in p.read_text().splitlines()]
        out[f"{recs[0]['method']}--{recs[0]['servo']}--seed{recs[0]['seed']}"] = recs
        assert p.stem.endswith(recs[0]["result_key"])
    return out


def test_leaderboard_sweep_on_ray_equals_local(cluster, tmp_path):
    from eval.leaderboard import main

    ray_dir, loc_dir = tmp_path / "ray", tmp_path / "local"
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "leaderboard.py"), "--run", "--backend", "ray",
                        "--address", cluster.address, "--root", str(ray_dir), "--results", str(ray_dir / "results"),
                        "--out", str(ray_dir / "lb"), *SWEEP], env=cluster.env, cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    local = ["--run", "--root", str(loc_dir), "--results", str(loc_dir / "results"), "--out", str(loc_dir / "lb"), *SWEEP]
    main(local)
    # each job counts the results it evaluated (oracle and random, oracle servo); resumed, it reuses them all
    assert [j["evaluated"] for j in json.loads((loc_dir / "lb" / "run_timings.json").read_text())["jobs"].values()] == [2, 2]
    assert not (loc_dir / "lb" / "run_timings.partial.json").exists()  # the finished run's timings are in
    main(local)
    again = json.loads((loc_dir / "lb" / "run_timings.json").read_text())["runs"][-1]["jobs"]
    assert [j["evaluated"] for j in again.values()] == [0, 0]
    a, b = _results(loc_dir / "results"), _results(ray_dir / "results")
    assert sorted(b) == sorted(f"{m}--oracle--seed{s}" for m in ("oracle", "random") for s in (0, 1))
    assert a == b  # every record, success and distances included, apart from timings and paths
    assert all(len(v) == 3 for v in b.values())
    succ = {k: [x["success"] for x in v] for k, v in b.items()}
    assert sum(succ["oracle--oracle--seed0"]) >= sum(succ["random--oracle--seed0"]), succ
    data = "data/pointmass-open-n600-s0"
    _assert_same_shards(loc_dir / data, ray_dir / data, 1)
    # it did run on Ray: the data set's shards as Ray tasks, every job a 1-CPU Ray task
    assert json.loads((ray_dir / data / "meta.json").read_text())["config"]["backend"] == "ray"
    assert json.loads((loc_dir / data / "meta.json").read_text())["config"]["backend"] == "local"
    for s in (0, 1):
        cfg = lambda d: next(c for c in (json.loads(p.read_text())["config"] for p in (d / "results" / "pointmass-open")
                                         .glob("random--oracle--*.summary.json")) if c["seed"] == s)
        assert cfg(ray_dir)["threads"] == 1 and cfg(loc_dir)["threads"] == 2
    timings = json.loads((ray_dir / "lb" / "run_timings.json").read_text())
    assert sorted(timings["jobs"]) == ["pointmass-open/seed0", "pointmass-open/seed1"]
    assert timings["config"]["backend"] == "ray"
    rows = json.loads((ray_dir / "lb" / "leaderboard.json").read_text())["rows"]
    assert {(x["method"], tuple(x["seeds"])) for x in rows} == {("oracle", (0, 1)), ("random", (0, 1))}
    lrows = json.loads((loc_dir / "lb" / "leaderboard.json").read_text())["rows"]
    assert [x["success"]["mean"] for x in rows] == [x["success"]["mean"] for x in lrows]


def test_ablation_jobs_wait_for_the_job_that_makes_their_inverse_model():
    from eval.leaderboard import _waits_for

    jobs = [("open", 0, "", None), ("open", 1, "", None),  # default jobs
            ("cmaze", 0, "rgt", None), ("cmaze", 0, "soft", None), ("open", 0, "rgt", None), ("open", 1, "d2", None)]
    assert _waits_for(jobs) == [None, None, None, 2, 0, 1]


# ---- without ray ----------------------------------------------------------------------------
def test_without_ray_the_error_names_the_extra(tmp_path, monkeypatch):
    from eval.leaderboard import LeaderboardConfig, run_grid

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    hint = 'pip install -e ".[ray]"'
    with pytest.raises(MissingExtraError, match=r"--backend ray.*'ray'.*\.\[ray\]"):
        collect(_cfg(backend="ray"), out=tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()  # refused before touching --out
    with pytest.raises(SystemExit, match=r"error: .*\.\[ray\]"):
        main_for_task("pointmass-open", argv=["--n", "100", "--backend", "ray", "--out", str(tmp_path / "y")])
    with pytest.raises(SystemExit) as e:
        run_grid(LeaderboardConfig(run=True, backend="ray", tasks=("pointmass-open",), seeds=(0,), ablations=False,
                                   root=tmp_path / "lb", results=tmp_path / "lb" / "results"))
    assert hint in str(e.value) and not (tmp_path / "lb").exists()
    # the local backend needs no ray
    with pytest.raises(CollectError, match="--address is for --backend ray"):
        collect(_cfg(address="127.0.0.1:1"), out=tmp_path / "z", progress=False)


def test_help_documents_the_backend(capsys):
    with pytest.raises(SystemExit):
        main_for_task("pointmass-open", argv=["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--backend {local,ray}" in text and "one Ray task per shard" in text and "--address" in text
