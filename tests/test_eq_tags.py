"""Equation tags: one form, ``eq. (N)``, so that ``grep "eq. (34)"`` finds the code of (34)."""

from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
SOURCES = sorted((ROOT / "firmware").glob("*.py")) + [ROOT / "groundstation" / "coverage.py"]
# The paper's equations the firmware computes (docs/controllers.md), and where.
IMPLEMENTED = {
    4: "geometry.py", 5: "geometry.py", 6: "control.py", 7: "lloyd.py", 9: "control.py",
    12: "scat.py", 13: "scat.py", 14: "scat.py", 18: "scat.py", 21: "rafc.py", 24: "rafc.py",
    25: "fuzzy.py", 28: "rafc.py", 29: "rafc.py", 33: "rafc.py", 34: "rafc.py", 35: "rafc.py",
    36: "rafc.py", 47: "scat.py",
}  # fmt: skip


def _code_lines(path: pathlib.Path) -> list[str]:
    """Lines that hold code and a trailing comment (``x = y  # ...``)."""
    return [ln for ln in path.read_text().splitlines() if "  # " in ln and ln.split("#")[0].strip()]


def test_no_other_equation_tag_form():
    # Given the firmware and the ground station's coverage module
    for path in SOURCES:
        text = path.read_text()
        # Then no tag is written "eq. 12", "eq 12", "Eq. (12)" or "eqn"
        bad = re.findall(r"\beqs?\.? ?\d|\bEqs?\. ?\(?\d|\beqn", text)
        assert not bad, f"{path.name}: {bad}"


def test_every_implemented_equation_is_tagged_on_a_line_of_code():
    # Given each equation the firmware implements and the module that implements it
    for n, module in IMPLEMENTED.items():
        lines = _code_lines(ROOT / "firmware" / module)
        # Then a line of code there carries "eq. (N)"
        assert any(f"eq. ({n})" in ln for ln in lines), f"eq. ({n}) not tagged in firmware/{module}"


def test_the_ground_station_tags_its_moments_and_error():
    lines = _code_lines(ROOT / "groundstation" / "coverage.py")
    for n in (4, 5, 6, 9, 10):
        assert any(f"eq. ({n})" in ln for ln in lines), f"eq. ({n}) not tagged in coverage.py"
