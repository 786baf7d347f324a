"""The disc protocol of issue 14 (section 2) through the sweep: the rolling disc, free-space
starts, T = 300, the safe step, without waypoints and with ``waypoints = "auto"`` (diagnose's
escape chains, followed by the switching rule over the generated C's safe step with its runtime
target), measured in the same run on the same starts.

    python benchmarks/disc_waypoints.py [--samples 2000] [--seed 0] [-o disc_waypoints.json]

The same as ``nhoa-gen sweep`` on examples/rolling_disc.toml with ``duration = 300`` and
``waypoints = "auto"`` (and, for the run without, without them). Prints the figures (reached,
left the free space, held, stalled at a critical point, timeouts, wall time) and writes them
as JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import generator  # noqa: E402
from generator.output import json_text  # noqa: E402
from generator.spec.reader import Waypoints  # noqa: E402
from generator.tools import sweep, waypoints  # noqa: E402


def figures(sw: sweep.Sweep) -> dict:
    rec = sweep.records(sw)
    s = sweep.summary(sw, rec)
    labels = list(rec["outcome"])
    stalled = sum(("minimum" in lab or "saddle" in lab or "maximum" in lab or
                   "degenerate" in lab) for lab in labels)
    t = s["time_to_target_quantiles"] or {}
    return {"samples": s["samples"], "reached": s["reached"], "success_rate": s["success_rate"],
            "success_ci95": s["success_ci95"], "left": s["collisions"],
            "held": s["grid"][0]["held"], "stalled": stalled,
            "timeouts": labels.count("timeout"), "work_budget": s["grid"][0]["work_budget"],
            "failure_groups": s["failure_groups"], "min_beta": s["min_beta"],
            "median_time_to_target": t.get("0.5"), "wall_s": sw.wall_s,
            "trajectories_per_s": s["trajectories_per_s"],
            "substeps_per_time": s["grid"][0]["substeps_per_time"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks" / "disc_waypoints.json"))
    args = ap.parse_args()
    spec = generator.load_spec(ROOT / "examples" / "rolling_disc.toml")
    spec = dataclasses.replace(spec, duration=args.duration, waypoints=Waypoints(auto=True))
    design = generator.design(spec)
    clock = time.perf_counter()
    plan = waypoints.Plan.of(design)                 # diagnose's escape chains, checked
    chains_s = time.perf_counter() - clock
    out = {"system": design.name, "samples": args.samples, "seed": args.seed,
           "duration": args.duration, "tolerance": sweep.default_tolerance(design),
           "safeguard": dataclasses.asdict(spec.safeguard),
           "rule": dataclasses.asdict(spec.waypoints),
           "chains": [{"minimum": list(m), "waypoints": [list(w) for w in c]}
                      for m, c in plan.chains.by_minimum], "chains_s": chains_s}
    for label, chosen in (("without", False), ("with", plan)):
        out[label] = figures(sweep.run(design, args.samples, args.seed, waypoints=chosen))
        f = out[label]
        print(f"{label} waypoints: reached {f['reached']}/{f['samples']} "
              f"({100 * f['success_rate']:.2f} %), left {f['left']}, held {f['held']}, "
              f"stalled {f['stalled']}, timeouts {f['timeouts']}, budget {f['work_budget']}; "
              f"median time to target {f['median_time_to_target']}, wall {f['wall_s']:.0f} s",
              flush=True)
    print(f"escape chains (diagnose): {chains_s:.0f} s")
    Path(args.output).write_text(json_text(out) + "\n")


if __name__ == "__main__":
    main()
