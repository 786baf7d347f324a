#!/usr/bin/env python3
"""Sweep throughput: the local process pool against a dask.distributed LocalCluster.

    python benchmarks/sweep.py [--samples 10000] [--duration 500] [--workers 2] [--rounds 2]
                               [--spec examples/rigid_body.toml] [--json]

Runs the same sweep (seed 0) on a local pool of ``--workers`` processes and on a LocalCluster of
``--workers`` single-threaded worker processes, alternating (local, dask, local, dask, ...) for
``--rounds`` rounds, so both see the same load on a shared machine. Reports trajectories per
second as ``generator.sweep.run`` measures them (the local pool's time includes starting its
processes; the cluster is started before the clock, as a user's cluster would be, and its time
includes shipping the package and loading the build on the workers), their ratio, and whether
the per-trajectory records are identical.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import generator  # noqa: E402
from generator.tools import sweep  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "examples" / "rigid_body.toml"))
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=500.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("NHOA_GEN_CACHE", tempfile.mkdtemp(prefix="nhoa-sweep-bench-"))

    from dask.distributed import Client, LocalCluster

    d = generator.design(generator.load_spec(args.spec))
    generator.build(d)                                   # compiled once, before any clock
    clock = time.perf_counter()
    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    cluster_start = time.perf_counter() - clock
    runs: dict[str, list[sweep.Sweep]] = {"local": [], "dask": []}
    try:
        for _ in range(args.rounds):
            runs["local"].append(sweep.run(d, args.samples, 0, args.duration,
                                           workers=args.workers))
            runs["dask"].append(sweep.run(d, args.samples, 0, args.duration, client=client))
    finally:
        client.close()
        cluster.close()
    rec = {k: sweep.records(v[0]) for k, v in runs.items()}
    identical = all(
        (list(rec["local"][c]) == list(rec["dask"][c])) if rec["local"][c].dtype == object
        else rec["local"][c].tobytes() == rec["dask"][c].tobytes() for c in rec["local"])
    rate = {k: [len(r.starts) / r.wall_s for r in v] for k, v in runs.items()}
    med = {k: statistics.median(v) for k, v in rate.items()}
    first = sweep.SweepResult(runs["local"][0], rec["local"]).to_json()
    result = {
        "spec": Path(args.spec).name, "samples": args.samples, "duration": args.duration,
        "intervals": round(args.duration / d.epsilon), "substeps": d.substeps,
        "workers": args.workers, "rounds": args.rounds, "batch": sweep.BATCH,
        "trajectories_per_s": rate, "median": med, "dask_over_local": med["dask"] / med["local"],
        "identical_records": identical, "cluster_start_s": cluster_start,
        "substeps_run": int(np.sum(rec["local"]["completed"])) * d.substeps,
        "reached": first["reached"], "collisions": first["collisions"],
        "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg()},
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['spec']}: {args.samples} starts, duration {args.duration:g} "
          f"({result['intervals']} intervals of {d.substeps} substeps), {args.workers} workers, "
          f"batches of {sweep.BATCH}; reached {first['reached']}, left the free space "
          f"{first['collisions']}; {result['substeps_run']:.3g} RK4 substeps per sweep")
    print("\n| backend | " + " | ".join(f"round {i + 1}" for i in range(args.rounds))
          + " | median |")
    print("|---|" + "---:|" * (args.rounds + 1))
    for k, label in (("local", f"local pool ({args.workers} processes)"),
                     ("dask", f"LocalCluster ({args.workers} workers x 1 thread)")):
        print(f"| {label}, trajectories/s | " + " | ".join(f"{v:.0f}" for v in rate[k])
              + f" | **{med[k]:.0f}** |")
    print(f"\nLocalCluster / local pool: {result['dask_over_local']:.2f}; records identical: "
          f"{identical}; LocalCluster start (not timed above) {cluster_start:.1f} s; "
          f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
