"""The 13-rule fuzzy basis of the RAFC approximators (paper Sect. 5, eqs. (23)–(25)).

Inputs: the robot's position z = (x, y) (m), the cell mass M_V (eq. (4)) and a
scalar reading of the first moment L_V (eq. (5)). L_V is a 2-vector but the
printed memberships take a scalar; we use its norm, ``l = |L_V|``.

Memberships, exactly as printed (slope 3 at -/+1 for position, slope 30 at
-/+0.15 and exp(-30 v^2) for M_V and |L_V|)::

    low(v)  = 1 / (1 + exp( 3 (v + 1)))      high(v) = 1 / (1 + exp(-3 (v - 1)))
    neg(v)  = 1 / (1 + exp(30 (v + 0.15)))   zero(v) = exp(-30 v^2)
    pos(v)  = 1 / (1 + exp(-30 (v - 0.15)))

Rules. The printed rule indices are garbled ("x IS F_1^i AND y IS F_1^j,
i = 1, 2, j = 3, 4" would apply a y-set to x). Our reading:

* rules 0..3: {x low, x high} x {y low, y high}, in the order
  (low, low), (low, high), (high, low), (high, high);
* rules 4..12: {M neg, zero, pos} x {|L| neg, zero, pos}, rule 4 + 3 iM + iL.

ζ_k = w_k / Σ_j w_j over all 13 rules (eq. (25)), w_k the product of the rule's
memberships (product inference).

Note. M_V >= area of the cell (phi >= 1), about 1-3 in the paper's scenarios,
and |L_V| >= 0: so neg(M), zero(M) and neg(|L|) are ~0 and pos(M) ~1, and
the nine (M_V, L_V) rules act almost as constants (one bias term split between
|L| zero and pos). That is the paper's design; we keep it.

Pure numba kernel: float32, no allocation, writes a caller-owned buffer.
"""

from __future__ import annotations

import numpy as np
from numba import njit

F32 = np.float32

N_RULES = 13
N_POS_RULES = 4

_ONE = F32(1.0)
_ZERO = F32(0.0)
_POS_SLOPE = F32(3.0)  # slope of the position sigmoids
_POS_AT = F32(1.0)  # their centres, -/+1 m
_ML_SLOPE = F32(30.0)  # slope of the M_V / L_V sigmoids, and width of the Gaussian
_ML_AT = F32(0.15)  # their centres, -/+0.15
_EXP_MAX = F32(80.0)  # exp(80) is finite in float32 and 1 / (1 + exp(80)) ~ 2e-35 is 0 here


@njit(cache=True)
def _sigmoid_down(v, slope, at):  # pragma: no cover - compiled
    """1 / (1 + exp(slope (v + at))): 1 well below -at, 0 well above."""
    a = slope * (v + at)
    if a > _EXP_MAX:  # keeps exp finite (False for NaN: NaN in, NaN out)
        a = _EXP_MAX
    return _ONE / (_ONE + np.exp(a))


@njit(cache=True)
def _sigmoid_up(v, slope, at):  # pragma: no cover - compiled
    """1 / (1 + exp(-slope (v - at))): 0 well below at, 1 well above."""
    a = -slope * (v - at)
    if a > _EXP_MAX:
        a = _EXP_MAX
    return _ONE / (_ONE + np.exp(a))


@njit(cache=True)
def fuzzy_basis(x, y, mass, l_norm, zeta):  # pragma: no cover - compiled
    """Write the 13 normalised basis values ζ(x, y, M_V, |L_V|) (eq. (25)) into ``zeta[0:13]``.

    Returns the normaliser Σ w_k (> 0 for finite inputs; NaN in, NaN out).
    """
    xl = _sigmoid_down(x, _POS_SLOPE, _POS_AT)
    xh = _sigmoid_up(x, _POS_SLOPE, _POS_AT)
    yl = _sigmoid_down(y, _POS_SLOPE, _POS_AT)
    yh = _sigmoid_up(y, _POS_SLOPE, _POS_AT)
    # eq. (25), numerators: product inference over each rule's memberships (Sect. 5)
    zeta[0] = xl * yl
    zeta[1] = xl * yh
    zeta[2] = xh * yl
    zeta[3] = xh * yh
    m0 = _sigmoid_down(mass, _ML_SLOPE, _ML_AT)
    m1 = np.exp(-_ML_SLOPE * mass * mass)
    m2 = _sigmoid_up(mass, _ML_SLOPE, _ML_AT)
    l0 = _sigmoid_down(l_norm, _ML_SLOPE, _ML_AT)
    l1 = np.exp(-_ML_SLOPE * l_norm * l_norm)
    l2 = _sigmoid_up(l_norm, _ML_SLOPE, _ML_AT)
    zeta[4] = m0 * l0
    zeta[5] = m0 * l1
    zeta[6] = m0 * l2
    zeta[7] = m1 * l0
    zeta[8] = m1 * l1
    zeta[9] = m1 * l2
    zeta[10] = m2 * l0
    zeta[11] = m2 * l1
    zeta[12] = m2 * l2
    s = _ZERO
    for k in range(N_RULES):
        s += zeta[k]
    inv = _ONE / s
    for k in range(N_RULES):
        zeta[k] *= inv  # eq. (25)
    return s
