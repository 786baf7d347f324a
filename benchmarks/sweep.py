#!/usr/bin/env python3
"""Sweep throughput: the scalar batch against the SIMD lanes, on the local pool and a LocalCluster.

    NHOA_GEN_ARCH=native python benchmarks/sweep.py [--samples 10000] [--duration 1000]
        [--workers 1,2] [--rounds 1] [--spec examples/rigid_body.toml] [--json [FILE]]

Runs the same sweep (seed 0; by default the safeguarded rigid body, 10,000 starts, T = 1000) with
``generator.tools.sweep.run`` on every backend x worker count x batch: the local backend (at one
worker the batches run in this process, as ``nhoa-gen sweep --workers 1`` does; at more, a pool of
spawned processes) and a dask.distributed LocalCluster of single-threaded worker processes, each
with the scalar batch (``lanes=False``) and the lanes. Within a round the runs are interleaved
(for each worker count: local scalar, local lanes, cluster scalar, cluster lanes), every cluster
started (its workers' build loaded) before the first clock, so all see the same load. Reports
each run's time and trajectories per second as ``sweep.run`` measures them (the local pool's time
includes starting its processes; the cluster's, shipping the package and loading the build on
its workers), the lanes against the scalar batch per backend and worker count (trajectories/s
ratio, and the lanes' time as a fraction of the scalar time: the issue's target is < 0.25), the
scaling with the worker count, and whether every run's per-trajectory records are identical
to the first's, byte for byte.
"""
from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import generator  # noqa: E402
from generator.runtime import bindings  # noqa: E402
from generator.tools import sweep  # noqa: E402

BACKENDS = {"local": "local", "dask": "LocalCluster"}
BATCHES = {False: "scalar", True: "lanes"}


@dataclass(frozen=True)
class Cell:
    """One row of the table: a backend, a worker count and a batch (scalar or lanes)."""

    backend: str
    workers: int
    lanes: bool


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return list(a) == list(b) and all(
        (list(a[c]) == list(b[c])) if a[c].dtype == object else a[c].tobytes() == b[c].tobytes()
        for c in a)


def _workers(text: str) -> list[int]:
    counts = [int(v) for v in text.split(",")]
    if not counts or min(counts) < 1 or len(set(counts)) != len(counts):
        raise SystemExit(f"--workers: distinct counts of 1 or more, e.g. 1,2; got {text}")
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "examples" / "rigid_body.toml"))
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--workers", type=_workers, default=[1, 2], help="worker counts, e.g. 1,2")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--json", nargs="?", const="-", metavar="FILE",
                    help="print the figures as JSON; with FILE: write them there, print Markdown")
    args = ap.parse_args()
    os.environ.setdefault("NHOA_GEN_CACHE", tempfile.mkdtemp(prefix="nhoa-sweep-bench-"))

    from dask.distributed import Client, LocalCluster

    d = generator.design(generator.load_spec(args.spec))
    ctl = generator.build(d)                             # compiled once, before any clock
    if not ctl.manifest["lanes_vectorized"]:
        raise SystemExit(f"{d.name}: the lanes do not vectorize (lanes_vectorized is false): "
                         f"the sweep keeps the scalar batch, nothing to compare")
    started = datetime.datetime.now(datetime.timezone.utc)
    load_start = os.getloadavg()
    clusters: dict[int, tuple[Any, Any]] = {}
    clock = time.perf_counter()
    for w in args.workers:
        cluster = LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        clusters[w] = (cluster, Client(cluster))
        sweep.run(d, 8, 0, 4 * d.epsilon, client=clusters[w][1])   # workers load the build
    cluster_start = time.perf_counter() - clock
    walls: dict[Cell, list[float]] = {}
    first: sweep.Sweep | None = None
    reference: dict[bool, dict[str, np.ndarray]] = {}   # per batch kind: the lanes' may differ
    identical = True                                    # from the scalar's by sin/cos roundoff
    exact = bool(ctl.manifest["lanes_bit_for_bit"])
    try:
        for turn in range(args.rounds):
            for w in args.workers:
                for backend in BACKENDS:
                    for lanes in (BATCHES if turn % 2 == 0 else reversed(list(BATCHES))):
                        client = clusters[w][1] if backend == "dask" else None
                        run = sweep.run(d, args.samples, 0, args.duration, workers=w,
                                        client=client, lanes=lanes)
                        assert run.lanes is lanes and run.finished == len(run.jobs)
                        walls.setdefault(Cell(backend, w, lanes), []).append(run.wall_s)
                        rec = sweep.records(run)
                        kind = lanes and not exact
                        if first is None:
                            first = run
                        if kind not in reference:
                            reference[kind] = rec
                        identical &= _same(reference[kind], rec)
                        print(f"  {BACKENDS[backend]}, {w} worker(s), {BATCHES[lanes]}: "
                              f"{run.wall_s:.1f} s", file=sys.stderr)
    finally:
        for cluster, client in clusters.values():
            client.close()
            cluster.close()
    assert first is not None and reference
    result = _result(args, d, ctl, first, reference[False], walls, identical)
    result |= {"cluster_start_s": cluster_start, "date": started.isoformat(timespec="seconds"),
               "machine": {"cpus": os.cpu_count(), "load_average_start": load_start,
                           "load_average_end": os.getloadavg()}}
    if args.json == "-":
        print(json.dumps(result, indent=2))
    else:
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        _print(result)
    return 0 if identical else 1


def _result(args: argparse.Namespace, d: Any, ctl: Any, first: sweep.Sweep,
            rec: dict[str, np.ndarray], walls: dict[Cell, list[float]], identical: bool
            ) -> dict[str, Any]:
    """The figures: per cell the times (one per round), the median time and trajectories/s;
    per backend and worker count the lanes against the scalar batch (medians over the rounds
    of each round's side-by-side ratio); per backend and batch the scaling over one worker."""
    n = args.samples
    med = {c: statistics.median(v) for c, v in walls.items()}
    rows = []
    for c, times in walls.items():
        row: dict[str, Any] = {"backend": c.backend, "workers": c.workers,
                               "batch": BATCHES[c.lanes], "wall_s": times,
                               "median_wall_s": med[c], "trajectories_per_s": n / med[c]}
        if c.lanes:
            scalar = walls[Cell(c.backend, c.workers, False)]
            fractions = [lane / sc for lane, sc in zip(times, scalar)]
            row["lanes_time_over_scalar"] = statistics.median(fractions)
            row["lanes_over_scalar"] = statistics.median(1 / f for f in fractions)
        one = Cell(c.backend, min(args.workers), c.lanes)
        if c.workers != one.workers:
            row["scaling_over_%d_worker" % one.workers] = med[one] / med[c]
        rows.append(row)
    summary = sweep.SweepResult(first, rec).to_json()
    return {
        "spec": Path(args.spec).name, "samples": n, "seed": 0, "duration": args.duration,
        "intervals": round(args.duration / d.epsilon), "substeps": d.substeps,
        "safeguard": d.spec.safeguard.mode, "lanes": ctl.manifest["lanes"],
        "arch": bindings.arch(), "workers": args.workers, "rounds": args.rounds,
        "batch": sweep.BATCH, "rows": rows, "identical_records": identical,
        "lanes_bit_for_bit": bool(ctl.manifest["lanes_bit_for_bit"]),
        "rk4_substeps_per_sweep": int(np.sum(rec["rk4_substeps"])),
        "reached": summary["reached"], "held": _count(rec, bindings.NO_SAFE_STEP),
        "collisions": summary["collisions"],
    }


def _count(rec: dict[str, np.ndarray], status: int) -> int:
    return int(np.count_nonzero(rec["status"] == status))


def _print(r: dict[str, Any]) -> None:
    one = min(r["workers"])
    print(f"{r['spec']} (safeguard {r['safeguard']}): {r['samples']} starts (seed 0), duration "
          f"{r['duration']:g} ({r['intervals']} intervals of {r['substeps']} substeps), batches of "
          f"{r['batch']}, {r['lanes']} lanes, instruction set {r['arch']}, {r['rounds']} "
          f"round(s); reached {r['reached']}, held {r['held']}, left the free space "
          f"{r['collisions']}; {r['rk4_substeps_per_sweep']:.3g} RK4 substeps per sweep")
    print(f"\n| backend | workers | batch | time, s (per round) | trajectories/s | lanes / scalar "
          f"| lanes time / scalar time | {one} -> n workers |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for row in r["rows"]:
        times = ", ".join(f"{t:.1f}" for t in row["wall_s"])
        ratio = f"**{row['lanes_over_scalar']:.2f}x**" if "lanes_over_scalar" in row else ""
        frac = f"**{row['lanes_time_over_scalar']:.3f}**" if "lanes_over_scalar" in row else ""
        scale = row.get(f"scaling_over_{one}_worker")
        print(f"| {BACKENDS[row['backend']]} | {row['workers']} | {row['batch']} | {times} | "
              f"{row['trajectories_per_s']:.0f} | {ratio} | {frac} | "
              f"{'' if scale is None else f'{scale:.2f}x'} |")
    m = r["machine"]
    scope = "" if r["lanes_bit_for_bit"] else " (within each batch kind: lane sin/cos)"
    print(f"\nrecords identical across all {len(r['rows']) * r['rounds']} runs{scope}: "
          f"{r['identical_records']}; LocalClusters started and warmed up before the clocks in "
          f"{r['cluster_start_s']:.1f} s; {r['date']}, {m['cpus']} cpus, load average "
          f"{m['load_average_start'][0]:.2f} at the start, {m['load_average_end'][0]:.2f} at "
          f"the end")


if __name__ == "__main__":
    sys.exit(main())
