"""The target x* as a runtime input of the generated C (issue 14, section 2).

With another target T the C's P, grad P (through both coefficient rules) and coefficients equal
the sympy reference built for T (``diagnose.with_target`` rebuilds the design per target; the
reference derives P from the spec's text with T as exact numbers), and one compiled package
serves two targets without regeneration. With the spec's target everything is as before: the
bit-for-bit tests of ``test_safe_step`` and ``test_status`` hold that.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import generator
from generator.checks import diagnose
from generator.checks.reference import Reference
from generator.runtime import bindings
from generator.tools.sweep import sample_starts

# Targets in the free space, away from the spec's: the disc's escape waypoint of issue 14 and
# a free point of the rigid body's workspace.
TARGETS = {"rolling_disc": (1.2, 2.6, 0.0, math.pi / 4), "rigid_body": (1.0, -1.0, 0.5)}
TOL = 1e-9       # relative, double precision against the sympy reference


def rel(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(1e-300, float(np.max(np.abs(b)))))


@pytest.fixture(scope="module")
def built(designs):
    return {name: bindings.build(d) for name, d in designs.items()}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_p_grad_p_and_coefficients_follow_the_target(name, designs, built):
    design, ctl, T = designs[name], built[name], TARGETS[name]
    assert design.min_beta(T) > 0
    ref = Reference(diagnose.with_target(design, T))
    spec_ref = Reference(design)
    gamma = design.gamma
    for x in sample_starts(design, 25, seed=3):
        P, clearance = ctl.potential(x, T)
        assert rel([P], [ref.potential(x)]) < TOL and clearance == ctl.potential(x)[1]
        assert abs(P - spec_ref.potential(x)) > 1e-6 * abs(P)       # the target did change P
        F, g = ref.fmatrix(x), ref.grad_P(x)
        transpose, _ = ctl.coefficients_rule(x, "transpose", target=T)    # -gamma F^T grad P
        assert rel(transpose, -gamma * F.T @ g) < TOL
        inverse = ctl.coefficients(x, target=T)                          # -gamma F^-1 grad P
        assert rel(inverse, ref.coefficients(x, rule="inverse")) < 1e-7
        assert np.array_equal(ctl.coefficients(x), ctl.coefficients(x, design.spec.target))


def test_the_default_target_is_the_spec_target(built, designs):
    for name, ctl in built.items():
        table = list(getattr(ctl.lib, f"{name}_target"))
        assert table == list(designs[name].spec.target)


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_one_package_serves_two_targets(name, designs, built):
    """The same compiled controller, without regeneration, drives one start to the spec's
    target and to T: each run ends near its own target, and P at T is 0 only at T."""
    design, ctl = designs[name], built[name]
    T, own = np.array(TARGETS[name]), np.array(design.spec.target)
    start = sample_starts(design, 1, seed=11)[0]
    horizon = int(design.spec.duration / design.epsilon)
    ends = {}
    for label, goal in (("spec", own), ("T", T)):
        out = ctl.simulate_batch(start[None, :], horizon, target=goal, tolerance=1e-3)
        ends[label] = out
    for label, goal, other in (("spec", own, T), ("T", T, own)):
        x = ends[label]["x"][0]
        assert ends[label]["first_within"][0] >= 0, label
        assert np.linalg.norm(x - goal) < 1e-3 < np.linalg.norm(x - other), label
    assert ctl.potential(T, T)[0] == 0.0 and ctl.potential(own, T)[0] > 0


def test_simulate_and_the_batch_agree_for_another_target(rolling_disc, built):
    """<name>_simulate towards T is bit for bit the batch's trajectory towards T (the batch
    uses params->target for P), as it is for the spec's target."""
    ctl, T = built["rolling_disc"], TARGETS["rolling_disc"]
    start = sample_starts(rolling_disc, 1, seed=2)[0]
    out = ctl.simulate_batch(start[None, :], 40, target=T)     # to the time 40 eps
    done = int(out["completed"][0])
    assert out["status"][0] == bindings.OK and done >= 40
    traj, _, completed, status = ctl.run(start, done, target=T)
    assert (status, completed) == (bindings.OK, done)
    assert np.array_equal(out["x"][0], traj[-1])
    other, _, _, _ = ctl.run(start, done)                           # the spec's target
    assert not np.array_equal(other[-1], traj[-1])


def test_a_custom_potential_does_not_move_with_the_target(designs):
    from generator.spec import potentials
    spec = designs["rolling_disc"].spec
    text = "(x1 - 1) * (x1 - 1) + x2 * x2 + x3 * x3 + x4 * x4"
    custom = potentials.Potential("custom", {"potential": text})
    design = generator.design(dataclasses.replace(spec, potential=custom))
    assert not potentials.kind_of(design.spec).moves_with_target
    assert potentials.NAVIGATION.moves_with_target
    ctl = bindings.build(design)
    x, T = sample_starts(design, 1, seed=4)[0], TARGETS["rolling_disc"]
    assert ctl.potential(x, T) == ctl.potential(x)
    assert np.array_equal(ctl.coefficients(x, T), ctl.coefficients(x))
