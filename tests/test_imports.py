"""The module graph: layers import only downward and no two modules import each other.

Every import counts, at module level or inside a function: a function-level import
hides a cycle from Python's import machinery but not from a reader. Imports under
``if TYPE_CHECKING:`` (annotations only, never executed) do not count.
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "firmware", "groundstation", "sitl")
# What each layer may import of ours (docs/architecture.md, the layer table).
ALLOWED = {
    "protocol": {"protocol"},
    "firmware": {"protocol", "firmware"},
    "groundstation": {"protocol", "groundstation"},
    "sitl": {"protocol", "firmware", "groundstation", "sitl"},
}


def _modules() -> dict[str, pathlib.Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            test = child.test if isinstance(child, ast.If) else None
            if test is not None and "TYPE_CHECKING" in ast.unparse(test):
                stack.extend(child.orelse)
                continue
            stack.append(child)


def _imports(name: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """Our modules that ``name`` imports anywhere in its body."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            # "from . import figures" names a module; "from .x import f" names x.
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    graph = {m: _imports(m, p, known) for m, p in mods.items()}
    # A package's __init__ is imported by each of its modules; that edge is not a cycle.
    return {m: {t for t in deps if not m.startswith(t + ".")} for m, deps in graph.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return stack[stack.index(t) :] + [t]
            if t not in state and (c := visit(t)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_no_module_imports_itself_through_others():
    # Given every import in protocol/, firmware/, groundstation/ and sitl/, function-level included
    graph = _graph()
    # Then following them never comes back to where it started
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_finds_a_cycle():
    # Given a graph with bench -> sweep -> bench (the shape this test is here to catch)
    graph = {
        "sitl.app.bench": {"sitl.app.sweep"},
        "sitl.app.sweep": {"sitl.app.bench"},
        "sitl.app.cli": {"sitl.app.bench"},
    }
    # Then the finder reports it
    assert _cycle(graph) == ["sitl.app.bench", "sitl.app.sweep", "sitl.app.bench"]


def test_function_level_imports_are_seen():
    # Given sweep.py, whose build_spec imports firmware.control inside the function
    graph = _graph()
    # Then the edge is in the graph
    assert "firmware.control" in graph["sitl.app.sweep"]


def test_annotation_only_imports_are_not_edges(tmp_path):
    # Given a module that imports another only for its annotations
    mod = tmp_path / "a.py"
    mod.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sitl import b\n"
                   "def f():\n    from sitl import c\n")  # fmt: skip
    # Then the annotation import is no edge, the function-level one is
    assert _imports("sitl.a", mod, {"sitl.a", "sitl.b", "sitl.c"}) == {"sitl.c"}


def test_layers_import_only_downward():
    # Given the layer table of docs/architecture.md
    for mod, deps in _graph().items():
        layer = mod.split(".")[0]
        # Then no module imports a layer above (or beside) its own
        bad = sorted(d for d in deps if d.split(".")[0] not in ALLOWED[layer])
        assert not bad, f"{mod} imports {bad}"
