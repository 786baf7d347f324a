"""Diagnosis of a design: what the closed loop can be expected to do, and why.

Theorem 1 promises convergence to the critical points of P for eps small enough, not to the
target. This module finds out what that means for a given spec:

- :func:`critical_points`: every critical point of P found in the free space (multi-start
  damped Newton on grad P = 0, re-seeded with the ends of closed-loop runs), classified by the
  Hessian's eigenvalues;
- :func:`escape_chains`: for each spurious minimum, waypoints just past the saddles between it
  and the target, checked leg by leg with the ideal flow;
- :func:`gradient_flow`: where the ideal flow ``x' = -gamma grad P(x)`` from x0 ends (the
  dynamics the controls approximate, eq. ``x_volt``), and, when it ends at a saddle, where
  slightly perturbed starts go;
- :func:`kappa_scan`: the critical points of the navigation function for several kappa;
- :func:`control_effort`: the largest control and frequency over a trajectory against the bound
  of eq. ``est_u``;
- :func:`largest_decreasing_eps`: the largest eps of a grid for which P decreased over every
  simulated interval (Step 3 of the proof);
- :func:`diagnose`: all of it, as a :class:`Diagnosis` with ``to_json`` and ``summary``.

Everything is numeric (CasADi Functions evaluated in float64, batched with ``map``); the
integrator of the ideal flow is an adaptive Dormand-Prince 5(4) written here, so no SciPy is
needed.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import casadi as ca
import numpy as np

from ..spec.potentials import kind_of
from ..spec.reader import interval_count
from ..symbolic import freespace
from ..symbolic.designer import Design, build_symbolic, with_runtime

#: critical points: converged when |grad P| <= GRAD_TOL * (median |grad P| over the free space)
GRAD_TOL = 1e-10
#: two critical points are the same when closer than DEDUP_TOL * (diagonal of the sampling box)
DEDUP_TOL = 1e-6
#: converged points closer than this times the box diagonal to the boundary of the free space are
#: not critical points of the interior: where two boundary surfaces meet, the product of the betas
#: has a vanishing gradient, and Newton finds P = 1 "corners" of a navigation function there
BOUNDARY_TOL = 1e-6
#: a navigation function is 1 on the boundary and below 1 inside: a converged point with
#: 1 - P <= FLAT_TOL is numerically on the boundary (large kappa), not an interior critical point
FLAT_TOL = 1e-13
#: an eigenvalue counts as zero when |lambda| <= DEGENERATE_TOL * max |lambda|
DEGENERATE_TOL = 1e-6
#: the ideal flow stops when |grad P| <= FLOW_TOL * (median |grad P| over the free space)
FLOW_TOL = 1e-8
#: relative size of the perturbations of x0 (times the box diagonal) when the flow ends at a saddle
PERTURBATION = 1e-6
#: an increase of P over one interval counts only above this times |P| (round-off)
ROUNDOFF = 1e-12
#: intervals simulated per eps at most in :func:`largest_decreasing_eps`
MAX_INTERVALS = 20_000
#: the default eps grid: the spec's eps times 2^k for these k, both ways from it (a larger eps
#: simulates fewer intervals, so the upper half costs little)
EPS_POWERS = (4, 3, 2, 1, 0, -1, -2, -3, -4)
#: Newton is re-seeded with the ends of this many closed-loop runs from free-space starts ...
SEED_RUNS = 256
#: ... of this many intervals each ...
SEED_INTERVALS = 400
#: ... at the spec's eps divided by this (a shorter interval leaves the free space less often) ...
SEED_EPS_DIVISOR = 16
#: ... and the spec's gamma times each of these: a flat P (a navigation function at large kappa,
#: |grad P| 1e5 times smaller at kappa 6 than at 2 on the disc) barely moves at the spec's gain
SEED_GAINS = (1.0, 1e2, 1e4)

KINDS = ("minimum", "saddle", "maximum", "degenerate")
log = logging.getLogger(__name__)


# -- batched evaluation ---------------------------------------------------------------------------
class _Evaluator:
    """P, grad P, the Hessian and the clearance of a design, on batches of points ``(N, n)``."""

    def __init__(self, design: Design, scale_samples: int = 256, seed: int = 0) -> None:
        self.design = design
        sym = design.symbolic
        self.n = design.n
        H, g = ca.hessian(sym.P, sym.x)
        clearance = ca.mmin(sym.betas)
        self._full = ca.Function("P_hess", [sym.x], [sym.P, g, H, clearance])
        self._grad = ca.Function("P_grad", [sym.x], [sym.P, g, clearance])
        self._betas = ca.Function("betas_jac", [sym.x], [sym.betas, ca.jacobian(sym.betas, sym.x)])
        self._maps: dict[tuple[str, int], ca.Function] = {}
        self.box = np.array(design.rank.box, dtype=float)
        self.diag = float(np.linalg.norm(self.box[:, 1] - self.box[:, 0]))
        self.target = np.array(design.spec.target, dtype=float)
        self.x0 = np.array(design.spec.x0, dtype=float)
        pts = free_sample(self, scale_samples, seed)
        gn = np.linalg.norm(self.grad(pts)[1], axis=1)
        gn = gn[np.isfinite(gn) & (gn > 0)]
        #: the typical size of |grad P| in the free space; tolerances on grad P are relative to it
        self.gscale = float(np.median(gn)) if gn.size else 1.0

    def _mapped(self, which: str, N: int) -> ca.Function:
        key = (which, N)
        if key not in self._maps:
            self._maps[key] = (self._full if which == "full" else self._grad).map(N)
        return self._maps[key]

    def grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``P (N,)``, ``grad P (N, n)``, clearance ``(N,)``."""
        X = np.atleast_2d(X)
        P, g, c = self._mapped("grad", X.shape[0])(X.T)
        return (np.array(P, float).ravel(), np.array(g, float).T, np.array(c, float).ravel())

    def boundary_distance(self, X: np.ndarray) -> np.ndarray:
        """``min_j beta_j / |grad beta_j|``: the distance to the boundary, to first order."""
        out = []
        for x in np.atleast_2d(X):
            b, J = (np.array(v, float) for v in self._betas(x))
            out.append(float(np.min(b.ravel() / np.maximum(np.linalg.norm(J, axis=1), 1e-300))))
        return np.array(out)

    def full(self, X: np.ndarray) -> tuple[np.ndarray, ...]:
        """``P``, ``grad P``, Hessian ``(N, n, n)``, clearance."""
        X = np.atleast_2d(X)
        N, n = X.shape
        P, g, H, c = self._mapped("full", N)(X.T)
        H = np.array(H, float).reshape(n, N, n).transpose(1, 0, 2)
        return (np.array(P, float).ravel(), np.array(g, float).T, H, np.array(c, float).ravel())


def free_sample(ev: _Evaluator, count: int, seed: int = 0, max_draws: int = 2_000_000
                ) -> np.ndarray:
    """A space-filling sample of the free space (randomly shifted Halton points of the sampling
    box kept where the clearance is positive): :func:`generator.symbolic.freespace.sample`."""
    return freespace.sample(ev.box, count, lambda pts: ev.grad(pts)[2], seed,
                            batch=max(256, 4 * count), max_draws=max_draws, spread=True)


# -- Newton on grad P = 0 -------------------------------------------------------------------------
def _solve(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched ``H d = rhs``; NaN rows where H is singular."""
    try:
        return np.linalg.solve(H, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full_like(rhs, np.nan)
        for i in range(len(H)):
            try:
                out[i] = np.linalg.solve(H[i], rhs[i])
            except np.linalg.LinAlgError:
                pass
        return out


def _newton(ev: _Evaluator, X0: np.ndarray, gtol: float, max_iter: int = 80
            ) -> tuple[np.ndarray, np.ndarray]:
    """Damped Newton on grad P = 0 with a backtracking line search on |grad P|^2, every trial
    point inside the free space. Returns the points and a mask of those that converged."""
    X = np.array(X0, dtype=float, copy=True)
    status = np.zeros(len(X), dtype=int)         # 0 running, 1 converged, 2 failed
    cap = 0.1 * ev.diag                          # the longest step
    ts = 0.5 ** np.arange(40)
    for _ in range(max_iter):
        act = np.flatnonzero(status == 0)
        if not act.size:
            break
        _, g, H, c = ev.full(X[act])
        gn = np.linalg.norm(g, axis=1)
        done = np.isfinite(gn) & (gn <= gtol)
        status[act[done]] = 1
        bad = ~np.isfinite(gn) | ~(c > 0)
        status[act[bad & ~done]] = 2
        keep = ~done & ~bad
        act, g, H, gn = act[keep], g[keep], H[keep], gn[keep]
        if not act.size:
            break
        f = gn ** 2
        moved = np.zeros(len(act), dtype=bool)
        for direction in ("newton", "descent"):
            todo = np.flatnonzero(~moved)
            if not todo.size:
                break
            if direction == "newton":
                d = _solve(H[todo], -g[todo])
                slope = -2.0 * f[todo]                       # d/dt |g(x + t d)|^2 at t = 0
            else:
                d = -np.einsum("nij,nj->ni", H[todo], g[todo])     # -grad(|g|^2)/2
                slope = -2.0 * np.sum(d * d, axis=1)
            dn = np.linalg.norm(d, axis=1)
            ok = np.isfinite(dn) & (dn > 0)
            scale = np.where(ok, np.minimum(1.0, cap / np.where(ok, dn, 1.0)), 0.0)
            d = np.where(ok[:, None], d * scale[:, None], 0.0)
            slope = slope * scale
            trial = X[act[todo]][:, None, :] + ts[None, :, None] * d[:, None, :]
            _, gt, ct = ev.grad(trial.reshape(-1, ev.n))
            ft = np.sum(gt ** 2, axis=1).reshape(len(todo), len(ts))
            ct = ct.reshape(len(todo), len(ts))
            good = (ct > 0) & np.isfinite(ft) & \
                (ft <= f[todo, None] + 1e-4 * ts[None, :] * slope[:, None]) & ok[:, None]
            first = np.where(good.any(axis=1), good.argmax(axis=1), -1)
            for k, j in enumerate(first):
                if j >= 0:
                    X[act[todo[k]]] = trial[k, j]
                    moved[todo[k]] = True
        status[act[~moved]] = 2
    _, g, _ = ev.grad(X)
    gn = np.linalg.norm(g, axis=1)
    return X, np.isfinite(gn) & (gn <= gtol)


# -- critical points ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CriticalPoint:
    """A zero of grad P in the free space, classified by the eigenvalues of the Hessian."""

    x: tuple[float, ...]
    kind: str                     # "minimum" | "saddle" | "maximum" | "degenerate"
    P: float
    eigenvalues: tuple[float, ...]
    is_target: bool

    def to_json(self) -> dict[str, Any]:
        return {"x": list(self.x), "kind": self.kind, "P": self.P,
                "eigenvalues": list(self.eigenvalues), "is_target": self.is_target}


def classify(eigenvalues: np.ndarray, tol: float = DEGENERATE_TOL) -> str:
    """The kind of a critical point from its Hessian eigenvalues."""
    lam = np.asarray(eigenvalues, float)
    big = float(np.max(np.abs(lam))) if lam.size else 0.0
    if big == 0.0 or np.any(np.abs(lam) <= tol * big):
        return "degenerate"
    if np.all(lam > 0):
        return "minimum"
    if np.all(lam < 0):
        return "maximum"
    return "saddle"


def _critical_point(ev: _Evaluator, x: np.ndarray) -> CriticalPoint:
    P, _, H, _ = ev.full(x[None, :])
    lam = np.linalg.eigvalsh(0.5 * (H[0] + H[0].T))
    return CriticalPoint(x=tuple(float(v) for v in x), kind=classify(lam), P=float(P[0]),
                         eigenvalues=tuple(float(v) for v in lam),
                         is_target=bool(np.linalg.norm(x - ev.target) <= DEDUP_TOL * ev.diag))


def _dedup(ev: _Evaluator, X: np.ndarray) -> list[np.ndarray]:
    reps: list[np.ndarray] = []
    for x in X:
        if all(np.linalg.norm(x - r) > DEDUP_TOL * ev.diag for r in reps):
            reps.append(x)
    return reps


def critical_points(design: Design, samples: int = 400, seed: int = 0,
                    extra_starts: Sequence[Sequence[float]] | None = None,
                    runs: int = SEED_RUNS) -> list[CriticalPoint]:
    """The critical points of P found in the free space (inside ``navigation.bounds`` when the
    spec sets them), sorted by P.

    Multi-start damped Newton from a space-filling sample of the free space, x0, the target,
    the end of the ideal gradient flow from x0 (or ``extra_starts`` instead of that flow end)
    and the ends of ``runs`` closed-loop runs (:func:`run_ends`; 0: none); converged to
    |grad P| <= 1e-10 times the median |grad P| over the free space, de-duplicated to 1e-6 of
    the box diagonal, and classified by the Hessian's eigenvalues. Points Newton
    finds on the boundary (within 1e-6 of the box diagonal, or, for a navigation function,
    with 1 - P <= 1e-13) are not critical points of the interior and are left out."""
    ev = _Evaluator(design, seed=seed)
    return _critical_points(ev, samples, seed, extra_starts, runs)[0]


def outside_bounds(design: Design, x: Sequence[float] | np.ndarray) -> bool:
    """Whether x lies outside ``navigation.bounds`` (by more than 1e-9 of a bound's width);
    False without bounds."""
    bounds = design.spec.bounds
    if bounds is None:
        return False
    return any(not lo - 1e-9 * (hi - lo) <= v <= hi + 1e-9 * (hi - lo)
               for v, (lo, hi) in zip(x, bounds))


def run_ends(design: Design, runs: int = SEED_RUNS, intervals: int = SEED_INTERVALS,
             seed: int = 0) -> np.ndarray:
    """Where the compiled closed loop (``<name>_simulate_batch``) ends from ``runs`` free-space
    starts (:func:`generator.tools.sweep.sample_starts`), ``intervals`` intervals at eps / 16,
    once per gain of :data:`SEED_GAINS`: the ends of the runs that stayed in the free space.
    Runs that stall do so at the minima of P, which Newton from a space-filling sample can miss
    (their basins for Newton are small where P is flat). Deterministic from ``seed``."""
    from .. import build
    from ..runtime.bindings import OK
    from ..spec.reader import EPSILON_RANGE, MAX_GAMMA
    from ..tools.sweep import sample_starts

    if runs <= 0:
        return np.zeros((0, design.n))
    ctl = build(design)
    starts = sample_starts(design, runs, seed)
    eps = max(design.epsilon / SEED_EPS_DIVISOR, EPSILON_RANGE[0])
    ends = []
    for gain in SEED_GAINS:
        out = ctl.simulate_batch(starts, intervals, epsilon=eps,
                                 gamma=min(design.gamma * gain, MAX_GAMMA))
        ends.append(out["x"][(out["status"] == OK) & np.all(np.isfinite(out["x"]), axis=1)])
    return np.vstack(ends)


def _critical_points(ev: _Evaluator, samples: int, seed: int,
                     extra_starts: Sequence[Sequence[float]] | None, runs: int = SEED_RUNS
                     ) -> tuple[list[CriticalPoint], int, list[CriticalPoint]]:
    """The critical points inside the bounds, how many starts converged onto the boundary (set
    aside), and the critical points outside ``navigation.bounds`` (set apart: Newton may run
    out of the box, e.g. where P is flat near 1 far from the obstacles)."""
    if extra_starts is None:
        end, _, _, _ = _integrate(ev, ev.x0[None, :], ev.design.gamma,
                                  _default_t_max(ev.design),
                               FLOW_TOL * ev.gscale)
        extra_starts = [end[0]]
    starts = [free_sample(ev, samples, seed), ev.x0[None, :], ev.target[None, :]]
    starts += [np.asarray(s, float)[None, :] for s in extra_starts]
    starts.append(run_ends(ev.design, runs, seed=seed))
    X, ok = _newton(ev, np.vstack(starts), GRAD_TOL * ev.gscale)
    found = X[ok]
    P = ev.grad(found)[0] if len(found) else np.zeros(0)
    found = found[np.argsort(P, kind="stable")]
    P = P[np.argsort(P, kind="stable")]
    near = ev.boundary_distance(found) <= BOUNDARY_TOL * ev.diag if len(found) else \
        np.zeros(0, bool)
    if kind_of(ev.design.spec).navigation_function:
        near |= 1.0 - P <= FLAT_TOL
    artifacts = int(np.count_nonzero(near))
    points = [_critical_point(ev, x) for x in _dedup(ev, found[~near])]
    return ([c for c in points if not outside_bounds(ev.design, c.x)], artifacts,
            [c for c in points if outside_bounds(ev.design, c.x)])


# -- the ideal gradient flow ----------------------------------------------------------------------
# Dormand-Prince 5(4) coefficients (autonomous right-hand side: the nodes c_i are not needed)
_A = [[], [1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
      [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
      [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
      [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]]
_B = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
_E = _B - np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100,
                    1 / 40])


def _default_t_max(design: Design) -> float:
    return 1e4 / design.gamma


def _integrate(ev: _Evaluator, X0: np.ndarray, gamma: float, t_max: float, gtol: float,
               rtol: float = 1e-12, max_steps: int = 200_000, radius: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """Integrate ``x' = -gamma grad P(x)`` for a batch of starts with a shared adaptive step.

    Each member stops when |grad P| <= gtol ("converged"), when it leaves the free space or at
    ``t_max``. Returns the end points, the end times, the statuses and the arrival times: the
    first time within ``radius`` of the target (the distance interpolated linearly over the
    step that crosses it), inf for none."""
    X = np.array(X0, dtype=float, copy=True)
    N = len(X)
    T = np.zeros(N)
    arrival = np.where(np.linalg.norm(X - ev.target, axis=1) <= radius, 0.0, np.inf)
    status = ["running"] * N
    atol = rtol * ev.diag
    _, g, c = ev.grad(X)
    for i in range(N):
        if np.linalg.norm(g[i]) <= gtol:
            status[i] = "converged"
        elif not c[i] > 0:
            status[i] = "left the free space"
    t = 0.0
    speed = float(np.max(gamma * np.linalg.norm(g, axis=1)))
    h = min(0.01 * ev.diag / max(speed, 1e-300), t_max / 10)
    act = np.array([s == "running" for s in status])
    K1 = -gamma * g
    for _ in range(max_steps):
        idx = np.flatnonzero(act)
        if not idx.size or t >= t_max:
            break
        h = min(h, t_max - t)
        x = X[idx]
        k = [K1[idx]]
        for s in range(1, 7):
            xs = x + h * sum(a * k[j] for j, a in enumerate(_A[s]))
            _, gs, _ = ev.grad(xs)
            k.append(-gamma * gs)
        x_new = x + h * sum(b * kk for b, kk in zip(_B, k) if b)
        err = h * sum(e * kk for e, kk in zip(_E, k))
        scale = atol + rtol * np.maximum(np.abs(x), np.abs(x_new))
        en = float(np.max(np.sqrt(np.mean((err / scale) ** 2, axis=1)))) \
            if np.all(np.isfinite(err)) and np.all(np.isfinite(x_new)) else np.inf
        if en <= 1.0:
            t += h
            _, g_new, c_new = ev.grad(x_new)
            X[idx], K1[idx] = x_new, -gamma * g_new
            for r, i in enumerate(idx.tolist()):
                T[i] = t
                far, near = (float(np.linalg.norm(y - ev.target)) for y in (x[r], x_new[r]))
                if arrival[i] == np.inf and near <= radius:     # linear in the distance
                    arrival[i] = t - h * (radius - near) / max(far - near, 1e-300)
                if not c_new[r] > 0:
                    status[i] = "left the free space"
                elif np.linalg.norm(g_new[r]) <= gtol:
                    status[i] = "converged"
            act = np.array([s == "running" for s in status])
            h *= min(5.0, 0.9 * en ** -0.2) if en > 0 else 5.0
        else:
            h *= max(0.2, 0.9 * en ** -0.2) if np.isfinite(en) else 0.2
            if h < 1e-14 * max(t, 1.0):
                for i in idx.tolist():
                    status[i] = "step size underflow"
                break
    for i in np.flatnonzero(act).tolist():
        status[i] = "t_max reached"
        T[i] = t
    return X, T, status, arrival


@dataclass(frozen=True)
class Flow:
    """Where the ideal gradient flow from a start ends."""

    reaches_target: bool
    end: tuple[float, ...]
    kind: str        # kind of the critical point at the end, or "unfinished" / "left free space"
    time: float
    perturbed: list[dict]       # for a saddle: where slightly perturbed starts flow
    P: float = float("nan")
    status: str = ""
    start: tuple[float, ...] = ()
    #: the first time within the run's tolerance of the target (1 % of the box diagonal, as
    #: ``run`` and ``sweep`` count arrival), None if the flow never comes that close
    time_to_target: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"reaches_target": self.reaches_target, "end": list(self.end), "kind": self.kind,
                "time": self.time, "P": self.P, "status": self.status, "start": list(self.start),
                "time_to_target": self.time_to_target, "perturbed": self.perturbed}


def _end_of_flow(ev: _Evaluator, x: np.ndarray, status: str) -> tuple[np.ndarray, str, float]:
    """Polish a flow's end to the nearby critical point and classify it."""
    P = float(ev.grad(x[None, :])[0][0])
    if status == "left the free space":
        return x, "left free space", P
    if status != "converged":
        return x, "unfinished", P
    X, ok = _newton(ev, x[None, :], GRAD_TOL * ev.gscale, max_iter=30)
    y = X[0] if ok[0] and np.linalg.norm(X[0] - x) <= 1e-3 * ev.diag else x
    cp = _critical_point(ev, y)
    return y, cp.kind, cp.P


def gradient_flow(design: Design, x0: Sequence[float] | None = None, t_max: float | None = None,
                  tol: float = FLOW_TOL, directions: int = 6, seed: int = 0) -> Flow:
    """The ideal flow ``x' = -gamma grad P(x)`` from x0 (default: the spec's), until
    |grad P| <= tol times the median |grad P| over the free space or ``t_max`` (default
    1e4/gamma). The end is polished to a critical point and classified; if it is a saddle,
    ``directions`` starts x0 + 1e-6 * diag(box) * (random unit vectors) are followed too."""
    ev = _Evaluator(design, seed=seed)
    return _gradient_flow(ev, x0, t_max, tol, directions, seed)


def _gradient_flow(ev: _Evaluator, x0: Sequence[float] | None, t_max: float | None, tol: float,
                   directions: int, seed: int) -> Flow:
    design = ev.design
    start = ev.x0 if x0 is None else np.asarray(x0, float)
    t_max = _default_t_max(design) if t_max is None else float(t_max)
    gtol = tol * ev.gscale
    from ..tools.sweep import default_tolerance

    X, T, status, arrival = _integrate(ev, start[None, :], design.gamma, t_max, gtol,
                                       radius=default_tolerance(design))
    end, kind, P = _end_of_flow(ev, X[0], status[0])
    perturbed: list[dict] = []
    if kind == "saddle" and directions > 0:
        rng = np.random.default_rng(seed)
        u = rng.standard_normal((directions, ev.n))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        delta = PERTURBATION * ev.diag
        Xp, Tp, sp, _ = _integrate(ev, start[None, :] + delta * u, design.gamma, t_max, gtol)
        for i in range(directions):
            e, k, p = _end_of_flow(ev, Xp[i], sp[i])
            perturbed.append({
                "direction": [float(v) for v in u[i]], "offset": delta,
                "end": [float(v) for v in e], "kind": k, "P": p, "time": float(Tp[i]),
                "status": sp[i],
                "reaches_target": bool(np.linalg.norm(e - ev.target) <= DEDUP_TOL * ev.diag)})
    return Flow(reaches_target=bool(np.linalg.norm(end - ev.target) <= DEDUP_TOL * ev.diag),
                end=tuple(float(v) for v in end), kind=kind, time=float(T[0]),
                perturbed=perturbed, P=P, status=status[0],
                start=tuple(float(v) for v in start),
                time_to_target=None if arrival[0] == np.inf else float(arrival[0]))


# -- kappa ----------------------------------------------------------------------------------------
def with_kappa(design: Design, kappa: float) -> Design:
    """The design with the navigation function's kappa changed (the rank check is unaffected)."""
    spec = dataclasses.replace(design.spec, kappa=float(kappa))
    sym = design.symbolic
    return dataclasses.replace(design, spec=spec, symbolic=build_symbolic(
        spec, sym.geometry, design.columns, sym.F))


def kappa_scan(design: Design, kappas: Sequence[float] = (1, 2, 3, 4, 6, 8),
               samples: int = 400, seed: int = 0, t_max: float | None = None) -> list[dict]:
    """Per kappa of the navigation function (not for a custom potential): the critical points
    besides the target, P(x0), |grad P(x0)|, where the ideal flow from x0 ends (by ``t_max``),
    and ``flat_fraction``, the share of free-space samples where 1 - P < 1e-8 (P numerically
    flat: tiny gradients, tiny controls)."""
    if not kind_of(design.spec).navigation_function:
        raise ValueError("kappa_scan needs a navigation function (the spec sets another potential)")
    rows = []
    for kappa in kappas:
        start = time.perf_counter()
        d = with_kappa(design, kappa)
        ev = _Evaluator(d, seed=seed)
        flow = _gradient_flow(ev, None, t_max, FLOW_TOL, 0, seed)
        cps, artifacts, _ = _critical_points(ev, samples, seed, [flow.end])
        P0, g0, _ = ev.grad(ev.x0[None, :])
        Ps = ev.grad(free_sample(ev, samples, seed + 1))[0]

        def pts(kind: str) -> list[dict]:
            return [{"x": list(c.x), "P": c.P} for c in cps if c.kind == kind and not c.is_target]
        rows.append({
            "kappa": float(kappa), "P_x0": float(P0[0]),
            "grad_norm_x0": float(np.linalg.norm(g0[0])),
            "target_found": any(c.is_target for c in cps),
            "spurious_minima": pts("minimum"), "saddles": pts("saddle"),
            "maxima": pts("maximum"), "degenerate": pts("degenerate"),
            "boundary_artifacts": artifacts,
            "flat_fraction": float(np.mean(1.0 - Ps < 1e-8)),
            "flow_kind": flow.kind, "flow_reaches_target": flow.reaches_target,
            "flow_end": list(flow.end), "flow_P": flow.P, "flow_time": flow.time,
            "wall_s": time.perf_counter() - start})
    return rows


# -- escape chains --------------------------------------------------------------------------------
#: how far the escape's first look past a saddle goes: this share of the distance from the saddle
#: to the critical point the unstable direction leads to (then halved, :data:`ESCAPE_TRIES` times)
ESCAPE_REACH = 0.25
ESCAPE_TRIES = 4
#: the two exits of a saddle are probed by the ideal flow from this times the box diagonal away
EXIT_OFFSET = 1e-3
#: a leg reaches its waypoint when the ideal flow ends within this times the box diagonal of it
LEG_TOL = 1e-3


def with_target(design: Design, target: Sequence[float] | np.ndarray) -> Design:
    """The design with another target x* (P, its gradient and the coefficients change; the
    rank check and the index sets do not)."""
    spec = dataclasses.replace(design.spec, target=tuple(float(v) for v in target))
    sym = design.symbolic
    return dataclasses.replace(design, spec=spec, symbolic=build_symbolic(
        spec, sym.geometry, design.columns, sym.F))


@dataclass(frozen=True)
class Leg:
    """One leg of an escape: the ideal flow of P with ``waypoint`` as its target, from ``start``
    (a spurious minimum, or the previous waypoint), ends at ``end``."""

    start: tuple[float, ...]
    waypoint: tuple[float, ...]
    saddle: tuple[float, ...] | None     # the saddle the waypoint lies past (None: the target,
                                         # or a given chain's waypoint)
    end: tuple[float, ...]
    time: float
    reaches: bool

    def to_json(self) -> dict[str, Any]:
        return {"start": list(self.start), "waypoint": list(self.waypoint),
                "saddle": None if self.saddle is None else list(self.saddle),
                "end": list(self.end), "time": self.time, "reaches": self.reaches}


@dataclass(frozen=True)
class Escape:
    """An escape chain from a spurious minimum of P: waypoints just past the saddles between it
    and the target, each checked by the ideal flow (``legs``, the last one to the target)."""

    minimum: tuple[float, ...]
    waypoints: tuple[tuple[float, ...], ...]      # the target not included
    legs: tuple[Leg, ...]
    reason: str = ""                              # why there is no (checked) chain
    #: the safe step's closed loop from starts next to the minimum: (reached the target, runs)
    trials: tuple[int, int] | None = None

    @property
    def ok(self) -> bool:
        return bool(self.legs) and all(leg.reaches for leg in self.legs)

    def describe(self) -> str:
        """One line: the chain, or why there is none."""
        where = f"from the spurious minimum at {_fmt(self.minimum)}"
        if not self.waypoints:
            return f"no escape {where}: {self.reason}"
        chain = " -> ".join(_fmt(w) for w in self.waypoints) + " -> the target"
        missed = [leg for leg in self.legs[:-1] if not leg.reaches]
        if self.ok:
            checked = "the ideal flow reaches every waypoint and then the target"
        elif self.legs and self.legs[-1].reaches:
            checked = (f"the ideal flow misses the waypoint {_fmt(missed[0].waypoint)}, stalling "
                       f"at {_fmt(missed[0].end)}; from there on the chain reaches the target")
        else:
            checked = "NOT confirmed: the ideal flow does not reach the target along the chain"
        if self.trials is not None:
            checked += (f"; the safe step follows it to the target from {self.trials[0]} of "
                        f"{self.trials[1]} starts next to the minimum")
        return f"escape {where}: {chain} ({checked})"

    def to_json(self) -> dict[str, Any]:
        return {"minimum": list(self.minimum), "waypoints": [list(w) for w in self.waypoints],
                "ok": self.ok, "legs": [leg.to_json() for leg in self.legs],
                "reason": self.reason,
                "trials": None if self.trials is None else
                {"reached": self.trials[0], "runs": self.trials[1]}}


def escape_near(escapes: Sequence[Escape], x: Sequence[float], tolerance: float
                ) -> Escape | None:
    """The escape of the spurious minimum within ``tolerance`` of x (the nearest), if any: what
    a run that ended at x could follow (``describe()`` says it in one line)."""
    near = [(float(np.linalg.norm(np.subtract(e.minimum, x))), i) for i, e in enumerate(escapes)]
    near = [(d, i) for d, i in near if d <= tolerance]
    return escapes[min(near)[1]] if near else None


def _unstable(c: CriticalPoint, ev: _Evaluator) -> np.ndarray | None:
    """The unstable direction of an index-1 saddle (unit eigenvector of its one negative
    Hessian eigenvalue); None for other saddles."""
    _, _, H, _ = ev.full(np.array(c.x)[None, :])
    lam, vec = np.linalg.eigh(0.5 * (H[0] + H[0].T))
    if np.count_nonzero(lam < 0) != 1:
        return None
    return np.asarray(vec[:, int(np.argmin(lam))], float)


def _flow_to(ev: _Evaluator, starts: np.ndarray) -> list[tuple[np.ndarray, str, float]]:
    """The ideal flow of ``ev``'s P from each start: (polished end, kind, time)."""
    X, T, status, _ = _integrate(ev, starts, ev.design.gamma, _default_t_max(ev.design),
                              FLOW_TOL * ev.gscale)
    return [(*_end_of_flow(ev, X[i], status[i])[:2], float(T[i])) for i in range(len(starts))]


def _match(x: np.ndarray, nodes: list[np.ndarray], tol: float) -> int | None:
    for i, y in enumerate(nodes):
        if np.linalg.norm(x - y) <= tol:
            return i
    return None


def escape_chains(design: Design, points: Sequence[CriticalPoint] | None = None,
                  seed: int = 0) -> list[Escape]:
    """For each spurious minimum of P (of ``points``, default :func:`critical_points`) an escape
    chain through the index-1 saddles next to it.

    The saddles' two exits are probed with the ideal flow from ``saddle +- 1e-3 diag v`` (v the
    unstable direction): an exit leads to the target, to a minimum or elsewhere, which links
    the minima and the target into a graph. The shortest path from a minimum to the target gives
    the saddles to pass; past each, the waypoint ``w = saddle + t v`` on the side leading on,
    with t a quarter of the way to the next critical point, halved until the checks hold: w is
    in the free space, the ideal flow of P from w goes on (not back), and the ideal flow of P
    with w as its target goes from the previous point (the minimum, then the previous waypoint)
    to within 1e-3 diag of w. The last leg is the flow of P from the last waypoint."""
    ev = _Evaluator(design, seed=seed)
    cps = list(points) if points is not None else _critical_points(ev, 400, seed, None)[0]
    tol = LEG_TOL * ev.diag
    minima = [c for c in cps if c.kind == "minimum" and not c.is_target]
    nodes = [ev.target] + [np.array(c.x) for c in minima]         # 0: the target
    # edges: node -> (next node, saddle, direction towards the next node)
    edges: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {i: [] for i in range(len(nodes))}
    saddles = [(np.array(c.x), v) for c in cps if c.kind == "saddle"
               for v in [_unstable(c, ev)] if v is not None]
    if saddles and minima:
        probes = np.vstack([s + sign * EXIT_OFFSET * ev.diag * v
                            for s, v in saddles for sign in (1.0, -1.0)])
        ends = _flow_to(ev, probes)
        for k, (s, v) in enumerate(saddles):
            plus = _match(ends[2 * k][0], nodes, tol) if ends[2 * k][1] == "minimum" else None
            minus = _match(ends[2 * k + 1][0], nodes, tol) \
                if ends[2 * k + 1][1] == "minimum" else None
            if plus is not None and minus is not None and plus != minus:
                edges[minus].append((plus, s, v))
                edges[plus].append((minus, s, -v))
    return [_escape(ev, design, nodes, edges, i, tol) for i in range(1, len(nodes))]


def _escape(ev: _Evaluator, design: Design, nodes: list[np.ndarray],
            edges: dict[int, list[tuple[int, np.ndarray, np.ndarray]]], start: int,
            tol: float) -> Escape:
    minimum = tuple(float(v) for v in nodes[start])
    path = _shortest_path(edges, start)
    if path is None:
        return Escape(minimum, (), (), "no chain of index-1 saddles links it to the target")
    legs: list[Leg] = []
    previous = nodes[start]
    for node, s, v in path:
        leg = None
        reach = ESCAPE_REACH * float(np.linalg.norm(nodes[node] - s))
        for _ in range(ESCAPE_TRIES):
            w = s + reach * v
            reach /= 2
            on = _flow_to(ev, w[None, :])[0]
            if not ev.grad(w[None, :])[2][0] > 0 or on[1] != "minimum" or \
                    np.linalg.norm(on[0] - nodes[node]) > tol:
                continue
            leg = _leg(_Evaluator(with_target(design, w)), previous, s, tol)
            if leg.reaches:
                break
        if leg is None:
            return Escape(minimum, (), tuple(legs), f"no waypoint past the saddle at "
                          f"{_fmt(s.tolist())} leads on to the next critical point")
        legs.append(leg)
        previous = np.array(leg.waypoint)
    legs.append(_leg(ev, previous, None, tol))
    return Escape(minimum, tuple(leg.waypoint for leg in legs[:-1]), tuple(legs))


def _leg(ev: _Evaluator, start: np.ndarray, saddle: np.ndarray | None, tol: float) -> Leg:
    """The ideal flow of ``ev``'s P (its target: the leg's waypoint) from ``start``."""
    end, _, t = _flow_to(ev, np.asarray(start, float)[None, :])[0]
    return Leg(tuple(float(x) for x in start), tuple(float(x) for x in ev.target),
               None if saddle is None else tuple(float(x) for x in saddle),
               tuple(float(x) for x in end), t, bool(np.linalg.norm(end - ev.target) <= tol))


def check_chain(design: Design, start: Sequence[float], waypoints: Sequence[Sequence[float]],
                seed: int = 0) -> Escape:
    """A given chain (the spec's waypoints, or one placed by hand) checked like the computed
    ones: the ideal flow from ``start`` to each waypoint in turn, then to the target. A leg that
    misses its waypoint (the flow stalls elsewhere) is followed, as a run's stall rule does, by
    the next leg from where it stalled."""
    ev = _Evaluator(design, seed=seed)
    tol = LEG_TOL * ev.diag
    legs: list[Leg] = []
    previous = np.asarray(start, float)
    for w in waypoints:
        legs.append(_leg(_Evaluator(with_target(design, w), seed=seed), previous, None, tol))
        previous = np.array(legs[-1].end)
    legs.append(_leg(ev, previous, None, tol))
    return Escape(tuple(float(v) for v in start),
                  tuple(tuple(float(v) for v in w) for w in waypoints), tuple(legs))


def _shortest_path(edges: dict[int, list[tuple[int, np.ndarray, np.ndarray]]], start: int
                   ) -> list[tuple[int, np.ndarray, np.ndarray]] | None:
    """Breadth first from ``start`` to node 0 (the target): the (node, saddle, direction) hops."""
    came: dict[int, tuple[int, np.ndarray, np.ndarray] | None] = {start: None}
    queue = [start]
    while queue:
        here = queue.pop(0)
        if here == 0:
            break
        for there, s, v in edges[here]:
            if there not in came:
                came[there] = (here, s, v)
                queue.append(there)
    if 0 not in came:
        return None
    hops: list[tuple[int, np.ndarray, np.ndarray]] = []
    node = 0
    while (back := came[node]) is not None:
        here, s, v = back
        hops.append((node, s, v))
        node = here
    return hops[::-1]


# -- control effort -------------------------------------------------------------------------------
def _coefficients(design: Design, X: np.ndarray) -> np.ndarray:
    sym, N, n = design.symbolic, len(X), design.n
    F = np.array(sym.F_fun.map(N)(X.T), float).reshape(n, N, n).transpose(1, 0, 2)
    g = np.array(sym.grad_fun.map(N)(X.T), float).T
    return -design.gamma * np.linalg.solve(F, g[..., None])[..., 0]


def _frequencies(design: Design) -> list[dict]:
    w = 2.0 * math.pi / design.epsilon
    out = []
    for kind, inputs, K, _ in design.columns:
        if kind == "S2":
            out.append({"term": f"S2 {list(inputs)}", "K": K[0], "rad_s": K[0] * w})
        elif kind == "S3":
            out += [{"term": f"S3 {list(inputs)} cos", "K": K[0], "rad_s": K[0] * w},
                    {"term": f"S3 {list(inputs)} sin", "K": K[1], "rad_s": K[1] * w}]
    return out


def effort_bound(design: Design, a: np.ndarray) -> np.ndarray:
    """The first line of eq. ``est_u``: a bound on max_t sum_i |u_i| for coefficients ``a``
    ``(N, n)`` held over an interval."""
    a = np.atleast_2d(np.abs(a))
    eps = design.epsilon
    total = np.zeros(len(a))
    for kind, _, K, col in design.columns:
        if kind == "S1":
            total += a[:, col]
        elif kind == "S2":
            total += 4.0 * np.sqrt(math.pi * K[0] * a[:, col] / eps)
        else:
            K1, K2 = K
            total += 6.0 * np.cbrt(2.0 * math.pi ** 2 / eps ** 2) * np.cbrt(abs(K2 ** 2 - K1 ** 2)
                                                                           * a[:, col])
    return total


def control_effort(design: Design, trajectory_x: np.ndarray, tau_points: int | None = None
                   ) -> dict:
    """The controls over a trajectory's samples x_j (a(x_j) held, a fine tau grid over
    [0, eps)): the largest |u_k| and sum_k |u_k|, the highest angular frequency, and the bound
    of eq. ``est_u`` at x0 and at every sample."""
    X = np.atleast_2d(np.asarray(trajectory_x, float))
    eps, m = design.epsilon, design.m
    freqs = _frequencies(design)
    k_top = max([f["K"] for f in freqs] + [K1 + K2 for K1, K2 in design.columns.K3] + [1])
    T = tau_points or max(256, 64 * k_top)
    taus = np.arange(T) * (eps / T)
    A = _coefficients(design, X)
    U = np.zeros(len(X))
    umax = np.zeros((len(X), m))
    chunk = max(1, 200_000 // T)
    for s in range(0, len(X), chunk):
        a = A[s:s + chunk]
        N = len(a)
        fun = design.symbolic.control_fun.map(N * T)
        u = np.abs(np.array(fun(np.tile(taus, N)[None, :], np.repeat(a, T, axis=0).T), float))
        u = u.reshape(m, N, T)
        U[s:s + N] = u.sum(axis=0).max(axis=1)
        umax[s:s + N] = u.max(axis=2).T
    bound = effort_bound(design, A)
    bound_x0 = float(effort_bound(design, _coefficients(design, np.array([design.spec.x0])))[0])
    j = int(np.argmax(U))
    w = 2.0 * math.pi / eps
    top = max(freqs, key=lambda f: f["rad_s"]) if freqs else None
    return {
        "samples": len(X), "tau_points": T,
        "max_abs_u": float(umax.max()), "max_abs_u_per_input": [float(v) for v in umax.max(0)],
        "max_sum_abs_u": float(U[j]), "argmax_sample": j,
        "bound_at_argmax": float(bound[j]), "bound_x0": bound_x0,
        "U_x0": float(U[0]) if np.allclose(X[0], design.spec.x0) else None,
        "bound_holds": bool(np.all(U <= bound * (1 + 1e-12) + 1e-300)),
        "max_ratio_to_bound": float(np.max(U / np.maximum(bound, 1e-300))),
        "max_frequency_rad_s": top["rad_s"] if top else 0.0,
        "max_frequency_term": top["term"] if top else None,
        "max_frequency_hz": (top["rad_s"] / (2 * math.pi)) if top else 0.0,
        "product_frequency_rad_s": max([(K1 + K2) * w for K1, K2 in design.columns.K3],
                                       default=0.0),
        "frequencies": freqs,
    }


# -- eps ------------------------------------------------------------------------------------------
def _eps_run(design: Design, e: float, intervals: int) -> tuple[np.ndarray, int, str, float]:
    """Simulate ``intervals`` intervals from x0 with the generated C at sampling interval e,
    the paper's plain controller (``safeguard = "off"``): the safe step accepts only intervals
    that keep P from rising, so with it every eps would pass."""
    from .. import build
    from ..runtime.bindings import OK, STATUS

    spec = design.spec
    d = design if e == design.epsilon and spec.safeguard.mode == "off" else with_runtime(
        design, epsilon=e, safeguard=dataclasses.replace(spec.safeguard, mode="off"))
    traj, min_clearance, completed, status = build(d).run(design.spec.x0, intervals)
    text = "ok" if status == OK else STATUS.get(status, f"status {status}")
    return traj, completed, text, min_clearance


def decrease_flags(P: np.ndarray) -> dict:
    """Where P(x_{j+1}) exceeds P(x_j) by more than round-off: ROUNDOFF times the larger of
    |P_j| and |P(x0)| (near the target P is tiny and its round-off is set by the states)."""
    P = np.asarray(P, float)
    dP = np.diff(P)
    tol = ROUNDOFF * np.maximum(np.abs(P[:-1]), abs(P[0]))
    up = np.flatnonzero(dP > tol)
    return {"increases": int(up.size), "raw_increases": int(np.count_nonzero(dP > 0)),
            "first_increase": int(up[0]) if up.size else None,
            "max_increase": float(dP.max()) if dP.size else 0.0}


def largest_decreasing_eps(design: Design, grid: Sequence[float] | None = None,
                           duration: float | None = None, max_intervals: int = MAX_INTERVALS,
                           _keep: dict | None = None) -> dict:
    """For each eps of a descending grid (default: the spec's eps times 16, 8, ..., 1/16, both
    ways from it, within the reader's eps range), simulate from x0 with the generated C (the
    paper's plain controller, whatever the spec's safeguard) and report whether P decreased
    over every interval (Step 3 of the proof) and the run stayed in the free space; the
    largest such eps.

    Each run simulates min(duration/eps, max_intervals) intervals (duration: the spec's)."""
    from ..spec.reader import EPSILON_RANGE

    eps0 = design.epsilon
    low, high = EPSILON_RANGE
    grid = sorted({float(e) for e in (grid or [eps0 * 2.0 ** k for k in EPS_POWERS
                                               if low <= eps0 * 2.0 ** k <= high])},
                  reverse=True)
    duration = float(duration or design.spec.duration)
    rows = []
    for e in grid:
        start = time.perf_counter()
        wanted = interval_count(duration, e)
        intervals = min(wanted, max_intervals)
        traj, completed, status, min_clearance = _eps_run(design, e, intervals)
        if _keep is not None and e == eps0:
            _keep["trajectory"] = traj
        P = np.array(design.symbolic.P_fun.map(len(traj))(traj.T), float).ravel()
        flags = decrease_flags(P)
        rows.append({
            "epsilon": e, "intervals": intervals, "capped": intervals < wanted,
            "completed": completed, "status": status, "min_beta": min_clearance,
            "simulated_time": completed * e, "P_start": float(P[0]), "P_end": float(P[-1]),
            "final_distance": float(np.linalg.norm(traj[-1] - np.array(design.spec.target))),
            **flags, "decreasing": flags["increases"] == 0 and status == "ok",
            "wall_s": time.perf_counter() - start})
    ok = [r["epsilon"] for r in rows if r["decreasing"]]
    return {"grid": rows, "largest": max(ok) if ok else None, "duration": duration,
            "max_intervals": max_intervals,
            "note": f"each eps simulated min(duration/eps, {max_intervals}) intervals from x0 "
                    f"with the generated C (double), the paper's plain controller (safeguard "
                    f"off); 'decreasing' means P(x_(j+1)) <= P(x_j) "
                    f"up to {ROUNDOFF:g} max(|P|, P(x0)) for every interval and the run stayed "
                    f"in the free space"}


# -- everything -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Diagnosis:
    """The critical points of P, the escape chains from its spurious minima, the ideal flow from
    x0, the kappa scan (navigation functions only), the control effort and the largest eps for
    which P decreased."""

    critical_points: list[CriticalPoint]
    flow: Flow
    kappa: list[dict] | None
    effort: dict
    eps: dict
    name: str = ""
    epsilon: float = float("nan")
    boundary_artifacts: int = 0
    timings: dict = field(default_factory=dict)
    escapes: list[Escape] = field(default_factory=list)
    given_chain: list[Escape] = field(default_factory=list)   # the spec's waypoints, checked
    #: critical points Newton found outside ``navigation.bounds``: not listed with the others
    outside_bounds: list[CriticalPoint] = field(default_factory=list)
    duration: float = float("nan")                            # simulation.duration

    @property
    def duration_too_short(self) -> bool:
        """The ideal flow from x0 needs longer than the duration to come near the target."""
        t = self.flow.time_to_target
        return t is not None and self.duration < t

    def to_json(self) -> dict:
        return {"name": self.name, "epsilon": self.epsilon,
                "boundary_artifacts": self.boundary_artifacts,
                "critical_points": [c.to_json() for c in self.critical_points],
                "outside_bounds": [c.to_json() for c in self.outside_bounds],
                "duration": {"value": self.duration,
                             "flow_time_to_target": self.flow.time_to_target,
                             "too_short": self.duration_too_short},
                "escapes": [e.to_json() for e in self.escapes],
                "given_chain": [e.to_json() for e in self.given_chain],
                "flow": self.flow.to_json(), "kappa": self.kappa, "effort": self.effort,
                "eps": self.eps, "timings": self.timings}

    def summary(self) -> list[str]:
        """The findings in plain words, one sentence per line."""
        return (self._point_lines() + [e.describe() for e in self.escapes]
                + ["navigation.waypoints: " + e.describe() for e in self.given_chain]
                + self._flow_lines() + self._kappa_lines()
                + self._effort_lines() + self._eps_lines())

    def headlines(self) -> list[str]:
        """The few lines a terminal summary shows: what P has, where the flow goes, which eps."""
        return self._point_lines()[:1] + self._flow_lines() + self._eps_lines()

    def _outside_lines(self) -> list[str]:
        if not self.outside_bounds:
            return []
        return [f"outside navigation.bounds, not listed above: {len(self.outside_bounds)} "
                f"critical point(s) Newton ran out to: " + "; ".join(
                    f"a {c.kind} at {_fmt(c.x)} (P = {c.P:.4g})" for c in self.outside_bounds)
                + "."]

    def _point_lines(self) -> list[str]:
        lines = []
        cps = self.critical_points
        others = [c for c in cps if not c.is_target]
        target = [c for c in cps if c.is_target]
        lines.append(
            f"{len(cps)} critical point(s) of P found in the free space: "
            + ("the target (" + ("a " + target[0].kind if target else "") + ")"
               if target else "not the target")
            + (f" and {len(others)} other(s)" if others else ", nothing else") + ".")
        for c in others:
            what = {"minimum": "a spurious local minimum", "saddle": "a saddle",
                    "maximum": "a local maximum", "degenerate": "a degenerate critical point"}
            lines.append(f"{what[c.kind]} at {_fmt(c.x)} (P = {c.P:.4g}, Hessian eigenvalues "
                         f"{_fmt(c.eigenvalues, 3)})")
        return lines + self._outside_lines()

    def _flow_lines(self) -> list[str]:
        lines = []
        f = self.flow
        if f.reaches_target:
            lines.append(f"the ideal gradient flow from x0 reaches the target (|grad P| tiny "
                         f"after t = {f.time:.4g}).")
        elif f.kind == "saddle":
            lines.append(
                f"the ideal gradient flow from x0 ends at a saddle at {_fmt(f.end)} "
                f"(P = {f.P:.4g}) after t = {f.time:.4g}: x0 lies on its stable manifold, so "
                f"trajectories may linger there for a long, round-off-dependent time.")
            if f.perturbed:
                groups: dict[str, int] = {}
                for p in f.perturbed:
                    key = "the target" if p["reaches_target"] else \
                        f"a {p['kind']} at {_fmt(p['end'])} (P = {p['P']:.4g})"
                    groups[key] = groups.get(key, 0) + 1
                lines.append(f"perturbing x0 by {f.perturbed[0]['offset']:.2g} in "
                             f"{len(f.perturbed)} random directions sends "
                             + "; ".join(f"{k} of them to {w}" for w, k in groups.items()) + ".")
        elif f.kind in KINDS:
            where = (" (outside navigation.bounds)" if any(
                np.allclose(c.x, f.end, rtol=0, atol=1e-6) for c in self.outside_bounds) else "")
            lines.append(f"the ideal gradient flow from x0 ends at a {f.kind} at {_fmt(f.end)}"
                         f"{where} (P = {f.P:.4g}), not at the target: Theorem 1 allows the "
                         f"controlled system to converge there, and for small eps it does.")
        else:
            lines.append(f"the ideal gradient flow from x0 did not settle ({f.status}); it "
                         f"was at {_fmt(f.end)} (P = {f.P:.4g}) at t = {f.time:.4g}.")
        if self.duration_too_short:
            lines.append(f"simulation.duration {self.duration:g} is too short: the ideal flow "
                         f"from x0, which the closed loop follows on average, needs t = "
                         f"{f.time_to_target:.4g} to come within 1 % of the box diagonal of "
                         f"the target; a run of {self.duration:g} stops on its way (a longer "
                         f"--duration, or a larger control.gamma).")
        return lines

    def _kappa_lines(self) -> list[str]:
        lines = []
        if self.kappa:
            parts = []
            for r in self.kappa:
                parts.append(f"kappa {r['kappa']:g}: {len(r['spurious_minima'])} spurious "
                             f"min, {len(r['saddles'])} saddle(s), P(x0) = {r['P_x0']:.3g}, "
                             f"|grad P(x0)| = {r['grad_norm_x0']:.2g}, "
                             + ("flow reaches the target" if r["flow_reaches_target"] else
                                f"flow ends at a {r['flow_kind']} (P = {r['flow_P']:.3g})"
                                if r["flow_kind"] in KINDS else
                                f"flow unfinished at t = {r['flow_time']:.3g} "
                                f"(P = {r['flow_P']:.3g})")
                             + (f" [P numerically flat on {100 * r['flat_fraction']:.0f}% of "
                                f"the free space: unreliable]" if r["flat_fraction"] > 0.05
                                else ""))
            lines.append("kappa scan: " + "; ".join(parts) + ".")
        return lines

    def _effort_lines(self) -> list[str]:
        e = self.effort
        return [
            f"controls: largest |u_k| = {e['max_abs_u']:.4g} and largest sum |u_k| = "
            f"{e['max_sum_abs_u']:.4g} over {e['samples']} sample(s) (est_u bound there "
            f"{e['bound_at_argmax']:.4g}; at x0 {e['bound_x0']:.4g}); highest frequency "
            f"{e['max_frequency_rad_s']:.4g} rad/s ({e['max_frequency_term']}), "
            f"{e['product_frequency_rad_s']:.4g} rad/s in the S3 product term."]

    def _eps_lines(self) -> list[str]:
        lines = []
        r = self.eps
        tested = ", ".join(f"{row['epsilon']:g}" + ("" if row["decreasing"] else
                                                     f" ({_why(row)})") for row in r["grid"])
        largest = r["largest"]
        top = largest is not None and largest == max(row["epsilon"] for row in r["grid"])
        beyond = " (the top of the grid: a larger eps may work too)" if top else ""
        lines.append(
            (f"the largest eps of the grid for which P decreased over every simulated interval "
             f"of the paper's plain controller inside the free space is {largest:g}{beyond}"
             if largest is not None else
             "P did not decrease over every interval inside the free space for any eps of the "
             "grid") + f" (grid: {tested}).")
        capped = [row for row in r["grid"] if row["capped"]]
        if capped:
            lines.append(
                "runs were capped at " + f"{r['max_intervals']} intervals, short of the duration "
                f"{r['duration']:g}: " + ", ".join(
                    f"eps {row['epsilon']:g} simulated t = {row['simulated_time']:g}"
                    for row in capped) + "; what happens later is not known.")
        return lines


def _why(row: dict) -> str:
    if row["status"] != "ok":
        return f"{row['status']} in interval {row['completed']}"
    return f"P rose in {row['increases']} interval(s), first {row['first_increase']}"


def _fmt(v: Sequence[float], digits: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v) + "]"


def diagnose(design: Design, trajectory_x: np.ndarray | None = None, samples: int = 400,
             kappas: Sequence[float] = (1, 2, 3, 4, 6, 8), grid: Sequence[float] | None = None,
             duration: float | None = None, max_intervals: int = MAX_INTERVALS,
             seed: int = 0, trials: int = 4) -> Diagnosis:
    """Everything above for one design. Without ``trajectory_x`` the control effort is taken over
    the plain controller's run at the spec's eps (which is then added to ``grid``). Each checked
    escape is also tried in the closed loop, ``trials`` runs of the safe step from next to its
    minimum (:func:`generator.tools.waypoints.trial`; not with ``safeguard = "off"``)."""
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def stage(name: str, next_stage: str | None) -> None:
        nonlocal clock
        timings[name] = time.perf_counter() - clock
        log.debug("%s: %s took %.3f s", design.name, name, timings[name])
        if next_stage:
            log.info("%s: %s ...", design.name, next_stage)
        clock = time.perf_counter()

    log.info("%s: the ideal gradient flow from x0 ...", design.name)
    ev = _Evaluator(design, seed=seed)
    flow = _gradient_flow(ev, None, None, FLOW_TOL, 6, seed)
    stage("flow", "the critical points of P")
    cps, artifacts, outside = _critical_points(ev, samples, seed, [flow.end])
    stage("critical_points", "escape chains from the spurious minima")
    escapes = escape_chains(design, cps, seed)
    if trials > 0 and design.spec.safeguard.mode != "off":
        from ..tools.waypoints import trial
        escapes = [dataclasses.replace(e, trials=trial(design, e, trials, seed)) if e.ok else e
                   for e in escapes]
    given = [check_chain(design, c.x, design.spec.waypoints.points, seed) for c in cps
             if c.kind == "minimum" and not c.is_target] if design.spec.waypoints.points else []
    navigation = kind_of(design.spec).navigation_function
    stage("escapes", "the kappa scan" if navigation else None)
    kappa = kappa_scan(design, kappas, samples, seed) if navigation else None
    stage("kappa", "the eps grid")
    keep: dict = {}
    grid = list(grid) if grid is not None else None
    if grid is not None and trajectory_x is None and design.epsilon not in grid:
        grid.append(design.epsilon)
    eps = largest_decreasing_eps(design, grid, duration, max_intervals, _keep=keep)
    stage("eps", "the control effort")
    traj = trajectory_x if trajectory_x is not None else keep["trajectory"]
    effort = control_effort(design, traj)
    stage("effort", None)
    return Diagnosis(critical_points=cps, flow=flow, kappa=kappa, effort=effort, eps=eps,
                     name=design.name, epsilon=design.epsilon, boundary_artifacts=artifacts,
                     timings=timings, escapes=escapes, given_chain=given,
                     outside_bounds=outside, duration=float(design.spec.duration))
