"""`swarmcov paper`: figures and a report whose numbers come from the run."""

from __future__ import annotations

import re

import numpy as np
import pytest

from groundstation.coverage import coverage_error
from firmware.control import available_controllers
from sitl.cli import main
from sitl.scenario import load


@pytest.mark.skipif(len(available_controllers()) < 3, reason="needs all three controllers")
def test_paper_writes_figures_and_a_report_of_measured_numbers(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--duration", "1.0"]) == 0
    for f in ("fig1_5r1i.png", "fig2_5r2i.png", "fig3_9r3i.png", "fig4_9r3i_error.png"):
        assert (tmp_path / f).read_bytes()[:4] == b"\x89PNG"
    md = (tmp_path / "paper.md").read_text()
    for name in ("5R1I", "5R2I", "9R3I"):
        assert f"## {name}" in md
    # one row per scenario and controller, and E(0) is the ground station's own number
    for name in ("5r1i", "5r2i", "9r3i"):
        sc = load(name)
        intr = np.array([tr.position(0.0) for tr in sc.intruders])
        E0 = coverage_error(sc.robots, intr, sc.domain, sc.density.amp, sc.density.sigma, sc.density.base).E
        section = md.split(f"## {name.upper()}")[1].split("## ")[0]
        for c in ("lloyd", "scat", "rafc"):
            row = re.search(rf"^\| {c} \| ([0-9.]+) \|", section, re.M)
            assert row and float(row.group(1)) == pytest.approx(E0, abs=1e-3)
    assert "## The paper's two claims" in md and md.count("**Holds.**") + md.count("**Does not hold**") == 2
    assert "RAFC/SCAT control-step cost" in md
    assert "## Robustness (9R3I)" in md and "disturbance 0.1 m/s" in md


def test_paper_rejects_a_bad_duration(capsys):
    assert main(["paper", "--duration", "-1"]) == 2
    assert capsys.readouterr().err.startswith("swarmcov: error:")
