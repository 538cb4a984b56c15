"""Same seed and thread count → the same trained files, byte for byte, in separate processes.

Each training runs in its own process with 2 torch threads, as the grid trains: the nondeterminism this
guards against (gradients of gathers with repeated indices accumulated in parallel, in a varying order)
and the varying checkpoint bytes (torch named the archive after the temporary file, with its process id)
both showed up only across processes.
"""
import hashlib
from pathlib import Path

import pytest
from conftest import run_python

from collect.core import CollectConfig, collect

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return collect(CollectConfig(task="pointmass-cmaze", n=1500, seed=0, workers=1),
                   out=tmp_path_factory.mktemp("det") / "data", progress=False)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _train(args, timeout=600):
    run_python(args, timeout=timeout)


def test_the_graph_run_is_the_same_in_two_processes_at_two_threads(data, tmp_path):
    """Trained twice, the second time from a copy of the data set elsewhere: the files record the data's
    path, so their bytes differ, but what they hold and every hash a result record carries do not."""
    import shutil
    moved = tmp_path / "elsewhere" / "data"
    shutil.copytree(data, moved)
    runs = []
    for k, seed, d in (("a", "0", data), ("b", "0", moved), ("c", "1", data)):  # c: another seed, another graph
        out = tmp_path / k
        _train(["-m", "plan2vec.train", "--data", str(d), "--out", str(out), "--threads", "2", "--seed", seed,
                "--local-metric.seed", seed,
                "--local-metric.steps", "60", "--vi.updates", "60", "--no-figures", "--no-progress"])
        runs.append(out)
    from plan2vec.representation import content_digest
    for f in ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy"):
        assert content_digest(runs[0] / f) == content_digest(runs[1] / f), \
            f"{f} differs between two trainings of the same seed"
    assert _sha(runs[0] / "node_latents.npy") == _sha(runs[1] / "node_latents.npy")  # no path in it: same bytes
    assert _sha(runs[0] / "local_metric.pt") != _sha(runs[1] / "local_metric.pt")  # the path it records
    assert content_digest(runs[2] / "local_metric.pt") != content_digest(runs[0] / "local_metric.pt")  # can fail
    # and so is the graph hash every result record carries
    from eval.models import _graph_hash
    assert _graph_hash(runs[0]) == _graph_hash(runs[1]) != _graph_hash(runs[2])


def test_the_inverse_model_digest_leaves_out_its_wall_time_and_data_path(data, tmp_path):
    """The learned servo's hash (in every learned-servo record) is the same for the same training."""
    import shutil

    from collect.dataset import open_dataset
    from eval.jobs import file_sha
    from eval.inverse_model import InverseModelConfig, train_inverse_model
    moved = tmp_path / "elsewhere"
    shutil.copytree(data, moved)
    shas = []
    for k, (d, seed) in enumerate(((data, 0), (moved, 0), (data, 1))):
        cfg = InverseModelConfig(steps=20, val_pairs=200, threads=2, seed=seed)
        train_inverse_model(open_dataset(d), cfg, tmp_path / f"inv{k}" / "inverse_model.pt", progress=False)
        shas.append(file_sha(tmp_path / f"inv{k}" / "inverse_model.pt"))
    assert shas[0] == shas[1] != shas[2], shas
