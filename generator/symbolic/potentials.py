"""The gradient of a potential in CasADi SX (the kinds and their formulas:
:mod:`generator.spec.potentials`)."""
from __future__ import annotations

import casadi as ca


def gradient(P: ca.SX, x: ca.SX) -> ca.SX:
    """grad P as a column vector."""
    return ca.gradient(P, x)
