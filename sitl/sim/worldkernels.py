"""The world's compiled steps of the lockstep (sitl/sim/lockstep.py, sitl/sim/fused.py): the
vehicles' move (eq. (1)) and the batched tick's positions."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def integrate(z, u, d, vmax, dt):  # pragma: no cover - compiled
    """z + (u + d) dt (eq. (1)), each robot's u scaled down to speed vmax if faster; d is
    (N, 2) or one (1, 2) for all. The float64 operations of the numpy expression, in its
    order, robot by robot (numba contracts nothing into an FMA without fastmath)."""
    out = np.empty((z.shape[0], 2))
    integrate_into(z, u, d, vmax, dt, out)
    return out


@njit(cache=True)
def integrate_into(z, u, d, vmax, dt, out):  # pragma: no cover - compiled
    """:func:`integrate` into ``out`` ((N, 2) float64, not ``z``; ``u`` float64)."""
    per_robot = d.shape[0] != 1
    for i in range(z.shape[0]):
        ux, uy = u[i, 0], u[i, 1]
        sp = np.hypot(ux, uy)
        if sp > vmax:
            f = vmax / sp
            ux *= f
            uy *= f
        k = i if per_robot else 0
        out[i, 0] = z[i, 0] + (ux + d[k, 0]) * dt  # eq. (1)
        out[i, 1] = z[i, 1] + (uy + d[k, 1]) * dt


@njit(cache=True)
def sense32(zm, limit, z32, z_ok):  # pragma: no cover - compiled
    """The batched tick's positions: ``zm`` (float64) as float32 into ``z32``, and into
    ``z_ok`` whether both coordinates are within ``limit`` in float64 (as set_position checks;
    NaN: not), robot by robot."""
    for i in range(zm.shape[0]):
        x, y = zm[i, 0], zm[i, 1]
        z_ok[i] = abs(x) < limit and abs(y) < limit
        z32[i, 0] = np.float32(x)
        z32[i, 1] = np.float32(y)
