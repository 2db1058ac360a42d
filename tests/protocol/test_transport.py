"""The stream transports' framer (protocol/transport.py): TCP and serial bytes cut into the
frames a UDP datagram would have carried, MAVLink 1 included."""

from __future__ import annotations

import random
import socket
import time

import pytest

from firmware.companion import mavlink1_heartbeat
from protocol import mavlink_swarmcov as mavlink
from protocol.transport import Link, _StreamFramer
from tests.netutil import port_offset


def _heartbeat(sysid: int, seq: int, v1: bool) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                            mavlink.MAV_STATE_STANDBY, 3)  # fmt: skip
    return msg.pack(mav, force_mavlink1=v1)


def _position(sysid: int, seq: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    return mavlink.MAVLink_local_position_ned_message(1000 + seq, 1.5, -2.0, -3.0, 0.1, 0.2, 0.0).pack(mav)


def _feed_in_chunks(data: bytes, rng: random.Random) -> tuple[list[bytes], _StreamFramer]:
    framer = _StreamFramer()
    out: list[bytes] = []
    i = 0
    while i < len(data):
        k = rng.randint(1, 40)
        out += framer.feed(data[i : i + k])
        i += k
    return out, framer


def test_a_mavlink1_autopilot_stream_yields_its_heartbeats_whole():
    # Given a MAVLink 1 autopilot's heartbeats on a stream, read in chunks of 1-40 bytes
    frames = [_heartbeat(3, k, v1=True) for k in range(20)]
    assert all(f[0] == 0xFE for f in frames)
    for seed in range(5):
        got, framer = _feed_in_chunks(b"".join(frames), random.Random(seed))
        # Then every frame comes out whole, in order, and the companion recognises it
        assert got == frames
        assert framer.dropped == 0
        assert all(mavlink1_heartbeat(f, 3) for f in got)


def test_mixed_mavlink1_and_2_frames_with_junk_come_out_in_order():
    # Given MAVLink 2 and 1 frames interleaved with junk bytes (none of them a start byte)
    rng = random.Random(7)
    frames, parts, junk = [], [], 0
    for k in range(60):
        f = _position(2, k) if k % 3 else _heartbeat(2, k, v1=k % 2 == 0)
        frames.append(f)
        pad = bytes(rng.choice([0x00, 0x55, 0xAA, 0x10]) for _ in range(rng.randint(0, 5)))
        junk += len(pad)
        parts += [pad, f]
    got, framer = _feed_in_chunks(b"".join(parts), rng)
    # Then the frames are exactly those sent, and only the junk was dropped
    assert got == frames
    assert framer.dropped == junk


def test_a_stray_mavlink1_start_byte_does_not_swallow_the_next_frame():
    # Given a 0xFE byte whose would-be length covers the MAVLink 2 frame after it
    f2 = _position(4, 1)
    stray = bytes([0xFE, 30, 0, 0, 0, 0])
    framer = _StreamFramer()
    got = framer.feed(stray + f2 + bytes(40))
    # Then its CRC fails, it is dropped byte by byte, and the real frame is cut whole
    assert f2 in got
    assert framer.dropped >= len(stray)


def test_a_mavlink1_frame_with_a_bad_crc_is_dropped():
    # Given a MAVLink 1 heartbeat whose CRC byte is damaged, then a good one
    good = _heartbeat(5, 2, v1=True)
    bad = bytearray(_heartbeat(5, 1, v1=True))
    bad[-1] ^= 0xFF
    framer = _StreamFramer()
    got = framer.feed(bytes(bad) + good)
    # Then only the good one comes out
    assert got == [good]
    assert framer.dropped == len(bad)


@pytest.mark.realtime
def test_a_tcp_link_delivers_a_mavlink1_heartbeat_to_the_reader():
    # Given a TCP link on loopback and a MAVLink 1 autopilot writing heartbeats to it
    port = 14550 + port_offset(24000)  # TCP 38550 (+ SWARMCOV_TEST_PORT_SHIFT)
    server = Link(f"tcpin:127.0.0.1:{port}")
    try:
        client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        try:
            hb = _heartbeat(6, 9, v1=True)
            client.sendall(hb[:5])
            client.sendall(hb[5:] + _position(6, 10))
            got: list[bytes] = []
            end = time.monotonic() + 3.0
            while len(got) < 2 and time.monotonic() < end:
                got += server.recv_all()
                time.sleep(0.01)
        finally:
            client.close()
    finally:
        server.close()
    # Then the reader gets the MAVLink 1 heartbeat whole, then the MAVLink 2 frame
    assert got[:2] == [hb, _position(6, 10)]
    assert mavlink1_heartbeat(got[0], 6)
