"""Lockstep's vehicle step (eq. (1)) and the intruders' circles: compiled or with a cached
rate, the same float64 bits as the numpy and per-call expressions they replace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.sim.worldkernels import integrate as _integrate
from sitl.sim.trajectories import Circle


def _numpy_step(z, u, d, vmax, dt):
    """The vehicle step as numpy writes it: speed limit, then z + (u + d) dt."""
    u = u.copy()
    sp = np.hypot(u[:, 0], u[:, 1])
    over = sp > vmax
    with np.errstate(invalid="ignore"):  # an infinite command: inf * 0
        if over.any():
            u[over] *= (vmax / sp[over])[:, None]
        return z + (u + d) * dt  # eq. (1)


@pytest.mark.parametrize("per_robot", [False, True], ids=["wind", "gusts"])
def test_the_compiled_vehicle_step_is_the_numpy_step_bit_for_bit(per_robot):
    # Given commands below, at and far above the speed limit, NaN and infinite ones, and a
    # disturbance shared by all (wind) or per robot (gusts)
    rng = np.random.default_rng(8)
    n = 500
    z = rng.uniform(-30.0, 30.0, (n, 2))
    u = rng.normal(0.0, 2.0, (n, 2)) * rng.choice([1e-3, 1.0, 1e3], (n, 1))
    u[3] = (2.0, 0.0)  # exactly the limit
    u[4] = (np.nan, 1.0)
    u[5] = (np.inf, 0.0)
    d = rng.normal(0.0, 0.3, (n, 2)) if per_robot else np.array([0.25, -0.1])
    # When one step is taken both ways
    got = _integrate(z, u, d if per_robot else d[None], 2.0, 0.01)
    want = _numpy_step(z, u, d, 2.0, 0.01)
    # Then the positions are the same bits (NaN where numpy has NaN)
    assert got.tobytes() == want.tobytes()
    assert np.isnan(got[4]).any() and np.isfinite(got[3]).all()


def test_a_circle_is_where_its_angle_formula_puts_it_at_every_tick():
    # Given circles either way round
    paths = [Circle(1.6, 0.0, 0.5, 8.0, math.pi), Circle(0.0, 1.5, 0.5, 12.0, -math.pi / 2, True)]
    for t_us in range(0, 20_000_000, 10_000):
        t = t_us * 1e-6
        for c in paths:
            # When evaluated at the lockstep's tick times
            w = 2.0 * math.pi / c.period_s
            a = c.phase + (-w if c.clockwise else w) * t
            # Then the position is the formula's, to the bit
            assert c.position(t) == (c.cx + c.radius * math.cos(a), c.cy + c.radius * math.sin(a))
