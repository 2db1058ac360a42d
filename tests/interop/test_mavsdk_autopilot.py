"""MAVSDK's Action and Offboard plugins against the simulated PX4 autopilot, on loopback UDP.

A ground station (or companion) written against MAVSDK arms, takes off, flies offboard
velocity setpoints and lands the simulated ``px4`` autopilot exactly as it would PX4
SITL: no special cases on the client side. The autopilot (:class:`sitl.sim.autopilot.SimAutopilot`)
runs in real time in a thread of this process, on its own UDP socket, sending to the port
MAVSDK listens on (127.0.0.1 only); everything is bounded in time and closed at the end.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

try:
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
except Exception as e:  # noqa: BLE001 - not installed, the gRPC-era package (< 4), or no libcmavsdk
    pytest.skip(f"needs the native MAVSDK binding (pip install 'mavsdk>=4'): {e}", allow_module_level=True)

from sitl.sim.autopilot import SimAutopilot
from tests.netutil import bindable, port_offset, until

pytestmark = pytest.mark.realtime  # wall clock and real sockets (loopback)

PORT = 14550 + port_offset(23000)  # MAVSDK's ground-station port (+ SWARMCOV_TEST_PORT_SHIFT)
ORIGIN = (47.397742, 8.545594, 488.0)
TICK_S = 0.01


class RealtimeAutopilot:
    """A SimAutopilot on the wall clock: 100 Hz steps, UDP to MAVSDK's port and back."""

    def __init__(self, peer_port: int, **kw) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.peer = ("127.0.0.1", peer_port)
        self.ap = SimAutopilot(1, "px4", self._send, xy_m=(0.0, 0.0), mission_origin=ORIGIN, vmax_mps=2.0,
                               rng=np.random.default_rng(1), ekf_offset_m=(12.0, -7.0), **kw)  # fmt: skip
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # nobody listening yet
            pass

    def _run(self) -> None:
        try:
            t0 = time.monotonic()
            k = 0
            while not self._stop.is_set():
                t_us = k * 10_000
                with self.lock:
                    while True:
                        try:
                            data = self.sock.recv(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            continue
                        self.ap.receive(t_us, data)
                    self.ap.step(t_us, TICK_S, np.zeros(2))
                k += 1
                delay = t0 + k * TICK_S - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def __enter__(self) -> RealtimeAutopilot:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self.thread.join(5.0)
        self.sock.close()


def _until(cond, timeout_s: float, step_s: float = 0.05):
    return until(cond, timeout_s, step_s)


@pytest.fixture
def drone():
    """A MAVSDK ground station on 127.0.0.1:PORT and a real-time simulated PX4 sending to it."""
    log: list[tuple[str, str]] = []

    def keep(level, message, file, line) -> bool:
        log.append((level.name, message))
        return True

    mavsdk.log_subscribe(keep)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{PORT}")
    rt = RealtimeAutopilot(PORT)
    plugins: dict = {}
    try:
        with rt:
            system = _until(lambda: next((s for s in m.get_systems() if s.is_connected()), None), 15.0)
            assert system is not None, f"MAVSDK found no system: {log[-5:]}"
            plugins.update(system=system, action=Action(system), offboard=Offboard(system), tel=Telemetry(system))
            yield {"rt": rt, "log": log, **plugins}
            assert rt.error is None, rt.error
    finally:
        plugins.clear()
        m.destroy()
        mavsdk.log_unsubscribe()
        assert bindable(PORT), "MAVSDK's port is still bound"


def test_mavsdk_sees_a_px4_quadrotor(drone):
    s = drone["system"]
    # Given MAVSDK connected to the simulated autopilot
    # Then it identifies a PX4 quadrotor with an autopilot component, disarmed, on the ground, in Hold
    assert s.has_autopilot() and s.autopilot_type() == mavsdk.Autopilot.PX4
    assert s.vehicle_type() == mavsdk.Vehicle.MULTICOPTER
    tel: Telemetry = drone["tel"]
    assert _until(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0)
    assert _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 5.0) and not tel.armed()


def test_mavsdk_action_arms_takes_off_and_lands(drone):
    action: Action = drone["action"]
    tel: Telemetry = drone["tel"]
    ap = drone["rt"].ap
    # When MAVSDK arms, the autopilot is armed and MAVSDK's telemetry says so
    action.arm()
    assert ap.armed and _until(tel.armed, 5.0)
    # When MAVSDK takes off, the vehicle climbs to PX4's default takeoff altitude and holds there
    action.takeoff()
    assert _until(lambda: tel.flight_mode() == FlightMode.TAKEOFF, 5.0)
    assert _until(lambda: tel.in_air() and tel.flight_mode() == FlightMode.HOLD, 10.0)
    assert _until(lambda: abs(tel.position_velocity_ned().position.down_m + 2.5) < 0.15, 5.0)
    assert ap.alt_m == pytest.approx(2.5, abs=0.1)
    # When MAVSDK lands, the vehicle descends, touches down and disarms itself
    action.land()
    assert _until(lambda: tel.flight_mode() == FlightMode.LAND, 5.0)
    assert _until(lambda: tel.landed_state() == LandedState.ON_GROUND and not tel.armed(), 15.0)
    assert ap.landed and not ap.armed and ap.alt_m == 0.0


def test_mavsdk_offboard_velocity_setpoints_fly_it(drone):
    action: Action = drone["action"]
    offboard: Offboard = drone["offboard"]
    tel: Telemetry = drone["tel"]
    ap = drone["rt"].ap
    # Given the vehicle hovering after a MAVSDK takeoff
    action.arm()
    action.takeoff()
    assert _until(lambda: tel.in_air() and tel.flight_mode() == FlightMode.HOLD, 10.0)

    def north() -> float | None:
        n = tel.position_velocity_ned().position.north_m
        return n if math.isfinite(n) else None  # NaN until MAVSDK has one

    north0 = _until(north, 5.0)
    assert north0 is not None, "no LOCAL_POSITION_NED through MAVSDK"
    with drone["rt"].lock:
        y0 = float(ap.xy[1])
    # When MAVSDK starts offboard with a 1 m/s north velocity setpoint
    offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    offboard.start()
    # Then the autopilot is in OFFBOARD and moves north, in its telemetry and in truth
    assert _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0)
    assert _until(lambda: tel.position_velocity_ned().velocity.north_m_s > 0.9, 5.0)
    # ... by more than 1.5 m (waited for as an event, at most 20 s of wall time)

    def moved() -> bool:
        with drone["rt"].lock:
            y = float(ap.xy[1])
        return tel.position_velocity_ned().position.north_m - north0 > 1.5 and y - y0 > 1.5

    assert _until(moved, 20.0), "the autopilot did not fly 1.5 m north"
    pv = tel.position_velocity_ned()
    with drone["rt"].lock:
        y1 = float(ap.xy[1])
    assert pv.position.north_m - north0 > 1.5 and y1 - y0 > 1.5
    assert abs(pv.position.east_m - (ap.xy[0] - 12.0)) < 0.2  # its own EKF frame: 12 m east of the mission origin
    assert ap.mode == "OFFBOARD" and ap.setpoints > 20
    # When MAVSDK stops offboard, PX4 holds; then MAVSDK lands it
    offboard.stop()
    assert _until(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0)
    action.land()
    assert _until(lambda: tel.landed_state() == LandedState.ON_GROUND and not tel.armed(), 15.0)
