"""Intruder trajectories and the density: what the world tells the robots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.sim.trajectories import Circle, Density, ScenarioError, Static, Waypoints, check_convex_polygon, density_at


def _fd_velocity(tr, t, h=1e-6):
    (x0, y0), (x1, y1) = tr.position(t - h), tr.position(t + h)
    return (x1 - x0) / (2 * h), (y1 - y0) / (2 * h)


@pytest.mark.parametrize("tr", [Circle(0.5, -0.2, 0.6, 8.0, 0.3), Circle(0.0, 1.5, 0.5, 12.0, -1.0, True),
                                Waypoints(np.array([[-1.0, 0.0], [-1.0, -1.5], [0.5, -1.5]]), 0.3),
                                Static(0.2, 0.1)])  # fmt: skip
def test_velocity_is_the_derivative_of_position(tr):
    for t in np.linspace(0.1, 30.0, 57):
        if isinstance(tr, Waypoints) and min(abs((tr.speed * t) % tr.loop_m - c) for c in tr._cum) < 1e-3:
            continue  # corners: the velocity jumps there
        assert tr.velocity(t) == pytest.approx(_fd_velocity(tr, t), abs=1e-5)


def test_circle_passes_through_its_start_with_the_given_period():
    tr = Circle(1.6, 0.0, 0.5, 8.0, math.pi)  # starts at (1.1, 0)
    assert tr.position(0.0) == pytest.approx((1.1, 0.0))
    assert tr.position(8.0) == pytest.approx((1.1, 0.0))
    assert tr.position(4.0) == pytest.approx((2.1, 0.0))
    assert math.hypot(*tr.velocity(1.0)) == pytest.approx(2 * math.pi * 0.5 / 8.0)


def test_waypoints_loop_at_constant_speed():
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])
    tr = Waypoints(pts, 0.5)
    loop = 2.0 + 1.0 + math.hypot(2.0, 1.0)
    assert tr.loop_m == pytest.approx(loop)
    assert tr.position(0.0) == (0.0, 0.0)
    assert tr.position(2.0 / 0.5) == pytest.approx((2.0, 0.0))
    assert tr.position(loop / 0.5) == pytest.approx((0.0, 0.0), abs=1e-12)
    for t in (0.3, 5.0, 9.0, 13.7):
        assert math.hypot(*tr.velocity(t)) == pytest.approx(0.5)


def test_density_is_eq_47():
    d = Density()
    q = np.array([[0.0, 0.0], [0.5, 0.0], [10.0, 10.0]])
    phi = density_at(q, np.array([[0.0, 0.0]]), d)
    assert phi == pytest.approx([1.64, 1.0 + 0.64 * math.exp(-0.5), 1.0])


def test_domains_are_made_counter_clockwise_and_must_be_convex():
    cw = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=float)
    ccw = check_convex_polygon(cw, "q")
    d = np.roll(ccw, -1, axis=0) - ccw
    assert np.all(d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0] > 0)
    with pytest.raises(ScenarioError, match="convex"):
        check_convex_polygon(np.array([[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]], dtype=float), "q")
    with pytest.raises(ScenarioError, match="at least 3"):
        check_convex_polygon(np.array([[0, 0], [1, 1]], dtype=float), "q")


def _walk(tr: Waypoints, t: float) -> tuple[float, float]:
    """The waypoint walk written plainly: the segment where the distance travelled falls."""
    s = (tr.speed * t) % tr.loop_m
    k = min(max(sum(1 for c in tr._cum if c <= s) - 1, 0), len(tr.points) - 1)
    seg = np.roll(tr.points, -1, axis=0) - tr.points
    length = np.hypot(seg[:, 0], seg[:, 1])
    d = seg[k] / (length[k] if length[k] > 0 else 1.0)
    rest = s - tr._cum[k]
    return tr.points[k][0] + rest * d[0], tr.points[k][1] + rest * d[1]


@pytest.mark.parametrize("pts", [[[-1.0, 0.0], [-1.0, -1.5], [0.5, -1.5], [0.5, 0.0]],
                                 [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 2.0]]])  # fmt: skip
def test_waypoint_positions_are_the_plain_walk_to_the_bit(pts):
    # Given a loop (the second with a zero-length segment)
    tr = Waypoints(np.array(pts), 0.3)
    # When sampled at every base tick of a minute and exactly at each corner
    ts = [k * 10_000 * 1e-6 for k in range(6000)] + [c / tr.speed for c in tr._cum]
    # Then every position is the plain walk's, bit for bit
    for t in ts:
        assert tr.position(t) == _walk(tr, t), t
