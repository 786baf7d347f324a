"""``generator.run``, the main job as one library call: design, verify, generate, build,
simulate, diagnose and report; and how a run ended (:class:`Outcome`), in words a user can act on.

Every command's result (:class:`RunResult`, :class:`Outcome`, the verification, the diagnosis)
offers the same two methods: ``to_json()`` (strict-JSON-safe data, through
:func:`generator.output.json_text`) and ``summary()`` (the findings as lines of text).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .codegen.api import C_API
from .spec.potentials import kind_of
from .spec.reader import Spec, load_spec
from .symbolic.designer import Design

REACHED, LEFT, SPURIOUS, STALLED, TIMEOUT, ERROR = (
    "reached", "left the free space", "spurious minimum", "stalled", "timeout", "error")
STALL_WINDOW = 0.25      # the last quarter of the run: no progress of P there is a stall
NO_SAFE_STEP = C_API.status("NO_SAFE_STEP").value     # a held safe step


class Result(Protocol):
    """What every command's result offers."""

    def to_json(self) -> dict[str, Any]: ...

    def summary(self) -> list[str]: ...


@dataclass(frozen=True)
class Outcome:
    """How a simulated run ended: ``kind`` (one of ``reached``, ``left the free space``,
    ``spurious minimum``, ``saddle``, ``maximum``, ``degenerate``, ``stalled``, ``timeout``,
    ``error``), what happened and what to try."""

    kind: str
    message: str
    advice: str
    final_distance: float
    tolerance: float

    @property
    def reached(self) -> bool:
        return self.kind == REACHED

    def to_json(self) -> dict[str, Any]:
        return {"outcome": self.kind, "reached": self.reached, "message": self.message,
                "advice": self.advice, "final_distance": self.final_distance,
                "tolerance": self.tolerance}

    def summary(self) -> list[str]:
        return [self.message + "."] + ([f"try: {self.advice}."] if self.advice else [])


def outcome(design: Design, traj: Any, critical_points: Sequence[Any] = (),
            tolerance: float | None = None) -> Outcome:
    """Classify the end of ``traj`` (a :class:`generator.tools.simulate.Trajectory`): reached
    (within ``tolerance`` of the target, default 1 % of the sampling box's diagonal as in
    ``sweep``; also when the safe step holds there, NO_SAFE_STEP, as verify counts it), left
    the free space, at a critical point of P other than the target (from ``diagnose``, within
    the tolerance), stalled (no progress of P over the last quarter of the
    run) or timed out (P still decreasing)."""
    from .checks.diagnose import ROUNDOFF
    from .tools.sweep import default_tolerance

    tol = default_tolerance(design) if tolerance is None else tolerance
    final = np.asarray(traj.x[-1], dtype=float)
    distance = float(np.linalg.norm(final - np.array(design.spec.target)))
    far = f"{distance:.4g} from the target"

    def made(kind: str, message: str, advice: str) -> Outcome:
        return Outcome(kind, message, advice, distance, tol)

    if traj.status != "ok":
        if traj.code == NO_SAFE_STEP and distance < tol:      # held where no step lowers P
            return made(REACHED, f"the run reached the target: {far} (tolerance {tol:.3g}); the "
                                 f"safe step holds it there from t = {traj.t[-1]:g}", "")
        if traj.status.startswith(LEFT):
            safe = ("the safe step (control.safeguard = \"eps\")"
                    if design.spec.safeguard.mode == "off" else "a larger control.floor")
            return made(LEFT, f"the run {traj.status}", "a smaller control.epsilon (--eps) or "
                        f"control.gamma (--gamma), or {safe}")
        return made(ERROR, f"the run stopped: {traj.status}", "")
    if distance < tol:
        return made(REACHED, f"the run reached the target: {far} (tolerance {tol:.3g}) at "
                             f"t = {traj.t[-1]:g}", "")
    near = [c for c in critical_points if not c.is_target
            and np.linalg.norm(final - np.array(c.x)) < tol]
    if near:
        c = min(near, key=lambda c: float(np.linalg.norm(final - np.array(c.x))))
        kind = SPURIOUS if c.kind == "minimum" else c.kind
        knob = ("navigation.kappa (--kappa)" if kind_of(design.spec).navigation_function
                else "navigation.potential")
        advice = (f"another start (simulation.x0, --x0), another {knob} or obstacle shape; "
                  "`nhoa-gen diagnose` lists every critical point of P"
                  if c.kind == "minimum" else
                  "a longer simulation.duration (--duration) or a slightly different x0: the run "
                  "lingers where the flow of P is slow")
        return made(kind, f"the run ends at a {kind} at {point_text(c.x)} (P = {c.P:.4g}), "
                          f"{far}", advice)
    P = np.array(design.symbolic.P_fun.map(len(traj.x))(traj.x.T), dtype=float).ravel()
    start = min(len(P) - 1, int((1 - STALL_WINDOW) * (len(P) - 1)))
    scale = ROUNDOFF * max(abs(float(P[0])), abs(float(P[start])), 1e-300)
    if not float(P[-1]) < float(P[start]) - scale:
        return made(STALLED, f"the run stalled at {point_text(final)} (P = {P[-1]:.4g}), {far}: "
                             f"no progress of P over its last {len(P) - 1 - start} intervals, "
                             f"and no critical point of P that diagnose found is there",
                    "a smaller control.epsilon (--eps); `nhoa-gen diagnose` searches the critical "
                    "points")
    return made(TIMEOUT, f"the run was still on its way at t = {traj.t[-1]:g}: {far}, P still "
                         f"decreasing (to {P[-1]:.4g})",
                "a longer simulation.duration (--duration)")


def left_at(traj: Any) -> dict[str, Any] | None:
    """Where a run left the free space: the interval that did (its index: the run stopped
    there), its start time and state (the last sample inside); None if it stayed inside."""
    if not traj.status.startswith(LEFT):
        return None
    k = int(traj.intervals)
    return {"interval": k, "t": float(traj.t[k]), "x": [float(v) for v in traj.x[k]]}


@dataclass(frozen=True)
class Actuators:
    """What a safeguarded run demanded of the actuators, from each safe step's report: the
    shortest interval applied (``min_epsilon``), the highest control frequency (the largest
    harmonic K_max of eqs. ``cont``/``phi``, K2 or K1 + K2, over the shortest oscillating
    interval: ``K_max / eps`` cycles per time unit, Hz when t is in seconds, and ``2 pi K_max /
    eps`` rad per time unit), the largest |u_i| at the RK4 stage times, the floor (level and
    lambda = eps gamma 2^-floor) and the counts: steps applied (oscillating intervals and S1
    descents), held at the floor (0 or 1: it ends the run) and predictions (intervals
    integrated, rejected ones included)."""

    min_epsilon: float
    max_frequency: float
    max_angular_frequency: float
    max_abs_u: float
    floor: int
    floor_lambda: float
    steps: int
    oscillating: int
    descents: int
    held: int
    predictions: int

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def summary(self) -> list[str]:
        return [f"actuators: smallest eps {self.min_epsilon:.4g}, highest control frequency "
                f"{self.max_frequency:.4g} per time unit ({self.max_angular_frequency:.4g} "
                f"rad per time unit), largest |u_i| {self.max_abs_u:.4g}",
                f"safe steps: {self.steps} applied ({self.oscillating} oscillating, "
                f"{self.descents} S1 descents), {self.held} held, {self.predictions} "
                f"predictions; floor 2^-{self.floor}: lambda = eps gamma 2^-{self.floor} = "
                f"{self.floor_lambda:.4g}"]


def actuators(design: Design, traj: Any) -> Actuators | None:
    """The :class:`Actuators` of a safeguarded run (``traj.steps`` from
    :func:`generator.tools.simulate.simulate_safe`); None for a plain run."""
    steps = getattr(traj, "steps", None)
    if steps is None:
        return None
    applied = steps["applied"].astype(bool)
    kind = steps["kind"][applied]
    eps = steps["epsilon"][applied].astype(float)
    c = design.columns
    k_max = max((*c.K2, *(k1 + k2 for k1, k2 in c.K3)), default=0)
    shortest = float(np.min(eps[kind == 0], initial=math.inf))
    frequency = k_max / shortest if k_max and math.isfinite(shortest) else 0.0
    floor = design.spec.safeguard.floor
    return Actuators(
        min_epsilon=float(np.min(eps, initial=math.inf)), max_frequency=frequency,
        max_angular_frequency=2 * math.pi * frequency,
        max_abs_u=float(np.max(steps["max_control"][applied], initial=0.0)), floor=floor,
        floor_lambda=design.epsilon * design.gamma * 2.0 ** -floor, steps=int(applied.sum()),
        oscillating=int(np.count_nonzero(kind == 0)),
        descents=int(np.count_nonzero(kind == 1)), held=int(np.count_nonzero(~applied)),
        predictions=int(np.sum(steps["attempts"])))


def point_text(x: Sequence[float] | np.ndarray) -> str:
    """``[1, 0.25, 0]``: 4 significant digits, round-off below 1e-9 shown as 0."""
    return "[" + ", ".join(f"{v if abs(v) > 1e-9 else 0.0:.4g}" for v in x) + "]"


def min_boundary_distance(design: Design, traj: Any) -> float:
    """The smallest first-order distance to the nearest boundary over the samples x(t_j)
    (:func:`generator.tools.simulate.boundary_distance`)."""
    from .tools.simulate import boundary_distance

    return float(np.min(boundary_distance(design, traj.x)))


def trajectory_json(design: Design, traj: Any) -> dict[str, Any]:
    """The figures of a simulated run that ``run.json`` and ``simulate --json`` show:
    ``min_beta`` is min_j beta_j over every RK4 substep (a value of the betas, not a distance),
    ``min_boundary_distance`` the first-order distance to the nearest boundary, min_j beta_j /
    |grad beta_j|, smallest over the samples x(t_j)."""
    final = traj.x[-1]
    return {"backend": traj.backend, "final_x": [float(v) for v in final],
            "final_distance": float(math.dist(final, design.spec.target)),
            "min_beta": traj.min_clearance,
            "min_boundary_distance": min_boundary_distance(design, traj),
            "intervals": traj.intervals, "wall_s": traj.wall_s, "status": traj.status}


@dataclass(frozen=True)
class DesignReport:
    """What ``check`` shows: the index sets, frequencies, rank check, the exact frequency
    check and the warnings of a design."""

    design: Design

    def to_json(self) -> dict[str, Any]:
        d = self.design
        return {"name": d.name, "n": d.n, "m": d.m, **d.columns.to_json(),
                "rank_ok": d.rank.ok, "min_singular_value": d.rank.min_singular_value,
                "alpha": d.rank.alpha, "samples": d.rank.samples,
                "box": [list(b) for b in d.rank.box], "resonance": d.resonance.to_json(),
                "chosen": sorted({"S1", "S2", "S3"} - d.spec.given),
                "warnings": list(d.warnings)}

    def summary(self) -> list[str]:
        d, report, exact = self.design, self.to_json(), self.design.resonance
        worst = exact.worst_order
        lines = [f"{d.name}: n = {d.n} states, m = {d.m} inputs",
                 f"  S1 = {report['S1']}  S2 = {report['S2']}  S3 = {report['S3']}",
                 f"  frequencies: S2 K = {report['frequencies']['S2']}, "
                 f"S3 (K1, K2) = {report['frequencies']['S3']}"]
        if report["chosen"]:
            lines.append(f"  chosen automatically: {', '.join(report['chosen'])}")
        lines.append(f"  rank condition holds at {d.rank.samples} free-space samples: smallest "
                     f"singular value of F {d.rank.min_singular_value:.4g}, alpha = max "
                     f"||F^-1|| = {d.rank.alpha:.4g}")
        lines.append(f"  exact frequency check: {'ok' if exact.ok else 'HARMFUL RESONANCE'}"
                     + (f" (smallest unintended order eps^({worst}))" if worst is not None
                        else ""))
        lines += [f"  warning: {w}" for w in d.warnings]
        return lines


@dataclass(frozen=True)
class Status:
    """How a simulated run stopped: the C status ``code`` (0: it ran to the end), its ``name``
    in the C API table (``OK``, ``STEP_LEFT_FREE_SPACE``, ...) and ``message``, what happened
    (``ok`` or why the run stopped)."""

    code: int
    name: str
    message: str

    @property
    def ok(self) -> bool:
        return self.code == 0


@dataclass(frozen=True)
class Simulation:
    """A simulated run, as ``simulate`` and :meth:`generator.Controller.simulate` return it:
    the samples ``t`` ``(k+1,)`` and ``x`` ``(k+1, n)`` (rows), ``P``, ``min_beta`` (min_j
    beta_j, not a distance) and ``boundary_distance`` (a first-order distance) at each sample,
    ``status``, ``reached``, ``plot()``."""

    design: Design
    trajectory: Any                      # generator.tools.simulate.Trajectory
    backend: str

    @property
    def ok(self) -> bool:
        return bool(self.trajectory.ok)

    @property
    def t(self) -> np.ndarray:
        """The sample times t_j (interval ends; the safe step's intervals may be shorter)."""
        return np.asarray(self.trajectory.t)

    @property
    def x(self) -> np.ndarray:
        """The states x(t_j), one row per sample."""
        return np.asarray(self.trajectory.x)

    @functools.cached_property
    def P(self) -> np.ndarray:
        """P(x(t_j)) (eq. ``p_nav`` or the spec's potential)."""
        return np.asarray(self.design.potential(self.x))

    @functools.cached_property
    def min_beta(self) -> np.ndarray:
        """min_j beta_j(x(t_j)), beta_0 included: positive inside the free space (not a
        distance; ``trajectory.min_clearance`` is the least over every RK4 substep)."""
        return np.asarray(self.design.min_beta(self.x))

    @functools.cached_property
    def boundary_distance(self) -> np.ndarray:
        """The first-order distance to the nearest boundary at each sample,
        ``min_j beta_j / |grad beta_j|`` (:func:`generator.tools.simulate.boundary_distance`)."""
        from .tools.simulate import boundary_distance
        return boundary_distance(self.design, self.x)

    @property
    def status(self) -> Status:
        code = int(self.trajectory.code)
        name = next((s.name for s in C_API.statuses if s.value == code), str(code))
        return Status(code, name, self.trajectory.status)

    @functools.cached_property
    def outcome(self) -> Outcome:
        """How the run ended (:func:`outcome`, without diagnose's critical points)."""
        return outcome(self.design, self.trajectory)

    @property
    def reached(self) -> bool:
        """It ran to the end within the tolerance of the target (1 % of the sampling box's
        diagonal, as in ``sweep``)."""
        return self.outcome.reached

    def plot(self, states: Sequence[int | str] | None = None) -> Any:
        """The report's figure of this run (a :class:`matplotlib.figure.Figure`, the object
        API: the pyplot state and the backend are left alone): the trajectory on ``states``
        (two or three names or 0-based indices; default: the states the obstacles depend on)
        with the obstacles, the distance to the target and ln(1 + prod beta)."""
        from .tools import report

        chosen = None
        if states is not None:
            chosen = (report.state_indices([str(s) for s in states], self.design.spec.states)
                      if all(isinstance(s, str) for s in states) else tuple(int(s) for s in states))
        return report.figure(self.design, self.trajectory, chosen)

    def __repr__(self) -> str:
        return (f"<Simulation of {self.design.name} ({self.backend}): {len(self.t)} samples to "
                f"t = {self.t[-1]:g}, status {self.status.name}, reached {self.reached}>")

    def to_json(self) -> dict[str, Any]:
        return trajectory_json(self.design, self.trajectory) | {"backend": self.backend}

    def summary(self) -> list[str]:
        d, traj = self.design, self.trajectory
        final = traj.x[-1]
        return [f"{d.name}: {traj.intervals} of {traj.requested} intervals (t = {traj.t[-1]:g}) "
                f"with the {self.backend} backend in {traj.wall_s:.2f} s: {traj.status}",
                f"  final x = [{', '.join(f'{v:.6g}' for v in final)}], distance to target "
                f"{math.dist(final, d.spec.target):.4g}, P = {d.potential(final):.4g}",
                f"  smallest min_j beta_j over all substeps: {traj.min_clearance:.4g}; "
                f"smallest distance to the nearest boundary at the samples x(t_j), to first "
                f"order (min_j beta_j / |grad beta_j|): {min_boundary_distance(d, traj):.4g}"]


@dataclass(frozen=True)
class RunResult:
    """Everything ``run`` produced: the checks, the trajectory (and the paper's plain
    controller's, when the spec's safeguard is on), the diagnosis, how the run ended, and the
    report's files (name -> content), written to ``directory`` if one was given."""

    design: Design
    checks: Any                          # generator.checks.verify.Verification
    trajectory: Any                      # generator.tools.simulate.Trajectory
    plain: Any | None                    # the same run with control.safeguard = "off"
    diagnosis: Any                       # generator.checks.diagnose.Diagnosis
    outcome: Outcome
    files: dict[str, str | bytes]
    directory: Path | None = None

    @property
    def ok(self) -> bool:
        """Every check passed, the run reached the target and never left the free space."""
        return bool(self.checks.ok) and self.outcome.reached

    def to_json(self) -> dict[str, Any]:
        from . import __version__

        plain = None
        if self.plain is not None:
            plain = trajectory_json(self.design, self.plain) | {"left": left_at(self.plain)}
        act = actuators(self.design, self.trajectory)
        return {"nhoa_gen": __version__, "name": self.design.name, "ok": self.ok,
                "verify": self.checks.to_json(), "diagnosis": self.diagnosis.to_json(),
                "result": trajectory_json(self.design, self.trajectory) | self.outcome.to_json()
                | {"actuators": None if act is None else act.to_json()},
                "plain": plain, "files": sorted({*self.files, "run.json"})}

    def summary(self) -> list[str]:
        traj = self.trajectory
        steps = (f"{traj.intervals} of {traj.requested} intervals" if self.plain is None else
                 f"t = {traj.t[-1]:g} in {traj.intervals} safe steps")
        lines = [f"{self.design.name}: {sum(c.ok for c in self.checks.checks)} of "
                 f"{len(self.checks.checks)} checks pass; simulated {steps} in "
                 f"{traj.wall_s:.2f} s: {traj.status}",
                 f"  final distance to the target {self.outcome.final_distance:.4g}; smallest "
                 f"min_j beta_j {traj.min_clearance:.4g} (every RK4 substep); smallest "
                 f"distance to the nearest boundary at the samples x(t_j) "
                 f"{min_boundary_distance(self.design, traj):.4g} (first order)"]
        act = actuators(self.design, traj)
        lines += [f"  {line}" for line in (act.summary() if act else [])]
        if self.plain is not None:
            lines.append(f"  the paper's plain controller (safeguard off): {self.plain.status}")
        lines += [f"  {line}" for line in self.outcome.summary()]
        lines += [f"  {line}" for line in self.diagnosis.headlines()]
        if self.directory is not None:
            lines.append(f"  report: {self.directory / 'report.md'}")
        return lines


LISTING = {"c/": "the generated C package (see c/README.md)",
           "trajectory.csv": "t, states, distance to the target, P, min_beta (min_j beta_j), "
                             "boundary_distance (first order) at every sample",
           "figure.png": "trajectory (with the critical points of P, and the paper's plain "
                         "controller beside it when the safeguard is on), distance to the "
                         "target, ln(1 + prod beta)",
           "report.html": "this report as one page, with a 3D view to rotate",
           "run.json": "everything above as JSON"}
ANIMATION = {"trajectory.gif": "the trajectory drawn point by point"}


def run(spec_or_path: Spec | str | Path, output: str | Path | None = None, *,
        force: bool = False, progress: Callable[[int, int], None] | None = None,
        say: Callable[[str], None] | None = None, states: Sequence[int] | None = None,
        animate: bool = False) -> RunResult:
    """The main job on a spec (or a spec file): design, verify, generate the C package, build
    and simulate it from x0 (and the plain controller beside it when the safeguard is on),
    diagnose, and make the report. With ``output`` the files are written there (refused before
    any work if nhoa-gen may not replace the directory, unless ``force``). ``progress(done,
    total)`` follows the simulation, ``say(line)`` the stages; ``states`` (0-based) are the
    figure's projection (default: the states the obstacles depend on); ``animate`` adds
    ``trajectory.gif``."""
    from . import build
    from . import output as out
    from .checks import diagnose
    from .checks.verify import verify
    from .codegen import package as codegen
    from .symbolic.designer import design as _design
    from .symbolic.designer import with_runtime
    from .tools import html, report
    from .tools.simulate import simulate_compiled, trajectory_csv

    spec = spec_or_path if isinstance(spec_or_path, Spec) else load_spec(spec_or_path)
    directory = None if output is None else Path(output)
    if directory is not None:
        out.check_writable(directory, force, marker="run.json")
    tell = say or (lambda line: None)
    d = _design(spec)
    tell(f"{d.name}: design ok (rank condition at {d.rank.samples} samples, alpha = "
         f"{d.rank.alpha:.3g}); verifying ...")
    checks = verify(d)
    for line in checks.summary():
        tell(f"  {line}")
    package = codegen.render(d)
    intervals = spec.intervals()
    x0 = np.array(spec.x0, dtype=float)
    if spec.waypoints.any and spec.safeguard.mode != "off":   # the rule over the safe step
        from .tools import waypoints
        tell(f"  following the {'chains of diagnose' if spec.waypoints.auto else 'waypoints'} "
             f"when the run stalls")
        traj = waypoints.simulate_trajectory(d, build(d), x0, intervals * d.epsilon,
                                             waypoints.Plan.of(d))
    else:
        traj = simulate_compiled(d, build(d), x0, intervals, progress=progress)
    plain = None
    if spec.safeguard.mode != "off":
        off = with_runtime(d, safeguard=dataclasses.replace(spec.safeguard, mode="off"))
        plain = simulate_compiled(off, build(off), x0, intervals)
    diagnosis = diagnose.diagnose(d, traj.x)
    ending = outcome(d, traj, diagnosis.critical_points)
    files: dict[str, str | bytes] = {f"c/{name}": text for name, text in package.items()}
    files["trajectory.csv"] = trajectory_csv(d, traj)
    listing = LISTING | (ANIMATION if animate else {})
    text = report.markdown(d, checks, traj, diagnosis, listing, list(d.warnings),
                           outcome=ending, plain=plain)
    figure = report.figure_png(d, traj, states, diagnosis.critical_points, plain)
    files["report.md"], files["figure.png"] = text, figure
    files["report.html"] = html.page(d, traj, text, figure, states, diagnosis.critical_points,
                                     plain)
    if animate:
        files["trajectory.gif"] = report.animation_gif(d, traj, states, diagnosis.critical_points)
    result = RunResult(d, checks, traj, plain, diagnosis, ending, files, directory)
    if directory is None:
        return result
    files["run.json"] = out.json_text(result.to_json()) + "\n"
    written = out.write(files, directory, force=force, marker="run.json")
    return dataclasses.replace(result, directory=written)
