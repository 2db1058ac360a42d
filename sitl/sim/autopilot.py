"""A simulated autopilot on the vehicle link: PX4 or ArduPilot (ArduCopter), as MAVLink bytes.

:class:`SimAutopilot` is the flight controller a companion computer talks to. It speaks
MAVLink 2 (or MAVLink 1, ``mavlink1=True``) the way the named autopilot does, and flies a
3-D point-mass multicopter:

* telemetry: HEARTBEAT (MAV_TYPE_QUADROTOR, the autopilot's own base_mode/custom_mode
  encoding and system_status), SYS_STATUS, EXTENDED_SYS_STATE, LOCAL_POSITION_NED (its
  own EKF frame), GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, HOME_POSITION; PX4 streams its
  "onboard" link defaults from boot, ArduPilot only what SET_MESSAGE_INTERVAL or
  REQUEST_DATA_STREAM asked for (HEARTBEAT always);
* commands (COMMAND_LONG and COMMAND_INT), each answered by COMMAND_ACK with the result
  that autopilot gives: COMPONENT_ARM_DISARM, DO_SET_MODE, NAV_TAKEOFF, NAV_LAND,
  NAV_RETURN_TO_LAUNCH, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL; and SET_MODE;
* SET_POSITION_TARGET_LOCAL_NED velocity setpoints in its local NED frame: PX4 OFFBOARD
  (entry only with a live setpoint stream, loss failsafe after COM_OF_LOSS_T: hold, then
  land), ArduCopter GUIDED (ignored on the ground, velocity timeout);
* dynamics: eq. (1) (single integrator, horizontal speed limit, additive disturbance)
  with a first-order velocity response (``tau_s``) and climb/descent-rate limits.

Its EKF origin is the mission origin shifted by ``ekf_offset_m`` (east, north); the
true position ``xy`` (mission plane, x east, y north) and ``alt_m`` (above home) are
what the ground station's truth uses. docs/autopilot.md lists what is modelled and the
PX4 / ArduPilot sources each behaviour comes from.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import Encoder, FrameReader, endpoint, wire_index
from protocol.frames import plane_to_geodetic
from protocol.signing import SigningConfig

PROFILES = ("px4", "ardupilot")

# ---------------------------------------------------------------- mode encodings
# PX4: custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h).
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
# ArduCopter mode numbers (ArduCopter/mode.h, Mode::Number).
APM_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
             "CIRCLE": 7, "LAND": 9, "POSHOLD": 16, "BRAKE": 17}  # fmt: skip
_APM_NAMES = {v: k for k, v in APM_MODES.items()}


def px4_custom_mode(mode: str) -> int:
    """PX4's custom_mode of a mode name ("OFFBOARD", "AUTO.LOITER", ...)."""
    main, _, sub = mode.partition(".")
    return (PX4_MAIN[main] << 16) | ((PX4_AUTO_SUB[sub] << 24) if sub else 0)


def px4_mode_name(custom_mode: int) -> str | None:
    """The mode name of a PX4 custom_mode, or None if PX4 has no such mode."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    names = {v: k for k, v in PX4_MAIN.items()}
    if main not in names:
        return None
    if names[main] != "AUTO":
        return names[main]
    subs = {v: k for k, v in PX4_AUTO_SUB.items()}
    return f"AUTO.{subs[sub]}" if sub in subs else None


# Modes each autopilot flies with a position estimate (entry refused without one).
_PX4_NEEDS_POS = {"POSCTL", "OFFBOARD", "AUTO.TAKEOFF", "AUTO.LOITER", "AUTO.MISSION", "AUTO.RTL", "AUTO.LAND"}
_PX4_SUPPORTED = {"POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "OFFBOARD", "AUTO.TAKEOFF", "AUTO.LOITER",
                  "AUTO.RTL", "AUTO.LAND"}  # fmt: skip
_APM_NEEDS_POS = {"GUIDED", "LOITER", "AUTO", "RTL", "POSHOLD", "CIRCLE", "BRAKE"}
_APM_SUPPORTED = {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "POSHOLD", "BRAKE"}

# Default parameters (names as the autopilots call them; values their defaults).
PX4_PARAMS = {
    "COM_OF_LOSS_T": 1.0,  # s, offboard signal lost after this
    "OFFBOARD_WARMUP_S": 0.0,  # s of > 2 Hz stream before OFFBOARD is accepted (PX4 main's docs: 1 s)
    "COM_FAIL_ACT_T": 5.0,  # s, hold before the failsafe action
    "COM_OBL_RC_ACT": 4,  # offboard-loss action without manual control: 4 Land (5 Hold)
    "COM_DISARM_LAND": 2.0,  # s, auto-disarm after landing
    "COM_DISARM_PRFLT": 10.0,  # s, auto-disarm if not taken off after arming
    "MIS_TAKEOFF_ALT": 2.5,  # m
    "MPC_TKO_SPEED": 1.5,  # m/s
    "MPC_LAND_SPEED": 0.7,  # m/s
    "MPC_Z_VEL_MAX_UP": 3.0,  # m/s
    "MPC_Z_VEL_MAX_DN": 1.0,  # m/s
    "RTL_RETURN_ALT": 30.0,  # m (PX4 default 60; lower here for small simulated fields)
}
APM_PARAMS = {
    "DISARM_DELAY": 10.0,  # s, auto-disarm when landed
    "GUID_TIMEOUT": 3.0,  # s, guided velocity command timeout (stop)
    "WPNAV_SPEED_UP": 2.5,  # m/s
    "WPNAV_SPEED_DN": 1.5,  # m/s
    "PILOT_SPEED_UP": 2.5,  # m/s
    "LAND_SPEED": 0.5,  # m/s
    "RTL_ALT": 15.0,  # m
}

# PX4 "onboard" link defaults (mavlink_main.cpp, MAVLINK_MODE_ONBOARD), Hz.
_PX4_STREAMS = {"HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "LOCAL_POSITION_NED": 30.0,
                "GLOBAL_POSITION_INT": 50.0, "HOME_POSITION": 0.5}  # fmt: skip
# ArduPilot REQUEST_DATA_STREAM groups (ArduCopter/GCS_Mavlink.cpp STREAM_*_msgs), those modelled.
_APM_DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
}

_MSG_IDS = {
    "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "GPS_GLOBAL_ORIGIN": mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    "AUTOPILOT_VERSION": mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
}
_NAMES = {v: k for k, v in _MSG_IDS.items()}

_SPT = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_CL = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_CI = mavlink.MAVLINK_MSG_ID_COMMAND_INT
_SM = mavlink.MAVLINK_MSG_ID_SET_MODE
_RDS = mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM
_WANTED = (_SPT, _CL, _CI, _SM, _RDS)


def _idx(cls: type, *names: str) -> tuple[int, ...]:
    return tuple(wire_index(cls, n) for n in names)


_SPT_I = _idx(mavlink.MAVLink_set_position_target_local_ned_message, "target_system", "coordinate_frame",
              "type_mask", "vx", "vy", "vz")  # fmt: skip
_CL_I = _idx(mavlink.MAVLink_command_long_message, "target_system", "target_component", "command",
             "confirmation", "param1", "param2", "param3", "param4", "param5", "param6", "param7")  # fmt: skip
_CI_I = _idx(mavlink.MAVLink_command_int_message, "target_system", "target_component", "command", "frame",
             "param1", "param2", "param3", "param4", "x", "y", "z")  # fmt: skip
_SM_I = _idx(mavlink.MAVLink_set_mode_message, "target_system", "base_mode", "custom_mode")
_RDS_I = _idx(mavlink.MAVLink_request_data_stream_message, "target_system", "req_stream_id", "req_message_rate",
              "start_stop")  # fmt: skip

_VEL_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
               | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)  # fmt: skip
_POS_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
               | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)  # fmt: skip
_LOCAL_FRAMES = {"px4": (mavlink.MAV_FRAME_LOCAL_NED,),
                 "ardupilot": (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED)}  # fmt: skip

R_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
R_TEMP = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
R_DENIED = mavlink.MAV_RESULT_DENIED
R_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
R_FAILED = mavlink.MAV_RESULT_FAILED

_FAR = -(2**62)
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS)  # fmt: skip
_LANDED_ALT_M = 0.05  # at or below this (and not climbing) the vehicle is on the ground


class SimAutopilot:
    """One vehicle's flight controller and airframe. See the module docstring and CONTRACT.

    Call :meth:`receive` with the companion's bytes and :meth:`step` once per simulation
    tick; what the autopilot sends goes to ``send`` (one call per :meth:`receive` or
    :meth:`step` that produced output).
    """

    def __init__(self, sysid: int, profile: str, send: Callable[[bytes], None], *,
                 xy_m: tuple[float, float], mission_origin: tuple[float, float, float],
                 ekf_offset_m: tuple[float, float] = (0.0, 0.0), start: str = "ground", alt_m: float = 2.0,
                 vmax_mps: float, rng: np.random.Generator, noise_m: float = 0.0,
                 signing: SigningConfig | None = None, mavlink1: bool = False,
                 tau_s: float = 0.25, climb_mps: float | None = None, descent_mps: float | None = None,
                 params: dict[str, float] | None = None) -> None:  # fmt: skip
        if profile not in PROFILES:
            raise ValueError(f"autopilot profile must be one of {', '.join(PROFILES)}, got {profile!r}")
        if start not in ("ground", "airborne"):
            raise ValueError(f"start must be 'ground' or 'airborne', got {start!r}")
        self.sysid = sysid
        self.profile = profile
        self.px4 = profile == "px4"
        self._send = send
        self.v1 = mavlink1
        self.p = dict(PX4_PARAMS if self.px4 else APM_PARAMS)
        if params:
            unknown = set(params) - set(self.p)
            if unknown:
                raise ValueError(f"unknown {profile} parameter {sorted(unknown)[0]}")
            self.p.update(params)
        self.vmax = float(vmax_mps)
        self.tau_s = float(tau_s)
        self._a_dt = -1.0  # dt of the cached response factor self._a
        self._a = 1.0
        up = self.p["MPC_Z_VEL_MAX_UP"] if self.px4 else self.p["WPNAV_SPEED_UP"]
        dn = self.p["MPC_Z_VEL_MAX_DN"] if self.px4 else self.p["WPNAV_SPEED_DN"]
        self.climb_mps = float(up if climb_mps is None else climb_mps)
        self.descent_mps = float(dn if descent_mps is None else descent_mps)
        self.rng = rng
        self.noise_m = float(noise_m)
        self.mission_origin = tuple(float(v) for v in mission_origin)
        self.ekf_offset = (float(ekf_offset_m[0]), float(ekf_offset_m[1]))
        self.ekf_origin = plane_to_geodetic(self.ekf_offset[0], self.ekf_offset[1], self.mission_origin)

        # Truth: mission plane (x east, y north), altitude above home (the ground), velocity ENU.
        # Plain floats in lists: the step runs every tick for every robot.
        self.pos = [float(xy_m[0]), float(xy_m[1])]  # true position, mission plane (x east, y north)
        self.alt_m = 0.0
        self._v = [0.0, 0.0, 0.0]  # true velocity: east, north, up (m/s)
        self._cmd = [0.0, 0.0, 0.0]  # commanded velocity (east, north, up) of the current mode

        self._out: list[bytes] = []
        self.mav = endpoint(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, self._out.append)
        self._tx_lpn = Encoder(self.mav, mavlink.MAVLink_local_position_ned_message)
        self._tx_gpi = Encoder(self.mav, mavlink.MAVLink_global_position_int_message)
        self.signing: SigningConfig | None = None
        self.verifier = None
        self._signer = None
        self.reader = FrameReader(wanted=_WANTED)
        self.sign(signing)

        # State machine, setpoint stream, streams; an airborne start flies already.
        self._reset_state()
        if start == "airborne":
            self._start_airborne(alt_m)

    def _reset_state(self) -> None:
        """The state machine at boot: disarmed on the ground, no setpoints heard, the
        profile's streams at their default rates, origin and home still to be sent."""
        self.armed = False
        self.mode = "AUTO.LOITER" if self.px4 else "STABILIZE"
        self.landed = True
        self.faults: set[str] = set()
        self.failsafe = False  # in a failsafe (PX4: offboard loss; reported as MAV_STATE_CRITICAL)
        self._t_us = 0
        self._t_armed_us = _FAR
        self._t_landed_us = 0
        self._takeoff_alt = 0.0
        self._hold = list(self.pos)  # hold point (mission plane)
        self._hold_alt = 0.0
        self._rtl_phase = ""
        self._sub = ""  # ArduCopter GUIDED sub-mode: "takeoff", "velocity", "hold" or ""
        self.home_xy = list(self.pos)
        self.home_alt = 0.0
        # Setpoint stream (proof of life) and the last velocity setpoint, NED.
        self._sp_first_us = _FAR  # start of the current unbroken stream (gaps <= 0.5 s)
        self._sp_last_us = _FAR
        self._sp_vel = [0.0, 0.0, 0.0]  # east, north, up
        self._sp_vel_us = _FAR
        self._fs_since_us = _FAR  # failsafe hold start (PX4 offboard loss)
        self._offboard_intent = False  # the user asked for OFFBOARD (PX4 returns to it if the signal comes back)
        self.setpoints = 0  # velocity setpoints used
        self.refused = 0  # setpoints not velocity-only in a local NED frame, or for another system
        self.acks: list[tuple[int, int]] = []  # (command, result) of every COMMAND_ACK sent
        # Streams: name -> [interval_us, next_due_us]; interval 0: off.
        self.streams: dict[str, list[int]] = {}
        if self.px4:
            for name, hz in _PX4_STREAMS.items():
                self.streams[name] = [round(1e6 / hz), 0]
        else:
            self.streams["HEARTBEAT"] = [1_000_000, 0]
        self._next_due = 0  # earliest next_due_us of the streams
        self._pending: list[str] = ["GPS_GLOBAL_ORIGIN", "HOME_POSITION"]  # origin and home set at boot

    def _start_airborne(self, alt_m: float) -> None:
        """Boot already flying at ``alt_m`` in the mode the companion flies in (OFFBOARD or
        GUIDED): the scenario's `start = "airborne"`."""
        self.alt_m = float(alt_m)
        self.landed = False
        self.armed = True
        self._t_armed_us = 0
        self.mode = "OFFBOARD" if self.px4 else "GUIDED"
        self._sub = "" if self.px4 else "velocity"
        self._offboard_intent = self.px4
        self._sp_first_us = -10_000_000  # it has seen a pre-offboard stream
        self._sp_last_us = 0
        self._sp_vel_us = 0
        self._hold = list(self.pos)
        self._hold_alt = self.alt_m

    # ------------------------------------------------------------ interface
    def sign(self, signing: SigningConfig | None) -> None:
        """Sign and verify with ``signing`` from now on (stream state carries over)."""
        self.signing = signing
        self._signer = None
        if signing is None:
            self.reader = FrameReader(wanted=_WANTED)
            return
        if self.verifier is None:
            self.verifier = signing.verifier()
        self.reader = FrameReader(wanted=_WANTED, verifier=self.verifier)
        self._signer = signing.attach(self.mav)

    def set_fault(self, kind: str, active: bool) -> None:
        """``"silent"``: sends nothing at all; ``"gps"``: no position estimate."""
        if kind not in ("silent", "gps"):
            raise ValueError(f"unknown autopilot fault {kind!r} (silent, gps)")
        if active:
            self.faults.add(kind)
        else:
            self.faults.discard(kind)

    @property
    def position_ok(self) -> bool:
        return "gps" not in self.faults

    @property
    def local_ned(self) -> tuple[float, float, float]:
        """True position in its EKF frame (north, east, down), metres."""
        return (self.pos[1] - self.ekf_offset[1], self.pos[0] - self.ekf_offset[0], -self.alt_m)

    @property
    def xy(self) -> np.ndarray:
        """True horizontal position, mission plane (x east, y north), m."""
        return np.array(self.pos)

    @property
    def vel(self) -> np.ndarray:
        """True velocity (east, north, up), m/s."""
        return np.array(self._v)

    def receive(self, t_us: int, data: bytes) -> None:
        """Bytes from the companion (or a ground station routed through it)."""
        if not data or self.v1:  # a MAVLink 1 autopilot drops MAVLink 2 frames
            return
        self._t_us = t_us
        now = None if self.signing is None else self.signing.timestamp(t_us)
        for fr in self.reader.feed(data, now):
            f = fr.fields
            if f is None:
                continue
            mid = fr.msgid
            if mid == _SPT:
                self._setpoint(t_us, f)
            elif mid == _CL:
                self._command_long(t_us, fr.sysid, fr.compid, f)
            elif mid == _CI:
                self._command_int(t_us, fr.sysid, fr.compid, f)
            elif mid == _SM:
                if f[_SM_I[0]] == self.sysid:
                    self._set_mode_msg(t_us, f[_SM_I[1]], f[_SM_I[2]])
            elif mid == _RDS:
                self._request_data_stream(f)
        self._flush()

    def step(self, t_us: int, dt_s: float, disturbance_xy: np.ndarray) -> None:
        """Advance modes, failsafes and the airframe by ``dt_s``, then send what is due."""
        self._t_us = t_us
        self._modes(t_us)
        self._fly(dt_s, disturbance_xy)
        self._telemetry(t_us)
        self._flush()

    # --------------------------------------------------------------- output
    def _flush(self) -> None:
        if not self._out:
            return
        if "silent" in self.faults:
            self._out.clear()
            return
        data = b"".join(self._out)
        self._out.clear()
        self._send(data)

    def _stamp(self, t_us: int) -> None:
        if self._signer is not None:
            self._signer.at(t_us)

    def _ack(self, command: int, result: int, src_sys: int, src_comp: int) -> None:
        self.acks.append((command, result))
        self._stamp(self._t_us)
        self.mav.command_ack_send(command, result, 0, 0, src_sys, src_comp, force_mavlink1=self.v1)

    # ---------------------------------------------------------------- modes
    def _base_mode(self) -> int:
        m = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            m |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.px4:  # PX4 mavlink streams/HEARTBEAT.hpp
            mode = self.mode
            if mode.startswith("AUTO") or mode == "OFFBOARD":
                m |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                      | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)  # fmt: skip
            elif mode == "POSCTL":
                m |= (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                      | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)  # fmt: skip
            elif mode in ("ALTCTL", "STABILIZED"):
                m |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            else:
                m |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:  # ArduCopter GCS_MAVLINK_Copter::base_mode()
            m |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if self.mode in _APM_NEEDS_POS or self.mode == "LAND":  # horizontal position control active
                m |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        return m

    def custom_mode(self) -> int:
        return px4_custom_mode(self.mode) if self.px4 else APM_MODES[self.mode]

    def _system_status(self) -> int:
        if self.px4:
            if self.failsafe:
                return mavlink.MAV_STATE_CRITICAL
            return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.failsafe:  # ArduCopter vehicle_system_status()
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_STANDBY if self.landed else mavlink.MAV_STATE_ACTIVE

    def offboard_signal(self, t_us: int) -> bool:
        """PX4: the setpoint stream is alive (last setpoint within COM_OF_LOSS_T)."""
        return t_us - self._sp_last_us <= self.p["COM_OF_LOSS_T"] * 1e6

    def _offboard_ready(self, t_us: int) -> bool:
        """PX4 accepts OFFBOARD only while setpoints stream at > 2 Hz (the newest is under 0.5 s
        old), for at least OFFBOARD_WARMUP_S (0 by default, as the commander's availability check)."""
        return (t_us - self._sp_last_us <= 500_000
                and t_us - self._sp_first_us >= self.p["OFFBOARD_WARMUP_S"] * 1e6)  # fmt: skip

    def _can_enter(self, mode: str, t_us: int) -> bool:
        if self.px4:
            if mode not in _PX4_SUPPORTED:
                return False
            if mode in _PX4_NEEDS_POS and not self.position_ok:
                return False
            if mode == "OFFBOARD" and not self._offboard_ready(t_us):
                return False
            return True
        if mode not in _APM_SUPPORTED:
            return False
        return not (mode in _APM_NEEDS_POS and not self.position_ok)

    def _enter(self, mode: str, t_us: int) -> None:
        """Switch to ``mode`` (already allowed) and set up what it flies."""
        self.mode = mode
        self.failsafe = False
        self._fs_since_us = _FAR
        self._offboard_intent = mode == "OFFBOARD"
        self._hold = list(self.pos)
        self._hold_alt = self.alt_m
        if mode in ("AUTO.RTL", "RTL"):
            self._rtl_phase = "climb"
        if mode == "GUIDED":
            self._sp_vel_us = _FAR  # a new GUIDED starts holding position
            self._sub = ""
        if mode == "AUTO.TAKEOFF":
            self._takeoff_alt = self.p["MIS_TAKEOFF_ALT"]

    def request_mode(self, mode: str, t_us: int) -> bool:
        """A mode change from a command; True if the autopilot took it."""
        if mode == self.mode:
            return True
        if not self._can_enter(mode, t_us):
            return False
        self._enter(mode, t_us)
        return True

    def _mode_from_custom(self, custom_main: float, custom_sub: float) -> str | None:
        """The mode a DO_SET_MODE's custom main/sub mode names (None: not a mode of this autopilot)."""
        if not (math.isfinite(custom_main) and 0 <= custom_main < 256):
            return None
        if self.px4:
            sub = int(custom_sub) if math.isfinite(custom_sub) and 0 <= custom_sub < 256 else 0
            return px4_mode_name((int(custom_main) << 16) | (sub << 24))
        return _APM_NAMES.get(int(custom_main))

    # ------------------------------------------------------------- commands
    def _for_me(self, tsys: int, tcomp: int) -> bool:
        return tsys in (0, self.sysid) and tcomp in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def _command_long(self, t_us: int, src_sys: int, src_comp: int, f: tuple) -> None:
        tsys, tcomp, cmd, _conf, *p = (f[i] for i in _CL_I)
        if not self._for_me(tsys, tcomp):
            return
        self._ack(cmd, self._command(t_us, cmd, p, None), src_sys, src_comp)

    def _command_int(self, t_us: int, src_sys: int, src_comp: int, f: tuple) -> None:
        tsys, tcomp, cmd, frame, p1, p2, p3, p4, x, y, z = (f[i] for i in _CI_I)
        if not self._for_me(tsys, tcomp):
            return
        self._ack(cmd, self._command(t_us, cmd, [p1, p2, p3, p4, x * 1e-7, y * 1e-7, z], frame), src_sys, src_comp)

    def _command(self, t_us: int, cmd: int, p: list[float], frame: int | None) -> int:
        px4 = self.px4
        rej = R_TEMP if px4 else R_FAILED  # what each says when it cannot do it now
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
                return R_UNSUPPORTED  # both: neither arm nor disarm
            if round(p[0]) == 1:
                return R_ACCEPTED if self._arm(t_us) else rej
            forced = round(p[1]) == 21196 if math.isfinite(p[1]) else False
            if not self.armed:
                return R_ACCEPTED
            if not self.landed and not forced:
                return rej
            self._disarm(t_us)
            return R_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and 0 <= p[0] < 256 and int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return R_DENIED if px4 else R_UNSUPPORTED
            mode = self._mode_from_custom(p[1], p[2])
            if mode is None:
                return R_DENIED if px4 else R_UNSUPPORTED
            return R_ACCEPTED if self.request_mode(mode, t_us) else rej
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff_cmd(t_us, p, frame)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return R_ACCEPTED if self.request_mode("AUTO.LAND" if px4 else "LAND", t_us) else rej
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return R_ACCEPTED if self.request_mode("AUTO.RTL" if px4 else "RTL", t_us) else rej
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = _NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None:
                return R_DENIED if px4 else R_UNSUPPORTED
            self._pending.append(name)
            return R_ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
            if name is None or name == "AUTOPILOT_VERSION" or not math.isfinite(p[1]):
                return R_DENIED if px4 else R_UNSUPPORTED
            self._set_interval(name, p[1])
            return R_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._pending.append("AUTOPILOT_VERSION")
            return R_ACCEPTED
        return R_UNSUPPORTED

    def _set_interval(self, name: str, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 the default rate, else the interval (us)."""
        default = round(1e6 / _PX4_STREAMS[name]) if self.px4 and name in _PX4_STREAMS else 0
        if interval_us < 0:
            iv = 0
        elif interval_us == 0:
            iv = default
        else:
            iv = max(int(interval_us), 1000)
        self.streams[name] = [iv, self._t_us]
        self._next_due = 0

    def _request_data_stream(self, f: tuple) -> None:
        """REQUEST_DATA_STREAM (ArduPilot; PX4 ignores it): a rate for each message of a group."""
        tsys, sid, rate, start = (f[i] for i in _RDS_I)
        if self.px4 or tsys not in (0, self.sysid):
            return
        groups = list(_APM_DATA_STREAMS) if sid == mavlink.MAV_DATA_STREAM_ALL else [sid]
        for g in groups:
            for name in _APM_DATA_STREAMS.get(g, ()):
                iv = round(1e6 / rate) if start and rate > 0 else 0
                self.streams[name] = [iv, self._t_us]
        self._next_due = 0
        self._next_due = 0

    def _set_mode_msg(self, t_us: int, base_mode: int, custom_mode: int) -> None:
        """SET_MODE (deprecated, still honoured by both); acknowledged as DO_SET_MODE, as both do."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return
        if self.px4:
            mode = self._mode_from_custom((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        else:
            mode = _APM_NAMES.get(custom_mode)
        ok = mode is not None and self.request_mode(mode, t_us)
        res = R_ACCEPTED if ok else (R_TEMP if self.px4 else R_FAILED)
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, res, 0, 0)

    def _arm(self, t_us: int) -> bool:
        if self.armed:
            return True
        if not self.position_ok:  # preflight: no position estimate
            return False
        if self.px4 and self.mode == "OFFBOARD" and not self.offboard_signal(t_us):
            return False
        self.armed = True
        self._t_armed_us = t_us
        self.home_xy = list(self.pos)  # both set home on arming
        self.home_alt = 0.0
        self._pending.append("HOME_POSITION")
        self._hold = list(self.pos)
        self._hold_alt = self.alt_m
        return True

    def _disarm(self, t_us: int) -> None:
        self.armed = False
        self._v[:] = [0.0, 0.0, 0.0]
        self._t_armed_us = _FAR
        self.failsafe = False
        self._offboard_intent = False
        self._sub = ""
        if self.px4:  # PX4 drops an auto mode's intention on disarming (ArduCopter keeps its mode)
            self.mode = "AUTO.LOITER"

    def _takeoff_cmd(self, t_us: int, p: list[float], frame: int | None) -> int:
        if self.px4:
            # PX4: param7 is AMSL altitude (NaN: MIS_TAKEOFF_ALT above home); switches to AUTO.TAKEOFF.
            alt = p[6]
            rel = self.p["MIS_TAKEOFF_ALT"]
            if math.isfinite(alt):
                rel = alt - self.mission_origin[2]
            if not self._can_enter("AUTO.TAKEOFF", t_us) or not self.landed:
                return R_TEMP
            self._enter("AUTO.TAKEOFF", t_us)
            self._takeoff_alt = max(rel, 1.0)
            return R_ACCEPTED
        # ArduCopter: COMMAND_INT must be in a relative-altitude frame; COMMAND_LONG is taken as one.
        if frame is not None and frame not in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):  # fmt: skip
            return R_DENIED
        # Mode::do_user_takeoff: armed, landed, and a mode with user takeoff (GUIDED here).
        if self.mode != "GUIDED" or not self.armed or not self.landed or not math.isfinite(p[6]):
            return R_FAILED
        self._takeoff_alt = max(p[6], 0.0)
        self._sub = "takeoff"
        return R_ACCEPTED

    # ------------------------------------------------------------ setpoints
    def _setpoint(self, t_us: int, f: tuple) -> None:
        tsys, frame, mask, vx, vy, vz = f[_SPT_I[0]], f[_SPT_I[1]], f[_SPT_I[2]], f[_SPT_I[3]], f[_SPT_I[4]], f[_SPT_I[5]]
        if tsys not in (0, self.sysid):
            self.refused += 1
            return
        # Any setpoint is PX4's proof of life, whatever it asks for.
        if t_us - self._sp_last_us > 500_000:
            self._sp_first_us = t_us
        self._sp_last_us = t_us
        if frame not in _LOCAL_FRAMES[self.profile] or mask & _VEL_IGNORE or (~mask & _POS_IGNORE):
            self.refused += 1
            return
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)):
            self.refused += 1
            return
        if not self.px4:
            if self.mode != "GUIDED" or self.landed or not self.armed:
                self.refused += 1  # ArduCopter GUIDED: ignored on the ground
                return
            self._sub = "velocity"
        self._sp_vel[0] = vy  # east
        self._sp_vel[1] = vx  # north
        self._sp_vel[2] = -vz  # up
        self._sp_vel_us = t_us
        self.setpoints += 1

    # --------------------------------------------------------- mode logic
    def _modes(self, t_us: int) -> None:
        p = self.p
        if self.armed and self.landed:
            if self._t_landed_us <= self._t_armed_us:  # not taken off since arming
                delay, since = (p["COM_DISARM_PRFLT"] if self.px4 else p["DISARM_DELAY"]), self._t_armed_us
            else:  # landed after a flight (ArduCopter LAND disarms as it touches down)
                delay, since = (p["COM_DISARM_LAND"] if self.px4 else 1.0), self._t_landed_us
            if t_us - since > delay * 1e6:
                self._disarm(t_us)
        if not self.armed:
            return
        if not self.position_ok and not self.landed:  # EKF failsafe: land (descend) without position
            if self.mode != ("AUTO.LAND" if self.px4 else "LAND"):
                self.mode = "AUTO.LAND" if self.px4 else "LAND"
                self.failsafe = True
        if self.px4:
            self._px4_offboard(t_us)

    def _px4_offboard(self, t_us: int) -> None:
        """Offboard loss: after COM_OF_LOSS_T hold for COM_FAIL_ACT_T, then COM_OBL_RC_ACT (land)."""
        if not self._offboard_intent:
            return
        sig = self.offboard_signal(t_us)
        if self.mode == "OFFBOARD":
            if not sig:
                self.mode = "AUTO.LOITER"
                self.failsafe = True
                self._fs_since_us = t_us
                self._hold = list(self.pos)
                self._hold_alt = self.alt_m
            return
        if self.failsafe and self.mode == "AUTO.LOITER":
            if sig:  # the signal is back during the hold: PX4 returns to the user's mode
                self.mode = "OFFBOARD"
                self.failsafe = False
                self._fs_since_us = _FAR
            elif t_us - self._fs_since_us > self.p["COM_FAIL_ACT_T"] * 1e6:
                act = int(self.p["COM_OBL_RC_ACT"])
                if act == 5:  # Hold: stay
                    return
                self.mode = "AUTO.LAND"
                self._offboard_intent = False
                self._hold = list(self.pos)

    # ----------------------------------------------------------- dynamics
    def _target_velocity(self) -> list[float]:
        """Velocity (east, north, up) the current mode asks of the airframe."""
        c = self._cmd
        c[0] = c[1] = c[2] = 0.0
        if not self.armed:
            return c
        mode = self.mode
        p = self.p
        if self.px4:
            if mode == "OFFBOARD":
                c[:] = self._sp_vel
            elif mode == "AUTO.TAKEOFF":
                self._hold_xy(c)
                c[2] = min(p["MPC_TKO_SPEED"], 2.0 * (self._takeoff_alt - self.alt_m) + 0.1)
            elif mode == "AUTO.LAND":
                self._hold_xy(c)
                c[2] = -p["MPC_LAND_SPEED"]
            elif mode == "AUTO.RTL":
                self._rtl(c, p["RTL_RETURN_ALT"], p["MPC_LAND_SPEED"])
            elif not self.landed:  # AUTO.LOITER, POSCTL and the rest: hold
                self._hold_xy(c)
                c[2] = 1.0 * (self._hold_alt - self.alt_m)
            return c
        sub = self._sub
        if mode == "GUIDED":
            if sub == "takeoff":
                self._hold_xy(c)
                c[2] = min(p["WPNAV_SPEED_UP"], 2.0 * (self._takeoff_alt - self.alt_m) + 0.1)
            elif sub == "velocity" and not self.landed:
                if self._t_us - self._sp_vel_us <= p["GUID_TIMEOUT"] * 1e6:
                    c[:] = self._sp_vel
            elif not self.landed:
                self._hold_xy(c)
                c[2] = 1.0 * (self._hold_alt - self.alt_m)
        elif mode == "LAND":
            self._hold_xy(c)
            c[2] = -p["LAND_SPEED"]
        elif mode == "RTL":
            self._rtl(c, p["RTL_ALT"], p["LAND_SPEED"])
        elif not self.landed:
            self._hold_xy(c)
            c[2] = 1.0 * (self._hold_alt - self.alt_m)
        return c

    def _hold_xy(self, c: list[float]) -> None:
        c[0] = 1.0 * (self._hold[0] - self.pos[0])
        c[1] = 1.0 * (self._hold[1] - self.pos[1])

    def _rtl(self, c: list[float], rtl_alt: float, land_speed: float) -> None:
        """Climb to the return altitude, fly home, descend and land."""
        if self._rtl_phase == "climb":
            self._hold_xy(c)
            target = max(rtl_alt, self._hold_alt)
            c[2] = min(self.climb_mps, 2.0 * (target - self.alt_m) + 0.1)
            if self.alt_m >= target - 0.05:
                self._rtl_phase = "return"
                self._hold_alt = self.alt_m
        elif self._rtl_phase == "return":
            d = (self.home_xy[0] - self.pos[0], self.home_xy[1] - self.pos[1])
            dist = math.hypot(d[0], d[1])
            if dist < 0.1:
                self._rtl_phase = "land"
                self._hold = list(self.home_xy)
            else:
                s = min(self.vmax, dist) / dist
                c[0], c[1] = d[0] * s, d[1] * s
            c[2] = 1.0 * (self._hold_alt - self.alt_m)
        else:
            self._hold_xy(c)
            c[2] = -land_speed

    def _fly(self, dt: float, dist: np.ndarray) -> None:
        cx, cy, cz = self._target_velocity()
        vmax = self.vmax
        sp2 = cx * cx + cy * cy
        if sp2 > vmax * vmax:  # eq. (1): the vehicle's own speed limit
            k = vmax / math.sqrt(sp2)
            cx *= k
            cy *= k
        if cz > self.climb_mps:
            cz = self.climb_mps
        elif cz < -self.descent_mps:
            cz = -self.descent_mps
        v = self._v
        if self.tau_s > 0:
            if dt != self._a_dt:
                self._a_dt = dt
                self._a = 1.0 - math.exp(-dt / self.tau_s)
            a = self._a
            v[0] += (cx - v[0]) * a
            v[1] += (cy - v[1]) * a
            v[2] += (cz - v[2]) * a
        else:
            v[0], v[1], v[2] = cx, cy, cz
        if self.landed:
            v[0] = v[1] = 0.0
            if v[2] <= 0.0 or not self.armed:
                v[2] = 0.0
                return
            self.landed = False
        pos = self.pos
        dx, dy = dist.tolist() if type(dist) is np.ndarray else dist
        pos[0] += (v[0] + dx) * dt
        pos[1] += (v[1] + dy) * dt
        self.alt_m += v[2] * dt
        if self.alt_m <= _LANDED_ALT_M and v[2] <= 0.0:
            self.alt_m = 0.0
            v[:] = [0.0, 0.0, 0.0]
            self.landed = True
            self._t_landed_us = self._t_us
            self._sub = ""
        elif self.mode == "AUTO.TAKEOFF" and self.alt_m >= self._takeoff_alt - 0.05:
            self._enter("AUTO.LOITER", self._t_us)  # PX4: takeoff done, hold
        elif self._sub == "takeoff" and self.alt_m >= self._takeoff_alt - 0.05:
            self._sub = "hold"
            self._hold = list(self.pos)
            self._hold_alt = self.alt_m

    # ----------------------------------------------------------- telemetry
    def _telemetry(self, t_us: int) -> None:
        if t_us < self._next_due and not self._pending:
            return
        due = []
        nxt = 1 << 62
        for name, s in self.streams.items():
            iv = s[0]
            if iv <= 0:
                continue
            if t_us >= s[1]:
                due.append(name)
                s[1] = s[1] + iv if t_us - s[1] < iv else t_us + iv
            if s[1] < nxt:
                nxt = s[1]
        self._next_due = nxt
        if self._pending:
            due.extend(self._pending)
            self._pending = []
        if not due:
            return
        self._stamp(t_us)
        for name in due:
            self._emit(name, t_us)

    def _emit(self, name: str, t_us: int) -> None:
        ms = (t_us // 1000) & 0xFFFFFFFF
        mav, v1 = self.mav, self.v1
        if name == "HEARTBEAT":
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR,
                               mavlink.MAV_AUTOPILOT_PX4 if self.px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               self._base_mode(), self.custom_mode(), self._system_status(),
                               force_mavlink1=v1)  # fmt: skip
        elif name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            if not self.position_ok:
                return  # no estimate: nothing to publish
            if not hasattr(self, "_noise_t") or self._noise_t != t_us:
                self._noise_t = t_us
                self._noise = self.rng.normal(0.0, self.noise_m, 2) if self.noise_m > 0 else (0.0, 0.0)
            ex = self.pos[0] + self._noise[0]
            ny = self.pos[1] + self._noise[1]
            v = self._v
            if name == "LOCAL_POSITION_NED":
                vals = (ms, ny - self.ekf_offset[1], ex - self.ekf_offset[0], -self.alt_m, v[1], v[0], -v[2])
                if v1:
                    mav.local_position_ned_send(*vals, force_mavlink1=True)
                else:
                    self._tx_lpn.send(*vals)
            else:
                lat, lon, alt = plane_to_geodetic(ex, ny, self.mission_origin)
                vals = (ms, round(lat * 1e7), round(lon * 1e7), round((alt + self.alt_m) * 1000),
                        round(self.alt_m * 1000), round(v[1] * 100), round(v[0] * 100), round(-v[2] * 100),
                        65535)  # fmt: skip
                if v1:
                    mav.global_position_int_send(*vals, force_mavlink1=True)
                else:
                    self._tx_gpi.send(*vals)
        elif name == "SYS_STATUS":
            health = _SENSORS if self.position_ok else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            mav.sys_status_send(_SENSORS, _SENSORS, health, 200, 16000, -1, -1, 0, 0, 0, 0, 0, 0,
                                force_mavlink1=v1)  # fmt: skip
        elif name == "EXTENDED_SYS_STATE":
            mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state(), force_mavlink1=v1)
        elif name == "GPS_GLOBAL_ORIGIN":
            lat, lon, alt = self.ekf_origin
            mav.gps_global_origin_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), t_us,
                                       force_mavlink1=v1)  # fmt: skip
        elif name == "HOME_POSITION":
            lat, lon, alt = plane_to_geodetic(self.home_xy[0], self.home_xy[1], self.mission_origin)
            hx = self.home_xy[1] - self.ekf_offset[1]
            hy = self.home_xy[0] - self.ekf_offset[0]
            mav.home_position_send(round(lat * 1e7), round(lon * 1e7), round((alt + self.home_alt) * 1000),
                                   hx, hy, -self.home_alt, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us,
                                   force_mavlink1=v1)  # fmt: skip
        elif name == "AUTOPILOT_VERSION":
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)  # fmt: skip
            if not v1:
                caps |= mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            mav.autopilot_version_send(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid,
                                       force_mavlink1=v1)  # fmt: skip

    def _landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode in ("AUTO.TAKEOFF",) or self._sub == "takeoff":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode in ("AUTO.LAND", "LAND") or self._rtl_phase == "land" and self.mode in ("AUTO.RTL", "RTL"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR
