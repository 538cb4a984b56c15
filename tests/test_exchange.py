"""Data-set exchange: ours -> Minari / npz -> ours byte for byte, foreign image data sets, bad input named."""
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import run_python

import sim
from collect.core import CollectConfig, collect
from collect.dataset import DatasetError, open_dataset
from collect.exchange import ExchangeConfig, ExchangeError, export_npz, import_npz, run

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "collect" / "export.py"
TINY_TRAIN = ["--local-metric.steps", "60", "--local-metric.val-pairs", "500", "--vi.eval-pairs", "100",
              "--vi.eval-every", "2", "--vi.updates", "30", "--no-figures", "--no-progress"]

@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """A private Minari root for the module: nothing touches ~/.minari or the network. Skips where
    Minari's HDF5 storage is not installed (the npz tests still run)."""
    pytest.importorskip("h5py", reason="the Minari tests need Minari's HDF5 storage: pip install 'minari[hdf5]'")
    root = tmp_path_factory.mktemp("minari")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    yield root
    if old is None:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    else:
        os.environ["MINARI_DATASETS_PATH"] = old


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """300 frames of pointmass-open: 6 episodes of 50 in 3 shards."""
    return collect(CollectConfig(task="pointmass-open", n=300, seed=1, shard_frames=100),
                   out=tmp_path_factory.mktemp("src") / "ds", progress=False)


def _cli(*args, ok=True):
    return run_python([SCRIPT, *args], ok=ok, timeout=300)


def _shard_files(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / "shards").rglob("*")) if p.is_file()}


def _assert_identical(a: Path, b: Path, n_imports: int = 1):
    fa, fb = _shard_files(a), _shard_files(b)
    assert sorted(fa) == sorted(fb) and len(fa) == 3 * 5  # 3 shards x (4 arrays + shard.json)
    for name in fa:
        assert fa[name] == fb[name], name
    ma, mb = json.loads((a / "meta.json").read_text()), json.loads((b / "meta.json").read_text())
    imported = mb.pop("imported")
    assert len(imported) == n_imports + len(ma.pop("imported", []))
    assert ma == mb  # every field of the original, timestamps and command line included
    open_dataset(b, verify=True)


def test_npz_round_trip_is_byte_identical(source, tmp_path):
    _cli(source, "--to", "npz", "--file", tmp_path / "ds.npz")
    with np.load(tmp_path / "ds.npz", allow_pickle=False) as z:  # OGBench's keys and conventions
        assert {"observations", "actions", "terminals", "states"} <= set(z.files)
        ds = open_dataset(source)
        np.testing.assert_array_equal(z["observations"], np.asarray(ds.images))
        np.testing.assert_array_equal(z["states"], ds.states)
        ends = np.flatnonzero(z["terminals"])
        assert z["terminals"].dtype == np.float32 and list(ends) == list(ds.episodes[:, 1] + ds.episodes[:, 2] - 1)
        assert np.array_equal(np.flatnonzero(np.isnan(z["actions"][:, 0])), ends)
    out = tmp_path / "back"
    report = _cli(out, "--from", "npz", "--file", tmp_path / "ds.npz").stdout
    assert "imported 300 frames, 6 episodes of pointmass-open" in report
    _assert_identical(source, out)
    assert (out / "preview.gif").stat().st_size > 1000 and (out / "coverage.png").stat().st_size > 1000
    # uncompressed too, and a second trip keeps the import history
    export_npz(out, tmp_path / "raw.npz", compress=False)
    assert (tmp_path / "raw.npz").stat().st_size > 300 * 64 * 64 * 3
    import_npz(tmp_path / "raw.npz", tmp_path / "again")
    _assert_identical(source, tmp_path / "again", n_imports=2)


def test_minari_round_trip_is_byte_identical(source, minari_root, tmp_path):
    import minari
    _cli(source, "--to", "minari", "--dataset-id", "plan2vec/test/tiny-v0")
    d = minari.load_dataset("plan2vec/test/tiny-v0")
    ds = open_dataset(source)
    assert d.total_episodes == 6 and d.total_steps == 6 * 49
    assert d.env_spec.id == "plan2vec/pointmass-open-v1" and d.observation_space.shape == (64, 64, 3)
    ep = d[2]
    first, length = ds.episodes[2, 1], ds.episodes[2, 2]
    np.testing.assert_array_equal(ep.observations, ds.images[first:first + length])  # raw, not JPEG
    np.testing.assert_array_equal(ep.actions, ds.actions[first:first + length - 1])
    np.testing.assert_array_equal(ep.infos["state"], ds.states[first:first + length])
    assert ep.truncations.sum() == 1 and ep.truncations[-1] and not ep.terminations.any()
    seeds = [m["seed"] for m in d.storage.get_episode_metadata(range(6))]
    assert seeds == list(ds.episodes[:, 3])
    env = d.recover_environment()  # the recorded seed replays the episode's first frame
    np.testing.assert_array_equal(env.reset(seed=seeds[2])[0], ep.observations[0])
    env.close()
    out = tmp_path / "back"
    run(ExchangeConfig(data=out, from_="minari", dataset_id="plan2vec/test/tiny-v0"))
    _assert_identical(source, out)
    assert not [p for p in minari_root.iterdir() if p.name.startswith(".")]  # no temporary root left


def _foreign_minari(dataset_id, lengths, dict_obs=False):
    """A Minari image data set written by someone else: no plan2vec block, no env, no seeds, no states."""
    import inspect

    import minari
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer
    rng = np.random.default_rng(0)
    img = spaces.Box(0, 255, (32, 32, 3), np.uint8)
    obs_space = spaces.Dict({"pixels": img, "level": spaces.Box(0, 1, (1,))}) if dict_obs else img
    buffers = []
    for i, n in enumerate(lengths):
        o = rng.integers(0, 256, (n + 1, 32, 32, 3), dtype=np.uint8)
        buffers.append(EpisodeBuffer(id=i, observations={"pixels": o, "level": np.zeros((n + 1, 1))} if dict_obs else o,
                                     actions=rng.uniform(-1, 1, (n, 3)).astype(np.float32), rewards=np.zeros(n),
                                     terminations=np.zeros(n, bool), truncations=np.arange(n) == n - 1))
    params = inspect.signature(minari.create_dataset_from_buffers).parameters
    lossless = {"jpeg_encoding": False} if "jpeg_encoding" in params else {}  # older Minari never encodes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=obs_space,
                                           action_space=spaces.Box(-1, 1, (3,), np.float32), **lossless)
    return buffers


def test_foreign_minari_image_data_set(minari_root, tmp_path):
    lengths = [7, 9, 8] * 4  # 12 episodes of varying length: 11 training, 1 validation
    buffers = _foreign_minari("elsewhere/pixels-v0", lengths)
    out = run(ExchangeConfig(data=tmp_path / "imp", from_="minari", dataset_id="elsewhere/pixels-v0"))
    assert "episodes of unknown" in out
    ds = open_dataset(tmp_path / "imp", verify=True)
    m = ds.meta
    assert m["task"] == "unknown" and m["seed"] is None and m["episode_length"] is None
    assert m["episode_lengths"] == [8, 10] and m["image_size"] == 32 and m["action_dim"] == 3 and m["state_dim"] == 0
    assert {"task", "seed", "policy", "states", "episode_seeds"} <= set(m["unknown"])
    assert m["minari_dataset_id"] == "elsewhere/pixels-v0"
    assert list(ds.episodes[:, 2]) == [n + 1 for n in lengths] and set(ds.episodes[:, 3]) == {-1}
    assert len(ds.frames("val")) == lengths[9] + 1  # episode 9 is validation
    e = ds.episode_frames(4)
    np.testing.assert_array_equal(ds.images[e], buffers[4].observations)
    np.testing.assert_array_equal(ds.actions[e[:-1]], buffers[4].actions)
    assert np.isnan(ds.actions[e[-1]]).all()
    # dict observations: the image is picked by key, and the error says how
    _foreign_minari("elsewhere/dict-v0", [5, 6], dict_obs=True)
    with pytest.raises(ExchangeError, match="--obs-key"):
        run(ExchangeConfig(data=tmp_path / "d", from_="minari", dataset_id="elsewhere/dict-v0"))
    run(ExchangeConfig(data=tmp_path / "d", from_="minari", dataset_id="elsewhere/dict-v0", obs_key="pixels"))
    assert len(open_dataset(tmp_path / "d")) == 13


def _moving_dot(n_episodes=30, length=20):
    """Images made by hand: a dot on a random walk, one trajectory per episode."""
    rng = np.random.default_rng(0)
    imgs = np.zeros((n_episodes * length, 64, 64, 3), np.uint8)
    r, c = np.ogrid[:64, :64]
    for e in range(n_episodes):
        p = rng.uniform(8, 56, 2)
        for t in range(length):
            p = np.clip(p + rng.normal(0, 2, 2), 4, 60)
            imgs[e * length + t][(r - p[0]) ** 2 + (c - p[1]) ** 2 < 9] = (255, 200, 0)
    terminals = np.zeros(len(imgs), np.float32)
    terminals[length - 1::length] = 1
    return imgs, terminals


def test_hand_made_npz_trains(tmp_path):
    imgs, terminals = _moving_dot()
    np.savez(tmp_path / "hand.npz", observations=imgs, terminals=terminals)
    report = _cli(tmp_path / "ds", "--from", "npz", "--file", tmp_path / "hand.npz").stdout
    assert "imported 600 frames, 30 episodes of unknown" in report and "unknown: task" in report
    ds = open_dataset(tmp_path / "ds")
    assert ds.meta["episode_length"] == 20 and ds.states.shape == (600, 0) and ds.actions.shape == (600, 0)
    assert len(ds.frames("val")) == 3 * 20
    run_dir = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "plan2vec.train", "--data", str(tmp_path / "ds"), "--out", str(run_dir),
                        *TINY_TRAIN], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["task"] == "unknown" and summary["n_frames"] == 600 and summary["steps"] == 30
    assert 0 <= summary["graph_planning_success"]["success"] <= 1
    assert json.loads((run_dir / "local_metric.json").read_text())["val_auc"] > 0.7  # the dot's motion is learnt
    assert np.load(run_dir / "node_latents.npy").shape[0] == summary["n_nodes"]


def test_ogbench_npz_conventions(tmp_path):
    imgs, terminals = _moving_dot(3, 5)
    actions = np.ones((15, 2), np.float32)
    qpos, qvel = np.zeros((15, 2)), np.ones((15, 2))
    np.savez_compressed(tmp_path / "og.npz", observations=imgs, actions=actions, terminals=terminals,
                        qpos=qpos, qvel=qvel)
    import_npz(tmp_path / "og.npz", tmp_path / "ds", task="pointmass-open")
    ds = open_dataset(tmp_path / "ds")
    assert ds.meta["task"] == "pointmass-open" and ds.meta["states_from"] == "qpos + qvel"
    np.testing.assert_array_equal(ds.states, np.c_[qpos, qvel].astype(np.float32))
    assert np.isnan(ds.actions[4::5]).all() and (np.delete(ds.actions, [4, 9, 14], 0) == 1).all()
    assert "task" not in ds.meta["unknown"] and ds.meta["task_description"]


def test_bad_input_is_named(source, minari_root, tmp_path):
    imgs, terminals = _moving_dot(2, 4)
    cases = {
        "noobs.npz": dict(images=imgs),
        "float.npz": dict(observations=imgs.astype(np.float32)),
        "cut.npz": dict(observations=imgs, terminals=np.r_[terminals[:-1], 0]),
        "rows.npz": dict(observations=imgs, actions=np.zeros((3, 2))),
    }
    for name, arrays in cases.items():
        np.savez(tmp_path / name, **arrays)
    messages = {"noobs.npz": "no 'observations'", "float.npz": "uint8", "cut.npz": "not terminal",
                "rows.npz": "'actions' has 3 rows"}
    for name, msg in messages.items():
        with pytest.raises(ExchangeError, match=msg) as e:
            import_npz(tmp_path / name, tmp_path / name.replace(".npz", ""))
        assert name in str(e.value)
        assert not (tmp_path / name.replace(".npz", "")).exists()  # nothing half-written is left
        assert not list(tmp_path.glob(".*tmp*"))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ExchangeError, match="junk.npz: not a readable npz"):
        import_npz(tmp_path / "junk.npz", tmp_path / "j")
    np.savez(tmp_path / "ok.npz", observations=imgs, terminals=terminals)
    with pytest.raises(sim.UnknownTaskError, match="known tasks"):
        import_npz(tmp_path / "ok.npz", tmp_path / "t", task="pointmass-nope")
    with pytest.raises(ExchangeError, match="states are \\(4,\\) and actions \\(2,\\)"):
        np.savez(tmp_path / "dims.npz", observations=imgs, terminals=terminals, actions=np.zeros((8, 5)))
        import_npz(tmp_path / "dims.npz", tmp_path / "d", task="pointmass-open")
    with pytest.raises(ExchangeError, match="exists and is not empty"):
        import_npz(tmp_path / "ok.npz", source)
    with pytest.raises(ExchangeError, match="no Minari data set 'nobody/none-v0'.*nothing is downloaded"):
        run(ExchangeConfig(data=tmp_path / "m", from_="minari", dataset_id="nobody/none-v0"))
    with pytest.raises(ExchangeError, match="exactly one of --to"):
        run(ExchangeConfig(data=source))
    # a corrupt source is refused, naming the file; the CLI prints one error line
    bad = tmp_path / "bad"
    import shutil
    shutil.copytree(source, bad)
    f = bad / "shards" / "shard_00001" / "images.npy"
    b = bytearray(f.read_bytes())
    b[-1] ^= 0xFF
    f.write_bytes(bytes(b))
    with pytest.raises(DatasetError, match="shard_00001/images.npy"):
        export_npz(bad)
    r = _cli(bad, "--to", "minari", ok=False)
    assert r.stderr.strip().splitlines()[-1].startswith("error: ") and "images.npy" in r.stderr
    assert not list(minari_root.rglob("bad-v0"))
