"""`swarmcov paper`: figures and a report whose numbers come from the run."""

from __future__ import annotations

import re

import numpy as np
import pytest

from matplotlib.colors import to_hex

from firmware.control import available_controllers
from groundstation.coverage import coverage_error
from groundstation.figures import INTRUDER_COLOUR, ROBOT_COLOUR
from sitl.app.cli import main
from sitl.app.paper import MUCH_LOWER, SIMILAR
from sitl.sim.scenario import load
from tests.figcheck import capture_figures, image, markers


def _tables(md: str) -> dict[str, dict[str, list[str]]]:
    """Per scenario section, each controller's table row as its cells."""
    out = {}
    for name in ("5r1i", "5r2i", "9r3i"):
        section = md.split(f"## {name.upper()}\n")[1].split("## ")[0]
        rows = [ln.strip("| ").split(" | ") for ln in section.splitlines() if ln.startswith("| ")]
        head, body = rows[0], rows[1:]
        out[name] = {r[0]: dict(zip(head, r)) for r in body}
    return out


@pytest.mark.skipif(len(available_controllers()) < 3, reason="needs all three controllers")
def test_paper_writes_figures_and_a_report_of_measured_numbers(tmp_path, capsys, monkeypatch):
    # Given `swarmcov paper` run for 1 s per scenario
    figs = capture_figures(monkeypatch)
    assert main(["paper", "--out", str(tmp_path), "--duration", "1.0"]) == 0
    md = (tmp_path / "paper.md").read_text()
    tables = _tables(md)
    # Then one row per scenario and controller, and E(0) is the ground station's own number
    for name in ("5r1i", "5r2i", "9r3i"):
        sc = load(name)
        intr = np.array([tr.position(0.0) for tr in sc.intruders])
        E0 = coverage_error(sc.robots, intr, sc.domain, sc.density.amp, sc.density.sigma, sc.density.base).E
        assert set(tables[name]) == {"lloyd", "scat", "rafc"}
        for c in ("lloyd", "scat", "rafc"):
            assert float(tables[name][c]["E(0)"]) == pytest.approx(E0, abs=1e-3)
    # And each claim's verdict follows from the numbers the report prints
    mean = {(n, c): float(tables[n][c]["mean E, last half"]) for n in tables for c in tables[n]}
    claim1 = re.search(r"RAFC/SCAT: 5R1I ([0-9.]+), 5R2I ([0-9.]+), 9R3I ([0-9.]+)\.", md)
    ratios = [float(q) for q in claim1.groups()]
    for n, q in zip(("5r1i", "5r2i", "9r3i"), ratios):
        assert q == pytest.approx(mean[(n, "rafc")] / mean[(n, "scat")], rel=0.01)
    # (the printed numbers are rounded: a ratio within 1 % of a criterion's bound cannot decide)
    similar = all(1 / SIMILAR <= q <= SIMILAR for q in ratios)
    verdict1 = md.split("**1. ")[1].split("\n")[0]
    if not any(abs(q / b - 1) < 0.01 for q in ratios for b in (SIMILAR, 1 / SIMILAR)):
        assert ("**Holds.**" in verdict1) == similar and ("**Does not hold**" in verdict1) != similar
    claim2 = re.search(r"cost: ([0-9.]+) for the compiled step \(([0-9]+) ns vs ([0-9]+) ns\)", md)
    q_ns, rafc_ns, scat_ns = float(claim2[1]), float(claim2[2]), float(claim2[3])
    assert (rafc_ns, scat_ns) == (float(tables["9r3i"]["rafc"]["compiled step ns"]),
                                  float(tables["9r3i"]["scat"]["compiled step ns"]))  # fmt: skip
    assert q_ns == pytest.approx(rafc_ns / scat_ns, abs=0.006)
    verdict2 = md.split("**2. ")[1].split("\n")[0]
    if abs(rafc_ns / scat_ns / MUCH_LOWER - 1) >= 0.01:
        assert ("**Holds.**" in verdict2) == (rafc_ns / scat_ns <= MUCH_LOWER)
    assert "## Robustness (9R3I)" in md and "disturbance 0.1 m/s" in md
    # And the figures: Figs. 1-3 show every robot and intruder of their scenario in each
    # panel, Fig. 4 both methods' E_true on 9R3I from the table's E(0)
    for f in ("fig1_5r1i.png", "fig2_5r2i.png", "fig3_9r3i.png", "fig4_9r3i_error.png"):
        image(tmp_path / f)
    assert len(figs) == 4
    for fig, name in zip(figs[:3], ("5r1i", "5r2i", "9r3i")):
        sc = load(name)
        shown = [ax for ax in fig.axes if ax.get_title().startswith("t = ")]
        assert len(shown) == 3  # t = 0, 0.2 and 1 s of a 1 s run
        for ax in shown:
            dots = markers(ax)
            assert dots[to_hex(ROBOT_COLOUR)].shape == (len(sc.robots), 2)
            assert dots[to_hex(INTRUDER_COLOUR)].shape == (len(sc.intruders), 2)
    lines = {ln.get_label(): ln.get_ydata() for ln in figs[3].axes[0].get_lines()}
    for label, c in (("Method I (SCAT, eq. (18))", "scat"), ("Method II (RAFC, eq. (21))", "rafc")):
        assert lines[label][0] == pytest.approx(float(tables["9r3i"][c]["E(0)"]), abs=1e-3)
        half = lines[label][len(lines[label]) // 2 :]
        assert float(np.mean(half)) == pytest.approx(mean[("9r3i", c)], rel=0.01)


def test_paper_rejects_a_bad_duration(capsys):
    assert main(["paper", "--duration", "-1"]) == 2
    assert capsys.readouterr().err.startswith("swarmcov: error:")
