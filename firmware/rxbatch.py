"""The batched receive: one compiled call delivers a base tick's datagrams to many robots.

A batched lockstep (sitl/sim/lockstep.py) keeps the state records of its robots in one
array. :class:`BatchReceiver` hands every datagram due for them in one base tick to
:func:`firmware.comms.rx_batch`, which runs each through the robot's own receive task
(:func:`firmware.comms.rx_frames`, with its want table) in order, as
:meth:`FirmwareNode.radio_in` would one at a time. Frames the compiled task hands back to
Python (the PARAM protocol, commands) are the caller's to hand on, at the place of their
datagram in the tick's arrival order (:meth:`BatchReceiver.hand_back`): then the service
sees them in the same order and at the same time as on the per-robot path, and so sends
the same replies in the same order.

A robot whose datagram handed frames back has its later datagrams of the same call left
unprocessed (a PARAM_SET may change what its receive task wants, or its failure detector);
:meth:`~BatchReceiver.hand_back` delivers them on the per-robot path after those frames.

:meth:`~BatchReceiver.deliver_spans` takes the tick's deliveries as the network's fan-out holds
them (every receiver's bytes in one buffer, with offsets; :func:`firmware.comms.rx_spans`), so
nothing is sliced or joined per receiver in Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import accumulate

import numba
import numpy as np

from protocol.scan import SHIFT

from .comms import PENDING_MAX, UDP_MAX, rx_batch, rx_spans
from .node import CRC_EXTRA, RX_WANTS, FirmwareNode

_NO_JIT = numba.config.DISABLE_JIT


class BatchReceiver:
    """The batched receive of one array of state records ``records`` (one row per robot;
    ``nodes[j]`` is the node whose record is row j, or None for a row it must not take:
    FirmwareNode.rx_batchable). Holds the scratch :func:`~firmware.comms.rx_batch` works in,
    allocated here and grown (outside the kernel) when a tick brings more datagrams than it
    has room for."""

    def __init__(self, records: np.ndarray, nodes: Sequence[FirmwareNode | None]) -> None:
        if len(nodes) != len(records):
            raise ValueError("one node (or None) per record row")
        for j, nd in enumerate(nodes):
            if nd is not None and (nd.records is not records or nd.index != j
                                   or not nd.rx_batchable):  # fmt: skip
                raise ValueError(f"row {j}: its node does not run on this row, or not rx_batchable")
        self.records, self.nodes = records, list(nodes)
        self.take = np.array([nd is not None for nd in nodes], dtype=np.uint8)
        self.blocked = np.zeros(len(records), dtype=np.uint8)
        self._grow(2 * len(records))
        self.pay = np.zeros(256, dtype=np.uint8)
        self.u32 = np.zeros(1, dtype=np.uint32)
        self.f32 = self.u32.view(np.float32)
        self.pre = np.zeros(UDP_MAX + 1, dtype=np.uint16)  # prefix CRCs of one datagram

    def _grow(self, cap: int) -> None:
        self.cap = cap
        self.rows = np.zeros(cap, dtype=np.int64)
        self.ends = np.zeros(cap, dtype=np.int64)
        self.n_pend = np.zeros(cap, dtype=np.int64)  # per datagram: frames handed back, or -1
        self.pending = np.zeros((cap, PENDING_MAX, 2), dtype=np.int64)

    def deliver(self, t_us: int, rows: list[int], datagrams: list[bytes]) -> int:
        """Datagram ``datagrams[e]`` to row ``rows[e]`` (a row with a node), all heard at
        ``t_us``, in this order, in one compiled call. Returns how many need Python: those
        with ``n_pend[e] != 0``, for :meth:`hand_back`."""
        m = len(rows)
        if m > self.cap:
            self._grow(2 * m)
        self.rows[:m] = rows
        self.ends[:m] = list(accumulate(map(len, datagrams)))
        buf = b"".join(datagrams)
        if not _NO_JIT:  # compiled, the bytes as an array; as plain Python, indexing bytes gives
            buf = np.frombuffer(buf, dtype=np.uint8)  # ints, as radio_in's bytes do (no uint8 wrap)
        return rx_batch(self.records, m, self.rows, buf, self.ends, t_us, CRC_EXTRA, RX_WANTS,
                        self.pending, self.n_pend, self.blocked, self.pay, self.u32, self.f32,
                        self.pre, SHIFT)  # fmt: skip

    def deliver_spans(self, t_us: int, data: bytes, starts: np.ndarray, robots: np.ndarray) -> int:
        """:meth:`deliver` of a base tick's deliveries as one buffer: receiver k's datagram is
        ``data[starts[k]:starts[k + 1]]`` (empty: none; int64 ``starts``), and row j is receiver
        ``robots[j]``. The rows with a node and a datagram, in row order, are the datagrams
        ``e`` = 0, 1, ... of :meth:`hand_back`. Returns how many need Python."""
        buf = data if _NO_JIT else np.frombuffer(data, dtype=np.uint8)  # as in deliver
        return rx_spans(self.records, self.take, robots, starts, buf, self.rows, t_us, CRC_EXTRA,
                        RX_WANTS, self.pending, self.n_pend, self.blocked, self.pay, self.u32,
                        self.f32, self.pre, SHIFT)[1]  # fmt: skip

    def hand_back(self, t_us: int, e: int, data: bytes) -> None:
        """What Python still owes datagram ``e`` (``data``) of the last :meth:`deliver`: the
        frames it handed back, to its node's service (FirmwareNode.radio_pending), or, if it
        was left unprocessed, the whole datagram on the node's own path. Call it for every
        datagram with ``n_pend[e] != 0``, in arrival order."""
        k = int(self.n_pend[e])
        node = self.nodes[int(self.rows[e])]
        if k > 0:
            node.radio_pending(t_us, data, self.pending[e], k)
        elif k < 0:
            node.radio_in(t_us, data)
