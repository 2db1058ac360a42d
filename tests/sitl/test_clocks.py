"""Robot clocks that boot apart and run fast or slow: each firmware ticks on its own time."""

from __future__ import annotations

import math

import pytest

from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load


def _sim(offset_ms: float, drift_ppm: float, duration: float = 5.0, seed: int = 3) -> Simulation:
    sc = load("5r1i")
    sc.clock_offset_ms, sc.clock_drift_ppm = offset_ms, drift_ppm
    return Simulation(sc, RunOptions(duration_s=duration, seed=seed))


def test_each_robot_ticks_at_its_own_rate_and_boots_at_its_own_time():
    # Given clocks up to 50 ms apart at boot and up to 2 % fast or slow
    sim = _sim(50.0, 20_000.0)
    sim.run()
    world_ticks = int(round(5.0 / sim.dt))
    assert len(set(sim.clock_offset_us)) == 5 and max(sim.clock_offset_us) <= 50_000
    for node, off, d in zip(sim.nodes, sim.clock_offset_us, sim.clock_drift_ppm, strict=True):
        # Then a robot's tick count is the world's scaled by its rate (to one tick)
        assert abs(node.ticks - world_ticks * (1 + d * 1e-6)) <= 1.0
        assert node.boot_us == off
    assert max(n.ticks for n in sim.nodes) - min(n.ticks for n in sim.nodes) >= 5


def test_the_swarm_still_covers_with_realistic_clocks():
    # 40 ms boot spread and 100 ppm (a cheap crystal): coverage is unaffected
    res = _sim(40.0, 100.0, duration=5.0).run()
    assert res.E_true[res.t_s >= 2.0].max() < 0.03 * res.E0


def test_clocks_are_seeded():
    a, b, c = _sim(30.0, 500.0), _sim(30.0, 500.0), _sim(30.0, 500.0, seed=4)
    assert (a.clock_offset_us, a.clock_drift_ppm) == (b.clock_offset_us, b.clock_drift_ppm)
    assert a.clock_offset_us != c.clock_offset_us
    ra, rb = a.run(), b.run()
    assert ra.E_true.tobytes() == rb.E_true.tobytes()


def test_without_a_clocks_table_every_robot_runs_on_world_time():
    sim = _sim(0.0, 0.0, duration=1.0)
    sim.run()
    assert sim.clock_offset_us == [0] * 5 and all(n.ticks == 100 for n in sim.nodes)
    assert not any(math.isnan(d) for d in sim.clock_drift_ppm)


@pytest.mark.parametrize("table", ["[clocks]\noffset_ms = -1.0\n", "[clocks]\ndrift_ppm = 1e9\n",
                                   "[clocks]\nskew = 1.0\n"])  # fmt: skip
def test_bad_clock_tables_are_one_line_errors(tmp_path, capsys, table):
    text = ('name = "t"\nrobots = [[-1.0, 0.0], [1.0, 0.0]]\n[domain]\n'
            'vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]\n' + table)  # fmt: skip
    p = tmp_path / "s.toml"
    p.write_text(text)
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "clocks" in err


def test_a_robot_on_its_own_clock_replays_bit_for_bit(tmp_path, capsys):
    sc = load("5r1i")
    sc.clock_offset_ms, sc.clock_drift_ppm = 25.0, 3000.0
    Simulation(sc, RunOptions(duration_s=1.5, record_dir=tmp_path)).run()
    assert main(["replay", str(tmp_path / "robot-2.swcrec")]) == 0
    assert "match" in capsys.readouterr().out
