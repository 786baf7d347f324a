"""The oscillating controls ``u^eps_k(tau, a)`` of eqs. ``cont`` and ``phi``, in CasADi SX.

With ``w = 2 pi / eps`` and the coefficients ``a`` ordered as the columns of F (S1, S2, S3):

- S1 entry i:          ``u_i += a_i``
- S2 entry (j1, j2):   ``u_j1 += eps^(-1/2) sqrt|a| 2 sqrt(pi K) sign(a) cos(K w tau)``,
                       ``u_j2 += eps^(-1/2) sqrt|a| 2 sqrt(pi K) sin(K w tau)``
- S3 entry (l1,l2,l3): with ``c = eps^(-2/3) cbrt(a) 2 cbrt(2 pi^2 (K1 + K2)(K2 - K1))``,
                       ``u_l1 += c cos(K1 w tau)``, ``u_l2 += c sin(K2 w tau)``,
                       ``u_l3 += c cos(K1 w tau) sin(K2 w tau)``
  (the paper's ``delta_{k l3_1}`` is ``delta_{k l1}``, docs/paper-notes.md#eq-phi).
"""
from __future__ import annotations

import math

import casadi as ca

from .columns import Columns


def s2_amplitude(eps: float, K: int) -> float:
    """The S2 amplitude factor of eq. phi: ``eps^(-1/2) 2 sqrt(pi K)`` (times sqrt|a|)."""
    return eps ** -0.5 * 2.0 * math.sqrt(math.pi * K)


def s3_amplitude(eps: float, K1: int, K2: int) -> float:
    """The S3 amplitude factor of eq. phi: ``eps^(-2/3) 2 cbrt(2 pi^2 (K1 + K2)(K2 - K1))``."""
    return eps ** (-2.0 / 3.0) * 2.0 * math.cbrt(2.0 * math.pi ** 2 * (K1 + K2) * (K2 - K1))


def signed_cbrt(v: ca.SX) -> ca.SX:
    """The real cube root, negative for negative v."""
    return ca.sign(v) * ca.fabs(v) ** (1.0 / 3.0)


def controls(tau: ca.SX, a: ca.SX, cols: Columns, eps: float) -> ca.SX:
    """The m controls at ``tau = t - t_j`` for the coefficients ``a`` held over the interval."""
    w = 2.0 * math.pi / eps
    u = [ca.SX(0) for _ in range(cols.m)]
    for kind, inputs, K, col in cols:
        if kind == "S1":
            u[inputs[0] - 1] += a[col]
        elif kind == "S2":
            (j1, j2), (k,) = inputs, K
            amp = s2_amplitude(eps, k) * ca.sqrt(ca.fabs(a[col]))
            u[j1 - 1] += amp * ca.sign(a[col]) * ca.cos(k * w * tau)
            u[j2 - 1] += amp * ca.sin(k * w * tau)
        else:
            (l1, l2, l3), (K1, K2) = inputs, K
            c = s3_amplitude(eps, K1, K2) * signed_cbrt(a[col])
            cos1, sin2 = ca.cos(K1 * w * tau), ca.sin(K2 * w * tau)
            u[l1 - 1] += c * cos1
            u[l2 - 1] += c * sin2
            u[l3 - 1] += c * cos1 * sin2
    return ca.vertcat(*u)
