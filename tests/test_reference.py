"""Properties of the sympy reference oracle on its own: the one-step property, integration,
imports."""
from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import generator
from generator.checks.reference import Reference, Settings
from generator.symbolic.designer import Design, free_samples, sampling_box

ROOT = Path(__file__).resolve().parents[1]
RIGID = ROOT / "examples" / "rigid_body.toml"
DISC = ROOT / "examples" / "rolling_disc.toml"

EPSILONS = (0.1, 0.03, 0.01, 0.003)
SUBSTEPS = 400
STATES = 12
SEED = 0


def states(design: Design) -> np.ndarray:
    """12 seeded free-space samples (x0 and the target dropped), checked to be non-degenerate."""
    spec = design.spec
    box = sampling_box(spec, design.symbolic)
    points = free_samples(spec, design.symbolic, box, STATES, seed=SEED)[2:]
    assert points.shape == (STATES, spec.n)
    ref = Reference(design)
    for x in points:
        assert ref.clearance(x) > 0
        assert np.linalg.norm(ref.grad_P(x)) > 1e-3          # not near a critical point of P
        assert np.linalg.cond(ref.fmatrix(x)) < 1e6            # F well conditioned
    return points


def one_step_slopes(design: Design, **changes: object) -> np.ndarray:
    """Per state: log-log slope of ||(x(eps) - x0)/eps + gamma grad P|| / ||gamma grad P||."""
    base = dataclasses.replace(Settings.of(design), substeps=SUBSTEPS, **changes)
    refs = [Reference(dataclasses.replace(base, epsilon=eps)) for eps in EPSILONS]
    slopes = []
    for x0 in states(design):
        errors = []
        for eps, ref in zip(EPSILONS, refs):
            expected = -ref.gamma * ref.grad_P(x0)
            mean_velocity = (ref.step(x0) - x0) / eps
            errors.append(np.linalg.norm(mean_velocity - expected) / np.linalg.norm(expected))
        assert np.all(np.isfinite(errors))
        slopes.append(np.polyfit(np.log(EPSILONS), np.log(errors), 1)[0])
    return np.array(slopes)


@pytest.fixture(scope="module")
def rigid() -> Design:
    return generator.design(generator.load_spec(RIGID))


@pytest.fixture(scope="module")
def disc() -> Design:
    return generator.design(generator.load_spec(DISC))


@pytest.fixture(scope="module")
def disc_slopes(disc: Design) -> dict[int, np.ndarray]:
    """Slopes of the disc with the paper's K12 = 1 (resonant,
    docs/paper-notes.md#rolling-disc) and with K12 = 2."""
    assert disc.columns.K2 == (1,) and disc.columns.K3 == ((3, 7),)
    return {1: one_step_slopes(disc), 2: one_step_slopes(disc, K2=(2,))}


# -- the one-step property (x(eps) - x0 = -eps gamma grad P + O(eps^(4/3))) -------------------
def test_one_step_rigid_body(rigid: Design) -> None:
    slopes = one_step_slopes(rigid)
    print(f"rigid body median slope {np.median(slopes):.3f}: {np.round(slopes, 2)}")
    assert np.median(slopes) >= 0.3


def test_one_step_rolling_disc_k12_2(disc_slopes: dict[int, np.ndarray]) -> None:
    print(f"rolling disc K12 = 2 median slope {np.median(disc_slopes[2]):.3f}")
    assert np.median(disc_slopes[2]) >= 0.25


def test_one_step_rolling_disc_resonance(disc_slopes: dict[int, np.ndarray]) -> None:
    print(f"rolling disc K12 = 1 median slope {np.median(disc_slopes[1]):.3f}")
    assert np.median(disc_slopes[1]) < np.median(disc_slopes[2])


# -- integration ---------------------------------------------------------------------------
def test_step_and_simulate(disc: Design) -> None:
    ref = Reference(disc)
    x0 = np.array(disc.spec.x0)
    x1 = ref.step(x0)
    assert x1.shape == (disc.spec.n,) and np.all(np.isfinite(x1))
    assert not np.array_equal(x1, x0)
    x1c, least = ref.step_with_clearance(x0)
    np.testing.assert_array_equal(x1c, x1)
    assert least <= min(ref.clearance(x0), ref.clearance(x1))
    path = ref.simulate(x0, 5)
    assert path.shape == (6, disc.spec.n)
    np.testing.assert_array_equal(path[0], x0)
    np.testing.assert_array_equal(path[1], x1)
    assert np.all(np.isfinite(path))


def test_substeps_override_and_plain_values(rigid: Design) -> None:
    a = Reference(rigid, substeps=400)
    c = rigid.columns
    b = Reference.from_values(rigid.spec, c.S1, c.S2, c.S3, c.K2, c.K3,
                              rigid.epsilon, rigid.gamma, 400)
    assert a.substeps == b.substeps == 400
    x0 = np.array(rigid.spec.x0) + 0.1
    np.testing.assert_array_equal(a.step(x0), b.step(x0))
    # RK4 has converged: 400 and 1600 substeps agree closely at the spec's eps.
    fine = Reference(rigid, substeps=1600).step(x0)
    assert np.linalg.norm(a.step(x0) - fine) <= 1e-6 * np.linalg.norm(a.step(x0) - x0)


def test_one_interval_zero_gradient_at_target(rigid: Design) -> None:
    """At the target grad P = 0, so a = 0, the controls vanish and the state does not move."""
    ref = Reference(rigid)
    target = np.array(rigid.spec.target)
    np.testing.assert_array_equal(ref.coefficients(target), np.zeros(3))
    np.testing.assert_array_equal(ref.step(target), target)


# -- independence from the CasADi side -----------------------------------------------------
def test_import_does_not_load_casadi() -> None:
    code = "import generator.checks.reference, sys; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_imports_only_the_plain_side() -> None:
    tree = ast.parse((ROOT / "generator" / "checks" / "reference.py").read_text())
    modules = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            modules.add("." * node.level + (node.module or ""))
            if node.level and not node.module:
                modules |= {"." + alias.name for alias in node.names}
    # the CasADi side: the symbolic design, its printer and anything built from it
    forbidden = {"casadi", "symbolic", "codegen", "runtime", "tools", "targets"}
    roots = {m.lstrip(".").removeprefix("generator.").split(".")[0] for m in modules}
    assert modules and not roots & forbidden, modules


# -- expressions at the reader's nesting limit ----------------------------------------------------
WORKSPACE = 'workspace = "12.25 - x1**2 - x2**2 - x3**2"'


def deepest(make) -> str:
    """The deepest expression ``make(levels)`` the reader accepts (one level more is refused)."""
    from generator.spec import expressions

    levels = 1
    while True:
        try:
            expressions.parse(make(levels + 1))
        except expressions.ExpressionError as exc:
            assert f"deeper than {expressions.MAX_DEPTH}" in str(exc)
            return make(levels)
        levels += 1


@pytest.mark.parametrize("make", [
    lambda k: "12.25 - x1**2 - x2**2 - x3**2 + 0.001*" + "sin(" * k + "x1" + ")" * k,
    lambda k: "12.25 - x1**2 - x2**2 - x3**2 + 0.001*x1" + "*(1+0.001*x1" * k + ")" * k,
], ids=["sin", "product"])
def test_the_reference_handles_the_deepest_expression_the_reader_accepts(tmp_path, make):
    """sympy's own recursion (free_symbols, diff, the assumptions) overflowed Python's default
    limit of 1000 frames at about half the reader's depth of 200: verify, run and
    `simulate --backend reference` died with a RecursionError. At the limit, the reference
    agrees with the C (CasADi-derived) over one interval, and the recursion limit is restored."""
    text = RIGID.read_text()
    assert WORKSPACE in text
    path = tmp_path / "deep.toml"
    path.write_text(text.replace(WORKSPACE, f'workspace = "{deepest(make)}"'))
    d = generator.design(generator.load_spec(path))
    before = sys.getrecursionlimit()
    ref = Reference(d)
    assert sys.getrecursionlimit() == before
    x0 = d.spec.x0
    c = generator.build(d).step(x0)
    r = ref.step(x0)
    assert np.linalg.norm(c - r) <= 1e-10 * np.linalg.norm(r), (c, r)
