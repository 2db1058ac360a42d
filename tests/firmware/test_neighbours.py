"""The neighbour table: nearest first at capacity, spoofing, and the failure detector."""

from __future__ import annotations

import numpy as np

from firmware import comms
from firmware import control as C
from firmware.neighbours import NBR_DEAD, NBR_INVALID, NBR_LATE
from firmware.node import FirmwareNode, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, endpoint

SQUARE = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])


def _node(**params) -> FirmwareNode:
    n = FirmwareNode(1, Mission(SQUARE), lambda b: None, params)
    n.set_position(0, 0.0, 0.0)
    return n


def _lpn(sysid: int, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> bytes:
    out: list[bytes] = []
    endpoint(sysid, 1, out.append).local_position_ned_send(1, y, x, 0.0, vy, vx, 0.0)  # plane -> NED
    return out[0]


def test_at_capacity_a_nearer_newcomer_evicts_the_farthest():
    # Given a full table of two neighbours at 3 m and 4 m
    n = _node(NBR_CAPACITY=2)
    n.radio_in(0, _lpn(2, 3.0, 0.0) + _lpn(3, 4.0, 0.0))
    assert n.flags == 0 and n.n_nbr == 2
    # When a neighbour at 1 m is heard, then one at 4.5 m
    n.radio_in(10, _lpn(4, 1.0, 0.0) + _lpn(5, 4.5, 0.0))
    # Then the 1 m one took the 4 m one's slot, the 4.5 m one is refused, both counted
    assert sorted(n.nbr_id[: n.n_nbr].tolist()) == [2, 4] and n.slot_of(3) == -1
    assert n.rx_counts[comms.RX_EVICTED] == 1 and n.rx_counts[comms.RX_DROPPED] == 1
    # And the control step flags the full table
    n.control_now(20)
    assert n.flags & C.FLAG_TABLE_FULL


def test_spoofed_sysids_cannot_lock_real_neighbours_out():
    # Given 64 spoofed sysids that filled the table once, far away, then went quiet
    n = _node()
    n.radio_in(0, b"".join(_lpn(s, 4.9, 4.9) for s in range(100, 164)))
    assert n.n_nbr == 64
    # When real neighbours nearby are heard
    n.radio_in(10_000, b"".join(_lpn(s, 0.5 * s, 0.0) for s in range(2, 6)))
    # Then they are in the table (the farthest spoofers made room)
    assert all(n.slot_of(s) >= 0 for s in range(2, 6))
    # And spoofers as near as the real ones lose their slots once presumed dead
    m = _node(NBR_CAPACITY=4)
    m.radio_in(0, b"".join(_lpn(s, 0.1, 0.1) for s in range(100, 104)))
    t = 0
    while t < 6_000_000:  # longer than NBR_TIMEOUT_MS: never heard again
        t += 10_000
        m.control_now(t)
    m.radio_in(t, _lpn(2, 1.0, 1.0))
    assert m.slot_of(2) >= 0 and m.rx_counts[comms.RX_EVICTED] == 1


def _heard_every(n: FirmwareNode, sysid: int, period_us: int, until_us: int, t0: int = 0) -> int:
    t = t0
    while t < until_us:
        n.radio_in(t, _lpn(sysid, 1.0, 1.0))
        for k in range(period_us // 10_000):
            n.control_now(t + k * 10_000)
        t += period_us
    return t


def test_a_neighbour_silent_for_a_few_of_its_own_periods_is_presumed_dead_on_a_clean_link():
    # Given a neighbour heard every 50 ms for 3 s
    n = _node()
    t = _heard_every(n, 2, 50_000, 3_000_000)
    s = n.slot_of(2)
    # When it falls silent
    dead_at = None
    for k in range(200):
        n.control_now(t + k * 10_000)
        if n.nbr_state[s] == NBR_DEAD and dead_at is None:
            dead_at = k * 10_000
    # Then it is presumed dead after NBR_FD_K x 50 ms (300 ms), not the 5 s NBR_TIMEOUT_MS
    assert dead_at is not None and 250_000 <= dead_at <= 350_000
    assert n.rx_counts[comms.RX_PRESUMED_DEAD] == 1 and not n.use[s]
    # And heard again, it is alive at once
    n.radio_in(t + 3_000_000, _lpn(2, 1.0, 1.0))
    n.control_now(t + 3_000_000)
    assert n.use[s]


def test_a_neighbour_with_long_bursts_of_silence_is_given_longer():
    # Given a neighbour heard every 50 ms for 3 s, then silent for 1 s, five times over,
    # with the control step running throughout
    n = _node()
    t = 0
    for _ in range(5):
        t = _heard_every(n, 2, 50_000, t + 3_000_000, t0=t)
        for k in range(100):
            n.control_now(t + k * 10_000)
        t += 1_000_000
    s = n.slot_of(2)
    # Then only the first silence, before its history held a long gap, made it presumed dead
    assert n.rx_counts[comms.RX_PRESUMED_DEAD] == 1
    # And silent for 2.5 s now, it is late (extrapolated), not presumed dead
    last = int(n.nbr_t_pos[s])
    for k in range(250):
        n.control_now(last + k * 10_000)
    assert n.nbr_state[s] == NBR_LATE and n.rx_counts[comms.RX_PRESUMED_DEAD] == 1


def test_a_late_neighbour_is_extrapolated_from_its_velocity_for_a_bounded_time():
    # Given a neighbour moving east at 1 m/s, heard every 50 ms with some long gaps
    n = _node(NBR_FD_MIN_MS=3000)
    t = _heard_every(n, 2, 50_000, 1_000_000)
    n.radio_in(t, _lpn(2, 1.0, 1.0, vx=1.0))
    s = n.slot_of(2)
    # When it is late by 0.15 s, then by 2 s
    n.control_now(t + 150_000)
    x_015 = float(n.nbr_xy[s, 0])
    n.control_now(t + 2_000_000)
    x_2 = float(n.nbr_xy[s, 0])
    # Then the law sees it advanced by its velocity, at most NBR_EXTRAP_MS (0.2 s) worth
    assert abs(x_015 - 1.15) < 1e-5 and abs(x_2 - 1.2) < 1e-5
    # And heard again, the heard position is used
    n.radio_in(t + 2_000_000, _lpn(2, 3.0, 1.0))
    n.control_now(t + 2_000_000)
    assert n.nbr_xy[s, 0] == 3.0


def test_a_neighbour_that_reports_no_position_is_ignored_until_it_sends_one():
    # Given a neighbour in the table
    n = _node()
    n.radio_in(0, _lpn(2, 1.0, 1.0))
    s = n.slot_of(2)
    # When its COVERAGE_STATE says it has no position
    out: list[bytes] = []
    endpoint(2, COVERAGE_COMPID, out.append).coverage_state_send(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                                  mavlink.COVERAGE_STATE_FLAGS_NO_POSITION)  # fmt: skip
    n.radio_in(10_000, out[0])
    n.control_now(20_000)
    # Then the law does not use it; its next position makes it valid again
    assert n.nbr_state[s] == NBR_INVALID and not n.use[s]
    n.radio_in(30_000, _lpn(2, 1.0, 1.0))
    n.control_now(30_000)
    assert n.use[s]


def test_no_position_is_broadcast_before_the_first_fix_or_after_it_is_lost():
    # Given a node that has never had a position fix
    sent: list[bytes] = []
    n = FirmwareNode(1, Mission(SQUARE), sent.append, {})
    for k in range(100):
        n.tick(k * 10_000)
    from protocol.codec import FrameReader

    def ids() -> set[int]:
        return {f.msgid for f in FrameReader(datagram=True).feed(b"".join(sent))}

    # Then no LOCAL_POSITION_NED or GLOBAL_POSITION_INT went out (COVERAGE_STATE did)
    got = ids()
    assert mavlink.MAVLINK_MSG_ID_COVERAGE_STATE in got
    assert not got & {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
    # When it has a fix, it broadcasts; when the fix is older than 250 ms, it stops again
    for k in range(100, 200):
        n.set_position(k * 10_000, 0.0, 0.0)
        n.tick(k * 10_000)
    assert mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED in ids()
    sent.clear()
    for k in range(200, 300):
        n.tick(k * 10_000)
    lpn = [f for f in FrameReader(datagram=True).feed(b"".join(sent))
           if f.msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]  # fmt: skip
    assert len(lpn) <= 6  # the 250 ms after the last fix, at 20 Hz
