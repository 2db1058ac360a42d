"""The batched lockstep's base tick in one compiled call, for a swarm on pass-through links.

When one state-record array holds every robot (sitl/sim/lockstep.py's batched step), there is
no fault, no second clock and no simulated autopilot, every link hands frames on unchanged at
no delay to receivers fixed for the run (``RadioNetwork.passes_through``), and the ground
station takes datagrams in its compiled pass (``GroundStation.hears_compiled``), a base tick
between the world's steps is the same work every tick. :func:`fused_tick` does it in one
call, each part by the kernel its own path calls:

1. the frames the robots sent in the previous base tick, still in their transmit buffer,
   fanned out to each sender's receivers (``RadioNetwork.transmit_block`` then
   ``RadioNetwork.due_spans``: the same receivers, :func:`sitl.sim.network._gather`, and the
   same bytes in the same order, :func:`~sitl.sim.network.fan_sizes` and
   :func:`~sitl.sim.network.fan_copy`);
2. each robot's datagram through its receive task (:func:`firmware.comms.rx_spans`), then the
   ground station's through its compiled pass (:func:`groundstation.hear.hear`);
3. every robot's control-rate work and hot telemetry (:func:`firmware.batch.tick_batch`);
4. the vehicles' move (eq. (1): :func:`sitl.sim.lockstep.integrate_into`).

Python keeps what it keeps on the per-step path: the intruders, the sensor noise, the
E_true sample, the tlog write and the sink's frames (``GroundStation.accounted`` and
``GroundStation.heard``). Whatever else a tick needs of Python stops the call where it needs
it and Python finishes that step on the per-step path: frames a robot's receive hands back
(PARAM, commands), a ground-station datagram longer than its scratch, a robot with a Python
task due (its frames then go to the network as ``Simulation._tick_all`` hands them on). The
frames a tick sends stay in the transmit buffer for the next call only while nothing else is
on the air; otherwise they go to the network too, after what is there (the queue's order).
Both paths give the same bytes (tests/sitl/test_fused.py).

The call counts CPU cycles per part (:func:`cycles`, LLVM's ``readcyclecounter``), so the
loop's phase shares (``RunResult.phases_s``) split its wall time as measured.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from firmware.batch import TxBuffer, tick_batch
from firmware.comms import rx_spans
from firmware.node import CRC_EXTRA, RX_WANTS
from firmware.rxbatch import BatchReceiver
from groundstation.hear import hear
from groundstation.station import GroundStation
from protocol.codec import _EXTRA_TABLE
from protocol.scan import SHIFT

from .worldkernels import integrate_into, sense32
from .network import RadioNetwork, _gather, fan_copy, fan_sizes

#: ``stage`` bits of :func:`fused_tick`.
DELIVER = 1
TICK = 2

#: What a call ends with (``res[R_STATUS]``).
DONE = 0
NEED_ROOM = 1  # the fan-out needs res[R_NEED] bytes of room: nothing was changed
RX_SPECIAL = 2  # receive handed frames back: Python hands them on, then the ground station's
GCS_LATER = 3  # the ground station's datagram is longer than its scratch: Python's hear takes it
OVERFLOW = 4  # the transmit buffer was too small

#: Slots of ``res``: the status, then what the call did (R_GA:R_GB: the ground station's
#: datagram in the fan-out's buffer, R_END: that buffer's bytes).
R_STATUS, R_NEED, R_RX, R_FOUND, R_W, R_NEV, R_SENDERS, R_N, R_NA, R_NPY, R_GA, R_GB, R_END = range(13)
RES_LEN = 13

#: Slots of ``cyc``: cycles spent per phase of RunResult.phases_s.
C_FW, C_NET, C_GCS, C_WORLD = range(4)


@intrinsic
def _readcyclecounter(typingctx):  # pragma: no cover - compiled
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), []),
                                            "llvm.readcyclecounter")  # fmt: skip
        return builder.call(fn, [])

    return types.int64(), codegen


@njit(cache=True)
def cycles():  # pragma: no cover - compiled
    """The CPU's cycle counter (x86: the TSC), for shares of one call's time."""
    return _readcyclecounter()


@njit(cache=True)
def fused_tick(stage, t_us, tick, na_prev, g_time, zm, det, z, d, z_next,
               robots, buf, ends, first, act, srcs, lens, mem, mlen, neg, boff, bidx, brk, fo_out,
               fo_starts, fo_size, fo_pos, records, take, rows, extra, wants, pending, n_pend,
               blocked, pay, u32, f32, pre, shift, limit, z32, z_ok, limit32, u, vmax, dt, u64,
               res, cyc, g_extra, g_rows, g_counts, g_pre, g_slot, g_st, g_miss, g_cov, g_ctl,
               g_events, g_tlog, g_u4, g_emax, g_max_n):  # pragma: no cover - compiled  # fmt: skip
    """One base tick (time ``t_us``, tick ``tick``) of the module's steps: with ``stage`` &
    DELIVER, steps 1-2 for the ``na_prev`` senders of the previous tick (rows ``act[:na_prev]``
    of the transmit buffer ``buf``/``ends``/``first``, firmware.batch.TxBuffer; each sender's
    receivers at delay 0 ``bidx[boff[a]:boff[a + 1]]``, RadioNetwork's); with ``stage`` & TICK,
    steps 3-4 (the batch's tick into the same transmit buffer, the velocity commands into ``u``,
    the vehicles moved from ``z`` into ``z_next``). The other arrays are the scratch and state
    of the kernels called, as their own callers pass them (``srcs`` ... ``fo_pos``: the
    fan-out's; ``records`` ... ``shift``: the receive's, firmware.rxbatch.BatchReceiver;
    ``g_*``: the ground station's, groundstation.hear.HearState; ``g_max_n``: the longest
    datagram its scratch takes). Writes what it did into ``res`` (``R_*``) and adds its cycles
    per phase into ``cyc``."""
    c0 = cycles()
    nr = robots.shape[0]  # receivers 0 .. nr - 1 the robots, nr the ground station
    res[R_STATUS] = DONE
    if stage & DELIVER and na_prev > 0:
        for q in range(na_prev):  # the senders and each one's bytes
            j = act[q]
            srcs[q] = robots[j]
            f = first[j]
            lens[q] = ends[first[j + 1] - 1] - (ends[f - 1] if f else 0)
        _gather(srcs[:na_prev], boff, bidx, brk, boff, bidx, False, mem, mlen)
        for k in range(fo_size.shape[0]):
            fo_size[k] = 0
        acc = fan_sizes(neg[:na_prev], lens, mem, mlen, fo_starts, fo_size)
        if acc > fo_out.shape[0]:
            res[R_STATUS] = NEED_ROOM
            res[R_NEED] = acc
            return
        fan_copy(neg[:na_prev], lens, buf, mem, mlen, fo_starts, fo_out, fo_pos)
        res[R_END] = acc
        c1 = cycles()
        cyc[C_NET] += c1 - c0
        m, special = rx_spans(records, take, robots, fo_starts, fo_out, rows, t_us, extra, wants,
                              pending, n_pend, blocked, pay, u32, f32, pre, shift)  # fmt: skip
        res[R_RX] = m
        c0 = cycles()
        cyc[C_FW] += c0 - c1
        if special:
            res[R_STATUS] = RX_SPECIAL
            return
        a, b = fo_starts[nr], fo_starts[nr + 1]
        res[R_GA] = a
        res[R_GB] = b
        if b > a:
            if b - a > g_max_n:
                res[R_STATUS] = GCS_LATER
                return
            found, w, n_ev, senders = hear(fo_out[a:b], g_extra, g_rows, g_counts, g_pre, shift,
                                           g_time, g_slot, g_st, g_miss, g_cov, g_ctl, g_events,
                                           g_tlog, g_u4, g_emax)  # fmt: skip
            res[R_FOUND] = found
            res[R_W] = w
            res[R_NEV] = n_ev
            res[R_SENDERS] = senders
            c1 = cycles()
            cyc[C_GCS] += c1 - c0
            c0 = c1
    if stage & TICK:
        sense32(zm, limit, z32, z_ok)
        n, na, npy = tick_batch(records, robots, t_us, tick, z32, z_ok, det, det.shape[1], limit32,
                                u, buf, ends, first, act)  # fmt: skip
        res[R_N] = n
        res[R_NA] = na
        res[R_NPY] = npy
        c1 = cycles()
        cyc[C_FW] += c1 - c0
        if n < 0:
            res[R_STATUS] = OVERFLOW
            return
        for i in range(u.shape[0]):
            u64[i, 0] = np.float64(u[i, 0])  # as u.astype(np.float64)
            u64[i, 1] = np.float64(u[i, 1])
        integrate_into(z, u64, d, vmax, dt, z_next)
        cyc[C_WORLD] += cycles() - c1


class FusedTick:
    """What :func:`fused_tick` works in for one lockstep run, and what is left between calls:
    :attr:`held`, the senders whose frames of the last tick are still in the transmit buffer
    (0: none). Built when the run starts, from its one batch (``records``, ``robots``), its
    transmit buffer ``tx``, its batched receive ``rx``, its network ``net``
    (``net.passes_through``) and its ground station ``gcs`` (``gcs.hears_compiled``)."""

    def __init__(self, records: np.ndarray, robots: np.ndarray, tx: TxBuffer, rx: BatchReceiver,
                 net: RadioNetwork, gcs: GroundStation, limit: float, limit32: np.float32,
                 vmax: float, dt: float) -> None:  # fmt: skip
        n = len(robots)
        self.held = 0
        self.wall_ns = 0  # the calls' wall time, split over the phases by ``cyc`` (charge)
        self.res = np.zeros(RES_LEN, dtype=np.int64)
        self.cyc = np.zeros(4, dtype=np.int64)
        self.fo_out = np.zeros(len(tx.buf) * 2, dtype=np.uint8)  # grown when a tick needs more
        self.fo_starts = np.zeros(n + 2, dtype=np.int64)
        self.u = np.zeros((n, 2), dtype=np.float32)
        self.det0 = np.zeros((1, 0, 2), dtype=np.float32)  # a tick without the TICK stage
        self.n, self.rx, self.gcs = n, rx, gcs
        self._hs = gcs.hear_state[0]
        boff, bidx, brk = net.receivers_at0
        self._net = (robots, tx.buf, tx.ends, tx.first, tx.act, np.zeros(n, dtype=np.int64),
                     np.zeros(n, dtype=np.int64), np.zeros(max(1, len(bidx)), dtype=np.int64),
                     np.zeros(n, dtype=np.int64), np.full(n, -1, dtype=np.int64), boff, bidx, brk)
        self._tail = (np.zeros(n + 1, dtype=np.int64), np.zeros(n + 1, dtype=np.int64), records,
                      rx.take, limit, np.zeros((n, 2), dtype=np.float32),
                      np.zeros(n, dtype=np.bool_), limit32, self.u, vmax, dt,
                      np.zeros((n, 2)), self.res, self.cyc)  # fmt: skip
        self._args()

    def _args(self) -> None:
        """The arguments after the per-tick ones, from the arrays the receive and the ground
        station hold now (they grow theirs outside the kernel)."""
        rx = self.rx
        hs, counts, e_max = self.gcs.hear_state
        self._rx_arrays = (rx.rows, rx.pending, hs.rows, hs.st, hs.max_n)
        (fs, fp, records, take, limit, z32, z_ok, limit32, u, vmax, dt, u64, res,
         cyc) = self._tail  # fmt: skip
        self.args = (*self._net, self.fo_out, self.fo_starts, fs, fp, records, take, rx.rows,
                     CRC_EXTRA, RX_WANTS, rx.pending, rx.n_pend, rx.blocked, rx.pay, rx.u32,
                     rx.f32, rx.pre, SHIFT, limit, z32, z_ok, limit32, u, vmax, dt, u64, res, cyc,
                     _EXTRA_TABLE, hs.rows, counts, hs.pre, hs.slot, hs.st, hs.miss, hs.cov,
                     hs.ctl, hs.events, hs.tlog, hs.u4, e_max, hs.max_n)  # fmt: skip

    def refresh(self) -> None:
        """Take the receive's and the ground station's arrays again if either grew them."""
        hs, rx = self._hs, self.rx
        rows, pending, g_rows, g_st, max_n = self._rx_arrays
        if (hs.max_n != max_n or hs.rows is not g_rows or hs.st is not g_st or rx.rows is not rows
                or rx.pending is not pending):  # fmt: skip
            self._args()

    def grow(self, need: int) -> None:
        """Room in the fan-out's buffer for ``need`` bytes."""
        self.fo_out = np.zeros(max(need, 2 * len(self.fo_out)), dtype=np.uint8)
        self._args()

    def charge(self) -> dict[str, int]:
        """The calls' wall nanoseconds per phase (``firmware``, ``network``, ``groundstation``,
        ``world``), split as their cycles were."""
        cyc = self.cyc.tolist()
        tot = sum(cyc) or 1
        names = ("firmware", "network", "groundstation", "world")
        return {p: self.wall_ns * cyc[q] // tot for p, q in zip(names, (C_FW, C_NET, C_GCS, C_WORLD))}
