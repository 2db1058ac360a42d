"""The PARAM and command protocols as a standard ground station speaks them.

Requests are built with pymavlink's own ``common`` dialect and the answers parsed with
it, so these tests check the node against the reference implementation of the wire
format, not against our own codec. The rules are those of the MAVLink parameter service
(https://mavlink.io/en/services/parameter.html) as QGroundControl and MAVSDK use it.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from firmware.node import FirmwareNode, Mission
from firmware.params import INT, PARAMS, decode_value, encode_value, param_index
from firmware.service import CAPABILITIES
from protocol.signing import SigningConfig

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
N = len(PARAMS)
GCS_SYS, GCS_COMP = 245, 190  # MAVSDK's ground-station ids


class Gcs:
    """A pymavlink ``common`` endpoint: builds request frames, parses the node's answers."""

    def __init__(self, sysid: int = GCS_SYS, compid: int = GCS_COMP) -> None:
        self.out: list[bytes] = []
        self.mav = common.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.parser = common.MAVLink(None)
        self.parser.robust_parsing = True

    def write(self, data: bytes) -> None:  # pymavlink's file interface
        self.out.append(bytes(data))

    def frame(self) -> bytes:
        return self.out.pop()

    def parse(self, sent: list[bytes]) -> list:
        msgs = []
        for data in sent:
            msgs += self.parser.parse_buffer(data) or []
        sent.clear()
        return msgs


def make(sysid: int = 1, **params) -> tuple[FirmwareNode, list[bytes]]:
    sent: list[bytes] = []
    return FirmwareNode(sysid, Mission(SQUARE), sent.append, params), sent


def of(msgs: list, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind]


def int_of(m) -> int:
    """An INT32 PARAM_VALUE read bytewise, as MAVSDK and QGroundControl read it."""
    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def bytewise(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


@pytest.fixture
def gcs() -> Gcs:
    return Gcs()


# ------------------------------------------------------------------ PARAM_REQUEST_LIST
def test_list_is_paced_one_value_per_tick_with_count_and_index(gcs):
    n, sent = make()
    gcs.mav.param_request_list_send(1, 1)
    n.radio_in(0, gcs.frame())
    assert gcs.parse(sent) == []  # nothing in the receive call: the params task paces it
    per_tick = []
    for k in range(N + 3):
        n.run_task("params", k * 10_000)
        per_tick.append(of(gcs.parse(sent), "PARAM_VALUE"))
    assert [len(v) for v in per_tick] == [1] * N + [0, 0, 0]
    vals = [v[0] for v in per_tick[:N]]
    assert [m.param_index for m in vals] == list(range(N))
    assert all(m.param_count == N for m in vals)
    assert [m.param_id for m in vals] == [p.name for p in PARAMS]
    assert [m.param_type for m in vals] == [
        common.MAV_PARAM_TYPE_INT32 if p.kind == INT else common.MAV_PARAM_TYPE_REAL32 for p in PARAMS
    ]


def test_list_request_restarts_a_list_in_progress_and_broadcast_targets_are_answered(gcs):
    n, sent = make(sysid=3)
    gcs.mav.param_request_list_send(0, 0)  # every system, every component
    n.radio_in(0, gcs.frame())
    for k in range(5):
        n.run_task("params", k)
    gcs.mav.param_request_list_send(3, 1)
    n.radio_in(0, gcs.frame())
    for k in range(N):
        n.run_task("params", k)
    idx = [m.param_index for m in of(gcs.parse(sent), "PARAM_VALUE")]
    assert idx == [0, 1, 2, 3, 4] + list(range(N))


@pytest.mark.parametrize("target", [(2, 1), (1, 100)])  # another system; a camera of this one
def test_requests_for_another_system_or_component_are_ignored(gcs, target):
    n, sent = make()
    gcs.mav.param_request_list_send(*target)
    gcs.mav.param_request_read_send(*target, b"CTL_VMAX", -1)
    gcs.mav.param_set_send(*target, b"CTL_VMAX", 0.5, common.MAV_PARAM_TYPE_REAL32)
    gcs.mav.command_long_send(*target, common.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    for fr in gcs.out:
        n.radio_in(0, fr)
    for k in range(N):
        n.run_task("params", k)
    assert gcs.parse(sent) == [] and n.params.get("CTL_VMAX") == 2.0


# ------------------------------------------------------------------ PARAM_REQUEST_READ
def test_read_by_name_answers_its_value_index_and_count(gcs):
    n, sent = make(CTL_LLOYD_K=1.5)
    gcs.mav.param_request_read_send(1, 1, b"CTL_LLOYD_K", -1)
    n.radio_in(0, gcs.frame())
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert (m.param_id, m.param_value, m.param_index, m.param_count) == ("CTL_LLOYD_K", 1.5,
                                                                         param_index("CTL_LLOYD_K"), N)  # fmt: skip
    assert m.param_type == common.MAV_PARAM_TYPE_REAL32


def test_read_by_index_ignores_the_name(gcs):
    n, sent = make()
    i = param_index("NBR_TIMEOUT_MS")
    gcs.mav.param_request_read_send(1, 1, b"CTL_VMAX", i)
    n.radio_in(0, gcs.frame())
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert (m.param_id, m.param_index, int_of(m)) == ("NBR_TIMEOUT_MS", i, 5000)


@pytest.mark.parametrize("name, index", [(b"NO_SUCH_PARAM", -1), (b"", N), (b"", 1000)])
def test_read_of_a_parameter_that_does_not_exist_gets_param_error(gcs, name, index):
    n, sent = make()
    gcs.mav.param_request_read_send(1, 1, name, index)
    n.radio_in(0, gcs.frame())
    msgs = gcs.parse(sent)
    assert of(msgs, "PARAM_VALUE") == []
    (e,) = of(msgs, "PARAM_ERROR")
    assert (e.target_system, e.target_component, e.error) == (GCS_SYS, GCS_COMP,
                                                              common.MAV_PARAM_ERROR_DOES_NOT_EXIST)  # fmt: skip
    assert (e.param_id, e.param_index) == ((name.decode(), -1) if index < 0 else ("", index))


# ------------------------------------------------------------------ INT32 encoding
def test_int32_values_are_encoded_bytewise():
    n, sent = make(NBR_TIMEOUT_MS=1234, CTL_MODE=2)
    gcs = Gcs()
    for name in (b"NBR_TIMEOUT_MS", b"CTL_MODE", b"CTL_RATE_HZ"):
        gcs.mav.param_request_read_send(1, 1, name, -1)
        n.radio_in(0, gcs.frame())
    vals = of(gcs.parse(sent), "PARAM_VALUE")
    assert [int_of(m) for m in vals] == [1234, 2, 100]
    assert all(m.param_type == common.MAV_PARAM_TYPE_INT32 for m in vals)
    assert vals[0].param_value != 1234.0  # not C-cast
    # and AUTOPILOT_VERSION advertises exactly that encoding
    assert n.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not n.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert n.capabilities & CAPABILITIES == CAPABILITIES


@pytest.mark.parametrize("ptype, fmt", [(common.MAV_PARAM_TYPE_UINT8, "<B"), (common.MAV_PARAM_TYPE_INT8, "<b"),
                                        (common.MAV_PARAM_TYPE_UINT16, "<H"), (common.MAV_PARAM_TYPE_INT16, "<h"),
                                        (common.MAV_PARAM_TYPE_UINT32, "<I"), (common.MAV_PARAM_TYPE_INT32, "<i")])  # fmt: skip
def test_decode_reads_every_integer_type_from_the_start_of_the_field(ptype, fmt):
    for v in (0, 1, 7, 100):
        raw = struct.pack(fmt, v).ljust(4, b"\0")
        assert decode_value(ptype, struct.unpack("<f", raw)[0]) == v
    assert decode_value(common.MAV_PARAM_TYPE_REAL32, 2.5) == 2.5
    assert decode_value(common.MAV_PARAM_TYPE_INT64, 1.0) is None
    assert decode_value(common.MAV_PARAM_TYPE_REAL64, 1.0) is None


def test_every_integer_parameter_round_trips_through_the_float_field():
    for p in PARAMS:
        if p.kind == INT:
            for v in (p.lo, p.default, p.hi):
                wire = struct.unpack("<f", struct.pack("<f", encode_value(INT, v)))[0]
                assert decode_value(common.MAV_PARAM_TYPE_INT32, wire) == v, p.name


# ------------------------------------------------------------------ PARAM_SET
def test_set_int_bytewise_applies_and_answers_with_the_new_value(gcs):
    n, sent = make()
    gcs.mav.param_set_send(1, 1, b"NBR_TIMEOUT_MS", bytewise(700), common.MAV_PARAM_TYPE_INT32)
    n.radio_in(0, gcs.frame())
    msgs = gcs.parse(sent)
    (m,) = of(msgs, "PARAM_VALUE")
    assert (m.param_id, int_of(m), m.param_index, m.param_count) == ("NBR_TIMEOUT_MS", 700,
                                                                     param_index("NBR_TIMEOUT_MS"), N)  # fmt: skip
    assert of(msgs, "PARAM_ERROR") == []
    assert n.params.get("NBR_TIMEOUT_MS") == 700 and n.timeout_us == 700_000


def test_set_with_a_param_type_other_than_the_parameters_is_refused(gcs):
    # Given PARAM_SETs whose param_type is not the one PARAM_VALUE announces for the parameter
    for name, wire, ptype, current in ((b"CTL_VMAX", bytewise(1), common.MAV_PARAM_TYPE_INT32, 2.0),
                                       (b"CTL_MODE", bytewise(2), common.MAV_PARAM_TYPE_UINT8, 0)):  # fmt: skip
        n, sent = make()
        before = n.params.values.copy()
        msgs, kinds = _refused(gcs, n, sent, name, wire, ptype)
        # Then nothing changes, and the sender gets PARAM_ERROR and the current value
        assert kinds == ["PARAM_ERROR", "PARAM_VALUE"], name
        (m,) = of(msgs, "PARAM_VALUE")
        got = int_of(m) if m.param_type == common.MAV_PARAM_TYPE_INT32 else m.param_value
        assert got == pytest.approx(current) and np.array_equal(n.params.values, before)
        assert b"param_type" in of(msgs, "STATUSTEXT")[0].text.encode()


def test_set_int_as_real32_with_a_whole_value_is_accepted(gcs):
    # MAVProxy and pymavlink set every parameter of a non-PX4 system as REAL32 (mavutil's default)
    n, sent = make()
    gcs.mav.param_set_send(1, 1, b"CTL_MODE", 2.0, common.MAV_PARAM_TYPE_REAL32)
    n.radio_in(0, gcs.frame())
    msgs = gcs.parse(sent)
    (m,) = of(msgs, "PARAM_VALUE")
    assert int_of(m) == 2 and m.param_type == common.MAV_PARAM_TYPE_INT32 and n.mode == 2
    assert of(msgs, "PARAM_ERROR") == []


def test_set_float_applies_in_the_next_control_step(gcs):
    # Given a robot alone in a corner of Q, far from its centroid: its command is at the limit
    n, sent = make()
    n.set_position(0, -2.0, -2.0)
    n.control_now(0)
    assert np.hypot(*n.setpoint) == pytest.approx(2.0, rel=1e-5)
    # When the speed limit is set between two steps
    gcs.mav.param_set_send(1, 1, b"CTL_VMAX", 0.3, common.MAV_PARAM_TYPE_REAL32)
    n.radio_in(5000, gcs.frame())
    # Then the answer is the value now in force (the float32 of 0.3), and the table holds it
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert (m.param_id, m.param_value) == ("CTL_VMAX", float(np.float32(0.3)))
    assert n.params.get("CTL_VMAX") == pytest.approx(0.3)
    # And the very next step commands at the new limit
    n.control_now(10_000)
    assert np.hypot(*n.setpoint) == pytest.approx(0.3, rel=1e-5)


def test_a_new_gain_scales_the_very_next_command(gcs):
    # Given a robot alone, 2 cm from the centroid of Q: Lloyd commands k M (C - z), below the limit
    n, sent = make()
    n.set_position(0, 0.02, 0.0)
    n.control_now(0)
    before = n.setpoint.copy()
    assert 0.1 < np.hypot(*before) < 1.0
    # When the Lloyd gain is doubled between two steps
    gcs.mav.param_set_send(1, 1, b"CTL_LLOYD_K", 2.0, common.MAV_PARAM_TYPE_REAL32)
    n.radio_in(5000, gcs.frame())
    # Then the next step's command is twice the last one
    n.control_now(10_000)
    assert n.setpoint == pytest.approx(2.0 * before, rel=1e-5)


def _refused(gcs: Gcs, n: FirmwareNode, sent: list[bytes], name: bytes, wire: float, ptype: int):
    gcs.mav.param_set_send(1, 1, name, wire, ptype)
    n.radio_in(0, gcs.frame())
    msgs = gcs.parse(sent)
    kinds = [m.get_type() for m in msgs if m.get_type() in ("PARAM_ERROR", "PARAM_VALUE")]
    return msgs, kinds


@pytest.mark.parametrize("name, wire, ptype, error, current", [
    (b"CTL_VMAX", 1000.0, common.MAV_PARAM_TYPE_REAL32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 2.0),
    (b"CTL_VMAX", float("nan"), common.MAV_PARAM_TYPE_REAL32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 2.0),
    (b"CTL_MODE", 1.5, common.MAV_PARAM_TYPE_REAL32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 0),
    (b"CTL_MODE", bytewise(7), common.MAV_PARAM_TYPE_INT32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 0),
    # C-cast encoding of 700 read bytewise is 1143930880: out of range, refused
    (b"NBR_TIMEOUT_MS", 700.0, common.MAV_PARAM_TYPE_INT32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 5000),
    # Remark 1: r <= 2 rho^2 (rho = 0.1: r <= 0.02)
    (b"RAFC_R", 0.5, common.MAV_PARAM_TYPE_REAL32, common.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, 0.015),
    # boot-only: sizes buffers or the schedule
    (b"DET_MAX", bytewise(9), common.MAV_PARAM_TYPE_INT32, common.MAV_PARAM_ERROR_READ_ONLY, 8),
    (b"CTL_RATE_HZ", bytewise(50), common.MAV_PARAM_TYPE_INT32, common.MAV_PARAM_ERROR_READ_ONLY, 100),
])  # fmt: skip
def test_refused_set_gets_param_error_then_the_current_value(gcs, name, wire, ptype, error, current):
    n, sent = make()
    before = n.params.values.copy()
    msgs, kinds = _refused(gcs, n, sent, name, wire, ptype)
    assert kinds == ["PARAM_ERROR", "PARAM_VALUE"]  # the error first: a client that knows it stops there
    (e,) = of(msgs, "PARAM_ERROR")
    assert (e.target_system, e.target_component, e.param_id, e.error) == (GCS_SYS, GCS_COMP, name.decode(), error)
    (m,) = of(msgs, "PARAM_VALUE")
    got = int_of(m) if m.param_type == common.MAV_PARAM_TYPE_INT32 else m.param_value
    assert m.param_id == name.decode() and got == pytest.approx(current)
    assert m.param_index == param_index(name.decode()) and m.param_count == N
    assert np.array_equal(n.params.values, before)
    assert of(msgs, "STATUSTEXT") and name in of(msgs, "STATUSTEXT")[0].text.encode()


def test_set_of_an_unknown_parameter_gets_param_error_only(gcs):
    n, sent = make()
    msgs, kinds = _refused(gcs, n, sent, b"NO_SUCH_PARAM", 1.0, common.MAV_PARAM_TYPE_REAL32)
    assert kinds == ["PARAM_ERROR"] and of(msgs, "PARAM_ERROR")[0].error == common.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_set_with_a_64_bit_type_is_refused_with_the_current_value(gcs):
    n, sent = make()
    msgs, kinds = _refused(gcs, n, sent, b"CTL_VMAX", 0.5, common.MAV_PARAM_TYPE_REAL64)
    assert kinds == ["PARAM_VALUE"] and of(msgs, "PARAM_VALUE")[0].param_value == 2.0
    assert n.params.get("CTL_VMAX") == 2.0


# ------------------------------------------------------------------ commands
def _ack_and_version(gcs: Gcs, sent: list[bytes], command: int):
    msgs = gcs.parse(sent)
    (ack,) = of(msgs, "COMMAND_ACK")
    assert (ack.command, ack.target_system, ack.target_component) == (command, GCS_SYS, GCS_COMP)
    return ack, of(msgs, "AUTOPILOT_VERSION"), [m.get_type() for m in msgs]


@pytest.mark.parametrize("via", ["long", "int"])
def test_request_message_autopilot_version_is_acked_then_sent(gcs, via):
    n, sent = make(sysid=4)
    if via == "long":
        gcs.mav.command_long_send(4, 1, common.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    else:
        gcs.mav.command_int_send(4, 1, 0, common.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0)
    n.radio_in(0, gcs.frame())
    ack, (v,), kinds = _ack_and_version(gcs, sent, common.MAV_CMD_REQUEST_MESSAGE)
    assert kinds == ["COMMAND_ACK", "AUTOPILOT_VERSION"] and ack.result == common.MAV_RESULT_ACCEPTED
    assert v.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert v.capabilities & common.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not v.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert v.uid == 4 and v.get_srcSystem() == 4 and v.get_srcComponent() == common.MAV_COMP_ID_AUTOPILOT1


def test_request_autopilot_capabilities_is_answered_too(gcs):
    n, sent = make()
    gcs.mav.command_long_send(1, 1, common.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
    n.radio_in(0, gcs.frame())
    ack, versions, _ = _ack_and_version(gcs, sent, common.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)
    assert ack.result == common.MAV_RESULT_ACCEPTED and len(versions) == 1


@pytest.mark.parametrize("command, p1, result", [
    (common.MAV_CMD_REQUEST_MESSAGE, common.MAVLINK_MSG_ID_CAMERA_INFORMATION, common.MAV_RESULT_DENIED),
    (common.MAV_CMD_COMPONENT_ARM_DISARM, 1, common.MAV_RESULT_UNSUPPORTED),
    (common.MAV_CMD_DO_SET_SERVO, 1, common.MAV_RESULT_UNSUPPORTED),
])  # fmt: skip
def test_other_commands_are_acked_so_the_client_stops_retrying(gcs, command, p1, result):
    n, sent = make()
    gcs.mav.command_long_send(1, 1, command, 0, p1, 0, 0, 0, 0, 0, 0)
    n.radio_in(0, gcs.frame())
    ack, versions, _ = _ack_and_version(gcs, sent, command)
    assert ack.result == result and versions == []


def test_signed_node_runs_the_same_protocols():
    key = bytes(range(32))
    n = FirmwareNode(2, Mission(SQUARE), (sent := []).append, signing=SigningConfig(key, link_id=2))
    gcs = Gcs()
    gcs.mav.signing.secret_key = key
    gcs.mav.signing.link_id = 0
    gcs.mav.signing.timestamp = SigningConfig(key).timestamp(0) + 1
    gcs.mav.signing.sign_outgoing = True
    gcs.parser.signing.secret_key = key  # the answers are signed: verify them
    gcs.mav.param_set_send(2, 1, b"NBR_TIMEOUT_MS", bytewise(900), common.MAV_PARAM_TYPE_INT32)
    gcs.mav.command_long_send(2, 1, common.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    n.radio_in(0, b"".join(gcs.out))
    msgs = gcs.parse(sent)
    assert int_of(of(msgs, "PARAM_VALUE")[0]) == 900 and n.timeout_us == 900_000
    assert of(msgs, "COMMAND_ACK")[0].result == common.MAV_RESULT_ACCEPTED and of(msgs, "AUTOPILOT_VERSION")


def test_the_float32_of_a_range_limit_is_in_range(gcs):
    # 0.01 has no float32; a client sends the nearest float32, just below the limit
    n, sent = make()
    gcs.mav.param_set_send(1, 1, b"CTL_VMAX", 0.01, common.MAV_PARAM_TYPE_REAL32)
    gcs.mav.param_set_send(1, 1, b"RAFC_EPS", 1e-6, common.MAV_PARAM_TYPE_REAL32)
    for fr in gcs.out:
        n.radio_in(0, fr)
    msgs = gcs.parse(sent)
    assert of(msgs, "PARAM_ERROR") == [] and n.params.get("CTL_VMAX") == pytest.approx(0.01)
    assert n.params.get("RAFC_EPS") == pytest.approx(1e-6)


# ------------------------------------------------------------------ encoding by autopilot
# How each ground station decodes an INT32 PARAM_VALUE, from its code (docs/ground-stations.md):
# MAVProxy mavproxy_param.handle_px4_param_value: bytewise iff the HEARTBEAT of component 1 says
# PX4; MAVSDK MavlinkParameterClient: C-cast iff the system's autopilot is ArduPilot;
# QGroundControl ParameterManager: bytewise, except APMFirmwarePlugin's C-cast for ArduPilot.
def _mavproxy(autopilot: int, wire: float) -> float:
    return int_of_wire(wire) if autopilot == common.MAV_AUTOPILOT_PX4 else wire


def _mavsdk(autopilot: int, wire: float) -> float:
    return int(wire) if autopilot == common.MAV_AUTOPILOT_ARDUPILOTMEGA else int_of_wire(wire)


_qgc = _mavsdk  # same rule, from the firmware plugin the autopilot selects


def int_of_wire(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


@pytest.mark.parametrize("autopilot, cast", [(common.MAV_AUTOPILOT_ARDUPILOTMEGA, True),
                                             (common.MAV_AUTOPILOT_PX4, False)])  # fmt: skip
def test_every_ground_station_reads_the_integers_right_behind_a_px4_or_ardupilot_autopilot(autopilot, cast):
    # Given a robot whose autopilot's heartbeat says PX4 or ArduPilot
    n, sent = make(NBR_TIMEOUT_MS=1234, CTL_MODE=2)
    n.autopilot_type = autopilot
    gcs = Gcs()
    for name in (b"NBR_TIMEOUT_MS", b"CTL_MODE", b"CTL_RATE_HZ", b"CTL_VMAX"):
        gcs.mav.param_request_read_send(1, 1, name, -1)
        n.radio_in(0, gcs.frame())
    *ints, real = of(gcs.parse(sent), "PARAM_VALUE")
    # Then MAVProxy, MAVSDK and QGroundControl, each by its own rule, read the same integers
    for decode in (_mavproxy, _mavsdk, _qgc):
        assert [decode(autopilot, m.param_value) for m in ints] == [1234, 2, 100], decode.__name__
    assert real.param_value == pytest.approx(2.0)
    # and AUTOPILOT_VERSION declares the encoding used
    bit = common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST if cast else common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    other = common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if cast else common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert n.capabilities & bit and not n.capabilities & other


@pytest.mark.parametrize("autopilot", [common.MAV_AUTOPILOT_ARDUPILOTMEGA, common.MAV_AUTOPILOT_PX4])
def test_every_ground_station_sets_an_integer_by_its_own_rule(autopilot):
    # MAVProxy (non-PX4) sends the value as REAL32; MAVSDK and QGroundControl the integer type,
    # encoded as they decode
    n, sent = make()
    n.autopilot_type = autopilot
    gcs = Gcs()
    cast = autopilot == common.MAV_AUTOPILOT_ARDUPILOTMEGA
    wire = 800.0 if cast else bytewise(800)
    gcs.mav.param_set_send(1, 1, b"NBR_TIMEOUT_MS", wire, common.MAV_PARAM_TYPE_INT32)
    n.radio_in(0, gcs.frame())
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert n.params.get("NBR_TIMEOUT_MS") == 800
    assert _mavproxy(autopilot, m.param_value) == _mavsdk(autopilot, m.param_value) == 800
    gcs.mav.param_set_send(1, 1, b"CTL_MODE", 1.0, common.MAV_PARAM_TYPE_REAL32)  # MAVProxy's own way
    n.radio_in(0, gcs.frame())
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert n.mode == 1 and _mavsdk(autopilot, m.param_value) == 1


def test_com_param_enc_forces_c_cast_whatever_the_heartbeat_says():
    # A generic autopilot: MAVSDK and QGroundControl read bytewise, MAVProxy C-cast; for a
    # MAVProxy-only station the robot can be told to C-cast
    n, sent = make(COM_PARAM_ENC=2)
    assert n.autopilot_type == common.MAV_AUTOPILOT_GENERIC
    gcs = Gcs()
    gcs.mav.param_request_read_send(1, 1, b"NBR_TIMEOUT_MS", -1)
    n.radio_in(0, gcs.frame())
    (m,) = of(gcs.parse(sent), "PARAM_VALUE")
    assert m.param_value == 5000.0 and _mavproxy(common.MAV_AUTOPILOT_GENERIC, m.param_value) == 5000
    assert n.capabilities & common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    # and a generic autopilot with the default is bytewise, as MAVSDK and QGroundControl read it
    n2, sent2 = make()
    gcs.mav.param_request_read_send(1, 1, b"NBR_TIMEOUT_MS", -1)
    n2.radio_in(0, gcs.frame())
    (m2,) = of(gcs.parse(sent2), "PARAM_VALUE")
    assert _mavsdk(common.MAV_AUTOPILOT_GENERIC, m2.param_value) == 5000
