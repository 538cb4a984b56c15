"""Which code made an output: the git commit of the working tree (recorded in runs, records and tables)."""
from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_VERSION: str | None = None


def code_version() -> str:
    """`git describe`-style id of the working tree ('<short sha>' or '<short sha>-dirty'); the package
    version when git is unavailable."""
    global _VERSION
    if _VERSION is None:
        try:
            sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                 text=True, timeout=10, check=True).stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            _VERSION = sha + ("-dirty" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            from importlib import metadata
            try:
                _VERSION = "pkg-" + metadata.version("plan2vec-bench")
            except metadata.PackageNotFoundError:
                _VERSION = "unknown"
    return _VERSION


