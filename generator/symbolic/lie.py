"""Lie brackets and the matrix F(x) of eq. ``fmatrix``, in CasADi SX.

Convention (docs/paper-notes.md#bracket-convention): ``[f, g] = (dg/dx) f - (df/dx) g``.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import casadi as ca

#: F counts as singular where sigma_min <= SINGULAR * sigma_max (the rank checks' one threshold).
SINGULAR = 1e-10


def bracket(f: ca.SX, g: ca.SX, x: ca.SX) -> ca.SX:
    """The Lie bracket ``[f, g] = L_f g - L_g f = (dg/dx) f - (df/dx) g``."""
    return ca.mtimes(ca.jacobian(g, x), f) - ca.mtimes(ca.jacobian(f, x), g)


def column(fields: Sequence[ca.SX], x: ca.SX, inputs: Sequence[int]) -> ca.SX:
    """One column of F for 1-based ``inputs``: f_i, [f_j1, f_j2] or [[f_l1, f_l2], f_l3]."""
    f = [fields[i - 1] for i in inputs]
    if len(f) == 1:
        return ca.simplify(f[0])
    inner = bracket(f[0], f[1], x)
    return ca.simplify(inner if len(f) == 2 else bracket(inner, f[2], x))


def columns(fields: Sequence[ca.SX], x: ca.SX, inputs: Iterable[Sequence[int]]) -> list[ca.SX]:
    """The columns of F for the inputs of each column (``Columns.inputs``, in the order of F)."""
    return [column(fields, x, i) for i in inputs]


def fmatrix(fields: Sequence[ca.SX], x: ca.SX, inputs: Iterable[Sequence[int]]) -> ca.SX:
    """F(x) of eq. ``fmatrix``: the n x n matrix of the chosen fields and brackets."""
    return ca.horzcat(*columns(fields, x, inputs))
