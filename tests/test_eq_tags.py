"""Equation tags: one form, ``eq. (N)``, so that ``grep "eq. (34)"`` finds the code of (34)."""

from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
# Every source of ours (the generated dialect module is mavgen's copy of swarmcov.xml).
SOURCES = sorted(
    p for pkg in ("firmware", "groundstation", "sitl", "protocol") for p in (ROOT / pkg).rglob("*.py")
    if p.name != "mavlink_swarmcov.py"
) + [ROOT / "protocol" / "swarmcov.xml", ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]  # fmt: skip
# The paper's equations the firmware computes (docs/controllers.md), and where.
IMPLEMENTED = {
    4: "geometry.py", 5: "geometry.py", 6: "control.py", 7: "lloyd.py", 9: "control.py",
    12: "scat.py", 13: "scat.py", 14: "scat.py", 18: "scat.py", 21: "rafc.py", 24: "rafc.py",
    25: "fuzzy.py", 28: "rafc.py", 29: "rafc.py", 33: "rafc.py", 34: "rafc.py", 35: "rafc.py",
    36: "rafc.py", 47: "scat.py",
}  # fmt: skip


# "eq. 12", "eq 12", "Eq. (12)", "eqn": every form but "eq. (12)" (ranges: "eqs. (4)–(6)").
FORMS = r"\beqs?\.? ?\d|\bEqs?\. ?\(?\d|\beqn"


def _code_lines(path: pathlib.Path) -> list[str]:
    """Lines that hold code and a trailing comment (``x = y  # ...``)."""
    return [ln for ln in path.read_text().splitlines() if "  # " in ln and ln.split("#")[0].strip()]


def test_no_other_equation_tag_form():
    # Given the firmware, the ground station, the simulator, the protocol (with the dialect) and the docs
    assert len(SOURCES) > 60
    for path in SOURCES:
        text = path.read_text()
        # Then no tag is written "eq. 12", "eq 12", "Eq. (12)" or "eqn"
        bad = re.findall(FORMS, text)
        assert not bad, f"{path.name}: {bad}"


def test_every_implemented_equation_is_tagged_on_a_line_of_code():
    # Given each equation the firmware implements and the module that implements it
    for n, module in IMPLEMENTED.items():
        lines = _code_lines(ROOT / "firmware" / module)
        # Then a line of code there carries "eq. (N)"
        assert any(f"eq. ({n})" in ln for ln in lines), f"eq. ({n}) not tagged in firmware/{module}"


# Outside the firmware: the equations the ground station and the simulator compute, and where.
IMPLEMENTED_ELSEWHERE = {
    "groundstation/coverage.py": (4, 5, 6, 9, 10, 47),
    "groundstation/station.py": (10,),  # E_reported: the sum of the robots' E_i
    "groundstation/figures.py": (19,),  # the reference bound E(0) e^(-kt)
    "sitl/sim/lockstep.py": (1,),  # the ideal vehicles
    "sitl/sim/realtime.py": (1,),
    "sitl/sim/autopilot.py": (1,),  # the simulated autopilot's own vehicle
    "sitl/sim/trajectories.py": (47,),  # the density the world and the robots' detections share
}


def test_the_ground_station_and_the_simulator_tag_what_they_compute():
    # Given each equation computed outside the firmware and the module that computes it
    for module, eqs in IMPLEMENTED_ELSEWHERE.items():
        lines = _code_lines(ROOT / module)
        for n in eqs:
            # Then a line of code there carries "eq. (N)"
            assert any(f"eq. ({n})" in ln for ln in lines), f"eq. ({n}) not tagged in {module}"


def test_the_dialect_names_its_equations_in_the_one_form():
    # Given the dialect's descriptions of the controller modes and the COVERAGE_STATE fields
    xml = (ROOT / "protocol" / "swarmcov.xml").read_text()
    # Then each quantity from the paper names its equation as eq. (N)
    for n, what in ((7, "Lloyd"), (18, "Pimenta"), (21, "Robust adaptive fuzzy"), (6, "centroid_x"),
                    (4, "name=\"mass\""), (9, "name=\"error\"")):  # fmt: skip
        line = next(ln for ln in xml.splitlines() if what in ln)
        assert f"eq. ({n})" in line, line.strip()


def test_the_form_check_catches_the_old_forms(tmp_path):
    # Given lines in each of the forms the one form replaced
    for bad in ("x = 1  # eq. 10", "x = 1  # eq 10", "x = 1  # Eq. (10)", "x = 1  # eqn 10"):
        # Then the form check finds it
        assert re.findall(FORMS, bad), bad
    assert not re.findall(FORMS, "x = 1  # eq. (10)")
