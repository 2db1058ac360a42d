"""The node's neighbour table: its buffers and the updates the receive paths make.

Fixed capacity, allocated once (in the robot's state record); a sysid finds its slot in O(1). The compiled comms task
(firmware/comms.py) writes the table itself; :meth:`NeighbourTable.hear_position` and
:meth:`~NeighbourTable.hear_centroid` make the same updates with the same compiled kernels
(firmware/neighbours.py), for the signed receive path and for tools and tests that inject
neighbours directly. The failure detector's configuration (:attr:`~NeighbourTable.fd`) lives
here too; the node fills it from the parameters on a set event.
"""

from __future__ import annotations

import numpy as np

from . import control as C
from .comms import RX_DROPPED, RX_REJECTED
from .companion import POS_LIMIT_M
from .neighbours import NBR_INVALID, nbr_heard_position, nbr_slot

F32 = np.float32
_LIM = POS_LIMIT_M  # positions farther than this from the origin are rejected as out of domain


class NeighbourTable:
    """The neighbour table of one robot, on the fields of its state record ``rec``
    (firmware/state.py: ``slot``, ``nbr_id``, ``nbr_f``, ``nbr_t``, ``nbr_count``, ``fd``),
    shared, not copied. ``z`` (the robot's own position: the slot allocator evicts the
    farthest when full) and ``rx_counts`` (where rejected and dropped updates are counted)
    are the record's too."""

    def __init__(self, rec: np.void) -> None:
        self.slot = rec["slot"]  # sysid -> slot, -1 none
        self.id = rec["nbr_id"]  # sysid per slot, -1 free
        self.f = rec["nbr_f"]  # positions, velocities, centroids (control.NBR_*)
        self.t = rec["nbr_t"]  # times heard, state (control.NBRT_*)
        self.count = rec["nbr_count"]  # slots in use
        self.fd = rec["fd"]  # failure detector configuration (firmware/neighbours.py)
        self.z = rec["z"]
        self.rx_counts = rec["rx_counts"]
        self.capacity = len(self.id)

    @property
    def n(self) -> int:
        """Slots in use."""
        return int(self.count[0])

    def slot_of(self, sysid: int) -> int:
        """The table slot of ``sysid``, -1 if it has none."""
        return int(self.slot[sysid]) if 0 <= sysid < 256 else -1

    def hear_position(
        self, t_us: int, sysid: int, x: float, y: float, vx: float = 0.0, vy: float = 0.0
    ) -> None:
        """A neighbour's position (plane frame, m) and velocity (m/s) heard at ``t_us``: what
        the comms task does with a LOCAL_POSITION_NED. Out-of-domain positions and the
        broadcast/reserved sysids 0 and 255 are rejected (counted); absurd velocities become 0;
        a full table drops the newcomer (counted) unless it is nearer than the farthest."""
        if not (-_LIM < x < _LIM and -_LIM < y < _LIM) or sysid in (0, 255):
            self.rx_counts[RX_REJECTED] += 1
            return
        if not (-1e3 < vx < 1e3 and -1e3 < vy < 1e3):
            vx = vy = 0.0
        s = nbr_slot(sysid, F32(x), F32(y), self.z[0], self.z[1], self.slot, self.id, self.f, self.t,
                     self.count, self.rx_counts)  # fmt: skip
        if s < 0:
            self.rx_counts[RX_DROPPED] += 1
            return
        nbr_heard_position(s, t_us, F32(x), F32(y), F32(vx), F32(vy), self.f, self.t, self.fd)

    def hear_centroid(self, t_us: int, sysid: int, x: float, y: float, flags: int = 0) -> None:
        """A neighbour's centroid (plane frame, m) and COVERAGE_STATE flags heard at ``t_us``.
        A table entry starts from a position, never from a centroid alone; FLAG_NO_POSITION
        marks the entry invalid; a NaN or absurd centroid keeps the last one."""
        if sysid in (0, 255):
            return
        s = int(self.slot[sysid])
        if s < 0:
            return
        if flags & C.FLAG_NO_POSITION:
            self.t[s, C.NBRT_STATE] = NBR_INVALID
            return
        if not (-_LIM < x < _LIM and -_LIM < y < _LIM):
            return  # NaN centroid: the neighbour has no valid cell; keep the last one
        self.f[s, C.NBR_CX] = x
        self.f[s, C.NBR_CY] = y
        self.t[s, C.NBRT_CEN] = t_us
