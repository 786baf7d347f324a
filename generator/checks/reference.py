"""The independent oracle: the controller derived again with sympy and evaluated with numpy.

This module re-derives everything from the paper's general formulas and a :class:`Spec`:
the vector fields, F(x) (eq. ``fmatrix``, bracket ``[f, g] = (dg/dx) f - (df/dx) g``,
see docs/paper-notes.md#bracket-convention), the potential (eq. ``p_nav`` or the spec's own)
and its gradient, the coefficients (eq. ``a``) and the oscillating controls (eqs.
``cont``/``phi``, docs/paper-notes.md#eq-phi), and integrates one pi_eps interval with a
fixed-step classic RK4.

It imports nothing from the CasADi side (no ``casadi``, ``generator.symbolic``, ``lie``,
``controls`` or ``design``): only :mod:`generator.spec` (the potential kinds' sympy formulas of
:mod:`generator.spec.potentials` among it) and :mod:`generator.spec.expressions`, so that
agreement with the design is evidence, not an echo.
"""
from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import sympy

from ..spec import expressions
from ..spec.potentials import Inputs, kind_of
from ..spec.reader import Safeguard, Spec

Index2 = tuple[int, int]
Index3 = tuple[int, int, int]


def _exact(value: int | float) -> sympy.Expr:
    """An exact sympy number: ints as Integer, floats as the Rational of their shortest repr."""
    if isinstance(value, bool):
        raise TypeError("booleans are not numbers here")
    if isinstance(value, int):
        return sympy.Integer(value)
    if float(value).is_integer():
        return sympy.Integer(int(value))
    return sympy.Rational(repr(float(value)))


SYMPY = expressions.Backend(
    number=_exact,
    constants={"pi": sympy.pi, "e": sympy.E},
    functions={
        "sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "asin": sympy.asin,
        "acos": sympy.acos, "atan": sympy.atan, "atan2": sympy.atan2, "sinh": sympy.sinh,
        "cosh": sympy.cosh, "tanh": sympy.tanh, "exp": sympy.exp, "log": sympy.log,
        "sqrt": sympy.sqrt, "abs": sympy.Abs,
    },
    power=lambda a, b: sympy.Pow(a, b),
)
assert set(SYMPY.functions) == set(expressions.FUNCTIONS)


@dataclass(frozen=True)
class Settings:
    """The plain values a reference is built from (all it reads from a design, which may be a
    ``generator.symbolic.Design`` or a Settings); index sets are 1-based."""

    spec: Spec
    S1: tuple[int, ...]
    S2: tuple[Index2, ...]
    S3: tuple[Index3, ...]
    K2: tuple[int, ...]
    K3: tuple[Index2, ...]
    epsilon: float
    gamma: float
    substeps: int

    @classmethod
    def of(cls, design: Any) -> "Settings":
        """Copy the plain values out of a design (nothing else of it is kept): its ``columns``
        (``generator.symbolic.columns.Columns``, read as plain ints) and runtime constants."""
        if isinstance(design, Settings):
            return design
        c = design.columns
        return cls(spec=design.spec, S1=tuple(c.S1), S2=tuple(map(tuple, c.S2)),
                   S3=tuple(map(tuple, c.S3)), K2=tuple(int(k) for k in c.K2),
                   K3=tuple((int(k1), int(k2)) for k1, k2 in c.K3),
                   epsilon=float(design.epsilon), gamma=float(design.gamma),
                   substeps=int(design.substeps))


# -- symbolic derivation (sympy) --------------------------------------------------------------
def bracket(f: sympy.Matrix, g: sympy.Matrix, x: sympy.Matrix) -> sympy.Matrix:
    """The Lie bracket ``[f, g] = (dg/dx) f - (df/dx) g``
    (docs/paper-notes.md#bracket-convention)."""
    return g.jacobian(x) * f - f.jacobian(x) * g


def fmatrix_columns(fields: Sequence[sympy.Matrix], x: sympy.Matrix, S1: Sequence[int],
                    S2: Sequence[Index2], S3: Sequence[Index3]) -> list[sympy.Matrix]:
    """Columns of F (eq. ``fmatrix``): f_i, [f_j1, f_j2], [[f_l1, f_l2], f_l3]; 1-based."""
    cols = [fields[i - 1] for i in S1]
    cols += [bracket(fields[j1 - 1], fields[j2 - 1], x) for j1, j2 in S2]
    cols += [bracket(bracket(fields[l1 - 1], fields[l2 - 1], x), fields[l3 - 1], x)
             for l1, l2, l3 in S3]
    return cols


@dataclass(frozen=True)
class Derivation:
    """The sympy expressions of a spec, in state symbols ``x``."""

    x: sympy.Matrix
    fields: tuple[sympy.Matrix, ...]
    F: sympy.Matrix
    P: sympy.Expr
    grad_P: sympy.Matrix
    betas: tuple[sympy.Expr, ...]


def derive(spec: Spec, S1: Sequence[int], S2: Sequence[Index2], S3: Sequence[Index3]
           ) -> Derivation:
    """Parse the spec's texts with the sympy backend and derive F, P and grad P."""
    n = spec.n
    # Internal symbol names, so that state names never meet Python keywords in lambdify.
    x = sympy.Matrix([sympy.Symbol(f"x{i + 1}", real=True) for i in range(n)])
    env: dict[str, Any] = {name: _exact(v) for name, v in spec.parameters.items()}
    env.update({name: x[i] for i, name in enumerate(spec.states)})

    def expr(text: str) -> sympy.Expr:
        return sympy.sympify(expressions.evaluate(expressions.parse(text), env, SYMPY))

    fields = tuple(sympy.Matrix([expr(e) for e in f]) for f in spec.fields)
    betas = tuple(expr(b) for b in spec.betas)
    target = [_exact(t) for t in spec.target]      # exact numbers: a reference per target
    P = kind_of(spec).sympy(spec, Inputs(x=x, target=target, betas=betas, expr=expr,
                                         number=_exact))
    grad_P = sympy.Matrix([sympy.diff(P, xi) for xi in x])
    F = sympy.Matrix.hstack(*fmatrix_columns(fields, x, S1, S2, S3))
    return Derivation(x=x, fields=fields, F=F, P=P, grad_P=grad_P, betas=betas)


# sympy's algorithms (free_symbols, diff, the assumptions, the printers) recurse once or more
# per level of an expression: the reader's nesting limit of 200 (expressions.MAX_DEPTH) needs
# up to about 2,000 Python frames, beyond the default limit of 1,000. The derivation runs on a
# thread of its own with a large stack, under a raised limit with a 5x margin (measured:
# 2,000 frames suffice for the deepest products and nested calls the reader accepts).
RECURSION_LIMIT = 10_000
STACK_BYTES = 512 * 1024 * 1024      # virtual; the pages a derivation touches are committed
_deep_lock = threading.Lock()
_deep_users = 0
_saved_limit = 0


def _run_deep(work: Callable[[], Any]) -> Any:
    """``work()`` on a thread with a STACK_BYTES stack and the recursion limit at least
    RECURSION_LIMIT; the previous limit is restored when the last such thread ends (the limit is
    process-wide, so concurrent derivations share one raise)."""
    global _deep_users, _saved_limit
    result: list[Any] = []
    error: list[BaseException] = []

    def run() -> None:
        try:
            result.append(work())
        except BaseException as exc:          # re-raised on the caller's thread
            error.append(exc)

    with _deep_lock:
        if _deep_users == 0:
            _saved_limit = sys.getrecursionlimit()
            sys.setrecursionlimit(max(_saved_limit, RECURSION_LIMIT))
        _deep_users += 1
        size = threading.stack_size(STACK_BYTES)
        try:
            thread = threading.Thread(target=run, name="nhoa-gen-reference", daemon=True)
            thread.start()
        finally:
            threading.stack_size(size)
    try:
        thread.join()
    finally:
        with _deep_lock:
            _deep_users -= 1
            if _deep_users == 0:
                sys.setrecursionlimit(_saved_limit)
    if error:
        raise error[0]
    return result[0]


def _lambdify(args: list[Any], expr: Any) -> Callable[..., Any]:
    return sympy.lambdify(args, expr, modules="math", cse=True)


# -- the oracle ---------------------------------------------------------------------------------
class Reference:
    """Numeric F, grad P, a(x), the controls and the pi_eps integration, from sympy."""

    def __init__(self, design: Any, substeps: int | None = None) -> None:
        s = design if isinstance(design, Settings) else Settings.of(design)
        spec = s.spec
        n, m = spec.n, spec.m
        if len(s.S1) + len(s.S2) + len(s.S3) != n:
            raise ValueError(f"|S1|+|S2|+|S3| = {len(s.S1) + len(s.S2) + len(s.S3)} != n = {n}")
        if len(s.K2) != len(s.S2) or len(s.K3) != len(s.S3):
            raise ValueError("need one K per S2 entry and one (K1, K2) per S3 entry")
        self.settings = s
        self.spec = spec
        self.n, self.m = n, m
        self.S1, self.S2, self.S3, self.K2, self.K3 = s.S1, s.S2, s.S3, s.K2, s.K3
        self.epsilon, self.gamma = s.epsilon, s.gamma
        self.substeps = int(substeps if substeps is not None else s.substeps)
        if self.substeps < 1:
            raise ValueError("substeps must be at least 1")

        _run_deep(lambda: self._derive(spec, s))

    def _derive(self, spec: Spec, s: Settings) -> None:
        """The sympy derivation and its numeric functions (deeply recursive: see _run_deep)."""
        n, m = spec.n, spec.m
        d = derive(spec, s.S1, s.S2, s.S3)
        self.derivation = d
        xs = list(d.x)
        us = [sympy.Symbol(f"u{k + 1}", real=True) for k in range(m)]
        xdot = sum((us[k] * d.fields[k] for k in range(m)), sympy.zeros(n, 1))
        self._F = _lambdify([xs], d.F.tolist())
        self._grad = _lambdify([xs], list(d.grad_P))
        self._P = _lambdify([xs], d.P)
        self._betas = _lambdify([xs], list(d.betas))
        self._xdot = _lambdify([xs, us], list(xdot))

    @classmethod
    def from_values(cls, spec: Spec, S1: Sequence[int], S2: Sequence[Index2],
                    S3: Sequence[Index3], K2: Sequence[int], K3: Sequence[Index2],
                    epsilon: float, gamma: float, substeps: int) -> "Reference":
        """A reference from plain values instead of a design."""
        return cls(Settings(spec=spec, S1=tuple(S1), S2=tuple(S2), S3=tuple(S3), K2=tuple(K2),
                            K3=tuple(K3), epsilon=epsilon, gamma=gamma, substeps=substeps))

    # -- fields, potential, coefficients ---------------------------------------------------------
    def fmatrix(self, x: Any) -> np.ndarray:
        """F(x) of eq. ``fmatrix``, n x n."""
        return np.array(self._F(_vec(x)), dtype=float)

    def grad_P(self, x: Any) -> np.ndarray:
        return np.array(self._grad(_vec(x)), dtype=float)

    def potential(self, x: Any) -> float:
        return float(self._P(_vec(x)))

    def betas(self, x: Any) -> np.ndarray:
        """beta_0 (workspace), beta_1..beta_N (obstacles) at x."""
        return np.array(self._betas(_vec(x)), dtype=float)

    def clearance(self, x: Any) -> float:
        """min_j beta_j(x): positive inside the free space."""
        return float(np.min(self._betas(_vec(x))))      # NaN propagates: never "free"

    def coefficients(self, x: Any, gamma: float | None = None,
                     rule: str | None = None) -> np.ndarray:
        """``a(x) = -gamma F(x)^-1 grad P(x)`` (eq. ``a``; rule ``inverse``) or
        ``-gamma F(x)^T grad P(x)`` (rule ``transpose``); order S1, S2, S3. Rule ``s1`` keeps
        the transpose's S1 entries ``-gamma f_i . grad P`` and zeroes the others: first-order
        descent along the S1 fields, no oscillation. gamma defaults to the design's, the rule
        to the spec's ``coefficients``."""
        g = self.gamma if gamma is None else gamma
        rule = self.spec.coefficients if rule is None else rule
        if rule == "inverse":
            return -g * np.linalg.solve(self.fmatrix(x), self.grad_P(x))
        if rule not in ("transpose", "s1"):
            raise ValueError(f"unknown coefficient rule {rule!r}")
        a = -g * (self.fmatrix(x).T @ self.grad_P(x))
        if rule == "s1":
            a[len(self.S1):] = 0.0
        return a

    # -- controls ------------------------------------------------------------------------------
    def controls(self, taus: Any, a: Any, epsilon: float | None = None) -> np.ndarray:
        """The controls of eqs. ``cont``/``phi`` at the times ``taus`` (shape ``(T, m)``).

        ``tau = t - t_j`` in ``[0, eps)``, ``w = 2 pi / eps``, a held over the interval; eps
        defaults to the design's.
        """
        tau = np.atleast_1d(np.asarray(taus, dtype=float))
        a = np.asarray(a, dtype=float)
        eps = self.epsilon if epsilon is None else epsilon
        w = 2.0 * math.pi / eps
        u = np.zeros((tau.size, self.m))
        col = 0
        for i in self.S1:
            u[:, i - 1] += a[col]
            col += 1
        for (j1, j2), K in zip(self.S2, self.K2):
            amp = eps ** -0.5 * math.sqrt(abs(a[col])) * 2.0 * math.sqrt(math.pi * K)
            u[:, j1 - 1] += amp * np.sign(a[col]) * np.cos(K * w * tau)
            u[:, j2 - 1] += amp * np.sin(K * w * tau)
            col += 1
        for (l1, l2, l3), (K1, K2) in zip(self.S3, self.K3):
            # 2 cbrt(2 pi^2 K3 K4) with K3 = K1 + K2, K4 = K2 - K1; delta_{k l1}
            # (docs/paper-notes.md#eq-phi).
            c = (eps ** (-2.0 / 3.0) * float(np.cbrt(a[col]))
                 * 2.0 * float(np.cbrt(2.0 * math.pi ** 2 * (K1 + K2) * (K2 - K1))))
            cos1, sin2 = np.cos(K1 * w * tau), np.sin(K2 * w * tau)
            u[:, l1 - 1] += c * cos1
            u[:, l2 - 1] += c * sin2
            u[:, l3 - 1] += c * cos1 * sin2
            col += 1
        return u

    def control(self, tau: float, a: Any) -> np.ndarray:
        """``u^eps(tau, a)``, shape (m,): eqs. ``cont``/``phi`` at one time."""
        return self.controls([tau], a)[0]

    def dynamics(self, x: Any, u: Any) -> np.ndarray:
        """``sum_k u_k f_k(x)`` (eq. ``Sigma``)."""
        return np.array(self._xdot(_vec(x), list(u)), dtype=float)

    # -- integration -------------------------------------------------------------------------------
    def step(self, x: Any) -> np.ndarray:
        """One pi_eps interval: a held at a(x), classic RK4, ``substeps`` steps of eps/substeps."""
        return self._integrate(x, track=False)[0]

    def step_with_clearance(self, x: Any) -> tuple[np.ndarray, float]:
        """One interval and the least clearance over the start and every RK4 substep state."""
        return self._integrate(x, track=True)

    def simulate(self, x0: Any, intervals: int) -> np.ndarray:
        """``intervals`` pi_eps intervals from x0: rows x(t_0), ..., x(t_intervals)."""
        out = np.empty((intervals + 1, self.n))
        out[0] = np.asarray(x0, dtype=float)
        for j in range(intervals):
            out[j + 1] = self.step(out[j])
        return out

    def stage_times(self, epsilon: float) -> np.ndarray:
        """The RK4 stage times ``tau_s = s h / 2``, ``s = 0 .. 2 substeps``, h = eps / substeps."""
        return np.arange(2 * self.substeps + 1) * (epsilon / self.substeps / 2.0)

    def interval(self, x: Any, epsilon: float, gamma: float, rule: str = "inverse"
                 ) -> tuple[np.ndarray, float]:
        """One interval with the given eps and gamma (a from ``coefficients(x, gamma, rule)``):
        the end state and the least clearance over the start and every substep state."""
        return self._integrate(x, True, epsilon, self.coefficients(x, gamma, rule))

    def _integrate(self, x0: Any, track: bool, epsilon: float | None = None,
                   a: Any = None) -> tuple[np.ndarray, float]:
        x = np.array(x0, dtype=float)
        N = self.substeps
        eps = self.epsilon if epsilon is None else epsilon
        h = eps / N
        # Stage times tau_k, tau_k + h/2, tau_k + h on the grid of half steps.
        coeffs = self.coefficients(x) if a is None else a
        U = self.controls(self.stage_times(eps), coeffs, eps).tolist()
        f = self._xdot
        least = self.clearance(x) if track else math.inf
        for k in range(N):
            u0, um, u1 = U[2 * k], U[2 * k + 1], U[2 * k + 2]
            k1 = np.array(f(x, u0))
            k2 = np.array(f(x + (h / 2.0) * k1, um))
            k3 = np.array(f(x + (h / 2.0) * k2, um))
            k4 = np.array(f(x + h * k3, u1))
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            if track:
                c = self.clearance(x)
                least = c if not c >= least else least      # keeps a NaN once it appears
        return x, least


# -- the safe step (issue 14): an independent statement of the rule ------------------------------
P_ROUNDOFF = 64.0 * 2.0 ** -52
"""The relative round-off allowed on ``P(end) <= P(start)``: 64 ulps of double precision."""


@dataclass(frozen=True)
class SafeState:
    """What the caller keeps between intervals: the current lambda and the acceptance streak."""

    lam: float
    streak: int = 0


@dataclass(frozen=True)
class SafeResult:
    """One safe step: the state after it (x unchanged when held), the new SafeState, the
    decision (``accepted``, ``descent``: the S1 descent at the floor, or ``held``: no safe step
    at the floor), the eps and gamma of the applied interval (the last tried when held), the
    attempts integrated, and u_max's interval doublings and gain halvings."""

    x: np.ndarray
    state: SafeState
    decision: str
    epsilon: float
    gamma: float
    attempts: int
    doublings: int
    halvings: int


def safe_attempt(ref: Reference, x: Any, epsilon: float, gamma: float, margin: float,
                 coefficients: str = "inverse") -> tuple[bool, np.ndarray]:
    """Whether the predicted interval from x is safe: every RK4 substep state finite and with
    clearance ``> 0`` and ``>= margin * clearance(x)``, and ``P(end) <= P(x) (1 + P_ROUNDOFF)``
    (rule ``s1``: ``P(end) < P(x)``, so that a descent always moves)."""
    end, least = ref.interval(x, epsilon, gamma, coefficients)
    c0 = ref.clearance(x)
    if not (least > 0.0 and least >= margin * c0 and np.all(np.isfinite(end))):
        return False, end
    p0, p1 = ref.potential(x), ref.potential(end)
    return bool(p1 < p0 if coefficients == "s1" else p1 <= p0 + P_ROUNDOFF * abs(p0)), end


def _bounded(ref: Reference, x: Any, epsilon: float, gamma: float, u_max: float,
             lam_floor: float, coefficients: str) -> tuple[float, float | None, int, int]:
    """The interval within u_max: while some |u_i| at the stage times exceeds u_max, first
    double eps up to the design's at constant eps * gamma (shorter intervals have larger
    amplitudes), then halve gamma; gamma is None if that takes eps * gamma below the floor.
    Returns (eps, gamma, doublings, halvings)."""
    def peak(eps: float, g: float) -> float:
        a = ref.coefficients(x, g, coefficients)
        return float(np.max(np.abs(ref.controls(ref.stage_times(eps), a, eps))))

    doublings = halvings = 0
    while epsilon < ref.epsilon and peak(epsilon, gamma) > u_max:
        epsilon, gamma, doublings = min(2.0 * epsilon, ref.epsilon), 0.5 * gamma, doublings + 1
    while peak(epsilon, gamma) > u_max:
        gamma, halvings = 0.5 * gamma, halvings + 1
        if epsilon * gamma < lam_floor:
            return epsilon, None, doublings, halvings
    return epsilon, gamma, doublings, halvings


def _lambda_split(ref: Reference, lam: float, mode: str) -> tuple[float, float]:
    """(eps, gamma) with eps gamma = lambda: mode ``eps`` keeps gamma, ``gain`` keeps eps."""
    return (lam / ref.gamma, ref.gamma) if mode == "eps" else (ref.epsilon, lam / ref.epsilon)


def safe_step(ref: Reference, x: Any, state: SafeState, params: Safeguard,
              coefficients: str = "inverse") -> SafeResult:
    """The safe step of one sampling interval from x (issue 14, section 1).

    lambda_max = eps * gamma of the design, lambda_floor = lambda_max 2^-floor. From
    ``state.lam``: eps and gamma from :func:`_lambda_split`, bounded by u_max (:func:`_bounded`),
    then :func:`safe_attempt` with the coefficient rule. A rejected attempt halves lambda (the
    streak restarts). An accepted one extends the streak; at ``regrowth`` in a row lambda doubles,
    up to lambda_max, and the streak restarts. Below the floor, with ``near_boundary = "s1"``, the
    first-order descent (rule ``s1``) is tried from lambda_max down to the floor and the first
    safe one applied (decision ``descent``); else the step is ``held``: x unchanged. Both leave
    lambda at the floor.
    """
    if params.mode not in ("eps", "gain"):
        raise ValueError(f"safeguard mode {params.mode!r} has no safe step (off: plain step)")
    lam_max = ref.epsilon * ref.gamma
    lam_floor = lam_max * 2.0 ** -params.floor
    if not lam_floor <= state.lam <= lam_max or state.streak < 0:
        raise ValueError(f"lambda {state.lam:g} outside [{lam_floor:g}, {lam_max:g}] or a "
                         f"negative streak {state.streak}")
    x = np.asarray(x, dtype=float)
    attempts = doublings = halvings = 0

    def attempt(lam: float, rule: str) -> tuple[bool | None, np.ndarray, float, float]:
        """(safe, end, eps, gamma); safe is None when u_max needs a gain below the floor."""
        nonlocal attempts, doublings, halvings
        eps, gamma = _lambda_split(ref, lam, params.mode)
        bounded: float | None = gamma
        if not math.isinf(params.u_max):
            eps, bounded, d, k = _bounded(ref, x, eps, gamma, params.u_max, lam_floor, rule)
            doublings, halvings = doublings + d, halvings + k
        if bounded is None:
            return None, x, eps, gamma
        attempts += 1
        ok, end = safe_attempt(ref, x, eps, bounded, params.margin, rule)
        return ok, end, eps, bounded

    lam = state.lam
    while lam >= lam_floor:
        ok, end, eps, gamma = attempt(lam, coefficients)
        if ok:
            streak = state.streak + 1 if attempts == 1 else 1
            grown = streak >= params.regrowth
            return SafeResult(end, SafeState(min(2.0 * lam, lam_max) if grown else lam,
                                             0 if grown else streak),
                              "accepted", eps, gamma, attempts, doublings, halvings)
        if ok is None:
            break
        lam *= 0.5
    if params.near_boundary == "s1":
        lam = lam_max
        while lam >= lam_floor:
            ok, end, eps, gamma = attempt(lam, "s1")
            if ok:
                return SafeResult(end, SafeState(lam_floor, 0), "descent", eps, gamma, attempts,
                                  doublings, halvings)
            if ok is None:
                break
            lam *= 0.5
    return SafeResult(x.copy(), SafeState(lam_floor, 0), "held", eps, gamma, attempts,
                      doublings, halvings)


def _vec(x: Any) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]
