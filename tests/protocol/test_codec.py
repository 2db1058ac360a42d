"""The receive path: every valid frame out, every hostile byte counted, nothing raised."""

from __future__ import annotations

import numpy as np
import pytest

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint, wire_index

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT


def frames_of(n: int = 20, sysid: int = 3) -> list[bytes]:
    out: list[bytes] = []
    mav = endpoint(sysid, 1, out.append)
    for k in range(n):
        if k % 3 == 0:
            mav.heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 4)
        elif k % 3 == 1:
            mav.local_position_ned_send(k * 10, 0.5 * k, -0.25 * k, 0.0, 0.1, 0.0, 0.0)
        else:
            mav.coverage_state_send(k, 1.0, 2.0, 1.5, 2.5, 3.0, 0.125, 0.1, -0.1, 0.0, 0.0, 7, 2, 8, 6, 1)
    return out


def test_valid_frames_decode_like_pymavlink():
    frames = frames_of()
    r = FrameReader(wanted=(LPN, COV, HB))
    got = [f for fr in frames for f in r.feed(fr)]
    assert len(got) == len(frames) and r.frames_bad == 0
    ref = mavlink.MAVLink(None)
    for f, raw in zip(got, frames, strict=True):
        m = ref.decode(bytearray(raw))
        assert f.msgid == m.get_msgId() and f.sysid == 3 and f.raw == raw
        for name in m.get_fieldnames():
            assert f.fields[wire_index(type(m), name)] == pytest.approx(getattr(m, name))


def test_a_stream_split_anywhere_gives_the_same_frames():
    stream = b"".join(frames_of())
    whole = FrameReader(wanted=(LPN,)).feed(stream)
    rng = np.random.default_rng(4)
    r = FrameReader(wanted=(LPN,))
    got = []
    i = 0
    while i < len(stream):
        j = i + int(rng.integers(1, 40))
        got += r.feed(stream[i:j])
        i = j
    assert [f.raw for f in got] == [f.raw for f in whole] and len(whole) == 20


def test_every_single_bit_flip_is_rejected_and_the_next_frame_survives():
    good = frames_of(2)
    for frame in (good[0], good[1]):
        for bit in range(8 * 10 + 8, 8 * len(frame)):  # payload and CRC bits
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            r = FrameReader(wanted=(LPN, HB))
            out = r.feed(bytes(bad) + good[1])
            assert [f.raw for f in out] == [good[1]], bit
            assert r.frames_bad >= 1


def test_garbage_truncation_and_unknown_ids_never_raise():
    rng = np.random.default_rng(7)
    good = frames_of(30)
    r = FrameReader(wanted=(LPN, COV, HB))
    n_ok = 0
    for k, fr in enumerate(good):
        junk = rng.integers(0, 256, int(rng.integers(0, 60)), dtype=np.uint8).tobytes()
        if k % 5 == 0:
            junk += b"\xfd" + bytes([200, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00])  # unknown id 12345, truncated
        if k % 7 == 0:
            junk += fr[: len(fr) // 2]  # a truncated copy
        n_ok += len(r.feed(junk + fr))
    assert n_ok >= len(good) - 3  # a junk prefix can swallow a frame only by containing STX
    assert r.frames_ok == n_ok


def test_unknown_incompatibility_flags_are_dropped():
    fr = bytearray(frames_of(2)[1])
    fr[2] = 0x02
    r = FrameReader(wanted=(LPN,))
    assert r.feed(bytes(fr)) == [] and r.frames_bad == 1


def test_truncated_mavlink2_payloads_are_zero_extended():
    # MAVLink 2 trims trailing zero bytes: a position of (0, 0, 0) sends a short payload
    out: list[bytes] = []
    endpoint(1, 1, out.append).local_position_ned_send(5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    (f,) = FrameReader(wanted=(LPN,)).feed(out[0])
    assert out[0][1] < mavlink.MAVLink_local_position_ned_message.unpacker.size
    assert f.fields == (5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_skip_unwanted_drops_by_header_without_decoding():
    frames = frames_of(9)
    r = FrameReader(wanted=(LPN,), skip_unwanted=True)
    got = [f for fr in frames for f in r.feed(fr)]
    assert {f.msgid for f in got} == {LPN} and r.skipped == 6


def test_encoder_writes_exactly_pymavlinks_bytes():
    from protocol.codec import Encoder

    rng = np.random.default_rng(11)
    ours: list[bytes] = []
    theirs: list[bytes] = []
    fast = endpoint(7, 1, ours.append)
    ref = endpoint(7, 1, theirs.append)
    encoders = {cls: Encoder(fast, cls) for cls in (mavlink.MAVLink_local_position_ned_message,
                                                     mavlink.MAVLink_coverage_state_message,
                                                     mavlink.MAVLink_global_position_int_message,
                                                     mavlink.MAVLink_heartbeat_message)}  # fmt: skip
    for k in range(300):
        cls = list(encoders)[k % len(encoders)]
        vals = []
        for name, fmt in zip(cls.ordered_fieldnames, cls.unpacker.format[1:], strict=False):
            if fmt == "f":
                vals.append(float(np.float32(rng.normal())) if k % 5 else 0.0)
            else:
                vals.append(int(rng.integers(0, 100)) if k % 7 else 0)
        encoders[cls].send(*vals)
        wire = list(cls.ordered_fieldnames)
        ref.send(cls(*[vals[wire.index(f)] for f in cls.fieldnames]))
        assert ours[-1] == theirs[-1], (cls.msgname, k)
    assert fast.seq == ref.seq


def test_the_firmwares_encoded_messages_take_declaration_order_on_the_wire():
    # The node passes values in declaration order to Encoder (which wants wire order):
    # that is only right while the two orders agree for the messages it streams.
    for cls in (mavlink.MAVLink_local_position_ned_message, mavlink.MAVLink_global_position_int_message,
                mavlink.MAVLink_coverage_state_message):  # fmt: skip
        assert list(cls.fieldnames) == list(cls.ordered_fieldnames), cls.msgname


def test_an_endpoint_on_a_shared_sequence_counter_reads_and_advances_its_slot():
    from protocol.codec import Encoder

    # Given two endpoints whose sequence numbers are slots of one uint8 array
    sent: list[bytes] = []
    seqs = np.array([0, 0], dtype=np.uint8)
    a = endpoint(2, 1, sent.append, seqs, 0)
    b = endpoint(2, 25, sent.append, seqs, 1)
    seqs[0] = 254  # as a compiled sender would leave it
    # When pymavlink and the Encoder send on the first
    a.heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 4)
    Encoder(a, mavlink.MAVLink_local_position_ned_message).send(1, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    a.heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 4)
    # Then their frames carry 254, 255, 0 from the array, the array advanced, the other slot not
    assert [f.seq for fr in sent for f in FrameReader().feed(fr)] == [254, 255, 0]
    assert seqs.tolist() == [1, 0] and a.seq == 1 and b.seq == 0
    # ...and a counter that is not a uint8 array is refused
    with pytest.raises(ValueError, match="uint8"):
        endpoint(2, 1, sent.append, np.zeros(2, dtype=np.int64), 0)
