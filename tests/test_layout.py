"""The package's layout: imports run one way down the pipeline's folders, with no cycle, lazy imports
included (every import statement in a module counts, wherever it sits)."""

from __future__ import annotations

import ast
from pathlib import Path

OPL = Path(__file__).resolve().parents[1] / "opl"

#: The folders (and top-level modules) in import order: a module imports only from its own layer or from
#: layers before it.
LAYERS = (
    ("opl", "opl.errors", "opl.trace", "opl.toolpath"),
    ("opl.workers",),
    ("opl.gun", "opl.scene"),
    ("opl.calibration",),
    ("opl.geometry",),
    ("opl.robot",),
    ("opl.io",),
    ("opl.export",),
    ("opl.studies",),
    ("opl.planning",),
    ("opl.coating",),
    ("opl.review",),
    ("opl.run",),
    ("opl.sweep",),
    ("opl.cli", "opl.commands", "opl.__main__"),
)


def modules() -> dict[str, Path]:
    out = {}
    for path in OPL.rglob("*.py"):
        parts = path.relative_to(OPL.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The opl modules `name` imports anywhere in its file (a `from pkg import mod` names the module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
    return {m for m in found if m in known and m != name}


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(name, path, set(mods)) for name, path in mods.items()}


def layer(name: str) -> int:
    best = None
    for i, members in enumerate(LAYERS):
        for m in members:
            if (name == m or name.startswith(m + ".")) and (best is None or len(m) > len(best[1])):
                best = (i, m)
    assert best is not None, f"{name} is in no layer of tests/test_layout.py"
    return best[0]


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_lazy_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    assert cycles(graph()) == []


def test_imports_run_down_the_layers():
    g = graph()
    upward = sorted(f"{a} -> {b}" for a, deps in g.items() for b in deps
                    if layer(b) > layer(a) and not (a == "opl" or b.startswith(a + ".")))
    assert upward == []


def test_few_modules_at_the_top():
    top = [p.name for p in OPL.glob("*.py")]
    assert len(top) <= 12, top
