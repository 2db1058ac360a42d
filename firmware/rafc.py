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
from .state import FLAG_GAIN_GUARD, FLAG_GUARD_RESET, FLAG_SATURATED

F32 = np.float32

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
def rafc_reset(c):  # pragma: no cover - compiled
    """Θ_F = Θ_G = 0 (paper Sect. 5: all θ start from zero), and the law's counters with them.

    ``c``: the control record (firmware/state.CTL)."""
    for k in range(N_RULES):
        c.theta_f[k, 0] = _ZERO
        c.theta_f[k, 1] = _ZERO
        c.theta_g[k, 0] = _ZERO
        c.theta_g[k, 1] = _ZERO
        c.zeta[k] = _ZERO
    c.rafc_rejected = _ZERO


@njit(cache=True)
def _approximators(zeta, theta_f, theta_g, ex, ey):  # pragma: no cover - compiled
    """(F̂, dx, dy): F̂ = eᵀ Θ_Fᵀ ζ and the correction d = Θ_Gᵀ ζ of Ĝ (eq. (24) per output)."""
    f_hat = _ZERO
    dx = _ZERO
    dy = _ZERO
    for k in range(N_RULES):
        z_k = zeta[k]
        f_hat += z_k * (theta_f[k, 0] * ex + theta_f[k, 1] * ey)  # eq. (24)
        dx += z_k * theta_g[k, 0]  # eq. (24)
        dy += z_k * theta_g[k, 1]
    return f_hat, dx, dy


@njit(cache=True)
def _onto_ball(theta, norm, bound):  # pragma: no cover - compiled
    """Scale ``theta`` (N_RULES, 2) in place back onto the ball of radius ``bound`` when its
    Frobenius norm ``norm`` is beyond it; returns the norm after."""
    if norm > bound:
        s = bound / norm
        for k in range(N_RULES):
            theta[k, 0] *= s
            theta[k, 1] *= s
        return bound
    return norm


@njit(cache=True)
def _adapt(c, zeta, ex, ey, ux, uy, e_i, beta):  # pragma: no cover - compiled
    """One explicit-Euler step of Θ_F, Θ_G with the applied input (ux, uy), projected onto
    Ω_F, Ω_G; writes the Frobenius norms to ``c.theta_f_norm``, ``c.theta_g_norm``."""
    theta_f = c.theta_f
    theta_g = c.theta_g
    # Adaptation (eqs. (34)–(35), consistent signs), sigma-leakage, explicit Euler.
    dt = c.dt
    keep = _ONE - c.leak * dt
    a_f = c.gamma1 * beta * e_i * dt
    a_g = c.gamma2 * beta * e_i * dt
    nf2 = _ZERO
    ng2 = _ZERO
    for k in range(N_RULES):
        z_k = zeta[k]
        theta_f[k, 0] = keep * theta_f[k, 0] + a_f * z_k * ex  # eq. (34), sign corrected
        theta_f[k, 1] = keep * theta_f[k, 1] + a_f * z_k * ey
        nf2 += theta_f[k, 0] * theta_f[k, 0] + theta_f[k, 1] * theta_f[k, 1]
        theta_g[k, 0] = keep * theta_g[k, 0] + a_g * z_k * ux  # eq. (35), sign corrected
        theta_g[k, 1] = keep * theta_g[k, 1] + a_g * z_k * uy
        ng2 += theta_g[k, 0] * theta_g[k, 0] + theta_g[k, 1] * theta_g[k, 1]
    # Projection onto Ω_F, Ω_G (eqs. (28)–(29)): radial scaling back onto the ball.
    nf = _onto_ball(theta_f, np.sqrt(nf2), c.d_f)  # eq. (28)
    ng = _onto_ball(theta_g, np.sqrt(ng2), c.d_g)  # eq. (29)
    c.theta_f_norm = nf
    c.theta_g_norm = ng


@njit(cache=True)
def rafc_law(zx, zy, c, u):  # pragma: no cover - compiled
    """Write the eq. (21) velocity (m/s) into ``u[0:2]``, adapt Θ; return extra status flags.

    ``c``: the control record (firmware/state.CTL). Reads the cell moments and E_i the
    control step put in it; writes |Θ_F|, |Θ_G| (Frobenius) to its theta_f_norm,
    theta_g_norm. A non-finite result is neither applied (u = 0) nor integrated into Θ,
    and is counted in ``c.rafc_rejected``.
    """
    flags = 0
    mass = c.m
    ex = c.cx - zx  # e = C_V - z
    ey = c.cy - zy
    e_i = c.e  # eq. (9), own cell only (decentralised E_i replaces E of (21))
    lx = c.lx
    ly = c.ly
    ln = np.sqrt(lx * lx + ly * ly)
    zeta = c.zeta
    theta_f = c.theta_f
    theta_g = c.theta_g
    fuzzy_basis(zx, zy, mass, ln, zeta)  # eq. (25)

    f_hat, dx, dy = _approximators(zeta, theta_f, theta_g, ex, ey)  # eq. (24)
    g0x = -_TWO * mass * ex  # known local part of G_i (eq. (13) without R_i)
    g0y = -_TWO * mass * ey
    cap = c.gcap * np.sqrt(g0x * g0x + g0y * g0y)
    dn = np.sqrt(dx * dx + dy * dy)
    if dn > cap:  # the correction may bend Ĝ, never cancel it
        s = cap / dn
        dx *= s
        dy *= s
    gx = g0x + dx
    gy = g0y + dy

    # Robust term and control (eqs. (33), (21) with consistent signs).
    beta = c.beta
    u_a = beta / c.r * e_i  # eq. (33), sign corrected
    num = -f_hat - c.rafc_k * e_i - u_a
    den = gx * gx + gy * gy
    eps = c.eps
    if den < eps * eps:  # guard on |Ĝ| -> 0: u stays bounded by |num| / eps
        den = eps * eps
        flags |= FLAG_GAIN_GUARD
    ux = gx * num / den  # eq. (21), -k E_i: sign corrected, own cell
    uy = gy * num / den
    vmax = c.vmax
    sp2 = ux * ux + uy * uy
    if sp2 > vmax * vmax:  # adapt with the input actually applied (anti-windup)
        s = vmax / np.sqrt(sp2)
        ux *= s
        uy *= s
        flags |= FLAG_SATURATED
    if not np.isfinite(ux + uy + e_i + ex + ey):  # any NaN/inf (or absurd size) among them
        u[0] = _ZERO
        u[1] = _ZERO
        c.rafc_rejected += _ONE
        if not np.isfinite(f_hat + dx + dy):  # the weights themselves: restart from Θ = 0
            for k in range(N_RULES):
                theta_f[k, 0] = _ZERO
                theta_f[k, 1] = _ZERO
                theta_g[k, 0] = _ZERO
                theta_g[k, 1] = _ZERO
            flags |= FLAG_GUARD_RESET
        return flags
    u[0] = ux
    u[1] = uy

    _adapt(c, zeta, ex, ey, ux, uy, e_i, beta)  # eqs. (34)-(35), (28)-(29)
    return flags
