"""pi_eps simulation: sample a(x) at t_j, hold it, integrate the interval by RK4 (substeps).

A backend is anything with ``step(x) -> (x_next, min_clearance)``, where the clearance is
min_j beta_j over every RK4 substep state of the interval. :class:`CasadiStepper` integrates the
design's CasADi Functions; the reference and the compiled C controller provide the same method.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Protocol

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ..spec.reader import horizon, share
from ..symbolic.designer import Design

if TYPE_CHECKING:
    from ..runtime.bindings import Controller


class Stepper(Protocol):
    def step_with_clearance(self, x: np.ndarray) -> tuple[np.ndarray, float]: ...


def rk4_step(xdot: Callable[[Any, Any], Any], x: Any, tau: Any, h: float) -> Any:
    """One classical RK4 step of ``x' = xdot(x, tau)`` from ``tau`` (CasADi or numbers)."""
    k1 = xdot(x, tau)
    k2 = xdot(x + h / 2 * k1, tau + h / 2)
    k3 = xdot(x + h / 2 * k2, tau + h / 2)
    k4 = xdot(x + h * k3, tau + h)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class CasadiStepper:
    """One pi_eps interval as a CasADi Function: RK4 substeps folded with ``mapaccum``."""

    backend = "casadi"

    def __init__(self, design: Design) -> None:
        self.design = design
        sym = design.symbolic
        n, N = design.n, design.substeps
        h = design.epsilon / N
        x, a, tau = ca.SX.sym("x", n), ca.SX.sym("a", n), ca.SX.sym("tau")

        def xdot(state: ca.SX, t: ca.SX) -> ca.SX:
            return sym.dynamics_fun(state, sym.control_fun(t, a))

        x_next = rk4_step(xdot, x, tau, h)
        substep = ca.Function("substep", [x, tau, a], [x_next, sym.betas_fun(x_next)])
        self._interval = substep.mapaccum("interval", N)
        self._taus = ca.DM(np.arange(N) * h).T

    def step_with_clearance(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        a = self.design.coefficients(x)
        states, clearances = self._interval(x, self._taus, a)
        x_next = np.array(states[:, -1], dtype=float).ravel()
        start = self.design.min_beta(x)
        return x_next, least(start, float(np.min(np.array(clearances))))  # NaN propagates

    def step(self, x: np.ndarray) -> np.ndarray:
        return self.step_with_clearance(np.asarray(x, float))[0]


def least(a: float, b: float) -> float:
    """min(a, b), but NaN if either is NaN (a NaN clearance must not be hidden)."""
    return float(np.fmin(a, b)) if not (math.isnan(a) or math.isnan(b)) else math.nan


@dataclass(frozen=True)
class Trajectory:
    """Samples x(t_j) of a pi_eps solution and how the run ended."""

    backend: str
    t: np.ndarray              # (k+1,)
    x: np.ndarray              # (k+1, n)
    min_clearance: float       # over every RK4 substep state
    intervals: int             # intervals completed
    requested: int
    status: str                # "ok" or why the run stopped
    wall_s: float
    code: int = 0              # the C status that stopped the run (0: none)
    steps: dict[str, np.ndarray] | None = None   # safe step: SAFE_STEP_FIELDS per call

    @property
    def ok(self) -> bool:
        return self.status == "ok"


#: what :func:`simulate_safe` keeps of each ``<name>_safe_step`` call's report, and ``applied``
#: (False only for a last call that did not advance x, e.g. held at the floor)
SAFE_STEP_FIELDS = ("kind", "epsilon", "gamma", "attempts", "substeps", "max_control")


def simulate(design: Design, stepper: Stepper, x0: ArrayLike, intervals: int) -> Trajectory:
    """Run up to ``intervals`` pi_eps intervals; stop at the first one that fails."""
    xs = [np.asarray(x0, dtype=float)]
    min_clearance = design.min_beta(xs[0])
    status, code = "ok", 0
    start = time.perf_counter()
    for j in range(intervals):
        try:
            x_next, clearance = stepper.step_with_clearance(xs[-1])
        except np.linalg.LinAlgError:
            status, code = f"F(x) is singular at the start of interval {j}", _code("SINGULAR")
            break
        except ValueError as exc:       # the reference's math functions outside their domain
            status = f"a computed value is undefined in interval {j} ({exc})"
            code = _code("NONFINITE_RESULT")
            break
        min_clearance = least(min_clearance, clearance)
        if not np.all(np.isfinite(x_next)):
            status = f"the state became non-finite in interval {j}"
            code = _code("NONFINITE_RESULT")
            break
        if not clearance > 0:           # NaN too: a NaN beta is never free
            status = f"left the free space in interval {j} (min_j beta_j {clearance:.3g})"
            code = _code("STEP_LEFT_FREE_SPACE")
            break
        xs.append(x_next)
    wall = time.perf_counter() - start
    x = np.array(xs)
    return Trajectory(backend=getattr(stepper, "backend", type(stepper).__name__),
                      t=design.epsilon * np.arange(len(xs)), x=x,
                      min_clearance=float(min_clearance), intervals=len(xs) - 1,
                      requested=intervals, status=status, wall_s=wall, code=code)


def _code(name: str) -> int:
    """The C status code of ``name`` (the C API table)."""
    from ..codegen.api import C_API
    return C_API.status(name).value


def simulate_compiled(design: Design, controller: "Controller", x0: ArrayLike,
                      intervals: int, progress: Callable[[int, int], None] | None = None,
                      chunks: int = 50) -> Trajectory:
    """The run inside the generated C (``<name>_simulate``), in ``chunks`` calls so that
    ``progress(done, total)`` can report, as a :class:`Trajectory`. With the spec's safeguard
    on: :func:`simulate_safe` to the time ``intervals * eps``."""
    from ..runtime.bindings import OK, STATUS, STEP_LEFT_FREE_SPACE

    if controller.manifest["safeguard"]["mode"] != "off":
        return simulate_safe(design, controller, x0, intervals * design.epsilon, progress)

    start = time.perf_counter()
    pieces = [np.asarray(x0, dtype=float)[None, :]]
    min_clearance, done, status = math.inf, 0, OK
    size = max(1, -(-intervals // chunks))
    while done < intervals and status == OK:
        x, clearance, completed, status = controller.run(pieces[-1][-1],
                                                         min(size, intervals - done))
        pieces.append(x[1:])
        min_clearance = least(min_clearance, clearance)
        done += completed
        if progress:
            progress(done, intervals)
    if intervals == 0:
        min_clearance = design.min_beta(x0)
    wall = time.perf_counter() - start
    if status == OK:
        text = "ok"
    elif status == STEP_LEFT_FREE_SPACE:
        text = f"left the free space in interval {done} (min_j beta_j {min_clearance:.3g})"
    else:
        text = f"{STATUS.get(status, 'status ' + str(status))} in interval {done}"
    x = np.vstack(pieces)
    return Trajectory(backend="c", t=design.epsilon * np.arange(len(x)), x=x,
                      min_clearance=float(min_clearance), intervals=done, requested=intervals,
                      status=text, wall_s=wall, code=int(status))


def simulate_safe(design: Design, controller: "Controller", x0: ArrayLike, duration: float,
                  progress: Callable[[int, int], None] | None = None,
                  budget: int | None = None) -> Trajectory:
    """``<name>_safe_step`` from x0 (the zero state) until the time reaches ``duration``, as a
    :class:`Trajectory` whose ``t`` are the interval ends (intervals may be shorter than eps;
    the time is counted exactly in intervals of eps, so a run of whole intervals ends at the
    duration, not one interval past a round-off).
    Stops when no safe step exists at the floor (held) or past ``budget`` RK4 substeps (default:
    the batch's, BUDGET_PER_INTERVAL x SUBSTEPS per interval of the horizon). ``steps`` keeps
    each call's report (:data:`SAFE_STEP_FIELDS`)."""
    from ..runtime.bindings import BUDGET_PER_INTERVAL, NO_SAFE_STEP, OK, STATUS, WORK_BUDGET

    requested = max(1, round(duration / design.epsilon))
    limit = requested * design.substeps * BUDGET_PER_INTERVAL if budget is None else budget
    start = time.perf_counter()
    xs, ts = [np.asarray(x0, dtype=float)], [0.0]
    min_clearance = design.min_beta(xs[0])
    level = streak = substeps = 0
    status, text = OK, "ok"
    # the time in intervals of eps (exact: generator.spec.reader.horizon)
    elapsed, end = 0.0, horizon(duration, design.epsilon)
    record: dict[str, list[Any]] = {key: [] for key in (*SAFE_STEP_FIELDS, "applied")}
    while elapsed < end:
        if substeps > limit:
            text = f"the work budget ({limit} RK4 substeps) ran out at t = {ts[-1]:.6g}"
            status = WORK_BUDGET
            break
        x, level, streak, status, report = controller.safe_step(xs[-1], level, streak)
        substeps += report["substeps"]
        if status in (OK, NO_SAFE_STEP):
            for key in SAFE_STEP_FIELDS:
                record[key].append(report[key])
            record["applied"].append(status == OK)
        if status != OK:
            text = f"{STATUS.get(status, 'status ' + str(status))} at t = {ts[-1]:.6g}"
            break
        min_clearance = least(min_clearance, report["min_clearance"])
        xs.append(x)
        elapsed += share(report["epsilon"], design.epsilon)
        ts.append(design.epsilon * elapsed)
        if progress and len(xs) % 256 == 0:
            progress(min(requested, int(elapsed)), requested)
    if progress:
        progress(min(requested, int(elapsed)), requested)
    steps = {key: np.array(values) for key, values in record.items()}
    return Trajectory(backend="c", t=np.array(ts), x=np.array(xs),
                      min_clearance=float(min_clearance), intervals=len(xs) - 1,
                      requested=requested, status=text, wall_s=time.perf_counter() - start,
                      code=status, steps=steps)


def boundary_distance(design: Design, x: ArrayLike) -> np.ndarray:
    """The first-order distance to the nearest boundary at each row of ``x``:
    ``min_j beta_j(x) / |grad beta_j(x)|`` over the workspace (j = 0) and the obstacles. It is
    the distance to the zero set of the linearised beta_j; inf where every gradient is 0."""
    sym = design.symbolic
    rows = np.atleast_2d(np.asarray(x, dtype=float))
    grad = ca.jacobian(sym.betas, sym.x)                               # (N + 1, n)
    norms = ca.sqrt(ca.sum2(grad * grad))
    fun = ca.Function("boundary", [sym.x], [sym.betas, norms]).map(len(rows))
    betas, size = (np.array(v, dtype=float) for v in fun(rows.T))     # (N + 1, k) each
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(size > 0, betas / size, np.inf)
    return np.min(ratio, axis=0)


def trajectory_csv(design: Design, traj: Trajectory) -> str:
    """Columns ``t, <states>, distance, P, min_beta, boundary_distance``, one row per sample
    x(t_j): the distance to the target, P, min_j beta_j and :func:`boundary_distance`."""
    sym = design.symbolic
    count = len(traj.x)
    P = np.array(sym.P_fun.map(count)(traj.x.T), dtype=float).ravel()
    min_beta = np.array(sym.betas_fun.map(count)(traj.x.T), dtype=float).min(axis=0)
    boundary = boundary_distance(design, traj.x)
    distance = np.linalg.norm(traj.x - np.array(design.spec.target), axis=1)
    rows = [",".join(["t", *design.spec.states, "distance", "P", "min_beta",
                      "boundary_distance"])]
    for j in range(count):
        values = [traj.t[j], *traj.x[j], distance[j], P[j], min_beta[j], boundary[j]]
        rows.append(",".join(repr(float(v)) for v in values))
    return "\n".join(rows) + "\n"
