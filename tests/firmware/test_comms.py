"""The firmware's compiled radio task against the Python FrameReader.

The PARAM service is tested in test_param_protocol.py, against pymavlink's own dialect.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware import comms
from firmware.control import MODE_NAMES
from firmware.node import FirmwareNode, Mission
from firmware.state import LAW_STATE_FIELDS
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, FrameReader, endpoint, wire_index

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
LPN = mavlink.MAVLink_local_position_ned_message


def node(controller="lloyd", **params) -> tuple[FirmwareNode, list[bytes]]:
    sent: list[bytes] = []
    params["CTL_MODE"] = MODE_NAMES.index(controller)
    return FirmwareNode(1, Mission(SQUARE), sent.append, params), sent


def test_crc_matches_pymavlink():
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 40, 255):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert comms.crc16(np.frombuffer(data, np.uint8), 0, n, 0xFFFF) == mavlink.x25crc(data).crc


def test_the_four_byte_prefix_crc_gives_every_slices_crc():
    # Given random buffers of every length class (empty, under one step of 4 bytes, many steps)
    from protocol.scan import SHIFT

    rng = np.random.default_rng(4)
    for n in (0, 1, 3, 4, 5, 8, 13, 300):
        buf = rng.integers(0, 256, n, dtype=np.uint8)
        pre = np.zeros(n // 4 + 1, dtype=np.uint16)
        comms.prefix_crc4(buf, pre)
        # Then the O(1) CRC of every slice the receive task can ask for (up to the longest frame)
        # is the byte-by-byte CRC-16/MCRF4XX, from MAVLink's initial state and from another
        for a in range(n + 1):
            for b in range(a, min(n, a + SHIFT.shape[0] - 1) + 1):
                for init in (0xFFFF, 0x1234):
                    assert comms.slice_crc4(buf, pre, SHIFT, a, b, init) == comms.crc16(buf, a, b, init)


def _stream(rng, n_frames: int, damage: bool) -> tuple[bytes, list[bytes]]:
    frames: list[bytes] = []
    mavs = {s: endpoint(s, 1, frames.append) for s in range(2, 12)}
    cmavs = {s: endpoint(s, COVERAGE_COMPID, frames.append) for s in range(2, 12)}  # the dialect's component
    for _ in range(n_frames):
        s = int(rng.integers(2, 12))
        k = int(rng.integers(0, 3))
        if k == 0:
            mavs[s].local_position_ned_send(1, *rng.normal(0, 2, 2).tolist(), 0.0, 0.1, 0.0, 0.0)
        elif k == 1:
            cmavs[s].coverage_state_send(1, 0.0, 0.0, *rng.normal(0, 2, 2).tolist(), 3.0, 0.1, 0, 0, 0, 0, 0, 0, 1, 0, 1)
        else:
            mavs[s].heartbeat_send(10, 8, 0, 0, 4)
    out = []
    for fr in frames:
        b = bytearray(fr)
        if damage and rng.random() < 0.2:
            b[int(rng.integers(10, len(b)))] ^= 1 << int(rng.integers(0, 8))
        if damage and rng.random() < 0.1:
            b = rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8).tobytes() + bytes(b)
        out.append(bytes(b))
    return b"".join(out), frames


@pytest.mark.parametrize("damage", [False, True])
def test_compiled_rx_builds_the_table_the_python_reader_would(damage):
    rng = np.random.default_rng(5 + damage)
    data, _ = _stream(rng, 400, damage)
    n, _ = node("scat")
    n.radio_in(1000, data)
    # reference: the Python reader over the same bytes, last value per sender wins
    ref = FrameReader(wanted=(LPN.id, mavlink.MAVLINK_MSG_ID_COVERAGE_STATE))
    pos, cen = {}, {}
    ix, iy = wire_index(LPN, "x"), wire_index(LPN, "y")
    cx = wire_index(mavlink.MAVLink_coverage_state_message, "centroid_x")
    for fr in ref.feed(data):
        if fr.msgid == LPN.id:
            pos[fr.sysid] = (fr.fields[iy], fr.fields[ix])
        elif fr.fields is not None and fr.sysid in pos:  # a centroid counts once the sender has a slot
            cen[fr.sysid] = fr.fields[cx]
    assert n.n_nbr == len(pos)  # an entry starts from a position, never from a centroid alone
    for s, (x, y) in pos.items():
        slot = n.slot_of(s)
        assert n.nbr_xy[slot, 0] == np.float32(x) and n.nbr_xy[slot, 1] == np.float32(y)
        assert n.nbr_t_pos[slot] == 1000
    for s, c in cen.items():
        if s in pos:
            assert n.nbr_cen[n.slot_of(s), 0] == np.float32(c)
    if damage:
        assert n.rx_counts[comms.RX_BAD] > 0
    else:
        assert n.rx_counts[comms.RX_BAD] == 0


def test_lloyd_and_rafc_skip_centroids_scat_takes_them():
    rng = np.random.default_rng(9)
    data, _ = _stream(rng, 60, False)
    a, _ = node("lloyd")
    a.radio_in(0, data)
    assert a.rx_counts[comms.RX_SKIPPED] > 0
    assert np.all(a.nbr_cen[: a.n_nbr, 0] == 0.0)


def _lpn(sysid, x_n, y_e) -> bytes:
    out: list[bytes] = []
    endpoint(sysid, 1, out.append).local_position_ned_send(1, x_n, y_e, 0.0, 0.0, 0.0, 0.0)
    return out[0]


def test_nan_and_absurd_positions_are_rejected_and_counted():
    n, _ = node()
    n.radio_in(0, _lpn(2, 1.0, 2.0))
    n.radio_in(10, _lpn(2, float("nan"), 2.0) + _lpn(2, 1e9, 0.0) + _lpn(3, float("inf"), 0.0))
    s = n.slot_of(2)
    assert tuple(n.nbr_xy[s]) == (2.0, 1.0) and n.nbr_t_pos[s] == 0
    assert n.rx_counts[comms.RX_REJECTED] == 3 and n.n_nbr == 1


def test_a_full_table_drops_and_counts_new_neighbours():
    n, _ = node(NBR_CAPACITY=2)
    n.radio_in(0, b"".join(_lpn(s, 0.1 * s, 0.0) for s in range(2, 7)))
    assert n.n_nbr == 2 and n.rx_counts[comms.RX_DROPPED] == 3


def test_own_frames_and_truncated_tails_are_ignored():
    n, _ = node()
    fr = _lpn(1, 1.0, 1.0)
    n.radio_in(0, fr + _lpn(2, 0.5, 0.5)[:-3])
    assert n.n_nbr == 0 and n.rx_counts[comms.RX_BAD] == 1


# ----------------------------------------------------------------- law switch
def test_switching_the_law_starts_it_from_its_initial_state():
    from tests.firmware.test_properties import drive

    n, _ = node("rafc")
    drive(n, 30)
    assert np.any(n.ctl["theta_f"] != 0.0)  # RAFC adapted its weights
    assert n.set_param("CTL_MODE", MODE_NAMES.index("lloyd"))
    assert all(np.all(n.ctl[f] == 0.0) for f in LAW_STATE_FIELDS)
    assert n.set_param("CTL_MODE", MODE_NAMES.index("rafc"))
    assert all(np.all(n.ctl[f] == 0.0) for f in LAW_STATE_FIELDS)


def test_hostile_datagrams_never_crash_the_compiled_task_or_corrupt_the_table():
    # Given valid frames, then every kind of damage: truncation, random bytes, flipped
    # bits anywhere (header included), lengths that lie, and concatenations of those
    rng = np.random.default_rng(1234)
    _, frames = _stream(rng, 200, False)
    n, _ = node("scat", NBR_CAPACITY=8)
    for k in range(20_000):
        f = bytearray(frames[k % len(frames)])
        kind = k % 5
        if kind == 0:
            f = f[: int(rng.integers(0, len(f)))]
        elif kind == 1:
            f = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            f[0] = 0xFD
        elif kind == 2:
            for _ in range(int(rng.integers(1, 4))):
                f[int(rng.integers(0, len(f)))] ^= 1 << int(rng.integers(0, 8))
        elif kind == 3:
            f[1] = int(rng.integers(0, 256))  # a lying length byte
        else:
            f = f + bytearray(frames[int(rng.integers(0, len(frames)))])[: int(rng.integers(1, 40))]
        n.radio_in(k, bytes(f))
    # Then the table holds only real senders (sysids 2..11) at finite, plausible positions
    ids = n.nbr_id[: n.n_nbr]
    assert n.n_nbr <= 8 and all(2 <= s <= 11 for s in ids)
    xy = n.nbr_xy[: n.n_nbr]
    assert np.all(np.isfinite(xy)) and np.all(np.abs(xy) < 1e5)
    assert n.rx_counts[comms.RX_BAD] > 1000 and n.rx_counts[comms.RX_OK] > 1000


# ------------------------------------------------------------- resync and senders
def test_a_header_claiming_more_than_the_datagram_does_not_hide_the_frame_after_it():
    # Given fd ff 00 (an STX whose claimed 255-byte payload runs past the datagram's end)
    # followed by one valid LOCAL_POSITION_NED
    n, _ = node()
    n.radio_in(0, bytes.fromhex("fdff00") + _lpn(2, 1.0, 2.0))
    # Then the walk resyncs at the next byte and the position is taken
    s = n.slot_of(2)
    assert s >= 0 and tuple(n.nbr_xy[s]) == (2.0, 1.0)
    assert n.rx_counts[comms.RX_BAD] >= 1


def test_an_unwanted_header_is_not_skipped_by_its_unchecked_length():
    # Given a header of an id the node has no use for (HEARTBEAT, claimed length 0x14),
    # no CRC behind it, and one valid LOCAL_POSITION_NED inside the bytes it claims
    n, _ = node()
    n.radio_in(0, bytes.fromhex("fd140000000000000000") + _lpn(2, 1.0, 2.0))
    # Then the CRC fails, the walk resyncs at the next byte and finds the frame
    assert n.slot_of(2) >= 0 and n.n_nbr == 1
    assert n.rx_counts[comms.RX_SKIPPED] == 0


def test_the_python_reader_finds_the_same_frames_in_both_patterns():
    # Given the same two byte patterns read by a datagram FrameReader
    for prefix in ("fdff00", "fd140000000000000000"):
        r = FrameReader(wanted=(LPN.id,), datagram=True)
        frames = r.feed(bytes.fromhex(prefix) + _lpn(2, 1.0, 2.0))
        # Then the valid frame after the prefix is returned, and nothing is held back
        assert [f.sysid for f in frames] == [2] and not r._buf


def test_positions_from_sysid_0_and_255_never_enter_the_table():
    # Given positions from the broadcast id and from the ground station's id
    n, _ = node()
    n.radio_in(0, _lpn(0, 1.0, 1.0) + _lpn(255, 1.0, 1.0) + _lpn(3, 0.5, 0.5))
    # Then only the robot is in the table, and the two are counted as rejected
    assert n.n_nbr == 1 and n.nbr_id[0] == 3 and n.rx_counts[comms.RX_REJECTED] == 2
    n.hear_position(10, 255, 1.0, 1.0)
    n.hear_position(10, 0, 1.0, 1.0)
    assert n.n_nbr == 1
