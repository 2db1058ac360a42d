"""MAVSDK, a standard ground-station library, against a live real-time swarm.

The ``mavsdk`` package (v4, the native binding) runs MAVSDK's C++ core inside this
process (``libcmavsdk``, no ``mavsdk_server`` and no gRPC): ``Mavsdk.add_any_connection``
binds the ground-station port on 127.0.0.1 and ``Mavsdk.destroy`` stops its threads and
closes the socket. The swarm is 5R1I in real time (:class:`sitl.sim.realtime.RealtimeSwarm`)
on loopback, with a port offset far from a user's 14540-14560; every test is bounded
in time and leaves the ports free.
"""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

try:
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param, ParamError, ParamResult
    from mavsdk.plugins.telemetry import Telemetry
except Exception as e:  # noqa: BLE001 - not installed, the gRPC-era package (< 4), or no libcmavsdk
    pytest.skip(f"needs the native MAVSDK binding (pip install 'mavsdk>=4'): {e}", allow_module_level=True)

from firmware.node import FirmwareNode, Mission
from firmware.params import PARAMS
from protocol.frames import geodetic_to_plane
from sitl.sim.world import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm, gcs_port
from sitl.sim.scenario import load
from tests.netutil import bindable, port_offset, swarm_thread, until

pytestmark = pytest.mark.realtime  # wall clock and real sockets (loopback)

ROOT = pathlib.Path(__file__).resolve().parents[2]
OFFSET = port_offset(22000)  # ground station on UDP 36550 (+ SWARMCOV_TEST_PORT_SHIFT)
DURATION_S = 12.0
N = 5


def _until(cond, timeout_s: float, step_s: float = 0.02):
    return until(cond, timeout_s, step_s)


class Client:
    """One MAVSDK instance listening on the ground-station port (loopback only)."""

    def __init__(self, port: int) -> None:
        self.log: list[tuple[str, str]] = []
        mavsdk.log_subscribe(self._log)
        self.m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.m.add_any_connection(f"udpin://127.0.0.1:{port}")
        self._plugins: dict[int, tuple] = {}

    def _log(self, level, message, file, line) -> bool:
        self.log.append((level.name, message))
        return True  # keep MAVSDK's own console output out of the test run

    def systems(self) -> dict:
        return {s.get_system_id(): s for s in self.m.get_systems()}

    def plugins(self, sysid: int) -> tuple[Param, Telemetry]:
        if sysid not in self._plugins:
            s = self.systems()[sysid]
            self._plugins[sysid] = (s, Param(s), Telemetry(s))  # keep the System alive with them
        return self._plugins[sysid][1:]

    def close(self) -> None:
        self._plugins.clear()
        self.m.destroy()
        mavsdk.log_unsubscribe()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """5R1I in real time, in this process, and a MAVSDK client on its ground-station port."""
    out = tmp_path_factory.mktemp("rt")
    FirmwareNode(1, Mission(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]])), lambda b: None)  # kernels loaded
    swarm = RealtimeSwarm(load("5r1i"), RunOptions(duration_s=DURATION_S, out_dir=out),
                          RealtimeOptions(port_offset=OFFSET))  # fmt: skip
    client = Client(gcs_port(OFFSET))
    t, result = swarm_thread(swarm, DURATION_S)
    t0 = time.monotonic()
    t.start()
    try:
        yield {"swarm": swarm, "client": client, "thread": t, "result": result, "out": out, "t0": t0}
    finally:
        client.close()
        t.join(DURATION_S + 30)
        assert not t.is_alive(), "the real-time swarm did not stop by itself"
        assert bindable(gcs_port(OFFSET)), "the ground-station port is still bound"


def _truth(swarm: RealtimeSwarm, sysid: int) -> np.ndarray:
    world = getattr(swarm, "world", None) or swarm.sim  # the simulated world the swarm runs in
    return np.array(world.net.positions[sysid - 1])  # true position: plane x east, y north


def test_discovers_every_robot(live):
    c: Client = live["client"]
    failed = live["result"].get

    def found():
        if failed("error") or not live["thread"].is_alive():
            return {"failed": True}  # stop waiting: the swarm is not running
        s = c.systems()
        return len(s) >= N and all(x.is_connected() for x in s.values()) and s

    systems = _until(found, 30.0)
    assert not failed("error"), f"the real-time swarm failed: {failed('error')!r}"
    assert systems and set(systems) == set(range(1, N + 1)), c.log[-5:]
    for s in systems.values():
        assert s.has_autopilot()
        assert s.autopilot_type() == mavsdk.Autopilot.GENERIC and s.vehicle_type() == mavsdk.Vehicle.ROVER
    live["discovered_s"] = time.monotonic() - live["t0"]


def test_reads_each_position_through_telemetry(live):
    c: Client = live["client"]
    swarm = live["swarm"]
    origin = swarm.sc.origin
    for sysid in range(1, N + 1):
        _, tel = c.plugins(sysid)
        pv = _until(lambda t=tel: (p := t.position_velocity_ned()) and math.isfinite(p.position.north_m) and p, 5.0)
        gp = _until(lambda t=tel: (p := t.position()) and math.isfinite(p.latitude_deg) and p, 5.0)
        assert pv and gp, f"robot {sysid}: no position from MAVSDK"
        # Fresh readings and truth taken together; LOCAL_POSITION_NED is 20 Hz, GLOBAL_POSITION_INT 5 Hz
        pv, gp, z = tel.position_velocity_ned(), tel.position(), _truth(swarm, sysid)
        v = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)
        # NED: north = plane y, east = plane x
        assert abs(pv.position.north_m - z[1]) < 0.05 + 0.2 * v, (sysid, pv, z)
        assert abs(pv.position.east_m - z[0]) < 0.05 + 0.2 * v, (sysid, pv, z)
        assert pv.position.down_m == 0.0
        # GLOBAL_POSITION_INT from the scenario's geodetic origin
        x, y = geodetic_to_plane(gp.latitude_deg, gp.longitude_deg, origin)
        assert math.hypot(x - z[0], y - z[1]) < 0.05 + 0.4 * v, (sysid, gp, z)
        assert gp.absolute_altitude_m == pytest.approx(origin[2], abs=0.01)


def test_reads_and_sets_int_and_float_parameters(live):
    c: Client = live["client"]
    p2, _ = c.plugins(2)
    p3, _ = c.plugins(3)
    assert p2.get_param_int("CTL_MODE") == 0  # lloyd: INT32 read bytewise
    assert p2.get_param_int("NBR_TIMEOUT_MS") == 5000
    assert p2.get_param_float("CTL_LLOYD_K") == pytest.approx(1.0)
    p2.set_param_float("CTL_LLOYD_K", 1.5)
    p2.set_param_int("NBR_TIMEOUT_MS", 750)
    assert p2.get_param_float("CTL_LLOYD_K") == pytest.approx(1.5)
    assert p2.get_param_int("NBR_TIMEOUT_MS") == 750
    assert p3.get_param_float("CTL_LLOYD_K") == pytest.approx(1.0)  # only robot 2 was set
    everything = p3.get_all_params()
    ints = {q.name: q.value for q in everything.int_params}
    floats = {q.name: q.value for q in everything.float_params}
    assert ints["CTL_RATE_HZ"] == 100 and ints["DET_MAX"] == 8
    assert floats["CTL_VMAX"] == pytest.approx(2.0) and len(ints) + len(floats) == len(PARAMS)


@pytest.mark.parametrize("setter, name, value, result", [
    ("set_param_float", "CTL_VMAX", 1000.0, ParamResult.VALUE_OUT_OF_RANGE),
    ("set_param_float", "RAFC_R", 0.5, ParamResult.VALUE_OUT_OF_RANGE),  # Remark 1: r <= 2 rho^2
    ("set_param_int", "DET_MAX", 9, ParamResult.READ_ONLY),  # boot-only
])  # fmt: skip
def test_refused_set_comes_back_unchanged(live, setter, name, value, result):
    p4, _ = live["client"].plugins(4)
    getter = p4.get_param_int if setter == "set_param_int" else p4.get_param_float
    before = getter(name)
    with pytest.raises(ParamError) as e:
        getattr(p4, setter)(name, value)
    assert e.value.result == result
    assert getter(name) == before


def test_new_speed_limit_shows_in_the_next_commands(live):
    # Given robot 1 following the circling intruder, commanding more than 2 cm/s
    c: Client = live["client"]
    p1, tel = c.plugins(1)

    def speed() -> float:
        v = tel.position_velocity_ned().velocity
        return math.hypot(v.north_m_s, v.east_m_s)

    fast = _until(lambda: speed() > 0.02, 3.0)
    assert fast, "robot 1 is not moving: nothing to limit"
    # When its speed limit is set to 1 cm/s through the param plugin
    node = live["swarm"].runtimes[0].node  # robot 1's firmware, in this process
    p1.set_param_float("CTL_VMAX", 0.01)
    # Then the robot holds the new limit by the time the set is acknowledged ...
    assert node.params.get("CTL_VMAX") == pytest.approx(0.01)
    # ... and its very next control step commands within it (an event, not a wall-clock bound:
    # a limit applied late, at a heartbeat or a restart, fails here however loaded the machine)
    k = node.ticks
    assert _until(lambda: node.ticks >= k + 2, 10.0), "robot 1 stopped ticking"
    assert math.hypot(*node.setpoint) <= 0.01 + 1e-6
    # And the commanded velocity MAVSDK reads (LOCAL_POSITION_NED vx, vy) obeys it from then on
    first = _until(lambda: speed() <= 0.01 + 1e-6, 10.0, 0.005)
    assert first, f"still {speed():.3f} m/s in MAVSDK's telemetry"
    samples = []
    end = time.monotonic() + 1.0
    z0 = _truth(live["swarm"], 1)
    while time.monotonic() < end:
        samples.append(speed())
        time.sleep(0.02)
    moved = float(np.hypot(*(_truth(live["swarm"], 1) - z0)))
    # at most 1 cm/s over the (at most 1 s of) simulated time that passed
    assert max(samples) <= 0.01 + 1e-6 and moved <= 0.01 * 1.2 + 0.005
    # and another robot keeps its own limit
    p5, _ = c.plugins(5)
    assert p5.get_param_float("CTL_VMAX") == pytest.approx(2.0)


def test_the_ground_station_tlog_opens_in_mavlogdump(live):
    # After the swarm stops by itself, its ground station's tlog is standard
    live["thread"].join(DURATION_S + 30)
    assert "error" not in live["result"], live["result"].get("error")
    import pymavlink

    tlog = live["out"] / "telemetry.tlog"
    dump = pathlib.Path(pymavlink.__file__).parent / "tools" / "mavlogdump.py"
    d = subprocess.run([sys.executable, str(dump), "--types", "PARAM_VALUE,AUTOPILOT_VERSION,HEARTBEAT", str(tlog)],
                       check=False, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert d.returncode == 0, d.stderr[-500:]
    assert d.stdout.count("HEARTBEAT") >= N * 5
    assert "PARAM_VALUE" in d.stdout and "AUTOPILOT_VERSION" in d.stdout  # MAVSDK's requests were answered
