"""Faults: specs, [[faults]] tables, what each does to a lockstep run, recover_s."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from firmware import comms
from sitl.sim.faults import Fault, FaultPlan, parse_spec, recover_s
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load, loads, read_text
from sitl.sim.trajectories import ScenarioError


@pytest.mark.parametrize("text, fault", [
    ("death:5@5", Fault("death", 5, 5.0)),
    ("join:3@1.5", Fault("join", 3, 1.5)),
    ("gps:2@4+3", Fault("gps", 2, 4.0, 3.0)),
    ("radio:1@0+0.5", Fault("radio", 1, 0.0, 0.5)),
    ("detect:9@2+1", Fault("detect", 9, 2.0, 1.0)),
    ("autopilot:2@1+2", Fault("autopilot", 2, 1.0, 2.0)),
    ("gcs@5+2", Fault("gcs", None, 5.0, 2.0)),
])  # fmt: skip
def test_specs_parse_and_print_back(text, fault):
    assert parse_spec(text) == fault and parse_spec(fault.spec()) == fault


@pytest.mark.parametrize("text", ["death", "death:5", "death:5@-1", "death:5@5+1", "gps:2@4", "gps:2@4+0",
                                  "gcs:1@5+2", "gcs@5", "quake:1@2", "death:0@1", "death:251@1", "radio:x@1+1",
                                  "death:1@nan", "gps:1@1+inf"])  # fmt: skip
def test_bad_specs_are_refused(text):
    with pytest.raises(ScenarioError):
        parse_spec(text)


def test_bad_specs_on_the_command_line_are_one_line_and_exit_2():
    # Given a malformed spec, and a spec naming a robot the scenario does not have
    for spec in ("gps:1@5", "death:12@1"):
        p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "run", "9r3i", "--duration", "0.1", "--no-figures",
                            "--fault", spec], capture_output=True, text=True, timeout=120)  # fmt: skip
        # Then one line on stderr, status 2, no traceback
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, spec


def _with_faults(table: str) -> str:
    text, _ = read_text("5r1i")
    return text + "\n" + table


def test_a_scenario_faults_table_is_read_and_checked():
    sc = loads(_with_faults('[[faults]]\nkind = "death"\nsysid = 2\nt_s = 1.0\n'
                            '[[faults]]\nkind = "gcs"\nt_s = 2.0\nduration_s = 0.5\n'))  # fmt: skip
    assert sc.faults == [Fault("death", 2, 1.0), Fault("gcs", None, 2.0, 0.5)]
    for bad in ('[[faults]]\nkind = "death"\nsysid = 9\nt_s = 1.0\n',  # 5r1i has 5 robots
                '[[faults]]\nkind = "gps"\nsysid = 1\nt_s = 1.0\n',  # no duration
                '[[faults]]\nkind = "death"\nsysid = 1\nt_s = 1.0\nwhen = 2\n'):  # fmt: skip
        with pytest.raises(ScenarioError):
            loads(_with_faults(bad))


def test_plan_windows():
    fp = FaultPlan([parse_spec("death:2@1"), parse_spec("join:3@2"), parse_spec("radio:1@1+1"),
                    parse_spec("gcs@3+1")], 3)  # fmt: skip
    assert fp.alive(1, 999_999) and not fp.alive(1, 1_000_000) and not fp.alive(1, 10**9)
    assert not fp.alive(2, 1_999_999) and fp.alive(2, 2_000_000)
    assert fp.radio_ok(0, 999_999) and not fp.radio_ok(0, 1_500_000) and fp.radio_ok(0, 2_000_000)
    assert not fp.gcs_ok(3_500_000) and fp.gcs_ok(4_000_000)
    assert fp.alive_mask(2_500_000).tolist() == [True, False, True]


def test_recover_s_is_the_time_until_E_stays_within_the_band():
    t = np.arange(0, 10.01, 0.1)
    E = np.where(t < 5, 1.0, np.where(t < 6, 5.0, 1.0))  # a jump at 5 s that lasts 1 s
    E[0] = 100.0  # E(0): the 1e-3 E(0) floor is 0.1, below 10 % of the final 1.0
    assert recover_s(t, E, 5.0) == pytest.approx(1.0)
    E2 = E.copy()
    E2[-1] = 50.0  # still outside at the end: it never settles
    assert recover_s(t, E2, 5.0) is None
    assert recover_s(t, np.ones_like(t), 5.0) == 0.0


def test_a_dead_robot_stops_moving_and_talking_and_its_neighbours_presume_it_dead():
    # Given 5R1I with robot 2 dying at 2.5 s (after NBR_FD_BOOT = 40 of its gaps were heard)
    sim = Simulation(load("5r1i"), RunOptions(duration_s=3.0, faults=[parse_spec("death:2@2.5")]))
    res = sim.run()
    # Then it does not move after 2.5 s, and within 0.5 s every other robot presumes it
    # dead once and leaves it out of its cell (and presumes nobody else dead)
    i1 = int(np.argmin(np.abs(res.t_s - 2.5)))
    assert np.array_equal(res.robot_xy[i1 + 1, 1], res.robot_xy[-1, 1])
    for nd in res.nodes:
        if nd.sysid != 2:
            assert nd.rx_counts[comms.RX_PRESUMED_DEAD] == 1, nd.sysid
            assert not nd.use[nd.slot_of(2)]
    assert res.faults == [Fault("death", 2, 2.5)]


def test_a_robot_that_joins_late_is_silent_until_it_boots():
    sim = Simulation(load("5r1i"), RunOptions(duration_s=2.0, faults=[parse_spec("join:3@1")]))
    res = sim.run()
    i1 = int(np.argmin(np.abs(res.t_s - 1.0)))
    assert np.array_equal(res.robot_xy[0, 2], res.robot_xy[i1, 2])  # parked until it boots
    assert not np.array_equal(res.robot_xy[i1, 2], res.robot_xy[-1, 2])  # then covers
    assert res.nodes[2].ticks == pytest.approx(100, abs=1)  # 1 s of 100 Hz ticks


def test_without_gps_a_robot_stops_and_broadcasts_no_position_and_its_neighbours_ignore_it():
    sim = Simulation(load("5r1i"), RunOptions(duration_s=2.0, faults=[parse_spec("gps:4@0.5+3")]))
    res = sim.run()
    i = np.flatnonzero(res.t_s >= 1.0)
    assert np.allclose(res.robot_xy[i[0], 3], res.robot_xy[-1, 3])  # commands zero without a position
    for nd in res.nodes:
        if nd.sysid != 4:
            assert not nd.use[nd.slot_of(4)]  # COVERAGE_STATE said: no position


def test_a_silent_radio_is_not_heard_while_the_robot_still_hears():
    sim = Simulation(load("5r1i"), RunOptions(duration_s=1.5, faults=[parse_spec("radio:1@0.5+5")]))
    res = sim.run()
    assert res.link["1"]["received"] < res.link["2"]["received"] / 2
    assert res.nodes[0].n_nbr == 4  # robot 1 hears everyone


def test_a_ground_station_outage_stops_its_sampling_in_lockstep(tmp_path):
    sim = Simulation(load("5r1i"), RunOptions(duration_s=2.0, faults=[parse_spec("gcs@0.5+1")]))
    res = sim.run()
    assert not np.any((res.t_s >= 0.5) & (res.t_s < 1.5)) and np.any(res.t_s >= 1.5)


def test_run_writes_faults_with_recover_s_into_summary_json(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "run", "5r1i", "--duration", "3", "--fault", "death:2@1",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    (f,) = s["faults"]
    assert (f["kind"], f["sysid"], f["t_s"], f["duration_s"]) == ("death", 2, 1.0, None)
    assert f["recover_s"] is None or 0.0 <= f["recover_s"] <= 2.0
    assert (tmp_path / "figures" / "coverage_error.png").stat().st_size > 0


def test_faults_are_a_sweep_axis(tmp_path):
    # Given a sweep over no fault and one death
    from sitl.app.sweep import build_spec, run_sweep

    spec = build_spec("5r1i", ["lloyd"], {"fault": ["none", "death:2@0.5"]}, 1, duration_s=1.0)
    res = run_sweep(spec, tmp_path, workers=1, progress=False, figures=False)
    # Then each value is one row, and the death costs coverage
    rows = {r["fault"]: float(r["E_mean_last_half"]) for r in res.rows}
    assert set(rows) == {"none", "death:2@0.5"} and rows["death:2@0.5"] > rows["none"]
    with pytest.raises(ScenarioError):
        build_spec("5r1i", ["lloyd"], {"fault": ["death:9@1"]}, 1, duration_s=1.0)


def test_a_sweep_with_faults_has_each_runs_recover_s_and_one_without_has_no_such_column(tmp_path):
    # Given a sweep over no fault, one death, and a run with two faults
    from sitl.app.sweep import build_spec, run_sweep

    values = ["none", "death:2@0.5", "radio:3@0.2+0.3;gps:4@0.2+0.3"]
    spec = build_spec("5r1i", ["lloyd"], {"fault": values}, 1, duration_s=2.0)
    res = run_sweep(spec, tmp_path, workers=1, progress=False, figures=False)
    rows = {r["fault"]: r["recover_s"] for r in res.rows}
    # Then recover_s is empty without a fault, and each fault's recover_s of the same run
    # (summary.json's), in the order of the fault column, ';' between them
    assert rows["none"] == ""
    for v in values[1:]:
        sim = Simulation(load("5r1i"), RunOptions(controller="lloyd", duration_s=2.0, seed=spec.seeds[0],
                                                  faults=[parse_spec(x) for x in v.split(";")]))  # fmt: skip
        r = sim.run()
        want = ["" if f["recover_s"] is None else f"{f['recover_s']:.9g}" for f in sim.faults.summary(r.t_s, r.E_true)]
        assert rows[v].split(";") == want and any(want), (v, rows[v])
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0].split(",")
    assert header[-1] == "recover_s"
    plain = build_spec("5r1i", ["lloyd"], {"loss": [0.0]}, 1, duration_s=1.0)
    assert "recover_s" not in plain.columns


def test_an_autopilot_fault_silences_the_simulated_autopilot_for_its_duration():
    # Given 9R3I on PX4 autopilots with robot 2's autopilot silent from 1 s for 0.5 s
    sim = Simulation(load("9r3i-px4"), RunOptions(duration_s=2.0, faults=[parse_spec("autopilot:2@1+0.5")]))
    seen = []
    orig = sim._apply_autopilot_faults

    def spy(t_us: int) -> None:
        orig(t_us)
        seen.append((t_us, "silent" in sim.aps[1].faults, "silent" in sim.aps[0].faults))

    sim._apply_autopilot_faults = spy
    sim.run()
    # Then its autopilot is silent exactly in [1, 1.5) s, and nobody else's is
    assert all(s == (1_000_000 <= t < 1_500_000) and not other for t, s, other in seen)
    assert any(s for _, s, _ in seen)
    # And an autopilot fault on an ideal vehicle is refused
    with pytest.raises(ScenarioError):
        Simulation(load("5r1i"), RunOptions(duration_s=1.0, faults=[parse_spec("autopilot:1@0.5+0.1")]))


def test_death_join_and_detect_apply_to_robots_with_a_simulated_autopilot():
    # Given 9R3I on PX4/ArduPilot autopilots: robot 2 dies at 6 s (after taking off and
    # covering), robot 3 boots at 2 s, robot 4's camera sees nothing for the whole run
    faults = [parse_spec(s) for s in ("death:2@6", "join:3@2", "detect:4@0+100")]
    sim = Simulation(load("9r3i-px4"), RunOptions(duration_s=7.0, faults=faults))
    ap3_start = list(sim.aps[2].pos)
    res = sim.run()
    t = res.t_s
    # Then the dead robot and its autopilot stop at 6 s: no more ticks, no motion, nothing sent
    i6 = int(np.flatnonzero(t >= 6.0)[0])
    assert np.array_equal(res.robot_xy[i6 + 1, 1], res.robot_xy[-1, 1])
    assert not np.array_equal(res.robot_xy[0, 1], res.robot_xy[i6, 1])  # it had been flying
    assert res.nodes[1].ticks == pytest.approx(600, abs=1)
    assert sim.aps[1]._t_us < 6_000_000 and not sim.ap_out[1]
    # And the late robot and its autopilot boot together at 2 s, then arm and take off
    assert res.nodes[2].ticks == pytest.approx(500, abs=1)
    i2 = int(np.flatnonzero(t >= 2.0)[0])
    assert np.array_equal(res.robot_xy[i2 - 1, 2], ap3_start)
    assert sim.aps[2].armed and sim.aps[2].alt_m > 0.5
    # And no detection reached robot 4's companion, while the others track the intruders
    assert res.nodes[3].n_intr == 0
    assert all(nd.n_intr > 0 for k, nd in enumerate(res.nodes) if k not in (1, 3))
