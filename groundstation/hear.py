"""The ground station's receive, compiled: one pass finds the frames, checks their CRC,
writes the tlog records and updates the per-sender counts and the coverage reports.

:meth:`groundstation.station.GroundStation.hear` calls :func:`hear` on each datagram as it
arrives; :meth:`~groundstation.station.GroundStation.receive` (which also returns the
frames, verifies signatures and feeds a sink) calls it on the frames it accepted, joined,
so both keep one set of counts with one implementation. The frames are found by
:func:`protocol.scan.scan`, the walk :class:`protocol.codec.FrameReader` uses.

The state lives in arrays a :class:`HearState` owns:

* ``slot``: (65536,) int64, sender key ``sysid << 8 | compid`` -> row of ``st`` (-1: none);
* ``st``: (cap, 7) int64 per sender, in the order first heard: received, lost, duplicates,
  reordered, last sequence number (-1: none yet), how many numbers are missing, key;
* ``miss``: (cap, 256) uint8, the sequence numbers counted lost that a late frame may still
  take back (:class:`groundstation.station.SenderStats`);
* ``cov``: (256, 3) float64 per sysid, the last accepted COVERAGE_STATE.error, 1.0 if it is
  held (summed into E_reported), and the last flight_state;
* ``ctl``: int64, [senders, rejected reports].
"""

from __future__ import annotations

import struct

import numpy as np
from numba import njit

from protocol import mavlink_swarmcov as mavlink
from protocol.scan import scan

RECEIVED, LOST, DUPLICATES, REORDERED, LAST_SEQ, N_MISSING, KEY = range(7)
CTL_SENDERS, CTL_REJECTED = 0, 1

_COV_CLS = mavlink.MAVLink_coverage_state_message
COV_ID = _COV_CLS.id


def _offset(cls: type, field: str) -> int:
    """Byte offset of ``field`` in the wire-order payload of ``cls``."""
    fmt = cls.unpacker.format
    return struct.calcsize(fmt[: 1 + list(cls.ordered_fieldnames).index(field)])


COV_E_OFF = _offset(_COV_CLS, "error")  # float32
COV_FLAGS_OFF = _offset(_COV_CLS, "flags")  # uint8
COV_FLIGHT_OFF = _offset(_COV_CLS, "flight_state")  # uint8
COV_VALID = mavlink.COVERAGE_STATE_FLAGS_VALID
assert _COV_CLS.unpacker.format[1 + list(_COV_CLS.ordered_fieldnames).index("error")] == "f"
HEADER_LEN = 10


MAX_SENDERS = 1 << 16  # sender keys: sysid << 8 | compid


class HearState:
    """The arrays :func:`hear` updates (module docstring) and its scratch.

    ``st`` and ``miss`` have a row per sender heard, and room for the new senders the next
    datagram may bring: :meth:`reserve` grows them (and the scratch) before each datagram
    that could need more than there is. A datagram of ``n`` bytes holds at most
    ``n // 12 + 1`` frames (a MAVLink 2 frame is 12 bytes or more), so at most that many
    new senders, and the compiled walk never runs out of rows."""

    def __init__(self) -> None:
        self.slot = np.full(MAX_SENDERS, -1, dtype=np.int64)
        self.st = np.zeros((0, 7), dtype=np.int64)
        self.miss = np.zeros((0, 256), dtype=np.uint8)
        self.cov = np.zeros((256, 3), dtype=np.float64)
        self.ctl = np.zeros(2, dtype=np.int64)
        self.u4 = np.zeros(1, dtype=np.uint32)
        self.scratch_n = -1  # the longest datagram the scratch below fits
        self.max_n = -1  # ... that the scratch and the free rows fit (``reserve``)
        self.reserve(2048)  # 171 rows: 53 kB

    def reserve(self, n_bytes: int) -> None:
        """Scratch and free rows for a datagram of ``n_bytes`` (at most one frame, hence one
        new sender, per 12 bytes); sets ``max_n``, the longest datagram that fits now."""
        nf = n_bytes // (HEADER_LEN + 2) + 1
        if n_bytes > self.scratch_n:
            self.rows = np.zeros((nf, 3), dtype=np.int64)
            self.pre = np.zeros(n_bytes + 1, dtype=np.int64)
            self.events = np.zeros((nf, 2), dtype=np.int64)
            self.tlog = np.zeros(n_bytes + 8 * nf, dtype=np.uint8)
            self.tlog_view = memoryview(self.tlog)
            self.scratch_n = n_bytes
        self.senders = senders = int(self.ctl[CTL_SENDERS])
        cap = self.st.shape[0]
        if cap < MAX_SENDERS and senders + nf > cap:
            cap = min(MAX_SENDERS, max(2 * cap, senders + nf))
            st = np.zeros((cap, 7), dtype=np.int64)
            miss = np.zeros((cap, 256), dtype=np.uint8)
            st[:senders] = self.st[:senders]
            miss[:senders] = self.miss[:senders]
            self.st, self.miss = st, miss
        # n // 12 + 1 <= free  <=>  n <= 12 * free - 1; every key has a row at MAX_SENDERS
        fits = self.scratch_n if cap == MAX_SENDERS else (HEADER_LEN + 2) * (cap - senders) - 1
        self.max_n = min(self.scratch_n, fits)


@njit(cache=True)
def _count_seq(st, miss, s, seq):  # pragma: no cover - compiled
    """SenderStats.update of row ``s`` for sequence number ``seq``."""
    st[s, RECEIVED] += 1
    last = st[s, LAST_SEQ]
    if last < 0:
        st[s, LAST_SEQ] = seq
        return
    gap = (seq - last) & 0xFF
    if gap == 0:
        st[s, DUPLICATES] += 1
    elif gap < 128:
        for k in range(1, gap + 1):  # numbers reused since they went missing
            b = (last + k) & 0xFF
            if miss[s, b]:
                miss[s, b] = 0
                st[s, N_MISSING] -= 1
        for k in range(1, gap):
            b = (last + k) & 0xFF
            if not miss[s, b]:
                miss[s, b] = 1
                st[s, N_MISSING] += 1
        st[s, LOST] += gap - 1
        st[s, LAST_SEQ] = seq
    elif miss[s, seq]:  # late: it was counted lost
        miss[s, seq] = 0
        st[s, N_MISSING] -= 1
        st[s, LOST] -= 1
        st[s, REORDERED] += 1
    else:
        st[s, DUPLICATES] += 1  # late and already seen


@njit(cache=True)
def _cov_byte(buf, start, plen, off):  # pragma: no cover - compiled
    """Payload byte ``off`` of the frame at ``start`` (0 past its trimmed payload)."""
    return np.int64(buf[start + HEADER_LEN + off]) if off < plen else np.int64(0)


@njit(cache=True)
def hear(buf, extra, rows, counts, pre, shift, ts, slot, st, miss, cov, ctl, events, tlog,
         u4, e_max):  # pragma: no cover - compiled
    """Walk the datagram ``buf`` (uint8) and account for each valid frame in it.

    ``u4``: (1,) uint32 scratch. ``rows``, ``counts``, ``pre``, ``shift``: as
    :func:`protocol.scan.scan` (``counts`` gains the damage). ``ts``: the tlog stamp of
    these frames. Writes ``tlog[:w]`` (8-byte big-endian stamp, then the frame, per frame)
    and ``events[:e]`` ((sysid, flight_state) at each change, in order). Returns (frames, w,
    e, senders heard so far). ``st`` and ``miss`` need a free row per possible new sender
    (:meth:`HearState.reserve`).
    """
    found = scan(buf, extra, False, rows, counts, pre, shift)[0]
    w = 0
    n_ev = 0
    for f in range(found):
        start = rows[f, 0]
        flen = rows[f, 1]
        for b in range(8):
            tlog[w + b] = (ts >> (56 - 8 * b)) & 0xFF
        w += 8
        for b in range(flen):
            tlog[w + b] = buf[start + b]
        w += flen
        seq = np.int64(buf[start + 4])
        sysid = np.int64(buf[start + 5])
        key = (sysid << 8) | np.int64(buf[start + 6])
        s = slot[key]
        if s < 0:
            s = ctl[CTL_SENDERS]
            if s >= st.shape[0]:
                raise IndexError("hear: no free sender row (HearState.reserve first)")
            ctl[CTL_SENDERS] += 1
            slot[key] = s
            st[s, LAST_SEQ] = -1
            st[s, KEY] = key
        last = st[s, LAST_SEQ]
        if seq == ((last + 1) & 0xFF) and last >= 0 and st[s, N_MISSING] == 0:
            st[s, RECEIVED] += 1  # the next number, nothing missing
            st[s, LAST_SEQ] = seq
        else:
            _count_seq(st, miss, s, seq)
        if rows[f, 2] != COV_ID:
            continue
        plen = np.int64(buf[start + 1])
        bits = np.int64(0)
        for b in range(4):
            bits |= _cov_byte(buf, start, plen, COV_E_OFF + b) << (8 * b)
        u4[0] = bits
        e = np.float64(u4.view(np.float32)[0])  # the little-endian float32, as struct reads it
        robot = 1 <= sysid <= 254
        if not robot:
            ctl[CTL_REJECTED] += 1  # the broadcast id or a ground station's: no robot
        elif not _cov_byte(buf, start, plen, COV_FLAGS_OFF) & COV_VALID:
            cov[sysid, 1] = 0.0
        elif 0.0 <= e <= e_max:  # False for NaN
            cov[sysid, 0] = e
            cov[sysid, 1] = 1.0
        else:  # negative, non-finite or more than any cell of Q can hold: not summed
            ctl[CTL_REJECTED] += 1
            cov[sysid, 1] = 0.0
        fs = _cov_byte(buf, start, plen, COV_FLIGHT_OFF)
        if robot and fs != np.int64(cov[sysid, 2]):
            cov[sysid, 2] = fs
            events[n_ev, 0] = sysid
            events[n_ev, 1] = fs
            n_ev += 1
    return found, w, n_ev, ctl[CTL_SENDERS]


@njit(cache=True)
def reported_sum(cov: np.ndarray) -> tuple[float, int]:
    """(Σ E_i, count) over the sysids whose report holds (cov[:, 1] != 0), in sysid order from
    0.0: the bits of ``float(sum(GroundStation.reported_E.values()))``, without its dict."""
    total = 0.0
    n = 0
    for i in range(cov.shape[0]):
        if cov[i, 1] != 0.0:
            total += cov[i, 0]
            n += 1
    return total, n
