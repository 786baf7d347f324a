"""Escape waypoints (issue 14, section 2): a run that stalls at a spurious minimum of P follows a
chain of waypoints, each the target of the same controller in turn, then the target again.

The controller is reached through one interface, :class:`Stepper` (``step_towards(x, target)``:
one sampling interval towards any target), so the runner does not depend on how the target gets
into the controller. :class:`ReferenceStepper` implements it with the safe step of the sympy
reference (:func:`generator.checks.reference.safe_step`), on a design rebuilt per target
(:func:`generator.checks.diagnose.with_target`): slow, but the rule itself.
:class:`CompiledStepper` implements it with the generated C's ``<name>_safe_step`` and its
runtime target (one compiled package for every goal): C speed, the same decisions.
:func:`simulate_batch` runs the rule from many starts and returns what ``<name>_simulate_batch``
returns, so ``run`` and ``sweep`` take either.

The switching rule is the spec's (:class:`generator.spec.reader.Waypoints`): a waypoint is
passed within ``tolerance``; a run stalls when P, with its current goal as the target, fell by
less than ``stall_decrease`` times its value over the last ``stall_window`` sampling intervals of
the spec's eps, as time (the safe step's shortened intervals count for the time they take).
"""
from __future__ import annotations

import math
import time
import weakref
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..checks import diagnose
from ..checks.reference import Reference, SafeState, safe_step
from ..spec.reader import Waypoints, horizon, share
from ..symbolic.designer import Design

Point = tuple[float, ...]


@dataclass(frozen=True)
class Step:
    """One interval towards a target: the state after it, the time it took (a held interval
    takes its time too), whether no safe step existed (state held), P with that target at the
    new state, and whether the state is still in the free space."""

    x: np.ndarray
    time: float
    held: bool
    P: float
    free: bool = True
    status: int = 0                 # a C status other than OK or NO_SAFE_STEP ends the run
    attempts: int = 0               # the work and the extremes of the interval (C stepper)
    substeps: int = 0
    min_clearance: float = math.inf
    max_control: float = 0.0


class Stepper(Protocol):
    """One sampling interval of the controller towards ``target`` (any free-space state)."""

    def step_towards(self, x: np.ndarray, target: Sequence[float]) -> Step: ...


class ReferenceStepper:
    """The safe step of the sympy reference with the spec's safeguard and coefficient rule,
    on the design rebuilt per target (one :class:`Reference` per target, kept). One caller-owned
    safe-step state (lambda, streak) for the one system, kept across target switches."""

    def __init__(self, design: Design) -> None:
        spec = design.spec
        if spec.safeguard.mode == "off":
            raise ValueError("the waypoint runner needs the safe step (control.safeguard is off)")
        self.design = design
        self.guard = spec.safeguard
        self.coefficients = spec.coefficients
        self.state = SafeState(design.epsilon * design.gamma)
        self._refs: dict[Point, Reference] = {}

    def reference(self, target: Sequence[float]) -> Reference:
        key = tuple(float(v) for v in target)
        if key not in self._refs:
            self._refs[key] = Reference(diagnose.with_target(self.design, key))
        return self._refs[key]

    def reset(self) -> None:
        """A new run: lambda back to eps gamma, no streak."""
        self.state = SafeState(self.design.epsilon * self.design.gamma)

    def step_towards(self, x: np.ndarray, target: Sequence[float]) -> Step:
        ref = self.reference(target)
        r = safe_step(ref, x, self.state, self.guard, self.coefficients)
        self.state = r.state
        held = r.decision == "held"
        return Step(x=r.x, time=r.epsilon, held=held, P=ref.potential(r.x),
                    free=ref.clearance(r.x) > 0)


class CompiledStepper:
    """The generated C's safe step (``<name>_safe_step``) with the goal as its runtime target:
    one caller-owned safe-step state (level, streak) for the one system, kept across target
    switches, as :class:`ReferenceStepper`'s."""

    def __init__(self, controller: Any) -> None:
        if controller.manifest["safeguard"]["mode"] == "off":
            raise ValueError("the waypoint runner needs the safe step (control.safeguard is off)")
        self.controller = controller
        self.level = self.streak = 0

    def reset(self) -> None:
        """A new run: lambda back to eps gamma, no streak."""
        self.level = self.streak = 0

    def step_towards(self, x: np.ndarray, target: Sequence[float]) -> Step:
        from ..runtime.bindings import NO_SAFE_STEP, OK

        ctl = self.controller
        y, level, streak, status, r = ctl.safe_step(x, self.level, self.streak, target=target)
        if status not in (OK, NO_SAFE_STEP):
            return Step(x=np.asarray(x, float), time=0.0, held=True, P=math.nan, status=status)
        self.level, self.streak = level, streak
        return Step(x=y, time=float(r["epsilon"]), held=status == NO_SAFE_STEP,
                    P=ctl.potential(y, target)[0], status=OK if status == OK else NO_SAFE_STEP,
                    attempts=int(r["attempts"]), substeps=int(r["substeps"]),
                    min_clearance=float(r["min_clearance"]), max_control=float(r["max_control"]))


@dataclass(frozen=True)
class Chains:
    """The chains a stalled run may follow: one fixed chain (the spec's waypoints), or one per
    spurious minimum (``"auto"``: :func:`generator.checks.diagnose.escape_chains`), the one of
    the minimum nearest the stalled state."""

    fixed: tuple[Point, ...] = ()
    by_minimum: tuple[tuple[Point, tuple[Point, ...]], ...] = ()

    def for_state(self, x: np.ndarray) -> tuple[Point, ...]:
        if self.fixed or not self.by_minimum:
            return self.fixed
        _, chain = min(self.by_minimum, key=lambda mc: float(np.linalg.norm(x - np.array(mc[0]))))
        return chain

    @classmethod
    def of(cls, design: Design, rule: Waypoints | None = None) -> "Chains":
        """The spec's waypoints, or the checked chains of ``diagnose`` when they are ``auto``."""
        rule = rule or design.spec.waypoints
        if not rule.auto:
            return cls(fixed=rule.points)
        return cls(by_minimum=tuple((e.minimum, e.waypoints)
                                    for e in diagnose.escape_chains(design) if e.ok))


@dataclass
class Work:
    """What a run cost and its extremes, summed over its steps (the C stepper reports them)."""

    attempts: int = 0
    substeps: int = 0
    min_clearance: float = math.inf
    max_control: float = 0.0
    min_epsilon: float = math.inf
    held: bool = False              # the last step was held (no safe step at the floor)
    status: int = 0                 # the C status that ended the run (0: none)

    def add(self, step: Step) -> None:
        self.attempts += step.attempts
        self.substeps += step.substeps
        self.min_clearance = min(self.min_clearance, step.min_clearance)
        self.max_control = max(self.max_control, step.max_control)
        if not step.held and step.status == 0:
            self.min_epsilon = min(self.min_epsilon, step.time)
        self.held = step.held
        self.status = step.status if step.status not in (0, NO_SAFE_STEP_CODE) else 0


NO_SAFE_STEP_CODE = 8                # generator.runtime.bindings.NO_SAFE_STEP (no CasADi here)


@dataclass
class Outcome:
    """How one run ended: ``reached`` (within the tolerance of the target), ``stalled`` (at
    a state that is not the target, no chain left to follow), ``left the free space``,
    ``timeout`` or ``failed`` (a C status: ``work.status``); the time, the intervals, the
    escapes begun, where it first stalled, the goals in turn and the work."""

    outcome: str
    x: np.ndarray
    time: float
    intervals: int
    escapes: int
    first_stall: np.ndarray | None = None
    first_stall_time: float = math.nan
    goals: list[Point] = field(default_factory=list)
    work: Work = field(default_factory=Work)


def follow(stepper: Stepper, x0: ArrayLike, target: Sequence[float], chains: Chains,
           rule: Waypoints, epsilon: float, duration: float, tolerance: float,
           max_escapes: int = 3, max_intervals: int = 1_000_000,
           record: list[tuple[float, np.ndarray]] | None = None) -> Outcome:
    """Run from x0 towards the target for ``duration`` (time, not intervals), escaping through
    ``chains`` when stalled away from the target, at most ``max_escapes`` times. The stall
    window is ``rule.stall_window * epsilon`` of time. ``record`` (if given) receives (t, x)
    after every applied interval. The time is counted in intervals of eps (the steps' eps 2^-k:
    an exact sum, :func:`generator.spec.reader.horizon`), as the C batch counts it."""
    x = np.array(x0, dtype=float)
    goal: Point = tuple(float(v) for v in target)
    final = goal
    queue: list[Point] = []
    history: deque[tuple[float, float]] = deque()        # (elapsed, P) since the goal was set
    t, elapsed, end = 0.0, 0.0, horizon(duration, epsilon)   # elapsed: the time / eps
    escapes, goals = 0, [goal]
    first: np.ndarray | None = None
    first_t = math.nan
    work = Work()
    if np.linalg.norm(x - np.array(final)) < tolerance:          # within it already: j = 0
        return Outcome("reached", x, t, 0, escapes, first, first_t, goals, work)
    j = 0
    for j in range(1, max_intervals + 1):
        step = stepper.step_towards(x, goal)
        work.add(step)
        if work.status:
            return Outcome("failed", x, t, j - 1, escapes, first, first_t, goals, work)
        x, elapsed = step.x, elapsed + share(step.time, epsilon)
        t = epsilon * elapsed
        if record is not None and not step.held:
            record.append((t, x))
        if not step.free:
            return Outcome("left the free space", x, t, j, escapes, first, first_t, goals, work)
        if np.linalg.norm(x - np.array(final)) < tolerance:
            return Outcome("reached", x, t, j, escapes, first, first_t, goals, work)
        if elapsed >= end:
            break
        passed = goal != final and np.linalg.norm(x - np.array(goal)) <= rule.tolerance
        history.append((elapsed, step.P))
        while len(history) > 1 and history[1][0] <= elapsed - rule.stall_window:
            history.popleft()                # history[0]: the last (elapsed, P) a window ago
        p_old = history[0][1]
        # a held step left x and the safe step's state as they were: holding again is certain,
        # so it is a stall at once (waiting out the window would repeat it up to 2^FLOOR times)
        stalled = step.held or (elapsed - history[0][0] >= rule.stall_window and
                                p_old - step.P <= rule.stall_decrease * abs(p_old))
        if not (passed or stalled):
            continue
        if goal == final:            # stalled on the way to the target
            if first is None:
                first, first_t = x.copy(), t
            chain = chains.for_state(x)
            if escapes >= max_escapes or not chain:
                return Outcome("stalled", x, t, j, escapes, first, first_t, goals, work)
            escapes += 1
            queue = list(chain)
        goal = queue.pop(0) if queue else final
        goals.append(goal)
        history.clear()
    return Outcome("timeout", x, t, j, escapes, first, first_t, goals, work)


def trial(design: Design, escape: diagnose.Escape, runs: int = 4, seed: int = 0,
          duration: float | None = None, tolerance: float | None = None) -> tuple[int, int]:
    """The escape in the closed loop: ``runs`` runs of the safe step from free-space starts
    1e-3 box diagonals from its minimum (random directions from ``seed``), for the spec's
    duration, with its waypoints and the spec's switching rule. Returns (reached, runs), reached
    meaning within ``tolerance`` (default: the sweep's, 1 % of the box diagonal) of the target."""
    from .sweep import default_tolerance

    box = np.array(design.rank.box, dtype=float)
    radius = 1e-3 * float(np.linalg.norm(box[:, 1] - box[:, 0]))
    rng = np.random.default_rng(seed)
    stepper = ReferenceStepper(design)
    tol = default_tolerance(design) if tolerance is None else tolerance
    chains = Chains(fixed=escape.waypoints)
    reached = 0
    for _ in range(runs):
        u = rng.standard_normal(design.n)
        x0 = np.array(escape.minimum) + radius * u / np.linalg.norm(u)
        stepper.reset()
        o = follow(stepper, x0, design.spec.target, chains, design.spec.waypoints,
                   design.epsilon, duration or design.spec.duration, tol)
        reached += o.outcome == "reached"
    return reached, runs


def measure(design: Design, starts: np.ndarray, duration: float, tolerance: float,
            chains: Chains | None = None, rule: Waypoints | None = None,
            max_escapes: int = 3, budget_s: float = math.inf) -> dict[str, Any]:
    """Runs from each start with the reference's safe step: the outcome with the chain, and
    without it (the same run up to its first stall: without a chain a stalled run ends there).
    Stops after ``budget_s`` of wall time (the starts done are reported)."""
    rule = rule or design.spec.waypoints
    chains = chains if chains is not None else Chains.of(design, rule)
    stepper = ReferenceStepper(design)
    target = design.spec.target
    rows = []
    clock = time.perf_counter()
    for x0 in starts:
        if time.perf_counter() - clock > budget_s:
            break
        stepper.reset()
        o = follow(stepper, x0, target, chains, rule, design.epsilon, duration, tolerance,
                   max_escapes)
        without = o.outcome if o.first_stall is None else "stalled"
        rows.append({"start": [float(v) for v in x0], "with": o.outcome, "without": without,
                     "time": o.time, "intervals": o.intervals, "escapes": o.escapes,
                     "first_stall": None if o.first_stall is None else o.first_stall.tolist(),
                     "first_stall_time": o.first_stall_time,
                     "final": o.x.tolist()})
    count = len(rows)

    def share(key: str, what: str) -> float:
        return sum(r[key] == what for r in rows) / count if count else math.nan

    return {"runs": count, "wall_s": time.perf_counter() - clock, "duration": duration,
            "tolerance": tolerance,
            "reached_with": share("with", "reached"),
            "reached_without": share("without", "reached"),
            "left_with": share("with", "left the free space"),
            "left_without": share("without", "left the free space"),
            "stalled_with": share("with", "stalled"), "timeout_with": share("with", "timeout"),
            "chains": {"fixed": [list(p) for p in chains.fixed],
                       "by_minimum": [{"minimum": list(m), "waypoints": [list(w) for w in c]}
                                      for m, c in chains.by_minimum]},
            "rows": rows}


@dataclass(frozen=True)
class Plan:
    """What a batch of waypoint runs follows: the chains, the switching rule, the escapes
    allowed per run (picklable: a sweep ships it to its workers)."""

    chains: Chains
    rule: Waypoints
    max_escapes: int = 3

    @classmethod
    def of(cls, design: Design, rule: Waypoints | None = None) -> "Plan":
        """The spec's waypoints or ``rule``'s; ``"auto"`` chains computed once per design
        object (``verify`` and ``run`` ask for the same) and kept while it lives."""
        rule = rule or design.spec.waypoints
        key = (id(design), rule)
        plan = _PLANS.get(key)
        if plan is None:
            plan = _PLANS[key] = cls(Chains.of(design, rule), rule)
            weakref.finalize(design, _PLANS.pop, key, None)   # before its id can be reused
        return plan


_PLANS: dict[tuple[int, Waypoints], Plan] = {}   # by (id(design), rule) of living designs


def simulate_batch(controller: Any, starts: np.ndarray, intervals: int, plan: Plan,
                   target: Sequence[float] | None = None, tolerance: float = 0.0
                   ) -> dict[str, np.ndarray]:
    """:func:`follow` with :class:`CompiledStepper` from each row of ``starts`` for the time
    ``intervals`` x the package's eps, as ``<name>_simulate_batch`` with the safe step returns
    it (the same keys; the package's eps, gamma and substeps): status OK (reached, stalled
    while moving or timed out), NO_SAFE_STEP (stalled on a held step), or the C status that
    ended a run; plus ``escapes``, the chains begun."""
    from ..runtime.bindings import NO_SAFE_STEP, OK, STEP_LEFT_FREE_SPACE

    ctl = controller
    eps = float(ctl.manifest["epsilon"])
    goal = tuple(float(v) for v in (ctl.manifest["target"] if target is None else target))
    stepper = CompiledStepper(ctl)
    rows: dict[str, list[Any]] = {k: [] for k in (
        "status", "completed", "first_within", "x", "distance", "min_clearance", "max_control",
        "time", "time_within", "attempts", "substeps", "min_epsilon", "escapes")}
    ctl.potential(goal, goal)           # as the C batch: a goal outside the free space raises
    for x0 in np.asarray(starts, float).reshape(-1, ctl.n):
        stepper.reset()
        status, _, clearance = ctl.potential_status(x0, goal)
        if status != OK:                # a start outside the free space (its clearance) or NaN
            _append(rows, status, 0, -1, x0, goal, clearance, 0.0, 0.0, -1.0, 0, 0, eps, 0)
            continue
        o = follow(stepper, x0, goal, plan.chains, plan.rule, eps, intervals * eps, tolerance,
                   plan.max_escapes)
        w = o.work
        status = {"reached": OK, "timeout": OK, "left the free space": STEP_LEFT_FREE_SPACE,
                  "stalled": NO_SAFE_STEP if w.held else OK}.get(o.outcome, w.status)
        reached = o.outcome == "reached"
        _append(rows, status, o.intervals, o.intervals if reached else -1, o.x, goal,
                min(clearance, w.min_clearance), w.max_control, o.time,
                o.time if reached else -1.0, w.attempts, w.substeps, min(eps, w.min_epsilon),
                o.escapes)
    ints = {"status", "completed", "first_within", "attempts", "substeps", "escapes"}
    return {k: np.array(v, dtype=np.int32 if k in ints else float).reshape(
        (len(v), ctl.n) if k == "x" else (len(v),)) for k, v in rows.items()}


def _append(rows: dict[str, list[Any]], status: int, completed: int, first_within: int,
            x: np.ndarray, goal: Sequence[float], min_clearance: float, max_control: float,
            t: float, time_within: float, attempts: int, substeps: int, min_epsilon: float,
            escapes: int) -> None:
    values = (status, completed, first_within, np.asarray(x, float),
              float(np.linalg.norm(np.asarray(x, float) - np.array(goal))), min_clearance,
              max_control, t, time_within, attempts, substeps, min_epsilon, escapes)
    for key, value in zip(rows, values):
        rows[key].append(value)


def simulate_trajectory(design: Design, controller: Any, x0: ArrayLike, duration: float,
                        plan: Plan, tolerance: float | None = None) -> Any:
    """One run of :func:`follow` with :class:`CompiledStepper` from x0 for ``duration``, as the
    :class:`generator.tools.simulate.Trajectory` that ``run`` reports (``t``: the ends of the
    applied intervals; the run ends on arrival within ``tolerance``, default the sweep's)."""
    from ..runtime.bindings import STATUS
    from .simulate import Trajectory
    from .sweep import default_tolerance

    tol = default_tolerance(design) if tolerance is None else tolerance
    rows: list[tuple[float, np.ndarray]] = [(0.0, np.asarray(x0, float))]
    clock = time.perf_counter()
    o = follow(CompiledStepper(controller), x0, design.spec.target, plan.chains, plan.rule,
               design.epsilon, duration, tol, plan.max_escapes, record=rows)
    status = {"failed": f"{STATUS.get(o.work.status, 'unknown')} at t = {o.time:.6g}",
              "left the free space": f"left the free space at t = {o.time:.6g}"}.get(
                  o.outcome, "ok")
    return Trajectory(backend="c", t=np.array([r[0] for r in rows]),
                      x=np.array([r[1] for r in rows]),
                      min_clearance=min(design.min_beta(x0), o.work.min_clearance),
                      intervals=len(rows) - 1, requested=max(1, round(duration / design.epsilon)),
                      status=status, wall_s=time.perf_counter() - clock, code=o.work.status)
