"""softctl's modules import one another one way: no module imports one that imports it back.

The graph is read from the source (every ``import`` and ``from ... import``, at the top of a
module or inside a function: an import inside a function is still a dependency, only a late
one), over the folders the package is built from. A module importing its own package
(``from softctl import x`` inside ``softctl.controllers``) is not counted: a package's
``__init__`` gathers its modules, and that edge would make every package one circle.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"softctl": "softctl", "models": "softctl.models", "solvers": "softctl.solvers", "hil": "softctl.hil"}

# Circles known and not yet untied, each with why; the test fails on any other, and on one
# of these once it is gone (so that the list shrinks with the code).
KNOWN = {
    frozenset({"softctl.dataset", "softctl.recordings"}):
        "Dataset.from_csv / from_log / to_csv call the readers, which build Datasets",
}


def modules() -> dict[str, Path]:
    found = {}
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([package, *parts])] = path
    return found


def imports(name: str, path: Path, known: dict) -> set[str]:
    """The softctl modules ``name`` imports, anywhere in its source."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            targets |= {module} | {f"{module}.{alias.name}" for alias in node.names}
    return {t for t in targets if t in known and t != name and not name.startswith(t + ".")}


def circles(graph: dict[str, set[str]]) -> list[frozenset]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def test_the_graph_is_read():
    g = graph()
    assert len(g) > 40
    assert "softctl.cache" in g["softctl._jit"]                        # a late import counts
    assert "softctl.controllers.rnn_training" in g["softctl.controllers.rnn_cache"]
    assert g["softctl.cache"] == set()                                  # the leaf


def test_circles_are_found():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]
    assert circles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("circle", sorted(KNOWN, key=sorted), ids=lambda c: " <-> ".join(sorted(c)))
def test_a_known_circle_is_still_there(circle):
    """Remove it from KNOWN once it is untied."""
    assert circle in circles(graph()), f"untied: remove it from KNOWN ({KNOWN[circle]})"


def test_no_other_import_circle():
    found = [sorted(c) for c in circles(graph()) if c not in KNOWN]
    assert not found, f"modules that import one another: {found}"
