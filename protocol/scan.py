"""Locate the valid MAVLink 2 frames in a buffer: compiled, linear in the bytes.

:class:`protocol.codec.FrameReader` hands buffers of more than one frame to
:func:`scan`, which walks them once: every STX is a candidate; a candidate whose
header does not parse, whose id the dialect does not know, whose claimed length
runs past the end of a datagram, or whose CRC (with CRC_EXTRA) does not check is
dropped and the walk resumes at the next byte, as the MAVLink parsers do. A
valid frame is skipped whole. Each byte starts at most one candidate and each
candidate's CRC costs O(1) (from prefix CRCs: the CRC is linear over GF(2)), so
hostile bytes cost the same few µs per KiB as any bytes, whatever lengths their
headers claim, instead of Python work (or a CRC over up to 263 bytes) per
candidate.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import mavlink_swarmcov as mavlink

STX = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13

# counts[] slots
SCAN_BAD = 0  # malformed header, bad CRC, or (datagram) claimed length past the end
SCAN_UNKNOWN = 1  # id outside the dialect: cannot be checked
SCAN_DROPPED = 2  # bytes that start no valid frame
SCAN_COUNTS = 3


def crc_extra_table() -> np.ndarray:
    """CRC_EXTRA per message id of the dialect (-1: unknown), indexed up to the largest id."""
    t = np.full(max(mavlink.mavlink_map) + 1, -1, dtype=np.int16)
    for mid, cls in mavlink.mavlink_map.items():
        t[mid] = cls.crc_extra
    return t


@njit(cache=True)
def _crc16(buf, start, stop, crc):  # pragma: no cover - compiled
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:stop], continuing ``crc``."""
    for k in range(start, stop):
        crc = _crc_step(buf[k], crc)
    return crc


def _crc_table() -> np.ndarray:
    t = np.zeros(256, dtype=np.int64)
    for b in range(256):
        crc = b
        for _ in range(8):  # CRC-16/MCRF4XX: reflected polynomial 0x8408
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        t[b] = crc
    return t


_TABLE = _crc_table()
_MAX_SPAN = HEADER_LEN - 1 + 255  # bytes a frame's CRC covers before CRC_EXTRA


def _shift_tables() -> np.ndarray:
    """``S[L, 0, x] ^ S[L, 1, y]`` is the CRC state ``y << 8 | x`` advanced over L zero bytes.

    One byte step is ``crc' = A(crc) ^ T[b]`` with A linear over GF(2) (T is a CRC table),
    so the CRC of any slice follows from prefix CRCs: with P(k) the state after
    buf[0:k] from 0, the state after buf[a:b] from S is A^(b-a)(S ^ P(a)) ^ P(b).
    """
    out = np.zeros((_MAX_SPAN + 1, 2, 256), dtype=np.int64)
    lo = np.arange(256, dtype=np.int64)
    hi = lo << 8
    for n in range(_MAX_SPAN + 1):
        out[n, 0] = lo
        out[n, 1] = hi
        lo = (lo >> 8) ^ _TABLE[lo & 0xFF]
        hi = (hi >> 8) ^ _TABLE[hi & 0xFF]
    return out


SHIFT = _shift_tables()  # passed to the kernel: numba caches no large global arrays


@njit(cache=True)
def _crc_step(b, crc):  # pragma: no cover - compiled
    return (crc >> 8) ^ _TABLE[(crc ^ np.int64(b)) & 0xFF]


@njit(cache=True)
def _crc16(buf, start, stop, crc):  # pragma: no cover - compiled
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:stop], continuing ``crc``."""
    for k in range(start, stop):
        crc = (crc >> 8) ^ _TABLE[(crc ^ np.int64(buf[k])) & 0xFF]
    return crc


@njit(cache=True)
def prefix_crc(buf, pre):  # pragma: no cover - compiled
    """pre[k]: CRC state after buf[0:k] from 0 (pre[0] = 0)."""
    crc = np.int64(0)
    pre[0] = 0
    for k in range(len(buf)):
        crc = (crc >> 8) ^ _TABLE[(crc ^ np.int64(buf[k])) & 0xFF]
        pre[k + 1] = crc
    return pre


@njit(cache=True)
def slice_crc(pre, shift, start, stop, crc):  # pragma: no cover - compiled
    """CRC of buf[start:stop] continuing ``crc``, from the prefix states: O(1)."""
    s = crc ^ pre[start]
    n = stop - start
    return shift[n, 0, s & 0xFF] ^ shift[n, 1, (s >> 8) & 0xFF] ^ pre[stop]


@njit(cache=True)
def scan(buf, extra, stream, out, counts, pre, shift):  # pragma: no cover - compiled
    """Valid frames of ``buf`` (uint8) into ``out`` rows (start, length, msgid).

    Returns (frames found, keep): with ``stream``, ``keep`` is the offset of a frame
    still incomplete at the end (the caller keeps ``buf[keep:]`` for the next bytes);
    otherwise (a datagram, which holds whole frames) it is ``len(buf)``. ``pre``: int64
    scratch of at least ``len(buf) + 1`` (prefix CRC states: each candidate's CRC costs
    O(1), whatever length its header claims); ``shift``: :data:`SHIFT`.
    """
    prefix_crc(buf, pre)
    n = buf.shape[0]
    n_ext = extra.shape[0]
    cap = out.shape[0]
    found = 0
    i = 0
    keep = n
    while i < n:
        if buf[i] != STX:
            counts[SCAN_DROPPED] += 1
            i += 1
            continue
        if n - i < HEADER_LEN + CRC_LEN:
            if stream:
                keep = i
            else:
                counts[SCAN_DROPPED] += n - i
            break
        plen = np.int64(buf[i + 1])
        iflags = buf[i + 2]
        if iflags > 1:
            counts[SCAN_BAD] += 1
            counts[SCAN_DROPPED] += 1
            i += 1
            continue
        flen = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if iflags == 1 else 0)
        if n - i < flen:
            if stream:
                keep = i
                break
            counts[SCAN_BAD] += 1  # a datagram holds whole frames: resync at the next byte
            counts[SCAN_DROPPED] += 1
            i += 1
            continue
        msgid = np.int64(buf[i + 7]) | (np.int64(buf[i + 8]) << 8) | (np.int64(buf[i + 9]) << 16)
        if msgid >= n_ext or extra[msgid] < 0:
            counts[SCAN_UNKNOWN] += 1
            counts[SCAN_DROPPED] += 1
            i += 1
            continue
        end = i + HEADER_LEN + plen
        crc = _crc_step(extra[msgid], slice_crc(pre, shift, i + 1, end, 0xFFFF))
        if crc != (np.int64(buf[end]) | (np.int64(buf[end + 1]) << 8)):
            counts[SCAN_BAD] += 1
            counts[SCAN_DROPPED] += 1
            i += 1
            continue
        if found < cap:
            out[found, 0] = i
            out[found, 1] = flen
            out[found, 2] = msgid
            found += 1
        i += flen
    return found, keep
