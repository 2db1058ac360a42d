"""The ground station's per-sample E path gives coverage_error's E, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.coverage import ErrorSampler, coverage_error

SQUARE = np.array([(-2.5, -2.5), (2.5, -2.5), (2.5, 2.5), (-2.5, 2.5)])
HEXAGON = np.array([(np.cos(a) * 3.0, np.sin(a) * 2.0) for a in np.linspace(0, 2 * np.pi, 7)[:-1]])


def _configurations(rng: np.random.Generator):
    """Robots at random (some outside Q, some coincident), intruders near, far and none."""
    for _ in range(60):
        n = int(rng.integers(1, 40))
        pos = rng.uniform(-3.0, 3.0, (n, 2))
        if n > 2 and rng.random() < 0.3:
            pos[1] = pos[0] + rng.uniform(-1e-7, 1e-7, 2)  # coincident with robot 0
        intr = rng.uniform(-6.0, 6.0, (int(rng.integers(0, 5)), 2))
        yield pos, intr


@pytest.mark.parametrize("domain", [SQUARE, HEXAGON], ids=["square", "hexagon"])
@pytest.mark.parametrize("A", [0.64, 0.0])
def test_sampler_E_is_coverage_errors_E_bit_for_bit(domain, A) -> None:
    # Given one sampler and random configurations of robots and intruders
    sampler = ErrorSampler(domain, A, 0.5, 1.0)
    for pos, intr in _configurations(np.random.default_rng(7)):
        # When E is sampled, Then it has coverage_error's bits
        ref = coverage_error(pos, intr, domain, A, 0.5, 1.0).E
        got = sampler.E(pos, intr)
        assert np.float64(got).tobytes() == np.float64(ref).tobytes()


def test_sampler_rejects_what_coverage_error_rejects() -> None:
    # Given a clockwise domain and a non-positive sigma, Then the sampler refuses them
    with pytest.raises(ValueError):
        ErrorSampler(SQUARE[::-1])
    with pytest.raises(ValueError):
        ErrorSampler(SQUARE, sigma=0.0)
