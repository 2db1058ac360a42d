"""The simulated autopilot (sitl/sim/autopilot.py), driven over MAVLink bytes as a companion would.

Every test talks to :class:`SimAutopilot` only through bytes: pymavlink's generated
encoder for what the companion sends, pymavlink's parser for what comes back, so the
encodings are checked against pymavlink rather than against this project's own codec.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from protocol import mavlink_swarmcov as mavlink
from protocol.frames import geodetic_to_plane, plane_to_geodetic
from sitl.sim.autopilot import SimAutopilot, px4_custom_mode
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import loads, read_text
from sitl.sim.trajectories import ScenarioError
from tests.netutil import TINY, env, port_offset, procs_with

ORIGIN = (47.397742, 8.545594, 488.0)
DT_US = 10_000
VEL_ONLY = 0b0000_1111_1100_0111  # position, acceleration, yaw, yaw-rate ignored


class Companion:
    """The companion end of one vehicle link: sends with pymavlink, parses with pymavlink."""

    def __init__(self, profile: str = "px4", **kw) -> None:
        self.out: list[bytes] = []
        kw.setdefault("xy_m", (1.0, 2.0))
        kw.setdefault("mission_origin", ORIGIN)
        kw.setdefault("vmax_mps", 2.0)
        kw.setdefault("rng", np.random.default_rng(0))
        self.ap = SimAutopilot(1, profile, self.out.append, **kw)
        self.raw: list[bytes] = []
        self.tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.msgs: list = []
        self.t_us = 0

    def send(self, msg) -> None:
        self.ap.receive(self.t_us, bytes(msg.pack(self.tx)))
        self._collect()

    def _collect(self) -> None:
        for data in self.out:
            self.raw.append(data)
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.msgs.append(m)
        self.out.clear()

    def run(self, seconds: float, setpoint: tuple[float, float, float] | None = None, hz: float = 20.0) -> None:
        """Step the autopilot for ``seconds`` at 100 Hz, streaming a velocity setpoint (NED) at ``hz``."""
        every = max(1, round(100 / hz))
        for k in range(round(seconds * 100)):
            if setpoint is not None and k % every == 0:
                self.send(self.tx.set_position_target_local_ned_encode(
                    self.t_us // 1000, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, *setpoint,
                    0, 0, 0, 0, 0))  # fmt: skip
            self.ap.step(self.t_us, DT_US * 1e-6, np.zeros(2))
            self._collect()
            self.t_us += DT_US

    def command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG to the autopilot; returns the COMMAND_ACK result for it."""
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.msgs)
        self.send(self.tx.command_long_encode(1, 1, cmd, 0, *p))
        acks = [m for m in self.msgs[n:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, f"expected one COMMAND_ACK for {cmd}, got {acks}"
        assert (acks[0].target_system, acks[0].target_component) == (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        return acks[0].result

    def last(self, kind: str):
        for m in reversed(self.msgs):
            if m.get_type() == kind:
                return m
        return None

    def kinds(self, since: int = 0) -> set[str]:
        return {m.get_type() for m in self.msgs[since:]}


def set_mode_px4(c: Companion, mode: str) -> int:
    cm = px4_custom_mode(mode)
    return c.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)  # fmt: skip


def set_mode_apm(c: Companion, number: int) -> int:
    return c.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)


ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
NAN = float("nan")


# ------------------------------------------------------------------------- PX4
def test_px4_heartbeat_carries_px4_encoding_of_mode_and_state():
    # Given a PX4 autopilot booted on the ground
    c = Companion("px4")
    # When it has run a second
    c.run(1.0)
    hb = c.last("HEARTBEAT")
    # Then its heartbeat says quadrotor / PX4, disarmed, Hold (AUTO main 4, LOITER sub 3) in PX4's bytes
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == (4 << 16) | (3 << 24)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    # And it streams without being asked (PX4's onboard link), origin and home included
    assert {"SYS_STATUS", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN",
            "HOME_POSITION"} <= c.kinds()  # fmt: skip


def test_px4_refuses_to_arm_without_a_position_estimate_temporarily():
    # Given a PX4 autopilot whose position estimate is gone
    c = Companion("px4")
    c.ap.set_fault("gps", True)
    c.run(0.5)
    n = len(c.msgs)
    c.run(0.5)
    # Then it publishes no position and reports the GPS unhealthy
    assert "LOCAL_POSITION_NED" not in c.kinds(n)
    assert not c.last("SYS_STATUS").onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    # When the companion asks it to arm, PX4 answers TEMPORARILY_REJECTED and stays disarmed
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert not c.ap.armed
    # When the estimate comes back, arming is accepted and the heartbeat says armed
    c.ap.set_fault("gps", False)
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    c.run(1.1)
    hb = c.last("HEARTBEAT")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_px4_takeoff_climbs_to_mis_takeoff_alt_then_holds_and_land_disarms():
    # Given an armed PX4 on the ground
    c = Companion("px4")
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    # When the companion commands a takeoff (no altitude: MIS_TAKEOFF_ALT, 2.5 m)
    assert c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    c.run(0.5)
    assert c.last("HEARTBEAT").custom_mode == px4_custom_mode("AUTO.TAKEOFF")
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    c.run(4.0)
    # Then it holds (AUTO.LOITER) at about 2.5 m: LOCAL_POSITION_NED z is -2.5 in its NED frame
    assert c.last("HEARTBEAT").custom_mode == px4_custom_mode("AUTO.LOITER")
    assert c.last("LOCAL_POSITION_NED").z == pytest.approx(-2.5, abs=0.1)
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    # And disarming in the air is refused
    assert c.command(ARM, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    # When it is told to land, it descends at MPC_LAND_SPEED, lands and disarms itself
    assert c.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    c.run(2.0)
    assert c.last("LOCAL_POSITION_NED").vz == pytest.approx(0.7, abs=0.05)  # down
    c.run(6.0)
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert not c.ap.armed and not c.last("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_px4_refuses_offboard_unless_setpoints_stream_first():
    # Given an armed PX4 hovering after a takeoff
    c = Companion("px4")
    c.command(ARM, 1)
    c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    c.run(4.0)
    # When the companion asks for OFFBOARD without having streamed setpoints
    # Then PX4 answers TEMPORARILY_REJECTED and stays in Hold
    assert set_mode_px4(c, "OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.ap.mode == "AUTO.LOITER"
    # And a stream slower than 2 Hz does not count
    c.run(3.0, setpoint=(0.0, 0.0, 0.0), hz=1.0)
    assert set_mode_px4(c, "OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    # When setpoints stream at 10 Hz, OFFBOARD is accepted
    c.run(0.3, setpoint=(0.0, 0.0, 0.0), hz=10.0)
    assert set_mode_px4(c, "OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
    c.run(1.1, setpoint=(0.0, 0.0, 0.0), hz=10.0)
    assert c.last("HEARTBEAT").custom_mode == (6 << 16)


def test_px4_offboard_warmup_needs_a_stream_that_long():
    # Given a PX4 that wants a second of setpoints first (as PX4 main's docs describe)
    c = Companion("px4", params={"OFFBOARD_WARMUP_S": 1.0})
    c.command(ARM, 1)
    c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    c.run(4.0)
    # When setpoints have streamed for half a second, OFFBOARD is refused; after 1.2 s accepted
    c.run(0.5, setpoint=(0.0, 0.0, 0.0), hz=10.0)
    assert set_mode_px4(c, "OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    c.run(0.7, setpoint=(0.0, 0.0, 0.0), hz=10.0)
    assert set_mode_px4(c, "OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED


def test_px4_offboard_velocity_moves_it_in_its_own_ned_frame_with_limits():
    # Given a PX4 in OFFBOARD, its EKF origin 30 m east and 20 m south of the mission origin
    c = Companion("px4", start="airborne", alt_m=3.0, ekf_offset_m=(30.0, -20.0))
    x0, y0 = c.ap.xy
    # When the companion streams 1 m/s north, 0.5 m/s east and 4 m/s up (NED vz = -4)
    c.run(3.0, setpoint=(1.0, 0.5, -4.0))
    # Then the vehicle moves north and east in the mission plane (first-order response, ~tau lag)
    x1, y1 = c.ap.xy
    assert y1 - y0 == pytest.approx(3.0 - 0.25, abs=0.1) and x1 - x0 == pytest.approx(0.5 * 2.75, abs=0.1)
    # And the climb is limited to MPC_Z_VEL_MAX_UP (3 m/s), not the 4 m/s asked
    lpn = c.last("LOCAL_POSITION_NED")
    assert lpn.vz == pytest.approx(-3.0, abs=0.05)
    # And LOCAL_POSITION_NED is in its own EKF frame: truth minus the EKF-origin offset
    assert lpn.x == pytest.approx(c.ap.xy[1] + 20.0, abs=0.05)
    assert lpn.y == pytest.approx(c.ap.xy[0] - 30.0, abs=0.05)
    assert lpn.z == pytest.approx(-c.ap.alt_m, abs=3.0 * 0.04)  # sent up to 40 ms ago, climbing 3 m/s
    # When it asks for 5 m/s east, the speed limit (2 m/s) holds
    c.run(3.0, setpoint=(0.0, 5.0, 0.0))
    assert math.hypot(c.last("LOCAL_POSITION_NED").vx, c.last("LOCAL_POSITION_NED").vy) == pytest.approx(2.0, abs=0.01)


def test_origin_and_home_messages_locate_the_ekf_frame_geodetically():
    # Given an autopilot whose EKF origin is offset (25 E, 40 N) from the mission origin
    c = Companion("px4", ekf_offset_m=(25.0, 40.0), xy_m=(3.0, -4.0))
    c.run(0.1)
    # When the companion requests both messages
    n = len(c.msgs)
    for mid in (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mid) == mavlink.MAV_RESULT_ACCEPTED
    c.run(0.02)
    assert {"GPS_GLOBAL_ORIGIN", "HOME_POSITION"} <= c.kinds(n)
    # Then GPS_GLOBAL_ORIGIN is the mission origin shifted by the offset
    o = c.last("GPS_GLOBAL_ORIGIN")
    ox, oy = geodetic_to_plane(o.latitude * 1e-7, o.longitude * 1e-7, ORIGIN)
    assert (ox, oy) == (pytest.approx(25.0, abs=0.02), pytest.approx(40.0, abs=0.02))
    # And HOME_POSITION gives home geodetically and in the EKF frame, consistently
    h = c.last("HOME_POSITION")
    hx, hy = geodetic_to_plane(h.latitude * 1e-7, h.longitude * 1e-7, ORIGIN)
    assert (hx, hy) == (pytest.approx(3.0, abs=0.02), pytest.approx(-4.0, abs=0.02))
    assert (h.x, h.y) == (pytest.approx(-44.0, abs=1e-4), pytest.approx(-22.0, abs=1e-4))
    # And GLOBAL_POSITION_INT is the true position
    g = c.last("GLOBAL_POSITION_INT")
    gx, gy = geodetic_to_plane(g.lat * 1e-7, g.lon * 1e-7, ORIGIN)
    assert (gx, gy) == (pytest.approx(3.0, abs=0.02), pytest.approx(-4.0, abs=0.02))
    lat, lon, _ = plane_to_geodetic(25.0, 40.0, ORIGIN)
    assert o.latitude == round(lat * 1e7) and o.longitude == round(lon * 1e7)


def test_px4_offboard_loss_holds_then_lands():
    # Given a PX4 flying OFFBOARD on a setpoint stream
    c = Companion("px4", start="airborne", alt_m=3.0)
    c.run(2.0, setpoint=(0.0, 0.0, 0.0))
    assert c.ap.mode == "OFFBOARD"
    # When the stream stops for less than COM_OF_LOSS_T (1 s), nothing happens
    c.run(0.8)
    assert c.ap.mode == "OFFBOARD"
    # When it stays stopped past COM_OF_LOSS_T, PX4 holds (AUTO.LOITER) and reports a failsafe
    c.run(0.5)
    c.run(1.0)
    hb = c.last("HEARTBEAT")
    assert hb.custom_mode == px4_custom_mode("AUTO.LOITER") and hb.system_status == mavlink.MAV_STATE_CRITICAL
    alt = c.ap.alt_m
    # And after COM_FAIL_ACT_T (5 s) of hold it lands (COM_OBL_RC_ACT: Land), disarming on the ground
    c.run(4.0)
    assert c.ap.mode == "AUTO.LAND"
    assert alt == pytest.approx(3.0, abs=0.05)
    c.run(8.0)
    assert c.ap.landed and not c.ap.armed


def test_px4_returns_to_offboard_if_setpoints_resume_during_the_hold():
    # Given a PX4 holding after an offboard loss
    c = Companion("px4", start="airborne")
    c.run(1.0, setpoint=(0.0, 0.0, 0.0))
    c.run(1.5)
    assert c.ap.mode == "AUTO.LOITER" and c.ap.failsafe
    # When the setpoints come back within COM_FAIL_ACT_T, PX4 goes back to the mode the user chose
    c.run(0.5, setpoint=(0.0, 0.0, 0.0))
    assert c.ap.mode == "OFFBOARD" and not c.ap.failsafe


def test_px4_takes_offboard_loss_params_from_the_caller():
    # Given a PX4 with COM_OF_LOSS_T = 3 s
    c = Companion("px4", start="airborne", params={"COM_OF_LOSS_T": 3.0})
    c.run(0.5, setpoint=(0.0, 0.0, 0.0))
    # When setpoints stop for 2 s, it is still OFFBOARD; after 3 s it is not
    c.run(2.0)
    assert c.ap.mode == "OFFBOARD"
    c.run(1.2)
    assert c.ap.mode == "AUTO.LOITER"
    with pytest.raises(ValueError, match="unknown px4 parameter"):
        Companion("px4", params={"NO_SUCH": 1.0})


def test_px4_auto_disarms_if_not_taken_off_after_arming():
    # Given an armed PX4 left on the ground
    c = Companion("px4")
    c.command(ARM, 1)
    # Then after COM_DISARM_PRFLT (10 s) it disarms itself
    c.run(9.5)
    assert c.ap.armed
    c.run(1.0)
    assert not c.ap.armed


def test_airborne_start_is_armed_in_the_air_in_offboard_accepting_setpoints():
    # Given a PX4 started airborne at 4 m
    c = Companion("px4", start="airborne", alt_m=4.0)
    # When the companion streams setpoints from the start
    c.run(1.5, setpoint=(0.0, 1.0, 0.0))
    hb = c.last("HEARTBEAT")
    # Then it is armed, in OFFBOARD, in the air at 4 m and moving east
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == (6 << 16)
    assert c.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert c.last("LOCAL_POSITION_NED").z == pytest.approx(-4.0, abs=0.01)
    assert c.last("LOCAL_POSITION_NED").vy == pytest.approx(1.0, abs=0.01)


def test_mavlink1_autopilot_speaks_mavlink1_only():
    # Given an autopilot built as a MAVLink 1 autopilot
    c = Companion("px4", mavlink1=True)
    c.run(1.1)
    # Then every frame it sends starts with MAVLink 1's magic byte 0xFE and parses as MAVLink 1
    assert c.raw and all(d[0] == 0xFE for d in c.raw)
    assert c.last("HEARTBEAT") is not None and c.last("HEARTBEAT").get_header().mlen
    # And MAVLink 2 commands get no answer
    n = len(c.msgs)
    c.send(c.tx.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert "COMMAND_ACK" not in c.kinds(n) and not c.ap.armed


def test_silent_fault_sends_nothing_at_all():
    # Given a flying autopilot
    c = Companion("px4", start="airborne")
    c.run(0.5, setpoint=(0.0, 0.0, 0.0))
    # When it goes silent, not one byte comes out, even for a command
    c.ap.set_fault("silent", True)
    n = len(c.raw)
    c.run(2.0, setpoint=(0.0, 0.0, 0.0))
    c.send(c.tx.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0))
    assert len(c.raw) == n
    # When it recovers, telemetry resumes
    c.ap.set_fault("silent", False)
    c.run(1.1)
    assert len(c.raw) > n


def test_commands_for_another_system_are_not_answered():
    c = Companion("px4")
    n = len(c.msgs)
    c.send(c.tx.command_long_encode(7, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert "COMMAND_ACK" not in c.kinds(n) and not c.ap.armed


def test_unknown_command_is_unsupported():
    c = Companion("px4")
    assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED


# --------------------------------------------------------------- ArduPilot
def test_ardupilot_heartbeat_encoding_and_silence_until_streams_are_requested():
    # Given an ArduCopter booted on the ground
    c = Companion("ardupilot")
    c.run(2.0)
    hb = c.last("HEARTBEAT")
    # Then it says quadrotor / ArduPilotMega in STABILIZE (mode number 0), standby
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_QUADROTOR,
                                                        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)  # fmt: skip
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    # And no position stream flows until a rate is set
    assert not {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS"} & c.kinds()
    # When REQUEST_DATA_STREAM asks for POSITION at 10 Hz, LOCAL_POSITION_NED and GLOBAL_POSITION_INT flow
    n = len(c.msgs)
    c.send(c.tx.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 1))
    c.run(1.0)
    lpn = [m for m in c.msgs[n:] if m.get_type() == "LOCAL_POSITION_NED"]
    assert 9 <= len(lpn) <= 11 and "GLOBAL_POSITION_INT" in c.kinds(n)
    # When SET_MESSAGE_INTERVAL asks for EXTENDED_SYS_STATE every 200 ms, it comes at 5 Hz
    n = len(c.msgs)
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                     200_000) == mavlink.MAV_RESULT_ACCEPTED  # fmt: skip
    c.run(1.0)
    assert 4 <= sum(m.get_type() == "EXTENDED_SYS_STATE" for m in c.msgs[n:]) <= 6
    # When the stream is stopped (interval -1), it stops
    c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1)
    n = len(c.msgs)
    c.run(0.5)
    assert "LOCAL_POSITION_NED" not in c.kinds(n)


def test_ardupilot_guided_rules_takeoff_first_then_velocity():
    # Given an ArduCopter on the ground
    c = Companion("ardupilot")
    c.send(c.tx.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1))
    # When it is asked to arm without a position estimate, it FAILS (ArduPilot's result)
    c.ap.set_fault("gps", True)
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_FAILED
    assert set_mode_apm(c, 4) == mavlink.MAV_RESULT_FAILED  # GUIDED needs a position too
    c.ap.set_fault("gps", False)
    # And a takeoff while disarmed fails
    assert set_mode_apm(c, 4) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == mavlink.MAV_RESULT_FAILED
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    # When velocity setpoints arrive on the ground, GUIDED ignores them
    c.run(1.0, setpoint=(1.0, 0.0, -1.0))
    assert c.ap.landed and c.ap.alt_m == 0.0 and tuple(c.ap.xy) == (1.0, 2.0)
    # When it takes off to 3 m (relative), it climbs, then velocity setpoints move it
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == mavlink.MAV_RESULT_ACCEPTED
    c.run(3.0)
    assert c.ap.alt_m == pytest.approx(3.0, abs=0.1) and c.last("HEARTBEAT").custom_mode == 4
    assert c.last("HEARTBEAT").system_status == mavlink.MAV_STATE_ACTIVE
    y0 = c.ap.xy[1]
    c.run(2.0, setpoint=(1.0, 0.0, 0.0))
    assert c.ap.xy[1] - y0 == pytest.approx(1.75, abs=0.1)
    # And without new setpoints for GUID_TIMEOUT (3 s) it stops
    c.run(2.5)
    assert c.last("LOCAL_POSITION_NED").vx == pytest.approx(1.0, abs=0.01)  # still within the timeout
    c.run(2.0)
    assert abs(c.last("LOCAL_POSITION_NED").vx) < 0.01
    # When told to land, it goes to LAND (mode 9), lands and disarms
    assert c.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert c.last("HEARTBEAT") is not None
    c.run(8.0)
    assert c.ap.mode == "LAND" and c.ap.landed and not c.ap.armed


def test_ardupilot_set_mode_message_is_acknowledged():
    c = Companion("ardupilot")
    n = len(c.msgs)
    c.send(c.tx.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5))  # LOITER
    acks = [m for m in c.msgs[n:] if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].command == mavlink.MAV_CMD_DO_SET_MODE and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert c.ap.mode == "LOITER"


# --------------------------------------------------------------- scenarios
def _9r3i(extra: str) -> str:
    text, _ = read_text("9r3i")
    return text.replace("[vehicle]\nvmax_mps = 2.0", "[vehicle]\nvmax_mps = 2.0\n" + extra)


def test_9r3i_with_px4_autopilots_airborne_converges_like_ideal():
    # Given 9R3I flown by simulated PX4 autopilots, airborne in OFFBOARD, EKF origins at the mission origin
    sc = loads(_9r3i('autopilot = "px4"\nstart = "airborne"\nekf_offset_m = 0'), "9r3i-px4-airborne")
    sim = Simulation(sc, RunOptions())
    # When today's firmware flies it in lockstep
    res = sim.run()
    # Then coverage converges (E_true below 1% of E(0)) and every autopilot stayed in OFFBOARD
    assert res.E_true[-1] < 0.01 * res.E0
    assert all(ap.mode == "OFFBOARD" and ap.armed for ap in sim.aps)
    # And the ground station's truth is the autopilots' true positions
    assert np.allclose(res.robot_xy[-1], [ap.xy for ap in sim.aps], atol=2.0 * sim.dt * 2.0)


def test_ekf_offsets_are_seeded_per_robot_and_within_the_bound():
    sc = loads(_9r3i('autopilot = "px4"\nekf_offset_m = 40'), "x")
    a, b = Simulation(sc, RunOptions()), Simulation(sc, RunOptions())
    r = np.hypot(*a.ekf_offsets.T)
    assert np.array_equal(a.ekf_offsets, b.ekf_offsets) and np.all(r <= 40.0) and r.max() > 10.0
    assert len({tuple(o) for o in a.ekf_offsets}) == 9
    c = Simulation(sc, RunOptions(seed=5))
    assert not np.array_equal(a.ekf_offsets, c.ekf_offsets)


def test_mixed_autopilots_per_robot():
    sc = loads(_9r3i('autopilot = ["px4", "ardupilot", "ideal", "px4", "px4", "px4", "px4", "px4", "px4"]'), "x")
    sim = Simulation(sc, RunOptions(duration_s=0.5))
    assert [None if ap is None else ap.profile for ap in sim.aps][:3] == ["px4", "ardupilot", None]
    sim.run()


@pytest.mark.parametrize("extra, message", [
    ('autopilot = "px5"', "autopilot: 'px5' is not one of ideal, px4, ardupilot"),
    ('autopilot = ["px4"]', "expected one autopilot per robot (9), got 1"),
    ('autopilot = 4', "expected a string or a list of strings"),
    ('start = "hover"', "start: 'hover' is not one of ground, airborne"),
    ('ekf_offset_m = -1', "ekf_offset_m: -1 is outside"),
    ('tau_s = "fast"', "tau_s: expected a finite number"),
    ('[vehicle.px4]\nCOM_OF_LOSS_Z = 1', "unknown px4 parameter 'COM_OF_LOSS_Z'"),
])  # fmt: skip
def test_malformed_vehicle_keys_are_one_line_scenario_errors(extra, message):
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
        loads(_9r3i(extra), "bad.toml")
    assert "\n" not in str(e.value) and str(e.value).startswith("bad.toml.vehicle")


def test_cli_reports_a_malformed_autopilot_in_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(_9r3i('autopilot = "px5"'))
    r = subprocess.run([sys.executable, "-m", "sitl.app.cli", "run", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "px5" in r.stderr


def test_signed_vehicle_link_carries_the_autopilot_both_ways():
    # Given 9R3I with PX4 autopilots and MAVLink signing on every link
    sc = loads(_9r3i('autopilot = "px4"\nstart = "airborne"\nekf_offset_m = 0'), "x")
    sim = Simulation(sc, RunOptions(duration_s=1.0, signing="correct horse battery staple"))
    sim.run()
    ap, node = sim.aps[0], sim.nodes[0]
    # Then the autopilot verified the firmware's setpoints and the firmware the autopilot's telemetry
    assert ap.setpoints >= 95 and ap.verifier.counters()["accepted"] >= 95
    assert node.vverifier.counters()["accepted"] >= 30
    assert ap.verifier.rejected == 0 and node.vverifier.rejected == 0
    # And an unsigned command is rejected, not answered
    n = len(ap.acks)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    ap.receive(1_000_000, bytes(tx.command_long_encode(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)))
    assert len(ap.acks) == n and ap.verifier.counters()["unsigned"] == 1 and ap.armed


TINY_PX4 = TINY + '\n[vehicle]\nautopilot = "px4"\nstart = "airborne"\nekf_offset_m = 0\n'


@pytest.mark.realtime
def test_realtime_inprocess_swarm_flies_simulated_autopilots():
    # Given the tiny scenario on PX4 autopilots in real time, firmware in this process
    from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm

    sc = loads(TINY_PX4, "tiny-px4")
    swarm = RealtimeSwarm(sc, RunOptions(duration_s=2.0), RealtimeOptions(port_offset=port_offset(23100)))
    res = swarm.run(2.0)
    aps = [v.sim for v in swarm.vehicles]
    # Then every autopilot was flown in OFFBOARD on the firmware's setpoints
    assert all(ap is not None and ap.mode == "OFFBOARD" and ap.setpoints > 50 for ap in aps)
    # And the ground station's truth is the autopilots' true positions, which moved
    assert np.allclose(res.robot_xy[-1], [ap.xy for ap in aps], atol=0.1)
    assert np.all(np.hypot(*(res.robot_xy[-1] - sc.robots).T) > 0.05)


@pytest.mark.realtime
def test_realtime_processes_swarm_flies_simulated_autopilots_and_leaves_nothing(tmp_path):
    # Given the tiny scenario on PX4 autopilots, every robot its own firmware process
    p = tmp_path / "tiny-px4.toml"
    p.write_text(TINY_PX4)
    mark = uuid.uuid4().hex
    off = port_offset(23200)
    argv = [sys.executable, "-m", "sitl.app.cli", "sitl", str(p), "--realtime", "--processes", "--duration", "2",
            "--port-offset", str(off), "--out", str(tmp_path / "out"), "--no-figures"]  # fmt: skip
    r = subprocess.run(argv, env=env(mark), check=False, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    # Then the robots moved (truth from the autopilots) and nothing is left running
    rows = list(csv.DictReader((tmp_path / "out" / "truth.csv").open()))
    for rid in ("1", "2"):
        track = [(float(r["x_m"]), float(r["y_m"])) for r in rows if r["kind"] == "robot" and r["id"] == rid]
        assert len(track) > 10 and math.dist(track[0], track[-1]) > 0.05
    time.sleep(0.2)
    assert procs_with(mark) == []


@pytest.mark.parametrize("profile, rtl_alt, mode", [("px4", 30.0, "AUTO.RTL"), ("ardupilot", 15.0, "RTL")])
def test_return_to_launch_climbs_flies_home_and_lands(profile, rtl_alt, mode):
    # Given an autopilot flying 6 m east of home at 3 m
    c = Companion(profile, start="airborne", alt_m=3.0, xy_m=(0.0, 0.0))
    if profile == "ardupilot":
        c.send(c.tx.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1))
    c.run(3.2, setpoint=(0.0, 2.0, 0.0))
    assert c.ap.pos[0] > 5.0
    # When it is told to return to launch
    assert c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    assert c.ap.mode == mode
    # Then it first climbs to its return altitude, above where it was
    c.run(2.0)
    assert c.ap.alt_m > 4.0 and c.ap.pos[0] > 5.0
    peak = 0.0
    for _ in range(120):
        c.run(1.0)
        peak = max(peak, c.ap.alt_m)
        if c.ap.landed:
            break
    # And then flies home, descends and lands there, disarmed
    assert peak == pytest.approx(rtl_alt, abs=0.2)
    assert c.ap.landed and math.hypot(*c.ap.pos) < 0.2
    c.run(3.0)
    assert not c.ap.armed


def test_airborne_autopilots_with_tau_zero_reproduce_the_ideal_e_of_t():
    # Given 9R3I ideal, and again on PX4 autopilots started airborne with tau_s = 0 (eq. (1)
    # exactly), EKF origins at the mission origin and no speed ramp at the start of covering
    text = _9r3i("")
    ideal = Simulation(loads(text, "x"), RunOptions()).run()
    sc = loads(_9r3i('autopilot = "px4"\nstart = "airborne"\nekf_offset_m = 0\ntau_s = 0'), "x")
    res = Simulation(sc, RunOptions(params={"COV_RAMP_S": 0.0})).run()
    # Then E(t) follows the ideal run's within 5% of E(0) at every sample (the only differences:
    # 30 Hz LOCAL_POSITION_NED instead of a position every tick, and frame alignment at the start)
    assert np.max(np.abs(res.E_true - ideal.E_true)) < 0.05 * ideal.E0
    assert res.E_true[-1] < 0.01 * res.E0


def test_mixed_autopilots_airborne_with_seeded_ekf_offsets_converge_in_one_plane():
    # Given 9R3I on alternating PX4 / ArduPilot autopilots, airborne, each with its own seeded EKF origin
    mixed = '["px4", "ardupilot", "px4", "ardupilot", "px4", "ardupilot", "px4", "ardupilot", "px4"]'
    sc = loads(_9r3i(f'autopilot = {mixed}\nstart = "airborne"'), "x")
    sim = Simulation(sc, RunOptions())
    assert np.hypot(*sim.ekf_offsets.T).max() > 10.0  # origins tens of metres apart
    res = sim.run()
    # Then the ground station's E_true (from the autopilots' true positions) falls below 1% of E(0)
    assert res.E_true[-1] < 0.01 * res.E0
    assert all(ap.mode in ("OFFBOARD", "GUIDED") and not ap.landed for ap in sim.aps)


def test_px4_ignores_request_data_stream_but_honours_set_message_interval():
    # Given a PX4 streaming GLOBAL_POSITION_INT at its onboard default (50 Hz)
    c = Companion("px4")
    c.run(0.2)
    # When the companion stops the POSITION group with REQUEST_DATA_STREAM, nothing changes
    c.send(c.tx.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0))
    n = len(c.msgs)
    c.run(1.0)
    assert 45 <= sum(m.get_type() == "GLOBAL_POSITION_INT" for m in c.msgs[n:]) <= 55
    # When it sets a 200 ms interval with SET_MESSAGE_INTERVAL, it comes at 5 Hz; 0 restores the default
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                     200_000) == mavlink.MAV_RESULT_ACCEPTED  # fmt: skip
    n = len(c.msgs)
    c.run(1.0)
    assert 4 <= sum(m.get_type() == "GLOBAL_POSITION_INT" for m in c.msgs[n:]) <= 6
    c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0)
    n = len(c.msgs)
    c.run(1.0)
    assert 45 <= sum(m.get_type() == "GLOBAL_POSITION_INT" for m in c.msgs[n:]) <= 55


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_hostile_command_parameters_are_answered_never_raised(profile):
    # Given an autopilot of either profile, flying
    c = Companion(profile, start="airborne")
    rng = np.random.default_rng(7)
    odd = [NAN, float("inf"), -float("inf"), -1.0, 0.0, 1.0, 6.0, 21196.0, 1e30, -1e30, 255.0, 4.0]
    cmds = [ARM, mavlink.MAV_CMD_DO_SET_MODE, TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345]  # fmt: skip
    # When it gets 400 commands with non-finite, negative and huge parameters
    for _ in range(400):
        cmd = cmds[rng.integers(len(cmds))]
        params = [odd[rng.integers(len(odd))] for _ in range(7)]
        # Then each gets exactly one COMMAND_ACK with a MAV_RESULT (command() asserts it)
        assert c.command(cmd, *params) in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                           mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED,
                                           mavlink.MAV_RESULT_FAILED)  # fmt: skip
        c.run(0.01)
    # And it still flies and reports
    assert c.last("HEARTBEAT") is not None and math.isfinite(c.ap.alt_m)
