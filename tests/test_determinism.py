"""Same seed and thread count → the same trained files, byte for byte, in separate processes.

Each training runs in its own process with 2 torch threads, as the grid trains: the nondeterminism this
guards against (gradients of gathers with repeated indices accumulated in parallel, in a varying order)
and the varying checkpoint bytes (torch named the archive after the temporary file, with its process id)
both showed up only across processes.
"""
import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from collect.core import CollectConfig, collect

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return collect(CollectConfig(task="pointmass-cmaze", n=1500, seed=0, workers=1),
                   out=tmp_path_factory.mktemp("det") / "data", progress=False)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _train(args, timeout=600):
    r = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]


def test_the_graph_run_is_the_same_in_two_processes_at_two_threads(data, tmp_path):
    runs = []
    for k in ("a", "b"):
        out = tmp_path / k
        _train(["-m", "plan2vec.train", "--data", str(data), "--out", str(out), "--threads", "2",
                "--local-metric.steps", "60", "--vi.updates", "60", "--no-figures", "--no-progress"])
        runs.append(out)
    for f in ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy"):
        assert _sha(runs[0] / f) == _sha(runs[1] / f), f"{f} differs between two trainings of the same seed"
    # and so is the graph hash every result record carries
    from eval.models import _graph_hash
    assert _graph_hash(runs[0]) == _graph_hash(runs[1])
    # a different seed is a different graph (the check above could not pass by ignoring the seed)
    _train(["-m", "plan2vec.train", "--data", str(data), "--out", str(tmp_path / "c"), "--threads", "2", "--seed", "1", "--local-metric.seed", "1",
            "--local-metric.steps", "60", "--vi.updates", "60", "--no-figures", "--no-progress"])
    assert _sha(tmp_path / "c" / "local_metric.pt") != _sha(runs[0] / "local_metric.pt")


def test_a_baseline_trains_the_same_weights_in_two_processes(data, tmp_path):
    import torch
    weights = []
    for k in ("a", "b"):
        _train(["-m", "plan2vec.hilp", "--data", str(data), "--out", str(tmp_path / k), "--steps", "30",
                "--threads", "2", "--val-pairs", "200", "--no-progress"])
        weights.append(torch.load(tmp_path / k / "hilp.pt", map_location="cpu", weights_only=False)["state_dict"])
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert torch.equal(weights[0][name], weights[1][name]), name
