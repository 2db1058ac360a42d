"""One robot's onboard program: scheduler, neighbour table, comms and parameters.

The node is the thin, scheduled module around the pure blocks (geometry, laws):
it owns every buffer (sized once, at init), runs a task table off an integer
tick counter, moves MAVLink bytes in and out at the edge, and copies values
between the parameter table and the control configuration on a set event.

Two interfaces, kept apart so the same node can run in lockstep, as its own
process, or on a companion computer:

* vehicle side: :meth:`set_position` (own position estimate), :meth:`set_detections`
  (intruder detections), :attr:`setpoint` (velocity command, m/s, plane frame);
* radio side: :meth:`radio_in` (MAVLink bytes received) and the ``radio_out``
  callable given at construction (MAVLink bytes to transmit).

With a ``signing`` configuration the node signs everything it sends and accepts
only frames that pass :class:`protocol.signing.Verifier`, on the radio and, when it
has one, on the vehicle link (there with link id ``COMPANION_LINK_ID``). The compiled comms
task has no SHA-256, so then datagrams go through a Python :class:`FrameReader`
with the verifier, and positions and centroids reach the table through the same
validating helpers the compiled task mirrors.

The coverage plane is x east, y north (metres). MAVLink's LOCAL_POSITION_NED
carries it as x = north = plane y, y = east = plane x.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple
from importlib import metadata

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, Encoder, FrameReader, endpoint, wire_index
from protocol.frames import plane_to_geodetic
from protocol.scan import SHIFT as _SHIFT
from protocol.signing import COMPANION_LINK_ID, SigningConfig

from . import control as C
from . import flight as FL
from .comms import (
    RX_BAD,
    RX_COUNTS,
    RX_DROPPED,
    RX_OK,
    RX_REJECTED,
    RX_SKIPPED,
    RX_UNKNOWN,
    crc_extra_table,
    rx_datagram,
    want_table,
)
from .companion import OWN_COMP, POS_LIMIT_M, TARGETED_IDS, VEHICLE_IDS, Companion
from .geometry import cell_capacity
from .neighbours import (
    FD_BOOT,
    FD_EXTRAP_S,
    FD_K,
    FD_MAX_S,
    FD_MEM_S,
    FD_MIN_S,
    NBR_INVALID,
    nbr_heard_position,
    nbr_slot,
)
from .params import (
    ENC_AUTO,
    ENC_CAST,
    INT,
    PARAMS,
    ParamError,
    ParamTable,
    decode_value,
    encode_value,
    param_index,
)
from .rafc import rafc_beta
from .state import LAW_STATE_FIELDS, OUT_FIELDS, POS_TIMEOUT_US, new_records, out_view, robot_dtype

F32 = np.float32
_POS_LIMIT_M = POS_LIMIT_M  # inputs farther than this from the origin are rejected as out of domain
_POS_LIMIT_F32 = F32(POS_LIMIT_M)
_POS_TIMEOUT_US = POS_TIMEOUT_US  # own estimate older than this: no valid position

_NUSED = OUT_FIELDS.index("nused")
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
_PSET = mavlink.MAVLINK_MSG_ID_PARAM_SET
_PREAD = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
_PLIST = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
_CMDL = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_CMDI = mavlink.MAVLINK_MSG_ID_COMMAND_INT
_DET = mavlink.MAVLINK_MSG_ID_COVERAGE_DETECTION
DET_SLOTS = 16  # entries of COVERAGE_DETECTION (float[16] x, y); the unpacked tuple is flat
_DET_X = slice(1, 1 + DET_SLOTS)
_DET_Y = slice(1 + DET_SLOTS, 1 + 2 * DET_SLOTS)
_DET_N = 1 + 2 * DET_SLOTS
assert mavlink.MAVLink_coverage_detection_message.array_lengths == [0, DET_SLOTS, DET_SLOTS, 0]
# SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz only (ignore position,
# acceleration, yaw, yaw rate), as PX4 offboard and ArduPilot guided accept it.
SETPOINT_VELOCITY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # fmt: skip

_PSET_SYS = wire_index(mavlink.MAVLink_param_set_message, "target_system")
_PSET_ID = wire_index(mavlink.MAVLink_param_set_message, "param_id")
_PSET_VAL = wire_index(mavlink.MAVLink_param_set_message, "param_value")
_PSET_COMP = wire_index(mavlink.MAVLink_param_set_message, "target_component")
_PSET_TYPE = wire_index(mavlink.MAVLink_param_set_message, "param_type")
_PREAD_COMP = wire_index(mavlink.MAVLink_param_request_read_message, "target_component")
_PLIST_COMP = wire_index(mavlink.MAVLink_param_request_list_message, "target_component")
# COMMAND_LONG and COMMAND_INT: positions of (target_system, target_component, command,
# confirmation, param1..param7) in the wire tuple. COMMAND_INT's x, y (params 5, 6) are int32
# and it has no confirmation field (-1).
_CMD_FIELDS = {
    mid: tuple(wire_index(cls, n) if n in cls.ordered_fieldnames else -1 for n in names)
    for mid, cls, names in (
        (_CMDL, mavlink.MAVLink_command_long_message,
         ("target_system", "target_component", "command", "confirmation", *(f"param{k}" for k in range(1, 8)))),
        (_CMDI, mavlink.MAVLink_command_int_message,
         ("target_system", "target_component", "command", "confirmation", "param1", "param2", "param3",
          "param4", "x", "y", "z")),
    )
}  # fmt: skip
_RDS = mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM
_RDS_SYS, _RDS_COMP, _RDS_ID, _RDS_RATE, _RDS_START = (
    wire_index(mavlink.MAVLink_request_data_stream_message, n)
    for n in ("target_system", "target_component", "req_stream_id", "req_message_rate", "start_stop")
)
_INDEX = {p.name: i for i, p in enumerate(PARAMS)}
_PREAD_SYS = wire_index(mavlink.MAVLink_param_request_read_message, "target_system")
_PREAD_ID = wire_index(mavlink.MAVLink_param_request_read_message, "param_id")
_PREAD_IDX = wire_index(mavlink.MAVLink_param_request_read_message, "param_index")
_PLIST_SYS = wire_index(mavlink.MAVLink_param_request_list_message, "target_system")
_LPN_X = wire_index(mavlink.MAVLink_local_position_ned_message, "x")  # north
_LPN_Y = wire_index(mavlink.MAVLink_local_position_ned_message, "y")  # east
_COV_CX = wire_index(mavlink.MAVLink_coverage_state_message, "centroid_x")
_COV_CY = wire_index(mavlink.MAVLink_coverage_state_message, "centroid_y")
_COV_FLAGS = wire_index(mavlink.MAVLink_coverage_state_message, "flags")
_LPN_VX = wire_index(mavlink.MAVLink_local_position_ned_message, "vx")  # north
_LPN_VY = wire_index(mavlink.MAVLink_local_position_ned_message, "vy")  # east

_PARAM_IDS = (_PSET, _PREAD, _PLIST, _CMDL, _CMDI, _RDS)  # handled in Python: PARAM, commands, streams
_CRC_EXTRA = crc_extra_table()
_UDP_MAX = 65_507  # the largest UDP payload: the longest datagram with O(1) CRC per candidate
_WANT_POSITIONS = want_table(False, _PARAM_IDS)
_WANT_CENTROIDS = want_table(True, _PARAM_IDS)
# A companion also routes: every targeted message, and heartbeats (a ground station's goes on
# to the autopilot), come back to Python.
_PYTHON_IDS_C = tuple(sorted({*_PARAM_IDS, *TARGETED_IDS, mavlink.MAVLINK_MSG_ID_HEARTBEAT}))
_WANT_POSITIONS_C = want_table(False, _PYTHON_IDS_C)
_WANT_CENTROIDS_C = want_table(True, _PYTHON_IDS_C)

_PARAM_TYPE = {INT: mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}
# AUTOPILOT_VERSION.capabilities: MAVLink 2, COMMAND_INT, and the integer parameter encoding
# in use (exactly one of the two bits, firmware.params.encode_value).
CAPABILITIES = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
CAP_BYTEWISE = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
CAP_CAST = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def _sw_version() -> int:
    """flight_sw_version, PX4 layout: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE."""
    try:
        parts = [int(x) for x in metadata.version("swarmcov").split(".")[:3]]
    except (metadata.PackageNotFoundError, ValueError):
        parts = [0, 0, 0]
    major, minor, patch = (parts + [0, 0, 0])[:3]
    return (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | mavlink.FIRMWARE_VERSION_TYPE_DEV


SW_VERSION = _sw_version()


def _whole(v: float) -> bool:
    """A command parameter that is a whole number (``int(NaN)`` and ``int(inf)`` raise)."""
    return math.isfinite(v) and v == int(v)


def _wire_int(v: float, limit: int) -> int:
    """A telemetry value rounded for an integer field: clamped to +-``limit``, 0 for NaN
    (``round(NaN)`` raises, and telemetry must never stop the task table)."""
    if v != v:
        return 0
    return max(-limit, min(limit, round(v))) if -1e18 < v < 1e18 else (limit if v > 0 else -limit)


@dataclass(frozen=True)
class Mission:
    """What a robot is told before it starts: the domain Q and the density of eq. (47).

    ``domain``: convex polygon, counter-clockwise, (K, 2), plane frame, metres.
    ``origin``: geodetic origin (lat deg, lon deg, alt m) of the plane, for
    GLOBAL_POSITION_INT.
    """

    domain: np.ndarray
    amp: float = 0.64
    sigma: float = 0.5
    base: float = 1.0
    origin: tuple[float, float, float] = (47.397742, 8.545594, 488.0)


@dataclass
class _Task:
    name: str
    div: int  # runs every ``div`` base ticks; 0: not scheduled (a stream turned off)
    phase: int  # ... on ticks with ``tick % div == phase``
    run: Callable[[int], None]


@dataclass(frozen=True)
class _StreamDef:
    """One telemetry message the robot streams on its own (the telemetry service,
    https://mavlink.io/en/services/telemetry.html): its rate parameter gives the default
    rate; ``swarm``: neighbours read it, so a ground station may make it faster, never
    slower than the parameter; ``fixed``: not changeable at run time (HEARTBEAT)."""

    msgid: int
    task: str
    param: str
    data_stream: int  # its REQUEST_DATA_STREAM group (MAV_DATA_STREAM), ArduPilot style
    swarm: bool = False
    fixed: bool = False


STREAMS: tuple[_StreamDef, ...] = (
    _StreamDef(_LPN, "position", "COM_POS_HZ", mavlink.MAV_DATA_STREAM_POSITION, swarm=True),
    _StreamDef(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "global_position", "COM_GPOS_HZ",
               mavlink.MAV_DATA_STREAM_POSITION),
    _StreamDef(_COV, "coverage", "COM_COV_HZ", mavlink.MAV_DATA_STREAM_EXTRA3, swarm=True),  # SCAT reads C_j
    _StreamDef(mavlink.MAVLINK_MSG_ID_HEARTBEAT, "heartbeat", "COM_HB_HZ", -1, fixed=True),
    _StreamDef(mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING, "timing", "COM_HB_HZ", mavlink.MAV_DATA_STREAM_EXTRA3),
)  # fmt: skip
_STREAM_OF = {d.msgid: d for d in STREAMS}


class Command(NamedTuple):
    """One COMMAND_LONG or COMMAND_INT as a handler sees it (https://mavlink.io/en/services/command.html).

    ``params`` are param1..param7; from COMMAND_INT, params 5 and 6 are its int32 x, y.
    ``broadcast``: sent to target_system 0. ``src_*``: the sender, to whom the ack goes.
    """

    command: int
    params: tuple
    src_sys: int
    src_comp: int
    t_us: int
    msgid: int  # MAVLINK_MSG_ID_COMMAND_LONG or _COMMAND_INT
    confirmation: int
    broadcast: bool


class Ack(NamedTuple):
    """What a command handler answers: the COMMAND_ACK result and ``result_param2`` (a
    command-specific reason, 0 if none), and ``then``: what to send after the ack (e.g. the
    requested message), or None."""

    result: int
    param2: int = 0
    then: Callable[[], None] | None = None


class FirmwareNode:
    """One robot. Construct once, then call :meth:`tick` at the base rate."""

    def __init__(
        self,
        sysid: int,
        mission: Mission,
        radio_out: Callable[[bytes], None],
        params: dict[str, float] | None = None,
        boot_us: int = 0,
        signing: SigningConfig | None = None,
        vehicle_out: Callable[[bytes], None] | None = None,
    ) -> None:
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be in 1..254, got {sysid}")
        self.sysid = sysid
        self.params = ParamTable(params)
        self.boot_us = boot_us
        p = self.params
        self.base_hz = p.get("CTL_RATE_HZ")
        if 1_000_000 % self.base_hz:
            raise ParamError(f"CTL_RATE_HZ: {self.base_hz} Hz is not a whole number of microseconds")
        self.period_us = 1_000_000 // self.base_hz

        dom = np.ascontiguousarray(mission.domain, dtype=F32)
        if dom.ndim != 2 or dom.shape[1] != 2 or dom.shape[0] < 3:
            raise ValueError("mission domain must be a (K >= 3, 2) polygon")
        self.mission = mission
        self.domain = dom
        self.n_dom = dom.shape[0]
        cap = p.get("NBR_CAPACITY")
        self.capacity = cap
        self.max_det = p.get("DET_MAX")

        # Every buffer, the control configuration, the controller state and its outputs: one
        # record (firmware/state.py), here the only row of its own array; a batched simulator
        # may move it into a shared one (adopt_record).
        vcap = cell_capacity(self.n_dom, cap)
        records = new_records(robot_dtype(cap, vcap, self.max_det, self.n_dom, RX_COUNTS))
        rec = records[0]
        rec["nbr_id"][:] = -1  # neighbour table: fixed capacity, O(1) sysid -> slot
        rec["nbr_t"][:] = -(2**62)
        rec["slot"][:] = -1
        rec["z_t_us"] = -(2**62)
        rec["trk_t"][:] = -(2**62)  # tracker: never detected
        rec["guard_flag_until"] = -1
        rec["domain"][:] = dom
        rec["sysid"], rec["n_dom"], rec["capacity"], rec["base_hz"] = sysid, self.n_dom, cap, self.base_hz
        self._bind(records, 0)
        self.rejected_inputs = 0
        self._params_seen = -1
        # Identity. Next to an autopilot (a vehicle link and COV_VEHICLE = 1) the node is its
        # companion: component 191 of the autopilot's system, with a flight manager. Driving an
        # ideal vehicle directly it is the vehicle itself, component 1, as before.
        self.comp: Companion | None = None
        if vehicle_out is not None and p.get("COV_VEHICLE") == 1:
            self.comp = Companion(self, _POS_TIMEOUT_US)
        self.compid = OWN_COMP if self.comp is not None else mavlink.MAV_COMP_ID_AUTOPILOT1
        self._own_comp = (0, self.compid)  # target_component values this node answers to
        self._refresh()

        # Comms.
        self._radio_out = radio_out
        self.mav = endpoint(sysid, self.compid, radio_out)
        # Field order of these three is the wire order (checked by the encoder test).
        self._tx_lpn = Encoder(self.mav, mavlink.MAVLink_local_position_ned_message)
        self._tx_gpi = Encoder(self.mav, mavlink.MAVLink_global_position_int_message)
        self.cmav = endpoint(sysid, COVERAGE_COMPID, radio_out)  # the dialect's messages: own sequence
        self._tx_cov = Encoder(self.cmav, mavlink.MAVLink_coverage_state_message)
        # The PARAM (and, for a companion, routed) frames the comms task hands back.
        self.reader = FrameReader(wanted=_PARAM_IDS if self.comp is None else _PYTHON_IDS_C, datagram=True)
        # Vehicle link (companion computer <-> autopilot): positions and detections in,
        # velocity setpoints out, from the onboard-computer component of this system.
        self.vehicle_out = vehicle_out
        self._vwanted = (_LPN, _DET) if self.comp is None else VEHICLE_IDS
        self.vreader = FrameReader(wanted=self._vwanted, datagram=True)  # UDP: each datagram alone
        self._det_in = np.zeros((DET_SLOTS, 2), dtype=F32)
        self.vmav = self._tx_spt = None
        if vehicle_out is not None:
            self.vmav = endpoint(sysid, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, vehicle_out)
            self._tx_spt = Encoder(self.vmav, mavlink.MAVLink_set_position_target_local_ned_message)
        self.slips = 0  # set by a real-time loop: ticks started more than one period late
        self.overruns = 0  # ... and ticks whose tasks took longer than their budget
        self.signing = signing
        self.signer = self.csigner = self.verifier = None
        if signing is not None:
            self.signer = signing.attach(self.mav)
            self.csigner = signing.attach(self.cmav)  # same link id, its own (sysid, compid) stream
            self.verifier = signing.verifier()
            self.reader = FrameReader(wanted=self._signed_ids(), skip_unwanted=True, verifier=self.verifier,
                                      datagram=True)
        self.vsigner = self.vverifier = None
        if signing is not None and vehicle_out is not None:  # the vehicle link is signed too, own link id
            self.vsigner = signing.for_link(COMPANION_LINK_ID).attach(self.vmav)
            self.vverifier = signing.verifier()
            self.vreader = FrameReader(wanted=self._vwanted, verifier=self.vverifier, datagram=True)
        self._pending = np.zeros((8, 2), dtype=np.int64)
        self._pay = np.zeros(256, dtype=np.uint8)
        self._pre = np.zeros(_UDP_MAX + 1, dtype=np.uint16)  # prefix CRCs of one datagram
        self._u32 = np.zeros(1, dtype=np.uint32)
        self._f32 = self._u32.view(F32)
        self._param_next = len(PARAMS)  # index of the next PARAM_VALUE of a list request
        # What this system's autopilot heartbeat says (MAV_AUTOPILOT); the vehicle side sets it
        # from the autopilot it talks to. Ground stations choose their integer-parameter decoding
        # from it, so the node encodes by it too (param_cast).
        self.autopilot_type = mavlink.MAV_AUTOPILOT_GENERIC
        self._param_enc = p.get("COM_PARAM_ENC")

        self.ticks = 0
        self._tasks = self._build_tasks()
        self._commands = self._command_table()
        self._reschedule()
        self.set_detections(boot_us, np.zeros((0, 2)))  # loads the tracker kernel now, too
        comp, self.comp = self.comp, None
        self._task_control(boot_us)  # loads the compiled kernels now, not in the first real step
        self.comp = comp
        if comp is not None:
            comp.warm()
        self.radio_in(boot_us, b"")  # ... and the comms task, not at the first datagram
        self.out[:] = 0.0
        self._reset_law()
        self.flags = 0

    # ---------------------------------------------------------------- record
    def _bind(self, records: np.ndarray, i: int) -> None:
        """Make row ``i`` of ``records`` this robot's state record: the node's arrays are views
        of its fields (the receive task, tools and tests read and write the record through them)."""
        r = records[i]
        self.records, self.index, self.rec = records, i, r
        self.ctl = r["ctl"]  # configuration, outputs, law state (firmware/state.CTL), by name
        for name in ("z", "nbr_id", "nbr_f", "nbr_t", "nbr_count", "fd", "rx_counts", "use", "domain", "intr",
                     "intr_v", "trk_x", "trk_v", "trk_t", "trk_dt", "cell", "edge_src", "scratch",
                     "scratch_lab"):  # fmt: skip
            setattr(self, name, r[name])
        self._slot = r["slot"]
        self._det_raw = r["det_raw"]
        self.setpoint = self.ctl["u"]  # view: velocity command, m/s
        self.out = out_view(records, i)  # the step's outputs, float32, in state.OUT_FIELDS order
        # One-element views of the scalars Python reads and writes on its own paths.
        self._flags, self._mode, self._n_intr, self._z_t, self._guards, self._guard_until, self._timeout = (
            records[f][i : i + 1] for f in ("cov_flags", "mode", "n_intr", "z_t_us", "guard_resets",
                                            "guard_flag_until", "timeout_us"))  # fmt: skip

    def adopt_record(self, records: np.ndarray, i: int) -> None:
        """Move this robot's state into row ``i`` of ``records`` (same dtype: :attr:`rec`'s),
        e.g. one array of every robot's record for a batched step; the node then works on it."""
        records[i] = self.rec
        self._bind(records, i)

    @property
    def flags(self) -> int:
        """COVERAGE_STATE flags of the last control step."""
        return int(self._flags[0])

    @flags.setter
    def flags(self, v: int) -> None:
        self._flags[0] = v

    @property
    def mode(self) -> int:
        """The law in use (CTL_MODE: control.MODE_*)."""
        return int(self._mode[0])

    @property
    def n_intr(self) -> int:
        """Intruder detections accepted at the last :meth:`set_detections`."""
        return int(self._n_intr[0])

    @property
    def guard_resets(self) -> int:
        """Filters and laws restarted by a divergence guard (FLAG_GUARD_RESET)."""
        return int(self._guards[0])

    @property
    def timeout_us(self) -> int:
        """NBR_TIMEOUT_MS in µs: the hard bound on a neighbour's silence."""
        return int(self._timeout[0])

    def _reset_law(self) -> None:
        """The law's persistent state back to its initial values (RAFC: theta = 0)."""
        for f in LAW_STATE_FIELDS:
            self.ctl[f] = 0.0

    # ---------------------------------------------------------------- setup
    def _rate_div(self, name: str) -> int:
        hz = self.params.get(name)
        if self.base_hz % hz:
            raise ParamError(f"{name}: {hz} Hz does not divide the base rate CTL_RATE_HZ={self.base_hz}")
        return self.base_hz // hz

    def _build_tasks(self) -> list[_Task]:
        """The task table. Slower tasks are phased by sysid so robots do not all talk at once;
        the telemetry tasks (:data:`STREAMS`) start at their parameters' rates and may be
        changed at run time (:meth:`set_stream_div`)."""
        tasks = [_Task("control", 1, 0, self._task_control)]
        if self.vehicle_out is not None:
            tasks.append(_Task("setpoint", 1, 0, self._task_setpoint))  # right after the step it carries
        run = {"position": self._task_position, "global_position": self._task_global_position,
               "coverage": self._task_coverage, "timing": self._task_timing, "heartbeat": self._task_heartbeat}
        self._stream_task: dict[int, _Task] = {}
        self._stream_default: dict[int, int] = {}  # msgid -> div at the parameter's rate
        for d in STREAMS:
            div = self._rate_div(d.param)
            t = _Task(d.task, div, self.sysid % div, run[d.task])
            tasks.append(t)
            self._stream_task[d.msgid] = t
            self._stream_default[d.msgid] = div
        tasks.append(_Task("params", 1, 0, self._task_params))
        return tasks

    def _reschedule(self) -> None:
        """Precompute which tasks run on each tick of the schedule's period, lcm(div) ticks
        (every div divides the base rate, so at most CTL_RATE_HZ lists). Runs at init and on a
        rate change, never in a tick."""
        live = [t for t in self._tasks if t.div > 0]
        period = math.lcm(*(t.div for t in live))
        self._schedule = [[t for t in live if k % t.div == t.phase] for k in range(period)]

    # ------------------------------------------------------- stream rates
    def stream_interval_us(self, msgid: int) -> int:
        """The interval of one of the robot's streams, as MESSAGE_INTERVAL reports it:
        > 0 µs, -1 turned off, 0 not a stream of this robot."""
        t = self._stream_task.get(msgid)
        if t is None:
            return 0
        return t.div * self.period_us if t.div > 0 else -1

    def stream_div_for(self, msgid: int, interval_us: int) -> tuple[int, str | None]:
        """The task divider for ``interval_us`` (SET_MESSAGE_INTERVAL's param2: 0 default,
        -1 off), or (-1, why not). The base-rate rule: the rate must divide CTL_RATE_HZ, i.e.
        the interval is a whole number of base periods that divides the base rate; a swarm
        message may not become slower than its parameter's rate."""
        d = _STREAM_OF.get(msgid)
        name = mavlink.mavlink_map[msgid].msgname if msgid in mavlink.mavlink_map else f"message {msgid}"
        if d is None:
            return -1, f"{name} is not streamed by this robot"
        if d.fixed:
            return -1, f"{name} rate is fixed ({d.param})"
        default = self._stream_default[msgid]
        if interval_us == 0:
            return default, None
        if interval_us == -1:
            div = 0
        elif interval_us < -1:
            return -1, f"{name}: interval {interval_us} us is not valid"
        elif interval_us % self.period_us or self.base_hz % (interval_us // self.period_us):
            return -1, (f"{name}: {interval_us} us is not a base period times a divisor of "
                        f"CTL_RATE_HZ={self.base_hz}")  # fmt: skip
        else:
            div = interval_us // self.period_us
        if d.swarm and (div == 0 or div > default):
            hz = self.base_hz // default
            return -1, f"{name}: min {hz} Hz, neighbours read it"  # fits STATUSTEXT
        return div, None

    def set_stream_div(self, msgid: int, div: int) -> None:
        """Run the stream of ``msgid`` every ``div`` base ticks (0: off), phased by sysid."""
        t = self._stream_task[msgid]
        t.div = div
        t.phase = self.sysid % div if div > 0 else 0
        self._reschedule()

    def _refresh(self) -> None:
        """Copy parameters into the control configuration (on a set event, never in the step)."""
        p, m, c = self.params, self.mission, self.ctl
        # RAFC gains (eqs. (21), (33)–(36)); beta is the root of (36), solved here, not in the step.
        k, rho, r, alpha = p.get("RAFC_K"), p.get("RAFC_RHO"), p.get("RAFC_R"), p.get("RAFC_ALPHA")
        for name, v in (
            ("amp", m.amp), ("sigma", m.sigma), ("floor", m.base), ("vmax", p.get("CTL_VMAX")),
            ("lloyd_k", p.get("CTL_LLOYD_K")), ("dt", 1.0 / self.base_hz), ("scat_k", p.get("SCAT_K")),
            ("trk_a", p.get("TRK_ALPHA")), ("trk_b", p.get("TRK_BETA")), ("rafc_k", k),
            ("gamma1", p.get("RAFC_GAMMA1")), ("gamma2", p.get("RAFC_GAMMA2")), ("rho", rho), ("r", r),
            ("alpha", alpha), ("beta", rafc_beta(k, rho, r, alpha)),  # eq. (36)
            ("leak", p.get("RAFC_LEAK")), ("gcap", p.get("RAFC_GCAP")), ("eps", p.get("RAFC_EPS")),
            ("d_f", p.get("RAFC_D_F")), ("d_g", p.get("RAFC_D_G")),
        ):  # fmt: skip
            c[name] = v
        mode = p.get("CTL_MODE")
        if self._params_seen >= 0 and mode != self.mode:
            self._reset_law()  # a new law starts from its initial state (RAFC: theta = 0)
        self._mode[0] = mode
        if self.comp is None:
            self._want = _WANT_CENTROIDS if self.mode == C.MODE_SCAT else _WANT_POSITIONS  # SCAT needs C_j
        else:
            self._want = _WANT_CENTROIDS_C if self.mode == C.MODE_SCAT else _WANT_POSITIONS_C
            self.comp.refresh(p)
        if getattr(self, "verifier", None) is not None:
            self.reader.set_wanted(self._signed_ids())
        self._timeout[0] = p.get("NBR_TIMEOUT_MS") * 1000
        fd = self.fd
        fd[FD_K] = p.get("NBR_FD_K")
        fd[FD_MIN_S] = p.get("NBR_FD_MIN_MS") * 1e-3
        fd[FD_MAX_S] = p.get("NBR_TIMEOUT_MS") * 1e-3
        fd[FD_MEM_S] = p.get("NBR_FD_MEM_S")
        fd[FD_EXTRAP_S] = p.get("NBR_EXTRAP_MS") * 1e-3
        fd[FD_BOOT] = p.get("NBR_FD_BOOT")
        self._params_seen = p.version

    # --------------------------------------------------------- vehicle side
    def set_position(self, t_us: int, x: float, y: float) -> bool:
        """Own position estimate (plane frame, m). Non-finite or absurd values are rejected and counted."""
        if not (-_POS_LIMIT_M < x < _POS_LIMIT_M and -_POS_LIMIT_M < y < _POS_LIMIT_M):  # False for NaN
            self.rejected_inputs += 1
            return False
        self.z[0] = x
        self.z[1] = y
        self._z_t[0] = t_us
        return True

    def set_detections(self, t_us: int, xy: np.ndarray) -> int:
        """Intruder detections (plane frame, m), one row per intruder; returns rows kept.

        The row is the intruder's track id: each row feeds its own velocity
        estimator, whose estimates land in :attr:`intr_v` aligned with :attr:`intr`.
        Rows that are non-finite or absurd are rejected and counted (their
        estimator is not updated); rows beyond DET_MAX are ignored (and counted).
        """
        m = min(len(xy), self.max_det)
        if isinstance(xy, np.ndarray) and xy.dtype == F32 and xy.flags.c_contiguous and xy.shape[1:] == (2,):
            raw = xy  # already the kernel's type: no copy
        else:
            raw = self._det_raw
            raw[:m] = xy[:m]  # in-place cast to float32 at the edge; NaN stays NaN
        n, bad = C.detections_task(self.records, self.index, t_us, raw, m, self.ticks, _POS_LIMIT_F32)
        self.rejected_inputs += bad + len(xy) - m
        return n

    def vehicle_in(self, t_us: int, data: bytes) -> None:
        """Bytes from the vehicle link, from this robot's own system id only. An ideal vehicle:
        LOCAL_POSITION_NED in the mission plane (own position) and COVERAGE_DETECTION
        (intruders). A companion: everything its autopilot says (firmware/companion.py)."""
        frames = self.vreader.feed(data, None if self.vverifier is None else self.signing.timestamp(t_us))
        if self.comp is not None:
            self.comp.vehicle_in(t_us, frames, data)
            return
        for fr in frames:
            f = fr.fields
            if f is None or fr.sysid != self.sysid:
                continue
            if fr.msgid == _LPN:
                self.set_position(t_us, f[_LPN_Y], f[_LPN_X])  # NED -> plane
            else:
                self._detections_in(t_us, f)

    def _detections_in(self, t_us: int, f: tuple) -> None:
        """A COVERAGE_DETECTION's entries into the tracker."""
        n = min(f[_DET_N], DET_SLOTS)
        det = self._det_in
        det[:n, 0] = f[_DET_X][:n]
        det[:n, 1] = f[_DET_Y][:n]
        self.set_detections(t_us, det[:n])

    def radio_raw(self, frame: bytes) -> None:
        """Forward a frame to the radio unchanged (routing)."""
        self._radio_out(frame)

    def vehicle_raw(self, frame: bytes) -> None:
        """Forward a frame to the vehicle link unchanged (routing)."""
        self.vehicle_out(frame)

    # ----------------------------------------------------------- radio side
    def radio_in(self, t_us: int, data: bytes) -> None:
        """One datagram from the radio. The compiled comms task copies neighbour
        positions and centroids into the table; PARAM frames come back to Python."""
        if self.verifier is not None:
            self._radio_in_signed(t_us, data)
            return
        n_pend = rx_datagram(
            data, self.sysid, t_us, _CRC_EXTRA, self._want, self._slot, self.nbr_id, self.nbr_f,
            self.nbr_t, self.nbr_count, self.rx_counts, self._pending, self._pay, self._u32, self._f32,
            self.z, self.fd, self.compid, self._pre, _SHIFT,
        )  # fmt: skip
        for k in range(n_pend):
            start, length = self._pending[k]
            for fr in self.reader.feed(data[start : start + length]):
                if fr.fields is not None and (self.comp is None or self.comp.route_from_radio(t_us, fr)):
                    self._param_message(fr.msgid, fr.fields, fr.sysid, fr.compid, t_us)

    def _signed_ids(self) -> tuple[int, ...]:
        """What the signed receive path verifies and uses (the compiled path's want table)."""
        ids = _PARAM_IDS if self.comp is None else _PYTHON_IDS_C
        return (_LPN, _COV, *ids)  # COVERAGE_STATE: centroids (SCAT) and validity flags

    def _radio_in_signed(self, t_us: int, data: bytes) -> None:
        """radio_in with signing: every frame verified in Python before it is used."""
        self.signer.at(t_us)  # PARAM answers sent from here carry this time
        self.csigner.at(t_us)
        rd = self.reader
        own = self.sysid
        for fr in rd.feed(data, self.signing.timestamp(t_us)):
            f = fr.fields
            if f is None:
                continue
            mid = fr.msgid
            if mid == _LPN:
                if fr.sysid != own and fr.compid == self.compid:  # a robot's, in the mission plane
                    self._heard_position(t_us, fr.sysid, f[_LPN_Y], f[_LPN_X], f[_LPN_VY], f[_LPN_VX])  # NED -> plane
            elif mid == _COV:
                if fr.sysid != own and fr.compid == COVERAGE_COMPID:  # a robot's coverage component
                    self._heard_centroid(t_us, fr.sysid, f[_COV_CX], f[_COV_CY], f[_COV_FLAGS])
            elif self.comp is None or self.comp.route_from_radio(t_us, fr):
                self._param_message(mid, f, fr.sysid, fr.compid, t_us)
        rx = self.rx_counts
        rx[RX_OK] = rd.frames_ok
        rx[RX_BAD] = rd.frames_bad + rd.rejected  # bad CRC or header, unsigned, badly signed, replayed
        rx[RX_UNKNOWN] = rd.unknown
        rx[RX_SKIPPED] = rd.skipped

    @property
    def n_nbr(self) -> int:
        return int(self.nbr_count[0])

    # The table updates the comms task makes (the same compiled kernels), for the signed
    # receive path and for tools and tests that inject neighbours directly.
    def _heard_position(self, t_us: int, sysid: int, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        if not (-_POS_LIMIT_M < x < _POS_LIMIT_M and -_POS_LIMIT_M < y < _POS_LIMIT_M) or sysid in (0, 255):
            self.rx_counts[RX_REJECTED] += 1
            return
        if not (-1e3 < vx < 1e3 and -1e3 < vy < 1e3):
            vx = vy = 0.0
        s = nbr_slot(sysid, F32(x), F32(y), self.z[0], self.z[1], self._slot, self.nbr_id, self.nbr_f, self.nbr_t,
                     self.nbr_count, self.rx_counts)  # fmt: skip
        if s < 0:
            self.rx_counts[RX_DROPPED] += 1
            return
        nbr_heard_position(s, t_us, F32(x), F32(y), F32(vx), F32(vy), self.nbr_f, self.nbr_t, self.fd)

    def _heard_centroid(self, t_us: int, sysid: int, x: float, y: float, flags: int = 0) -> None:
        if sysid in (0, 255):
            return
        s = int(self._slot[sysid])
        if s < 0:
            return  # a table entry starts from a position, never from a centroid alone
        if flags & C.FLAG_NO_POSITION:
            self.nbr_t[s, C.NBRT_STATE] = NBR_INVALID
            return
        if not (-_POS_LIMIT_M < x < _POS_LIMIT_M and -_POS_LIMIT_M < y < _POS_LIMIT_M):
            return  # NaN centroid: the neighbour has no valid cell; keep the last one
        self.nbr_f[s, C.NBR_CX] = x
        self.nbr_f[s, C.NBR_CY] = y
        self.nbr_t[s, C.NBRT_CEN] = t_us

    # --------------------------------------------------------------- params
    def _param_message(self, mid: int, f: tuple, src_sys: int = 0, src_comp: int = 0, t_us: int = 0) -> None:
        """The PARAM protocol (https://mavlink.io/en/services/parameter.html), commands and
        REQUEST_DATA_STREAM; ``src_*`` is the sender, for answers."""
        if mid == _PLIST and f[_PLIST_SYS] in (0, self.sysid) and f[_PLIST_COMP] in self._own_comp:
            self._param_next = 0  # (re)start the paced list at index 0
        elif mid == _PREAD and f[_PREAD_SYS] in (0, self.sysid) and f[_PREAD_COMP] in self._own_comp:
            idx = f[_PREAD_IDX]
            name = f[_PREAD_ID].split(b"\0", 1)[0].decode("ascii", "replace")
            if idx < 0:  # -1: by name; otherwise the name is ignored
                try:
                    idx = param_index(name)
                except ParamError:
                    self._param_error(src_sys, src_comp, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                    return
            if 0 <= idx < len(PARAMS):
                self._send_param(idx)
            else:
                self._param_error(src_sys, src_comp, "", idx, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        elif mid == _PSET and f[_PSET_SYS] == self.sysid and f[_PSET_COMP] in self._own_comp:
            name = f[_PSET_ID].split(b"\0", 1)[0].decode("ascii", "replace")
            value = decode_value(f[_PSET_TYPE], f[_PSET_VAL], self.param_cast)
            if value is None:  # a 64-bit type does not fit the float field: refuse, answer the value
                self._status(mavlink.MAV_SEVERITY_WARNING, f"{name}: param_type {f[_PSET_TYPE]} not supported")
                if name in _INDEX:
                    self._send_param(_INDEX[name])
                return
            # REAL32 for an integer is how MAVProxy and pymavlink set every parameter of a
            # non-PX4 system (mavutil.param_set_send's default type): its float is the value.
            real_for_int = f[_PSET_TYPE] == mavlink.MAV_PARAM_TYPE_REAL32 and name in _INDEX and (
                PARAMS[_INDEX[name]].kind == INT)
            if name in _INDEX and f[_PSET_TYPE] != _PARAM_TYPE[PARAMS[_INDEX[name]].kind] and not real_for_int:
                self._param_type_mismatch(name, f[_PSET_TYPE], (src_sys, src_comp))
                return
            self.set_param(name, value, (src_sys, src_comp))
        elif mid in _CMD_FIELDS:
            self._command(mid, f, src_sys, src_comp, t_us)
        elif mid == _RDS and self._for_me(f[_RDS_SYS], f[_RDS_COMP]):
            self._request_data_stream(f[_RDS_ID], f[_RDS_RATE], f[_RDS_START])

    def _param_type_mismatch(self, name: str, ptype: int, src: tuple[int, int]) -> None:
        """A PARAM_SET whose param_type is not the parameter's (as PARAM_VALUE announces it) is
        refused: its value would be read with the wrong encoding. PARAM_ERROR, then the value."""
        idx = _INDEX[name]
        want = _PARAM_TYPE[PARAMS[idx].kind]
        self._status(mavlink.MAV_SEVERITY_WARNING, f"{name}: param_type {ptype}, expected {want}")
        self._param_error(*src, name, -1, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        self._send_param(idx)

    def _param_error(self, src_sys: int, src_comp: int, name: str, idx: int, error: int) -> None:
        """PARAM_ERROR to the requester: why a read or set failed (a set also gets PARAM_VALUE)."""
        self.mav.param_error_send(src_sys, src_comp, name.encode("ascii", "replace")[:16], idx, error)

    # ------------------------------------------------------------- commands
    def _for_me(self, target_sys: int, target_comp: int) -> bool:
        """MAVLink routing (https://mavlink.io/en/guide/routing.html): process a message sent
        to every system (target_system 0), or to this system and every or this component. A
        companion shares its system with the autopilot, so it also needs the component to be
        0 or its own: a command for component 1 is the autopilot's, routed on to it."""
        if self.comp is not None:  # a companion shares its system: component 1 is the autopilot's
            return target_sys in (0, self.sysid) and target_comp in self._own_comp
        return target_sys == 0 or (target_sys == self.sysid and target_comp in self._own_comp)

    def _command_table(self) -> dict[int, Callable[[Command], Ack]]:
        """MAV_CMD -> handler. A handler validates its parameters and returns the :class:`Ack`;
        add a command by adding its handler here. Commands not in the table are acked
        MAV_RESULT_UNSUPPORTED, so a client stops retrying."""
        return {
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            **({} if self.comp is None else {  # the flight manager's: start, land, RTL
                mavlink.MAV_CMD_MISSION_START: self._cmd_flight,
                mavlink.MAV_CMD_NAV_LAND: self._cmd_flight,
                mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_flight,
            }),
        }

    def _cmd_flight(self, c: Command) -> Ack:
        """MAV_CMD_MISSION_START (start covering), MAV_CMD_NAV_LAND and _RETURN_TO_LAUNCH (end it),
        for the flight manager of a companion; it acts on its next control step."""
        return Ack(self.comp.command(c.command, c.params[0]))

    def _command(self, mid: int, f: tuple, src_sys: int, src_comp: int, t_us: int = 0) -> None:
        """COMMAND_LONG / COMMAND_INT (the command protocol): every command addressed to this
        node, or broadcast, gets exactly one COMMAND_ACK to its sender, then what the handler
        sends after it."""
        i_sys, i_comp, i_cmd, i_conf, *i_par = _CMD_FIELDS[mid]
        if not self._for_me(f[i_sys], f[i_comp]):
            return
        cmd = Command(f[i_cmd], tuple(f[i] for i in i_par), src_sys, src_comp, t_us, mid,
                      f[i_conf] if i_conf >= 0 else 0, f[i_sys] == 0)  # fmt: skip
        handler = self._commands.get(cmd.command)
        ack = handler(cmd) if handler is not None else Ack(mavlink.MAV_RESULT_UNSUPPORTED)
        self.mav.command_ack_send(cmd.command, ack.result, 0, ack.param2, src_sys, src_comp)
        if ack.then is not None:
            ack.then()

    def _refuse(self, why: str, result: int = mavlink.MAV_RESULT_DENIED, param: int = 0) -> Ack:
        """A refusal with its reason in a STATUSTEXT (the ack has no text); ``param``: which
        command parameter was refused, in result_param2."""
        self._status(mavlink.MAV_SEVERITY_WARNING, why)
        return Ack(result, param)

    def _requestable(self, msgid: int, p2: float, t_us: int) -> Callable[[], None] | None:
        """What MAV_CMD_REQUEST_MESSAGE can send once: AUTOPILOT_VERSION, MESSAGE_INTERVAL
        (of message ``p2``) and every message the robot streams; None otherwise."""
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._send_autopilot_version
        if msgid == mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return (lambda: self._send_interval(int(p2))) if _whole(p2) and 0 <= p2 < 1 << 24 else None
        t = self._stream_task.get(msgid)
        if t is not None:
            return lambda: t.run(t_us)
        return None

    def _cmd_request_message(self, c: Command) -> Ack:
        """MAV_CMD_REQUEST_MESSAGE: ack, then the message once; an unknown one is DENIED."""
        msgid = c.params[0]
        then = self._requestable(int(msgid), c.params[1], c.t_us) if _whole(msgid) else None
        if then is None:
            return Ack(mavlink.MAV_RESULT_DENIED)  # no such message here
        return Ack(mavlink.MAV_RESULT_ACCEPTED, then=then)

    def _cmd_request_capabilities(self, c: Command) -> Ack:
        """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (param1 1): AUTOPILOT_VERSION after the ack."""
        if c.params[0] != 1:
            return Ack(mavlink.MAV_RESULT_DENIED)
        return Ack(mavlink.MAV_RESULT_ACCEPTED, then=self._send_autopilot_version)

    def _cmd_set_message_interval(self, c: Command) -> Ack:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval µs (0 default,
        -1 off), param7 response target (0 or 1: this link; 2, broadcast, is this link too:
        the radio is one broadcast channel). Refusals say why in a STATUSTEXT; result_param2
        names the refused parameter (1 message id, 2 interval, 7 response target)."""
        p1, p2, p7 = c.params[0], c.params[1], c.params[6]
        if not (_whole(p1) and 0 <= p1 < 1 << 24):
            return self._refuse(f"SET_MESSAGE_INTERVAL: message id {p1:g} not valid", param=1)
        if not _whole(p2):
            return self._refuse(f"SET_MESSAGE_INTERVAL: interval {p2:g} us is not whole", param=2)
        if p7 not in (0, 1, 2):
            return self._refuse(f"SET_MESSAGE_INTERVAL: response target {p7:g} not supported", param=7)
        div, why = self.stream_div_for(int(p1), int(p2))
        if why is not None:
            return self._refuse(why, param=1 if int(p1) not in _STREAM_OF else 2)
        self.set_stream_div(int(p1), div)
        return Ack(mavlink.MAV_RESULT_ACCEPTED)

    def _cmd_get_message_interval(self, c: Command) -> Ack:
        """MAV_CMD_GET_MESSAGE_INTERVAL: ack, then MESSAGE_INTERVAL (0 µs: not streamed here)."""
        p1 = c.params[0]
        if not (_whole(p1) and 0 <= p1 < 1 << 16):
            return self._refuse(f"GET_MESSAGE_INTERVAL: message id {p1:g} not valid", param=1)
        return Ack(mavlink.MAV_RESULT_ACCEPTED, then=lambda: self._send_interval(int(p1)))

    def _send_interval(self, msgid: int) -> None:
        self.mav.message_interval_send(msgid & 0xFFFF, self.stream_interval_us(msgid))

    def _request_data_stream(self, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM (deprecated; what MAVProxy sends, ArduPilot's rules): the
        streams of group ``stream_id`` (MAV_DATA_STREAM_ALL: every group) at ``rate_hz``;
        start_stop 0 or rate 0 turns them off. It has no ack: each refused message gets a
        STATUSTEXT saying why and keeps its rate."""
        defs = [d for d in STREAMS if not d.fixed and stream_id in (mavlink.MAV_DATA_STREAM_ALL, d.data_stream)]
        if not defs:
            self._status(mavlink.MAV_SEVERITY_WARNING, f"REQUEST_DATA_STREAM: no stream {stream_id} here")
            return
        on = start != 0 and rate_hz > 0
        if on and (rate_hz > self.base_hz or self.base_hz % rate_hz):
            self._status(mavlink.MAV_SEVERITY_WARNING,
                         f"stream rate {rate_hz} Hz does not divide CTL_RATE_HZ={self.base_hz}")  # fmt: skip
            return
        interval = self.period_us * (self.base_hz // rate_hz) if on else -1
        changed = False
        for d in defs:
            div, why = self.stream_div_for(d.msgid, interval)
            if why is not None:
                self._status(mavlink.MAV_SEVERITY_WARNING, why)
                continue
            t = self._stream_task[d.msgid]
            t.div, t.phase, changed = div, (self.sysid % div if div > 0 else 0), True
        if changed:
            self._reschedule()

    @property
    def param_cast(self) -> bool:
        """Whether integer parameters go C-cast (else bytewise). COM_PARAM_ENC 0 (auto) follows
        the autopilot's heartbeat by the rule the ground stations share where they agree:
        ArduPilot C-cast, PX4 and any other bytewise (MAVLink's default; MAVSDK's and
        QGroundControl's reading of a non-ArduPilot system; MAVProxy reads bytewise for PX4
        only, see docs/ground-stations.md)."""
        if self._param_enc != ENC_AUTO:
            return self._param_enc == ENC_CAST
        return self.autopilot_type == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def capabilities(self) -> int:
        """AUTOPILOT_VERSION.capabilities, with the integer parameter encoding in use."""
        return CAPABILITIES | (CAP_CAST if self.param_cast else CAP_BYTEWISE)

    def _send_autopilot_version(self) -> None:
        z8 = [0] * 8
        self.mav.autopilot_version_send(self.capabilities, SW_VERSION, 0, 0, 0, z8, z8, z8, 0, 0, self.sysid)

    def set_param(self, name: str, value: float, src: tuple[int, int] | None = None) -> bool:
        """Validate and apply a parameter; always answer with the current value.

        Refused sets (unknown name, out of range, Remark 1, boot-only) leave the value as
        it was and explain why in a STATUSTEXT; with ``src`` (the requester's sysid and
        compid) a PARAM_ERROR goes to it first, for clients that know that message.
        """
        try:
            idx = param_index(name)
        except ParamError as e:
            self._status(mavlink.MAV_SEVERITY_WARNING, str(e))
            if src is not None:
                self._param_error(*src, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return False
        error = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        try:
            if PARAMS[idx].reboot:
                error = mavlink.MAV_PARAM_ERROR_READ_ONLY
                raise ParamError(f"{name}: read at boot only")
            self.params.set(name, value)
        except ParamError as e:
            self._status(mavlink.MAV_SEVERITY_WARNING, str(e))
            if src is not None:
                self._param_error(*src, name, -1, error)
            self._send_param(idx)
            return False
        self._refresh()
        self._send_param(idx)
        return True

    def _send_param(self, idx: int) -> None:
        p = PARAMS[idx]
        value = encode_value(p.kind, self.params.values[idx], self.param_cast)
        self.mav.param_value_send(p.name.encode("ascii"), value, _PARAM_TYPE[p.kind], len(PARAMS), idx)

    def _status(self, severity: int, text: str) -> None:
        self.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    # ---------------------------------------------------------------- tasks
    def tick(self, t_us: int) -> None:
        """Run the tasks due on this base tick. Call exactly once per base period."""
        k = self.ticks
        if self.signer is not None:
            self.signer.at(t_us)
            self.csigner.at(t_us)
            if self.vsigner is not None:
                self.vsigner.at(t_us)
        for task in self._schedule[k % len(self._schedule)]:
            task.run(t_us)
        self.ticks = k + 1

    def _pos_ok(self, t_us: int) -> bool:
        """A valid own position: one fix at least, none older than _POS_TIMEOUT_US."""
        return t_us - int(self._z_t[0]) <= _POS_TIMEOUT_US

    def _task_control(self, t_us: int) -> None:
        """Failure detector, control step, guard and table-full flags: one compiled call
        (control.control_task); then a companion's flight manager, which needs Python."""
        C.control_task(self.records, self.index, t_us, self.ticks)
        if self.comp is not None:  # the flight manager decides whether and how the law's velocity flies
            self.comp.step(t_us, self.setpoint, int(self.out[_NUSED]))

    def _task_setpoint(self, t_us: int) -> None:
        """Stream the velocity command to the autopilot (plane -> NED: vx = north, vy = east).
        A companion sends only what its flight manager allows, in the vehicle's NED."""
        if self.comp is not None:
            self.comp.setpoint(t_us, self._boot_ms(t_us))
            return
        ux, uy = self.setpoint.tolist()
        self._tx_spt.send(
            self._boot_ms(t_us), 0.0, 0.0, 0.0, uy, ux, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            SETPOINT_VELOCITY_MASK, self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_FRAME_LOCAL_NED,
        )  # fmt: skip

    def _boot_ms(self, t_us: int) -> int:
        return ((t_us - self.boot_us) // 1000) & 0xFFFFFFFF

    def _task_position(self, t_us: int) -> None:
        comp = self.comp
        if comp is not None:  # mission plane, with altitude and the autopilot's measured velocity
            if comp.fi[FL.FI_ALIGNED] and self._pos_ok(t_us):
                x, y = self.z.tolist()
                vn, ve, vd = comp.vel_ned
                self._tx_lpn.send(self._boot_ms(t_us), y, x, comp.z_down_m, vn, ve, vd)
            return
        if not self._pos_ok(t_us):
            return  # no position before the first fix or while the estimate is invalid
        x, y = self.z.tolist()
        vx, vy = self.setpoint.tolist()
        self._tx_lpn.send(self._boot_ms(t_us), y, x, 0.0, vy, vx, 0.0)  # plane -> NED

    def _task_global_position(self, t_us: int) -> None:
        comp = self.comp
        if comp is not None:
            if comp.fi[FL.FI_ALIGNED] and self._pos_ok(t_us):
                x, y = self.z.tolist()
                lat, lon, _ = plane_to_geodetic(x, y, self.mission.origin)
                alt = self.mission.origin[2] - comp.z_down_m
                vn, ve, vd = comp.vel_ned
                self._tx_gpi.send(
                    self._boot_ms(t_us), _wire_int(lat * 1e7, 2**31 - 1), _wire_int(lon * 1e7, 2**31 - 1),
                    _wire_int(alt * 1000, 2**31 - 1), _wire_int(comp.alt_m * 1000, 2**31 - 1),
                    _wire_int(vn * 100, 2**15 - 1), _wire_int(ve * 100, 2**15 - 1), _wire_int(vd * 100, 2**15 - 1),
                    65535,
                )  # fmt: skip
            return  # a companion reports its vehicle's altitude and measured velocity, once
        if not self._pos_ok(t_us):
            return
        x, y = self.z.tolist()
        vx, vy = self.setpoint.tolist()
        lat, lon, alt = plane_to_geodetic(x, y, self.mission.origin)
        self._tx_gpi.send(
            self._boot_ms(t_us), _wire_int(lat * 1e7, 2**31 - 1), _wire_int(lon * 1e7, 2**31 - 1),
            _wire_int(alt * 1000, 2**31 - 1), 0, _wire_int(vy * 100, 2**15 - 1), _wire_int(vx * 100, 2**15 - 1),
            0, 65535,
        )  # fmt: skip

    def _task_coverage(self, t_us: int) -> None:
        m, _, _, cx, cy, e, ux, uy, ncell, nused, theta_f, theta_g = self.out.tolist()  # state.OUT_FIELDS
        x, y = self.z.tolist()
        rejected = (self.rejected_inputs + int(self.rx_counts[RX_REJECTED])) & 0xFFFF
        self._tx_cov.send(
            self._boot_ms(t_us), x, y, cx, cy, m, e, ux, uy, theta_f, theta_g,
            rejected, self.mode, int(nused), int(ncell), self.flags,
            0 if self.comp is None else self.comp.state,  # flight state; 0 is trimmed off the wire
        )  # fmt: skip

    def _task_heartbeat(self, t_us: int) -> None:
        if self.comp is not None:
            self._companion_heartbeat()
        else:
            self._vehicle_heartbeat()

    def _companion_heartbeat(self) -> None:
        """What the companion is (an onboard controller, no autopilot of its own) and how it is
        doing; the autopilot's own HEARTBEAT reaches the radio forwarded, with its mode."""
        status = self.comp.system_status()
        for mav in (self.mav, self.vmav):
            mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, self.mode,
                               status)  # fmt: skip

    def _vehicle_heartbeat(self) -> None:
        """The ideal vehicle: the firmware is the vehicle (unchanged wire bytes)."""
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_GROUND_ROVER,
            mavlink.MAV_AUTOPILOT_GENERIC,
            mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            self.mode,
            mavlink.MAV_STATE_ACTIVE,
        )
        if self.vmav is not None:  # the vehicle link's far end sees its companion alive
            self.vmav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)  # fmt: skip

    def _task_timing(self, t_us: int) -> None:
        """COVERAGE_TIMING: scheduler health and receive counters."""
        rx = self.rx_counts
        self.cmav.coverage_timing_send(
            self._boot_ms(t_us), self.ticks & 0xFFFFFFFF, self.slips & 0xFFFF, self.overruns & 0xFFFF,
            int(rx[RX_BAD]) & 0xFFFF, int(rx[RX_OK]) & 0xFFFF,
        )

    def _task_params(self, t_us: int) -> None:
        """Pace a PARAM_REQUEST_LIST answer: one PARAM_VALUE per base tick."""
        if self._param_next < len(PARAMS):
            self._send_param(self._param_next)
            self._param_next += 1
        elif self._params_seen != self.params.version:
            self._refresh()
