"""python collect/pointmass.py --task pointmass-cmaze --n 20000 --out DIR [--seed S] [--workers W]"""
from collect.core import main_for_task

if __name__ == "__main__":
    main_for_task("pointmass-open")
