"""The compiled frame walk against a plain reference walk with the same rules."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from protocol.scan import SCAN_COUNTS, SHIFT, crc_extra_table, scan


def _reference(buf: bytes, stream: bool) -> tuple[list[int], int]:
    """Frame starts by the MAVLink rule: after a frame that does not check, the next byte."""
    extra = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}
    starts, i, n = [], 0, len(buf)
    while i < n:
        if buf[i] != 0xFD:
            i += 1
            continue
        if n - i < 12:
            return starts, (i if stream else n)
        plen, iflags = buf[i + 1], buf[i + 2]
        flen = 12 + plen + (13 if iflags == 1 else 0)
        if iflags > 1:
            i += 1
            continue
        if n - i < flen:
            if stream:
                return starts, i
            i += 1
            continue
        mid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        end = i + 10 + plen
        if mid not in extra:
            i += 1
            continue
        c = mavlink.x25crc(buf[i + 1 : end])
        c.accumulate(bytes([extra[mid]]))
        if c.crc != buf[end] | buf[end + 1] << 8:
            i += 1
            continue
        starts.append(i)
        i += flen
    return starts, n


def _frames() -> list[bytes]:
    out: list[bytes] = []
    m = endpoint(7, 1, out.append)
    m.local_position_ned_send(1, 1.0, 2.0, 0.0, 0.1, 0.0, 0.0)
    m.heartbeat_send(10, 8, 0, 0, 4)
    m.coverage_state_send(1, 0.0, 0.0, 1.0, 1.0, 3.0, 0.1, 0, 0, 0, 0, 0, 1, 0, 1, 1)
    m.param_value_send(b"CTL_VMAX", 2.0, 9, 30, 2)
    return out


_PIECES = st.one_of(
    st.sampled_from(_frames()),
    st.binary(max_size=40),
    st.sampled_from([bytes.fromhex("fdff00"), bytes.fromhex("fd140000000000000000"), b"\xfd" * 12]),
    st.builds(lambda f, k, b: f[:k] + bytes([b]) + f[k + 1 :], st.sampled_from(_frames()),
              st.integers(0, 30), st.integers(0, 255)),  # fmt: skip
    st.builds(lambda f, k: f[:k], st.sampled_from(_frames()), st.integers(0, 40)),
)


@settings(max_examples=300, deadline=None)
@given(pieces=st.lists(_PIECES, max_size=12), stream=st.booleans())
def test_the_compiled_walk_finds_exactly_the_frames_of_the_reference(pieces, stream):
    # Given any mix of valid, damaged, cut and random pieces in one buffer
    buf = b"".join(pieces)
    out = np.zeros((len(buf) // 12 + 1, 3), dtype=np.int64)
    found, keep = scan(np.frombuffer(buf, np.uint8), crc_extra_table(), stream, out,
                       np.zeros(SCAN_COUNTS, np.int64), np.zeros(len(buf) + 1, np.int64), SHIFT)  # fmt: skip
    # Then it finds the same frame starts, and keeps the same incomplete tail of a stream
    assert (out[:found, 0].tolist(), keep) == _reference(buf, stream)


def test_a_stream_reader_resyncs_byte_by_byte_and_a_datagram_reader_holds_nothing():
    # Given a cut frame then a whole one, fed one byte at a time to a stream reader
    a, b = _frames()[0], _frames()[1]
    r = FrameReader(wanted=(mavlink.MAVLINK_MSG_ID_HEARTBEAT,))
    got = [f for k in range(len(a[:15] + b)) for f in r.feed((a[:15] + b)[k : k + 1])]
    # Then the stream reader finds the whole frame once its claimed bytes have arrived
    assert [f.msgid for f in got] == [mavlink.MAVLINK_MSG_ID_HEARTBEAT]
    # And a datagram reader given the cut frame keeps nothing, so the next datagram is read at once
    d = FrameReader(wanted=(mavlink.MAVLINK_MSG_ID_HEARTBEAT,), datagram=True)
    assert d.feed(a[:15]) == [] and [f.msgid for f in d.feed(b)] == [mavlink.MAVLINK_MSG_ID_HEARTBEAT]
