"""The graph build streams the memory-mapped images: it runs under a data-segment limit (RLIMIT_DATA:
heap and private writable mappings, not the read-only memory-mapped shards) smaller than the images,
while a full in-memory copy of them fails under the same limit (so the limit bites)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys
import numpy as np, torch
torch.set_num_threads(1)
from collect.dataset import open_dataset
from plan2vec.graph import GraphConfig, build_graph
from plan2vec.local_metric import LocalMetric
ds = open_dataset(sys.argv[1])
lm = LocalMetric.load(sys.argv[2], "cpu")
budget = int(sys.argv[3])
# warm-up before the limit: torch's allocator and kernels, faiss's library and its BLAS buffers (a failed
# allocation inside them crashes the process instead of raising MemoryError)
e = lm.encode(ds.images[:2048], batch_size=256)
from plan2vec.graph import NeighbourIndex
NeighbourIndex(e, threads=1).search(e, 65)
def vmdata():
    for line in open("/proc/self/status"):
        if line.startswith("VmData:"):
            return int(line.split()[1]) * 1024
limit = vmdata() + budget
resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))
out = {"images_bytes": int(np.prod(ds.images.shape)), "budget": budget}
g = build_graph(ds, lm, GraphConfig(threads=1, batch_size=256))
out["nodes"], out["edges"] = int(g.n_nodes), int(g.adj.nnz)
try:
    a = np.asarray(ds.images)
    out["full_copy"] = "allowed"
except MemoryError:
    out["full_copy"] = "MemoryError"
print("RESULT " + json.dumps(out))
"""


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_DATA semantics are Linux's")
def test_graph_build_fits_in_less_memory_than_the_images(tmp_path):
    import numpy as np

    from collect.core import CollectConfig, collect
    from collect.dataset import open_dataset
    from plan2vec.local_metric import LocalMetricConfig, train_local_metric

    # 128 px frames (the task draws at any size): 790 MB of images, twice what the build may allocate (the
    # allowance stays ~390 MB: at 130 MB a failed allocation inside faiss or BLAS crashed the process)
    data = collect(CollectConfig(task="pointmaze-medium", n=16000, out=tmp_path / "d", seed=3, workers=2, image_size=128),
                   out=tmp_path / "d", progress=False)
    ds = open_dataset(data)
    lm = train_local_metric(ds, LocalMetricConfig(steps=40, val_pairs=300, threads=2), tmp_path / "lm", progress=False)
    images = int(np.prod(ds.images.shape))
    budget = images // 2
    r = subprocess.run([sys.executable, "-c", CHILD, str(data), str(tmp_path / "lm" / "local_metric.pt"), str(budget)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env={"PATH": "/usr/bin:/bin", "MALLOC_ARENA_MAX": "2", "OMP_NUM_THREADS": "1",
                            "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"})
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
    assert r.returncode == 0 and line, r.stdout[-2000:] + r.stderr[-3000:]
    out = json.loads(line[0][7:])
    assert out["images_bytes"] >= 2 * out["budget"] > 7.5e8  # ~790 MB of images, ~390 MB of allowance
    assert out["nodes"] > 13000 and out["edges"] > 10 * out["nodes"]
    assert out["full_copy"] == "MemoryError", out  # the limit is real: a copy of the images does not fit


def _rss_file_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("RssFile:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
def test_a_sweep_over_the_images_releases_the_mapped_pages(tmp_path, monkeypatch):
    """Reading every frame keeps the resident file-backed pages near RELEASE_BYTES, not the data-set size,
    and returns the same bytes as the shards hold."""
    import numpy as np

    import collect.dataset as dsm
    from collect.core import CollectConfig, collect
    data = collect(CollectConfig(task="pointmass-open", n=6000, out=tmp_path / "d", seed=1, workers=2),
                   out=tmp_path / "d", progress=False)
    ds = dsm.open_dataset(data)
    size_mb = ds.images.shape[0] * 64 * 64 * 3 / 2**20
    monkeypatch.setattr(dsm, "RELEASE_BYTES", 4 << 20)
    before, peak, total = _rss_file_mb(), 0.0, 0
    for i in range(0, len(ds), 256):
        total += int(ds.images[i:i + 256].sum(dtype=np.int64))
        peak = max(peak, _rss_file_mb() - before)
    ref = sum(int(np.load(p / "images.npy").sum(dtype=np.int64)) for p in ds.shard_paths)
    assert total == ref
    assert size_mb > 60 and peak < 16, (size_mb, peak)  # ~70 MB read, at most a few MB resident at a time
