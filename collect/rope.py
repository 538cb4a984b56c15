"""python collect/rope.py --n 5000 [--out DIR] [--seed S] [--workers W]

Random pick-and-place episodes of the soft-body rope (task `rope`); default output data/rope.
"""
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages (works without pip install -e)
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)

from collect.core import main_for_task

if __name__ == "__main__":
    main_for_task("rope", default_out="data/rope")
