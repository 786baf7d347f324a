"""The generated C package: kernels from the design, one template context, rendered text.

``render(design, precision)`` returns the package as ``{file name: text}``, byte-for-byte
deterministic; :func:`generator.output.write` puts it on disk atomically. The templates see one
description of the problem (the manifest, plus the
printed kernels and the control terms) and nothing else.
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import casadi as ca

from .. import __version__
from ..output import json_text
from ..spec.potentials import kind_of
from ..spec.reader import interval_count
from .api import C_API, LENGTHS, Api
from ..symbolic.controls import s2_amplitude, s3_amplitude
from .backend import C, Backend
from .escape import SPEC_TEXT_FIELDS, SpecText
from . import lanes as lane_form
from .printer import PRECISIONS, Kernel, Precision
from ..symbolic.designer import Design, sampling_box

def kernels(design: Design, prec: Precision, backend: Backend = C) -> dict[str, Kernel]:
    """The printed SX kernels: F (row-major), grad P, F^T grad P (the transpose coefficients),
    (P, betas), the betas alone (the integrator's clearance) and the dynamics. grad P, F^T grad P
    and P take the target x* as their second input (``xstar``: the C's runtime target)."""
    sym = design.symbolic
    x, xs, u = (ca.SX.sym(s, k) for s, k in (("x", design.n), ("xstar", design.n),
                                             ("u", design.m)))
    F, betas = (ca.substitute(e, sym.x, x) for e in (sym.F, sym.betas))
    grad, P = (ca.substitute(e, ca.vertcat(sym.x, sym.xstar), ca.vertcat(x, xs))
               for e in (sym.grad_of, sym.P_of))
    xdot = sym.dynamics_fun(x, u)

    def fun(name: str, ins: list[ca.SX], outs: list[ca.SX]) -> ca.Function:
        return ca.Function(name, ins, [ca.cse(ca.densify(o)) for o in outs])

    print_kernel = backend.printer
    return {
        "fmatrix": print_kernel("fmatrix", fun("fmatrix", [x], [ca.vec(F.T)]), ["x"], ["F"], prec),
        "grad_P": print_kernel("grad_P", fun("grad_P", [x, xs], [grad]), ["x", "xstar"], ["g"],
                               prec),
        "descent": print_kernel("descent", fun("descent", [x, xs], [ca.mtimes(F.T, grad)]),
                                ["x", "xstar"], ["g"], prec),
        "potential": print_kernel("potential", fun("potential", [x, xs], [P, betas]),
                                  ["x", "xstar"], ["P", "beta"], prec),
        "betas": print_kernel("betas", fun("betas", [x], [betas]), ["x"], ["beta"], prec),
        "dynamics": print_kernel("dynamics", fun("dynamics", [x, u], [xdot]), ["x", "u"],
                                 ["xdot"], prec),
    }


def manifest(design: Design, precision: str) -> dict[str, Any]:
    """The serialized design: what the package implements, from which spec, by which tools."""
    spec, cols = design.spec, design.columns
    ks = [*cols.K2, *(k for pair in cols.K3 for k in (pair[0], pair[1], sum(pair)))]
    return {
        "nhoa_gen": __version__, "name": design.name, "description": spec.description,
        "spec_file": Path(spec.path).name, "spec_sha256": spec.source_sha256,
        "precision": precision,
        "tool": {"nhoa_gen": __version__,
                 "casadi": ca.__version__},  # type: ignore[attr-defined]  # not in casadi's stubs
        "n": design.n, "m": design.m, "states": list(spec.states), "nbeta": len(spec.betas),
        "S1": list(cols.S1), "S2": [list(p) for p in cols.S2], "S3": [list(t) for t in cols.S3],
        "K2": list(cols.K2), "K3": [list(k) for k in cols.K3],
        "columns": [e.label for e in cols],
        "epsilon": design.epsilon, "gamma": design.gamma, "substeps": design.substeps,
        "kappa": spec.kappa, "potential_kind": kind_of(spec).describe(spec),
        "moves_with_target": kind_of(spec).moves_with_target,
        "target": list(spec.target), "x0": list(spec.x0),
        "intervals": interval_count(spec.duration, design.epsilon),
        "coefficients": spec.coefficients,
        "safeguard": {"mode": spec.safeguard.mode, "floor": spec.safeguard.floor,
                      "regrowth": spec.safeguard.regrowth, "margin": spec.safeguard.margin,
                      "u_max": (None if math.isinf(spec.safeguard.u_max)
                                else spec.safeguard.u_max),
                      "near_boundary": spec.safeguard.near_boundary},
        "pivot_tol": PRECISIONS[precision].pivot_tol, "max_k": max(ks, default=1),
        "parameters": dict(spec.parameters),
    }


def control_terms(design: Design) -> dict[str, list[dict[str, Any]]]:
    """The terms of eqs. cont/phi with their amplitudes and angular frequencies (0-based)."""
    eps = design.epsilon
    w = 2.0 * math.pi / eps
    out: dict[str, list[dict[str, Any]]] = {"S1": [], "S2": [], "S3": []}
    for kind, inputs, K, col in design.columns:
        if kind == "S1":
            out["S1"].append({"input": inputs[0] - 1, "col": col, "label": str(inputs[0])})
        elif kind == "S2":
            (j1, j2), (k,) = inputs, K
            out["S2"].append({"j1": j1 - 1, "j2": j2 - 1, "col": col, "K": k, "freq": k * w,
                              "amp": s2_amplitude(eps, k)})
        else:
            (l1, l2, l3), (K1, K2) = inputs, K
            out["S3"].append({"l1": l1 - 1, "l2": l2 - 1, "l3": l3 - 1, "col": col, "K1": K1,
                              "K2": K2, "freq1": K1 * w, "freq2": K2 * w,
                              "amp": s3_amplitude(eps, K1, K2)})
    return out


def stage_controls(design: Design, prec: Precision) -> dict[str, Any]:
    """What the integrator needs to evaluate the controls at its RK4 stage times.

    The stage times of every interval are ``tau_s = s h / 2``, ``s = 0 .. 2 SUBSTEPS``, where
    the phases of eq. phi are ``K w tau_s = 2 pi (K s) / (2 SUBSTEPS)``: one table of
    ``cos(2 pi j / (2 SUBSTEPS))``, ``j = 0 .. 2 SUBSTEPS - 1``, holds every sin and cos the
    integrator needs (``sin`` is the entry a quarter period earlier when ``2 SUBSTEPS`` is a
    multiple of 4, else a second table). The entries are correctly rounded to the precision
    (40 digits by mpmath, rounded to double and, for float, from double to float32).

    Returns the table literals, the trigonometric factors (one per distinct ``(cos|sin, K)``),
    the amplitudes held over the interval (``c[slot]``, computed once from ``a``) and, per input,
    the C expression of ``u_k`` at a stage.
    """
    import mpmath
    import numpy as np

    phases = 2 * design.substeps
    trigonometric = design.columns.oscillating
    with mpmath.workdps(40):
        def table(fn: Any) -> list[str]:
            out: list[str] = []
            for j in range(phases if trigonometric else 0):
                value = float(fn(mpmath.mpf(2 * j) / phases))
                if prec.name == "float":
                    value = float(np.float32(value))
                out.append(prec.literal(value))
            return out
        cos_table = table(mpmath.cospi)
        sin_table = None if phases % 4 == 0 else table(mpmath.sinpi)

    terms: list[list[str]] = [[] for _ in range(design.m)]
    factors: list[dict[str, Any]] = []
    amplitudes: list[dict[str, Any]] = []

    def factor(kind: str, K: int) -> str:
        name = f"{kind}{K}"
        if not any(f["name"] == name for f in factors):
            ks = "s" if K == 1 else f"{K} * s"
            if kind == "cos" or sin_table is not None:
                index = f"{ks} % PHASES" if K == 1 else f"({ks}) % PHASES"
            else:
                index = f"({ks} + PHASES - {phases // 4}) % PHASES"
            factors.append({"name": name, "kind": kind, "K": K, "index": index,
                            "table": "phase_sin" if kind == "sin" and sin_table else "phase_cos"})
        return name

    slot = 0
    for kind, inputs, K, col in design.columns:
        if kind == "S1":
            terms[inputs[0] - 1].append(f"a[{col}]")
        elif kind == "S2":                            # c[slot] = r sign(a), c[slot + 1] = r
            (j1, j2), (k,) = inputs, K
            amplitudes.append({"kind": "S2", "slot": slot, "col": col, "K": k, "j1": j1,
                               "j2": j2, "amp": s2_amplitude(design.epsilon, k)})
            terms[j1 - 1].append(f"c[{slot}] * {factor('cos', k)}")
            terms[j2 - 1].append(f"c[{slot + 1}] * {factor('sin', k)}")
            slot += 2
        else:                                         # c[slot] = c
            (l1, l2, l3), (K1, K2) = inputs, K
            amplitudes.append({"kind": "S3", "slot": slot, "col": col, "K1": K1, "K2": K2,
                               "l1": l1, "l2": l2, "l3": l3,
                               "amp": s3_amplitude(design.epsilon, K1, K2)})
            cos1, sin2 = factor("cos", K1), factor("sin", K2)
            terms[l1 - 1].append(f"c[{slot}] * {cos1}")
            terms[l2 - 1].append(f"c[{slot}] * {sin2}")
            terms[l3 - 1].append(f"c[{slot}] * {cos1} * {sin2}")
            slot += 1
    return {"phases": phases, "cos_table": cos_table, "sin_table": sin_table,
            "quarter": phases // 4 if sin_table is None else None,
            "factors": factors, "amplitudes": amplitudes, "slots": slot,
            "uses_a": bool(design.columns.S1),
            "inputs": [" + ".join(t) if t else prec.literal(0.0) for t in terms]}


def render(design: Design, precision: str = "double", *, backend: Backend = C,
           api: Api = C_API, lanes: int | None = None) -> dict[str, str]:
    """The whole package as ``{file name: text}``, byte-for-byte deterministic: the backend's
    files rendered from its templates, kernels printed by its printer; ``api`` is the table of
    :mod:`generator.codegen.api` it declares; ``lanes`` the lane count of
    ``<name>_simulate_lanes`` (default :data:`generator.codegen.lanes.DEFAULT_LANES`)."""
    prec = backend.precisions[precision]
    env = backend.environment(precision)
    p = design.name
    env.filters["expand"] = lambda text: text.format(p=p)   # the table's {p}: the package name
    printed = kernels(design, prec, backend)
    meta = manifest(design, precision)
    meta["ops"] = {name: k.ops for name, k in printed.items()}
    stage = stage_controls(design, prec)
    lane = lane_form.context(printed, stage, prec, lanes)
    meta["lanes"] = lane["count"]
    meta["lanes_vectorized"] = lane["vectorized"]
    meta["lanes_bit_for_bit"] = not lane["trig"]     # no lane_sin/lane_cos: the scalar batch's bits
    box = sampling_box(design.spec, design.symbolic)
    shown = meta | {key: SpecText(meta[key]) for key in SPEC_TEXT_FIELDS}
    context = {"m": shown, "kernels": printed, "controls": control_terms(design),
               "stage": stage, "lanes": lane, "p": p, "api": api,
               "sizes": {n: f"{p.upper()}_{n}" for n in LENGTHS},
               "omega": 2.0 * math.pi / design.epsilon,   # w of eq. phi, as control_terms's
               "P": p.upper(), "real": prec.ctype, "lit": prec.literal, "fn": prec.fn,
               "box_lo": [prec.literal(float(lo)) for lo, _ in box],
               "box_width": [prec.literal(float(hi - lo)) for lo, hi in box]}
    files = {out.format(p=p): env.get_template(tpl).render(context)
             for out, tpl in backend.files.items()}
    meta["package_sha256"] = hashlib.sha256(
        "".join(f"{name}\0{files[name]}\0" for name in sorted(files)).encode()).hexdigest()
    meta["files"] = sorted([*files, "manifest.json"])
    meta["build_products"] = backend.names(backend.build_products, p)
    files["manifest.json"] = json_text(meta, sort_keys=True) + "\n"
    return files
