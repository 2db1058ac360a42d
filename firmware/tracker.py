"""Intruder velocity estimates from the robot's own noisy detections.

SCAT's F_i (eq. (12)) needs φ', hence the intruders' velocities; a robot only
sees noisy detected positions. One alpha-beta filter per detection slot (the
slot is the row of the detection array: the sensor's track id) turns them into
velocity estimates:

    predict   x- = x + v dt
    correct   r = y - x-,   x = x- + alpha r,   v = v + (beta / dt) r

dt is the time since that slot's last accepted detection. With constant
gains and a constant dt the filter is stable for 0 < alpha < 1 and
0 < beta < 4 - 2 alpha; the parameter ranges (TRK_ALPHA, TRK_BETA) keep every
combination inside that. Detections do not come evenly (a sensor drops frames,
a target leaves the field of view): a short interval right after a long one
makes beta/dt a large gain on an innovation that holds the whole long interval's
velocity error, and alternating intervals (0, 10 ms, 1.00 s, 1.01 s, ...) make
the velocity diverge. So the gain uses the longer of this interval and the
slot's previous one, beta / max(dt, dt_prev): the same gain as before for even
intervals (bit for bit), bounded for uneven ones.
Velocity noise variance is about 2 beta^2 / (alpha (4 - 2 alpha - beta)) times
(detection noise / dt)^2; the bandwidth is about sqrt(beta) / dt.

Defending the update path: a row that is not finite or is out of domain is
not integrated (its slot keeps its state and is retried on the next
detection); a slot silent for longer than TRK_LOST_US restarts from its next
detection with zero velocity; a slot whose estimate becomes non-finite or
faster than TRK_VMAX_MPS restarts at the detection (counted: a guard reset). State lives in caller-owned buffers (one set per
robot), so N robots in one process are independent.
"""

from __future__ import annotations

import numpy as np
from numba import njit

F32 = np.float32

TRK_LOST_US = 1_000_000  # a slot unheard this long restarts from its next detection, us
TRK_VMAX_MPS = np.float32(100.0)  # an estimate faster than this is divergence, not an intruder

_ZERO = F32(0.0)
_US = F32(1e-6)


@njit(cache=True)
def track_detections(
    t_us, det, n_det, limit, alpha, beta, trk_x, trk_v, trk_t, trk_dt, intr, intr_v
):  # pragma: no cover
    """Detections ``det[:n_det]`` (float32) at time ``t_us``; returns (rows kept, rows
    rejected, slots reset by the divergence guard).

    Writes the accepted rows, in order, into ``intr`` (positions as detected, for
    φ of eq. (47)) and their slots' velocity estimates into ``intr_v`` (m/s), up to
    the capacity of ``intr``. Slot state: ``trk_x``/``trk_v`` (cap, 2) float32,
    ``trk_t`` (cap,) int64 time of the last accepted detection (very negative:
    never), ``trk_dt`` (cap,) float32 the interval before it, s (0: none). A row is accepted when both coordinates lie in (-limit, limit) (False
    for NaN); rows beyond the capacity are rejected. Row k is slot k.
    """
    cap = intr.shape[0]
    n = 0
    bad = 0
    resets = 0
    vmax2 = TRK_VMAX_MPS * TRK_VMAX_MPS
    for k in range(n_det):
        x = det[k, 0]
        y = det[k, 1]
        if not (k < cap and n < cap and -limit < x < limit and -limit < y < limit):
            bad += 1
            continue
        age = t_us - trk_t[k]
        if age > TRK_LOST_US or age < 0:
            # New (or lost) track: start at the detection, velocity unknown.
            trk_x[k, 0] = x
            trk_x[k, 1] = y
            trk_v[k, 0] = _ZERO
            trk_v[k, 1] = _ZERO
            trk_t[k] = t_us
            trk_dt[k] = _ZERO
        elif age > 0:
            dt = F32(age) * _US
            px = trk_x[k, 0] + trk_v[k, 0] * dt  # predict
            py = trk_x[k, 1] + trk_v[k, 1] * dt
            rx = x - px  # innovation
            ry = y - py
            g = beta / max(dt, trk_dt[k])  # even intervals: beta / dt
            trk_x[k, 0] = px + alpha * rx
            trk_x[k, 1] = py + alpha * ry
            trk_v[k, 0] += g * rx
            trk_v[k, 1] += g * ry
            trk_t[k] = t_us
            trk_dt[k] = dt
            vx = trk_v[k, 0]
            vy = trk_v[k, 1]
            if not (vx * vx + vy * vy < vmax2 and -limit < trk_x[k, 0] < limit and -limit < trk_x[k, 1] < limit):
                trk_x[k, 0] = x  # diverged (or NaN): restart the track at the detection
                trk_x[k, 1] = y
                trk_v[k, 0] = _ZERO
                trk_v[k, 1] = _ZERO
                trk_dt[k] = _ZERO
                resets += 1
        # age == 0: the same instant seen twice, nothing new to integrate.
        intr[n, 0] = x
        intr[n, 1] = y
        intr_v[n, 0] = trk_v[k, 0]
        intr_v[n, 1] = trk_v[k, 1]
        n += 1
    return n, bad, resets
