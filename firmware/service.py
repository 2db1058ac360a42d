"""The node's MAVLink services in Python: parameters, commands and stream requests.

* the PARAM protocol (https://mavlink.io/en/services/parameter.html): PARAM_REQUEST_LIST
  (answered one PARAM_VALUE per base tick by the ``params`` task), PARAM_REQUEST_READ,
  PARAM_SET, with PARAM_ERROR and a STATUSTEXT for what is refused;
* the command protocol (https://mavlink.io/en/services/command.html): COMMAND_LONG and
  COMMAND_INT through a table of handlers (:meth:`Service.command_table`), one COMMAND_ACK
  each;
* REQUEST_DATA_STREAM (deprecated; what MAVProxy sends, ArduPilot's rules) and the message
  interval commands, on the node's :class:`~firmware.scheduler.Scheduler`.

The compiled comms task hands these frames back to Python (:data:`SERVICE_IDS`); they are
rare, so plain Python is fast enough.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from importlib import metadata
from typing import TYPE_CHECKING, NamedTuple

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import wire_index

from .params import (
    ENC_AUTO,
    ENC_CAST,
    INT,
    PARAMS,
    ParamError,
    decode_value,
    encode_value,
    param_index,
)
from .scheduler import STREAM_OF, STREAMS

if TYPE_CHECKING:
    from .node import FirmwareNode

_PSET = mavlink.MAVLINK_MSG_ID_PARAM_SET
_PREAD = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
_PLIST = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
_CMDL = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_CMDI = mavlink.MAVLINK_MSG_ID_COMMAND_INT
_RDS = mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM
SERVICE_IDS = (_PSET, _PREAD, _PLIST, _CMDL, _CMDI, _RDS)  # handled here: PARAM, commands, streams

_PSET_SYS = wire_index(mavlink.MAVLink_param_set_message, "target_system")
_PSET_ID = wire_index(mavlink.MAVLink_param_set_message, "param_id")
_PSET_VAL = wire_index(mavlink.MAVLink_param_set_message, "param_value")
_PSET_COMP = wire_index(mavlink.MAVLink_param_set_message, "target_component")
_PSET_TYPE = wire_index(mavlink.MAVLink_param_set_message, "param_type")
_PREAD_COMP = wire_index(mavlink.MAVLink_param_request_read_message, "target_component")
_PLIST_COMP = wire_index(mavlink.MAVLink_param_request_list_message, "target_component")
_PREAD_SYS = wire_index(mavlink.MAVLink_param_request_read_message, "target_system")
_PREAD_ID = wire_index(mavlink.MAVLink_param_request_read_message, "param_id")
_PREAD_IDX = wire_index(mavlink.MAVLink_param_request_read_message, "param_index")
_PLIST_SYS = wire_index(mavlink.MAVLink_param_request_list_message, "target_system")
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
_RDS_SYS, _RDS_COMP, _RDS_ID, _RDS_RATE, _RDS_START = (
    wire_index(mavlink.MAVLink_request_data_stream_message, n)
    for n in (
        "target_system",
        "target_component",
        "req_stream_id",
        "req_message_rate",
        "start_stop",
    )
)
_INDEX = {p.name: i for i, p in enumerate(PARAMS)}

PARAM_TYPE = {INT: mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}
# AUTOPILOT_VERSION.capabilities: MAVLink 2, COMMAND_INT, and the integer parameter encoding
# in use (exactly one of the two bits, firmware.params.encode_value).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
CAP_BYTEWISE = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
CAP_CAST = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def _sw_version() -> int:
    """flight_sw_version, PX4 layout: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE."""
    try:
        parts = [int(x) for x in metadata.version("swarmcov").split(".")[:3]]
    except (metadata.PackageNotFoundError, ValueError):
        parts = [0, 0, 0]
    major, minor, patch = (parts + [0, 0, 0])[:3]
    return (
        (major & 0xFF) << 24
        | (minor & 0xFF) << 16
        | (patch & 0xFF) << 8
        | mavlink.FIRMWARE_VERSION_TYPE_DEV
    )


SW_VERSION = _sw_version()


def _whole(v: float) -> bool:
    """A command parameter that is a whole number (``int(NaN)`` and ``int(inf)`` raise)."""
    return math.isfinite(v) and v == int(v)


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


class Service:
    """The PARAM, command and stream-request services of ``node``. Answers go out through
    ``node.mav``; refusals say why in a STATUSTEXT (``node.status``)."""

    def __init__(self, node: FirmwareNode) -> None:
        self.node = node
        self.own_comp = (0, node.compid)  # target_component values this node answers to
        self.list_next = len(PARAMS)  # index of the next PARAM_VALUE of a list request
        self.param_enc = node.params.get("COM_PARAM_ENC")
        self.commands = self.command_table()

    # --------------------------------------------------------------- params
    def handle(
        self, mid: int, f: tuple, src_sys: int = 0, src_comp: int = 0, t_us: int = 0
    ) -> None:
        """One frame of :data:`SERVICE_IDS` (its wire tuple ``f``); ``src_*`` is the sender,
        for answers."""
        sysid, own_comp = self.node.sysid, self.own_comp
        if mid == _PLIST and f[_PLIST_SYS] in (0, sysid) and f[_PLIST_COMP] in own_comp:
            self.list_next = 0  # (re)start the paced list at index 0
            self.node.rec["param_list"] = 1  # the params task has work (a batched tick reads it)
        elif mid == _PREAD and f[_PREAD_SYS] in (0, sysid) and f[_PREAD_COMP] in own_comp:
            self._param_read(f, src_sys, src_comp)
        elif mid == _PSET and f[_PSET_SYS] == sysid and f[_PSET_COMP] in own_comp:
            self._param_set(f, src_sys, src_comp)
        elif mid in _CMD_FIELDS:
            self.command(mid, f, src_sys, src_comp, t_us)
        elif mid == _RDS and self.for_me(f[_RDS_SYS], f[_RDS_COMP]):
            self.request_data_stream(f[_RDS_ID], f[_RDS_RATE], f[_RDS_START])

    def _param_read(self, f: tuple, src_sys: int, src_comp: int) -> None:
        idx = f[_PREAD_IDX]
        name = f[_PREAD_ID].split(b"\0", 1)[0].decode("ascii", "replace")
        if idx < 0:  # -1: by name; otherwise the name is ignored
            try:
                idx = param_index(name)
            except ParamError:
                self.param_error(
                    src_sys, src_comp, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
                )
                return
        if 0 <= idx < len(PARAMS):
            self.send_param(idx)
        else:
            self.param_error(src_sys, src_comp, "", idx, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)

    def _param_set(self, f: tuple, src_sys: int, src_comp: int) -> None:
        name = f[_PSET_ID].split(b"\0", 1)[0].decode("ascii", "replace")
        value = decode_value(f[_PSET_TYPE], f[_PSET_VAL], self.param_cast)
        if value is None:  # a 64-bit type does not fit the float field: refuse, answer the value
            self.node.status(
                mavlink.MAV_SEVERITY_WARNING, f"{name}: param_type {f[_PSET_TYPE]} not supported"
            )
            if name in _INDEX:
                self.send_param(_INDEX[name])
            return
        # REAL32 for an integer is how MAVProxy and pymavlink set every parameter of a
        # non-PX4 system (mavutil.param_set_send's default type): its float is the value.
        real_for_int = (
            f[_PSET_TYPE] == mavlink.MAV_PARAM_TYPE_REAL32
            and name in _INDEX
            and (PARAMS[_INDEX[name]].kind == INT)
        )
        if (
            name in _INDEX
            and f[_PSET_TYPE] != PARAM_TYPE[PARAMS[_INDEX[name]].kind]
            and not real_for_int
        ):
            self._param_type_mismatch(name, f[_PSET_TYPE], (src_sys, src_comp))
            return
        self.set_param(name, value, (src_sys, src_comp))

    def _param_type_mismatch(self, name: str, ptype: int, src: tuple[int, int]) -> None:
        """A PARAM_SET whose param_type is not the parameter's (as PARAM_VALUE announces it) is
        refused: its value would be read with the wrong encoding. PARAM_ERROR, then the value."""
        idx = _INDEX[name]
        want = PARAM_TYPE[PARAMS[idx].kind]
        self.node.status(
            mavlink.MAV_SEVERITY_WARNING, f"{name}: param_type {ptype}, expected {want}"
        )
        self.param_error(*src, name, -1, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        self.send_param(idx)

    def param_error(self, src_sys: int, src_comp: int, name: str, idx: int, error: int) -> None:
        """PARAM_ERROR to the requester: why a read or set failed (a set also gets PARAM_VALUE)."""
        self.node.mav.param_error_send(
            src_sys, src_comp, name.encode("ascii", "replace")[:16], idx, error
        )

    def set_param(self, name: str, value: float, src: tuple[int, int] | None = None) -> bool:
        """Validate and apply a parameter; always answer with the current value.

        Refused sets (unknown name, out of range, Remark 1, boot-only) leave the value as
        it was and explain why in a STATUSTEXT; with ``src`` (the requester's sysid and
        compid) a PARAM_ERROR goes to it first, for clients that know that message.
        """
        node = self.node
        try:
            idx = param_index(name)
        except ParamError as e:
            node.status(mavlink.MAV_SEVERITY_WARNING, str(e))
            if src is not None:
                self.param_error(*src, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return False
        error = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        try:
            if PARAMS[idx].reboot:
                error = mavlink.MAV_PARAM_ERROR_READ_ONLY
                raise ParamError(f"{name}: read at boot only")
            node.params.set(name, value)
        except ParamError as e:
            node.status(mavlink.MAV_SEVERITY_WARNING, str(e))
            if src is not None:
                self.param_error(*src, name, -1, error)
            self.send_param(idx)
            return False
        node.refresh()
        self.send_param(idx)
        return True

    def send_param(self, idx: int) -> None:
        """PARAM_VALUE of parameter ``idx``, in the integer encoding in use."""
        p = PARAMS[idx]
        value = encode_value(p.kind, self.node.params.values[idx], self.param_cast)
        self.node.mav.param_value_send(
            p.name.encode("ascii"), value, PARAM_TYPE[p.kind], len(PARAMS), idx
        )

    def pace(self, t_us: int) -> None:
        """The ``params`` task: pace a PARAM_REQUEST_LIST answer, one PARAM_VALUE per base
        tick; with no list under way, refresh the configuration if the table changed."""
        if self.list_next < len(PARAMS):
            self.send_param(self.list_next)
            self.list_next += 1
            if self.list_next == len(PARAMS):
                self.node.rec["param_list"] = 0
        else:
            self.node.refresh_if_changed()

    @property
    def param_cast(self) -> bool:
        """Whether integer parameters go C-cast (else bytewise). COM_PARAM_ENC 0 (auto) follows
        the autopilot's heartbeat by the rule the ground stations share where they agree:
        ArduPilot C-cast, PX4 and any other bytewise (MAVLink's default; MAVSDK's and
        QGroundControl's reading of a non-ArduPilot system; MAVProxy reads bytewise for PX4
        only, see docs/ground-stations.md)."""
        if self.param_enc != ENC_AUTO:
            return self.param_enc == ENC_CAST
        return self.node.autopilot_type == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def capabilities(self) -> int:
        """AUTOPILOT_VERSION.capabilities, with the integer parameter encoding in use."""
        return CAPABILITIES | (CAP_CAST if self.param_cast else CAP_BYTEWISE)

    def send_autopilot_version(self) -> None:
        z8 = [0] * 8
        node = self.node
        node.mav.autopilot_version_send(
            self.capabilities, SW_VERSION, 0, 0, 0, z8, z8, z8, 0, 0, node.sysid
        )

    # ------------------------------------------------------------- commands
    def for_me(self, target_sys: int, target_comp: int) -> bool:
        """MAVLink routing (https://mavlink.io/en/guide/routing.html): process a message sent
        to every system (target_system 0), or to this system and every or this component. A
        companion shares its system with the autopilot, so it also needs the component to be
        0 or its own: a command for component 1 is the autopilot's, routed on to it."""
        sysid = self.node.sysid
        if (
            self.node.comp is not None
        ):  # a companion shares its system: component 1 is the autopilot's
            return target_sys in (0, sysid) and target_comp in self.own_comp
        return target_sys == 0 or (target_sys == sysid and target_comp in self.own_comp)

    def command_table(self) -> dict[int, Callable[[Command], Ack]]:
        """MAV_CMD -> handler. A handler validates its parameters and returns the :class:`Ack`;
        add a command by adding its handler here. Commands not in the table are acked
        MAV_RESULT_UNSUPPORTED, so a client stops retrying."""
        return {
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            **(
                {}
                if self.node.comp is None
                else {  # the flight manager's: start, land, RTL
                    mavlink.MAV_CMD_MISSION_START: self._cmd_flight,
                    mavlink.MAV_CMD_NAV_LAND: self._cmd_flight,
                    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_flight,
                }
            ),
        }

    def command(self, mid: int, f: tuple, src_sys: int, src_comp: int, t_us: int = 0) -> None:
        """COMMAND_LONG / COMMAND_INT (the command protocol): every command addressed to this
        node, or broadcast, gets exactly one COMMAND_ACK to its sender, then what the handler
        sends after it."""
        i_sys, i_comp, i_cmd, i_conf, *i_par = _CMD_FIELDS[mid]
        if not self.for_me(f[i_sys], f[i_comp]):
            return
        cmd = Command(f[i_cmd], tuple(f[i] for i in i_par), src_sys, src_comp, t_us, mid,
                      f[i_conf] if i_conf >= 0 else 0, f[i_sys] == 0)  # fmt: skip
        handler = self.commands.get(cmd.command)
        ack = handler(cmd) if handler is not None else Ack(mavlink.MAV_RESULT_UNSUPPORTED)
        self.node.mav.command_ack_send(cmd.command, ack.result, 0, ack.param2, src_sys, src_comp)
        if ack.then is not None:
            ack.then()

    def _cmd_flight(self, c: Command) -> Ack:
        """MAV_CMD_MISSION_START (start covering), MAV_CMD_NAV_LAND and _RETURN_TO_LAUNCH (end it),
        for the flight manager of a companion; it acts on its next control step."""
        return Ack(self.node.comp.command(c.command, c.params[0]))

    def _refuse(self, why: str, result: int = mavlink.MAV_RESULT_DENIED, param: int = 0) -> Ack:
        """A refusal with its reason in a STATUSTEXT (the ack has no text); ``param``: which
        command parameter was refused, in result_param2."""
        self.node.status(mavlink.MAV_SEVERITY_WARNING, why)
        return Ack(result, param)

    def _requestable(self, msgid: int, p2: float, t_us: int) -> Callable[[], None] | None:
        """What MAV_CMD_REQUEST_MESSAGE can send once: AUTOPILOT_VERSION, MESSAGE_INTERVAL
        (of message ``p2``) and every message the robot streams; None otherwise."""
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.send_autopilot_version
        if msgid == mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return (
                (lambda: self._send_interval(int(p2))) if _whole(p2) and 0 <= p2 < 1 << 24 else None
            )
        t = self.node.scheduler.stream_task(msgid)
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
        return Ack(mavlink.MAV_RESULT_ACCEPTED, then=self.send_autopilot_version)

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
            return self._refuse(
                f"SET_MESSAGE_INTERVAL: response target {p7:g} not supported", param=7
            )
        sched = self.node.scheduler
        div, why = sched.stream_div_for(int(p1), int(p2))
        if why is not None:
            return self._refuse(why, param=1 if int(p1) not in STREAM_OF else 2)
        sched.set_stream_divs({int(p1): div})
        return Ack(mavlink.MAV_RESULT_ACCEPTED)

    def _cmd_get_message_interval(self, c: Command) -> Ack:
        """MAV_CMD_GET_MESSAGE_INTERVAL: ack, then MESSAGE_INTERVAL (0 µs: not streamed here)."""
        p1 = c.params[0]
        if not (_whole(p1) and 0 <= p1 < 1 << 16):
            return self._refuse(f"GET_MESSAGE_INTERVAL: message id {p1:g} not valid", param=1)
        return Ack(mavlink.MAV_RESULT_ACCEPTED, then=lambda: self._send_interval(int(p1)))

    def _send_interval(self, msgid: int) -> None:
        node = self.node
        node.mav.message_interval_send(msgid & 0xFFFF, node.scheduler.stream_interval_us(msgid))

    def request_data_stream(self, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM (deprecated; what MAVProxy sends, ArduPilot's rules): the
        streams of group ``stream_id`` (MAV_DATA_STREAM_ALL: every group) at ``rate_hz``;
        start_stop 0 or rate 0 turns them off. It has no ack: each refused message gets a
        STATUSTEXT saying why and keeps its rate."""
        node, sched = self.node, self.node.scheduler
        base_hz = sched.base_hz
        defs = [
            d
            for d in STREAMS
            if not d.fixed and stream_id in (mavlink.MAV_DATA_STREAM_ALL, d.data_stream)
        ]
        if not defs:
            node.status(
                mavlink.MAV_SEVERITY_WARNING, f"REQUEST_DATA_STREAM: no stream {stream_id} here"
            )
            return
        on = start != 0 and rate_hz > 0
        if on and (rate_hz > base_hz or base_hz % rate_hz):
            node.status(
                mavlink.MAV_SEVERITY_WARNING,
                f"stream rate {rate_hz} Hz does not divide CTL_RATE_HZ={base_hz}",
            )
            return
        interval = sched.period_us * (base_hz // rate_hz) if on else -1
        divs = {}
        for d in defs:
            div, why = sched.stream_div_for(d.msgid, interval)
            if why is not None:
                node.status(mavlink.MAV_SEVERITY_WARNING, why)
                continue
            divs[d.msgid] = div
        sched.set_stream_divs(divs)
