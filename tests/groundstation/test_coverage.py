"""groundstation.coverage against the independent reference of tests/reference.py."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.spatial import Voronoi
from shapely.geometry import Polygon

from groundstation.coverage import cell_moments, coverage_error, voronoi_cells
from tests.reference import ref_cell, ref_coverage_error, ref_moments

SQUARE = np.array([(-2.5, -2.5), (2.5, -2.5), (2.5, 2.5), (-2.5, 2.5)])
HEXAGON = np.array([(np.cos(a) * 3.0, np.sin(a) * 2.0)
                    for a in np.linspace(0.0, 2 * np.pi, 7)[:-1]])
TRIANGLE = np.array([(-3.0, -2.0), (3.0, -2.5), (0.5, 3.0)])
DOMAINS = {"square": SQUARE, "hexagon": HEXAGON, "triangle": TRIANGLE}

ROBOTS_9R3I = np.array([(-2.2, 0.8), (-2.0, -0.4), (-2.0, -1.2), (-0.9, 0.1), (0.0, 1.0),
                        (1.1, 0.9), (1.1, 0.1), (1.0, -0.5), (1.0, -1.0)])
INTRUDERS_9R3I = np.array([(1.1, 0.0), (-1.0, 0.0), (0.0, 1.0)])

MOMENT_RTOL = 1e-6


def _uniform_in(domain: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    poly = Polygon(domain)
    lo, hi = domain.min(axis=0), domain.max(axis=0)
    out = []
    while len(out) < n:
        p = rng.uniform(lo, hi)
        if poly.contains(shapely.Point(p)):
            out.append(p)
    return np.array(out)


def _assert_cells_match(
    positions: np.ndarray, domain: np.ndarray, area_tol: float = 0.0
) -> list[np.ndarray]:
    """Every cell equals the shapely reference cell, and the cells partition Q (up to
    round-off plus ``area_tol``)."""
    cells = voronoi_cells(positions, domain)
    assert len(cells) == len(positions)
    q_area = Polygon(domain).area
    total = 0.0
    for i, cell in enumerate(cells):
        ref = ref_cell(i, positions, domain)
        if len(cell) == 0:
            assert ref.is_empty or ref.area < 1e-12
            continue
        mine = Polygon(cell)
        assert mine.is_valid
        assert mine.exterior.is_ccw
        # Symmetric difference is an area: zero up to round-off when the cells agree.
        assert mine.symmetric_difference(ref).area <= 1e-10 * q_area
        total += mine.area
    assert total == pytest.approx(q_area, rel=1e-12, abs=area_tol)
    return cells


def _assert_moments_match(cell: np.ndarray, intruders: np.ndarray) -> None:
    M, L = cell_moments(cell, intruders)
    Mr, Lr = ref_moments(cell, intruders)
    size = float(np.ptp(cell, axis=0).max())
    assert abs(M - Mr) <= MOMENT_RTOL * Mr
    # L can be near zero (cell around the origin): measure it on the scale M·(|c| + size).
    scale = Mr * (float(np.abs(Lr / Mr).max()) + size)
    assert np.abs(L - Lr).max() <= MOMENT_RTOL * scale


# ----------------------------------------------------------------------------- cells


@pytest.mark.parametrize("name", sorted(DOMAINS))
@pytest.mark.parametrize("seed", range(6))
def test_random_cells_match_reference(name: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    domain = DOMAINS[name]
    n = int(rng.integers(2, 16))
    _assert_cells_match(_uniform_in(domain, n, rng), domain)


def test_cells_match_mirrored_qhull_diagram() -> None:
    """A third method: Qhull's Voronoi of the robots plus their mirror images across every
    edge of Q gives V_i ∩ Q exactly for interior robots of a convex Q."""
    rng = np.random.default_rng(42)
    pos = _uniform_in(SQUARE, 12, rng)
    gens = [pos]
    for k in range(len(SQUARE)):
        a, b = SQUARE[k], SQUARE[(k + 1) % len(SQUARE)]
        t = (b - a) / np.hypot(*(b - a))
        n = np.array([t[1], -t[0]])
        gens.append(pos - 2.0 * ((pos - a) @ n)[:, None] * n)
    vor = Voronoi(np.vstack(gens))
    for i, cell in enumerate(voronoi_cells(pos, SQUARE)):
        region = vor.regions[vor.point_region[i]]
        assert -1 not in region
        qhull = shapely.convex_hull(shapely.MultiPoint(vor.vertices[region]))
        assert Polygon(cell).symmetric_difference(qhull).area < 1e-9


def test_cells_touching_corners() -> None:
    # One robot near each corner: each corner cell contains its corner.
    pos = np.array([(-2.3, -2.2), (2.2, -2.4), (2.4, 2.1), (-2.1, 2.3), (0.1, 0.0)])
    cells = _assert_cells_match(pos, SQUARE)
    for i, corner in enumerate(SQUARE):
        assert np.min(np.hypot(*(cells[i] - corner).T)) < 1e-12


def test_robots_on_boundary_and_at_corner() -> None:
    pos = np.array([(-2.5, -2.5), (2.5, 0.3), (0.0, 2.5), (-2.5, 1.0), (0.4, -0.7)])
    _assert_cells_match(pos, SQUARE)
    res = coverage_error(pos, INTRUDERS_9R3I, SQUARE)
    assert res.E == pytest.approx(ref_coverage_error(pos, INTRUDERS_9R3I, SQUARE), rel=1e-7)


def test_single_robot_owns_q() -> None:
    cells = _assert_cells_match(np.array([(0.7, -1.3)]), SQUARE)
    assert Polygon(cells[0]).equals(Polygon(SQUARE))


def test_two_robots_and_collinear_rows() -> None:
    two = np.array([(-1.0, 0.0), (1.0, 0.0)])
    cells = _assert_cells_match(two, SQUARE)
    assert Polygon(cells[0]).area == pytest.approx(12.5, rel=1e-14)
    row = np.array([(x, 0.3 * x) for x in (-2.0, -1.0, 0.0, 1.0, 2.0)])
    _assert_cells_match(row, SQUARE)
    _assert_cells_match(row, HEXAGON)


@pytest.mark.parametrize("gap", [0.0, 4e-7])
def test_coincident_pair_splits_on_vertical_line(gap: float) -> None:
    pos = np.array([(0.3, 0.2), (-1.5, 1.0), (0.3 + gap, 0.2), (1.8, -1.9)])
    # Each robot splits at its own x, so a near-coincident pair leaves a strip of width
    # `gap` (≤ 1e-6 m) between their cells: exact partition only when gap = 0.
    cells = _assert_cells_match(pos, SQUARE, area_tol=gap * 5.0 * 1.001)
    low, high = Polygon(cells[0]), Polygon(cells[2])
    assert low.area > 0.1 and high.area > 0.1
    assert cells[0][:, 0].max() <= 0.3 + 1e-12           # lower index: x ≤ z_0.x
    assert cells[2][:, 0].min() >= 0.3 + gap - 1e-12     # higher index: x ≥ z_2.x
    assert low.intersection(high).area < 1e-6


def test_three_coincident_robots_still_partition() -> None:
    pos = np.array([(0.5, 0.5), (0.5, 0.5), (-1.0, -1.0), (0.5, 0.5)])
    cells = _assert_cells_match(pos, SQUARE)
    assert len(cells[1]) == 0                            # the middle one is squeezed out
    res = coverage_error(pos, INTRUDERS_9R3I, SQUARE)
    assert res.M[1] == 0.0 and res.E_i[1] == 0.0
    np.testing.assert_array_equal(res.C[1], pos[1])


def test_robot_outside_q_has_empty_cell() -> None:
    pos = np.array([(0.0, 0.0), (-0.5, 0.5), (9.0, 0.0)])
    cells = _assert_cells_match(pos, SQUARE)
    assert len(cells[2]) == 0


def test_cells_permute_with_robots() -> None:
    rng = np.random.default_rng(7)
    pos = _uniform_in(SQUARE, 9, rng)
    perm = rng.permutation(9)
    a = voronoi_cells(pos, SQUARE)
    b = voronoi_cells(pos[perm], SQUARE)
    for k, i in enumerate(perm):
        assert Polygon(a[i]).symmetric_difference(Polygon(b[k])).area < 1e-12


def test_domain_must_be_ccw() -> None:
    with pytest.raises(ValueError):
        voronoi_cells(np.zeros((1, 2)), SQUARE[::-1])


# ----------------------------------------------------------------------------- moments


@pytest.mark.parametrize("seed", range(8))
def test_random_cell_moments_match_reference(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    name = sorted(DOMAINS)[seed % 3]
    domain = DOMAINS[name]
    pos = _uniform_in(domain, int(rng.integers(1, 10)), rng)
    intr = rng.uniform(-3.5, 3.5, size=(int(rng.integers(0, 5)), 2))
    for cell in voronoi_cells(pos, domain):
        if len(cell):
            _assert_moments_match(cell, intr)


@pytest.mark.parametrize("intruder", [(3.0, 3.0), (-3.0, 0.1), (0.0, 0.0), (2.95, -2.9),
                                      (1.3, -2.2), (4.0, 4.5), (-3.4, 2.0)])
def test_six_metre_cell_moments(intruder: tuple[float, float]) -> None:
    """The largest cells: a 6 m square, an intruder at the corner, edge, inside, outside."""
    big = np.array([(-3.0, -3.0), (3.0, -3.0), (3.0, 3.0), (-3.0, 3.0)])
    _assert_moments_match(big, np.array([intruder]))
    _assert_moments_match(big[::-1].copy(), np.array([intruder, (0.5, 0.5)]))


def test_sliver_and_tiny_cells() -> None:
    sliver = np.array([(-3.0, 0.0), (3.0, 0.0), (3.0, 1e-3)])
    tiny = np.array([(0.1, 0.1), (0.1 + 1e-4, 0.1), (0.1, 0.1 + 1e-4)])
    for cell in (sliver, tiny):
        _assert_moments_match(cell, INTRUDERS_9R3I)


def test_moments_without_intruders_are_area_and_first_moment() -> None:
    M, L = cell_moments(TRIANGLE, np.zeros((0, 2)), base=2.0)
    poly = Polygon(TRIANGLE)
    assert M == pytest.approx(2.0 * poly.area, rel=1e-14)
    np.testing.assert_allclose(L, 2.0 * poly.area * np.array(poly.centroid.coords[0]),
                               rtol=1e-13)


# ----------------------------------------------------------------------------- E


def test_coverage_error_fields_are_consistent() -> None:
    res = coverage_error(ROBOTS_9R3I, INTRUDERS_9R3I, SQUARE)
    assert res.E == pytest.approx(float(res.E_i.sum()), rel=1e-15)
    np.testing.assert_allclose(res.E_i, res.M * np.sum((res.C - ROBOTS_9R3I) ** 2, axis=1),
                               rtol=1e-14)
    for i, cell in enumerate(res.cells):
        M, L = ref_moments(cell, INTRUDERS_9R3I)
        assert res.M[i] == pytest.approx(M, rel=MOMENT_RTOL)
        np.testing.assert_allclose(res.C[i], L / M, atol=1e-8)


def test_9r3i_initial_error_matches_reference() -> None:
    """Table 2 robots, intruders I1 = (1.1, 0), I2 = (−1, 0), I3 = (0, 1), Q = [−2.5, 2.5]²."""
    E = coverage_error(ROBOTS_9R3I, INTRUDERS_9R3I, SQUARE).E
    assert E == pytest.approx(ref_coverage_error(ROBOTS_9R3I, INTRUDERS_9R3I, SQUARE),
                              rel=1e-9)
    assert 8.0 < E < 8.2


@pytest.mark.parametrize("seed", range(5))
def test_random_coverage_error_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    domain = DOMAINS[sorted(DOMAINS)[seed % 3]]
    pos = _uniform_in(domain, int(rng.integers(1, 13)), rng)
    intr = rng.uniform(-4.0, 4.0, size=(int(rng.integers(0, 4)), 2))  # some outside Q
    E = coverage_error(pos, intr, domain).E
    assert E == pytest.approx(ref_coverage_error(pos, intr, domain), rel=1e-7, abs=1e-12)


def test_intruders_outside_q_still_count_through_their_tails() -> None:
    pos = np.array([(-1.0, 0.0), (1.0, 0.0)])
    near = np.array([(2.7, 0.0)])   # 0.2 m outside Q: its tail inside matters
    far = np.array([(60.0, 0.0)])   # contributes nothing
    e_none = coverage_error(pos, np.zeros((0, 2)), SQUARE).E
    e_far = coverage_error(pos, far, SQUARE).E
    e_near = coverage_error(pos, near, SQUARE).E
    assert e_far == pytest.approx(e_none, rel=1e-14)
    assert e_near > e_none * 1.05
    assert e_near == pytest.approx(ref_coverage_error(pos, near, SQUARE), rel=1e-8)


def test_stored_gauss_roots_are_scipys_bit_for_bit() -> None:
    # Given the quadrature roots the ground station stores (so it need not import scipy.special)
    from scipy.special import roots_jacobi, roots_legendre

    from groundstation.gauss_roots import roots

    for n in range(3, 15):
        # When they are read for order n
        xj, wj, xl, wl = (np.array(v) for v in roots(n))
        # Then they are exactly what scipy computes, sign of zero included
        for got, want in zip((xj, wj, xl, wl), (*roots_jacobi(n, 1.0, 0.0), *roots_legendre(n)), strict=True):
            assert got.tobytes() == np.asarray(want, dtype=float).tobytes()


def _swarm(layout: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(positions, domain) of a swarm laid out as named."""
    big = np.array([(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)])
    if layout == "uniform":
        return rng.uniform(-19.0, 19.0, (200, 2)), big
    if layout == "clusters":  # tight clumps far apart: tiny cells next to huge ones
        c = rng.uniform(-15.0, 15.0, (6, 2))
        return (c[rng.integers(0, 6, 150)] + rng.normal(0.0, 0.05, (150, 2))), big
    if layout == "coincident_and_outside":
        p = rng.uniform(-2.4, 2.4, (60, 2))
        p[5:9] = p[4]  # coincident: the vertical-line rule
        p[20] = p[21] + 5e-7
        p[30] = (7.0, 0.5)  # outside Q
        return p, SQUARE
    if layout == "far_apart":  # a few robots over a huge Q: cells span kilometres
        huge = np.array([(-5e3, -5e3), (5e3, -5e3), (5e3, 5e3), (-5e3, 5e3)])
        return rng.uniform(-4e3, 4e3, (40, 2)), huge
    p = rng.uniform(-2.4, 2.4, (40, 2))  # non_finite
    p[3] = (np.nan, 0.0)
    p[7] = (np.inf, 1.0)
    return p, HEXAGON


@pytest.mark.parametrize("layout", ["uniform", "clusters", "coincident_and_outside", "far_apart",
                                    "non_finite"])
def test_skipping_far_bisectors_leaves_every_cell_bit_for_bit(layout: str) -> None:
    # Given a swarm (uniform, clustered, coincident, outside Q, kilometres apart, non-finite)
    from groundstation.coverage import COINCIDENT_TOL, _cells_kernel, _domain

    pos, dom = _swarm(layout, np.random.default_rng(len(layout)))
    dom = _domain(dom)
    # When the cells are clipped by every bisector, and with the far ones skipped
    full, n_full = _cells_kernel(pos, dom, COINCIDENT_TOL, False)
    fast, n_fast = _cells_kernel(pos, dom, COINCIDENT_TOL, True)
    # Then every cell has the same vertices, in the same order, to the last bit
    assert n_fast.tolist() == n_full.tolist()
    for i in range(len(pos)):
        assert fast[i, : n_fast[i]].tobytes() == full[i, : n_full[i]].tobytes()
    if layout != "non_finite":  # (a NaN robot's bisector empties every cell, either way)
        assert (n_full >= 3).sum() >= len(pos) // 2
