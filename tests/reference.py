"""Test-only reference geometry and integrals for coverage control.

Independent of every module under test (ground station and firmware alike), and slow on
purpose: clarity and accuracy first. Reuse these to test any implementation of the paper's
cells and moments:

* ``ref_cell`` — bounded Voronoi cell V_i ∩ Q (paper eq. 3) as a shapely 2 polygon,
  built by intersecting Q with one large polygon per bisector half-plane (GEOS overlay).
* ``ref_moments`` — M = ∫φ and L = ∫qφ (eqs. 4–5) of the density of eq. (47) over a
  polygon, semi-analytically: the polygon is cut into vertical slabs at its vertices'
  x-coordinates, the y-integral of each Gaussian is done exactly with erf, and the
  remaining smooth x-integral by composite Gauss–Legendre on panels of width σ/4.
  Accurate to ~1e-13 relative; it shares no code or method with triangle quadrature or
  boundary (Green's theorem) integrals.
* ``ref_coverage_error`` — E = Σ M_i |C_i − z_i|² (eqs. 9–10) from the two above.

Coincident robots (|z_i − z_j| ≤ 1e-6 m) follow the project's rule: the bisector is
replaced by the vertical line x = z_i.x, the lower index keeping x ≤ z_i.x.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.special import erf
from shapely.geometry import Polygon

COINCIDENT_TOL = 1e-6
PAPER_A = 0.64
PAPER_SIGMA = 0.5
PAPER_BASE = 1.0

_GL_X, _GL_W = np.polynomial.legendre.leggauss(20)


def _halfplane(point: np.ndarray, normal: np.ndarray, radius: float) -> Polygon:
    """Square of side 2·radius standing for {q : (q − point)·normal ≤ 0}."""
    n = normal / np.hypot(*normal)
    t = np.array([-n[1], n[0]])
    p = np.asarray(point, dtype=float)
    return Polygon([p + radius * t, p - radius * t,
                    p - radius * t - 2 * radius * n, p + radius * t - 2 * radius * n])


def ref_cell(i: int, positions: np.ndarray, domain: np.ndarray) -> Polygon:
    """V_i ∩ Q for robot i (eq. 3); an empty polygon when the cell is empty."""
    pos = np.asarray(positions, dtype=float)
    dom = np.asarray(domain, dtype=float)
    span = np.ptp(np.vstack([pos, dom]), axis=0).max() + 1.0
    radius = 100.0 * span
    cell = Polygon(dom)
    zi = pos[i]
    for j in range(len(pos)):
        if j == i:
            continue
        d = pos[j] - zi
        if np.hypot(*d) <= COINCIDENT_TOL:
            normal = np.array([1.0, 0.0]) if i < j else np.array([-1.0, 0.0])
            hp = _halfplane(zi, normal, radius)
        else:
            hp = _halfplane(0.5 * (zi + pos[j]), d, radius)
        cell = shapely.intersection(cell, hp)
        if cell.is_empty:
            return Polygon()
    if cell.geom_type != "Polygon":  # a degenerate (zero-area) remnant
        return Polygon()
    return cell


def _edges(polygon) -> np.ndarray:
    """All boundary edges (x0, y0, x1, y1) of a polygon, holes included."""
    if isinstance(polygon, Polygon):
        rings = [np.asarray(polygon.exterior.coords)]
        rings += [np.asarray(r.coords) for r in polygon.interiors]
    else:
        ring = np.asarray(polygon, dtype=float)
        rings = [np.vstack([ring, ring[:1]])] if len(ring) else []
    segs = [np.hstack([r[:-1], r[1:]]) for r in rings if len(r) >= 4]
    return np.vstack(segs) if segs else np.zeros((0, 4))


def ref_moments(
    polygon_coords,
    intruders: np.ndarray,
    A: float = PAPER_A,
    sigma: float = PAPER_SIGMA,
    base: float = PAPER_BASE,
) -> tuple[float, np.ndarray]:
    """(M, L) of φ(q) = base + Σ_k A exp(−|q − p_k|²/(2σ²)) (eq. 47) over a polygon.

    ``polygon_coords`` is an (n, 2) vertex array (either orientation, simple, need not be
    convex) or a shapely Polygon (holes are honoured). Works by vertical slabs: inside a
    slab every boundary edge crossing it is a straight line, so the region is a stack of
    trapezoids found by sorting the crossing edges (even–odd rule).
    """
    edges = _edges(polygon_coords)
    intr = np.asarray(intruders, dtype=float).reshape(-1, 2)
    M = 0.0
    L = np.zeros(2)
    if len(edges) == 0:
        return M, L
    s2 = math.sqrt(2.0) * sigma
    xb = np.unique(np.concatenate([edges[:, 0], edges[:, 2]]))
    vertical = edges[:, 0] == edges[:, 2]
    lo_x = np.minimum(edges[:, 0], edges[:, 2])
    hi_x = np.maximum(edges[:, 0], edges[:, 2])
    for xa, xz in zip(xb[:-1], xb[1:]):
        mid = 0.5 * (xa + xz)
        spans = edges[(~vertical) & (lo_x <= mid) & (hi_x >= mid)]
        if len(spans) < 2:
            continue
        slope = (spans[:, 3] - spans[:, 1]) / (spans[:, 2] - spans[:, 0])
        order = np.argsort(spans[:, 1] + slope * (mid - spans[:, 0]))
        spans, slope = spans[order], slope[order]
        n_panel = max(1, math.ceil((xz - xa) / (0.25 * sigma)))
        edges_p = np.linspace(xa, xz, n_panel + 1)
        half = 0.5 * np.diff(edges_p)
        xq = (0.5 * (edges_p[:-1] + edges_p[1:])[:, None] + half[:, None] * _GL_X).ravel()
        wq = (half[:, None] * _GL_W).ravel()
        ys = spans[:, 1][:, None] + slope[:, None] * (xq[None, :] - spans[:, 0][:, None])
        for k in range(0, len(spans) - 1, 2):
            ylo, yhi = ys[k], ys[k + 1]
            m_col = base * (yhi - ylo)                  # ∫ φ dy at each x node
            ly_col = 0.5 * base * (yhi**2 - ylo**2)     # ∫ y φ dy
            for px, py in intr:
                gx = A * np.exp(-((xq - px) ** 2) / (2 * sigma**2))
                iy = sigma * math.sqrt(math.pi / 2) * (erf((yhi - py) / s2) - erf((ylo - py) / s2))
                jy = py * iy - sigma**2 * (np.exp(-((yhi - py) ** 2) / (2 * sigma**2))
                                           - np.exp(-((ylo - py) ** 2) / (2 * sigma**2)))
                m_col = m_col + gx * iy
                ly_col = ly_col + gx * jy
            M += float(np.dot(wq, m_col))
            L[0] += float(np.dot(wq, xq * m_col))
            L[1] += float(np.dot(wq, ly_col))
    return M, L


def ref_cells(positions: np.ndarray, domain: np.ndarray) -> list[Polygon]:
    """ref_cell for every robot."""
    return [ref_cell(i, positions, domain) for i in range(len(positions))]


def ref_coverage_error(
    positions: np.ndarray,
    intruders: np.ndarray,
    domain: np.ndarray,
    A: float = PAPER_A,
    sigma: float = PAPER_SIGMA,
    base: float = PAPER_BASE,
) -> float:
    """E = Σ_i M_i |C_i − z_i|² (eqs. 9–10); an empty cell contributes 0."""
    pos = np.asarray(positions, dtype=float)
    total = 0.0
    for i, cell in enumerate(ref_cells(pos, domain)):
        if cell.is_empty or cell.area == 0.0:
            continue
        M, L = ref_moments(cell, intruders, A, sigma, base)
        total += M * float(np.sum((L / M - pos[i]) ** 2))
    return total
