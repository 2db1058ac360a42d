"""The node's telemetry tasks: the streams of :data:`firmware.scheduler.STREAMS`.

Each task reads the node's state and sends one message: LOCAL_POSITION_NED (the swarm's
positions), GLOBAL_POSITION_INT, COVERAGE_STATE (the swarm's centroids and the law's
report), HEARTBEAT and COVERAGE_TIMING (scheduler health). A task runs from the task table,
or once on MAV_CMD_REQUEST_MESSAGE.

The coverage plane is x east, y north (metres). MAVLink's LOCAL_POSITION_NED carries it as
x = north = plane y, y = east = plane x.

Unsigned, the four hot messages (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, COVERAGE_STATE,
HEARTBEAT, of both identities for a companion) are written by the compiled encoders of
:mod:`firmware.txframe` into one preallocated buffer and handed to the link as bytes; their
sequence numbers are the slots of :attr:`Telemetry.seqs`, which the node's pymavlink
endpoints share (``mav``: :data:`TX_OWN`, ``cmav``: :data:`TX_COVERAGE`, ``vmav``:
:data:`TX_VEHICLE`), so every frame of one identity is in one sequence. A signed endpoint
sends through pymavlink (signing is Python's), with the same bytes but the signature.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, Encoder
from protocol.frames import EARTH_RADIUS_M, plane_to_geodetic

from . import flight as FL
from . import txframe as T
from .comms import RX_BAD, RX_OK, RX_REJECTED
from .state import (
    GEO_LAT0,
    GEO_LON0,
    GEO_M_PER_RAD_LON,
    HOT_COV,
    HOT_GPI,
    HOT_HB,
    HOT_LPN,
    OUT_FIELDS,
    POS_TIMEOUT_US,
    TX_SLOTS,
)

if TYPE_CHECKING:
    from .node import FirmwareNode


def wire_int(v: float, limit: int) -> int:
    """A telemetry value rounded for an integer field: clamped to +-``limit``, 0 for NaN
    (``round(NaN)`` raises, and telemetry must never stop the task table)."""
    if v != v:
        return 0
    return max(-limit, min(limit, round(v))) if -1e18 < v < 1e18 else (limit if v > 0 else -limit)


_I32 = 2**31 - 1
_I16 = 2**15 - 1
_ZERO = np.float32(0.0)
# The control step's outputs COVERAGE_STATE carries, by their place in state.OUT_FIELDS.
_M, _CX, _CY, _E, _UX, _UY, _NCELL, _NUSED, _TF, _TG = (
    OUT_FIELDS.index(f) for f in ("m", "cx", "cy", "e", "ux", "uy", "ncell", "nused", "theta_f_norm",
                                  "theta_g_norm"))  # fmt: skip

# Slots of Telemetry.seqs: the sequence numbers of the node's three sending identities.
TX_OWN = 0  # the node's own component on the radio (node.mav)
TX_COVERAGE = 1  # the dialect's component on the radio (node.cmav)
TX_VEHICLE = 2  # the onboard-computer component on the vehicle link (node.vmav)
assert TX_SLOTS == 3
_VEHICLE_COMP = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # node.vmav's component
_GUIDED_ARMED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_HB_VEHICLE = (mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, _GUIDED_ARMED)
_HB_COMPANION = (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0)


@njit(cache=True)
def tx_position_plane(buf, seqs, slot, sysid, compid, boot_ms, z, u):  # pragma: no cover - compiled
    """LOCAL_POSITION_NED of plane position ``z`` moving at plane velocity ``u`` (float32[2],
    x east, y north) at zero altitude; bytes in ``buf[:returned]``."""
    return T.put_local_position_ned(buf, 0, seqs, slot, sysid, compid, boot_ms, z[1], z[0], _ZERO,
                                    u[1], u[0], _ZERO)  # fmt: skip


@njit(cache=True)
def tx_position_ned(buf, seqs, slot, sysid, compid, boot_ms, z, dv):  # pragma: no cover - compiled
    """LOCAL_POSITION_NED of plane position ``z``, ``dv`` = float32 (down m, vn, ve, vd m/s)."""
    return T.put_local_position_ned(buf, 0, seqs, slot, sysid, compid, boot_ms, z[1], z[0], dv[0],
                                    dv[1], dv[2], dv[3])  # fmt: skip


@njit(cache=True)
def tx_coverage(buf, seqs, slot, sysid, compid, boot_ms, z, out, rejected, mode, flags,
                flight_state):  # pragma: no cover - compiled  # fmt: skip
    """COVERAGE_STATE of own position ``z`` and the control step's ``out`` (state.OUT_FIELDS)."""
    return T.put_coverage_state(
        buf, 0, seqs, slot, sysid, compid, boot_ms, z[0], z[1], out[_CX], out[_CY], out[_M], out[_E],
        out[_UX], out[_UY], out[_TF], out[_TG], rejected, mode, np.int64(out[_NUSED]),
        np.int64(out[_NCELL]), flags, flight_state,
    )  # fmt: skip


_RAD2DEG = 180.0 / math.pi  # what math.degrees multiplies by
_EARTH_R = float(EARTH_RADIUS_M)
_MAV_STATE_ACTIVE = mavlink.MAV_STATE_ACTIVE
_HB_V_TYPE, _HB_V_AP, _HB_V_BASE = _HB_VEHICLE
_HDG_UNKNOWN = 65535
#: Kernels that compute in float64 by design (the geodetic conversion of GLOBAL_POSITION_INT,
#: as PX4's MapProjection::reproject does; docs/telemetry.md): the float32 check exempts them.
FLOAT64_KERNELS = ("gpi_wire", "wire_int_f64")


def geo_origin(origin: tuple[float, float, float]) -> tuple[tuple[float, float, float], int]:
    """The record's ``geo`` (state.GEO_*) and ``gpi_alt_mm`` of a mission origin (lat deg, lon deg,
    alt m): what :func:`protocol.frames.plane_to_geodetic` computes once per origin."""
    lat0, lon0, alt0 = origin
    return (lat0, lon0, _EARTH_R * math.cos(math.radians(lat0))), wire_int(alt0 * 1000, _I32)


@njit(cache=True)
def wire_int_f64(v, limit):  # pragma: no cover - compiled
    """:func:`wire_int` compiled: float64 ``v`` rounded half to even, clamped, 0 for NaN."""
    if math.isnan(v):
        return 0
    if not -1e18 < v < 1e18:
        return limit if v > 0 else -limit
    return max(-limit, min(limit, np.int64(np.rint(v))))


@njit(cache=True)
def gpi_wire(r):  # pragma: no cover - compiled
    """GLOBAL_POSITION_INT's lat, lon (degE7) and vx, vy (north, east, cm/s) of the record ``r``:
    its plane position through the geodetic origin ``r.geo`` and its velocity command, in
    float64, operation for operation what :meth:`Telemetry.global_position` computes in Python
    (protocol.frames.plane_to_geodetic, then wire_int)."""
    g = r.geo
    x = np.float64(r.z[0])
    y = np.float64(r.z[1])
    lat = g[GEO_LAT0] + (y / _EARTH_R) * _RAD2DEG
    lon = g[GEO_LON0] + (x / g[GEO_M_PER_RAD_LON]) * _RAD2DEG
    u = r.ctl.u
    return (wire_int_f64(lat * 1e7, _I32), wire_int_f64(lon * 1e7, _I32),
            wire_int_f64(np.float64(u[1]) * 100.0, _I16), wire_int_f64(np.float64(u[0]) * 100.0, _I16))  # fmt: skip


@njit(cache=True)
def _due(r, k, tick):  # pragma: no cover - compiled
    d = r.tx_div[k]
    return d > 0 and tick % d == r.tx_phase[k]


@njit(cache=True)
def tx_streams(records, j, t_us, tick, buf, off, ends, nf):  # pragma: no cover - compiled
    """The hot streams of ``records[j]`` due at base tick ``tick`` (its ``tx_div``/``tx_phase``),
    in task-table order (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, COVERAGE_STATE, HEARTBEAT),
    written at ``buf[off:]``, each frame's end offset appended to ``ends`` from ``nf``: the
    frames :meth:`Telemetry.position`, :meth:`~Telemetry.global_position`,
    :meth:`~Telemetry.coverage` and :meth:`~Telemetry.heartbeat` send for an unsigned robot
    that drives its vehicle itself (no companion). Returns (offset after the last frame, frames)."""
    r = records[j]
    seqs = r.tx_seq
    sysid = r.sysid
    ms = ((t_us - r.boot_us) // 1000) & 0xFFFFFFFF
    pos_ok = t_us - r.z_t_us <= POS_TIMEOUT_US
    c = r.ctl
    z = r.z
    if pos_ok and _due(r, HOT_LPN, tick):
        off = T.put_local_position_ned(buf, off, seqs, TX_OWN, sysid, r.compid, ms, z[1], z[0], _ZERO,
                                       c.u[1], c.u[0], _ZERO)  # fmt: skip
        ends[nf] = off
        nf += 1
    if pos_ok and _due(r, HOT_GPI, tick):
        lat, lon, vn, ve = gpi_wire(r)
        off = T.put_global_position_int(buf, off, seqs, TX_OWN, sysid, r.compid, ms, lat, lon, r.gpi_alt_mm,
                                        0, vn, ve, 0, _HDG_UNKNOWN)  # fmt: skip
        ends[nf] = off
        nf += 1
    if _due(r, HOT_COV, tick):
        rejected = (r.rejected_inputs + r.rx_counts[RX_REJECTED]) & 0xFFFF
        off = T.put_coverage_state(
            buf, off, seqs, TX_COVERAGE, sysid, COVERAGE_COMPID, ms, z[0], z[1], c.cx, c.cy, c.m, c.e,
            c.u[0], c.u[1], c.theta_f_norm, c.theta_g_norm, rejected, r.mode, np.int64(c.nused),
            np.int64(c.ncell), r.cov_flags, 0,
        )  # fmt: skip
        ends[nf] = off
        nf += 1
    if _due(r, HOT_HB, tick):
        off = T.put_heartbeat(buf, off, seqs, TX_OWN, sysid, r.compid, _HB_V_TYPE, _HB_V_AP, _HB_V_BASE,
                              r.mode, _MAV_STATE_ACTIVE)  # fmt: skip
        ends[nf] = off
        nf += 1
    return off, nf


@njit(cache=True)
def tx_timing(records, j, t_us, tick, buf, off, ends, nf):  # pragma: no cover - compiled
    """COVERAGE_TIMING of ``records[j]`` at base tick ``tick`` (its tick count during the tick),
    written at ``buf[off:]``, its end appended to ``ends`` at ``nf``: the frame
    :meth:`Telemetry.timing` sends for an unsigned robot stepped by a lockstep caller, whose
    real-time counters (slips, overruns) stay 0. Returns (offset after the frame, frames)."""
    r = records[j]
    ms = ((t_us - r.boot_us) // 1000) & 0xFFFFFFFF
    off = T.put_coverage_timing(buf, off, r.tx_seq, TX_COVERAGE, r.sysid, COVERAGE_COMPID, ms,
                                tick & 0xFFFFFFFF, 0, 0, r.rx_counts[RX_BAD] & 0xFFFF,
                                r.rx_counts[RX_OK] & 0xFFFF)  # fmt: skip
    ends[nf] = off
    return off, nf + 1


class Telemetry:
    """The stream tasks of ``node``; the encoders send through its endpoints (``node.mav``,
    and ``node.cmav`` for the dialect's messages, each with its own sequence)."""

    def __init__(self, node: FirmwareNode, seqs: np.ndarray, warm: bool = True) -> None:
        self.node = node
        self.seqs = seqs  # uint8[TX_SLOTS], shared with node.mav, node.cmav and node.vmav
        rec = node.rec  # what tx_streams reads besides the control step's state
        rec["boot_us"] = node.boot_us  # (and compid, set with the identity)
        geo, alt_mm = geo_origin(node.mission.origin)
        rec["geo"][:] = geo
        rec["gpi_alt_mm"] = alt_mm
        self.buf = np.zeros(T.FRAME_MAX, dtype=np.uint8)  # one frame at a time
        self._dv = np.zeros(4, dtype=np.float32)  # a companion's down and NED velocity, float32
        #: False: every message through pymavlink (``Encoder``), as a signed endpoint does;
        #: the same bytes (tested), kept to measure and check the compiled path against.
        self.compiled = True
        # Field order of these three is the wire order (checked by the encoder test).
        self.tx_lpn = Encoder(node.mav, mavlink.MAVLink_local_position_ned_message)
        self.tx_gpi = Encoder(node.mav, mavlink.MAVLink_global_position_int_message)
        self.tx_cov = Encoder(node.cmav, mavlink.MAVLink_coverage_state_message)
        if warm:
            self.warm()

    def warm(self) -> None:
        """Load the compiled encoders now, not in the first telemetry tick (nothing is sent and
        no sequence number is used)."""
        node, b, s = self.node, self.buf, np.zeros(TX_SLOTS, dtype=np.uint8)
        tx_position_plane(b, s, 0, 1, 1, 0, node.z, node.setpoint)
        tx_position_ned(b, s, 0, 1, 1, 0, node.z, self._dv)
        tx_coverage(b, s, 0, 1, 1, 0, node.z, node.out, 0, 0, 0, 0)
        T.put_global_position_int(b, 0, s, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        T.put_heartbeat(b, 0, s, 0, 1, 1, 0, 0, 0, 0, 0)
        T.put_coverage_timing(b, 0, s, 0, 1, 1, 0, 0, 0, 0, 0, 0)

    def _fast(self) -> bool:
        """The compiled path: radio frames unsigned (signing stays with pymavlink)."""
        return self.compiled and self.node.signer is None

    def tasks(self) -> dict[str, object]:
        """Task name (:attr:`StreamDef.task`) -> the task."""
        return {"position": self.position, "global_position": self.global_position,
                "coverage": self.coverage, "timing": self.timing, "heartbeat": self.heartbeat}  # fmt: skip

    def position(self, t_us: int) -> None:
        """LOCAL_POSITION_NED: own position and velocity (the law's command; a companion's
        vehicle: altitude and measured velocity), none without a valid position."""
        node = self.node
        comp = node.comp
        if comp is not None:  # mission plane, with altitude and the autopilot's measured velocity
            if comp.fi[FL.FI_ALIGNED] and node.pos_ok(t_us):
                vn, ve, vd = comp.vel_ned
                if self._fast():
                    dv = self._dv
                    dv[0], dv[1], dv[2], dv[3] = comp.z_down_m, vn, ve, vd  # as struct.pack rounds
                    ms = node.boot_ms(t_us)
                    self._radio(tx_position_ned(self.buf, self.seqs, TX_OWN, node.sysid,
                                                node.compid, ms, node.z, dv))  # fmt: skip
                    return
                x, y = node.z.tolist()
                self.tx_lpn.send(node.boot_ms(t_us), y, x, comp.z_down_m, vn, ve, vd)
            return
        if not node.pos_ok(t_us):
            return  # no position before the first fix or while the estimate is invalid
        if self._fast():
            self._radio(tx_position_plane(self.buf, self.seqs, TX_OWN, node.sysid, node.compid,
                                          node.boot_ms(t_us), node.z, node.setpoint))  # fmt: skip
            return
        x, y = node.z.tolist()
        vx, vy = node.setpoint.tolist()
        self.tx_lpn.send(node.boot_ms(t_us), y, x, 0.0, vy, vx, 0.0)  # plane -> NED

    def global_position(self, t_us: int) -> None:
        """GLOBAL_POSITION_INT: own position through the mission's geodetic origin."""
        node = self.node
        comp = node.comp
        origin = node.mission.origin
        if comp is not None:
            if comp.fi[FL.FI_ALIGNED] and node.pos_ok(t_us):
                x, y = node.z.tolist()
                lat, lon, _ = plane_to_geodetic(x, y, origin)
                alt = origin[2] - comp.z_down_m
                vn, ve, vd = comp.vel_ned
                self._send_gpi(
                    node.boot_ms(t_us), wire_int(lat * 1e7, _I32), wire_int(lon * 1e7, _I32),
                    wire_int(alt * 1000, _I32), wire_int(comp.alt_m * 1000, _I32),
                    wire_int(vn * 100, _I16), wire_int(ve * 100, _I16), wire_int(vd * 100, _I16),
                )  # fmt: skip
            return  # a companion reports its vehicle's altitude and measured velocity, once
        if not node.pos_ok(t_us):
            return
        x, y = node.z.tolist()
        vx, vy = node.setpoint.tolist()
        lat, lon, alt = plane_to_geodetic(x, y, origin)
        self._send_gpi(
            node.boot_ms(t_us), wire_int(lat * 1e7, _I32), wire_int(lon * 1e7, _I32),
            wire_int(alt * 1000, _I32), 0, wire_int(vy * 100, _I16), wire_int(vx * 100, _I16), 0,
        )  # fmt: skip

    def _send_gpi(self, *wire: int) -> None:
        """GLOBAL_POSITION_INT of the wire integers (time_boot_ms ... vz), heading unknown."""
        node = self.node
        if self._fast():
            self._radio(T.put_global_position_int(self.buf, 0, self.seqs, TX_OWN, node.sysid,
                                                  node.compid, *wire, 65535))  # fmt: skip
        else:
            self.tx_gpi.send(*wire, 65535)

    def _radio(self, n: int) -> None:
        """The frame the compiled encoder left in ``buf[:n]``, onto the radio."""
        self.node.radio_raw(self.buf[:n].tobytes())

    def coverage(self, t_us: int) -> None:
        """COVERAGE_STATE: the law's output (centroid, mass, E, command, RAFC weights), rejected
        inputs, mode, neighbours used, cell vertices, flags and the flight state."""
        node = self.node
        rejected = (node.rejected_inputs + int(node.rx_counts[RX_REJECTED])) & 0xFFFF
        if self._fast():
            fstate = 0 if node.comp is None else node.comp.state
            self._radio(tx_coverage(self.buf, self.seqs, TX_COVERAGE, node.sysid, COVERAGE_COMPID,
                                    node.boot_ms(t_us), node.z, node.out, rejected, node.mode,
                                    node.flags, fstate))  # fmt: skip
            return
        m, _, _, cx, cy, e, ux, uy, ncell, nused, theta_f, theta_g = node.out.tolist()  # OUT_FIELDS
        x, y = node.z.tolist()
        self.tx_cov.send(
            node.boot_ms(t_us), x, y, cx, cy, m, e, ux, uy, theta_f, theta_g,
            rejected, node.mode, int(nused), int(ncell), node.flags,
            0 if node.comp is None else node.comp.state,  # flight state; 0 is trimmed off the wire
        )  # fmt: skip

    def heartbeat(self, t_us: int) -> None:
        """HEARTBEAT: what this node is (a vehicle, or a companion) and how it is doing."""
        if self.node.comp is not None:
            self._companion_heartbeat()
        else:
            self._vehicle_heartbeat()

    def _companion_heartbeat(self) -> None:
        """What the companion is (an onboard controller, no autopilot of its own) and how it is
        doing; the autopilot's own HEARTBEAT reaches the radio forwarded, with its mode."""
        node = self.node
        status = node.comp.system_status()
        self._heartbeat(False, _HB_COMPANION, node.mode, status)
        self._heartbeat(True, _HB_COMPANION, node.mode, status)

    def _vehicle_heartbeat(self) -> None:
        """The ideal vehicle: the firmware is the vehicle (unchanged wire bytes)."""
        node = self.node
        self._heartbeat(False, _HB_VEHICLE, node.mode, mavlink.MAV_STATE_ACTIVE)
        if node.vmav is not None:  # the vehicle link's far end sees its companion alive
            self._heartbeat(True, _HB_COMPANION, 0, mavlink.MAV_STATE_ACTIVE)

    def _heartbeat(self, vehicle: bool, kind: tuple[int, int, int], mode: int, status: int) -> None:
        """One HEARTBEAT (type, autopilot, base_mode = ``kind``; custom_mode ``mode``) on the radio
        from the node's own component, or (``vehicle``) on the vehicle link from the
        onboard-computer component."""
        node = self.node
        signed = node.vsigner is not None if vehicle else node.signer is not None
        if not self.compiled or signed:
            (node.vmav if vehicle else node.mav).heartbeat_send(*kind, mode, status)
            return
        slot, comp = (TX_VEHICLE, _VEHICLE_COMP) if vehicle else (TX_OWN, node.compid)
        n = T.put_heartbeat(self.buf, 0, self.seqs, slot, node.sysid, comp, *kind, mode, status)
        (node.vehicle_raw if vehicle else node.radio_raw)(self.buf[:n].tobytes())

    def timing(self, t_us: int) -> None:
        """COVERAGE_TIMING: scheduler health and receive counters (compiled encoder unless
        signed, as the hot streams)."""
        node = self.node
        rx = node.rx_counts
        wire = (node.boot_ms(t_us), node.ticks & 0xFFFFFFFF, node.slips & 0xFFFF,
                node.overruns & 0xFFFF, int(rx[RX_BAD]) & 0xFFFF, int(rx[RX_OK]) & 0xFFFF)  # fmt: skip
        if self._fast():
            self._radio(T.put_coverage_timing(self.buf, 0, self.seqs, TX_COVERAGE, node.sysid,
                                              COVERAGE_COMPID, *wire))  # fmt: skip
        else:
            node.cmav.coverage_timing_send(*wire)
