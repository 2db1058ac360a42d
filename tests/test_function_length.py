"""No function of ours is longer than 80 lines, except the compiled kernels listed here.

A function's length is from its ``def`` line to its last line, docstring and comments
included: what a reader has to hold at once. A compiled kernel may stay long when
splitting it costs speed; it is listed in KERNELS, and says so in a comment at its ``def``.
LONG_TODAY lists the long functions not yet split: each is a known debt, not a licence,
and leaves the list when it is split (the test fails on an entry that is no longer long).
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "firmware", "groundstation", "sitl")
GENERATED = {"protocol/mavlink_swarmcov.py"}  # mavgen output
LIMIT = 80
# Compiled kernels that stay long: splitting them was measured to cost speed (the comment at
# each def gives the figure and what was measured).
KERNELS = {
    "firmware/comms.py:rx_frames",
    "firmware/flight.py:flight_step",
    "groundstation/coverage.py:_gauss_nodes",
    "groundstation/coverage.py:_sample_nodes",
}
# Long functions still to be split (docs/architecture.md, "Layers").
LONG_TODAY: set[str] = set()


def long_functions(source: str, path: str, limit: int = LIMIT) -> dict[str, int]:
    """``{"path:Class.function": lines}`` for every function of ``source`` over ``limit`` lines."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                lines = child.end_lineno - child.lineno + 1
                if lines > limit:
                    out[f"{path}:{name}"] = lines
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")

    visit(ast.parse(source), "")
    return out


def _ours() -> dict[str, int]:
    found: dict[str, int] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel not in GENERATED:
                found |= long_functions(path.read_text(), rel)
    return found


def test_no_function_is_longer_than_80_lines_but_the_listed_ones():
    # Given every function of protocol/, firmware/, groundstation/ and sitl/
    found = _ours()
    # Then each one over 80 lines is a listed kernel or a listed debt
    unlisted = {k: v for k, v in found.items() if k not in KERNELS | LONG_TODAY}
    assert not unlisted, f"functions over {LIMIT} lines (split them): {unlisted}"


def test_the_lists_name_only_functions_that_are_long():
    # Given the two lists
    found = _ours()
    # Then every entry is still over 80 lines (a split function leaves LONG_TODAY)
    stale = sorted((KERNELS | LONG_TODAY) - set(found))
    assert not stale, f"no longer over {LIMIT} lines (or gone): remove from the lists: {stale}"


def test_each_kept_kernel_says_why_at_its_def():
    # Given each kernel kept long
    for entry in sorted(KERNELS):
        path, name = entry.split(":")
        lines = (ROOT / path).read_text().splitlines()
        tree = ast.parse("\n".join(lines))
        fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name)
        # Then a comment right above its decorators, or on its def, says that splitting costs speed
        first = min([fn.lineno] + [d.lineno for d in fn.decorator_list]) - 1
        above = "\n".join(lines[max(0, first - 4) : fn.lineno])
        assert "splitting" in above.lower() and "slower" in above.lower(), entry


def test_the_finder_measures_methods_and_nested_functions():
    # Given a class whose method is 82 lines and holds a nested function of 81
    body = "\n".join(["        x = 1"] * 79)
    src = f"class A:\n    def m(self):\n        def inner():\n{body}\n            return 1\n        return 2\n"
    src = src.replace("        x = 1", "            x = 1")
    # Then both are found, by their dotted names and lengths
    assert long_functions(src, "p.py") == {"p.py:A.m": 83, "p.py:A.m.inner": 81}
    # And a function of exactly 80 lines is not
    short = "def f():\n" + "\n".join(["    x = 1"] * 79) + "\n"
    assert long_functions(short, "p.py") == {}
