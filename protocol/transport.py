"""Byte transports behind pymavlink connection strings, for real-time endpoints.

``open_link("udpin:0.0.0.0:14550")``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
``tcpin:HOST:PORT`` or a serial device (``/dev/ttyUSB0`` or ``/dev/ttyUSB0,921600``)
gives a :class:`Link`: raw bytes in, raw bytes out. pymavlink's ``mavutil`` opens
and owns the socket or port; nothing here touches its parser or its process-wide
dialect (the endpoints of this project parse with their own
:class:`~protocol.codec.FrameReader`).

Datagram transports (UDP) hand over one datagram per read. Stream transports (TCP,
serial) are cut into whole frames first, so a receiver that treats every read as whole
frames (the firmware's compiled radio task) sees the same thing on every transport:
MAVLink 2 frames, and the MAVLink 1 frames (0xFE) whose CRC holds, which a UDP datagram
would have carried too (the companion recognises a MAVLink 1 autopilot by them).
"""

from __future__ import annotations


from pymavlink import mavutil

from .codec import _CRC_EXTRA, CRC_LEN, HEADER_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX, _crc

UDP_MAX = 65535
STX1 = 0xFE  # MAVLink 1 start byte
V1_HEADER_LEN = 6  # STX, len, seq, sysid, compid, msgid


class TransportError(ValueError):
    """A connection string that names no transport, or a port that cannot be opened."""


class _StreamFramer:
    """Cuts a byte stream into frames: MAVLink 2 candidates by the length in their header
    (the receiver checks the CRC), and MAVLink 1 frames whose CRC holds for a message of
    the dialect. A MAVLink 1 candidate whose CRC fails is one dropped byte, so a stray
    0xFE cannot swallow the frames after it. Bytes before a start byte are dropped."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.dropped = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b == STX:
                if n - i < HEADER_LEN:
                    break
                flen = HEADER_LEN + buf[i + 1] + CRC_LEN + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
            elif b == STX1:
                if n - i < V1_HEADER_LEN:
                    break
                flen = V1_HEADER_LEN + buf[i + 1] + CRC_LEN
            else:
                j = _next_start(buf, i)
                self.dropped += j - i
                i = j
                continue
            if n - i < flen:
                break
            if b == STX1 and not _v1_crc_ok(buf, i, flen):
                self.dropped += 1
                i += 1
                continue
            out.append(bytes(buf[i : i + flen]))
            i += flen
        del buf[:i]
        return out


def _next_start(buf: bytearray, i: int) -> int:
    """The first MAVLink 1 or 2 start byte at or after ``i`` (``len(buf)``: none)."""
    n = len(buf)
    j2, j1 = buf.find(STX, i), buf.find(STX1, i)
    return min(n if j2 < 0 else j2, n if j1 < 0 else j1)


def _v1_crc_ok(buf: bytearray, i: int, flen: int) -> bool:
    """Whether the MAVLink 1 frame ``buf[i:i + flen]`` has the CRC of its message (the
    CRC covers the bytes after STX, then the message's CRC_EXTRA)."""
    extra = _CRC_EXTRA.get(buf[i + 5])
    if extra is None:
        return False
    end = i + flen - CRC_LEN
    return _crc(buf[i + 1 : end], extra) == buf[end] | (buf[end + 1] << 8)


class Link:
    """One open connection: :meth:`recv_all` (non-blocking) and :meth:`send`."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._framer: _StreamFramer | None = None
        try:
            if url.startswith("udpin:"):
                self.conn = mavutil.mavudp(_hostport(url[6:]), input=True)
            elif url.startswith("udpout:"):
                self.conn = mavutil.mavudp(_hostport(url[7:]), input=False)
            elif url.startswith("tcp:"):
                self.conn = mavutil.mavtcp(_hostport(url[4:]), retries=3)
                self._framer = _StreamFramer()
            elif url.startswith("tcpin:"):
                self.conn = mavutil.mavtcpin(_hostport(url[6:]))
                self._framer = _StreamFramer()
            elif url.startswith(("/dev/", "COM")):
                dev, _, baud = url.partition(",")
                self.conn = mavutil.mavserial(dev, baud=int(baud or 115200))
                self._framer = _StreamFramer()
            else:
                raise TransportError(f"{url!r}: expected udpin:, udpout:, tcp:, tcpin: or a serial device")
        except TransportError:
            raise
        except (OSError, ValueError, ImportError) as e:
            raise TransportError(f"{url}: {e}") from None
        self.udp = self._framer is None
        self.datagrams_in = 0
        self.bytes_out = 0

    def fileno(self) -> int:
        return self.conn.port.fileno() if self.udp else self.conn.fd

    def recv_all(self, limit: int = 1024) -> list[bytes]:
        """Everything waiting now (at most ``limit`` reads): datagrams, or whole frames."""
        out: list[bytes] = []
        for _ in range(limit):
            try:
                data = self.conn.recv(UDP_MAX) if self.udp else self.conn.recv()
            except OSError:
                break
            if not data:
                break
            if isinstance(data, str):  # pymavlink's "nothing" on some paths
                data = data.encode("latin-1")
            self.datagrams_in += 1
            if self._framer is None:
                out.append(bytes(data))
            else:
                out.extend(self._framer.feed(bytes(data)))
        return out

    def send(self, data: bytes) -> None:
        self.bytes_out += len(data)
        self.conn.write(data)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


def _hostport(text: str) -> str:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise TransportError(f"{text!r}: expected HOST:PORT")
    return text


def open_link(url: str) -> Link:
    """Open a pymavlink-style connection string as a raw byte :class:`Link`."""
    return Link(url)
