"""Pimenta et al. exact coverage law, paper eq. (18) ("Method I").

Placeholder until the law lands: the control step routes ``mode == MODE_SCAT``
here, and CTL_MODE refuses 1 until then, so it is never selected.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def scat_law(zx, zy, cell, edge_src, n, nbr_f, nbr_t, use, intr, intr_v, n_intr, cfg, out, u):  # pragma: no cover
    """Write the eq. (18) velocity into ``u``; return extra status flags."""
    return 0
