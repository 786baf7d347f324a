"""The potential registry is the only seam a new kind needs: a kind registered here, in the
test, is read, designed, derived by the reference and described by the report and the manifest
without any other change."""
from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import generator
from generator.checks.reference import Reference
from generator.codegen.package import manifest
from generator.spec import potentials
from generator.spec.potentials import Inputs, Kind
from generator.spec.reader import SpecError
from generator.tools import report

ROOT = Path(__file__).resolve().parents[1]
RIGID = (ROOT / "examples" / "rigid_body.toml").read_text()
NAV_LINE = "kappa = 2 "
SCALE = 3.0


def _scaled_casadi(spec: Any, i: Inputs) -> Any:
    """s |x - x*|^2 / (|x - x*|^2 + prod beta_j), written here without the registry's code."""
    import casadi as ca

    d2 = ca.sumsqr(i.x - ca.DM(list(spec.target)))
    prod = i.betas[0]
    for beta in i.betas[1:]:
        prod = prod * beta
    return spec.potential.values["scale"] * d2 / (d2 + prod)


def _scaled_sympy(spec: Any, i: Inputs) -> Any:
    import sympy

    d2 = sum(((xi - i.number(t)) ** 2 for xi, t in zip(i.x, spec.target)), sympy.Integer(0))
    return i.number(spec.potential.values["scale"]) * d2 / (d2 + sympy.Mul(*i.betas))


SCALED = Kind(
    name="scaled", keys=frozenset({"scale"}),
    read=lambda reader, nav, names: {"scale": reader.positive(nav["scale"], "navigation.scale")},
    casadi=_scaled_casadi, sympy=_scaled_sympy,
    describe=lambda spec: ("a scaled kappa = 1 navigation function, "
                           f"s = {spec.potential.values['scale']:g}"),
    navigation_function=False)


@pytest.fixture
def scaled(monkeypatch: pytest.MonkeyPatch) -> Iterator[Kind]:
    monkeypatch.setitem(potentials.KINDS, SCALED.name, SCALED)
    yield SCALED


def write(tmp_path: Path, navigation: str) -> Path:
    assert RIGID.count(NAV_LINE) == 1
    path = tmp_path / "spec.toml"
    path.write_text(RIGID.replace(NAV_LINE, navigation + "\n" + NAV_LINE))
    return path


def test_an_unregistered_kind_is_an_unknown_key(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match=r"navigation\.scale: unknown key"):
        generator.load_spec(write(tmp_path, f"scale = {SCALE}"))


def test_the_reader_validates_a_registered_kind(tmp_path: Path, scaled: Kind) -> None:
    spec = generator.load_spec(write(tmp_path, f"scale = {SCALE}"))
    assert (spec.potential.kind, dict(spec.potential.values)) == ("scaled", {"scale": SCALE})
    with pytest.raises(SpecError, match=r"navigation\.scale: must be positive"):
        generator.load_spec(write(tmp_path, "scale = -1"))
    with pytest.raises(SpecError, match=r"navigation\.scale: cannot be combined with "
                                        r"navigation\.potential"):
        generator.load_spec(write(tmp_path, f'potential = "x1^2"\nscale = {SCALE}'))


def test_design_reference_report_and_manifest_take_a_registered_kind(tmp_path: Path,
                                                                    scaled: Kind) -> None:
    spec = generator.load_spec(write(tmp_path, f"scale = {SCALE}"))
    design = generator.design(spec)
    ref = Reference(design)
    # The kappa = 1 navigation function of the same spec, built by the registry's own entry.
    plain = generator.design(dataclasses.replace(
        spec, kappa=1.0, potential=potentials.Potential("navigation", {})))
    rng = np.random.default_rng(3)
    points = np.asarray(spec.x0) + 0.05 * rng.standard_normal((20, spec.n))
    for x in points:
        assert design.potential(x) == pytest.approx(SCALE * plain.potential(x), rel=1e-13)
        assert ref.potential(x) == pytest.approx(design.potential(x), rel=1e-12)
        assert np.allclose(ref.grad_P(x), design.grad_P(x), rtol=1e-12, atol=1e-14)
    line = "a scaled kappa = 1 navigation function, s = 3"
    assert manifest(design, "double")["potential_kind"] == line
    traj = SimpleNamespace(x=np.array([spec.x0]), t=np.array([0.0]), intervals=0, requested=0,
                           status="OK", min_clearance=1.0, code=0, steps=None)
    text = report.markdown(design, SimpleNamespace(checks=[]), traj,
                           SimpleNamespace(summary=list), {}, [])
    assert f"- potential: {line}\n" in text


def test_the_sweep_refuses_to_vary_a_registered_kinds_key(tmp_path: Path, scaled: Kind) -> None:
    from generator.tools.sweep import SweepError, parse_vary

    design = generator.design(generator.load_spec(write(tmp_path, f"scale = {SCALE}")))
    with pytest.raises(SweepError, match=r"--vary: scale changes the compiled package"):
        parse_vary("scale=1:2:2", design)
    assert parse_vary("gamma=0.25", design)[0].gamma == 0.25
