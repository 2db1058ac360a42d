"""The node as a companion computer: identity, routing, frames and the setpoint gate, on the wire.

``WireAutopilot`` is a small PX4-like autopilot that speaks MAVLink bytes on the vehicle
link (HEARTBEAT with PX4's custom-mode encoding, LOCAL_POSITION_NED in its own EKF frame,
GPS_GLOBAL_ORIGIN / HOME_POSITION on MAV_CMD_REQUEST_MESSAGE, EXTENDED_SYS_STATE,
COMMAND_ACK for every COMMAND_LONG addressed to it). It is enough to check the node's
edge; the full PX4 / ArduPilot behaviour is the simulator's (sitl/sim/autopilot.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware import flight as FL
from firmware.node import FirmwareNode, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from protocol.frames import plane_to_geodetic

Q = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
ORIGIN = (47.397742, 8.545594, 488.0)
DT = 10_000
M = mavlink
PX4_POSCTL = 3 << 16
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
ALL_IDS = tuple(M.mavlink_map)


class WireAutopilot:
    """PX4-like autopilot on the vehicle link (bytes in, bytes out)."""

    def __init__(self, sysid: int, xy: tuple[float, float], ekf_offset: tuple[float, float],
                 mavlink1: bool = False) -> None:  # fmt: skip
        self.sysid = sysid
        self.out: list[bytes] = []
        self.mav = endpoint(sysid, M.MAV_COMP_ID_AUTOPILOT1, self.out.append)
        if mavlink1:
            from pymavlink.dialects.v10 import common as v1

            self.mav = v1.MAVLink(_Sink(self.out), srcSystem=sysid, srcComponent=1)
        self.mavlink1 = mavlink1
        self.reader = FrameReader(wanted=ALL_IDS)
        self.xy = np.array(xy, dtype=float)  # true position, mission plane
        self.ekf = np.array(ekf_offset, dtype=float)  # EKF origin - mission origin (east, north)
        self.alt = 0.0
        self.v = np.zeros(3)  # (east, north, up), measured
        self.cmd = np.zeros(3)  # ... commanded; the vehicle follows with a first-order lag
        self.lpn_v: set = set()  # velocities sent in LOCAL_POSITION_NED (float32 NED)
        self.armed = False
        self.mode = PX4_POSCTL
        self.sp_t = -(10**12)
        self.sp_n = 0
        self.received: list = []  # every frame from the companion
        self.commands: list[tuple[int, int, int]] = []  # (command, target_system, target_component)

    def receive(self, t: int, data: bytes) -> None:
        for fr in self.reader.feed(data):
            self.received.append((t, fr))
            f = dict(zip(M.mavlink_map[fr.msgid].ordered_fieldnames, fr.fields))
            if fr.msgid == M.MAVLINK_MSG_ID_COMMAND_LONG:
                self.commands.append((f["command"], f["target_system"], f["target_component"]))
                if f["target_system"] == self.sysid and f["target_component"] in (0, 1):
                    self._command(t, f, fr.sysid, fr.compid)
            elif fr.msgid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                self.sp_n = self.sp_n + 1 if t - self.sp_t < 500_000 else 1
                self.sp_t = t
                if self.mode == PX4_OFFBOARD and not f["type_mask"] & M.POSITION_TARGET_TYPEMASK_VX_IGNORE:
                    self.cmd = np.array([f["vy"], f["vx"], -f["vz"]])

    def _command(self, t: int, f: dict, src_sys: int, src_comp: int) -> None:
        cmd = f["command"]
        result = M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(f["param1"])
            if mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                lat, lon, alt = plane_to_geodetic(*self.ekf, ORIGIN)
                self.mav.gps_global_origin_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
            elif mid == M.MAVLINK_MSG_ID_HOME_POSITION:
                home = self.xy - self.ekf  # home where it booted, in its EKF frame
                self.mav.home_position_send(0, 0, 488_000, home[1], home[0], 0.0, [1, 0, 0, 0], 0, 0, 0)
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = f["param1"] == 1
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            self.mode = (4 << 16) | (2 << 24)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if int(f["param2"]) == 6:
                if self.sp_n > 2 and t - self.sp_t < 500_000:
                    self.mode = PX4_OFFBOARD
                else:
                    result = M.MAV_RESULT_DENIED
            else:
                self.mode = (int(f["param2"]) << 16) | (int(f["param3"]) << 24)
        elif cmd == M.MAV_CMD_NAV_LAND:
            self.mode = (4 << 16) | (6 << 24)
        self.mav.command_ack_send(cmd, result, 0, 0, src_sys, src_comp)

    def step(self, t: int) -> bytes:
        dt = DT * 1e-6
        if self.mode == (4 << 16) | (2 << 24):
            self.alt = min(2.0, self.alt + dt)
            if self.alt >= 2.0:
                self.mode = PX4_LOITER
        elif self.mode == (4 << 16) | (6 << 24):
            self.alt = max(0.0, self.alt - dt)
            if self.alt == 0.0:
                self.armed = False
        elif self.mode == PX4_OFFBOARD:
            if t - self.sp_t > 500_000:
                self.mode = PX4_LOITER  # COM_OF_LOSS_T
            self.v = self.v + 0.1 * (self.cmd - self.v)
            self.xy = self.xy + self.v[:2] * dt
            self.alt += self.v[2] * dt
        if t % 100_000 == 0:
            base = (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0) | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, self.mode, M.MAV_STATE_STANDBY)
            if not self.mavlink1:
                landed = M.MAV_LANDED_STATE_ON_GROUND if self.alt < 0.05 else M.MAV_LANDED_STATE_IN_AIR
                self.mav.extended_sys_state_send(0, landed)
                self.mav.sys_status_send(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
        if not self.mavlink1 and t % 20_000 == 0:
            p = self.xy - self.ekf
            self.mav.local_position_ned_send(t // 1000, p[1], p[0], -self.alt, self.v[1], self.v[0], -self.v[2])
            self.lpn_v.add(tuple(np.float32([self.v[1], self.v[0], -self.v[2]]).tolist()))
        data = b"".join(self.out)
        self.out.clear()
        return data


class _Sink:
    def __init__(self, out):
        self.out = out

    def write(self, b):
        self.out.append(bytes(b))


class Rig:
    """One companion node next to a WireAutopilot, and a radio we can read and write."""

    def __init__(self, params: dict | None = None, **ap) -> None:
        self.radio: list[bytes] = []
        self.vehicle: list[bytes] = []
        self.node = FirmwareNode(3, Mission(Q, origin=ORIGIN), self.radio.append,
                                 {"COV_AUTO_START": 1, "COV_COVER_S": 3.0, **(params or {})},
                                 vehicle_out=self.vehicle.append)  # fmt: skip
        self.ap = WireAutopilot(3, ap.pop("xy", (1.0, -0.5)), ap.pop("ekf", (35.0, -20.0)), **ap)
        self.t = 0
        self.gcs_out: list[bytes] = []
        self.gcs = endpoint(255, M.MAV_COMP_ID_MISSIONPLANNER, self.gcs_out.append)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            t = self.t
            self.node.vehicle_in(t, self.ap.step(t))
            for d in self.gcs_out:
                self.node.radio_in(t, d)
            self.gcs_out.clear()
            self.node.tick(t)
            self.ap.receive(t, b"".join(self.vehicle))
            self.vehicle.clear()
            self.t += DT

    def until(self, state: int, limit_s: float = 20.0) -> None:
        end = self.t + int(limit_s * 1e6)
        while self.node.comp.state != state and self.t < end:
            self.step()
        assert self.node.comp.state == state, FL.STATE_NAMES[self.node.comp.state]

    def radio_frames(self) -> list:
        r = FrameReader(wanted=ALL_IDS)
        return [fr for d in self.radio for fr in r.feed(d)]


def test_the_companion_is_component_191_and_its_heartbeat_says_what_it_is():
    # Given a companion next to a PX4 autopilot
    rig = Rig()
    rig.step(150)
    frames = rig.radio_frames()
    own = [fr for fr in frames if fr.compid == M.MAV_COMP_ID_ONBOARD_COMPUTER]
    hb = [dict(zip(M.MAVLink_heartbeat_message.ordered_fieldnames, fr.fields)) for fr in own if fr.msgid == 0]
    # Then its own heartbeat is an onboard controller with no autopilot, with a truthful status
    assert hb and all(h["type"] == M.MAV_TYPE_ONBOARD_CONTROLLER for h in hb)
    assert all(h["autopilot"] == M.MAV_AUTOPILOT_INVALID and h["base_mode"] == 0 for h in hb)
    assert hb[-1]["system_status"] == M.MAV_STATE_ACTIVE  # it is flying the vehicle by now
    # ...and the autopilot's heartbeat reaches the radio forwarded, as component 1, unchanged
    ap_hb = [fr for fr in frames if fr.compid == 1 and fr.msgid == 0]
    assert ap_hb and dict(zip(M.MAVLink_heartbeat_message.ordered_fieldnames, ap_hb[0].fields))["autopilot"] == 12
    # ...with SYS_STATUS and EXTENDED_SYS_STATE, but never its vehicle-local position
    ids_from_ap = {fr.msgid for fr in frames if fr.compid == 1}
    assert {M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE} <= ids_from_ap
    assert M.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in ids_from_ap


def test_positions_on_the_radio_are_in_the_mission_plane_whatever_the_ekf_origin():
    for ekf in ((35.0, -20.0), (-60.0, 12.5)):
        # Given a vehicle at (1.0, -0.5) in the mission plane whose EKF origin is offset by ``ekf``
        rig = Rig(xy=(1.0, -0.5), ekf=ekf, params={"COV_AUTO_START": 0})
        rig.until(FL.FS_READY)
        rig.step(10)
        # Then the node's own estimate and its LOCAL_POSITION_NED broadcast are mission-plane
        # (to GPS_GLOBAL_ORIGIN's resolution: 1e-7 degree is 1.1 cm of latitude)
        assert rig.node.z == pytest.approx([1.0, -0.5], abs=0.01)
        lpn = [fr for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        assert lpn and all(fr.compid == M.MAV_COMP_ID_ONBOARD_COMPUTER for fr in lpn)
        f = dict(zip(M.MAVLink_local_position_ned_message.ordered_fieldnames, lpn[-1].fields))
        assert (f["x"], f["y"]) == pytest.approx((-0.5, 1.0), abs=0.01)  # NED: north, east
        assert f["z"] == pytest.approx(0.0, abs=1e-3)  # on the ground at the mission origin's altitude


def test_broadcast_position_has_altitude_and_measured_velocity_when_flying():
    rig = Rig()
    rig.until(FL.FS_COVER)
    rig.step(150)
    lpn = [fr for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
    f = dict(zip(M.MAVLink_local_position_ned_message.ordered_fieldnames, lpn[-1].fields))
    assert f["z"] == pytest.approx(-rig.ap.alt, abs=0.05)
    # the velocity is the autopilot's measured one (it lags the command), not the command
    sent = [dict(zip(M.MAVLink_local_position_ned_message.ordered_fieldnames, fr.fields)) for fr in lpn[-50:]]
    assert all((g["vx"], g["vy"], g["vz"]) in rig.ap.lpn_v for g in sent)
    assert any(abs(g["vx"] - rig.node.setpoint[1]) > 1e-3 for g in sent[-5:]) or np.allclose(rig.ap.v, rig.ap.cmd)


def test_global_position_goes_out_once_per_period_with_the_vehicles_altitude():
    # Given a companion covering at COV_ALT_M, for one second (COM_GPOS_HZ = 5)
    rig = Rig()
    rig.until(FL.FS_COVER)
    rig.radio.clear()
    rig.step(100)
    gpi = [dict(zip(M.MAVLink_global_position_int_message.ordered_fieldnames, fr.fields))
           for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
    # Then it sends five GLOBAL_POSITION_INT, every one with the vehicle's height above home
    # (no second, ideal-vehicle copy with relative_alt 0)
    assert len(gpi) == 5
    assert all(g["relative_alt"] == pytest.approx(rig.ap.alt * 1000, abs=100) for g in gpi)


def test_no_setpoint_before_the_autopilot_reports_offboard_except_the_pre_offboard_stream():
    # Given a full flight from the ground
    rig = Rig()
    rig.until(FL.FS_LANDED, 30.0)
    # Then every setpoint the autopilot received came while it reported OFFBOARD,
    # or in the pre-offboard stream (state PRE_OFFBOARD), and there were setpoints
    spt = [t for t, fr in rig.ap.received if fr.msgid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED]
    assert len(spt) > 100
    pre = [(t0, t1) for t0, a, b in zip(*_spans(rig)) for t1 in [b] if a == FL.FS_PRE_OFFBOARD]
    cover = [(t0, t1) for t0, a, t1 in zip(*_spans(rig)) if a in (FL.FS_COVER, FL.FS_HOLD, FL.FS_POS_LOST)]
    for t in spt:
        assert any(t0 <= t < t1 for t0, t1 in pre + cover), t
    # ...and the autopilot flew the whole sequence: armed, took off, OFFBOARD, landed, disarmed
    cmds = [c for c, _, _ in rig.ap.commands]
    for c in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_LAND):
        assert c in cmds
    assert not rig.ap.armed and rig.ap.alt == 0.0


def _spans(rig: Rig):
    tr = rig.node.comp.transitions
    starts = [t for t, _, _ in tr]
    states = [s for _, _, s in tr]
    ends = starts[1:] + [rig.t]
    return starts, states, ends


def test_a_ground_station_arms_the_autopilot_through_the_swarm_radio_and_gets_its_ack():
    # Given a companion waiting for a start (the autopilot disarmed, in POSCTL)
    rig = Rig(params={"COV_AUTO_START": 0})
    rig.until(FL.FS_READY)
    # When a ground station on the radio sends arm, then a mode change, to component 1
    rig.gcs.command_long_send(3, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    rig.step(3)
    rig.gcs.command_long_send(3, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
    rig.step(3)
    # Then the autopilot got both, addressed to itself, and armed and changed mode
    assert (M.MAV_CMD_COMPONENT_ARM_DISARM, 3, 1) in rig.ap.commands
    assert (M.MAV_CMD_DO_SET_MODE, 3, 1) in rig.ap.commands
    assert rig.ap.armed and rig.ap.mode == PX4_LOITER
    # ...and its COMMAND_ACKs came back on the radio, from component 1, addressed to the GCS
    acks = [dict(zip(M.MAVLink_command_ack_message.ordered_fieldnames, fr.fields), compid=fr.compid)
            for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_COMMAND_ACK]  # fmt: skip
    got = {(a["command"], a["result"], a["compid"], a["target_system"]) for a in acks}
    assert (M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 255) in got
    assert (M.MAV_CMD_DO_SET_MODE, 0, 1, 255) in got
    # ...and the companion did not answer them itself
    assert not any(a["compid"] == 191 and a["command"] == M.MAV_CMD_COMPONENT_ARM_DISARM for a in acks)


def test_mission_start_to_all_companions_starts_the_flight():
    rig = Rig(params={"COV_AUTO_START": 0})
    rig.until(FL.FS_READY)
    rig.step(100)
    assert rig.node.comp.state == FL.FS_READY
    # When the ground station broadcasts MISSION_START to every companion (system 0, component 191)
    rig.gcs.command_long_send(0, 191, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    rig.step(2)
    # Then the companion accepts it and arms; the autopilot never sees MISSION_START
    acks = [fr for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_COMMAND_ACK and fr.compid == 191]
    assert acks
    assert rig.node.comp.state == FL.FS_ARM
    assert all(c != M.MAV_CMD_MISSION_START for c, _, _ in rig.ap.commands)


def test_a_gcs_heartbeat_reaches_the_autopilot_and_other_robots_telemetry_does_not():
    rig = Rig(params={"COV_AUTO_START": 0})
    other = endpoint(5, M.MAV_COMP_ID_ONBOARD_COMPUTER, rig.gcs_out.append)
    rig.gcs.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    other.local_position_ned_send(0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    other.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    rig.step(2)
    got = [(fr.sysid, fr.msgid) for _, fr in rig.ap.received if fr.sysid != 3]
    assert got == [(255, 0)]


def test_neighbours_take_positions_only_from_companions_never_an_autopilot_local_position():
    rig = Rig(params={"COV_AUTO_START": 0})
    # Given a neighbour's autopilot (component 1) and its companion (191) on the radio
    ap5 = endpoint(5, 1, rig.gcs_out.append)
    co6 = endpoint(6, 191, rig.gcs_out.append)
    ap5.local_position_ned_send(0, 40.0, -30.0, 0.0, 0.0, 0.0, 0.0)
    co6.local_position_ned_send(0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0)
    rig.step(1)
    # Then only the companion's position is in the neighbour table
    ids = [int(i) for i in rig.node.nbr_id[: rig.node.n_nbr]]
    assert ids == [6]


def test_a_mavlink1_autopilot_gets_one_statustext_and_no_command():
    rig = Rig(mavlink1=True)
    rig.step(300)
    texts = [fr.fields for fr in rig.radio_frames() if fr.msgid == M.MAVLINK_MSG_ID_STATUSTEXT]
    mav1 = [t for t in texts if b"MAVLink 1" in t[1]]
    assert len(mav1) == 1
    assert rig.node.comp.state == FL.FS_UNSUPPORTED
    assert all(fr.msgid != M.MAVLINK_MSG_ID_COMMAND_LONG for _, fr in rig.ap.received)
    assert all(fr.msgid != M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED for _, fr in rig.ap.received)


def test_every_transition_is_reported_and_in_coverage_state():
    rig = Rig()
    rig.until(FL.FS_COVER)
    rig.step(20)
    frames = rig.radio_frames()
    texts = [fr.fields[1].split(b"\0")[0].decode() for fr in frames if fr.msgid == M.MAVLINK_MSG_ID_STATUSTEXT]
    flight_texts = [t for t in texts if t.startswith("flight ")]
    assert len(flight_texts) == len(rig.node.comp.transitions)
    cov = [dict(zip(M.MAVLink_coverage_state_message.ordered_fieldnames, fr.fields)) for fr in frames
           if fr.msgid == M.MAVLINK_MSG_ID_COVERAGE_STATE]  # fmt: skip
    assert cov[-1]["flight_state"] == FL.FS_COVER
    assert {c["flight_state"] for c in cov} >= {FL.FS_TAKEOFF, FL.FS_COVER}
