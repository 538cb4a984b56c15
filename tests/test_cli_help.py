"""Every command-line entry point answers --help with its options (a name clash between two dataclass
fields, or a broken import, fails here rather than in a user's shell)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("plan2vec.crl", "plan2vec.evaluate", "plan2vec.graph", "plan2vec.hilp", "plan2vec.local_metric",
           "plan2vec.qrl", "plan2vec.train", "plan2vec.vae", "eval.closed_loop", "eval.episodes",
           "eval.inverse_model", "eval.leaderboard", "eval.webpage", "collect.export", "collect.pointmass",
           "collect.rope", "sim.frames")


def test_every_entry_point_answers_help():
    procs = {m: subprocess.Popen([sys.executable, "-m", m, "--help"], cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for m in MODULES}
    failed = {}
    for m, p in procs.items():
        out, err = p.communicate(timeout=300)
        if p.returncode != 0 or "--" not in out:
            failed[m] = (err or out).strip().splitlines()[-1:] or ["(no output)"]
    assert not failed, f"--help fails: {failed}"
