"""Issue 16's figures for the batch in SIMD lanes, reproducible:
``NHOA_GEN_ARCH=native nice -n 10 python benchmarks/lanes.py``.

For the rigid body and the rolling disc, safe step off and on (the spec's settings), the same
free-space starts (``sweep.sample_starts``, seed 16) run by ``<name>_simulate_batch`` (scalar) and
``<name>_simulate_lanes`` in one process, one thread, taking turns (``--rounds`` rounds, the
median of each; the sweep chunk by chunk): trajectories per second per core, their ratio, and
whether the outcomes are equal bit for bit (where the manifest promises it), or else (the disc:
its lane kernels' lane_sin/lane_cos) whether the statuses, completed intervals and attempts are
equal, with the largest end-state difference (``bench.lanes_compared``). Then callgrind's
instructions per RK4 substep per trajectory of each (a C driver; valgrind has no AVX-512, so it
is compiled for x86-64-v3, AVX2 + FMA, with the same flags otherwise); the graph's operations per
substep (``bench.ops_per_substep``) per second of each as a fraction of the machine's peak,
measured (:data:`PEAK`: independent multiply-add chains in vectors of the build's widest width,
no contraction, as the package's flags); and the 10,000-start safeguarded rigid-body sweep to
T = 1000 (``--sweep``). Prints Markdown; ``--json FILE`` keeps the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import generator  # noqa: E402
from generator.codegen import package as codegen  # noqa: E402
from generator.runtime import bindings  # noqa: E402
from generator.tools import bench, sweep  # noqa: E402

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "%(p)s.h"
#include "starts.h"
int main(int argc, char **argv)
{
    static %(p)s_outcome out[COUNT];
    %(p)s_batch_params q;
    long long substeps = 0;
    int t, lanes = argc > 1 && argv[1][0] == 'l';
    memset(&q, 0, sizeof q);
    q.epsilon = %(P)s_EPSILON; q.gamma = %(P)s_GAMMA; q.substeps = %(P)s_SUBSTEPS;
    memcpy(q.target, %(p)s_target, sizeof q.target); q.tolerance = 0.05;
    q.safeguard = SAFEGUARD; q.coefficients = %(P)s_COEFFICIENTS; q.floor = %(P)s_FLOOR;
    q.regrowth = %(P)s_REGROWTH; q.margin = %(P)s_MARGIN; q.u_max = %(P)s_U_MAX;
    q.near_boundary = %(P)s_NEAR_BOUNDARY; q.budget = INTERVALS * %(P)s_SUBSTEPS * 64;
    (lanes ? %(p)s_simulate_lanes : %(p)s_simulate_batch)(&S[0][0], COUNT, INTERVALS, &q, out);
    for (t = 0; t < COUNT; ++t) {
        substeps += out[t].substeps;
    }
    printf("%%lld\n", substeps);
    return 0;
}
"""


#: the machine's peak: 16 independent multiply-add chains (a multiply and an add each, never
#: contracted), in plain doubles and in vectors of the widest width the build has (GCC vector
#: extensions, not the package's code); the best of 3 rounds of each, in double operations per s
PEAK = r"""
#include <stdio.h>
#include <time.h>
#if defined(__AVX512F__)
#define W 8
#elif defined(__AVX__)
#define W 4
#else
#define W 2
#endif
typedef double vec __attribute__((vector_size(8 * W)));
static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}
#define CHAINS(T) T c0 = a * 1, c1 = a * 2, c2 = a * 3, c3 = a * 4, c4 = a * 5, c5 = a * 6, \
    c6 = a * 7, c7 = a * 8, c8 = a * 9, c9 = a * 10, c10 = a * 11, c11 = a * 12, c12 = a * 13, \
    c13 = a * 14, c14 = a * 15, c15 = a * 16;
#define STEP(c) c = c * m + a;
#define ALL STEP(c0) STEP(c1) STEP(c2) STEP(c3) STEP(c4) STEP(c5) STEP(c6) STEP(c7) STEP(c8) \
    STEP(c9) STEP(c10) STEP(c11) STEP(c12) STEP(c13) STEP(c14) STEP(c15)
#define SUM (c0 + c1 + c2 + c3 + c4 + c5 + c6 + c7 + c8 + c9 + c10 + c11 + c12 + c13 + c14 + c15)
int main(int argc, char **argv)
{
    const long n = 100000000L;
    long i;
    double t, scalar = 0, vector = 0, sink = 0;
    int round;
    (void)argv;
    for (round = 0; round < 3; ++round) {
        {
            volatile double mv = 0.999999, av = 1e-6 * argc;
            const double m = mv, a = av;
            CHAINS(double)
            t = now();
            for (i = 0; i < n; ++i) {
                ALL
            }
            t = now() - t;
            sink += SUM;
            scalar = 32.0 * n / t > scalar ? 32.0 * n / t : scalar;
        }
        {
            volatile double mv = 0.999999, av = 1e-6 * argc;
            const vec m = (vec){0} + mv, a = (vec){0} + av;
            CHAINS(vec)
            vec s;
            t = now();
            for (i = 0; i < n / W; ++i) {
                ALL
            }
            t = now() - t;
            s = SUM;
            sink += s[0];
            vector = 32.0 * (n / W) * W / t > vector ? 32.0 * (n / W) * W / t : vector;
        }
    }
    printf("%d %g %g %g\n", W, scalar, vector, sink);
    return 0;
}
"""


def peak() -> dict[str, float]:
    """The machine's peak double operations per second, scalar and vector (:data:`PEAK`, built
    with the host build's instruction set, loops not vectorized by the compiler)."""
    with tempfile.TemporaryDirectory(prefix="nhoa-peak-") as tmp:
        src, binary = Path(tmp) / "peak.c", Path(tmp) / "peak"
        src.write_text(PEAK)
        subprocess.run(["cc", "-std=gnu99", "-O2", "-fno-tree-vectorize", "-fno-tree-slp-vectorize",
                        "-ffp-contract=off", *bindings.ARCHES[bindings.arch()], str(src), "-o",
                        str(binary)], check=True)
        width, scalar, vector, _ = subprocess.run([str(binary)], capture_output=True, text=True,
                                                  check=True).stdout.split()
    return {"width": int(width), "scalar_ops_per_s": float(scalar),
            "vector_ops_per_s": float(vector)}


def timed(ctl: bindings.Controller, starts: np.ndarray, intervals: int, rounds: int,
          **args: Any) -> dict[str, Any]:
    """Scalar batch and lanes taking turns: median seconds, trajectories per second, ratio."""
    times: dict[bool, list[float]] = {False: [], True: []}
    outs: dict[bool, dict[str, np.ndarray]] = {}
    for turn in range(rounds):
        for lanes in ((False, True) if turn % 2 == 0 else (True, False)):   # who goes first
            start = time.perf_counter()
            outs[lanes] = ctl.simulate_batch(starts, intervals, lanes=lanes, **args)
            times[lanes].append(time.perf_counter() - start)
    compared = bench.lanes_compared(outs[False], outs[True],
                                    bool(ctl.manifest["lanes_bit_for_bit"]))
    scalar, lane = (statistics.median(times[v]) for v in (False, True))
    substeps = int(outs[False]["substeps"].astype(np.int64).sum())
    return {"starts": len(starts), "intervals": intervals, "scalar_s": scalar, "lanes_s": lane,
            "scalar_per_s": len(starts) / scalar, "lanes_per_s": len(starts) / lane,
            "ratio": scalar / lane, **compared, "substeps": substeps,
            "statuses_equal": bool(np.array_equal(outs[False]["status"], outs[True]["status"])),
            "apart": int((np.abs(outs[False]["x"] - outs[True]["x"]) > 1e-8).any(axis=1).sum()),
            "scalar_ns_per_substep": scalar / substeps * 1e9,
            "lanes_ns_per_substep": lane / substeps * 1e9,
            "statuses": {int(s): int(n) for s, n in zip(*np.unique(outs[False]["status"],
                                                                    return_counts=True))}}


def outcomes(row: dict[str, Any]) -> str:
    """The outcomes column: bit for bit, or the same course (statuses, completed intervals and
    attempts) with the largest end-state difference and how many starts end more than 1e-8
    apart, or how they differ."""
    if row["bit_for_bit"]:
        return "bit for bit"
    state = (f"max end-state difference {row['end_state_diff']:.1e} ({row['apart']} of "
             f"{row['starts']} starts over 1e-8)")
    if row["same_course"]:
        return f"statuses, completed intervals, attempts equal; {state}"
    return f"NO: statuses {'equal' if row['statuses_equal'] else 'DIFFER'}; {state}"


def callgrind(design: Any, starts: np.ndarray, intervals: int, safeguard: int
              ) -> dict[str, float] | None:
    """Instructions per substep per trajectory of the scalar batch and the lanes (callgrind)."""
    if not shutil.which("valgrind"):
        return None
    p = design.name
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="nhoa-lanes-") as tmp:
        work = Path(tmp)
        for name, text in codegen.render(design).items():
            (work / name).write_text(text)
        rows = ",".join("{" + ",".join(repr(float(v)) for v in r) + "}" for r in starts)
        (work / "starts.h").write_text(
            f"#define COUNT {len(starts)}\n#define INTERVALS {intervals}\n"
            f"#define SAFEGUARD {safeguard}\nstatic const double S[COUNT][{design.n}] = "
            f"{{{rows}}};\n")
        (work / "driver.c").write_text(DRIVER % {"p": p, "P": p.upper()})
        binary = work / "driver"
        subprocess.run(["cc", "-std=c99", *bindings.LANE_CFLAGS, f"-D{p.upper()}_OMP_SIMD",
                        "-march=x86-64-v3", "-I", str(work), str(work / f"{p}.c"),
                        str(work / f"{p}_lanes.c"), str(work / "driver.c"), "-lm", "-o",
                        str(binary)], check=True)
        for mode in ("batch", "lanes"):
            log = work / f"{mode}.out"
            done = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={log}",
                                   str(binary), mode], capture_output=True, text=True,
                                  check=True)
            substeps = int(done.stdout.split()[-1])
            total = next(int(line.split()[-1].replace(",", "")) for line in
                         done.stderr.splitlines() if "refs:" in line)
            out[mode] = total / substeps
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--sweep", type=int, default=10000, help="starts of the T = 1000 sweep "
                    "(0: skip)")
    ap.add_argument("--chunk", type=int, default=500, help="the sweep's starts per turn: the "
                    "scalar batch and the lanes alternate chunk by chunk, so that both see the "
                    "same load")
    ap.add_argument("--only-sweep", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    figures: dict[str, Any] = {"arch": bindings.arch(), "cases": [], "peak": peak()}
    top = figures["peak"]
    print(f"instruction set: {bindings.arch()} (NHOA_GEN_ARCH); one thread; "
          f"{args.rounds} rounds, medians; peak (measured): {top['scalar_ops_per_s'] / 1e9:.3g} "
          f"G double operations/s scalar, {top['vector_ops_per_s'] / 1e9:.3g} in vectors of "
          f"{top['width']}\n")
    print("| system | safe step | starts x intervals | scalar traj/s | lanes traj/s | ratio | "
          "outcomes | ns/substep scalar | lanes | instr/substep scalar | lanes | "
          "of peak scalar | lanes |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, intervals in () if args.only_sweep else (("rigid_body", 200), ("rolling_disc", 100)):
        design = generator.design(generator.load_spec(ROOT / "examples" / f"{name}.toml"))
        ctl = bindings.build(design)
        starts = sweep.sample_starts(design, args.starts, seed=16)
        for safeguard in ("off", "eps"):
            row = timed(ctl, starts, intervals, args.rounds, safeguard=safeguard,
                        tolerance=0.05)
            ops = bench.ops_per_substep(design)
            row.update(system=name, safeguard=safeguard, ops_per_substep=ops,
                       scalar_of_peak=ops / row["scalar_ns_per_substep"] * 1e9
                       / top["vector_ops_per_s"],
                       lanes_of_peak=ops / row["lanes_ns_per_substep"] * 1e9
                       / top["vector_ops_per_s"],
                       callgrind=callgrind(design, starts[:64], min(intervals, 40),
                                           bindings.SAFEGUARD_CODES[safeguard]))
            figures["cases"].append(row)
            cg = row["callgrind"] or {}
            print(f"| {name} | {safeguard} | {row['starts']} x {intervals} | "
                  f"{row['scalar_per_s']:.4g} | {row['lanes_per_s']:.4g} | {row['ratio']:.2f}x | "
                  f"{outcomes(row)} | {row['scalar_ns_per_substep']:.3g} | "
                  f"{row['lanes_ns_per_substep']:.3g} | {cg.get('batch', float('nan')):.0f} | "
                  f"{cg.get('lanes', float('nan')):.0f} | {row['scalar_of_peak']:.1%} | "
                  f"{row['lanes_of_peak']:.1%} |", flush=True)
    if args.sweep:
        design = generator.design(generator.load_spec(ROOT / "examples" / "rigid_body.toml"))
        ctl = bindings.build(design)
        starts = sweep.sample_starts(design, args.sweep, seed=0)
        chunks = [timed(ctl, starts[lo:lo + args.chunk], 2000, 1, tolerance=0.05)   # T = 1000
                  for lo in range(0, len(starts), args.chunk)]
        row = {key: sum(c[key] for c in chunks) for key in ("scalar_s", "lanes_s", "substeps")}
        row.update(ratio=row["scalar_s"] / row["lanes_s"], chunks=len(chunks),
                   bit_for_bit=all(c["bit_for_bit"] for c in chunks),
                   agrees=all(c["agrees"] for c in chunks),
                   same_course=all(c["same_course"] for c in chunks),
                   apart=sum(c["apart"] for c in chunks), starts=len(starts),
                   statuses_equal=all(c["statuses_equal"] for c in chunks),
                   end_state_diff=max(c["end_state_diff"] for c in chunks),
                   reached=sum(c["statuses"].get(0, 0) for c in chunks))
        figures["sweep"] = row
        print(f"\nsafeguarded rigid body, {args.sweep} starts, T = 1000, one thread: scalar batch "
              f"{row['scalar_s']:.1f} s, lanes {row['lanes_s']:.1f} s ({row['ratio']:.2f}x, "
              f"{row['lanes_s'] / row['scalar_s']:.2f} of the scalar time), outcomes: "
              f"{outcomes(row)}; {row['substeps']} substeps; the two "
              f"alternating in {row['chunks']} chunks of {args.chunk} starts")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("NHOA_GEN_ARCH", "native")
    sys.exit(main())
