"""Byte transports behind pymavlink connection strings, for real-time endpoints.

``open_link("udpin:0.0.0.0:14550")``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
``tcpin:HOST:PORT`` or a serial device (``/dev/ttyUSB0`` or ``/dev/ttyUSB0,921600``)
gives a :class:`Link`: raw bytes in, raw bytes out. pymavlink's ``mavutil`` opens
and owns the socket or port; nothing here touches its parser or its process-wide
dialect (the endpoints of this project parse with their own
:class:`~protocol.codec.FrameReader`).

Datagram transports (UDP) hand over one datagram per read. Stream transports (TCP,
serial) are cut into whole MAVLink 2 frames first, so a receiver that treats every
read as whole frames (the firmware's compiled radio task) sees the same thing on
every transport.
"""

from __future__ import annotations


from pymavlink import mavutil

from .codec import CRC_LEN, HEADER_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX

UDP_MAX = 65535


class TransportError(ValueError):
    """A connection string that names no transport, or a port that cannot be opened."""


class _StreamFramer:
    """Cuts a byte stream into candidate MAVLink 2 frames (length from the header; the
    receiver checks the CRC). Bytes before an STX are dropped."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.dropped = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            if buf[i] != STX:
                j = buf.find(STX, i)
                j = n if j < 0 else j
                self.dropped += j - i
                i = j
                continue
            if n - i < HEADER_LEN:
                break
            flen = HEADER_LEN + buf[i + 1] + CRC_LEN + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
            if n - i < flen:
                break
            out.append(bytes(buf[i : i + flen]))
            i += flen
        del buf[:i]
        return out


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
