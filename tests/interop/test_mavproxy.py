"""MAVProxy, the ArduPilot ground station, against a live real-time swarm.

MAVProxy (``mavproxy.py`` from the test extra) listens on the swarm's ground-station port
on 127.0.0.1, driven through its command line on stdin, with the swarmcov dialect loaded
(``swarmcov dialect install``, then ``--dialect swarmcov``). The swarm is 5R1I in real
time in this process. The robots have no PX4 or ArduPilot autopilot behind them, so
MAVProxy reads integer parameters C-cast; they are told to serve them that way with
``COM_PARAM_ENC=2`` (docs/ground-stations.md). Every step is bounded in time and the
MAVProxy process is stopped and reaped whatever happens.
"""

from __future__ import annotations

import pathlib
import queue
import re
import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from firmware.node import FirmwareNode, Mission
from firmware.params import PARAMS
from protocol import dialect_install
from sitl.sim.world import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm, gcs_port
from sitl.sim.scenario import load
from tests.netutil import bindable, env, port_offset, procs_with, swarm_thread

MAVPROXY = shutil.which("mavproxy.py", path=str(pathlib.Path(sys.executable).parent))
if MAVPROXY is None:
    pytest.skip("needs MAVProxy (pip install mavproxy, in the test extra)", allow_module_level=True)

pytestmark = pytest.mark.realtime  # a live swarm on loopback sockets, on the wall clock

OFFSET = port_offset(23000)  # ground station on UDP 37550 (+ SWARMCOV_TEST_PORT_SHIFT)
DURATION_S = 25.0  # the swarm's run; the tests need about 15 s of it
N = 5


class MAVProxy:
    """One mavproxy.py process on stdin/stdout; :meth:`expect` waits for an output line."""

    def __init__(self, port: int, workdir, marker: str) -> None:
        cmd = [sys.executable, MAVPROXY, "--master", f"udpin:127.0.0.1:{port}", "--dialect", "swarmcov",
               "--logfile", str(workdir / "mavproxy.tlog"), "--state-basedir", str(workdir),
               "--default-modules", "param,link", "--show-errors"]  # fmt: skip
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, bufsize=1, env=env(marker))  # fmt: skip
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            for part in line.replace("> ", ">\n").splitlines():  # prompts share lines with output
                self._q.put(part.strip())

    def send(self, command: str) -> None:
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()

    def expect(self, pattern: str, timeout_s: float) -> re.Match:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            if m := rx.search(line):
                return m
        raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines: {self.lines[-15:]}")

    def close(self) -> None:
        if self.p.poll() is None:
            try:
                self.send("exit")
                self.p.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.p.kill()
                self.p.wait(10)


@pytest.fixture(scope="module")
def dialect():
    """The dialect in this Python's pymavlink (as a user installs it); removed again after
    if it was not there before."""
    had = all(f.exists() for f in dialect_install.installed_files())
    dialect_install.install()
    yield
    if not had:
        dialect_install.uninstall()


@pytest.fixture(scope="module")
def live(dialect, tmp_path_factory):
    out = tmp_path_factory.mktemp("rt")
    work = tmp_path_factory.mktemp("mavproxy")
    marker = f"swarmcov-mavproxy-{time.monotonic_ns()}"
    FirmwareNode(1, Mission(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]])), lambda b: None)  # kernels loaded
    swarm = RealtimeSwarm(load("5r1i"), RunOptions(duration_s=DURATION_S, out_dir=out, params={"COM_PARAM_ENC": 2}),
                          RealtimeOptions(port_offset=OFFSET))  # fmt: skip
    mp = MAVProxy(gcs_port(OFFSET), work, marker)
    t, result = swarm_thread(swarm, DURATION_S)
    t.start()
    try:
        yield {"swarm": swarm, "mp": mp, "thread": t, "result": result, "work": work}
    finally:
        mp.close()
        t.join(DURATION_S + 30)
        assert not t.is_alive(), "the real-time swarm did not stop by itself"
        assert procs_with(marker) == [], "MAVProxy left processes behind"
        assert bindable(gcs_port(OFFSET)), "the ground-station port is still bound"


def test_mavproxy_detects_every_robot(live):
    mp: MAVProxy = live["mp"]
    seen = set()
    while len(seen) < N:
        seen.add(int(mp.expect(r"Detected vehicle (\d+):1 on link", 40.0).group(1)))
    assert seen == set(range(1, N + 1))


def test_mavproxy_lists_every_parameter_with_the_right_values(live):
    mp: MAVProxy = live["mp"]
    # MAVProxy fetches the target's (robot 1's) parameters on connection
    assert int(mp.expect(r"Received (\d+) parameters", 40.0).group(1)) == len(PARAMS)
    robot1 = next(r.node for r in live["swarm"].runtimes if r.node.sysid == 1)
    for name in ("CTL_RATE_HZ", "NBR_TIMEOUT_MS", "DET_MAX", "CTL_MODE", "COM_PARAM_ENC", "CTL_VMAX", "RAFC_R"):
        mp.send(f"param show {name}")
        got = float(mp.expect(rf"^{name}\s+(\S+)$", 10.0).group(1))
        assert got == pytest.approx(robot1.params.get(name), rel=1e-6), name
    assert robot1.params.get("CTL_RATE_HZ") == 100 and robot1.params.get("COM_PARAM_ENC") == 2


def test_mavproxy_sets_integer_and_float_parameters(live):
    mp: MAVProxy = live["mp"]
    swarm: RealtimeSwarm = live["swarm"]
    mp.send("vehicle 3")
    mp.send("param fetch")
    assert int(mp.expect(r"Received (\d+) parameters", 20.0).group(1)) == len(PARAMS)
    mp.send("param set NBR_TIMEOUT_MS 800")
    mp.send("param set CTL_LLOYD_K 1.5")
    for name, want in (("NBR_TIMEOUT_MS", 800.0), ("CTL_LLOYD_K", 1.5)):
        # MAVProxy shows its own copy, updated when the robot's PARAM_VALUE answer arrives
        end, got = time.monotonic() + 10.0, None
        while got != pytest.approx(want) and time.monotonic() < end:
            mp.send(f"param show {name}")
            got = float(mp.expect(rf"^{name}\s+(\S+)$", 10.0).group(1))
            time.sleep(0.2)
        assert got == pytest.approx(want), name
    time.sleep(1.0)  # MAVProxy retries a set it thinks failed once a second: none may
    assert not [ln for ln in mp.lines if "Failed to set" in ln]
    node = next(r.node for r in swarm.runtimes if r.node.sysid == 3)
    assert node.params.get("NBR_TIMEOUT_MS") == 800 and node.timeout_us == 800_000
    assert node.params.get("CTL_LLOYD_K") == pytest.approx(1.5)
    other = next(r.node for r in swarm.runtimes if r.node.sysid == 1)
    assert other.params.get("NBR_TIMEOUT_MS") != 800  # only robot 3 was set


def test_mavproxy_shows_coverage_state_and_counts_no_loss_and_no_crc_error(live):
    mp: MAVProxy = live["mp"]
    mp.send("status COVERAGE_STATE")
    m = mp.expect(r"COVERAGE_STATE \{(.*)\}", 10.0)
    for field in ("error", "mass", "centroid_x", "controller", "neighbours"):
        assert f"{field} :" in m.group(1)
    mp.send("link")
    link = mp.expect(r"link \d+ OK \((\d+) packets.* (\d+) lost, ([\d.]+)% loss", 10.0)
    assert int(link.group(1)) > 500 and int(link.group(2)) == 0 and float(link.group(3)) == 0.0
    assert not [ln for ln in mp.lines if "MAV error" in ln]  # --show-errors: every bad frame is printed


def test_mavproxys_tlog_reads_back_with_the_dialect(live):
    mp: MAVProxy = live["mp"]
    mp.close()
    import pymavlink

    tools = pathlib.Path(pymavlink.__file__).parent / "tools"
    tlog = live["work"] / "mavproxy.tlog"
    d = subprocess.run([sys.executable, str(tools / "mavlogdump.py"), "--dialect", "swarmcov", "--types",
                        "COVERAGE_STATE,BAD_DATA", str(tlog)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert d.returncode == 0, d.stderr[-500:]
    assert d.stdout.count("COVERAGE_STATE") > 100 and "BAD_DATA" not in d.stdout
    loss = subprocess.run([sys.executable, str(tools / "mavloss.py"), "--dialect", "swarmcov", str(tlog)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert re.search(r"Total: \d+ packets, 0 lost 0.0%", loss.stdout), loss.stdout[-300:]
