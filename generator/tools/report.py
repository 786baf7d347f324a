"""The report of ``nhoa-gen run``: ``report.md`` in plain words and ``figure.png``.

The figure is the paper's: the trajectory (3D for n = 3, else its projection on the first two
states) with the obstacles, ``|x(t) - x*|`` on a log scale, and ``ln(1 + prod_j beta_j(x(t)))``.
"""
from __future__ import annotations

import io
import math
from typing import Any

import casadi as ca
import numpy as np

from .simulate import Trajectory
from ..codegen.escape import md_text
from ..spec.potentials import kind_of
from ..symbolic.designer import Design


def figure_png(d: Design, traj: Trajectory) -> bytes:
    """The three panels of the paper's figures, as PNG bytes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = traj.x
    target = np.array(d.spec.target)
    betas = np.array(d.symbolic.betas_fun.map(len(x))(x.T), dtype=float)     # (N+1 betas, k)
    fig = plt.figure(figsize=(7, 11))
    if d.n == 3:
        ax = fig.add_subplot(3, 1, 1, projection="3d")
        for j, pts in enumerate(_obstacle_surfaces(d)):
            if len(pts):
                ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, alpha=0.15,
                           color=f"C{j + 1}", label=f"obstacle {j + 1}")
        ax.plot(x[:, 0], x[:, 1], x[:, 2], color="C0", lw=0.8, label="x(t_j)")
        ax.scatter(*x[0], color="k", marker="o", label="x0")
        ax.scatter(*target, color="r", marker="*", s=80, label="target")
        ax.set_zlabel(d.spec.states[2])
    else:
        ax = fig.add_subplot(3, 1, 1)
        _obstacle_contours(d, ax)
        ax.plot(x[:, 0], x[:, 1], color="C0", lw=0.8, label="x(t_j)")
        ax.plot(*x[0, :2], "ko", label="x0")
        ax.plot(*target[:2], "r*", ms=12, label="target")
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(d.spec.states[0])
    ax.set_ylabel(d.spec.states[1])
    ax.set_title(f"{d.name}: trajectory ({traj.status})", fontsize=9)
    ax.legend(fontsize=7, loc="best")

    ax = fig.add_subplot(3, 1, 2)
    ax.semilogy(traj.t, np.maximum(np.linalg.norm(x - target, axis=1), 1e-300))
    ax.set_xlabel("t")
    ax.set_ylabel("|x(t) - x*|")
    ax.grid(True, which="both", alpha=0.3)

    ax = fig.add_subplot(3, 1, 3)
    ax.plot(traj.t, np.log1p(np.maximum(np.prod(betas, axis=0), -1 + 1e-300)))
    ax.set_xlabel("t")
    ax.set_ylabel("ln(1 + prod_j beta_j(x(t)))")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def _obstacle_surfaces(d: Design, draws: int = 6000, seed: int = 0) -> list[np.ndarray]:
    """Points on each obstacle's surface beta_j = 0 (j >= 1), by Newton projection of samples."""
    sym = d.symbolic
    box = np.array(d.rank.box)
    rng = np.random.default_rng(seed)
    out = []
    for j in range(1, sym.betas.numel()):
        beta = sym.betas[j]
        step = ca.Function("project", [sym.x], [sym.x - beta * ca.gradient(beta, sym.x)
                                                / ca.sumsqr(ca.gradient(beta, sym.x))])
        pts = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random((draws, d.n))
        for _ in range(8):
            pts = np.array(step.map(draws)(pts.T), dtype=float).T
        values = np.array(sym.betas_fun.map(draws)(pts.T), dtype=float)
        keep = (np.abs(values[j]) < 1e-6) & (values[0] >= 0) & np.all(np.isfinite(pts), axis=1)
        out.append(pts[keep])
    return out


def _obstacle_contours(d: Design, ax: Any, grid: int = 300) -> None:
    """beta_j = 0 in the plane of the first two states, the others at the target's values."""
    box = np.array(d.rank.box)
    g1, g2 = np.meshgrid(np.linspace(*box[0], grid), np.linspace(*box[1], grid))
    pts = np.tile(np.array(d.spec.target, dtype=float), (grid * grid, 1))
    pts[:, 0], pts[:, 1] = g1.ravel(), g2.ravel()
    values = np.array(d.symbolic.betas_fun.map(len(pts))(pts.T), dtype=float)
    for j, v in enumerate(values):
        ax.contour(g1, g2, v.reshape(grid, grid), levels=[0.0], colors=[f"C{j + 1}"],
                   linewidths=1.0 if j else 1.5)
        ax.plot([], [], color=f"C{j + 1}", label="workspace" if j == 0 else f"obstacle {j}")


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
    lines = [
        f"# {d.name}: nhoa-gen report", "",
        md_text(spec.description), "",
        "## Result", "",
        f"- {'The target was reached' if outcome.reached else 'The target was NOT reached'}: "
        f"after {traj.intervals} of {traj.requested} intervals (t = {traj.t[-1]:g}) the distance "
        f"to the target is {outcome.final_distance:.4g} (tolerance {outcome.tolerance:.3g}, "
        f"P = {d.potential(final):.4g}).",
        f"- How the run ended ({outcome.kind}): {md_text(outcome.message)}."
        + (f" Try {md_text(outcome.advice)}." if outcome.advice else ""),
        f"- Run status: {traj.status}.",
        f"- Smallest clearance min_j beta_j over every RK4 substep: {traj.min_clearance:.4g}"
        f"{' (the trajectory stayed in the free space)' if traj.min_clearance > 0 else ' (it LEFT the free space)'}.",
    ]
    if plain is not None:
        left = pipeline.left_at(plain)
        where = (f" It left the free space in interval {left['interval']} (t = {left['t']:g}, "
                 f"from x = {pipeline.point_text(left['x'])})." if left else "")
        lines.append(
            f"- The paper's plain controller (safeguard off) from the same x0: {plain.status}; "
            f"{plain.intervals} of {plain.requested} intervals, distance to the target "
            f"{math.dist(plain.x[-1], spec.target):.4g}, smallest clearance "
            f"{plain.min_clearance:.4g}.{where}")
    lines += [
        "",
        "## Design", "",
        f"- n = {d.n} states ({', '.join(spec.states)}), m = {d.m} inputs",
        f"- S1 = {list(c.S1)}, S2 = {[list(p) for p in c.S2]}, S3 = {[list(t) for t in c.S3]}"
        f" ({'from the spec' if spec.has_brackets else 'chosen automatically where the spec left them out'})",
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
