"""The neighbour table: nearest first at capacity, and who is presumed alive.

Compiled, allocation-free kernels over the node's preallocated table
(the ``nbr_*`` fields of the robot's state record, firmware/state.py, and its sysid -> slot map),
called by the compiled receive task (firmware/comms.py), by the signed Python
receive path (:func:`nbr_hear`), and once per control step (:func:`nbr_assess`).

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

F32 = np.float32

# nbr_state values
NBR_ALIVE = 0
NBR_LATE = 1  # silent for more than twice its mean gap: position extrapolated
NBR_DEAD = 2  # presumed dead by the failure detector
NBR_INVALID = 3  # it reported no valid position of its own (COVERAGE_STATE flags)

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
def _reset_slot(r, s, sysid):  # pragma: no cover - compiled
    r.nbr_id[s] = sysid
    for c in range(2):
        r.nbr_xy[s, c] = _ZERO
        r.nbr_cen[s, c] = _ZERO
        r.nbr_heard[s, c] = _ZERO
        r.nbr_vel[s, c] = _ZERO
    r.nbr_gap_mean[s] = _ZERO
    r.nbr_gap_peak[s] = _ZERO
    r.nbr_gap_n[s] = _ZERO
    r.nbr_gaps[s] = _ZERO
    r.nbr_t_pos[s] = _NEVER
    r.nbr_t_cen[s] = _NEVER
    r.nbr_state[s] = NBR_ALIVE


@njit(cache=True)
def nbr_slot(r, sysid, x, y):  # pragma: no cover - compiled
    """The slot of ``sysid`` heard at (x, y) in the table of record ``r``; a new one if there
    is room or a worse occupant (dead or invalid first, the one heard longest ago; else the
    farthest from the own position ``r.z``, if it is farther than the newcomer); -1 if refused."""
    slot = r.slot
    s = slot[sysid]
    if s >= 0:
        return s
    cap = r.nbr_id.shape[0]
    n = r.nbr_count[0]
    if n < cap:
        r.nbr_count[0] = n + 1
        slot[sysid] = n
        _reset_slot(r, n, sysid)
        return n
    victim = -1
    oldest = np.int64(2**62)
    state = r.nbr_state
    t_pos = r.nbr_t_pos
    for j in range(n):
        st = state[j]
        if (st == NBR_DEAD or st == NBR_INVALID) and t_pos[j] < oldest:
            oldest = t_pos[j]
            victim = j
    if victim < 0:
        zx = r.z[0]
        zy = r.z[1]
        heard = r.nbr_heard
        dx = x - zx
        dy = y - zy
        far = dx * dx + dy * dy
        for j in range(n):
            ex = heard[j, 0] - zx
            ey = heard[j, 1] - zy
            d = ex * ex + ey * ey
            if d > far:  # strictly farther than the newcomer (False for NaN)
                far = d
                victim = j
    if victim < 0:
        return -1  # the caller counts it (RX_DROPPED)
    slot[r.nbr_id[victim]] = -1
    slot[sysid] = victim
    _reset_slot(r, victim, sysid)
    r.rx_counts[NC_EVICTED] += 1
    return victim


@njit(cache=True)
def nbr_heard_position(r, s, t_us, x, y, vx, vy):  # pragma: no cover - compiled
    """A position (and velocity) of slot ``s`` heard at ``t_us``: store it, learn the gap."""
    last = r.nbr_t_pos[s]
    if last > _NEVER and t_us > last:
        fd = r.fd
        gap = F32(t_us - last) * _US
        n = r.nbr_gap_n[s]
        mean = r.nbr_gap_mean[s]
        if n < _MEAN_N:
            n += _ONE
            r.nbr_gap_n[s] = n
        r.nbr_gap_mean[s] = mean + (gap - mean) / n
        peak = r.nbr_gap_peak[s] * np.exp(-gap / fd.mem_s)
        r.nbr_gap_peak[s] = peak if peak > gap else gap
        if r.nbr_gaps[s] < fd.boot:
            r.nbr_gaps[s] += _ONE
    r.nbr_heard[s, 0] = x
    r.nbr_heard[s, 1] = y
    r.nbr_vel[s, 0] = vx
    r.nbr_vel[s, 1] = vy
    r.nbr_xy[s, 0] = x
    r.nbr_xy[s, 1] = y
    r.nbr_t_pos[s] = t_us
    r.nbr_state[s] = NBR_ALIVE


@njit(cache=True)
def nbr_hear(records, i, t_us, sysid, x, y, vx, vy):  # pragma: no cover - compiled
    """A position (float32, plane, m) and velocity of ``sysid`` heard at ``t_us`` into the table
    of ``records[i]``, as the receive task stores a LOCAL_POSITION_NED it accepted: the
    slot (:func:`nbr_slot`) and the update (:func:`nbr_heard_position`). Returns the slot,
    -1 if the newcomer was refused (the caller counts it)."""
    r = records[i]
    s = nbr_slot(r, sysid, x, y)
    if s >= 0:
        nbr_heard_position(r, s, t_us, x, y, vx, vy)
    return s


@njit(cache=True)
def nbr_assess(r, t_us):  # pragma: no cover - compiled
    """Before each control step of the robot whose record is ``r``: who is alive, late
    (extrapolated) or presumed dead.

    Writes ``r.use[j]`` (trust neighbour j this step) and the position the law uses
    (``r.nbr_xy``); returns the number trusted."""
    fd = r.fd
    use = r.use
    state = r.nbr_state
    xy = r.nbr_xy
    heard = r.nbr_heard
    vel = r.nbr_vel
    n_used = 0
    for j in range(r.nbr_count[0]):
        st = state[j]
        if st == NBR_INVALID:
            use[j] = False
            continue
        age = F32(t_us - r.nbr_t_pos[j]) * _US
        if r.nbr_gaps[j] < fd.boot:
            bound = fd.max_s
        else:
            mean = r.nbr_gap_mean[j]
            peak = r.nbr_gap_peak[j] * np.exp(-age / fd.mem_s)
            bound = fd.k * (peak if peak > mean else mean)
            bound = min(max(bound, fd.min_s), fd.max_s)
        if not (age <= bound):
            if st != NBR_DEAD:
                state[j] = NBR_DEAD
                r.rx_counts[NC_PRESUMED_DEAD] += 1
            use[j] = False
            continue
        use[j] = True
        n_used += 1
        mean = r.nbr_gap_mean[j]
        if r.nbr_gap_n[j] > _ZERO and age > _TWO * mean:
            h = min(age, fd.extrap_s)  # bounded: a late neighbour does not fly off
            xy[j, 0] = heard[j, 0] + vel[j, 0] * h
            xy[j, 1] = heard[j, 1] + vel[j, 1] * h
            state[j] = NBR_LATE
        else:
            xy[j, 0] = heard[j, 0]
            xy[j, 1] = heard[j, 1]
            state[j] = NBR_ALIVE
    return n_used
