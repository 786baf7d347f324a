"""The lane form of the host simulator (``<name>_simulate_lanes``, issue 16): the integrator's
kernels in structure-of-arrays form and the controls over a lane vector.

The lane kernels are the scalar kernels of :func:`generator.codegen.package.kernels` rewritten by
:func:`generator.codegen.printer.lane_kernel` (same statements, same order, per lane), so each
lane computes bit for bit what the scalar integrator computes.
"""
from __future__ import annotations

import re
from typing import Any

from .printer import Kernel, Precision, lane_kernel

#: the lane count by precision: a 512-bit vector (AVX-512) of doubles or floats (16 doubles ran
#: the rigid body's batch 4-9 % faster, the disc's 3 % (plain) and 18 % (safe step) slower:
#: benchmarks/RESULTS.md)
DEFAULT_LANES = {"double": 8, "float": 16}
#: the lane counts offered (``nhoa-gen generate --lanes``)
LANE_RANGE = range(1, 65)
#: the kernels the lanes integrate with (every substep), and those of a(x) and P (every interval)
LANE_KERNELS = ("dynamics", "betas")
ORIGIN_KERNELS = ("fmatrix", "grad_P", "descent", "potential")
#: <math.h> calls a compiler cannot vectorize in portable C (no vector libm without
#: -ffast-math): a lane kernel that makes them runs them lane by lane. Not sin and cos: the lane
#: kernels call lane_sin/lane_cos (``templates/c/_sincos.j2``) instead, libm only where exact
SCALAR_CALLS = re.compile(r"\b(tan|asin|acos|atan|atan2|exp|log|pow|sinh|cosh|tanh|cbrt)f?\(|"
                          r"(?<!exact \? )\b(sin|cos)f?\(")   # a sin/cos lane_kernel() left as is


def lane_count(precision: Precision, lanes: int | None) -> int:
    """``lanes``, or the precision's default; ValueError outside :data:`LANE_RANGE`."""
    count = DEFAULT_LANES[precision.name] if lanes is None else lanes
    if count not in LANE_RANGE:
        raise ValueError(f"lanes must be in 1 .. {LANE_RANGE[-1]}, got {count}")
    return count


def context(kernels: dict[str, Kernel], stage: dict[str, Any], precision: Precision,
            lanes: int | None) -> dict[str, Any]:
    """What ``lanes.c.j2`` needs: the lane count, the lane kernels, whether they vectorize
    (no :data:`SCALAR_CALLS`: the rolling disc's sin and cos do, as lane_sin/lane_cos), whether
    some kernel calls lane_sin/lane_cos (``trig``: ``_sincos.j2`` is included) and, per input,
    the C expression of ``u_k`` of one lane (``a[i][l]``, ``c[slot][l]``; the trigonometric
    factors of the controls are the same in every lane). Without ``trig`` every lane computes
    the scalar batch's arithmetic (the same statements and calls), so the outcomes are equal bit
    for bit (the fuzz harness checks it)."""
    per_lane = re.compile(r"\b([ac])\[(\d+)\]")
    printed = {name: lane_kernel(kernels[name]) for name in LANE_KERNELS + ORIGIN_KERNELS}
    return {"count": lane_count(precision, lanes), "kernels": printed,
            "vectorized": not any(SCALAR_CALLS.search(line) for name in LANE_KERNELS
                                  for line in printed[name].lines),
            "trig": any(kernel.trig for kernel in printed.values()),
            "inputs": [per_lane.sub(r"\1[\2][l]", expr) for expr in stage["inputs"]]}
