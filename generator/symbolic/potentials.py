"""Potentials in CasADi SX: the navigation function of eq. ``p_nav`` or a custom expression."""
from __future__ import annotations

from typing import Sequence

import casadi as ca


def navigation(x: ca.SX, target: Sequence[float], betas: Sequence[ca.SX], kappa: float) -> ca.SX:
    """Eq. ``p_nav``: ``P = d^2 / (d^(2 kappa) + prod_j beta_j)^(1/kappa)``, ``d = |x - x*|``."""
    d2 = ca.sumsqr(x - ca.DM(list(target)))
    prod = betas[0]
    for beta in betas[1:]:
        prod = prod * beta
    return d2 / (d2 ** kappa + prod) ** (1.0 / kappa)


def gradient(P: ca.SX, x: ca.SX) -> ca.SX:
    """grad P as a column vector."""
    return ca.gradient(P, x)
