"""Escape waypoints on the rolling disc (issue 14, section 2): the share of free-space starts that
reach the target with the safe step (the sympy reference's rule, generator/tools/waypoints.py)
without waypoints, with diagnose's automatic chains and with the issue's hand-placed chains.

    python benchmarks/waypoints.py [--samples 96] [--seed 0] [-o benchmarks/waypoints.json]

Deterministic: the starts come from the seed, the rule has no randomness."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import generator  # noqa: E402
from generator.tools import waypoints  # noqa: E402
from generator.tools.sweep import sample_starts  # noqa: E402

Q = math.pi / 4
HAND = {"hand: (1.2, 2.6)": ((1.2, 2.6, 0.0, Q),),
        "hand: (0.3, 1.3) -> (0.5, 2.3) -> (1.2, 2.6)": ((0.3, 1.3, 0.0, Q), (0.5, 2.3, 0.0, Q),
                                                        (1.2, 2.6, 0.0, Q))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=96)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks" / "waypoints.json"))
    args = ap.parse_args()
    d = generator.design(generator.load_spec(ROOT / "examples" / "rolling_disc.toml"))
    starts = sample_starts(d, args.samples, args.seed)
    rule = dataclasses.replace(d.spec.waypoints, auto=True)
    clock = time.perf_counter()
    chains = {"auto (diagnose)": waypoints.Chains.of(d, rule)}
    chain_s = time.perf_counter() - clock
    chains |= {name: waypoints.Chains(fixed=c) for name, c in HAND.items()}
    out = {"samples": args.samples, "seed": args.seed, "duration": args.duration,
           "tolerance": args.tolerance, "rule": dataclasses.asdict(rule),
           "auto_chains_s": chain_s, "results": {}}
    for name, c in chains.items():
        res = waypoints.measure(d, starts, args.duration, args.tolerance, chains=c, rule=rule)
        out["results"][name] = res
        print(f"{name}: reached {100 * res['reached_with']:.1f} % with the chain, "
              f"{100 * res['reached_without']:.1f} % without; left the free space "
              f"{100 * res['left_with']:.1f} %; stalled {100 * res['stalled_with']:.1f} %, "
              f"timeout {100 * res['timeout_with']:.1f} % ({res['runs']} runs, "
              f"{res['wall_s']:.0f} s)", flush=True)
    Path(args.output).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
