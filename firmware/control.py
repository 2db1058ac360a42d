"""The control step: cell, moments and the selected law, in one compiled call.

``control_step`` is the only thing the node calls at the control rate. It
reads the neighbour table and the sensor buffers, writes the velocity
setpoint and the cell moments into ``out`` and returns status flags (the
COVERAGE_STATE_FLAGS bits of the dialect). float32 throughout; every buffer is
owned by the caller and sized at init.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import cell_moments, voronoi_cell
from .lloyd import lloyd_law
from .params import PARAMS, param_index
from .rafc import rafc_law
from .scat import scat_law

F32 = np.float32

MODE_LLOYD = 0
MODE_SCAT = 1
MODE_RAFC = 2
MODE_NAMES = ("lloyd", "scat", "rafc")


def available_controllers() -> list[str]:
    """Controllers the firmware accepts: the laws CTL_MODE's range selects."""
    hi = int(PARAMS[param_index("CTL_MODE")].hi)
    return list(MODE_NAMES[: hi + 1])


# Status flags (COVERAGE_STATE_FLAGS in protocol/swarmcov.xml).
FLAG_VALID = 1
FLAG_SATURATED = 2
FLAG_NO_POSITION = 4
FLAG_GAIN_GUARD = 8
FLAG_GUARD_RESET = 16  # a law's output was non-finite: command zeroed, law state reset
FLAG_TABLE_FULL = 32  # set by the node (the neighbour table is at capacity)

# cfg[] layout: control configuration copied from the parameter table on change.
CFG_A = 0  # density amplitude A (eq. (47))
CFG_SIGMA = 1  # density width sigma, m
CFG_BASE = 2  # density floor (the "+ 1" of eq. (47))
CFG_VMAX = 3  # speed limit, m/s
CFG_LLOYD_K = 4  # Lloyd gain
CFG_DT = 5  # control period, s
CFG_SCAT_K = 6  # decay rate k of eqs. (17)–(18), 1/s
CFG_RAFC_K = 7  # decay rate k of eq. (21), 1/s
CFG_GAMMA1 = 8  # adaptation rate of theta_F (eq. (34))
CFG_GAMMA2 = 9  # adaptation rate of theta_G (eq. (35))
CFG_RHO = 10  # attenuation level rho (eq. (36))
CFG_R = 11  # robust-term weight r (eq. (33))
CFG_ALPHA = 12  # alpha of eq. (36)
CFG_BETA = 13  # beta, the positive root of eq. (36) (derived, recomputed on a gain change)
CFG_LEAK = 14  # sigma-leakage of the adaptive weights
CFG_GCAP = 15  # cap of the fuzzy correction of G-hat, fraction of the known part
CFG_EPS = 16  # guard on |G-hat| -> 0
CFG_D_F = 17  # projection radius of theta_F (eq. (28))
CFG_D_G = 18  # projection radius of theta_G (eq. (29))
CFG_TRK_A = 19  # intruder tracker gains (alpha-beta filter)
CFG_TRK_B = 20
CFG_SIZE = 32

# state[] holds the controllers' persistent state (adaptive weights, filters).
STATE_SIZE = 256

# out[] layout: what the step computed.
OUT_M = 0  # M_V (eq. (4))
OUT_LX = 1  # L_V (eq. (5))
OUT_LY = 2
OUT_CX = 3  # C_V (eq. (6))
OUT_CY = 4
OUT_E = 5  # E_i (eq. (9))
OUT_UX = 6  # velocity setpoint, m/s
OUT_UY = 7
OUT_NCELL = 8  # cell vertex count
OUT_NUSED = 9  # neighbours trusted this step
OUT_THETA_F = 10  # |theta_F| (RAFC)
OUT_THETA_G = 11  # |theta_G| (RAFC)
OUT_SIZE = 16

# Neighbour table columns.
NBR_X = 0
NBR_Y = 1
NBR_CX = 2  # neighbour's reported centroid (SCAT needs it)
NBR_CY = 3
# (NBR_X, NBR_Y) is the position the law uses: the heard one, or extrapolated while the
# neighbour is late (firmware/neighbours.py); the rest is the table's own bookkeeping.
NBR_HX = 4  # last heard position, plane
NBR_HY = 5
NBR_VX = 6  # last heard velocity, plane, m/s
NBR_VY = 7
NBR_FD_MEAN = 8  # failure detector: mean inter-arrival gap, s
NBR_FD_PEAK = 9  # ... decaying peak gap, s
NBR_FD_N = 10  # ... gaps in the mean (up to 16)
NBR_FD_BOOT = 11  # ... gaps heard (up to NBR_FD_BOOT)
NBR_COLS = 12
NBRT_POS = 0  # time the position was heard, us
NBRT_CEN = 1  # time the centroid was heard, us
NBRT_STATE = 2  # firmware.neighbours.NBR_ALIVE / _LATE / _DEAD / _INVALID
NBRT_COLS = 3

_ZERO = F32(0.0)
_F32_MAX = F32(3.4e38)
_NAN = F32(np.nan)  # centroid of an invalid cell


@njit(cache=True)
def control_step(
    mode, own_id, z, pos_ok, t_now_us, timeout_us,
    nbr_id, nbr_f, nbr_t, nbr_count,
    domain, n_dom, intr, intr_v, n_intr,
    cfg, state, cell, edge_src, scratch, scratch_lab, use, out,
):  # pragma: no cover - compiled
    """One control step; returns COVERAGE_STATE_FLAGS bits.

    ``intr_v``: the robot's own estimates of the intruders' velocities (m/s).
    ``state``: persistent controller state (STATE_SIZE floats), owned by the node.
    """
    zx = z[0]
    zy = z[1]
    n_nbr = nbr_count[0]
    for k in range(OUT_SIZE):
        out[k] = _ZERO
    out[OUT_CX] = _NAN
    out[OUT_CY] = _NAN
    if not pos_ok:
        return FLAG_NO_POSITION
    n_used = 0
    for j in range(n_nbr):
        # ``use`` comes from the failure detector (firmware.neighbours.nbr_assess);
        # timeout_us is the hard bound on silence (NBR_TIMEOUT_MS) whatever it says.
        fresh = use[j] and t_now_us - nbr_t[j, NBRT_POS] <= timeout_us
        use[j] = fresh
        if fresh:
            n_used += 1
    out[OUT_NUSED] = F32(n_used)
    n = voronoi_cell(zx, zy, own_id, nbr_f, nbr_id, use, n_nbr, domain, n_dom, cell, edge_src, scratch, scratch_lab)
    out[OUT_NCELL] = F32(n)
    # eq. (4) and eq. (5) over the cell, density of eq. (47)
    if not cell_moments(cell, n, intr, n_intr, cfg[CFG_A], cfg[CFG_SIGMA], cfg[CFG_BASE], out):
        return 0
    mass = out[OUT_M]
    cx = out[OUT_LX] / mass  # eq. (6)
    cy = out[OUT_LY] / mass
    out[OUT_CX] = cx
    out[OUT_CY] = cy
    ex = cx - zx
    ey = cy - zy
    out[OUT_E] = mass * (ex * ex + ey * ey)  # eq. (9)
    flags = FLAG_VALID
    u = out[OUT_UX : OUT_UY + 1]
    if mode == MODE_LLOYD:
        lloyd_law(mass, cx, cy, zx, zy, cfg[CFG_LLOYD_K], u)  # eq. (7)
    elif mode == MODE_SCAT:  # eq. (18)
        flags |= scat_law(zx, zy, cell, edge_src, n, nbr_f, nbr_t, use, intr, intr_v, n_intr, cfg, out, u)
    elif mode == MODE_RAFC:  # eq. (21)
        flags |= rafc_law(zx, zy, cfg, state, out, u)
    vmax = cfg[CFG_VMAX]
    sp2 = u[0] * u[0] + u[1] * u[1]
    if not (sp2 <= _F32_MAX):  # NaN or inf: never pass it on (the limiter's test is False for NaN)
        u[0] = _ZERO
        u[1] = _ZERO
        for k in range(state.shape[0]):
            state[k] = _ZERO  # restart the law from its initial state (RAFC: theta = 0)
        return flags | FLAG_GUARD_RESET
    if sp2 > vmax * vmax:
        s = vmax / np.sqrt(sp2)
        u[0] *= s
        u[1] *= s
        flags |= FLAG_SATURATED
    return flags
