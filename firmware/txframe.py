"""The firmware's compiled transmit path: hot telemetry frames into a preallocated buffer.

Every robot sends LOCAL_POSITION_NED, GLOBAL_POSITION_INT, COVERAGE_STATE,
HEARTBEAT and COVERAGE_TIMING at fixed rates; these functions write one complete,
unsigned MAVLink 2 frame of each into a caller-owned ``uint8`` buffer, byte for byte what pymavlink
packs for the same values: header (no incompat/compat flags), payload in wire
order with its trailing zero bytes trimmed (at least one byte stays), CRC-16/X.25
over header and payload plus the message's CRC_EXTRA.

Each ``put_*`` function takes ``(buf, off, seqs, slot, sysid, compid, <fields>)``,
writes the frame at ``buf[off:]`` and returns the offset after it, so calls chain
(``o = put_a(buf, o, ...); o = put_b(buf, o, ...)``). The frame's sequence number
is ``seqs[slot]`` (a uint8 array), advanced by one; the Python endpoint of the same
(sysid, compid) reads and advances the same element
(:class:`protocol.codec.SharedSeqMAVLink`), so the frames pymavlink packs
(PARAM_VALUE, STATUSTEXT, COMMAND_ACK, signed frames) and these form one gap-free
sequence. If ``off`` is negative or the untrimmed frame does not fit, nothing is
written, the sequence is not advanced and -1 is returned (so does every later call
of a chain). Signing stays in Python: a signed endpoint packs with pymavlink.

Fields are taken in the order of the message definition, as pymavlink's
``*_send`` methods take them. Integers are written modulo their field width (two's
complement), floats rounded to float32 as ``struct.pack`` does; a float beyond
float32's range becomes an infinity (pymavlink raises instead). A NaN keeps its sign
and payload with the quiet bit set, which is what the float64 round trip of a
pymavlink call does to it.

These are plain ``njit`` functions over arrays and scalars, allocation-free and
without Python objects, so compiled kernels (a control-rate tick, a batched
lockstep writing many robots' frames into one buffer) call them directly. Pass
float32 values: a float64 argument compiles a float64 variant. They also run as
plain Python (``NUMBA_DISABLE_JIT=1``).

Message ids, field offsets, payload sizes and CRC_EXTRA come from the generated
dialect at import; a dialect whose layout of these messages no longer matches
what the functions write (a field added, removed or retyped) fails at import
instead of sending wrong bytes. The kernel cache key (``firmware/__init__.py``)
covers the dialect, so a regenerated one recompiles these functions.
"""

from __future__ import annotations

import inspect
import struct

import numpy as np
from numba import njit

from protocol import mavlink_swarmcov as mavlink

from .comms import crc16, crc16_byte

STX = mavlink.PROTOCOL_MARKER_V2
HEADER_LEN = 10
CRC_LEN = 2


def _layout(cls: type, spec: str) -> dict[str, int]:
    """Payload offset of every field of ``cls``. ``spec`` ("name=code ...", struct codes) is what
    the encoders below write: it must name every field of the message with its wire type."""
    codes = dict(item.split("=") for item in spec.split())
    fmt = cls.unpacker.format
    if set(codes) != set(cls.ordered_fieldnames) or any(cls.array_lengths):
        raise ImportError(f"txframe: {cls.msgname} fields changed: {cls.ordered_fieldnames}")
    off, pos = {}, 0
    for name, code in zip(cls.ordered_fieldnames, fmt[1:], strict=True):
        if code != codes[name]:
            want = codes[name]
            raise ImportError(
                f"txframe: {cls.msgname}.{name} is {code!r}, the encoder writes {want!r}"
            )
        off[name] = pos
        pos += struct.calcsize("<" + code)
    if pos != cls.unpacker.size:
        raise ImportError(f"txframe: {cls.msgname} layout is not packed")
    return off


_LPN = mavlink.MAVLink_local_position_ned_message
_GPI = mavlink.MAVLink_global_position_int_message
_COV = mavlink.MAVLink_coverage_state_message
_HB = mavlink.MAVLink_heartbeat_message
_TIM = mavlink.MAVLink_coverage_timing_message

_o = _layout(_LPN, "time_boot_ms=I x=f y=f z=f vx=f vy=f vz=f")
LPN_ID, LPN_EXTRA, LPN_SIZE = _LPN.id, _LPN.crc_extra, _LPN.unpacker.size
LPN_TIME, LPN_X, LPN_Y, LPN_Z = _o["time_boot_ms"], _o["x"], _o["y"], _o["z"]
LPN_VX, LPN_VY, LPN_VZ = _o["vx"], _o["vy"], _o["vz"]

_o = _layout(_GPI, "time_boot_ms=I lat=i lon=i alt=i relative_alt=i vx=h vy=h vz=h hdg=H")
GPI_ID, GPI_EXTRA, GPI_SIZE = _GPI.id, _GPI.crc_extra, _GPI.unpacker.size
GPI_TIME, GPI_LAT, GPI_LON = _o["time_boot_ms"], _o["lat"], _o["lon"]
GPI_ALT, GPI_RALT, GPI_HDG = _o["alt"], _o["relative_alt"], _o["hdg"]
GPI_VX, GPI_VY, GPI_VZ = _o["vx"], _o["vy"], _o["vz"]

_o = _layout(
    _COV,
    "time_boot_ms=I pos_x=f pos_y=f centroid_x=f centroid_y=f mass=f error=f cmd_vx=f cmd_vy=f"
    " theta_f_norm=f theta_g_norm=f rejected_inputs=H controller=B neighbours=B cell_vertices=B"
    " flags=B flight_state=B",
)
COV_ID, COV_EXTRA, COV_SIZE = _COV.id, _COV.crc_extra, _COV.unpacker.size
COV_TIME, COV_PX, COV_PY = _o["time_boot_ms"], _o["pos_x"], _o["pos_y"]
COV_CX, COV_CY, COV_MASS, COV_ERR = _o["centroid_x"], _o["centroid_y"], _o["mass"], _o["error"]
COV_UX, COV_UY, COV_TF, COV_TG = _o["cmd_vx"], _o["cmd_vy"], _o["theta_f_norm"], _o["theta_g_norm"]
COV_REJ, COV_CTL, COV_NBR = _o["rejected_inputs"], _o["controller"], _o["neighbours"]
COV_NCELL, COV_FLAGS, COV_FSTATE = _o["cell_vertices"], _o["flags"], _o["flight_state"]

_o = _layout(_HB, "custom_mode=I type=B autopilot=B base_mode=B system_status=B mavlink_version=B")
HB_ID, HB_EXTRA, HB_SIZE = _HB.id, _HB.crc_extra, _HB.unpacker.size
HB_CUSTOM, HB_TYPE, HB_AP, HB_BASE = _o["custom_mode"], _o["type"], _o["autopilot"], _o["base_mode"]
HB_STATUS, HB_VERSION = _o["system_status"], _o["mavlink_version"]
# The protocol fills it in (``uint8_t_mavlink_version``): the dialect's default of heartbeat_send.
_hb_send = inspect.signature(mavlink.MAVLink.heartbeat_send)
HB_MAVLINK_VERSION = _hb_send.parameters["mavlink_version"].default

_o = _layout(_TIM, "time_boot_ms=I ticks=I slips=H overruns=H frames_bad=H frames_ok=H")
TIM_ID, TIM_EXTRA, TIM_SIZE = _TIM.id, _TIM.crc_extra, _TIM.unpacker.size
TIM_TIME, TIM_TICKS, TIM_SLIPS, TIM_OVER = _o["time_boot_ms"], _o["ticks"], _o["slips"], _o["overruns"]
TIM_BAD, TIM_OK = _o["frames_bad"], _o["frames_ok"]
del _o, _hb_send

#: Bytes the largest of these frames can take untrimmed (one of each hot stream: 4x this).
FRAME_MAX = HEADER_LEN + max(LPN_SIZE, GPI_SIZE, COV_SIZE, HB_SIZE, TIM_SIZE) + CRC_LEN


@njit(cache=True)
def _int(buf, p, v, n):  # pragma: no cover - compiled
    """``v`` as an n-byte little-endian integer (two's complement, modulo 2^(8n))."""
    v = np.int64(v)
    for k in range(n):
        buf[p + k] = (v >> (8 * k)) & 0xFF


@njit(cache=True)
def _f32(buf, p, x):  # pragma: no cover - compiled
    """``x`` as a little-endian float32; a NaN quieted like a float64 round trip would."""
    u = np.int64(np.float32(x).view(np.uint32))
    if (u & 0x7F800000) == 0x7F800000 and (u & 0x007FFFFF) != 0:
        u |= 0x00400000
    for k in range(4):
        buf[p + k] = (u >> (8 * k)) & 0xFF


@njit(cache=True)
def _room(buf, off, size):  # pragma: no cover - compiled
    return off >= 0 and off + HEADER_LEN + size + CRC_LEN <= buf.shape[0]


@njit(cache=True)
def _close(buf, off, size, msgid, extra, seqs, slot, sysid, compid):  # pragma: no cover - compiled
    """Header and CRC around the payload already at buf[off + 10:]: trims trailing zero bytes
    (MAVLink 2; one byte at least) and takes and advances the sequence number."""
    p = off + HEADER_LEN
    plen = size
    while plen > 1 and buf[p + plen - 1] == 0:
        plen -= 1
    seq = seqs[slot]
    buf[off] = STX
    buf[off + 1] = plen
    buf[off + 2] = 0  # incompat flags: unsigned
    buf[off + 3] = 0  # compat flags
    buf[off + 4] = seq
    buf[off + 5] = np.int64(sysid) & 0xFF
    buf[off + 6] = np.int64(compid) & 0xFF
    _int(buf, off + 7, msgid, 3)
    end = p + plen
    crc = crc16_byte(extra, crc16(buf, off + 1, end, 0xFFFF))
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    seqs[slot] = (np.int64(seq) + 1) & 0xFF
    return end + CRC_LEN


@njit(cache=True)
def put_local_position_ned(
    buf, off, seqs, slot, sysid, compid, time_boot_ms, x, y, z, vx, vy, vz
):  # pragma: no cover
    """LOCAL_POSITION_NED (NED metres and m/s); returns the offset after the frame, or -1."""
    if not _room(buf, off, LPN_SIZE):
        return -1
    p = off + HEADER_LEN
    _int(buf, p + LPN_TIME, time_boot_ms, 4)
    _f32(buf, p + LPN_X, x)
    _f32(buf, p + LPN_Y, y)
    _f32(buf, p + LPN_Z, z)
    _f32(buf, p + LPN_VX, vx)
    _f32(buf, p + LPN_VY, vy)
    _f32(buf, p + LPN_VZ, vz)
    return _close(buf, off, LPN_SIZE, LPN_ID, LPN_EXTRA, seqs, slot, sysid, compid)


@njit(cache=True)
def put_global_position_int(
    buf, off, seqs, slot, sysid, compid, time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg
):  # pragma: no cover - compiled
    """GLOBAL_POSITION_INT (wire integers: degE7, mm, cm/s, cdeg); the offset after it, or -1."""
    if not _room(buf, off, GPI_SIZE):
        return -1
    p = off + HEADER_LEN
    _int(buf, p + GPI_TIME, time_boot_ms, 4)
    _int(buf, p + GPI_LAT, lat, 4)
    _int(buf, p + GPI_LON, lon, 4)
    _int(buf, p + GPI_ALT, alt, 4)
    _int(buf, p + GPI_RALT, relative_alt, 4)
    _int(buf, p + GPI_VX, vx, 2)
    _int(buf, p + GPI_VY, vy, 2)
    _int(buf, p + GPI_VZ, vz, 2)
    _int(buf, p + GPI_HDG, hdg, 2)
    return _close(buf, off, GPI_SIZE, GPI_ID, GPI_EXTRA, seqs, slot, sysid, compid)


@njit(cache=True)
def put_coverage_state(
    buf,
    off,
    seqs,
    slot,
    sysid,
    compid,
    time_boot_ms,
    pos_x,
    pos_y,
    centroid_x,
    centroid_y,
    mass,
    error,
    cmd_vx,
    cmd_vy,
    theta_f_norm,
    theta_g_norm,
    rejected_inputs,
    controller,
    neighbours,
    cell_vertices,
    flags,
    flight_state,
):  # pragma: no cover - compiled
    """The dialect's COVERAGE_STATE; the offset after the frame, or -1."""
    if not _room(buf, off, COV_SIZE):
        return -1
    p = off + HEADER_LEN
    _int(buf, p + COV_TIME, time_boot_ms, 4)
    _f32(buf, p + COV_PX, pos_x)
    _f32(buf, p + COV_PY, pos_y)
    _f32(buf, p + COV_CX, centroid_x)
    _f32(buf, p + COV_CY, centroid_y)
    _f32(buf, p + COV_MASS, mass)
    _f32(buf, p + COV_ERR, error)
    _f32(buf, p + COV_UX, cmd_vx)
    _f32(buf, p + COV_UY, cmd_vy)
    _f32(buf, p + COV_TF, theta_f_norm)
    _f32(buf, p + COV_TG, theta_g_norm)
    _int(buf, p + COV_REJ, rejected_inputs, 2)
    _int(buf, p + COV_CTL, controller, 1)
    _int(buf, p + COV_NBR, neighbours, 1)
    _int(buf, p + COV_NCELL, cell_vertices, 1)
    _int(buf, p + COV_FLAGS, flags, 1)
    _int(buf, p + COV_FSTATE, flight_state, 1)
    return _close(buf, off, COV_SIZE, COV_ID, COV_EXTRA, seqs, slot, sysid, compid)


@njit(cache=True)
def put_heartbeat(
    buf, off, seqs, slot, sysid, compid, mav_type, autopilot, base_mode, custom_mode, system_status
):  # pragma: no cover - compiled
    """HEARTBEAT (``mavlink_version`` filled in by the protocol); the offset after it, or -1."""
    if not _room(buf, off, HB_SIZE):
        return -1
    p = off + HEADER_LEN
    _int(buf, p + HB_CUSTOM, custom_mode, 4)
    _int(buf, p + HB_TYPE, mav_type, 1)
    _int(buf, p + HB_AP, autopilot, 1)
    _int(buf, p + HB_BASE, base_mode, 1)
    _int(buf, p + HB_STATUS, system_status, 1)
    _int(buf, p + HB_VERSION, HB_MAVLINK_VERSION, 1)
    return _close(buf, off, HB_SIZE, HB_ID, HB_EXTRA, seqs, slot, sysid, compid)


@njit(cache=True)
def put_coverage_timing(
    buf, off, seqs, slot, sysid, compid, time_boot_ms, ticks, slips, overruns, frames_bad, frames_ok
):  # pragma: no cover - compiled
    """COVERAGE_TIMING (scheduler health, receive counters); the offset after it, or -1."""
    if not _room(buf, off, TIM_SIZE):
        return -1
    p = off + HEADER_LEN
    _int(buf, p + TIM_TIME, time_boot_ms, 4)
    _int(buf, p + TIM_TICKS, ticks, 4)
    _int(buf, p + TIM_SLIPS, slips, 2)
    _int(buf, p + TIM_OVER, overruns, 2)
    _int(buf, p + TIM_BAD, frames_bad, 2)
    _int(buf, p + TIM_OK, frames_ok, 2)
    return _close(buf, off, TIM_SIZE, TIM_ID, TIM_EXTRA, seqs, slot, sysid, compid)
