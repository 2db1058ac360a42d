"""One robot's state record: configuration, controller state, outputs and buffers, by name.

Every number the control-rate work reads or writes lives in one numpy structured
record per robot (:func:`robot_dtype`), which numba compiles against as a ``Record``
(fields at fixed offsets, no Python objects, cacheable). The kernels read named
fields (``r.ctl.vmax``, ``r.ctl.cx``, ``r.nbr_count[0]``) instead of index
constants copied between modules. The buffers are subarray fields sized at init
(neighbour table capacity, cell capacity, detections, domain vertices); the node
keeps numpy views of them (``node.nbr_xy`` is ``record["nbr_xy"]``), so the receive
task and tools see the same memory.

``CTL`` is the fixed-size part the laws take (configuration, outputs, RAFC state):
its type does not depend on any size, so the laws compile once whatever the table
capacity. A robot's record holds one ``CTL`` as its field ``ctl``.

Many robots' records can live in one structured array (one row per robot): the
batched lockstep (sitl/sim/lockstep.py) runs all of them in one compiled call.
Why a structured record and not a jitclass: docs/architecture.md, "The state record".
Field names avoid the attributes numpy's record scalars already have (``flags``,
``base``, ``size``, ...).
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from .fuzzy import N_RULES

F32 = np.float32

# Status flags (COVERAGE_STATE_FLAGS in protocol/swarmcov.xml).
FLAG_VALID = 1
FLAG_SATURATED = 2
FLAG_NO_POSITION = 4
FLAG_GAIN_GUARD = 8
FLAG_GUARD_RESET = 16  # a law's output was non-finite: command zeroed, law state reset
FLAG_TABLE_FULL = 32  # the neighbour table is at capacity

POS_TIMEOUT_US = 250_000  # own position estimate older than this: no valid position
SLOTS = 256  # sysid -> neighbour slot map, one entry per MAVLink system id

# ---- transmit side (firmware/telemetry.py, firmware/scheduler.py) ----
TX_SLOTS = 3  # sequence numbers of the node's sending identities (firmware.telemetry.TX_*)
# The hot streams the compiled telemetry writes (firmware.telemetry.tx_streams), in the order
# the task table runs them within a tick: the scheduler keeps their divider and phase here.
HOT_STREAMS = ("position", "global_position", "coverage", "heartbeat")
HOT_LPN, HOT_GPI, HOT_COV, HOT_HB = range(len(HOT_STREAMS))
# The schedule the record keeps: the hot streams, then COVERAGE_TIMING (written by the batched
# tick too, unless a Python task is wrapped: then Python sends it).
SCHEDULED = (*HOT_STREAMS, "timing")
PY_TIMING = len(HOT_STREAMS)
# GLOBAL_POSITION_INT's geodetic origin, float64 like PX4's MapProjection (docs/telemetry.md):
# origin latitude and longitude (deg) and the metres per radian of longitude there.
GEO_LAT0, GEO_LON0, GEO_M_PER_RAD_LON = range(3)
GEO_SIZE = 3
#: Record fields that are float64 by design (the float32 rule's one exemption, documented in
#: docs/telemetry.md): the geodetic origin of GLOBAL_POSITION_INT, never read by the control step.
FLOAT64_FIELDS = ("geo",)
_TX = [
    ("tx_seq", np.uint8, (TX_SLOTS,)),  # sequence numbers (the endpoints share them)
    ("tx_div", np.int32, (len(SCHEDULED),)),  # stream SCHEDULED[k] runs every tx_div[k] ticks (0: off)
    ("tx_phase", np.int32, (len(SCHEDULED),)),  # ... on ticks with tick % div == tx_phase[k]
    ("param_list", np.int32),  # 1 while the params task answers a PARAM_REQUEST_LIST
    ("py_every", np.int32),  # 1: a Python task is wrapped, so Python visits the robot every tick
    ("boot_us", np.int64),  # time_boot_ms = (t_us - boot_us) // 1000
    ("gpi_alt_mm", np.int32),  # GLOBAL_POSITION_INT.alt: the origin's altitude, mm
    ("geo", np.float64, (GEO_SIZE,)),  # the geodetic origin (GEO_*), float64: see FLOAT64_FIELDS
]

_f4 = F32
# The control configuration, copied from the parameter table on a set event.
_CONFIG = [
    ("amp", _f4),  # density amplitude A (eq. (47))
    ("sigma", _f4),  # density width sigma, m
    ("floor", _f4),  # density floor (the "+ 1" of eq. (47))
    ("vmax", _f4),  # speed limit, m/s
    ("lloyd_k", _f4),  # Lloyd gain
    ("dt", _f4),  # control period, s
    ("scat_k", _f4),  # decay rate k of eqs. (17)–(18), 1/s
    ("rafc_k", _f4),  # decay rate k of eq. (21), 1/s
    ("gamma1", _f4),  # adaptation rate of theta_F (eq. (34))
    ("gamma2", _f4),  # adaptation rate of theta_G (eq. (35))
    ("rho", _f4),  # attenuation level rho (eq. (36))
    ("r", _f4),  # robust-term weight r (eq. (33))
    ("alpha", _f4),  # alpha of eq. (36)
    ("beta", _f4),  # beta, the positive root of eq. (36) (derived, recomputed on a gain change)
    ("leak", _f4),  # sigma-leakage of the adaptive weights
    ("gcap", _f4),  # cap of the fuzzy correction of G-hat, fraction of the known part
    ("eps", _f4),  # guard on |G-hat| -> 0
    ("d_f", _f4),  # projection radius of theta_F (eq. (28))
    ("d_g", _f4),  # projection radius of theta_G (eq. (29))
    ("trk_a", _f4),  # intruder tracker gains (alpha-beta filter)
    ("trk_b", _f4),
]
# What the step computed, in this order (contiguous float32: OUT_FIELDS reads them at once).
_OUTPUTS = [
    ("m", _f4),  # M_V (eq. (4))
    ("lx", _f4),  # L_V (eq. (5))
    ("ly", _f4),
    ("cx", _f4),  # C_V (eq. (6)); NaN: no valid cell
    ("cy", _f4),
    ("e", _f4),  # E_i (eq. (9))
    ("u", _f4, (2,)),  # velocity setpoint (x, y), m/s
    ("ncell", _f4),  # cell vertex count
    ("nused", _f4),  # neighbours trusted this step
    ("theta_f_norm", _f4),  # |theta_F| (RAFC)
    ("theta_g_norm", _f4),  # |theta_G| (RAFC)
]
OUT_FIELDS = ("m", "lx", "ly", "cx", "cy", "e", "ux", "uy", "ncell", "nused", "theta_f_norm",
              "theta_g_norm")  # fmt: skip
# The laws' persistent state (RAFC's adaptive weights, firmware/rafc.py).
_LAW_STATE = [
    ("theta_f", _f4, (N_RULES, 2)),  # Θ_F
    ("theta_g", _f4, (N_RULES, 2)),  # Θ_G
    ("zeta", _f4, (N_RULES,)),  # ζ of the current step (scratch)
    ("rafc_rejected", _f4),  # steps whose result was non-finite (not applied, not integrated)
]
LAW_STATE_FIELDS = tuple(f[0] for f in _LAW_STATE)
CTL = np.dtype(_CONFIG + _OUTPUTS + _LAW_STATE + [("moments", _f4, (3,))], align=True)
CONFIG_FIELDS = tuple(f[0] for f in _CONFIG)
OUT_OFFSET = CTL.fields["m"][1]  # byte offset of the outputs within CTL
assert CTL.fields["theta_g_norm"][1] - OUT_OFFSET == 4 * (len(OUT_FIELDS) - 1)

# ---- The neighbour table and the failure detector (receive side: firmware/comms.py,
# firmware/neighbours.py, firmware/nbrservice.py) ----
# The failure detector's configuration (firmware/neighbours.py), copied from the parameter
# table on a set event: the record's field ``fd``, read by name (``r.fd.mem_s``).
FD = np.dtype([
    ("k", _f4),  # bound = k * max(peak gap, mean gap) (NBR_FD_K)
    ("min_s", _f4),  # lower clamp of the bound, s (NBR_FD_MIN_MS)
    ("max_s", _f4),  # upper clamp, s (NBR_TIMEOUT_MS); also the bound before ``boot`` gaps
    ("mem_s", _f4),  # decay time constant of the peak gap, s (NBR_FD_MEM_S)
    ("extrap_s", _f4),  # longest extrapolation of a late neighbour, s (NBR_EXTRAP_MS)
    ("boot", _f4),  # gaps heard before a neighbour's history is trusted (NBR_FD_BOOT)
], align=True)  # fmt: skip
FD_FIELDS = FD.names


def _receive_fields(capacity: int) -> list[tuple]:
    """The receive side's fields. The neighbour table: one entry per slot in every ``nbr_``
    field, slot j holding neighbour ``nbr_id[j]``; ``nbr_xy`` is the position the law uses
    (the heard one, or extrapolated while the neighbour is late: firmware/neighbours.py),
    the rest is the table's own bookkeeping. Then the failure detector's configuration and
    what the receive task reads of its node."""
    c = (capacity,)
    return [
        ("nbr_count", np.int64, (1,)),  # neighbour slots in use
        ("slot", np.int16, (SLOTS,)),  # sysid -> neighbour slot (-1: none)
        ("nbr_id", np.int32, c),  # sysid per slot (-1: free)
        ("nbr_xy", F32, (capacity, 2)),  # position the law uses (x, y), plane, m
        ("nbr_cen", F32, (capacity, 2)),  # reported centroid (x, y), plane, m (SCAT needs it)
        ("nbr_heard", F32, (capacity, 2)),  # last heard position (x, y), plane, m
        ("nbr_vel", F32, (capacity, 2)),  # last heard velocity (x, y), plane, m/s
        ("nbr_gap_mean", F32, c),  # failure detector: mean inter-arrival gap, s
        ("nbr_gap_peak", F32, c),  # ... decaying peak gap, s
        ("nbr_gap_n", F32, c),  # ... gaps in the mean (up to 16)
        ("nbr_gaps", F32, c),  # ... gaps heard (up to fd.boot)
        ("nbr_t_pos", np.int64, c),  # time the position was heard, us
        ("nbr_t_cen", np.int64, c),  # time the centroid was heard, us
        ("nbr_state", np.int64, c),  # firmware.neighbours.NBR_ALIVE / _LATE / _DEAD / _INVALID
        ("use", np.uint8, c),  # trust neighbour j this step (numba has no bool subarrays)
        ("fd", FD),  # the failure detector's configuration
        ("compid", np.int32),  # own MAVLink component: neighbours' positions count from it
        ("rx_want", np.int32),  # the receive task's want table (firmware.comms.WANT_TABLE_*)
    ]  # fmt: skip


# The neighbour table's fields (what a receive writes), for tools and tests that compare tables.
NBR_TABLE_FIELDS = tuple(f[0] for f in _receive_fields(1) if f[0][:4] == "nbr_" or f[0] == "slot")


@functools.cache
def robot_dtype(capacity: int, vcap: int, max_det: int, n_dom: int, n_counts: int) -> np.dtype:
    """The record of one robot whose buffers have these sizes (numba compiles once per dtype).

    ``capacity``: neighbour table slots; ``vcap``: cell vertex capacity
    (geometry.cell_capacity); ``max_det``: intruder detections kept; ``n_dom``:
    vertices of the domain Q; ``n_counts``: receive counters (firmware.comms.RX_COUNTS).
    One dtype object per layout: numba's dispatcher recognises an array argument quickly
    only by its dtype object, so robots built apart must share it (an equal but distinct
    structured dtype costs a few microseconds of typing on every compiled call).
    """
    return np.dtype([
        ("ctl", CTL),
        ("z", F32, (2,)),  # own position estimate, plane, m
        ("z_t_us", np.int64),  # time of the last accepted own position, us
        ("timeout_us", np.int64),  # NBR_TIMEOUT_MS in us: hard bound on a neighbour's silence
        ("guard_resets", np.int64),  # filters and laws restarted by a divergence guard
        ("guard_flag_until", np.int64),  # tick until which COVERAGE_STATE carries FLAG_GUARD_RESET
        ("rejected_inputs", np.int64),  # own positions and detections rejected at the edge
        ("sysid", np.int32),
        ("mode", np.int32),  # CTL_MODE (control.MODE_*)
        ("base_hz", np.int32),  # CTL_RATE_HZ
        ("capacity", np.int32),  # NBR_CAPACITY
        ("n_dom", np.int32),
        ("n_intr", np.int32),  # detections accepted at the last set_detections
        ("cov_flags", np.int32),  # COVERAGE_STATE flags of the last control step
        ("rx_counts", np.int64, (n_counts,)),  # receive counters (firmware.comms.RX_*)
        *_receive_fields(capacity),
        ("domain", F32, (n_dom, 2)),
        ("intr", F32, (max_det, 2)),  # intruder positions as detected, m
        ("intr_v", F32, (max_det, 2)),  # their estimated velocities, m/s
        ("trk_x", F32, (max_det, 2)),  # tracker: filtered position, m (firmware/tracker.py)
        ("trk_v", F32, (max_det, 2)),  # ... velocity estimate, m/s
        ("trk_t", np.int64, (max_det,)),  # ... last accepted detection, us
        ("trk_dt", F32, (max_det,)),  # ... the interval before it, s
        ("det_raw", F32, (max_det, 2)),  # detections as given, cast to float32 at the edge
        ("cell", F32, (vcap, 2)),
        ("edge_src", np.int32, (vcap,)),
        ("scratch", F32, (vcap, 2)),
        ("scratch_lab", np.int32, (vcap,)),
        *_TX,
    ], align=True)  # fmt: skip


def new_records(dtype: np.dtype, n: int = 1) -> np.ndarray:
    """``n`` zeroed records of ``dtype``, one per row. Kernels take (records, row): numba types
    a plain array argument from a cache (~0.3 µs) but a record scalar from its dtype on every
    call (~8 µs). Without the JIT (NUMBA_DISABLE_JIT=1) the same memory is a np.recarray, whose
    rows have the attribute access (``r.ctl.vmax``) the kernels use."""
    a = np.zeros(n, dtype=dtype)
    return a.view(np.recarray) if numba.config.DISABLE_JIT else a


def out_view(records: np.ndarray, i: int) -> np.ndarray:
    """The outputs of row ``i`` of ``records`` as one float32 array, in OUT_FIELDS order (a view)."""
    base = i * records.dtype.itemsize + records.dtype.fields["ctl"][1] + OUT_OFFSET
    return np.asarray(records).view(np.uint8)[base : base + 4 * len(OUT_FIELDS)].view(F32)
