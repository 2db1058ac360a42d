"""Robust adaptive fuzzy coverage law, paper eqs. (21), (33)-(36) ("Method II").

Placeholder until the law lands: the control step routes ``mode == MODE_RAFC``
here, and CTL_MODE refuses 2 until then, so it is never selected.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def rafc_law(zx, zy, cfg, state, out, u):  # pragma: no cover
    """Write the eq. (21) velocity into ``u``; return extra status flags."""
    return 0
