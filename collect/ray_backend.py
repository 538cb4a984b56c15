"""The `ray` backend of the collector (`--backend ray [--address ADDR]`, docs/RAY.md).

The shards still to do run as Ray tasks, one per shard (`num_cpus=1`), each calling the very
`collect.shard_worker.collect_shard` the local backend calls: episode i depends on the master seed and
i only, so the data are byte-identical to the local backend's, whatever node runs which shard.
A worker that dies mid-shard (machine lost, OOM kill) is retried by Ray (`MAX_RETRIES`); the dead
attempt's half-written temporary shard directory never counts as data (`write_shard` renames a
complete directory into place) and `collect()` removes such leftovers at its end.
Every node must see the output folder at the same path (a shared filesystem) and have this package
and the `ray` extra installed. Ray is imported only when this backend is used.
"""
from __future__ import annotations

import os
from typing import Iterable, Iterator

from collect.errors import CollectError
from collect.shard_worker import collect_shard

MAX_RETRIES = 3  # attempts after the first, per shard, when its worker process dies
CRASH_ENV = "PLAN2VEC_TEST_CRASH_SHARD"  # test hook, see _crash_for_test


def connect(address: str | None = None):
    """(ray module, whether this call started the connection). Joins the cluster at `address`; without
    one, `ray.init()`: the cluster in RAY_ADDRESS or the latest `ray start` on this machine, else a new
    local instance. An already connected process (e.g. eval/leaderboard.py's driver) is reused."""
    from sim.optional import require
    ray = require("ray", "ray", "collection with --backend ray")
    if ray.is_initialized():
        return ray, False
    ray.init(address=address, log_to_driver=True)
    return ray, True


def _crash_for_test(shard: int) -> None:
    """Test hook (tests/test_ray.py), inert unless PLAN2VEC_TEST_CRASH_SHARD="<shard>:<marker file>"
    is set: the first attempt at that shard kills its own worker process (`os._exit`) right after the
    first array file of its temporary shard directory is on disk, as a lost machine would; it writes the
    marker first, so the retried attempt runs normally."""
    spec = os.environ.get(CRASH_ENV)
    if not spec:
        return
    index, _, marker = spec.partition(":")
    if int(index) != shard or (marker != "always" and os.path.exists(marker)):
        return  # marker "always": every attempt dies (a shard that fails for good)
    real_fsync = os.fsync

    def fsync_then_die(fd):  # write_shard fsyncs every array file it writes
        real_fsync(fd)
        if marker != "always":
            with open(marker, "w") as f:
                f.write(os.path.realpath(f"/proc/self/fd/{fd}"))
        os._exit(1)

    os.fsync = fsync_then_die


def _shard_task(*args):
    _crash_for_test(args[4])
    return collect_shard(*args)


def run_shards(shard_args: Iterable[tuple], address: str | None = None) -> Iterator[tuple[int, int, int]]:
    """Run `collect_shard(*a)` for every `a` as a Ray task; yields (shard, frames, invalid episodes)
    as shards finish (in completion order, for the progress bar)."""
    ray, started = connect(address)
    opts = dict(num_cpus=1, max_retries=MAX_RETRIES)
    if os.environ.get(CRASH_ENV):  # the driver's test hook reaches the workers of any cluster
        opts["runtime_env"] = {"env_vars": {CRASH_ENV: os.environ[CRASH_ENV]}}
    task = ray.remote(**opts)(_shard_task)
    pending = []
    try:
        shard_args = list(shard_args)
        pending = [task.remote(*a) for a in shard_args]
        shard_of = {ref: a[4] for ref, a in zip(pending, shard_args)}
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except (ray.exceptions.RayError, OSError, ValueError, RuntimeError) as e:
                    last = (str(e).strip().splitlines() or [type(e).__name__])[-1]
                    raise CollectError(f"shard {shard_of[ref]} failed on Ray after {MAX_RETRIES} retries "
                                       f"({type(e).__name__}: {last}); the finished shards are kept: run "
                                       "the same command again to resume") from None
    finally:
        for ref in pending:  # interrupted, or a shard failed for good: stop the rest
            ray.cancel(ref)
        if started:
            ray.shutdown()
