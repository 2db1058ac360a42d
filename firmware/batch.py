"""The batched base tick: many robots' control-rate work and hot telemetry in one compiled call.

A simulator that steps many robots on one clock (sitl/sim/lockstep.py) keeps their state
records in one array and calls :func:`tick_batch` once per base tick. For each robot, in row
order, it does what that robot's node does in its own tick up to its Python-only tasks: the
position and detections input and the control task (:func:`firmware.control.control_row`),
then the hot streams due on this tick (:func:`firmware.telemetry.tx_streams`:
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, COVERAGE_STATE, HEARTBEAT) and COVERAGE_TIMING
(:func:`firmware.telemetry.tx_timing`; in Python instead when a Python task is wrapped),
written into one preallocated transmit buffer, and its velocity command into the caller's
array. The caller hands the frames of the robots that wrote some (:attr:`TxBuffer.act`) to the
radio, and runs the rest of the task table (FirmwareNode.tick_after_control: the params task)
of those with a Python task due; the others' tick needs nothing of Python (their tick count is
the caller's one :class:`TickClock`). Every
task of the table that writes frames runs after the hot streams within a tick, so the frames and
their sequence numbers are those of the robot's own tick (tests/sitl/test_batch.py).

:class:`TxBuffer` is the buffer and its frame index, sized once for a number of robots.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .control import control_row
from .state import HOT_STREAMS, PY_TIMING
from .telemetry import tx_streams, tx_timing
from .txframe import FRAME_MAX

#: Frames one robot can write in a base tick: one of each hot stream and COVERAGE_TIMING.
FRAMES_PER_ROBOT = len(HOT_STREAMS) + 1


class TxBuffer:
    """The transmit buffer of ``n`` robots' hot frames of one base tick: ``buf`` (bytes),
    ``ends`` (each frame's end offset in ``buf``, in order), ``first`` (robot row j's frames
    are ``ends[first[j]:first[j + 1]]``; a frame starts where the one before ends) and ``act``
    (the rows with work for Python this tick, in row order: ``j`` for a row whose only work is
    frames to hand to the radio, ``~j`` (-j - 1) for a row with a Python task due: a parameter
    list under way, or a wrapped Python task, every tick)."""

    def __init__(self, n: int) -> None:
        self.buf = np.zeros(max(1, n) * FRAMES_PER_ROBOT * FRAME_MAX, dtype=np.uint8)
        self.ends = np.zeros(max(1, n) * FRAMES_PER_ROBOT, dtype=np.int64)
        self.first = np.zeros(n + 1, dtype=np.int64)
        self.act = np.zeros(max(1, n), dtype=np.int64)


class TickClock:
    """The base ticks run so far of every robot a batched caller steps on one clock, in one
    counter its robots read as their own (FirmwareNode.follow_clock): the caller sets
    :attr:`ticks` to the tick running during a base tick and to the ticks run after it, once
    for all its robots instead of once for each."""

    __slots__ = ("ticks",)

    def __init__(self, ticks: int = 0) -> None:
        self.ticks = ticks


@njit(cache=True)
def tick_batch(records, robots, t_us, tick, z, z_ok, det, n_det, limit, u, buf, ends, first,
               act):  # pragma: no cover - compiled  # fmt: skip
    """One base tick (time ``t_us``, tick ``tick``: one clock for all) of every robot in
    ``records`` (one row each): row j is robot ``robots[j]``, whose sensor readings are
    ``z[robots[j]]`` if ``z_ok[robots[j]]`` (float32, plane, m; the caller's float64 range
    check) and ``det[robots[j]]`` (``det[0]`` for all when ``det`` has one row; float32,
    ``n_det`` rows, checked against ``limit``). Its control task, its velocity command into
    ``u[robots[j]]`` (float32, m/s, for the vehicle), then its hot streams into ``buf``, and
    whether Python has work for it (:class:`TxBuffer`). Returns (bytes written, rows in act,
    of them rows with a Python task due)."""
    shared = det.shape[0] == 1
    off = 0
    nf = 0
    na = 0
    npy = 0
    first[0] = 0
    for j in range(records.shape[0]):
        i = robots[j]
        d = det[0] if shared else det[i]
        control_row(records, j, t_us, tick, z[i], z_ok[i], d, n_det, limit)
        r = records[j]
        u[i, 0] = r.ctl.u[0]
        u[i, 1] = r.ctl.u[1]
        off, nf = tx_streams(records, j, t_us, tick, buf, off, ends, nf)
        dt = r.tx_div[PY_TIMING]
        if r.py_every == 0 and dt > 0 and tick % dt == r.tx_phase[PY_TIMING]:
            off, nf = tx_timing(records, j, t_us, tick, buf, off, ends, nf)
        first[j + 1] = nf
        if r.param_list != 0 or r.py_every != 0:
            act[na] = ~j
            na += 1
            npy += 1
        elif nf > first[j]:
            act[na] = j
            na += 1
    return off, na, npy
