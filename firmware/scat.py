"""Pimenta et al. exact coverage law, paper eq. (18) ("Method I", SCAT).

A pure block: the cell, its moments, the neighbour table and the intruder
estimates in; a velocity out. float32 throughout, no allocation, no clock.

What the law needs (paper Sect. 3)
-----------------------------------
E = Σ_i E_i, E_i = M_i |C_i - z_i|^2 (eqs. (9)–(10)). Along the closed loop
(eqs. (11), (20))

    dE/dt = Σ_i (F_i + G_i^T u_i),

with F_i = ∂E_i/∂t at fixed positions (eq. (12)) and G_i = ∂E/∂z_i the
gradient of the WHOLE swarm's error with respect to this robot (eq. (13)).

* G_i = -2 (L_i + R_i - M_i z_i) (eq. (13)). The local part -2 M_i (C_i - z_i)
  is what Lloyd uses; R_i collects what moving z_i does to the cells of the
  neighbours through the shared Voronoi edges l_ij (eqs. (14)–(16)), read as

      R_i = Σ_j [ 1/2 M_ij (C_i^T C_i - C_j^T C_j) - L_ij^T (C_i - C_j) ],
      M_ij = ∫_{l_ij} φ (q - z_i) / |z_j - z_i| ds          (2-vector),
      L_ij = ∫_{l_ij} φ q (q - z_i)^T / |z_j - z_i| ds      (2x2),

  where (q - z_i)/|z_j - z_i| = (∂q/∂z_i)^T n_ij is the normal speed of the
  bisector. The transpose on L_ij is essential: read literally, (14) gives a
  gradient that is wrong by several units. Derivation: write
  E_i = |L_i|^2/M_i - 2 L_i.z_i + M_i |z_i|^2; moving the edge l_ij moves
  mass dM from V_j to V_i, so dE = (|z_i|^2 - |C_i|^2 - |z_j|^2 + |C_j|^2) dM
  + 2 ((C_i - z_i) - (C_j - z_j)).dL; on the bisector |z_i|^2 - |z_j|^2 =
  2 q.(z_i - z_j), so every z term cancels and only the centroids remain.
  The code evaluates the same integrand regrouped,

      R_i = Σ_j ∫_{l_ij} φ (q - z_i)/|z_j - z_i| (C_i - C_j).((C_i + C_j)/2 - q) ds,

  which is translation invariant and avoids the cancellation between the two
  terms of (14) in float32.
* F_i = (C_i - z_i)^T ∫_{V_i} (2q - C_i - z_i) φ' dq (eq. (12)), with
  φ' = Σ_k A g_k (q - p_k).v_k / σ^2 from eq. (47) and v_k the robot's own
  estimate of intruder k's velocity (firmware/tracker.py). The cell integrals
  of g_k w and g_k w w^T (w = q - p_k) become boundary integrals:
  ∫ w g = -σ^2 ∮ g n ds and ∫ w_a w_b g = σ^2 δ_ab ∫ g - σ^2 ∮ w_a g n_b ds.

The law and its sign
--------------------
The paper's eq. (17) asks for dE_i/dt = -k E_i, k > 0. With dE/dt as above, choosing

    u_i = -G_i (k E_i + F_i) / |G_i|^2                                (eq. (18))

gives G_i^T u_i = -(k E_i + F_i), hence dE/dt = Σ_i (F_i - k E_i - F_i) = -k E.
The printed (18) is the same law: it writes L_i + R_i - M_i z_i = -G_i/2, and
(-G_i/2) / (2 |G_i/2|^2) = -G_i / |G_i|^2.

Note what is and is not guaranteed: G_i is the full gradient, so robot i's
move also changes its neighbours' E_j; the per-robot split is of the decay
target, not of the dynamics. The sum E decays as E(0) e^(-kt) (eq. (19)); an
individual E_i need not. Using ∂E_i/∂z_i instead of G_i would make each E_i
decay on its own only if the others stood still, and is not what (11) and
(13) say.

Deviations from the printed law, each needed in firmware
---------------------------------------------------------
* Division guard: |G_i|^2 is replaced by |G_i|^2 + SCAT_EPS^2 (G_i has the
  unit of φ times metres). FLAG_GAIN_GUARD is raised when |G_i| < 10 SCAT_EPS,
  where the guard removes more than 1 % of the command. The speed limit of
  the control step then bounds what is left.
* Neighbour centroids C_j come from the neighbours' COVERAGE_STATE broadcasts
  (a few ticks old). A neighbour whose centroid was never heard, or is far
  older than its position (CEN_STALE_US), is taken to sit at its centroid,
  C_j = z_j. That is exact at every fixed point of the coverage laws, and its
  error in R_i shrinks with |C_j - z_j|; the alternative of dropping the edge
  (C_j = C_i) is wrong even at convergence.
* An edge whose neighbour coincides with the robot (|z_j - z_i| < 1e-6 m,
  the split-line rule of geometry.voronoi_cell) has no defined gradient and
  adds nothing to R_i.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import COINCIDENT_M as _COINCIDENT_M
from .geometry import GL_N, GL_T, GL_W, edge_gauss
from .state import FLAG_GAIN_GUARD

F32 = np.float32

SCAT_EPS = F32(1e-3)  # guard on |G_i| -> 0 (unit of G: density x m)
CEN_STALE_US = 1_000_000  # a centroid this much older than the position is not used, us

_ZERO = F32(0.0)
_HALF = F32(0.5)
_ONE = F32(1.0)
_TWO = F32(2.0)
_GUARD_SQ = F32(100.0) * SCAT_EPS * SCAT_EPS

@njit(cache=True)
def boundary_term(
    zx, zy, cx, cy, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, intr, n_intr, amp, sigma, base
):  # pragma: no cover
    """R_i of eqs. (14)–(16) over the shared edges of ``cell[:n]``; returns (R_x, R_y).

    ``edge_src[k] = j >= 0`` marks the edge from vertex k to k+1 as l_ij with
    neighbour slot j of the table (firmware/state.py: z_j = nbr_xy[j], C_j = nbr_cen[j], heard at
    t_pos[j] and t_cen[j], us).
    Gauss-Legendre on segments no longer than sigma.
    """
    rx = _ZERO
    ry = _ZERO
    inv2s2 = _ONE / (_TWO * sigma * sigma)
    for k in range(n):
        j = edge_src[k]
        if j < 0:
            continue  # an edge of Q does not move with z_i
        zjx = nbr_xy[j, 0]
        zjy = nbr_xy[j, 1]
        dx = zjx - zx
        dy = zjy - zy
        d = np.sqrt(dx * dx + dy * dy)
        if d < _COINCIDENT_M:
            continue  # split line of coincident robots: no gradient
        if t_pos[j] - t_cen[j] > CEN_STALE_US:
            cjx = zjx  # centroid never heard (or stale): assume the neighbour sits on it
            cjy = zjy
        else:
            cjx = nbr_cen[j, 0]
            cjy = nbr_cen[j, 1]
        # Everything relative to z_i: r = q - z_i.
        dcx = cx - cjx  # C_i - C_j
        dcy = cy - cjy
        mx = _HALF * (cx + cjx) - zx  # (C_i + C_j)/2 - z_i
        my = _HALF * (cy + cjy) - zy
        k1 = k + 1
        if k1 == n:
            k1 = 0
        ax = cell[k, 0] - zx
        ay = cell[k, 1] - zy
        ex = cell[k1, 0] - cell[k, 0]
        ey = cell[k1, 1] - cell[k, 1]
        elen = np.sqrt(ex * ex + ey * ey)
        nseg = int(elen / sigma) + 1
        hs = _ONE / F32(nseg)
        wlen = elen * hs / d  # ds / |z_j - z_i| per unit of the segment parameter
        sx = _ZERO
        sy = _ZERO
        for s in range(nseg):
            t0 = F32(s) * hs
            for g in range(GL_N):
                t = t0 + GL_T[g] * hs
                qx = ax + t * ex  # q - z_i
                qy = ay + t * ey
                phi = base
                for i in range(n_intr):
                    px = qx + zx - intr[i, 0]
                    py = qy + zy - intr[i, 1]
                    phi += amp * np.exp(-(px * px + py * py) * inv2s2)  # eq. (47)
                # eq. (14), the integrands of eq. (15) and eq. (16) folded into one:
                c = GL_W[g] * phi * (dcx * (mx - qx) + dcy * (my - qy))
                sx += c * qx
                sy += c * qy
        rx += wlen * sx  # eq. (14): sum over the shared edges l_ij
        ry += wlen * sy
    return rx, ry


@njit(cache=True)
def coverage_gradient(
    zx, zy, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, intr, n_intr, c
):  # pragma: no cover
    """G_i = ∂E/∂z_i = -2 (L_i + R_i - M_i z_i) (eq. (13)); returns (G_x, G_y).

    ``c``: the control record (firmware/state.CTL); needs its m, cx, cy of this cell.
    """
    mass = c.m
    cx = c.cx
    cy = c.cy
    rx, ry = boundary_term(zx, zy, cx, cy, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, intr,
                           n_intr, c.amp, c.sigma, c.floor)  # fmt: skip
    # L_i - M_i z_i = M_i (C_i - z_i), computed from the difference for float32.
    gx = -_TWO * (mass * (cx - zx) + rx)  # eq. (13)
    gy = -_TWO * (mass * (cy - zy) + ry)
    return gx, gy


@njit(cache=True)
def density_rate_term(
    zx, zy, cx, cy, cell, n, intr, intr_v, n_intr, amp, sigma
):  # pragma: no cover
    """F_i = (C_i - z_i)^T ∫_{V_i} (2q - C_i - z_i) φ' dq (eq. (12)), φ' from velocities ``intr_v``.

    Per intruder k, with w = q - p_k and b = 2 p_k - C_i - z_i:
    (A/σ^2) ∫ (2w + b) (w.v_k) g_k = A [2 v_k ∫g_k - 2 ∮ w (n.v_k) g_k ds - b ∮ (n.v_k) g_k ds].
    ∫g_k uses the polar form of geometry.cell_moments; the boundary integrals the
    same Gauss-Legendre segments.
    """
    if n < 3:
        return _ZERO
    inv2s2 = _ONE / (_TWO * sigma * sigma)
    jx = _ZERO
    jy = _ZERO
    for i in range(n_intr):
        px = intr[i, 0]
        py = intr[i, 1]
        vx = intr_v[i, 0]
        vy = intr_v[i, 1]
        if vx == _ZERO and vy == _ZERO:
            continue  # a still intruder does not change φ
        mg = _ZERO  # ∫ g over the cell
        bg = _ZERO  # ∮ (n.v) g ds
        bwx = _ZERO  # ∮ w (n.v) g ds
        bwy = _ZERO
        for k in range(n):
            k1 = k + 1
            if k1 == n:
                k1 = 0
            ax = cell[k, 0] - px
            ay = cell[k, 1] - py
            ex = cell[k1, 0] - px - ax
            ey = cell[k1, 1] - py - ay
            cr = ax * ey - ay * ex
            psum, gsum, wxs, wys = edge_gauss(ax, ay, ex, ey, sigma, inv2s2)
            mg += cr * psum
            nv = ey * vx - ex * vy  # (n ds).v on a CCW polygon, per unit of the edge parameter
            bg += nv * gsum
            bwx += nv * wxs
            bwy += nv * wys
        bx = _TWO * px - cx - zx
        by = _TWO * py - cy - zy
        jx += amp * (_TWO * vx * mg - _TWO * bwx - bx * bg)  # eq. (12), the integral
        jy += amp * (_TWO * vy * mg - _TWO * bwy - by * bg)
    return (cx - zx) * jx + (cy - zy) * jy  # eq. (12)


@njit(cache=True)
def scat_law(
    zx, zy, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, use, intr, intr_v, n_intr, c, u
):  # pragma: no cover
    """Write u_i = -G_i (k E_i + F_i) / (|G_i|^2 + SCAT_EPS^2) (eq. (18)) into ``u``; return flags.

    Called after the control step filled the moments m, lx, ly, the centroid cx, cy
    and E_i (e) of the control record ``c`` (firmware/state.CTL); ``use`` is already
    reflected in ``edge_src`` (only trusted neighbours clip the cell).
    """
    gx, gy = coverage_gradient(zx, zy, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, intr,
                               n_intr, c)  # fmt: skip
    f = density_rate_term(zx, zy, c.cx, c.cy, cell, n, intr, intr_v, n_intr, c.amp, c.sigma)
    g2 = gx * gx + gy * gy
    s = -(c.scat_k * c.e + f) / (g2 + SCAT_EPS * SCAT_EPS)  # eq. (18)
    u[0] = s * gx  # eq. (18)
    u[1] = s * gy
    if g2 < _GUARD_SQ:
        return FLAG_GAIN_GUARD
    return 0
