"""The batched lockstep's base tick in one compiled call, for a swarm on pass-through or lossy
links.

When one state-record array holds every robot (sitl/sim/lockstep.py's batched step), there is
no fault, no second clock and no simulated autopilot, every link hands frames on unchanged at
no delay to receivers fixed for the run (``RadioNetwork.passes_through``), or does so but for
a loss stage one LossBank runs (``RadioNetwork.banked_through``), and the ground station takes
datagrams in its compiled pass (``GroundStation.hears_compiled``), a base tick between the
world's steps is the same work every tick. :func:`fused_tick` (:func:`fused_tick_banked` on
lossy links) does it in one call, each part by the kernel its own path calls:

1. the frames the robots sent in the previous base tick, still in their transmit buffer,
   fanned out to each sender's receivers (``RadioNetwork.transmit_block`` then
   ``RadioNetwork.due_spans``: the same receivers, :func:`sitl.sim.network._gather`, and the
   same bytes in the same order, :func:`~sitl.sim.network.fan_sizes` and
   :func:`~sitl.sim.network.fan_copy`; on lossy links each frame through each of its links'
   loss stage in send order, as ``RadioNetwork._transmit`` puts it, :func:`fan_banked`);
2. each robot's datagram through its receive task (:func:`firmware.comms.rx_spans`), then the
   ground station's through its compiled pass (:func:`groundstation.hear.hear`);
3. every robot's control-rate work and hot telemetry (:func:`firmware.batch.tick_batch`);
4. the vehicles' move (eq. (1): :func:`sitl.sim.worldkernels.integrate_into`).

Python keeps what it keeps on the per-step path: the intruders, the sensor noise, the
E_true sample, the tlog write and the sink's frames (``GroundStation.accounted`` and
``GroundStation.heard``). Whatever else a tick needs of Python stops the call where it needs
it and Python finishes that step on the per-step path: frames a robot's receive hands back
(PARAM, commands), a ground-station datagram longer than its scratch, a fan-out that needs
more room, lossy links whose rows of uniforms run short, a robot with a Python task due (its frames then go to the network as ``Simulation._tick_all`` hands them on). The
frames a tick sends stay in the transmit buffer for the next call only while nothing else is
on the air; otherwise they go to the network too, after what is there (the queue's order).
Both paths give the same bytes (tests/sitl/test_fused.py).

The call counts CPU cycles per part (:func:`cycles`, LLVM's ``readcyclecounter``: the TSC on
x86), so the loop's phase shares (``RunResult.phases_s``) split its wall time as measured.
Elsewhere (an ARM companion computer: its cycle counter may trap in user space) nothing is
counted, and the whole call counts as firmware (:meth:`FusedTick.charge`).
"""

from __future__ import annotations

import platform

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
from protocol.netem import LossBank, _loss_stage
from protocol.scan import SHIFT

from .network import RadioNetwork, _gather, fan_copy, fan_sizes
from .worldkernels import integrate_into, sense32

#: Whether the CPU's cycle counter is there to read (x86's TSC).
HAS_CYCLES = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")

#: ``stage`` bits of :func:`fused_tick`.
DELIVER = 1
TICK = 2

#: What a call ends with (``res[R_STATUS]``).
DONE = 0
NEED_ROOM = 1  # the fan-out needs res[R_NEED] bytes of room: nothing was changed
RX_SPECIAL = 2  # receive handed frames back: Python hands them on, then the ground station's
GCS_LATER = 3  # the ground station's datagram is longer than its scratch: Python's hear takes it
OVERFLOW = 4  # the transmit buffer was too small
NEED_DRAWS = 5  # res[R_NEED] LossBank rows (in its need) want more uniforms: nothing was drawn

#: Slots of ``res``: the status, then what the call did (R_GA:R_GB: the ground station's
#: datagram in the fan-out's buffer, R_END: that buffer's bytes).
R_STATUS, R_NEED, R_RX, R_FOUND, R_W, R_NEV, R_SENDERS, R_N, R_NA, R_NPY, R_GA, R_GB, R_END = range(13)
R_EVENTS = 13  # the queue entries a lossy tick's frames would have been (fan_banked)
RES_LEN = 14

#: Slots of ``cyc``: cycles spent per phase of RunResult.phases_s.
C_FW, C_NET, C_GCS, C_WORLD = range(4)


@intrinsic
def _readcyclecounter(typingctx):  # pragma: no cover - compiled
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), []),
                                            "llvm.readcyclecounter")  # fmt: skip
        return builder.call(fn, [])

    return types.int64(), codegen


if HAS_CYCLES:

    @njit(cache=True)
    def cycles():  # pragma: no cover - compiled
        """The CPU's cycle counter (x86: the TSC), for shares of one call's time."""
        return _readcyclecounter()

else:

    @njit(cache=True)
    def cycles():  # pragma: no cover - compiled
        """No cycle counter to read: 0."""
        return 0


@njit(cache=True)
def fused_tick(stage, t_us, tick, na_prev, g_time, tlog_off, zm, det, z, d, z_next,
               srcs, lens, mem, mlen, neg, boff, bidx, brk,
               robots, buf, ends, first, act, fo_out, fo_starts, fo_size, fo_pos, records, take,
               rows, extra, wants, pending, n_pend, blocked, pay, u32, f32, pre, shift, limit,
               z32, z_ok, limit32, u, vmax, dt, u64, res, cyc, g_extra, g_rows, g_counts, g_pre,
               g_slot, g_st, g_miss, g_cov, g_ctl, g_events, g_tlog, g_u4, g_emax,
               g_max_n):  # pragma: no cover - compiled  # fmt: skip
    """One base tick (time ``t_us``, tick ``tick``) of the module's steps, on links that pass
    frames through (``RadioNetwork.passes_through``): with ``stage`` & DELIVER, steps 1-2 for
    the ``na_prev`` senders of the previous tick (rows ``act[:na_prev]`` of the transmit buffer
    ``buf``/``ends``/``first``, firmware.batch.TxBuffer; each sender's receivers at delay 0
    ``bidx[boff[a]:boff[a + 1]]``, RadioNetwork's); with ``stage`` & TICK, steps 3-4 (the
    batch's tick into the same transmit buffer, the velocity commands into ``u``, the vehicles
    moved from ``z`` into ``z_next``). The other arrays are the scratch and state of the kernels
    called, as their own callers pass them (``srcs`` ... ``brk``, ``fo_*``: the fan-out's;
    ``records`` ... ``shift``: the receive's, firmware.rxbatch.BatchReceiver; ``g_*``: the
    ground station's, groundstation.hear.HearState, its tlog records written from
    ``g_tlog[tlog_off]`` on; ``g_max_n``: the longest datagram its scratch takes). Writes what
    it did into ``res`` (``R_*``) and adds its cycles per phase into ``cyc``."""
    c0 = cycles()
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
        c0 = _received(t_us, acc, c0, robots, fo_out, fo_starts, records, take, rows, extra,
                       wants, pending, n_pend, blocked, pay, u32, f32, pre, shift, g_time,
                       g_extra, g_rows, g_counts, g_pre, g_slot, g_st, g_miss, g_cov, g_ctl,
                       g_events, g_tlog[tlog_off:], g_u4, g_emax, g_max_n, res, cyc)  # fmt: skip
        if res[R_STATUS] != DONE:
            return
    if stage & TICK:
        _tick_move(t_us, tick, zm, det, z, d, z_next, c0, records, robots, buf, ends, first, act,
                   limit, z32, z_ok, limit32, u, vmax, dt, u64, res, cyc)  # fmt: skip


@njit(cache=True)
def fused_tick_banked(stage, t_us, tick, na_prev, g_time, tlog_off, zm, det, z, d, z_next,
                      s_off, s_idx, s_nent, b_off, b_rows, b_dsts, b_u, b_cur, b_bad, b_par, b_ge,
                      b_need, keep,
                      robots, buf, ends, first, act, fo_out, fo_starts, fo_size, fo_pos, records,
                      take, rows, extra, wants, pending, n_pend, blocked, pay, u32, f32, pre,
                      shift, limit, z32, z_ok, limit32, u, vmax, dt, u64, res, cyc, g_extra,
                      g_rows, g_counts, g_pre, g_slot, g_st, g_miss, g_cov, g_ctl, g_events,
                      g_tlog, g_u4, g_emax, g_max_n):  # pragma: no cover - compiled  # fmt: skip
    """:func:`fused_tick` on links whose only draw is their loss stage, in one LossBank
    (``RadioNetwork.banked_through``): each frame of the previous tick through its sender's
    links as RadioNetwork.transmit would put it (:func:`fan_banked`), the rest as there."""
    c0 = cycles()
    res[R_STATUS] = DONE
    if stage & DELIVER and na_prev > 0:
        acc = fan_banked(na_prev, act, robots, ends, first, buf, s_off, s_idx, s_nent, b_off,
                         b_rows, b_dsts, b_u, b_cur, b_bad, b_par, b_ge, b_need, keep, fo_out,
                         fo_starts, fo_size, fo_pos, res)  # fmt: skip
        if acc < 0:
            return
        c0 = _received(t_us, acc, c0, robots, fo_out, fo_starts, records, take, rows, extra,
                       wants, pending, n_pend, blocked, pay, u32, f32, pre, shift, g_time,
                       g_extra, g_rows, g_counts, g_pre, g_slot, g_st, g_miss, g_cov, g_ctl,
                       g_events, g_tlog[tlog_off:], g_u4, g_emax, g_max_n, res, cyc)  # fmt: skip
        if res[R_STATUS] != DONE:
            return
    if stage & TICK:
        _tick_move(t_us, tick, zm, det, z, d, z_next, c0, records, robots, buf, ends, first, act,
                   limit, z32, z_ok, limit32, u, vmax, dt, u64, res, cyc)  # fmt: skip


#: ``out`` slots of :func:`fused_ticks`: the last tick called (from 0), how the run of ticks
#: ended (O_ALL: every tick done; O_STATUS: that tick's call ended with res[R_STATUS] != DONE,
#: nothing of its ground station heard; O_AFTER: that tick's call is done, what follows it is
#: Python's: a Python task due, flight-state changes or new senders at the station), the tlog
#: bytes of the ticks the station heard, the frames it accepted, the senders held
#: (before that tick; at the end when every tick was done), and the queue entries the ticks'
#: frames made (RadioNetwork.count_block), that tick's own left to Python.
O_LAST, O_END, O_TLOG, O_FOUND, O_HELD, O_ENTRIES = range(6)
O_ALL, O_STATUS, O_AFTER = 0, 1, 2


@njit(cache=True)
def fused_ticks(n, k0, period, epoch, held, senders, zs, dets, d, out, res,
                *rest):  # pragma: no cover - compiled  # fmt: skip
    """Base ticks ``k0`` ... ``k0 + n - 1`` in :func:`fused_tick` (the first one's deliveries
    done already, as a sample's are; ``held`` senders' frames in the transmit buffer), while
    none needs Python: positions ``zs[i]`` at tick k0 + i (``zs[0]`` given, the rest written),
    detections ``dets[i]``, disturbance ``d``; ``res`` is the ticks' results (in ``rest``:
    :class:`FusedTick`'s arguments), ``senders`` the station's senders at the start. The ground
    station's tlog records of the ticks go one after the other; ``out`` says how far it got
    (``O_*``)."""
    _start(out, held)
    for i in range(n):
        k = k0 + i
        t = k * period
        stage = _stage(out, i)
        fused_tick(stage, t, k, out[O_HELD], (epoch + t) & ~3, out[O_TLOG], zs[i], dets[i], zs[i], d,
                   zs[i + 1], *rest)  # fmt: skip
        if _after(out, res, stage, False, senders):
            return


@njit(cache=True)
def fused_ticks_banked(n, k0, period, epoch, held, senders, zs, dets, d, out, res,
                       *rest):  # pragma: no cover - compiled  # fmt: skip
    """:func:`fused_ticks` on lossy links (:func:`fused_tick_banked`)."""
    _start(out, held)
    for i in range(n):
        k = k0 + i
        t = k * period
        stage = _stage(out, i)
        fused_tick_banked(stage, t, k, out[O_HELD], (epoch + t) & ~3, out[O_TLOG], zs[i], dets[i],
                          zs[i], d, zs[i + 1], *rest)  # fmt: skip
        if _after(out, res, stage, True, senders):
            return


@njit(cache=True)
def _start(out, held):  # pragma: no cover - compiled
    """``out`` at the start of a run of ticks, ``held`` senders' frames held."""
    for q in range(out.shape[0]):
        out[q] = 0
    out[O_END] = O_ALL
    out[O_HELD] = held


@njit(cache=True)
def _stage(out, i):  # pragma: no cover - compiled
    """The stages of a run's tick i (the first one's deliveries are done); marks it the last
    called (its tlog records go from O_TLOG on)."""
    out[O_LAST] = i
    return TICK | (DELIVER if out[O_HELD] and i else 0)


@njit(cache=True)
def _after(out, res, stage, banked, senders):  # pragma: no cover - compiled
    """After a run's tick (``res``): its counts into ``out``; True when the run stops there
    (``out[O_END]``: what Python finishes), its held senders (O_HELD) then those before it."""
    if res[R_STATUS] != DONE:
        out[O_END] = O_STATUS
        return True
    heard = stage & DELIVER and res[R_GB] > res[R_GA]
    if heard:
        out[O_TLOG] += res[R_W]
        out[O_FOUND] += res[R_FOUND]
    if (heard and (res[R_NEV] != 0 or res[R_SENDERS] != senders)) or (res[R_NA] and res[R_NPY]):
        out[O_END] = O_AFTER
        return True
    if stage & DELIVER and banked:
        out[O_ENTRIES] += res[R_EVENTS]
    out[O_HELD] = res[R_NA]
    if res[R_NA] and not banked:
        out[O_ENTRIES] += 1
    return False


@njit(cache=True)
def fan_banked(na, act, robots, ends, first, buf, s_off, s_idx, s_nent, b_off, b_rows, b_dsts,
               u, cur, bad, par, ge, need, keep, fo_out, fo_starts, fo_size, fo_pos,
               res):  # pragma: no cover - compiled  # fmt: skip
    """The frames of the ``na`` senders (rows ``act[:na]``) of the transmit buffer, each frame
    in order to sender a's receivers as RadioNetwork.transmit hands it on: to its perfect ones
    at delay 0, ``s_idx[s_off[a]:s_off[a + 1]]`` (``s_nent[a]`` queue entries), and to those of
    the rows ``b_rows[b_off[a]:b_off[a + 1]]`` of the LossBank (``u`` ... ``need``: its arrays,
    protocol.netem._loss_stage) whose loss stage keeps it, ``b_dsts`` the same slice; each
    receiver's frames in arrival order in ``fo_out`` at ``fo_starts``. Returns the bytes, or -1
    with res[R_STATUS] NEED_DRAWS (res[R_NEED] rows in ``need`` hold too few uniforms for this
    tick's frames) or NEED_ROOM (res[R_NEED] bytes of room at most): then nothing was drawn.
    res[R_EVENTS]: the queue entries the network would have made."""
    if not _banked_ready(na, act, robots, ends, first, s_off, b_off, b_rows, u, cur, ge, need,
                         fo_out.shape[0], res):  # fmt: skip
        return -1
    nr = fo_size.shape[0]
    for k in range(nr):
        fo_size[k] = 0
    kp = 0
    events = 0
    for q in range(na):  # the loss stages, frame by frame in send order, and the sizes
        j = act[q]
        a = robots[j]
        lo, hi = b_off[a], b_off[a + 1]
        for f in range(first[j], first[j + 1]):
            ln = ends[f] - (ends[f - 1] if f else 0)
            for p in range(s_off[a], s_off[a + 1]):
                fo_size[s_idx[p]] += ln
            events += s_nent[a]
            if hi > lo:
                kk = keep[kp : kp + hi - lo]
                _loss_stage(b_rows[lo:hi], u, cur, bad, par, ge, kk, need)  # enough draws: 0
                kept = 0
                for p in range(hi - lo):
                    if kk[p]:
                        fo_size[b_dsts[lo + p]] += ln
                        kept += 1
                if kept:
                    events += 1
                kp += hi - lo
    acc = 0
    for k in range(nr):
        fo_starts[k] = acc
        fo_pos[k] = acc
        acc += fo_size[k]
    fo_starts[nr] = acc
    kp = 0
    for q in range(na):  # the copies, in the same order
        j = act[q]
        a = robots[j]
        lo, hi = b_off[a], b_off[a + 1]
        for f in range(first[j], first[j + 1]):
            f0 = ends[f - 1] if f else 0
            ln = ends[f] - f0
            src = buf[f0 : f0 + ln]
            for p in range(s_off[a], s_off[a + 1]):
                _copy_to(src, ln, s_idx[p], fo_out, fo_pos)
            for p in range(hi - lo):
                if keep[kp + p]:
                    _copy_to(src, ln, b_dsts[lo + p], fo_out, fo_pos)
            kp += hi - lo
    res[R_EVENTS] = events
    return acc


@njit(cache=True)
def _banked_ready(na, act, robots, ends, first, s_off, b_off, b_rows, u, cur, ge, need, room,
                  res):  # pragma: no cover - compiled  # fmt: skip
    """Whether :func:`fan_banked` can run its tick before drawing anything: every bank row of
    its senders holds the uniforms this tick's frames may need (else res[R_STATUS] NEED_DRAWS,
    the rows in ``need``), and ``room`` bytes hold the worst case, every frame kept (else
    NEED_ROOM with that size)."""
    per = 2 if ge else 1
    m = 0
    worst = 0
    for q in range(na):
        j = act[q]
        a = robots[j]
        nf = first[j + 1] - first[j]
        for p in range(b_off[a], b_off[a + 1]):
            k = b_rows[p]
            if cur[k] + nf * per > u.shape[1]:
                need[m] = k
                m += 1
        nb = ends[first[j + 1] - 1] - (ends[first[j] - 1] if first[j] else 0)
        worst += nb * (s_off[a + 1] - s_off[a] + b_off[a + 1] - b_off[a])
    if m:
        res[R_STATUS] = NEED_DRAWS
        res[R_NEED] = m
        return False
    if worst > room:
        res[R_STATUS] = NEED_ROOM
        res[R_NEED] = worst
        return False
    return True


@njit(cache=True, inline="always")
def _copy_to(src, ln, k, out, pos):  # pragma: no cover - compiled
    """``src`` (``ln`` bytes) onto receiver k's bytes in ``out`` at ``pos[k]``."""
    p = pos[k]
    dst = out[p : p + ln]
    for i in range(ln):  # element by element through views, as fan_copy
        dst[i] = src[i]
    pos[k] = p + ln


@njit(cache=True)
def _received(t_us, acc, c0, robots, fo_out, fo_starts, records, take, rows, extra, wants,
              pending, n_pend, blocked, pay, u32, f32, pre, shift, g_time, g_extra, g_rows,
              g_counts, g_pre, g_slot, g_st, g_miss, g_cov, g_ctl, g_events, g_tlog, g_u4,
              g_emax, g_max_n, res, cyc):  # pragma: no cover - compiled  # fmt: skip
    """Step 2 after a fan-out of ``acc`` bytes into ``fo_out`` (begun at cycle ``c0``): the
    robots' receive, then the ground station's (receiver ``len(robots)``); res[R_STATUS] says
    where it stopped. Returns the cycle counter at its end."""
    nr = robots.shape[0]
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
        return c0
    a, b = fo_starts[nr], fo_starts[nr + 1]
    res[R_GA] = a
    res[R_GB] = b
    if b > a:
        if b - a > g_max_n:
            res[R_STATUS] = GCS_LATER
            return c0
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
    return c0


@njit(cache=True)
def _tick_move(t_us, tick, zm, det, z, d, z_next, c0, records, robots, buf, ends, first, act,
               limit, z32, z_ok, limit32, u, vmax, dt, u64, res, cyc):  # pragma: no cover - compiled  # fmt: skip
    """Steps 3-4 (begun at cycle ``c0``): the batch's tick, then the move."""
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
    """What the one-call kernel works in for one lockstep run, and what is left between calls:
    :attr:`held`, the senders whose frames of the last tick are still in the transmit buffer
    (0: none). Built when the run starts, from its one batch (``records``, ``robots``), its
    transmit buffer ``tx``, its batched receive ``rx``, its network ``net`` (links that pass
    frames through, ``net.passes_through``: :func:`fused_tick`; or that only lose them in one
    LossBank, ``banked``, ``net.banked_through``: :func:`fused_tick_banked`) and its ground
    station ``gcs`` (``gcs.hears_compiled``). :attr:`kernel` and :attr:`args` are the call's,
    after its per-tick arguments."""

    def __init__(self, records: np.ndarray, robots: np.ndarray, tx: TxBuffer, rx: BatchReceiver,
                 net: RadioNetwork, gcs: GroundStation, limit: float, limit32: np.float32,
                 vmax: float, dt: float, banked: tuple[tuple[np.ndarray, ...], LossBank] | None = None,
                 run_len: int = 1) -> None:  # fmt: skip
        n = len(robots)
        self.held = 0
        self.run_len = max(1, run_len)  # the most base ticks of one fused_ticks call
        self.zs = np.zeros((self.run_len + 1, n, 2))  # their positions
        self.out = np.zeros(6, dtype=np.int64)  # fused_ticks' O_* slots
        self.wall_ns = 0  # the calls' wall time, split over the phases by ``cyc`` (charge)
        self.res = np.zeros(RES_LEN, dtype=np.int64)
        self.cyc = np.zeros(4, dtype=np.int64)
        self.fo_out = np.zeros(len(tx.buf) * 2, dtype=np.uint8)  # grown when a tick needs more
        self.fo_starts = np.zeros(n + 2, dtype=np.int64)
        self.u = np.zeros((n, 2), dtype=np.float32)
        self.det0 = np.zeros((1, 0, 2), dtype=np.float32)  # a tick without the TICK stage
        self.n, self.rx, self.gcs = n, rx, gcs
        self._hs = gcs.hear_state[0]
        self.bank: LossBank | None = None
        if banked is None:
            self.kernel, self.run_kernel = fused_tick, fused_ticks
            boff, bidx, brk = net.receivers_at0
            self._fan = (np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                         np.zeros(max(1, len(bidx)), dtype=np.int64), np.zeros(n, dtype=np.int64),
                         np.full(n, -1, dtype=np.int64), boff, bidx, brk)  # fmt: skip
        else:
            self.kernel, self.run_kernel = fused_tick_banked, fused_ticks_banked
            (s_off, s_idx, s_nent, b_off, b_rows, b_dsts), bank = banked
            self.bank = bank
            keep = np.zeros(max(1, len(tx.ends) * (n + 1)), dtype=np.bool_)  # every frame's rows
            self._fan = (s_off, s_idx, s_nent, b_off, b_rows, b_dsts, bank._u, bank._cur,
                         bank._bad, bank._par, bank._ge, bank._need, keep)  # fmt: skip
        self._tail = (robots, tx.buf, tx.ends, tx.first, tx.act, np.zeros(n + 1, dtype=np.int64),
                      np.zeros(n + 1, dtype=np.int64), records, rx.take, limit,
                      np.zeros((n, 2), dtype=np.float32), np.zeros(n, dtype=np.bool_), limit32,
                      self.u, vmax, dt, np.zeros((n, 2)), self.res, self.cyc)  # fmt: skip
        self._args()

    def _args(self) -> None:
        """The arguments after the per-tick ones, from the arrays the receive and the ground
        station hold now (they grow theirs outside the kernel)."""
        rx = self.rx
        hs, counts, e_max = self.gcs.hear_state
        self._rx_arrays = (rx.rows, rx.pending, hs.rows, hs.st, hs.max_n, hs.tlog)
        (robots, buf, ends, first, act, fs, fp, records, take, limit, z32, z_ok, limit32, u,
         vmax, dt, u64, res, cyc) = self._tail  # fmt: skip
        head = (*self._fan, robots, buf, ends, first, act, self.fo_out, self.fo_starts, fs, fp,
                records, take, rx.rows, CRC_EXTRA, RX_WANTS, rx.pending, rx.n_pend, rx.blocked,
                rx.pay, rx.u32, rx.f32, rx.pre, SHIFT, limit, z32, z_ok, limit32, u, vmax, dt, u64,
                res, cyc, _EXTRA_TABLE, hs.rows, counts, hs.pre, hs.slot, hs.st, hs.miss, hs.cov,
                hs.ctl, hs.events)  # fmt: skip
        tail = (hs.u4, e_max, hs.max_n)
        self.args = (*head, hs.tlog, *tail)
        # fused_ticks' tlog: the records of its ticks, one after the other
        self.tlog_run = np.zeros(self.run_len * len(hs.tlog), dtype=np.uint8)
        self.tlog_run_view = memoryview(self.tlog_run)
        self.run_args = (*head, self.tlog_run, *tail)

    def senders(self) -> int:
        """The senders the ground station has heard (its HearState's count)."""
        return self._hs.senders

    def refresh(self) -> None:
        """Take the receive's and the ground station's arrays again if either grew them."""
        hs, rx = self._hs, self.rx
        rows, pending, g_rows, g_st, max_n, g_tlog = self._rx_arrays
        if (hs.max_n != max_n or hs.rows is not g_rows or hs.st is not g_st or rx.rows is not rows
                or rx.pending is not pending or hs.tlog is not g_tlog):  # fmt: skip
            self._args()

    def grow(self, need: int) -> None:
        """Room in the fan-out's buffer for ``need`` bytes."""
        self.fo_out = np.zeros(max(need, 2 * len(self.fo_out)), dtype=np.uint8)
        self._args()

    def charge(self) -> dict[str, int]:
        """The calls' wall nanoseconds per phase (``firmware``, ``network``, ``groundstation``,
        ``world``), split as their cycles were."""
        cyc = self.cyc.tolist()
        tot = sum(cyc)
        names = ("firmware", "network", "groundstation", "world")
        if not tot:  # no cycle counter (HAS_CYCLES): the call's bulk is the firmware's
            return dict.fromkeys(names, 0) | {"firmware": self.wall_ns}
        return {p: self.wall_ns * cyc[q] // tot for p, q in zip(names, (C_FW, C_NET, C_GCS, C_WORLD))}
