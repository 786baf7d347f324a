"""The tolerances of target-test and the error measures they bound."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Machine epsilon (1 ULP at 1.0) of each precision.
UNIT = {"double": 2.0 ** -52, "float": 2.0 ** -23}

# Errors are relative to the largest component: max_i |t_i - h_i| / max_i |h_i| (for the
# clearance, which is a difference of O(1) terms, |t - h| / max(1, |h|)).
#
# Against the host build in the same precision. Host and target run the same C with IEEE 754
# binary32/binary64 arithmetic, round to nearest, no contraction (-ffp-contract=off on both;
# x86-64 SSE has no excess precision; libgcc's soft-float routines round correctly), and sqrt
# is correctly rounded in both libms. What differs is the libm: newlib's sin/cos/cbrt and
# glibc's each stay within about 1 ULP of the exact value, so they can disagree by 1-2 ULP. A
# single call (coefficients, control, potential) combines a handful of them (the S3 term
# c cos1 sin2 with c ~ cbrt(a): three; F of the rolling disc: cos and sin of x3, then an LU of
# condition ~2.6), so it differs by a few ULP of its terms. HOST_ULP = 16 ULP of the largest
# component allows for that and for the partial cancellation of terms in a sum u_k.
# (Measured: 0 for coefficients and potential where no libm call but sqrt is involved, at most
# 2 ULP for the controls.)
HOST_ULP = 16
# One interval is SUBSTEPS RK4 steps of 4 stages, each evaluating the controls: with
# SUBSTEPS = 100 up to ~1200 libm calls, each a possible 1-2 ULP difference in a control value.
# Independent differences add up like a random walk, sqrt(1200) ~ 35 ULP in the controls, and
# enter x through eps |f(x)| times the control error, which is at most of the size of x here:
# about 35 ULP relative, 2e-6 in float and 4e-15 in double. HOST_INTERVAL is 5 times that
# estimate in float (1e-5, an order below the reference bound 1e-4) and 50 times in double
# (2e-13, almost three orders below 1e-10). (Measured: about 4e-7 and 2e-15.)
HOST_INTERVAL = {"float": 1e-5, "double": 2e-13}
# Against the sympy/numpy reference (double, evaluated at exactly the target's inputs): the
# bounds of tests/test_bindings.py. Double: coefficients and controls 1e-12, an interval
# 1e-10. Float: 1e-4 for everything, the float interval bound justified there (random walk of
# ~1.6e4 float roundings per interval ~ 8e-6, times ~10); a single call is far inside it.
REFERENCE_SINGLE = {"double": 1e-12, "float": 1e-4}
REFERENCE_INTERVAL = {"double": 1e-10, "float": 1e-4}

QUANTITIES = ("coefficients", "control", "potential", "step", "step_clearance")
SINGLE = ("coefficients", "control", "potential")


def bounds(precision: str) -> dict[str, dict[str, float]]:
    """The tolerance of each quantity, against the host build and against the reference."""
    single = HOST_ULP * UNIT[precision]
    return {
        "host": {q: single if q in SINGLE else HOST_INTERVAL[precision] for q in QUANTITIES},
        "reference": {q: REFERENCE_SINGLE[precision] if q in SINGLE
                      else REFERENCE_INTERVAL[precision] for q in QUANTITIES},
    }



def rel_err(got: Any, expected: Any) -> float:
    got, expected = np.asarray(got, float), np.asarray(expected, float)
    if not np.all(np.isfinite(got)):
        return math.inf
    scale = float(np.max(np.abs(expected)))
    diff = float(np.max(np.abs(got - expected)))
    return diff / scale if scale > 0 else diff


def clearance_err(got: float, expected: float) -> float:
    if not math.isfinite(got):
        return math.inf
    return abs(got - expected) / max(1.0, abs(expected))

