"""Onboard geometry: one robot's Voronoi cell and the moments of phi over it.

Pure numba kernels over caller-owned float32 buffers: no allocation, no
float64, no clock. They run the same with ``NUMBA_DISABLE_JIT=1``.

Cell. V_i ∩ Q is Q clipped by one half-plane per trusted neighbour j,
``{q : (z_j - z_i) . q <= (z_j - z_i) . (z_i + z_j) / 2}`` (Sutherland-Hodgman on
a convex polygon: each clip adds at most one vertex, so a buffer of
``n_domain + capacity + 2`` vertices always suffices). Coincident robots
(closer than ``COINCIDENT_M``) have no bisector; the tie is broken by sysid:
the lower sysid keeps ``x <= z_x``, the higher keeps ``x >= z_x``. The ground
station applies the same rule with its own code.

Moments. phi(q) = base + A * sum_k g_k(q), g_k = exp(-|q - p_k|^2 / (2 sigma^2))
(paper eq. (47)). The constant part is integrated exactly (shoelace). Each
Gaussian is integrated through the boundary of the exact cell polygon:

* mass: for the triangle (p_k, a, b) in polar coordinates around p_k,
  ∫ g = cross(a, b) ∫_0^1 psi(|q(t)|^2) dt with q(t) = a + t (b - a) and
  psi(u) = sigma^2 (1 - exp(-u / 2 sigma^2)) / u (an entire function, psi(0) =
  1/2); the signed sum over edges is the integral over the polygon wherever p_k is;
* first moment: (q - p) g = -sigma^2 grad g, so ∫ (q - p) g = -sigma^2 ∮ g n ds
  (divergence theorem).

The 1-D integrals use Gauss-Legendre on segments no longer than sigma, so the
quadrature error is far below float32 rounding.
"""

from __future__ import annotations

import numpy as np
from numba import njit

F32 = np.float32

COINCIDENT_M = F32(1e-6)
_COINCIDENT_SQ = F32(1e-12)
_ZERO = F32(0.0)
_HALF = F32(0.5)
_ONE = F32(1.0)
_TWO = F32(2.0)
_SIXTH = F32(1.0 / 6.0)
_SERIES_X = F32(1e-2)
_C24 = F32(1.0 / 24.0)
_TINY = F32(1e-30)
_SEG_SIGMA = F32(1.0)
_SEG_DIST = F32(0.5)

# 4-point Gauss-Legendre on [0, 1]: nodes and weights (exact for degree 7).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
GL_T = ((_GL_X + 1.0) / 2.0).astype(np.float32)
GL_W = (_GL_W / 2.0).astype(np.float32)
GL_N = 4


def cell_capacity(n_domain: int, n_neighbours: int) -> int:
    """Vertex capacity of a cell buffer: each clip of a convex polygon adds at most one vertex."""
    return n_domain + n_neighbours + 2


@njit(cache=True)
def copy_points(src, dst, limit):  # pragma: no cover - compiled
    """Copy rows of ``src`` (k, 2) whose coordinates are finite and within ``limit``
    into ``dst``, up to its capacity. Returns (rows kept, rows rejected)."""
    n = 0
    bad = 0
    cap = dst.shape[0]
    for k in range(src.shape[0]):
        x = src[k, 0]
        y = src[k, 1]
        if n < cap and -limit < x < limit and -limit < y < limit:  # False for NaN
            dst[n, 0] = x
            dst[n, 1] = y
            n += 1
        else:
            bad += 1
    return n, bad


@njit(cache=True)
def clip_halfplane(src, src_lab, n_src, nx, ny, c, lab, dst, dst_lab):  # pragma: no cover
    """Keep the part of convex polygon ``src[:n_src]`` with ``nx*x + ny*y <= c``.

    ``src_lab[k]`` labels the edge from vertex k to vertex k+1; the edge that
    the clip line creates gets ``lab``. Writes ``dst``/``dst_lab`` and returns
    the vertex count (0 if nothing is left).
    """
    n = 0
    if n_src == 0:
        return 0
    px = src[n_src - 1, 0]
    py = src[n_src - 1, 1]
    plab = src_lab[n_src - 1]  # label of the edge p -> q
    dp = nx * px + ny * py - c
    for k in range(n_src):
        qx = src[k, 0]
        qy = src[k, 1]
        dq = nx * qx + ny * qy - c
        if dp <= _ZERO:
            if dq <= _ZERO:  # in -> in: keep q
                dst[n, 0] = qx
                dst[n, 1] = qy
                dst_lab[n] = src_lab[k]
                n += 1
            else:  # in -> out: the crossing starts an edge on the clip line
                s = dp / (dp - dq)
                dst[n, 0] = px + s * (qx - px)
                dst[n, 1] = py + s * (qy - py)
                dst_lab[n] = lab
                n += 1
        elif dq <= _ZERO:  # out -> in: the crossing starts what is left of edge p -> q
            s = dp / (dp - dq)
            dst[n, 0] = px + s * (qx - px)
            dst[n, 1] = py + s * (qy - py)
            dst_lab[n] = plab
            n += 1
            dst[n, 0] = qx
            dst[n, 1] = qy
            dst_lab[n] = src_lab[k]
            n += 1
        px = qx
        py = qy
        plab = src_lab[k]
        dp = dq
    return n


@njit(cache=True)
def voronoi_cell(zx, zy, own_id, nbr_xy, nbr_id, use, n_nbr, domain, n_dom, cell, edge_src, scratch, scratch_lab):  # pragma: no cover
    """Write V_i ∩ Q into ``cell`` and return its vertex count (< 3: no valid cell).

    ``nbr_xy[j]`` / ``nbr_id[j]`` for ``j < n_nbr`` with ``use[j]`` true are the
    neighbours to clip against. ``edge_src[k]`` tells where the edge from
    vertex k to k+1 comes from: ``j >= 0`` is the bisector with neighbour slot
    j (the shared edge l_ij of eqs. (14)–(16)), ``-1 - e`` is edge e of Q.
    ``scratch``/``scratch_lab`` have the shapes of ``cell``/``edge_src``.
    """
    for k in range(n_dom):
        cell[k, 0] = domain[k, 0]
        cell[k, 1] = domain[k, 1]
        edge_src[k] = -1 - k
    n = n_dom
    for j in range(n_nbr):
        if not use[j]:
            continue
        dx = nbr_xy[j, 0] - zx
        dy = nbr_xy[j, 1] - zy
        if dx * dx + dy * dy < _COINCIDENT_SQ:
            # No bisector between coincident robots: split along x by sysid.
            if own_id < nbr_id[j]:
                nx = _ONE
            else:
                nx = -_ONE
            ny = _ZERO
            c = nx * zx
        else:
            nx = dx
            ny = dy
            c = dx * (zx + _HALF * dx) + dy * (zy + _HALF * dy)
        m = clip_halfplane(cell, edge_src, n, nx, ny, c, j, scratch, scratch_lab)
        for k in range(m):
            cell[k, 0] = scratch[k, 0]
            cell[k, 1] = scratch[k, 1]
            edge_src[k] = scratch_lab[k]
        n = m
        if n < 3:
            return n
    return n


@njit(cache=True, inline="always")
def edge_gauss(ax, ay, ex, ey, sigma, inv2s2):  # pragma: no cover - compiled
    """Edge integrals of one Gaussian along q(t) = a + t e, t in [0, 1], a relative to its centre.

    Returns (∫ psi dt, ∫ g dt, ∫ g q_x dt, ∫ g q_y dt) with g = exp(-|q|^2 / 2 sigma^2)
    and psi = sigma^2 (1 - g) / |q|^2 (the polar mass kernel, 1/2 at q = 0).
    Gauss-Legendre on segments of length sigma near the centre, growing with the
    distance from it, where psi and g vary on the scale of that distance.
    """
    elen = np.sqrt(ex * ex + ey * ey)
    tproj = -(ax * ex + ay * ey) / (elen * elen + _TINY)
    tproj = min(max(tproj, _ZERO), _ONE)
    hx = ax + tproj * ex
    hy = ay + tproj * ey
    scale = _SEG_SIGMA * sigma + _SEG_DIST * np.sqrt(hx * hx + hy * hy)
    nseg = int(elen / scale) + 1
    hs = _ONE / F32(nseg)
    psum = _ZERO
    gsum = _ZERO
    gxs = _ZERO
    gys = _ZERO
    for s in range(nseg):
        t0 = F32(s) * hs
        for g in range(GL_N):
            t = t0 + GL_T[g] * hs
            qx = ax + t * ex
            qy = ay + t * ey
            x = (qx * qx + qy * qy) * inv2s2
            w = GL_W[g] * hs
            gv = np.exp(-x)
            if x < _SERIES_X:
                psi = _HALF * (_ONE - x * (_HALF - x * (_SIXTH - x * _C24)))
            else:
                psi = _HALF * (_ONE - gv) / x
            psum += w * psi
            wg = w * gv
            gsum += wg
            gxs += wg * qx
            gys += wg * qy
    return psum, gsum, gxs, gys


@njit(cache=True)
def cell_moments(cell, n, intr, n_intr, amp, sigma, base, out):  # pragma: no cover
    """Moments of phi (eq. (47)) over the convex CCW polygon ``cell[:n]``.

    Writes out[0] = M (eq. (4)), out[1:3] = L (eq. (5)); returns False (and zeros)
    when the polygon is degenerate. Coordinates are taken relative to the first
    vertex so float32 keeps its precision far from the origin.
    """
    out[0] = _ZERO
    out[1] = _ZERO
    out[2] = _ZERO
    if n < 3:
        return False
    ox = cell[0, 0]
    oy = cell[0, 1]
    # Constant part: exact polygon area and first moment (shoelace).
    area2 = _ZERO
    mx6 = _ZERO
    my6 = _ZERO
    for k in range(n):
        k1 = k + 1
        if k1 == n:
            k1 = 0
        ax = cell[k, 0] - ox
        ay = cell[k, 1] - oy
        bx = cell[k1, 0] - ox
        by = cell[k1, 1] - oy
        cr = ax * by - ay * bx
        area2 += cr
        mx6 += (ax + bx) * cr
        my6 += (ay + by) * cr
    area = _HALF * area2
    if not area > _ZERO:
        return False
    mass = base * area  # eq. (4), the "+ 1" of eq. (47)
    lx = base * (mx6 * _SIXTH + ox * area)  # eq. (5)
    ly = base * (my6 * _SIXTH + oy * area)
    inv2s2 = _ONE / (_TWO * sigma * sigma)
    s2 = sigma * sigma
    for i in range(n_intr):
        px = intr[i, 0]
        py = intr[i, 1]
        mg = _ZERO  # ∫ g over the cell
        bnx = _ZERO  # ∮ g n ds, x
        bny = _ZERO  # ∮ g n ds, y
        for k in range(n):
            k1 = k + 1
            if k1 == n:
                k1 = 0
            ax = cell[k, 0] - px
            ay = cell[k, 1] - py
            ex = cell[k1, 0] - px - ax
            ey = cell[k1, 1] - py - ay
            cr = ax * ey - ay * ex  # = cross(a, b)
            psum, gsum, _, _ = edge_gauss(ax, ay, ex, ey, sigma, inv2s2)
            mg += cr * psum
            bnx += ey * gsum  # outward normal ds = (dy, -dx) dt on a CCW polygon
            bny -= ex * gsum
        mass += amp * mg  # eq. (4), the Gaussians of eq. (47)
        lx += amp * (px * mg - s2 * bnx)  # eq. (5)
        ly += amp * (py * mg - s2 * bny)
    out[0] = mass
    out[1] = lx
    out[2] = ly
    return True
