"""The ground station's own computation of the true coverage error E(t).

The firmware reports its E_i; the ground station recomputes E from true positions with
geometry and integrals written separately from the firmware, so the two check each other
(DESIGN.md). Nothing here imports ``firmware`` or ``sitl``. Everything is float64.

Method, chosen to differ from the firmware's where it can:

* Voronoi cells ``V_i ∩ Q`` (V_i of Sect. 2) by clipping the convex domain Q with the
  bisector half-planes of robot i (Sutherland–Hodgman, convex case). A Qhull diagram with
  generators mirrored across Q's edges was considered and rejected: it needs special
  handling for robots on or outside Q's boundary (a mirror image coincides with the robot)
  and for coincident robots, and one Qhull call already costs more than the whole
  ground-station budget of ~150 µs per E(t) sample.
* Cell moments M_i, L_i (eqs. (4)–(5)) by AREA quadrature: fan triangulation of the convex
  cell, then a conical-product Gauss rule on each triangle (Gauss–Jacobi(1,0) × Gauss–Legendre)
  whose order and uniform subdivision are chosen from the triangle's diameter measured in
  units of σ. The firmware integrates along cell boundaries instead.

Coincident robots (|z_i − z_j| ≤ 1e-6 m) have no bisector. The rule shared with the
firmware: the bisector is replaced by the vertical line x = z_i.x, and the robot with the
lower index keeps the side x ≤ z_i.x, the higher index x ≥ z_i.x. Cells still partition Q.

A robot whose cell is empty (it is outside Q, or the middle one of three coincident robots)
has M_i = 0; its centroid is taken to be its own position and E_i = 0.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .gauss_roots import roots

#: Distance below which two robots count as coincident (m); must match the firmware.
COINCIDENT_TOL = 1e-6

#: Paper eq. (47) constants: peak height, width (m) and the constant floor of φ.
PAPER_A = 0.64
PAPER_SIGMA = 0.5
PAPER_BASE = 1.0

# Conical-product triangle rules of orders 3..14 (n² nodes, exact to degree 2n − 1).
_MIN_ORDER = 3
_MAX_ORDER = 14
# _H_MAX[n − 3][b]: largest triangle diameter, in units of σ, for which the order-n rule
# integrates one Gaussian of eq. (47) whose centre lies b..b+1 σ from the triangle
# (b = 6: 6σ or more) with error below 1e-8 of the Gaussian's total mass 2πσ². Found by a
# convergence study over random triangle shapes and centre positions against a very fine
# subdivided rule, then multiplied by 0.85 for margin (the error scales like h^(2n), so
# the margin alone buys a factor ~10). A cell has a handful of fan triangles, so its
# moments stay well inside the 1e-6 relative accuracy this module promises.
_H_MAX = (
    (0.25, 0.5, 0.5, 0.75, 1.0, 2.0, 8.5),
    (1.0, 1.0, 1.25, 1.25, 1.5, 3.25, 8.5),
    (1.25, 1.5, 1.5, 2.0, 2.75, 5.0, 8.5),
    (2.0, 2.0, 2.5, 2.75, 4.25, 5.75, 8.5),
    (2.5, 2.75, 3.25, 3.75, 5.0, 8.5, 8.5),
    (3.25, 3.25, 3.75, 4.25, 5.75, 8.5, 8.5),
    (3.75, 4.25, 4.25, 5.0, 6.75, 8.5, 8.5),
    (4.25, 4.25, 5.0, 5.75, 6.75, 8.5, 8.5),
    (5.0, 5.0, 5.75, 6.75, 8.5, 8.5, 8.5),
    (5.0, 5.75, 6.75, 6.75, 8.5, 8.5, 8.5),
    (5.75, 6.75, 6.75, 8.5, 8.5, 8.5, 8.5),
    (6.75, 6.75, 6.75, 8.5, 8.5, 8.5, 8.5),
)
# A Gaussian centred 8.5σ or more from a triangle adds < e^(−36) ≈ 2e-16 of its peak there.
_FAR_SIGMA = 8.5


@dataclass(frozen=True)
class CoverageResult:
    """Coverage error of one configuration.

    E: total coverage error, eq. (10). E_i: per-robot error M_i |C_i − z_i|², eq. (9).
    M: cell masses, eq. (4). C: cell centroids L_i / M_i, eq. (6) (z_i for an empty cell).
    cells: the bounded Voronoi cells V_i ∩ Q as (n_i, 2) CCW vertex arrays.
    """

    E: float
    E_i: np.ndarray
    M: np.ndarray
    C: np.ndarray
    cells: list[np.ndarray]


@functools.lru_cache(maxsize=1)
def _rule_table() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Barycentric nodes, weights (summing to 1), offsets and diameter limits of the rules.

    Conical product (Stroud): with q = a + u(b − a) + (1 − u) v (c − a), dA = 2|T|(1 − u)
    du dv, so Gauss–Jacobi with weight (1 − u) in u and Gauss–Legendre in v integrate
    polynomials of degree 2n − 1 exactly. The rule of order n has nodes
    ``lam[:, off[n − 3]:off[n − 2]]``. Returned arrays are read-only.
    """
    lams, ws, offsets = [], [], [0]
    for n in range(_MIN_ORDER, _MAX_ORDER + 1):
        xj, wj, xl, wl = (np.array(v) for v in roots(n))  # scipy's roots_jacobi(n, 1, 0), roots_legendre(n)
        u, wu = 0.5 * (xj + 1.0), 0.25 * wj
        v, wv = 0.5 * (xl + 1.0), 0.5 * wl
        uu, vv = np.meshgrid(u, v, indexing="ij")
        l2 = uu.ravel()
        l3 = ((1.0 - uu) * vv).ravel()
        lams.append(np.stack([1.0 - l2 - l3, l2, l3], axis=1))
        ws.append(2.0 * np.outer(wu, wv).ravel())
        offsets.append(offsets[-1] + n * n)
    lam = np.ascontiguousarray(np.concatenate(lams).T)  # (3, P): rows contiguous
    w = np.concatenate(ws)
    off = np.asarray(offsets, dtype=np.int64)
    hmax = np.asarray(_H_MAX, dtype=np.float64)
    for arr in (lam, w, off, hmax):
        arr.setflags(write=False)
    return lam, w, off, hmax


# --------------------------------------------------------------------------- kernels


@njit(cache=True)
def _clip_halfplane(src, n, dst, nx, ny, c):
    """Clip convex polygon src[:n] to {q : nx·qx + ny·qy ≤ c}; write dst, return count.

    A vertex exactly on the line counts as inside, and an intersection is emitted only on a
    strict sign change, so a vertex on the line is never duplicated.
    """
    m = 0
    if n == 0:
        return 0
    px = src[n - 1, 0]
    py = src[n - 1, 1]
    sp = nx * px + ny * py - c
    for k in range(n):
        qx = src[k, 0]
        qy = src[k, 1]
        sq = nx * qx + ny * qy - c
        if (sp < 0.0 and sq > 0.0) or (sp > 0.0 and sq < 0.0):
            t = sp / (sp - sq)
            dst[m, 0] = px + t * (qx - px)
            dst[m, 1] = py + t * (qy - py)
            m += 1
        if sq <= 0.0:
            dst[m, 0] = qx
            dst[m, 1] = qy
            m += 1
        px = qx
        py = qy
        sp = sq
    return m


@njit(cache=True)
def _all_inside(src, n, nx, ny, c):
    """Whether _clip_halfplane(src, n, ., nx, ny, c) keeps every vertex and adds none (each
    vertex's side by its expression): the clip would give src[:n] back, vertex for vertex."""
    for k in range(n):
        if not nx * src[k, 0] + ny * src[k, 1] - c <= 0.0:
            return False
    return True


@njit(cache=True)
def _reach2(a, n, zx, zy, slack):
    """(max distance from z to the vertices a[:n], times 1 + 1e-6, plus ``slack``)², or inf."""
    r2 = 0.0
    for v in range(n):
        ex = a[v, 0] - zx
        ey = a[v, 1] - zy
        r2 = max(r2, ex * ex + ey * ey)
    r = math.sqrt(r2) * (1.0 + 1e-6) + slack
    return r * r if math.isfinite(r) else math.inf


@njit(cache=True)
def _cells_kernel(pos, dom, tol, prune=True):
    """Bounded Voronoi cells V_i ∩ Q (V_i of Sect. 2). Returns (buf (N, cap, 2), counts (N,)).

    Robot i's cell is Q clipped by every other robot's bisector, in index order. With
    ``prune``, a bisector farther from z_i than twice the cell's farthest vertex is skipped:
    every vertex is then inside by a margin far beyond the rounding of the half-plane test,
    so the clip would return the polygon unchanged, vertex for vertex; so is one with every
    vertex inside by the clip's own test. The cells are the same bits either way (tested); a
    cell then costs its neighbours, not N."""
    n_rob = pos.shape[0]
    k = dom.shape[0]
    cap = k + n_rob + 1
    out = np.empty((n_rob, cap, 2))  # cell i is out[i, :cnt[i]]; nothing reads past it
    cnt = np.zeros(n_rob, dtype=np.int64)
    a = np.empty((cap, 2))
    b = np.empty((cap, 2))
    px = np.empty(n_rob)
    py = np.empty(n_rob)
    d2 = np.empty(n_rob)
    for j in range(n_rob):
        px[j] = pos[j, 0]
        py[j] = pos[j, 1]
    tol2 = tol * tol
    scale = 0.0  # the largest coordinate: the half-plane test's rounding is ~1e-16 of it
    for v in range(k):
        scale = max(scale, abs(dom[v, 0]), abs(dom[v, 1]))
    for j in range(n_rob):
        scale = max(scale, abs(pos[j, 0]), abs(pos[j, 1]))
    slack = 1e-9 * scale
    for i in range(n_rob):
        zx = px[i]
        zy = py[i]
        for j in range(n_rob):  # every squared distance first, in a loop that vectorises
            dx = px[j] - zx
            dy = py[j] - zy
            d2[j] = dx * dx + dy * dy
        for v in range(k):
            a[v, 0] = dom[v, 0]
            a[v, 1] = dom[v, 1]
        n = k
        lim = 4.0 * _reach2(a, n, zx, zy, slack) if prune else math.inf
        for j in range(n_rob):
            dd = d2[j]
            if dd > lim and dd > tol2 and dd < math.inf:
                continue  # |z_j - z_i| / 2 beyond every vertex: the clip changes nothing
            if j == i or n == 0:
                continue
            dx = px[j] - zx
            dy = py[j] - zy
            if dd <= tol2:
                # Coincident rule: vertical line x = z_i.x, lower index keeps the left side.
                if i < j:
                    n = _clip_halfplane(a, n, b, 1.0, 0.0, zx)
                else:
                    n = _clip_halfplane(a, n, b, -1.0, 0.0, -zx)
            else:
                # Bisector: (q − (z_i + z_j)/2)·(z_j − z_i) ≤ 0.
                c = dx * (zx + 0.5 * dx) + dy * (zy + 0.5 * dy)
                if prune and _all_inside(a, n, dx, dy, c):
                    continue
                n = _clip_halfplane(a, n, b, dx, dy, c)
            a, b = b, a
            if prune:
                lim = 4.0 * _reach2(a, n, zx, zy, slack)
        if n < 3:
            n = 0
        for v in range(n):
            out[i, v, 0] = a[v, 0]
            out[i, v, 1] = a[v, 1]
        cnt[i] = n
    return out, cnt


@njit(cache=True)
def _seg_dist2(px, py, ax, ay, bx, by):
    """Squared distance from point p to segment ab."""
    ex = bx - ax
    ey = by - ay
    ll = ex * ex + ey * ey
    t = 0.0
    if ll > 0.0:
        t = min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / ll))
    dx = ax + t * ex - px
    dy = ay + t * ey - py
    return dx * dx + dy * dy


@njit(cache=True)
def _tri_dist(px, py, ax, ay, bx, by, cx, cy):
    """Distance from point p to the closed triangle abc (0 inside)."""
    d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    d2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    d3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    if (d1 >= 0.0 and d2 >= 0.0 and d3 >= 0.0) or (d1 <= 0.0 and d2 <= 0.0 and d3 <= 0.0):
        return 0.0
    return math.sqrt(min(_seg_dist2(px, py, ax, ay, bx, by),
                         _seg_dist2(px, py, bx, by, cx, cy),
                         _seg_dist2(px, py, cx, cy, ax, ay)))


@njit(cache=True)
def _choose_rule(diam, dist, hmax):
    """Cheapest (subdivision m, rule row r) meeting the error bound for one Gaussian."""
    bucket = min(int(dist), hmax.shape[1] - 1)
    best_r = 0
    best_m = 1
    best_cost = 1 << 62
    for r in range(hmax.shape[0]):
        order = r + _MIN_ORDER
        if order * order >= best_cost:
            break  # m >= 1: this rule and every higher order cost at least order², not less
        m = max(1, int(math.ceil(diam / hmax[r, bucket])))
        cost = m * m * order * order
        if cost < best_cost:
            best_cost = cost
            best_r = r
            best_m = m
    return best_m, best_r, best_cost


@njit(cache=True)
def _triangle_rule(ax, ay, bx, by, cx, cy, intr, sigma, hmax, dist, far):
    """(m, r, node count) for the Gaussian parts of φ over triangle abc; count 0 = none.
    ``dist[p]`` is set to intruder p's distance to the triangle, except where ``far[p]`` is
    non-zero: p is known to be farther than _FAR_SIGMA σ beyond rounding (so it is not the
    nearest) and dist[p] is left as it is.

    One node set serves all intruders, so it is sized for the nearest one (the most
    demanding: the error bound of _H_MAX grows with distance). Node generation costs more
    than the vectorised exponentials, so sharing nodes beats one node set per intruder.
    """
    near = _FAR_SIGMA
    for p in range(intr.shape[0]):
        if far[p] != 0.0:
            continue
        d = _tri_dist(intr[p, 0], intr[p, 1], ax, ay, bx, by, cx, cy)
        dist[p] = d
        near = min(near, d / sigma)
    if near >= _FAR_SIGMA:
        return 1, 0, 0
    diam = math.sqrt(max((bx - ax) ** 2 + (by - ay) ** 2,
                         (cx - bx) ** 2 + (cy - by) ** 2,
                         (ax - cx) ** 2 + (ay - cy) ** 2)) / sigma
    return _choose_rule(diam, near, hmax)


# One kernel on purpose (108 lines): splitting it (pass 1 and the node emission per sub-triangle
# as helper kernels) made it 5-11% slower (best of 21) and 4-5% (median), measured on the
# cells of 9R3I and 100R2I against this body, identical outputs.
@njit(cache=True)
def _gauss_nodes(cells, cnt, intr, sigma, lam, w, off, hmax):
    """Quadrature nodes for the Gaussian parts of φ (eq. (47)) over every cell, and the
    exact moments of the constant part.

    φ is linear in its parts, so the constant is integrated exactly per fan triangle
    (centroid rule) and the Gaussians with the triangle rule of _triangle_rule. The
    exponentials themselves are left to the caller, which evaluates them vectorised.

    Returns const (N, 3) = (∫1, ∫x, ∫y) per cell; starts (N + 1,) so that cell c owns nodes
    starts[c]:starts[c + 1]; per node x, y and weight (rule weight × triangle area, made
    positive for either orientation); and arg (m, P) = −|q − p_k|²/(2σ²) per intruder.
    """
    n_cell = cnt.shape[0]
    n_int = intr.shape[0]
    const = np.zeros((n_cell, 3))
    sgn = np.ones(n_cell)
    starts = np.zeros(n_cell + 1, dtype=np.int64)
    # Each fan triangle's rule (m, r, node count), chosen in pass 1 and used in pass 2.
    n_tri = 0
    for c in range(n_cell):
        n_tri += max(cnt[c] - 2, 0)
    rule = np.zeros((n_tri, 3), dtype=np.int64)
    dist = np.empty(n_int)
    far = np.zeros(n_int)
    # Pass 1: orientation, constant part, node count.
    total = 0
    tri = 0
    for c in range(n_cell):
        n = cnt[c]
        area2 = 0.0
        for k in range(n):
            k1 = (k + 1) % n
            area2 += cells[c, k, 0] * cells[c, k1, 1] - cells[c, k1, 0] * cells[c, k, 1]
        if area2 < 0.0:  # clockwise input: same region, opposite orientation
            sgn[c] = -1.0
        ax = cells[c, 0, 0]
        ay = cells[c, 0, 1]
        for k in range(1, n - 1):
            bx = cells[c, k, 0]
            by = cells[c, k, 1]
            cx = cells[c, k + 1, 0]
            cy = cells[c, k + 1, 1]
            area = sgn[c] * 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
            const[c, 0] += area
            const[c, 1] += area * (ax + bx + cx) / 3.0
            const[c, 2] += area * (ay + by + cy) / 3.0
            if area != 0.0:
                m, r, count = _triangle_rule(ax, ay, bx, by, cx, cy, intr, sigma, hmax, dist, far)
                rule[tri, 0] = m
                rule[tri, 1] = r
                rule[tri, 2] = count
                total += count
            tri += 1
        starts[c + 1] = total
    xs = np.empty(total)
    ys = np.empty(total)
    wt = np.empty(total)
    arg = np.empty((n_int, total))
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    # Pass 2: the nodes, on pass 1's (m, r) choices.
    t = 0
    tri = 0
    for c in range(n_cell):
        n = cnt[c]
        ax = cells[c, 0, 0]
        ay = cells[c, 0, 1]
        for k in range(1, n - 1):
            bx = cells[c, k, 0]
            by = cells[c, k, 1]
            cx = cells[c, k + 1, 0]
            cy = cells[c, k + 1, 1]
            area = sgn[c] * 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
            tri += 1
            if area == 0.0:
                continue
            m = rule[tri - 1, 0]
            r = rule[tri - 1, 1]
            if rule[tri - 1, 2] == 0:
                continue
            t = _emit_nodes(ax, ay, bx, by, cx, cy, m, off[r], off[r + 1], area, lam, w, xs, ys,
                            wt, t)  # fmt: skip
    # The exponents over all nodes at once, intruder by intruder: one long loop each (the same
    # expression per node and intruder as within each sub-triangle, so the same bits).
    for p in range(n_int):
        qx = intr[p, 0]
        qy = intr[p, 1]
        ap = arg[p]
        for u in range(total):
            dx = xs[u] - qx
            dy = ys[u] - qy
            ap[u] = -(dx * dx + dy * dy) * inv2s2
    return const, starts, xs, ys, wt, arg


@njit(cache=True)
def _reduce(const, starts, xs, ys, wt, g, amp, base, pos):
    """Moments M, L (eqs. (4)–(5)), centroids (eq. (6)) and E_i (eq. (9)).

    g (m, P) holds exp(arg): the intruders' Gaussians at the nodes. Per node, its Gaussians
    are summed from 0.0 in intruder order, times the node's weight; per cell these are summed
    in node order. The first part runs intruder by intruder over all nodes (long loops over
    contiguous rows, each node's additions still in intruder order: the same bits).
    """
    n_cell = const.shape[0]
    n_int = g.shape[0]
    total = xs.shape[0]
    fw = np.zeros(total)
    for p in range(n_int):
        gp = g[p]
        for t in range(total):
            fw[t] += gp[t]
    for t in range(total):
        fw[t] *= wt[t]
    mom = np.empty((n_cell, 3))
    for c in range(n_cell):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for t in range(starts[c], starts[c + 1]):
            f = fw[t]
            s0 += f
            s1 += f * xs[t]
            s2 += f * ys[t]
        mom[c, 0] = base * const[c, 0] + amp * s0                            # eq. (4)
        mom[c, 1] = base * const[c, 1] + amp * s1                            # eq. (5)
        mom[c, 2] = base * const[c, 2] + amp * s2
    n_rob = pos.shape[0]
    cen = np.empty((n_rob, 2))
    err = np.zeros(n_rob)
    for i in range(n_rob):
        if mom[i, 0] > 0.0:
            cen[i, 0] = mom[i, 1] / mom[i, 0]                                # eq. (6)
            cen[i, 1] = mom[i, 2] / mom[i, 0]
            dx = cen[i, 0] - pos[i, 0]
            dy = cen[i, 1] - pos[i, 1]
            err[i] = mom[i, 0] * (dx * dx + dy * dy)                         # eq. (9)
        else:
            cen[i, 0] = pos[i, 0]
            cen[i, 1] = pos[i, 1]
    return mom, cen, err


# ------------------------------------------------------------- the sampler's kernels
# ErrorSampler computes what _cells_kernel, _gauss_nodes, np.exp and _reduce compute, in
# buffers it keeps, and leaves out Gaussians that cannot change a sum: those exactly 0.0, and
# subnormal ones next to a much larger one (_BAND_BELOW). Every value it keeps has the same
# operations in the same order, so E has the same bits (tested).

#: np.exp gives +0.0 for every exponent below this: exp(−746) ≈ 1e-324 is under half the least
#: subnormal (tests/groundstation/test_sampler.py checks numpy's exp over the range below).
EXP_ZERO_BELOW = -746.0
# An intruder whose distance d to a fan triangle has d²/(2σ²) above this has exponents below
# EXP_ZERO_BELOW at every node of the triangle: the nodes are in the triangle up to the rounding
# of their coordinates, ~1e-16 of their size, far below the 0.9 % of d this margin leaves once
# the coordinates are under 1e10 σ (_dead_limits).
_DEAD_EXPONENT = 760.0
# Exponents in [EXP_ZERO_BELOW, _BAND_BELOW) give subnormal Gaussians (≤ 3.1e-311) on np.exp's
# slow path (~100 ns each against ~0.7). At a node whose other Gaussians are all 0.0 or at
# least exp(_BIG_EXP) ≈ 2^-952, with one of them that big, they cannot change its sum: added
# before the first big one they sum exactly to under half its last bit, after it to under half
# the partial sum's. There they are left out; at any other node they are kept.
_BAND_BELOW = -715.0
_BIG_EXP = -660.0
# Marks that stand for a Gaussian left out, in place of its exponent: positive exponents, whose
# exp() (> 1, which no Gaussian is) is on numpy's fast path.
_ZERO_MARK = 1.0  # exactly 0.0
_BAND_MARK = 2.0  # subnormal, and left out


@njit(cache=True)
def _dead_limits(dom, intr, sigma, out):
    """out[p]: the distance (m) from intruder p to a triangle beyond which its Gaussian is
    exactly 0.0 at every node there (inf: never skipped; a non-finite or very far intruder, a
    huge Q)."""
    scale = 0.0
    for v in range(dom.shape[0]):
        scale = max(scale, abs(dom[v, 0]), abs(dom[v, 1]))
    limit = math.sqrt(_DEAD_EXPONENT * 2.0 * sigma * sigma)
    for p in range(intr.shape[0]):
        size = scale + abs(intr[p, 0]) + abs(intr[p, 1])
        out[p] = limit if size < 1e10 * sigma and limit < math.inf else math.inf


@njit(cache=True)
def _emit_nodes(ax, ay, bx, by, cx, cy, m, lo, hi, area, lam, w, xs, ys, wt, t):
    """The nodes of the order-(lo..hi) rule on the m² sub-triangles of abc into xs, ys and
    wt from index t, as _gauss_nodes emits them; returns the index after the last."""
    l1 = lam[1, lo:hi]
    l2 = lam[2, lo:hi]
    w = w[lo:hi]
    wscale = area / (m * m)
    e1x = (bx - ax) / m
    e1y = (by - ay) / m
    e2x = (cx - ax) / m
    e2y = (cy - ay) / m
    for i in range(m):
        for j in range(m - i):
            for down in range(2):
                if down == 0:
                    p0x = ax + i * e1x + j * e2x
                    p0y = ay + i * e1y + j * e2y
                    p1x = p0x + e1x
                    p1y = p0y + e1y
                    p2x = p0x + e2x
                    p2y = p0y + e2y
                else:
                    if j >= m - i - 1:
                        continue
                    p0x = ax + (i + 1) * e1x + j * e2x
                    p0y = ay + (i + 1) * e1y + j * e2y
                    p1x = p0x + e2x
                    p1y = p0y + e2y
                    p2x = p0x - e1x + e2x
                    p2y = p0y - e1y + e2y
                d1x = p1x - p0x
                d1y = p1y - p0y
                d2x = p2x - p0x
                d2y = p2y - p0y
                # Views from 0: their indices are non-negative, so no wraparound test per
                # element and the loop vectorises.
                x = xs[t : t + hi - lo]
                y = ys[t : t + hi - lo]
                v = wt[t : t + hi - lo]
                for q in range(hi - lo):
                    x[q] = p0x + l1[q] * d1x + l2[q] * d2x
                    y[q] = p0y + l1[q] * d1y + l2[q] * d2y
                    v[q] = w[q] * wscale
                t += hi - lo
    return t


@njit(cache=True)
def _far_from_cell(cell, n, intr, sigma, lbd, far):
    """far[p] = 1.0 for the intruders farther than _FAR_SIGMA σ from the cell cell[:n] (its
    bounding box), by a margin beyond the rounding of _tri_dist, else 0.0; lbd[p]: a lower bound
    of p's distance to any point of the cell."""
    if n == 0:
        return
    x0 = x1 = cell[0, 0]
    y0 = y1 = cell[0, 1]
    for k in range(1, n):
        x0 = min(x0, cell[k, 0])
        x1 = max(x1, cell[k, 0])
        y0 = min(y0, cell[k, 1])
        y1 = max(y1, cell[k, 1])
    size = max(abs(x0), abs(x1), abs(y0), abs(y1))
    for p in range(intr.shape[0]):
        qx = intr[p, 0]
        qy = intr[p, 1]
        ex = max(x0 - qx, qx - x1, 0.0)
        ey = max(y0 - qy, qy - y1, 0.0)
        d = math.sqrt(ex * ex + ey * ey)
        lbd[p] = d
        margin = 1e-9 * (_FAR_SIGMA * sigma + size + abs(qx) + abs(qy))
        far[p] = 1.0 if d > _FAR_SIGMA * sigma + margin else 0.0  # 0.0 for a non-finite one


@njit(cache=True)
def _keep_band_where_needed(g, count, x, y, intr, dist, dead, inv2s2):
    """Put back the exponent of every subnormal Gaussian marked at a node where leaving it out
    could change the sum (see _BAND_BELOW). g: one triangle's exponents, kept intruder by
    intruder over its ``count`` nodes at x, y."""
    kept = g.shape[0] // count
    for u in range(count):
        band = False
        big = False
        small = False
        for k in range(kept):
            e = g[k * count + u]
            if e == _BAND_MARK:
                band = True
            elif e <= 0.0:  # an exponent (a NaN is neither)
                if e >= _BIG_EXP:
                    big = True
                else:
                    small = True
        if not band or (big and not small):
            continue
        k = 0
        for p in range(intr.shape[0]):
            if dist[p] > dead[p]:
                continue
            if g[k * count + u] == _BAND_MARK:  # the same expression as where it was marked
                dx = x[u] - intr[p, 0]
                dy = y[u] - intr[p, 1]
                g[k * count + u] = -(dx * dx + dy * dy) * inv2s2
            k += 1


# One kernel on purpose (95 lines): splitting the exponents out as a helper kernel made
# ErrorSampler.E 10% slower at 9R3I and 6% at 100R2I (inline="always": 4% and 2%), alternated
# per captured sample, identical outputs.
@njit(cache=True)
def _sample_nodes(pos, dom, tol, intr, sigma, lam, w, off, hmax, const, cell_tri, tri, xyw, g,
                  per_intr):
    """The cells (_cells_kernel), their constant moments, nodes and exponents as _gauss_nodes
    makes them, into the caller's buffers; per fan triangle only the exponents of the intruders
    not beyond :func:`_dead_limits` (the others are exactly 0.0 after np.exp).

    Writes const (N, 3); cell_tri (N + 1,): cell c owns triangles cell_tri[c]:cell_tri[c + 1];
    per triangle, tri[t] = (first node, node count, first exponent, intruders kept); per node
    xyw[:, u] = (x, y, weight); g: each kept intruder's exponents over the triangle's nodes, in
    intruder order. Returns the (triangles, nodes, exponents) needed; when one exceeds its buffer
    nothing past it is written, and the caller grows the buffers and calls again.
    per_intr: scratch (4, m)."""
    cells, cnt = _cells_kernel(pos, dom, tol)
    n_int = intr.shape[0]
    dist = per_intr[0]
    lbd = per_intr[1]
    far = per_intr[2]
    dead = per_intr[3]
    _dead_limits(dom, intr, sigma, dead)
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    xs = xyw[0]
    ys = xyw[1]
    wt = xyw[2]
    fits = True
    n_tri = n_nodes = n_args = 0
    for c in range(cnt.shape[0]):
        n = cnt[c]
        area2 = 0.0
        for k in range(n):
            k1 = (k + 1) % n
            area2 += cells[c, k, 0] * cells[c, k1, 1] - cells[c, k1, 0] * cells[c, k, 1]
        sgn = -1.0 if area2 < 0.0 else 1.0  # clockwise input: same region, opposite orientation
        const[c, 0] = const[c, 1] = const[c, 2] = 0.0
        _far_from_cell(cells[c], n, intr, sigma, lbd, far)
        ax = cells[c, 0, 0]
        ay = cells[c, 0, 1]
        for k in range(1, n - 1):
            bx = cells[c, k, 0]
            by = cells[c, k, 1]
            cx = cells[c, k + 1, 0]
            cy = cells[c, k + 1, 1]
            area = sgn * 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
            const[c, 0] += area
            const[c, 1] += area * (ax + bx + cx) / 3.0
            const[c, 2] += area * (ay + by + cy) / 3.0
            if area == 0.0:
                continue
            m, r, count = _triangle_rule(ax, ay, bx, by, cx, cy, intr, sigma, hmax, dist, far)
            if count == 0:
                continue
            kept = 0
            for p in range(n_int):
                if far[p] != 0.0:  # the triangle's distance only where the cell's is not enough
                    dist[p] = lbd[p]
                    if not lbd[p] > dead[p]:
                        dist[p] = _tri_dist(intr[p, 0], intr[p, 1], ax, ay, bx, by, cx, cy)
                kept += not dist[p] > dead[p]
            fits = fits and (n_tri < tri.shape[0] and n_nodes + count <= xyw.shape[1]
                             and n_args + kept * count <= g.shape[0])  # fmt: skip
            if fits:
                tri[n_tri, 0] = n_nodes
                tri[n_tri, 1] = count
                tri[n_tri, 2] = n_args
                tri[n_tri, 3] = kept
                _emit_nodes(ax, ay, bx, by, cx, cy, m, off[r], off[r + 1], area, lam, w, xs, ys,
                            wt, n_nodes)  # fmt: skip
                x = xs[n_nodes : n_nodes + count]
                y = ys[n_nodes : n_nodes + count]
                a = n_args
                band = 0
                for p in range(n_int):
                    if dist[p] > dead[p]:
                        continue
                    qx = intr[p, 0]
                    qy = intr[p, 1]
                    gp = g[a : a + count]
                    for u in range(count):
                        dx = x[u] - qx
                        dy = y[u] - qy
                        e = -(dx * dx + dy * dy) * inv2s2
                        if e < EXP_ZERO_BELOW:
                            e = _ZERO_MARK
                        elif e < _BAND_BELOW:
                            e = _BAND_MARK
                            band += 1
                        gp[u] = e
                    a += count
                if band:
                    _keep_band_where_needed(g[n_args : a], count, x, y, intr, dist, dead,
                                            inv2s2)  # fmt: skip
            n_tri += 1
            n_nodes += count
            n_args += kept * count
        cell_tri[c + 1] = n_tri
    return n_tri, n_nodes, n_args


@njit(cache=True)
def _block_sum(a, lo, n):
    """numpy's pairwise sum of a block of n <= 128: sequential below 8, else 8 accumulators."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = lo + 8
    end8 = lo + n - n % 8
    while i < end8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < lo + n:
        res += a[i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a, n):
    """``a[:n].sum()`` (contiguous float64) as numpy computes it: 0.0 plus its pairwise sum
    (blocks of at most 128; a longer run split at half, rounded down to a multiple of 8), the
    same bits (tested). Written without recursion: numba's cache cannot load a recursive
    kernel (a segmentation fault)."""
    if n <= 128:
        return 0.0 + _block_sum(a, 0, n)
    lo_s = np.empty(64, dtype=np.int64)  # the recursion's frames: start, length, stage
    n_s = np.empty(64, dtype=np.int64)
    st_s = np.empty(64, dtype=np.int64)
    val = np.empty(64)  # the sums of finished halves
    sp = 0
    vp = 0
    lo_s[0], n_s[0], st_s[0] = 0, n, 0
    while sp >= 0:
        lo, m, stage = lo_s[sp], n_s[sp], st_s[sp]
        if m <= 128:
            val[vp] = _block_sum(a, lo, m)
            vp += 1
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage == 2:  # both halves summed: left + right
            vp -= 1
            val[vp - 1] = val[vp - 1] + val[vp]
            sp -= 1
            continue
        st_s[sp] = stage + 1
        sp += 1
        lo_s[sp], n_s[sp], st_s[sp] = (lo, half, 0) if stage == 0 else (lo + half, m - half, 0)
    return 0.0 + val[0]


@njit(cache=True)
def _sample_reduce(pos, const, cell_tri, tri, xyw, g, fw, amp, base, err):
    """E (eq. (10)) from :func:`_sample_nodes`'s buffers, g holding exp of its exponents: what
    _reduce and ``err.sum()`` give, in the same order of operations (what is left out, the
    intruders not kept and the marks, cannot change a sum: x + 0.0 is x). ``err`` (N,): E_i,
    eq. (9). fw: scratch."""
    xs = xyw[0]
    ys = xyw[1]
    wt = xyw[2]
    for c in range(pos.shape[0]):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for t in range(cell_tri[c], cell_tri[c + 1]):
            t0 = tri[t, 0]
            count = tri[t, 1]
            a = tri[t, 2]
            f_ = fw[:count]
            for u in range(count):
                f_[u] = 0.0
            for _ in range(tri[t, 3]):
                gp = g[a : a + count]
                for u in range(count):
                    v = gp[u]
                    f_[u] += 0.0 if v > 2.0 else v  # a mark (exp > 2): left out, x + 0.0 is x
                a += count
            x = xs[t0 : t0 + count]
            y = ys[t0 : t0 + count]
            v = wt[t0 : t0 + count]
            for u in range(count):
                f = f_[u] * v[u]
                s0 += f
                s1 += f * x[u]
                s2 += f * y[u]
        m0 = base * const[c, 0] + amp * s0                                   # eq. (4)
        m1 = base * const[c, 1] + amp * s1                                   # eq. (5)
        m2 = base * const[c, 2] + amp * s2
        if m0 > 0.0:
            dx = m1 / m0 - pos[c, 0]                                         # eq. (6)
            dy = m2 / m0 - pos[c, 1]
            err[c] = m0 * (dx * dx + dy * dy)                                # eq. (9)
        else:
            err[c] = 0.0
    return _pairwise_sum(err, pos.shape[0])                                  # eq. (10)


def _moments(cells, cnt, intr, amp, sigma, base, pos):
    """(mom (N, 3), C (N, 2), E_i (N,)) for cells[:, :cnt] — the numba/numpy pipeline."""
    lam, w, off, hmax = _rule_table()
    const, starts, xs, ys, wt, arg = _gauss_nodes(cells, cnt, intr, sigma, lam, w, off, hmax)
    # The Gaussians, vectorised: several times faster than numba's scalar exp.
    np.exp(arg, out=arg)  # eq. (47)
    return _reduce(const, starts, xs, ys, wt, arg, amp, base, pos)


# --------------------------------------------------------------------------- public API


def _points(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {arr.shape}")
    return arr


@njit(cache=True)
def _signed_area2(poly):
    s = 0.0
    n = poly.shape[0]
    for k in range(n):
        k1 = (k + 1) % n
        s += poly[k, 0] * poly[k1, 1] - poly[k1, 0] * poly[k, 1]
    return s


def _domain(domain: np.ndarray) -> np.ndarray:
    dom = _points(domain, "domain")
    if dom.shape[0] < 3 or not _signed_area2(dom) > 0.0:
        raise ValueError("domain must be a counter-clockwise polygon with positive area")
    return dom


def voronoi_cells(positions: np.ndarray, domain: np.ndarray) -> list[np.ndarray]:
    """Bounded Voronoi cells V_i ∩ Q (V_i of Sect. 2) of robots ``positions`` in convex CCW ``domain``.

    Returns one (n_i, 2) CCW vertex array per robot, (0, 2) when the cell is empty.
    Coincident robots follow the vertical-line rule of the module docstring.
    """
    pos = _points(positions, "positions")
    buf, cnt = _cells_kernel(pos, _domain(domain), COINCIDENT_TOL)
    return [buf[i, : cnt[i]] for i in range(pos.shape[0])]


def cell_moments(
    cell: np.ndarray,
    intruders: np.ndarray,
    A: float = PAPER_A,
    sigma: float = PAPER_SIGMA,
    base: float = PAPER_BASE,
) -> tuple[float, np.ndarray]:
    """M = ∫φ (eq. (4)) and L = ∫qφ (eq. (5)) over a convex polygon, by area quadrature.

    φ(q) = base + Σ_k A exp(−|q − p_k|² / (2σ²)) is eq. (47). Either orientation is
    accepted. Relative accuracy is better than 1e-6 (typically ~1e-10) for cells several
    metres across at σ = 0.5 m; the bound scales with the cell's size in units of σ.
    """
    if not sigma > 0.0:
        raise ValueError("sigma must be positive")
    poly = _points(cell, "cell")
    intr = _points(intruders, "intruders") if A != 0.0 else np.zeros((0, 2))
    n = poly.shape[0] if poly.shape[0] >= 3 else 0
    mom, _, _ = _moments(poly[None, :, :], np.array([n], dtype=np.int64), intr,
                         float(A), float(sigma), float(base), np.zeros((1, 2)))
    return float(mom[0, 0]), mom[0, 1:].copy()


def coverage_error(
    positions: np.ndarray,
    intruders: np.ndarray,
    domain: np.ndarray,
    A: float = PAPER_A,
    sigma: float = PAPER_SIGMA,
    base: float = PAPER_BASE,
) -> CoverageResult:
    """True coverage error E = Σ_i M_i |C_i − z_i|² (eqs. (9)–(10)) from true positions.

    ``intruders`` may lie anywhere (also outside Q); only their Gaussians' parts inside
    Q count. Cost for 9 robots and 3 intruders is about 0.1 ms of CPU after warm-up.
    """
    if not sigma > 0.0:
        raise ValueError("sigma must be positive")
    pos = _points(positions, "positions")
    intr = _points(intruders, "intruders") if A != 0.0 else np.zeros((0, 2))
    cells, cnt = _cells_kernel(pos, _domain(domain), COINCIDENT_TOL)
    mom, cen, err = _moments(cells, cnt, intr, float(A), float(sigma), float(base), pos)
    return CoverageResult(
        E=float(err.sum()),                                                 # eq. (10)
        E_i=err,
        M=mom[:, 0].copy(),
        C=cen,
        cells=[cells[i, : cnt[i]] for i in range(pos.shape[0])],
    )


class ErrorSampler:
    """``coverage_error(positions, intruders, domain, A, sigma, base).E`` for one domain and
    density, sample after sample, with the same bits (tested): the domain checked once, the
    quadrature in buffers kept from sample to sample, no cells or per-robot arrays handed back,
    and an intruder's Gaussian left out of a triangle where it is exactly 0.0."""

    def __init__(self, domain: np.ndarray, A: float = PAPER_A, sigma: float = PAPER_SIGMA,
                 base: float = PAPER_BASE) -> None:  # fmt: skip
        if not sigma > 0.0:
            raise ValueError("sigma must be positive")
        self._dom = _domain(domain)
        self._A, self._sigma, self._base = float(A), float(sigma), float(base)
        self._rules = _rule_table()
        self._no_intr = np.zeros((0, 2))
        self._per_robot(0)
        self._per_intr = np.empty((4, 0))
        self._grow(64, 4096, 8192)

    def _per_robot(self, n: int) -> None:
        self._n = n
        self._const = np.empty((n, 3))
        self._cell_tri = np.zeros(n + 1, dtype=np.int64)
        self._err = np.empty(n)

    def _grow(self, n_tri: int, n_nodes: int, n_args: int) -> None:
        self._tri = np.empty((n_tri, 4), dtype=np.int64)
        self._xyw = np.empty((3, n_nodes))
        self._fw = np.empty(n_nodes)
        self._g = np.empty(n_args)

    def E(self, positions: np.ndarray, intruders: np.ndarray) -> float:
        """E (eq. (10)) of robots at ``positions`` with ``intruders`` (shape (n, 2) each)."""
        pos = _points(positions, "positions")
        intr = _points(intruders, "intruders") if self._A != 0.0 else self._no_intr
        if pos.shape[0] != self._n:
            self._per_robot(pos.shape[0])
        if intr.shape[0] != self._per_intr.shape[1]:
            self._per_intr = np.empty((4, intr.shape[0]))
        lam, w, off, hmax = self._rules
        while True:
            tri, xyw, g = self._tri, self._xyw, self._g
            n_tri, n_nodes, n_args = _sample_nodes(pos, self._dom, COINCIDENT_TOL, intr,
                                                   self._sigma, lam, w, off, hmax, self._const,
                                                   self._cell_tri, tri, xyw, g,
                                                   self._per_intr)  # fmt: skip
            if n_tri <= len(tri) and n_nodes <= xyw.shape[1] and n_args <= len(g):
                break
            self._grow(max(n_tri, len(tri)) * 3 // 2, max(n_nodes, xyw.shape[1]) * 3 // 2,
                       max(n_args, len(g)) * 3 // 2)  # fmt: skip
        gk = g[:n_args]
        np.exp(gk, out=gk)  # eq. (47)
        return _sample_reduce(pos, self._const, self._cell_tri, tri, xyw, g, self._fw, self._A,
                              self._base, self._err)  # fmt: skip
