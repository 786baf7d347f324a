"""``nhoa-gen verify``: the checks that say whether a design does what Theorem 1 promises.

Each check returns a :class:`Check` with its own ``ok`` and figures: the rank condition, the
exact frequency (resonance) analysis, the one-step property on the compiled C controller, C
against the reference per interval, RK4 substep convergence, P decreasing over every
interval from x0 at the spec's eps (Step 3 of the proof), and that run reaching the target.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ..runtime.bindings import NO_SAFE_STEP, STATUS, Controller, ControllerError, build
from .diagnose import ROUNDOFF, decrease_flags
from .reference import Reference
from ..symbolic.designer import Design, free_samples, sampling_box, with_runtime
from ..tools.simulate import simulate_safe
from ..tools.sweep import default_tolerance

ORDER_EPS = (0.1, 0.03, 0.01, 0.003)
ORDER_SLOPE = 0.25       # median log-log slope required (the theorem's remainder gives 1/3)
ORDER_FLOOR = 1e-8       # relative error at or below which a state's step counts as exact
EQUIVALENCE_TOL = 1e-10  # relative, per interval, double precision
EQUIVALENCE_STATES = 20  # random states whose interval stays in the free space
SUBSTEP_TOL = 1e-3       # SUBSTEPS vs 2 SUBSTEPS, relative to the interval's displacement


@dataclass(frozen=True)
class Check:
    """One verification: passed or not, a one-line summary and the figures behind it."""

    name: str
    ok: bool
    summary: str
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "summary": self.summary, **self.details}


@dataclass(frozen=True)
class Verification:
    checks: tuple[Check, ...]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "checks": {c.name: c.to_json() for c in self.checks}}

    def summary(self) -> list[str]:
        """One line per check: pass or FAIL, its name and its summary."""
        return [f"{'pass' if c.ok else 'FAIL'}  {c.name:<12} {c.summary}" for c in self.checks]


def verify(d: Design, states: int = 12, seed: int = 1) -> Verification:
    """Run every check on a design (compiling the C controller as needed)."""
    controller = build(d)
    points = _states(d, 4 * states, seed)
    staying = _staying(controller, _states(d, 400, seed + 1), EQUIVALENCE_STATES)
    run = from_x0(d, controller)
    return Verification(checks=(
        check_rank(d),
        check_frequencies(d),
        check_order(d, points, states),
        check_equivalence(d, controller, staying),
        check_substeps(d, controller, staying),
        check_monotone(d, controller, run),
        check_reaches(d, controller, following(d, controller) or run),
    ))


def following(d: Design, controller: Controller) -> Run | None:
    """With the spec's waypoints (and the safe step): the run from x0 that follows them (the
    switching rule over the C safe step, until arrival or the duration); else None."""
    if not d.spec.waypoints.any or d.spec.safeguard.mode == "off":
        return None
    from ..tools import waypoints
    traj = waypoints.simulate_trajectory(d, controller, d.spec.x0, d.spec.duration,
                                         waypoints.Plan.of(d))
    return Run(traj.x, traj.min_clearance, traj.intervals, traj.code, float(traj.t[-1]))


def _staying(controller: Controller, points: np.ndarray, count: int) -> np.ndarray:
    """The first ``count`` states whose interval stays in the free space (at the paper's eps
    most random states leave it within one interval: the controls are large)."""
    keep = [x for x, y in zip(points, _steps(controller, points)) if y is not None]
    return np.array(keep[:count])


def _states(d: Design, count: int, seed: int) -> np.ndarray:
    """Random free-space states (not x0 or the target) where grad P is not negligible."""
    box = sampling_box(d.spec, d.symbolic)
    pts = free_samples(d.spec, d.symbolic, box, 4 * count, seed)[2:]
    keep = [x for x in pts if np.linalg.norm(d.grad_P(x)) > 1e-3]
    return np.array(keep[:count])


def check_rank(d: Design) -> Check:
    r = d.rank
    summary = (f"F(x) nonsingular at {r.samples} free-space samples: smallest singular value "
               f"{r.min_singular_value:.3g}, alpha = max ||F^-1|| = {r.alpha:.3g}")
    if r.det_changes_sign:
        summary += "; but det F changes sign between samples, so F is singular somewhere in D"
    return Check("rank", r.ok and not r.det_changes_sign, summary,
                 {"samples": r.samples, "min_singular_value": r.min_singular_value,
                  "alpha": r.alpha, "det_changes_sign": r.det_changes_sign})


def check_frequencies(d: Design) -> Check:
    from ..symbolic import frequencies

    report, c = d.resonance, d.columns
    literal = frequencies.assumption1(c.S2, c.K2, c.S3, c.K3)
    if report.ok:
        summary = "no unintended bracket term below the eps^(4/3) remainder"
    else:
        summary = "; ".join(t.describe() for t in report.harmful)
    details = report.to_json()
    details["assumption1_violations"] = literal
    return Check("frequencies", report.ok, summary, details)


#: the averaged field F(x) a(x) of each coefficient rule (spec ``control.coefficients``)
AVERAGED_FIELDS = {"inverse": "-gamma grad P", "transpose": "-gamma F F^T grad P"}


def averaged_field(d: Design, x: np.ndarray) -> np.ndarray:
    """The averaged motion ``F(x) a(x)`` of the spec's coefficient rule in closed form: the
    inverse's ``-gamma grad P`` (eq. ``a``), the transpose's ``-gamma F F^T grad P``."""
    g = d.grad_P(x)
    if d.spec.coefficients == "transpose":
        F = d.fmatrix(x)
        return -d.gamma * (F @ (F.T @ g))
    return -d.gamma * g


def check_order(d: Design, points: np.ndarray, count: int,
                averaged: Callable[[np.ndarray], np.ndarray] | None = None) -> Check:
    """The one-step property on the C controller:
    ``x(eps) - x0 = eps F(x0) a(x0) + O(eps^(4/3))``, against the averaged field of the spec's
    coefficient rule (:func:`averaged_field`; ``averaged`` replaces it)."""
    field_of = averaged or (lambda x: averaged_field(d, x))
    name = AVERAGED_FIELDS[d.spec.coefficients] if averaged is None else "the given field"
    errors: list[list[float]] = [[] for _ in points]
    for eps in ORDER_EPS:
        ctl = build(with_runtime(d, epsilon=eps, substeps=max(400, d.substeps)))
        for i, x in enumerate(points):
            target = field_of(x)
            try:
                moved = (ctl.step(x) - x) / eps
            except ControllerError:
                errors[i].append(np.nan)
                continue
            errors[i].append(float(np.linalg.norm(moved - target) / np.linalg.norm(target)))
    finite = [e for e in errors if np.all(np.isfinite(e))][:count]
    if not finite:
        return Check("order", False, "no state kept the free space over one interval at every eps")
    # An exact one-step map (e.g. a fully actuated system, where u = -gamma F^-1 grad P) leaves
    # only round-off, which grows like 1/eps and has no slope to fit: a state whose error is at
    # most ORDER_FLOOR at every eps passes as exact (the remainder the slope measures is
    # O(eps^(1/3)), orders of magnitude above it at these eps).
    exact = [e for e in finite if max(e) <= ORDER_FLOOR]
    good = [e for e in finite if max(e) > ORDER_FLOOR]
    details: dict[str, Any] = {"field": name, "eps": list(ORDER_EPS), "states": len(finite),
                               "exact_states": len(exact), "floor": ORDER_FLOOR,
                               "rule": "states with relative error <= floor at every eps are "
                                       "exact and pass; the median slope is over the others"}
    if not good:
        worst = max(max(e) for e in exact)
        return Check("order", True,
                     f"exact one-step map: relative error of (x(eps)-x0)/eps vs {name} "
                     f"at most {worst:.2g} (round-off; floor {ORDER_FLOOR:g}) over eps in "
                     f"{list(ORDER_EPS)} at {len(exact)} states",
                     {**details, "slope": None, "slopes": [], "max_error": worst})
    logs = np.log(np.array(ORDER_EPS))
    slopes = [float(np.polyfit(logs, np.log(np.maximum(e, 1e-300)), 1)[0]) for e in good]
    slope = float(np.median(slopes))
    return Check("order", slope >= ORDER_SLOPE,
                 f"relative error of (x(eps)-x0)/eps vs {name}: median log-log slope "
                 f"{slope:.3f} over eps in {list(ORDER_EPS)} at {len(good)} states "
                 f"(need >= {ORDER_SLOPE}; Theorem 1: 1/3)"
                 + (f"; {len(exact)} more exact to round-off" if exact else ""),
                 {**details, "slope": slope, "slopes": slopes,
                  "median_error": [float(v) for v in np.median(np.array(good), axis=0)]})


def _steps(ctl: Controller | Reference, points: np.ndarray) -> list[np.ndarray | None]:
    out: list[np.ndarray | None] = []
    for x in points:
        try:
            y, clearance = ctl.step_with_clearance(x)
        except ControllerError:
            y, clearance = None, -1.0
        out.append(y if clearance > 0 else None)
    return out


def check_equivalence(d: Design, controller: Controller, points: np.ndarray) -> Check:
    """C against the independent reference, one interval at each state."""
    ref = _steps(Reference(d), points)
    ours = _steps(controller, points)
    pairs = [(c, r) for c, r in zip(ours, ref) if c is not None and r is not None]
    disagree = sum((c is None) != (r is None) for c, r in zip(ours, ref))
    errs = [float(np.linalg.norm(c - r) / np.linalg.norm(r)) for c, r in pairs]
    worst = max(errs, default=float("nan"))
    ok = len(pairs) >= EQUIVALENCE_STATES and worst <= EQUIVALENCE_TOL and disagree == 0
    return Check("equivalence", ok,
                 f"C vs reference over one interval at {len(pairs)} states (need "
                 f"{EQUIVALENCE_STATES}): max relative error {worst:.2g} (tolerance "
                 f"{EQUIVALENCE_TOL:g})",
                 {"max_rel_err": worst, "states": len(pairs), "disagree_on_leaving": disagree})


def check_substeps(d: Design, controller: Controller, points: np.ndarray) -> Check:
    """RK4 with SUBSTEPS against 2*SUBSTEPS: the integration error of one interval."""
    fine = build(with_runtime(d, substeps=2 * d.substeps))
    rels = []
    for x, y, z in zip(points, _steps(controller, points), _steps(fine, points)):
        if y is not None and z is not None:
            rels.append(float(np.linalg.norm(y - z) / max(float(np.linalg.norm(z - x)), 1e-300)))
    worst = max(rels, default=float("nan"))
    ok = bool(rels) and worst <= SUBSTEP_TOL
    return Check("substeps", ok,
                 f"{d.substeps} vs {2 * d.substeps} RK4 substeps: max difference {worst:.2g} of "
                 f"the interval's displacement at {len(rels)} states (tolerance {SUBSTEP_TOL:g})",
                 {"substeps": d.substeps, "max_rel_diff": worst, "states": len(rels),
                  "tolerance": SUBSTEP_TOL})


class Run(NamedTuple):
    """The simulation from x0: its states, least clearance, intervals completed, status and the
    time it ended at (before the duration where it stopped: held, arrived or failed)."""
    x: np.ndarray
    clearance: float
    completed: int
    status: int
    time: float


def from_x0(d: Design, controller: Controller) -> Run:
    """The simulation from x0 over the spec's duration with the spec's step rule: the paper's
    intervals, or (safeguard on) safe steps until the time reaches the duration (they may be
    shorter than eps), as :func:`generator.tools.simulate.simulate_compiled` runs it."""
    if d.spec.safeguard.mode == "off":
        x, clearance, completed, status = controller.run(d.spec.x0, d.spec.intervals())
        return Run(x, clearance, completed, status, completed * d.epsilon)
    traj = simulate_safe(d, controller, d.spec.x0, d.spec.duration)
    return Run(traj.x, traj.min_clearance, traj.intervals, traj.code, float(traj.t[-1]))


def check_monotone(d: Design, controller: Controller, run: Run | None = None) -> Check:
    """P decreases over every interval of the simulation from x0 (Step 3 of the proof);
    ``run``: that simulation, if done already."""
    intervals = d.spec.intervals()
    traj, clearance, completed, status, _ = run or from_x0(d, controller)
    P = np.array(d.symbolic.P_fun.map(len(traj))(traj.T), dtype=float).ravel()
    flags = decrease_flags(P)
    first = flags["first_increase"]
    # the safe step holds where no interval lowers P: at the target (P at round-off) that ends
    # the run as it should
    arrived = status == NO_SAFE_STEP and P[-1] <= ROUNDOFF * max(abs(P[0]), 1.0)
    ok = (status == 0 or arrived) and first is None
    if arrived and first is None:
        summary = (f"P decreases over all {completed} intervals from x0 until the safe step "
                   f"holds at the minimum (P = {P[-1]:.3g})")
    elif status != 0:
        summary = (f"the simulation from x0 stopped in interval {completed}: "
                   f"{STATUS.get(status, status)} (P decreased until then: "
                   f"{'yes' if first is None else 'no'})")
    elif first is None:
        summary = (f"P decreases over all {completed} intervals from x0 (to {P[-1]:.6g}; "
                   f"rises below {ROUNDOFF:g} max(|P|, P(x0)) count as round-off)")
    else:
        summary = (f"P increases over {flags['increases']} of {completed} intervals, first in "
                   f"interval {first} (from {P[first]:.6g} to {P[first + 1]:.6g})")
    return Check("monotone", ok, summary,
                 {"intervals": intervals, "completed": completed, "status": status,
                  **flags, "min_beta": clearance})


def check_reaches(d: Design, controller: Controller, run: Run | None = None) -> Check:
    """The simulation from x0 ends within the reach tolerance (1 % of the sampling box's
    diagonal, as ``sweep``) of the target, inside the free space."""
    intervals = d.spec.intervals()
    traj, clearance, completed, status, end = run or from_x0(d, controller)
    tolerance = default_tolerance(d)
    distance = float(np.linalg.norm(traj[-1] - np.array(d.spec.target)))
    ok = status in (0, NO_SAFE_STEP) and distance < tolerance   # held at the target: arrived
    if status not in (0, NO_SAFE_STEP):
        summary = (f"the simulation from x0 stopped in interval {completed}: "
                   f"{STATUS.get(status, status)}, {distance:.4g} from the target")
    else:
        summary = (f"after {completed} intervals from x0 (t = {end:g}) the state "
                   f"is {distance:.4g} from the target (need < {tolerance:.3g}, 1 % of the "
                   f"sampling box's diagonal)")
    return Check("reaches", ok, summary,
                 {"intervals": intervals, "completed": completed, "status": status,
                  "final_distance": distance, "tolerance": tolerance, "time": end})
