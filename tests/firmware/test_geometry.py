"""Onboard cells and moments against the independent reference (shapely + erf slabs)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon

from firmware.geometry import cell_capacity, cell_moments, voronoi_cell
from tests.reference import ref_cell, ref_moments

F32 = np.float32
SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
HEXAGON = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 7)[:-1]]) * 3.0
A, SIGMA, BASE = 0.64, 0.5, 1.0


def fw_cell(i: int, pos: np.ndarray, domain: np.ndarray):
    """The firmware's cell of robot i (sysid i + 1) and its edge labels."""
    others = [j for j in range(len(pos)) if j != i]
    nbr = np.ascontiguousarray(pos[others], dtype=F32)
    ids = np.array([j + 1 for j in others], dtype=np.int32)
    cap = cell_capacity(len(domain), len(others))
    cell = np.zeros((cap, 2), F32)
    lab = np.zeros(cap, np.int32)
    n = voronoi_cell(F32(pos[i, 0]), F32(pos[i, 1]), i + 1, nbr.reshape(-1, 2), ids,
                     np.ones(len(others), np.bool_), len(others), domain.astype(F32), len(domain),
                     cell, lab, np.zeros_like(cell), np.zeros_like(lab))  # fmt: skip
    return cell[:n].astype(float), lab[:n], others


def fw_moments(cell: np.ndarray, intr: np.ndarray):
    out = np.zeros(3, F32)
    ok = cell_moments(cell.astype(F32), len(cell), intr.astype(F32).reshape(-1, 2), len(intr),
                      F32(A), F32(SIGMA), F32(BASE), out)  # fmt: skip
    return ok, float(out[0]), out[1:3].astype(float)


def check_robot(i, pos, domain, intr, tol=1e-4):
    cell, lab, others = fw_cell(i, pos, domain)
    ref = ref_cell(i, pos, domain)
    if ref.is_empty or ref.area < 1e-9:
        assert len(cell) < 3 or Polygon(cell).area < 1e-6
        return
    poly = Polygon(cell)
    assert poly.is_valid
    # vertices are float32: allow a few ulps of the largest coordinate along the perimeter
    ulp = float(np.spacing(F32(np.abs(domain).max() + 1.0)))
    assert poly.symmetric_difference(ref).area <= max(1e-6 * ref.area, 4.0 * ref.length * ulp)
    ok, M, L = fw_moments(cell, intr)
    Mr, Lr = ref_moments(np.asarray(ref.exterior.coords)[:-1], intr, A, SIGMA, BASE)
    assert ok
    assert abs(M - Mr) <= tol * Mr
    assert np.linalg.norm(L - Lr) <= tol * max(np.linalg.norm(Lr), Mr * 1.0)
    # every edge knows where it comes from: a bisector with neighbour j, or an edge of Q
    for k in range(len(cell)):
        a, b = cell[k], cell[(k + 1) % len(cell)]
        mid = 0.5 * (a + b)
        if lab[k] >= 0:
            zj = pos[others[lab[k]]]
            if np.linalg.norm(zj - pos[i]) > 1e-6:
                assert abs(np.linalg.norm(mid - pos[i]) - np.linalg.norm(mid - zj)) < 1e-4
        else:
            e = -1 - lab[k]
            p, q = domain[e], domain[(e + 1) % len(domain)]
            d = q - p
            assert abs(d[0] * (mid - p)[1] - d[1] * (mid - p)[0]) / np.linalg.norm(d) < 1e-4


@pytest.mark.parametrize("seed", range(12))
def test_random_configurations(seed):
    rng = np.random.default_rng(seed)
    domain = SQUARE if seed % 2 == 0 else HEXAGON
    pos = rng.uniform(-2.4, 2.4, (int(rng.integers(2, 12)), 2))
    intr = rng.uniform(-3.0, 3.0, (int(rng.integers(0, 4)), 2))  # some outside Q
    for i in range(len(pos)):
        check_robot(i, pos, domain, intr)


def test_cells_in_corners_on_the_boundary_and_at_a_vertex():
    pos = np.array([[-2.4, -2.4], [2.5, 0.3], [2.5, 2.5], [0.0, -2.5], [0.2, 0.1], [-2.5, 1.0]])
    intr = np.array([[2.3, 2.3], [-2.5, -2.5]])
    for i in range(len(pos)):
        check_robot(i, pos, SQUARE, intr)


def test_coincident_robots_split_by_sysid_and_still_partition_q():
    pos = np.array([[0.3, 0.2], [0.3, 0.2], [-1.0, 1.0], [1.5, -1.5]])
    intr = np.array([[0.3, 0.0]])
    areas = []
    for i in range(len(pos)):
        check_robot(i, pos, SQUARE, intr)
        cell, _, _ = fw_cell(i, pos, SQUARE)
        areas.append(Polygon(cell).area)
    assert sum(areas) == pytest.approx(25.0, rel=1e-5)
    a0, a1 = fw_cell(0, pos, SQUARE)[0], fw_cell(1, pos, SQUARE)[0]
    assert a0[:, 0].max() <= 0.3 + 1e-6 and a1[:, 0].min() >= 0.3 - 1e-6  # lower sysid keeps x <= z_x


def test_one_robot_covers_q_and_the_moments_are_exact_for_a_flat_density():
    cell, lab, _ = fw_cell(0, np.array([[0.5, -0.5]]), SQUARE)
    assert Polygon(cell).equals(Polygon(SQUARE)) and list(lab) == [-1, -2, -3, -4]
    ok, M, L = fw_moments(cell, np.zeros((0, 2)))
    assert ok and M == pytest.approx(25.0, rel=1e-6) and np.allclose(L, 0.0, atol=1e-5)


def test_far_from_the_origin_float32_keeps_its_precision():
    off = np.array([120.0, -80.0])
    rng = np.random.default_rng(3)
    pos = rng.uniform(-2.4, 2.4, (6, 2)) + off
    intr = rng.uniform(-2.0, 2.0, (2, 2)) + off
    for i in range(len(pos)):
        check_robot(i, pos, SQUARE + off, intr, tol=2e-4)


def test_a_robot_outside_q_gets_the_part_of_its_cell_inside_q():
    pos = np.array([[3.0, 0.0], [0.0, 0.0]])
    check_robot(0, pos, SQUARE, np.array([[2.0, 0.0]]))
    assert len(fw_cell(0, pos, SQUARE)[0]) >= 3


def test_degenerate_polygons_are_reported_invalid():
    ok, M, _ = fw_moments(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros((0, 2)))
    assert not ok and M == 0.0
    ok, M, _ = fw_moments(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.zeros((0, 2)))
    assert not ok
