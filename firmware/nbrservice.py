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

from .comms import RX_DROPPED, RX_REJECTED
from .companion import POS_LIMIT_M
from .neighbours import NBR_INVALID, nbr_hear
from .state import FLAG_NO_POSITION

F32 = np.float32
_LIM = POS_LIMIT_M  # positions farther than this from the origin are rejected as out of domain


class NeighbourTable:
    """The neighbour table of the robot whose state record is row ``i`` of ``records``
    (firmware/state.py: ``slot``, ``nbr_id``, the ``nbr_*`` fields, ``nbr_count``, ``fd``), shared,
    not copied. The slot allocator evicts the farthest from the record's own position ``z``
    when full; rejected and dropped updates are counted in its ``rx_counts``."""

    def __init__(self, records: np.ndarray, i: int) -> None:
        rec = records[i]
        self.records, self.index = records, i
        self.slot = rec["slot"]  # sysid -> slot, -1 none
        self.id = rec["nbr_id"]  # sysid per slot, -1 free
        self.xy = rec["nbr_xy"]  # the position the law uses, plane, m
        self.cen = rec["nbr_cen"]  # reported centroids, plane, m
        self.t_cen = rec["nbr_t_cen"]  # when they were heard, us
        self.state = rec["nbr_state"]  # neighbours.NBR_ALIVE / _LATE / _DEAD / _INVALID
        self.count = rec["nbr_count"]  # slots in use
        self.fd = rec["fd"]  # failure detector configuration (state.FD)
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
        if nbr_hear(self.records, self.index, t_us, sysid, F32(x), F32(y), F32(vx), F32(vy)) < 0:
            self.rx_counts[RX_DROPPED] += 1

    def hear_centroid(self, t_us: int, sysid: int, x: float, y: float, flags: int = 0) -> None:
        """A neighbour's centroid (plane frame, m) and COVERAGE_STATE flags heard at ``t_us``.
        A table entry starts from a position, never from a centroid alone; FLAG_NO_POSITION
        marks the entry invalid; a NaN or absurd centroid keeps the last one."""
        if sysid in (0, 255):
            return
        s = int(self.slot[sysid])
        if s < 0:
            return
        if flags & FLAG_NO_POSITION:
            self.state[s] = NBR_INVALID
            return
        if not (-_LIM < x < _LIM and -_LIM < y < _LIM):
            return  # NaN centroid: the neighbour has no valid cell; keep the last one
        self.cen[s] = x, y
        self.t_cen[s] = t_us
