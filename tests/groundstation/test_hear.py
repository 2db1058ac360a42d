"""The compiled receive (GroundStation.hear) accounts for damaged datagrams exactly as the
frame reader plus the per-frame Python rules do: same tlog bytes, counts and reports."""

from __future__ import annotations

import pathlib
import struct

import numpy as np

from groundstation.station import FLIGHT_STATES, SITL_EPOCH_US, GroundStation, Mission, SenderStats
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint, wire_index

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
E_AT = wire_index(mavlink.MAVLink_coverage_state_message, "error")
FLAGS_AT = wire_index(mavlink.MAVLink_coverage_state_message, "flags")
FLIGHT_AT = wire_index(mavlink.MAVLink_coverage_state_message, "flight_state")


class Reference:
    """The station's receive as it was written per frame in Python: FrameReader's frames,
    SenderStats.update per sender, the COVERAGE_STATE rules, tlog records per frame."""

    def __init__(self, e_max: float) -> None:
        self.reader = FrameReader(wanted=(COV,), datagram=True)
        self.stats: dict[tuple[int, int], SenderStats] = {}
        self.reported_E: dict[int, float] = {}
        self.flight: dict[int, int] = {}
        self.flight_log: list[tuple[float, int, int]] = []
        self.rejected = 0
        self.tlog = bytearray()
        self.e_max = e_max

    def receive(self, t_us: int, data: bytes) -> None:
        for msgid, sysid, compid, seq, fields, raw in self.reader.feed(data):
            self.tlog += struct.pack(">Q", (SITL_EPOCH_US + t_us) & ~3) + raw
            self.stats.setdefault((sysid, compid), SenderStats()).update(seq)
            if msgid != COV:
                continue
            e = fields[E_AT]
            if not 1 <= sysid <= 254:
                self.rejected += 1
            elif not fields[FLAGS_AT] & mavlink.COVERAGE_STATE_FLAGS_VALID:
                self.reported_E.pop(sysid, None)
            elif 0.0 <= e <= self.e_max:
                self.reported_E[sysid] = e
            else:
                self.rejected += 1
                self.reported_E.pop(sysid, None)
            fs = fields[FLIGHT_AT]
            if 1 <= sysid <= 254 and fs != self.flight.get(sysid, 0):
                self.flight[sysid] = fs
                self.flight_log.append((round(t_us * 1e-6, 3), sysid, fs))


def _frames(rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` frames: COVERAGE_STATE (odd E values, invalid flags, sysid 0 and 255, trimmed
    payloads, changing flight states) and HEARTBEATs, from a few senders."""
    out: list[bytes] = []
    ids = [(s, c) for s in (0, 1, 2, 3, 7, 254, 255) for c in (1, 25, 191)]
    mavs = {(s, c): endpoint(s, c, out.append) for s, c in ids}
    keys = list(mavs)
    odd = (0.0, -1.0, float("nan"), float("inf"), 3.4e38, 1e-45, 0.5, 1e30)
    for _ in range(n):
        mav = mavs[keys[rng.integers(len(keys))]]
        if rng.random() < 0.2:
            jump = (-3, -2, -1, 0, 2, 5, 126, 127, 128, 129, 200)[rng.integers(11)]
            mav.seq = (mav.seq + jump) & 0xFF  # a duplicate, a gap (at the edges) or a late frame
        if rng.random() < 0.6:
            e = float(odd[rng.integers(len(odd))] if rng.random() < 0.3 else rng.random() * 5)
            flags = int(rng.integers(4))
            zeros = rng.random() < 0.3  # trailing zero fields: MAVLink 2 trims the payload
            flight = 0 if zeros else int(rng.integers(6))
            mav.coverage_state_send(1, 0, 0, 0, 0, 3.0, e, 0, 0, 0, 0, 0, 1, 0, 0,
                                    0 if zeros else flags, flight)
        else:
            mav.heartbeat_send(18, 8, 0, 0, 4)
    return out


def _damage(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    k = rng.random()
    if k < 0.2 and b:
        b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))  # a flipped bit
    elif k < 0.3:
        b = b[: rng.integers(len(b) + 1)]  # cut short
    elif k < 0.4:
        at = int(rng.integers(len(b) + 1))
        junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)
        b[at:at] = junk.tobytes()  # garbage
    elif k < 0.45:
        at = int(rng.integers(len(b) + 1))
        b[at:at] = b"\xfd" + rng.integers(0, 256, 11, dtype=np.uint8).tobytes()  # a false STX
    return bytes(b)


def _datagrams(seed: int, n: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    frames = _frames(rng, 4 * n)
    out, i = [], 0
    while i < len(frames):
        k = int(rng.integers(1, 9))
        out.append(_damage(rng, b"".join(frames[i : i + k])))
        i += k
    return out


def _check(gcs: GroundStation, ref: Reference, tlog: pathlib.Path) -> None:
    assert gcs.stats == ref.stats  # every count and the missing numbers
    assert gcs.reported_E == {k: ref.reported_E[k] for k in sorted(ref.reported_E)}
    assert gcs.E_reported() == float(sum(ref.reported_E[k] for k in sorted(ref.reported_E)))
    assert gcs.rejected_reports == ref.rejected
    names = [FLIGHT_STATES[fs] if fs < len(FLIGHT_STATES) else str(fs)
             for _, _, fs in ref.flight_log]
    assert [(t, s, name) for (t, s, _), name in zip(ref.flight_log, names)] == gcs.flight_log
    for name in ("frames_ok", "frames_bad", "unknown", "bytes_dropped"):
        assert getattr(gcs.reader, name) == getattr(ref.reader, name), name
    gcs.flush()
    assert tlog.read_bytes() == bytes(ref.tlog)


def test_hear_and_receive_account_for_damaged_datagrams_as_the_per_frame_rules_do(tmp_path):
    # Given damaged datagrams of many senders: flipped bits, cuts, garbage, false STX bytes,
    # gaps and late frames, and coverage reports valid, invalid, absurd, trimmed, from non-robots
    datagrams = _datagrams(11, 600)
    for method in ("hear", "receive"):
        gcs = GroundStation(Mission(SQUARE), out_dir=tmp_path / method)
        ref = Reference(gcs._E_max)
        # When the station and the per-frame reference hear them
        for k, data in enumerate(datagrams):
            getattr(gcs, method)(10_000 * k, data)
            ref.receive(10_000 * k, data)
        # Then the tlog, every counter, report and flight-state change are the same
        assert ref.reader.frames_ok > 1000 and ref.reader.frames_bad > 50 and ref.rejected > 20
        assert ref.flight_log and any(st.lost for st in ref.stats.values())
        assert any(st.reordered for st in ref.stats.values())
        _check(gcs, ref, tmp_path / method / "telemetry.tlog")
        gcs.close()


def test_hear_and_receive_interleaved_keep_one_set_of_counts(tmp_path):
    # Given one station that hears some datagrams through hear() and some through receive()
    datagrams = _datagrams(5, 300)
    gcs = GroundStation(Mission(SQUARE), out_dir=tmp_path)
    ref = Reference(gcs._E_max)
    for k, data in enumerate(datagrams):
        (gcs.hear if k % 3 else gcs.receive)(10_000 * k, data)
        ref.receive(10_000 * k, data)
    # Then its counts are those of one station hearing them all
    _check(gcs, ref, tmp_path / "telemetry.tlog")
    gcs.close()


def test_hear_returns_the_accepted_frames_count_and_a_long_datagram_fits():
    # Given a datagram far longer than the scratch the station starts with
    frames = _frames(np.random.default_rng(3), 400)
    data = b"".join(frames)
    gcs = GroundStation(Mission(SQUARE))
    # When it is heard, Then every frame is accepted and counted
    assert len(data) > 4096 and gcs.hear(0, data) == len(frames) == gcs.reader.frames_ok
    assert sum(st.received for st in gcs.stats.values()) == len(frames)


def _senders_frames(keys: list[tuple[int, int]], rng: np.random.Generator) -> list[bytes]:
    """A HEARTBEAT from each (sysid, compid) of ``keys``, in order, with sequence numbers
    that jump now and then (gaps, duplicates, late frames)."""
    out: list[bytes] = []
    mav = endpoint(1, 1, out.append)
    for sysid, compid in keys:
        mav.srcSystem, mav.srcComponent = sysid, compid
        if rng.random() < 0.2:
            mav.seq = (mav.seq + int(rng.integers(-3, 130))) & 0xFF
        mav.heartbeat_send(18, 8, 0, 0, 4)
    return out


def test_the_per_sender_tables_grow_with_the_senders_heard_and_keep_every_count(tmp_path):
    # Given 700 sender components (more than a station's first rows), each heard again and
    # again in datagrams of one to three frames, and a station that has heard only 9
    rng = np.random.default_rng(7)
    keys = [(s, c) for s in range(1, 255) for c in (1, 191, 25)][:700]
    few = GroundStation(Mission(SQUARE))
    for k, data in enumerate(_senders_frames(keys[:9] * 20, rng)):
        few.hear(10_000 * k, data)
    frames = _senders_frames([keys[int(i)] for i in rng.integers(len(keys), size=6000)]
                             + keys, rng)  # fmt: skip
    gcs = GroundStation(Mission(SQUARE), out_dir=tmp_path)
    first_rows = gcs._hs.st.shape[0]
    ref = Reference(gcs._E_max)
    # When the stations hear them
    i = k = 0
    while i < len(frames):
        n = int(rng.integers(1, 4))
        data = b"".join(frames[i : i + n])
        (gcs.hear if k % 2 else gcs.receive)(10_000 * k, data)
        ref.receive(10_000 * k, data)
        i, k = i + n, k + 1
    # Then every sender's counts are the per-frame rules' counts, with rows grown past the
    # first ones, and the station of 9 senders holds kilobytes, not a row per possible sender
    assert len(ref.stats) == 700 and gcs._hs.st.shape[0] > first_rows
    _check(gcs, ref, tmp_path / "telemetry.tlog")
    assert len(few.stats) == 9 and few._hs.st.nbytes + few._hs.miss.nbytes < 100_000
    gcs.close()


def test_a_datagram_of_every_possible_sender_is_counted_whole(tmp_path):
    # Given datagrams that bring every one of the 65536 (sysid, compid) pairs, the first
    # datagram alone 5000 of them
    keys = [(s, c) for s in range(256) for c in range(256)]
    np.random.default_rng(1).shuffle(keys)
    frames = _senders_frames(keys + keys[:300], np.random.default_rng(2))
    cuts = [0, 5000, 5001, 40_000, len(frames)]
    for method in ("hear", "receive"):
        gcs = GroundStation(Mission(SQUARE), out_dir=tmp_path / method)
        ref = Reference(gcs._E_max)
        # When the station hears them
        for k, (a, b) in enumerate(zip(cuts, cuts[1:])):
            data = b"".join(frames[a:b])
            assert getattr(gcs, method)(10_000 * k, data) is not None
            ref.receive(10_000 * k, data)
        # Then each pair has its row and its counts, as the per-frame rules count them
        assert len(gcs.stats) == 65536 and gcs._hs.st.shape[0] == 65536
        _check(gcs, ref, tmp_path / method / "telemetry.tlog")
        gcs.close()
