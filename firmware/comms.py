"""The firmware's radio receive task: MAVLink 2 datagrams straight into the neighbour table.

Onboard, the comms task is the hot path: every robot hears every frame of every
neighbour. It is compiled like the control step and works only on preallocated
buffers: it walks the frames of one datagram, checks each header and CRC (with
the dialect's CRC_EXTRA), resyncs after garbage, and copies neighbour positions
(LOCAL_POSITION_NED) and centroids (COVERAGE_STATE) into the table. Frames the
node must handle in Python (the PARAM protocol) are only located and returned;
frames it has no use for are dropped from the header. Field offsets and CRC_EXTRA
come from the generated dialect, so the layouts have one source.

Non-finite or absurd values are rejected and counted, never stored.
"""

from __future__ import annotations

import struct

import numpy as np
from numba import njit

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID

from .neighbours import NBR_INVALID, NC_EVICTED, NC_PRESUMED_DEAD, nbr_heard_position, nbr_slot

# Counter slots of the ``counts`` array.
RX_OK = 0  # valid frames
RX_BAD = 1  # bad CRC, unknown incompatibility flag
RX_UNKNOWN = 2  # message id outside the dialect (cannot be checked)
RX_SKIPPED = 3  # valid header, message of no use to this node
RX_REJECTED = 4  # values non-finite or out of domain
RX_DROPPED = 5  # neighbour table full of nearer live neighbours: newcomer refused
RX_PENDING_LOST = 6  # more Python-handled frames in one datagram than ``pending`` holds
RX_EVICTED = NC_EVICTED  # 7: table full, a farther or presumed-dead neighbour made room
RX_PRESUMED_DEAD = NC_PRESUMED_DEAD  # 8: neighbours the failure detector presumed dead
RX_COUNTS = 10

# Actions of the ``want`` table, indexed by message id.
WANT_SKIP = 0
WANT_POSITION = 1
WANT_CENTROID = 2
WANT_PYTHON = 3
WANT_FLAGS = 4  # COVERAGE_STATE for its validity flags only (laws that need no centroid)

MAX_MSGID = 1 << 16  # every id of this dialect is below this
UDP_MAX = 65_507  # the largest UDP payload: the longest datagram with O(1) CRC per candidate
PENDING_MAX = 8  # frames of one datagram handed back to Python (more are counted: RX_PENDING_LOST)
_STX = 0xFD
_COV_COMP = COVERAGE_COMPID
_LIMIT = np.float32(1.0e5)
_VLIMIT = np.float32(1.0e3)  # m/s: a reported velocity beyond this is not used
_ZERO = np.float32(0.0)


def _offsets(cls: type) -> dict[str, int]:
    fmt = cls.unpacker.format
    order, off, pos = fmt[0], {}, 0
    i = 1
    for name in cls.ordered_fieldnames:
        j = i
        while fmt[j].isdigit():
            j += 1
        code = fmt[i : j + 1]
        off[name] = pos
        pos += struct.calcsize(order + code)
        i = j + 1
    return off


_LPN = mavlink.MAVLink_local_position_ned_message
_COV = mavlink.MAVLink_coverage_state_message
LPN_X = _offsets(_LPN)["x"]  # north
LPN_Y = _offsets(_LPN)["y"]  # east
LPN_VX = _offsets(_LPN)["vx"]  # north
LPN_VY = _offsets(_LPN)["vy"]  # east
LPN_SIZE = _LPN.unpacker.size
COV_CX = _offsets(_COV)["centroid_x"]
COV_CY = _offsets(_COV)["centroid_y"]
COV_FLAGS = _offsets(_COV)["flags"]
_FLAG_NO_POSITION = mavlink.COVERAGE_STATE_FLAGS_NO_POSITION
COV_SIZE = _COV.unpacker.size


def crc_extra_table() -> np.ndarray:
    """CRC_EXTRA per message id (-1: not in the dialect)."""
    t = np.full(MAX_MSGID, -1, dtype=np.int16)
    for mid, cls in mavlink.mavlink_map.items():
        if mid < MAX_MSGID:
            t[mid] = cls.crc_extra
    return t


def want_table(centroids: bool, python_ids: tuple[int, ...]) -> np.ndarray:
    """What the node does with each message id. COVERAGE_STATE is always read: its flags
    say when a neighbour has no valid position; its centroid only SCAT uses."""
    t = np.zeros(MAX_MSGID, dtype=np.int8)
    t[_LPN.id] = WANT_POSITION
    t[_COV.id] = WANT_CENTROID if centroids else WANT_FLAGS
    for mid in python_ids:
        t[mid] = WANT_PYTHON
    return t


@njit(cache=True)
def crc16_byte(b, crc):  # pragma: no cover - compiled
    """One step of CRC-16/MCRF4XX, MAVLink's X.25 checksum."""
    tmp = (np.int64(b) ^ (crc & 0xFF)) & 0xFF  # int64: no uint8/int16 wrap-around without the JIT
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True)
def crc16(buf, start, stop, crc):  # pragma: no cover - compiled
    """CRC-16/MCRF4XX of buf[start:stop], continuing ``crc``."""
    for k in range(start, stop):
        crc = crc16_byte(buf[k], crc)
    return crc


def _slice4_tables() -> np.ndarray:
    """``T[k, x]``: the CRC-16/MCRF4XX state after byte x from state 0, then k zero bytes. With
    them four bytes advance the state at once (slicing-by-4): the 16-bit state mixes into the
    first two bytes, and the four lookups do not wait on each other."""
    t = np.zeros((4, 256), dtype=np.int64)
    for b in range(256):
        crc = b
        for _ in range(8):  # reflected polynomial 0x8408
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        t[0, b] = crc
    for k in range(1, 4):
        t[k] = (t[k - 1] >> 8) ^ t[0, t[k - 1] & 0xFF]
    return t


_T4 = _slice4_tables()


@njit(cache=True)
def prefix_crc4(buf, pre):  # pragma: no cover - compiled
    """pre[q]: CRC state after buf[0:4q] from 0, q = 0 .. len(buf) // 4 (:func:`crc_at` gives
    every other offset). Four bytes a step: the per-byte prefix chain, a load and an xor
    deep per byte, was most of the receive task's time."""
    crc = np.int64(0)
    pre[0] = 0
    for q in range(len(buf) // 4):
        k = 4 * q
        x = crc ^ (np.int64(buf[k]) | (np.int64(buf[k + 1]) << 8))
        crc = (_T4[3, x & 0xFF] ^ _T4[2, x >> 8] ^ _T4[1, np.int64(buf[k + 2])]
               ^ _T4[0, np.int64(buf[k + 3])])  # fmt: skip
        pre[q + 1] = crc


@njit(cache=True)
def crc_at(buf, pre, k):  # pragma: no cover - compiled
    """CRC state after buf[0:k] from 0, from :func:`prefix_crc4`'s states (at most 3 steps)."""
    q = k >> 2
    crc = np.int64(pre[q])
    for j in range(4 * q, k):
        crc = (crc >> 8) ^ _T4[0, (crc ^ np.int64(buf[j])) & 0xFF]
    return crc


@njit(cache=True)
def slice_crc4(buf, pre, shift, start, stop, crc):  # pragma: no cover - compiled
    """CRC of buf[start:stop] continuing ``crc``, in O(1) from :func:`prefix_crc4`'s states: the
    state after buf[a:b] from S is A^(b-a)(S ^ P(a)) ^ P(b), A^L from ``shift``
    (protocol.scan.SHIFT)."""
    s = crc ^ crc_at(buf, pre, start)
    n = stop - start
    return shift[n, 0, s & 0xFF] ^ shift[n, 1, (s >> 8) & 0xFF] ^ crc_at(buf, pre, stop)


@njit(cache=True)
def _f32_at(buf, off, u32, f32):  # pragma: no cover - compiled
    u32[0] = np.uint32(buf[off]) | (np.uint32(buf[off + 1]) << 8) | (np.uint32(buf[off + 2]) << 16) | (
        np.uint32(buf[off + 3]) << 24
    )
    return f32[0]


# One kernel on purpose (122 lines): splitting it (the centroid and position updates as helper
# kernels) made it 1.2-1.7x slower per datagram, measured on robot 1's datagrams of a 25R4I run
# against this body (the same frames, 20 passes, 7 repeats, best of each).
@njit(cache=True)
def rx_frames(r, buf, t_us, extra, want, pending, pay, u32, f32, pre, shift):  # pragma: no cover
    """Process every frame in ``buf`` (one datagram) for the robot whose state record is ``r``
    (firmware/state.py: its neighbour table, failure detector configuration ``r.fd``, own
    position ``r.z``, receive counters). Returns the number of frames put in ``pending`` (rows:
    start offset in ``buf``, length) for the node to handle in Python.

    ``extra``: CRC_EXTRA per message id (:func:`crc_extra_table`); ``want``: what the node does
    with each id (:func:`want_table`). The table keeps the nearest neighbours. Positions
    and centroids count only from component ``r.compid``: the robots' own component, whose
    frames are in the mission plane (191 for companions, 1 for ideal vehicles); centroids from
    the robots' coverage component (protocol.codec.COVERAGE_COMPID), which sends the dialect's
    messages. An autopilot's LOCAL_POSITION_NED is in its own EKF frame and never enters the
    table, whoever forwards it. ``pay``, ``u32``, ``f32`` (a view of ``u32``) are scratch;
    ``pre`` (scratch, one more slot than the longest datagram it serves) and ``shift``
    (protocol.scan.SHIFT) make each candidate frame's CRC O(1), whatever length its header
    claims; a longer datagram is checked byte by byte."""
    own_sysid = r.sysid
    pos_comp = r.compid
    counts = r.rx_counts
    slot = r.slot
    fast = len(buf) < pre.shape[0]
    if fast:
        prefix_crc4(buf, pre)
    n = len(buf)
    n_pend = 0
    i = 0
    while i < n:
        if buf[i] != _STX:
            i += 1
            continue
        if n - i < 12:
            counts[RX_BAD] += 1  # a header cut by the end of the datagram
            break
        plen = buf[i + 1]
        iflags = buf[i + 2]
        if iflags > 1:
            counts[RX_BAD] += 1
            i += 1
            continue
        flen = 12 + plen + (13 if iflags == 1 else 0)
        if n - i < flen:
            # A datagram holds whole frames: one that runs past the end is damage (or a
            # stray STX inside a payload); resync at the next byte, as MAVLink parsers do.
            counts[RX_BAD] += 1
            i += 1
            continue
        msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        if msgid >= MAX_MSGID or extra[msgid] < 0:
            counts[RX_UNKNOWN] += 1
            i += 1
            continue
        # Check the CRC before trusting the length byte, even for a frame of no use:
        # skipping an unchecked claimed length would lose the valid frames it covers.
        end = i + 10 + plen
        if fast:
            crc = crc16_byte(extra[msgid], slice_crc4(buf, pre, shift, i + 1, end, 0xFFFF))
        else:
            crc = crc16_byte(extra[msgid], crc16(buf, i + 1, end, 0xFFFF))
        if crc != (buf[end] | (buf[end + 1] << 8)):
            counts[RX_BAD] += 1
            i += 1
            continue
        act = want[msgid]
        if act == WANT_SKIP:
            counts[RX_SKIPPED] += 1
            i += flen
            continue
        counts[RX_OK] += 1
        sysid = buf[i + 5]
        if act == WANT_PYTHON:
            if n_pend < pending.shape[0]:
                pending[n_pend, 0] = i
                pending[n_pend, 1] = flen
                n_pend += 1
            else:
                counts[RX_PENDING_LOST] += 1
            i += flen
            continue
        if sysid == own_sysid:
            i += flen
            continue
        if sysid == 0 or sysid == 255:  # no robot: broadcast id, and the ground station's
            counts[RX_REJECTED] += 1
            i += flen
            continue
        # not a robot's mission-plane frame (e.g. an autopilot's): positions come from the
        # robots' own component, centroids (COVERAGE_STATE) from their coverage component
        if buf[i + 6] != (pos_comp if act == WANT_POSITION else _COV_COMP):
            counts[RX_SKIPPED] += 1
            i += flen
            continue
        # Zero-extend the trimmed MAVLink 2 payload.
        size = LPN_SIZE if act == WANT_POSITION else COV_SIZE
        for k in range(size):
            pay[k] = buf[i + 10 + k] if k < plen else 0
        i += flen
        if act != WANT_POSITION:
            s = slot[sysid]
            if s < 0:
                continue  # a table entry starts from a position, never from a centroid alone
            if pay[COV_FLAGS] & _FLAG_NO_POSITION:
                r.nbr_state[s] = NBR_INVALID  # it says it has no position: ignore it
                continue
            if act == WANT_FLAGS:
                continue
            a = _f32_at(pay, COV_CX, u32, f32)
            b = _f32_at(pay, COV_CY, u32, f32)
            if -_LIMIT < a < _LIMIT and -_LIMIT < b < _LIMIT:  # a NaN centroid: no valid cell, keep the last
                r.nbr_cen[s, 0] = a
                r.nbr_cen[s, 1] = b
                r.nbr_t_cen[s] = t_us
            continue
        a = _f32_at(pay, LPN_Y, u32, f32)  # plane x = east
        b = _f32_at(pay, LPN_X, u32, f32)  # plane y = north
        if not (-_LIMIT < a < _LIMIT and -_LIMIT < b < _LIMIT):  # False for NaN
            counts[RX_REJECTED] += 1
            continue
        va = _f32_at(pay, LPN_VY, u32, f32)
        vb = _f32_at(pay, LPN_VX, u32, f32)
        if not (-_VLIMIT < va < _VLIMIT and -_VLIMIT < vb < _VLIMIT):
            va = _ZERO  # no usable velocity: a late neighbour is held where it was heard
            vb = _ZERO
        s = nbr_slot(r, sysid, a, b)
        if s < 0:
            counts[RX_DROPPED] += 1
            continue
        nbr_heard_position(r, s, t_us, a, b, va, vb)
    return n_pend


@njit(cache=True)
def rx_datagram(records, i, buf, t_us, extra, wants, pending, pay, u32, f32, pre, shift):  # pragma: no cover
    """:func:`rx_frames` for the robot whose record is ``records[i]``, with its want table
    ``wants[records[i].rx_want]`` (one row per table the nodes use). Takes the array and a
    row: numba types an array argument from a cache, a record scalar on every call."""
    r = records[i]
    return rx_frames(r, buf, t_us, extra, wants[r.rx_want], pending, pay, u32, f32, pre, shift)


@njit(cache=True)
def rx_batch(records, m, rows, buf, ends, t_us, extra, wants, pending, n_pend, blocked, pay, u32,
             f32, pre, shift):  # pragma: no cover - compiled  # fmt: skip
    """The datagrams of one base tick for many robots, in one call: datagram e (e < ``m``) is
    ``buf[ends[e - 1]:ends[e]]`` (from 0 for e = 0) for the robot whose record is
    ``records[rows[e]]``, heard at ``t_us``, processed in order by :func:`rx_frames` with that
    robot's want table, as :func:`rx_datagram` would.

    ``n_pend[e]``: the frames of datagram e handed back to Python (rows of ``pending[e]``:
    start in the datagram, length), or -1 when it was not processed: its robot had frames
    handed back from an earlier datagram of this call, which Python must handle first (a
    PARAM_SET may change what the robot's receive task wants), so Python delivers it on the
    per-robot path after them. ``blocked``: one zeroed flag per row, left zeroed. Returns
    the number of datagrams with ``n_pend[e] != 0``."""
    special = 0
    start = 0
    for e in range(m):
        stop = ends[e]
        special += _rx_one(records, rows[e], buf[start:stop], e, t_us, extra, wants, pending,
                           n_pend, blocked, pay, u32, f32, pre, shift)  # fmt: skip
        start = stop
    if special:
        for e in range(m):
            blocked[rows[e]] = 0
    return special


@njit(cache=True)
def _rx_one(records, j, seg, e, t_us, extra, wants, pending, n_pend, blocked, pay, u32, f32, pre,
            shift):  # pragma: no cover - compiled  # fmt: skip
    """Datagram e (``seg``) of a batched receive for row j: n_pend[e] as :func:`rx_batch` says;
    returns 1 if it needs Python."""
    if blocked[j]:
        n_pend[e] = -1
        return 1
    r = records[j]
    k = rx_frames(r, seg, t_us, extra, wants[r.rx_want], pending[e], pay, u32, f32, pre, shift)
    n_pend[e] = k
    if k:
        blocked[j] = 1
        return 1
    return 0


@njit(cache=True)
def rx_spans(records, take, robots, starts, buf, rows, t_us, extra, wants, pending, n_pend, blocked,
             pay, u32, f32, pre, shift):  # pragma: no cover - compiled  # fmt: skip
    """:func:`rx_batch` of one base tick's deliveries as the network's fan-out holds them:
    receiver k's datagram (its frames of the tick, joined) is ``buf[starts[k]:starts[k + 1]]``
    (empty: none), and row j (if ``take[j]``) is receiver ``robots[j]``. The rows with a
    datagram, in row order, are datagrams 0, 1, ... (``rows[e]``: its row, ``n_pend[e]`` as
    rx_batch says). Returns (datagrams, how many need Python)."""
    m = 0
    special = 0
    for j in range(records.shape[0]):
        if take[j]:
            i = robots[j]
            a = starts[i]
            b = starts[i + 1]
            if b > a:
                rows[m] = j
                special += _rx_one(records, j, buf[a:b], m, t_us, extra, wants, pending, n_pend,
                                   blocked, pay, u32, f32, pre, shift)  # fmt: skip
                m += 1
    if special:
        for e in range(m):
            blocked[rows[e]] = 0
    return m, special

