"""``<name>_control_interval(tau, eps, a, u)`` (issue 14, section 1's leftover): the controls of an
interval of any length eps, so that a plant driven by the safe step's reports can apply its
shortened intervals (``<name>_control`` covers eps = EPSILON only). Checked against the sympy
reference's controls at that eps (eqs. cont/phi, independent) and by driving a model of the
plant through a safe step's report."""
from __future__ import annotations

import math

import numpy as np
import pytest

from generator.checks.reference import Reference
from generator.runtime import bindings
from generator.tools.sweep import sample_starts

SENTINEL = 12345.0


@pytest.fixture(scope="module")
def built(designs):
    return {name: (d, bindings.build(d), Reference(d)) for name, d in designs.items()}


def call(ctl, tau, eps, a):
    u = np.full(ctl.m, SENTINEL, ctl.dtype)
    fn = getattr(ctl.lib, f"{ctl.name}_control_interval")
    xs = np.array(a, ctl.dtype)
    status = fn(tau, eps, ctl.ffi.from_buffer(f"{ctl.name}_real[]", xs),
                ctl.ffi.from_buffer(f"{ctl.name}_real[]", u))
    return status, u.astype(float)


@pytest.mark.parametrize("name", ["rigid_body", "rolling_disc"])
def test_the_controls_of_a_shortened_interval_are_the_references(built, name):
    design, ctl, ref = built[name]
    for x in sample_starts(design, 5, seed=6):
        a = ctl.coefficients(x) * 0.3
        for k in (0, 1, 3, 7):
            eps = design.epsilon * 2.0 ** -k
            taus = eps * np.array([0.0, 0.1, 0.37, 0.5, 0.9, 1.0])
            want = ref.controls(taus, a, epsilon=eps)
            for tau, w in zip(taus, want):
                status, u = call(ctl, tau, eps, a)
                assert status == bindings.OK
                assert np.allclose(u, w, rtol=1e-11, atol=1e-11 * np.max(np.abs(w))), (k, tau)


@pytest.mark.parametrize("name", ["rigid_body", "rolling_disc"])
def test_at_the_package_eps_it_is_control(built, name):
    design, ctl, _ = built[name]
    a = ctl.coefficients(sample_starts(design, 1, seed=2)[0])
    for tau in design.epsilon * np.array([0.0, 0.2, 0.6, 1.0]):
        status, u = call(ctl, tau, design.epsilon, a)
        assert status == bindings.OK
        assert np.allclose(u, ctl.control(tau, a), rtol=1e-13, atol=1e-13)


def test_a_plant_driven_by_the_safe_step_reports_follows_the_prediction(built):
    """RK4 on the dynamics with u = control_interval(tau, report.epsilon, report.a) over the
    reported interval ends where the safe step's own prediction ended, for shortened intervals
    too (the rigid body near an obstacle shortens them)."""
    design, ctl, ref = built["rigid_body"]
    substeps = design.substeps
    shortened = 0
    for x in sample_starts(design, 40, seed=9):
        y, level, streak, status, r = ctl.safe_step(x)
        if status != bindings.OK or r["kind"] != 0:
            continue
        eps, a = r["epsilon"], r["a"]
        shortened += eps < design.epsilon
        h = eps / substeps
        z = np.array(x, float)
        for s in range(substeps):
            t0 = s * h
            u0, um, u1 = (call(ctl, min(t, eps), eps, a)[1] for t in (t0, t0 + h / 2, t0 + h))
            k1 = ref.dynamics(z, u0)
            k2 = ref.dynamics(z + h / 2 * k1, um)
            k3 = ref.dynamics(z + h / 2 * k2, um)
            k4 = ref.dynamics(z + h * k3, u1)
            z = z + h / 6 * (k1 + 2 * (k2 + k3) + k4)
        assert np.allclose(z, y, rtol=1e-9, atol=1e-10), (eps, z, y)
    assert shortened > 0


def test_control_interval_codes(built):
    design, ctl, _ = built["rolling_disc"]
    a = np.zeros(design.n)
    eps = design.epsilon / 4
    assert call(ctl, eps * 1.0000001, eps, a)[0] == bindings.TAU_OUT_OF_RANGE
    assert call(ctl, -1e-9, eps, a)[0] == bindings.TAU_OUT_OF_RANGE
    for bad in (0.0, -eps):
        status, u = call(ctl, 0.0, bad, a)
        assert status == bindings.BAD_ARGUMENT and np.all(u == SENTINEL)
    for tau, e, aa in ((math.nan, eps, a), (0.0, math.inf, a), (0.0, math.nan, a),
                       (0.0, eps, [math.nan] + [0.0] * (design.n - 1))):
        status, u = call(ctl, tau, e, aa)
        assert status == bindings.NONFINITE_INPUT and np.all(u == SENTINEL)
    fn = getattr(ctl.lib, f"{ctl.name}_control_interval")
    buf = ctl.ffi.from_buffer(f"{ctl.name}_real[]", np.zeros(design.m))
    assert fn(0.0, eps, ctl.ffi.NULL, buf) == bindings.BAD_ARGUMENT
