"""The companion computer's edge: vehicle link in and out, frames, and routing.

The node is a companion of a MAVLink autopilot (PX4 or ArduPilot) when it has a vehicle
link and ``COV_VEHICLE = 1``. Then it is component ``MAV_COMP_ID_ONBOARD_COMPUTER``
(191) of its autopilot's system, as MAVROS and a MAVSDK app are, and this module:

* reads the autopilot's HEARTBEAT, LOCAL_POSITION_NED, GPS_GLOBAL_ORIGIN, HOME_POSITION,
  EXTENDED_SYS_STATE and COMMAND_ACK into the flight manager's inputs
  (:mod:`firmware.flight`), notices a MAVLink 1 autopilot (which the MAVLink 2 parser
  would drop silently) and converts the vehicle's local NED, whose origin is its own EKF
  origin, into the mission plane through the mission's geodetic origin
  (:func:`protocol.frames.geodetic_to_plane`);
* sends what the flight manager decided: commands (COMMAND_LONG to component 1), the
  stream requests (SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE for the origin and
  home, REQUEST_DATA_STREAM for ArduPilot), setpoints, one STATUSTEXT per transition;
* routes between the radio and the vehicle link by the MAVLink routing rules
  (https://mavlink.io/en/guide/routing.html): a message with a target goes to the link
  of its target system, a broadcast target (0) goes to every link but the one it came
  from, and a frame is never sent back where it came from. Untargeted telemetry is
  not flooded between the links: from the autopilot to the radio only its status
  (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, STATUSTEXT, PARAM_VALUE,
  AUTOPILOT_VERSION), never its vehicle-local positions; from the radio to the
  autopilot only ground-station HEARTBEATs (PX4's and ArduPilot's data-link-loss
  failsafes watch them). Frames are forwarded byte for byte (their own sender, sequence
  and signature), as mavlink-router does.
"""

from __future__ import annotations

import math

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import wire_index
from protocol.frames import geodetic_to_plane

from . import flight as FL
from .comms import _offsets, crc16

F32 = np.float32
AUTOPILOT_COMP = mavlink.MAV_COMP_ID_AUTOPILOT1
OWN_COMP = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
LPN_HZ = 50  # LOCAL_POSITION_NED asked of the autopilot (ArduPilot streams at most 50 Hz)
STATUS_HZ = 2  # EXTENDED_SYS_STATE and SYS_STATUS
# Vehicle-link values beyond these are absurd and rejected (counted in rejected_inputs): the
# position domain of the whole node (firmware.node takes it from here for set_position), and a
# speed that GLOBAL_POSITION_INT's int16 cm/s can carry.
POS_LIMIT_M = 1.0e5
VEL_LIMIT_MPS = 300.0

_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_DET = mavlink.MAVLINK_MSG_ID_COVERAGE_DETECTION
_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
_ESS = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
VEHICLE_IDS = (_HB, _LPN, _DET, _ORIGIN, _HOME, _ESS, _ACK)  # unpacked from the vehicle link
# Untargeted messages of the autopilot that the radio gets (status, not positions).
FORWARD_TO_RADIO = frozenset((_HB, mavlink.MAVLINK_MSG_ID_SYS_STATUS, _ESS, mavlink.MAVLINK_MSG_ID_STATUSTEXT,
                              mavlink.MAVLINK_MSG_ID_PARAM_VALUE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))  # fmt: skip


def _target_table() -> dict[int, tuple[int, int]]:
    """msgid -> payload offsets of (target_system, target_component) (-1: no such field)."""
    out = {}
    for mid, cls in mavlink.mavlink_map.items():
        names = cls.ordered_fieldnames
        if "target_system" in names:
            off = _offsets(cls)
            out[mid] = (off["target_system"], off.get("target_component", -1))
    return out


TARGETS = _target_table()  # every message that carries a target system
TARGETED_IDS = tuple(sorted(TARGETS))


def frame_target(raw: bytes) -> tuple[int, int] | None:
    """(target_system, target_component) of a MAVLink 2 frame, None if it has no target.

    A trimmed payload reads as zeros past its end (MAVLink 2), which is a broadcast."""
    msgid = raw[7] | (raw[8] << 8) | (raw[9] << 16)
    t = TARGETS.get(msgid)
    if t is None:
        return None
    plen = raw[1]
    ts = raw[10 + t[0]] if t[0] < plen else 0
    tc = raw[10 + t[1]] if 0 <= t[1] < plen else 0
    return ts, tc


def mavlink1_heartbeat(data: bytes, sysid: int) -> bool:
    """True if ``data`` holds a valid MAVLink 1 HEARTBEAT (0xFE frame) from ``sysid``."""
    i = data.find(b"\xfe")
    while 0 <= i <= len(data) - 17:
        if data[i + 1] == 9 and data[i + 5] == 0 and data[i + 3] == sysid:
            buf = np.frombuffer(data[i + 1 : i + 15], dtype=np.uint8)
            crc = crc16(np.append(buf, np.uint8(mavlink.MAVLink_heartbeat_message.crc_extra)), 0, 15, 0xFFFF)
            if crc == data[i + 15] | (data[i + 16] << 8):
                return True
        i = data.find(b"\xfe", i + 1)
    return False


_HB_TYPE = wire_index(mavlink.MAVLink_heartbeat_message, "type")
_HB_AP = wire_index(mavlink.MAVLink_heartbeat_message, "autopilot")
_HB_BASE = wire_index(mavlink.MAVLink_heartbeat_message, "base_mode")
_HB_CUSTOM = wire_index(mavlink.MAVLink_heartbeat_message, "custom_mode")
_LPN_F = [wire_index(mavlink.MAVLink_local_position_ned_message, n) for n in ("x", "y", "z", "vx", "vy", "vz")]
_OR_F = [wire_index(mavlink.MAVLink_gps_global_origin_message, n) for n in ("latitude", "longitude", "altitude")]
_HOME_F = [wire_index(mavlink.MAVLink_home_position_message, n) for n in ("altitude", "z")]
_ESS_LANDED = wire_index(mavlink.MAVLink_extended_sys_state_message, "landed_state")
_ACK_F = [wire_index(mavlink.MAVLink_command_ack_message, n)
          for n in ("command", "result", "target_system", "target_component")]  # fmt: skip
_DET_N = 1 + 2 * 16

# Severity of each event's STATUSTEXT.
_WARN = {FL.EV_MAVLINK1, FL.EV_UNKNOWN_AP, FL.EV_NO_AP, FL.EV_REFUSED, FL.EV_NBR_LOST, FL.EV_GCS_LOST, FL.EV_DISARMED}
_CRIT = {FL.EV_POS_LOST, FL.EV_POS_TIMEOUT, FL.EV_AP_LOST, FL.EV_TAKEN_OVER}
EVENT_TEXT = {
    FL.EV_BOOT: "looking for an autopilot", FL.EV_FOUND: "autopilot found", FL.EV_MAVLINK1:
    "autopilot speaks MAVLink 1: not flying", FL.EV_UNKNOWN_AP: "autopilot not PX4/ArduPilot: not flying",
    FL.EV_STREAMS_OK: "position stream ok", FL.EV_ALIGNED: "aligned", FL.EV_START: "start",
    FL.EV_MODE_OK: "mode ok", FL.EV_ARMED: "armed", FL.EV_AIRBORNE: "at altitude",
    FL.EV_REFUSED: "command refused", FL.EV_COVER: "offboard ok", FL.EV_NBR_LOST: "no neighbour: hold",
    FL.EV_RESUME: "resume", FL.EV_GCS_LOST: "ground station lost", FL.EV_POS_LOST: "position lost: hold",
    FL.EV_POS_BACK: "position back", FL.EV_POS_TIMEOUT: "position lost: land", FL.EV_END: "mission over",
    FL.EV_LAND_CMD: "land commanded", FL.EV_LANDED: "landed", FL.EV_AP_LOST: "autopilot lost: not commanding",
    FL.EV_AP_BACK: "autopilot back", FL.EV_TAKEN_OVER: "mode changed by another: stopped",
    FL.EV_AIRBORNE_START: "airborne start", FL.EV_DISARMED: "disarmed before take-off",
    FL.EV_NO_AP: "no MAVLink 2 autopilot heard",
}  # fmt: skip

# system_status of the companion's own HEARTBEAT, by flight state.
_SYS_STATUS = {FL.FS_DISCOVER: mavlink.MAV_STATE_BOOT, FL.FS_STREAMS: mavlink.MAV_STATE_BOOT,
               FL.FS_ALIGN: mavlink.MAV_STATE_BOOT, FL.FS_READY: mavlink.MAV_STATE_STANDBY,
               FL.FS_LANDED: mavlink.MAV_STATE_STANDBY, FL.FS_AP_LOST: mavlink.MAV_STATE_CRITICAL,
               FL.FS_POS_LOST: mavlink.MAV_STATE_CRITICAL, FL.FS_TAKEN_OVER: mavlink.MAV_STATE_STANDBY,
               FL.FS_UNSUPPORTED: mavlink.MAV_STATE_CRITICAL}  # fmt: skip

# SET_POSITION_TARGET_LOCAL_NED type masks (bits set = ignored).
_M = mavlink
SETPOINT_VELOCITY = (_M.POSITION_TARGET_TYPEMASK_X_IGNORE | _M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_Z_IGNORE | _M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_AY_IGNORE | _M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)  # fmt: skip
SETPOINT_POSITION = (_M.POSITION_TARGET_TYPEMASK_VX_IGNORE | _M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | _M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_AY_IGNORE | _M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                     | _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)  # fmt: skip


def _within(a: float, b: float, c: float, limit: float) -> bool:
    """All three strictly within +-``limit`` (False for NaN)."""
    return -limit < a < limit and -limit < b < limit and -limit < c < limit


class Companion:
    """The vehicle-side edge of one node in companion mode (see the module docstring)."""

    def __init__(self, node, pos_timeout_us: int) -> None:
        self.node = node
        self.sysid = node.sysid
        self.fi, self.ff, self.ci, self.cf, self.st, self.sf, self.oi, self.of = FL.new_buffers()
        FL.reset(self.st, self.sf)
        self.ci[FL.CI_POS_LOSS_US] = pos_timeout_us
        self.origin = node.mission.origin
        self.off = None  # (east, north) of the vehicle's EKF origin in the mission plane, m
        self.ekf_alt_m = 0.0  # EKF origin altitude, m AMSL
        self.home = None  # (altitude AMSL m, local z m)
        self.alt_m = 0.0  # above home, m
        self.z_down_m = 0.0  # mission-plane down coordinate (below the mission origin's altitude), m
        self.vel_ned = [0.0, 0.0, 0.0]  # measured, from the autopilot
        self.kind_seen = None
        self.forwarded_to_radio = 0
        self.forwarded_to_vehicle = 0
        self.transitions: list[tuple[int, int, int]] = []  # (t_us, from, to), for tools and tests
        self._req = 0

    def warm(self) -> None:
        """Compile (or load) the flight kernel now, on scratch buffers, not in the first real step."""
        b = FL.new_buffers()
        FL.reset(b[4], b[5])
        FL.flight_step(0, np.zeros(2, dtype=F32), *b)

    # ------------------------------------------------------------ parameters
    def refresh(self, p) -> None:
        ci, cf = self.ci, self.cf
        ci[FL.CI_AUTO_START] = p.get("COV_AUTO_START")
        ci[FL.CI_END_ACT] = p.get("COV_END_ACT")
        ci[FL.CI_AP_LOSS_US] = p.get("COV_AP_LOSS_MS") * 1000
        ci[FL.CI_POSLOSS_US] = p.get("COV_POSLOSS_MS") * 1000
        ci[FL.CI_GCS_LOSS_US] = p.get("COV_GCS_LOSS_MS") * 1000
        ci[FL.CI_GCS_ACT] = p.get("COV_GCS_ACT")
        ci[FL.CI_NBR_ACT] = p.get("COV_NBR_ACT")
        ci[FL.CI_COVER_US] = round(p.get("COV_COVER_S") * 1e6)
        ci[FL.CI_RETRY_US] = p.get("COV_RETRY_MS") * 1000
        ci[FL.CI_TRIES] = p.get("COV_TRIES")
        ci[FL.CI_PREOFF_US] = p.get("COV_PREOFF_MS") * 1000
        ci[FL.CI_TAKEOFF_US] = p.get("COV_TKO_MS") * 1000
        cf[FL.CF_ALT_M] = p.get("COV_ALT_M")
        cf[FL.CF_RAMP_S] = p.get("COV_RAMP_S")
        cf[FL.CF_ALT_KP] = p.get("COV_ALT_KP")
        cf[FL.CF_VZ_MAX] = p.get("COV_VZ_MAX")

    @property
    def state(self) -> int:
        return int(self.st[FL.ST_STATE])

    def system_status(self) -> int:
        return _SYS_STATUS.get(self.state, mavlink.MAV_STATE_ACTIVE)

    # ---------------------------------------------------------- vehicle link
    def vehicle_in(self, t_us: int, frames, data: bytes) -> None:
        """Frames read from the vehicle link (``data``: the raw bytes, for MAVLink 1)."""
        fi, ff, own = self.fi, self.ff, self.sysid
        if not fi[FL.FI_MAVLINK1] and b"\xfe" in data and mavlink1_heartbeat(data, own):
            fi[FL.FI_MAVLINK1] = 1
        node = self.node
        for fr in frames:
            mid = fr.msgid
            if fr.sysid != own or fr.compid == OWN_COMP:
                continue  # another system on the vehicle link, or an echo of ours
            tgt = frame_target(fr.raw)
            if tgt is not None:
                if not (tgt[0] == own and tgt[1] == OWN_COMP):  # addressed elsewhere: the radio
                    node.radio_raw(fr.raw)
                    self.forwarded_to_radio += 1
            elif mid in FORWARD_TO_RADIO:
                node.radio_raw(fr.raw)
                self.forwarded_to_radio += 1
            f = fr.fields
            if f is None:
                continue
            if mid == _HB:
                if fr.compid != AUTOPILOT_COMP or f[_HB_AP] == mavlink.MAV_AUTOPILOT_INVALID:
                    continue
                fi[FL.FI_HB_T] = t_us
                fi[FL.FI_AUTOPILOT] = f[_HB_AP]
                node.autopilot_type = f[_HB_AP]  # ground stations decode integer parameters by it
                fi[FL.FI_BASE_MODE] = f[_HB_BASE]
                fi[FL.FI_CUSTOM_MODE] = f[_HB_CUSTOM]
            elif mid == _LPN:
                self._position(t_us, f)
            elif mid == _DET:
                node.detections_in(t_us, f)
            elif mid == _ORIGIN:
                lat, lon, alt = f[_OR_F[0]] * 1e-7, f[_OR_F[1]] * 1e-7, f[_OR_F[2]] * 1e-3
                off = geodetic_to_plane(lat, lon, self.origin) if abs(lat) <= 90.0 and abs(lon) <= 180.0 else None
                if off is None or not (_within(off[0], off[1], alt - self.origin[2], POS_LIMIT_M)):
                    node.rejected_inputs += 1  # an EKF origin off the planet or far from the mission
                    continue
                self.off = off
                self.ekf_alt_m = alt
                self._aligned()
            elif mid == _HOME:
                amsl, z = f[_HOME_F[0]] * 1e-3, f[_HOME_F[1]]
                if not _within(z, amsl - self.origin[2], 0.0, POS_LIMIT_M):  # False for NaN
                    node.rejected_inputs += 1
                    continue
                self.home = (amsl, z)
                ff[FL.FF_HOME_AMSL] = self.home[0]
                ff[FL.FF_HOME_D] = self.home[1]
                self._aligned()
            elif mid == _ESS:
                fi[FL.FI_LANDED] = f[_ESS_LANDED]
            elif mid == _ACK:
                ts, tc = f[_ACK_F[2]], f[_ACK_F[3]]
                if ts in (0, own) and tc in (0, OWN_COMP):
                    fi[FL.FI_ACK_N] += 1
                    fi[FL.FI_ACK_CMD] = f[_ACK_F[0]]
                    fi[FL.FI_ACK_RESULT] = f[_ACK_F[1]]

    def _aligned(self) -> None:
        self.fi[FL.FI_ALIGNED] = int(self.off is not None and self.home is not None)

    def _position(self, t_us: int, f: tuple) -> None:
        n, e, d, vn, ve, vd = (f[i] for i in _LPN_F)
        if not (_within(n, e, d, POS_LIMIT_M) and _within(vn, ve, vd, VEL_LIMIT_MPS)):  # False for NaN
            self.node.rejected_inputs += 1
            return
        ff = self.ff
        ff[FL.FF_N], ff[FL.FF_E], ff[FL.FF_D] = n, e, d
        self.fi[FL.FI_POS_T] = t_us
        self.vel_ned = [vn, ve, vd]
        if self.fi[FL.FI_ALIGNED]:
            ox, oy = self.off
            self.alt_m = self.home[1] - d
            self.z_down_m = d + (self.origin[2] - self.ekf_alt_m)
            self.node.set_position(t_us, e + ox, n + oy)  # vehicle NED -> mission plane (x east)

    # ----------------------------------------------------------- radio side
    def route_from_radio(self, t_us: int, fr) -> bool:
        """A frame the radio delivered: forward it to the autopilot if the routing rules say
        so; True if this component should handle it too (addressed to it or broadcast)."""
        own = self.sysid
        if fr.sysid == own:
            return False  # our own system's frame heard back: never forwarded twice
        tgt = frame_target(fr.raw)
        if tgt is None:
            if fr.msgid == _HB and fr.fields is not None and fr.fields[_HB_TYPE] == mavlink.MAV_TYPE_GCS:
                self.fi[FL.FI_GCS_T] = t_us
                self.node.vehicle_raw(fr.raw)
                self.forwarded_to_vehicle += 1
            return False
        ts, tc = tgt
        if ts not in (0, own):
            return False
        if tc != OWN_COMP:
            self.node.vehicle_raw(fr.raw)
            self.forwarded_to_vehicle += 1
        return tc in (0, OWN_COMP)

    def command(self, cmd: int, p1: float) -> int | None:
        """A command addressed to this component: the MAV_RESULT, or None if not a flight command."""
        fi = self.fi
        if cmd == mavlink.MAV_CMD_MISSION_START:
            fi[FL.FI_START_N] += 1
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            fi[FL.FI_LAND_N] += 1
            fi[FL.FI_LAND_RTL] = int(cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            return mavlink.MAV_RESULT_ACCEPTED
        return None

    # ------------------------------------------------------------ the step
    def step(self, t_us: int, u: np.ndarray, n_used: int) -> None:
        """Run the flight manager after the control step and send what it decided."""
        self.fi[FL.FI_NBR] = n_used
        prev = self.state
        FL.flight_step(t_us, u, self.fi, self.ff, self.ci, self.cf, self.st, self.sf, self.oi, self.of)
        oi, of, node = self.oi, self.of, self.node
        ev = int(oi[FL.OI_EVENT])
        if ev:
            if self.state != prev:
                self.transitions.append((t_us, prev, self.state))
            self._report(ev)
        if oi[FL.OI_REQ_STREAMS]:
            self._request_streams()
        cmd = int(oi[FL.OI_CMD])
        if cmd:
            p = of[FL.OF_P1 : FL.OF_P1 + 7].tolist()
            node.vmav.command_long_send(self.sysid, AUTOPILOT_COMP, cmd, 0, *p)

    def _report(self, ev: int) -> None:
        sev = mavlink.MAV_SEVERITY_CRITICAL if ev in _CRIT else (
            mavlink.MAV_SEVERITY_WARNING if ev in _WARN else mavlink.MAV_SEVERITY_INFO)  # fmt: skip
        text = f"flight {FL.STATE_NAMES[self.state]}: {EVENT_TEXT.get(ev, ev)}"
        if ev == FL.EV_ALIGNED and self.off is not None:
            text += f" EKF origin {self.off[0]:+.1f}E {self.off[1]:+.1f}N"
        self.node.status(sev, text)

    def _request_streams(self) -> None:
        """What the firmware needs of the autopilot: positions at LPN_HZ, status, origin, home."""
        mav, own, ap = self.node.vmav, self.sysid, AUTOPILOT_COMP
        for mid, hz in ((_LPN, LPN_HZ), (_ESS, STATUS_HZ), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, STATUS_HZ)):
            mav.command_long_send(own, ap, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1_000_000 // hz,
                                  0, 0, 0, 0, 0)  # fmt: skip
        for mid in (_ORIGIN, _HOME):
            mav.command_long_send(own, ap, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0)
        if self.st[FL.ST_KIND] == FL.AP_ARDUPILOT:  # ArduPilot streams only what was asked for (SRx_*)
            for stream, hz in ((mavlink.MAV_DATA_STREAM_POSITION, LPN_HZ),
                               (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, STATUS_HZ),
                               (mavlink.MAV_DATA_STREAM_EXTRA3, STATUS_HZ)):  # fmt: skip
                mav.request_data_stream_send(own, ap, stream, hz, 1)
        self._req += 1

    def setpoint(self, t_us: int, boot_ms: int) -> None:
        """The setpoint the flight manager allowed this step, if any (vehicle NED)."""
        sp = int(self.oi[FL.OI_SP])
        if sp == FL.SP_NONE:
            return
        of = self.of
        if sp == FL.SP_VEL:
            vn, ve, vd = of[FL.OF_VN : FL.OF_VD + 1].tolist()
            args = (0.0, 0.0, 0.0, vn, ve, vd, SETPOINT_VELOCITY)
        else:
            pn, pe, pd = of[FL.OF_PN : FL.OF_PD + 1].tolist()
            args = (pn, pe, pd, 0.0, 0.0, 0.0, SETPOINT_POSITION)
        x, y, z, vx, vy, vz, mask = args
        self.node.tx_setpoint.send(boot_ms, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0, mask, self.sysid,
                                   AUTOPILOT_COMP, mavlink.MAV_FRAME_LOCAL_NED)  # fmt: skip

