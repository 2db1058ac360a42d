"""The robust adaptive fuzzy law ("Method II"): beta, Remark 1, the fuzzy basis, the
kernel's algebra, its guards, and the closed loop through the whole SITL.

Derivation and the list of deviations from the printed paper: docs/controllers.md.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from firmware import control as C
from firmware.fuzzy import N_RULES, fuzzy_basis
from firmware.node import FirmwareNode, Mission
from firmware.params import ParamError, ParamTable
from firmware.rafc import (
    rafc_beta,
    rafc_beta_printed,
    rafc_law,
    rafc_reset,
)
from firmware.state import CTL, LAW_STATE_FIELDS

F32 = np.float32
SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
PAPER = {"rho": 0.1, "r": 0.015, "alpha": 100.0}
JIT_OFF = os.environ.get("NUMBA_DISABLE_JIT") == "1"


def make_node(params=None, sent=None) -> FirmwareNode:
    out = sent.append if sent is not None else (lambda b: None)
    return FirmwareNode(4, Mission(SQUARE), out, {"CTL_MODE": C.MODE_RAFC, **(params or {})})


# ----------------------------------------------------------------- beta, eq. (36)
def test_beta_for_the_paper_gains():
    # Given the paper's rho = 0.1, r = 0.015, alpha = 100
    # Then the consistent quadratic (2/r - 1/rho^2) b^2 + 2 k b - alpha = 0 has these roots
    assert rafc_beta(40, **PAPER) == pytest.approx(0.90713, abs=1e-5)
    assert rafc_beta(20, **PAPER) == pytest.approx(1.23303, abs=1e-5)
    # ... and (36) as printed would give the larger ones
    assert rafc_beta_printed(40, **PAPER) == pytest.approx(3.30713, abs=1e-5)
    assert rafc_beta_printed(20, **PAPER) == pytest.approx(2.43303, abs=1e-5)
    for k in (0.5, 20, 40, 300):
        b = rafc_beta(k, **PAPER)
        a = 2 / PAPER["r"] - 1 / PAPER["rho"] ** 2
        assert b > 0 and abs(a * b * b + 2 * k * b - PAPER["alpha"]) < 1e-9 * PAPER["alpha"]
    # At the boundary r = 2 rho^2 the quadratic is linear: beta = alpha / 2k
    assert rafc_beta(20, rho=0.1, r=0.02, alpha=100) == pytest.approx(2.5)


def test_beta_is_recomputed_when_a_gain_is_set():
    # Given a robot with the default gains (k = 20)
    node = make_node()
    assert node.ctl["beta"] == pytest.approx(rafc_beta(20, **PAPER), rel=1e-6)
    # When the ground station sets RAFC_K = 40
    assert node.set_param("RAFC_K", 40.0)
    # Then beta follows at once, and the step's configuration holds the new k
    assert node.ctl["beta"] == pytest.approx(rafc_beta(40, **PAPER), rel=1e-6)
    assert node.ctl["rafc_k"] == 40.0


# ------------------------------------------------------------------ Remark 1
def test_a_set_that_breaks_remark_1_is_refused_with_the_reason():
    # Given a robot with rho = 0.1 (so r may be at most 2 rho^2 = 0.02)
    sent: list[bytes] = []
    node = make_node(sent=sent)
    beta0 = float(node.ctl["beta"])
    # When r = 0.03 is set, or rho lowered to 0.05 under r = 0.015
    for name, value in (("RAFC_R", 0.03), ("RAFC_RHO", 0.05)):
        sent.clear()
        old = node.params.get(name)
        assert not node.set_param(name, value)
        # Then the value is unchanged, beta too, and a STATUSTEXT names Remark 1
        assert node.params.get(name) == old
        assert float(node.ctl["beta"]) == beta0
        assert any(b"Remark 1" in frame for frame in sent)
    # A set that keeps r <= 2 rho^2 is accepted (the boundary included)
    assert node.set_param("RAFC_R", 0.02)
    assert node.params.get("RAFC_R") == pytest.approx(0.02)


def test_boot_overrides_are_checked_together_not_in_order():
    # r = 0.03 is fine with rho = 0.2 whichever key comes first ...
    assert ParamTable({"RAFC_R": 0.03, "RAFC_RHO": 0.2}).get("RAFC_R") == pytest.approx(0.03)
    # ... but a table that ends up breaking Remark 1 is refused
    with pytest.raises(ParamError, match="Remark 1"):
        ParamTable({"RAFC_R": 0.03})


# ------------------------------------------------------------ fuzzy basis, Sect. 5
def _basis64(x, y, m, l_norm):
    """The printed memberships in float64, rules as read in firmware/fuzzy.py."""

    def dn(v, s, a):
        return 1 / (1 + math.exp(min(700.0, s * (v + a))))

    def up(v, s, a):
        return 1 / (1 + math.exp(min(700.0, -s * (v - a))))

    px = (dn(x, 3, 1), up(x, 3, 1))
    py = (dn(y, 3, 1), up(y, 3, 1))
    mm = (dn(m, 30, 0.15), math.exp(-30 * m * m), up(m, 30, 0.15))
    ll = (dn(l_norm, 30, 0.15), math.exp(-30 * l_norm * l_norm), up(l_norm, 30, 0.15))
    w = [a * b for a in px for b in py] + [a * b for a in mm for b in ll]
    s = sum(w)
    return np.array(w) / s


@pytest.mark.parametrize("x", [-30.0, -2.0, -1.0, 0.0, 0.7, 1.0, 2.5, 30.0])
@pytest.mark.parametrize("y", [-2.5, -1.0, 0.0, 1.3])
@pytest.mark.parametrize("m,l_norm", [(0.0, 0.0), (0.1, 0.05), (0.15, 0.15), (0.3, 2.0),
                                      (1.0, 0.5), (2.7, 4.0), (500.0, 1000.0)])  # fmt: skip
def test_fuzzy_basis_is_normalised_and_matches_the_printed_memberships(x, y, m, l_norm):
    zeta = np.full(N_RULES + 1, -1.0, dtype=F32)  # one guard cell past the end
    s = fuzzy_basis(F32(x), F32(y), F32(m), F32(l_norm), zeta[:N_RULES])
    assert np.isfinite(s) and s > 0
    assert zeta[N_RULES] == -1.0  # nothing written past ζ_13
    assert np.all(zeta[:N_RULES] >= 0)
    assert abs(float(np.sum(zeta[:N_RULES], dtype=np.float64)) - 1.0) < 1e-6
    np.testing.assert_allclose(zeta[:N_RULES], _basis64(x, y, m, l_norm), rtol=1e-5, atol=1e-7)


def test_the_mass_rules_saturate_at_the_paper_masses():
    # M_V of 1-3 (the paper's cells): only "M positive" fires, so those rules act as biases
    zeta = np.zeros(N_RULES, dtype=F32)
    for m in (1.0, 2.0, 3.0):
        fuzzy_basis(F32(0.3), F32(-0.4), F32(m), F32(m * 0.5), zeta)
        assert float(np.sum(zeta[4:10])) < 1e-6  # M negative or zero
        assert float(np.sum(zeta[10:13])) > 0.9


# --------------------------------------------------------------- the kernel itself
def kernel_case(ex=0.3, ey=-0.2, mass=2.0, params=None):
    """The control record of a real node (configuration), θ = 0, one cell's moments in it."""
    a = np.zeros(1, CTL).view(np.recarray)  # rows with attribute access (r.cx), as the kernels read
    a[0] = make_node(params).ctl
    c = a[0]
    zx, zy = F32(0.4), F32(0.1)
    c.m = mass
    c.cx = zx + F32(ex)
    c.cy = zy + F32(ey)
    c.lx = c.m * c.cx
    c.ly = c.m * c.cy
    e = np.array([c.cx - zx, c.cy - zy], dtype=np.float64)
    c.e = mass * float(e @ e)
    return zx, zy, c, e


def test_from_theta_zero_the_law_moves_toward_the_centroid_at_rate_k_plus_beta_over_r():
    # Given θ = 0 (paper Sect. 5), a cell whose centroid is 0.36 m away, no speed limit in reach
    zx, zy, c, e = kernel_case(ex=0.03, ey=-0.02)
    u = np.zeros(2, dtype=F32)
    flags = rafc_law(zx, zy, c, u)
    # Then u is not 0/0: Ĝ = -2M e is known, so u = (k + β/r) e / 2 exactly (dE_i/dt = -(k + β/r) E_i)
    lam = float(c.rafc_k) + float(c.beta) / float(c.r)
    np.testing.assert_allclose(u, lam * e / 2, rtol=1e-5)
    assert flags == 0
    # And one Euler step of the adaptation (eqs. 34-35, + signs) has moved θ
    zeta = c.zeta.astype(np.float64)
    a = float(c.beta) * float(c.e) * float(c.dt)
    th_f = c.theta_f
    th_g = c.theta_g
    want_f = float(c.gamma1) * a * np.outer(zeta, e)
    want_g = float(c.gamma2) * a * np.outer(zeta, u)
    np.testing.assert_allclose(th_f, want_f, rtol=1e-5, atol=1e-6 * np.abs(want_f).max())
    np.testing.assert_allclose(th_g, want_g, rtol=1e-5, atol=1e-6 * np.abs(want_g).max())
    assert c.theta_f_norm == pytest.approx(np.linalg.norm(th_f), rel=1e-5)
    assert c.theta_g_norm == pytest.approx(np.linalg.norm(th_g), rel=1e-5)


def test_projection_keeps_theta_in_its_ball():
    # Given an error so large and adaptation so fast that one step would leave Ω_F, Ω_G
    zx, zy, c, _ = kernel_case(ex=1.5, ey=1.0, params={"RAFC_GAMMA1": 1000, "RAFC_GAMMA2": 1000,
                                                                    "RAFC_D_F": 0.5, "RAFC_D_G": 0.25})  # fmt: skip
    u = np.zeros(2, dtype=F32)
    for _ in range(50):
        rafc_law(zx, zy, c, u)
        # Then |Θ_F| <= D_F and |Θ_G| <= D_G after every step (eqs. 28-29), and they are on the boundary
        nf = np.linalg.norm(c.theta_f.astype(np.float64))
        ng = np.linalg.norm(c.theta_g.astype(np.float64))
        assert nf <= 0.5 * (1 + 1e-6) and ng <= 0.25 * (1 + 1e-6)
    assert nf == pytest.approx(0.5, rel=1e-5) and ng == pytest.approx(0.25, rel=1e-5)
    assert c.theta_f_norm == pytest.approx(0.5, rel=1e-5)


def test_the_fuzzy_correction_bends_G_hat_but_never_cancels_it():
    # Given a Θ_G correction many times the known part, pointing so as to cancel it
    zx, zy, c, e = kernel_case(ex=0.02, ey=0.0)
    # x-components: the known part of Ĝ is along -x here
    c.theta_g[:, 0] = 10.0
    u = np.zeros(2, dtype=F32)
    rafc_law(zx, zy, c, u)
    # Then u still points toward the centroid, within asin(GCAP) = 30° of e, and is finite
    cosang = float(u @ e) / (np.linalg.norm(u) * np.linalg.norm(e))
    assert np.all(np.isfinite(u)) and cosang >= math.cos(math.asin(float(c.gcap))) - 1e-6


@pytest.mark.parametrize("ex", [0.0, 1e-7, 1e-5])
def test_the_gain_guard_keeps_u_finite_when_G_hat_vanishes(ex):
    # Given a robot (almost) at its centroid, with a learned F̂ (so the numerator is not 0 there)
    zx, zy, c, _ = kernel_case(ex=ex, ey=0.0, mass=1.0)
    c.theta_f[:] = 2.0
    u = np.full(2, np.nan, dtype=F32)
    flags = rafc_law(zx, zy, c, u)
    # Then u is finite and bounded (|u| <= |F̂| / eps), and the guard says it acted
    assert np.all(np.isfinite(u)) and np.linalg.norm(u) <= float(c.vmax) * (1 + 1e-6)
    assert flags & C.FLAG_GAIN_GUARD
    assert all(np.all(np.isfinite(c[f])) for f in LAW_STATE_FIELDS)


def test_a_non_finite_input_is_neither_applied_nor_integrated():
    zx, zy, c, _ = kernel_case()
    c.e = np.nan
    rafc_reset(c)
    u = np.ones(2, dtype=F32)
    rafc_law(zx, zy, c, u)
    assert np.all(u == 0) and np.all(c.theta_f == 0) and np.all(c.theta_g == 0)
    assert c.rafc_rejected == 1


# ------------------------------------------------------------------- closed loop
def _run(name, duration_s, params=None, poke=None):
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load

    sim = Simulation(
        load(name), RunOptions(controller="rafc", duration_s=duration_s, params=params or {})
    )
    if poke is not None:
        for node in sim.nodes:
            poke(node)
    return sim.run()


closed_loop = pytest.mark.skipif(JIT_OFF, reason="closed-loop runs need the compiled kernels")


@closed_loop
@pytest.mark.parametrize("name,k", [("5r1i", 40), ("5r2i", 40), ("9r3i", 20)])
def test_rafc_covers_and_keeps_tracking_the_moving_intruders(name, k):
    """Coverage and tracking in closed loop, the paper's claim for RAFC.

    This test passes with θ frozen at 0 as well: the known part -2 M (C - z) of Ĝ carries
    the loop (docs/controllers.md, §3). Adaptation is checked elsewhere, and those tests
    fail with θ frozen (mutation: eqs. (34)-(35) updates removed from rafc_law):
    ``test_from_theta_zero_the_law_moves_toward_the_centroid_at_rate_k_plus_beta_over_r``
    (one Euler step of eqs. (34)-(35), value by value), ``test_projection_keeps_theta_in_its_ball``
    and ``test_adaptation_is_live_and_freezing_theta_changes_the_run`` (γ1 = γ2 = 0 against
    the paper's rates: |θ| and E(t) differ).
    """
    # Given a paper scenario with its k from the scenario file, the whole SITL (radio, tracker, vehicles)
    res = _run(name, 10.0)
    t, E, E0 = res.t_s, res.E_true, res.E0
    assert res.nodes[0].ctl["rafc_k"] == k
    # Then E_true falls below 2% of E(0) within 1 s ...
    assert t[np.argmax(E < 0.02 * E0)] <= 1.0 and np.any(E < 0.02 * E0)
    # ... and stays below it while the intruders keep moving (over 2 m of path each)
    assert np.max(E[t >= 1.5]) < 0.02 * E0
    assert np.mean(E[t >= 5.0]) < 1e-3 * E0
    path = np.sum(np.linalg.norm(np.diff(res.intruder_xy, axis=0), axis=2), axis=0)
    assert np.all(path > 2.0)
    # ... with every step valid and θ bounded
    for node in res.nodes:
        assert node.flags & C.FLAG_VALID and node.ctl["rafc_rejected"] == 0
        assert all(np.all(np.isfinite(node.ctl[f])) for f in LAW_STATE_FIELDS)


@closed_loop
def test_a_robust_term_of_the_printed_sign_diverges():
    # Given 9R3I with u_a = -(β/r) E_i, the sign of (33) as printed (injected through the configuration)
    def flip(node):
        node.ctl["r"] = -node.ctl["r"]

    res = _run("9r3i", 1.0, poke=flip)
    # Then dE_i/dt = (β/r - k) E_i > 0: the coverage error grows instead of falling below 2%
    assert res.E_true[-1] > res.E0
    assert np.min(res.E_true) > 0.5 * res.E0


@closed_loop
def test_adaptation_is_live_and_freezing_theta_changes_the_run():
    # Given 9R3I twice: adaptive (paper rates) and with θ frozen at 0 (γ1 = γ2 = 0)
    live = _run("9r3i", 1.5)
    frozen = _run("9r3i", 1.5, params={"RAFC_GAMMA1": 0.0, "RAFC_GAMMA2": 0.0})
    # Then the frozen robots report |θ| = 0, the adaptive ones do not
    assert all(n.ctl["theta_f_norm"] == 0 and n.ctl["theta_g_norm"] == 0 for n in frozen.nodes)
    assert all(n.ctl["theta_f_norm"] > 0 and n.ctl["theta_g_norm"] > 0 for n in live.nodes)
    # And the trajectories differ measurably (a factor of 2 in E somewhere in the transient).
    # Both converge: the known part -2 M (C - z) of Ĝ carries the loop (docs/controllers.md).
    ratio = np.abs(np.log(live.E_true[1:] / frozen.E_true[1:]))
    assert np.max(ratio) > math.log(2.0)
    assert live.E_true[-1] < 0.02 * live.E0 and frozen.E_true[-1] < 0.02 * frozen.E0
