"""End to end: scenarios through firmware, radio and ground station to files on disk."""

from __future__ import annotations

import argparse
import csv
import json
import pathlib

import numpy as np
import pytest
from matplotlib.colors import to_hex

from groundstation.figures import INTRUDER_COLOUR, ROBOT_COLOUR
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.app.runner import run_and_write
from sitl.sim.scenario import load
from tests.figcheck import capture_figures, image, markers

PAPER = ("5r1i", "5r2i", "9r3i")


def _args(**kw) -> argparse.Namespace:
    base = dict(controller=None, duration=None, seed=None, noise=None, detect_noise=None,
                disturbance=None, param=[])  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def _rows(path: pathlib.Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_a_run_writes_tlog_csvs_summary_and_figures(tmp_path, monkeypatch):
    figs = capture_figures(monkeypatch)
    summary = run_and_write(load("9r3i"), tmp_path, _args(duration=2.0))
    cov = _rows(tmp_path / "coverage.csv")
    truth = _rows(tmp_path / "truth.csv")
    assert cov[0][:3] == ["t_s", "E_true", "E_reported"]
    assert truth[0] == ["t_s", "kind", "id", "x_m", "y_m"]
    t_cov = [float(r[0]) for r in cov[1:]]
    assert len(t_cov) == 21 and np.allclose(np.diff(t_cov), 0.1)  # 10 Hz over 2 s
    # truth rows at the same t_s values: 9 robots + 3 intruders per sample
    by_t = {}
    for r in truth[1:]:
        by_t.setdefault(r[0], []).append(r[1])
    assert [float(t) for t in by_t] == t_cov
    assert all(v.count("robot") == 9 and v.count("intruder") == 3 for v in by_t.values())
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in ("scenario", "controller", "seed", "duration_s", "domain", "density", "E0",
                "E_final", "wall_s", "realtime_factor"):  # fmt: skip
        assert key in s
    assert s == json.loads(json.dumps(summary))
    assert s["density"] == {"A": 0.64, "sigma": 0.5, "base": 1.0}
    assert s["E0"] == pytest.approx(float(cov[1][1]))
    assert (tmp_path / "telemetry.tlog").stat().st_size > 10_000
    # The figures draw this run: snapshots at 0, 0.2, 1 and 2 s with every robot and intruder
    # (the last at truth.csv's final positions), E_true and E_reported as in coverage.csv,
    # and one loss bar per robot
    for name in ("snapshots.png", "coverage_error.png", "link_loss.png"):
        image(tmp_path / "figures" / name)
    snaps, err, links = figs
    shown = [ax for ax in snaps.axes if ax.get_title().startswith("t = ")]
    assert [ax.get_title() for ax in shown] == ["t = 0.00 s", "t = 0.20 s", "t = 1.00 s", "t = 2.00 s"]
    last = [r for r in truth[1:] if float(r[0]) == 2.0]
    dots = markers(shown[-1])
    for kind, colour in (("robot", ROBOT_COLOUR), ("intruder", INTRUDER_COLOUR)):
        xy = np.array([[float(r[3]), float(r[4])] for r in last if r[1] == kind])
        assert dots[to_hex(colour)] == pytest.approx(xy, abs=1e-6)
    lines = {ln.get_label(): ln.get_ydata() for ln in err.axes[0].get_lines()}
    for i, col in ((1, "E_true"), (2, "E_reported")):
        csv_e = np.array([float(r[i]) if r[i] else np.nan for r in cov[1:]])
        assert np.allclose(lines[col], csv_e[np.isfinite(csv_e) & (csv_e > 0)], rtol=1e-6)
    assert len(links.axes[0].patches) == 9


def test_one_seed_gives_byte_identical_outputs(tmp_path):
    # Given noise, detection noise and a disturbance (every random stream in use)
    kw = dict(duration=1.5, noise=0.01, detect_noise=0.02, disturbance=0.1, seed=7)
    run_and_write(load("5r2i"), tmp_path / "a", _args(**kw), figures=False)
    run_and_write(load("5r2i"), tmp_path / "b", _args(**kw), figures=False)
    run_and_write(load("5r2i"), tmp_path / "c", _args(**{**kw, "seed": 8}), figures=False)
    for name in ("telemetry.tlog", "coverage.csv", "truth.csv"):
        a = (tmp_path / "a" / name).read_bytes()
        assert a == (tmp_path / "b" / name).read_bytes(), name
    assert (tmp_path / "a" / "truth.csv").read_bytes() != (tmp_path / "c" / "truth.csv").read_bytes()


@pytest.mark.parametrize("name", PAPER)
def test_lloyd_converges_and_tracks_moving_intruders(name):
    res = Simulation(load(name), RunOptions(controller="lloyd", duration_s=10.0)).run()
    E, t, E0 = res.E_true, res.t_s, res.E0
    assert E0 > 1.0
    # E_true falls below 1% of E(0) within 3 s...
    assert E[t <= 3.0].min() < 0.01 * E0
    # ...and stays below 3% of E(0) while the intruders keep moving
    assert E[t >= 2.0].max() < 0.03 * E0
    # the intruders did move, so this is tracking, not a static optimum
    moved = res.intruder_xy - res.intruder_xy[0]
    assert np.hypot(moved[..., 0], moved[..., 1]).max() > 0.5
    # and the swarm's own belief agrees with the truth once every robot hears the others
    assert res.E_reported[-1] == pytest.approx(E[-1], rel=0.2, abs=1e-3)
