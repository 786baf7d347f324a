"""Issue 14's Done-when for the safe step, reproducible:
``nice -n 10 python benchmarks/safe_step.py``.

Rigid body, free-space starts from ``sweep.sample_starts`` (seed 0), eps 0.5, gamma 0.5, T = 1000,
run at C speed by ``<name>_simulate_batch`` (one batch per worker process). Prints a Markdown
table (and ``--json``): the headline with the default safeguard (2000 starts), then the table
for the modes, u_max, both coefficient rules and the floor with and without the S1 descent
(``--table-starts`` starts each). "reached": status OK and |x(T) - x*| below the sweep's
tolerance (or held there: no interval lowers P at the minimum); "held": NO_SAFE_STEP elsewhere;
"budget": the work budget ran out; "en route": the rest.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import generator  # noqa: E402
from generator.runtime import bindings  # noqa: E402
from generator.tools import sweep  # noqa: E402

T = 1000.0
#: (label, coefficients, batch settings); the defaults are the spec's (eps, floor 10, s1, 4, 0)
ROWS: list[tuple[str, str, dict[str, Any]]] = [
    ("off (paper)", "inverse", {"safeguard": "off"}),
    ("eps (default)", "inverse", {}),
    ("eps", "transpose", {}),
    ("eps, u_max 50", "inverse", {"u_max": 50.0}),
    ("eps, u_max 50", "transpose", {"u_max": 50.0}),
    ("eps, u_max 20", "inverse", {"u_max": 20.0}),
    ("gain", "inverse", {"safeguard": "gain"}),
    ("gain", "transpose", {"safeguard": "gain"}),
    ("gain, u_max 10", "inverse", {"safeguard": "gain", "u_max": 10.0}),
    ("eps, floor 10, hold", "inverse", {"near_boundary": "hold"}),
    ("eps, floor 6, s1", "inverse", {"floor": 6}),
    ("eps, floor 6, hold", "inverse", {"floor": 6, "near_boundary": "hold"}),
    ("eps, floor 20, hold", "inverse", {"floor": 20, "near_boundary": "hold"}),
    ("eps, floor 30, hold", "inverse", {"floor": 30, "near_boundary": "hold"}),
    ("eps, floor 10, regrowth 16", "inverse", {"regrowth": 16}),
    ("eps, floor 10, hold", "transpose", {"near_boundary": "hold"}),
]

_CTL: dict[str, bindings.Controller] = {}


def _controller(coefficients: str) -> bindings.Controller:
    if coefficients not in _CTL:
        spec = generator.load_spec(ROOT / "examples" / "rigid_body.toml")
        spec = dataclasses.replace(spec, coefficients=coefficients)
        _CTL[coefficients] = bindings.build(generator.design(spec))
    return _CTL[coefficients]


def _batch(args: tuple[np.ndarray, str, dict[str, Any], int, float]) -> dict[str, np.ndarray]:
    starts, coefficients, settings, intervals, tol = args
    return _controller(coefficients).simulate_batch(starts, intervals, tolerance=tol, **settings)


def measure(pool: ProcessPoolExecutor, starts: np.ndarray, coefficients: str,
            settings: dict[str, Any], intervals: int, tol: float) -> dict[str, Any]:
    chunks = np.array_split(starts, max(1, len(starts) // 50))
    t0 = time.perf_counter()
    parts = list(pool.map(_batch, [(c, coefficients, settings, intervals, tol) for c in chunks]))
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = len(starts)
    status = out["status"]
    reached = np.isin(status, (bindings.OK, bindings.NO_SAFE_STEP)) & (out["distance"] < tol)
    ok_within = out["time_within"][out["time_within"] >= 0]
    return {
        "starts": n, "reached": float(np.mean(reached)),
        "left": int(np.sum(status == bindings.STEP_LEFT_FREE_SPACE)),
        "held": int(np.sum((status == bindings.NO_SAFE_STEP) & ~reached)),
        "budget": int(np.sum(status == bindings.WORK_BUDGET)),
        "en_route": int(np.sum((status == bindings.OK) & ~reached)),
        "attempts_per_interval": float(np.sum(out["attempts"]) / max(1, np.sum(out["completed"]))),
        "substeps_per_time": float(np.sum(out["substeps"]) / max(1e-300, np.sum(out["time"]))),
        "min_eps_q05": float(np.quantile(out["min_epsilon"], 0.05)),
        "min_eps": float(np.min(out["min_epsilon"])),
        "max_u_median": float(np.median(out["max_control"])),
        "max_u": float(np.max(out["max_control"])),
        "t_within_median": float(np.median(ok_within)) if len(ok_within) else math.nan,
        "wall_s": time.perf_counter() - t0,
    }


def row(label: str, coefficients: str, m: dict[str, Any]) -> str:
    return (f"| {label} | {coefficients} | {m['starts']} | {100 * m['reached']:.2f} % | "
            f"{m['left']} | {m['held']} | {m['budget']} | {m['en_route']} | "
            f"{m['attempts_per_interval']:.2f} | {m['substeps_per_time']:.0f} | "
            f"{m['min_eps_q05']:.2g} / {m['min_eps']:.2g} | {m['max_u_median']:.3g} "
            f"(max {m['max_u']:.3g}) | {m['t_within_median']:.0f} |")


HEAD = ("| setting | coefficients | starts | reached | left D | held | budget | en route | "
        "attempts / interval | substeps / unit time | smallest eps q05 / min | max abs(u) median | "
        "median t first within |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=2000, help="starts of the headline run")
    ap.add_argument("--table-starts", type=int, default=300, help="starts of each table row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--headline-only", action="store_true")
    ap.add_argument("--json", type=Path, help="also write the figures there")
    args = ap.parse_args(argv)
    spec = generator.load_spec(ROOT / "examples" / "rigid_body.toml")
    design = generator.design(spec)
    tol = sweep.default_tolerance(design)
    intervals = spec.intervals(T)
    starts = sweep.sample_starts(design, max(args.starts, args.table_starts), seed=0)
    figures: dict[str, Any] = {"tolerance": tol, "T": T}
    print(f"rigid body, eps {design.epsilon}, gamma {design.gamma}, T = {T:g}, tolerance "
          f"{tol:.4g}\n\n{HEAD}")
    with ProcessPoolExecutor(args.workers) as pool:
        m = measure(pool, starts[:args.starts], "inverse", {}, intervals, tol)
        figures["headline"] = m
        print(row("**default safeguard**", "inverse", m), flush=True)
        if not args.headline_only:
            figures["table"] = []
            for label, coefficients, settings in ROWS:
                m = measure(pool, starts[:args.table_starts], coefficients, settings,
                            intervals, tol)
                figures["table"].append({"label": label, "coefficients": coefficients,
                                         "settings": settings, **m})
                print(row(label, coefficients, m), flush=True)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
