"""SCAT, the paper's exact law (eq. 18, "Method I"), and the tracker that feeds it.

* G_i (eq. 13, with the boundary terms R_i of eqs. 14-16) against a central finite
  difference of the whole swarm's E (eq. 10), and F_i (eq. 12) against a finite
  difference of E_i in time; both references are float64 and independent of the
  firmware (tests/reference.py: shapely cells, erf-slab moments).
* Broken variants (no boundary term, (14) read without the transpose) fail the same
  finite-difference check, so a pass means something.
* The law's sign: along eq. (18) the swarm's E decays at rate k (eq. 19).
* The alpha-beta tracker: converges on a circling intruder with noisy detections,
  rejects NaN rows without integrating them.
* The closed loop through the whole SITL on 5r1i, 5r2i, 9r3i, and a wrong-sign
  command injected at the node fails the same convergence criterion.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import pytest

from firmware import control as C
from firmware.geometry import GL_T, GL_W, cell_capacity, cell_moments, voronoi_cell
from firmware.node import FirmwareNode, Mission
from firmware.scat import SCAT_EPS, boundary_term, coverage_gradient, density_rate_term, scat_law
from firmware.state import CTL
from firmware.tracker import TRK_LOST_US, track_detections
from tests.reference import ref_cells, ref_moments

F32 = np.float32
SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
A, SIGMA, BASE = 0.64, 0.5, 1.0
R9 = np.array([(-2.2, 0.8), (-2.0, -0.4), (-2.0, -1.2), (-0.9, 0.1), (0.0, 1.0),
               (1.1, 0.9), (1.1, 0.1), (1.0, -0.5), (1.0, -1.0)])  # fmt: skip
I3 = np.array([(1.1, 0.0), (-1.0, 0.0), (0.0, 1.0)])
NO_JIT = os.environ.get("NUMBA_DISABLE_JIT") == "1"
FD_STEP_M = 1e-4  # float64 reference: truncation ~h^2 E''' and round-off ~1e-13/h, both << 1e-3 |G|
FD_STEP_S = 1e-4
REL_TOL = 1e-3


# ------------------------------------------------------------ float64 reference
def ref_state(pos: np.ndarray, intr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M_i, C_i, E_i (eqs. 4, 6, 9) of every robot, float64, from tests/reference.py."""
    n = len(pos)
    M, Cn, E = np.zeros(n), pos.astype(float).copy(), np.zeros(n)
    for i, cell in enumerate(ref_cells(pos, SQUARE)):
        if cell.is_empty or cell.area == 0.0:
            continue
        m, L = ref_moments(cell, intr, A, SIGMA, BASE)
        M[i], Cn[i] = m, L / m
        E[i] = m * float(np.sum((Cn[i] - pos[i]) ** 2))
    return M, Cn, E


def fd_gradient(i: int, pos: np.ndarray, intr: np.ndarray) -> np.ndarray:
    """∂E/∂z_i of the whole swarm's E (eq. 10) by a central difference."""
    g = np.zeros(2)
    for a in range(2):
        p1, p2 = pos.copy(), pos.copy()
        p1[i, a] += FD_STEP_M
        p2[i, a] -= FD_STEP_M
        g[a] = (ref_state(p1, intr)[2].sum() - ref_state(p2, intr)[2].sum()) / (2 * FD_STEP_M)
    return g


# ------------------------------------------------------- one robot's firmware view
@dataclass
class View:
    """What robot i's control step has after the cell and moments (float32 buffers)."""

    z: np.ndarray
    cell: np.ndarray
    edge_src: np.ndarray
    n: int
    nbr_xy: np.ndarray  # the table's fields (firmware/state.py): positions, centroids, when heard
    nbr_cen: np.ndarray
    t_pos: np.ndarray
    t_cen: np.ndarray
    use: np.ndarray
    intr: np.ndarray
    c: np.record  # the control record (firmware/state.CTL): configuration and moments


def robot_view(i: int, pos: np.ndarray, intr: np.ndarray, cen: np.ndarray, k: float = 20.0) -> View:
    """Given robot i with every other robot's position and centroid ``cen`` heard."""
    others = [j for j in range(len(pos)) if j != i]
    cap = max(len(others), 1)
    nbr_xy = np.zeros((cap, 2), dtype=F32)
    nbr_cen = np.zeros((cap, 2), dtype=F32)
    t_pos = np.zeros(cap, dtype=np.int64)
    t_cen = np.zeros(cap, dtype=np.int64)
    nbr_id = np.zeros(cap, dtype=np.int32)
    for s, j in enumerate(others):
        nbr_xy[s] = pos[j]
        nbr_cen[s] = cen[j]
        nbr_id[s] = j + 1
    use = np.ones(cap, dtype=np.bool_)
    vcap = cell_capacity(len(SQUARE), cap)
    cell = np.zeros((vcap, 2), dtype=F32)
    edge_src = np.zeros(vcap, dtype=np.int32)
    z = pos[i].astype(F32)
    n = voronoi_cell(z[0], z[1], i + 1, nbr_xy, nbr_id, use, len(others), SQUARE.astype(F32),
                     len(SQUARE), cell, edge_src, np.zeros_like(cell),
                     np.zeros_like(edge_src))  # fmt: skip
    c = np.zeros(1, CTL).view(np.recarray)[0]  # attribute access (c.cx), as the kernels read
    c.amp, c.sigma, c.floor, c.scat_k = A, SIGMA, BASE, k
    it = np.ascontiguousarray(intr, dtype=F32).reshape(-1, 2)
    mom = np.zeros(3, dtype=F32)
    assert cell_moments(cell, n, it, len(it), c.amp, c.sigma, c.floor, mom)
    c.m, c.lx, c.ly = mom
    c.cx = c.lx / c.m  # as control_step does (eqs. 6, 9)
    c.cy = c.ly / c.m
    ex, ey = c.cx - z[0], c.cy - z[1]
    c.e = c.m * (ex * ex + ey * ey)
    return View(z, cell, edge_src, n, nbr_xy, nbr_cen, t_pos, t_cen, use, it, c)


def fw_gradient(v: View) -> np.ndarray:
    g = coverage_gradient(v.z[0], v.z[1], v.cell, v.edge_src, v.n, v.nbr_xy, v.nbr_cen, v.t_pos,
                          v.t_cen, v.intr, len(v.intr), v.c)  # fmt: skip
    return np.array(g, dtype=float)


def fw_rate(v: View, vel: np.ndarray) -> float:
    return float(density_rate_term(v.z[0], v.z[1], v.c.cx, v.c.cy, v.cell, v.n, v.intr,
                                   np.ascontiguousarray(vel, dtype=F32), len(v.intr), v.c.amp, v.c.sigma))  # fmt: skip


def fw_law(v: View, vel: np.ndarray) -> tuple[np.ndarray, int]:
    u = np.zeros(2, dtype=F32)
    flags = scat_law(v.z[0], v.z[1], v.cell, v.edge_src, v.n, v.nbr_xy, v.nbr_cen, v.t_pos, v.t_cen,
                     v.use, v.intr, np.ascontiguousarray(vel, dtype=F32), len(v.intr), v.c,
                     u)  # fmt: skip
    return u.astype(float), flags


def paper_R(v: View, transpose: bool = True) -> np.ndarray:
    """R_i from eqs. (14)-(16) as printed, M_ij and L_ij explicitly, float64 (test-only).

    ``transpose=False`` is the literal reading L_ij (C_i - C_j), which the notes found wrong.
    """
    z = v.z.astype(float)
    ci = np.array([v.c.cx, v.c.cy], dtype=F32).astype(float)
    p = v.intr.astype(float)
    t = np.concatenate([(s + GL_T.astype(float)) / 8 for s in range(8)])
    w = np.tile(GL_W.astype(float), 8) / 8
    R = np.zeros(2)
    for k in range(v.n):
        j = int(v.edge_src[k])
        if j < 0:
            continue
        zj = v.nbr_xy[j].astype(float)
        cj = v.nbr_cen[j].astype(float)
        a, b = v.cell[k].astype(float), v.cell[(k + 1) % v.n].astype(float)
        q = a + t[:, None] * (b - a)
        phi = BASE + A * np.exp(-((q[:, None, :] - p[None]) ** 2).sum(-1) / (2 * SIGMA**2)).sum(1)
        ds = w * np.hypot(*(b - a))
        nrm = (q - z) / np.hypot(*(zj - z))  # (∂q/∂z_i)^T n_ij on the bisector
        Mij = ((phi * ds)[:, None] * nrm).sum(0)  # eq. (15)
        Lij = np.einsum("k,ka,kb->ab", phi * ds, q, nrm)  # eq. (16)
        dc = ci - cj
        R += 0.5 * Mij * (ci @ ci - cj @ cj) - (Lij.T @ dc if transpose else Lij @ dc)  # eq. (14)
    return R


def configurations(count: int = 22) -> list[tuple[np.ndarray, np.ndarray]]:
    """Seeded random swarms; every third one has an intruder sitting on a shared edge."""
    confs = [(R9.copy(), I3.copy())]  # the paper's 9R3I start
    rng = np.random.default_rng(20240613)
    while len(confs) < count:
        n = int(rng.integers(3, 10))
        pos = rng.uniform(-2.3, 2.3, (n, 2))
        d = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1)) + np.eye(n) * 9
        if d.min() < 0.25:
            continue  # keep robots apart: a generic configuration
        intr = rng.uniform(-2.2, 2.2, (int(rng.integers(1, 4)), 2))
        if len(confs) % 3 == 0:
            i, j = np.unravel_index(np.argmin(d), d.shape)
            intr[0] = 0.5 * (pos[i] + pos[j]) + rng.normal(0, 0.02, 2)  # on (next to) l_ij
        confs.append((pos, intr))
    return confs


CONFS = configurations()


@pytest.fixture(scope="module")
def gradients():
    """(firmware G_i, local-only G_i, FD G_i, view) for every robot of every configuration."""
    rows = []
    for pos, intr in CONFS:
        M, cen, _ = ref_state(pos, intr)
        for i in range(len(pos)):
            v = robot_view(i, pos, intr, cen)  # neighbours' centroids exact (float64 reference)
            local = -2.0 * M[i] * (cen[i] - pos[i])
            rows.append((fw_gradient(v), local, fd_gradient(i, pos, intr), v))
    return rows


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# --------------------------------------------------------------------- G_i
def test_gradient_matches_finite_difference_of_the_swarm_error(gradients):
    # Given >= 20 seeded configurations (the paper's 9R3I start among them, some with an
    # intruder on a shared edge) and exact neighbour centroids
    assert len(CONFS) >= 20
    errs = [rel(g, fd) for g, _, fd, _ in gradients]
    # Then the float32 G_i of eq. (13) agrees with dE/dz_i (float64 FD) for every robot
    assert max(errs) <= REL_TOL, max(errs)


def test_gradient_of_the_paper_example():
    # Given 9R3I at its start, robot 4 (the example of the controller notes)
    M, cen, _ = ref_state(R9, I3)
    g = fw_gradient(robot_view(3, R9, I3, cen))
    # Then the full gradient is far from its local part -2 M (C - z)
    assert np.allclose(-2 * M[3] * (cen[3] - R9[3]), (-0.690, 0.987), atol=1e-3)
    assert np.allclose(g, (0.393, 0.328), atol=1e-3)


def test_gradient_without_boundary_term_fails_the_check(gradients):
    # Given the local-only gradient -2 M_i (C_i - z_i), i.e. R_i of eq. (14) left out
    errs = np.array([rel(loc, fd) for _, loc, fd, _ in gradients])
    # Then the finite-difference check rejects it for most robots and in every configuration
    assert np.mean(errs > REL_TOL) > 0.9
    assert errs.min() > 10 * REL_TOL


def test_boundary_term_is_eqs_14_to_16_with_the_transpose(gradients):
    # Given R_i from the kernel (regrouped integrand) and from the printed M_ij, L_ij
    for _, _, fd, v in gradients[:40]:
        r_fw = np.array(boundary_term(v.z[0], v.z[1], v.c.cx, v.c.cy, v.cell, v.edge_src,
                                      v.n, v.nbr_xy, v.nbr_cen, v.t_pos, v.t_cen, v.intr,
                                      len(v.intr), v.c.amp, v.c.sigma, v.c.floor))  # fmt: skip
        local = v.c.m * (np.array([v.c.cx, v.c.cy], dtype=F32) - v.z)
        # Then they agree when (14) is read with L_ij^T (C_i - C_j) ...
        assert np.allclose(r_fw, paper_R(v), atol=2e-5, rtol=1e-4)
        assert rel(-2 * (local + paper_R(v)), fd) <= REL_TOL
    # ... and the literal reading L_ij (C_i - C_j) fails the finite-difference check
    bad = [rel(-2 * (v.c.m * (np.array([v.c.cx, v.c.cy], dtype=F32) - v.z) + paper_R(v, False)), fd)
           for _, _, fd, v in gradients[:40]]  # fmt: skip
    assert np.mean(np.array(bad) > REL_TOL) > 0.8


def test_unheard_neighbour_centroid_falls_back_to_its_position():
    # Given 9R3I where robot 4 never heard its neighbours' centroids
    _, cen, _ = ref_state(R9, I3)
    heard = robot_view(3, R9, I3, R9)  # centroids reported equal to the positions
    unheard = robot_view(3, R9, I3, cen)
    unheard.t_cen[:] = -(2**62)
    # Then G_i uses C_j = z_j (the fixed point of every coverage law), not stale values
    assert np.allclose(fw_gradient(unheard), fw_gradient(heard), rtol=0, atol=1e-6)
    assert rel(fw_gradient(unheard), fw_gradient(robot_view(3, R9, I3, cen))) > 1e-2


# --------------------------------------------------------------------- F_i
def test_rate_term_matches_finite_difference_of_own_error_in_time():
    # Given robots at fixed positions and intruders with known velocities (a kernel test:
    # the velocities go straight into the kernel, the firmware never sees them)
    rng = np.random.default_rng(7)
    n_checked = 0
    for pos, intr in CONFS[:12]:
        vel = rng.normal(0.0, 0.5, intr.shape)
        _, cen, _ = ref_state(pos, intr)
        e_plus = ref_state(pos, intr + vel * FD_STEP_S)[2]
        e_minus = ref_state(pos, intr - vel * FD_STEP_S)[2]
        f_fd = (e_plus - e_minus) / (2 * FD_STEP_S)  # dE_i/dt at fixed z (eq. 12)
        f_fw = np.array([fw_rate(robot_view(i, pos, intr, cen), vel) for i in range(len(pos))])
        scale = np.abs(f_fd).max()
        # Then every F_i agrees: relatively where it matters, absolutely where F_i ~ 0
        assert np.abs(f_fw - f_fd).max() <= REL_TOL * scale
        big = np.abs(f_fd) > 1e-2 * scale
        assert np.all(np.abs(f_fw - f_fd)[big] <= REL_TOL * np.abs(f_fd)[big]), (f_fw, f_fd)
        n_checked += int(big.sum())
    assert n_checked >= 30


# ------------------------------------------------------------------ the law
def test_the_law_makes_the_swarm_error_decay_at_rate_k():
    # Given every robot of 9R3I running eq. (18) with moving intruders (exact velocities)
    k = 20.0
    vel = np.array([(0.0, 0.4), (0.3, 0.0), (-0.26, 0.0)])
    _, cen, E = ref_state(R9, I3)
    u = np.array([fw_law(robot_view(i, R9, I3, cen, k), vel)[0] for i in range(len(R9))])
    # When the whole swarm and the intruders move for +-dt
    dt = 1e-5
    de = (
        ref_state(R9 + u * dt, I3 + vel * dt)[2].sum()
        - ref_state(R9 - u * dt, I3 - vel * dt)[2].sum()
    )
    # Then dE/dt = -k E (eq. 19): the sign and the factor of eq. (18) are right
    assert de / (2 * dt) == pytest.approx(-k * E.sum(), rel=2e-3)


def test_the_law_is_finite_and_flags_the_guard_when_the_gradient_vanishes():
    # Given a lone robot at the centre of a symmetric Q with no intruder: G_i = 0, E_i = 0
    v = robot_view(0, np.array([[0.0, 0.0]]), np.zeros((0, 2)), np.zeros((1, 2)))
    v.nbr_xy[:] = 0.0
    v.nbr_cen[:] = 0.0
    u, flags = fw_law(v, np.zeros((0, 2)))
    # Then the command is zero (no 0/0) and the guard flag is raised
    assert np.all(np.isfinite(u)) and np.allclose(u, 0.0)
    assert flags & C.FLAG_GAIN_GUARD
    # And where |G| >> SCAT_EPS the guard is silent
    _, cen, _ = ref_state(R9, I3)
    v = robot_view(3, R9, I3, cen)
    assert np.linalg.norm(fw_gradient(v)) > 100 * SCAT_EPS
    assert not fw_law(v, np.zeros((3, 2)))[1] & C.FLAG_GAIN_GUARD


# ----------------------------------------------------------------- tracker
def circle(t: float, r: float = 0.5, period: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    w = 2 * math.pi / period
    return (np.array([r * math.cos(w * t), r * math.sin(w * t)]),
            np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t)]))  # fmt: skip


def make_node() -> FirmwareNode:
    return FirmwareNode(
        1, Mission(SQUARE), lambda b: None, {"CTL_MODE": C.MODE_NAMES.index("scat")}
    )


def test_tracker_converges_on_a_circling_intruder_with_noisy_detections():
    # Given a node fed at 100 Hz with detections of a circling intruder (0.39 m/s), 1 cm noise
    node = make_node()
    rng = np.random.default_rng(3)
    errs = []
    for k in range(1000):
        t_us = k * node.period_us
        p, v = circle(t_us * 1e-6)
        assert node.set_detections(t_us, (p + rng.normal(0.0, 0.01, 2))[None]) == 1
        if t_us >= 2_000_000:  # settled
            errs.append(np.linalg.norm(node.intr_v[0] - v))
    errs = np.array(errs)
    # Then the estimate tracks the true velocity (a zero estimate would be 0.39 m/s off)
    assert np.sqrt(np.mean(errs**2)) < 0.05
    assert errs.max() < 0.12
    assert node.intr_v.dtype == np.float32


def test_tracker_rejects_nan_rows_and_keeps_slots_aligned():
    # Given two intruders moving at constant velocity, the first one's detection NaN every 7th step
    node = make_node()
    v_true = np.array([(0.3, 0.0), (0.0, -0.2)])
    rejected0 = node.rejected_inputs
    n_nan = 0
    for k in range(400):
        t_us = k * node.period_us
        det = np.array([(-1.0, 0.5), (1.0, 1.0)]) + v_true * t_us * 1e-6
        if k % 7 == 3:
            det[0] = (np.nan, 0.0)
            n_nan += 1
            # When row 0 is rejected, row 1 moves up in the detection buffer with its own estimate
            assert node.set_detections(t_us, det) == 1
            assert np.allclose(node.intr[0], det[1])
            assert np.allclose(node.intr_v[0], node.trk_v[1])
        else:
            assert node.set_detections(t_us, det) == 2
    # Then the NaNs were counted, never integrated, and both estimates converged
    assert node.rejected_inputs - rejected0 == n_nan
    assert np.all(np.isfinite(node.trk_x)) and np.all(np.isfinite(node.trk_v))
    assert np.allclose(node.intr_v[:2], v_true, atol=2e-3)


def test_tracker_restarts_a_lost_track():
    # Given a track that was moving, then unheard for longer than TRK_LOST_US
    cap = 2
    tx, tv = np.zeros((cap, 2), F32), np.zeros((cap, 2), F32)
    tt = np.full(cap, -(2**62), dtype=np.int64)
    tdt = np.zeros(cap, F32)
    intr, iv = np.zeros((cap, 2), F32), np.zeros((cap, 2), F32)
    for k in range(200):
        det = np.array([[0.5 * k * 0.01, 0.0]], dtype=F32)
        track_detections(k * 10_000, det, 1, F32(1e5), F32(0.05), F32(0.005), tx, tv, tt, tdt, intr, iv)
    assert iv[0, 0] > 0.4
    t_back = 199 * 10_000 + TRK_LOST_US + 10_000
    det = np.array([[3.0, 3.0]], dtype=F32)
    n, bad, resets = track_detections(t_back, det, 1, F32(1e5), F32(0.05), F32(0.005), tx, tv, tt, tdt, intr, iv)
    # Then it restarts at the new detection with no velocity (no jump of 2 m over 1 s as speed)
    assert (n, bad, resets) == (1, 0, 0)
    assert np.allclose(tx[0], (3.0, 3.0)) and np.allclose(iv[0], 0.0)


# -------------------------------------------------------------- closed loop
def run_sitl(name: str, duration_s: float, negate: bool = False):
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load

    sim = Simulation(load(name), RunOptions(controller="scat", duration_s=duration_s))
    if negate:  # fault injected at the node: the command leaves with the wrong sign
        for node in sim.nodes:

            def negated(inner, node: FirmwareNode = node):
                def step(t_us: int) -> None:
                    inner(t_us)
                    node.setpoint[:] = -node.setpoint

                return step

            node.wrap_task("control", negated)
    res = sim.run()
    return res.t_s, res.E_true


def convergence(t: np.ndarray, E: np.ndarray) -> tuple[float, float, float]:
    """(time E first < 2 % E(0), max E after 2 s / E(0), mean E over the last half / E(0))."""
    below = np.nonzero(E < 0.02 * E[0])[0]
    t_hit = float(t[below[0]]) if len(below) else math.inf
    return t_hit, float(E[t >= 2.0].max() / E[0]), float(E[t >= t[-1] / 2].mean() / E[0])


@pytest.mark.skipif(NO_JIT, reason="closed loop needs compiled kernels to run in time")
@pytest.mark.parametrize("name", ["5r1i", "5r2i", "9r3i"])
def test_scat_closed_loop_converges_and_tracks_moving_intruders(name):
    # Given the scenario run through the whole SITL (MAVLink, tracker, speed limit 2 m/s)
    t, E = run_sitl(name, 10.0)
    t_hit, late_max, late_mean = convergence(t, E)
    # Then E_true falls below 2 % of E(0) within 1.5 s (the speed limit, not k, sets the pace)
    assert t_hit <= 1.5, (t_hit, E[::10])
    # And stays low while the intruders keep moving
    assert late_max <= 0.02, late_max
    assert late_mean <= 0.005, late_mean


@pytest.mark.skipif(NO_JIT, reason="closed loop needs compiled kernels to run in time")
def test_a_wrong_sign_fails_the_closed_loop_criterion():
    # Given 9R3I with every robot's command negated after the law
    t, E = run_sitl("9r3i", 2.5, negate=True)
    t_hit, late_max, _ = convergence(t, E)
    # Then the criterion of the closed-loop test rejects it
    assert t_hit > 1.5 and late_max > 0.02
