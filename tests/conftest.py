import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "2")

import pytest


@pytest.fixture(scope="session", autouse=True)
def _torch_threads():
    try:
        import torch
        torch.set_num_threads(2)
    except ImportError:
        pass


def _load_bench(stem: str, name: str | None = None):
    """bench/<stem>.py as a module (bench/ is scripts, not a package), registered in sys.modules under
    `name` (default: stem) since its dataclasses look their module up there."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / f"{stem}.py"
    spec = importlib.util.spec_from_file_location(name or stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def load_bench():
    """load_bench("dev_knobs") → bench/dev_knobs.py as a module."""
    return _load_bench


def run_python(args, *, ok: bool | None = True, timeout: float = 600, env: dict | None = None, tail: int = 3000):
    """`python *args` in the repository root (args: a script path or `-m module`, then its arguments).
    ok=True: assert it exits 0; ok=False: assert it fails; ok=None: no check. On a failed check the
    assertion shows the last `tail` characters of stdout and stderr. Returns the CompletedProcess."""
    import subprocess
    import sys
    from pathlib import Path

    r = subprocess.run([sys.executable, *map(str, args)], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=timeout, env=env)
    if ok is not None:
        assert (r.returncode == 0) == ok, f"exit {r.returncode}\n" + r.stdout[-tail:] + r.stderr[-tail:]
    return r
