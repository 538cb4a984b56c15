"""python collect/rope.py --n 5000 [--out DIR] [--seed S] [--workers W]

Random pick-and-place episodes of the soft-body rope (task `rope`); default output data/rope.
"""
from collect.core import main_for_task

if __name__ == "__main__":
    main_for_task("rope", default_out="data/rope")
