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
    for k, seed in (("a", "0"), ("b", "0"), ("c", "1")):  # c: another seed must give another graph
        out = tmp_path / k
        _train(["-m", "plan2vec.train", "--data", str(data), "--out", str(out), "--threads", "2", "--seed", seed,
                "--local-metric.seed", seed,
                "--local-metric.steps", "60", "--vi.updates", "60", "--no-figures", "--no-progress"])
        runs.append(out)
    for f in ("local_metric.pt", "graph.npz", "global_metric.pt", "node_latents.npy"):
        assert _sha(runs[0] / f) == _sha(runs[1] / f), f"{f} differs between two trainings of the same seed"
    assert _sha(runs[2] / "local_metric.pt") != _sha(runs[0] / "local_metric.pt")  # the check can fail
    # and so is the graph hash every result record carries
    from eval.models import _graph_hash
    assert _graph_hash(runs[0]) == _graph_hash(runs[1])
