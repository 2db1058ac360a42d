"""The firmware node's interface: the simulator, tools and tests use its public members only.

A private member of :class:`firmware.node.FirmwareNode` (``node._slot``, ``node._task_control``)
may change with the node's insides; code outside firmware/ that reaches into it breaks
silently or pins the insides in place. The node offers what outsiders need in public
(``control_now``, ``hear_position``, ``slot_of``, ``run_task``, ``wrap_task``, ...).

The scan: every private attribute name a FirmwareNode has (as an ideal vehicle, as a
companion, with signing) is collected from live nodes; no ``x._name`` with such a name,
and no ``getattr(x, "_name")``, may appear in sitl/, groundstation/ or tests/ on anything
but ``self`` (a class's own private members are its business, whatever they are called).
"""

from __future__ import annotations

import ast
import pathlib

import numpy as np

from firmware.node import FirmwareNode, Mission
from protocol.signing import SigningConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUTSIDE = ("sitl", "groundstation", "tests")
SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])


def _private_names() -> set[str]:
    """Private (single-underscore) attribute names of FirmwareNode instances of every kind."""
    nodes = [
        FirmwareNode(1, Mission(SQUARE), lambda b: None, {"COV_VEHICLE": 0}),
        FirmwareNode(2, Mission(SQUARE), lambda b: None, vehicle_out=lambda b: None),
        FirmwareNode(
            3,
            Mission(SQUARE),
            lambda b: None,
            signing=SigningConfig(bytes(range(32)), 1),
            vehicle_out=lambda b: None,
        ),
    ]
    names = {a for n in nodes for a in (*vars(n), *dir(n))}
    return {a for a in names if a.startswith("_") and not a.startswith("__")}


def _getattr_of(n: ast.AST, private: set[str]) -> bool:
    """``getattr(x, "_name", ...)`` or ``setattr(x, "_name", v)`` with a name in ``private``."""
    if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and len(n.args) >= 2):
        return False
    name = n.args[1]
    return (
        n.func.id in ("getattr", "setattr")
        and isinstance(name, ast.Constant)
        and name.value in private
    )


def _imported(tree: ast.AST) -> set[str]:
    """Names an import binds in ``tree``: modules, classes, functions, never a node."""
    names = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            names |= {a.asname or a.name.split(".")[0] for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            names |= {a.asname or a.name for a in n.names}
    return names


def private_uses(source: str, private: set[str]) -> list[tuple[int, str]]:
    """(line, text) of every use of a name in ``private`` as an attribute of anything but
    ``self`` or an imported name (a module's own private ``T._f32`` is not the node's):
    ``x._name`` or ``getattr(x, "_name"[, default])``."""
    tree = ast.parse(source)
    skip = {"self"} | _imported(tree)
    hits = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and n.attr in private:
            if not (isinstance(n.value, ast.Name) and n.value.id in skip):
                hits.append((n.lineno, ast.unparse(n)))
        elif _getattr_of(n, private):
            hits.append((n.lineno, ast.unparse(n)))
    return sorted(hits)


def test_the_scan_finds_private_node_members_reached_from_outside():
    # Given the private names of a live node
    private = _private_names()
    assert {"_slot", "_pending", "_schedule"} <= private
    # When code reaches into a node, directly, through an index or by getattr
    src = (
        "s = node._slot[3]\nf = sim.nodes[0]._pending\ng = getattr(nd, '_schedule')\nself._slot = 1\n"
        "import firmware.txframe as T\nk = T._f32\n"
    )
    # Then each reach is found, and neither a class's own self._x nor a module's T._x is
    assert [line for line, _ in private_uses(src, private)] == [1, 2, 3]


def test_no_code_outside_firmware_uses_a_private_member_of_the_node():
    # Given every private attribute name a node has
    private = _private_names()
    # When every module of the simulator, the ground station and the tests is scanned
    found = []
    for pkg in OUTSIDE:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for line, text in private_uses(path.read_text(encoding="utf-8"), private):
                found.append(f"{path.relative_to(ROOT)}:{line}: {text}")
    # Then nothing outside firmware/ reaches into it
    assert found == [], "private node members used outside firmware/:\n" + "\n".join(found)
