"""The control step: cell, moments and the selected law, in one compiled call.

``control_step`` is the only thing the node calls at the control rate. It
reads the neighbour table and the sensor buffers of the robot's state record
(firmware/state.py), writes the velocity setpoint and the cell moments into its
named output fields and returns status flags (the COVERAGE_STATE_FLAGS bits of
the dialect). float32 throughout; every buffer is a field of the record, sized
at init.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import cell_moments, voronoi_cell
from .lloyd import lloyd_law
from .neighbours import nbr_assess
from .params import PARAMS, param_index
from .rafc import rafc_law, rafc_reset
from .scat import scat_law
from .state import (
    FLAG_GAIN_GUARD,
    FLAG_GUARD_RESET,
    FLAG_NO_POSITION,
    FLAG_SATURATED,
    FLAG_TABLE_FULL,
    FLAG_VALID,
    POS_TIMEOUT_US,
)  # the record's layout and the flag bits
from .tracker import track_detections

F32 = np.float32

MODE_LLOYD = 0
MODE_SCAT = 1
MODE_RAFC = 2
MODE_NAMES = ("lloyd", "scat", "rafc")


def available_controllers() -> list[str]:
    """Controllers the firmware accepts: the laws CTL_MODE's range selects."""
    hi = int(PARAMS[param_index("CTL_MODE")].hi)
    return list(MODE_NAMES[: hi + 1])


__all__ = [
    "FLAG_GAIN_GUARD",
    "FLAG_GUARD_RESET",
    "FLAG_NO_POSITION",
    "FLAG_SATURATED",
    "FLAG_TABLE_FULL",
    "FLAG_VALID",
    "MODE_LLOYD",
    "MODE_NAMES",
    "MODE_RAFC",
    "MODE_SCAT",
    "available_controllers",
    "control_step",
    "control_task",
    "detections_task",
]  # fmt: skip

_ZERO = F32(0.0)
_F32_MAX = F32(3.4e38)
_NAN = F32(np.nan)  # centroid of an invalid cell


@njit(cache=True)
def clear_outputs(c):  # pragma: no cover - compiled
    """Zero the step's outputs of ``c`` (a state.CTL record); the centroid is NaN (no cell)."""
    c.m = _ZERO
    c.lx = _ZERO
    c.ly = _ZERO
    c.cx = _NAN
    c.cy = _NAN
    c.e = _ZERO
    c.u[0] = _ZERO
    c.u[1] = _ZERO
    c.ncell = _ZERO
    c.nused = _ZERO
    c.theta_f_norm = _ZERO
    c.theta_g_norm = _ZERO


@njit(cache=True)
def control_step(r, pos_ok, t_us):  # pragma: no cover - compiled
    """One control step of the robot whose record is ``r`` (firmware/state.py); returns
    COVERAGE_STATE_FLAGS bits.

    Reads the neighbour table, the own position and the intruder estimates (``r.intr``,
    and ``r.intr_v``, the robot's own estimates of their velocities, m/s) of the record;
    writes the cell and the outputs of ``r.ctl``. The laws' persistent state is in
    ``r.ctl`` too (RAFC's weights).
    """
    c = r.ctl
    zx = r.z[0]
    zy = r.z[1]
    n_nbr = r.nbr_count[0]
    clear_outputs(c)
    if not pos_ok:
        return FLAG_NO_POSITION
    nbr_xy = r.nbr_xy[:]
    t_pos = r.nbr_t_pos[:]
    use = r.use[:]
    timeout_us = r.timeout_us
    n_used = 0
    for j in range(n_nbr):
        # ``use`` comes from the failure detector (firmware.neighbours.nbr_assess);
        # timeout_us is the hard bound on silence (NBR_TIMEOUT_MS) whatever it says.
        fresh = use[j] != 0 and t_us - t_pos[j] <= timeout_us
        use[j] = fresh
        if fresh:
            n_used += 1
    c.nused = F32(n_used)
    cell = r.cell[:]
    edge_src = r.edge_src[:]
    intr = r.intr[:]
    n_intr = r.n_intr
    n = voronoi_cell(zx, zy, r.sysid, nbr_xy, r.nbr_id[:], use, n_nbr, r.domain[:], r.n_dom, cell,
                     edge_src, r.scratch[:], r.scratch_lab[:])  # fmt: skip
    c.ncell = F32(n)
    # eq. (4) and eq. (5) over the cell, density of eq. (47)
    mom = c.moments
    if not cell_moments(cell, n, intr, n_intr, c.amp, c.sigma, c.floor, mom):
        return 0
    mass = mom[0]
    c.m = mass
    c.lx = mom[1]
    c.ly = mom[2]
    cx = mom[1] / mass  # eq. (6)
    cy = mom[2] / mass
    c.cx = cx
    c.cy = cy
    ex = cx - zx
    ey = cy - zy
    c.e = mass * (ex * ex + ey * ey)  # eq. (9)
    flags = FLAG_VALID
    u = c.u
    mode = r.mode
    if mode == MODE_LLOYD:
        lloyd_law(mass, cx, cy, zx, zy, c.lloyd_k, u)  # eq. (7)
    elif mode == MODE_SCAT:  # eq. (18)
        flags |= scat_law(zx, zy, cell, edge_src, n, nbr_xy, r.nbr_cen[:], t_pos, r.nbr_t_cen[:],
                          use, intr, r.intr_v[:], n_intr, c, u)  # fmt: skip
    elif mode == MODE_RAFC:  # eq. (21)
        flags |= rafc_law(zx, zy, c, u)
    vmax = c.vmax
    sp2 = u[0] * u[0] + u[1] * u[1]
    if not (sp2 <= _F32_MAX):  # NaN or inf: never pass it on (the limiter's test is False for NaN)
        u[0] = _ZERO
        u[1] = _ZERO
        rafc_reset(c)  # restart the law from its initial state (RAFC: theta = 0)
        return flags | FLAG_GUARD_RESET
    if sp2 > vmax * vmax:
        s = vmax / np.sqrt(sp2)
        u[0] *= s
        u[1] *= s
        flags |= FLAG_SATURATED
    return flags


@njit(cache=True)
def control_task(records, i, t_us, tick):  # pragma: no cover - compiled
    """The node's control task for the robot whose record is ``records[i]``, at base tick ``tick``:
    the failure detector (neighbours.nbr_assess), the control step, and the flags the node
    adds (a guard reset stays flagged for a second, CTL_RATE_HZ ticks; a full table).
    Writes ``r.cov_flags`` and returns them. (Takes the array and a row: numba types an array
    argument from a cache, a record scalar from its dtype on every call, ~30 times slower.)"""
    r = records[i]
    pos_ok = t_us - r.z_t_us <= POS_TIMEOUT_US  # one fix at least, none older than the timeout
    nbr_assess(r, t_us)
    flags = control_step(r, pos_ok, t_us)
    if flags & FLAG_GUARD_RESET:
        r.guard_resets += 1
        r.guard_flag_until = tick + r.base_hz
    elif tick < r.guard_flag_until:
        flags |= FLAG_GUARD_RESET  # reported for a second after a reset
    if r.nbr_count[0] >= r.capacity:
        flags |= FLAG_TABLE_FULL
    r.cov_flags = flags
    return flags


@njit(cache=True)
def detections_task(records, i, t_us, det, n_det, tick, limit):  # pragma: no cover - compiled
    """Intruder detections ``det[:n_det]`` (float32, plane, m) into the tracker of ``records[i]``
    (firmware/tracker.py); returns (rows kept, rows rejected). A tracker slot the divergence
    guard restarted is counted and flagged in COVERAGE_STATE for a second."""
    r = records[i]
    c = r.ctl
    n, bad, resets = track_detections(t_us, det, n_det, limit, c.trk_a, c.trk_b, r.trk_x[:], r.trk_v[:],
                                      r.trk_t[:], r.trk_dt[:], r.intr[:], r.intr_v[:])  # fmt: skip
    if resets:
        r.guard_resets += resets
        r.guard_flag_until = tick + r.base_hz
    r.n_intr = n
    return n, bad


@njit(cache=True)
def control_row(records, j, t_us, tick, z, ok, det, n_det, limit):  # pragma: no cover - compiled
    """What the node does one robot at a time in a base tick before its streams, for the robot
    whose record is ``records[j]``: its own position ``z`` (float32[2], plane, m) if ``ok``
    (the caller's range check of the float64 reading, as FirmwareNode.set_position makes it;
    else rejected and counted), its detections ``det`` (float32, ``n_det`` rows, checked
    against ``limit``: FirmwareNode.set_detections), then :func:`control_task`."""
    r = records[j]
    if ok:
        r.z[0] = z[0]
        r.z[1] = z[1]
        r.z_t_us = t_us
    else:
        r.rejected_inputs += 1
    m = min(n_det, r.intr.shape[0])
    _, bad = detections_task(records, j, t_us, det, m, tick, limit)
    r.rejected_inputs += bad + n_det - m
    control_task(records, j, t_us, tick)
