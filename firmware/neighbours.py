"""The neighbour table: nearest first at capacity, and who is presumed alive.

Compiled, allocation-free kernels over the node's preallocated table
(``nbr_id``, ``nbr_f``, ``nbr_t``, ``nbr_count`` and the sysid -> slot map),
called by the compiled receive task (firmware/comms.py), by the signed Python
receive path, and once per control step (:func:`nbr_assess`).

**Capacity.** A cell is shaped by the nearest neighbours, so when the table is
full a newcomer takes the slot of one presumed dead (or reported without a
position), else of the farthest, if it is nearer than that one; otherwise it is
dropped. Evictions and drops are counted; the node flags a full table in
COVERAGE_STATE. A slot a spoofed sender took is lost as soon as it stops
talking (dead) or a nearer robot is heard: spoofing cannot lock real
neighbours out.

**Failure detector.** Each neighbour's own arrivals are the evidence. Per
neighbour the table keeps the mean inter-arrival gap (a running mean over the
last ``_MEAN_N`` gaps) and a peak gap that decays with time constant
NBR_FD_MEM_S. After NBR_FD_BOOT gaps, a neighbour silent for longer than

    bound = clamp(NBR_FD_K * max(peak, mean), NBR_FD_MIN_MS, NBR_TIMEOUT_MS)

is presumed dead (before that, NBR_TIMEOUT_MS). This is an accrual detector in
the sense of Hayashibara et al. (2004): the suspicion level is silence / bound
from the neighbour's own history, so a neighbour on a clean 20 Hz link is
presumed dead after 0.3 s of silence and one on a bursty link only after six
times its longest recent burst (at most NBR_TIMEOUT_MS). It does not fit a normal distribution to the gaps (the phi
detector as Akka uses it): Gilbert-Elliott loss makes the gaps heavy-tailed, and
a normal fit puts its phi = 8 point below bursts that happen every minute.
A neighbour heard again is alive again at once.

**Late, not dead.** A neighbour silent for more than twice its mean gap, but
within its bound, is placed at its last position advanced by its last reported
velocity for at most NBR_EXTRAP_MS. On a clean link no neighbour is ever late,
so the paper's runs are unchanged bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import state as C  # C.NBR_*, C.NBRT_*: the table's columns

F32 = np.float32

# nbr_t[:, NBRT_STATE] values
NBR_ALIVE = 0
NBR_LATE = 1  # silent for more than twice its mean gap: position extrapolated
NBR_DEAD = 2  # presumed dead by the failure detector
NBR_INVALID = 3  # it reported no valid position of its own (COVERAGE_STATE flags)

# fd[] configuration, copied from the parameter table by the node
FD_K = 0  # bound = K * max(peak gap, mean gap)
FD_MIN_S = 1  # lower clamp of the bound, s
FD_MAX_S = 2  # upper clamp (NBR_TIMEOUT_MS), s; also the bound before FD_BOOT gaps
FD_MEM_S = 3  # decay time constant of the peak gap, s
FD_EXTRAP_S = 4  # longest extrapolation of a late neighbour, s
FD_BOOT = 5  # gaps heard before the history is trusted
FD_SIZE = C.FD_SIZE

# Counter slots of the node's rx_counts array that these kernels write (firmware.comms
# names them RX_EVICTED and RX_PRESUMED_DEAD; RX_DROPPED counts refused newcomers).
NC_EVICTED = 7  # slots given to a nearer newcomer (or taken from a dead neighbour)
NC_PRESUMED_DEAD = 8  # alive -> presumed dead transitions

_MEAN_N = F32(16.0)
_US = F32(1e-6)
_ZERO = F32(0.0)
_TWO = F32(2.0)
_ONE = F32(1.0)
_NEVER = -(2**62)


@njit(cache=True)
def _reset_slot(s, sysid, nbr_id, nbr_f, nbr_t):  # pragma: no cover - compiled
    nbr_id[s] = sysid
    for c in range(nbr_f.shape[1]):
        nbr_f[s, c] = _ZERO
    for c in range(nbr_t.shape[1]):
        nbr_t[s, c] = _NEVER
    nbr_t[s, C.NBRT_STATE] = NBR_ALIVE


@njit(cache=True)
def nbr_slot(sysid, x, y, zx, zy, slot, nbr_id, nbr_f, nbr_t, nbr_count, nbr_cnt):  # pragma: no cover
    """The slot of ``sysid`` heard at (x, y); a new one if there is room or a worse
    occupant (dead or invalid first, the one heard longest ago; else the farthest from
    the own position (zx, zy), if it is farther than the newcomer); -1 if refused."""
    s = slot[sysid]
    if s >= 0:
        return s
    cap = nbr_id.shape[0]
    n = nbr_count[0]
    if n < cap:
        nbr_count[0] = n + 1
        slot[sysid] = n
        _reset_slot(n, sysid, nbr_id, nbr_f, nbr_t)
        return n
    victim = -1
    oldest = np.int64(2**62)
    for j in range(n):
        st = nbr_t[j, C.NBRT_STATE]
        if (st == NBR_DEAD or st == NBR_INVALID) and nbr_t[j, C.NBRT_POS] < oldest:
            oldest = nbr_t[j, C.NBRT_POS]
            victim = j
    if victim < 0:
        dx = x - zx
        dy = y - zy
        far = dx * dx + dy * dy
        for j in range(n):
            ex = nbr_f[j, C.NBR_HX] - zx
            ey = nbr_f[j, C.NBR_HY] - zy
            d = ex * ex + ey * ey
            if d > far:  # strictly farther than the newcomer (False for NaN)
                far = d
                victim = j
    if victim < 0:
        return -1  # the caller counts it (RX_DROPPED)
    slot[nbr_id[victim]] = -1
    slot[sysid] = victim
    _reset_slot(victim, sysid, nbr_id, nbr_f, nbr_t)
    nbr_cnt[NC_EVICTED] += 1
    return victim


@njit(cache=True)
def nbr_heard_position(s, t_us, x, y, vx, vy, nbr_f, nbr_t, fd):  # pragma: no cover - compiled
    """A position (and velocity) of slot ``s`` heard at ``t_us``: store it, learn the gap."""
    last = nbr_t[s, C.NBRT_POS]
    if last > _NEVER and t_us > last:
        gap = F32(t_us - last) * _US
        n = nbr_f[s, C.NBR_FD_N]
        mean = nbr_f[s, C.NBR_FD_MEAN]
        if n < _MEAN_N:
            n += _ONE
            nbr_f[s, C.NBR_FD_N] = n
        nbr_f[s, C.NBR_FD_MEAN] = mean + (gap - mean) / n
        peak = nbr_f[s, C.NBR_FD_PEAK] * np.exp(-gap / fd[FD_MEM_S])
        nbr_f[s, C.NBR_FD_PEAK] = peak if peak > gap else gap
        if nbr_f[s, C.NBR_FD_BOOT] < fd[FD_BOOT]:
            nbr_f[s, C.NBR_FD_BOOT] += _ONE
    nbr_f[s, C.NBR_HX] = x
    nbr_f[s, C.NBR_HY] = y
    nbr_f[s, C.NBR_VX] = vx
    nbr_f[s, C.NBR_VY] = vy
    nbr_f[s, C.NBR_X] = x
    nbr_f[s, C.NBR_Y] = y
    nbr_t[s, C.NBRT_POS] = t_us
    nbr_t[s, C.NBRT_STATE] = NBR_ALIVE


@njit(cache=True)
def nbr_assess(t_us, nbr_f, nbr_t, nbr_count, fd, use, nbr_cnt):  # pragma: no cover - compiled
    """Before each control step: who is alive, late (extrapolated) or presumed dead.

    Writes ``use[j]`` (trust neighbour j this step) and the position the law uses
    (NBR_X, NBR_Y); returns the number trusted."""
    n_used = 0
    for j in range(nbr_count[0]):
        st = nbr_t[j, C.NBRT_STATE]
        if st == NBR_INVALID:
            use[j] = False
            continue
        age = F32(t_us - nbr_t[j, C.NBRT_POS]) * _US
        if nbr_f[j, C.NBR_FD_BOOT] < fd[FD_BOOT]:
            bound = fd[FD_MAX_S]
        else:
            mean = nbr_f[j, C.NBR_FD_MEAN]
            peak = nbr_f[j, C.NBR_FD_PEAK] * np.exp(-age / fd[FD_MEM_S])
            bound = fd[FD_K] * (peak if peak > mean else mean)
            bound = min(max(bound, fd[FD_MIN_S]), fd[FD_MAX_S])
        if not (age <= bound):
            if st != NBR_DEAD:
                nbr_t[j, C.NBRT_STATE] = NBR_DEAD
                nbr_cnt[NC_PRESUMED_DEAD] += 1
            use[j] = False
            continue
        use[j] = True
        n_used += 1
        mean = nbr_f[j, C.NBR_FD_MEAN]
        if nbr_f[j, C.NBR_FD_N] > _ZERO and age > _TWO * mean:
            h = min(age, fd[FD_EXTRAP_S])  # bounded: a late neighbour does not fly off
            nbr_f[j, C.NBR_X] = nbr_f[j, C.NBR_HX] + nbr_f[j, C.NBR_VX] * h
            nbr_f[j, C.NBR_Y] = nbr_f[j, C.NBR_HY] + nbr_f[j, C.NBR_VY] * h
            nbr_t[j, C.NBRT_STATE] = NBR_LATE
        else:
            nbr_f[j, C.NBR_X] = nbr_f[j, C.NBR_HX]
            nbr_f[j, C.NBR_Y] = nbr_f[j, C.NBR_HY]
            nbr_t[j, C.NBRT_STATE] = NBR_ALIVE
    return n_used
