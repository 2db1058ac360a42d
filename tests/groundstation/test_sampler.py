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


def test_exponents_and_moments_keep_the_per_node_order_of_operations() -> None:
    # Given the quadrature nodes of random configurations with one to four intruders
    from groundstation.coverage import (COINCIDENT_TOL, _cells_kernel, _gauss_nodes, _reduce,
                                        _rule_table)  # fmt: skip

    lam, w, off, hmax = _rule_table()
    rng = np.random.default_rng(5)
    for _ in range(6):
        pos = rng.uniform(-2.5, 2.5, (int(rng.integers(2, 12)), 2))
        intr = rng.uniform(-3.0, 3.0, (int(rng.integers(1, 5)), 2))
        cells, cnt = _cells_kernel(pos, SQUARE, COINCIDENT_TOL)
        const, starts, xs, ys, wt, arg = _gauss_nodes(cells, cnt, intr, 0.5, lam, w, off, hmax)
        # When the exponents and moments are computed, Then each has the bits of the plain
        # per-node order: -(dx² + dy²) / (2σ²) per intruder; per node its Gaussians summed from
        # 0.0 in intruder order times its weight; per cell those summed in node order
        inv = 1.0 / (2.0 * 0.5 * 0.5)
        want = [[-((x - qx) * (x - qx) + (y - qy) * (y - qy)) * inv for x, y in zip(xs, ys)]
                for qx, qy in intr.tolist()]  # fmt: skip
        assert arg.tobytes() == np.array(want).reshape(arg.shape).tobytes()
        g = np.exp(arg)
        mom = _reduce(const, starts, xs, ys, wt, g, 0.64, 1.0, pos)[0]
        for c in range(len(cnt)):
            s = [0.0, 0.0, 0.0]
            for t in range(starts[c], starts[c + 1]):
                f = 0.0
                for p in range(len(intr)):
                    f += float(g[p, t])
                f *= float(wt[t])
                s = [s[0] + f, s[1] + f * float(xs[t]), s[2] + f * float(ys[t])]
            ref = [1.0 * const[c, k] + 0.64 * s[k] for k in range(3)]
            assert mom[c].tobytes() == np.array(ref).tobytes()
