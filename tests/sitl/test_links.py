"""Degraded links in the SITL: the [links] table, CLI flags, and the firmware living with them.

Statistical checks allow 5 standard errors of the estimator (as tests/protocol/test_netem.py
does), so they fail when the model or its wiring is wrong, not when a seed is unlucky.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware import control as C
from firmware.comms import RX_BAD
from groundstation.coverage import coverage_error
from protocol.netem import NetemConfig
from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.network import GCS
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load, loads

Z = 5.0

TINY = """
name = "tiny"
robots = [[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
[domain]
vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]
"""

# 5R1I with its own [links] appended (the built-in file has none).
FIVE = load("5r1i")


def five(links: str) -> str:
    from sitl.sim.scenario import read_text

    return read_text("5r1i")[0] + "\n" + links


def binomial_tol(p: float, n: int) -> float:
    return Z * math.sqrt(p * (1.0 - p) / n)


def _measured(res) -> tuple[float, int]:
    a = res.link["all"]
    return a["loss"], a["received"] + a["lost"]


# --------------------------------------------------------------------------- parsing and layering


def test_layers_default_class_override_then_cli():
    sc = loads(TINY + """
[links]
default = { delay_ms = 10, loss = 0.1 }
robot_to_gcs = { delay_ms = 30 }
[[links.override]]
from = 2
to = 3
loss = 0.5
[[links.override]]
from = 3
to = "gcs"
ge = [0.1, 0.3]
[[links.override]]
to = 1
jitter_ms = 2
""", "t.toml")  # fmt: skip
    cfg = Simulation(sc, RunOptions(duration_s=0.1)).link_configs
    assert cfg[(0, 1)] == NetemConfig(delay_ms=10, loss=0.1)
    assert cfg[(1, 2)] == NetemConfig(delay_ms=10, loss=0.5)  # override over default
    assert cfg[(2, GCS)] == NetemConfig(delay_ms=30, ge=(0.1, 0.3, 1.0, 0.0))  # ge replaces loss
    assert cfg[(0, GCS)] == NetemConfig(delay_ms=30, loss=0.1)  # class over default
    assert cfg[(GCS, 0)] == NetemConfig(delay_ms=10, loss=0.1, jitter_ms=2)  # "to" only: a fan-in
    assert cfg[(1, 0)] == NetemConfig(delay_ms=10, loss=0.1, jitter_ms=2)
    # command-line flags win over every layer, for every link
    cli = Simulation(sc, RunOptions(duration_s=0.1, links={"loss": 0.2, "delay_ms": 5})).link_configs
    assert cli[(2, GCS)] == NetemConfig(delay_ms=5, loss=0.2)
    assert cli[(GCS, 0)] == NetemConfig(delay_ms=5, loss=0.2, jitter_ms=2)
    # a layer may lean on a lower one: reorder needs the default's delay
    ok = loads(TINY + "[links]\ndefault = { delay_ms = 10 }\nrobot_to_robot = { reorder = 0.1 }\n", "t.toml")
    assert Simulation(ok, RunOptions(duration_s=0.1)).link_configs[(0, 1)].reorder == 0.1


def _bad(capsys, argv) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("swarmcov: error:"), err
    return lines[0]


@pytest.mark.parametrize(
    "links, where",
    [
        ("default = { loss = 1.5 }", "scenario.toml.links.default: loss must be in [0, 1]"),
        ("default = { los = 0.1 }", "unknown key 'los'; did you mean 'loss'?"),
        ("default = 3", "links.default: expected a table"),
        ("bogus = {}", "links: unknown key 'bogus'"),
        ("robot_to_robot = { reorder = 0.1 }", "links.robot_to_robot: reorder needs delay_ms > 0"),
        ("default = { rate_bps = 1.5 }", "links.default: rate_bps must be a positive whole number"),
        ("radio = \"shared\"", "links.radio: expected one of per_sender, channel, per_link"),
        ("[[links.override]]\nfrom = 9\nloss = 0.1", "links.override[0].from: expected a robot sysid 1..3"),
        ("[[links.override]]\nloss = 0.1", "links.override[0]: needs 'from' and/or 'to'"),
        ("[[links.override]]\nfrom = 2\nto = 2", "links.override[0]: 'from' and 'to' are the same"),
        ("[[links.override]]\nfrom = 1\ndelay = 5", "links.override[0]: unknown key 'delay'"),
        ("[[links.partition]]\nstart_s = 1\nend_s = 2\ngroups = [[1, 2], [2, 3]]", "sysid 2 is in groups[0]"),
        ("[[links.partition]]\nstart_s = 1\nend_s = 2\ngroups = [[1], [7]]", "links.partition[0].groups"),
        ("[[links.partition]]\nstart_s = 3\nend_s = 2\ngroups = [[1], [2]]", "start_s < end_s"),
        ("[[links.partition]]\nstart_s = 1\ngroups = [[1], [2]]", "missing key 'end_s'"),
    ],
)
def test_bad_link_tables_are_one_line_naming_file_and_key(capsys, tmp_path, links, where):
    text = TINY + ("[links]\n" + links if not links.startswith("[[") else links) + "\n"
    p = tmp_path / "scenario.toml"
    p.write_text(text)
    assert where in _bad(capsys, ["run", str(p), "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(
    "flags, where",
    [
        (["--loss", "2"], "argument --loss: loss must be in [0, 1]"),
        (["--latency", "-5"], "argument --latency"),
        (["--rate", "12.5"], "argument --rate: rate_bps must be a positive whole number"),
        (["--ge", "0.1,2"], "argument --ge: ge r must be in [0, 1]"),
        (["--ge", "0.1", "--loss", "0.1"], "--loss and --ge are exclusive"),
        (["--reorder", "0.1"], "reorder needs delay_ms > 0"),
        (["--corrupt", "x"], "argument --corrupt: expected a number"),
        (["--range", "0"], "argument --range"),
    ],
)
def test_bad_link_flags_are_one_line(capsys, tmp_path, flags, where):
    p = tmp_path / "scenario.toml"
    p.write_text(TINY)
    assert where in _bad(capsys, ["run", str(p), "--out", str(tmp_path / "o"), "--duration", "0.1", *flags])


def test_cli_flags_override_the_scenario_end_to_end(tmp_path):
    p = tmp_path / "scenario.toml"
    p.write_text(five("[links]\ndefault = { loss = 0.05, delay_ms = 20 }\n"))
    out = tmp_path / "o"
    assert main(["run", str(p), "--out", str(out), "--no-figures", "--duration", "5", "--loss", "0.4"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["link_overrides"] == {"loss": 0.4}
    loss, n = s["link"]["all"]["loss"], s["link"]["all"]["received"] + s["link"]["all"]["lost"]
    assert abs(loss - 0.4) <= binomial_tol(0.4, n)
    # per-robot received/lost table and the belief gap are in summary.json
    assert {str(i) for i in range(1, 6)} <= set(s["link"])
    assert all(s["link"][str(i)]["received"] > 0 for i in range(1, 6))
    assert s["E_gap_mean_last_half"] >= 0.0 and math.isfinite(s["E_gap_mean_last_half"])


# --------------------------------------------------------------------------- measured against configured


def test_measured_loss_matches_configured_loss():
    p = 0.25
    sc = loads(five(f"[links]\ndefault = {{ loss = {p} }}\n"), "lossy.toml")
    res = Simulation(sc, RunOptions(duration_s=10.0)).run()
    loss, n = _measured(res)
    assert n > 1500
    assert abs(loss - p) <= binomial_tol(p, n), (loss, n)
    for sysid in range(1, 6):
        st = res.link[str(sysid)]
        m = st["received"] + st["lost"]
        assert abs(st["loss"] - p) <= binomial_tol(p, m), (sysid, st)
    # and a perfect scenario loses nothing
    clean = Simulation(FIVE, RunOptions(duration_s=2.0)).run()
    assert clean.link["all"]["lost"] == 0 and clean.link["all"]["received"] > 0


def _gcs_delivery_times(sc, out, **links) -> list[int]:
    """The station times (µs) at which the ground station received frames, in order: its tlog
    records' stamps (from 0), each once."""
    Simulation(sc, RunOptions(duration_s=1.0, links=links, out_dir=out, tlog_zero_time=True)).run()
    tlog = (out / "telemetry.tlog").read_bytes()
    times: list[int] = []
    i = 0
    while i + 8 < len(tlog):
        t = int.from_bytes(tlog[i : i + 8], "big")
        if not times or times[-1] != t:
            times.append(t)
        f = tlog[i + 8 :]
        i += 8 + 12 + f[1] + (13 if f[2] & 1 else 0)  # a MAVLink 2 frame (signed: 13 more)
    return times


def test_latency_shifts_every_delivery_by_the_configured_delay(tmp_path):
    base = _gcs_delivery_times(FIVE, tmp_path / "base")
    period = 10_000  # a zero-latency frame is delivered at the next base tick
    for ms in (50, 200):
        shifted = _gcs_delivery_times(FIVE, tmp_path / str(ms), delay_ms=ms)
        # first delivery: the first send time plus the delay
        assert shifted[0] == base[0] - period + ms * 1000
        # every later one too (send times do not depend on the link), up to the run's end
        expect = [t - period + ms * 1000 for t in base]
        assert shifted == expect[: len(shifted)]
        assert len(shifted) < len(base)


FAR = """
name = "far"
robots = [[-1.8, -1.8], [-1.3, -1.8], [1.8, 1.8]]
[domain]
vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]
[vehicle]
vmax_mps = 0.01
"""


def test_range_cutoff_isolates_the_far_robot():
    sc = loads(FAR + "[links]\nrobot_to_robot = { range_m = 1.0 }\n", "far.toml")
    sim = Simulation(sc, RunOptions(duration_s=1.0))
    assert sim.net.links[(0, 1)].uses_distance and not sim.net.links[(0, GCS)].uses_distance
    res = sim.run()
    n1, n2, n3 = sim.nodes
    assert n3.n_nbr == 0 and n3.ctl["nused"] == 0  # heard nobody: 5 m away from both
    assert set(n1.nbr_id[: n1.n_nbr]) == {2} and set(n2.nbr_id[: n2.n_nbr]) == {1}
    assert n1.ctl["nused"] == 1
    assert all(res.link[str(s)]["received"] > 0 for s in (1, 2, 3))  # the ground station hears all
    # the same cut-off from the command line (--range), over the scenario without [links]
    sim2 = Simulation(loads(FAR, "far.toml"), RunOptions(duration_s=0.5, links={"range_m": 1.0}))
    sim2.run()
    assert sim2.nodes[2].n_nbr == 0 and sim2.nodes[0].n_nbr == 1
    # without a range everyone hears everyone
    sim3 = Simulation(loads(FAR, "far.toml"), RunOptions(duration_s=0.5))
    sim3.run()
    assert sim3.nodes[2].n_nbr == 2


def test_shared_radio_serialises_each_frame_once():
    # 46080 bit/s (57600 baud, 8N1): each robot's frames queue once for all receivers.
    sc = loads(five("[links]\nrobot_to_robot = { rate_bps = 46080 }\n"), "rate.toml")
    sim = Simulation(sc, RunOptions(duration_s=0.5))
    radios = {id(r): r for r in sim.net.radios.values()}
    assert len(radios) == 5  # one per robot, shared by its four robot receivers
    assert sim.net.radios[(0, 1)] is sim.net.radios[(0, 4)]
    assert (0, GCS) not in sim.net.radios  # the ground-station link has no rate
    assert sim.net.links[(0, 1)].__class__.__name__ == "PerfectLink"  # rate moved to the radio
    times = []
    recv = sim.nodes[1].radio_in

    def spy(t_us: int, data: bytes) -> None:
        times.append(t_us)
        recv(t_us, data)

    sim.nodes[1].radio_in = spy  # type: ignore[method-assign]
    sim.run()
    assert times and all(t % 10_000 == 0 for t in times)  # delivered on base ticks
    # per-link semantics are still there: radio = "per_link" keeps netem's own rate stage
    own = loads(five("[links]\nradio = \"per_link\"\nrobot_to_robot = { rate_bps = 46080 }\n"), "r2.toml")
    sim2 = Simulation(own, RunOptions(duration_s=0.1))
    assert not sim2.net.radios and sim2.net.links[(0, 1)].config.rate_bps == 46080


def test_one_channel_makes_the_swarm_share_its_air_time():
    # 5 robots send ~12.7 kbit/s each: a 20 kbit/s radio per robot carries it all,
    # one 20 kbit/s channel for the whole swarm cannot (its queue overflows).
    links = "default = { rate_bps = 20000, limit_frames = 20 }"
    per = Simulation(loads(five(f"[links]\n{links}\n"), "a.toml"), RunOptions(duration_s=2.0))
    one = Simulation(loads(five(f'[links]\nradio = "channel"\n{links}\n'), "b.toml"), RunOptions(duration_s=2.0))
    assert len({id(r) for r in per.net.radios.values()}) == 6  # 5 robots + the ground station
    assert len({id(r) for r in one.net.radios.values()}) == 1
    r_per, r_one = per.run(), one.run()
    assert sum(r.drops for r in {id(r): r for r in per.net.radios.values()}.values()) == 0
    assert r_per.link["all"]["lost"] == 0
    drops = next(iter(one.net.radios.values())).drops
    assert drops > 0 and r_one.link["all"]["loss"] > 0.4


# --------------------------------------------------------------------------- firmware under degraded links


def _watch(sim: Simulation, fn) -> list:
    """Call fn(t_s) at every ground-station sample; return what it returned."""
    out = []
    duration = sim.duration_s

    def progress(frac: float) -> None:
        out.append(fn(round(frac * duration, 6)))

    sim.run(progress)
    return out


def test_partitioned_robot_covers_alone_then_rejoins():
    # The partition starts once every failure detector has its history (NBR_FD_BOOT gaps:
    # 2 s at 20 Hz); before that a silent neighbour is kept for NBR_TIMEOUT_MS.
    sc = loads(five("""
[[links.partition]]
start_s = 2.5
end_s = 4.5
groups = [[5], [1, 2, 3, 4]]
"""), "split.toml")  # fmt: skip
    sim = Simulation(sc, RunOptions(duration_s=6.5))
    nodes = sim.nodes

    def mass_of_q(t):
        # the ground station's own geometry: one robot alone has all of Q as its cell
        m = sim.gcs.mission
        return float(coverage_error(sim.net.positions[4:5], sim.intruders_at(t), m.domain, m.amp, m.sigma, m.base).M[0])

    def look(t):
        five_ = nodes[4]
        return (t, int(five_.ctl["nused"]), float(five_.ctl["m"]),
                mass_of_q(t), [int(nd.ctl["nused"]) for nd in nodes[:4]],
                five_.flags, np.array(five_.setpoint), sim.gcs.E_reported(), sim.net.positions[4].copy())  # fmt: skip

    rows = _watch(sim, look)
    timeout = 0.3  # the failure detector's bound on a clean 20 Hz link: NBR_FD_K x 50 ms
    before = [r for r in rows if 2.0 <= r[0] < 2.5]
    alone = [r for r in rows if 2.5 + timeout + 0.05 <= r[0] < 4.5]
    after = [r for r in rows if r[0] >= 4.5 + 0.3]
    assert before and alone and after
    assert all(r[1] == 4 for r in before)
    for t, nused, m5, m_q, others, flags, u, _, _ in alone:
        assert nused == 0  # nobody heard for longer than the timeout: left out of the cell
        assert others == [3, 3, 3, 3]  # and the others dropped robot 5
        # its cell is what it believes: all of Q
        assert m5 == pytest.approx(m_q, rel=2e-3)
        assert flags & C.FLAG_VALID and np.isfinite(u).all()
    assert max(r[2] for r in before) < 0.5 * alone[0][2]
    # it kept covering with what it knew: it moved during the window
    z_in, z_out = alone[0][8], [r for r in rows if r[0] < 4.5][-1][8]
    assert np.hypot(*(z_out - z_in)) > 0.05
    # rejoined: heard again and back in everyone's cell
    assert all(r[1] == 4 and r[4] == [4, 4, 4, 4] for r in after)
    assert after[-1][2] < 0.5 * alone[-1][2]
    res_E = np.array([r[7] for r in rows])
    assert np.isfinite(res_E).all()


def test_a_robot_that_hears_nobody_neither_crashes_nor_stalls():
    sc = loads(five('[[links.override]]\nto = 3\nloss = 1.0\n'), "deaf.toml")
    sim = Simulation(sc, RunOptions(duration_s=3.0))
    deaf = sim.nodes[2]
    rows = _watch(sim, lambda t: (t, deaf.flags, int(deaf.ctl["nused"]), np.array(deaf.setpoint),
                                  deaf.ticks, float(deaf.ctl["e"])))  # fmt: skip
    assert deaf.n_nbr == 0
    for t, flags, nused, u, ticks, e in rows[1:]:
        assert flags & C.FLAG_VALID, t
        assert nused == 0 and np.isfinite(u).all() and np.isfinite(e)
        assert ticks == round(t / 0.01)  # ticked every base period
    assert np.hypot(*sim.z[2] - sc.robots[2]) > 0.05  # it moved (towards its believed centroid)
    res = sim.gcs.link_summary()
    assert res["3"]["received"] > 0 and res["3"]["lost"] == 0  # its own reports still get out
    assert 3 in sim.gcs.reported_E and math.isfinite(sim.gcs.reported_E[3])


def test_corrupt_frames_are_counted_and_never_acted_on():
    p = 0.05
    sc = loads(five(f"[links]\ndefault = {{ corrupt = {p} }}\n"), "corrupt.toml")
    sim = Simulation(sc, RunOptions(duration_s=6.0))
    res = sim.run()
    a = res.link["all"]
    n = a["received"] + a["crc_bad"]
    assert a["crc_bad"] > 0
    assert abs(a["crc_bad"] / n - p) <= binomial_tol(p, n)  # every corrupted frame caught
    assert a["unknown"] == 0
    assert all(int(nd.rx_counts[RX_BAD]) > 0 for nd in sim.nodes)  # robots count theirs too
    # nothing a corrupted frame carried reached a neighbour table: only real sysids, and
    # each stored position is where that robot really was (they are still at the end)
    z = res.robot_xy[-1]
    for nd in sim.nodes:
        ids = sorted(int(i) for i in nd.nbr_id[: nd.n_nbr])
        assert ids == [s for s in range(1, 6) if s != nd.sysid]
        for slot in range(nd.n_nbr):
            j = int(nd.nbr_id[slot]) - 1
            xy = nd.nbr_xy[slot]
            assert np.hypot(*(xy - z[j])) < 0.05
    assert res.E_true[-1] < 0.05 * res.E0  # and coverage converges as on a clean link
