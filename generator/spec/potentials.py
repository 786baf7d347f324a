"""The potential kinds: one entry per kind, the only place that knows what a kind is.

Each :class:`Kind` holds the ``[navigation]`` keys it reads and how it validates them, its
formula twice (CasADi SX for the design, sympy for the independent reference) and its one-line
description (manifest, package README, report). Everything else asks the registry: the spec
reader, :mod:`generator.symbolic.designer`, :mod:`generator.checks.reference`, diagnose, the
report and the sweep. A new kind is one new entry in :data:`KINDS` (plus its tests).

CasADi and sympy are imported inside the builders only, so that the reference, which must not
import CasADi, can read this module.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from . import expressions

if TYPE_CHECKING:
    from .reader import Spec, SpecError


class Validator(Protocol):
    """What a kind's ``read`` may use of the spec reader (errors name file and field)."""

    def expression(self, value: Any, field: str, names: set[str]) -> str: ...

    def positive(self, value: Any, field: str) -> float: ...

    def fail(self, field: str, message: str) -> SpecError: ...


@dataclass(frozen=True)
class Inputs:
    """What a builder gets, in one algebra (CasADi SX or sympy)."""

    x: Any                            # the state: an SX column or a sympy Matrix
    target: Any                       # the target x*: an SX column (the C's runtime input) or
                                      # sympy numbers (the reference, built per target)
    betas: Sequence[Any]              # beta_0 (workspace), then the obstacles' beta_j
    expr: Callable[[str], Any]        # a spec text in this algebra (states and parameters bound)
    number: Callable[[float], Any]    # a spec number in this algebra (sympy: exact)


Builder = Callable[["Spec", Inputs], Any]


@dataclass(frozen=True)
class Kind:
    """One potential kind."""

    name: str
    keys: frozenset[str]              # the [navigation] keys it reads; any of them selects it
    read: Callable[[Validator, Mapping[str, Any], set[str]], dict[str, Any]]
    casadi: Builder                   # P(x) in CasADi SX
    sympy: Builder                    # P(x) in sympy, for the reference
    describe: Callable[[Spec], str]  # one line: manifest, package README and report
    navigation_function: bool         # P = 1 on the free space's boundary, shaped by kappa
    moves_with_target: bool = False   # P reads Inputs.target (its minimum moves with x*): only
                                      # such a kind can follow waypoints or a runtime target


@dataclass(frozen=True)
class Potential:
    """The spec's choice: a kind's name and the validated values of its keys."""

    kind: str
    values: Mapping[str, Any]

    @property
    def entry(self) -> Kind:
        return KINDS[self.kind]


# -- the navigation function of eq. p_nav (the default: no key selects it) ----------------------
def _navigation_casadi(spec: Spec, i: Inputs) -> Any:
    """Eq. ``p_nav``: ``P = d^2 / (d^(2 kappa) + prod_j beta_j)^(1/kappa)``, ``d = |x - x*|``."""
    import casadi as ca

    d2 = ca.sumsqr(i.x - i.target)
    prod = i.betas[0]
    for beta in i.betas[1:]:
        prod = prod * beta
    return d2 / (d2 ** spec.kappa + prod) ** (1.0 / spec.kappa)


def _navigation_sympy(spec: Spec, i: Inputs) -> Any:
    """Eq. ``p_nav`` with general kappa, in exact sympy numbers."""
    import sympy

    k = i.number(spec.kappa)
    d2 = sum(((xi - ti) ** 2 for xi, ti in zip(i.x, i.target)), sympy.Integer(0))
    return d2 / (d2 ** k + sympy.Mul(*i.betas)) ** (1 / k)


NAVIGATION = Kind(
    name="navigation", keys=frozenset(),
    read=lambda reader, nav, names: {},
    casadi=_navigation_casadi, sympy=_navigation_sympy,
    describe=lambda spec: f"the navigation function of eq. p_nav with kappa = {spec.kappa:g}",
    navigation_function=True, moves_with_target=True)


# -- a custom expression: navigation.potential = "..." ------------------------------------------
# It is written in the states and parameters only, so it does not move with the target: the
# target argument of the generated C does not change it, and waypoints are refused.
def _custom(spec: Spec, i: Inputs) -> Any:
    return i.expr(spec.potential.values["potential"])


CUSTOM = Kind(
    name="custom", keys=frozenset({"potential"}),
    read=lambda reader, nav, names: {
        "potential": reader.expression(nav["potential"], "navigation.potential", names)},
    casadi=_custom, sympy=_custom,
    describe=lambda spec: "the custom potential " + expressions.canonical(   # from the tree
        expressions.parse(spec.potential.values["potential"])),
    navigation_function=False, moves_with_target=False)


KINDS: dict[str, Kind] = {kind.name: kind for kind in (NAVIGATION, CUSTOM)}
DEFAULT = NAVIGATION.name


def keys() -> frozenset[str]:
    """Every [navigation] key some kind reads."""
    return frozenset(key for kind in KINDS.values() for key in kind.keys)


def read(reader: Validator, nav: Mapping[str, Any], names: set[str]) -> Potential:
    """The kind the table's keys select (the default when none does) and its validated values."""
    chosen = [kind for kind in KINDS.values() if kind.keys & nav.keys()]
    if len(chosen) > 1:
        a, b = (min(kind.keys & nav.keys()) for kind in chosen[:2])
        raise reader.fail(f"navigation.{b}", f"cannot be combined with navigation.{a} "
                                             f"(one potential per spec)")
    kind = chosen[0] if chosen else KINDS[DEFAULT]
    return Potential(kind=kind.name, values=kind.read(reader, nav, names))


def kind_of(spec: Spec) -> Kind:
    """The registry entry of a spec's potential."""
    return spec.potential.entry
