#!/usr/bin/env python3
"""How the generator's cost grows: obstacles and state dimension.

    python benchmarks/scaling.py [-o benchmarks] [--quick]

Families (specs written here, reproducibly):

- ``obstacles``: the rigid body of the paper with N = 1, 3, 10, 30, 100 spherical obstacles of
  radius 0.2 placed at random (seed 6) in the workspace ball, away from x0 and the target;
- ``substeps``: the paper's rigid body with SUBSTEPS = 50 .. 1000 (the integrator's table of
  sines and cosines has 2 SUBSTEPS entries);
- ``copies``: k independent copies of the rigid body (n = 3k, m = 2k), k = 1..5, the paper's
  three obstacles in the first copy's coordinates, K = (1, 3) in every copy;
- ``brockett``: the m-input Brockett integrator x_i' = u_i, z_ij' = x_i u_j - x_j u_i
  (n = m + m(m-1)/2), m = 2..5, S1 = all inputs, S2 = all pairs, K = 1, 2, ... in order (what
  the automatic choice gives up to m = 4), one spherical obstacle.

For every case: generation time (``design()`` + ``render()``, what ``nhoa-gen generate`` does),
the generated source size (``<name>.h``, ``<name>.c``, ``<name>_sim.c``), the kernels'
operation counts, and, timed in C (no Python in the loop), ``coefficients(x0)`` and
``step(x0)`` (one interval of SUBSTEPS RK4 steps), and their machine instructions counted by
callgrind (repeatable where wall times on a shared machine are not; not in ``--quick``). A
power law ``y = c N^p`` (or ``c n^p``) is fitted to each column by least squares in log-log;
``p`` is reported.

Writes ``scaling.md`` (the tables), ``scaling.json`` and ``scaling.png`` into the output
directory.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import generator  # noqa: E402
from generator.tools import bench  # noqa: E402
from generator.codegen import package as codegen  # noqa: E402

RADIUS = 0.2


def toml_list(values: Any) -> str:
    return json.dumps(values)


def obstacles_spec(count: int, seed: int = 6) -> str:
    """The rigid body with ``count`` spheres of radius 0.2 inside the workspace ball (radius
    3.5), at least 0.5 clear of x0 = (0, 0, -3) and the target (0, 0, 3)."""
    rng = np.random.default_rng(seed)
    x0, target = np.array([0.0, 0.0, -3.0]), np.array([0.0, 0.0, 3.0])
    centres: list[np.ndarray] = []
    while len(centres) < count:
        c = rng.uniform(-3.2, 3.2, 3)
        if (np.linalg.norm(c) + RADIUS < 3.4 and np.linalg.norm(c - x0) > RADIUS + 0.5
                and np.linalg.norm(c - target) > RADIUS + 0.5):
            centres.append(c)
    obstacles = [f"(x1 - {c[0]:.4f})**2 + (x2 - {c[1]:.4f})**2 + (x3 - {c[2]:.4f})**2 - "
                 f"{RADIUS ** 2:g}" for c in centres]
    return f"""name = "rigid_body_n{count}"
description = "rigid body with {count} spherical obstacles"
[system]
states = ["x1", "x2", "x3"]
fields = [["1", "0", "-x2**2"], ["0", "1", "x1**2"]]
[brackets]
S1 = [1, 2]
S2 = []
S3 = [{{ triple = [1, 2, 1], K = [1, 3] }}]
[navigation]
target = [0, 0, 3]
workspace = "12.25 - x1**2 - x2**2 - x3**2"
obstacles = {toml_list(obstacles)}
kappa = 2
[control]
epsilon = 0.5
gamma = 0.5
substeps = 100
[simulation]
x0 = [0, 0, -3]
duration = 10
"""


def substeps_spec(substeps: int) -> str:
    """The paper's rigid body (examples/rigid_body.toml) with another SUBSTEPS."""
    text = (ROOT / "examples" / "rigid_body.toml").read_text()
    return text.replace("substeps = 100", f"substeps = {substeps}")


def copies_spec(k: int) -> str:
    """k independent rigid bodies: states (x{c}_1, x{c}_2, x{c}_3), inputs 2c-1 and 2c."""
    states = [f"x{c}_{i}" for c in range(1, k + 1) for i in (1, 2, 3)]
    fields = []
    for c in range(1, k + 1):
        f1, f2 = ["0"] * (3 * k), ["0"] * (3 * k)
        b = 3 * (c - 1)
        f1[b], f1[b + 2] = "1", f"-x{c}_2**2"
        f2[b + 1], f2[b + 2] = "1", f"x{c}_1**2"
        fields += [f1, f2]
    S3 = ", ".join(f"{{ triple = [{2 * c - 1}, {2 * c}, {2 * c - 1}], K = [1, 3] }}"
                   for c in range(1, k + 1))
    squares = " - ".join(f"{s}**2" for s in states)
    obstacles = ["x1_1**2 + x1_2**2 + (x1_3 - 1.75)**2 - 0.5625",
                 "(x1_1 - 0.5)**2 + x1_2**2 + (x1_3 + 1.5)**2 - 0.5625",
                 "(x1_1 + 2)**2 + x1_2**2 + x1_3**2 - 0.36"]
    return f"""name = "rigid_body_x{k}"
description = "{k} independent rigid bodies"
[system]
states = {toml_list(states)}
fields = {toml_list(fields)}
[brackets]
S1 = {toml_list(list(range(1, 2 * k + 1)))}
S2 = []
S3 = [{S3}]
[navigation]
target = {toml_list([0, 0, 3] * k)}
workspace = "{12.25 * k} - {squares}"
obstacles = {toml_list(obstacles)}
kappa = 2
bounds = {toml_list([[-1, 1], [-1, 1], [-3.1, 3.1]] * k)}
[control]
epsilon = 0.5
gamma = 0.5
substeps = 100
[simulation]
x0 = {toml_list([0, 0, -3] * k)}
duration = 10
"""


def brockett_spec(m: int) -> str:
    """The m-input Brockett integrator: x_i' = u_i, z_ij' = x_i u_j - x_j u_i (i < j)."""
    xs = [f"x{i}" for i in range(1, m + 1)]
    pairs = list(itertools.combinations(range(1, m + 1), 2))
    zs = [f"z{i}{j}" for i, j in pairs]
    states = xs + zs
    n = len(states)
    fields = []
    for k in range(1, m + 1):
        f = ["0"] * n
        f[k - 1] = "1"
        for p, (i, j) in enumerate(pairs):
            if j == k:
                f[m + p] = f"x{i}"
            if i == k:
                f[m + p] = f"-x{j}"
        fields.append(f)
    S2 = ", ".join(f"{{ pair = [{i}, {j}], K = {K} }}" for K, (i, j) in enumerate(pairs, 1))
    squares = " - ".join(f"{s}**2" for s in states)
    rest = " + ".join(f"{s}**2" for s in states[1:])
    return f"""name = "brockett_{m}"
description = "the {m}-input Brockett integrator"
[system]
states = {toml_list(states)}
fields = {toml_list(fields)}
[brackets]
S1 = {toml_list(list(range(1, m + 1)))}
S2 = [{S2}]
S3 = []
[navigation]
target = {toml_list([0] * m + [1] * len(pairs))}
workspace = "{4.0 * n} - {squares}"
obstacles = ["(x1 - 1)**2 + {rest} - 0.25"]
kappa = 2
bounds = {toml_list([[-1.9, 1.9]] * n)}
[control]
epsilon = 0.5
gamma = 0.5
substeps = 100
[simulation]
x0 = {toml_list([0] * m + [-1] * len(pairs))}
duration = 10
"""


def measure(family: str, size: int, text: str, count: bool = True) -> dict[str, Any]:
    """Generate one case from its spec text, time it and (``count``) count its instructions."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{family}_{size}.toml"
        path.write_text(text)
        start = time.perf_counter()
        d = generator.design(generator.load_spec(path))
        designed = time.perf_counter()
        files = codegen.render(d, "double")
        rendered = time.perf_counter()
    p = d.name
    meta = json.loads(files["manifest.json"])
    times = bench.time_package(d, calls=200, intervals=20, rounds=9, files=files)
    counts = bench.count_package(d, files) if count else \
        {"coefficients_instructions": None, "step_instructions": None}
    return {
        "family": family, "size": size, "n": d.n, "m": d.m, "nbeta": len(d.spec.betas),
        "substeps": d.substeps,
        "design_s": designed - start, "render_s": rendered - designed,
        "generation_s": rendered - start,
        "source_bytes": sum(len(files[f].encode()) for f in (f"{p}.h", f"{p}.c", f"{p}_sim.c")),
        "ops": meta["ops"], "warnings": len(d.warnings),
        "coefficients_ns": times["coefficients_ns"], "step_ns": times["step_ns"],
        "coefficients_status": times["coefficients_status"],
        "step_status": times["step_status"], **counts,
    }


def power_law(xs: list[float], ys: list[float]) -> float:
    """The exponent p of the least-squares fit log y = log c + p log x."""
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    return float(np.polyfit(lx, ly, 1)[0])


def markdown(rows: list[dict[str, Any]], family: str, by: str, fits: dict[str, float]) -> list[str]:
    label = {"size": {"obstacles": "N", "substeps": "SUBSTEPS", "copies": "k",
                      "brockett": "m"}[family], "n": "n"}
    head = [label["size"], "n", "m", "betas", "generation s", "design s", "render s",
            "source bytes", "grad_P ops", "dynamics ops", "coefficients() ns", "step() us",
            "ns / substep", "coefficients() instr", "instr / substep"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append("| " + " | ".join([
            str(r["size"]), str(r["n"]), str(r["m"]), str(r["nbeta"]),
            f"{r['generation_s']:.2f}", f"{r['design_s']:.2f}", f"{r['render_s']:.2f}",
            str(r["source_bytes"]), str(r["ops"]["grad_P"]), str(r["ops"]["dynamics"]),
            f"{r['coefficients_ns']:.0f}", f"{r['step_ns'] / 1000:.2f}"
            + ("" if r["step_status"] == 0 else f" (status {r['step_status']})"),
            f"{r['step_ns'] / r['substeps']:.1f}",
            _count(r["coefficients_instructions"]),
            _count(r["step_instructions"], r["substeps"])]) + " |")
    out.append("")
    out.append(f"Fitted exponents in {by}: " + ", ".join(f"{k} {v:.2f}" for k, v in fits.items()))
    return out


def _count(value: float | None, per: int = 1) -> str:
    return "-" if value is None else f"{value / per:.0f}"


def fits_for(rows: list[dict[str, Any]], by: str) -> dict[str, float]:
    xs = [r[by] for r in rows]
    keys = ["source_bytes", "generation_s", "coefficients_ns", "step_ns"]
    keys += [k for k in ("coefficients_instructions", "step_instructions")
             if all(r[k] is not None for r in rows)]
    out = {key: power_law(xs, [r[key] for r in rows]) for key in keys}
    out["grad_P ops"] = power_law(xs, [r["ops"]["grad_P"] for r in rows])
    return out


def plot(results: dict[str, list[dict[str, Any]]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    keys = [("source_bytes", "source bytes", "o-"), ("coefficients_ns", "coefficients() ns", "s-"),
            ("step_ns", "step() ns / 100", "^-"), ("generation_s", "generation ms", "d-")]
    scale = {"step_ns": 0.01, "generation_s": 1000.0}
    for ax, family, xlabel, title in ((axes[0], "obstacles", "obstacles N (rigid body)",
                                       "cost against the number of obstacles"),
                                      (axes[1], "substeps", "SUBSTEPS (rigid body)",
                                       "cost against SUBSTEPS")):
        rows = results[family]
        for key, label, style in keys:
            ax.loglog([r["size"] for r in rows], [r[key] * scale.get(key, 1.0) for r in rows],
                      style, label=label)
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[2]
    for family, marker in (("copies", "o"), ("brockett", "s")):
        rows = results[family]
        for key, label, style in keys[:3]:
            ax.loglog([r["n"] for r in rows], [r[key] * scale.get(key, 1.0) for r in rows],
                      marker + ("-" if family == "copies" else "--"),
                      label=f"{family}: {label}")
    ax.set_xlabel("state dimension n")
    ax.set_title("cost against n (k rigid bodies; Brockett)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-o", "--output", default=str(Path(__file__).resolve().parent),
                    help="directory for scaling.md, scaling.json, scaling.png")
    ap.add_argument("--quick", action="store_true", help="smoke mode: two sizes per family")
    args = ap.parse_args(argv)
    sizes = {"obstacles": [1, 3, 10, 30, 100], "substeps": [50, 100, 200, 400, 1000],
             "copies": [1, 2, 3, 4, 5], "brockett": [2, 3, 4, 5]}
    if args.quick:
        sizes = {k: v[:2] for k, v in sizes.items()}
    specs = {"obstacles": obstacles_spec, "substeps": substeps_spec, "copies": copies_spec,
             "brockett": brockett_spec}
    results: dict[str, list[dict[str, Any]]] = {}
    for family, values in sizes.items():
        results[family] = []
        for size in values:
            row = measure(family, size, specs[family](size), count=not args.quick)
            results[family].append(row)
            print(f"{family} {size}: n = {row['n']}, generation {row['generation_s']:.2f} s, "
                  f"{row['source_bytes']} bytes, coefficients {row['coefficients_ns']:.0f} ns, "
                  f"step {row['step_ns'] / 1000:.1f} us", file=sys.stderr)
    fits = {"obstacles": fits_for(results["obstacles"], "size"),
            "substeps": fits_for(results["substeps"], "size"),
            "copies": fits_for(results["copies"], "n"),
            "brockett": fits_for(results["brockett"], "n")}
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"Machine: {bench.machine()}; {time.strftime('%Y-%m-%d')}.", ""]
    for family, by, title in (("obstacles", "size", "Obstacles (rigid body, N spheres)"),
                              ("substeps", "size", "SUBSTEPS (rigid body)"),
                              ("copies", "n", "State dimension: k copies of the rigid body"),
                              ("brockett", "n", "State dimension: the m-input Brockett "
                                                "integrator")):
        lines += [f"### {title}", ""] + markdown(results[family], family,
                                                 "N" if by == "size" else "n",
                                                 fits[family]) + [""]
    (out / "scaling.md").write_text("\n".join(lines))
    (out / "scaling.json").write_text(json.dumps({"machine": bench.machine(),
                                                  "results": results, "fits": fits},
                                                 indent=1) + "\n")
    plot(results, out / "scaling.png")
    print("\n".join(lines))
    worst = max(r["generation_s"] for rows in results.values() for r in rows)
    return 0 if worst <= 10.0 and math.isfinite(worst) else 1


if __name__ == "__main__":
    sys.exit(main())
