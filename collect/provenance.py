"""Which code made an output: the git commit of the working tree (recorded in runs, records and tables)."""
from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_VERSION: str | None = None


RESULTS_DIR = "leaderboard"  # generated tables and records: a bench that rewrites them leaves the code clean


def code_version() -> str:
    """`git describe`-style id of the working tree ('<short sha>' or '<short sha>-dirty': a tracked file
    outside leaderboard/ differs from HEAD); the package version when git is unavailable. Changes under
    leaderboard/ (what bench/scale.py and the leaderboard write in the tree they run from) do not count."""
    global _VERSION
    if _VERSION is None:
        try:
            sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                 text=True, timeout=10, check=True).stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                    f":(exclude){RESULTS_DIR}"], cwd=ROOT,
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            _VERSION = sha + ("-dirty" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            from importlib import metadata
            try:
                _VERSION = "pkg-" + metadata.version("plan2vec-bench")
            except metadata.PackageNotFoundError:
                _VERSION = "unknown"
    return _VERSION




_MACHINE: dict | None = None


def machine_info() -> dict:
    """What on this machine changes floating-point results at a fixed thread count: the CPU model and the
    instruction set torch's kernels use (AVX2, AVX512, …), and the torch and numpy versions. Recorded
    beside runs and result records (never hashed into an identity): the same seed and threads on
    another CPU can train a graph that differs in its last bits, and from there in its edges."""
    global _MACHINE
    if _MACHINE is None:
        import platform

        import numpy as np
        cpu = platform.processor() or platform.machine()
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        info = {"cpu": cpu, "numpy": np.__version__}
        try:
            import torch
            info.update(torch=torch.__version__, torch_cpu_capability=torch.backends.cpu.get_cpu_capability())
        except (ImportError, AttributeError):
            pass
        _MACHINE = info
    return dict(_MACHINE)
