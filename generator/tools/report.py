"""The report of ``nhoa-gen run``: ``report.md`` in plain words and ``figure.png``.

The figure is the paper's: the trajectory on two or three states (equal axes) with the
obstacles and the critical points of P, ``|x(t) - x*|`` on a log scale, and
``ln(1 + prod_j beta_j(x(t)))``; optionally a GIF of the trajectory. Figures are built with
matplotlib's object API (``Figure`` + ``FigureCanvasAgg``): never ``pyplot``, never
``matplotlib.use``, so a notebook's backend stays as its user set it.
"""
from __future__ import annotations

import io
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .simulate import Trajectory
from ..checks.diagnose import CriticalPoint
from ..codegen.escape import md_text
from ..spec.potentials import kind_of
from ..symbolic.designer import Design


#: how critical points of P other than the target are marked (diagnose's kinds)
#: (colours outside the C0..C9 cycle, which the obstacles use)
CRITICAL_MARKERS = {"saddle": ("x", "magenta", "saddle of P"),
                    "minimum": ("v", "saddlebrown", "spurious minimum of P"),
                    "maximum": ("^", "olive", "maximum of P"),
                    "degenerate": ("d", "dimgray", "degenerate critical point of P")}
STOPPED_MARKER = ("X", "black")         # where a run that failed stopped
PLAIN_LABEL = "the paper's plain controller (safeguard off)"
PLAIN_COLOR = "darkorange"
PLAIN_LEFT_MARKER = ("P", "red")        # the plain controller's last state inside


def state_indices(names: Sequence[str], states: Sequence[str]) -> tuple[int, ...]:
    """The indices of two or three distinct state ``names`` (a ValueError says which are
    valid)."""
    if len(names) not in (2, 3) or len(set(names)) != len(names) \
            or any(n not in states for n in names):
        raise ValueError(f"expected two or three distinct of {', '.join(states)}, "
                         f"got {','.join(names)}")
    return tuple(list(states).index(n) for n in names)


def plot_states(d: Design) -> tuple[int, ...]:
    """The states a figure shows by default: those the obstacles depend on when they are two
    or three (a planar unicycle's x, y), else the first three (both for n = 2)."""
    sym = d.symbolic
    used = [i for i in range(d.n)
            if any(ca.depends_on(sym.betas[j], sym.x[i]) for j in range(1, sym.betas.numel()))]
    if len(used) in (2, 3):
        return tuple(used)
    return tuple(range(min(d.n, 3)))


def figure(d: Design, traj: Trajectory, states: Sequence[int] | None = None,
           critical_points: Sequence[CriticalPoint] = (), plain: Trajectory | None = None
           ) -> Figure:
    """The paper's three panels as a :class:`matplotlib.figure.Figure` (the object API: the
    pyplot state and the user's backend are left alone): the trajectory on ``states`` (see
    :func:`plot_states`; 3D for three) with equal axes, the obstacles (sliced through the target
    in the other states), the critical points of P other than the target and, for a run that
    stopped, the point where it stopped; ``|x(t) - x*|`` on a log scale; and
    ``ln(1 + prod_j beta_j(x(t)))``. ``plain``: the paper's plain controller from the same x0,
    drawn beside the run in every panel, with the point where it left the free space."""
    from ..pipeline import left_at

    states = tuple(plot_states(d) if states is None else states)
    x = traj.x
    runs = [(traj, None)] + ([] if plain is None else [(plain, PLAIN_LABEL)])
    fig = Figure(figsize=(9, 13), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 1, height_ratios=(2.2, 1, 1))
    ax = fig.add_subplot(grid[0], projection="3d" if len(states) == 3 else None)
    trajectory_axes(d, ax, x, states, critical_points,
                    None if plain is None else plain.x)
    left = None if plain is None else left_at(plain)
    if left is not None:
        marker, color = PLAIN_LEFT_MARKER
        ax.plot(*[[left["x"][i]] for i in states], marker, color=color, ms=10, ls="",
                label=f"where the plain controller left the free space "
                      f"(interval {left['interval']})")
    if not traj.ok:
        marker, color = STOPPED_MARKER
        ax.plot(*[[x[-1, i]] for i in states], marker, color=color, ms=11, ls="",
                label="where the run stopped")
    ax.set_title(f"{d.name}: trajectory ({traj.status})", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))

    ax = fig.add_subplot(grid[1])
    for run, label in runs:
        distance = np.linalg.norm(run.x - np.array(d.spec.target), axis=1)
        ax.semilogy(run.t, np.maximum(distance, 1e-300), **_plain_style(label))
    ax.set_xlabel("t")
    ax.set_ylabel("|x(t) - x*|")
    ax.grid(True, which="both", alpha=0.3)

    ax = fig.add_subplot(grid[2])
    for run, label in runs:
        betas = np.array(d.symbolic.betas_fun.map(len(run.x))(run.x.T), dtype=float)
        ax.plot(run.t, np.log1p(np.maximum(np.prod(betas, axis=0), -1 + 1e-300)),
                **_plain_style(label))
    ax.set_xlabel("t")
    ax.set_ylabel("ln(1 + prod_j beta_j(x(t)))")
    ax.grid(True, alpha=0.3)
    if plain is not None:
        fig.axes[1].legend(fontsize=7)
    return fig


def _plain_style(label: str | None) -> dict[str, Any]:
    """The line style of the run (label None) or of the plain controller beside it."""
    if label is None:
        return {"color": "C0", "label": "safeguarded run"}
    return {"color": PLAIN_COLOR, "ls": "--", "lw": 0.8, "label": label}


def figure_png(d: Design, traj: Trajectory, states: Sequence[int] | None = None,
               critical_points: Sequence[CriticalPoint] = (), plain: Trajectory | None = None
               ) -> bytes:
    """:func:`figure` as PNG bytes."""
    return png(figure(d, traj, states, critical_points, plain))


def png(fig: Figure, dpi: int = 110) -> bytes:
    """A figure as PNG bytes, without a timestamp or software tag (reproducible)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None}, bbox_inches="tight")
    return buffer.getvalue()


def trajectory_axes(d: Design, ax: Any, x: np.ndarray, states: Sequence[int],
                    critical_points: Sequence[CriticalPoint] = (),
                    plain_x: np.ndarray | None = None) -> Any:
    """The obstacles, the trajectory ``x`` (rows), x0, the target and the critical points on
    ``ax`` (3D when ``states`` are three), with equal axes; ``plain_x``: the plain controller's
    trajectory beside it. Returns the trajectory's line."""
    names, target = d.spec.states, np.array(d.spec.target, dtype=float)
    states = list(states)
    if len(states) == 3:
        shown = [x[:, states]] + ([] if plain_x is None else [plain_x[:, states]])
        for j, pts in enumerate(obstacle_surfaces(d, states)):
            if len(pts):
                ax.scatter(*pts[:, states].T, s=1, alpha=0.15, color=f"C{j + 1}")
                ax.plot([], [], [], "o", color=f"C{j + 1}", label=f"obstacle {j + 1}")
                shown.append(pts[:, states])
    else:
        obstacle_contours(d, ax, states)
    line, = ax.plot(*x[:, states].T, color="C0", lw=0.8, label="x(t_j)")
    if plain_x is not None:
        ax.plot(*plain_x[:, states].T, **_plain_style(PLAIN_LABEL))
    ax.plot(*[[v] for v in x[0, states]], "ko", ls="", label="x0")
    ax.plot(*[[v] for v in target[states]], "r*", ms=12, ls="", label="target")
    for kind, (marker, color, label) in CRITICAL_MARKERS.items():
        pts = np.array([c.x for c in critical_points if c.kind == kind and not c.is_target])
        if len(pts):
            ax.plot(*pts[:, states].T, marker, color=color, ms=9, ls="",
                    label=f"{label} ({len(pts)})")
    ax.set_xlabel(names[states[0]])
    ax.set_ylabel(names[states[1]])
    if len(states) == 3:
        ax.set_zlabel(names[states[2]])
        _equal_3d(ax, np.vstack(shown))
    else:
        ax.set_aspect("equal", adjustable="datalim")
    return line


def _equal_3d(ax: Any, pts: np.ndarray) -> None:
    """A cube around ``pts`` in a cubic box: a sphere is drawn as a sphere."""
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 1e-9)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def obstacle_surfaces(d: Design, states: Sequence[int], draws: int = 6000,
                      seed: int = 0) -> list[np.ndarray]:
    """Points on each obstacle's surface beta_j = 0 (j >= 1) in the space of ``states``, the
    other states at the target's values: Newton projection of samples along those states."""
    sym = d.symbolic
    box = np.array(d.rank.box)
    mask = ca.DM([1.0 if i in states else 0.0 for i in range(d.n)])
    rng = np.random.default_rng(seed)
    out = []
    for j in range(1, sym.betas.numel()):
        beta = sym.betas[j]
        grad = ca.gradient(beta, sym.x) * mask
        step = ca.Function("project", [sym.x], [sym.x - beta * grad / ca.sumsqr(grad)])
        pts = np.tile(np.array(d.spec.target, dtype=float), (draws, 1))
        for i in states:
            pts[:, i] = box[i, 0] + (box[i, 1] - box[i, 0]) * rng.random(draws)
        for _ in range(8):
            pts = np.array(step.map(draws)(pts.T), dtype=float).T
        values = np.array(sym.betas_fun.map(draws)(pts.T), dtype=float)
        keep = (np.abs(values[j]) < 1e-6) & (values[0] >= 0) & np.all(np.isfinite(pts), axis=1)
        out.append(pts[keep])
    return out


def obstacle_contours(d: Design, ax: Any, states: Sequence[int], grid: int = 300,
                      color: str | None = None) -> None:
    """beta_j = 0 in the plane of two ``states``, the others at the target's values; each in
    its own colour, or all in ``color`` (the workspace dashed)."""
    box = np.array(d.rank.box)
    i, k = states[0], states[1]
    g1, g2 = np.meshgrid(np.linspace(box[i, 0], box[i, 1], grid),
                         np.linspace(box[k, 0], box[k, 1], grid))
    pts = np.tile(np.array(d.spec.target, dtype=float), (grid * grid, 1))
    pts[:, i], pts[:, k] = g1.ravel(), g2.ravel()
    values = np.array(d.symbolic.betas_fun.map(len(pts))(pts.T), dtype=float)
    for j, v in enumerate(values):
        if not np.nanmin(v) < 0 < np.nanmax(v):
            continue
        style = "--" if color and j == 0 else "-"
        ax.contour(g1, g2, v.reshape(grid, grid), levels=[0.0], colors=[color or f"C{j + 1}"],
                   linewidths=1.0 if j else 1.5, linestyles=style)
        label = "workspace" if j == 0 else "obstacles" if color else f"obstacle {j}"
        if not color or j <= 1:
            ax.plot([], [], style, color=color or f"C{j + 1}", label=label)


def animation_gif(d: Design, traj: Trajectory, states: Sequence[int] | None = None,
                  critical_points: Sequence[CriticalPoint] = (), frames: int = 80,
                  fps: int = 15) -> bytes:
    """The trajectory drawn point by point as a GIF (matplotlib's pillow writer), over the
    obstacles, x0, the target and the critical points: ``frames`` frames evenly spaced in t_j,
    the current state marked."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    states = tuple(plot_states(d) if states is None else states)
    fig = Figure(figsize=(5, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection="3d" if len(states) == 3 else None)
    line = trajectory_axes(d, ax, traj.x, states, critical_points)
    head: Any = ax.plot(*[[v] for v in traj.x[0, list(states)]], "o", color="C0", ms=7)[0]
    title = ax.set_title("", fontsize=9)
    rows = np.unique(np.linspace(0, len(traj.x) - 1, max(2, frames)).round().astype(int))

    def draw(k: int) -> list[Any]:
        shown = traj.x[: rows[k] + 1][:, list(states)].T
        if len(states) == 3:
            line.set_data_3d(*shown)
            head.set_data_3d(*shown[:, -1:])
        else:
            line.set_data(*shown)
            head.set_data(*shown[:, -1:])
        title.set_text(f"{d.name}: t = {traj.t[rows[k]]:.4g}")
        return [line, head, title]

    movie = FuncAnimation(fig, draw, frames=len(rows), blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trajectory.gif"
        movie.save(str(path), writer=PillowWriter(fps=fps), dpi=70)
        return path.read_bytes()


def markdown(d: Design, checks: Any, traj: Trajectory, diagnosis: Any, files: dict[str, str],
             warnings: list[str], *, outcome: Any = None, plain: Trajectory | None = None
             ) -> str:
    """``report.md``: the design, the checks, the diagnosis and the result in plain words.
    ``outcome``: how the run ended (:class:`generator.pipeline.Outcome`; default: classified
    here, without the diagnosis's critical points); ``plain``: the paper's plain controller
    from the same x0, shown beside the safeguarded run."""
    from .. import pipeline

    spec, c = d.spec, d.columns
    outcome = outcome if outcome is not None else pipeline.outcome(d, traj)
    final = traj.x[-1]
    stayed = ("the trajectory stayed in the free space" if traj.min_clearance > 0
              else "it LEFT the free space")
    act = pipeline.actuators(d, traj)
    steps = (f"{traj.intervals} of {traj.requested} intervals" if act is None
             else f"{traj.intervals} safe steps")
    origin = ("from the spec" if spec.has_brackets
              else "chosen automatically where the spec left them out")
    lines = [
        f"# {d.name}: nhoa-gen report", "",
        md_text(spec.description), "",
        "## Result", "",
        f"- {'The target was reached' if outcome.reached else 'The target was NOT reached'}: "
        f"after {steps} (t = {traj.t[-1]:g}) the distance "
        f"to the target is {outcome.final_distance:.4g} (tolerance {outcome.tolerance:.3g}, "
        f"P = {d.potential(final):.4g}).",
        f"- How the run ended ({outcome.kind}): {md_text(outcome.message)}."
        + (f" Try {md_text(outcome.advice)}." if outcome.advice else ""),
        f"- Run status: {traj.status}.",
        f"- Smallest min_j beta_j over every RK4 substep: {traj.min_clearance:.4g}"
        f" ({stayed}). Smallest distance to the nearest boundary at the samples x(t_j), to "
        f"first order (min_j beta_j / |grad beta_j|, the boundary's linearisation): "
        f"{pipeline.min_boundary_distance(d, traj):.4g}; within an interval the oscillation "
        f"comes closer (min_j beta_j above is over every substep).",
    ]
    if plain is not None:
        left = pipeline.left_at(plain)
        where = (f" It left the free space in interval {left['interval']} (t = {left['t']:g}, "
                 f"from x = {pipeline.point_text(left['x'])})." if left else "")
        lines.append(
            f"- The paper's plain controller (safeguard off) from the same x0: {plain.status}; "
            f"{plain.intervals} of {plain.requested} intervals, distance to the target "
            f"{math.dist(plain.x[-1], spec.target):.4g}, smallest min_j beta_j "
            f"{plain.min_clearance:.4g}.{where}")
    if act is not None:
        lines += ["", "## Actuators (safe step)", "",
                  f"- Smallest eps used: {act.min_epsilon:.4g} (the spec's {d.epsilon:g}).",
                  f"- Highest control frequency: {act.max_frequency:.4g} per time unit (Hz when "
                  f"t is in seconds; {act.max_angular_frequency:.4g} rad per time unit): the "
                  f"controls' highest harmonic over the shortest oscillating interval.",
                  f"- Largest |u_i| at the RK4 stage times: {act.max_abs_u:.4g}"
                  + (f" (bound u_max = {spec.safeguard.u_max:g})."
                     if math.isfinite(spec.safeguard.u_max) else "."),
                  f"- Floor: lambda = eps gamma 2^-{act.floor} = {act.floor_lambda:.4g} "
                  f"(control.floor = {act.floor}, mode {md_text(spec.safeguard.mode)}).",
                  f"- Safe steps: {act.steps} applied ({act.oscillating} oscillating intervals, "
                  f"{act.descents} S1 descents near a boundary), {act.held} held at the floor, "
                  f"{act.predictions} predictions ({act.predictions / max(act.steps, 1):.3g} per "
                  f"step applied)."]
    lines += [
        "",
        "## Design", "",
        f"- n = {d.n} states ({', '.join(spec.states)}), m = {d.m} inputs",
        f"- S1 = {list(c.S1)}, S2 = {[list(p) for p in c.S2]}, S3 = {[list(t) for t in c.S3]}"
        f" ({origin})",
        f"- frequencies: S2 K = {list(c.K2)}, S3 (K1, K2) = {[list(k) for k in c.K3]}",
        f"- eps = {d.epsilon:g}, gamma = {d.gamma:g}, {d.substeps} RK4 substeps per interval",
        f"- potential: {md_text(kind_of(spec).describe(spec))}",
        "",
        "## Checks", "",
        "| check | result | |", "|---|---|---|",
    ]
    for c in checks.checks:
        lines.append(f"| {c.name} | {'pass' if c.ok else 'FAIL'} | {c.summary} |")
    lines += ["", "## Diagnosis", ""]
    lines += [f"- {line}" for line in diagnosis.summary()]
    if warnings:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in warnings]
    lines += ["", "## Files", ""] + [f"- `{name}`: {what}" for name, what in files.items()]
    return "\n".join(lines) + "\n"
