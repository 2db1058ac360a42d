"""A ground station killed mid-run and restarted: the tlog stays whole and readable."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid

import pytest

from groundstation.station import repair_tlog
from protocol.codec import endpoint
from sitl.sim.realtime import gcs_port
from tests.netutil import env, port_offset, procs_with


def _records(path) -> int:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path), dialect="common")
    n = 0
    while m.recv_match() is not None:
        n += 1
    return n


def _wait_for_growth(path, size: int, timeout_s: float = 20.0) -> int:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists() and path.stat().st_size > size:
            return path.stat().st_size
        time.sleep(0.05)
    raise AssertionError(f"{path} did not grow past {size} bytes")


@pytest.mark.realtime
def test_a_killed_and_restarted_ground_station_keeps_and_extends_its_tlog(tmp_path):
    # Given `swarmcov gcs` hearing a stream of heartbeats over UDP
    port = gcs_port(port_offset(21700))
    out = tmp_path / "gcs"
    mark = uuid.uuid4().hex
    argv = [sys.executable, "-m", "sitl.app.cli", "gcs", "--listen", f"udpin:127.0.0.1:{port}", "--out", str(out),
            "--scenario", "5r1i", "--no-figures"]  # fmt: skip
    stop = threading.Event()
    sent = [0]

    def talk() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        frames: list[bytes] = []
        mav = endpoint(3, 1, frames.append)
        while not stop.is_set():
            mav.heartbeat_send(10, 8, 0, 0, 4)
            s.sendto(frames.pop(), ("127.0.0.1", port))
            sent[0] += 1
            time.sleep(0.002)
        s.close()

    tlog = out / "telemetry.tlog"
    t = threading.Thread(target=talk, daemon=True)
    first = subprocess.Popen(argv, env=env(mark), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t.start()
        _wait_for_growth(tlog, 4000)
        # When it is killed outright (no chance to flush or close) mid-stream
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
        size_at_kill = tlog.stat().st_size
        before = tlog.read_bytes()
        # ... and restarted on the same directory with --resume
        second = subprocess.Popen([*argv, "--resume", "--duration", "30"], env=env(mark),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
        try:
            _wait_for_growth(tlog, size_at_kill + 4000)
        finally:
            second.send_signal(signal.SIGTERM)
            assert second.wait(30) == 0, second.stderr.read()
    finally:
        stop.set()
        t.join(5)
        if first.poll() is None:
            first.kill()
            first.wait()
    # Then the tlog begins with every whole record the first station wrote, byte for byte
    after = tlog.read_bytes()
    probe = tmp_path / "probe.tlog"
    probe.write_bytes(before)
    whole, cut = repair_tlog(probe)
    assert whole > 100 and cut < 300  # at most one partial record was lost at the kill
    assert after.startswith(probe.read_bytes())
    # And pymavlink reads the whole file, records of both stations, with nothing left over
    assert repair_tlog(tlog) == (_records(tlog), 0)
    assert _records(tlog) > whole + 100
    assert procs_with(mark) == []


def test_repair_cuts_a_partial_last_record_and_keeps_the_rest(tmp_path):
    # Given a tlog of three whole records and the first 9 bytes of a fourth
    from groundstation.station import GroundStation, Mission
    from tests.groundstation.test_station_validation import SQUARE, _cov

    gcs = GroundStation(Mission(SQUARE), tmp_path)
    for k in range(3):
        gcs.receive(k * 1000, _cov(1, 0.5))
    gcs.close()
    p = tmp_path / "telemetry.tlog"
    whole = p.read_bytes()
    p.write_bytes(whole + whole[:9])
    # Then repair keeps the three, cuts the nine bytes, and a resumed station appends after them
    assert repair_tlog(p) == (3, 9) and p.read_bytes() == whole
    again = GroundStation(Mission(SQUARE), tmp_path, resume=True)
    again.receive(5000, _cov(2, 0.25))
    again.close()
    assert p.read_bytes().startswith(whole) and repair_tlog(p) == (4, 0)
    assert (tmp_path / "coverage.csv").read_text().count("t_s") == 1  # one header, appended after
