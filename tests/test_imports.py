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
# What each layer may import of ours (docs/architecture.md, the layer table). sitl/ is two
# layers: the simulator (sitl.sim) and the application built on it (sitl.app).
ALLOWED = {
    "protocol": {"protocol"},
    "firmware": {"protocol", "firmware"},
    "groundstation": {"protocol", "groundstation"},
    "sitl": {"sitl"},  # sitl/__init__.py
    "sitl.sim": {"protocol", "firmware", "groundstation", "sitl", "sitl.sim"},
    "sitl.app": {"protocol", "firmware", "groundstation", "sitl", "sitl.sim", "sitl.app"},
}


def _layer(module: str) -> str:
    """The layer of a module: its top-level package, or sitl.sim / sitl.app inside sitl/."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "sitl" and len(parts) > 1 else parts[0]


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


def _upward(graph: dict[str, set[str]]) -> list[str]:
    """Every edge of ``graph`` into a layer its module's layer may not import."""
    return [f"{m} imports {d}" for m, deps in sorted(graph.items()) for d in sorted(deps)
            if _layer(d) not in ALLOWED[_layer(m)]]  # fmt: skip


def test_layers_import_only_downward():
    # Given the layer table of docs/architecture.md and every import of ours
    # Then no module imports a layer above (or beside) its own
    assert _upward(_graph()) == []


def _documented_layers() -> dict[str, set[str]]:
    """docs/architecture.md's layer table: each package's layer and the layers of ours it may import."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text[text.index("## Layers") :].split("\n\n")[1]
    out = {}
    for row in table.splitlines()[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        layer = cells[0].strip("`").rstrip("/").replace("/", ".")
        names = {w.strip().replace("/", ".") for w in cells[-1].replace(";", ",").split(",")}
        out[layer] = names & set(ALLOWED)
    return out


def test_the_layer_table_of_the_docs_is_the_one_checked_here():
    # Given the layer table of docs/architecture.md
    documented = _documented_layers()
    # Then it has a row per layer, and each row's "may import" is ALLOWED (less the layer itself)
    assert set(documented) == set(ALLOWED) - {"sitl"}
    for layer, names in documented.items():
        assert names == ALLOWED[layer] - {layer, "sitl"}, layer


def test_every_module_is_in_a_layer():
    # Given every module of ours
    layers = {_layer(m) for m in _modules()}
    # Then each falls in a row of the layer table (a new sitl/ subpackage needs its row)
    assert layers <= set(ALLOWED), sorted(layers - set(ALLOWED))


def test_the_simulator_may_not_import_the_application():
    # Given the simulator importing the runner (as real time once did, for its figures),
    # and the runner importing the simulator
    graph = {"sitl.sim.realtime": {"sitl.app.runner"}, "sitl.app.runner": {"sitl.sim.realtime"}}
    # Then only the upward edge is reported
    assert _upward(graph) == ["sitl.sim.realtime imports sitl.app.runner"]
