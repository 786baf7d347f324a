"""Lie brackets and the matrix F(x) of eq. ``fmatrix``, in CasADi SX.

Convention (ERRATA.md): ``[f, g] = (dg/dx) f - (df/dx) g``.
"""
from __future__ import annotations

from typing import Sequence

import casadi as ca

#: F counts as singular where sigma_min <= SINGULAR * sigma_max (the rank checks' one threshold).
SINGULAR = 1e-10


def bracket(f: ca.SX, g: ca.SX, x: ca.SX) -> ca.SX:
    """The Lie bracket ``[f, g] = L_f g - L_g f = (dg/dx) f - (df/dx) g``."""
    return ca.mtimes(ca.jacobian(g, x), f) - ca.mtimes(ca.jacobian(f, x), g)


def columns(fields: Sequence[ca.SX], x: ca.SX, S1: Sequence[int],
            S2: Sequence[tuple[int, int]], S3: Sequence[tuple[int, int, int]]) -> list[ca.SX]:
    """The columns of F: f_i (i in S1), [f_j1, f_j2] (S2), [[f_l1, f_l2], f_l3] (S3); 1-based."""
    f = [None, *fields]
    cols = [f[i] for i in S1]
    cols += [bracket(f[j1], f[j2], x) for j1, j2 in S2]
    cols += [bracket(bracket(f[l1], f[l2], x), f[l3], x) for l1, l2, l3 in S3]
    return [ca.simplify(c) for c in cols]


def fmatrix(fields: Sequence[ca.SX], x: ca.SX, S1: Sequence[int],
            S2: Sequence[tuple[int, int]], S3: Sequence[tuple[int, int, int]]) -> ca.SX:
    """F(x) of eq. ``fmatrix``: the n x n matrix of the chosen fields and brackets."""
    return ca.horzcat(*columns(fields, x, S1, S2, S3))
