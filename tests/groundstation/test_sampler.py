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


# --------------------------------------------------------------------------- the fast path
def _wide_swarms(rng: np.random.Generator):
    """Swarms over a 32 m square (as 250R4I): intruders near, far (> 20 m from many cells:
    their Gaussians exactly 0.0 there) and at the distances where they are subnormal."""
    wide = np.array([(-16.0, -16.0), (16.0, -16.0), (16.0, 16.0), (-16.0, 16.0)])
    for n in (40, 120, 250):
        for _ in range(3):
            pos = rng.uniform(-16.0, 16.0, (n, 2))
            intr = rng.uniform(-18.0, 18.0, (int(rng.integers(2, 6)), 2))
            yield wide, pos, intr


def test_sampler_on_wide_swarms_is_coverage_errors_E_bit_for_bit() -> None:
    # Given wide swarms whose intruders' Gaussians are exactly 0.0 or subnormal over many cells
    from groundstation.coverage import _BAND_MARK, _ZERO_MARK

    marks = {"zero": 0, "band": 0}
    for domain, pos, intr in _wide_swarms(np.random.default_rng(11)):
        sampler = ErrorSampler(domain)
        # When E is sampled, Then it has coverage_error's bits
        got = sampler.E(pos, intr)
        ref = coverage_error(pos, intr, domain).E
        assert np.float64(got).tobytes() == np.float64(ref).tobytes()
        last = sampler._tri[int(sampler._cell_tri[-1]) - 1]  # (first node, nodes, first exp., kept)
        g = sampler._g[: last[2] + last[1] * last[3]]  # this sample's Gaussians
        marks["zero"] += int(np.count_nonzero(g == np.exp(_ZERO_MARK)))
        marks["band"] += int(np.count_nonzero(g == np.exp(_BAND_MARK)))
    # And both kinds of Gaussian were left out on the way (the path under test was taken)
    assert marks["zero"] > 1000 and marks["band"] > 100, marks


def _marked(e: float) -> float:
    """An exponent as _sample_nodes stores it: a mark where its Gaussian is left out."""
    from groundstation.coverage import _BAND_BELOW, _BAND_MARK, _ZERO_MARK, EXP_ZERO_BELOW

    return _ZERO_MARK if e < EXP_ZERO_BELOW else (_BAND_MARK if e < _BAND_BELOW else e)


# Distances (m, at σ = 0.5) where an intruder's Gaussian is big (≥ 2^-952), small (normal but
# below that), subnormal ("band") or exactly 0.0; "dead": not kept for the triangle at all.
_AT = {"big": 1.0, "small": 18.5, "band": 19.1, "zero": 19.5, "dead": 30.0}


@pytest.mark.parametrize(
    "intruders, left_out",
    [
        (("band", "big"), True),
        (("big", "band"), True),
        (("band", "big", "zero"), True),
        (("band", "big", "band"), True),
        (("band", "dead", "big"), True),
        (("band", "small"), False),
        (("band", "big", "small"), False),
        (("band", "zero"), False),
        (("band",), False),
        (("band", "dead", "band"), False),
    ],
)
def test_a_subnormal_gaussian_is_left_out_only_beside_a_big_one_and_none_between(
    intruders: tuple[str, ...], left_out: bool
) -> None:
    from groundstation.coverage import _BAND_MARK, _keep_band_where_needed

    # Given one node at the origin and intruders on the x axis at those distances, the dead
    # one not kept, and the exponents as _sample_nodes marks them
    intr = np.array([(_AT[k], 0.0) for k in intruders])
    dist = np.array([_AT[k] for k in intruders])
    dead = np.where(np.array(intruders) == "dead", 25.0, np.inf)
    x, y, inv2s2 = np.zeros(1), np.zeros(1), 2.0
    exact = [-(d * d) * inv2s2 for d, k in zip(dist, intruders) if k != "dead"]
    g = np.array([_marked(e) for e in exact])
    # When the marks are checked
    _keep_band_where_needed(g, 1, x, y, intr, dist, dead, inv2s2)
    # Then the subnormal ones stay left out only beside a big one with nothing between;
    # otherwise each has its exact exponent back (the intruder it belongs to, the dead one skipped)
    kinds = [k for k in intruders if k != "dead"]
    for k, e, got in zip(kinds, exact, g.tolist()):
        if k == "band":
            assert got == (_BAND_MARK if left_out else e)
        else:
            assert got == _marked(e)


def test_numpys_exp_is_exactly_zero_where_gaussians_are_left_out_and_the_marks_exceed_two() -> None:
    from groundstation.coverage import (_BAND_BELOW, _BAND_MARK, _BIG_EXP, _ZERO_MARK,
                                        EXP_ZERO_BELOW)  # fmt: skip

    # Given exponents densely over the ranges the sampler relies on
    below = np.concatenate([np.linspace(EXP_ZERO_BELOW - 60.0, EXP_ZERO_BELOW, 2_000_001)[:-1],
                            -np.logspace(3, 308, 2000), [-np.inf]])  # fmt: skip
    band = np.linspace(EXP_ZERO_BELOW, _BAND_BELOW, 200_001)[:-1]
    big = np.linspace(_BIG_EXP, 0.0, 200_001)
    # Then numpy's exp is exactly +0.0 below the cut, at most 3.1e-311 in the subnormal band,
    # at least 2^-953 from the big threshold up (and at most 1), and above 2 at the marks
    assert np.exp(below).tobytes() == np.zeros(len(below)).tobytes()
    assert np.exp(band).max() <= 3.1e-311
    assert np.exp(big).min() >= 2.0**-953 and np.exp(big).max() <= 1.0
    assert np.exp(_ZERO_MARK) > 2.0 and np.exp(_BAND_MARK) > 2.0


def test_pairwise_sum_is_ndarray_sum_bit_for_bit() -> None:
    from groundstation.coverage import _pairwise_sum

    # Given arrays of every length to 700 and a few long ones, of mixed signs and magnitudes
    rng = np.random.default_rng(2)
    for n in [*range(701), 1000, 4099, 10007]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-6.0, 6.0, n)
        if n % 3 == 0:
            a = np.abs(a)
        # Then the compiled sum has numpy's bits
        assert np.float64(_pairwise_sum(a, n)).tobytes() == np.float64(a.sum()).tobytes(), n
    assert np.float64(_pairwise_sum(np.array([-0.0]), 1)).tobytes() == np.float64(0.0).tobytes()


def test_one_sampler_follows_changing_robot_and_intruder_counts_and_grows_its_buffers() -> None:
    # Given one sampler over a 32 m square, and samples of 1 to 250 robots with 0 to 5 intruders
    wide = np.array([(-16.0, -16.0), (16.0, -16.0), (16.0, 16.0), (-16.0, 16.0)])
    sampler = ErrorSampler(wide)
    rng = np.random.default_rng(4)
    sizes = []
    for n, m in [(9, 3), (250, 4), (1, 0), (60, 5), (250, 1), (3, 2), (120, 0), (200, 4)]:
        pos = rng.uniform(-16.0, 16.0, (n, 2))
        intr = rng.uniform(-8.0, 8.0, (m, 2))
        # When E is sampled, Then it has coverage_error's bits
        got = sampler.E(pos, intr)
        assert np.float64(got).tobytes() == np.float64(coverage_error(pos, intr, wide).E).tobytes()
        sizes.append(sampler._g.shape[0])
    # And its buffers grew on the way (past their first size), and were kept after
    assert sizes[0] < sizes[1] == sizes[-1]


def test_rule_choice_is_the_cheapest_rule_first_found() -> None:
    from groundstation.coverage import _MIN_ORDER, _choose_rule, _rule_table

    hmax = _rule_table()[3]
    # Given triangle diameters and nearest-intruder distances (in σ) over and past the table
    for diam in np.linspace(0.0, 60.0, 1201):
        for dist in np.linspace(0.0, 8.4, 43):
            # Then the rule chosen is the first of least cost over every row, as a full scan finds
            bucket = min(int(dist), hmax.shape[1] - 1)
            costs = []
            for r in range(hmax.shape[0]):
                m = max(1, int(np.ceil(diam / hmax[r, bucket])))
                costs.append((m * m * (r + _MIN_ORDER) ** 2, r, m))
            cost, r, m = min(costs, key=lambda c: c[0])  # min keeps the first of equal costs
            assert _choose_rule(diam, dist, hmax) == (m, r, cost)
