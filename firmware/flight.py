"""The flight manager: a companion computer's state machine around the coverage law.

A pure block (PX4 ``mc_pos_control``'s ``PositionControl`` shape): it knows no link,
no parameter table and no clock. The node copies what the autopilot said on the
vehicle link into the input arrays, calls :func:`flight_step` once per control step
with the time and the law's velocity, and acts on the outputs: a command to send,
a stream request, a setpoint (velocity, or a position to hold) or none, and an event
to report. Every array is owned by the caller and sized once; the step is compiled,
allocation-free, float32 in its arithmetic and integer microseconds in its time.

States (``FS_*``, COVERAGE_FLIGHT_STATE in protocol/swarmcov.xml)::

    DISCOVER -> STREAMS -> ALIGN -> READY --start--> [GUIDED (ArduPilot)] -> ARM -> TAKEOFF
        -> [PRE_OFFBOARD (PX4)] -> COVER <-> HOLD / POS_LOST -> LANDING -> LANDED
    any -> AP_LOST (heartbeat lost), TAKEN_OVER (mode changed by someone else),
    DISCOVER -> UNSUPPORTED (MAVLink 1 or an autopilot that is not PX4 or ArduPilot)

The rules it keeps, and where they come from (docs/companion.md cites the sources):

* It never sends a setpoint before the autopilot's HEARTBEAT reports the mode it
  asked for (OFFBOARD on PX4, GUIDED on ArduPilot), except PX4's pre-offboard stream:
  PX4 refuses OFFBOARD unless setpoints already arrive (> 2 Hz).
* A mode it did not ask for while it commands is someone else's decision (a pilot,
  a ground station, the autopilot's own failsafe): it stops commanding at once and
  reports; it never switches back by itself. Only a new start command re-engages.
* Without a fresh position it holds the last good one with a position setpoint, then
  commands a landing after ``CI_POSLOSS_US``; it never streams zero velocity forever.
* Without the autopilot's heartbeat it stops commanding and reports.
"""

from __future__ import annotations

import numpy as np
from numba import njit

F32 = np.float32

# Flight states (COVERAGE_FLIGHT_STATE). 0: no flight manager (the ideal vehicle).
FS_NONE = 0
FS_DISCOVER = 1
FS_STREAMS = 2
FS_ALIGN = 3
FS_READY = 4
FS_GUIDED = 5
FS_ARM = 6
FS_TAKEOFF = 7
FS_PRE_OFFBOARD = 8
FS_COVER = 9
FS_HOLD = 10
FS_POS_LOST = 11
FS_LANDING = 12
FS_LANDED = 13
FS_AP_LOST = 14
FS_TAKEN_OVER = 15
FS_UNSUPPORTED = 16
STATE_NAMES = ("NONE", "DISCOVER", "STREAMS", "ALIGN", "READY", "GUIDED", "ARM", "TAKEOFF",
               "PRE_OFFBOARD", "COVER", "HOLD", "POS_LOST", "LANDING", "LANDED", "AP_LOST",
               "TAKEN_OVER", "UNSUPPORTED")  # fmt: skip

# Why a transition happened (OI_EVENT); the node turns these into STATUSTEXT.
EV_NONE = 0
EV_BOOT = 1  # first step: looking for an autopilot
EV_FOUND = 2  # autopilot found (PX4 or ArduPilot, MAVLink 2)
EV_MAVLINK1 = 3  # the autopilot speaks MAVLink 1: not flying
EV_UNKNOWN_AP = 4  # autopilot type neither PX4 nor ArduPilot: not flying
EV_STREAMS_OK = 5  # position stream arrives
EV_ALIGNED = 6  # EKF origin and home known: vehicle frame -> mission plane
EV_START = 7  # start command (or COV_AUTO_START)
EV_MODE_OK = 8  # autopilot reports the mode asked for
EV_ARMED = 9
EV_AIRBORNE = 10  # take-off altitude reached
EV_REFUSED = 11  # a command was refused or unanswered too often
EV_COVER = 12  # covering (mode confirmed)
EV_NBR_LOST = 13  # no neighbour heard: holding
EV_RESUME = 14  # the reason to hold is gone: covering again
EV_GCS_LOST = 15  # ground station unheard: the COV_GCS_ACT action
EV_POS_LOST = 16  # own position lost: holding the last good one
EV_POS_BACK = 17
EV_POS_TIMEOUT = 18  # position lost for COV_POSLOSS_MS: landing
EV_END = 19  # mission time over: land / RTL
EV_LAND_CMD = 20  # land / RTL commanded by the ground station
EV_LANDED = 21  # on the ground and disarmed
EV_AP_LOST = 22  # autopilot heartbeat lost: not commanding
EV_AP_BACK = 23
EV_TAKEN_OVER = 24  # mode changed or disarmed by someone else: not commanding
EV_AIRBORNE_START = 25  # aligned while already flying in OFFBOARD / GUIDED: covering
EV_DISARMED = 26  # disarmed before take-off completed
EV_NO_AP = 27  # no MAVLink 2 autopilot heard for COV_AP_LOSS_MS (reported once, still listening)
EV_COUNT = 28

# Autopilot kinds (ST_KIND), from HEARTBEAT.autopilot.
AP_NONE = 0
AP_PX4 = 1
AP_ARDUPILOT = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

# Commands (OI_CMD): MAV_CMD values of common.xml.
CMD_NAV_RTL = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MODE_FLAG_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
MODE_FLAG_CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LANDED_ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND

# Custom modes. PX4 (src/modules/commander/px4_custom_mode.h): main mode in bits 16-23,
# sub mode in bits 24-31. ArduCopter (ArduCopter/mode.h, enum class Number).
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6
APM_GUIDED = 4
APM_RTL = 6
APM_LAND = 9

# fi[]: what the autopilot said (int64), written by the node's vehicle interface.
FI_HB_T = 0  # time of its last HEARTBEAT, us (-2**62: never)
FI_AUTOPILOT = 1  # HEARTBEAT.autopilot (MAV_AUTOPILOT)
FI_MAVLINK1 = 2  # 1: a MAVLink 1 heartbeat of the autopilot was seen
FI_BASE_MODE = 3
FI_CUSTOM_MODE = 4
FI_POS_T = 5  # time of its last LOCAL_POSITION_NED, us
FI_ALIGNED = 6  # 1: EKF origin (GPS_GLOBAL_ORIGIN) and HOME_POSITION known
FI_LANDED = 7  # EXTENDED_SYS_STATE.landed_state (0: unknown)
FI_ACK_N = 8  # COMMAND_ACKs addressed to this component, counted
FI_ACK_CMD = 9  # ... the last one's command
FI_ACK_RESULT = 10  # ... and result
FI_START_N = 11  # start commands (MAV_CMD_MISSION_START) received, counted
FI_LAND_N = 12  # land / RTL commands received, counted
FI_LAND_RTL = 13  # the last one: 0 land, 1 RTL
FI_GCS_T = 14  # time a ground station was last heard, us (-2**62: never)
FI_NBR = 15  # neighbours in the last control step's cell
FI_SIZE = 16

# ff[]: the vehicle's measured state (float32), vehicle-local NED of its own EKF origin.
FF_N = 0
FF_E = 1
FF_D = 2
FF_HOME_D = 3  # HOME_POSITION.z: the ground's down coordinate, m
FF_HOME_AMSL = 4  # home altitude above mean sea level, m (PX4 take-off altitude is AMSL)
FF_SIZE = 8

# ci[]: integer configuration, copied from parameters on a set event.
CI_AUTO_START = 0  # 1: start as soon as ready (once per boot)
CI_END_ACT = 1  # end of mission / land command default: 0 land, 1 RTL
CI_AP_LOSS_US = 2  # autopilot heartbeat timeout
CI_POS_LOSS_US = 3  # own position older than this: lost
CI_POSLOSS_US = 4  # hold the last good position this long, then land
CI_GCS_LOSS_US = 5  # ground station unheard this long: CI_GCS_ACT
CI_GCS_ACT = 6  # 0 continue, 1 hold, 2 land
CI_NBR_ACT = 7  # no neighbour in the cell: 0 cover alone, 1 hold
CI_COVER_US = 8  # covering time before landing (0: until commanded)
CI_RETRY_US = 9  # a command unanswered (or refused) this long is sent again
CI_TRIES = 10  # ... this many times in all, then given up
CI_PREOFF_US = 11  # PX4: setpoint stream before asking for OFFBOARD
CI_TAKEOFF_US = 12  # take-off not at altitude after this: land
CI_SIZE = 16

# cf[]: float32 configuration.
CF_ALT_M = 0  # cover altitude above home, m
CF_RAMP_S = 1  # speed ramp when covering starts, s
CF_ALT_KP = 2  # altitude hold gain, 1/s
CF_VZ_MAX = 3  # climb / sink rate limit of the altitude hold, m/s
CF_SIZE = 8

# st[]: persistent state (int64).
ST_STATE = 0
ST_T_ENTER = 1  # time the state was entered, us
ST_T_CMD = 2  # time the state's command was last sent (-2**62: not yet)
ST_TRIES = 3  # sends of the state's command
ST_ACK_SEEN = 4  # FI_ACK_N already handled
ST_START_SEEN = 5  # FI_START_N already handled
ST_LAND_SEEN = 6  # FI_LAND_N already handled
ST_KIND = 7  # AP_PX4 / AP_ARDUPILOT
ST_AUTO_USED = 8  # 1: COV_AUTO_START has started the flight once
ST_FLOWN = 9  # 1: this boot has commanded a flight (no more airborne-start shortcut)
ST_COVER_T0 = 10  # time covering (re)started, for the speed ramp
ST_MISSION_T0 = 11  # time covering first started, for CI_COVER_US
ST_ACKED = 12  # 1: the state's command was accepted
ST_LAND_RTL = 13  # the landing in progress: 0 land, 1 RTL
ST_MISSION_SET = 14  # 1: ST_MISSION_T0 is set
ST_NO_AP_SAID = 15  # 1: EV_NO_AP reported
ST_SIZE = 16

# sf[]: persistent float32 state.
SF_HOLD_N = 0  # position held (vehicle NED), m
SF_HOLD_E = 1
SF_HOLD_D = 2
SF_SIZE = 4

# oi[]: integer outputs of one step.
OI_STATE = 0
OI_EVENT = 1  # EV_* of a transition this step (0: none)
OI_CMD = 2  # MAV_CMD to send now (0: none), parameters in of[OF_P1..OF_P7]
OI_SP = 3  # setpoint now: SP_NONE, SP_VEL, SP_POS
OI_REQ_STREAMS = 4  # 1: (re)send the stream and origin requests now
OI_PREV = 5  # the state before a transition this step
OI_SIZE = 8
SP_NONE = 0
SP_VEL = 1  # velocity (vn, ve, vd) in of[OF_VN..OF_VD]
SP_POS = 2  # position (n, e, d) in of[OF_PN..OF_PD]

# of[]: float32 outputs.
OF_P1 = 0  # command parameters 1..7
OF_VN = 7
OF_VE = 8
OF_VD = 9
OF_PN = 10
OF_PE = 11
OF_PD = 12
OF_SIZE = 16

NEVER = -(2**62)

_Z = F32(0.0)
_ONE = F32(1.0)
_NAN = F32(np.nan)
_ALT_DONE = F32(0.95)  # take-off done at 95 % of the target altitude (PX4: MIS_TAKEOFF_ALT tolerance)
_US_S = F32(1e-6)
_HALF = F32(0.5)  # "in the air": above half the cover altitude


def new_buffers() -> tuple[np.ndarray, ...]:
    """(fi, ff, ci, cf, st, sf, oi, of): the arrays of one flight manager, in their types."""
    fi = np.zeros(FI_SIZE, dtype=np.int64)
    fi[FI_HB_T] = fi[FI_POS_T] = fi[FI_GCS_T] = NEVER
    fi[FI_AUTOPILOT] = -1
    ff = np.zeros(FF_SIZE, dtype=F32)
    ci = np.zeros(CI_SIZE, dtype=np.int64)
    cf = np.zeros(CF_SIZE, dtype=F32)
    st = np.zeros(ST_SIZE, dtype=np.int64)
    sf = np.zeros(SF_SIZE, dtype=F32)
    oi = np.zeros(OI_SIZE, dtype=np.int64)
    of = np.zeros(OF_SIZE, dtype=F32)
    return fi, ff, ci, cf, st, sf, oi, of


def reset(st: np.ndarray, sf: np.ndarray) -> None:
    """Back to DISCOVER, as at boot (the next step reports EV_BOOT)."""
    st[:] = 0
    st[ST_T_CMD] = NEVER
    sf[:] = 0.0


# ----------------------------------------------------------------- helpers
@njit(cache=True)
def _enter(t_us, state, event, st, oi):  # pragma: no cover - compiled
    oi[OI_EVENT] = event  # at most one transition per step, so each one is reported
    st[ST_STATE] = state
    st[ST_T_ENTER] = t_us
    st[ST_T_CMD] = NEVER
    st[ST_TRIES] = 0
    st[ST_ACKED] = 0


@njit(cache=True)
def _done(st, oi):  # pragma: no cover - compiled
    oi[OI_STATE] = st[ST_STATE]
    return st[ST_STATE]


@njit(cache=True)
def _cmd(t_us, cmd, p1, p2, p3, p7, st, oi, of):  # pragma: no cover - compiled
    oi[OI_CMD] = cmd
    for k in range(7):
        of[OF_P1 + k] = _Z
    of[OF_P1] = p1
    of[OF_P1 + 1] = p2
    of[OF_P1 + 2] = p3
    of[OF_P1 + 6] = p7
    st[ST_T_CMD] = t_us
    st[ST_TRIES] += 1


@njit(cache=True)
def _cmd_due(t_us, ci, st):  # pragma: no cover - compiled
    """The state's command is due: never sent, or unanswered / refused for CI_RETRY_US."""
    return st[ST_ACKED] == 0 and (st[ST_T_CMD] == NEVER or t_us - st[ST_T_CMD] >= ci[CI_RETRY_US])


@njit(cache=True)
def _ack(cmd, fi, st):  # pragma: no cover - compiled
    """A new COMMAND_ACK for ``cmd``: 1 accepted, -1 refused, 0 none."""
    if fi[FI_ACK_N] == st[ST_ACK_SEEN] or fi[FI_ACK_CMD] != cmd:
        return 0
    st[ST_ACK_SEEN] = fi[FI_ACK_N]
    r = fi[FI_ACK_RESULT]
    if r == MAV_RESULT_ACCEPTED:
        st[ST_ACKED] = 1
        return 1
    if r == MAV_RESULT_IN_PROGRESS:
        return 0
    return -1


@njit(cache=True)
def _armed(fi):  # pragma: no cover - compiled
    return (fi[FI_BASE_MODE] & MODE_FLAG_ARMED) != 0


@njit(cache=True)
def _in_control_mode(kind, fi):  # pragma: no cover - compiled
    """The autopilot reports the mode this block flies in: OFFBOARD (PX4) / GUIDED (ArduPilot)."""
    cm = fi[FI_CUSTOM_MODE]
    if kind == AP_PX4:
        return ((cm >> 16) & 0xFF) == PX4_MAIN_OFFBOARD
    return cm == APM_GUIDED


@njit(cache=True)
def _in_landing_mode(kind, fi):  # pragma: no cover - compiled
    cm = fi[FI_CUSTOM_MODE]
    if kind == AP_PX4:
        sub = (cm >> 24) & 0xFF
        return ((cm >> 16) & 0xFF) == PX4_MAIN_AUTO and (sub == PX4_SUB_LAND or sub == PX4_SUB_RTL)
    return cm == APM_LAND or cm == APM_RTL


@njit(cache=True)
def _alt(ff):  # pragma: no cover - compiled
    return ff[FF_HOME_D] - ff[FF_D]  # above home, m (NED: down is positive)


@njit(cache=True)
def _alt_hold_vd(ff, cf):  # pragma: no cover - compiled
    """Down velocity that holds CF_ALT_M: a P law, rate-limited."""
    vd = -cf[CF_ALT_KP] * (cf[CF_ALT_M] - _alt(ff))
    lim = cf[CF_VZ_MAX]
    if vd > lim:
        vd = lim
    elif vd < -lim:
        vd = -lim
    return vd


@njit(cache=True)
def _hold_here(ff, cf, sf):  # pragma: no cover - compiled
    sf[SF_HOLD_N] = ff[FF_N]
    sf[SF_HOLD_E] = ff[FF_E]
    sf[SF_HOLD_D] = ff[FF_HOME_D] - cf[CF_ALT_M]


@njit(cache=True)
def _sp_hold(sf, oi, of):  # pragma: no cover - compiled
    oi[OI_SP] = SP_POS
    of[OF_PN] = sf[SF_HOLD_N]
    of[OF_PE] = sf[SF_HOLD_E]
    of[OF_PD] = sf[SF_HOLD_D]


@njit(cache=True)
def _enter_cover(t_us, event, st, oi):  # pragma: no cover - compiled
    st[ST_COVER_T0] = t_us  # the speed ramp starts again
    if st[ST_MISSION_SET] == 0:
        st[ST_MISSION_SET] = 1
        st[ST_MISSION_T0] = t_us
    _enter(t_us, FS_COVER, event, st, oi)


@njit(cache=True)
def _begin_landing(t_us, rtl, event, st, oi):  # pragma: no cover - compiled
    st[ST_LAND_RTL] = rtl
    _enter(t_us, FS_LANDING, event, st, oi)


@njit(cache=True)
def _start_flight(t_us, kind, fi, ff, cf, st, oi):  # pragma: no cover - compiled
    """From READY (or after a takeover), on a start: the first step of the sequence."""
    st[ST_FLOWN] = 1
    airborne = _armed(fi) and fi[FI_LANDED] != LANDED_ON_GROUND and _alt(ff) > _HALF * cf[CF_ALT_M]
    if kind == AP_ARDUPILOT:
        _enter(t_us, FS_GUIDED, EV_START, st, oi)  # ArduPilot: GUIDED before arming
    elif airborne:
        _enter(t_us, FS_PRE_OFFBOARD, EV_START, st, oi)
    else:
        _enter(t_us, FS_ARM, EV_START, st, oi)


# -------------------------------------------------------------------- step
# One kernel on purpose (224 lines): splitting it into one helper kernel per state group
# (discover, align, climb, pre-offboard, fly, land) made a step in COVER 1.9x slower inside
# compiled code (284 -> 536 ns, best of 7; 1.01-1.14x through the Python call the companion
# makes), measured on the nine companions of a 6 s 9R3I-PX4 run against this body.
@njit(cache=True)
def flight_step(t_us, u, fi, ff, ci, cf, st, sf, oi, of):  # pragma: no cover - compiled
    """One control step. ``u``: the law's velocity (float32[2], mission plane, x east,
    y north, m/s). Writes ``oi``/``of``; returns the state after the step."""
    oi[OI_EVENT] = EV_NONE
    oi[OI_CMD] = 0
    oi[OI_SP] = SP_NONE
    oi[OI_REQ_STREAMS] = 0
    oi[OI_PREV] = st[ST_STATE]
    s = st[ST_STATE]
    kind = st[ST_KIND]
    hb_ok = t_us - fi[FI_HB_T] <= ci[CI_AP_LOSS_US]
    pos_ok = t_us - fi[FI_POS_T] <= ci[CI_POS_LOSS_US]

    if s == FS_NONE:  # first step after boot
        _enter(t_us, FS_DISCOVER, EV_BOOT, st, oi)
        return _done(st, oi)
    if s == FS_UNSUPPORTED:
        return _done(st, oi)

    # Autopilot heartbeat: lost -> stop commanding; back -> discover again.
    if s == FS_AP_LOST:
        if hb_ok:
            _enter(t_us, FS_DISCOVER, EV_AP_BACK, st, oi)
        return _done(st, oi)
    elif s != FS_DISCOVER and not hb_ok:
        _enter(t_us, FS_AP_LOST, EV_AP_LOST, st, oi)
        return _done(st, oi)

    if s == FS_DISCOVER:
        if fi[FI_MAVLINK1] != 0:
            _enter(t_us, FS_UNSUPPORTED, EV_MAVLINK1, st, oi)
        elif hb_ok:
            ap = fi[FI_AUTOPILOT]
            if ap == MAV_AUTOPILOT_PX4:
                st[ST_KIND] = AP_PX4
                _enter(t_us, FS_STREAMS, EV_FOUND, st, oi)
                oi[OI_REQ_STREAMS] = 1
                st[ST_T_CMD] = t_us
            elif ap == MAV_AUTOPILOT_ARDUPILOTMEGA:
                st[ST_KIND] = AP_ARDUPILOT
                _enter(t_us, FS_STREAMS, EV_FOUND, st, oi)
                oi[OI_REQ_STREAMS] = 1
                st[ST_T_CMD] = t_us
            else:
                _enter(t_us, FS_UNSUPPORTED, EV_UNKNOWN_AP, st, oi)
        elif st[ST_NO_AP_SAID] == 0 and t_us - st[ST_T_ENTER] > ci[CI_AP_LOSS_US]:
            # Nothing for COV_AP_LOSS_MS: say so once (a MAVLink 1 autopilot on a serial link is
            # dropped by the MAVLink 2 framer before it is seen), and keep listening.
            st[ST_NO_AP_SAID] = 1
            oi[OI_EVENT] = EV_NO_AP
        oi[OI_STATE] = st[ST_STATE]
        return st[ST_STATE]

    if s == FS_STREAMS or s == FS_ALIGN:
        if pos_ok and fi[FI_ALIGNED] != 0 and s == FS_ALIGN:
            # An airborne start: already flying in the mode this block flies in.
            if (st[ST_FLOWN] == 0 and _armed(fi) and _in_control_mode(kind, fi)
                    and fi[FI_LANDED] != LANDED_ON_GROUND):  # fmt: skip
                st[ST_FLOWN] = 1
                _enter_cover(t_us, EV_AIRBORNE_START, st, oi)
            else:
                _enter(t_us, FS_READY, EV_ALIGNED, st, oi)
        elif s == FS_STREAMS and pos_ok:
            _enter(t_us, FS_ALIGN, EV_STREAMS_OK, st, oi)
            st[ST_T_CMD] = t_us
        elif t_us - st[ST_T_CMD] >= ci[CI_RETRY_US]:  # ask again: streams, origin, home
            oi[OI_REQ_STREAMS] = 1
            st[ST_T_CMD] = t_us
        return _done(st, oi)

    # Commands from the ground station.
    start = fi[FI_START_N] != st[ST_START_SEEN]
    st[ST_START_SEEN] = fi[FI_START_N]
    land = fi[FI_LAND_N] != st[ST_LAND_SEEN]
    st[ST_LAND_SEEN] = fi[FI_LAND_N]

    if s == FS_READY or s == FS_LANDED or s == FS_TAKEN_OVER:
        auto = ci[CI_AUTO_START] != 0 and st[ST_AUTO_USED] == 0 and s == FS_READY
        if start or (auto and pos_ok):
            st[ST_AUTO_USED] = 1
            _start_flight(t_us, kind, fi, ff, cf, st, oi)
        elif s == FS_LANDED and _armed(fi):
            _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)  # armed again, not by us
        oi[OI_STATE] = st[ST_STATE]
        return st[ST_STATE]

    flying = s == FS_COVER or s == FS_HOLD or s == FS_POS_LOST
    # Someone else changed the mode or disarmed (pilot, ground station, autopilot failsafe).
    if flying and not (_armed(fi) and _in_control_mode(kind, fi)):
        _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)
        return _done(st, oi)
    if land and s != FS_LANDING:
        _begin_landing(t_us, fi[FI_LAND_RTL], EV_LAND_CMD, st, oi)
        return _done(st, oi)

    if s == FS_GUIDED:  # ArduPilot: GUIDED first (takeoff needs it)
        _ack(CMD_DO_SET_MODE, fi, st)  # refused: sent again after CI_RETRY_US, CI_TRIES in all
        if _in_control_mode(kind, fi):
            if _armed(fi) and fi[FI_LANDED] != LANDED_ON_GROUND and _alt(ff) > _HALF * cf[CF_ALT_M]:
                _enter_cover(t_us, EV_COVER, st, oi)
            else:
                _enter(t_us, FS_ARM, EV_MODE_OK, st, oi)
        elif _cmd_due(t_us, ci, st):
            if st[ST_TRIES] >= ci[CI_TRIES]:
                _enter(t_us, FS_READY, EV_REFUSED, st, oi)
            else:
                _cmd(t_us, CMD_DO_SET_MODE, F32(MODE_FLAG_CUSTOM), F32(APM_GUIDED), _Z, _Z, st, oi, of)
    elif s == FS_ARM:
        _ack(CMD_ARM_DISARM, fi, st)  # refused: sent again after CI_RETRY_US, CI_TRIES in all
        if kind == AP_ARDUPILOT and not _in_control_mode(kind, fi):
            _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)
        elif _armed(fi) or st[ST_ACKED] == 1:  # an accepted arm is armed (the heartbeat is 1 Hz)
            _enter(t_us, FS_TAKEOFF, EV_ARMED, st, oi)
        elif _cmd_due(t_us, ci, st):
            if st[ST_TRIES] >= ci[CI_TRIES]:
                _enter(t_us, FS_READY, EV_REFUSED, st, oi)
            else:
                _cmd(t_us, CMD_ARM_DISARM, _ONE, _Z, _Z, _Z, st, oi, of)
    elif s == FS_TAKEOFF:
        _ack(CMD_NAV_TAKEOFF, fi, st)  # refused: sent again after CI_RETRY_US, CI_TRIES in all
        if not _armed(fi) and fi[FI_HB_T] > st[ST_T_ENTER]:  # disarmed, by a heartbeat newer than the arm
            _enter(t_us, FS_READY, EV_DISARMED, st, oi)
        elif _alt(ff) >= _ALT_DONE * cf[CF_ALT_M] and pos_ok:
            if kind == AP_PX4:
                _enter(t_us, FS_PRE_OFFBOARD, EV_AIRBORNE, st, oi)
            elif _in_control_mode(kind, fi):
                _enter_cover(t_us, EV_AIRBORNE, st, oi)
            else:
                _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)
        elif t_us - st[ST_T_ENTER] >= ci[CI_TAKEOFF_US]:
            _begin_landing(t_us, 0, EV_REFUSED, st, oi)
        elif _cmd_due(t_us, ci, st):
            if st[ST_TRIES] >= ci[CI_TRIES]:
                _begin_landing(t_us, 0, EV_REFUSED, st, oi)
            else:
                # PX4 reads param7 as AMSL; ArduPilot (GUIDED) as metres above home.
                p7 = ff[FF_HOME_AMSL] + cf[CF_ALT_M] if kind == AP_PX4 else cf[CF_ALT_M]
                _cmd(t_us, CMD_NAV_TAKEOFF, _Z, _Z, _Z, p7, st, oi, of)
                of[OF_P1 + 3] = _NAN  # yaw: keep the current heading
                of[OF_P1 + 4] = _NAN if kind == AP_PX4 else _Z  # PX4: lat/lon NaN = here
                of[OF_P1 + 5] = _NAN if kind == AP_PX4 else _Z
    elif s == FS_PRE_OFFBOARD:  # PX4: setpoints must stream before OFFBOARD is accepted
        oi[OI_SP] = SP_VEL
        of[OF_VN] = _Z
        of[OF_VE] = _Z
        of[OF_VD] = _alt_hold_vd(ff, cf)
        if _ack(CMD_DO_SET_MODE, fi, st) < 0:
            st[ST_ACKED] = 0
            if st[ST_TRIES] >= ci[CI_TRIES]:
                oi[OI_SP] = SP_NONE
                _begin_landing(t_us, 0, EV_REFUSED, st, oi)
        if st[ST_STATE] == FS_PRE_OFFBOARD:
            if not _armed(fi):
                oi[OI_SP] = SP_NONE
                _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)
            elif _in_control_mode(kind, fi):
                _enter_cover(t_us, EV_COVER, st, oi)
            elif t_us - st[ST_T_ENTER] >= ci[CI_PREOFF_US] and (
                _cmd_due(t_us, ci, st) or (st[ST_ACKED] == 1 and t_us - st[ST_T_CMD] >= ci[CI_RETRY_US])
            ):
                if st[ST_TRIES] >= ci[CI_TRIES]:
                    oi[OI_SP] = SP_NONE
                    _begin_landing(t_us, 0, EV_REFUSED, st, oi)
                else:
                    st[ST_ACKED] = 0
                    _cmd(t_us, CMD_DO_SET_MODE, F32(MODE_FLAG_CUSTOM), F32(PX4_MAIN_OFFBOARD), _Z, _Z,
                         st, oi, of)  # fmt: skip
    elif flying:
        mission_over = ci[CI_COVER_US] > 0 and t_us - st[ST_MISSION_T0] >= ci[CI_COVER_US]
        gcs_lost = fi[FI_GCS_T] != NEVER and t_us - fi[FI_GCS_T] > ci[CI_GCS_LOSS_US] and ci[CI_GCS_ACT] != 0
        nbr_lost = ci[CI_NBR_ACT] != 0 and fi[FI_NBR] == 0
        if mission_over:
            _begin_landing(t_us, ci[CI_END_ACT], EV_END, st, oi)
        elif gcs_lost and ci[CI_GCS_ACT] == 2:
            _begin_landing(t_us, ci[CI_END_ACT], EV_GCS_LOST, st, oi)
        elif s == FS_POS_LOST:
            if pos_ok:
                _enter_cover(t_us, EV_POS_BACK, st, oi)
            elif t_us - st[ST_T_ENTER] >= ci[CI_POSLOSS_US]:
                _begin_landing(t_us, 0, EV_POS_TIMEOUT, st, oi)
            else:
                _sp_hold(sf, oi, of)
        elif not pos_ok:
            if s == FS_COVER:  # HOLD already holds a point; COVER holds where it was last seen
                _hold_here(ff, cf, sf)
            _enter(t_us, FS_POS_LOST, EV_POS_LOST, st, oi)
            _sp_hold(sf, oi, of)
        elif s == FS_HOLD:
            if not (gcs_lost or nbr_lost):
                _enter_cover(t_us, EV_RESUME, st, oi)
            else:
                _sp_hold(sf, oi, of)
        elif gcs_lost or nbr_lost:
            _hold_here(ff, cf, sf)
            _enter(t_us, FS_HOLD, EV_GCS_LOST if gcs_lost else EV_NBR_LOST, st, oi)
            _sp_hold(sf, oi, of)
        if st[ST_STATE] == FS_COVER:
            ramp = _ONE
            if cf[CF_RAMP_S] > _Z:
                ramp = F32(t_us - st[ST_COVER_T0]) * _US_S / cf[CF_RAMP_S]
                if ramp > _ONE:
                    ramp = _ONE
            oi[OI_SP] = SP_VEL
            of[OF_VN] = u[1] * ramp  # plane y = north
            of[OF_VE] = u[0] * ramp  # plane x = east
            of[OF_VD] = _alt_hold_vd(ff, cf)

    if oi[OI_EVENT] != EV_NONE and st[ST_STATE] == FS_LANDING:
        return _done(st, oi)  # one transition per step: the landing is commanded from the next
    s = st[ST_STATE]
    if s == FS_LANDING:
        rtl = st[ST_LAND_RTL]
        cmd = CMD_NAV_RTL if rtl != 0 else CMD_NAV_LAND
        if _ack(cmd, fi, st) < 0:
            st[ST_T_CMD] = t_us - ci[CI_RETRY_US]  # a landing is asked for until it happens
        if not _armed(fi) and (fi[FI_LANDED] == LANDED_ON_GROUND or fi[FI_LANDED] == 0):
            _enter(t_us, FS_LANDED, EV_LANDED, st, oi)
        elif st[ST_ACKED] == 1 or _in_landing_mode(kind, fi):
            st[ST_ACKED] = 1
            if not _in_landing_mode(kind, fi) and t_us - st[ST_T_CMD] >= ci[CI_RETRY_US] * 3:
                _enter(t_us, FS_TAKEN_OVER, EV_TAKEN_OVER, st, oi)  # left the landing: not ours
        elif _cmd_due(t_us, ci, st):
            _cmd(t_us, cmd, _Z, _Z, _Z, _Z, st, oi, of)  # a command, not a mission item: "here"
    return _done(st, oi)
