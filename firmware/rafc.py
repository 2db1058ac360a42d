"""Robust adaptive fuzzy coverage law, paper eqs. (21), (33)-(36) ("Method II").

One robot, decentralised: it uses only its own cell moments and coverage
error E_i (eq. (9)), never the swarm's E of (21). The signs are the consistent
set derived in ``docs/controllers.md`` (the printed (21), (31)-(36) disagree
with each other); every deviation from the printed paper is listed there.

With e = C_V - z (m) and ζ the 13-rule basis of :mod:`firmware.fuzzy`:

* Ĝ_i = -2 M_V e + Θ_Gᵀζ                (approximates G_i of (13); the known
  local part plus a fuzzy correction for -2 R_i, capped at GCAP |2 M_V e|)
* F̂_i = eᵀ Θ_Fᵀ ζ                       (approximates F_i of (12), which is
  linear in e; Θ_F is 13 x 2)
* u_ai = +(β / r) E_i                    (eq. (33), sign corrected)
* u_i = Ĝ_i (-F̂_i - k E_i - u_ai) / max(|Ĝ_i|², ε²)   (eq. (21), sign corrected)
* Θ̇_F = γ₁ β E_i ζ eᵀ - σ Θ_F,  Θ̇_G = γ₂ β E_i ζ u_iᵀ - σ Θ_G   (eqs. (34)–(35))

then the speed limit, explicit Euler with dt = CFG_DT, and projection onto
|Θ_F| <= D_F, |Θ_G| <= D_G (Frobenius norms; the sets (28)-(29)).

β is the positive root of (2/r - 1/ρ²) β² + 2 k β - α = 0 (the consistent
form of (36)); :func:`rafc_beta` computes it when a gain is set, not in the step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .fuzzy import N_RULES, fuzzy_basis

F32 = np.float32

# Same bit values as control.FLAG_SATURATED / FLAG_GAIN_GUARD (control imports this
# module, so they cannot be imported from there).
_FLAG_SATURATED = 2
_FLAG_GAIN_GUARD = 8
_FLAG_GUARD_RESET = 16

# cfg[] slots (control.CFG_*), repeated here for the same reason; a test checks they agree.
_CFG_VMAX = 3
_CFG_DT = 5
_CFG_K = 7
_CFG_GAMMA1 = 8
_CFG_GAMMA2 = 9
_CFG_R = 11
_CFG_BETA = 13
_CFG_LEAK = 14
_CFG_GCAP = 15
_CFG_EPS = 16
_CFG_D_F = 17
_CFG_D_G = 18
# out[] slots (control.OUT_*).
_OUT_M = 0
_OUT_LX = 1
_OUT_LY = 2
_OUT_CX = 3
_OUT_CY = 4
_OUT_E = 5
_OUT_THETA_F = 10
_OUT_THETA_G = 11

# state[] layout: the law owns state[STATE_BASE : STATE_BASE + STATE_LEN].
STATE_BASE = 0
ST_THETA_F = STATE_BASE  # Θ_F, 13 x 2, row-major: Θ_F[k, c] at ST_THETA_F + 2 k + c
ST_THETA_G = ST_THETA_F + 2 * N_RULES  # Θ_G, 13 x 2, same layout
ST_ZETA = ST_THETA_G + 2 * N_RULES  # ζ of the current step (scratch)
ST_REJECTED = ST_ZETA + N_RULES  # steps whose result was non-finite (not applied, not integrated)
STATE_LEN = ST_REJECTED + 1

_ZERO = F32(0.0)
_ONE = F32(1.0)
_TWO = F32(2.0)


def rafc_beta(k: float, rho: float, r: float, alpha: float) -> float:
    """β > 0 solving (2/r - 1/ρ²) β² + 2 k β - α = 0 (eq. (36) with consistent signs).

    Derivation in docs/controllers.md. For r <= 2ρ² (Remark 1) the leading
    coefficient is >= 0 and exactly one root is positive. Raises ValueError
    when no positive root exists (possible only when r > 2ρ²). Plain float64:
    called when a gain is set, never in the step.
    """
    if not (k > 0 and rho > 0 and r > 0 and alpha > 0):
        raise ValueError("rafc_beta: k, rho, r and alpha must be > 0")
    return _positive_root(2.0 / r - 1.0 / (rho * rho), 2.0 * k, -alpha)  # eq. (36), signs fixed


def rafc_beta_printed(k: float, rho: float, r: float, alpha: float) -> float:
    """β from (36) exactly as printed, (1/ρ² - 2/r) β² + 2 k β + α = 0. For comparison only.

    Multiplied by -1 it is the consistent quadratic with k replaced by -k.
    """
    return _positive_root(2.0 / r - 1.0 / (rho * rho), -2.0 * k, -alpha)  # eq. (36) as printed


def _positive_root(a: float, b: float, c: float) -> float:
    """Smallest positive root of a x² + b x + c = 0 (c < 0), without cancellation."""
    if abs(a) <= 1e-12 * abs(b):
        if b <= 0.0:
            raise ValueError("no positive root")
        return -c / b  # linear case, r = 2ρ²
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        raise ValueError(f"no real root (a={a:g}, b={b:g}, c={c:g})")
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    roots = [x for x in (q / a, c / q if q != 0.0 else math.nan) if x > 0.0]
    if not roots:
        raise ValueError(f"no positive root (a={a:g}, b={b:g}, c={c:g})")
    return min(roots)


@njit(cache=True)
def rafc_reset(state):  # pragma: no cover - compiled
    """Θ_F = Θ_G = 0 (paper Sect. 5: all θ start from zero)."""
    for k in range(STATE_BASE, STATE_BASE + STATE_LEN):
        state[k] = _ZERO


@njit(cache=True)
def rafc_law(zx, zy, cfg, state, out, u):  # pragma: no cover - compiled
    """Write the eq. (21) velocity (m/s) into ``u[0:2]``, adapt Θ; return extra status flags.

    Reads the cell moments and E_i that the control step put in ``out``; writes
    |Θ_F|, |Θ_G| (Frobenius) to ``out``. A non-finite result is neither applied
    (u = 0) nor integrated into Θ, and is counted in ``state[ST_REJECTED]``.
    """
    flags = 0
    mass = out[_OUT_M]
    ex = out[_OUT_CX] - zx  # e = C_V - z
    ey = out[_OUT_CY] - zy
    e_i = out[_OUT_E]  # eq. (9), own cell only (decentralised E_i replaces E of (21))
    lx = out[_OUT_LX]
    ly = out[_OUT_LY]
    ln = np.sqrt(lx * lx + ly * ly)
    fuzzy_basis(zx, zy, mass, ln, state[ST_ZETA : ST_ZETA + N_RULES])  # eq. (25)

    # Approximators: F̂ = eᵀ Θ_Fᵀ ζ, correction d = Θ_Gᵀ ζ (eq. (24) per output).
    f_hat = _ZERO
    dx = _ZERO
    dy = _ZERO
    for k in range(N_RULES):
        z_k = state[ST_ZETA + k]
        # eq. (24): F̂ = eᵀ Θ_Fᵀ ζ and d = Θ_Gᵀ ζ
        f_hat += z_k * (state[ST_THETA_F + 2 * k] * ex + state[ST_THETA_F + 2 * k + 1] * ey)
        dx += z_k * state[ST_THETA_G + 2 * k]  # eq. (24)
        dy += z_k * state[ST_THETA_G + 2 * k + 1]
    g0x = -_TWO * mass * ex  # known local part of G_i (eq. (13) without R_i)
    g0y = -_TWO * mass * ey
    cap = cfg[_CFG_GCAP] * np.sqrt(g0x * g0x + g0y * g0y)
    dn = np.sqrt(dx * dx + dy * dy)
    if dn > cap:  # the correction may bend Ĝ, never cancel it
        s = cap / dn
        dx *= s
        dy *= s
    gx = g0x + dx
    gy = g0y + dy

    # Robust term and control (eqs. (33), (21) with consistent signs).
    beta = cfg[_CFG_BETA]
    u_a = beta / cfg[_CFG_R] * e_i  # eq. (33), sign corrected
    num = -f_hat - cfg[_CFG_K] * e_i - u_a
    den = gx * gx + gy * gy
    eps = cfg[_CFG_EPS]
    if den < eps * eps:  # guard on |Ĝ| -> 0: u stays bounded by |num| / eps
        den = eps * eps
        flags |= _FLAG_GAIN_GUARD
    ux = gx * num / den  # eq. (21), -k E_i: sign corrected, own cell
    uy = gy * num / den
    vmax = cfg[_CFG_VMAX]
    sp2 = ux * ux + uy * uy
    if sp2 > vmax * vmax:  # adapt with the input actually applied (anti-windup)
        s = vmax / np.sqrt(sp2)
        ux *= s
        uy *= s
        flags |= _FLAG_SATURATED
    if not np.isfinite(ux + uy + e_i + ex + ey):  # any NaN/inf (or absurd size) among them
        u[0] = _ZERO
        u[1] = _ZERO
        state[ST_REJECTED] += _ONE
        if not np.isfinite(f_hat + dx + dy):  # the weights themselves: restart from Θ = 0
            for k in range(ST_THETA_F, ST_ZETA):
                state[k] = _ZERO
            flags |= _FLAG_GUARD_RESET
        return flags
    u[0] = ux
    u[1] = uy

    # Adaptation (eqs. (34)–(35), consistent signs), sigma-leakage, explicit Euler.
    dt = cfg[_CFG_DT]
    keep = _ONE - cfg[_CFG_LEAK] * dt
    a_f = cfg[_CFG_GAMMA1] * beta * e_i * dt
    a_g = cfg[_CFG_GAMMA2] * beta * e_i * dt
    nf2 = _ZERO
    ng2 = _ZERO
    for k in range(N_RULES):
        z_k = state[ST_ZETA + k]
        i = ST_THETA_F + 2 * k
        state[i] = keep * state[i] + a_f * z_k * ex  # eq. (34), sign corrected
        state[i + 1] = keep * state[i + 1] + a_f * z_k * ey
        nf2 += state[i] * state[i] + state[i + 1] * state[i + 1]
        j = ST_THETA_G + 2 * k
        state[j] = keep * state[j] + a_g * z_k * ux  # eq. (35), sign corrected
        state[j + 1] = keep * state[j + 1] + a_g * z_k * uy
        ng2 += state[j] * state[j] + state[j + 1] * state[j + 1]
    # Projection onto Ω_F, Ω_G (eqs. (28)–(29)): radial scaling back onto the ball.
    nf = np.sqrt(nf2)
    ng = np.sqrt(ng2)
    d_f = cfg[_CFG_D_F]
    d_g = cfg[_CFG_D_G]
    if nf > d_f:  # eq. (28)
        s = d_f / nf
        for i in range(ST_THETA_F, ST_THETA_F + 2 * N_RULES):
            state[i] *= s
        nf = d_f
    if ng > d_g:  # eq. (29)
        s = d_g / ng
        for j in range(ST_THETA_G, ST_THETA_G + 2 * N_RULES):
            state[j] *= s
        ng = d_g
    out[_OUT_THETA_F] = nf
    out[_OUT_THETA_G] = ng
    return flags
