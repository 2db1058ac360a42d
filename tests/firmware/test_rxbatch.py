"""The batched receive (firmware/rxbatch.py, comms.rx_batch) against each robot's own radio_in:
the same records and the same bytes sent, frames handed back in order, nothing allocated."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import firmware
from firmware.control import MODE_NAMES
from firmware.node import FirmwareNode, Mission
from firmware.rxbatch import BatchReceiver
from firmware.state import new_records
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, endpoint

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
N = 4  # robots 1..4 receive; robots 5..9 and the ground station (255) only send
GCS_SYSID = 255


def _swarm(batched: bool) -> tuple[list[FirmwareNode], list[list[bytes]], np.ndarray | None]:
    """Robots 1..4 (Lloyd), each with the list of what it sent; batched: records in one array."""
    sent: list[list[bytes]] = [[] for _ in range(N)]
    lloyd = {"CTL_MODE": MODE_NAMES.index("lloyd")}
    nodes = [FirmwareNode(i + 1, Mission(SQUARE), sent[i].append, lloyd) for i in range(N)]
    if not batched:
        return nodes, sent, None
    records = new_records(nodes[0].records.dtype, N)
    for j, nd in enumerate(nodes):
        nd.adopt_record(records, j)
    return nodes, sent, records


class _Air:
    """Frames of senders 5..9 (positions, centroids, heartbeats) and of a ground station."""

    def __init__(self) -> None:
        self.out: list[bytes] = []
        self.pos = {s: endpoint(s, 1, self.out.append) for s in range(5, 10)}
        self.cov = {s: endpoint(s, COVERAGE_COMPID, self.out.append) for s in range(5, 10)}
        self.gcs = endpoint(GCS_SYSID, mavlink.MAV_COMP_ID_MISSIONPLANNER, self.out.append)

    def take(self) -> bytes:
        data = b"".join(self.out)
        self.out.clear()
        return data


def _ticks(seed: int = 3) -> list[tuple[int, list[tuple[int, bytes]]]]:
    """40 base ticks of (robot index, datagram) in arrival order: neighbours' positions and
    centroids, heartbeats, damaged and random bytes, and the ground station's PARAM and
    command traffic, including, in one tick, a PARAM_SET of CTL_MODE to SCAT for robot 2
    followed by a second datagram for it with centroids (which only SCAT takes)."""
    rng = np.random.default_rng(seed)
    air = _Air()
    ticks = []
    for k in range(40):
        t = 10_000 * k
        due = []
        for i in range(N):
            for s in rng.choice(np.arange(5, 10), 3, replace=False).tolist():
                air.pos[s].local_position_ned_send(
                    1, *rng.normal(0, 1.5, 2).tolist(), 0.0, 0.1, -0.1, 0.0
                )
                cx, cy = rng.normal(0, 1.5, 2).tolist()
                air.cov[s].coverage_state_send(1, 0.0, 0.0, cx, cy, 1.0, 0.1, 0, 0, 0, 0, 0, 0, 1,
                                               0, mavlink.COVERAGE_STATE_FLAGS_VALID)  # fmt: skip
            if k % 7 == i:
                air.pos[5].heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, 8, 0, 0, 4)
            data = bytearray(air.take())
            if rng.random() < 0.2:
                data[int(rng.integers(0, len(data)))] ^= 0x10  # a flipped bit: one frame lost
            if rng.random() < 0.1:
                data = rng.integers(0, 256, 30, dtype=np.uint8).tobytes() + bytes(data)
            due.append((i, bytes(data)))
        if k == 5:
            air.gcs.param_request_read_send(1, 1, b"CTL_VMAX", -1)
            due.insert(1, (0, air.take()))
        if k == 9:
            air.gcs.param_request_list_send(3, 1)
            air.gcs.param_set_send(4, 1, b"NBR_FD_K", 8.0, mavlink.MAV_PARAM_TYPE_REAL32)
            due.append((2, air.take()))
            air.gcs.param_set_send(4, 1, b"NBR_FD_K", 8.0, mavlink.MAV_PARAM_TYPE_REAL32)
            due.append((3, air.take()))
        if k == 12:
            air.gcs.param_set_send(
                2, 1, b"CTL_MODE", float(MODE_NAMES.index("scat")), mavlink.MAV_PARAM_TYPE_REAL32
            )
            due.insert(0, (1, air.take()))  # robot 2 switches to SCAT in its first datagram...
            air.cov[6].coverage_state_send(1, 0.0, 0.0, 0.75, -0.5, 1.0, 0.1, 0, 0, 0, 0, 0, 0, 1,
                                           0, mavlink.COVERAGE_STATE_FLAGS_VALID)  # fmt: skip
            due.append((1, air.take()))  # ...and its second datagram of the tick has a centroid
        if k == 20:
            air.gcs.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                      mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000, 0, 0, 0,
                                      0, 0)  # fmt: skip
            due.append((0, air.take()))
        ticks.append((t, due))
    return ticks


def _run(batched: bool, joined: bool = False) -> tuple[list[FirmwareNode], list[list[bytes]],
                                                      list[int]]:  # fmt: skip
    """The ticks of _ticks, robot by robot (radio_in) or batched. ``joined``: each robot's
    datagrams of a tick joined into one (as the lockstep's network delivers them), batched as
    one buffer with offsets (deliver_spans) in which robot j is receiver ROBOT_AT[j] among
    receivers that the batch does not take (they hear bytes too), and robot 4's row has no
    node in the batch (its datagram goes to its own radio_in); else batched one datagram
    each (deliver). Returns the nodes, what each sent, and per tick the datagrams that needed
    Python after the compiled call."""
    nodes, sent, records = _swarm(batched)
    rx = BatchReceiver(records, [*nodes[:3], None] if joined else nodes) if batched else None
    robot_at = np.array([1, 3, 4, 7], dtype=np.int64)
    owed: list[int] = []
    for t, due in _ticks():
        if joined:
            per_robot: dict[int, bytes] = {}
            for i, data in due:
                per_robot[i] = per_robot.get(i, b"") + data
            due = sorted(per_robot.items())
        if rx is None:
            for i, data in due:
                nodes[i].radio_in(t, data)
        elif not joined:
            owed.append(rx.deliver(t, [i for i, _ in due], [d for _, d in due]))
            for e, (_, data) in enumerate(due):
                rx.hand_back(t, e, data)
        else:
            parts = [bytes([0xFD, 9, k]) * (k % 3) for k in range(9)]  # others' bytes (or none)
            for i, data in due:
                parts[robot_at[i]] = data
            starts = np.cumsum([0, *map(len, parts)]).astype(np.int64)
            owed.append(rx.deliver_spans(t, b"".join(parts), starts, robot_at))
            e = 0
            for i, data in due:
                if i == 3:
                    nodes[3].radio_in(t, data)
                    continue
                rx.hand_back(t, e, data)
                e += 1
        for nd in nodes:
            nd.tick(t)  # the task table: PARAM answers (service.pace), telemetry
    return nodes, sent, owed


def test_batched_and_per_robot_receive_leave_identical_records_and_send_identical_bytes():
    # Given four robots run twice over the same 40 ticks of datagrams (positions, centroids,
    # damage, PARAM and command traffic): once robot by robot, once in one compiled call a tick
    per, per_sent, _unused = _run(False)
    bat, bat_sent, owed = _run(True)
    # Then every robot's record is the same, byte for byte (table, counters, configuration)
    for a, b in zip(per, bat, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid
        assert a.params.values.tolist() == b.params.values.tolist(), a.sysid
    # And each robot sent the same frames in the same order (PARAM_VALUE and COMMAND_ACK included)
    for a, b in zip(per_sent, bat_sent, strict=True):
        assert a == b
    answers = [f for f in bat_sent[2] if f[7] == mavlink.MAVLINK_MSG_ID_PARAM_VALUE]
    assert len(answers) >= 30  # robot 3 streams its parameter list from tick 9 on (service.pace)
    # And the traffic did reach the services: robot 4's detector gain, robot 2's law, which
    # takes neighbours' centroids from then on (robot 1, on Lloyd, never does)
    assert bat[3].fd["k"] == np.float32(8.0) and bat[1].mode == MODE_NAMES.index("scat")
    assert np.all(bat[1].nbr_cen[: bat[1].n_nbr] != 0.0) and np.all(bat[0].nbr_cen == 0.0)
    # And the compiled call handed frames back on the ticks with ground-station traffic only
    assert [k for k, n in enumerate(owed) if n] == [5, 9, 12, 20]


def test_the_fanout_buffer_and_offsets_give_the_records_and_bytes_of_each_robots_radio_in():
    # Given four robots run twice over the same 40 ticks, each robot's datagrams of a tick joined
    per, per_sent, _unused = _run(False, joined=True)
    # When one run hands the batch the tick's deliveries as one buffer with offsets (other
    # receivers' bytes in between, one robot's row without a node)
    bat, bat_sent, owed = _run(True, joined=True)
    # Then every record and every frame sent is what each robot's own radio_in gives
    for a, b in zip(per, bat, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid
    for a, b in zip(per_sent, bat_sent, strict=True):
        assert a == b
    assert bat[1].mode == MODE_NAMES.index("scat") and bat[3].fd["k"] == np.float32(8.0)
    # And the compiled call handed frames back on the ticks with the taken robots' PARAM traffic
    assert [k for k, n in enumerate(owed) if n] == [5, 9, 12, 20]


def test_a_robots_datagram_after_frames_handed_back_waits_for_them():
    # Given robot 1 with two datagrams in one call: a PARAM_SET of CTL_MODE to SCAT, then a centroid
    nodes, _, records = _swarm(True)
    air = _Air()
    air.pos[6].local_position_ned_send(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    nodes[0].radio_in(0, air.take())
    air.gcs.param_set_send(
        1, 1, b"CTL_MODE", float(MODE_NAMES.index("scat")), mavlink.MAV_PARAM_TYPE_REAL32
    )
    first = air.take()
    air.cov[6].coverage_state_send(1, 0.0, 0.0, 1.25, 0.5, 1.0, 0.1, 0, 0, 0, 0, 0, 0, 1, 0, 1)
    second = air.take()
    rx = BatchReceiver(records, nodes)
    # When the batch delivers both
    assert rx.deliver(10_000, [0, 0], [first, second]) == 2
    # Then the first handed its frame back and the second was left alone, the table untouched
    assert rx.n_pend[:2].tolist() == [1, -1] and nodes[0].nbr_cen[0].tolist() == [0.0, 0.0]
    # And handed back in order, the law switches first, then the centroid is taken
    rx.hand_back(10_000, 0, first)
    assert nodes[0].mode == MODE_NAMES.index("scat")
    rx.hand_back(10_000, 1, second)
    assert nodes[0].nbr_cen[0].tolist() == [1.25, 0.5] and not rx.blocked.any()


def test_a_receiver_refuses_a_row_its_node_does_not_run_on():
    # Given two robots whose records are separate arrays
    nodes, _, _ = _swarm(False)
    shared = new_records(nodes[0].records.dtype, 2)
    # Then a batch on a third array is refused: its kernel would write memory no node reads
    with pytest.raises(ValueError, match="row 0"):
        BatchReceiver(shared, nodes[:2])


# ---------------------------------------------------------------- allocation-free
_ALLOC_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from numba import njit
    from numba.core.runtime import rtsys
    sys.path.insert(0, {root!r})
    from firmware.comms import rx_batch, rx_spans
    from firmware.node import CRC_EXTRA, RX_WANTS
    from firmware.rxbatch import BatchReceiver
    from protocol.scan import SHIFT
    from tests.firmware.test_rxbatch import _run, _ticks

    @njit(cache=False)
    def batch_loop(n, rx_args):
        s = 0
        for _ in range(n):
            s += rx_batch(*rx_args)
        return s

    @njit(cache=False)
    def spans_loop(n, rx_args):
        s = 0
        for _ in range(n):
            s += rx_spans(*rx_args)[1]
        return s

    @njit(cache=False)
    def allocating_loop(n, rx_args):  # the negative control: the same call plus one new array
        s = 0
        for _ in range(n):
            s += rx_batch(*rx_args) + np.empty(4, dtype=np.int64).shape[0]
        return s

    def allocs(fn, *args):
        s0 = rtsys.get_allocation_stats()
        fn(*args)
        return rtsys.get_allocation_stats().alloc - s0.alloc

    nodes, _, _ = _run(True)  # four robots after 40 ticks: tables full, law switched
    rx = BatchReceiver(nodes[0].records, nodes)
    t, due = _ticks()[12]  # a tick with a PARAM_SET handed back and a datagram left alone
    m = len(due)
    rx.rows[:m] = [i for i, _ in due]
    ends = np.cumsum([len(d) for _, d in due])
    rx.ends[:m] = ends
    buf = np.frombuffer(b"".join(d for _, d in due), dtype=np.uint8)
    args = (rx.records, m, rx.rows, buf, rx.ends, 10**7, CRC_EXTRA, RX_WANTS, rx.pending, rx.n_pend,
            rx.blocked, rx.pay, rx.u32, rx.f32, rx.pre, SHIFT)
    joined = [b"".join(d for i, d in due if i == j) for j in range(len(nodes))]  # one per robot
    starts = np.cumsum([0, *map(len, joined), 0]).astype(np.int64)  # receiver 4: nothing
    spans = (rx.records, rx.take, np.arange(len(nodes), dtype=np.int64), starts,
             np.frombuffer(b"".join(joined), dtype=np.uint8), rx.rows.copy(), 10**7, CRC_EXTRA,
             RX_WANTS, rx.pending.copy(), rx.n_pend.copy(), rx.blocked, rx.pay, rx.u32, rx.f32,
             rx.pre, SHIFT)  # its own rows and hand-back scratch: rx_batch's are read below
    out = {{}}
    for name, fn, a in (("batch", batch_loop, args), ("negative_control", allocating_loop, args),
                        ("spans", spans_loop, spans)):
        fn(1, a)
        # allocations inside compiled code: (1000 calls) - (1 call); the boundary's cancel out
        out[name] = allocs(fn, 1000, a) - allocs(fn, 1, a)
    out["spans_special"] = int(spans_loop(1, spans))
    out["special"] = int(batch_loop(1, args))
    out["n_pend"] = rx.n_pend[:m].tolist()
    print(json.dumps(out))
    """
)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_the_batched_receive_allocates_nothing():
    # Given a process with numba's allocation counters on, and one tick of datagrams for four
    # robots, with frames handed back and a datagram left for the per-robot path
    root = str(firmware.__path__[0]).rsplit(os.sep, 1)[0]
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    p = subprocess.run([sys.executable, "-c", _ALLOC_SCRIPT.format(root=root)], capture_output=True,
                       text=True, env=env, timeout=300, check=False)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    # Then the counters see the negative control allocate once per call...
    assert res["negative_control"] >= 999, res
    # ...and 1000 batched receives of that tick (the pending and deferred paths included)
    # allocate nothing in compiled code
    assert (
        res["special"] >= 2 and 1 in [k for k in res["n_pend"] if k > 0] and -1 in res["n_pend"]
    ), res
    assert res["batch"] == 0, res
    # ...and so do 1000 of that tick as the network's fan-out holds it (one buffer, offsets)
    assert res["spans_special"] >= 1 and res["spans"] == 0, res
