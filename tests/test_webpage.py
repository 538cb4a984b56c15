"""The leaderboard's static web page (eval/webpage.py) in a real headless browser.

Fixture results (rows × seeds × 5 episodes, a few tiny rollout GIFs, named as eval/closed_loop.py names
them) → eval.leaderboard.build → eval.webpage.build_site; then Playwright drives Debian's Chromium on
file://…/index.html: the table shows the rows, a header click sorts them, the episode browser shows an
episode's numbers, reason and GIF (loaded: naturalWidth > 0), and the success % equals leaderboard.json's.
The browser comes from `bash tests/browser_setup.sh` (apt's chromium + pip's playwright); without one the
browser test is skipped, naming that script, except under CI (CI=true), where it fails instead.
"""
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval.common import write_jsonl
from eval.jobs import default_planner_settings
from eval.leaderboard import build
from eval.tables import fmt_ci
from eval import webpage

ROOT = Path(__file__).resolve().parents[1]
TASK = "pointmass-open"
# per method: per seed, the episodes' outcomes: "s" success, "b" budget spent, "k" budget spent while
# stuck, "i" invalid (simulator blow-up)
OUTCOMES = {
    "plan2vec/greedy": {0: "sssbs", 1: "sssss"},   # 90 %
    "dijkstra": {0: "sssss", 1: "sssss"},          # 100 %
    "random": {0: "bbkbs", 1: "ibbbb"},            # 10 %
}
GIFS = {("plan2vec/greedy", 0): (0, 3), ("random", 1): (0,)}  # (method, seed): episodes with a rollout GIF


def _records(task, method, servo, seed, outcomes, ablation="default"):
    rep, _, planner = method.rpartition("/")
    ident = {"task": task, "method": method, "servo": {"name": servo, "model_sha": "m"},
             "representation": {"name": rep, "config_hash": "c1", "files_hash": f"f{seed}"} if rep else None,
             "planner": {"name": planner, "settings": default_planner_settings(planner)}, "protocol_hash": "p1", "seed": seed, "ablation": ablation}
    key = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]
    out = []
    for i, o in enumerate(outcomes):
        ok = o == "s"
        steps = 20 + i if ok else (37 if o == "i" else 100)
        fd = 0.03 if ok else 0.2 + 0.01 * i
        out.append({"identity": ident, "result_key": key, "task": task, "method": method,
                    "representation": rep or None, "planner": planner, "servo": servo, "seed": seed, "episode": i,
                    "ablation": ablation, "protocol_hash": "p1", "episodes_fingerprint": "e1", "episode_set": "test",
                    "episodes_version": 1, "graph": "local-metric", "n_nodes": 18000, "data_frames": 20000,
                    "code": {"train": "t0", "eval": "abc1234"}, "code_version": "abc1234", "train_seconds": 60.0,
                    "success": ok, "spl": 0.8 if ok else 0.0, "steps": steps, "budget": 100, "decisions": steps,
                    "path_length": 0.9, "optimal": 0.7, "start_distance": 0.6, "final_distance": fd,
                    "min_distance": fd if ok else fd - 0.05, "improvement": 0.95 if ok else 0.5,
                    "invalid": o == "i", "stuck_detections": 3 if o == "k" else 0, "waypoint_changes": 7 + i,
                    "goal_waypoints": 4 if ok else 0, "plan_ms": {"mean": 0.02}, "localise_ms": {"mean": 0.3},
                    "plan_ms_episode": 0.5, "plan_ms_all": [0.01, 0.02, 0.03],
                    "servo_pairs_k_max": 2 if servo == "learned" else None})  # the current default servo
    return out


def _gif(path: Path, colour) -> None:
    import imageio.v2 as imageio
    frames = [np.full((12, 30, 3), c, dtype=np.uint8) for c in (colour, (0, 0, 0), colour)]
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, frames, format="GIF", duration=0.1, loop=0)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("web")
    res = root / "results"
    for method, seeds in OUTCOMES.items():
        for seed, outcomes in seeds.items():
            recs = _records(TASK, method, "learned", seed, outcomes)
            stem = f"{method.replace('/', '-')}--learned--{recs[0]['result_key']}"  # closed_loop.result_stem's form
            write_jsonl(res / TASK / f"{stem}.jsonl", recs)
            for ep in GIFS.get((method, seed), ()):
                _gif(res / TASK / "gifs" / f"{stem}--ep{ep}.gif", (200, 40 * ep, 90))
    # an ablation row, and a second task with one row (no GIFs)
    write_jsonl(res / TASK / "soft.jsonl", _records(TASK, "plan2vec/greedy", "learned", 0, "ssbbs", ablation="soft"))
    write_jsonl(res / "pointmass-ring" / "ring.jsonl", _records("pointmass-ring", "vae/greedy", "oracle", 0, "sbsbs"))
    rows = build(res, root / "lb", n_boot=200)
    index = webpage.build_site(res, root / "lb", root / "site", rows=rows)
    return root, index


def test_site_files_are_local_small_and_deterministic(site, tmp_path):
    root, index = site
    out = root / "site"
    assert index == out / "index.html"
    for f in ("assets/app.js", "assets/style.css", "assets/data.js", f"assets/plots/{TASK}.png",
              "assets/plots/pointmass-ring.png", f"assets/tasks/{TASK}.png"):
        assert (out / f).is_file(), f
    gifs = sorted(p.name for p in (out / "gifs" / TASK).glob("*.gif"))
    assert len(gifs) == 3 and all(g.endswith(("--ep0.gif", "--ep3.gif")) for g in gifs)
    text = index.read_text()
    assert "http://" not in text and "https://" not in text and "<script src=\"assets/data.js\">" in text
    assert "http" not in (out / "assets" / "app.js").read_text()
    # the same inputs give the same bytes (the leaderboard is rebuilt byte for byte in CI)
    # (through the script: python eval/webpage.py, rows and meta from leaderboard.json)
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "webpage.py"), "--results", str(root / "results"),
                        "--leaderboard", str(root / "lb"), "--out", str(tmp_path / "again")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    again = tmp_path / "again" / "index.html"
    files = lambda d: sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())
    assert files(out) == files(again.parent)
    for f in files(out):
        assert (out / f).read_bytes() == (again.parent / f).read_bytes(), f
    # a GIF that no record refers to any more is removed on the next build
    stale = tmp_path / "again" / "gifs" / TASK / "old--ep9.gif"
    stale.write_bytes(b"GIF89a")
    webpage.build_site(root / "results", root / "lb", tmp_path / "again")
    assert not stale.exists()


def _first_md_table(path: Path) -> list[list[str]]:
    """The body cells of the first markdown table in `path` (bold marks dropped, the yardstick divider skipped)."""
    rows, inside = [], False
    for line in path.read_text().splitlines():
        if line.startswith("|"):
            if inside and not line.startswith("|---"):
                cells = [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]
                if cells[0] != "*yardsticks*":
                    rows.append(cells)
            inside = True
        elif inside:
            break
    return rows


def test_the_summary_sets_the_yardsticks_apart_and_bolds_the_best_learned_row(site):
    root, _ = site
    text = (root / "lb" / "summary.md").read_text()
    head = next(line for line in text.splitlines() if line.startswith("| method |"))
    assert head == "| method | pointmass-open · 20k |"  # the ring has no learned-servo row
    table = _first_md_table(root / "lb" / "summary.md")
    rows = {(r["method"], r["servo"], r["ablation"]): r for r in json.loads((root / "lb" / "leaderboard.json").read_text())["rows"]
            if r["task"] == TASK}
    assert table[0] == ["plan2vec/greedy", fmt_ci(rows[("plan2vec/greedy", "learned", "default")]["success"], pct=True)]
    assert table[0][1].startswith("90 [")  # seeds 0, 1: 4/5 and 5/5
    assert table[1][:2] == ["dijkstra", "100 [100, 100]"] and "**100 [100, 100]**" in text  # the best learned row
    assert table[2][0] == "random walk" and "| random walk | 10 [" in text  # a yardstick is never bold


def test_an_unwritable_page_folder_is_one_error_line(site, tmp_path):
    root, _ = site
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = subprocess.run([sys.executable, str(ROOT / "eval" / "leaderboard.py"), "--results", str(root / "results"),
                        "--out", str(tmp_path / "lb"), "--html", str(blocker / "site"), "--n-boot", "50"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines()[-1].startswith(f"error: cannot write the web page into {blocker / 'site'}")
    assert "Traceback" not in r.stderr


def test_why_an_episode_failed_is_said_plainly():
    rec = lambda o: _records(TASK, "random", "learned", 0, o)[0]
    assert webpage.why(rec("s")).startswith("success: reached the goal in 20 steps")
    b = webpage.why(rec("b"))
    assert b.startswith("budget spent (100 of 100 steps), ended 0.20 from the goal") and "closest 0.15" in b
    assert "the planner never chose the goal as waypoint" in b
    assert "stuck: 3 stuck detections" in webpage.why(rec("k"))
    assert webpage.why(rec("i")).startswith("invalid (simulator blow-up) after 37 steps")


# ---------------------------------------------------------------------------------------------
def _browser():
    """(playwright's sync_playwright, a Chromium executable); skips (fails under CI) when either is missing."""
    def missing(why):
        msg = f"{why}; install both with `bash tests/browser_setup.sh` (Debian's chromium + pip's playwright)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI must run the web page test: {msg}")
        pytest.skip(msg)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing("the playwright module is not installed")
    candidates = [os.environ.get("CHROMIUM_PATH"), shutil.which("chromium"), shutil.which("chromium-browser"),
                  "/usr/lib/chromium/chromium", shutil.which("google-chrome")]
    exe = next((c for c in candidates if c and Path(c).is_file() and os.access(c, os.X_OK)), None)
    if exe is None:
        missing("no Chromium executable found (chromium, chromium-browser, $CHROMIUM_PATH)")
    return sync_playwright, exe


def test_page_in_a_headless_browser(site):
    sync_playwright, exe = _browser()
    root, index = site
    board = {(r["task"], r["method"], r["servo"], r["ablation"]): r
             for r in json.loads((root / "lb" / "leaderboard.json").read_text())["rows"]}
    main_rows = [r for k, r in board.items() if k[0] == TASK and k[3] == "default"]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page()
            errors, remote = [], []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("request", lambda r: remote.append(r.url) if not r.url.startswith(("file:", "data:")) else None)
            page.goto(index.as_uri())
            page.wait_for_load_state("load")
            # the page leads with the summary: its first table has summary.md's first table's cells
            first = page.locator("table").first
            assert "summary" in first.get_attribute("class")
            shown = [[c.strip() for c in tr.locator("td").all_inner_texts()] for tr in first.locator("tbody tr").all()
                     if tr.locator("td").count()]
            assert shown == _first_md_table(root / "lb" / "summary.md")
            assert shown[0][0] == "plan2vec/greedy" and len(shown) == 3  # two learned rows + the random walk
            first.locator("th[data-col='c0']").click()  # sortable: by the open room's success, best first
            assert first.locator("tbody.main td[data-col='method']").all_inner_texts() == ["dijkstra", "plan2vec/greedy"]
            first.locator("tbody.main a").first.click()  # a cell opens its task
            assert page.url.endswith(f"#task-{TASK}")
            sec = page.locator(f"section#task-{TASK}")
            # each task shows its layout and its best learned row's rollout (dijkstra: no GIF recorded)
            assert sec.locator(".layout img").evaluate("img => img.naturalWidth") > 0
            assert "no rollout GIF of dijkstra" in sec.locator(".showcase figcaption").inner_text()
            table = sec.locator("table.board").first
            methods = lambda: table.locator("tbody td[data-col='method']").all_inner_texts()
            assert methods() == ["plan2vec/greedy", "dijkstra", "random"]  # the leaderboard's order
            # every row's success cell is leaderboard.json's number, formatted as leaderboard.md does
            for tr in table.locator("tbody tr").all():
                m = tr.locator("td[data-col='method']").inner_text()
                want = fmt_ci(board[(TASK, m, "learned", "default")]["success"], pct=True)
                assert tr.locator("td[data-col='success']").inner_text() == want
            # sort: success descending, then ascending, then by method name
            by_success = [r["method"] for r in sorted(main_rows, key=lambda r: -r["success"]["mean"])]
            table.locator("th[data-col='success']").click()
            assert methods() == by_success == ["dijkstra", "plan2vec/greedy", "random"]
            assert table.locator("th[data-col='success']").get_attribute("aria-sort") == "descending"
            table.locator("th[data-col='success']").click()
            assert methods() == by_success[::-1]
            table.locator("th[data-col='method']").click()
            assert methods() == sorted(by_success)
            # the episode browser: plan2vec/greedy seed 0, episode 3 (failed, with a GIF)
            box = sec.locator(".browser")
            i = next(k for k, r in enumerate(json.loads((root / "lb" / "leaderboard.json").read_text())["rows"])
                     if (r["task"], r["method"], r["ablation"]) == (TASK, "plan2vec/greedy", "default"))
            box.locator("select.pick-run").select_option(f"{i}:0")
            box.locator("select.pick-episode").select_option("3")
            row = board[(TASK, "plan2vec/greedy", "learned", "default")]
            assert box.locator(".row-success").inner_text() == fmt_ci(row["success"], pct=True)
            assert box.locator(".seed-success").inner_text() == "80"
            assert box.locator("dd[data-field='steps / budget']").inner_text() == "100 / 100"
            assert box.locator("dd[data-field='waypoint changes']").inner_text() == "10"
            assert box.locator(".why").inner_text().startswith("budget spent (100 of 100 steps), ended 0.23 from the goal")
            img = box.locator("img.ep-gif")
            assert img.get_attribute("src").endswith("--ep3.gif")
            page.wait_for_function("img => img.complete && img.naturalWidth > 0", arg=img.element_handle(),
                                   timeout=5000)
            assert img.evaluate("img => img.naturalWidth") == 30
            # an episode without a GIF says so; failures-only lists the one failure
            box.locator("select.pick-episode").select_option("1")
            assert img.is_hidden()
            assert box.locator(".gif-caption").inner_text() == "no rollout GIF recorded for this episode"
            box.locator("input.only-failed").check()
            assert box.locator("select.pick-episode option").all_inner_texts() == ["ep 3 \u2717 failed \u00b7 GIF"]
            # a click on a table row opens that row in the browser (random: seed 0 first)
            table.locator("tbody tr", has_text="random").click()
            assert box.locator("select.pick-run").input_value().endswith(":0")
            assert box.locator(".run-label").inner_text().startswith("random")
            assert page.locator("section#task-pointmass-ring table.board tbody tr").count() == 1
            assert not errors, errors
            assert not remote, remote  # nothing but local files
        finally:
            browser.close()
