"""Collection: determinism across workers, resume after a kill, corrupt files named, CLI errors."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from collect.core import CollectConfig, collect
from collect.dataset import DatasetError, open_dataset

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "collect" / "pointmass.py"


def _cfg(**kw):
    base = dict(task="pointmass-cmaze", n=1200, seed=3, shard_frames=200)
    base.update(kw)
    return CollectConfig(**base)


def _arrays(ds):
    return {"images": np.asarray(ds.images), "states": ds.states, "actions": ds.actions, "episodes": ds.episodes}


def _assert_same(a, b):
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = collect(_cfg(workers=1), out=tmp_path_factory.mktemp("ref") / "ds", progress=False)
    return out, _arrays(open_dataset(out, verify=True))


def test_dataset_contents(reference):
    out, a = reference
    ds = open_dataset(out)
    meta = ds.meta
    assert meta["complete"] and meta["task"] == "pointmass-cmaze" and meta["seed"] == 3
    assert len(ds) == 1200 and ds.images.shape == (1200, 64, 64, 3) and ds.images.dtype == np.uint8
    assert len(ds.episodes) == 24 and set(np.unique(ds.episode_id)) == set(range(24))
    # actions: NaN exactly at every episode's last frame
    last = ds.episodes[:, 1] + ds.episodes[:, 2] - 1
    assert np.all(np.isnan(ds.actions[last])) and not np.any(np.isnan(np.delete(ds.actions, last, 0)))
    # the split is by episode, ~10% validation, disjoint
    tr, va = set(ds.frames("train")), set(ds.frames("val"))
    assert not tr & va and len(tr) + len(va) == len(ds) and 0.05 < len(va) / len(ds) < 0.15
    # states follow images: consecutive frames are close, episodes are independent
    step = np.linalg.norm(np.diff(ds.states[:50, :2], axis=0), axis=1)
    assert step.max() < 0.04
    for f in ("preview.gif", "coverage.png"):
        assert (out / f).stat().st_size > 1000
    # random frame access through the memmap matches the arrays
    idx = np.array([5, 1199, 0, 600, 601])
    np.testing.assert_array_equal(ds.images[idx], a["images"][idx])
    np.testing.assert_array_equal(ds.images[1199], a["images"][1199])


def test_two_workers_same_data(reference, tmp_path):
    out = collect(_cfg(workers=2), out=tmp_path / "w2", progress=False)
    _assert_same(reference[1], _arrays(open_dataset(out)))


def test_killed_then_resumed_equals_uninterrupted(reference, tmp_path):
    for attempt in range(3):  # on a loaded machine the collector may finish before the kill lands: again
        out = tmp_path / f"killed{attempt}"
        cmd = [sys.executable, str(SCRIPT), "--task", "pointmass-cmaze", "--n", "1200", "--seed", "3",
               "--shard-frames", "200", "--out", str(out)]
        # its own process group: the kill takes the collector's worker processes too (killed alone, the parent
        # left them asleep after the test, and one could still be writing while the resume ran)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.time() + 120
        while not (out / "shards" / "shard_00001").exists():  # kill once some, not all, shards are written
            assert time.time() < deadline and proc.poll() is None, "collector ended before it could be killed"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        written = sorted(p.name for p in (out / "shards").iterdir() if not p.name.startswith("."))
        if len(written) < 6:
            break
    assert 0 < len(written) < 6, written
    # a half-written shard left by a kill never counts as data
    (out / "shards" / ".shard_00005.tmp-999").mkdir(exist_ok=True)
    with pytest.raises(DatasetError, match="missing shard"):
        open_dataset(out)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert not list((out / "shards").glob(".shard_*"))
    _assert_same(reference[1], _arrays(open_dataset(out, verify=True)))


def test_refuses_to_mix_datasets(reference, tmp_path):
    out = tmp_path / "mix"
    collect(_cfg(n=200), out=out, progress=False)
    for kw, word in ((dict(seed=4), "seed"), (dict(task="pointmass-open"), "task"), (dict(image_size=32), "image_size")):
        with pytest.raises(ValueError, match=word):
            collect(_cfg(n=200, **kw), out=out, progress=False)
    collect(_cfg(n=200, seed=4, overwrite=True), out=out, progress=False)
    assert json.loads((out / "meta.json").read_text())["seed"] == 4


def _copy(src, dst):
    import shutil
    shutil.copytree(src, dst)
    return dst


def test_truncated_shard_named(reference, tmp_path):
    out = _copy(reference[0], tmp_path / "t")
    f = out / "shards" / "shard_00002" / "images.npy"
    with open(f, "r+b") as h:
        h.truncate(f.stat().st_size - 100)
    with pytest.raises(DatasetError, match=str(f)):
        open_dataset(out)


def test_corrupt_header_and_bytes_named(reference, tmp_path):
    out = _copy(reference[0], tmp_path / "c")
    f = out / "shards" / "shard_00001" / "states.npy"
    raw = bytearray(f.read_bytes())
    raw[:6] = b"garbag"
    f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=str(f)):
        open_dataset(out)
    out2 = _copy(reference[0], tmp_path / "c2")
    g = out2 / "shards" / "shard_00003" / "images.npy"
    raw = bytearray(g.read_bytes())
    raw[-10] ^= 0xFF  # same size, valid header: only the checksum can tell
    g.write_bytes(bytes(raw))
    open_dataset(out2)  # cheap checks pass
    with pytest.raises(DatasetError, match=str(g)):
        open_dataset(out2, verify=True)


def test_missing_files_named(reference, tmp_path):
    out = _copy(reference[0], tmp_path / "m")
    (out / "shards" / "shard_00000" / "actions.npy").unlink()
    with pytest.raises(DatasetError, match="actions.npy"):
        open_dataset(out)
    with pytest.raises(DatasetError, match="no meta.json"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="no such"):
        open_dataset(tmp_path / "nowhere")


@pytest.mark.parametrize("args,msg", [
    (["--n", "0"], "--n must be a positive"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--task", "pointmass-moon"], "known tasks"),
    (["--n", "ten"], "--n"),
])
def test_cli_rejects_bad_arguments(tmp_path, args, msg):
    r = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "x")] + args,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert msg in (r.stderr + r.stdout)
    assert "Traceback" not in r.stderr


def test_frame_pairs_dataset(reference):
    from collect.torch_data import FramePairs

    ds = open_dataset(reference[0])
    pairs = FramePairs(ds, split="train", max_offset=3, seed=0)
    xa, xb, offset, same = pairs[0]
    assert xa.shape == (64, 64, 3) and xa.dtype == np.uint8
    labels = np.array([pairs[i][3] for i in range(200)])
    offs = np.array([pairs[i][2] for i in range(200)])
    assert 0.3 < labels.mean() < 0.7  # balanced positives / negatives
    assert np.all((offs[labels == 1] >= 1) & (offs[labels == 1] <= 3))
    np.testing.assert_array_equal(FramePairs(ds, "train", 3, seed=0)[17][1], pairs[17][1])


def test_atomic_write_leaves_old_file_and_no_temporary_on_error(tmp_path):
    from collect import atomic
    p = atomic.write_json(tmp_path / "a.json", {"x": 1})
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert json.loads(p.read_text()) == {"x": 1}
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.json"]


def test_a_larger_collection_grows_from_a_smaller_ones_shards(tmp_path):
    """--grow-from links the shards a smaller data set of the same seed already has: the larger set is the
    same bytes as one collected from nothing; another seed's set is refused, naming the difference; the
    closed loop finds the largest smaller set beside its data folder."""
    from collect.core import CollectConfig, collect
    from collect.errors import CollectError
    from eval.closed_loop import smaller_data_set

    kw = dict(task="pointmass-open", episode_length=10, shard_frames=20, workers=1)
    small = collect(CollectConfig(n=60, seed=4, **kw), out=tmp_path / "pointmass-open-n60-s4", progress=False)
    grown = collect(CollectConfig(n=100, seed=4, grow_from=small, **kw), out=tmp_path / "pointmass-open-n100-s4",
                    progress=False)
    fresh = collect(CollectConfig(n=100, seed=4, **kw), out=tmp_path / "fresh", progress=False)
    files = lambda d: sorted((p.relative_to(d), p.read_bytes()) for p in (d / "shards").rglob("*") if p.is_file())
    assert len(files(grown)) == len(files(fresh)) == 5 * 5 and files(grown) == files(fresh)
    shard0 = "shards/shard_00000/images.npy"
    assert (grown / shard0).stat().st_ino == (small / shard0).stat().st_ino  # linked, not collected again
    with pytest.raises(CollectError, match=r"--grow-from: .* is another collection \(seed: 4 there, 5 here\)"):
        collect(CollectConfig(n=100, seed=5, grow_from=small, **kw), out=tmp_path / "other", progress=False)
    assert smaller_data_set(tmp_path / "pointmass-open-n200-s4", 200) == grown
    # a source shard whose bytes no longer match its crc32 is collected again, not linked
    bad = small / "shards" / "shard_00001" / "actions.npy"
    raw = bytearray(bad.read_bytes())
    raw[-1] ^= 0xFF
    bad.write_bytes(bytes(raw))
    regrown = collect(CollectConfig(n=100, seed=4, grow_from=small, **kw), out=tmp_path / "regrown", progress=False)
    assert files(regrown) == files(fresh)
    assert (regrown / "shards/shard_00001/actions.npy").stat().st_ino != bad.stat().st_ino
    assert (regrown / shard0).stat().st_ino == (small / shard0).stat().st_ino
    assert smaller_data_set(tmp_path / "pointmass-open-n80-s4", 80) == small
    assert smaller_data_set(tmp_path / "pointmass-open-n50-s4", 50) is None
