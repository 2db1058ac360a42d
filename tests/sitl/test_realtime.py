"""Real time on loopback: firmware processes, the wall-clock swarm, the ground-station program.

Every test binds 127.0.0.1 only, uses its own port offset (far from a user's 14540-14560),
is bounded in time and leaves no process behind.
"""

from __future__ import annotations

import json
import pathlib
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest

from firmware import record
from groundstation.station import TRUTH_COLUMNS
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from sitl.sim.world import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm, api_port, gcs_port
from sitl.sim.scenario import load
from tests.netutil import TINY, bindable, env, port_offset, procs_with

pytestmark = pytest.mark.realtime  # wall clock and real sockets (loopback)

ROOT = pathlib.Path(__file__).resolve().parents[2]
_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_PV = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
_SPT = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


class Listener(threading.Thread):
    """A client bound to one port: collects frames; can answer from the same socket."""

    def __init__(self, port: int, seconds: float) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.until = time.monotonic() + seconds
        self.stop = threading.Event()
        self.reader = FrameReader(wanted=(_PV, _HB))
        self.frames = []
        self.peer = None
        self.on_first = None

    def run(self) -> None:
        while time.monotonic() < self.until and not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            if self.peer is None and self.on_first is not None:
                self.peer = addr
                self.on_first(self.sock, addr)
            self.peer = addr
            self.frames += self.reader.feed(data)
        self.sock.close()

    def sysids(self, msgid: int) -> set[int]:
        return {f.sysid for f in self.frames if f.msgid == msgid}


def test_firmware_process_sends_what_its_replay_sends(tmp_path):
    # Given a `swarmcov firmware` process whose vehicle and radio links end at this test
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rad = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (veh, rad):
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.01)
    rec = tmp_path / "robot-2.swcrec"
    argv = [sys.executable, "-m", "sitl.app.cli", "firmware", "--sysid", "2", "--mission", "5r1i",
            "--vehicle", f"udpout:127.0.0.1:{veh.getsockname()[1]}",
            "--radio", f"udpout:127.0.0.1:{rad.getsockname()[1]}", "--duration", "12", "--record", str(rec),
            "--param", "COV_VEHICLE=0"]  # the test plays an ideal vehicle: mission-plane positions  # fmt: skip
    p = subprocess.Popen(argv, env=env(), stdout=subprocess.DEVNULL, start_new_session=True)
    try:
        sent_out: list[bytes] = []
        ap = endpoint(2, mavlink.MAV_COMP_ID_AUTOPILOT1, sent_out.append)
        nb = endpoint(4, mavlink.MAV_COMP_ID_AUTOPILOT1, sent_out.append)
        gcs = endpoint(255, 190, sent_out.append)
        setpoints: list[bytes] = []
        radio_frames: list[bytes] = []
        veh_addr = rad_addr = None
        t_end = time.monotonic() + 60  # start-up (a cold kernel cache compiles first), then ~1.5 s
        z = np.array([-0.5, 0.4])
        k = 0
        while time.monotonic() < t_end and len(setpoints) < 150:
            for sock, sink in ((veh, setpoints), (rad, radio_frames)):
                try:
                    data, addr = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                sink.append(data)
                if sock is veh:
                    veh_addr = addr
                else:
                    rad_addr = addr
            if veh_addr is None or rad_addr is None:
                continue
            # When the test plays the autopilot (positions, detections) and a neighbour, and
            # sets a gain over the radio half-way
            k += 1
            ap.local_position_ned_send(k, float(z[1]), float(z[0]), 0.0, 0.0, 0.0, 0.0)
            ap.coverage_detection_send(k, [0.3] + [0.0] * 15, [0.2] + [0.0] * 15, 1)
            veh.sendto(b"".join(sent_out), veh_addr)
            sent_out.clear()
            nb.local_position_ned_send(k, 0.8, 1.2, 0.0, 0.0, 0.0, 0.0)
            if k == 60:
                gcs.param_set_send(2, 1, b"CTL_LLOYD_K", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
            rad.sendto(b"".join(sent_out), rad_addr)
            sent_out.clear()
            time.sleep(0.005)
        p.terminate()
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        veh.close()
        rad.close()
    # Then the recording replays bit for bit, and what the process sent on its vehicle
    # link is exactly what the recording (and so the replay) says it sent
    r = record.load(rec)
    res = record.replay(r)
    assert res.match, res.message
    recorded_vehicle = [pl for kind, _, pl in r.events if kind == record.VEHICLE_OUT]
    assert setpoints and setpoints == recorded_vehicle[: len(setpoints)]
    assert any(kind == record.RADIO_IN for kind, _, _ in r.events)
    pv = [f for f in FrameReader(wanted=(_PV,)).feed(b"".join(radio_frames)) if f.msgid == _PV]
    assert any(f.fields[0] == pytest.approx(2.5) for f in pv)  # the set was answered with the new value


def test_inprocess_swarm_serves_standard_ports_and_writes_the_run_outputs(tmp_path):
    # Given 5R1I in real time, in-process, with a client on the ground-station port and one on
    # robot 3's API port that asks for a parameter when it first hears the robot
    off = port_offset(21000)
    sc = load("5r1i")
    swarm = RealtimeSwarm(sc, RunOptions(duration_s=2.0, out_dir=tmp_path), RealtimeOptions(port_offset=off))
    gcs = Listener(gcs_port(off), 30.0)
    api = Listener(api_port(2, off), 30.0)

    def ask(sock, addr):
        out: list[bytes] = []
        endpoint(245, 190, out.append).param_request_read_send(3, 1, b"CTL_VMAX", -1)
        sock.sendto(out[0], addr)

    api.on_first = ask
    gcs.start()
    api.start()
    res = swarm.run(2.0)
    for li in (gcs, api):
        li.stop.set()
        li.join(5)
    # Then every robot's HEARTBEAT reaches 14550 (+offset), robot 3 answers PARAM on its API port
    assert gcs.sysids(_HB) == {1, 2, 3, 4, 5}
    assert api.sysids(_HB) == {3}
    assert any(f.sysid == 3 and f.fields[0] == pytest.approx(2.0) for f in api.frames if f.msgid == _PV)
    # and the run's outputs are those of `swarmcov run`
    assert res.E_true[-1] < res.E_true[0]
    for name in ("telemetry.tlog", "coverage.csv", "truth.csv"):
        assert (tmp_path / name).stat().st_size > 0
    assert (tmp_path / "truth.csv").read_text().splitlines()[0] == ",".join(TRUTH_COLUMNS)
    loops = swarm.realtime_summary()["firmware_loops"]
    assert set(loops) == {"1", "2", "3", "4", "5"} and all(v["ticks"] >= 199 for v in loops.values())
    # and the public ports are free again
    assert bindable(gcs_port(off)) and all(bindable(api_port(i, off)) for i in range(5))


def test_processes_swarm_exits_by_itself_and_leaves_nothing_behind(tmp_path):
    # Given the tiny scenario with every robot its own `swarmcov firmware` process
    sc = tmp_path / "tiny.toml"
    sc.write_text(TINY)
    mark = uuid.uuid4().hex
    off = port_offset(21100)
    argv = [sys.executable, "-m", "sitl.app.cli", "sitl", str(sc), "--realtime", "--processes", "--duration", "1.5",
            "--port-offset", str(off), "--out", str(tmp_path / "out"), "--no-figures"]  # fmt: skip
    p = subprocess.run(argv, env=env(mark), check=False, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "real time (processes)" in p.stdout
    # Then nothing it started is still running, and its ports can be bound
    time.sleep(0.2)
    assert procs_with(mark) == []
    assert bindable(gcs_port(off)) and bindable(api_port(0, off)) and bindable(api_port(1, off))
    summary = (tmp_path / "out" / "summary.json").read_text()
    assert '"mode": "processes"' in summary and '"1":' in summary and '"2":' in summary


def test_two_swarms_run_side_by_side_with_different_port_offsets(tmp_path):
    sc = tmp_path / "tiny.toml"
    sc.write_text(TINY)
    offs = (port_offset(21200), port_offset(21300))
    listeners = [Listener(gcs_port(o), 60.0) for o in offs]
    for li in listeners:
        li.start()
    mark = uuid.uuid4().hex
    procs = [subprocess.Popen([sys.executable, "-m", "sitl.app.cli", "sitl", str(sc), "--realtime", "--duration", "2",
                               "--port-offset", str(o), "--out", str(tmp_path / f"o{o}"), "--no-figures"],
                              env=env(mark), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for o in offs]  # fmt: skip
    try:
        codes = [p.wait(60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for li in listeners:
        li.stop.set()
        li.join(5)
    assert codes == [0, 0], [p.stderr.read() for p in procs]
    for li in listeners:
        assert li.sysids(_HB) == {1, 2}
    assert procs_with(mark) == []


def test_gcs_program_collects_a_live_swarm_into_a_tlog_mavlogdump_reads(tmp_path):
    # Given `swarmcov gcs` listening where a real-time swarm sends its ground-station traffic
    off = port_offset(21400)
    out = tmp_path / "gcs"
    swarm = RealtimeSwarm(load("5r1i"), RunOptions(duration_s=2.0), RealtimeOptions(port_offset=off))
    wall0_us = time.time_ns() // 1000
    g = subprocess.Popen([sys.executable, "-m", "sitl.app.cli", "gcs", "--listen", f"udpin:127.0.0.1:{gcs_port(off)}",
                          "--out", str(out), "--scenario", "5r1i", "--duration", "6", "--no-figures"],
                         env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        deadline = time.monotonic() + 30.0  # the ground station is listening before the swarm starts
        while bindable(gcs_port(off)) and g.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not bindable(gcs_port(off)), "swarmcov gcs never bound its port"
        swarm.run(2.0)
        assert g.wait(30) == 0, g.stderr.read()
    finally:
        if g.poll() is None:
            g.kill()
            g.wait()
    # Then its tlog opens in pymavlink's mavlogdump.py and coverage.csv has E from reported positions
    import pymavlink

    dump = pathlib.Path(pymavlink.__file__).parent / "tools" / "mavlogdump.py"
    d = subprocess.run([sys.executable, str(dump), "--types", "HEARTBEAT", str(out / "telemetry.tlog")],
                       check=False, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert d.returncode == 0 and d.stdout.count("HEARTBEAT") >= 5, d.stderr
    rows = [r.split(",") for r in (out / "coverage.csv").read_text().splitlines()[1:]]
    assert rows and all(np.isfinite(float(r[1])) for r in rows)
    assert max(int(r[3]) for r in rows) == 5
    assert (out / "positions.csv").exists()
    # and the tlog is stamped in Unix-epoch µs from the wall clock, as MAVProxy stamps its own
    data = (out / "telemetry.tlog").read_bytes()
    first, last = struct.unpack_from(">Q", data, 0)[0], time.time_ns() // 1000
    assert wall0_us <= first <= last
    summary = json.loads((out / "summary.json").read_text())
    assert wall0_us <= summary["tlog_epoch_us"] <= first
