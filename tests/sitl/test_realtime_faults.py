"""Faults in real time on loopback: the in-process swarm, firmware processes, simulated autopilots.

Each run is bounded (a few seconds of wall clock), binds 127.0.0.1 only and leaves no process
behind. What the ground station heard is read back from telemetry.tlog, stamped with world
time (``tlog_zero_time``), so every check is on the run's own event times, not on sleeps.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid

import numpy as np
import pytest

from protocol import mavlink_swarmcov as mavlink
from sitl.sim.faults import parse_spec
from sitl.sim.lockstep import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm
from sitl.sim.scenario import load, loads
from tests.netutil import TINY, bindable, env, port_offset, procs_with

pytestmark = pytest.mark.realtime

_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def tlog_frames(path) -> list[tuple[int, int, int, int]]:
    """(t_us, sysid, compid, msgid) of every MAVLink 2 record of a tlog."""
    data = path.read_bytes()
    out, i = [], 0
    while i + 18 <= len(data):
        t = int.from_bytes(data[i : i + 8], "big")
        assert data[i + 8] == 0xFD, "a tlog record that is not MAVLink 2"
        n = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        f = data[i + 8 : i + 8 + n]
        out.append((t, f[5], f[6], f[7] | f[8] << 8 | f[9] << 16))
        i += 8 + n
    return out


def _heard(frames, sysid: int, t0_s: float, t1_s: float, msgid: int | None = None) -> int:
    return sum(1 for t, s, _, m in frames
               if s == sysid and t0_s * 1e6 <= t < t1_s * 1e6 and (msgid is None or m == msgid))  # fmt: skip


def test_every_robot_fault_kind_applies_to_the_inprocess_realtime_swarm(tmp_path):
    # Given 5R1I in real time, in-process: robot 2 dies at 1 s, robot 3 boots at 0.8 s, robot 4's
    # radio is silent in [0.3, 0.9) s, robot 1 has no GPS in [0.3, 0.9) s, robot 5's camera is
    # down for the run, and the ground station's link is down in [1.2, 1.5) s
    specs = ["death:2@1", "join:3@0.8", "radio:4@0.3+0.6", "gps:1@0.3+0.6", "detect:5@0+10", "gcs@1.2+0.3"]
    opt = RunOptions(duration_s=2.0, out_dir=tmp_path, tlog_zero_time=True, faults=[parse_spec(s) for s in specs])
    swarm = RealtimeSwarm(load("5r1i"), opt, RealtimeOptions(port_offset=port_offset(23400)))
    res = swarm.run(2.0)
    heard = tlog_frames(tmp_path / "telemetry.tlog")
    t = res.t_s
    loops = swarm.realtime_summary()["firmware_loops"]
    # Then the dead robot stops ticking, moving and being heard at 1 s (the radio links of 5R1I
    # deliver within 0.1 s)
    assert loops["2"]["ticks"] <= 101 and loops["1"]["ticks"] >= 190
    after = np.flatnonzero(t > 1.0)
    assert np.all(res.robot_xy[after, 1] == res.robot_xy[after[0], 1])
    assert _heard(heard, 2, 0.5, 1.0) > 0 and _heard(heard, 2, 1.1, 2.0) == 0
    # And the late robot is parked and silent until 0.8 s, then ticks and is heard
    before = np.flatnonzero(t < 0.8)
    assert np.all(res.robot_xy[before, 2] == res.robot_xy[0, 2])
    assert _heard(heard, 3, 0.0, 0.8) == 0 and _heard(heard, 3, 0.9, 2.0) > 0
    assert 100 <= loops["3"]["ticks"] <= 121
    # And the silent radio is not heard in its window, and is heard again after it
    assert _heard(heard, 4, 0.4, 0.9) == 0 and _heard(heard, 4, 1.0, 2.0) > 0
    # And robot 1 without GPS stops broadcasting its position (after 250 ms) but not its heartbeat
    assert _heard(heard, 1, 0.7, 0.9, _LPN) == 0 and _heard(heard, 1, 1.0, 2.0, _LPN) > 0
    assert _heard(heard, 1, 0.0, 2.0, _HB) >= 2
    # And no detection reached robot 5, while the others track the intruder
    nodes = res.nodes
    assert nodes[4].n_intr == 0 and nodes[0].n_intr > 0
    # And the ground station neither heard nor sampled while its link was down
    assert not any(1.21e6 <= ts < 1.5e6 for ts, *_ in heard)
    assert not np.any((t >= 1.2) & (t < 1.5)) and np.any(t >= 1.5)
    assert [f.spec() for f in res.faults] == specs


def test_firmware_processes_boot_and_die_on_the_world_clock_and_leave_nothing_behind(tmp_path):
    # Given 5R1I with every robot its own `swarmcov firmware` process, robot 2 dying at 1 s,
    # robot 3 booting at 0.6 s and robot 4's radio silent in [0.3, 0.7) s
    mark = uuid.uuid4().hex
    off = port_offset(23500)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "sitl.app.cli", "sitl", "5r1i", "--realtime", "--processes", "--duration", "2",
            "--port-offset", str(off), "--out", str(out), "--no-figures", "--tlog-zero-time",
            "--fault", "death:2@1", "--fault", "join:3@0.6", "--fault", "radio:4@0.3+0.4"]  # fmt: skip
    p = subprocess.run(argv, env=env(mark), check=False, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    loops = s["realtime"]["firmware_loops"]
    # Then robot 2's process stopped ticking at 1 s of world time, robot 3's booted at 0.6 s
    # (each measured by the process on the clock the world started), the others ran throughout
    assert loops["2"]["life"]["died_s"] == pytest.approx(1.0, abs=0.05)
    assert loops["3"]["life"]["booted_s"] == pytest.approx(0.6, abs=0.05)
    assert loops["2"]["ticks"] < 0.7 * loops["1"]["ticks"] and loops["3"]["ticks"] < 0.8 * loops["1"]["ticks"]
    assert "life" not in loops["1"] and "life" not in loops["4"]
    # And the ground station heard each of them only while it was alive and its radio on
    heard = tlog_frames(out / "telemetry.tlog")
    assert _heard(heard, 2, 0.5, 1.0) > 0 and _heard(heard, 2, 1.1, 2.0) == 0
    assert _heard(heard, 3, 0.0, 0.6) == 0 and _heard(heard, 3, 0.7, 2.0) > 0
    assert _heard(heard, 4, 0.4, 0.7) == 0 and _heard(heard, 4, 0.8, 2.0) > 0
    assert [(f["kind"], f["sysid"]) for f in s["faults"]] == [("death", 2), ("join", 3), ("radio", 4)]
    # And nothing it started is still running
    assert procs_with(mark) == [] and bindable(off + 14550)


def test_a_firmware_refuses_faults_the_simulator_applies_and_faults_of_other_robots():
    for spec in ("gps:1@1+1", "death:2@1"):
        p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "firmware", "--sysid", "1", "--mission", "5r1i",
                            "--vehicle", "udpout:127.0.0.1:9", "--radio", "udpout:127.0.0.1:9", "--fault", spec],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, spec


AIRBORNE = TINY.replace('name = "tiny"', 'name = "tiny-px4"') + """
[vehicle]
autopilot = "px4"
start = "airborne"
ekf_offset_m = 0.0
"""


def test_simulated_autopilots_die_lose_their_camera_and_go_silent_in_real_time(tmp_path):
    # Given two airborne PX4 robots in real time: robot 1 (companion and autopilot) dies at 1 s,
    # robot 2's camera is down for the run and its autopilot silent in [0.3, 1.3) s
    specs = ["death:1@1", "detect:2@0+10", "autopilot:2@0.3+1"]
    opt = RunOptions(duration_s=2.0, out_dir=tmp_path, tlog_zero_time=True, faults=[parse_spec(s) for s in specs])
    swarm = RealtimeSwarm(loads(AIRBORNE), opt, RealtimeOptions(port_offset=port_offset(23600)))
    res = swarm.run(2.0)
    heard = tlog_frames(tmp_path / "telemetry.tlog")
    t = res.t_s
    # Then robot 1 and its autopilot stop at 1 s: the airframe holds still, nothing is heard of either
    after = np.flatnonzero(t > 1.0)
    assert np.all(res.robot_xy[after, 0] == res.robot_xy[after[0], 0])
    assert swarm.vehicles[0].sim._t_us < 1_000_000
    assert _heard(heard, 1, 0.5, 1.0) > 0 and _heard(heard, 1, 1.1, 2.0) == 0
    # And no detection reached robot 2's companion
    assert res.nodes[1].n_intr == 0
    # And robot 2's autopilot status (SYS_STATUS, EXTENDED_SYS_STATE at 2 Hz, HEARTBEAT at 1 Hz,
    # forwarded by its companion) stops in its silent window and comes back after it
    ap = [ts for ts, s, c, m in heard if s == 2 and c == 1]
    assert any(ts < 0.3e6 for ts in ap) and any(ts >= 1.3e6 for ts in ap)
    assert not any(0.35e6 <= ts < 1.3e6 for ts in ap)
