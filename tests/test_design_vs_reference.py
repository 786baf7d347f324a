"""The CasADi design against the sympy reference oracle, and both against the closed
forms of docs/paper-notes.md#how-each-correction-was-checked."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import generator
from generator.checks.reference import Reference
from generator.spec.potentials import Potential
from generator.symbolic.designer import free_samples, sampling_box

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {name: ROOT / "examples" / f"{name}.toml" for name in ("rigid_body", "rolling_disc")}
POINTS = 200
TOL = 1e-12
TINY = 1e-300


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Norm-wise relative error ||a - b|| / ||b||."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), TINY))


class Case:
    def __init__(self, name: str) -> None:
        self.name = name
        self.spec = generator.load_spec(EXAMPLES[name])
        self.design = generator.design(self.spec)
        self.ref = Reference(self.design)
        box = sampling_box(self.spec, self.design.symbolic)
        # Rows 0 and 1 are x0 and the target; the rest are uniform free-space samples.
        self.points = free_samples(self.spec, self.design.symbolic, box, POINTS, seed=7)[2:]
        assert self.points.shape == (POINTS, self.spec.n)


@pytest.fixture(scope="module", params=sorted(EXAMPLES))
def case(request: pytest.FixtureRequest) -> Case:
    return Case(request.param)


@pytest.fixture(scope="module")
def rigid() -> Case:
    return Case("rigid_body")


@pytest.fixture(scope="module")
def disc() -> Case:
    return Case("rolling_disc")


# -- design vs reference --------------------------------------------------------------------
def test_reference_takes_the_design_values(case: Case) -> None:
    d, r = case.design, case.ref
    c = d.columns
    assert (r.S1, r.S2, r.S3, r.K2, r.K3) == (c.S1, c.S2, c.S3, c.K2, c.K3)
    assert (r.epsilon, r.gamma, r.substeps) == (d.epsilon, d.gamma, d.substeps)
    assert Reference(d, substeps=400).substeps == 400


def test_fmatrix_grad_and_coefficients_agree(case: Case) -> None:
    worst = {"F": 0.0, "grad_P": 0.0, "a": 0.0, "P": 0.0, "betas": 0.0}
    for x in case.points:
        worst["F"] = max(worst["F"], rel(case.ref.fmatrix(x), case.design.fmatrix(x)))
        worst["grad_P"] = max(worst["grad_P"], rel(case.ref.grad_P(x), case.design.grad_P(x)))
        worst["a"] = max(worst["a"], rel(case.ref.coefficients(x), case.design.coefficients(x)))
        worst["P"] = max(worst["P"], rel([case.ref.potential(x)], [case.design.potential(x)]))
        betas = np.array(case.design.symbolic.betas_fun(x), dtype=float).ravel()
        worst["betas"] = max(worst["betas"], rel(case.ref.betas(x), betas))
        assert case.ref.clearance(x) == pytest.approx(case.design.min_beta(x), rel=TOL)
    assert all(v <= TOL for v in worst.values()), worst


def test_dynamics_agree(case: Case) -> None:
    rng = np.random.default_rng(3)
    for x in case.points[:50]:
        u = rng.normal(size=case.spec.m)
        expected = np.array(case.design.symbolic.dynamics_fun(x, u), dtype=float).ravel()
        assert rel(case.ref.dynamics(x, u), expected) <= TOL


def test_controls_agree(case: Case) -> None:
    eps = case.design.epsilon
    taus = [0.0, 0.137 * eps, 0.25 * eps, 0.5 * eps, 0.91 * eps]
    worst = 0.0
    for x in case.points:
        a = case.design.coefficients(x)
        for tau in taus:
            worst = max(worst, rel(case.ref.control(tau, a), case.design.control(tau, a)))
    assert worst <= TOL


def test_controls_vectorised_match_scalar(case: Case) -> None:
    a = case.ref.coefficients(case.points[0])
    taus = np.linspace(0.0, case.ref.epsilon, 7, endpoint=False)
    rows = case.ref.controls(taus, a)
    assert rows.shape == (7, case.spec.m)
    for tau, row in zip(taus, rows):
        np.testing.assert_array_equal(row, case.ref.control(tau, a))


# -- closed forms (docs/paper-notes.md) ----------------------------------------------------------
def rigid_F(x: np.ndarray) -> np.ndarray:
    """docs/paper-notes.md#example-rigid-body: columns f1, f2, [[f1, f2], f1] = (0, 0, -2)."""
    x1, x2, _ = x
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-x2 ** 2, x1 ** 2, -2.0]])


def disc_F(x: np.ndarray) -> np.ndarray:
    """docs/paper-notes.md#example-rolling-disc: columns f1, f2, [f1, f2], [[f1, f2], f2]."""
    s, c = np.sin(x[2]), np.cos(x[2])
    cols = [(c, s, 0.0, 1.0), (0.0, 0.0, 1.0, 0.0), (s, -c, 0.0, 0.0), (-c, -s, 0.0, 0.0)]
    return np.array(cols).T


def test_rigid_body_fmatrix_closed_form(rigid: Case) -> None:
    for x in rigid.points:
        assert rel(rigid.ref.fmatrix(x), rigid_F(x)) <= TOL
        assert rel(rigid.design.fmatrix(x), rigid_F(x)) <= TOL


def test_rolling_disc_fmatrix_closed_form(disc: Case) -> None:
    for x in disc.points:
        assert rel(disc.ref.fmatrix(x), disc_F(x)) <= TOL
        assert rel(disc.design.fmatrix(x), disc_F(x)) <= TOL


def test_rigid_body_coefficients_closed_form(rigid: Case) -> None:
    gamma = rigid.ref.gamma
    for x in rigid.points:
        x1, x2, _ = x
        g = rigid.ref.grad_P(x)
        expected = np.array([-gamma * g[0], -gamma * g[1],
                             gamma / 2 * (x2 ** 2 * g[0] - x1 ** 2 * g[1] + g[2])])
        assert rel(rigid.ref.coefficients(x), expected) <= TOL


def test_rolling_disc_coefficients_closed_form(disc: Case) -> None:
    gamma = disc.ref.gamma
    for x in disc.points:
        s, c = np.sin(x[2]), np.cos(x[2])
        g = disc.ref.grad_P(x)
        expected = np.array([-gamma * g[3], -gamma * g[2], -gamma * (s * g[0] - c * g[1]),
                             gamma * (c * g[0] + s * g[1] - g[3])])
        assert rel(disc.ref.coefficients(x), expected) <= TOL


# -- other potentials: general kappa of eq. p_nav, a custom potential with a parameter ----------
@pytest.mark.parametrize("changes", [
    {"kappa": 1.5},
    {"kappa": 3.0},
    {"potential": Potential("custom",
                            {"potential": "q*(x1 - 1)**2 + sin(x2)*x3 + abs(x1*x2)^1.5/3"}),
     "parameters": {"q": 0.3}},
], ids=["kappa=1.5", "kappa=3", "custom"])
def test_other_potentials_agree(rigid: Case, changes: dict) -> None:
    """Rigid body only: on the flat disc with kappa = 3 (P ~ 1, |grad P| ~ 1e-4) both sides
    lose digits to cancellation and differ by ~3e-12, each ~1e-12 from a 50-digit evaluation."""
    spec = dataclasses.replace(rigid.spec, **changes)
    design = generator.design(spec)
    ref = Reference(design)
    for x in rigid.points[:50]:
        assert rel([ref.potential(x)], [design.potential(x)]) <= TOL
        assert rel(ref.grad_P(x), design.grad_P(x)) <= TOL
        assert rel(ref.coefficients(x), design.coefficients(x)) <= TOL
