"""Telemetry rates at run time and the command protocol's addressing, as a ground station uses them.

SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL (https://mavlink.io/en/services/telemetry.html)
and the deprecated REQUEST_DATA_STREAM (what MAVProxy sends) change the robot's own
streams within the base-rate rule: a rate must divide CTL_RATE_HZ. Requests are built and
answers parsed with pymavlink (``common``; the coverage messages with the generated dialect).
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from firmware.node import FirmwareNode, Mission
from protocol import mavlink_swarmcov as dialect

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
GCS_SYS, GCS_COMP = 255, 190
LPN, GPI, HB = 32, 33, 0
COV, TIMING = dialect.MAVLINK_MSG_ID_COVERAGE_STATE, dialect.MAVLINK_MSG_ID_COVERAGE_TIMING
BASE_US = 10_000  # CTL_RATE_HZ = 100


class Gcs:
    """A pymavlink ``common`` endpoint: builds request frames, parses the node's answers."""

    def __init__(self) -> None:
        self.out: list[bytes] = []
        self.mav = common.MAVLink(self, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.parser = dialect.MAVLink(None)
        self.parser.robust_parsing = True

    def write(self, data: bytes) -> None:
        self.out.append(bytes(data))

    def send_to(self, *nodes: FirmwareNode, t_us: int = 0) -> None:
        for fr in self.out:
            for n in nodes:
                n.radio_in(t_us, fr)
        self.out.clear()

    def parse(self, sent: list[bytes]) -> list:
        msgs = []
        for data in sent:
            msgs += self.parser.parse_buffer(data) or []
        sent.clear()
        return msgs


def make(sysid: int = 1) -> tuple[FirmwareNode, list[bytes]]:
    sent: list[bytes] = []
    node = FirmwareNode(sysid, Mission(SQUARE), sent.append)
    node.set_position(0, 0.5, 0.5)
    sent.clear()
    return node, sent


def of(msgs: list, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind]


def run_1s(node: FirmwareNode, gcs: Gcs, sent: list[bytes], t0_us: int = 0) -> dict[int, int]:
    """Tick the node for one second; the number of frames of each message id it sent."""
    for k in range(100):
        node.set_position(t0_us + k * BASE_US, 0.5, 0.5)
        node.tick(t0_us + k * BASE_US)
    counts: dict[int, int] = {}
    for m in gcs.parse(sent):
        counts[m.get_msgId()] = counts.get(m.get_msgId(), 0) + 1
    return counts


def set_interval(gcs: Gcs, node: FirmwareNode, sent: list, msgid: int, interval_us: float, target=(1, 1)):
    gcs.mav.command_long_send(*target, common.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, interval_us, 0, 0, 0, 0, 0)
    gcs.send_to(node)
    msgs = gcs.parse(sent)
    (ack,) = of(msgs, "COMMAND_ACK")
    assert (ack.command, ack.target_system, ack.target_component) == (common.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                                      GCS_SYS, GCS_COMP)  # fmt: skip
    return ack, msgs


def get_interval(gcs: Gcs, node: FirmwareNode, sent: list, msgid: int) -> int:
    gcs.mav.command_long_send(1, 1, common.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msgid, 0, 0, 0, 0, 0, 0)
    gcs.send_to(node)
    msgs = gcs.parse(sent)
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "MESSAGE_INTERVAL"]  # ack first, then the answer
    assert msgs[0].result == common.MAV_RESULT_ACCEPTED and msgs[1].message_id == msgid
    return msgs[1].interval_us


# ------------------------------------------------------------------ default rates
def test_the_parameters_give_the_default_rates_and_get_message_interval_reports_them():
    n, sent = make()
    gcs = Gcs()
    assert run_1s(n, gcs, sent) == {LPN: 20, GPI: 5, COV: 10, HB: 1, TIMING: 1}
    assert [get_interval(gcs, n, sent, m) for m in (LPN, GPI, COV, HB, TIMING)] == [
        50_000, 200_000, 100_000, 1_000_000, 1_000_000]  # fmt: skip
    assert get_interval(gcs, n, sent, common.MAVLINK_MSG_ID_ATTITUDE) == 0  # not streamed here


# ------------------------------------------------------------------ SET_MESSAGE_INTERVAL
def test_a_rate_that_divides_the_base_rate_is_applied_from_the_next_tick():
    # Given a robot streaming GLOBAL_POSITION_INT at 5 Hz
    n, sent = make()
    gcs = Gcs()
    # When a ground station asks for 10 Hz (100 ms) and 50 Hz LOCAL_POSITION_NED
    ack, _ = set_interval(gcs, n, sent, GPI, 100_000)
    assert ack.result == common.MAV_RESULT_ACCEPTED
    assert set_interval(gcs, n, sent, LPN, 20_000)[0].result == common.MAV_RESULT_ACCEPTED
    # Then the next second has 10 and 50 of them, the other streams unchanged
    assert run_1s(n, gcs, sent) == {LPN: 50, GPI: 10, COV: 10, HB: 1, TIMING: 1}
    assert get_interval(gcs, n, sent, GPI) == 100_000


@pytest.mark.parametrize("interval_us", [30_000, 15_000, 5_000, 70_000, -2, 12_345.5])
def test_a_rate_that_does_not_divide_the_base_rate_is_refused_with_a_reason(interval_us):
    # 30 ms: 3 base periods, 3 does not divide 100; 15 ms: not whole periods; 5 ms: faster than the base
    n, sent = make()
    gcs = Gcs()
    ack, msgs = set_interval(gcs, n, sent, GPI, interval_us)
    assert ack.result == common.MAV_RESULT_DENIED and ack.result_param2 == 2  # param2 refused
    (st,) = of(msgs, "STATUSTEXT")
    assert "GLOBAL_POSITION_INT" in st.text or "interval" in st.text
    assert run_1s(n, gcs, sent)[GPI] == 5  # unchanged


def test_off_and_back_to_the_default():
    n, sent = make()
    gcs = Gcs()
    assert set_interval(gcs, n, sent, GPI, -1)[0].result == common.MAV_RESULT_ACCEPTED
    assert GPI not in run_1s(n, gcs, sent) and get_interval(gcs, n, sent, GPI) == -1
    assert set_interval(gcs, n, sent, GPI, 0)[0].result == common.MAV_RESULT_ACCEPTED  # 0: the default
    assert run_1s(n, gcs, sent, 1_000_000)[GPI] == 5


@pytest.mark.parametrize("msgid, interval_us", [(LPN, 100_000), (LPN, -1), (COV, 200_000)])
def test_a_swarm_message_may_not_become_slower_than_its_parameter(msgid, interval_us):
    # Neighbours read LOCAL_POSITION_NED (and SCAT's centroids in COVERAGE_STATE): slowing them
    # would change the swarm, not just the ground station's view
    n, sent = make()
    gcs = Gcs()
    before = run_1s(n, gcs, sent)
    ack, msgs = set_interval(gcs, n, sent, msgid, interval_us)
    assert ack.result == common.MAV_RESULT_DENIED and ack.result_param2 == 2
    assert "min 20 Hz" in of(msgs, "STATUSTEXT")[0].text or "min 10 Hz" in of(msgs, "STATUSTEXT")[0].text
    assert run_1s(n, gcs, sent, 1_000_000) == before


@pytest.mark.parametrize("msgid, param2", [(HB, 2), (common.MAVLINK_MSG_ID_ATTITUDE, 1)])
def test_heartbeat_and_messages_not_streamed_here_are_refused(msgid, param2):
    n, sent = make()
    gcs = Gcs()
    ack, msgs = set_interval(gcs, n, sent, msgid, 500_000)
    assert ack.result == common.MAV_RESULT_DENIED and ack.result_param2 == param2 and of(msgs, "STATUSTEXT")
    assert run_1s(n, gcs, sent) == {LPN: 20, GPI: 5, COV: 10, HB: 1, TIMING: 1}


def test_each_robot_keeps_its_own_phase_after_a_change():
    # Robots are phased by sysid so they do not all talk on one tick; a new rate keeps that
    gcs = Gcs()
    ticks = {}
    for sysid in (1, 2, 3):
        n, sent = make(sysid)
        set_interval(gcs, n, sent, GPI, 100_000, target=(sysid, 1))
        ticks[sysid] = []
        for k in range(20):
            n.tick(k * BASE_US)
            if of(gcs.parse(sent), "GLOBAL_POSITION_INT"):
                ticks[sysid].append(k)
    assert ticks == {1: [1, 11], 2: [2, 12], 3: [3, 13]}


# ------------------------------------------------------------------ REQUEST_DATA_STREAM
def test_request_data_stream_all_sets_the_telemetry_and_leaves_the_swarm_messages():
    # Given MAVProxy's default request: every stream at 4 Hz
    n, sent = make()
    gcs = Gcs()
    gcs.mav.request_data_stream_send(1, 0, common.MAV_DATA_STREAM_ALL, 4, 1)
    gcs.send_to(n)
    msgs = gcs.parse(sent)
    # Then GLOBAL_POSITION_INT and COVERAGE_TIMING run at 4 Hz; the neighbours' messages keep
    # their rates and a STATUSTEXT says why
    assert sorted(m.text.split(":")[0] for m in of(msgs, "STATUSTEXT")) == ["COVERAGE_STATE", "LOCAL_POSITION_NED"]
    assert run_1s(n, gcs, sent) == {LPN: 20, GPI: 4, COV: 10, HB: 1, TIMING: 4}


def test_request_data_stream_of_one_group_and_stop():
    n, sent = make()
    gcs = Gcs()
    gcs.mav.request_data_stream_send(1, 1, common.MAV_DATA_STREAM_EXTRA3, 20, 1)  # COVERAGE_* group
    gcs.mav.request_data_stream_send(1, 1, common.MAV_DATA_STREAM_POSITION, 0, 0)  # stop
    gcs.send_to(n)
    gcs.parse(sent)
    assert run_1s(n, gcs, sent) == {LPN: 20, COV: 20, HB: 1, TIMING: 20}


@pytest.mark.parametrize("rate_hz", [3, 7, 200])
def test_request_data_stream_at_a_rate_that_does_not_divide_the_base_is_refused(rate_hz):
    n, sent = make()
    gcs = Gcs()
    gcs.mav.request_data_stream_send(1, 1, common.MAV_DATA_STREAM_ALL, rate_hz, 1)
    gcs.send_to(n)
    (st,) = of(gcs.parse(sent), "STATUSTEXT")
    assert f"{rate_hz} Hz does not divide" in st.text
    assert run_1s(n, gcs, sent) == {LPN: 20, GPI: 5, COV: 10, HB: 1, TIMING: 1}


def test_request_data_stream_for_another_system_is_ignored():
    n, sent = make()
    gcs = Gcs()
    gcs.mav.request_data_stream_send(2, 1, common.MAV_DATA_STREAM_ALL, 10, 1)
    gcs.send_to(n)
    assert gcs.parse(sent) == [] and run_1s(n, gcs, sent)[GPI] == 5


# ------------------------------------------------------------------ addressing, REQUEST_MESSAGE
@pytest.mark.parametrize("target", [(0, 0), (0, 1), (0, 50)])
def test_a_broadcast_command_is_answered_by_every_robot_to_its_sender(target):
    # target_system 0 is a network broadcast: every system processes it (MAVLink routing)
    a, sent_a = make(1)
    b, sent_b = make(2)
    gcs = Gcs()
    gcs.mav.command_long_send(*target, common.MAV_CMD_SET_MESSAGE_INTERVAL, 0, GPI, 100_000, 0, 0, 0, 0, 0)
    gcs.send_to(a, b)
    for sysid, sent in ((1, sent_a), (2, sent_b)):
        (ack,) = of(gcs.parse(sent), "COMMAND_ACK")
        assert ack.get_srcSystem() == sysid and ack.result == common.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    assert run_1s(a, gcs, sent_a)[GPI] == 10 and run_1s(b, gcs, sent_b)[GPI] == 10


@pytest.mark.parametrize("target", [(2, 0), (1, 50)])
def test_a_command_for_another_system_or_component_is_not_answered(target):
    n, sent = make(1)
    gcs = Gcs()
    gcs.mav.command_long_send(*target, common.MAV_CMD_SET_MESSAGE_INTERVAL, 0, GPI, 100_000, 0, 0, 0, 0, 0)
    gcs.mav.command_long_send(*target, common.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)
    gcs.send_to(n)
    assert gcs.parse(sent) == [] and run_1s(n, gcs, sent)[GPI] == 5


def test_request_message_sends_a_streamed_message_or_its_interval_once_after_the_ack():
    n, sent = make()
    gcs = Gcs()
    gcs.mav.command_long_send(1, 1, common.MAV_CMD_REQUEST_MESSAGE, 0, GPI, 0, 0, 0, 0, 0, 0)
    gcs.mav.command_int_send(1, 1, 0, common.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                             common.MAVLINK_MSG_ID_MESSAGE_INTERVAL, LPN, 0, 0, 0, 0, 0)  # fmt: skip
    gcs.send_to(n)
    msgs = gcs.parse(sent)
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "GLOBAL_POSITION_INT", "COMMAND_ACK", "MESSAGE_INTERVAL"]
    assert all(m.result == common.MAV_RESULT_ACCEPTED for m in of(msgs, "COMMAND_ACK"))
    assert (msgs[3].message_id, msgs[3].interval_us) == (LPN, 50_000)
