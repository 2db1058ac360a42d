"""MAVLink 2 endpoints over byte sinks, and a receive path that survives hostile bytes.

Sending uses the generated dialect's ``MAVLink`` class directly, one instance
per endpoint, over a file-like sink (no ``mavutil`` globals: many robots share
one process). Receiving uses :class:`FrameReader`: it splits a byte stream into
MAVLink 2 frames, checks each frame's CRC with the dialect's CRC_EXTRA, resyncs
after garbage, and unpacks only the message ids the caller asked for, with the
generated classes' own struct layouts. A bad frame costs one counter increment,
never the rest of the buffer (pymavlink's ``parse_buffer`` raises on the first
bad frame and loses what follows).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from . import mavlink_swarmcov as mavlink
from .scan import SCAN_BAD, SCAN_COUNTS, SCAN_DROPPED, SCAN_UNKNOWN, crc_extra_table
from .scan import SHIFT as _SHIFT
from .scan import scan as _scan

if TYPE_CHECKING:
    from .signing import Verifier

STX = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_PAYLOAD = 255
GCS_SYSID = 255
# A robot's dialect messages (COVERAGE_STATE, COVERAGE_TIMING) go out from this component of
# its system, with their own sequence numbers: a ground station without the dialect skips
# them as unknown ids and sees no gap in the standard messages' sequence (pymavlink, MAVProxy
# and QGroundControl count loss per system and component, from the messages they know).
COVERAGE_COMPID = 25  # MAV_COMP_ID_USER1: a component of a privately managed network

_HEADER = struct.Struct("<BBBBBBBHB")
_crc16 = mavlink.mcrf4xx  # fastcrc when installed (a declared dependency)


_EXTRA = [bytes([b]) for b in range(256)]
_EXTRA_TABLE = crc_extra_table()
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}  # read-only, shared by readers


def _crc(data: bytes | bytearray | memoryview, extra: int) -> int:
    if _crc16 is not None:
        return _crc16(_EXTRA[extra], _crc16(bytes(data)))
    c = mavlink.x25crc(bytes(data))
    c.accumulate(bytes([extra]))
    return c.crc


class Frame(NamedTuple):
    """One received, CRC-valid frame. ``fields`` is the payload in wire order
    (``None`` for ids the reader was not asked to unpack)."""

    msgid: int
    sysid: int
    compid: int
    seq: int
    fields: tuple | None
    raw: bytes


_SKIPPED = Frame(-1, 0, 0, 0, None, b"")
_new_frame = tuple.__new__


class Sink:
    """Byte sink handed to a ``MAVLink`` instance: forwards each packed frame."""

    __slots__ = ("_out",)

    def __init__(self, out: Callable[[bytes], None]) -> None:
        self._out = out

    def write(self, data: bytes) -> None:
        self._out(bytes(data))


class SharedSeqMAVLink(mavlink.MAVLink):
    """A ``MAVLink`` endpoint whose sequence number lives in ``seqs[slot]`` (a uint8 array).

    Compiled code that writes frames of the same (sysid, compid)
    (:mod:`firmware.txframe`) reads and advances the same element, so its frames
    and the ones pymavlink packs here (PARAM_VALUE, STATUSTEXT, COMMAND_ACK, signed
    frames) form one gap-free sequence. Constructing the endpoint sets the element to 0.
    """

    def __init__(self, file: Sink, sysid: int, compid: int, seqs: np.ndarray, slot: int) -> None:
        if seqs.dtype != np.uint8 or not 0 <= slot < seqs.shape[0]:
            raise ValueError("seqs must be a uint8 array and slot one of its indices")
        self._seqs = seqs
        self._slot = slot
        super().__init__(file, srcSystem=sysid, srcComponent=compid)

    def move_seqs(self, seqs: np.ndarray) -> None:
        """Keep the sequence number in ``seqs[slot]`` from now on (the caller has copied it there,
        e.g. with the state record it moved)."""
        if seqs.dtype != np.uint8 or seqs.shape != self._seqs.shape:
            raise ValueError("seqs must be a uint8 array of the same shape")
        self._seqs = seqs

    @property
    def seq(self) -> int:  # type: ignore[override]
        return int(self._seqs[self._slot])

    @seq.setter
    def seq(self, value: int) -> None:
        self._seqs[self._slot] = value


def endpoint(sysid: int, compid: int, out: Callable[[bytes], None],
             seqs: np.ndarray | None = None, slot: int = 0) -> mavlink.MAVLink:  # fmt: skip
    """A MAVLink 2 sender for one system/component writing frames to ``out``.

    With ``seqs`` (uint8 array) the endpoint's sequence number is ``seqs[slot]``, shared
    with compiled senders of the same identity (:class:`SharedSeqMAVLink`).
    """
    if seqs is None:
        mav = mavlink.MAVLink(Sink(out), srcSystem=sysid, srcComponent=compid)
    else:
        mav = SharedSeqMAVLink(Sink(out), sysid, compid, seqs, slot)
    mav.robust_parsing = True
    return mav


class Encoder:
    """Sends one message type on one endpoint: pymavlink's bytes, without its per-call objects.

    ``send(*values)`` takes the fields in wire order (``msg_class.ordered_fieldnames``)
    and writes exactly the frame ``mav.send(msg_class(...))`` would (trailing zero
    bytes trimmed, the endpoint's sequence number, CRC with CRC_EXTRA). When the
    endpoint signs, it hands over to pymavlink so signing has one implementation.
    """

    __slots__ = ("mav", "cls", "_pack", "_extra", "_id_lo", "_id_hi", "_to_decl")

    def __init__(self, mav: mavlink.MAVLink, msg_class: type) -> None:
        self.mav = mav
        self.cls = msg_class
        self._pack = msg_class.unpacker.pack
        self._extra = _EXTRA[msg_class.crc_extra]
        self._id_lo = msg_class.id & 0xFFFF
        self._id_hi = msg_class.id >> 16
        wire = list(msg_class.ordered_fieldnames)
        self._to_decl = [wire.index(f) for f in msg_class.fieldnames]

    def send(self, *values) -> None:
        mav = self.mav
        if mav.signing.sign_outgoing or _crc16 is None:
            mav.send(self.cls(*[values[i] for i in self._to_decl]))
            return
        payload = self._pack(*values).rstrip(b"\0") or b"\0"  # MAVLink 2 trims trailing zeros
        seq = mav.seq
        hdr = _HEADER.pack(STX, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, self._id_lo, self._id_hi)
        body = hdr[1:] + payload
        crc = _crc16(self._extra, _crc16(body))
        frame = hdr[:1] + body + bytes((crc & 0xFF, crc >> 8))
        mav.file.write(frame)
        mav.seq = (seq + 1) & 0xFF
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)


def wire_index(msg_class: type, field: str) -> int:
    """Position of ``field`` in the unpacked (wire-order) payload tuple of ``msg_class``."""
    return list(msg_class.ordered_fieldnames).index(field)


class FrameReader:
    """Stream-to-frames splitter with CRC check, resync and counters.

    ``wanted``: message ids to unpack (others are still CRC-checked when the
    dialect knows them, and returned with ``fields=None``). With
    ``skip_unwanted``, frames of other ids are dropped and counted in ``skipped``
    (a robot has no use for its neighbours' GLOBAL_POSITION_INT): single-frame
    datagrams from the header alone, before the CRC; frames inside a longer
    buffer after their CRC (so resync stays exact), before any verifier. Frames
    of ids the dialect does not know cannot be checked and are counted in
    ``unknown``.

    With a ``verifier`` (:class:`protocol.signing.Verifier`), every CRC-valid
    frame must also pass it (signature, then timestamp); frames that fail are
    counted in ``rejected`` (the verifier says why) and not returned. ``feed``'s
    ``now`` is the receiver's clock as a signing timestamp.

    ``datagram``: each ``feed`` is one or more whole datagrams (UDP, a radio
    modem's packets) and is parsed alone; otherwise the bytes are a stream
    (serial, TCP) and an incomplete frame at the end waits for the next call.
    """

    def __init__(self, wanted: Iterable[int] = (), skip_unwanted: bool = False,
                 verifier: Verifier | None = None, datagram: bool = False) -> None:  # fmt: skip
        self.datagram = datagram
        self._buf = bytearray()
        self._rows = np.zeros((64, 3), dtype=np.int64)
        self._counts = np.zeros(SCAN_COUNTS, dtype=np.int64)
        self._pre = np.zeros(1024, dtype=np.int64)
        self._crc_extra = _CRC_EXTRA
        self._unpack = {}
        self.set_wanted(wanted)
        self.frames_ok = 0
        # frames_bad, unknown and bytes_dropped: the compiled walk's running counts (_counts)
        self.skipped = 0  # unwanted frames dropped by header (skip_unwanted)
        self._skip = skip_unwanted
        self.verifier = verifier
        self.rejected = 0  # CRC-valid frames the verifier refused
        self._now: int | None = None

    @property
    def frames_bad(self) -> int:
        """CRC failures and malformed headers."""
        return int(self._counts[SCAN_BAD])

    @property
    def unknown(self) -> int:
        """Frames with an id outside the dialect."""
        return int(self._counts[SCAN_UNKNOWN])

    @property
    def bytes_dropped(self) -> int:
        """Garbage skipped while resyncing."""
        return int(self._counts[SCAN_DROPPED])

    def set_wanted(self, wanted: Iterable[int]) -> None:
        """Change the ids to unpack (and, with ``skip_unwanted``, the ids kept)."""
        self._unpack = {}
        for mid in wanted:
            cls = mavlink.mavlink_map[mid]
            self._unpack[mid] = (cls.unpacker.unpack_from, cls.unpacker.size)

    def feed(self, data: bytes, now: int | None = None) -> list[Frame]:
        """Parse ``data`` and return every valid frame in it.

        A datagram reader parses each call's bytes alone and keeps nothing (a
        datagram holds whole frames: a cut or over-long one is damage, and the walk
        resyncs at the next byte). A stream reader keeps an incomplete frame at the
        end for the next call. Either way the walk is compiled and linear in the
        bytes (:func:`protocol.scan.scan`).
        """
        self._now = now
        if not self._buf and _crc16 is not None:
            fr = self._single(data)
            if fr is _SKIPPED:
                return []
            if fr is not None:
                return [fr]
        if self._buf:
            self._buf += data
            buf = bytes(self._buf)
        else:
            buf = data if type(data) is bytes else bytes(data)
        n = len(buf)
        if n == 0:
            return []
        rows = self._rows
        if rows.shape[0] < n // (HEADER_LEN + CRC_LEN) + 1:
            rows = self._rows = np.zeros((n // (HEADER_LEN + CRC_LEN) + 1, 3), dtype=np.int64)
        if self._pre.shape[0] < n + 1:
            self._pre = np.zeros(n + 1, dtype=np.int64)
        found, keep = _scan(np.frombuffer(buf, dtype=np.uint8), _EXTRA_TABLE, not self.datagram, rows,
                            self._counts, self._pre, _SHIFT)  # fmt: skip
        if keep < n:
            self._buf = bytearray(buf[keep:])
        elif self._buf:
            self._buf = bytearray()
        frames: list[Frame] = []
        unpack, frame_of = self._unpack, self.frame_of
        skip, verifier = self._skip, self.verifier
        for start, flen, msgid in rows[:found].tolist():
            if skip and msgid not in unpack:
                self.skipped += 1
                continue
            raw = buf[start : start + flen]
            if verifier is not None and not verifier.check(raw, self._now):
                self.rejected += 1
                continue
            frames.append(frame_of(raw, msgid))
        self.frames_ok += len(frames)
        return frames

    def frame_of(self, raw: bytes, msgid: int) -> Frame:
        """The :class:`Frame` of the valid frame ``raw`` (message ``msgid``), its fields unpacked
        if this reader's dialect knows the message (None otherwise); counts nothing."""
        fields = None
        up = self._unpack.get(msgid)
        if up is not None:
            unpack_from, size = up
            plen = raw[1]
            if plen >= size:
                fields = unpack_from(raw, HEADER_LEN)  # longer: extensions this dialect does not know
            else:  # MAVLink 2 trims trailing zero bytes of the payload
                fields = unpack_from(raw[HEADER_LEN : HEADER_LEN + plen] + bytes(size - plen))
        return _new_frame(Frame, (msgid, raw[5], raw[6], raw[4], fields, raw))  # Frame(...), without its Python __new__

    def _accept(self, raw: bytes, msgid: int) -> Frame:
        self.frames_ok += 1
        return self.frame_of(raw, msgid)

    def _single(self, data: bytes) -> Frame | None:
        """Fast path: ``data`` is exactly one valid frame (one datagram, one frame)."""
        n = len(data)
        if n < HEADER_LEN + CRC_LEN or data[0] != STX:
            return None
        plen = data[1]
        iflags = data[2]
        if n != HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if iflags == IFLAG_SIGNED else 0) or iflags > 1:
            return None
        msgid = data[7] | (data[8] << 8) | (data[9] << 16)
        if self._skip and msgid not in self._unpack:
            self.skipped += 1
            return _SKIPPED
        extra = self._crc_extra.get(msgid)
        end = HEADER_LEN + plen
        if extra is None or _crc16(_EXTRA[extra], _crc16(data[1:end])) != data[end] | (data[end + 1] << 8):
            return None  # the general path counts it
        raw = data if type(data) is bytes else bytes(data)
        if self.verifier is not None and not self.verifier.check(raw, self._now):
            self.rejected += 1
            return _SKIPPED
        return self._accept(raw, msgid)
