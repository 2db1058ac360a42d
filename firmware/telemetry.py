"""The node's telemetry tasks: the streams of :data:`firmware.scheduler.STREAMS`.

Each task reads the node's state and sends one message: LOCAL_POSITION_NED (the swarm's
positions), GLOBAL_POSITION_INT, COVERAGE_STATE (the swarm's centroids and the law's
report), HEARTBEAT and COVERAGE_TIMING (scheduler health). A task runs from the task table,
or once on MAV_CMD_REQUEST_MESSAGE.

The coverage plane is x east, y north (metres). MAVLink's LOCAL_POSITION_NED carries it as
x = north = plane y, y = east = plane x.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import Encoder
from protocol.frames import plane_to_geodetic

from . import flight as FL
from .comms import RX_BAD, RX_OK, RX_REJECTED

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


class Telemetry:
    """The stream tasks of ``node``; the encoders send through its endpoints (``node.mav``,
    and ``node.cmav`` for the dialect's messages, each with its own sequence)."""

    def __init__(self, node: FirmwareNode) -> None:
        self.node = node
        # Field order of these three is the wire order (checked by the encoder test).
        self.tx_lpn = Encoder(node.mav, mavlink.MAVLink_local_position_ned_message)
        self.tx_gpi = Encoder(node.mav, mavlink.MAVLink_global_position_int_message)
        self.tx_cov = Encoder(node.cmav, mavlink.MAVLink_coverage_state_message)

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
                x, y = node.z.tolist()
                vn, ve, vd = comp.vel_ned
                self.tx_lpn.send(node.boot_ms(t_us), y, x, comp.z_down_m, vn, ve, vd)
            return
        if not node.pos_ok(t_us):
            return  # no position before the first fix or while the estimate is invalid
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
                self.tx_gpi.send(
                    node.boot_ms(t_us), wire_int(lat * 1e7, _I32), wire_int(lon * 1e7, _I32),
                    wire_int(alt * 1000, _I32), wire_int(comp.alt_m * 1000, _I32),
                    wire_int(vn * 100, _I16), wire_int(ve * 100, _I16), wire_int(vd * 100, _I16), 65535,
                )  # fmt: skip
            return  # a companion reports its vehicle's altitude and measured velocity, once
        if not node.pos_ok(t_us):
            return
        x, y = node.z.tolist()
        vx, vy = node.setpoint.tolist()
        lat, lon, alt = plane_to_geodetic(x, y, origin)
        self.tx_gpi.send(
            node.boot_ms(t_us), wire_int(lat * 1e7, _I32), wire_int(lon * 1e7, _I32),
            wire_int(alt * 1000, _I32), 0, wire_int(vy * 100, _I16), wire_int(vx * 100, _I16), 0, 65535,
        )  # fmt: skip

    def coverage(self, t_us: int) -> None:
        """COVERAGE_STATE: the law's output (centroid, mass, E, command, RAFC weights), rejected
        inputs, mode, neighbours used, cell vertices, flags and the flight state."""
        node = self.node
        m, _, _, cx, cy, e, ux, uy, ncell, nused, theta_f, theta_g = node.out.tolist()  # state.OUT_FIELDS
        x, y = node.z.tolist()
        rejected = (node.rejected_inputs + int(node.rx_counts[RX_REJECTED])) & 0xFFFF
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
        for mav in (node.mav, node.vmav):
            mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, node.mode,
                               status)  # fmt: skip

    def _vehicle_heartbeat(self) -> None:
        """The ideal vehicle: the firmware is the vehicle (unchanged wire bytes)."""
        node = self.node
        node.mav.heartbeat_send(
            mavlink.MAV_TYPE_GROUND_ROVER,
            mavlink.MAV_AUTOPILOT_GENERIC,
            mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            node.mode,
            mavlink.MAV_STATE_ACTIVE,
        )
        if node.vmav is not None:  # the vehicle link's far end sees its companion alive
            node.vmav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)  # fmt: skip

    def timing(self, t_us: int) -> None:
        """COVERAGE_TIMING: scheduler health and receive counters."""
        node = self.node
        rx = node.rx_counts
        node.cmav.coverage_timing_send(
            node.boot_ms(t_us),
            node.ticks & 0xFFFFFFFF,
            node.slips & 0xFFFF,
            node.overruns & 0xFFFF,
            int(rx[RX_BAD]) & 0xFFFF,
            int(rx[RX_OK]) & 0xFFFF,
        )
