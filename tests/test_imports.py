"""The house has no circles: no Python file of sim/, collect/, plan2vec/ or eval/ imports one that imports it
back, directly or through others, and data flows one way (sim → collect → plan2vec → eval: a lower folder
never imports a higher one). Imports inside functions count: a lazy import is still a dependency.
Read from the source (ast), so the test needs none of the packages' dependencies."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("sim", "collect", "plan2vec", "eval")  # lowest first


def modules() -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            out[name[: -len(".__init__")] if name.endswith(".__init__") else name] = f
    return out


def _resolve(name: str, mods: dict) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """{module: the project modules it imports} (`from pkg import name` counts as pkg.name where that is a
    module, else as pkg itself)."""
    mods = modules()
    graph = {m: set() for m in mods}
    for m, f in mods.items():
        package = m if f.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                r = _resolve(t, mods)
                if r is not None and r != m:
                    graph[m].add(r)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]; counter[0] += 1
        stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1
                    stack.append(w); on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop(); on.discard(w); comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    found = cycles(import_graph())
    assert not found, "import circles (each: modules that import each other, directly or through others): " + \
        "; ".join(" ↔ ".join(c) for c in found)


def test_data_flows_one_way():
    rank = {pkg: i for i, pkg in enumerate(LAYERS)}
    wrong = sorted(f"{m} imports {t}" for m, ts in import_graph().items() for t in ts
                   if rank[t.split(".")[0]] > rank[m.split(".")[0]])
    assert not wrong, "a lower folder imports a higher one (sim → collect → plan2vec → eval): " + "; ".join(wrong)


def test_the_frame_renderer_names_an_unknown_task_in_one_error_line(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "sim.frames", "--out", str(tmp_path), "--tasks", "nope"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and r.stderr.strip().splitlines()[-1].startswith("error: unknown task 'nope'")
    assert not any(tmp_path.iterdir())  # nothing written
