"""The design: everything the controller needs, derived symbolically from a spec with CasADi.

``design(spec)`` builds the vector fields, chooses the index sets and frequencies the spec
leaves out, builds F(x) (eq. ``fmatrix``), the potential and its gradient and the controls
(eqs. ``cont``/``phi``), and checks the rank condition over sampled free space.
"""
from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import casadi as ca
import numpy as np

from . import brackets
from ..spec import expressions
from . import freespace
from . import frequencies
from . import resonance
from .columns import Columns, index_sets
from .controls import controls
from .lie import SINGULAR, fmatrix
from ..spec.potentials import Inputs, kind_of
from .potentials import gradient
from .resonance import ResonanceReport
from ..spec.reader import (EPSILON_RANGE, MAX_GAMMA, MAX_SUBSTEPS, Spec, SpecError, _Reader,
                           duration_error)

MAX_INPUT_NODES = 200_000        # SX nodes of the fields, and of the betas, as the spec writes them
SAMPLING_BUDGET = 1_000_000_000  # beta nodes evaluated while sampling the free space: draws

#: Numbers are CasADi DM, so that constant arithmetic follows IEEE (1/0 = inf, (-8)**(1/3) =
#: nan) instead of raising or turning complex as Python floats do; F(x) then fails the
#: finiteness checks of :func:`design` with a SpecError.
CASADI = expressions.Backend(
    number=ca.DM,
    constants={"pi": ca.DM(np.pi), "e": ca.DM(np.e)},
    functions={
        "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos,
        "atan": ca.atan, "atan2": ca.atan2, "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh,
        "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "abs": ca.fabs,
    },
)


@dataclass(frozen=True)
class RankReport:
    """The rank condition over sampled free space (``alpha`` bounds ||F^-1||, Theorem 1)."""

    ok: bool
    samples: int
    min_singular_value: float
    alpha: float
    worst_point: tuple[float, ...]
    box: tuple[tuple[float, float], ...]
    det_changes_sign: bool = False   # F must then be singular between samples (if D is connected)


@dataclass(frozen=True)
class Symbolic:
    """The CasADi side of a design: SX expressions and the Functions built from them, on the
    spec's :class:`Geometry` (the states ``x``, the fields and the betas, built once).

    ``P_of``/``grad_of`` are P and grad P in ``x`` and the target ``xstar`` (the generated
    C's runtime input); ``P``/``grad_P`` and their Functions are those at the spec's target."""

    geometry: Geometry = field(repr=False)
    F: ca.SX
    P: ca.SX
    grad_P: ca.SX
    xstar: ca.SX
    P_of: ca.SX
    grad_of: ca.SX
    betas: ca.SX
    tau: ca.SX
    a: ca.SX
    u: ca.SX
    F_fun: ca.Function = field(repr=False)
    grad_fun: ca.Function = field(repr=False)
    P_fun: ca.Function = field(repr=False)
    control_fun: ca.Function = field(repr=False)
    dynamics_fun: ca.Function = field(repr=False)

    @property
    def x(self) -> ca.SX:
        return self.geometry.x

    @property
    def fields(self) -> tuple[ca.SX, ...]:
        return self.geometry.fields

    @property
    def betas_fun(self) -> ca.Function:
        return self.geometry.betas_fun


@dataclass(frozen=True)
class Design:
    """A spec turned into a controller: the columns of F (index sets and frequencies) with
    their exact resonance report, the runtime parameters."""

    spec: Spec
    columns: Columns
    resonance: ResonanceReport
    epsilon: float
    gamma: float
    substeps: int
    rank: RankReport
    warnings: tuple[str, ...]
    symbolic: Symbolic = field(repr=False)

    @property
    def n(self) -> int:
        return self.spec.n

    @property
    def m(self) -> int:
        return self.spec.m

    @property
    def name(self) -> str:
        return self.spec.name

    # -- numeric evaluation (float64, through the CasADi Functions) --------------------------
    def fmatrix(self, x: Any) -> np.ndarray:
        return np.array(self.symbolic.F_fun(np.asarray(x, float)), dtype=float)

    def grad_P(self, x: Any) -> np.ndarray:
        return np.array(self.symbolic.grad_fun(np.asarray(x, float)), dtype=float).ravel()

    def potential(self, x: Any) -> Any:
        """P(x) (eq. ``p_nav`` or the spec's potential): a float for one state, an array
        ``(k,)`` for rows ``(k, n)``."""
        values = self._rows(self.symbolic.P_fun, x)
        return float(values[0]) if values.ndim == 1 else values[:, 0]

    def betas(self, x: Any) -> np.ndarray:
        """beta_0 (workspace), beta_1 .. beta_N (obstacles): ``(N + 1,)`` for one state,
        ``(k, N + 1)`` for rows ``(k, n)``."""
        return self._rows(self.symbolic.betas_fun, x)

    def min_beta(self, x: Any) -> Any:
        """min_j beta_j(x), beta_0 included (not a distance): positive inside the free space,
        NaN if a beta is; a float for one state, an array ``(k,)`` for rows."""
        values = self.betas(x).min(axis=-1)
        return float(values) if values.ndim == 0 else values

    def in_free_space(self, x: Any) -> Any:
        """Every beta_j(x) > 0 (a NaN beta is not free): a bool for one state, a boolean array
        ``(k,)`` for rows."""
        free = np.asarray(self.min_beta(x)) > 0
        return bool(free) if free.ndim == 0 else free

    def _rows(self, fun: ca.Function, x: Any) -> np.ndarray:
        """``fun`` of x at one state (its outputs, 1-D) or at rows ``(k, n)`` (``(k, outputs)``,
        through ``Function.map``)."""
        arr = np.asarray(x, dtype=float)
        if arr.shape == (self.n,):
            return np.array(fun(arr), dtype=float).ravel()
        if arr.ndim != 2 or arr.shape[1] != self.n:
            raise ValueError(f"x must be a state ({self.n} entries) or rows of states (k, "
                             f"{self.n} entries each), got shape {arr.shape}")
        if len(arr) == 0:
            return np.zeros((0, fun.numel_out(0)))
        return np.array(fun.map(len(arr))(arr.T), dtype=float).T

    def with_(self, **changes: Any) -> "Design":
        """The same design with other runtime values: ``epsilon``, ``gamma``, ``substeps``,
        ``target``, ``x0``, ``duration``, ``kappa`` (the navigation function's), each checked
        as the reader checks the spec's own (a :class:`SpecError` naming it; an unknown name is
        a TypeError naming every one). The index sets and frequencies are kept, not chosen again
        (:func:`with_runtime`); the spec's other values are the same."""
        checked = runtime_changes(self.spec, changes)
        return with_runtime(self, **checked) if checked else self

    def coefficients(self, x: Any) -> np.ndarray:
        """``a(x) = -gamma F(x)^-1 grad P(x)`` (eq. ``a``), by an LU solve, or with the spec's
        ``coefficients = "transpose"`` ``-gamma F(x)^T grad P(x)``."""
        if self.spec.coefficients == "transpose":
            return -self.gamma * (self.fmatrix(x).T @ self.grad_P(x))
        return -self.gamma * np.linalg.solve(self.fmatrix(x), self.grad_P(x))

    def control(self, tau: float, a: Any) -> np.ndarray:
        return np.array(self.symbolic.control_fun(tau, np.asarray(a, float)), dtype=float).ravel()


def design(spec: Spec, samples: int = 2000, seed: int = 0, columns: Columns | None = None
           ) -> Design:
    """Derive the design of a spec; raises :class:`SpecError` if no index sets span R^n.

    With ``columns`` the index sets and frequencies are those (checked, not chosen). Else index
    sets the spec leaves out are chosen by :func:`generator.symbolic.brackets.choose`,
    frequencies it leaves out by :func:`generator.symbolic.resonance.choose` (Assumption 1 and
    the exact resonance check); given ones are kept and checked, with warnings. The spec is
    never changed: the chosen sets live in ``Design.columns``.
    """
    geometry = build_geometry(spec)
    box = sampling_box(spec, geometry)
    points = free_samples(spec, geometry, box, samples, seed)
    budget = brackets.Budget(geometry.x)        # one budget for choosing and building the columns
    if columns is None:
        S1, S2, S3 = _index_sets(spec, geometry, points, budget)
    else:
        S1, S2, S3 = columns.S1, columns.S2, columns.S3
    try:
        budget.columns(geometry.fields, S2, S3)
    except brackets.GraphError as exc:
        raise SpecError(spec.path, "brackets", str(exc)) from None
    F = fmatrix(geometry.fields, geometry.x, index_sets(S1, S2, S3))
    F_fun = ca.Function("F", [geometry.x], [F])
    rank = rank_check(F_fun, points, box)
    if not rank.ok:
        worst = np.array(F_fun(np.array(rank.worst_point)), dtype=float)
        if not np.all(np.isfinite(worst)):
            raise SpecError(spec.path, "system.fields",
                            f"F(x) is not finite at x = {_fmt(rank.worst_point)}")
        raise SpecError(
            spec.path, "brackets",
            f"F(x) is singular at x = {_fmt(rank.worst_point)} (smallest singular value "
            f"{rank.min_singular_value:.3g}): the chosen fields and brackets do not span "
            f"R^{spec.n}")
    if columns is None:
        columns = _frequencies(spec, S1, S2, S3)
    report = resonance.check(columns)
    sym = build_symbolic(spec, geometry, columns, F)
    _finite_at(spec, sym)
    return Design(spec=spec, columns=columns, resonance=report,
                  epsilon=spec.epsilon, gamma=spec.gamma, substeps=spec.substeps,
                  rank=rank, warnings=_warnings(columns, report, rank), symbolic=sym)


def _frequencies(spec: Spec, S1: tuple[int, ...], S2: tuple[tuple[int, int], ...],
                 S3: tuple[tuple[int, int, int], ...]) -> Columns:
    """The columns with the spec's frequencies, the missing ones chosen."""
    K2_given = spec.K2 if "S2" in spec.given else (None,) * len(S2)
    K3_given = spec.K3 if "S3" in spec.given else (None,) * len(S3)
    if None in K2_given or None in K3_given:
        try:
            K2, K3 = resonance.choose(spec.m, S1, S2, S3, K2_given, K3_given)
        except ValueError as exc:
            raise SpecError(spec.path, "brackets", str(exc)) from None
    else:                           # all given: kept as they are, checked in _warnings
        K2, K3 = K2_given, K3_given  # type: ignore[assignment]
    return Columns(spec.m, S1, S2, S3, K2, K3)


def with_runtime(d: Design, **changes: Any) -> Design:
    """The same design with other runtime constants (epsilon, gamma, substeps): the index sets
    and frequencies are kept, not chosen again."""
    return design(dataclasses.replace(d.spec, **changes), samples=200, columns=d.columns)


#: what :meth:`Design.with_` changes: its argument -> the spec's field
RUNTIME = {"epsilon": "control.epsilon", "gamma": "control.gamma",
           "substeps": "control.substeps", "target": "navigation.target",
           "x0": "simulation.x0", "duration": "simulation.duration", "kappa": "navigation.kappa"}


def runtime_changes(spec: Spec, changes: dict[str, Any]) -> dict[str, Any]:
    """``changes`` (keyword arguments of :meth:`Design.with_`) checked as the reader checks the
    spec's values, as Spec fields; SpecError (pseudo file ``with_()``, the argument as the
    field) or TypeError for unknown names."""
    unknown = sorted(set(changes) - set(RUNTIME))
    if unknown:
        def named(name: str) -> str:
            close = difflib.get_close_matches(name, RUNTIME, n=1)
            return repr(name) + (f" (did you mean {close[0]!r}?)" if close else "")
        raise TypeError(f"with_() got unexpected keyword argument{'s' * (len(unknown) > 1)} "
                        f"{', '.join(map(named, unknown))}; accepted: {', '.join(RUNTIME)}")
    check = _Reader("with_()")
    out: dict[str, Any] = {}
    if "epsilon" in changes:
        out["epsilon"] = check.positive(changes["epsilon"], "epsilon")
        low, high = EPSILON_RANGE
        if not low <= out["epsilon"] <= high:
            raise check.fail("epsilon", f"{out['epsilon']:g} is outside [{low:g}, {high:g}]")
    if "gamma" in changes:
        out["gamma"] = check.positive(changes["gamma"], "gamma")
        if out["gamma"] > MAX_GAMMA:
            raise check.fail("gamma", f"{out['gamma']:g} exceeds the limit {MAX_GAMMA:g}")
    if "substeps" in changes:
        out["substeps"] = check.integer(changes["substeps"], "substeps", 1, MAX_SUBSTEPS)
    if "kappa" in changes:
        if not kind_of(spec).navigation_function:
            raise check.fail("kappa", f"the spec's potential ({spec.potential.kind}) has no kappa")
        out["kappa"] = check.positive(changes["kappa"], "kappa")
    if "duration" in changes:
        out["duration"] = check.positive(changes["duration"], "duration")
    if "duration" in out or "epsilon" in out:
        problem = duration_error(out.get("duration", spec.duration),
                                 out.get("epsilon", spec.epsilon))
        if problem:
            field = "duration" if "duration" in out else "epsilon"
            raise check.fail(field, problem if "duration" in out else f"the duration {problem}")
    for field in ("x0", "target"):
        if field in changes:
            point = check.vector(_listed(changes[field]), field, spec.n, spec.parameters)
            check.inside(point, field, spec.states, spec.parameters, spec.betas)
            if spec.bounds is not None and any(not lo <= v <= hi
                                               for v, (lo, hi) in zip(point, spec.bounds)):
                raise check.fail(field, f"{list(point)} is outside navigation.bounds")
            out[field] = point
    return out


def _listed(value: Any) -> Any:
    """A vector argument as the reader's array: a tuple or NumPy array as a list."""
    if isinstance(value, (tuple, np.ndarray)):
        return [v.item() if isinstance(v, np.generic) else v for v in list(value)]
    return value


def _finite_at(spec: Spec, sym: Symbolic) -> None:
    """F, P and grad P must be finite where the run starts and ends (x0 and the target)."""
    for field_name, point in (("simulation.x0", spec.x0), ("navigation.target", spec.target)):
        for what, fun, where in (("F(x)", sym.F_fun, "system.fields"),
                                 ("P(x)", sym.P_fun, "navigation"),
                                 ("grad P(x)", sym.grad_fun, "navigation")):
            if not np.all(np.isfinite(np.array(fun(np.array(point)), dtype=float))):
                raise SpecError(spec.path, where, f"{what} is not finite at {field_name} = "
                                                  f"{list(point)}")


def _index_sets(spec: Spec, geometry: Geometry, points: np.ndarray, budget: brackets.Budget
                ) -> tuple[Any, Any, Any]:
    """The spec's S1, S2, S3, with the missing ones chosen automatically."""
    if spec.has_brackets:
        return spec.S1, spec.S2, spec.S3
    try:
        choice = brackets.choose(geometry.fields, geometry.x, points, spec.n,
                                 brackets.given_sets(spec), budget=budget)
    except (brackets.BracketError, brackets.GraphError) as exc:
        raise SpecError(spec.path, "brackets", str(exc)) from None
    return choice.S1, choice.S2, choice.S3


def _warnings(columns: Columns, report: ResonanceReport, rank: RankReport
              ) -> tuple[str, ...]:
    """det F changing sign, Assumption 1 broken literally (often harmless), harmful resonances."""
    out = []
    if rank.det_changes_sign:
        out.append("det F(x) changes sign over the free-space samples: F is singular somewhere "
                   "between them unless the free space is disconnected")
    c = columns
    verdict = ("harmless here: the exact frequency check finds no unintended bracket term"
               if report.ok else "the exact frequency check decides: see its result")
    out += [f"Assumption 1 does not hold literally: {p}; oscillations whose frequencies add up "
            f"like this can average to a motion along an unintended bracket; {verdict}"
            for p in frequencies.assumption1(c.S2, c.K2, c.S3, c.K3)]
    out += [f"harmful resonance: {t.describe()}" for t in report.harmful]
    return tuple(out)


@dataclass(frozen=True)
class Geometry:
    """What a spec fixes before any bracket is chosen: the fields and the free space."""

    x: ca.SX
    fields: tuple[ca.SX, ...]
    betas: tuple[ca.SX, ...]
    betas_fun: ca.Function


def build_geometry(spec: Spec) -> Geometry:
    """The fields and betas in SX; a :class:`SpecError` if their graph exceeds MAX_INPUT_NODES."""
    x = ca.SX.sym("x", spec.n)
    sx = _reader(spec, x)
    fields = tuple(ca.vertcat(*[sx(e) for e in f]) for f in spec.fields)
    betas = tuple(sx(b) for b in spec.betas)
    betas_fun = ca.Function("betas", [x], [ca.vertcat(*betas)])
    for where, size in (("system.fields", ca.Function("fields", [x], list(fields)).n_nodes()),
                        ("navigation", betas_fun.n_nodes())):
        if size > MAX_INPUT_NODES:
            raise SpecError(spec.path, where, f"the expressions make a symbolic graph of {size} "
                                              f"nodes (limit {MAX_INPUT_NODES})")
    return Geometry(x=x, fields=fields, betas=betas, betas_fun=betas_fun)


def _reader(spec: Spec, x: ca.SX) -> Callable[[str], ca.SX]:
    """Spec text to SX, with the states bound to ``x`` and the parameters to their values."""
    env: dict[str, Any] = {name: ca.DM(value) for name, value in spec.parameters.items()}
    env.update({name: x[i] for i, name in enumerate(spec.states)})

    def sx(text: str) -> ca.SX:
        return ca.SX(expressions.evaluate(expressions.parse(text), env, CASADI))
    return sx


def build_symbolic(spec: Spec, geometry: Geometry, columns: Columns, F: ca.SX) -> Symbolic:
    """The potential, its gradient, the controls and the dynamics on a spec's geometry and F."""
    n, m = spec.n, spec.m
    x, fields = geometry.x, geometry.fields
    xstar = ca.SX.sym("xstar", n)
    P_of = kind_of(spec).casadi(spec, Inputs(x=x, target=xstar, betas=list(geometry.betas),
                                             expr=_reader(spec, x), number=float))
    grad_of = gradient(P_of, x)
    P, grad_P = (ca.substitute(e, xstar, ca.DM(list(spec.target))) for e in (P_of, grad_of))
    tau = ca.SX.sym("tau")
    a = ca.SX.sym("a", n)
    u = controls(tau, a, columns, spec.epsilon)
    uu = ca.SX.sym("u", m)
    xdot = sum((uu[i] * fields[i] for i in range(m)), ca.SX.zeros(n))
    return Symbolic(
        geometry=geometry, F=F, P=P, grad_P=grad_P, xstar=xstar, P_of=P_of, grad_of=grad_of,
        betas=ca.vertcat(*geometry.betas),
        tau=tau, a=a, u=u, F_fun=ca.Function("F", [x], [F]),
        grad_fun=ca.Function("grad_P", [x], [grad_P]),
        P_fun=ca.Function("P", [x], [P]),
        control_fun=ca.Function("control", [tau, a], [u]),
        dynamics_fun=ca.Function("dynamics", [x, uu], [xdot]),
    )


class HasBetas(Protocol):
    @property
    def betas_fun(self) -> ca.Function: ...


def sampling_box(spec: Spec, sym: HasBetas) -> np.ndarray:
    """``navigation.bounds`` if given, else a box derived from x0, the target and beta_0."""
    if spec.bounds is not None:
        return np.array(spec.bounds, dtype=float)
    workspace = batch(sym.betas_fun, 0)
    try:
        return freespace.derive_box([spec.x0, spec.target], workspace)
    except freespace.FreeSpaceError as exc:
        raise SpecError(spec.path, "navigation.workspace", str(exc)) from None


def batch(fun: ca.Function, row: int | None = None):
    """A Function of x, evaluated on points ``(N, n)``; one output row, or the min over rows."""
    def evaluate(points: np.ndarray) -> np.ndarray:
        values = np.array(fun.map(points.shape[0])(points.T), dtype=float)
        return values[row] if row is not None else values.min(axis=0)
    return evaluate


def free_samples(spec: Spec, sym: HasBetas, box: np.ndarray, count: int, seed: int = 0
                 ) -> np.ndarray:
    """``count`` uniform samples of the free space in ``box``, plus x0 and the target."""
    draws = int(min(10_000_000, max(20_000, SAMPLING_BUDGET // sym.betas_fun.n_nodes())))
    try:
        points = freespace.sample(box, count, batch(sym.betas_fun), seed, max_draws=draws)
    except freespace.FreeSpaceError as exc:
        raise SpecError(spec.path, "navigation", str(exc)) from None
    return np.vstack([np.array([spec.x0, spec.target]), points])


def rank_check(F_fun: ca.Function, points: np.ndarray, box: np.ndarray) -> RankReport:
    """Smallest singular value of F and largest ||F^-1||_2 over the sample points."""
    N, n = points.shape
    values = np.array(F_fun.map(N)(points.T), dtype=float)          # n x (n N), blocks of F
    Fs = values.reshape(n, N, n).transpose(1, 0, 2)
    finite = np.isfinite(Fs).all(axis=(1, 2))
    sigma = np.zeros((N, n))
    sigma[finite] = np.linalg.svd(Fs[finite], compute_uv=False)
    smallest = np.where(finite, sigma[:, -1], 0.0)
    relative = np.where(finite, smallest / np.maximum(sigma[:, 0], 1e-300), 0.0)
    worst = int(np.argmin(relative))
    ok = bool(relative[worst] > SINGULAR)
    signs = np.sign(np.linalg.det(Fs[finite])) if finite.any() else np.zeros(0)
    return RankReport(
        ok=ok, samples=N, min_singular_value=float(smallest.min()),
        alpha=float(1.0 / smallest.min()) if ok else float("inf"),
        worst_point=tuple(float(v) for v in points[worst]),
        box=tuple((float(lo), float(hi)) for lo, hi in box),
        det_changes_sign=bool((signs > 0).any() and (signs < 0).any()))


def _fmt(point: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in point) + "]"
