"""One robot's onboard program: the scheduled module around the pure blocks.

The node owns every buffer (sized once, at init), runs a task table off an integer tick
counter, moves MAVLink bytes in and out at the edge, and copies values between the
parameter table and the control configuration on a set event. Its jobs live in modules of
their own, which the node composes:

* :mod:`firmware.scheduler`: the task table and the stream rates (:attr:`FirmwareNode.scheduler`);
* :mod:`firmware.nbrservice`: the neighbour table and the updates the receive paths make
  (:attr:`FirmwareNode.nbr`);
* :mod:`firmware.service`: PARAM protocol, commands, stream requests (:attr:`FirmwareNode.service`);
* :mod:`firmware.telemetry`: the stream tasks (:attr:`FirmwareNode.telemetry`);
* this module: set-up, the control task, the vehicle side and the radio receive paths.

Two interfaces, kept apart so the same node can run in lockstep, as its own
process, or on a companion computer:

* vehicle side: :meth:`set_position` (own position estimate), :meth:`set_detections`
  (intruder detections), :attr:`setpoint` (velocity command, m/s, plane frame);
* radio side: :meth:`radio_in` (MAVLink bytes received) and the ``radio_out``
  callable given at construction (MAVLink bytes to transmit).

Tools and tests drive the node through public methods only: :meth:`control_now` (the
control task), :meth:`hear_position` / :meth:`hear_centroid` (inject a neighbour),
:meth:`slot_of`, :meth:`run_task` (one task of the table, out of schedule) and
:meth:`wrap_task` (a hook around a task of the table, e.g. to inject a fault).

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

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, Encoder, FrameReader, endpoint, wire_index
from protocol.scan import SHIFT as _SHIFT
from protocol.signing import COMPANION_LINK_ID, SigningConfig

from . import control as C
from . import init_numba
from .comms import (
    PENDING_MAX,
    RX_BAD,
    RX_COUNTS,
    RX_OK,
    RX_SKIPPED,
    RX_UNKNOWN,
    UDP_MAX,
    crc_extra_table,
    rx_datagram,
    want_table,
)
from .companion import OWN_COMP, POS_LIMIT_M, TARGETED_IDS, VEHICLE_IDS, Companion
from .geometry import cell_capacity
from .nbrservice import NeighbourTable
from .params import ParamError, ParamTable, param_feeds
from .rafc import rafc_beta
from .scheduler import STREAMS, Scheduler, Task
from .service import SERVICE_IDS, Service
from .state import (
    HOT_STREAMS,
    LAW_STATE_FIELDS,
    SCHEDULED,
    OUT_FIELDS,
    POS_TIMEOUT_US,
    new_records,
    out_view,
    robot_dtype,
)
from .telemetry import TX_COVERAGE, TX_OWN, TX_VEHICLE, Telemetry

if TYPE_CHECKING:
    from .batch import TickClock

F32 = np.float32
_POS_LIMIT_M = POS_LIMIT_M  # inputs farther than this from the origin are rejected as out of domain
_POS_LIMIT_F32 = F32(POS_LIMIT_M)
_POS_TIMEOUT_US = POS_TIMEOUT_US  # own estimate older than this: no valid position

_NUSED = OUT_FIELDS.index("nused")

_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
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

_LPN_X = wire_index(mavlink.MAVLink_local_position_ned_message, "x")  # north
_LPN_Y = wire_index(mavlink.MAVLink_local_position_ned_message, "y")  # east
_LPN_VX = wire_index(mavlink.MAVLink_local_position_ned_message, "vx")  # north
_LPN_VY = wire_index(mavlink.MAVLink_local_position_ned_message, "vy")  # east
_COV_CX = wire_index(mavlink.MAVLink_coverage_state_message, "centroid_x")
_COV_CY = wire_index(mavlink.MAVLink_coverage_state_message, "centroid_y")
_COV_FLAGS = wire_index(mavlink.MAVLink_coverage_state_message, "flags")

# The tasks a batched robot runs in Python (FirmwareNode.tick_after_control); firmware.batch
# knows when each has work: the timing stream by its schedule, the params task by param_list.
_PYTHON_TASKS = frozenset(("timing", "params"))

CRC_EXTRA = crc_extra_table()  # the receive task's tables, shared by every node (and a batch)
# A companion also routes: every targeted message, and heartbeats (a ground station's goes on
# to the autopilot), come back to Python.
_PYTHON_IDS_C = tuple(sorted({*SERVICE_IDS, *TARGETED_IDS, mavlink.MAVLINK_MSG_ID_HEARTBEAT}))
# The receive task's want tables, one row each; a robot's record says which it uses (rx_want):
# its own position and centroid needs (SCAT needs C_j), and whether it is a companion.
RX_WANTS = np.stack(
    [want_table(cen, ids) for ids in (SERVICE_IDS, _PYTHON_IDS_C) for cen in (False, True)]
)
_WANT_CENTROIDS, _WANT_COMPANION = 1, 2  # rx_want = centroids + companion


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


class _BatchTicks:
    """:attr:`FirmwareNode.ticks` of a node that counts its base ticks by a batch's clock
    (:meth:`FirmwareNode.follow_clock`). A non-data descriptor: a node with its own counter
    (the instance attribute its :meth:`~FirmwareNode.tick` sets) shadows it at no cost."""

    def __get__(self, node: FirmwareNode | None, owner: type | None = None) -> object:
        if node is None:
            return self
        return node._clock.ticks


class FirmwareNode:
    """One robot. Construct once, then call :meth:`tick` at the base rate."""

    #: The base ticks run so far: the node's own counter, or its batch's (:meth:`follow_clock`).
    ticks = _BatchTicks()
    _clock: TickClock | None = None

    def __init__(
        self,
        sysid: int,
        mission: Mission,
        radio_out: Callable[[bytes], None],
        params: dict[str, float] | None = None,
        boot_us: int = 0,
        signing: SigningConfig | None = None,
        vehicle_out: Callable[[bytes], None] | None = None,
        warm: bool = True,
    ) -> None:
        """``warm``: load the compiled kernels now (:meth:`_warm`), not in the first step; a
        host that loads the kernels its loop calls itself (the lockstep simulator) passes False.
        The node's state is the same either way."""
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be in 1..254, got {sysid}")
        init_numba()  # before the first kernel load (_warm)
        self.sysid = sysid
        self.params = ParamTable(params)
        self.boot_us = boot_us
        self._setup_rate()
        self._setup_mission(mission)
        self._setup_buffers()
        self._setup_identity(vehicle_out)
        self.refresh()
        self._setup_comms(radio_out, vehicle_out, warm)
        self._setup_signing(signing)
        self._setup_tasks()
        if warm:
            self._warm(boot_us)

    # ---------------------------------------------------------------- setup
    def _setup_rate(self) -> None:
        """The base rate: one tick is a whole number of microseconds."""
        self.base_hz = self.params.get("CTL_RATE_HZ")
        if 1_000_000 % self.base_hz:
            raise ParamError(f"CTL_RATE_HZ: {self.base_hz} Hz is not a whole number of microseconds")
        self.period_us = 1_000_000 // self.base_hz

    def _setup_mission(self, mission: Mission) -> None:
        """The domain, as float32, and the sizes read at boot."""
        dom = np.ascontiguousarray(mission.domain, dtype=F32)
        if dom.ndim != 2 or dom.shape[1] != 2 or dom.shape[0] < 3:
            raise ValueError("mission domain must be a (K >= 3, 2) polygon")
        self.mission = mission
        self.domain = dom
        self.n_dom = dom.shape[0]
        self.capacity = self.params.get("NBR_CAPACITY")
        self.max_det = self.params.get("DET_MAX")

    def _setup_buffers(self) -> None:
        """Every buffer, the control configuration, the controller state and its outputs: one
        record (firmware/state.py), here the only row of its own array; a batched simulator
        may move it into a shared one (:meth:`adopt_record`). Then the Python edge's own."""
        cap = self.capacity
        vcap = cell_capacity(self.n_dom, cap)
        records = new_records(robot_dtype(cap, vcap, self.max_det, self.n_dom, RX_COUNTS))
        rec = records[0]
        rec["nbr_id"][:] = -1  # neighbour table: fixed capacity, O(1) sysid -> slot
        rec["nbr_t_pos"][:] = rec["nbr_t_cen"][:] = -(2**62)
        rec["slot"][:] = -1
        rec["z_t_us"] = -(2**62)
        rec["trk_t"][:] = -(2**62)  # tracker: never detected
        rec["guard_flag_until"] = -1
        rec["domain"][:] = self.domain
        rec["sysid"], rec["n_dom"], rec["capacity"], rec["base_hz"] = self.sysid, self.n_dom, cap, self.base_hz
        self._bind(records, 0)
        self._det_in = np.zeros((DET_SLOTS, 2), dtype=F32)  # a COVERAGE_DETECTION's entries
        self._params_seen = -1
        # The compiled comms task's scratch.
        self._pending = np.zeros((PENDING_MAX, 2), dtype=np.int64)
        self._pay = np.zeros(256, dtype=np.uint8)
        self._pre = np.zeros(UDP_MAX + 1, dtype=np.uint16)  # prefix CRCs of one datagram
        self._u32 = np.zeros(1, dtype=np.uint32)
        self._f32 = self._u32.view(F32)

    def _setup_identity(self, vehicle_out: Callable[[bytes], None] | None) -> None:
        """Next to an autopilot (a vehicle link and COV_VEHICLE = 1) the node is its companion:
        component 191 of the autopilot's system, with a flight manager. Driving an ideal
        vehicle directly it is the vehicle itself, component 1."""
        self.comp: Companion | None = None
        if vehicle_out is not None and self.params.get("COV_VEHICLE") == 1:
            self.comp = Companion(self, _POS_TIMEOUT_US)
        self.compid = OWN_COMP if self.comp is not None else mavlink.MAV_COMP_ID_AUTOPILOT1
        self.rec["compid"] = self.compid  # the receive task takes neighbours' positions from it
        self.verifier = None  # set with signing (_setup_signing)
        # What this system's autopilot heartbeat says (MAV_AUTOPILOT); the vehicle side sets it
        # from the autopilot it talks to. Ground stations choose their integer-parameter decoding
        # from it, so the node encodes by it too (param_cast).
        self.autopilot_type = mavlink.MAV_AUTOPILOT_GENERIC

    def _setup_comms(self, radio_out: Callable[[bytes], None], vehicle_out: Callable[[bytes], None] | None,
                     warm: bool = True) -> None:  # fmt: skip
        """Radio endpoints, the receive readers and the vehicle link (companion computer <->
        autopilot: positions and detections in, velocity setpoints out, from the
        onboard-computer component of this system)."""
        self._radio_out = radio_out
        # Sequence numbers of the three sending identities: the record's, shared with the
        # compiled telemetry.
        seqs = self.rec["tx_seq"]
        self.mav = endpoint(self.sysid, self.compid, radio_out, seqs, TX_OWN)
        self.cmav = endpoint(self.sysid, COVERAGE_COMPID, radio_out, seqs, TX_COVERAGE)  # own seq
        self.telemetry = Telemetry(self, seqs, warm)
        # The PARAM (and, for a companion, routed) frames the comms task hands back.
        self.reader = FrameReader(wanted=SERVICE_IDS if self.comp is None else _PYTHON_IDS_C, datagram=True)
        self.vehicle_out = vehicle_out
        self._vwanted = (_LPN, _DET) if self.comp is None else VEHICLE_IDS
        self.vreader = FrameReader(wanted=self._vwanted, datagram=True)  # UDP: each datagram alone
        self.vmav = self.tx_setpoint = None
        if vehicle_out is not None:
            self.vmav = endpoint(self.sysid, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, vehicle_out, seqs,
                                 TX_VEHICLE)  # fmt: skip
            self.tx_setpoint = Encoder(self.vmav, mavlink.MAVLink_set_position_target_local_ned_message)
        self.slips = 0  # set by a real-time loop: ticks started more than one period late
        self.overruns = 0  # ... and ticks whose tasks took longer than their budget

    def _setup_signing(self, signing: SigningConfig | None) -> None:
        """Sign what the node sends, verify what it receives (radio and vehicle link)."""
        self.signing = signing
        self.signer = self.csigner = self.vsigner = self.vverifier = None
        if signing is None:
            return
        self.signer = signing.attach(self.mav)
        self.csigner = signing.attach(self.cmav)  # same link id, its own (sysid, compid) stream
        self.verifier = signing.verifier()
        self.reader = FrameReader(wanted=self._signed_ids(), skip_unwanted=True, verifier=self.verifier,
                                  datagram=True)  # fmt: skip
        if self.vehicle_out is not None:  # the vehicle link is signed too, own link id
            self.vsigner = signing.for_link(COMPANION_LINK_ID).attach(self.vmav)
            self.vverifier = signing.verifier()
            self.vreader = FrameReader(wanted=self._vwanted, verifier=self.vverifier, datagram=True)

    def _setup_tasks(self) -> None:
        """The services and the task table. The telemetry tasks (:data:`STREAMS`) start at their
        parameters' rates, phased by sysid so robots do not all talk at once, and may be
        changed at run time (:meth:`set_stream_div`)."""
        self.ticks = 0
        self.service = Service(self)
        self.scheduler = sched = Scheduler(self.sysid, self.base_hz)
        self._control_task = sched.add("control", 1, self.control_now)
        if self.vehicle_out is not None:
            sched.add("setpoint", 1, self._task_setpoint)  # right after the step it carries
        run = self.telemetry.tasks()
        for d in STREAMS:
            sched.add_stream(d, sched.rate_div(self.params, d.param), run[d.task])
        sched.add("params", 1, self.service.pace)
        # A batched caller runs the control task and the hot streams compiled (firmware/batch.py),
        # scheduled by the record's copy of their rates.
        sched.set_compiled(("control", *HOT_STREAMS))
        sched.mirror(SCHEDULED, self.rec["tx_div"], self.rec["tx_phase"])
        self._schedule = sched.schedule  # the scheduler changes this list in place
        self._py_schedule = sched.py_schedule  # ... and this one

    def _warm(self, boot_us: int) -> None:
        """Load the compiled kernels now, not in the first real step, then start from rest."""
        self.set_detections(boot_us, np.zeros((0, 2)))  # the tracker kernel
        comp, self.comp = self.comp, None
        self.control_now(boot_us)  # the control kernels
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
        for name in ("z", "nbr_id", "nbr_xy", "nbr_cen", "nbr_t_pos", "nbr_t_cen", "nbr_state",
                     "nbr_count", "fd", "rx_counts", "use", "domain", "intr", "intr_v", "trk_x",
                     "trk_v", "trk_t", "trk_dt", "cell", "edge_src", "scratch",
                     "scratch_lab"):  # fmt: skip
            setattr(self, name, r[name])
        self.nbr = NeighbourTable(records, i)  # the table's updates, on the record's fields
        self._feeds = self._feed_plan()  # refresh's copy, onto this record
        self._slot = self.nbr.slot
        self._det_raw = r["det_raw"]
        self.setpoint = self.ctl["u"]  # view: velocity command, m/s
        self.out = out_view(records, i)  # the step's outputs, float32, in state.OUT_FIELDS order
        # One-element views of the scalars Python reads and writes on its own paths.
        self._flags, self._mode, self._n_intr, self._z_t, self._guards, self._timeout, self._rejected = (
            records[f][i : i + 1] for f in ("cov_flags", "mode", "n_intr", "z_t_us", "guard_resets",
                                            "timeout_us", "rejected_inputs"))  # fmt: skip

    def adopt_record(self, records: np.ndarray, i: int) -> None:
        """Move this robot's state into row ``i`` of ``records`` (same dtype: :attr:`rec`'s),
        e.g. one array of every robot's record for a batched step; the node then works on it."""
        records[i] = self.rec
        self._bind(records, i)
        seqs = self.rec["tx_seq"]  # the sequence numbers moved with the record
        for ep in (self.mav, self.cmav, self.vmav):
            if ep is not None:
                ep.move_seqs(seqs)
        self.telemetry.seqs = seqs
        self.scheduler.mirror(SCHEDULED, self.rec["tx_div"], self.rec["tx_phase"])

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
    def rejected_inputs(self) -> int:
        """Own positions and detections rejected at the edge (non-finite, absurd, beyond DET_MAX)."""
        return int(self._rejected[0])

    @rejected_inputs.setter
    def rejected_inputs(self, v: int) -> None:
        self._rejected[0] = v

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

    # ------------------------------------------------------- configuration
    def _feed_plan(self) -> tuple[tuple[object, object, int], ...]:
        """The copy :meth:`refresh` makes, built from the parameter table's ``feeds``
        (firmware/params.py): (target, key, parameter index) per fed field. ``ctl.<field>``
        is the record's control configuration by name, ``fd.<field>`` the failure detector's
        (state.FD). Built whenever the record is bound, never in a step."""
        at = {"ctl": self.ctl, "fd": self.fd}
        return tuple((at[g], f, i) for i, g, f in param_feeds())

    def refresh(self) -> None:
        """Copy parameters into the configuration (on a set event, never in the step): every
        parameter's ``feeds`` field by the plan built from the table, then what is derived."""
        p, m, c, fd = self.params, self.mission, self.ctl, self.fd
        values = p.values
        for target, key, i in self._feeds:
            target[key] = values[i]
        c["amp"], c["sigma"], c["floor"] = m.amp, m.sigma, m.base  # the mission's density (eq. (47))
        c["dt"] = 1.0 / self.base_hz
        # RAFC's beta is the root of eq. (36) for its gains, solved here, not in the step.
        k, rho, r, alpha = (p.get(n) for n in ("RAFC_K", "RAFC_RHO", "RAFC_R", "RAFC_ALPHA"))
        c["beta"] = rafc_beta(k, rho, r, alpha)  # eq. (36)
        # The failure detector works in seconds, the neighbour timeout in µs; the parameters in ms.
        fd["min_s"] = p.get("NBR_FD_MIN_MS") * 1e-3
        fd["max_s"] = p.get("NBR_TIMEOUT_MS") * 1e-3
        fd["extrap_s"] = p.get("NBR_EXTRAP_MS") * 1e-3
        self._timeout[0] = p.get("NBR_TIMEOUT_MS") * 1000
        mode = p.get("CTL_MODE")
        if self._params_seen >= 0 and mode != self.mode:
            self._reset_law()  # a new law starts from its initial state (RAFC: theta = 0)
        self._mode[0] = mode
        # the receive task's want table (RX_WANTS): SCAT needs C_j; a companion also routes
        want = _WANT_CENTROIDS if mode == C.MODE_SCAT else 0
        self.rec["rx_want"] = want + (_WANT_COMPANION if self.comp is not None else 0)
        if self.comp is not None:
            self.comp.refresh(p)
        if self.verifier is not None:
            self.reader.set_wanted(self._signed_ids())
        self._params_seen = p.version

    def refresh_if_changed(self) -> None:
        """:meth:`refresh` if the parameter table changed since the last one."""
        if self._params_seen != self.params.version:
            self.refresh()

    def set_param(self, name: str, value: float, src: tuple[int, int] | None = None) -> bool:
        """Validate and apply a parameter (:meth:`firmware.service.Service.set_param`)."""
        return self.service.set_param(name, value, src)

    @property
    def param_cast(self) -> bool:
        """Whether integer parameters go C-cast, else bytewise (:attr:`firmware.service.Service.param_cast`)."""
        return self.service.param_cast

    @property
    def capabilities(self) -> int:
        """AUTOPILOT_VERSION.capabilities, with the integer parameter encoding in use."""
        return self.service.capabilities

    def status(self, severity: int, text: str) -> None:
        """A STATUSTEXT on the radio (at most 50 characters, ASCII)."""
        self.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    # ------------------------------------------------------- stream rates
    def stream_interval_us(self, msgid: int) -> int:
        """The interval of one of the robot's streams (:meth:`Scheduler.stream_interval_us`)."""
        return self.scheduler.stream_interval_us(msgid)

    def stream_div_for(self, msgid: int, interval_us: int) -> tuple[int, str | None]:
        """The task divider for ``interval_us``, or (-1, why not) (:meth:`Scheduler.stream_div_for`)."""
        return self.scheduler.stream_div_for(msgid, interval_us)

    def set_stream_div(self, msgid: int, div: int) -> None:
        """Run the stream of ``msgid`` every ``div`` base ticks (0: off), phased by sysid."""
        self.scheduler.set_stream_divs({msgid: div})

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
                self.detections_in(t_us, f)

    def detections_in(self, t_us: int, f: tuple) -> None:
        """A COVERAGE_DETECTION's entries (its wire tuple ``f``) into the tracker."""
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
        n_pend = rx_datagram(self.records, self.index, data, t_us, CRC_EXTRA, RX_WANTS,
                             self._pending, self._pay, self._u32, self._f32, self._pre,
                             _SHIFT)  # fmt: skip
        if n_pend:
            self.radio_pending(t_us, data, self._pending, n_pend)

    @property
    def rx_batchable(self) -> bool:
        """Whether the compiled receive task and :meth:`radio_pending` are all :meth:`radio_in`
        does for this robot, so a batched receive (comms.BatchReceiver) may stand in for it:
        no signature check, no companion routing, and radio_in not replaced (a spy, a recorder)."""
        return (self.verifier is None and self.comp is None and "radio_in" not in self.__dict__
                and type(self).radio_in is FirmwareNode.radio_in)  # fmt: skip

    def radio_pending(self, t_us: int, data: bytes, pending: np.ndarray, n: int) -> None:
        """The frames the compiled receive task handed back from datagram ``data`` (rows of
        ``pending[:n]``: start, length), in order: the PARAM protocol and commands (a
        companion also routes them)."""
        for k in range(n):
            start, length = pending[k, 0], pending[k, 1]
            for fr in self.reader.feed(data[start : start + length]):
                if fr.fields is not None and (self.comp is None or self.comp.route_from_radio(t_us, fr)):
                    self.service.handle(fr.msgid, fr.fields, fr.sysid, fr.compid, t_us)

    def _signed_ids(self) -> tuple[int, ...]:
        """What the signed receive path verifies and uses (the compiled path's want table)."""
        ids = SERVICE_IDS if self.comp is None else _PYTHON_IDS_C
        return (_LPN, _COV, *ids)  # COVERAGE_STATE: centroids (SCAT) and validity flags

    def _radio_in_signed(self, t_us: int, data: bytes) -> None:
        """radio_in with signing: every frame verified in Python before it is used."""
        self.signer.at(t_us)  # PARAM answers sent from here carry this time
        self.csigner.at(t_us)
        rd = self.reader
        own = self.sysid
        nb = self.nbr
        for fr in rd.feed(data, self.signing.timestamp(t_us)):
            f = fr.fields
            if f is None:
                continue
            mid = fr.msgid
            if mid == _LPN:
                if fr.sysid != own and fr.compid == self.compid:  # a robot's, in the mission plane
                    nb.hear_position(t_us, fr.sysid, f[_LPN_Y], f[_LPN_X], f[_LPN_VY], f[_LPN_VX])  # NED -> plane
            elif mid == _COV:
                if fr.sysid != own and fr.compid == COVERAGE_COMPID:  # a robot's coverage component
                    nb.hear_centroid(t_us, fr.sysid, f[_COV_CX], f[_COV_CY], f[_COV_FLAGS])
            elif self.comp is None or self.comp.route_from_radio(t_us, fr):
                self.service.handle(mid, f, fr.sysid, fr.compid, t_us)
        rx = self.rx_counts
        rx[RX_OK] = rd.frames_ok
        rx[RX_BAD] = rd.frames_bad + rd.rejected  # bad CRC or header, unsigned, badly signed, replayed
        rx[RX_UNKNOWN] = rd.unknown
        rx[RX_SKIPPED] = rd.skipped

    # ---------------------------------------------------- neighbour table
    @property
    def n_nbr(self) -> int:
        """Neighbours in the table."""
        return int(self.nbr_count[0])

    def slot_of(self, sysid: int) -> int:
        """The neighbour-table slot of ``sysid``, -1 if it has none."""
        return self.nbr.slot_of(sysid)

    def hear_position(self, t_us: int, sysid: int, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Inject a neighbour's position (plane frame, m) and velocity (m/s) as if heard at
        ``t_us`` (:meth:`NeighbourTable.hear_position`: what a LOCAL_POSITION_NED does)."""
        self.nbr.hear_position(t_us, sysid, x, y, vx, vy)

    def hear_centroid(self, t_us: int, sysid: int, x: float, y: float, flags: int = 0) -> None:
        """Inject a neighbour's centroid (plane frame, m) and COVERAGE_STATE flags as if heard
        at ``t_us`` (:meth:`NeighbourTable.hear_centroid`)."""
        self.nbr.hear_centroid(t_us, sysid, x, y, flags)

    # ---------------------------------------------------------------- tasks
    def tick(self, t_us: int) -> None:
        """Run the tasks due on this base tick. Call exactly once per base period."""
        k = self.ticks
        if self.signer is not None:
            self.signer.at(t_us)
            self.csigner.at(t_us)
            if self.vsigner is not None:
                self.vsigner.at(t_us)
        sched = self._schedule
        for task in sched[k % len(sched)]:
            task.run(t_us)
        self.ticks = k + 1

    def tick_after_control(self, t_us: int) -> None:
        """:meth:`tick` without the tasks the caller ran already for this tick in compiled code
        (firmware.batch.tick_batch: this robot's position and detections, its control task and
        its hot streams, :data:`state.HOT_STREAMS`, and the timing stream unless a Python task
        is wrapped): the rest of the table (the params task; the timing stream when a Python
        task is wrapped), in table order."""
        k = self.ticks
        py = self._py_schedule
        every = self.rec["py_every"]  # else tick_batch wrote COVERAGE_TIMING (telemetry.tx_timing)
        for task in py[k % len(py)]:
            if every or task.name != "timing":
                task.run(t_us)
        if self._clock is None:  # a clock's owner advances it (follow_clock)
            self.ticks = k + 1

    def follow_clock(self, clock: TickClock) -> None:
        """Count this robot's base ticks by ``clock`` from now on: :attr:`ticks` reads
        ``clock.ticks``, which the clock's owner (a batched caller, sitl/sim/lockstep.py) sets
        once per base tick for all its robots, to the tick running during the tick (what
        :meth:`tick_after_control` and the timing stream read) and to the ticks run after it.
        Such a node is ticked by that caller only (:meth:`tick` would set a counter of its own)."""
        if clock.ticks != self.ticks:
            msg = f"robot {self.sysid} has run {self.ticks} ticks, the clock {clock.ticks}"
            raise ValueError(msg)
        del self.__dict__["ticks"]  # reads fall through to _BatchTicks
        self._clock = clock

    @property
    def batchable(self) -> bool:
        """Whether firmware.batch.tick_batch plus :meth:`tick_after_control` is all this robot's
        base tick needs: no signing, no vehicle link (an ideal vehicle moved by its setpoint),
        hence no companion, the compiled telemetry on, the control task and the hot streams'
        tasks as built (not wrapped), and its Python tasks the timing stream and the params task,
        as built or wrapped with :meth:`wrap_task` (then the batched tick visits it every tick),
        and no slips or overruns (a real-time loop's counters; the batched COVERAGE_TIMING
        sends 0)."""
        if self.signer is not None or self.vehicle_out is not None or self.comp is not None:
            return False
        if self.slips or self.overruns:
            return False
        tasks = self.telemetry.tasks()
        sched = self.scheduler
        python = {t.name for t in sched.tasks} - sched.compiled  # what the batched tick knows of
        own = {"timing": tasks["timing"], "params": self.service.pace}
        return (self.telemetry.compiled and self._control_task.run == self.control_now
                and all(sched.task(n).run == tasks[n] for n in HOT_STREAMS)
                and python <= _PYTHON_TASKS
                and (self.rec["py_every"] or all(sched.task(n).run == own[n] for n in python)))  # fmt: skip

    def run_task(self, name: str, t_us: int) -> None:
        """Run task ``name`` of the table once, now, out of schedule (tools and tests):
        ``control``, ``setpoint``, a stream's task (``position``, ``global_position``,
        ``coverage``, ``heartbeat``, ``timing``) or ``params``."""
        self.scheduler.task(name).run(t_us)

    def wrap_task(self, name: str, wrap: Callable[[Callable[[int], None]], Callable[[int], None]]) -> None:
        """Replace task ``name``'s body in the table with ``wrap(body)``, e.g. to inject a
        fault after the control step. The wrapped body runs from :meth:`tick` and
        :meth:`run_task`; :meth:`control_now` stays the unwrapped control task."""
        t: Task = self.scheduler.task(name)
        t.run = wrap(t.run)
        if name not in self.scheduler.compiled:  # a batched tick visits this robot every tick
            self.rec["py_every"] = 1

    def pos_ok(self, t_us: int) -> bool:
        """A valid own position: one fix at least, none older than _POS_TIMEOUT_US."""
        return t_us - int(self._z_t[0]) <= _POS_TIMEOUT_US

    def boot_ms(self, t_us: int) -> int:
        """``time_boot_ms`` at ``t_us`` (wraps at 2**32)."""
        return ((t_us - self.boot_us) // 1000) & 0xFFFFFFFF

    def control_now(self, t_us: int) -> None:
        """The control task: failure detector, control step, guard and table-full flags in one
        compiled call (control.control_task); then a companion's flight manager, which needs
        Python. The task table runs it every base tick."""
        C.control_task(self.records, self.index, t_us, self.ticks)
        if self.comp is not None:  # the flight manager decides whether and how the law's velocity flies
            self.comp.step(t_us, self.setpoint, int(self.out[_NUSED]))

    def _task_setpoint(self, t_us: int) -> None:
        """Stream the velocity command to the autopilot (plane -> NED: vx = north, vy = east).
        A companion sends only what its flight manager allows, in the vehicle's NED."""
        if self.comp is not None:
            self.comp.setpoint(t_us, self.boot_ms(t_us))
            return
        ux, uy = self.setpoint.tolist()
        self.tx_setpoint.send(
            self.boot_ms(t_us), 0.0, 0.0, 0.0, uy, ux, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            SETPOINT_VELOCITY_MASK, self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_FRAME_LOCAL_NED,
        )  # fmt: skip
