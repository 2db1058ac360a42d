"""Cortés/Lloyd gradient law, paper eq. (7): u = k M_V (C_V - z).

A pure block: moments in, velocity out. The paper's law has k = 1.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def lloyd_law(mass, cx, cy, zx, zy, gain, u):  # pragma: no cover - compiled
    """Write u = gain * M (C - z) (eq. (7)) into ``u[0:2]``."""
    u[0] = gain * mass * (cx - zx)  # eq. (7)
    u[1] = gain * mass * (cy - zy)  # eq. (7)
